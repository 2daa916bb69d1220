"""ccjax.refine against the independent oracle (tests/oracle.py) and Spot's published refinement."""

import numpy as np
import pytest
import scipy.sparse

import corpus
import oracle as o
from ccjax import Cage, refine

try:
    from ccjax import rotation_matrix
except ImportError:  # pragma: no cover
    rotation_matrix = None

SPOT = corpus.spot()
VALID = corpus.valid_cases() + [SPOT]
IDS = [c.name for c in VALID]


def _scale(case):
    return max(1.0, float(np.abs(case.vertices).max()))


def _faces_of(cage):
    fo, fv = cage.face_offsets, cage.face_vertices
    return [fv[a:b].tolist() for a, b in zip(fo[:-1], fo[1:])]


# ------------------------------------------------------------------ against the oracle

@pytest.mark.parametrize("case", VALID, ids=IDS)
def test_refine_equals_oracle(case):
    c = corpus.jittered(case, 0.05, seed=21) if case.name != "spot" else case
    r = refine(Cage(c.vertices, c.faces))
    X, F = o.catmull_clark(c.vertices, c.faces)
    assert r.levels == 1
    assert _faces_of(r.cage) == F
    assert r.cage.vertices.shape == X.shape
    np.testing.assert_allclose(r.cage.vertices, X, rtol=0, atol=1e-14 * _scale(c))


@pytest.mark.parametrize("case", VALID, ids=IDS)
def test_refine_two_levels_equals_oracle_and_refining_twice(case):
    cage = Cage(case.vertices, case.faces)
    r2 = refine(cage, levels=2)
    X, F = o.catmull_clark_levels(case.vertices, case.faces, 2)
    assert r2.levels == 2
    assert _faces_of(r2.cage) == F
    np.testing.assert_allclose(r2.cage.vertices, X, rtol=0, atol=1e-14 * _scale(case))
    twice = refine(refine(cage).cage)
    np.testing.assert_array_equal(twice.cage.face_vertices, r2.cage.face_vertices)
    np.testing.assert_array_equal(twice.cage.face_offsets, r2.cage.face_offsets)
    np.testing.assert_allclose(twice.cage.vertices, r2.cage.vertices, rtol=0, atol=1e-14 * _scale(case))


@pytest.mark.parametrize("case", VALID, ids=IDS)
def test_matrix(case):
    cage = Cage(case.vertices, case.faces)
    for levels in (1, 2):
        r = refine(cage, levels=levels)
        M = r.matrix
        assert scipy.sparse.issparse(M) and M.format == "csr"
        assert M.shape == (r.cage.num_vertices, cage.num_vertices)
        np.testing.assert_allclose(np.asarray(M.sum(axis=1)).ravel(), 1.0, atol=1e-14)
        np.testing.assert_allclose(M @ cage.vertices, r.cage.vertices, rtol=0, atol=1e-14 * _scale(case))
        if cage.num_vertices <= 80:
            want = o.subdivision_matrix(cage.num_vertices, case.faces, levels)
            np.testing.assert_allclose(M.toarray(), want, rtol=0, atol=1e-14)


def test_unused_vertex_keeps_position():
    case = corpus.cube_with_unused()
    r = refine(Cage(case.vertices, case.faces))
    base = 6 + 12
    np.testing.assert_array_equal(r.cage.vertices[base + 8], case.vertices[8])
    np.testing.assert_array_equal(r.cage.vertices[base + 9], case.vertices[9])


def test_levels_zero_is_identity():
    case = corpus.capped_prism()
    cage = Cage(case.vertices, case.faces)
    r = refine(cage, levels=0)
    np.testing.assert_array_equal(r.cage.vertices, cage.vertices)
    np.testing.assert_array_equal(r.cage.face_vertices, cage.face_vertices)
    np.testing.assert_allclose(r.matrix.toarray(), np.eye(cage.num_vertices))


@pytest.mark.parametrize("case", [c for c in VALID if c.planar], ids=lambda c: c.name)
def test_planar_stays_planar(case):
    r = refine(Cage(case.vertices, case.faces), levels=2)
    assert np.abs(r.cage.vertices[:, 2]).max() <= 1e-15


def test_planar_at_height_stays_at_height():
    g = corpus.grid(3, 3, z=0.7)
    r = refine(Cage(g.vertices, g.faces), levels=2)
    np.testing.assert_allclose(r.cage.vertices[:, 2], 0.7, rtol=0, atol=1e-15)


