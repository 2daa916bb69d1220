"""The native CPU kernel (ccjax._eval.native, C++ through jax.ffi) against its specification,
the pure-XLA grid kernel: the kernels themselves (orders 0-2, float32 / float64, flags),
the full ``evaluate`` (deep queries and normals included), jit, grad / jacfwd w.r.t. the
control points and (u, v), second derivatives, vmap, the thread count and backend selection.

Queries: random, at / near extraordinary vertices (u = v = 0, 1e-300, 2^-13, 2^-11 from every
corner), on ptex and leaf-cell edges, and slightly outside [0, 1]^2 (extrapolated). Every cage's
queries are padded to one size so that compiled functions are reused.
"""

from __future__ import annotations

import functools

import numpy as np
import pytest

import corpus
import evalhelp as eh

ccjax = pytest.importorskip("ccjax")
jax = pytest.importorskip("jax")
import jax.numpy as jnp  # noqa: E402

from ccjax._eval import engine, evaluate, kernel, native  # noqa: E402

pytestmark = pytest.mark.skipif(
    not native.available(),
    reason="the native kernel is not built in this installation (no C++ compiler at install "
           "time, or CCJAX_NATIVE=OFF)")

CAGES = ["cube", "iev5", "bfan2", "pentagon_flower"]
Q = 512  # every query batch is padded to this size
# Tolerances relative to each field's largest entry, in units of the dtype's epsilon, per
# derivative order: second derivatives near extraordinary vertices carry the grids' round-off
# amplified by up to 4^level (there both kernels are ~1e3 eps off a float64 evaluation; they
# differ from each other by less).
EPS_UNITS = (20, 50, 5000)
TOL = {dt: tuple(c * float(jnp.finfo(dt).eps) for c in EPS_UNITS)
       for dt in (jnp.float64, jnp.float32)}
ROW_ORDER = (0, 1, 1, 2, 2, 2)


@functools.lru_cache(maxsize=None)
def surfaces(name):
    """(xla Surface, native Surface, X (V, 3) float64) of a corpus cage."""
    cage = corpus.to_cage(corpus.case(name))
    return (ccjax.Surface(cage, backend="xla"), ccjax.Surface(cage, backend="native"),
            np.asarray(cage.vertices, np.float64))


@functools.lru_cache(maxsize=None)
def queries(name, seed=0):
    """(face, u, v) of Q queries: special ones first, then random ones."""
    s = surfaces(name)[0]
    rng = np.random.default_rng(seed)
    P = s.num_ptex
    f, u, v = [], [], []

    def add(ff, uu, vv):
        f.extend(np.atleast_1d(ff)), u.extend(np.atleast_1d(uu)), v.extend(np.atleast_1d(vv))

    # at and near ptex corners (the extraordinary vertices sit at corners)
    for face in rng.choice(P, min(P, 12), replace=False):
        for cu, cv in ((0, 0), (1, 0), (0, 1), (1, 1)):
            for d in (0.0, 1e-300, 2.0 ** -13, 2.0 ** -11):
                add(face, abs(cu - d), abs(cv - d))
    vp, vu, vv, _, _ = eh.vertex_corner_queries(name)  # exactly at every EV / n-gon centre
    add(vp[:40], vu[:40], vv[:40])
    g = s._engine.grid  # on ptex and leaf-cell edges (multiples of 1 / grid)
    for _ in range(60):
        e, t = rng.integers(0, g + 1) / g, rng.random()
        add(rng.integers(P), *((e, t) if rng.random() < 0.5 else (t, e)))
    for _ in range(30):  # slightly outside [0, 1]^2: extrapolated
        add(rng.integers(P), rng.choice([-1e-3, 1 + 1e-3, rng.random()]),
            rng.choice([-2e-4, 1 + 2e-4, rng.random()]))
    n = Q - len(f)
    assert n > 0
    add(rng.integers(0, P, n), rng.random(n), rng.random(n))
    return np.array(f, np.int32), np.array(u, np.float64), np.array(v, np.float64)


