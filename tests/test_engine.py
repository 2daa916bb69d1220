"""The evaluation engine (ccjax._eval): against the per-query eigen kernel (``_eval.eigenbasis``,
an independent formulation of the same tables: K-wide eigen expansion per query, no grids),
deep queries inside the graph, the overflow branch, no retracing across Surfaces of one
topology, autodiff through the engine, high valence without padding."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import ccjax
import corpus
from ccjax._eval import engine as E, kernel as _k
from ccjax._eval.plan_rows import EIGEN
from ccjax._eval.eigenbasis import evaluate_kernel

CASES = ("cube", "iev5", "bfan2", "bfan5", "pentagon_flower", "planar_irregular")
Q = 1024  # one compiled shape per case and order


def _queries(surf, seed=0):
    """Random queries, a third at distances 1e-300 .. 2^-11 from the (0, 0) corner (where the
    eigen leaves of quads sit), exact corners (0, 0) / (1, 1), leaf and ptex edges."""
    rng = np.random.default_rng(seed)
    f = rng.integers(0, surf.num_ptex, Q)
    u, v = rng.random(Q), rng.random(Q)
    n = Q // 3
    d = 2.0 ** -rng.uniform(11, 997, n)
    u[:n], v[:n] = d * rng.random(n), d
    u[n:n + 40], v[n:n + 40] = 0.0, 0.0
    u[n + 40:n + 80], v[n + 40:n + 80] = 1.0, 1.0
    u[n + 80:n + 120] = 0.5  # a leaf boundary at depth 1
    v[n + 120:n + 160] = 0.0  # a ptex edge
    u[n + 160:n + 200] = 2.0 ** -12  # exactly level 13
    return f, u, v


def _rel(a, b):
    """Error per output row, relative to that row's largest magnitude over the batch."""
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    scale = np.maximum(np.abs(b).max(axis=(0, 2)), 1e-300)
    return np.abs(a - b).max(axis=(0, 2)) / scale


@pytest.mark.parametrize("name", CASES)
def test_engine_matches_per_query_kernel(name):
    s = corpus.surface(name)
    f, u, v = _queries(s)
    X = jnp.asarray(s.cage.vertices)
    for order in (0, 1, 2):
        a, na = E.evaluate_jit(s._engine, X, f, u, v, order=order)
        b, nb = jax.jit(evaluate_kernel, static_argnames="order")(
            s.eigen_layout, X, jnp.asarray(f, jnp.int32), jnp.asarray(u), jnp.asarray(v), order=order)
        err = _rel(a, b)
        # positions and first derivatives to round-off; second derivatives too, except near
        # valence-2 corners, where they grow without bound and both formulations lose digits
        assert err[0] < 1e-14, (order, err)
        if order >= 1:
            assert np.all(err[1:3] < 1e-13), (order, err)
        if order == 2 and name != "bfan2":
            assert np.all(err[3:] < 1e-12), (order, err)
        assert np.all(np.isfinite(np.asarray(a)))
        if order >= 1:
            na = np.asarray(na)
            assert np.allclose(np.linalg.norm(na, axis=1), 1.0, atol=1e-12)


@pytest.mark.parametrize("name", ("iev5", "bfan5"))
def test_float32_matches_float64(name):
    s = corpus.surface(name)
    f, u, v = _queries(s, seed=1)
    keep = np.maximum(u, v) > 2.0 ** -50  # float32 has its own 'at the vertex' below 2^-59
    f, u, v = f[keep], u[keep], v[keep]
    X = np.asarray(s.cage.vertices)
    a, _ = E.evaluate_jit(s._engine, jnp.asarray(X, jnp.float32), f, u, v, order=1)
    b, _ = E.evaluate_jit(s._engine, jnp.asarray(X), f, u, v, order=1)
    assert a.dtype == jnp.float32
    assert np.all(_rel(a, b) < 2e-5)


def _weights_match_values(s, f, u, v):
    X = jnp.asarray(s.cage.vertices)
    idx, w = jax.jit(E.query_weights, static_argnames=("order", "dtype"))(
        s._engine, f, u, v, order=2, dtype=jnp.float64)
    vals = jnp.einsum("qks,qsc->qkc", w, E.points(s._engine, X)[idx])
    ref, _ = E.evaluate_jit(s._engine, X, f, u, v, order=2)
    assert np.all(_rel(vals, ref) < 1e-12)


