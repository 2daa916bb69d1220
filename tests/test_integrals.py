"""Integrals over the exact limit surface (ccjax._integrals.api): exactness, convergence,
invariances, the ring decomposition against an exact refinement step, gradients, bad input.

Surfaces are built once per module and every test reuses the compiled integrals (same
surface object, same static settings), so the file stays well under a minute.
"""

from __future__ import annotations

import functools

import numpy as np
import pytest

import corpus

ccjax = pytest.importorskip("ccjax")
jax = pytest.importorskip("jax")
import jax.numpy as jnp  # noqa: E402

from ccjax._integrals import api as I  # noqa: E402
from ccjax._integrals import quadrature  # noqa: E402



# --------------------------------------------------------------------------- fixtures

@functools.lru_cache(maxsize=None)
def surface(name):
    if name == "spot":
        return corpus.spot_surface()
    if name == "cube":
        c = corpus.jittered(corpus.cube(), scale=0.05, seed=1)
    elif name == "prism":
        c = corpus.jittered(corpus.capped_prism(), scale=0.05, seed=2)
    elif name == "planar":  # planar, EVs: interior 5 and 3, boundary 4, corners 2
        c = corpus.planar_irregular()
        rng = np.random.default_rng(3)
        v = c.vertices.copy()
        v[:, :2] += rng.uniform(-0.08, 0.08, (len(v), 2))
        c = corpus.CageCase(c.name, v, c.faces)
    elif name == "grid":
        c = corpus.grid(4, 3)
    elif name == "box":  # the cube without its top: open, boundary valence 3, interior EVs 3
        c = corpus.jittered(corpus.cube(), scale=0.05, seed=4)
        c = corpus.CageCase("box", c.vertices, [f for f in c.faces if f != [4, 5, 6, 7]])
    else:
        raise KeyError(name)
    return ccjax.Surface(ccjax.Cage(c.vertices, c.faces))


def X0(name):
    return jnp.asarray(surface(name).cage.vertices, jnp.float64)


def rotation(seed):
    q, r = np.linalg.qr(np.random.default_rng(seed).standard_normal((3, 3)))
    q = q * np.sign(np.diag(r))
    if np.linalg.det(q) < 0:
        q[:, 0] *= -1
    return q


def bspline_loop_area(P):
    """Area enclosed by the closed uniform cubic B-spline of the points P (L, 2), exactly:
    Green's theorem on every segment, a polynomial of degree 5, by 4-point Gauss-Legendre."""
    t, w = np.polynomial.legendre.leggauss(4)
    t, w = 0.5 * (t + 1), 0.5 * w
    s = 1 - t
    B = np.stack([s ** 3, 3 * t ** 3 - 6 * t ** 2 + 4, -3 * t ** 3 + 3 * t ** 2 + 3 * t + 1, t ** 3], 1) / 6
    D = np.stack([-0.5 * s * s, 1.5 * t * t - 2 * t, -1.5 * t * t + t + 0.5, 0.5 * t * t], 1)
    L = len(P)
    total = 0.0
    for i in range(L):
        Q = P[[(i + j) % L for j in range(4)]]
        x, dx = B @ Q, D @ Q
        total += 0.5 * np.sum(w * (x[:, 0] * dx[:, 1] - x[:, 1] * dx[:, 0]))
    return abs(total)


# --------------------------------------------------------------------------- exactness

@pytest.mark.parametrize("name", ["planar", "grid"])
def test_planar_area_is_the_area_inside_the_boundary_bspline(name):
    s = surface(name)
    loop = np.asarray(s.topology.boundary_loops[0])
    exact = bspline_loop_area(np.asarray(s.cage.vertices)[loop, :2])
    area = float(I.surface_area(s, order=4))
    assert abs(area - exact) <= 1e-12 * exact, (area, exact)
    if name == "planar":  # the ring series is summed to round-off: a deeper one changes nothing
        deeper = float(I.surface_area(s, order=4, depth=I.default_depth(s) + 20))
        assert abs(deeper - area) <= 1e-14 * exact


