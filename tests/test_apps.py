"""Applications (issue 7): scattering, baking, curvature, tessellation, projection, CLI.

Few surfaces, fixed batch shapes (the helpers pad to 1024 * 4^k), so the jitted kernels
compile a handful of times only.
"""

import numpy as np
import pytest

import corpus
from plyfile import read_ply
import ccjax
from ccjax._apps import bake as bk
from ccjax._apps import scatter as sc
from ccjax._apps.curvature import curvature
from ccjax._apps.tessellate import export, tessellate
from ccjax._eval.batch import evaluate_chunked
from ccjax._mesh.topology import ev_corners


# ---------------------------------------------------------------------------- cages

def holey_grid(z=True):
    """Open 6 x 6 quad grid with a hole and two notches: boundary EVs of valence 2 and 4."""
    n = 6
    vid = lambda i, j: j * (n + 1) + i  # noqa: E731
    removed = {(2, 2), (0, 0), (5, 3)}
    faces = [[vid(i, j), vid(i + 1, j), vid(i + 1, j + 1), vid(i, j + 1)]
             for j in range(n) for i in range(n) if (i, j) not in removed]
    V = []
    for j in range(n + 1):
        for i in range(n + 1):
            x, y = i / n * 2 - 1, j / n * 2 - 1
            h = 0.3 * x * x - 0.2 * y * y + 0.1 * np.sin(3 * x + 2 * y) if z else 0.0
            V.append([x + 0.05 * np.sin(5 * y), y, h])
    V = np.array(V)
    used = np.unique(np.concatenate(faces))
    remap = -np.ones(len(V), int)
    remap[used] = np.arange(used.size)
    return ccjax.Cage(V[used], [remap[f] for f in faces])


@pytest.fixture(scope="module")
def open_surface():
    return ccjax.Surface(holey_grid())


@pytest.fixture(scope="module")
def planar_surface():
    return ccjax.Surface(holey_grid(z=False))


@pytest.fixture(scope="module")
def prism():
    c = corpus.capped_prism()
    return ccjax.Surface(ccjax.Cage(c.vertices, c.faces))


def test_holey_grid_has_boundary_evs(open_surface):
    topo = open_surface.topology
    bev = (np.asarray(topo.vertex_kind) == 4)
    vals = set(np.asarray(topo.vertex_valence)[bev].tolist())
    assert {2, 4} <= vals and bev.sum() >= 8


# ---------------------------------------------------------------------------- scattering

def test_stratified_samples(open_surface):
    s = sc.stratified_samples(open_surface, 4, seed=3)
    P = open_surface.num_ptex
    assert len(s) == P * 16
    i = np.tile(np.repeat(np.arange(4), 4), P)
    j = np.tile(np.arange(4), 4 * P)
    assert np.all((s.u >= i / 4) & (s.u < (i + 1) / 4) & (s.v >= j / 4) & (s.v < (j + 1) / 4))
    assert np.array_equal(s.face, np.repeat(np.arange(P), 16))
    again = sc.stratified_samples(open_surface, 4, seed=3)
    assert np.array_equal(again.u, s.u) and np.array_equal(again.position, s.position)
    assert not np.array_equal(sc.stratified_samples(open_surface, 4, seed=4).u, s.u)
    ref = open_surface.evaluate(s.face, s.u, s.v, order=1)
    np.testing.assert_allclose(s.position, np.asarray(ref.position), atol=1e-15)
    np.testing.assert_allclose(s.normal, np.asarray(ref.normal), atol=1e-15)
    F = s.frame
    np.testing.assert_allclose(F @ F.transpose(0, 2, 1), np.broadcast_to(np.eye(3), F.shape),
                               atol=1e-13)
    np.testing.assert_allclose(np.linalg.det(F), 1.0, atol=1e-13)


def _bspline_loop_area(loop_pts):
    """Signed area enclosed by the closed uniform cubic B-spline of loop_pts (exact GL)."""
    x, w = np.polynomial.legendre.leggauss(6)
    t = 0.5 * (x + 1)
    w = 0.5 * w
    B = np.stack([(1 - t) ** 3, 3 * t ** 3 - 6 * t ** 2 + 4, -3 * t ** 3 + 3 * t ** 2 + 3 * t + 1,
                  t ** 3], 1) / 6
    dB = np.stack([-3 * (1 - t) ** 2, 9 * t ** 2 - 12 * t, -9 * t ** 2 + 6 * t + 3, 3 * t ** 2],
                  1) / 6
    p = np.asarray(loop_pts)[:, :2]
    n = len(p)
    area = 0.0
    for i in range(n):
        c = p[[(i + k) % n for k in range(4)]]
        xy, dxy = B @ c, dB @ c
        area += 0.5 * np.sum(w * (xy[:, 0] * dxy[:, 1] - xy[:, 1] * dxy[:, 0]))
    return area


