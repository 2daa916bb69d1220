"""The lifted fit's Schur-complement Levenberg-Marquardt solver (``solver="schur"``): the
(u, v) blocks of every point eliminated, the control-point system solved by PCG, with
regularisation continuation and periodic global re-projection."""

import functools

import jax
import jax.numpy as jnp
import numpy as np

from .._eval import points as all_points, points_t, query_weights, weights_products
from .._eval.batch import bucket, pad
from .._mesh.walk import walk
from .problem import (_STEP_OVER_RMS, _Continuation, _boundary_sign, _distances_host,
                      _ftol_message,
                      _global_reproject, _nudge_corners, _record, _reg_cost, _rms, _row_cost,
                      _row_metric, _seg, folded_fraction)


def _pcg(A, b, Minv, tol, maxiter):
    """Preconditioned conjugate gradients on (V, 3) arrays; returns (x, iterations, rel. residual)."""
    bn = jnp.sqrt(jnp.sum(b * b))
    x = jnp.zeros_like(b)
    r = b
    z = Minv(r)
    p = z
    rz = jnp.sum(r * z)

    def cond(s):
        it, x, r, p, rz = s
        return (it < maxiter) & (jnp.sqrt(jnp.sum(r * r)) > tol * bn)

    def body(s):
        it, x, r, p, rz = s
        Ap = A(p)
        pAp = jnp.sum(p * Ap)
        alpha = jnp.where(pAp > 0, rz / jnp.where(pAp > 0, pAp, 1.0), 0.0)
        x = x + alpha * p
        r = r - alpha * Ap
        z = Minv(r)
        rz2 = jnp.sum(r * z)
        p = z + jnp.where(rz > 0, rz2 / jnp.where(rz > 0, rz, 1.0), 0.0) * p
        return it + 1, x, r, p, rz2

    it, x, r, p, rz = jax.lax.while_loop(cond, body, (jnp.zeros((), jnp.int32), x, r, p, rz))
    return x, it, jnp.sqrt(jnp.sum(r * r)) / jnp.where(bn > 0, bn, 1.0)


