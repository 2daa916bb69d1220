"""Fitting open cages (issue 6): the edge model of the boundary, and the basin helpers
(continuation, global re-projection, fold detection)."""

import numpy as np
import pytest
import scipy.integrate
import scipy.spatial
import scipy.stats

import ccjax
from ccjax import builtin_cage, fit
from ccjax._fit.edge import edge_posterior
from ccjax._fit.problem import folded_fraction
from ccjax._apps.scatter import AreaSampler
from ccjax._mesh.walk import ts_to_uv, walk_tables


def _posterior_by_quadrature(x, a, D, sigma):
    """Mean and variance of p(e) ~ prod Phi((e - x_i) / sigma) exp(-a e) on e > -D, by
    adaptive quadrature (independent of the grid in ``edge_posterior``)."""
    def dens(e):
        return np.exp(np.sum(scipy.stats.norm.logcdf((e - x) / sigma)) - a * (e - ref))

    ref = max(x.max(), -D) if x.size else -D
    hi = ref + 40 * sigma + 40 / a
    pts = [ref] if ref > -D else None
    z = scipy.integrate.quad(dens, -D, hi, points=pts, limit=400)[0]
    m1 = scipy.integrate.quad(lambda e: e * dens(e), -D, hi, points=pts, limit=400)[0] / z
    m2 = scipy.integrate.quad(lambda e: (e - m1) ** 2 * dens(e), -D, hi, points=pts,
                              limit=400)[0] / z
    return m1, m2


def test_edge_posterior_matches_quadrature():
    rng = np.random.default_rng(0)
    sigma = 1e-3
    windows = []
    for n, D in ((12, 0.03), (4, 0.02), (1, 0.05), (0, 0.04), (30, 0.01)):
        x = -rng.random(n) * D + rng.normal(scale=sigma, size=n)
        windows.append((x[x > -D], D))
    j = np.concatenate([np.full(x.size, k) for k, (x, _) in enumerate(windows)]).astype(int)
    x = np.concatenate([x for x, _ in windows])
    D = np.array([d for _, d in windows])
    a = np.array([max(x.size, 2) / d for x, d in windows])
    e, var = edge_posterior(j, x, len(windows), a, D, sigma)
    for k, (xk, Dk) in enumerate(windows):
        m, v = _posterior_by_quadrature(xk, a[k], Dk, sigma)
        assert abs(e[k] - m) <= 1e-3 * np.sqrt(v), (k, e[k], m)
        assert abs(var[k] / v - 1) <= 1e-2, (k, var[k], v)
    # no density or no depth: no estimate
    e, var = edge_posterior(np.zeros(0, int), np.zeros(0), 2, np.array([0.0, 5.0]),
                            np.array([0.1, 0.0]), sigma)
    assert np.all(np.isnan(e)) and np.all(np.isnan(var))


def test_edge_posterior_mean_is_unbiased_where_the_outermost_point_is_not():
    """Uniform points up to an edge at 0 plus noise: the posterior mean of the edge centres on
    0; the outermost point sits about 1/a inside it."""
    rng = np.random.default_rng(1)
    J, n, D, sigma = 400, 10, 0.04, 1e-3
    x = -rng.random((J, n)) * D + rng.normal(scale=sigma, size=(J, n))
    j = np.repeat(np.arange(J), n)
    keep = x.ravel() > -D
    a = np.full(J, n / D)
    e, var = edge_posterior(j[keep], x.ravel()[keep], J, a, np.full(J, D), sigma)
    se = np.sqrt(np.mean(var) / J)
    assert abs(e.mean()) <= 4 * se, (e.mean(), se)
    assert x.max(axis=1).mean() <= -0.5 * D / n  # the bias the mean avoids
    # the weights K = sigma^2 / var are conservative: the estimates spread no more than the
    # posterior variance says (here about 0.65 of it)
    assert 0.4 <= np.var(e) / np.mean(var) <= 1.0


def _sheet(k=4, seed=0):
    """An open, gently curved k x k quad sheet (4 valence-2 corners), jittered in the plane."""
    g = np.linspace(0, 1, k + 1)
    X, Y = np.meshgrid(g, g, indexing="ij")
    v = np.stack([X.ravel(), Y.ravel(), 0.15 * np.sin(2 * X.ravel()) * np.cos(3 * Y.ravel())], 1)
    v[:, :2] += 0.03 * np.random.default_rng(seed).normal(size=(v.shape[0], 2))
    f = [[i * (k + 1) + j, (i + 1) * (k + 1) + j, (i + 1) * (k + 1) + j + 1, i * (k + 1) + j + 1]
         for i in range(k) for j in range(k)]
    return ccjax.Cage(v, f)


