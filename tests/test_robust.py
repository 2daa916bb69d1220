"""No silent wrong answers (issue 14): queries checked before any cast (x64 on and off),
scale-free normals, curvature and projection, normals near boundary valence-2 corners,
forward-mode derivatives of normals near extraordinary vertices, fit and project on extreme
data. Reproducers of the issue are tests here."""

import dataclasses
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import ccjax
import corpus

SHAPES = Path(__file__).resolve().parents[2] / "shared" / "reference" / "opensubdiv_shapes"

QUAD = ccjax.Cage(np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], float), [[0, 1, 2, 3]])


def _shape(name):
    path = SHAPES / f"{name}.obj"
    if not path.is_file():
        pytest.skip(f"{path} missing")
    return ccjax.read_obj(path, ignore_tags=True)


@pytest.fixture(scope="module")
def quad():
    return ccjax.Surface(QUAD)


# --------------------------------------------------------------------------- queries

# (face, u, v, words the message must hold): each would be evaluated as a different, valid
# query if it were cast to int32 / float32 first
NARROWING = [
    (2 ** 32 + 3, 0.5, 0.5, ("4294967299", "range")),
    (2 ** 31, 0.5, 0.5, ("2147483648", "range")),
    (1e10, 0.5, 0.5, ("10000000000", "range")),
    (np.inf, 0.5, 0.5, ("inf", "integer")),
    (0.5, 0.5, 0.5, ("0.5", "integer")),
    (0, 1 + 2.2e-16, 0.5, ("1.0000000000000002", "[0, 1]")),
    (0, -1e-300, 0.5, ("-1e-300", "[0, 1]")),
    (0, 0.5, np.nextafter(1.0, 2.0), ("1.0000000000000002", "[0, 1]")),
]


@pytest.mark.parametrize("x64", [False, True], ids=["x64-off", "x64-on"])
@pytest.mark.parametrize("face,u,v,words", NARROWING, ids=[str(i) for i in range(len(NARROWING))])
def test_queries_checked_before_narrowing(quad, x64, face, u, v, words):
    with jax.enable_x64(x64):
        for call in (quad.evaluate, quad.limit_stencils):
            with pytest.raises(ValueError) as info:
                call(np.array([0, face]), np.array([0.5, u]), np.array([0.5, v]))
            msg = str(info.value)
            assert "query 1" in msg and all(w in msg for w in words), msg
            assert "np.float64" not in msg, msg


@pytest.mark.parametrize("what,arrays,words", [
    ("bool face", (np.array([True]), np.array([0.5]), np.array([0.5])), ("face", "bool")),
    ("complex u", (np.array([0]), np.array([0.5 + 1j]), np.array([0.5])), ("u", "complex")),
    ("string v", (np.array([0]), np.array([0.5]), np.array(["0.5"])), ("v",)),
    ("object face", (np.array([0], object), np.array([0.5]), np.array([0.5])), ("face",)),
    ("2-D face", (np.zeros((1, 1), int), np.array([0.5]), np.array([0.5])), ("1-D",)),
])
def test_query_types_refused(quad, what, arrays, words):
    with pytest.raises(ValueError) as info:
        quad.evaluate(*arrays)
    assert all(w in str(info.value) for w in words), str(info.value)


def test_good_queries_of_every_dtype_agree(quad):
    """Integral ids of any integer dtype, u, v of any real dtype, lists: same result as
    int64 / float64 (with x64 off, as float32 of the same query)."""
    ref = np.asarray(quad.evaluate(np.array([0, 0]), np.array([0.25, 0.5]),
                                   np.array([0.75, 0.125])).position)
    for fd in (np.int8, np.uint16, np.int32, np.uint64, np.float32, np.float64):
        for ud in (np.float16, np.float32, np.float64, np.int64):
            uu = np.array([0.25, 0.5]) if ud != np.int64 else np.array([0, 1])
            r = quad.evaluate(np.array([0, 0], fd), uu.astype(ud), np.array([0.75, 0.125]))
            want = ref if ud != np.int64 else np.asarray(quad.evaluate(
                np.array([0, 0]), np.array([0.0, 1.0]), np.array([0.75, 0.125])).position)
            np.testing.assert_allclose(np.asarray(r.position), want, rtol=0, atol=1e-15)
    with jax.enable_x64(False):
        r = quad.evaluate([0, 0], [0.25, 0.5], [0.75, 0.125])
        assert r.position.dtype == jnp.float32
        np.testing.assert_allclose(np.asarray(r.position), ref, atol=1e-6)


# --------------------------------------------------------------------------- scale

SCALES64 = [1e-150, 1e-80, 1e80, 1e150]


