"""The lifted fit through optimistix (``fit(solver="optimistix" | "optimistix-schur")``).

optimistix's ``LevenbergMarquardt`` over y = (X, (u, v) scaled so their Jacobian columns are
about unit size: LM damping is lambda I in absolute units), with either ``lineax.LSMR`` on
the whole damped system or our ``SchurComplement`` (``_fit.lineax_schur``), in short solves:
integer face ids cannot live in the solver state, so points walk between ptex faces between
solves. Shares the problem set-up and the history records with ``_fit.api``.

The damping carries over from one short solve to the next: optimistix's trust region starts
every solve at step size 1 (lambda = 1), which on this problem is far too strong once the fit
is near its solution, so that each restarted solve spent its few steps winding lambda down
again. ``_WarmTrustRegion`` is optimistix's ``ClassicalTrustRegion`` started at the step size
the previous solve ended with. Measured on the solver benchmark (``bench_fit.py solvers``:
Spot, 2,000 exact points, 1 % start, 60 steps): RMS 1.6e-4 of the diagonal before, 2.1e-7
with it (the Schur LM: 6e-15).

It then stalled near 1.5e-7, and the cause was the inner solves' stopping tests. lineax's
``LSMR`` stops when |A^T r| < atol + rtol |A| |r| with ``atol`` absolute: with atol = 1e-8
the solves returned almost at once when the gradient had become that small, so the steps
shrank with it while lambda kept falling (an ill-conditioned valley, where the control
points slide along the surface and the correspondences follow, looked like a floor).
lineax's ``CG`` (inside ``SchurComplement``) tests every entry against atol + rtol |b_i| and
ran with rtol 1e-10; where it ends by its step limit instead, lineax reports a failure, and
optimistix ends the whole short solve on any linear-solve result but success (which of
these held the Schur path on Spot was not separated). Now: LSMR with rtol 1e-6 and atol 0;
CG on the right-hand side scaled to max |b| = 1 (its atol is relative to that), rtol 1e-6,
atol 1e-8, at most max(2 x 3V, 100) steps, and a CG stopped by that cap returns its
truncated step as a success (a descent step; the trust region judges it, as every step;
in float32 those tolerances are near round-off, so CG there usually runs to the cap). LSMR
likewise (``TruncatedLSMR``): an LSMR stopped by its cap (10 x the unknowns) or by its
condition-number limit returns its iterate as a success instead of ending the short solve.

Measured, Spot as above, 100 steps allowed: LSMR reaches 2.7e-15 of the diagonal in 70
steps, the Schur CG 3.7e-16 in 75 (the Schur LM: 6e-15 in 36). Both are slow there, 552 and
556 s against the Schur LM's 3 s: near the solution lambda is ~1e-9, and an unpreconditioned
Krylov solve needs thousands of products with J for a relative 1e-6 (before, 62 and 192 s
for 60 steps that stopped at 2e-7). The small cube of the tests reaches round-off with
either in 35.
"""

import functools
from typing import Any

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .._apps.project import _Local
from .._eval import evaluate as evaluate_kernel
from .._eval.batch import bucket, pad
from .._mesh.walk import walk
from .lineax_schur import SchurComplement, TruncatedLSMR
from .problem import (_Continuation, _distances_host, _ftol_message, _nudge_corners, _record,
                      _rms, _seg)


@functools.cache
def _warm_trust_region():
    """``ClassicalTrustRegion`` whose first step size is a field (the class is built on
    first use: optimistix is imported lazily)."""
    import optimistix as optx

    class _WarmTrustRegion(optx.ClassicalTrustRegion):
        initial: Any = 1.0

        def init(self, y, f_info_struct):
            state = super().init(y, f_info_struct)
            return eqx.tree_at(lambda st: st.step_size, state,
                               jnp.asarray(self.initial, state.step_size.dtype))

    return _WarmTrustRegion