def assert_close(a, b, dtype, what, order=2, tol=None):
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    assert a.shape == b.shape, what
    assert np.array_equal(np.isfinite(a), np.isfinite(b)), f"{what}: non-finite entries differ"
    scale = max(np.abs(a[np.isfinite(a)]).max(initial=0.0), 1e-300)
    err = np.abs(np.where(np.isfinite(a), a - b, 0.0)).max(initial=0.0) / scale
    tol = TOL[dtype][order] if tol is None else tol
    assert err <= tol, f"{what}: relative error {err:.3g} > {tol:.3g}"


# --------------------------------------------------------------------------- the kernels

@functools.partial(jax.jit, static_argnames=("backend", "grid", "levels", "num_regular", "order"))
def _kernel(backend, *args, **kw):
    fn = native.grid_kernel if backend == "native" else kernel.grid_kernel
    return fn(*args, **kw)


@pytest.mark.parametrize("dtype", [jnp.float64, jnp.float32], ids=["f64", "f32"])
@pytest.mark.parametrize("name", CAGES)
def test_kernel_matches_xla(name, dtype):
    """grid_kernel native vs xla on the same grids: flags equal, values to round-off, orders
    0, 1, 2 (the xla order-2 rows 0..nd hold its order-0 / order-1 outputs)."""
    sx, _, X = surfaces(name)
    ed = sx._engine
    f, u, v = queries(name)
    grids, lp, _ = engine.build_grids(ed, jnp.asarray(X, dtype))
    args = (ed.cell_f, ed.cell_i, grids, lp, jnp.asarray(f), jnp.asarray(u, dtype),
            jnp.asarray(v, dtype), ed.leaf_deep)
    kw = dict(grid=ed.grid, levels=ed.levels, num_regular=ed.num_regular)
    ref, ref_flag, ref_n = _kernel("xla", *args, order=2, **kw)
    ref_flag = np.asarray(ref_flag)
    assert (ref_flag == 2).any() and (ref_flag == 0).any()
    for order in (0, 1, 2):
        vals, flag, normal = _kernel("native", *args, order=order, **kw)
        nd = (1, 3, 6)[order]
        assert vals.dtype == dtype and vals.shape == (Q, nd, 3) and flag.dtype == jnp.int32
        assert normal.dtype == dtype and normal.shape == (Q, 3)
        np.testing.assert_array_equal(np.asarray(flag), ref_flag)
        for r in range(nd):
            assert_close(ref[:, r], vals[:, r], dtype, f"{name} order {order} row {r}",
                         ROW_ORDER[r])
        if order == 0:
            assert not np.asarray(normal).any()
        else:  # unit where du x dv != 0 (flag 0), zero at / near the vertex (zero derivatives)
            assert_close(ref_n, normal, dtype, f"{name} order {order} normal", 1)
            nn = np.linalg.norm(np.asarray(normal, np.float64)[ref_flag == 0], axis=1)
            np.testing.assert_allclose(nn, 1.0, atol=1e-5 if dtype == jnp.float32 else 1e-14)
            assert not np.asarray(normal)[ref_flag != 0].any()


def test_kernel_deep_queries_flagged():
    """A query between 2^(1 - n_cap) and 2^-L of an extraordinary vertex is flagged deep (1)
    by both kernels, one below 2^(1 - n_cap) at the vertex (2); both return the limit point
    with zero derivatives there; NaN queries are at the vertex."""
    sx, _, X = surfaces("iev5")
    ed = sx._engine
    vp, vu, vv, _, who = eh.vertex_corner_queries("iev5")
    i = int(np.flatnonzero(who >= 0)[0])
    L = ed.levels
    ds = [2.0 ** (-L - 3), 2.0 ** (-L - 30), 1e-140, 1e-200, 1e-300, 0.0]
    f = np.full(len(ds) + 1, vp[i], np.int32)
    u = np.array([abs(vu[i] - d) for d in ds] + [np.nan])
    v = np.array([abs(vv[i] - d) for d in ds] + [0.5])
    grids, lp, _ = engine.build_grids(ed, jnp.asarray(X))
    args = (ed.cell_f, ed.cell_i, grids, lp, jnp.asarray(f), jnp.asarray(u), jnp.asarray(v),
            ed.leaf_deep)
    kw = dict(grid=ed.grid, levels=ed.levels, num_regular=ed.num_regular, order=2)
    a, fa, _ = kernel.grid_kernel(*args, **kw)
    b, fb, _ = native.grid_kernel(*args, **kw)
    np.testing.assert_array_equal(np.asarray(fb), np.asarray(fa))
    np.testing.assert_array_equal(np.asarray(fb), [1, 1, 1, 2, 2, 2, 2])
    np.testing.assert_allclose(np.asarray(b)[:6], np.asarray(a)[:6], rtol=0, atol=1e-13)
    assert np.all(np.asarray(b)[:6, 1:] == 0.0)