@pytest.fixture(scope="module")
def spot_queries():
    s = corpus.surface("capped_prism")
    rng = np.random.default_rng(4)
    f = rng.integers(0, s.num_ptex, 12)
    u, v = rng.random(12), rng.random(12)
    u[:3], v[:3] = 0.0, 0.0  # at vertices (extraordinary ones included)
    u[3:5], v[3:5] = 1e-9, 2e-9  # deep
    return f, u, v


@pytest.mark.parametrize("scale", SCALES64)
def test_normals_and_curvature_do_not_depend_on_scale(spot_queries, scale):
    """A cage scaled by 1e-150 .. 1e150 (float64) gives the same normals, principal directions
    and scaled curvatures (today's zero / NaN normals at 1e80, 1e200 were the reproducer)."""
    s = corpus.surface("capped_prism")
    X = np.asarray(corpus.case("capped_prism").vertices, np.float64)
    f, u, v = spot_queries
    r0, c0 = s.evaluate(f, u, v, order=2), ccjax.curvature(s, f, u, v)
    r = s.evaluate(f, u, v, order=2, control_points=X * scale)
    c = ccjax.curvature(s, f, u, v, control_points=X * scale)
    np.testing.assert_allclose(np.asarray(r.normal), np.asarray(r0.normal), atol=1e-13)
    np.testing.assert_allclose(np.asarray(r.position) / scale, np.asarray(r0.position),
                               rtol=1e-13, atol=1e-13)
    np.testing.assert_allclose(np.asarray(c.k1) * scale, np.asarray(c0.k1), rtol=1e-10,
                               atol=1e-10)
    np.testing.assert_allclose(np.abs(np.sum(np.asarray(c.d1) * np.asarray(c0.d1), -1)), 1.0,
                               atol=1e-10)


@pytest.mark.parametrize("scale", [1e-18, 1e18])
def test_float32_normals_at_extreme_scales(spot_queries, scale):
    s = corpus.surface("capped_prism")
    X = np.asarray(corpus.case("capped_prism").vertices, np.float64)
    f, u, v = spot_queries
    n0 = np.asarray(s.evaluate(f, u, v, order=1).normal)
    n = np.asarray(s.evaluate(f, u, v, order=1,
                              control_points=(X * scale).astype(np.float32)).normal)
    np.testing.assert_allclose(n, n0, atol=2e-5)


# --------------------------------------------------------------------------- corners

@pytest.mark.parametrize("e", [1e-4, 1e-12, 1e-20, 1e-30, 1e-100, 1e-200])
def test_single_quad_corner_normal(quad, e):
    """At a boundary vertex of valence 2, du -> -dv: du x dv cancels; the normal near the
    corner must still be the plane's (a zero normal at 1e-20 was the reproducer)."""
    q = np.array([0, 0, 0, 0]), np.array([e, 1 - e, 1 - e, e]), np.array([e, e, 1 - e, 1 - e])
    n = np.asarray(quad.evaluate(*q, order=1).normal)
    np.testing.assert_allclose(n, np.tile([0.0, 0.0, 1.0], (4, 1)), atol=1e-14)


@pytest.fixture(scope="module")
def gregory2():
    cage = _shape("catmark_gregory_test2")
    s = ccjax.Surface(cage)
    P = s.num_ptex
    cs = np.array([[0, 0], [1, 0], [1, 1], [0, 1]], float)
    return s, np.repeat(np.arange(P), 4), np.tile(cs[:, 0], P), np.tile(cs[:, 1], P)


@pytest.mark.parametrize("dtype", [np.float64, np.float32])
def test_normals_continuous_at_every_corner(gregory2, dtype):
    """catmark_gregory_test2 (valence-2 boundary corners, boundary and interior EVs): the
    normal at distance 1e-4 .. 1e-30 from every ptex corner stays within round-off of the
    normal at the corner (its sign flipped at 1e-18 before)."""
    s, f, cu, cv = gregory2
    X = np.asarray(s.cage.vertices, dtype)
    n0 = np.asarray(s.evaluate(f, cu, cv, order=1, control_points=X).normal, np.float64)
    tol = 1e-9 if dtype == np.float64 else 2e-5
    for e in (1e-6, 1e-10, 1e-18, 1e-30):
        uu, vv = np.abs(cu - e), np.abs(cv - e)
        n = np.asarray(s.evaluate(f, uu, vv, order=1, control_points=X).normal, np.float64)
        dot = np.sum(n * n0, -1)
        # the normal moves by O(e log e) near a valence-2 corner; 1e-6 allows ~1e-5
        bound = tol + (30 * e if e > 1e-12 else 0.0)
        assert dot.min() > 1 - bound, (e, dtype, int(np.argmin(dot)), dot.min())


# --------------------------------------------------------------------------- forward mode

