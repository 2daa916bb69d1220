"""The oracle's pieces checked against each other (no ccjax here)."""

import numpy as np
import pytest

import corpus
import oracle as o

VALID = corpus.valid_cases()
IDS = [c.name for c in VALID]


def _euler(case):
    V = len({i for f in case.faces for i in f})
    return V - len(o.edge_list(case.faces)[0]) + len(case.faces)


def _check_manifold_oriented(faces):
    seen = set()
    for f in faces:
        for j in range(len(f)):
            e = (f[j], f[(j + 1) % len(f)])
            assert e[0] != e[1]
            assert e not in seen, f"half-edge {e} twice"
            seen.add(e)
    counts = o.edge_face_map(faces)
    assert all(len(v) in (1, 2) for v in counts.values())


# ------------------------------------------------------------------ the corpus itself

@pytest.mark.parametrize("case", VALID, ids=IDS)
def test_corpus_is_valid(case):
    _check_manifold_oriented(case.faces)
    bn = o.boundary_neighbours(case.num_vertices, case.faces)
    assert all(len(v) == 2 for v in bn.values())          # no bow-ties
    assert np.all(np.isfinite(case.vertices))
    if case.closed:
        assert not bn
    if "valence_hist" in case.meta:
        val = o.vertex_valences(case.num_vertices, case.faces)
        hist = {}
        for x in val:
            hist[x] = hist.get(x, 0) + 1
        assert hist == case.meta["valence_hist"]
    if "ptex" in case.meta:
        assert o.ptex_count(case.faces) == case.meta["ptex"]
    if case.planar:
        assert np.all(case.vertices[:, 2] == 0)
        for f in case.faces:                               # counter-clockwise seen from +z
            p = case.vertices[f, :2]
            area = 0.5 * np.sum(p[:, 0] * np.roll(p[:, 1], -1) - np.roll(p[:, 0], -1) * p[:, 1])
            assert area > 0, f
    for vid, (valence, boundary) in case.meta.get("ev", {}).items():
        assert o.vertex_valences(case.num_vertices, case.faces)[vid] == valence
        assert (vid in bn) == boundary


def test_closed_cages_outward():
    for case in VALID + [corpus.spot()]:
        if not case.closed:
            continue
        # signed volume (divergence theorem over fan triangles) is positive for outward faces
        X = case.vertices
        vol = 0.0
        for f in case.faces:
            for j in range(1, len(f) - 1):
                vol += np.dot(X[f[0]], np.cross(X[f[j]], X[f[j + 1]])) / 6
        assert vol > 0, case.name


# ------------------------------------------------------------------ one step

@pytest.mark.parametrize("case", VALID, ids=IDS)
def test_step_structure(case):
    X, F = o.catmull_clark(case.vertices, case.faces)
    nf, ne, nv = len(case.faces), len(o.edge_list(case.faces)[0]), case.num_vertices
    assert X.shape == (nf + ne + nv, 3)
    assert len(F) == sum(len(f) for f in case.faces)
    assert all(len(f) == 4 for f in F)
    _check_manifold_oriented(F)
    fine = corpus.CageCase("fine", X, F)
    assert _euler(fine) == _euler(case)
    # child j of face f starts at the vertex point of corner j and has the face point third
    k = 0
    for fi, f in enumerate(case.faces):
        for j in range(len(f)):
            assert F[k][0] == nf + ne + f[j] and F[k][2] == fi
            k += 1


def test_grid_refines_to_grid():
    g = corpus.grid(4, 3)
    X, F = o.catmull_clark(g.vertices, g.faces)
    assert np.all(X[:, 2] == 0)
    nf, ne = len(g.faces), len(o.edge_list(g.faces)[0])
    corners = set(g.meta["corners"])
    for i, x in enumerate(X):
        if i >= nf + ne and (i - nf - ne) in corners:
            continue
        # every point but the 4 corners is on the half-integer lattice
        assert np.allclose(x[:2] * 2, np.round(x[:2] * 2), atol=1e-15), (i, x)
    # face points are centroids, vertex points of non-corner vertices stay put
    assert np.allclose(X[:nf], [g.vertices[f].mean(axis=0) for f in g.faces], atol=1e-15)
    keep = [v for v in range(g.num_vertices) if v not in corners]
    assert np.allclose(X[nf + ne + np.array(keep)], g.vertices[keep], atol=1e-15)
    # no pinning: the corner (0, 0) moves to (1/8, 1/8): (prev + 6 v + next) / 8
    assert np.allclose(X[nf + ne + 0], [0.125, 0.125, 0.0], atol=1e-15)