# --------------------------------------------------------------------------- evaluate

def _kernel_args(name, dtype=jnp.float64, sl=slice(None)):
    sx, _, X = surfaces(name)
    ed = sx._engine
    f, u, v = (a[sl] for a in queries(name))
    grids, lp, _ = engine.build_grids(ed, jnp.asarray(X, dtype))
    args = (ed.cell_f, ed.cell_i, grids, lp, jnp.asarray(f), jnp.asarray(u, dtype),
            jnp.asarray(v, dtype), ed.leaf_deep)
    return args, dict(grid=ed.grid, levels=ed.levels, num_regular=ed.num_regular)


def _kernel_fn(backend, kw, order):
    """(grids, lp, u, v) -> vals of one backend's kernel."""
    fn = native.grid_kernel if backend == "native" else kernel.grid_kernel

    def f(cell_f, cell_i, grids, lp, face, u, v, deep):
        return fn(cell_f, cell_i, grids, lp, face, u, v, deep, order=order, **kw)[0]

    return f


def test_kernel_derivatives():
    """The kernel's custom JVP against XLA's autodiff of its kernel: reverse mode w.r.t.
    (grids, lp, u, v), the mixed derivative d/dgrids of d/du, and repeated (u, v)-derivatives
    of the order-2 rows (up to 5th order against XLA; the 7th vanishes)."""
    args, kw = _kernel_args("bfan2", sl=slice(0, 256))
    diff = (2, 3, 5, 6)  # grids, lp, u, v
    rng = np.random.default_rng(3)
    tg = jnp.asarray(rng.standard_normal(args[2].shape))
    ones = jnp.ones_like(args[5])
    out = {}
    for backend in ("xla", "native"):
        k = _kernel_fn(backend, kw, 2)

        def sumsq(*d):
            a = list(args)
            for i, x in zip(diff, d):
                a[i] = x
            return jnp.sum(k(*a) ** 2)

        grads = jax.jit(jax.grad(sumsq, argnums=(0, 1, 2, 3)))(*(args[i] for i in diff))

        def du(g, uu):  # d/du of k at (grids g, u uu), tangent 1 per query
            a = list(args)
            a[2] = g
            return jax.jvp(lambda w: k(*a[:5], w, *a[6:]), (uu,), (ones,))[1]

        mixed = jax.jit(lambda g, uu: jax.jvp(lambda gg: du(gg, uu), (g,), (tg,))[1])(args[2], args[5])

        def nth(n):  # n-th derivative along (1, 1) in (u, v)
            def f(uu, vv):
                return k(*args[:5], uu, vv, *args[7:])
            for _ in range(n):
                f = (lambda f: lambda uu, vv: jax.jvp(f, (uu, vv), (ones, ones))[1])(f)
            return jax.jit(f)(args[5], args[6])

        out[backend] = list(grads) + [mixed] + [nth(n) for n in (1, 3)]
        if backend == "native":  # order 5 + the row's order: (3, 3) is the last nonzero
            d5 = np.abs(np.asarray(nth(5)))
            assert d5[:, :3].max() > 0 and d5[:, 3:].max() == 0.0
    for i, (a, b) in enumerate(zip(out["xla"], out["native"])):
        # 3rd and higher derivatives: round-off amplified by ds^n = 2^(n level)
        assert_close(a, b, jnp.float64, f"kernel derivative {i}", tol=1e-10 if i >= 5 else None)