def test_cap_volume_of_a_planar_cage():
    s = surface("grid")
    r = I.integrals(s, quantities=("area", "volume"), order=4, reference=(0.3, -1.0, 2.0))
    # the cone from (., ., 2) over the plane z = 0 (normal +z): -(1/3) h A
    assert abs(float(r["volume"]) + 2.0 * float(r["area"]) / 3.0) <= 1e-13


# --------------------------------------------------------------------------- closed cages

@functools.lru_cache(maxsize=None)
def spot_by_order():
    s = surface("spot")
    return {q: {k: float(v) for k, v in I.integrals(s, quantities=("area", "volume"), order=q).items()}
            for q in (4, 8, 14)}


def test_spot_converges_with_quadrature_order():
    r = spot_by_order()
    errs = [abs(r[q]["area"] - r[14]["area"]) for q in (4, 8)]
    assert errs[0] > 100 * errs[1], errs
    assert errs[1] < 1e-8 * r[14]["area"]  # the default order (measured 6e-10)
    # the volume integrand is a polynomial of degree 8 per direction: exact from order 5
    assert abs(r[8]["volume"] - r[14]["volume"]) <= 1e-14 * r[14]["volume"]


def test_cube_converges_with_ring_depth():
    s = surface("cube")
    D = I.default_depth(s, ("area", "volume"))
    vals = {}
    for d in (6, D, D + 15):
        vals[d] = {k: float(v) for k, v in
                   I.integrals(s, quantities=("area", "volume"), order=6, depth=d).items()}
    for k in ("area", "volume"):
        e6 = abs(vals[6][k] - vals[D + 15][k])
        # geometric: the dropped tail after 6 levels ~ lambda_1^14 (lambda_1^2 = 0.168, N = 3)
        assert 1e-7 < e6 / abs(vals[D][k]) < 1e-4
        assert abs(vals[D][k] - vals[D + 15][k]) <= 1e-15 * abs(vals[D][k])


@pytest.mark.slow
def test_spot_against_a_fine_tessellation():
    """Triangulate a uniform grid of h = 1/n in every ptex face: area and volume errors are
    O(h^2); Richardson from n = 16, 32 removes the leading term."""
    s = surface("spot")
    exact = I.integrals(s, quantities=("area", "volume"), order=14)

    def tess(n):
        t = np.linspace(0.0, 1.0, n + 1)
        uu, vv = np.meshgrid(t, t, indexing="ij")
        P = s.num_ptex
        face = np.repeat(np.arange(P), (n + 1) ** 2)
        pos = np.asarray(s.evaluate(face, np.tile(uu.ravel(), P), np.tile(vv.ravel(), P),
                                    order=0).position).reshape(P, n + 1, n + 1, 3)
        a, b, c, d = pos[:, :-1, :-1], pos[:, 1:, :-1], pos[:, 1:, 1:], pos[:, :-1, 1:]
        area = 0.0
        vol = 0.0
        for p, q, r in ((a, b, c), (a, c, d)):
            cr = np.cross(q - p, r - p)
            area += 0.5 * np.linalg.norm(cr, axis=-1).sum()
            vol += np.einsum("...i,...i", p, np.cross(q, r)).sum() / 6.0
        return area, vol

    (a16, v16), (a32, v32) = tess(16), tess(32)
    for k, x16, x32 in (("area", a16, a32), ("volume", v16, v32)):
        ex = float(exact[k])
        err32 = abs(x32 - ex)
        assert 0.15 < err32 / abs(x16 - ex) < 0.35  # O(h^2): a quarter
        assert err32 < 1e-3 * abs(ex)
        rich = (4 * x32 - x16) / 3
        assert abs(rich - ex) < 0.1 * err32