@functools.partial(jax.jit, static_argnames=("num_vertices", "cg_maxiter", "dense", "edge"))
def _schur_step(d, X, face, u, v, pts, wts, bsign, metric, lock, lam, mu_t, beta, lap_r, lap_c,
                lap_v, cg_tol, num_vertices, cg_maxiter, dense=False, edge=False):
    """One Levenberg-Marquardt step with the per-point (u, v) blocks eliminated.

    Rows: data points (residual S(face, u, v) - pts weighted by ``_row_metric``) and, with
    ``lock``, boundary-term rows at fixed parameters. Returns dX (V, 3), duv (M, 2), cost at the
    current state, cost of the linear model after the step, CG iterations and relative
    residual, per-row distances |r_i|, and the gradient norm at the current state:
    |grad / 2| / sqrt(rows) = |(J_X^T r + beta L^T L X, J_uv^T r)| / sqrt(rows) over the free
    coordinates (an active open-boundary bound is not free), in the normalised units of the
    fit (bounding-box diagonal 1) like an RMS; 0 at a stationary point.
    """
    V = num_vertices
    dtype = X.dtype
    idx, w = query_weights(d, face, u, v, 1, dtype)
    Pl = all_points(d, X)
    vals = jnp.einsum("mks,msc->mkc", w, Pl[idx])
    r_raw = vals[:, 0] - pts
    T_raw = jnp.stack([vals[:, 1], vals[:, 2]], -1)  # (M, 3, 2)
    G, beyond = _row_metric(T_raw, r_raw, bsign, metric, wts, lock, edge)
    r = jnp.einsum("mij,mj->mi", G, r_raw)
    T = jnp.einsum("mij,mjk->mik", G, T_raw)
    w0 = w[:, 0, :]  # (M, S)
    g = jnp.einsum("mci,mc->mi", T, r)
    # active bounds: a coordinate on an open-boundary edge whose descent points off the surface
    fixed = ((bsign * (-g)) > 0) | beyond | lock[:, None]
    free = 1.0 - fixed.astype(dtype)
    T = T * free[:, None, :]
    A = jnp.einsum("mci,mcj->mij", T, T)
    tr = A[:, 0, 0] + A[:, 1, 1]
    eye2 = jnp.eye(2, dtype=dtype)
    H = (A + lam * (A * eye2) + (1.0 - free)[:, :, None] * eye2
         + (1e-10 * tr + 1e-30)[:, None, None] * eye2)
    det = H[:, 0, 0] * H[:, 1, 1] - H[:, 0, 1] * H[:, 1, 0]
    Hinv = jnp.stack([jnp.stack([H[:, 1, 1], -H[:, 0, 1]], -1),
                      jnp.stack([-H[:, 1, 0], H[:, 0, 0]], -1)], -2) / det[:, None, None]
    Pi = jnp.eye(3, dtype=dtype) - jnp.einsum("mci,mij,mdj->mcd", T, Hinv, T)
    GPG = jnp.einsum("mci,mcd,mdj->mij", G, Pi, G)  # G^T Pi G
    # Marquardt scale of a row: its weight (data rows), |G|_F^2 (boundary-term rows)
    cs = jnp.where(lock, jnp.sum(G * G, axis=(1, 2)), wts * wts)

    m_rows, m_cols, m_vals = d.m_rows, d.m_cols, d.m_vals.astype(dtype)
    W, WT = weights_products(d, idx, w0)  # native CSR products on the native backend

    def Jx(z):
        return jnp.einsum("mij,mj->mi", G, W(all_points(d, z)))

    def JxT(y):
        return points_t(d, WT(jnp.einsum("mji,mj->mi", G, y)), V)

    def Lmv(z):
        return _seg(lap_v[:, None] * z[lap_c], lap_r, V)

    def LTmv(z):
        return _seg(lap_v[:, None] * z[lap_r], lap_c, V)

    # Marquardt scaling of the control points: c_k = sum_i w_ik^2 (cage space, approx.)
    # (W o W)^T [cs | G^T Pi G]: the squared weights' transpose, one product for both
    W2T = weights_products(d, idx, w0 * w0)[1]
    cD = W2T(jnp.concatenate([cs[:, None], GPG.reshape(-1, 9)], axis=1))
    cl, Dl = cD[:, 0], cD[:, 1:].reshape(-1, 3, 3)
    c = _seg(m_vals * m_vals * cl[m_rows], m_cols, V)
    c = c + 1e-3 * jnp.mean(c) + 1e-30
    lapdiag = _seg(lap_v * lap_v, lap_c, V)
    Dk = _seg((m_vals * m_vals)[:, None, None] * Dl[m_rows], m_cols, V)
    eye3 = jnp.eye(3, dtype=dtype)
    damp = lam * c
    # tangential damping: c I - Dk ~ c (I - n n^T) damps the (nearly gauge) tangential moves
    # of the control points, which keeps the Schur system well conditioned; it only shapes
    # the step, not the objective
    tang = mu_t * (c[:, None, None] * eye3 - Dk)
    D = Dk + tang + (damp + beta * lapdiag + 1e-12 * c)[:, None, None] * eye3
    Dinv = jnp.linalg.inv(D)

    def Sop(z):
        y = jnp.einsum("mcd,md->mc", Pi, Jx(z))
        return (JxT(y) + damp[:, None] * z + jnp.einsum("vcd,vd->vc", tang, z)
                + beta * LTmv(Lmv(z)))

    LX = Lmv(X)
    rhs = -(JxT(jnp.einsum("mcd,md->mc", Pi, r)) + beta * LTmv(LX))
    if dense:
        # small cages: form S column by column and solve it exactly (Cholesky)
        basis = jnp.eye(3 * V, dtype=dtype).reshape(3 * V, V, 3)
        Smat = jax.lax.map(Sop, basis, batch_size=min(3 * V, 64)).reshape(3 * V, 3 * V)
        Smat = 0.5 * (Smat + Smat.T)
        Smat = Smat + 1e-13 * jnp.mean(jnp.diag(Smat)) * jnp.eye(3 * V, dtype=dtype)
        cf = jax.scipy.linalg.cho_factor(Smat)
        dX = jax.scipy.linalg.cho_solve(cf, rhs.reshape(-1)).reshape(V, 3)
        res = Sop(dX) - rhs
        cg_it = jnp.zeros((), jnp.int32)
        cg_res = jnp.sqrt(jnp.sum(res * res) / jnp.maximum(jnp.sum(rhs * rhs), 1e-300))
    else:
        dX, cg_it, cg_res = _pcg(Sop, rhs, lambda z: jnp.einsum("vcd,vd->vc", Dinv, z), cg_tol,
                                 cg_maxiter)
    jx = Jx(dX)
    duv = -jnp.einsum("mij,mj->mi", Hinv, jnp.einsum("mci,mc->mi", T, r + jx)) * free
    rlin = r + jx + jnp.einsum("mci,mi->mc", T, duv)
    cost0 = jnp.sum(r * r) + beta * jnp.sum(LX * LX)
    LX1 = LX + Lmv(dX)
    cost_lin = jnp.sum(rlin * rlin) + beta * jnp.sum(LX1 * LX1)
    dist = jnp.sqrt(jnp.sum(r_raw * r_raw, -1))
    gX = JxT(r) + beta * LTmv(LX)
    guv = g * free
    rows_used = jnp.maximum(jnp.sum(wts > 0), 1).astype(dtype)
    grad = jnp.sqrt((jnp.sum(gX * gX) + jnp.sum(guv * guv)) / rows_used)
    return dX, duv, cost0, cost_lin, cg_it, cg_res, dist, grad


