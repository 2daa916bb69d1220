"""Walking correspondences across ptex edges, n-gon sub-faces and open boundaries (issue 6)."""

import numpy as np
import pytest

import ccjax
from ccjax._apps.project import _positions
from ccjax._mesh.walk import cross_edge, on_boundary, ts_to_uv, walk, walk_tables

import jax.numpy as jnp


@pytest.fixture(scope="module")
def spot():
    from ccjax import builtin_cage

    cage = ccjax.read_obj(builtin_cage("spot"))
    return ccjax.Surface(cage)


@pytest.fixture(scope="module")
def open_cage():
    """A 4x3 grid with one corner quad removed: corners (valence 2), a boundary EV (valence 4)."""
    n, m = 4, 3
    vid = lambda i, j: j * (n + 1) + i  # noqa: E731
    rng = np.random.default_rng(3)
    v = np.array([[i, j, 0.3 * np.sin(i + 2 * j)] for j in range(m + 1) for i in range(n + 1)], float)
    v += 0.05 * rng.normal(size=v.shape)
    f = [[vid(i, j), vid(i + 1, j), vid(i + 1, j + 1), vid(i, j + 1)]
         for j in range(m) for i in range(n) if (i, j) != (n - 1, m - 1)]
    used = sorted({x for q in f for x in q})
    remap = {o: k for k, o in enumerate(used)}
    cage = ccjax.Cage(v[used], [[remap[x] for x in q] for q in f])
    topo = ccjax.analyse(cage)
    assert 2 in topo.vertex_valence[topo.vertex_boundary]
    assert 4 in topo.vertex_valence[topo.vertex_boundary]
    return ccjax.Surface(cage)


def _pos(s, f, u, v):
    return _positions(s, jnp.asarray(s.cage.vertices), np.asarray(f), np.asarray(u), np.asarray(v))


@pytest.mark.parametrize("which", ["spot", "open_cage"])
def test_edge_crossings_are_continuous(which, request):
    s = request.getfixturevalue(which)
    T = walk_tables(s.topology)
    P = s.num_ptex
    rng = np.random.default_rng(0)
    p = np.repeat(np.arange(P), 4)
    e = np.tile(np.arange(4), P)
    t = rng.random(p.size)
    q, eq, tq, sq, scale, ok = cross_edge(T, p, e, t)
    assert np.array_equal(~ok, T.boundary[p, e])
    u0, v0 = ts_to_uv(e, t, 0 * t)
    u1, v1 = ts_to_uv(eq, tq, 0 * t)
    a, b = _pos(s, p[ok], u0[ok], v0[ok]), _pos(s, q[ok], u1[ok], v1[ok])
    diag = np.linalg.norm(np.ptp(s.cage.vertices, axis=0))
    assert np.abs(a - b).max() <= 1e-12 * diag
    # crossing back returns to the same edge point
    q2, e2, t2, _, s2, _ = cross_edge(T, q[ok], eq[ok], tq[ok])
    assert np.array_equal(q2, p[ok]) and np.array_equal(e2, e[ok])
    assert np.abs(t2 - t[ok]).max() < 1e-14
    assert np.allclose(scale[ok] * s2, 1.0)


def test_ngon_subfaces_meet_inside_their_face(spot):
    T = walk_tables(spot.topology)
    topo = spot.topology
    ng = np.flatnonzero(topo.face_sizes[topo.ptex_face] != 4)
    assert ng.size
    t = np.linspace(0, 1, 7)
    for p in ng[:12]:
        j = topo.ptex_subface[p]
        n = topo.face_sizes[topo.ptex_face[p]]
        nxt = topo.ptex_offsets[topo.ptex_face[p]] + (j + 1) % n
        # P_j(1, t) = P_(j+1)(t, 1)
        a = _pos(spot, np.full(t.size, p), np.ones_like(t), t)
        b = _pos(spot, np.full(t.size, nxt), t, np.ones_like(t))
        assert np.abs(a - b).max() < 1e-12
        q, e, tt, *_ = cross_edge(T, np.full(t.size, p), np.ones(t.size, int), t)
        assert np.all(q == nxt) and np.all(e == 2)