@pytest.mark.parametrize("case", [c for c in VALID if c.planar], ids=lambda c: c.name)
def test_planar_stays_planar(case):
    X, F = o.catmull_clark_levels(case.vertices, case.faces, 2)
    assert np.all(X[:, 2] == 0)


@pytest.mark.parametrize("case", VALID[:8], ids=IDS[:8])
def test_matrix_rows_and_application(case):
    c = corpus.jittered(case, 0.1, seed=3)
    M = o.subdivision_matrix(c.num_vertices, c.faces)
    X, _ = o.catmull_clark(c.vertices, c.faces)
    np.testing.assert_allclose(M.sum(axis=1), 1.0, atol=1e-15)
    np.testing.assert_allclose(M @ c.vertices, X, atol=1e-14)


def test_affine_invariance():
    c = corpus.jittered(corpus.capped_prism(), 0.1, seed=1)
    A = np.array([[1.0, 0.3, -0.2], [0.1, 0.9, 0.4], [-0.5, 0.2, 1.3]])
    t = np.array([0.3, -2.0, 5.0])
    X1, _ = o.catmull_clark(c.vertices @ A.T + t, c.faces)
    X2, _ = o.catmull_clark(c.vertices, c.faces)
    np.testing.assert_allclose(X1, X2 @ A.T + t, atol=1e-13)


# ------------------------------------------------------------------ limit points

@pytest.mark.parametrize("case", VALID, ids=IDS)
def test_limit_points_invariant_under_refinement(case):
    """The limit mask is the dominant left eigenvector: a vertex point has the same limit point."""
    c = corpus.jittered(case, 0.1, seed=2)
    L0 = o.limit_points(c.vertices, c.faces)
    X, F = o.catmull_clark(c.vertices, c.faces)
    base = len(c.faces) + len(o.edge_list(c.faces)[0])
    L1 = o.limit_points(X, F)
    used = sorted({i for f in c.faces for i in f})
    np.testing.assert_allclose(L1[base + np.array(used)], L0[used], atol=1e-14)


def _freq0_rate(N):
    """Largest non-unit eigenvalue of the rotationally symmetric (v, e, f) block of an interior
    all-quad vertex of valence N, derived by hand from the rules: fp = (v + 2e + f)/4,
    ep = (v + e + 2 fp)/4, v' = (fp + e + (N - 2) v)/N."""
    fp = np.array([1 / 4, 1 / 2, 1 / 4])
    ep = (np.array([1, 1, 0]) + 2 * fp) / 4
    vp = (fp + np.array([N - 2, 1, 0])) / N
    lam = np.sort(np.abs(np.linalg.eigvals(np.array([vp, ep, fp]))))[::-1]
    assert abs(lam[0] - 1) < 1e-12
    return lam[1]


@pytest.mark.parametrize("case,vid,levels,rate", [
    (corpus.cube(), 0, 6, _freq0_rate(3)),
    (corpus.jittered(corpus.cube(), 0.1), 5, 6, _freq0_rate(3)),
    (corpus.jittered(corpus.interior_ev(5), 0.1), 0, 5, _freq0_rate(5)),
    (corpus.jittered(corpus.interior_ev(5), 0.1), 10, 5, 0.25),        # a regular interior vertex
    (corpus.jittered(corpus.boundary_fan(5), 0.1), 0, 5, 0.25),        # boundary: cubic B-spline
], ids=["cube", "cube_jit", "iev5_centre", "iev5_regular", "bfan5_centre"])
def test_vertex_points_converge_to_limit(case, vid, levels, rate):
    L = o.limit_points(case.vertices, case.faces)[vid]
    X, F, idx, errs = case.vertices, case.faces, vid, []
    for _ in range(levels):
        base = len(F) + len(o.edge_list(F)[0])
        X, F = o.catmull_clark(X, F)
        idx += base
        errs.append(np.linalg.norm(X[idx] - L))
    errs = np.array(errs)
    ratios = errs[1:] / errs[:-1]
    assert np.all(ratios < 0.5)
    np.testing.assert_allclose(ratios[-1], rate, rtol=2e-3)


def test_freq0_rates_known():
    assert _freq0_rate(4) == pytest.approx(0.25, abs=1e-14)
    assert _freq0_rate(3) == pytest.approx(1 / 6, abs=1e-14)


# ------------------------------------------------------------------ B-spline patches

def test_bspline_basis_partition_and_derivatives():
    t = np.linspace(0, 1, 11)
    np.testing.assert_allclose(o.bspline_basis(t).sum(-1), 1, atol=1e-15)
    for d in (1, 2, 3):
        np.testing.assert_allclose(o.bspline_basis(t, d).sum(-1), 0, atol=1e-14)
    h = 1e-6
    for d in (0, 1, 2):
        fd = (o.bspline_basis(t + h, d) - o.bspline_basis(t - h, d)) / (2 * h)
        np.testing.assert_allclose(o.bspline_basis(t, d + 1), fd, atol=1e-7)
    # values at the knots: 1/6, 2/3, 1/6, 0
    np.testing.assert_allclose(o.bspline_basis(0.0), [1 / 6, 2 / 3, 1 / 6, 0], atol=1e-15)


