"""The lineax Schur-complement solver (issue 6) against a dense least-squares solve."""

import jax
import jax.numpy as jnp
import lineax as lx
import numpy as np

from ccjax._fit.lineax_schur import SchurComplement, TruncatedLSMR, _truncated_ok


def _toy_operator(rng, V, M, lam):
    """The operator optimistix's LevenbergMarquardt builds, [J; sqrt(lam) I], for random point
    rows (all of X, and only their own U[i]) and another residual of X only (V, 3)."""
    AX = jnp.asarray(rng.normal(size=(M, 3, V * 3)))
    AU = jnp.asarray(rng.normal(size=(M, 3, 2)))
    L = jnp.asarray(rng.normal(size=(V * 3, V * 3)))

    def damped(y):
        X, U = y
        r = AX @ X.reshape(-1) + jnp.einsum("mck,mk->mc", AU, U)
        other = (L @ X.reshape(-1)).reshape(V, 3)
        return (r, other), (jnp.sqrt(lam) * X, jnp.sqrt(lam) * U)

    structure = (jax.ShapeDtypeStruct((V, 3), jnp.float64), jax.ShapeDtypeStruct((M, 2), jnp.float64))
    return lx.FunctionLinearOperator(damped, structure)


def test_schur_complement_solves_the_damped_least_squares_problem():
    rng = np.random.default_rng(0)
    V, M, lam = 5, 9, 0.3
    op = _toy_operator(rng, V, M, lam)
    b = ((jnp.asarray(rng.normal(size=(M, 3))), jnp.asarray(rng.normal(size=(V, 3)))),
         (jnp.asarray(rng.normal(size=(V, 3))), jnp.asarray(rng.normal(size=(M, 2)))))
    sol = lx.linear_solve(op, b, SchurComplement(rtol=1e-13, atol=1e-15))
    assert sol.result == lx.RESULTS.successful
    # dense reference: the matrix of the operator, numpy's least squares
    n = 3 * V + 2 * M
    cols = []
    for j in range(n):
        e = np.zeros(n)
        e[j] = 1.0
        y = (jnp.asarray(e[:3 * V].reshape(V, 3)), jnp.asarray(e[3 * V:].reshape(M, 2)))
        cols.append(np.concatenate([np.ravel(a) for a in jax.tree_util.tree_leaves(op.mv(y))]))
    A = np.stack(cols, 1)
    ref = np.linalg.lstsq(A, np.concatenate([np.ravel(a) for a in jax.tree_util.tree_leaves(b)]),
                          rcond=None)[0]
    got = np.concatenate([np.ravel(sol.value[0]), np.ravel(sol.value[1])])
    assert np.max(np.abs(got - ref)) <= 1e-10 * np.max(np.abs(ref))


def test_schur_complement_truncated_cg_step_is_a_descent_step():
    """Capped at one CG step, the solve still reports success (optimistix would otherwise end
    its whole solve) and its step lowers the damped least-squares objective; a zero
    right-hand side gives a zero step, not NaN (the scaling by max |b| is guarded)."""
    rng = np.random.default_rng(3)
    V, M, lam = 6, 11, 1e-3
    op = _toy_operator(rng, V, M, lam)
    zeros = ((jnp.zeros((M, 3)), jnp.zeros((V, 3))), (jnp.zeros((V, 3)), jnp.zeros((M, 2))))
    b = ((jnp.asarray(rng.normal(size=(M, 3))), jnp.asarray(rng.normal(size=(V, 3)))), zeros[1])

    def objective(y):
        res = jax.tree_util.tree_map(lambda p, q: p - q, op.mv(y), b)
        return float(sum(jnp.sum(a * a) for a in jax.tree_util.tree_leaves(res)))

    one = lx.linear_solve(op, b, SchurComplement(rtol=1e-12, atol=1e-14, max_steps=1), throw=False)
    full = lx.linear_solve(op, b, SchurComplement(rtol=1e-12, atol=1e-14), throw=False)
    assert one.result == lx.RESULTS.successful
    start = objective((jnp.zeros((V, 3)), jnp.zeros((M, 2))))
    assert objective(full.value) < objective(one.value) < start
    zero = lx.linear_solve(op, zeros, SchurComplement(), throw=False)
    assert zero.result == lx.RESULTS.successful
    assert all(float(jnp.max(jnp.abs(a))) == 0.0 for a in jax.tree_util.tree_leaves(zero.value))


def test_truncated_lsmr_reports_a_capped_solve_as_a_step():
    """TruncatedLSMR returns plain LSMR's iterate; capped at 2 steps that iterate (which plain
    LSMR reports as max_steps_reached, ending optimistix's solve) is a success and lowers the
    damped least-squares objective; uncapped it matches the full solve."""
    rng = np.random.default_rng(5)
    V, M, lam = 4, 7, 1e-2
    op = _toy_operator(rng, V, M, lam)
    b = ((jnp.asarray(rng.normal(size=(M, 3))), jnp.asarray(rng.normal(size=(V, 3)))),
         (jnp.zeros((V, 3)), jnp.zeros((M, 2))))

    def objective(y):
        res = jax.tree_util.tree_map(lambda p, q: p - q, op.mv(y), b)
        return float(sum(jnp.sum(a * a) for a in jax.tree_util.tree_leaves(res)))

    plain = lx.linear_solve(op, b, lx.LSMR(rtol=1e-12, atol=0.0, max_steps=2), throw=False)
    two = lx.linear_solve(op, b, TruncatedLSMR(rtol=1e-12, atol=0.0, max_steps=2), throw=False)
    assert plain.result == lx.RESULTS.max_steps_reached
    assert two.result == lx.RESULTS.successful
    for a, c in zip(jax.tree_util.tree_leaves(plain.value), jax.tree_util.tree_leaves(two.value)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(c))
    full = lx.linear_solve(op, b, TruncatedLSMR(rtol=1e-12, atol=0.0, max_steps=1000))
    ref = lx.linear_solve(op, b, SchurComplement(rtol=1e-13, atol=1e-15))
    start = objective((jnp.zeros((V, 3)), jnp.zeros((M, 2))))
    assert objective(full.value) < objective(two.value) < start
    for a, c in zip(jax.tree_util.tree_leaves(full.value), jax.tree_util.tree_leaves(ref.value)):
        np.testing.assert_allclose(np.asarray(a), np.asarray(c), rtol=1e-7, atol=1e-9)