def test_rigid_motion_and_scaling():
    s = surface("spot")
    X = X0("spot")
    q = ("area", "volume", "volume_moment", "willmore")
    f = jax.jit(lambda s, X: I.integrals(s, X, q))
    r0 = f(s, X)
    R = jnp.asarray(rotation(5))
    t = jnp.asarray([0.3, -2.0, 1.7])
    r1 = f(s, X @ R.T + t)
    r2 = f(s, 1.7 * X)
    A, V, W = float(r0["area"]), float(r0["volume"]), float(r0["willmore"])
    assert abs(float(r1["area"]) - A) <= 1e-13 * A
    assert abs(float(r1["volume"]) - V) <= 1e-13 * V
    assert abs(float(r1["willmore"]) - W) <= 1e-11 * W
    c0 = np.asarray(r0["volume_moment"]) / V
    c1 = np.asarray(r1["volume_moment"]) / float(r1["volume"])
    np.testing.assert_allclose(c1, np.asarray(R) @ c0 + np.asarray(t), atol=1e-13)
    assert abs(float(r2["area"]) - 1.7 ** 2 * A) <= 1e-13 * A * 1.7 ** 2
    assert abs(float(r2["volume"]) - 1.7 ** 3 * V) <= 1e-13 * V * 1.7 ** 3
    assert abs(float(r2["willmore"]) - W) <= 1e-11 * W  # scale invariant
    assert W >= 4 * np.pi  # Willmore: at least 4 pi on a closed surface


def test_moments_of_a_symmetric_cage():
    c = corpus.cube()
    s = ccjax.Surface(ccjax.Cage(c.vertices, c.faces))
    r = I.integrals(s, quantities=("volume", "volume_moment", "volume_second_moment",
                                   "area", "area_moment", "area_second_moment"), order=8)
    V, A = float(r["volume"]), float(r["area"])
    np.testing.assert_allclose(np.asarray(r["volume_moment"]) / V, [0.5] * 3, atol=1e-14)
    np.testing.assert_allclose(np.asarray(r["area_moment"]) / A, [0.5] * 3, atol=1e-14)
    for k, m in (("volume_second_moment", V), ("area_second_moment", A)):
        M = np.asarray(r[k]) / m - 0.25  # about the centroid
        np.testing.assert_allclose(M, M.T, atol=1e-14)
        np.testing.assert_allclose(np.diag(M), [M[0, 0]] * 3, atol=1e-14)
        np.testing.assert_allclose(M - np.diag(np.diag(M)), 0.0, atol=1e-14)  # cubic symmetry
        assert M[0, 0] > 0
    # central second moments of the solid: invariant under translation
    C0 = np.asarray(I.second_moments(s, kind="volume", central=True))
    C1 = np.asarray(I.second_moments(s, jnp.asarray(c.vertices) + 3.0, kind="volume", central=True))
    np.testing.assert_allclose(C1, C0, atol=1e-13)


# --------------------------------------------------------------------------- refinement

def test_ev_face_equals_its_four_subfaces_after_one_exact_step():
    """On a cage refined once (so its EV faces are eigen patches), the integral over an EV face
    equals the sum over its four children after one more exact Catmull-Clark step."""
    base = surface("prism")
    r1 = ccjax.refine(base.cage, 1)
    coarse = ccjax.Surface(r1.cage)
    r2 = ccjax.refine(r1.cage, 1)
    fine = ccjax.Surface(r2.cage)
    ref = np.array([0.1, 0.2, 0.5])
    q = ("area", "volume", "willmore")
    rc = I.integrals(coarse, quantities=q, per_face=True, reference=ref)
    rf = I.integrals(fine, quantities=q, per_face=True, reference=ref)
    ev = [p for p, kind, N in I.divergent_faces(coarse, "thin_plate")]  # faces at valence 5
    kinds = coarse.plan.leaf_kind[coarse.plan.lookup[:, 0, 0]]
    eig_faces = np.flatnonzero(kinds == 1)
    assert len(ev) >= 5 and set(ev) <= set(eig_faces)
    valence3 = sorted(set(eig_faces) - set(ev))[:4]
    for p in list(ev) + valence3:
        fu = np.array([0.25, 0.75, 0.75, 0.25])
        fv = np.array([0.25, 0.25, 0.75, 0.75])
        kids, *_ = r2.map_ptex(np.full(4, p), fu, fv)
        assert len(set(kids.tolist())) == 4
        for k in q:
            a = float(rc[k][p])
            b = float(np.sum(np.asarray(rf[k])[kids]))
            tol = 1e-14 * max(1.0, abs(a)) if k != "willmore" else 1e-12 * abs(a)
            assert abs(a - b) <= tol, (p, k, a, b)