@functools.partial(jax.jit, static_argnames=("steps", "lsmr_steps", "linear"))
def _optx_solve(d, Xn, uvs, face, pts, wts, hscale, sqrt_beta, lap_r, lap_c, lap_v, cover,
                step_size, steps, lsmr_steps, linear="lsmr"):
    """``steps`` optimistix LM steps from (Xn, uvs), the trust region started at
    ``step_size`` (1 / lambda); ``cover``: the coverage rows (face, u, v, targets, metrics),
    fixed during the solve. Returns (X, uv), result code, distances, regulariser cost,
    coverage cost, and the step size the solve ended with."""
    import optimistix as optx

    V, M = Xn.shape[0], face.shape[0]
    cf, cu, cv, ct, cm = cover

    def fn(y, args):
        X, uv = y
        # one evaluation for the points and the coverage samples (one set of control grids)
        vals, _ = evaluate_kernel(d, X, jnp.concatenate([face, cf]),
                                  jnp.concatenate([uv[:, 0] / hscale, cu]),
                                  jnp.concatenate([uv[:, 1] / hscale, cv]), order=0)
        r = (vals[:M, 0] - pts) * wts[:, None]
        reg = sqrt_beta * _seg(lap_v[:, None] * X[lap_c], lap_r, V)
        rc = jnp.einsum("kij,kj->ki", cm, vals[M:, 0] - ct)
        return r, (reg, rc)  # the per-point rows first (lineax_schur.SchurComplement)

    # the inner tolerances are relative (LSMR's atol is absolute in lineax: with one, the solves
    # stopped early once the gradient was small, and the fit stalled near 1e-7 of the diagonal)
    if linear == "schur":
        cg_steps = max(6 * V, 100)  # CG on the 3V control-point unknowns: twice their number
        inner = SchurComplement(rtol=1e-6, atol=1e-8, max_steps=cg_steps)
    else:
        inner = TruncatedLSMR(rtol=1e-6, atol=0.0, max_steps=lsmr_steps)
    solver = optx.LevenbergMarquardt(rtol=1e-12, atol=1e-14, linear_solver=inner)
    solver = eqx.tree_at(lambda sv: sv.search, solver, _warm_trust_region()(initial=step_size))
    sol = optx.least_squares(fn, solver, (Xn, uvs), max_steps=steps, throw=False)
    r, (reg, rc) = fn(sol.value, None)
    return (sol.value, sol.result._value, jnp.sqrt(jnp.sum(r * r, -1)), jnp.sum(reg * reg),
            jnp.sum(rc * rc), sol.state.search_state.step_size)