# ------------------------------------------------------------------ Spot

@pytest.mark.skipif(not corpus.SPOT_QUADS.exists(), reason="shared data folder missing")
def test_spot_twice_matches_quadrangulated():
    from scipy.spatial import cKDTree
    r = refine(Cage(SPOT.vertices, SPOT.faces), levels=2)
    Q, QF = corpus.read_obj(corpus.SPOT_QUADS)
    X = r.cage.vertices
    assert X.shape == Q.shape
    n1 = 160 * 4 + 4 * 3 + 16 * 5
    assert r.cage.num_faces == len(QF) == 4 * n1
    size = np.linalg.norm(X.max(0) - X.min(0))
    dist, match = cKDTree(X).query(Q)
    assert dist.max() < 1e-5 * size
    assert len(np.unique(match)) == len(Q)
    canon = lambda f: min(tuple(f[i:] + f[:i]) for i in range(len(f)))   # noqa: E731
    assert {canon([int(match[i]) for i in f]) for f in QF} == {canon(f) for f in _faces_of(r.cage)}


# ------------------------------------------------------------------ map_ptex

def _map(r, p, u, v):
    out = r.map_ptex(p, u, v)
    assert len(out) in (4, 5)
    return out


def _points(num_ptex, rng, k=6):
    """Random (ptex, u, v) plus every corner, edge midpoint and centre of every ptex face."""
    special = [(0, 0), (1, 0), (1, 1), (0, 1), (0.5, 0), (1, 0.5), (0.5, 1), (0, 0.5), (0.5, 0.5)]
    p = np.repeat(np.arange(num_ptex), k + len(special))
    uv = np.concatenate([np.concatenate([rng.uniform(0, 1, (k, 2)), special]) for _ in range(num_ptex)])
    return p, uv[:, 0], uv[:, 1]


MAP_CASES = [corpus.grid(3, 2), corpus.capped_prism(), corpus.planar_irregular(), corpus.tri_pent_mix(),
             corpus.boundary_fan(4)] + ([SPOT] if SPOT is not None else [])


@pytest.mark.parametrize("levels", [1, 2, 3])
@pytest.mark.parametrize("case", MAP_CASES, ids=lambda c: c.name)
def test_map_ptex_lands_in_the_right_child(case, levels):
    """The fine face's corners, placed in the coarse ptex domain by the oracle's child rule,
    interpolate (fu, fv) bilinearly back to (u, v); the frame change matches the domain."""
    r = refine(Cage(case.vertices, case.faces), levels=levels)
    rng = np.random.default_rng(levels)
    p, u, v = _points(o.ptex_count(case.faces), rng)
    out = _map(r, p, u, v)
    ff, fu, fv, rot = (np.asarray(x) for x in out[:4])
    assert ff.shape == fu.shape == fv.shape == rot.shape == p.shape
    assert np.all((fu >= 0) & (fu <= 1) & (fv >= 0) & (fv <= 1))
    assert np.all((rot >= 0) & (rot <= 3))
    ptex, dom = o.face_domain_corners(case.faces, levels)
    np.testing.assert_array_equal(ptex[ff], p)                 # a descendant of the ptex face
    back = o.bilinear(dom[ff], fu, fv)
    np.testing.assert_allclose(back, np.stack([u, v], -1), rtol=0, atol=1e-14)
    # frame: d(u, v)/d(fu, fv) has columns D1 - D0 and D3 - D0; its inverse = scale * Rot(rot)
    J = np.stack([dom[ff, 1] - dom[ff, 0], dom[ff, 3] - dom[ff, 0]], axis=-1)
    Jinv = np.linalg.inv(J)
    if len(out) == 5:
        np.testing.assert_allclose(np.abs(np.linalg.det(Jinv)), np.asarray(out[4]) ** 2, rtol=1e-14)
        if rotation_matrix is not None:
            np.testing.assert_allclose(Jinv, np.asarray(out[4])[:, None, None] * rotation_matrix(rot),
                                       rtol=0, atol=1e-12)
    # rotation r: the fine u axis is the coarse u axis turned counter-clockwise by r quarter
    # turns (+u, +v, -u, -v for r = 0, 1, 2, 3)
    unit = J[:, :, 0] / np.linalg.norm(J[:, :, 0], axis=-1, keepdims=True)
    want = np.array([[1, 0], [0, 1], [-1, 0], [0, -1]])[rot]
    np.testing.assert_allclose(unit, want, atol=1e-14)