def test_face_areas_exact_on_planar_cage(planar_surface):
    topo = planar_surface.topology
    V = planar_surface.cage.vertices
    exact = sum(_bspline_loop_area(V[loop]) for loop in topo.boundary_loops)
    areas = sc.face_areas(planar_surface)
    assert areas.shape == (planar_surface.num_ptex,) and np.all(areas > 0)
    assert abs(areas.sum() - exact) < 1e-9 * exact


def test_face_areas_against_integrals(open_surface):
    areas = sc.face_areas(open_surface)
    try:
        from ccjax._integrals.api import integrals
        ref = np.asarray(integrals(open_surface, quantities=("area",), per_face=True)["area"])
    except Exception as exc:  # module written concurrently; compare when it works
        pytest.skip(f"ccjax._integrals.api not usable here: {exc}")
    np.testing.assert_allclose(areas, ref, rtol=1e-7)


def test_area_samples_uniform(planar_surface, open_surface):
    N = 20000
    s = sc.area_samples(planar_surface, N, seed=1)
    assert len(s) == N
    again = sc.area_samples(planar_surface, N, seed=1)
    assert np.array_equal(again.face, s.face) and np.array_equal(again.u, s.u)
    ref = planar_surface.evaluate(s.face[:1024], s.u[:1024], s.v[:1024], order=0)
    np.testing.assert_allclose(s.position[:1024], np.asarray(ref.position), atol=1e-15)
    # the parameterisation is far from area-uniform near the EVs; areas by position are exact:
    # the fraction of samples in each ptex face matches its area (chi-square), and so does
    # the fraction left of x = 0 (binomial, 5 sigma)
    areas = sc.face_areas(planar_surface)
    expect = N * areas / areas.sum()
    cnt = np.bincount(s.face, minlength=planar_surface.num_ptex)
    chi2 = np.sum((cnt - expect) ** 2 / expect)
    dof = planar_surface.num_ptex - 1
    assert chi2 < dof + 6 * np.sqrt(2 * dof)
    # density within faces: samples of the u < 1/2 half of each face vs that half's area
    half = np.zeros(planar_surface.num_ptex)
    for p in range(planar_surface.num_ptex):
        g = (np.arange(64) + 0.5) / 64
        uu, vv = np.meshgrid(g * 0.5, g, indexing="ij")
        e = planar_surface.evaluate(np.full(uu.size, p), uu.ravel(), vv.ravel(), order=1)
        J = np.linalg.norm(np.cross(np.asarray(e.du), np.asarray(e.dv)), axis=1)
        half[p] = J.mean() * 0.5
    frac = half.sum() / areas.sum()
    got = np.mean(s.u < 0.5)
    assert abs(got - frac) < 5 * np.sqrt(frac * (1 - frac) / N) + 2e-4
    # curved cage with EVs: runs, counts right
    s2 = sc.area_samples(open_surface, 3000, seed=0)
    assert len(s2) == 3000 and np.all(np.isfinite(s2.position))


def test_scatter_bad_input(open_surface):
    with pytest.raises(ValueError, match="n"):
        sc.stratified_samples(open_surface, 0)
    with pytest.raises(ValueError, match="count"):
        sc.area_samples(open_surface, 0)
    with pytest.raises(ValueError, match="GiB"):
        sc.stratified_samples(open_surface, 10 ** 6)
    with pytest.raises(ValueError, match="empty"):
        sc.stratified_samples(open_surface, 2, faces=[])
    with pytest.raises(ValueError, match="out of range"):
        sc.stratified_samples(open_surface, 2, faces=[10 ** 6])


# ---------------------------------------------------------------------------- curvature

def quadric_surface(a, b, n=8):
    xs = np.arange(n + 1) - n / 2
    V = np.array([[x, y, a * x * x + b * y * y] for y in xs for x in xs])
    vid = lambda i, j: j * (n + 1) + i  # noqa: E731
    F = [[vid(i, j), vid(i + 1, j), vid(i + 1, j + 1), vid(i, j + 1)]
         for j in range(n) for i in range(n)]
    return ccjax.Surface(ccjax.Cage(V, F))