def test_bspline_patch_linear_precision_and_derivatives():
    P = np.array([[[j, i, 0.0] for j in range(4)] for i in range(4)])
    u, v = np.array([0.0, 0.3, 1.0]), np.array([0.5, 0.0, 1.0])
    np.testing.assert_allclose(o.bspline_patch(P, u, v), np.stack([u + 1, v + 1, 0 * u], -1), atol=1e-14)
    np.testing.assert_allclose(o.bspline_patch(P, u, v, du=1), [[1, 0, 0]] * 3, atol=1e-14)
    np.testing.assert_allclose(o.bspline_patch(P, u, v, dv=1), [[0, 1, 0]] * 3, atol=1e-14)
    rng = np.random.default_rng(0)
    Q = rng.normal(size=(4, 4, 3))
    u, v, h = rng.uniform(0.1, 0.9, 5), rng.uniform(0.1, 0.9, 5), 1e-5
    for du, dv in ((0, 0), (1, 0), (0, 1)):
        fdu = (o.bspline_patch(Q, u + h, v, du, dv) - o.bspline_patch(Q, u - h, v, du, dv)) / (2 * h)
        fdv = (o.bspline_patch(Q, u, v + h, du, dv) - o.bspline_patch(Q, u, v - h, du, dv)) / (2 * h)
        np.testing.assert_allclose(o.bspline_patch(Q, u, v, du + 1, dv), fdu, atol=1e-8)
        np.testing.assert_allclose(o.bspline_patch(Q, u, v, du, dv + 1), fdv, atol=1e-8)


def _regular_faces(X, F):
    out = {}
    for fi in range(len(F)):
        try:
            out[fi] = o.regular_patch_points(X, F, fi)
        except o.OracleError:
            pass
    return out


CORNERS = [(0.0, 0.0), (1.0, 0.0), (1.0, 1.0), (0.0, 1.0)]


@pytest.mark.parametrize("name,case,levels", [
    ("grid", corpus.jittered(corpus.grid(5, 4), 0.15, seed=4), 0),
    ("strip", corpus.jittered(corpus.grid(5, 1), 0.15, seed=5), 0),
    ("iev5", corpus.jittered(corpus.interior_ev(5), 0.1, seed=6), 1),
    ("bfan4", corpus.jittered(corpus.boundary_fan(4), 0.1, seed=7), 1),
    ("prism", corpus.jittered(corpus.capped_prism(), 0.1, seed=8), 2),
])
def test_patch_corners_are_limit_points(name, case, levels):
    X, F = o.catmull_clark_levels(case.vertices, case.faces, levels)
    L = o.limit_points(X, F)
    reg = _regular_faces(X, F)
    assert len(reg) > 0
    for fi, P in reg.items():
        # P[1][1] is the face's first vertex, P[1][2] its second, P[2][1] its last
        assert np.array_equal(P[1][1], X[F[fi][0]]) and np.array_equal(P[1][2], X[F[fi][1]])
        assert np.array_equal(P[2][2], X[F[fi][2]]) and np.array_equal(P[2][1], X[F[fi][3]])
        for k, (u, v) in enumerate(CORNERS):
            np.testing.assert_allclose(o.bspline_patch(P, u, v), L[F[fi][k]], atol=1e-14)


@pytest.mark.parametrize("name,case", [
    ("grid", corpus.jittered(corpus.grid(5, 4), 0.15, seed=9)),
    ("strip", corpus.jittered(corpus.grid(6, 1), 0.15, seed=10)),
    ("iev6", corpus.jittered(corpus.interior_ev(6, m=3), 0.1, seed=11)),
    ("bfan5", corpus.jittered(corpus.boundary_fan(5, m=3), 0.1, seed=12)),
    ("annulus", corpus.jittered(corpus.two_boundary_loops(), 0.1, seed=13)),
])
def test_patch_of_child_is_part_of_parent_patch(name, case):
    """One Catmull-Clark step of a regular patch (phantom boundary rows included) is B-spline
    knot insertion: child j evaluated at (s, t) = parent at child_ptex_to_parent(j, s, t)."""
    X0, F0 = case.vertices, case.faces
    X1, F1 = o.catmull_clark(X0, F0)
    reg0 = _regular_faces(X0, F0)
    assert reg0
    rng = np.random.default_rng(0)
    s, t = rng.uniform(0, 1, 7), rng.uniform(0, 1, 7)
    s, t = np.concatenate([s, [0, 1, 1, 0]]), np.concatenate([t, [0, 0, 1, 1]])
    checked = 0
    child0 = np.cumsum([0] + [len(f) for f in F0])
    for fi, P0 in reg0.items():
        for j in range(4):
            P1 = o.regular_patch_points(X1, F1, child0[fi] + j)   # must be regular too
            pu, pv = o.child_ptex_to_parent(j, s, t)
            np.testing.assert_allclose(o.bspline_patch(P1, s, t), o.bspline_patch(P0, pu, pv), atol=1e-13)
            checked += 1
    assert checked >= 4


