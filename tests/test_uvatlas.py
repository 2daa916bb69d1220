"""UV-space texels and the UV-layout bake atlas (issue 18): the pixel -> (face, u, v) map is
exact (the limit UV there is the pixel centre), complete (the pixels of the charts'
interiors are found; the charts' area matches a quadrature of |det d(s, t)/d(u, v)|),
and the atlas bakes D - B at those points in the frame it documents, with a gutter.

One small cage, a cube with its net as UV layout (seams, UV boundary corners and a
corners_plus1 limit that is not bilinear), shared by the tests (few compilations).
"""

import numpy as np
import pytest
from scipy.ndimage import binary_dilation

import ccjax
from ccjax._apps import bake as bk
from ccjax._apps.uvatlas import dilate, pixel_centres, uv_texels

W = 64


def cube_net(stacked=False, jitter=0.03):
    """A cube whose UVs are its net: a strip of four side faces with the top above and the
    bottom below the first (4 x 3 cells in [0.02, 0.98]^2); ``stacked``: every face on the
    same square instead (six overlapping islands)."""
    v = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0],
                  [0, 0, 1], [1, 0, 1], [1, 1, 1], [0, 1, 1]], np.float64)
    v += jitter * np.random.default_rng(4).standard_normal(v.shape)
    faces = [[0, 1, 5, 4], [1, 2, 6, 5], [2, 3, 7, 6], [3, 0, 4, 7], [4, 5, 6, 7], [0, 3, 2, 1]]
    cells = [[(0, 1), (1, 1), (1, 2), (0, 2)], [(1, 1), (2, 1), (2, 2), (1, 2)],
             [(2, 1), (3, 1), (3, 2), (2, 2)], [(3, 1), (4, 1), (4, 2), (3, 2)],
             [(0, 2), (1, 2), (1, 3), (0, 3)], [(0, 1), (0, 0), (1, 0), (1, 1)]]
    if stacked:
        sq = [(0, 0), (1, 0), (1, 1), (0, 1)]
        uvs = np.array([[0.1 + 0.8 * x, 0.1 + 0.8 * y] for _ in faces for x, y in sq])
        return ccjax.Cage(v, faces, uvs=uvs, face_uvs=np.arange(24))
    keys = sorted({p for c in cells for p in c})
    uvs = np.array([[0.02 + 0.96 * x / 4, 0.02 + 0.96 * y / 3] for x, y in keys])
    face_uvs = [keys.index(p) for c in cells for p in c]
    return ccjax.Cage(v, faces, uvs=uvs, face_uvs=face_uvs)


@pytest.fixture(scope="module")
def net():
    s = ccjax.Surface(cube_net())
    return s, uv_texels(s, W)


@pytest.fixture(scope="module")
def detail(net):
    s, _ = net
    r = ccjax.refine(s.cage, 2)
    rng = np.random.default_rng(8)
    D = r.cage.with_vertices(r.cage.vertices + 0.02 * rng.standard_normal(r.cage.vertices.shape))
    return r, D


def _pixel_of(st, W, H):
    c = np.floor(st[:, 0] * W).astype(int)
    r = np.floor((1 - st[:, 1]) * H).astype(int)
    return r, c


def test_pixels_show_the_point_whose_limit_uv_is_their_centre(net):
    s, tx = net
    assert tx.face.shape == (W, W) and tx.overlaps == 0 and tx.outside == 0
    on = tx.on
    sc, tc = pixel_centres(W, W)
    centre = np.stack(np.broadcast_arrays(sc[None, :], tc[:, None]), -1)[on]
    got = np.asarray(ccjax.evaluate_uv(s, tx.face[on], tx.u[on], tx.v[on]).position)
    assert np.max(np.abs(got - centre)) < 1e-13
    assert tx.residual < 1e-13
    assert np.all(np.isnan(tx.u[~on])) and np.all(tx.face[~on] == -1)
    # the empty cells of the net (right of the top and the bottom face) are off the charts
    r, c = _pixel_of(np.array([[0.75, 0.15], [0.75, 0.85], [0.4, 0.9]]), W, W)
    assert not on[r, c].any()