@pytest.mark.parametrize("which", ["spot", "open_cage"])
def test_walk_is_continuous_along_paths(which, request):
    """Many small steps in random directions: every step moves the point continuously
    (|dP| <= |dP/d(u,v)| |step| within a small factor), and never off the surface."""
    s = request.getfixturevalue(which)
    T = walk_tables(s.topology)
    rng = np.random.default_rng(1)
    M = 300
    f = rng.integers(0, s.num_ptex, M)
    u, v = rng.random(M), rng.random(M)
    ang = rng.uniform(0, 2 * np.pi, M)
    h = 0.05
    X = jnp.asarray(s.cage.vertices)
    from ccjax._apps.project import _Local

    loc = _Local(s, X, f, u, v, np.zeros((M, 3)))
    crossed = 0
    for _ in range(40):
        w = walk(T, f, u, v, h * np.cos(ang), h * np.sin(ang))
        new = _Local(s, X, w.face, w.u, w.v, np.zeros((M, 3)))
        speed = np.maximum(np.linalg.norm(loc.tu, axis=1), np.linalg.norm(loc.tv, axis=1))
        speed2 = np.maximum(np.linalg.norm(new.tu, axis=1), np.linalg.norm(new.tv, axis=1))
        jump = np.linalg.norm(new.pos - loc.pos, axis=1)
        # a quad -> sub-face crossing doubles the parameter speed, so allow a factor
        assert np.all(jump <= 3.0 * h * np.maximum(speed, speed2) + 1e-12)
        assert np.all((w.u >= 0) & (w.u <= 1) & (w.v >= 0) & (w.v <= 1))
        crossed += int(np.sum(w.crossings))
        f, u, v, loc = w.face, w.u, w.v, new
    assert crossed > 100


def test_walk_round_trip_and_split_steps(spot):
    T = walk_tables(spot.topology)
    rng = np.random.default_rng(2)
    M = 500
    f = rng.integers(0, spot.num_ptex, M)
    u, v = rng.uniform(0.2, 0.8, M), rng.uniform(0.2, 0.8, M)
    du, dv = rng.uniform(-0.6, 0.6, M), rng.uniform(-0.6, 0.6, M)
    w = walk(T, f, u, v, du, dv)
    # walking back along the same segment (in the new frame: the reverse direction of the
    # last piece) is the same as stepping by -d in the start frame when no corner is hit:
    # check positions instead of ids, with a split step d = d/2 + d/2 along straight edges
    a = walk(T, f, u, v, du / 2, dv / 2)
    pa = _pos(spot, a.face, a.u, a.v)
    pw = _pos(spot, w.face, w.u, w.v)
    p0 = _pos(spot, f, u, v)
    one = (w.crossings <= 1) & (a.crossings == 0)
    # no crossing in the first half: the second half starts in the same face and frame
    b = walk(T, a.face[one], a.u[one], a.v[one], du[one] / 2, dv[one] / 2)
    pb = _pos(spot, b.face, b.u, b.v)
    assert np.abs(pb - pw[one]).max() < 1e-12
    assert np.all(np.isfinite(pa)) and np.all(np.isfinite(p0))


def test_boundary_stops_the_walk(open_cage):
    """Walking off an open boundary leaves the point on the boundary curve (clamped)."""
    s = open_cage
    T = walk_tables(s.topology)
    bp, be = np.nonzero(T.boundary)
    rng = np.random.default_rng(4)
    t = rng.uniform(0.1, 0.9, bp.size)
    # start inside near the boundary edge, step straight out by 0.7
    u, v = ts_to_uv(be, t, np.full(t.size, 0.2))
    # outward direction: -s, i.e. (du, dv) = -R_e^T (0, 1)
    out = np.array([[0, -1], [1, 0], [0, 1], [-1, 0]], float)[be]
    w = walk(T, bp, u, v, 0.7 * out[:, 0], 0.7 * out[:, 1])
    assert np.all(w.hit_boundary)
    onb = on_boundary(T, w.face, w.u, w.v)
    assert np.all(onb.any(axis=1))
    # the point is where the boundary crossing was: same face, t unchanged
    assert np.all(w.face == bp)
    pos = _pos(s, w.face, w.u, w.v)
    edge_pt = _pos(s, bp, *ts_to_uv(be, t, 0 * t))
    assert np.abs(pos - edge_pt).max() < 1e-12
    # a slanted step slides along the boundary and stays on it
    w2 = walk(T, bp, u, v, 0.7 * out[:, 0] + 0.3 * out[:, 1], 0.7 * out[:, 1] - 0.3 * out[:, 0])
    assert np.all(on_boundary(T, w2.face, w2.u, w2.v).any(axis=1))
