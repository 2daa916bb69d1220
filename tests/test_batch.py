"""``ccjax._eval.batch``: the one padding rule and the chunked loop every app uses."""

import numpy as np

from ccjax._eval import batch


def test_bucket_bounds_padding_and_shapes():
    sizes = {batch.bucket(n) for n in range(1, 300000, 37)}
    for n in list(range(1, 5000)) + [65535, 65536, 65537, 10 ** 6]:
        b = batch.bucket(n)
        assert b >= n and (b == batch.MIN_BUCKET or b <= 1.25 * n), (n, b)
    assert batch.bucket(batch.CHUNK) == batch.CHUNK  # a chunk is a bucket: no padding
    # four shapes per octave above the minimum: 1024 .. 2^19 is 9 octaves
    assert len(sizes) <= 1 + 4 * 9


def test_pad_and_chunked_cut_back_to_the_queries(monkeypatch):
    a = np.arange(6).reshape(3, 2)
    assert batch.pad(a, 3) is a and batch.pad(a, 5).shape == (5, 2)  # no copy when full
    assert np.all(batch.pad(a, 5, fill=-1)[3:] == -1)
    monkeypatch.setattr(batch, "CHUNK", 1024)  # several chunks with a small test
    seen = []

    def fn(f, u, v):
        seen.append(f.shape[0])
        return {"f": f, "uv": np.stack([u, v], 1)}

    Q = 2500
    face = np.arange(Q) % 7
    u, v = np.linspace(0, 1, Q), np.linspace(1, 0, Q)
    out = batch.chunked(fn, face, u, v)
    assert seen == [1024, 1024, 1024]  # the last 452 padded to the minimum bucket
    np.testing.assert_array_equal(out["f"], face)
    np.testing.assert_array_equal(out["uv"], np.stack([u, v], 1))
    empty = batch.chunked(fn, [], [], [])
    assert empty["f"].shape == (0,)