def test_per_face_sums_to_total():
    s = surface("cube")
    tot = I.integrals(s, quantities=("area", "volume"), order=6)
    pf = I.integrals(s, quantities=("area", "volume"), order=6, per_face=True)
    for k in tot:
        assert pf[k].shape == (s.num_ptex,)
        assert abs(float(jnp.sum(pf[k])) - float(tot[k])) <= 1e-14 * abs(float(tot[k]))


# --------------------------------------------------------------------------- gradients

def test_gradients_against_central_differences():
    s = surface("cube")
    X = X0("cube")
    q = ("area", "volume", "willmore", "thin_plate")

    def vec(X, s):
        r = I.integrals(s, X, q, order=6)
        return jnp.stack([r[k] for k in q])

    J = jax.jit(jax.jacrev(vec))(X, s)  # (4, V, 3)
    assert np.all(np.isfinite(np.asarray(J)))
    f = jax.jit(vec)
    D = jnp.asarray(np.random.default_rng(7).standard_normal(X.shape))
    h = 1e-5
    fd = (np.asarray(f(X + h * D, s)) - np.asarray(f(X - h * D, s))) / (2 * h)
    ad = np.einsum("qvc,vc->q", np.asarray(J), np.asarray(D))
    np.testing.assert_allclose(ad, fd, rtol=2e-8, atol=1e-9)


def test_volume_gradient_is_the_normal_field_against_the_limit_stencils():
    """grad_X V = integral of (Xu x Xv) du dv weighted by the position stencils (exact for a
    quadrature that integrates the polynomial volume integrand exactly, order >= 5)."""
    s = surface("cube")
    X = X0("cube")
    order = 5
    V, g = jax.value_and_grad(lambda X: I.enclosed_volume(s, X, order=order))(X)
    g = np.asarray(g)
    face, u, v, w = I.quadrature_points(s, order=order)
    e = s.evaluate(face, u, v, order=1, control_points=X)
    N = np.cross(np.asarray(e.du), np.asarray(e.dv)) * w[:, None]
    st = s.limit_stencils(face, u, v, order=0)
    g2 = st.position.T @ N
    np.testing.assert_allclose(g, g2, rtol=0, atol=1e-13 * np.abs(g).max())
    # and the rule itself is the integrator's: the same volume from the kernel's values
    P = np.asarray(e.position) - np.asarray(X).mean(axis=0)
    assert abs(float(np.sum(P * N)) / 3.0 - float(V)) < 1e-14


def test_float32():
    s = surface("cube")
    X = X0("cube")
    a64 = float(I.surface_area(s, X, order=6))
    a32 = I.surface_area(s, X.astype(jnp.float32), order=6)
    assert a32.dtype == jnp.float32
    assert abs(float(a32) - a64) < 1e-5 * a64
    assert I.default_depth(s, ("area",), np.float32) < I.default_depth(s, ("area",))


def test_custom_integrand():
    s = surface("cube")
    X = X0("cube")

    def dA(e):
        return jnp.linalg.norm(jnp.cross(e.du, e.dv))

    assert abs(float(I.integrate(s, dA, X, order=6)) - float(I.surface_area(s, X, order=6))) < 1e-13

    def tp(e):
        return jnp.sum(e.duu ** 2) + 2 * jnp.sum(e.duv ** 2) + jnp.sum(e.dvv ** 2)

    a = float(I.integrate(s, tp, X, derivatives=2, order=6, depth=I.default_depth(s, ("thin_plate",))))
    assert abs(a - float(I.thin_plate_energy(s, X, order=6))) < 1e-12 * a