def lifted_optimistix(ctx, Xn, face, u, v):
    import optimistix as optx

    surface, tables, pn, wts, opts = ctx.surface, ctx.tables, ctx.pn, ctx.wts, ctx.options
    dtype, V, scale, neff, lap = ctx.dtype, ctx.V, ctx.scale, ctx.neff, ctx.lap
    M = pn.shape[0]
    size = bucket(M)
    d = surface._engine
    pj = jnp.asarray(pad(pn, size), dtype)
    wj = jnp.asarray(pad(np.sqrt(wts), size), dtype)
    # (u, v) scaled so their Jacobian columns are about unit size (LM damping is lambda * I)
    loc = _Local(surface, jnp.asarray(Xn, dtype), face, u, v, pn)
    h = float(np.median(np.hypot(np.linalg.norm(loc.tu, axis=1), np.linalg.norm(loc.tv, axis=1))))
    h = max(h, 1e-12)
    history, results = [], []
    dist = loc.dist
    _record(ctx, history, dict(iteration=0, rms=_rms(wts, dist, neff) * scale,
                               max=float(dist[wts > 0].max()) * scale,
                               cost=float(np.sum(wts * dist ** 2)), accepted=True))
    steps = int(opts.short_solve_steps)
    nsolves = max(1, -(-opts.max_iterations // steps))
    names = {}
    for k, item in getattr(optx.RESULTS, "_name_to_item", {}).items():
        try:
            names[int(item._value)] = k
        except Exception:  # noqa: BLE001 - names are cosmetic
            pass
    converged, message = False, "maximum number of iterations reached"
    cost_prev = None
    linear = "schur" if opts.solver == "optimistix-schur" else "lsmr"
    # LSMR's cap: 10 x the unknowns of the padded problem (a static argument: from the padded
    # size, so that point counts of one bucket share a compilation; unused by the Schur path)
    lsmr_steps = int(max(10 * (3 * V + 2 * size), 1000)) if linear == "lsmr" else 0
    step_size = jnp.asarray(1.0, dtype)
    stages = _Continuation(ctx)  # as the Schur solver's, stage by stage of short solves
    cover = ctx.coverage
    csize = bucket(max(cover.size if cover is not None else 0, 1))

    def cover_rows(Xn):
        """The coverage rows at Xn, padded, and their info. Without the term, or while no
        sample is beyond reach (every row is then exactly zero), one zero row instead: the
        solve then costs what it costs without coverage (a second compilation at most)."""
        info = None
        if cover is not None and cover.size:
            t, m, info = cover.rows(surface, jnp.asarray(Xn, dtype))
        if info is None or info["far"] == 0:
            return (jnp.zeros(1, jnp.int32), jnp.full(1, 0.5, dtype), jnp.full(1, 0.5, dtype),
                    jnp.zeros((1, 3), dtype), jnp.zeros((1, 3, 3), dtype)), info
        return (jnp.asarray(pad(cover.face, csize), jnp.int32),
                jnp.asarray(pad(cover.u, csize, 0.5), dtype),
                jnp.asarray(pad(cover.v, csize, 0.5), dtype), jnp.asarray(pad(t, csize), dtype),
                jnp.asarray(pad(m, csize), dtype)), info

    for k in range(1, nsolves + 1):
        f_pad = jnp.asarray(pad(face, size), jnp.int32)
        uvs = jnp.asarray(pad(np.stack([u, v], 1), size, 0.5) * h, dtype)
        rows, info = cover_rows(Xn)
        (X1, uv1), code, dist, reg, creg, step_size = _optx_solve(
            d, jnp.asarray(Xn, dtype), uvs, f_pad, pj, wj, jnp.asarray(h, dtype),
            jnp.asarray(np.sqrt(stages.beta), dtype), *lap, rows, step_size, steps=steps,
            lsmr_steps=lsmr_steps, linear=linear)
        code = int(code)
        results.append(names.get(code, str(code)))
        uv1 = np.asarray(uv1, np.float64)[:M] / h
        Xn = np.asarray(X1, np.float64)
        wk = walk(tables, face, u, v, uv1[:, 0] - u, uv1[:, 1] - v)
        face, u, v = wk.face, wk.u, wk.v
        u, v = _nudge_corners(u, v)
        dist = _distances_host(ctx, Xn, face, u, v)
        cost = float(np.sum(wts * dist ** 2)) + float(reg) + float(creg)
        entry = dict(iteration=k * steps, rms=_rms(wts, dist, neff) * scale,
                     max=float(dist[wts > 0].max()) * scale, cost=cost, accepted=True,
                     solver_result=results[-1], regularization=stages.alpha,
                     **{"lambda": 1.0 / float(step_size)})
        if info is not None:
            entry.update(far_samples=info["far"], surface_to_data_max=info["max"] * scale)
        _record(ctx, history, entry)
        if np.sqrt(cost / neff) <= opts.atol:
            converged, message = True, "residual below atol"
            break
        if cost_prev is not None and stages.stage_ends(cost_prev - cost, cost):
            stages.lower(ctx.verbose)
            cost_prev = None  # the objective changed
            continue
        if cost_prev is not None and cost_prev - cost <= opts.ftol * cost and stages.done:
            converged, message = True, _ftol_message(opts.ftol)
            break
        cost_prev = cost
    return Xn, face, u, v, history, converged, message, results