def test_every_interior_point_of_the_charts_is_found(net):
    """Random interior points of the ptex faces: the pixel under their limit UV is on a chart
    and shows a point near them; the charts' pixel count matches their area."""
    s, tx = net
    rng = np.random.default_rng(0)
    f = rng.integers(0, s.num_ptex, 400)
    u, v = rng.uniform(0.02, 0.98, (2, 400))
    st = np.asarray(ccjax.evaluate_uv(s, f, u, v).position)
    r, c = _pixel_of(st, W, W)
    assert tx.on[r, c].all()
    a = np.asarray(s.evaluate(f, u, v, order=0).position)
    b = np.asarray(s.evaluate(tx.face[r, c], tx.u[r, c], tx.v[r, c], order=0).position)
    assert np.max(np.linalg.norm(a - b, axis=1)) < 4.0 * np.sqrt(2) / W   # ~1 pixel (4x UV->3D)
    # area of the limit charts: Gauss-Legendre quadrature of |det J| over each ptex face
    x, w = np.polynomial.legendre.leggauss(12)
    x, w = 0.5 * (x + 1), 0.5 * w
    qu, qv = (g.ravel() for g in np.meshgrid(x, x, indexing="ij"))
    qw = np.outer(w, w).ravel()
    F = np.repeat(np.arange(s.num_ptex), qu.size)
    ev = ccjax.evaluate_uv(s, F, np.tile(qu, s.num_ptex), np.tile(qv, s.num_ptex), order=1)
    du, dv = np.asarray(ev.du), np.asarray(ev.dv)
    area = np.sum(np.tile(qw, s.num_ptex) * np.abs(du[:, 0] * dv[:, 1] - du[:, 1] * dv[:, 0]))
    perimeter = 2 * (0.96 * 2 + 0.96 * 3 / 3 * 2)    # about the net's outline
    assert abs(tx.on.sum() / W ** 2 - area) < 0.1 * perimeter / W   # measured 0.005 (0.04)


def test_large_non_square_images_lose_no_pixel_at_the_curved_chart_edges(net):
    """The candidates come from each face's grid triangles widened by how far its limit UVs
    bow away from them: a coarse grid finds the same chart pixels as a fine one, also where
    the bow spans pixels (1024 wide; the bow of tess=8 is ~2 pixels there)."""
    s, _ = net
    coarse = uv_texels(s, (1024, 768), tess=8)
    fine = uv_texels(s, (1024, 768), tess=24)
    assert coarse.face.shape == (768, 1024)
    np.testing.assert_array_equal(coarse.on, fine.on)
    sc, tc = pixel_centres(1024, 768)
    assert sc.shape == (1024,) and tc.shape == (768,) and tc[0] > tc[-1]
    on = coarse.on
    centre = np.stack(np.broadcast_arrays(sc[None, :], tc[:, None]), -1)[on]
    got = np.asarray(ccjax.evaluate_uv(s, coarse.face[on], coarse.u[on], coarse.v[on]).position)
    assert np.max(np.abs(got - centre)) < 1e-13


def test_overlapping_islands_are_counted_and_bad_input_refused():
    s = ccjax.Surface(cube_net(stacked=True))
    with pytest.warns(UserWarning, match="overlap"):
        tx = uv_texels(s, 16)
    assert tx.overlaps > 0.5 * 0.8 ** 2 * 16 ** 2
    with pytest.raises(ValueError, match="no UVs"):
        uv_texels(ccjax.Surface(ccjax.Cage(s.cage.vertices, s.cage.faces)), 8)
    for bad in (0, -2, (8,), (8, 0), 2.5, True):
        with pytest.raises(ValueError, match="UV image size"):
            uv_texels(s, bad)
    for bad in (0, -1, 2.5):
        with pytest.raises(ValueError, match="tess"):
            uv_texels(s, 8, tess=bad)
    for bad in (-1.0, float("nan")):
        with pytest.raises(ValueError, match="margin"):
            uv_texels(s, 8, margin=bad)


