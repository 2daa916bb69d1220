"""The displacement atlas PNG (``ccjax.write_atlas_png``): colour scale and its round-off floor.

NumPy only (no surface is evaluated): runs in well under a second.
"""

import struct
import zlib

import numpy as np
import pytest

from ccjax._apps import bake as bk


def read_png(path):
    """(H, W, 3) uint8 pixels and the tEXt entries of a PNG written by ``_png_bytes``."""
    data = open(path, "rb").read()
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    pos, idat, text = 8, b"", {}
    while pos < len(data):
        n, tag = struct.unpack(">I4s", data[pos:pos + 8])
        body = data[pos + 8:pos + 8 + n]
        if tag == b"IHDR":
            w, h = struct.unpack(">II", body[:8])
        elif tag == b"IDAT":
            idat += body
        elif tag == b"tEXt":
            k, v = body.split(b"\x00", 1)
            text[k.decode("latin-1")] = v.decode("latin-1")
        pos += 12 + n
    raw = np.frombuffer(zlib.decompress(idat), np.uint8).reshape(h, 1 + 3 * w)
    assert np.all(raw[:, 0] == 0)  # filter type 0 on every row
    return raw[:, 1:].reshape(h, w, 3), text


def fake_bake(d, size=2.0):
    P, res = d.shape[:2]
    g = np.linspace(0.0, size / np.sqrt(3.0), P * res * res)
    base = np.stack([g, g, g], -1).reshape(P, res, res, 3)  # bbox diagonal = size
    return bk.Bake(res=res, levels=0, tangent=d, world=d, base_position=base,
                   base_frame=np.zeros(d.shape + (3,)), hit=np.ones(d.shape[:3], bool))


def tile_pixels(img):
    """The pixels inside the tiles (the dark gaps and the unused cells left out)."""
    return img[img.sum(-1) != 3 * 32]


def test_roundoff_displacement_is_not_full_colour(tmp_path):
    rng = np.random.default_rng(0)
    d = 7.8e-16 * rng.uniform(-1, 1, (6, 4, 4, 3))        # a cage baked against itself
    png = str(tmp_path / "a.png")
    s = bk.write_atlas_png(png, fake_bake(d, size=2.0))
    assert s == pytest.approx(bk.ROUNDOFF_RTOL * 2.0)
    img, text = read_png(png)
    px = tile_pixels(img).astype(int)
    assert np.all(np.abs(px - 128) <= 1)                   # mid-grey, not stretched
    assert f"{s:.6g}" in text["Comment"]


def test_normal_displacement_spans_the_range(tmp_path):
    rng = np.random.default_rng(1)
    d = 0.01 * rng.uniform(-1, 1, (6, 4, 4, 3))
    d[0, 0, 0] = [-0.01, 0.01, -0.01]
    d[1, 0, 0] = [0.01, -0.01, 0.01]
    png = str(tmp_path / "a.png")
    s = bk.write_atlas_png(png, fake_bake(d))
    assert s == pytest.approx(0.01)
    px = tile_pixels(read_png(png)[0])
    for c in range(3):
        assert px[:, c].min() == 0 and px[:, c].max() == 255


def test_fixed_scale_and_key(tmp_path):
    d = np.zeros((4, 2, 2, 3))
    d[0, 0, 0, 2] = 0.5
    png = str(tmp_path / "a.png")
    assert bk.write_atlas_png(png, d, vmax=1.0) == 1.0      # a user scale: half colour
    img, _ = read_png(png)
    assert img[..., 2].max() == round(255 * 0.75)
    plain = bk.atlas_image(d, vmax=1.0)
    keyed = bk.atlas_image(d, vmax=1.0, key=True)
    assert keyed.shape[1] == plain.shape[1] and keyed.shape[0] > plain.shape[0]
    strip = keyed[plain.shape[0]:]
    assert strip[..., 0].max() == 255 and strip[..., 0].min() == 0  # the t ramp spans -s..s
    with pytest.raises(ValueError, match="vmax"):
        bk.colour_scale(d, vmax=0.0)