_REPROJECT_EVERY = 5  # global re-projection period (iterations) when continuation is on


def _lifted_schur(ctx, Xn, face, u, v):
    surface, tables, pn, wts, opts = ctx.surface, ctx.tables, ctx.pn, ctx.wts, ctx.options
    dtype, V, beta, scale, neff, lap = ctx.dtype, ctx.V, ctx.beta, ctx.scale, ctx.neff, ctx.lap
    M = pn.shape[0]
    d = surface._engine
    edge = ctx.edge
    # rows: the M data points, then the boundary term's J rows (fixed parameters on the
    # boundary curve, targets and weights re-estimated at every accepted state; _fit.edge)
    # and the coverage rows (fixed samples of the surface, pulled towards the data where they
    # are far from it; _fit.coverage)
    cover = ctx.coverage
    fixed = [m for m in (edge, cover) if m is not None]
    ef, eu, ev = (np.concatenate([getattr(m, k) for m in fixed] + [np.zeros(0, dt)])
                  for k, dt in (("face", np.int64), ("u", float), ("v", float)))
    J = ef.size
    size = bucket(M + J)

    def padded(a, fill=0, dt=dtype):
        return jnp.asarray(pad(a, size, fill), dt)

    w_rows = padded(np.concatenate([np.sqrt(wts), np.ones(J)]))  # residuals carry sqrt(weight)
    lock = padded(np.arange(M + J) >= M, False, bool)
    pts0 = padded(np.concatenate([pn, np.zeros((J, 3))]))
    metric0 = padded(np.concatenate([np.broadcast_to(np.eye(3), (M, 3, 3)), np.zeros((J, 3, 3))]))

    lam, nu = 1e-3, 2.0
    # graduated regularisation (continuation): start with a strong smoothness weight, which
    # irons out folds of the starting surface (a folded sheet still passes through the points,
    # a local minimum the data term alone does not leave), and lower it 10x whenever the fit
    # at the current weight stops making progress, down to the user's
    stages = _Continuation(ctx)
    if isinstance(opts.continuation, str) and ctx.verbose:
        print(f"  starting surface folded in {100 * folded_fraction(surface, Xn):.1f} % of "
              f"its ptex faces; continuation from {stages.alpha:g}", flush=True)
    beta = stages.beta
    k_re = opts.reproject_every
    k_re = (_REPROJECT_EVERY if stages.active else 0) if k_re is None else int(k_re)
    dense = opts.linear_solver == "dense"
    history, results = [], []
    converged, message = False, "maximum number of iterations reached"
    small = 0
    cost = cost_first = None
    rows = last_info = last_cover = None

    def build(Xn, face, u, v, dist):
        """Row arrays at the state (Xn, face, u, v)."""
        r = dict(pts=pts0, metric=metric0, info=None, cover=None)
        Xj = jnp.asarray(Xn, dtype)
        tg, mt = [], []
        if edge is not None:
            t, m, r["info"] = edge.rows(surface, Xj, pn, face, u, v,
                                        edge.noise(face, dist, wts), wts)
            tg.append(t)
            mt.append(m)
        if cover is not None:
            t, m, r["cover"] = cover.rows(surface, Xj)
            tg.append(t)
            mt.append(m)
        if tg:
            r["pts"] = pts0.at[M:M + J].set(jnp.asarray(np.concatenate(tg), dtype))
            r["metric"] = metric0.at[M:M + J].set(jnp.asarray(np.concatenate(mt), dtype))
        return at_state(r, face, u, v)

    def at_state(r, face, u, v):
        """The rows with the data points' correspondences (face, u, v)."""
        bs = np.concatenate([_boundary_sign(tables, face, u, v), np.zeros((J, 2))])
        return dict(r, face=padded(np.concatenate([face, ef]), 0, jnp.int32),
                    u=padded(np.concatenate([u, eu]), 0.5),
                    v=padded(np.concatenate([v, ev]), 0.5), bsign=padded(bs))

    def row_args(r):
        return (r["face"], r["u"], r["v"], r["pts"], w_rows, r["bsign"], r["metric"], lock)

    dist = _distances_host(ctx, Xn, face, u, v)
    for it in range(1, opts.max_iterations + 1):
        u, v = _nudge_corners(u, v)
        if rows is None:
            rows = build(Xn, face, u, v, dist)
            last_info, last_cover = rows["info"], rows["cover"]
        rel = 1.0 if cost is None else cost / max(cost_first, 1e-300)
        tol = opts.cg_tol if opts.cg_tol is not None else float(
            np.clip(np.sqrt(rel), 1e-10, 1e-2))
        out = _schur_step(d, jnp.asarray(Xn, dtype), *row_args(rows), jnp.asarray(lam, dtype),
                          jnp.asarray(min(opts.tangential_damping, 10.0 * lam), dtype),
                          jnp.asarray(beta, dtype), *lap, jnp.asarray(tol, dtype),
                          num_vertices=V, cg_maxiter=int(opts.cg_max_iterations),
                          dense=dense, edge=edge is not None)
        dX, duv, cost0, cost_lin, cg_it, cg_res, dist, grad = out
        grad = float(grad)
        dX = np.asarray(dX, np.float64)
        duv = np.array(duv, np.float64)[:M]
        cost0, cost_lin = float(cost0), float(cost_lin)
        dist = np.asarray(dist, np.float64)[:M]
        if cost is None:
            cost_first = cost0
            _record(ctx, history, dict(iteration=0, rms=_rms(wts, dist, neff) * scale,
                                       max=float(dist[wts > 0].max()) * scale, cost=cost0,
                                       **{"lambda": lam},
                                       accepted=True, cg_iterations=0, grad=grad))
        cost = cost0
        if np.sqrt(cost0 / neff) <= opts.atol:
            converged, message = True, "residual below atol"
            break
        # step, walk
        n = np.hypot(duv[:, 0], duv[:, 1])
        big = n > opts.max_uv_step
        duv[big] *= (opts.max_uv_step / n[big])[:, None]
        wk = walk(tables, face, u, v, duv[:, 0], duv[:, 1])
        X1 = Xn + dX
        trial = at_state(rows, wk.face, wk.u, wk.v)
        rc, dist1 = _row_cost(d, jnp.asarray(X1, dtype), *row_args(trial), edge=edge is not None)
        dist1 = np.asarray(dist1, np.float64)[:M]
        cost1 = float(jnp.sum(rc)) + float(
            _reg_cost(jnp.asarray(X1, dtype), jnp.asarray(beta, dtype), *lap))
        pred = cost0 - cost_lin
        rho = (cost0 - cost1) / pred if pred > 0 else -1.0
        accepted = bool(rho > 1e-4 and cost1 < cost0)
        if accepted:
            decrease = cost0 - cost1
            Xn, face, u, v = X1, wk.face, wk.u, wk.v
            cost = cost1
            lam = lam * max(1.0 / 3.0, 1.0 - (2.0 * rho - 1.0) ** 3)
            lam = max(lam, 1e-12)
            nu = 2.0
            # converging: the objective barely falls AND the control points move by less
            # than half the RMS distance (at the noise floor the objective is flat while a
            # boundary or a fold can still travel several sigma per step)
            still = np.abs(dX).max() > _STEP_OVER_RMS * _rms(wts, dist1, neff)
            small = small + 1 if decrease <= opts.ftol * cost1 and not still else 0
            shown = dist1
            dist = dist1
            rows = None  # the boundary rows follow the new state
            if stages.stage_ends(decrease, cost1):
                stages.lower(ctx.verbose)
                beta = stages.beta
                small = 0
        else:
            lam *= nu
            nu *= 2.0
            shown = dist
        results.append("accepted" if accepted else "rejected")
        entry = dict(iteration=it, rms=_rms(wts, shown, neff) * scale,
                     max=float(shown[wts > 0].max()) * scale, cost=cost,
                     **{"lambda": lam}, accepted=accepted,
                     cg_iterations=int(cg_it), cg_residual=float(cg_res),
                     step=float(np.abs(dX).max()) * scale, grad=grad)
        if last_info is not None:
            entry["boundary_windows"] = last_info["windows"]
        if last_cover is not None:
            entry["far_samples"] = last_cover["far"]
            entry["surface_to_data_max"] = last_cover["max"] * scale
        _record(ctx, history, entry)
        if accepted and np.sqrt(cost / neff) <= opts.atol:
            converged, message = True, "residual below atol"
            break
        if k_re > 0 and it % k_re == 0:
            # global closest points for the current X (dense samples + KD-tree + Newton):
            # a point takes them where they are closer, which can only lower the cost
            cur = _distances_host(ctx, Xn, face, u, v)
            nf, nu_, nv_, ndist = _global_reproject(ctx, Xn, face, u, v, cur)
            better = ndist < cur * (1 - 1e-9)
            if better.any():
                face, u, v = (np.where(better, a, b) for a, b in ((nf, face), (nu_, u), (nv_, v)))
                dist = np.where(better, ndist, cur)
                rows = None
            if ctx.verbose:
                print(f"  reprojection: {int(better.sum())} points moved, rms "
                      f"{_rms(wts, cur, neff) * scale:.4e} -> {_rms(wts, dist, neff) * scale:.4e}",
                      flush=True)
        if small >= 2 and stages.done:
            converged, message = True, _ftol_message(opts.ftol, step=True)
            break
        if lam > 1e12:
            message = "damping exceeded 1e12 (no further progress)"
            break
    return Xn, face, u, v, history, converged, message, results