def test_regular_patch_refuses_irregular():
    g = corpus.grid(3, 3)
    with pytest.raises(o.OracleError):
        o.regular_patch_points(g.vertices, g.faces, 0)      # valence-2 corner
    o.regular_patch_points(g.vertices, g.faces, 1)          # one boundary edge: fine
    o.regular_patch_points(g.vertices, g.faces, 4)          # interior: fine
    e = corpus.interior_ev(5, m=3)
    with pytest.raises(o.OracleError):
        o.regular_patch_points(e.vertices, e.faces, e.meta["centre_faces"][0])
    with pytest.raises(o.OracleError):
        o.regular_patch_points(*[corpus.capped_prism().vertices, corpus.capped_prism().faces], 1)


def test_regular_patch_grid_orientation():
    g = corpus.grid(5, 5)
    for fi in (7, 12, 13):                                   # interior faces
        P = o.regular_patch_points(g.vertices, g.faces, fi)
        x0, y0 = g.vertices[g.faces[fi][0], :2]
        for r in range(4):
            for c in range(4):
                np.testing.assert_array_equal(P[r][c][:2], [x0 + c - 1, y0 + r - 1])
    P = o.regular_patch_points(g.vertices, g.faces, 2)       # boundary edge y = 0: phantom row
    np.testing.assert_array_equal(P[0][:, 1], [-1, -1, -1, -1])


# ------------------------------------------------------------------ domain bookkeeping

@pytest.mark.parametrize("case", [corpus.capped_prism(), corpus.planar_irregular(), corpus.grid(2, 2)],
                         ids=lambda c: c.name)
@pytest.mark.parametrize("levels", [1, 2])
def test_face_domain_corners_tile(case, levels):
    ptex, dom = o.face_domain_corners(case.faces, levels)
    assert len(ptex) == sum(len(f) for f in case.faces) * 4 ** (levels - 1)
    area = np.zeros(o.ptex_count(case.faces))
    for p, D in zip(ptex, dom):
        e1, e2 = D[1] - D[0], D[3] - D[0]
        a = e1[0] * e2[1] - e1[1] * e2[0]
        assert a > 0                                         # orientation preserved
        area[p] += a
    np.testing.assert_allclose(area, 1.0, atol=1e-15)


@pytest.mark.parametrize("levels", [1, 2])
def test_face_domain_corners_match_geometry_on_planar_grid(levels):
    """On an affine (grid) cage subdivision of interior faces is bilinear in the domain: the
    fine vertex positions equal the coarse bilinear map of their domain corners."""
    g = corpus.grid(4, 4)
    X, F = o.catmull_clark_levels(g.vertices, g.faces, levels)
    ptex, dom = o.face_domain_corners(g.faces, levels)
    for k, (p, D) in enumerate(zip(ptex, dom)):
        if p not in (5, 6, 9, 10):                            # far from the moving corners
            continue
        C = g.vertices[g.faces[p]]
        np.testing.assert_allclose(X[F[k]], o.bilinear(C, D[:, 0], D[:, 1]), atol=1e-14)


# ------------------------------------------------------------------ Spot

SPOT = corpus.spot()


@pytest.mark.skipif(not corpus.SPOT_QUADS.exists(), reason="shared data folder missing")
def test_oracle_reproduces_spot_quadrangulated():
    from scipy.spatial import cKDTree
    X, F = o.catmull_clark_levels(SPOT.vertices, SPOT.faces, 2)
    Q, QF = corpus.read_obj(corpus.SPOT_QUADS)
    assert X.shape == Q.shape and len(F) == len(QF) == 4 * 732
    size = np.linalg.norm(X.max(0) - X.min(0))
    dist, match = cKDTree(X).query(Q)
    assert dist.max() < 1e-5 * size
    assert len(np.unique(match)) == len(Q)                  # a bijection
    canon = lambda f: min(tuple(f[i:] + f[:i]) for i in range(len(f)))   # noqa: E731
    assert {canon([int(match[i]) for i in f]) for f in QF} == {canon(list(f)) for f in F}
