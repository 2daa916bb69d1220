"""Properties of Surface.evaluate: continuity across edges, boundary curves, affine invariance,
limit stencils, planarity, float32, autodiff, jit / vmap, and the checks on bad queries.

Surfaces are built once per session (evalhelp.surface) and every property evaluates its
queries of one cage in one call, padded to sizes the cage's kernel was already compiled for.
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
from ccjax._mesh.checks import check_queries, queries_plainly_valid  # noqa: E402

CASES = corpus.case_params(corpus.ALL_CASES)
OPEN_CASES = corpus.case_params([n for n in corpus.ALL_CASES if n != "spot" and not corpus.case(n).closed])


def _case_or_skip(name):
    c = corpus.case(name)
    if c is None:
        pytest.skip(f"{name}: shared data folder missing")
    return c


topology = corpus.topology
edge_queries = eh.edge_queries


def edge_evaluation(name):
    ev = eh.case_evaluation(name)
    return ev["edge_a"][0], ev["edge_b"][0], ev["boundary"][0]


def random_queries(name, Q=200, seed=1):
    """Random (ptex, u, v) plus exact corners, edges, EV corners and n-gon centres."""
    s = corpus.surface(name)
    rng = np.random.default_rng(seed)
    P = s.num_ptex
    f = rng.integers(0, P, Q)
    u, v = rng.random(Q), rng.random(Q)
    k = Q // 5
    u[:k] = rng.choice([0.0, 1e-3, 0.5, 1.0], k)
    v[:k] = rng.choice([0.0, 1e-7, 1.0], k)
    vp, vu, vv, _, _ = eh.vertex_corner_queries(name)
    m = min(len(vp), Q // 5)
    pick = rng.choice(len(vp), m, replace=False)
    f[k:k + m], u[k:k + m], v[k:k + m] = vp[pick], vu[pick], vv[pick]
    return f, u, v


PROP_CASES = ["iev3", "iev5", "bfan2", "bfan6", "capped_prism", "planar_irregular", "torus"]
PLANAR_CASES = ["iev5", "iev12", "bfan2", "bfan5", "bfan7", "pentagon_flower", "planar_irregular"]


def field_scale(vals):
    """Max row norm (a floor for relative comparisons)."""
    return max(float(np.linalg.norm(vals, axis=1).max()), 1e-300)


# --------------------------------------------------------------------------- continuity

@pytest.mark.parametrize("name", CASES)
def test_c0_and_tangent_plane_continuity(name):
    """Both faces of every interior edge give the same point (1e-12 of the diagonal) and parallel
    normals (|n1 x n2| < 1e-9, same orientation), at interior points of the edge and at its ends,
    extraordinary vertices included (except boundary EVs of valence >= 6); n-gon sub-faces meet
    along P_j(1, t) = P_(j+1)(t, 1)."""
    c = _case_or_skip(name)
    q = edge_queries(name)
    A, B, _ = edge_evaluation(name)
    diag = eh.bbox_diag(c.vertices)
    err = np.linalg.norm(A["position"] - B["position"], axis=1) / diag
    bad = np.flatnonzero(~(err <= 1e-12))
    assert not bad.size, (f"{bad.size} gaps, worst {q['label'][bad[np.argmax(err[bad])]]}: "
                          f"{err[bad].max():.3g} of the diagonal; e.g. {A['position'][bad[0]]} vs "
                          f"{B['position'][bad[0]]} at {q['pa'][bad[0]]} / {q['pb'][bad[0]]}")
    na, nb = A["normal"], B["normal"]
    cross = np.linalg.norm(np.cross(na, nb), axis=1)
    dot = np.sum(na * nb, axis=1)
    off = np.flatnonzero(q["normal_ok"] & ~((cross < 1e-9) & (dot > 0)))
    assert not off.size, (f"{off.size} normal mismatches, e.g. {q['label'][off[0]]}: {na[off[0]]} vs "
                          f"{nb[off[0]]} (|cross| {cross[off[0]]:.3g}, dot {dot[off[0]]:.3g}); "
                          f"worst |cross| {cross[off].max():.3g}")
    np.testing.assert_allclose(np.linalg.norm(na, axis=1), 1.0, atol=1e-12)


@pytest.mark.parametrize("name", OPEN_CASES)
def test_boundary_is_cubic_bspline(name):
    """On every boundary edge the limit is the uniform cubic B-spline of the boundary vertices
    (edge-only rule, no pinned corners): position to 1e-12, d/dtau to 1e-10 (not at boundary EVs
    themselves, where the parametric derivatives are documented as degenerate)."""
    c = _case_or_skip(name)
    q = edge_queries(name)
    assert len(q["bq"]), "no boundary edges"
    _, _, G = edge_evaluation(name)
    diag = eh.bbox_diag(c.vertices)
    err = np.linalg.norm(G["position"] - q["bpos"], axis=1) / diag
    i = int(np.argmax(err))
    assert err.max() <= 1e-12, (f"boundary off the B-spline at {q['bq'][i]}: {G['position'][i]} vs "
                                f"{q['bpos'][i]} ({err[i]:.3g} of the diagonal)")
    tan = q["bcomb"][:, :1] * G["du"] + q["bcomb"][:, 1:] * G["dv"]
    terr = np.linalg.norm(tan - q["btan"], axis=1) / field_scale(q["btan"])
    terr = np.where(q["btan_ok"], terr, 0.0)
    i = int(np.argmax(terr))
    assert terr.max() <= 1e-10, (f"boundary tangent off at {q['bq'][i]}: {tan[i]} vs {q['btan'][i]} "
                                 f"(rel {terr[i]:.3g})")


# --------------------------------------------------------------------------- linear structure

@pytest.mark.parametrize("name", PROP_CASES)
def test_affine_invariance(name):
    """evaluate(X A^T + t) == evaluate(X) A^T + t (derivatives: A^T only; normals: cofactor)."""
    c = _case_or_skip(name)
    s = corpus.surface(name)
    f, u, v = random_queries(name)
    X = np.asarray(c.vertices, dtype=np.float64)
    rng = np.random.default_rng(5)
    A = np.eye(3) + 0.4 * rng.standard_normal((3, 3))
    t = rng.standard_normal(3) * 3
    base = eh.evaluate_np(s, f, u, v, order=2)
    moved = eh.evaluate_np(s, f, u, v, order=2, control_points=X @ A.T + t)
    diag = eh.bbox_diag(X @ A.T)
    np.testing.assert_allclose(moved["position"], base["position"] @ A.T + t, rtol=0, atol=1e-12 * diag)
    for k in eh.DERIVS:
        exp = base[k] @ A.T
        np.testing.assert_allclose(moved[k], exp, rtol=0, atol=1e-11 * field_scale(exp), err_msg=k)
    cof = np.linalg.det(A) * np.linalg.inv(A).T
    n = base["normal"] @ cof.T
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    np.testing.assert_allclose(moved["normal"], n, rtol=0, atol=1e-9)


STENCIL_CASES = ["bfan6", "planar_irregular", "torus", pytest.param("iev5", marks=pytest.mark.slow),
                 pytest.param("bfan2", marks=pytest.mark.slow)]


@pytest.mark.parametrize("name", STENCIL_CASES)
def test_limit_stencils(name):
    """Position rows sum to 1, derivative rows to 0 (1e-12 of the row's absolute sum), and
    stencil @ X equals evaluate."""
    c = _case_or_skip(name)
    s = corpus.surface(name)
    f, u, v = random_queries(name, Q=256, seed=2)
    st = s.limit_stencils(f, u, v, order=2)
    X = np.asarray(c.vertices, dtype=np.float64)
    got = eh.evaluate_np(s, f, u, v, order=2)
    for k in eh.FIELDS:
        M = getattr(st, k)
        assert M.shape == (len(f), len(X)), (k, M.shape)
        rows = np.asarray(M.sum(axis=1)).ravel()
        absrow = np.asarray(abs(M).sum(axis=1)).ravel()
        target = 1.0 if k == "position" else 0.0
        bad = np.flatnonzero(~(np.abs(rows - target) <= 1e-12 * np.maximum(absrow, 1.0)))
        assert not bad.size, f"{k}: row {bad[0]} ({f[bad[0]]}, {u[bad[0]]}, {v[bad[0]]}) sums to {rows[bad[0]]!r}"
        np.testing.assert_allclose(M @ X, got[k], rtol=0, atol=1e-12 * field_scale(got[k]) + 1e-15,
                                   err_msg=k)
    applied = st.apply(X)
    np.testing.assert_allclose(applied["position"], got["position"], rtol=0, atol=1e-12 * eh.bbox_diag(X))


@pytest.mark.parametrize("name", PLANAR_CASES)
def test_planar_cage_gives_planar_surface(name):
    """A cage in the z = 0 plane: z == 0 for positions and every derivative, normal +z."""
    _case_or_skip(name)
    s = corpus.surface(name)
    X = corpus.planar_version(name)
    f, u, v = random_queries(name, seed=3)
    got = eh.evaluate_np(s, f, u, v, order=2, control_points=X)
    diag = eh.bbox_diag(X)
    assert np.abs(got["position"][:, 2]).max() <= 1e-14 * diag
    for k in eh.DERIVS:
        assert np.abs(got[k][:, 2]).max() <= 1e-14 * field_scale(got[k]), k
    np.testing.assert_allclose(got["normal"], np.tile([0.0, 0.0, 1.0], (len(f), 1)), atol=1e-12)


@pytest.mark.parametrize("name", ["planar_irregular", pytest.param("capped_prism", marks=pytest.mark.slow)])
def test_float32(name):
    """float32 control points give float32 results that agree with float64 to ~1e-5."""
    c = _case_or_skip(name)
    s = corpus.surface(name)
    f, u, v = random_queries(name, seed=4)
    X = np.asarray(c.vertices, dtype=np.float64)
    out32 = s.evaluate(f, u, v, order=2, control_points=X.astype(np.float32))
    for k in eh.FIELDS + ("normal",):
        assert getattr(out32, k).dtype == jnp.float32, (k, getattr(out32, k).dtype)
    ref = eh.evaluate_np(s, f, u, v, order=2)
    diag = eh.bbox_diag(X)
    np.testing.assert_allclose(np.asarray(out32.position), ref["position"], rtol=0, atol=1e-5 * diag)
    for k in eh.DERIVS:
        np.testing.assert_allclose(np.asarray(getattr(out32, k)), ref[k], rtol=0,
                                   atol=2e-5 * field_scale(ref[k]), err_msg=k)
    # the normal is ill-conditioned where du and dv are nearly parallel (next to valence-2
    # corners, where the edge-only rule rounds the corner off): compare where sin(du, dv) > 1e-2
    sin = np.linalg.norm(np.cross(ref["du"], ref["dv"]), axis=1) / np.maximum(
        np.linalg.norm(ref["du"], axis=1) * np.linalg.norm(ref["dv"], axis=1), 1e-300)
    well = sin > 1e-2
    assert well.sum() > len(f) // 2
    np.testing.assert_allclose(np.asarray(out32.normal)[well], ref["normal"][well], rtol=0, atol=1e-4)


# --------------------------------------------------------------------------- autodiff

AD_CASE = "planar_irregular"      # interior EVs 3 and 5, boundary 4, corners 2, triangles, a pentagon


@functools.lru_cache(maxsize=None)
def ad_queries(name=AD_CASE):
    """(face, u, v, inside): queries at and next to EVs and n-gon centres -- exactly at the EV
    corner, at 1e-300 from it, on the edges u = 0 / v = 0 next to it -- plus a few near and away
    from them; ``inside`` marks those at least 1e-3 inside the domain (finite differences)."""
    c = corpus.case(name)
    s = corpus.surface(name)
    vp, vu, vv, _, who = eh.vertex_corner_queries(name)
    evs = set(eh.ev_targets(c))
    f, u, v, inside = [], [], [], []
    rng = np.random.default_rng(7)
    near = 0
    for p, a, b, w in zip(vp, vu, vv, who):
        if not (w in evs or w < 0):
            continue
        da = 1.0 if a == 0.0 else -1.0
        db = 1.0 if b == 0.0 else -1.0
        if near < 6:                                           # near the EV, inside
            d = rng.uniform(1e-3, 0.05, 2)
            f.append(p), u.append(a + da * d[0]), v.append(b + db * d[1]), inside.append(True)
            near += 1
        if len(f) < 48:                                        # at the EV and on its edges
            f += [p] * 5
            u += [a, a + da * 1e-300, a, a + da * 0.3, a + da * 1e-300]
            v += [b, b, b + db * 0.3, b, b + db * 1e-300]
            inside += [False] * 5
    k = 64 - len(f)
    f += list(rng.integers(0, s.num_ptex, k))
    u += list(rng.uniform(0.05, 0.95, k))
    v += list(rng.uniform(0.05, 0.95, k))
    inside += [True] * k
    return np.array(f), np.array(u), np.array(v), np.array(inside)


def _all_fields(o):
    return jnp.concatenate([o.position, o.du, o.dv, o.duu, o.duv, o.dvv, o.normal], axis=1)


FIELD_COLS = {k: slice(3 * i, 3 * i + 3) for i, k in enumerate(eh.FIELDS + ("normal",))}


@functools.lru_cache(maxsize=None)
def ad_jacobians(name=AD_CASE):
    """Values (Q, 21) of every field at ad_queries, and their Jacobians w.r.t. (X, u, v) by
    jacfwd and by jacrev (one compilation each, shared by the autodiff tests)."""
    s = corpus.surface(name)
    X = jnp.asarray(np.asarray(corpus.case(name).vertices, dtype=np.float64))
    f, u, v, _ = ad_queries(name)

    def fn(Xc, uu, vv):
        return _all_fields(s.evaluate(f, uu, vv, order=2, control_points=Xc))

    args = (X, jnp.asarray(u), jnp.asarray(v))
    val = np.asarray(fn(*args))
    Jf = [np.asarray(a) for a in jax.jacfwd(fn, argnums=(0, 1, 2))(*args)]
    Jr = [np.asarray(a) for a in jax.jacrev(fn, argnums=(0, 1, 2))(*args)]
    return val, Jf, Jr, fn


def test_autodiff_control_points():
    """jacfwd, jacrev and central finite differences agree w.r.t. the control points (positions,
    derivatives and normals), all finite, EV corners included; the position Jacobian is the limit
    stencil."""
    s = corpus.surface(AD_CASE)
    X = np.asarray(corpus.case(AD_CASE).vertices, dtype=np.float64)
    f, u, v, _ = ad_queries()
    _, (Jf, _, _), (Jr, _, _), fn = ad_jacobians()
    assert np.all(np.isfinite(Jf)), "jacfwd w.r.t. X not finite"
    assert np.all(np.isfinite(Jr)), "jacrev w.r.t. X not finite"
    scale = np.abs(Jf).max()
    np.testing.assert_allclose(Jf, Jr, rtol=0, atol=1e-12 * scale)
    h = 1e-6
    Jd = np.zeros_like(Jf)
    for i in range(X.shape[0]):
        for k in range(3):
            E = np.zeros_like(X)
            E[i, k] = h
            Jd[:, :, i, k] = (np.asarray(fn(X + E, u, v)) - np.asarray(fn(X - E, u, v))) / (2 * h)
    np.testing.assert_allclose(Jf, Jd, rtol=0, atol=1e-6 * scale)
    fp, up, vp, _ = eh.pad_queries(f, u, v, buckets=(256,))      # the size test_limit_stencils uses
    st = s.limit_stencils(fp, up, vp, order=2).position.toarray()[:len(f)]
    for k in range(3):
        np.testing.assert_allclose(Jf[:, k, :, k], st, rtol=0, atol=1e-13)
        for m in range(3):
            if m != k:
                assert np.abs(Jf[:, k, :, m]).max() == 0.0


def test_autodiff_uv():
    """jacfwd and jacrev w.r.t. u and v are diagonal in the queries and equal the returned
    derivatives (d pos/du == du, d du/du == duu, d du/dv == d dv/du == duv, d dv/dv == dvv) at
    every query, EV corners included (where du, dv are returned as 0 and the position's
    derivative is 0 too); central finite differences agree inside the domain."""
    s = corpus.surface(AD_CASE)
    f, u, v, inside = ad_queries()
    Q = len(f)
    val, (_, Jfu, Jfv), (_, Jru, Jrv), _ = ad_jacobians()
    ref = {k: val[:, c] for k, c in FIELD_COLS.items()}
    for label, J in (("jacfwd u", Jfu), ("jacfwd v", Jfv), ("jacrev u", Jru), ("jacrev v", Jrv)):
        assert np.all(np.isfinite(J)), f"{label} not finite"
        off = J.copy()
        off[np.arange(Q), :, np.arange(Q)] = 0.0
        assert np.abs(off).max() == 0.0, f"{label}: queries depend on each other's (u, v)"
    du_ = {"u": (np.einsum("qkq->qk", Jfu), np.einsum("qkq->qk", Jru)),
           "v": (np.einsum("qkq->qk", Jfv), np.einsum("qkq->qk", Jrv))}
    checks = (("position", "u", "du"), ("position", "v", "dv"), ("du", "u", "duu"), ("du", "v", "duv"),
              ("dv", "u", "duv"), ("dv", "v", "dvv"))
    for num, wrt, den in checks:
        for mode, D in zip(("jacfwd", "jacrev"), du_[wrt]):
            np.testing.assert_allclose(D[:, FIELD_COLS[num]], ref[den], rtol=0,
                                       atol=1e-11 * field_scale(ref[den]),
                                       err_msg=f"{mode}: d {num}/d{wrt} vs {den}")
    # central finite differences (queries 1e-3 inside the domain)
    h = 1e-6
    m = inside

    def fd(a, b):    # the same kernel without range checks (the steps leave [0, 1] at EV corners)
        o = s._evaluate_unchecked(f, a, b, order=2)
        return {k: np.asarray(getattr(o, k)) for k in ("position", "du", "dv")}

    for wrt, (P, M) in (("u", (fd(u + h, v), fd(u - h, v))), ("v", (fd(u, v + h), fd(u, v - h)))):
        for num, w, den in checks:
            if w != wrt:
                continue
            np.testing.assert_allclose(((P[num] - M[num]) / (2 * h))[m], ref[den][m], rtol=0,
                                       atol=1e-5 * field_scale(ref[den][m]), err_msg=f"FD d {num}/d{wrt}")


@pytest.mark.parametrize("name", [AD_CASE, pytest.param("bfan7", marks=pytest.mark.slow),
                                  pytest.param("iev3", marks=pytest.mark.slow)])
def test_gradients_finite_at_extraordinary_vertices(name):
    """Values and Jacobians (forward and reverse mode) of every field, normals and second
    derivatives included, w.r.t. control points, u and v are finite exactly at EV corners, at
    u = 1e-300, on the edges u = 0 / v = 0 next to an EV and at n-gon centres (1, 1)."""
    _case_or_skip(name)
    f, u, v, _ = ad_queries(name)
    val, Jf, Jr, _ = ad_jacobians(name)
    assert np.all(np.isfinite(val))
    for mode, Js in (("jacfwd", Jf), ("jacrev", Jr)):
        for wrt, J in zip(("X", "u", "v"), Js):
            bad = np.flatnonzero(~np.isfinite(J.reshape(len(f), -1)).all(axis=1))
            assert not bad.size, (f"{mode} w.r.t. {wrt} not finite at queries {bad[:5]} "
                                  f"({f[bad[0]]}, {u[bad[0]]!r}, {v[bad[0]]!r})")


# --------------------------------------------------------------------------- jit / vmap

JIT_CASE = "planar_irregular"


def _padded_random(name, seed):
    """Random queries padded to a size this cage's kernel was compiled for already."""
    s = corpus.surface(name)
    f, u, v = random_queries(name, Q=64, seed=seed)
    seen = sorted(eh._SIZES_SEEN[(id(s), 2)])
    return eh.pad_queries(f, u, v, buckets=tuple(seen[:1]) or eh.BUCKETS)[:3]


def test_jit_and_vmap_match_eager():
    name = JIT_CASE
    s = corpus.surface(name)
    X = np.asarray(corpus.case(name).vertices, dtype=np.float64)
    eh.case_evaluation(name)
    f, u, v = _padded_random(name, 9)
    eager = eh.evaluate_np(s, f, u, v, order=2, control_points=X)
    jitted = jax.jit(lambda Xc: s.evaluate(f, u, v, order=2, control_points=Xc))(X)
    for k in eh.FIELDS + ("normal",):
        np.testing.assert_allclose(np.asarray(getattr(jitted, k)), eager[k], rtol=1e-14, atol=1e-14,
                                   err_msg=k)
    rng = np.random.default_rng(0)
    Xs = X[None] + 0.1 * rng.standard_normal((3,) + X.shape)
    batched = jax.vmap(lambda Xc: s.evaluate(f, u, v, order=2, control_points=Xc).duv)(jnp.asarray(Xs))
    for i in range(3):
        one = eh.evaluate_np(s, f, u, v, order=2, control_points=Xs[i])["duv"]
        np.testing.assert_allclose(np.asarray(batched[i]), one, rtol=1e-14, atol=1e-14)


def test_traced_face_ids_do_not_retrace():
    name = JIT_CASE
    s = corpus.surface(name)
    eh.case_evaluation(name)
    traces = 0

    def fn(ff, uu, vv):
        nonlocal traces
        traces += 1
        return s.evaluate(ff, uu, vv, order=2).position

    j = jax.jit(fn)
    _, u, v = _padded_random(name, 10)
    outs = []
    for seed in range(3):
        ff = np.random.default_rng(seed).integers(0, s.num_ptex, len(u))
        outs.append((ff, j(ff, u, v)))
    j(outs[0][0], u * 0.5, v)
    assert traces == 1, f"jit traced {traces} times for the same shapes"
    for ff, val in outs:
        np.testing.assert_allclose(np.asarray(val), eh.evaluate_np(s, ff, u, v, order=2)["position"],
                                   rtol=1e-14, atol=1e-14)


# --------------------------------------------------------------------------- bad input

BAD = [
    ("face", lambda P: ([0, 1, P + 3], [0.5] * 3, [0.5] * 3), 2, lambda P: str(P + 3)),
    ("negface", lambda P: ([0, -1, 0], [0.5] * 3, [0.5] * 3), 1, lambda P: "-1"),
    ("u<0", lambda P: ([0, 0, 0], [0.5, -0.25, 0.5], [0.5] * 3), 1, lambda P: "-0.25"),
    ("u>1", lambda P: ([0, 0, 0], [0.5, 0.5, 1.5], [0.5] * 3), 2, lambda P: "1.5"),
    ("v<0", lambda P: ([0, 0, 0], [0.5] * 3, [-1e-9, 0.5, 0.5]), 0, lambda P: "-1e-09"),
    ("v>1", lambda P: ([0, 0, 0], [0.5] * 3, [0.5, 1.25, 0.5]), 1, lambda P: "1.25"),
    ("nan u", lambda P: ([0, 0, 0], [0.5, 0.5, np.nan], [0.5] * 3), 2, lambda P: "nan"),
    ("inf v", lambda P: ([0, 0, 0], [0.5] * 3, [0.5, np.inf, 0.5]), 1, lambda P: "inf"),
]


@pytest.mark.parametrize("kind,make,index,value", BAD, ids=[b[0] for b in BAD])
def test_bad_queries_eager(kind, make, index, value):
    s = corpus.surface("torus")
    P = s.num_ptex
    f, u, v = make(P)
    for call in (lambda: s.evaluate(np.array(f), np.array(u), np.array(v), order=1),
                 lambda: s.evaluate(jnp.asarray(f), jnp.asarray(u), jnp.asarray(v), order=1),
                 lambda: s.limit_stencils(np.array(f), np.array(u), np.array(v), order=1)):
        with pytest.raises(ValueError) as info:
            call()
        msg = str(info.value)
        assert f"query {index}" in msg and value(P) in msg.lower(), msg


def test_plain_validity_agrees_with_the_full_check():
    """queries_plainly_valid (the copy-free min / max path of Surface's query checks) passes
    valid queries given as NumPy or JAX arrays of any integer / float width, and never passes
    what check_queries refuses (it then names the query)."""
    P = 10
    f, u, v = [0, 9, 3], [0.0, 1.0, 0.5], [0.5, 0.0, 1.0]
    for fd, ud in ((np.int32, np.float64), (np.int64, np.float32), (np.int16, np.float16)):
        for conv in (np.asarray, jnp.asarray):
            a = (conv(np.array(f, fd)), conv(np.array(u, ud)), conv(np.array(v, ud)))
            assert queries_plainly_valid(*a, P), (fd, ud, conv)
            check_queries(*a, P)
    for kind, make, _, _ in BAD:
        for conv in (np.asarray, jnp.asarray):
            a = tuple(conv(np.array(x)) for x in make(P))
            assert not queries_plainly_valid(*a, P), kind
            with pytest.raises(ValueError):
                check_queries(*a, P)
    # not strict: outside [0, 1] passes, non-finite does not
    assert queries_plainly_valid(f, [0.5, 1.5, -2.0], v, P, strict=False)
    assert not queries_plainly_valid(f, [0.5, np.inf, 0.0], v, P, strict=False)
    # compared in the caller's dtype: a long double just above 1 is outside [0, 1]
    if np.finfo(np.longdouble).eps < np.finfo(np.float64).eps:
        above = np.array([0.5, 0.5, np.nextafter(np.longdouble(1), np.longdouble(2))])
        assert not queries_plainly_valid(f, above, v, P)
        with pytest.raises(ValueError):
            check_queries(f, above, v, P)
    # left to the full check: float face ids, shapes that differ, empty batches
    assert not queries_plainly_valid(np.array([0.0, 1.0, 2.0]), u, v, P)
    assert not queries_plainly_valid(f, u[:2], v, P)
    assert not queries_plainly_valid([], [], [], P)


def test_bad_control_points_and_order():
    s = corpus.surface("torus")
    X = np.asarray(corpus.case("torus").vertices)
    f, u, v = np.array([0, 1]), np.array([0.2, 0.3]), np.array([0.4, 0.5])
    for bad in (X[:-1], X[:, :2], X[None]):
        with pytest.raises(ValueError, match=r"shape") as info:
            s.evaluate(f, u, v, control_points=bad)
        assert str(X.shape[0]) in str(info.value)
    for order in (3, -1):
        with pytest.raises(ValueError, match="order"):
            s.evaluate(f, u, v, order=order)
        with pytest.raises(ValueError, match="order"):
            s.limit_stencils(f, u, v, order=order)


def test_bad_queries_under_jit():
    """Under jax.jit the checks go through equinox.error_if: the call fails at run time with the
    hint in the message; good queries still pass through the same compiled function."""
    s = corpus.surface("torus")
    P = s.num_ptex
    j = jax.jit(lambda ff, uu, vv: s.evaluate(ff, uu, vv, order=0).position)
    good = j(np.array([0, 1, 2]), np.array([0.1, 0.2, 0.3]), np.array([0.4, 0.5, 0.6]))
    assert np.all(np.isfinite(np.asarray(good)))
    hints = {"face": ("range",), "negface": ("range",), "u<0": ("[0, 1]",), "u>1": ("[0, 1]",),
             "v<0": ("[0, 1]",), "v>1": ("[0, 1]",), "nan u": ("finite",), "inf v": ("finite",)}
    for kind, make, _, _ in BAD:
        f, u, v = make(P)
        with pytest.raises(Exception) as info:
            jax.block_until_ready(j(np.array(f), np.array(u, np.float64), np.array(v, np.float64)))
        msg = str(info.value)
        assert any(h in msg for h in hints[kind]), f"{kind}: {msg[:500]}"
        if kind.startswith(("u", "nan")):
            assert "u" in msg