def test_edge_model_puts_the_boundary_at_the_data_edge():
    cage = _sheet()
    s = ccjax.Surface(cage)
    smp = AreaSampler(s).sample(3000, seed=1)
    clean = np.asarray(s.evaluate(smp.face, smp.u, smp.v, order=0).position)
    sigma = 2e-3 * np.linalg.norm(np.ptp(clean, axis=0))
    rng = np.random.default_rng(2)
    pts = clean + rng.normal(scale=sigma, size=clean.shape)
    X0 = cage.vertices + rng.normal(scale=2 * sigma, size=cage.vertices.shape)
    T = walk_tables(s.topology)
    bp, be = np.nonzero(T.boundary)
    t = np.linspace(0, 1, 400)
    f2, e2 = np.repeat(bp, t.size), np.repeat(be, t.size)
    u2, v2 = ts_to_uv(e2, np.tile(t, bp.size), np.zeros(f2.size))
    tree = scipy.spatial.cKDTree(np.asarray(s.evaluate(f2, u2, v2, order=0).position))
    out = {}
    for model in ("cover", "edge"):
        res = fit(s, pts, control_points=X0, regularization=0.0, max_iterations=30,
                  boundary=model, continuation=None)  # a start near the data
        assert res.options.boundary == model
        assert res.rms <= 1.05 * sigma  # both reach the noise floor ...
        curve = np.asarray(s.evaluate(f2[::10], u2[::10], v2[::10], order=0,
                                      control_points=res.control_points).position)
        d, _ = tree.query(curve)
        out[model] = (np.sqrt(np.mean(d ** 2)) / sigma, d.max() / sigma)
    # ... but only the edge model puts the boundary curve where the data ends
    assert out["edge"][0] <= 2.0 and out["edge"][1] <= 5.0, out
    assert out["cover"][0] >= 2 * out["edge"][0], out


def test_continuation_recovers_a_folded_start():
    cage = ccjax.read_obj(builtin_cage("spot"))
    s = ccjax.Surface(cage)
    rng = np.random.default_rng(0)
    f = rng.integers(0, s.num_ptex, 2000)
    pts = np.asarray(s.evaluate(f, rng.random(2000), rng.random(2000), order=0).position)
    diag = np.linalg.norm(np.ptp(pts, axis=0))
    X0 = cage.vertices + np.random.default_rng(100).normal(scale=0.02 * diag,
                                                           size=cage.vertices.shape)
    assert folded_fraction(s, cage.vertices) == 0.0
    assert folded_fraction(s, X0) > 0.01  # the start folds over ("auto": continuation on)
    res = fit(s, pts, control_points=X0, regularization=0.0, max_iterations=300, ftol=1e-12)
    assert res.rms <= 1e-10 * diag, res.rms / diag
    assert folded_fraction(s, res.control_points) == 0.0
    assert not res.folded_faces(s).any() and res.folded_faces().shape == (s.num_ptex,)


def test_fit_option_errors():
    cage = _sheet(2)
    s = ccjax.Surface(cage)
    pts = np.asarray(s.evaluate([0, 1, 2, 3], [0.5] * 4, [0.5] * 4, order=0).position)
    cases = [(dict(boundary="tight"), "boundary must be one of"),
             (dict(boundary="edge", method="alternating"), "needs method='lifted'"),
             (dict(boundary="edge", solver="optimistix"), "needs method='lifted'"),
             (dict(boundary_samples=0), "boundary_samples"),
             (dict(continuation="always"), "continuation must be"),
             (dict(continuation=-1.0), "continuation must be"),
             (dict(reproject_every=-2), "reproject_every"),
             (dict(continuation=0.1, method="alternating"), "continuation needs"),
             (dict(reproject_every=5, solver="optimistix"), "reproject_every needs")]
    for kw, words in cases:
        with pytest.raises(ValueError, match=words):
            fit(s, pts, **kw)