@pytest.mark.parametrize("order", [0, 1, 2])
def test_xla_linear_map_transpose(order):
    """The xla kernel's linear map in (grids, lp) (``kernel._lin_p``, its custom JVP's
    tangent): its own transpose (each query's cotangent through the chain rule's transpose
    and its bicubic weights, one scatter-add) against JAX's transpose of the same map as
    plain JAX ops, and its values against the kernel's, on regular, eigen-leaf and near
    (keep = 0) queries in several blocks."""
    args, kw = _kernel_args("iev5")
    block = 128
    static = (kw["grid"], kw["levels"], kw["num_regular"], order, block)
    vals, _, (fr, gid, lix) = kernel._values_frames(static, *args)
    assert np.any(lix >= 0) and np.any(lix < 0) and np.any(fr[:, 7] == 0) and Q > 2 * block
    grids, lp = args[2], args[3]
    p = dict(order=order, block=block)
    own = jax.jit(lambda g, l: kernel._lin_p.bind(g, l, fr, gid, lix, **p))
    ref = lambda g, l: kernel._lin_impl(g, l, fr, gid, lix, **p)  # noqa: E731
    assert_close(own(grids, lp), vals, jnp.float64, "values", order=order)
    ct = jnp.asarray(np.random.default_rng(order).standard_normal(vals.shape))
    a = jax.jit(jax.linear_transpose(own, grids, lp))(ct)
    b = jax.jit(jax.linear_transpose(ref, grids, lp))(ct)
    for x, y, what in zip(a, b, ("grids", "lp")):
        assert_close(x, y, jnp.float64, f"transpose, {what}", tol=1e-13)


def test_xla_linear_map_vmap():
    """``kernel._lin_p`` under vmap: its batching rule folds the batch into the queries
    (batched grids and lp stacked, their rows offset per batch element), so the primitive,
    and with it the query-by-query transpose, survives vmap. Batched maps, batched frames
    and both, each against a loop; the transpose of the vmapped map against the loop's."""
    args, kw = _kernel_args("iev5", sl=slice(0, 160))
    static = (kw["grid"], kw["levels"], kw["num_regular"], 1, 64)
    _, _, (fr, gid, lix) = kernel._values_frames(static, *args)
    assert np.any(lix >= 0) and np.any(lix < 0)
    grids, lp = args[2], args[3]
    rng = np.random.default_rng(6)
    G = grids[None] * (1 + 0.01 * rng.standard_normal((3, 1, 1)))
    L = lp[None] * (1 + 0.01 * rng.standard_normal((3, 1, 1)))
    Fb = jnp.stack([fr.at[:, :2].multiply(1.0 - 0.1 * i) for i in range(3)])

    def lin(g, l, f):
        return kernel._lin_p.bind(g, l, f, gid, lix, order=1, block=64)

    one = jax.jit(lin)
    cases = {"maps": ((0, 0, None), lambda i: (G[i], L[i], fr)),
             "frames": ((None, None, 0), lambda i: (grids, lp, Fb[i])),
             "both, lp shared": ((0, None, 0), lambda i: (G[i], lp, Fb[i]))}
    ct = jnp.asarray(rng.standard_normal((3, fr.shape[0], 3, 3)))
    for what, (axes, at) in cases.items():
        gb = G if axes[0] == 0 else grids
        lb = L if axes[1] == 0 else lp
        fb = Fb if axes[2] == 0 else fr
        batched = jax.vmap(lin, in_axes=axes)
        assert "ccjax_xla_grid_linear" in str(jax.make_jaxpr(batched)(gb, lb, fb)), what
        out = jax.jit(batched)(gb, lb, fb)
        tg, tl = jax.jit(jax.linear_transpose(lambda g, l: batched(g, l, fb), gb, lb))(ct)
        sg, sl = [], 0.0
        for i in range(3):
            assert_close(out[i], one(*at(i)), jnp.float64, f"{what}, values {i}", tol=1e-15)
            g_i, l_i, f_i = at(i)
            a, b = jax.linear_transpose(lambda g, l: lin(g, l, f_i), g_i, l_i)(ct[i])
            sg.append(a)
            sl = sl + b if axes[1] is None else sl
            if axes[1] == 0:
                assert_close(tl[i], b, jnp.float64, f"{what}, transpose lp {i}", tol=1e-15)
        if axes[0] == 0:
            assert_close(tg, jnp.stack(sg), jnp.float64, f"{what}, transpose grids", tol=1e-15)
        else:
            assert_close(tg, sum(sg), jnp.float64, f"{what}, transpose grids", tol=1e-14)
        if axes[1] is None:
            assert_close(tl, sl, jnp.float64, f"{what}, transpose lp", tol=1e-14)