# --------------------------------------------------------------------------- bad input

def test_bad_input():
    cube, box, spot = surface("cube"), surface("box"), surface("spot")
    with pytest.raises(I.IntegralError, match="reference"):
        I.enclosed_volume(box)
    with pytest.raises(I.IntegralError, match="reference"):
        I.centroid(box)
    assert np.isfinite(float(I.enclosed_volume(box, reference=(0.5, 0.5, 1.0), order=4)))
    for bad in (0, -3, 2.5, True, "8"):
        with pytest.raises(I.IntegralError, match="order"):
            I.surface_area(cube, order=bad)
    with pytest.raises(I.IntegralError, match="depth"):
        I.surface_area(cube, depth=0)
    with pytest.raises(I.IntegralError, match="unknown quantity"):
        I.integrals(cube, quantities=("areas",))
    with pytest.raises(I.IntegralError, match="reference"):
        I.integrals(box, quantities=("volume",), reference=(1.0, 2.0))
    with pytest.raises(I.IntegralError, match=r"thin_plate.*infinite.*interior valence [56]"):
        I.thin_plate_energy(spot)
    with pytest.raises(I.IntegralError, match=r"willmore.*infinite.*boundary valence 2"):
        I.willmore_energy(surface("grid"))

    def uses_duu(e):
        return jnp.sum(e.duu * e.duu)

    with pytest.raises(I.IntegralError, match="derivatives=2"):
        I.integrate(cube, uses_duu, order=2)
    with pytest.raises(ValueError, match="control_points"):
        I.surface_area(cube, np.zeros((3, 3)))


def test_divergence_criteria():
    """Thin plate: converges only at interior valence 3 (4 lambda^2 = 0.67) and at corners;
    Willmore: diverges at boundary valences 2 and 5. Checked on the rings themselves."""
    from ccjax._eigen import tables as _tables

    rates = quadrature._table_rates
    assert rates(_tables.interior_table(3))["thin_plate"] == pytest.approx(0.6727, abs=1e-4)
    for N in (5, 6, 8):
        assert rates(_tables.interior_table(N))["thin_plate"] == np.inf
    for N in (4, 6, 7):
        assert rates(_tables.boundary_table(N, 0))["thin_plate"] == np.inf
    assert rates(_tables.boundary_table(2, 0))["thin_plate"] < 1
    for N in (2, 5):
        assert rates(_tables.boundary_table(N, 0))["willmore"] == np.inf
    for N in (3, 5, 8, 12):
        assert rates(_tables.interior_table(N))["willmore"] < 1
    # measured: the Willmore rings at a generic valence-2 corner grow; at the valence-3 cube
    # corners they shrink like the eigenvalue estimate
    s = surface("cube")
    _, rings = I.integrals(s, quantities=("willmore",), order=4, depth=30, return_rings=True)
    w = np.asarray(rings)[:, 0]
    assert 0.1 < w[20] / w[19] < rates(_tables.interior_table(3))["willmore"] * 1.1


def test_inside_jit_on_a_fresh_surface():
    # the ring integrator's layout is built on first use: that use may be inside a user's jit
    c = corpus.jittered(corpus.cube(), scale=0.05, seed=1)
    fresh = ccjax.Surface(ccjax.Cage(c.vertices, c.faces))
    X = jnp.asarray(fresh.cage.vertices, jnp.float64)
    a = jax.jit(lambda X: I.integrals(fresh, X, ("area",), order=4)["area"])(X)
    assert abs(float(a) - float(I.surface_area(surface("cube"), X, order=4))) < 1e-12 * float(a)
