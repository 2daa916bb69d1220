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


def test_pieces_cover_the_queries_with_few_shapes():
    """Host loops (a Newton loop's shrinking active set) evaluate CHUNK-sized pieces and one
    remainder padded to a LADDER size: a few compiled shapes whatever the sizes."""
    shapes = set()
    for n in list(range(0, 3000, 7)) + [4097, 65535, 65536, 65537, 100000, 10 ** 6 + 3]:
        ps = batch.pieces(n)
        assert ps[0][0] == 0 and ps[-1][1] == n
        for (s, e, size), nxt in zip(ps, ps[1:] + [None]):
            assert e - s <= size <= max(4 * (e - s), batch.MIN_BUCKET)
            if nxt is not None:
                assert nxt[0] == e and e - s == batch.CHUNK
        shapes |= {p[2] for p in ps}
    assert shapes == set(batch.LADDER)