def test_dilate_fills_rings_with_the_mean_of_filled_neighbours():
    vals = np.zeros((7, 7, 1))
    known = np.zeros((7, 7), bool)
    vals[3, 3], known[3, 3] = 5.0, True
    vals[3, 4], known[3, 4] = 1.0, True
    out, filled = dilate(vals, known, 1)
    assert filled.sum() == 10 and not (filled & known).any()
    assert out[2, 3, 0] == 3.0 and out[2, 2, 0] == 5.0 and out[3, 5, 0] == 1.0
    out2, filled2 = dilate(vals, known, 2)
    assert filled2.sum() == 6 * 5 - 2 and out2[0, 0, 0] == 0.0 and not filled2[0, 0]
    with pytest.raises(ValueError, match="padding"):
        dilate(vals, known, -1)


def test_uv_bake_is_exact_in_its_documented_frame(net, detail, tmp_path):
    s, tx = net
    r, D = detail
    b = bk.bake_displacement(s, D, 2, uv_size=W, padding=3)
    uvb = b.uv
    on = uvb.texels.on
    np.testing.assert_array_equal(uvb.texels.face, tx.face)
    f, u, v = tx.face[on], tx.u[on], tx.v[on]
    base = np.asarray(s.evaluate(f, u, v, order=1).position)
    ff, fu, fv, _, _ = r.map_ptex(f, u, v)
    exact = np.asarray(ccjax.Surface(D).evaluate(ff, fu, fv, order=0).position)
    assert np.max(np.abs(base + uvb.world[on] - exact)) < 1e-14
    assert uvb.hit[on].all() and not uvb.hit[~on].any()
    # orthonormal frame: same length; the normal component is d . n
    nrm = np.asarray(s.evaluate(f, u, v, order=1).normal)
    np.testing.assert_allclose(np.linalg.norm(uvb.tangent[on], axis=1),
                               np.linalg.norm(uvb.world[on], axis=1), rtol=1e-12)
    np.testing.assert_allclose(uvb.tangent[on][:, 2], np.sum(uvb.world[on] * nrm, 1), atol=1e-15)
    # t along dB/ds: the difference of the points of the left and right neighbour pixels
    P = np.full((W, W, 3), np.nan)
    P[on] = base
    rr, cc = np.nonzero(on[:, 1:-1] & on[:, 2:] & on[:, :-2])
    cc = cc + 1
    same = (tx.face[rr, cc - 1] == tx.face[rr, cc]) & (tx.face[rr, cc + 1] == tx.face[rr, cc])
    rr, cc = rr[same], cc[same]
    chord = P[rr, cc + 1] - P[rr, cc - 1]
    chord /= np.linalg.norm(chord, axis=1, keepdims=True)
    d = uvb.world[rr, cc]
    t_comp = uvb.tangent[rr, cc, 0]
    N = np.full((W, W, 3), np.nan)
    N[on] = nrm
    nn = N[rr, cc]
    chord_t = chord - np.sum(chord * nn, 1, keepdims=True) * nn
    chord_t /= np.linalg.norm(chord_t, axis=1, keepdims=True)
    assert np.max(np.abs(np.sum(d * chord_t, 1) - t_comp)) < 0.05 * np.abs(d).max()
    # the gutter: off the charts, within 3 pixels of them, values among the charts'
    pad = uvb.padded
    assert pad.any() and not (pad & on).any()
    near = binary_dilation(on, np.ones((3, 3), bool), iterations=3)
    np.testing.assert_array_equal(pad, near & ~on)
    assert np.abs(uvb.world[pad]).max() <= np.abs(uvb.world[on]).max()
    assert not uvb.world[~on & ~pad].any()
    # files
    path = tmp_path / "b.npz"
    b.save(str(path))
    z = bk.load_bake(str(path))
    np.testing.assert_array_equal(z["uv_displacement"], uvb.tangent)
    np.testing.assert_array_equal(z["uv_face"], tx.face)
    assert "row 0 at the top" in str(z["uv_layout"]) and int(z["uv_padding"]) == 3
    png = tmp_path / "uv.png"
    scale = bk.write_uv_png(str(png), b)
    head = png.read_bytes()[:24]
    assert head[12:16] == b"IHDR" and int.from_bytes(head[16:20], "big") == W
    assert int.from_bytes(head[20:24], "big") == W
    assert scale == pytest.approx(np.abs(uvb.tangent).max())
    with pytest.raises(FileExistsError):
        bk.write_uv_png(str(png), b)
    with pytest.raises(ValueError, match="no UV-space atlas"):
        bk.write_uv_png(str(tmp_path / "x.png"), bk.bake_displacement(s, D, 1))
    with pytest.raises(ValueError, match="padding"):
        bk.bake_displacement(s, D, 1, uv_size=8, padding=-1)
    with pytest.raises(ValueError, match="mode"):
        bk.bake_displacement(s, D, 1, uv_size=8, uv_mode="linear-ish")
    tiny = bk.bake_displacement(s, D, 1, uv_size=3)
    assert bk.uv_image(tiny, key=True).shape == (3, 3, 3)   # no room for the key strip
    with pytest.raises(ValueError, match="no UVs"):
        plain = ccjax.Surface(ccjax.Cage(s.cage.vertices, s.cage.faces))
        bk.bake_displacement(plain, ccjax.Cage(D.vertices, D.faces), 1, uv_size=8)