def test_edge_windows_skip_zero_weight_points():
    import jax.numpy as jnp

    from ccjax._fit.edge import EdgeModel

    cage = _sheet(2)
    s = ccjax.Surface(cage)
    rng = np.random.default_rng(3)
    f, u, v = rng.integers(0, s.num_ptex, 400), rng.random(400), rng.random(400)
    pts = np.asarray(s.evaluate(f, u, v, order=0).position)
    E = EdgeModel(walk_tables(s.topology), s.topology)
    X = jnp.asarray(cage.vertices)
    counted = E.rows(s, X, pts, f, u, v, 1e-3, wts=np.ones(400))[-1]["points"]
    assert counted > 0
    w = np.ones(400)
    w[:200] = 0.0
    half = E.rows(s, X, pts, f, u, v, 1e-3, wts=w)[-1]["points"]
    assert 0 < half < counted
    assert E.rows(s, X, pts, f, u, v, 1e-3, wts=np.zeros(400))[-1]["points"] == 0


def test_coverage_rows_zero_on_the_data_and_the_excess_distance_off_it():
    """The surface-to-data rows (``_fit.coverage``): a surface through dense data has no row
    beyond reach (the term is exactly zero there); the same flat sheet lifted by delta along
    its normal above its data has every sample beyond reach, each row's residual the excess
    distance delta - reach along the normal, and the row weights sum to ``weight`` x the
    data weights."""
    import jax.numpy as jnp

    from ccjax._fit.coverage import REACH, Coverage

    g = np.linspace(0, 1, 5)
    X, Y = np.meshgrid(g, g, indexing="ij")
    v = np.stack([X.ravel(), Y.ravel(), 0 * X.ravel()], 1)
    f = [[i * 5 + j, (i + 1) * 5 + j, (i + 1) * 5 + j + 1, i * 5 + j + 1]
         for i in range(4) for j in range(4)]
    s = ccjax.Surface(ccjax.Cage(v, f))
    smp = AreaSampler(s).sample(4000, seed=3)
    pts = np.asarray(s.evaluate(smp.face, smp.u, smp.v, order=0).position)
    wts = np.ones(len(pts))
    cov = Coverage(s, pts, wts, weight=2.0)
    assert 0.005 < cov.spacing < 0.02 and cov.reach == REACH * cov.spacing
    assert np.all(cov.local_reach >= cov.reach) and np.median(cov.local_reach) < 3 * cov.reach
    _, metric, info = cov.rows(s, jnp.asarray(v))
    assert info["far"] == 0 and not metric.any()
    delta = 10 * cov.reach
    lifted = v + [0.0, 0.0, delta]
    target, metric, info = cov.rows(s, jnp.asarray(lifted))
    pos = np.asarray(s.evaluate(cov.face, cov.u, cov.v, order=0, control_points=lifted).position)
    inner = (pos[:, 0] > 0.1) & (pos[:, 0] < 0.9) & (pos[:, 1] > 0.1) & (pos[:, 1] < 0.9)
    assert info["far"] == cov.size
    r = np.einsum("kij,kj->ki", metric, pos - target)
    k = np.einsum("kii->k", metric) ** 2  # metric = sqrt(k) n n^T, trace sqrt(k)
    np.testing.assert_allclose(np.sum(k), 2.0 * wts.sum(), rtol=1e-9)
    excess = np.linalg.norm(r, axis=1) / np.sqrt(k)
    # the data lie in the plane z = 0, the sheet in z = delta: a sample at distance d from
    # its nearest point has n . (S - p) = delta, so its residual is delta (1 - reach / d)
    d, near = scipy.spatial.cKDTree(pts).query(pos)
    reach = cov.local_reach[near]
    np.testing.assert_allclose(excess, delta * (1 - reach / d), rtol=1e-9)
    assert np.all(excess[inner] > 0.5 * delta)
    # with the edge model: no samples on the faces touching the boundary (the 4 x 4 grid's
    # middle 4 faces keep theirs), the weights still sum to weight x the data weights
    mid = Coverage(s, pts, wts, weight=2.0, skip_boundary=True)
    assert sorted(set(mid.face.tolist())) == [5, 6, 9, 10]
    assert mid.size == 4 * mid.per_face ** 2 == 4 * cov.size / 16
    metric = mid.rows(s, jnp.asarray(lifted))[1]
    np.testing.assert_allclose(np.sum(np.einsum("kii->k", metric) ** 2), 2.0 * wts.sum(),
                               rtol=1e-9)