def test_kernel_vmap():
    """vmap of the FFI kernel (expand_dims): batched grids, batched queries, both nested, and
    batched along a non-leading axis, against a loop."""
    args, kw = _kernel_args("iev5", sl=slice(0, 128))
    k = jax.jit(_kernel_fn("native", kw, 2))
    rng = np.random.default_rng(4)
    G = args[2][None] * (1 + 0.01 * rng.standard_normal((3, 1, 1)))
    U = jnp.clip(args[5][None] + 0.01 * rng.standard_normal((2, 1)), 0, 1)
    a = list(args)

    def with_(g, uu):
        b = list(a)
        b[2], b[5] = g, uu
        return b

    over_g = jax.vmap(lambda g: k(*with_(g, a[5])))(G)
    both = jax.vmap(jax.vmap(lambda g, uu: k(*with_(g, uu)), in_axes=(0, None)),
                    in_axes=(None, 0))(G, U)
    over_u1 = jax.vmap(lambda uu: k(*with_(a[2], uu)), in_axes=1)(U.T)
    for i in range(3):
        np.testing.assert_array_equal(np.asarray(over_g[i]), np.asarray(k(*with_(G[i], a[5]))))
        for j in range(2):
            np.testing.assert_array_equal(np.asarray(both[j, i]), np.asarray(k(*with_(G[i], U[j]))))
    for j in range(2):
        np.testing.assert_array_equal(np.asarray(over_u1[j]), np.asarray(k(*with_(a[2], U[j]))))


SLOW = pytest.mark.slow  # each costs two engine compilations (~10 s here)


@pytest.mark.parametrize("name,order", [("iev5", 2), ("pentagon_flower", 1),
                                        *(pytest.param(n, o, marks=SLOW) for n, o in (
                                            ("cube", 2), ("iev5", 0), ("iev5", 1), ("bfan2", 2),
                                            ("pentagon_flower", 0)))])
def test_evaluate_matches_xla(name, order):
    """engine.evaluate (jitted; deep queries and normals included) native vs xla, float64."""
    sx, sn, X = surfaces(name)
    f, u, v = queries(name)
    a = engine.evaluate_jit(sx._engine, jnp.asarray(X), f, u, v, order=order)
    b = engine.evaluate_jit(sn._engine, jnp.asarray(X), f, u, v, order=order)
    for k, (x, y) in enumerate(zip(a, b)):
        assert_close(x, y, jnp.float64, f"{name} order {order} output {k}")


def test_evaluate_as_rows():
    """engine.evaluate(as_rows=True) (Surface.evaluate's path: the native kernel's rows, each
    its own buffer, patched at the deep queries row by row) gives the stacked call's numbers
    bit for bit, on both backends."""
    sx, sn, X = surfaces("iev5")
    f, u, v = queries("iev5")
    for s in (sn, sx):
        vals, normal = engine.evaluate_jit(s._engine, jnp.asarray(X), f, u, v, order=2)
        rows, normal_r = engine.evaluate_jit(s._engine, jnp.asarray(X), f, u, v, order=2,
                                             as_rows=True)
        assert isinstance(rows, tuple) and len(rows) == 6
        for r, row in enumerate(rows):
            np.testing.assert_array_equal(np.asarray(row), np.asarray(vals[:, r]))
        np.testing.assert_array_equal(np.asarray(normal_r), np.asarray(normal))