def test_uv_bake_to_mesh(net):
    import trimesh

    pytest.importorskip("rtree")
    s, tx = net
    sphere = trimesh.creation.icosphere(subdivisions=3, radius=2.0)
    sphere.apply_translation(s.cage.vertices.mean(0))
    b = bk.bake_to_mesh(s, sphere, 2, max_distance=5.0, uv_size=W, padding=2)
    on = tx.on
    assert b.uv.hit[on].all()
    f, u, v = tx.face[on], tx.u[on], tx.v[on]
    base = np.asarray(s.evaluate(f, u, v, order=0).position)
    _, dist, _ = trimesh.proximity.closest_point(sphere, base + b.uv.world[on])
    assert np.max(dist) < 1e-9
    np.testing.assert_allclose(b.uv.tangent[on][:, :2], 0.0, atol=1e-15)


def test_cli_bake_writes_the_uv_texture(net, detail, tmp_path, capsys):
    from test_cli import run_cli

    s, _ = net
    r, D = detail
    ccjax.write_obj(tmp_path / "base.obj", s.cage)
    ccjax.write_obj(tmp_path / "detail.obj", D)
    rc, out, err = run_cli(["bake", tmp_path / "base.obj", tmp_path / "detail.obj", "--res", "2",
                            "-o", tmp_path / "d.npz", "--uv-png", tmp_path / "uv.png",
                            "--uv-size", "32"], capsys)
    assert rc == 0, err
    assert "UV atlas 32 x 32" in err and "uv.png" in err
    with np.load(tmp_path / "d.npz") as z:
        assert z["uv_displacement"].shape == (32, 32, 3)
    plain = ccjax.Cage(s.cage.vertices, s.cage.faces)
    ccjax.write_obj(tmp_path / "plain.obj", plain)
    rc, out, err = run_cli(["bake", tmp_path / "plain.obj", tmp_path / "detail.obj",
                            "-o", tmp_path / "e.npz", "--uv-png", tmp_path / "e.png"], capsys)
    assert rc != 0 and "no UVs" in err and not (tmp_path / "e.npz").exists()
    rc, out, err = run_cli(["bake", tmp_path / "base.obj", tmp_path / "detail.obj",
                            "-o", tmp_path / "f.npz", "--uv-png", tmp_path / "f.png",
                            "--padding", "-1"], capsys)
    assert rc != 0 and "--padding must be >= 0" in err