@pytest.mark.parametrize("case", MAP_CASES, ids=lambda c: c.name)
def test_map_ptex_corners_and_centres(case):
    t_faces = case.faces
    r = refine(Cage(case.vertices, case.faces), levels=1)
    F = _faces_of(r.cage)
    nf, ne = len(t_faces), len(o.edge_list(t_faces)[0])
    pid, offs = 0, np.cumsum([0] + [len(f) for f in t_faces])
    for f, face in enumerate(t_faces):
        n = len(face)
        if n == 4:
            for j, (u, v) in enumerate([(0, 0), (1, 0), (1, 1), (0, 1)]):
                ff, fu, fv, rot = (np.asarray(x) for x in _map(r, [pid], [u], [v])[:4])
                # corner j -> the child whose first vertex is the vertex point of corner j, at (0, 0)
                assert ff[0] == offs[f] + j
                assert F[ff[0]][0] == nf + ne + face[j]
                assert (fu[0], fv[0]) == (0.0, 0.0)
                assert rot[0] == j
            ff, fu, fv, _ = (np.asarray(x) for x in _map(r, [pid], [0.5], [0.5])[:4])
            assert F[ff[0]][2] == f and (fu[0], fv[0]) == (1.0, 1.0)   # the centre: the face point
            pid += 1
        else:
            for j in range(n):
                for (u, v) in [(0, 0), (1, 1), (0.3, 0.8)]:
                    ff, fu, fv, rot = (np.asarray(x) for x in _map(r, [pid], [u], [v])[:4])
                    # sub-face j is child j with the same (u, v)
                    assert ff[0] == offs[f] + j and rot[0] == 0
                    assert (fu[0], fv[0]) == (u, v)
                assert F[offs[f] + j][2] == f and F[offs[f] + j][0] == nf + ne + face[j]
                pid += 1


@pytest.mark.parametrize("case", MAP_CASES, ids=lambda c: c.name)
def test_map_ptex_two_levels_equals_mapping_twice(case):
    cage = Cage(case.vertices, case.faces)
    r1 = refine(cage)
    r11 = refine(r1.cage)
    r2 = refine(cage, levels=2)
    rng = np.random.default_rng(5)
    n = o.ptex_count(case.faces)
    p = np.repeat(np.arange(n), 5)
    u, v = rng.uniform(0.01, 0.99, p.size), rng.uniform(0.01, 0.99, p.size)
    a = _map(r1, p, u, v)
    b = _map(r11, *a[:3])
    c = _map(r2, p, u, v)
    np.testing.assert_array_equal(np.asarray(b[0]), np.asarray(c[0]))
    np.testing.assert_allclose(np.asarray(b[1]), np.asarray(c[1]), atol=1e-14)
    np.testing.assert_allclose(np.asarray(b[2]), np.asarray(c[2]), atol=1e-14)
    np.testing.assert_array_equal((np.asarray(a[3]) + np.asarray(b[3])) % 4, np.asarray(c[3]))


def test_map_ptex_regular_patch_positions_agree():
    """On a regular region the limit surface is a B-spline patch at both levels: the coarse
    patch at (u, v) equals the fine patch at map_ptex(u, v)."""
    case = corpus.jittered(corpus.grid(6, 5), 0.15, seed=33)
    cage = Cage(case.vertices, case.faces)
    rng = np.random.default_rng(1)
    for levels in (1, 2):
        r = refine(cage, levels=levels)
        Xf, Ff = r.cage.vertices, _faces_of(r.cage)
        for p in (7, 8, 14, 15, 20):                           # interior faces
            P0 = o.regular_patch_points(case.vertices, case.faces, p)
            u, v = rng.uniform(0, 1, 6), rng.uniform(0, 1, 6)
            ff, fu, fv, _ = (np.asarray(x) for x in _map(r, np.full(6, p), u, v)[:4])
            for k in range(6):
                P1 = o.regular_patch_points(Xf, Ff, int(ff[k]))
                np.testing.assert_allclose(o.bspline_patch(P1, fu[k], fv[k]),
                                           o.bspline_patch(P0, u[k], v[k]), atol=1e-13)