@SLOW
def test_evaluate_float32_matches_xla():
    sx, sn, X = surfaces("iev5")
    f, u, v = queries("iev5")
    X32 = jnp.asarray(X, jnp.float32)
    a = engine.evaluate_jit(sx._engine, X32, f, u, v, order=2)
    b = engine.evaluate_jit(sn._engine, X32, f, u, v, order=2)
    assert b[0].dtype == jnp.float32
    for r in range(6):
        assert_close(a[0][:, r], b[0][:, r], jnp.float32, f"float32 row {r}", ROW_ORDER[r])


@SLOW
def test_surface_evaluate_and_eager():
    """Surface.evaluate on the native backend; the native kernel also runs un-jitted."""
    sx, sn, X = surfaces("pentagon_flower")
    assert sn.backend == "native" and sx.backend == "xla"
    f, u, v = queries("pentagon_flower")
    inside = (u >= 0) & (u <= 1) & (v >= 0) & (v <= 1)
    a = eh.evaluate_np(sx, f[inside], u[inside], v[inside], order=2)
    b = eh.evaluate_np(sn, f[inside], u[inside], v[inside], order=2)
    for k in a:
        assert_close(a[k], b[k], jnp.float64, k)
    args, kw = _kernel_args("pentagon_flower")
    eager = native.grid_kernel(*args, order=1, **kw)
    jitted = _kernel("native", *args, order=1, **kw)
    np.testing.assert_array_equal(np.asarray(eager[0]), np.asarray(jitted[0]))


# --------------------------------------------------------------------------- derivatives

def _sumsq(s, X, f, u, v, order):
    vals, normal = evaluate(s._engine, X, f, u, v, order)
    return jnp.sum(vals ** 2) + jnp.sum(normal ** 2)


_grad = jax.jit(jax.grad(_sumsq, argnums=(1, 3, 4)), static_argnames="order")


@pytest.mark.parametrize("order", [1, pytest.param(2, marks=SLOW), pytest.param(0, marks=SLOW)])
def test_grad_control_points_and_uv(order):
    """grad w.r.t. X, u and v of a sum of squares of the outputs (normals included; for
    order 2 the (u, v)-part needs 3rd derivatives), native vs xla."""
    sx, sn, X = surfaces("iev5")
    f, u, v = queries("iev5")
    args = (jnp.asarray(X), f, jnp.asarray(u), jnp.asarray(v))
    a = _grad(sx, *args, order=order)
    b = _grad(sn, *args, order=order)
    for w, x, y in zip(("X", "u", "v"), a, b):
        assert np.all(np.isfinite(np.asarray(y)))
        assert_close(x, y, jnp.float64, f"grad {w}")


def test_jacfwd():
    """jacfwd of positions w.r.t. (X, u) at the special queries, native vs xla."""
    sx, sn, X = surfaces("bfan2")
    f, u, v = (a[:64] for a in queries("bfan2"))

    def fn(s, Xc, uu):
        return evaluate(s._engine, Xc, f, uu, jnp.asarray(v), 0)[0]

    J = jax.jit(jax.jacfwd(fn, argnums=(1, 2)))
    for wrt, a, b in zip("Xu", J(sx, jnp.asarray(X), jnp.asarray(u)),
                         J(sn, jnp.asarray(X), jnp.asarray(u))):
        assert_close(a, b, jnp.float64, f"jacfwd w.r.t. {wrt}")