def test_truncated_ok_passes_caps_and_conlim_and_keeps_failures():
    """The step cap and LSMR's condition-number limit become successes; a singular,
    stagnating, broken-down or non-finite solve stays the failure it was."""
    R = lx.RESULTS
    for stop in (R.successful, R.max_steps_reached, R.conlim):
        assert bool(_truncated_ok(stop) == R.successful)
    for bad in (R.singular, R.breakdown, R.stagnation, R.nonfinite_input):
        out = _truncated_ok(bad)
        assert bool(out == bad) and not bool(out == R.successful)


def _cube_problem():
    """The unit cube's cage refined once, 500 exact limit points, a 1 % start."""
    import ccjax

    v = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0],
                  [0, 0, 1], [1, 0, 1], [1, 1, 1], [0, 1, 1]], float)
    f = [[0, 3, 2, 1], [4, 5, 6, 7], [0, 1, 5, 4], [1, 2, 6, 5], [2, 3, 7, 6], [3, 0, 4, 7]]
    cage = ccjax.refine(ccjax.Cage(v, f), 1).cage
    s = ccjax.Surface(cage)
    rng = np.random.default_rng(1)
    pts = np.asarray(s.evaluate(rng.integers(0, s.num_ptex, 500), rng.random(500),
                                rng.random(500), order=0).position)
    return s, pts, cage.vertices + 0.01 * rng.normal(size=cage.vertices.shape)


def test_optimistix_fits_with_either_inner_solver_agree():
    """fit(solver="optimistix") (LSMR) and "optimistix-schur" take the same LM steps."""
    from ccjax import fit

    s, pts, X0 = _cube_problem()
    res = {sv: fit(s, pts, control_points=X0, solver=sv, regularization=0.0, max_iterations=10,
                   continuation=None)
           for sv in ("optimistix", "optimistix-schur")}
    a, b = res["optimistix"], res["optimistix-schur"]
    assert b.solver == "optimistix-schur" and len(b.history) == len(a.history)
    assert b.rms < 0.2 * b.history[0]["rms"]
    # the inner solves are inexact (relative tolerances 1e-6: LSMR on the whole system, CG on
    # the reduced one), and the damping falls to ~1e-4 within 10 steps: the two paths' steps
    # differ at that level (measured: RMS 5e-4 relative, control points 1.5e-5 apart)
    assert abs(a.rms - b.rms) <= 2e-3 * b.rms
    assert np.max(np.abs(a.control_points - b.control_points)) <= 1e-4


def test_optimistix_path_reaches_round_off():
    """The optimistix path's accuracy, both inner solvers: exact data fitted to round-off, as
    the Schur LM fits them (1e-16 here). Two things make it: the trust region starts every
    short solve where the last one ended (``_fit.optx._WarmTrustRegion``; restarted at lambda
    = 1 every 5 steps: 9e-5), and the inner solves' tolerances are relative (with lineax
    LSMR's absolute atol of 1e-8 the solves ended early once the gradient was small: 3e-7)."""
    from ccjax import fit

    s, pts, X0 = _cube_problem()
    diag = np.linalg.norm(np.ptp(pts, axis=0))
    for solver in ("optimistix", "optimistix-schur"):
        res = fit(s, pts, control_points=X0, solver=solver, regularization=0.0,
                  max_iterations=60, continuation=None)
        lam = [e["lambda"] for e in res.history[1:]]
        assert lam[-1] < 1e-6 and lam[-1] < 1e-3 * lam[0], (solver, lam)
        assert res.converged, (solver, res.message)
        assert res.rms <= 1e-13 * diag, (solver, res.rms / diag)  # the start: 7e-3


def test_optimistix_continuation_and_coverage():
    """The optimistix path runs the graduated regularisation of the Schur solver (the weight
    lowered 10x between short solves whenever one stalls, down to ``regularization``) and the
    coverage rows: from a start blown up 1.6x about its centre, samples of the surface lie
    beyond reach of the exact data at first; the fit ends at the user's weight, with the data
    fitted and no sample beyond reach."""
    from ccjax import fit

    s, pts, X0 = _cube_problem()
    c = X0.mean(0)
    res = fit(s, pts, control_points=c + 1.6 * (X0 - c), solver="optimistix",
              regularization=1e-6, continuation=0.01, max_iterations=100)
    alphas = [e["regularization"] for e in res.history[1:]]
    assert alphas[0] == 0.01 and alphas[-1] == 1e-6
    assert all(b <= a for a, b in zip(alphas, alphas[1:]))
    assert res.history[1]["far_samples"] > 0 and res.history[-1]["far_samples"] == 0
    assert res.rms <= 1e-5 and res.converged, res.message