@pytest.fixture(scope="module")
def pole64():
    cage = _shape("catmark_pole64")
    s = ccjax.Surface(cage)
    fv = np.asarray(cage.face_vertices)
    pole = int(np.argmax(np.bincount(fv)))
    sizes = np.asarray(cage.face_sizes)
    base = np.concatenate([[0], np.cumsum(np.where(sizes == 4, 1, sizes))])
    fi = next(i for i, fc in enumerate(cage.faces) if pole in list(fc))
    k = list(cage.faces[fi]).index(pole)
    return s, int(base[fi] + (0 if sizes[fi] == 4 else k))


@pytest.mark.parametrize("dtype,e", [(np.float64, 1.3 * 2.0 ** -30), (np.float64, 2.0 ** -58),
                                     (np.float32, 2.0 ** -20), (np.float32, 2.0 ** -60)])
def test_forward_mode_normal_derivatives_near_pole(pole64, dtype, e):
    """jacfwd of the normal near a valence-64 vertex equals jacrev (it was 50 % off at
    1.3 2^-30 and 13.5 for a true ~0 at 2^-58; NaN / -inf in float32 at 2^-60); the
    component along the normal (here n_y ~ -1) has a derivative of ~0."""
    s, f = pole64
    X = jnp.asarray(s.cage.vertices, dtype)
    e = dtype(e)

    def normal(X, u, v):
        return s.evaluate(jnp.array([f]), jnp.stack([u]), jnp.stack([v]), order=1,
                          control_points=X).normal[0]

    jf = jax.jacfwd(normal, argnums=(0, 1, 2))(X, e, e)
    jr = jax.jacrev(normal, argnums=(0, 1, 2))(X, e, e)
    if dtype == np.float64:
        n = np.asarray(normal(X, e, e))
        along = np.asarray(jf[1]) @ n  # d|n|^2 / 2 = n . dn = 0
        assert abs(along) < 1e-12 * max(np.abs(np.asarray(jf[1])).max(), 1.0), along
    for a, b in zip(jf, jr):
        a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
        assert np.all(np.isfinite(a)) and np.all(np.isfinite(b))
        # float32 near 2^-60: both are dominated by round-off of ~eps 2^n (finite, equal)
        tol = (1e-12 if dtype == np.float64 else 2e-3) * max(np.abs(b).max(), 1.0)
        np.testing.assert_allclose(a, b, rtol=0, atol=tol)


# --------------------------------------------------------------------------- project / fit

def test_project_far_and_extreme_points():
    """Finite far points (1e155, 1e300) project without an IndexError (the KD-tree's squared
    distance overflowed) and report their true distance; a 1e150-scaled cage projects as
    the unscaled one."""
    s = corpus.surface("capped_prism")
    X = np.asarray(corpus.case("capped_prism").vertices, np.float64)
    far = np.array([[1e155, 0.0, 0.0], [1e300, -1e300, 0.0]])
    p = ccjax.project(s, far)
    np.testing.assert_allclose(p.distance, [1e155, np.sqrt(2) * 1e300], rtol=1e-6)
    assert np.all(np.isfinite(p.position)) and np.all(np.isfinite(p.normal))
    pts = X[:5] * 1.1 + 0.01
    p0 = ccjax.project(s, pts)
    for scale in (2.0 ** -500, 1e150):
        p1 = ccjax.project(s, pts * scale, control_points=X * scale)
        np.testing.assert_allclose(p1.distance / scale, p0.distance, rtol=1e-9)
        np.testing.assert_array_equal(p1.face, p0.face)


def test_project_refuses_non_numeric_points():
    s = corpus.surface("capped_prism")
    with pytest.raises(ValueError, match="numeric"):
        ccjax.project(s, np.array([["a", "b", "c"]]))


def test_fit_never_reports_success_with_non_finite_results():
    s = corpus.surface("capped_prism")
    r = ccjax.fit(s, np.array([[1e200, 0, 0], [0, 1e200, 0.0]]), max_iterations=2)
    assert np.isfinite(r.rms) and np.all(np.isfinite(r.control_points))
    assert not (r.converged and not np.isfinite(r.rms))
    with pytest.raises(ValueError, match="all zero"):
        ccjax.fit(s, np.arange(15.0).reshape(5, 3), weights=np.zeros(5), max_iterations=1)


def test_fit_reports_failure_on_non_finite_residual(monkeypatch):
    """If the final distances are not finite, fit says "failed" and converged is False
    (it said "residual below atol" with NaN rms and NaN control points before)."""
    import ccjax._fit.api as F

    s = corpus.surface("capped_prism")
    X = np.asarray(corpus.case("capped_prism").vertices, np.float64)
    real = F.project

    def final_nan(surface, pts, X, init=None, **kw):
        pr = real(surface, pts, X, init=init, **kw)
        if init is not None:  # the final warm-started projection
            pr = dataclasses.replace(pr, distance=np.full_like(pr.distance, np.nan))
        return pr

    monkeypatch.setattr(F, "project", final_nan)
    r = ccjax.fit(s, X * 1.01, max_iterations=1)
    assert not r.converged and r.message.startswith("failed: non-finite"), r.message