def test_vmap_evaluate():
    """Nested vmap over control points and queries, and vmap of grad, against loops."""
    _, sn, X = surfaces("iev5")
    f, u, v = (a[:128] for a in queries("iev5"))
    rng = np.random.default_rng(5)
    Xb = jnp.asarray(X[None] + 0.01 * rng.standard_normal((2,) + X.shape))
    ub = jnp.asarray(np.clip(u[None] + 0.01 * rng.standard_normal((2, len(u))), 0, 1))

    def fn(Xc, uu):
        return evaluate(sn._engine, Xc, f, uu, jnp.asarray(v), 0)[0]

    def loss(Xc):
        return jnp.sum(fn(Xc, jnp.asarray(u)) ** 2)

    one, g = jax.jit(fn), jax.jit(jax.grad(loss))
    both = jax.jit(jax.vmap(jax.vmap(fn, in_axes=(0, None)), in_axes=(None, 0)))(Xb, ub)
    gb = jax.jit(jax.vmap(jax.grad(loss)))(Xb)
    for i in range(2):
        assert_close(g(Xb[i]), gb[i], jnp.float64, "vmap of grad")
        for j in range(2):
            assert_close(one(Xb[i], ub[j]), both[j, i], jnp.float64, "nested vmap")
    # grad of vmap over the queries (the transpose kernel sums the batch into one X), and
    # of a doubly batched loss, against per-batch gradients
    def loss_u(Xc, uu):
        return jnp.sum(fn(Xc, uu) ** 2)

    gu = jax.jit(jax.grad(lambda Xc: jnp.sum(jax.vmap(lambda uu: loss_u(Xc, uu))(ub))))(Xb[0])
    per = jax.jit(jax.grad(loss_u))
    assert_close(per(Xb[0], ub[0]) + per(Xb[0], ub[1]), gu, jnp.float64, "grad of vmap")
    gxu = jax.jit(jax.vmap(jax.grad(lambda Xc: jnp.sum(jax.vmap(lambda uu: loss_u(Xc, uu))(ub)))))(Xb)
    for i in range(2):
        assert_close(per(Xb[i], ub[0]) + per(Xb[i], ub[1]), gxu[i], jnp.float64, "vmap grad vmap")


# --------------------------------------------------------------------------- the sparse M

@pytest.mark.parametrize("threads", ["1", "2"])
def test_spmv_against_scipy(monkeypatch, threads):
    """native.spmv (the leaf points M X of the native backend) against scipy's product, its
    transpose (reverse mode) against M^T ct, under vmap (the batch as more columns), float32;
    a column index out of range is an error, not a read past X."""
    import scipy.sparse

    monkeypatch.setenv("CCJAX_NATIVE_THREADS", threads)
    rng = np.random.default_rng(5)
    n, V = 70001, 301  # rows over several tasks
    M = scipy.sparse.random(n, V, density=0.03, format="csr", random_state=rng)
    M.sort_indices()
    X = rng.normal(size=(V, 3))
    ip, ix = jnp.asarray(M.indptr, jnp.int32), jnp.asarray(M.indices, jnp.int32)
    f = jax.jit(lambda d, X: native.spmv(ip, ix, d, X, n))
    d = jnp.asarray(M.data)
    tol = 1e-13 * np.abs(M) @ np.abs(X)
    assert np.all(np.abs(np.asarray(f(d, jnp.asarray(X))) - M @ X) <= tol)
    ct = rng.normal(size=(n, 3))
    g = jax.jit(jax.grad(lambda X: jnp.sum(native.spmv(ip, ix, d, X, n) * ct)))(jnp.asarray(X))
    np.testing.assert_allclose(np.asarray(g), M.T @ ct, rtol=0, atol=1e-12 * np.abs(M.T @ ct).max())
    Xb = rng.normal(size=(4, V, 3))
    yb = jax.jit(jax.vmap(lambda X: native.spmv(ip, ix, d, X, n), in_axes=2, out_axes=0))(
        jnp.asarray(Xb.transpose(1, 2, 0)))
    for k in range(4):
        np.testing.assert_allclose(np.asarray(yb[k]), M @ Xb[k], rtol=0, atol=1e-13 * 50)
    y32 = f(d.astype(jnp.float32), jnp.asarray(X, jnp.float32))
    assert y32.dtype == jnp.float32
    np.testing.assert_allclose(np.asarray(y32), M @ X, rtol=0, atol=1e-5 * np.abs(M @ X).max())
    bad = ix.at[7].set(V)
    with pytest.raises(Exception, match="column index out of range"):
        jax.block_until_ready(native.spmv(ip, bad, d, jnp.asarray(X), n))


def test_points_native_equal_xla():
    """The plan's points M X on both backends (the native product is what a native Surface
    runs for every call with control points), on a cage whose M mixes refined n-gon rows."""
    xs, ns, X = surfaces("pentagon_flower")
    a = engine.points(ns._engine, jnp.asarray(X), "native")
    b = engine.points(xs._engine, jnp.asarray(X), "xla")
    assert ns._engine.m_vals.shape[0] > ns._engine.num_points  # rows that mix several vertices
    np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=0, atol=1e-14 * np.abs(X).max())


