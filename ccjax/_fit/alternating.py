"""The alternating fit (``method="alternating"``): project, then a linear least-squares
solve for the control points, repeated."""

import jax.numpy as jnp
import numpy as np
import scipy.sparse
import scipy.sparse.linalg

from .._apps.project import project
from .problem import _distances_host, _ftol_message, _record, _rms


# ----------------------------------------------------------------------------- alternating
def _alternating(ctx, Xn, face, u, v):
    surface, tables, pn, wts, opts = ctx.surface, ctx.tables, ctx.pn, ctx.wts, ctx.options
    dtype, V, beta, scale, neff = ctx.dtype, ctx.V, ctx.beta, ctx.scale, ctx.neff
    L = ctx.L.tocsr()
    LtL = (L.T @ L).tocsr()
    Wd = scipy.sparse.diags(wts)
    history, results = [], []
    converged, message = False, "maximum number of iterations reached"
    dist = _distances_host(ctx, Xn, face, u, v)
    cost = float(np.sum(wts * dist ** 2)) + beta * float(np.sum((L @ Xn) ** 2))
    _record(ctx, history, dict(iteration=0, rms=_rms(wts, dist, neff) * scale,
                               max=float(dist[wts > 0].max()) * scale, cost=cost, accepted=True))
    small = 0
    for it in range(1, opts.max_iterations + 1):
        W = surface.limit_stencils(face, u, v, order=0).position
        A = (W.T @ Wd @ W + beta * LtL).tocsc()
        diag = A.diagonal()
        eps = 1e-10 * max(float(diag.mean()), 1e-300)
        A = A + eps * scipy.sparse.identity(V, format="csc")
        rhs = W.T @ (wts[:, None] * pn) + eps * Xn
        Xn = scipy.sparse.linalg.splu(A).solve(rhs)
        pr = project(surface, pn, jnp.asarray(Xn, dtype), init=(face, u, v), max_iterations=10,
                     tol=1e-10, walk_tables_=tables)
        face, u, v, dist = pr.face, pr.u, pr.v, pr.distance
        new = float(np.sum(wts * dist ** 2)) + beta * float(np.sum((L @ Xn) ** 2))
        small = small + 1 if cost - new <= opts.ftol * new else 0
        cost = new
        results.append("alternation")
        _record(ctx, history, dict(iteration=it, rms=_rms(wts, dist, neff) * scale,
                                   max=float(dist[wts > 0].max()) * scale, cost=cost, accepted=True))
        if np.sqrt(cost / neff) <= opts.atol:
            converged, message = True, "residual below atol"
            break
        if small >= 2:
            converged, message = True, _ftol_message(opts.ftol)
            break
    return Xn, face, u, v, history, converged, message, results