def test_query_weights_reproduce_values():
    s = corpus.surface("bfan5")
    _weights_match_values(s, *_queries(s, seed=2))
    # more queries in eigen leaves than the eigen pass's compaction buffer holds (bfan5
    # refined twice: eigen leaves are 4 % of its area): its chunked branch, the same weights
    r = ccjax.Surface(ccjax.refine(s.cage, 2).cage)
    rng = np.random.default_rng(5)
    f, u, v = rng.integers(0, r.num_ptex, 40 * Q), rng.random(40 * Q), rng.random(40 * Q)
    kind = np.asarray(_k.frame(r._engine.cell_f, r._engine.cell_i, jnp.asarray(f, jnp.int32),
                               jnp.asarray(u), jnp.asarray(v), r._engine.grid)[0])
    f, u, v = (a[kind == EIGEN][:Q] for a in (f, u, v))
    assert f.size == Q > E.deep_buffer(Q, 16, r._engine.eigen_share)
    _weights_match_values(r, f, u, v)


def test_deep_buffer_overflow_same_numbers():
    """More deep queries than the buffer holds: the chunked exact branch gives the same numbers
    as the buffered branch (each query deep, evaluated a few at a time)."""
    s = corpus.surface("iev5")
    n = 512
    assert n > E.deep_buffer(n)  # more than one chunk: the all-chunks compaction
    rng = np.random.default_rng(3)
    d = 2.0 ** -rng.uniform(13, 400, n)
    f = np.zeros(n, np.int64)  # ptex 0 of iev5 has its EV at (0, 0)
    u, v = d * rng.random(n), d
    X = jnp.asarray(s.cage.vertices)
    many, _ = E.evaluate_jit(s._engine, X, f, u, v, order=2)
    few = np.concatenate([np.asarray(E.evaluate_jit(s._engine, X, f[i:i + 32], u[i:i + 32],
                                                    v[i:i + 32], order=2)[0])
                          for i in range(0, n, 32)])
    ref, _ = jax.jit(evaluate_kernel, static_argnames="order")(
        s.eigen_layout, X, jnp.asarray(f, jnp.int32), jnp.asarray(u), jnp.asarray(v), order=2)
    assert np.array_equal(np.asarray(many), few) or np.all(_rel(many, few) < 1e-15)
    assert np.all(_rel(many, ref)[:3] < 1e-13)


def test_two_surfaces_of_one_topology_share_one_executable():
    c = corpus.to_cage(corpus.case("iev5"))
    s1 = ccjax.Surface(c)
    s2 = ccjax.Surface(c.with_vertices(np.asarray(c.vertices) * 2.0 + 1.0))
    traces = []

    @jax.jit
    def f(surface, face, u, v):
        traces.append(1)
        return surface.evaluate(face, u, v, order=1).position

    q = (jnp.array([0, 1, 2]), jnp.array([0.3, 0.0, 1.0]), jnp.array([0.6, 0.0, 1.0]))
    p1 = f(s1, *q)
    p2 = f(s2, *q)
    assert len(traces) == 1
    # the second surface's vertices (a pytree leaf), not the first's
    np.testing.assert_allclose(np.asarray(p2), 2.0 * np.asarray(p1) + 1.0, rtol=1e-14, atol=1e-14)
    assert s1._static == s2._static and hash(s1._static) == hash(s2._static)
    other = ccjax.Surface(corpus.to_cage(corpus.case("iev6")))
    assert other._static != s1._static


def _loss(X, surf, f, u, v):
    vals, _ = E.evaluate(surf._engine, X, f, u, v, order=1)
    return jnp.sum(vals * vals)