def test_weights_products_native_equal_xla_and_dense():
    """The fit's products with the per-query weights W (idx, w over the plan's points) and
    with M^T (``weights_products``, ``points_t``): native CSR products (the transposes with
    thread-private accumulators) against the gather / segment-sum path and a dense W built
    here from (idx, w), on a cage whose M mixes refined n-gon rows."""
    xs, ns, X = surfaces("pentagon_flower")
    f, u, v = queries("pentagon_flower")
    rng = np.random.default_rng(4)
    idx, w = jax.jit(engine.query_weights, static_argnames=("order", "dtype"))(
        xs._engine, f, u, v, order=1, dtype=jnp.float64)
    idx, w0 = np.asarray(idx), np.asarray(w[:, 0])
    NP, Qn, V = xs._engine.num_points, idx.shape[0], X.shape[0]
    W = np.zeros((Qn, NP))
    np.add.at(W, (np.repeat(np.arange(Qn), idx.shape[1]), idx.reshape(-1)), w0.reshape(-1))
    M = np.zeros((NP, V))
    np.add.at(M, (np.asarray(xs._engine.m_rows), np.asarray(xs._engine.m_cols)),
              np.asarray(xs._engine.m_vals))
    z, y = rng.normal(size=(NP, 3)), rng.normal(size=(Qn, 3))
    for surf in (xs, ns):
        Wz, WTy = engine.weights_products(surf._engine, jnp.asarray(idx), jnp.asarray(w0))
        np.testing.assert_allclose(np.asarray(Wz(jnp.asarray(z))), W @ z, rtol=0,
                                   atol=1e-13 * (np.abs(W) @ np.abs(z)).max())
        np.testing.assert_allclose(np.asarray(WTy(jnp.asarray(y))), W.T @ y, rtol=0,
                                   atol=1e-13 * (np.abs(W.T) @ np.abs(y)).max())
        yl = rng.normal(size=(NP, 2))
        np.testing.assert_allclose(np.asarray(engine.points_t(surf._engine, jnp.asarray(yl), V)),
                                   M.T @ yl, rtol=0, atol=1e-13 * (np.abs(M.T) @ np.abs(yl)).max())


# --------------------------------------------------------------------------- threads, selection

def test_one_thread_same_numbers(monkeypatch):
    """CCJAX_NATIVE_THREADS=1 gives the same numbers as all threads (read at every call)."""
    _, sn, X = surfaces("iev5")
    ed = sn._engine
    rng = np.random.default_rng(2)
    n = 20000  # several blocks
    f = jnp.asarray(rng.integers(0, sn.num_ptex, n), jnp.int32)
    u, v = jnp.asarray(rng.random(n)), jnp.asarray(rng.random(n))
    grids, lp, _ = engine.build_grids(ed, jnp.asarray(X))
    args = (ed.cell_f, ed.cell_i, grids, lp, f, u, v, ed.leaf_deep)
    kw = dict(grid=ed.grid, levels=ed.levels, num_regular=ed.num_regular, order=2)
    many = _kernel("native", *args, **kw)
    monkeypatch.setenv("CCJAX_NATIVE_THREADS", "1")
    assert native.num_threads() == 1
    one = _kernel("native", *args, **kw)
    for a, b in zip(many, one):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


def test_backend_selection(monkeypatch):
    cage = corpus.to_cage(corpus.case("iev5"))
    monkeypatch.delenv("CCJAX_BACKEND", raising=False)
    default = "native" if jax.default_backend() == "cpu" else "xla"
    assert native.resolve_backend(None) == default
    assert ccjax.backend_info()["default"] == default
    monkeypatch.setenv("CCJAX_BACKEND", "xla")
    assert ccjax.Surface(cage).backend == "xla"
    assert ccjax.backend_info()["default"] == "xla"
    assert ccjax.Surface(cage, backend="native").backend == "native"
    with pytest.raises(ValueError, match="backend must be"):
        ccjax.Surface(cage, backend="cuda")
    info = ccjax.backend_info()
    assert info["native_built"] is True and info["threads"] >= 1