def test_curvature_quadric():
    a, b, n = 0.3, -0.7, 8
    s = quadric_surface(a, b, n)
    apex = (n // 2) * n + n // 2                  # face starting at the apex vertex
    c = curvature(s, [apex, apex - n - 1], [0.0, 1.0], [0.0, 1.0])
    np.testing.assert_allclose(c.k1, 2 * max(a, b), atol=1e-12)
    np.testing.assert_allclose(c.k2, 2 * min(a, b), atol=1e-12)
    np.testing.assert_allclose(c.gaussian, 4 * a * b, atol=1e-12)
    np.testing.assert_allclose(np.abs(c.d1[:, 0]), 1.0, atol=1e-12)   # a > b: along x
    # elsewhere on the faces whose 4 x 4 control points are all real (quadric reproduced)
    rng = np.random.default_rng(0)
    inner = [j * n + i for j in range(1, n - 1) for i in range(1, n - 1)]
    f = rng.choice(inner, 200)
    u, v = rng.random(200), rng.random(200)
    c = curvature(s, f, u, v)
    P = np.asarray(s.evaluate(f, u, v, order=0).position)
    fx, fy = 2 * a * P[:, 0], 2 * b * P[:, 1]
    w = 1 + fx ** 2 + fy ** 2
    K = 4 * a * b / w ** 2
    H = ((1 + fy ** 2) * 2 * a + (1 + fx ** 2) * 2 * b) / (2 * w ** 1.5)
    np.testing.assert_allclose(c.gaussian, K, atol=1e-12)
    np.testing.assert_allclose(c.mean, H, atol=1e-12)
    np.testing.assert_allclose(c.k1 + c.k2, 2 * c.mean, atol=1e-12)


def test_curvature_finite_differences_and_evs(prism):
    rng = np.random.default_rng(1)
    Q = 300
    f = rng.integers(0, prism.num_ptex, Q)
    u, v = rng.uniform(0.05, 0.95, Q), rng.uniform(0.05, 0.95, Q)
    u[:20] = v[:20] = 1e-4                       # next to the EV corner (0, 0) of some faces
    c = curvature(prism, f, u, v)
    h = np.minimum(1e-5, 1e-3 * np.minimum(np.minimum(u, v), np.minimum(1 - u, 1 - v)))
    X = prism._check_control_points(None)
    fs = np.concatenate([f] * 4)
    us = np.concatenate([u + h, u - h, u, u])
    vs = np.concatenate([v, v, v + h, v - h])
    _, nn = evaluate_chunked(prism, X, fs, us, vs, order=1)
    nu = (nn[:Q] - nn[Q:2 * Q]) / (2 * h[:, None])
    nv = (nn[2 * Q:3 * Q] - nn[3 * Q:]) / (2 * h[:, None])
    vals, _ = evaluate_chunked(prism, X, f, u, v, order=1)
    Pu, Pv = vals[:, 1], vals[:, 2]
    E, F, G = (Pu * Pu).sum(1), (Pu * Pv).sum(1), (Pv * Pv).sum(1)
    L, N = -(nu * Pu).sum(1), -(nv * Pv).sum(1)
    M = -0.5 * ((nu * Pv).sum(1) + (nv * Pu).sum(1))
    det = E * G - F * F
    K = (L * N - M * M) / det
    H = (E * N - 2 * F * M + G * L) / (2 * det)
    scale = 1 + np.abs(c.k1) + np.abs(c.k2)
    assert np.max(np.abs(K - c.gaussian) / scale ** 2) < 1e-5
    assert np.max(np.abs(H - c.mean) / scale) < 1e-5
    # principal directions: Weingarten, dn along d1 = -k1 d1
    assert np.max(np.abs((c.d1 * c.normal).sum(1))) < 1e-12
    np.testing.assert_allclose(np.cross(c.normal, c.d1), c.d2, atol=1e-12)
    # at the extraordinary vertices themselves: flagged, finite
    evc = ev_corners(prism.topology)
    pf, k = np.nonzero(evc)
    cu = np.array([0.0, 1.0, 1.0, 0.0])[k]
    cv = np.array([0.0, 0.0, 1.0, 1.0])[k]
    c0 = curvature(prism, pf, cu, cv)
    assert np.all(c0.at_vertex)
    for name in ("k1", "k2", "mean", "gaussian", "d1", "d2", "normal"):
        assert np.all(np.isfinite(getattr(c0, name))), name
    assert not np.any(c.at_vertex)


def test_curvature_under_jit(prism):
    import jax

    f = np.arange(4)
    u = np.full(4, 0.3)
    fn = jax.jit(lambda s, X: curvature(s, f, u, u, control_points=X).mean)
    X = prism.cage.vertices
    np.testing.assert_allclose(fn(prism, X), curvature(prism, f, u, u).mean, atol=1e-13)


# ---------------------------------------------------------------------------- tessellation

def test_tessellate_closed_watertight(prism, tmp_path):
    m = tessellate(prism, 4, curvature=True)
    assert m.is_watertight and m.is_winding_consistent and m.volume > 0
    a = m.vertex_attributes
    ref = prism.evaluate(a["ptex_face"], a["ptex_u"], a["ptex_v"], order=1)
    np.testing.assert_allclose(m.vertices, np.asarray(ref.position), atol=1e-15)
    assert np.all(np.isfinite(a["k1"])) and np.all(a["k1"] >= a["k2"])
    # every triangle's ptex face: 2 g^2 per face (g = 4 on quads, 2 on n-gon sub-faces), and a
    # corner strictly inside a ptex face (its only face) names the triangle's face
    tf = m.metadata["triangle_ptex_face"]
    g = np.where(prism.topology.face_sizes[prism.topology.ptex_face] == 4, 4, 2)
    np.testing.assert_array_equal(np.bincount(tf, minlength=prism.num_ptex), 2 * g ** 2)
    inner = (a["ptex_u"] > 0) & (a["ptex_u"] < 1) & (a["ptex_v"] > 0) & (a["ptex_v"] < 1)
    tri_inner = inner[m.faces]
    assert tri_inner.any(1).mean() > 0.8
    np.testing.assert_array_equal(a["ptex_face"][m.faces][tri_inner],
                                  np.broadcast_to(tf[:, None], m.faces.shape)[tri_inner])
    for ext in ("obj", "ply", "glb"):
        path = str(tmp_path / f"t.{ext}")
        export(m, path)
        import trimesh

        back = trimesh.load(path, force="mesh", process=False)
        assert len(back.faces) == len(m.faces)
        with pytest.raises(FileExistsError):
            export(m, path)
    with pytest.raises(ValueError, match="even"):
        tessellate(prism, 3)
    with pytest.raises(ValueError, match="rate"):
        tessellate(prism, 0)


def test_tessellate_open(open_surface):
    m = tessellate(open_surface, 3)
    assert not m.is_watertight and m.is_winding_consistent
    # every edge is shared by two triangles, or by one on the boundary (no cracks)
    _, counts = np.unique(m.edges_sorted, axis=0, return_counts=True)
    assert set(counts.tolist()) == {1, 2}
    topo = open_surface.topology
    boundary_cage_edges = int(np.sum(np.asarray(topo.corner_twin) < 0))
    assert np.sum(counts == 1) == 3 * boundary_cage_edges
    assert len(m.faces) == open_surface.num_ptex * 9 * 2


def _prism_with_uvs(seams):
    """The capped prism with UVs: shared by all faces at a vertex (no seams), or an island
    per face (every cage edge a seam)."""
    c = corpus.capped_prism()
    cage = ccjax.Cage(c.vertices, c.faces)
    fv = cage.face_vertices
    xy = cage.vertices[:, :2] * 0.4 + np.array([0.1, 0.2]) * cage.vertices[:, 2:]
    if not seams:
        return ccjax.Cage(cage.vertices, c.faces, uvs=xy, face_uvs=fv)
    face_of = np.repeat(np.arange(cage.num_faces), np.diff(cage.face_offsets))
    uvs = xy[fv] + np.stack([face_of, 0 * face_of], 1)
    return ccjax.Cage(cage.vertices, c.faces, uvs=uvs, face_uvs=np.arange(fv.size))


@pytest.fixture(scope="module")
def prism_uv_meshes():
    return {(seams, level): tessellate(ccjax.Surface(_prism_with_uvs(seams)), 2 ** level,
                                       uv_mode="all")
            for seams in (False, True) for level in (1, 2)}


@pytest.mark.parametrize("seams", [False, True])
@pytest.mark.parametrize("level", [1, 2])
def test_tessellate_carries_the_cage_uvs(prism, prism_uv_meshes, seams, level):
    """With uv_mode='all' the UVs at the tessellation are the cage's linear (bilinear)
    subdivision (the limit UVs are tests/test_facevarying.py's): at rate 2^L
    the UV vertices are ccjax.refine's level-L UVs and every triangle's UV corners are those
    of one refined face; the mesh itself stays welded (the UVs split only the UV indices)."""
    from scipy.spatial import cKDTree

    m = prism_uv_meshes[seams, level]
    plain = tessellate(prism, 2 ** level)
    np.testing.assert_array_equal(m.faces, plain.faces)          # still welded, same mesh
    np.testing.assert_array_equal(m.vertices, plain.vertices)
    uv, uv_faces, uv_vertex = (m.metadata[k] for k in ("uv", "uv_faces", "uv_vertex"))
    np.testing.assert_array_equal(uv_vertex[uv_faces], m.faces)  # corner by corner
    r = ccjax.refine(_prism_with_uvs(seams), level).cage
    assert len(uv) == len(r.uvs)
    d, idx = cKDTree(r.uvs).query(uv)
    assert d.max() < 1e-14
    assert len(np.unique(idx)) == len(uv)                        # one to one
    if not seams:
        assert len(uv) == len(m.vertices)
    else:
        assert len(uv) > len(m.vertices)
    corner_sets = [set(r.face_uvs[a:b].tolist())
                   for a, b in zip(r.face_offsets[:-1], r.face_offsets[1:])]
    for tri in idx[uv_faces]:
        assert any(set(tri.tolist()) <= cs for cs in corner_sets), tri


def test_tessellation_files(prism_uv_meshes, tmp_path):
    """PLY: float64 (or float32) positions, normals, s t split at the seams, named ptex
    attributes; OBJ: welded v, per-corner vt; GLB readable; bad properties refused."""
    import trimesh

    from ccjax._apps.tessellate import ply_bytes

    m = prism_uv_meshes[True, 1]
    src = m.metadata["uv_vertex"]
    from ccjax._apps.tessellate import split_at_uv_seams

    sp = split_at_uv_seams(m)  # the triangles keep their order and their ptex faces
    np.testing.assert_array_equal(np.asarray(sp.vertices)[sp.faces],
                                  np.asarray(m.vertices)[m.faces])
    np.testing.assert_array_equal(sp.metadata["triangle_ptex_face"],
                                  m.metadata["triangle_ptex_face"])
    export(m, str(tmp_path / "t.ply"))
    ply = read_ply(tmp_path / "t.ply")
    v = ply["vertex"]
    assert v["x"].dtype == np.float64
    np.testing.assert_array_equal(np.stack([v["x"], v["y"], v["z"]], 1), m.vertices[src])
    np.testing.assert_array_equal(np.stack([v["s"], v["t"]], 1), m.metadata["uv"])
    np.testing.assert_array_equal(v["ptex_u"], m.vertex_attributes["ptex_u"][src])
    np.testing.assert_array_equal(v["ptex_face"], m.vertex_attributes["ptex_face"][src])
    np.testing.assert_allclose(np.stack([v["nx"], v["ny"], v["nz"]], 1),
                               m.vertex_normals[src], atol=1e-15)
    np.testing.assert_array_equal(ply["face"]["vertex_indices"], m.metadata["uv_faces"])
    assert trimesh.load(str(tmp_path / "t.ply"), process=False).visual.uv.shape == (len(src), 2)
    export(m, str(tmp_path / "f.ply"), dtype="float32",
           colours=np.full((len(m.vertices), 4), 200, np.uint8))
    v32 = read_ply(tmp_path / "f.ply")["vertex"]
    assert v32["x"].dtype == np.float32 and np.all(v32["red"] == 200)
    export(m, str(tmp_path / "t.obj"))
    lines = (tmp_path / "t.obj").read_text().splitlines()
    vs = np.array([[float(x) for x in ln.split()[1:]] for ln in lines if ln.startswith("v ")])
    np.testing.assert_array_equal(vs, m.vertices)                # 17 digits: exact
    vts = np.array([[float(x) for x in ln.split()[1:]] for ln in lines if ln.startswith("vt ")])
    np.testing.assert_array_equal(vts, m.metadata["uv"])
    corners = np.array([[[int(i) - 1 for i in c.split("/")] for c in ln.split()[1:]]
                        for ln in lines if ln.startswith("f ")])
    np.testing.assert_array_equal(corners[:, :, 0], m.faces)
    np.testing.assert_array_equal(corners[:, :, 1], m.metadata["uv_faces"])
    export(m, str(tmp_path / "t.glb"))
    assert len(trimesh.load(str(tmp_path / "t.glb"), force="mesh", process=False).faces) == \
        len(m.faces)
    with pytest.raises(ValueError, match="3 values for 4 vertices"):
        ply_bytes(np.zeros((4, 3)), None, [("a", np.zeros(3))])
    with pytest.raises(ValueError, match="float64 or float32"):
        ply_bytes(np.zeros((4, 3)), None, dtype=np.int32)


# ---------------------------------------------------------------------------- baking

@pytest.fixture(scope="module")
def detail_pair(prism):
    r = ccjax.refine(prism.cage, 2)
    rng = np.random.default_rng(5)
    D = r.cage.with_vertices(r.cage.vertices + 0.02 * rng.standard_normal(r.cage.vertices.shape))
    return r, D


def test_bake_reapply_roundoff(prism, detail_pair, tmp_path):
    r, D = detail_pair
    res = 4
    b = bk.bake_displacement(prism, D, res)
    assert b.levels == 2 and b.tangent.shape == (prism.num_ptex, res, res, 3) and b.misses == 0
    dsurf = ccjax.Surface(D)
    face, u, v = bk._texel_queries(prism.num_ptex, res)
    assert u[1] == 0.5 / res and v[1] == 1.5 / res        # [p, i, j]: j along v
    ff, fu, fv, _, _ = r.map_ptex(face, u, v)
    X = dsurf._check_control_points(None)
    ref = evaluate_chunked(dsurf, X, ff, fu, fv, order=0)[0][:, 0].reshape(b.world.shape)
    for space, d in (("tangent", b.tangent), ("world", b.world)):
        got = bk.apply_displacement(prism, d, space=space)
        assert np.max(np.abs(got - ref)) < 1e-14, space
    path = str(tmp_path / "d.npz")
    b.save(path)
    with np.load(path, allow_pickle=False) as z:
        assert z["displacement"].shape == (prism.num_ptex, res, res, 3)
        assert str(z["format"]) == bk.FORMAT and "(i + 0.5) / res" in str(z["texel_centres"])
        assert "b = n x t" in str(z["tangent_frame"]) and int(z["res"]) == res
        np.testing.assert_array_equal(z["displacement_world"], b.world)
    png = str(tmp_path / "a.png")
    bk.write_atlas_png(png, b)
    head = open(png, "rb").read(32)
    assert head[:8] == b"\x89PNG\r\n\x1a\n" and head[12:16] == b"IHDR"


def test_bake_bad_input(prism, detail_pair):
    r, D = detail_pair
    with pytest.raises(ValueError, match="resolution"):
        bk.bake_displacement(prism, D, 0)
    with pytest.raises(ValueError, match="resolution"):
        bk.bake_displacement(prism, D, -3)
    fo = np.asarray(D.face_offsets)
    fv = np.asarray(D.face_vertices).copy()
    fv[fo[7]:fo[8]] = fv[fo[7]:fo[8]][::-1]         # one face reversed
    bad = ccjax.Cage.from_flat(D.vertices, fv, fo)
    with pytest.raises(ccjax.CageError, match="face 7"):
        bk.bake_displacement(prism, bad, 2)
    with pytest.raises(ccjax.CageError, match="does not match"):
        bk.bake_displacement(prism, ccjax.refine(prism.cage, 1).cage, 2, levels=2)
    with pytest.raises(ccjax.CageError, match="does not match"):
        c = corpus.cube()
        bk.bake_displacement(prism, ccjax.Cage(c.vertices, c.faces), 2)


def test_bake_to_mesh(prism):
    import trimesh

    pytest.importorskip("rtree")
    centre = prism.cage.vertices.mean(0)
    sphere = trimesh.creation.icosphere(subdivisions=3, radius=2.0)
    sphere.apply_translation(centre)
    b = bk.bake_to_mesh(prism, sphere, 3, max_distance=5.0)
    assert b.misses == 0
    hits = b.base_position + b.world
    _, dist, _ = trimesh.proximity.closest_point(sphere, hits.reshape(-1, 3))
    assert np.max(dist) < 1e-9
    assert np.all(b.tangent[..., 2] > 0)                  # the sphere is outside: along +n
    np.testing.assert_allclose(b.tangent[..., :2], 0.0)
    # half a sphere: the texels below it miss, and are reported
    keep = sphere.triangles_center[:, 2] > centre[2] + 0.3
    half = trimesh.Trimesh(sphere.vertices, sphere.faces[keep], process=False)
    b2 = bk.bake_to_mesh(prism, half, 3, max_distance=5.0)
    assert 0 < b2.misses < b2.hit.size
    assert np.all(b2.world[~b2.hit] == 0)
    with pytest.raises(ValueError, match="max_distance"):
        bk.bake_to_mesh(prism, sphere, 3, max_distance=-1.0)
    with pytest.raises(ValueError, match="resolution"):
        bk.bake_to_mesh(prism, sphere, 0)


# ---------------------------------------------------------------------------- projection

def test_project_against_brute_force(open_surface, monkeypatch):
    from ccjax import project
    from ccjax._apps import project as pj
    from ccjax._eval import batch

    sizes = []
    kernel = pj._local_kernel
    monkeypatch.setattr(pj, "_local_kernel", lambda d, X, f, *a: sizes.append(f.shape[0])
                        or kernel(d, X, f, *a))
    rng = np.random.default_rng(2)
    s = sc.stratified_samples(open_surface, 2, seed=9)
    pts = s.position + rng.uniform(-0.15, 0.15, (len(s), 1)) * s.normal
    pts[:10] = s.position[:10]                        # points on the surface: distance 0
    pr = project(open_surface, pts)
    assert len(sizes) > 2 and set(sizes) <= set(batch.LADDER)  # the Newton loop's few shapes
    dense = sc.stratified_samples(open_surface, 32, jitter=False)
    import scipy.spatial

    brute, _ = scipy.spatial.cKDTree(dense.position).query(pts)
    # dense samples bound the true distance d from above, and from below through their
    # spacing delta: brute <= sqrt(d^2 + delta^2)
    tree = scipy.spatial.cKDTree(dense.position)
    delta = np.max(tree.query(dense.position, k=2)[0][:, 1])
    assert np.all(pr.distance <= brute + 1e-12)
    assert np.all(brute <= np.sqrt(pr.distance ** 2 + delta ** 2) + 1e-12)
    assert np.all(pr.converged)
    assert np.max(pr.distance[:10]) < 1e-12          # hair roots lie on the limit surface
    ref = open_surface.evaluate(pr.face, pr.u, pr.v, order=0).position
    np.testing.assert_allclose(pr.position, np.asarray(ref), atol=1e-14)



def test_deprecated_surface_methods_forward(open_surface, prism):
    """Surface.project / curvature / tessellate / scatter still work for one release, warn,
    and give what the functions give."""
    s = sc.stratified_samples(open_surface, 2, seed=9)
    with pytest.warns(DeprecationWarning, match="ccjax.stratified_samples"):
        s2 = open_surface.scatter(per_face=2, seed=9)
    np.testing.assert_array_equal(s2.position, s.position)
    with pytest.warns(DeprecationWarning, match="ccjax.area_samples"):
        a2 = open_surface.scatter(count=50, seed=3)
    np.testing.assert_array_equal(a2.position, sc.area_samples(open_surface, 50, 3).position)
    with pytest.warns(DeprecationWarning, match=r"ccjax.project\(surface"):
        p2 = open_surface.project(s.position[:8])
    np.testing.assert_array_equal(p2.distance, ccjax.project(open_surface, s.position[:8]).distance)
    with pytest.warns(DeprecationWarning, match="ccjax.tessellate"):
        m2 = open_surface.tessellate(3)
    np.testing.assert_array_equal(m2.vertices, tessellate(open_surface, 3).vertices)
    f, u = np.arange(4), np.full(4, 0.3)
    with pytest.warns(DeprecationWarning, match="ccjax.curvature"):
        c2 = prism.curvature(f, u, u)
    np.testing.assert_array_equal(c2.mean, curvature(prism, f, u, u).mean)

# ---------------------------------------------------------------------------- CLI

def test_cli_apps(tmp_path, capsys):
    from ccjax._cli.entry import main
    import trimesh

    cage = tmp_path / "prism.obj"
    ccjax.write_obj(str(cage), ccjax.Surface(ccjax.Cage(corpus.capped_prism().vertices,
                                                        corpus.capped_prism().faces)).cage)
    out = tmp_path / "t.ply"
    assert main(["tessellate", str(cage), "-o", str(out), "--rate", "2"]) == 0
    assert trimesh.load(str(out), process=False).is_watertight
    assert main(["tessellate", str(cage), "-o", str(out), "--rate", "2"]) == 2   # exists
    assert main(["tessellate", str(cage), "-o", str(tmp_path / "t.stl")]) == 2
    sc_out = tmp_path / "s.npz"
    assert main(["scatter", str(cage), "--per-face", "2", "--seed", "1", "-o", str(sc_out)]) == 0
    with np.load(sc_out, allow_pickle=False) as z:
        roots = z["position"]
    assert roots.shape == (25 * 4, 3)
    assert main(["scatter", str(cage), "--per-face", "2", "--seed", "1", "-o",
                 str(tmp_path / "s.ply")]) == 0
    assert main(["scatter", str(cage), "--per-face", "2", "--seed", "1", "-o",
                 str(tmp_path / "s.txt")]) == 0
    from ccjax._mesh.points import read_points

    np.testing.assert_array_equal(read_points(str(tmp_path / "s.ply"))[0], roots)  # reads back
    sp = read_ply(tmp_path / "s.ply")["vertex"]
    st = np.loadtxt(tmp_path / "s.txt")
    np.testing.assert_array_equal(np.stack([sp["x"], sp["y"], sp["z"]], 1), roots)
    np.testing.assert_array_equal(sp["ptex_face"], st[:, 0])
    np.testing.assert_array_equal(np.stack([sp["ptex_u"], sp["ptex_v"]], 1), st[:, 1:3])
    np.testing.assert_array_equal(np.stack([sp["nx"], sp["ny"], sp["nz"]], 1), st[:, 6:9])
    assert main(["scatter", str(cage)]) == 2
    txt = tmp_path / "pts.txt"
    np.savetxt(txt, roots[:5] * 1.01)
    assert main(["project", str(cage), str(txt), "-o", str(tmp_path / "p.txt")]) == 0
    assert np.loadtxt(tmp_path / "p.txt").shape == (5, 7)
    assert main(["project", str(cage), str(txt), "-o", str(tmp_path / "p.ply")]) == 0
    pp = read_ply(tmp_path / "p.ply")["vertex"]
    pt = np.loadtxt(tmp_path / "p.txt")
    np.testing.assert_array_equal(np.stack([pp["ptex_face"], pp["ptex_u"], pp["ptex_v"],
                                            pp["distance"], pp["x"], pp["y"], pp["z"]], 1), pt)
    np.testing.assert_array_equal(np.stack([pp["point_x"], pp["point_y"], pp["point_z"]], 1),
                                  np.loadtxt(txt))
    assert set(pp["converged"].tolist()) <= {0, 1}
    # a triangle mesh: its vertices by default, --samples N points on its surface
    assert main(["project", str(cage), str(tmp_path / "t.ply"), "--samples", "7", "-o",
                 str(tmp_path / "q.txt")]) == 0
    assert np.loadtxt(tmp_path / "q.txt").shape == (7, 7)
    assert main(["project", str(cage), str(txt), "--samples", "0"]) == 2
    assert "--samples must be positive" in capsys.readouterr().err
    (tmp_path / "nan.txt").write_text("0 0 nan\n")
    assert main(["project", str(cage), str(tmp_path / "nan.txt")]) == 2
    assert "not finite" in capsys.readouterr().err
    (tmp_path / "empty.txt").write_text("# nothing\n")
    assert main(["project", str(cage), str(tmp_path / "empty.txt")]) == 2
    assert "empty" in capsys.readouterr().err
    detail = tmp_path / "detail.obj"
    r = ccjax.refine(ccjax.read_obj(str(cage)), 1)
    ccjax.write_obj(str(detail), r.cage.with_vertices(r.cage.vertices * 1.01))
    assert main(["bake", str(cage), str(detail), "--res", "2", "-o", str(tmp_path / "b.npz"),
                 "--png", str(tmp_path / "b.png")]) == 0
    assert bk.load_bake(str(tmp_path / "b.npz"))["displacement"].shape == (25, 2, 2, 3)
    assert main(["bake", str(cage), str(detail), "--res", "0", "-o", str(tmp_path / "c.npz")]) == 2