def test_gradients_finite_and_match_finite_differences():
    s = corpus.surface("bfan5")
    f, u, v = _queries(s, seed=4)
    X = jnp.asarray(s.cage.vertices)
    g = jax.jit(jax.grad(_loss))(X, s, f, u, v)
    assert np.all(np.isfinite(np.asarray(g)))
    rng = np.random.default_rng(5)
    dX = jnp.asarray(rng.standard_normal(X.shape))
    h = 1e-6
    fd = (_loss(X + h * dX, s, f, u, v) - _loss(X - h * dX, s, f, u, v)) / (2 * h)
    assert abs(float(jnp.sum(g * dX)) - float(fd)) <= 1e-6 * max(1.0, abs(float(fd)))
    # jacfwd agrees with grad
    sel = np.r_[0:8, Q // 3:Q // 3 + 8, Q - 8:Q]  # deep, at the vertex, random
    jf = jax.jacfwd(_loss)(X, s, f[sel], u[sel], v[sel])
    jr = jax.grad(_loss)(X, s, f[sel], u[sel], v[sel])
    np.testing.assert_allclose(np.asarray(jf), np.asarray(jr), rtol=1e-10, atol=1e-12)


def test_grad_wrt_uv_is_next_derivative_order():
    s = corpus.surface("iev5")
    rng = np.random.default_rng(6)
    f = rng.integers(0, s.num_ptex, 64)
    u, v = rng.random(64), rng.random(64)
    u[:8] = v[:8] = 0.0  # at the vertex: finite (zero) gradients
    X = jnp.asarray(s.cage.vertices)

    def pos(u, v):
        return jnp.sum(E.evaluate(s._engine, X, f, u, v, order=0)[0][:, 0, :], axis=-1)

    gu, gv = jax.grad(lambda u, v: jnp.sum(pos(u, v)), argnums=(0, 1))(jnp.asarray(u), jnp.asarray(v))
    vals, _ = E.evaluate_jit(s._engine, X, f, u, v, order=1)
    np.testing.assert_allclose(np.asarray(gu), np.asarray(vals[:, 1].sum(-1)), rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(np.asarray(gv), np.asarray(vals[:, 2].sum(-1)), rtol=1e-12, atol=1e-12)
    assert np.all(np.isfinite(np.asarray(gu))) and np.all(np.isfinite(np.asarray(gv)))


def test_vmap_over_control_points():
    s = corpus.surface("bfan2")
    f, u, v = _queries(s, seed=7)
    X = jnp.asarray(s.cage.vertices)
    Xs = jnp.stack([X, 2.0 * X, X + 1.0])
    out = jax.vmap(lambda Y: E.evaluate(s._engine, Y, f, u, v, order=1)[0])(Xs)
    for i in range(3):
        ref, _ = E.evaluate_jit(s._engine, Xs[i], f, u, v, order=1)
        assert np.all(_rel(out[i], ref) < 1e-15)


def test_high_valence_tables_are_not_padded():
    """A cage with one interior vertex of valence 60 (beyond the shipped tables, generated
    on the fly) next to valence-3 and -5 ones: each configuration keeps its own K."""
    c = corpus.to_cage(corpus.case("iev5"))
    s = ccjax.Surface(ccjax.Cage(*_fan_cage(60)))
    Ks = sorted({g.K for g in s._engine.groups})
    assert Ks[-1] == 2 * 60 + 8 and all(g.idx.shape[-1] == g.K for g in s._engine.groups)
    rng = np.random.default_rng(8)
    f = rng.integers(0, s.num_ptex, 256)
    d = 2.0 ** -rng.uniform(0, 40, 256)
    u, v = d * rng.random(256), d
    X = jnp.asarray(s.cage.vertices)
    a, _ = E.evaluate_jit(s._engine, X, f, u, v, order=1)
    b, _ = jax.jit(evaluate_kernel, static_argnames="order")(
        s.eigen_layout, X, jnp.asarray(f, jnp.int32), jnp.asarray(u), jnp.asarray(v), order=1)
    assert np.all(_rel(a, b) < 1e-13)
    del c


@pytest.mark.parametrize("name", ("bfan9", "pentagon_flower"))
def test_grids_from_eigen_coordinates(name, monkeypatch):
    """Configurations without level stencils (beyond STENCIL_BUDGET: e.g. the 500 face
    tables of a boundary vertex of valence 1000; forced here on small cages, one of them
    with several valences) form their grids from the blockwise T^-1 and G J^(n-1) in the
    graph: the per-query kernel's numbers (dense T^-1, no grids), the stencil path's to
    round-off, and the limit stencils' (every query of such a leaf takes the exact path)."""
    from ccjax._eval import data as D

    case = corpus.jittered(corpus.boundary_fan(9)) if name == "bfan9" else corpus.case(name)
    cage = corpus.to_cage(case)
    ref = ccjax.Surface(cage)
    monkeypatch.setattr(D, "STENCIL_BUDGET", 0)
    s = ccjax.Surface(cage)
    assert all(g.sbase == -1 for g in s._engine.groups) and s._engine.groups
    assert all(g.sbase >= 0 for g in ref._engine.groups)
    # the configurations of one boundary valence that differ only in their numbers (bfan9:
    # its three inner faces up to mirror symmetry) are one group, one batched product; its
    # grids are formed two configurations at a time (a chunk and the rest)
    wide = [g for g in s._engine.groups if g.B == 3]
    assert name != "bfan9" or (len(wide) == 1 and any(g.B == 3 for g in ref._engine.groups))
    for g in wide:
        monkeypatch.setattr(E, "GRID_CHUNK_BYTES", 2 * g.E * s._engine.levels * g.K * 3 * 8)
    f, u, v = _queries(s, seed=2)
    X = jnp.asarray(s.cage.vertices)
    a, _ = E.evaluate_jit(s._engine, X, f, u, v, order=2)
    b, _ = E.evaluate_jit(ref._engine, X, f, u, v, order=2)
    c, _ = jax.jit(evaluate_kernel, static_argnames="order")(
        s.eigen_layout, X, jnp.asarray(f, jnp.int32), jnp.asarray(u), jnp.asarray(v), order=2)
    assert np.all(_rel(a, b) < 1e-13), _rel(a, b)
    assert np.all(_rel(a, c) < 1e-12), _rel(a, c)
    st = s.limit_stencils(f[:300], u[:300], v[:300])
    for row, what in enumerate(("position", "du", "dv")):
        got = np.asarray(getattr(st, what) @ np.asarray(X))
        want = np.asarray(a)[:300, row]
        tol = 1e-13 * max(1.0, np.abs(want).max())
        np.testing.assert_allclose(got, want, rtol=0, atol=tol, err_msg=what)
    g = jax.grad(lambda Y: jnp.sum(E.evaluate(s._engine, Y, f, u, v, order=1)[0] ** 2))(X)
    h = jax.grad(lambda Y: jnp.sum(E.evaluate(ref._engine, Y, f, u, v, order=1)[0] ** 2))(X)
    np.testing.assert_allclose(np.asarray(g), np.asarray(h), rtol=1e-12, atol=1e-12)


def test_stencil_budget_keeps_or_drops_a_valence_whole():
    """The level-stencil budget drops whole (kind, valence) groups of configurations, the
    widest valence first, and never a configuration with a complex pair."""
    from types import SimpleNamespace as NS

    from ccjax._eval.data import keeps_stencils

    def t(kind, N, K, rot=-1):
        return NS(kind=kind, valence=N, K=K, rotation=rot)

    tabs = [t("boundary", 9, 24), t("boundary", 9, 25), t("interior", 5, 18),
            t("dart", 12, 32, rot=3), t("boundary", 9, 25), t("interior", 6, 20)]
    per = 12 * 48 * 8  # bytes per column of a configuration's stencils
    total = per * sum(x.K for x in tabs)
    assert keeps_stencils(tabs, 12, budget=total).all()
    assert keeps_stencils(tabs, 12, budget=total - 1).tolist() == [0, 0, 1, 1, 0, 1]
    assert keeps_stencils(tabs, 12, budget=per * (18 + 32)).tolist() == [0, 0, 1, 1, 0, 0]
    assert keeps_stencils(tabs, 12, budget=0).tolist() == [0, 0, 0, 1, 0, 0]


def _fan_cage(N):
    """An interior vertex of valence N: a disc of N quads around it and one more ring."""
    import corpus

    case = corpus.interior_ev(N)
    return np.asarray(case.vertices, np.float64), case.faces


def test_compact_small_finds_every_special_query():
    """The one-chunk compaction (two levels: blocks, then within the first F blocks holding
    one) returns the special queries in ascending order, filled with Q, for masks spread
    over many blocks, clustered in one, at the ends, empty and full, Q not a multiple of
    the block size."""
    compact = jax.jit(E._compact_small, static_argnums=1)
    rng = np.random.default_rng(5)
    Q, F = 5 * E.BLOCK + 37, 40
    masks = [rng.random(Q) < 30 / Q, np.zeros(Q, bool), np.ones(Q, bool)]
    m = np.zeros(Q, bool)
    m[E.BLOCK + 3:E.BLOCK + 3 + F] = True  # F in one block
    masks.append(m)
    m = np.zeros(Q, bool)
    m[[0, Q - 1]] = True  # the first and the last query
    masks.append(m)
    for m in masks:
        got = np.asarray(compact(jnp.asarray(m), F))
        want = np.flatnonzero(m)[:F]
        assert got.shape == (F,)
        np.testing.assert_array_equal(got[:want.size], want)
        assert np.all(got[want.size:] == Q)


def test_a_concrete_surface_keeps_its_grids():
    """Without control_points, concrete calls reuse the grids built once from the cage's own
    vertices: the same numbers, to the bit, as rebuilding them from the same X at every call."""
    surf = ccjax.Surface(corpus.to_cage(corpus.case("iev5")))
    f, u, v = _queries(surf, seed=4)
    X = np.array(surf.cage.vertices)
    for order in (0, 2):
        kept = surf.evaluate(f, u, v, order=order)
        again = surf.evaluate(f, u, v, order=order)
        rebuilt = surf.evaluate(f, u, v, order=order, control_points=X)
        for name in ("position", "du", "dv", "duu", "duv", "dvv", "normal"):
            a, b, c = (getattr(e, name, None) for e in (kept, again, rebuilt))
            if a is not None:
                np.testing.assert_array_equal(np.asarray(a), np.asarray(c), err_msg=name)
                np.testing.assert_array_equal(np.asarray(a), np.asarray(b), err_msg=name)
    assert len(surf._grids0) == 1  # one dtype seen
