"""Fitting cages to point clouds: ``ccjax.fit(surface, points, ...) -> FitResult``.

The problem. Data points p_i (M of them), control points X (the cage's V
vertices), correspondences (face_i, u_i, v_i) on the exact limit surface S.
Minimise

    F(X, u, v) = sum_i |S(face_i, u_i, v_i; X) - p_i|^2 + beta sum_k |(L X)_k|^2,

L the cage's umbrella Laplacian (boundary vertices: along their boundary),
beta = regularization * M / V, all in coordinates normalised to the points'
bounding box (centre 0, diagonal 1), so ``regularization`` weighs the mean
squared Laplacian against the mean squared point distance.

Methods.

* ``"lifted"`` (default): control points and correspondences together.
  ``solver="schur"`` (default): our own Levenberg-Marquardt loop in JAX. The
  Gauss-Newton system has one 3x2 block per point (d r_i / d(u_i, v_i)) and a
  sparse control-point block (the limit stencils, linear in X); the per-point
  2x2 blocks are eliminated (Schur complement, as bundle adjusters do), which
  leaves a 3V x 3V system S dX = b with
  S = sum_i (w_i w_i^T) (x) Pi_i + lambda D + beta L^T L, Pi_i = I - T_i H_i^-1 T_i^T
  (the point-to-tangent-plane projector as damping goes to 0); it is solved
  matrix-free by preconditioned conjugate gradients (3x3 block-Jacobi), then
  the (u, v) steps follow per point. Damping is Marquardt's (lambda times the
  diagonal of J^T J: scale-free). ``solver="optimistix"``: optimistix's
  LevenbergMarquardt with a matrix-free lineax.LSMR inner solve, in short
  solves (face ids cannot live in the solver state).
  Between steps (or short solves) every point whose (u, v) left [0, 1]^2 walks
  into the neighbouring ptex face (``_mesh.walk``); at an open boundary it stays on
  the boundary, and a point on a boundary edge whose descent direction points
  off the surface keeps that coordinate fixed (an active bound), so the
  surface is never pulled past its edge by extrapolation.
  Open cages (``boundary="edge"``, the default of the Schur solver): distances
  alone let the boundary run on past the data's edge, so one row per boundary
  window pulls the fitted boundary curve, along its in-plane conormal, to the
  posterior mean of where the point density ends (``_fit.edge``); points beyond
  the boundary then leave their in-plane offset to that row. Every row carries
  a 3x3 weight G (cost |G r|^2, ``_row_metric``); boundary rows have fixed
  parameters and no (u, v) block.
  A starting surface that folds over (``folded_fraction``) is a local minimum
  the data term does not leave (the folded sheet still passes through the
  points): ``continuation`` starts from a strong Laplacian weight and lowers it
  10x whenever progress stalls, with a global re-projection of the
  correspondences (closest points from a dense sampling) every 10 iterations.
* ``"alternating"``: the classic baseline. Closest points (``project``), then
  the linear least-squares solve for X with those correspondences fixed
  (limit stencils, one sparse factorisation for the three coordinates).

Library code never flips jax_enable_x64: the fit runs in the dtype of the
cage's control points as JAX sees them (float64 with x64 enabled).
"""


import dataclasses
import functools
import time

import jax
import jax.numpy as jnp
import numpy as np
import scipy.sparse
import scipy.sparse.linalg

from .._mesh.checks import check_points, safe_norm
from .edge import EdgeModel
from .._eval import evaluate as evaluate_kernel, points as all_points, query_weights
from .._apps.project import _Local, _bucket, _pad, face_grid, project
from .._mesh.walk import walk, walk_tables

METHODS = ("lifted", "alternating")
SOLVERS = ("schur", "optimistix", "optimistix-schur")
BOUNDARY_MODELS = ("auto", "edge", "cover")


# ----------------------------------------------------------------------------- results
@dataclasses.dataclass
class FitResult:
    """The result of ``fit``.

    Attributes:
        control_points: (V, 3) fitted control points (NumPy, input units).
        cage: the input cage with the fitted control points (``Cage``).
        face, u, v: (M,) final correspondences (ptex face, u, v) per data point.
        distance: (M,) distance of every point to its correspondence (after a final
            warm-started projection onto the fitted surface: the closest point).
        rms, max_distance: statistics of ``distance``.
        history: list of per-iteration dicts: iteration, rms, max (distance of the points to
            their correspondences), cost (objective, normalised units), time (s since the
            start of ``fit``), lambda (damping), accepted, cg_iterations (Schur solver),
            solver_result (optimistix).
        converged: whether a convergence test (not the iteration limit) stopped the fit.
        message: why it stopped.
        solver_results: optimistix result names of every short solve (``"optimistix"``),
            else the stop reason of every outer iteration.
        method, solver: what ran; options: the options used; timings: seconds spent in
            "initial_projection", "solve", "final_projection".
    """

    control_points: np.ndarray
    cage: object
    face: np.ndarray
    u: np.ndarray
    v: np.ndarray
    distance: np.ndarray
    rms: float
    max_distance: float
    history: list
    converged: bool
    message: str
    solver_results: list
    method: str
    solver: str
    options: dict
    timings: dict

    @property
    def noise_estimate(self) -> float:
        """The data's noise, estimated robustly from the final distances: 1.4826 x their
        median (for noise normal to the surface with standard deviation sigma, the median
        distance is 0.6745 sigma). ``rms / noise_estimate`` near 1 means residuals like
        Gaussian noise (the fit is at the noise floor); well above 1, some points sit far
        from the surface (a misfit in places, outliers, or a fit not converged)."""
        d = np.asarray(self.distance)
        return float(1.482602218505602 * np.median(d)) if d.size else float("nan")

    def surface(self):
        """The fitted limit surface (a new ``Surface``; analyses the cage again)."""
        from .._eval.surface import Surface

        return Surface(self.cage)


@dataclasses.dataclass
class _Problem:
    """What every solver of ``fit`` shares: the normalised problem and the run's options.

    pn: (M, 3) points in normalised coordinates (bounding-box centre 0, diagonal ``scale``
    -> 1); wts: (M,) weights; L: (V, V) Laplacian (COO); beta = regularization * beta_unit;
    edge: the boundary term (``EdgeModel``) or None."""

    surface: object
    tables: object
    pn: np.ndarray
    wts: np.ndarray
    V: int
    L: scipy.sparse.coo_matrix
    beta: float
    beta_unit: float
    t_start: float
    callback: object
    verbose: bool
    options: dict
    dtype: object
    scale: float
    edge: object

    @functools.cached_property
    def neff(self) -> float:
        """Number of points with positive weight (at least 1)."""
        return max(float(np.sum(self.wts > 0)), 1.0)

    @functools.cached_property
    def lap(self):
        """The Laplacian as device arrays (rows, cols, values)."""
        L = self.L
        return (jnp.asarray(L.row, jnp.int32), jnp.asarray(L.col, jnp.int32),
                jnp.asarray(L.data, self.dtype))


# ----------------------------------------------------------------------------- helpers
def laplacian(topo) -> scipy.sparse.csr_matrix:
    """(V, V) umbrella Laplacian L X = X - mean of neighbours; boundary vertices use their
    boundary neighbours only (so the boundary curve is smoothed along itself); unused
    vertices have zero rows."""
    V = topo.num_vertices
    e = topo.edges
    bnd_edge = topo.edge_corners[:, 1] < 0
    vb = topo.vertex_boundary
    rows, cols = [], []
    for a, b in ((0, 1), (1, 0)):
        src, dst = e[:, a], e[:, b]
        keep = ~vb[src] | bnd_edge
        rows.append(src[keep])
        cols.append(dst[keep])
    rows = np.concatenate(rows)
    cols = np.concatenate(cols)
    A = scipy.sparse.csr_matrix((np.ones(rows.size), (rows, cols)), shape=(V, V))
    deg = np.asarray(A.sum(axis=1)).reshape(-1)
    inv = np.where(deg > 0, 1.0 / np.maximum(deg, 1), 0.0)
    L = scipy.sparse.diags((deg > 0).astype(float)) - scipy.sparse.diags(inv) @ A
    return L.tocsr()


def _boundary_sign(tables, face, u, v):
    """(M, 2) -1 / +1 where u or v sits on an open-boundary edge at 0 / 1, else 0."""
    b = tables.kind[face] == 0
    su = np.where((u <= 0) & b[:, 3], -1.0, np.where((u >= 1) & b[:, 1], 1.0, 0.0))
    sv = np.where((v <= 0) & b[:, 0], -1.0, np.where((v >= 1) & b[:, 2], 1.0, 0.0))
    return np.stack([su, sv], axis=1)


def _nudge_corners(u, v, eps=1e-6):
    """Move correspondences sitting exactly on a ptex face's corner slightly inside.

    At a corner the parametric derivatives can vanish (extraordinary vertices, boundary
    corners): a point there could never move again, and the lifted fit would stall.
    """
    cu = (u <= 0) | (u >= 1)
    cv = (v <= 0) | (v >= 1)
    c = cu & cv
    if c.any():
        u = np.where(c, np.clip(u, eps, 1 - eps), u)
        v = np.where(c, np.clip(v, eps, 1 - eps), v)
    return u, v


def _seg(vals, ids, n):
    return jax.ops.segment_sum(vals, ids, num_segments=n)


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


def _row_metric(T_raw, r_raw, bsign, metric, wts, lock, edge):
    """Per-row 3x3 residual weights G (the cost of a row is |G r|^2) and the coordinates held
    on an open-boundary edge.

    Data rows: G = sqrt(weight) I; with the edge model (``edge``) a point beyond the open
    boundary (its correspondence on a boundary edge, the point outside it in the surface's
    plane) drops its residual's component along the outward conormal m (G = sqrt(w)(I - m m^T))
    and keeps that coordinate on the edge: its in-plane offset belongs to the boundary term.
    Boundary-term rows (``lock``): G = metric (sqrt(K) m m^T), both coordinates fixed.
    """
    dtype = T_raw.dtype
    eye3 = jnp.eye(3, dtype=dtype)
    beyond = jnp.zeros(bsign.shape, bool)
    G = metric * wts[:, None, None]
    if edge:
        P = jnp.broadcast_to(eye3, G.shape)
        cols = []
        for c in (0, 1):
            cross, along = T_raw[:, :, c], T_raw[:, :, 1 - c]
            aa = jnp.maximum(jnp.sum(along * along, -1), 1e-300)
            m = cross - along * (jnp.sum(along * cross, -1) / aa)[:, None]
            m = m * (bsign[:, c] / jnp.maximum(jnp.linalg.norm(m, axis=-1), 1e-300))[:, None]
            b = (bsign[:, c] != 0) & (jnp.sum(-r_raw * m, -1) > 0) & ~lock
            P = P - b[:, None, None] * (m[:, :, None] * m[:, None, :])
            cols.append(b)
        beyond = jnp.stack(cols, -1)
        G = jnp.einsum("mij,mjk->mik", G, P)
    return G, beyond


@functools.partial(jax.jit, static_argnames=("edge",))
def _row_cost(d, X, face, u, v, pts, wts, bsign, metric, lock, edge):
    """(rows,) weighted squared residuals |G r|^2 and raw distances |r| at (X, face, u, v)."""
    vals, _ = evaluate_kernel(d, X, face, u, v, order=1)
    r_raw = vals[:, 0] - pts
    T_raw = jnp.stack([vals[:, 1], vals[:, 2]], -1)
    G, _ = _row_metric(T_raw, r_raw, bsign, metric, wts, lock, edge)
    r = jnp.einsum("mij,mj->mi", G, r_raw)
    return jnp.sum(r * r, -1), jnp.sqrt(jnp.sum(r_raw * r_raw, -1))


@functools.partial(jax.jit, static_argnames=("num_vertices", "cg_maxiter", "dense", "edge"))
def _schur_step(d, X, face, u, v, pts, wts, bsign, metric, lock, lam, mu_t, beta, lap_r, lap_c,
                lap_v, cg_tol, num_vertices, cg_maxiter, dense=False, edge=False):
    """One Levenberg-Marquardt step with the per-point (u, v) blocks eliminated.

    Rows: data points (residual S(face, u, v) - pts weighted by ``_row_metric``) and, with
    ``lock``, boundary-term rows at fixed parameters. Returns dX (V, 3), duv (M, 2), cost at the
    current state, cost of the linear model after the step, CG iterations and relative
    residual, per-row distances |r_i|.
    """
    V = num_vertices
    dtype = X.dtype
    NP = d.num_points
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
    flat_idx = idx.reshape(-1)

    def to_cage(yl):  # M^T
        return _seg(m_vals[:, None] * yl[m_rows], m_cols, V)

    def Jx(z):
        zl = all_points(d, z)
        return jnp.einsum("mij,mj->mi", G, jnp.einsum("ms,msc->mc", w0, zl[idx]))

    def JxT(y):
        y = jnp.einsum("mji,mj->mi", G, y)
        yl = _seg((w0[:, :, None] * y[:, None, :]).reshape(-1, 3), flat_idx, NP)
        return to_cage(yl)

    def Lmv(z):
        return _seg(lap_v[:, None] * z[lap_c], lap_r, V)

    def LTmv(z):
        return _seg(lap_v[:, None] * z[lap_r], lap_c, V)

    # Marquardt scaling of the control points: c_k = sum_i w_ik^2 (cage space, approx.)
    cl = _seg((w0 * w0 * cs[:, None]).reshape(-1), flat_idx, NP)
    c = _seg(m_vals * m_vals * cl[m_rows], m_cols, V)
    c = c + 1e-3 * jnp.mean(c) + 1e-30
    lapdiag = _seg(lap_v * lap_v, lap_c, V)
    Dl = _seg(((w0 * w0)[:, :, None, None] * GPG[:, None, :, :]).reshape(-1, 3, 3), flat_idx, NP)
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
    return dX, duv, cost0, cost_lin, cg_it, cg_res, dist


@jax.jit
def _reg_cost(X, beta, lap_r, lap_c, lap_v):
    LX = _seg(lap_v[:, None] * X[lap_c], lap_r, X.shape[0])
    return beta * jnp.sum(LX * LX)


# ----------------------------------------------------------------------------- the fit
def fit(surface, points, *, control_points=None, method: str = "lifted", solver: str = "schur",
        regularization: float = 1e-4, max_iterations: int = 100, ftol: float = 1e-3,
        atol: float = 1e-14, correspondences=None, weights=None, cg_tol: float | None = None,
        cg_max_iterations: int = 200, short_solve_steps: int = 5, max_uv_step: float = 0.5,
        tangential_damping: float = 0.1, linear_solver: str = "auto", boundary: str = "auto",
        boundary_samples: int = 4, continuation="auto", reproject_every=None, callback=None,
        verbose: bool = False) -> FitResult:
    """Fit the control points of ``surface``'s cage to ``points`` (M, 3).

    Args:
        surface: a ``ccjax.Surface`` (its cage gives the topology and, unless
            ``control_points`` is given, the starting control points).
        points: (M, 3) finite data points.
        control_points: optional (V, 3) starting control points.
        method: ``"lifted"`` (control points and correspondences together, default) or
            ``"alternating"`` (closest point / linear solve baseline).
        solver: for the lifted method, ``"schur"`` (own Levenberg-Marquardt with the
            per-point blocks eliminated and matrix-free CG, default), ``"optimistix"``
            (optimistix.LevenbergMarquardt with a lineax.LSMR inner solve) or
            ``"optimistix-schur"`` (optimistix.LevenbergMarquardt with our lineax solver
            ``ccjax._fit.lineax_schur.SchurComplement``: the per-point blocks eliminated, CG
            on the control points).
        regularization: weight alpha >= 0 of the umbrella-Laplacian smoothness term
            (mean squared Laplacian of the normalised cage against the mean squared
            point distance). 0 for exact data.
        max_iterations: outer iterations (LM steps; short solves times
            ``short_solve_steps`` for optimistix; alternations).
        ftol: the convergence test: stop when the objective decreases by less than
            ftol * objective in two accepted steps in a row (one alternation / short solve
            for those methods) -- the lifted Schur fit also asks that no control point
            moved by more than half the RMS distance in those steps -- once any
            continuation has reached ``regularization``
            (default 1e-3: the RMS then changes by ~0.05 % per step; measured on the demo,
            the last 125 of 200 iterations gained 2.6 % in RMS). ``max_iterations`` is the
            safety net; ``FitResult.converged`` / ``message`` say which stopped the fit.
            atol: stop when the RMS residual (normalised to the bounding-box diagonal) is
            below atol.
        correspondences: optional initial (face, u, v); else ``project``.
        weights: optional (M,) non-negative per-point weights.
        cg_tol: relative tolerance of the inner CG (default: adaptive, min(1e-2, sqrt of
            the relative objective), at least 1e-10). cg_max_iterations: its limit.
        short_solve_steps: optimistix steps between walks.
        max_uv_step: longest (u, v) step per point per iteration (ptex units).
        tangential_damping: extra damping (relative) of the control points' moves along the
            surface, which are nearly free in the lifted problem (schur solver).
        linear_solver: the Schur system's solve: ``"cg"`` (matrix-free preconditioned
            conjugate gradients), ``"dense"`` (formed and Cholesky-factored; small cages) or
            ``"auto"`` (currently cg; dense is exact but slow to form, for tiny cages only).
        boundary: open cages only. ``"edge"``: the fitted boundary follows the edge of the
            data, estimated by maximum likelihood from the points near it (uniform density up
            to the edge plus Gaussian noise; ``ccjax._fit.edge``); ``"cover"``: the surface
            only has to cover the points, so its boundary may run on past the data's edge;
            ``"auto"`` (default): ``"edge"`` for the lifted Schur solver, ``"cover"``
            otherwise (the only model of the optimistix and alternating solvers).
        boundary_samples: windows per boundary ptex edge for ``"edge"``.
        continuation: graduated regularisation (schur solver): the fit starts with this
            regularization weight (e.g. 0.1) and lowers it 10x whenever the fit stops making
            progress, down to ``regularization``; smoothing irons out folds of a poor starting
            surface, which the data term alone does not (a folded sheet still passes through
            the points). ``"auto"`` (default): on, from 0.1, when the starting surface folds
            over in more than 1 % of its ptex faces (``folded_fraction``), else off;
            None: off.
        reproject_every: every that many iterations, replace a point's correspondence by its
            global closest point (dense samples, KD-tree, Newton; as at the start) where that
            is closer. None (default): every 10 iterations when continuation is on, else never;
            0: never.
        callback: called with every history entry (a dict). verbose: print them.
    """
    from .._eval.surface import Surface

    if not isinstance(surface, Surface):
        raise TypeError(f"fit expects a ccjax.Surface, got {type(surface).__name__}")
    surface._refuse_holes("fit")
    if method not in METHODS:
        raise ValueError(f"method must be one of {METHODS}, got {method!r}")
    if solver not in SOLVERS:
        raise ValueError(f"solver must be one of {SOLVERS}, got {solver!r}")
    if not (np.isfinite(regularization) and regularization >= 0):
        raise ValueError(f"regularization must be a finite number >= 0, got {regularization!r}")
    if linear_solver not in ("auto", "cg", "dense"):
        raise ValueError(f"linear_solver must be 'auto', 'cg' or 'dense', got {linear_solver!r}")
    if isinstance(continuation, str):
        if continuation != "auto":
            raise ValueError(f"continuation must be 'auto', None or a number, got {continuation!r}")
    elif continuation is not None and not (np.isfinite(continuation) and continuation >= 0):
        raise ValueError(f"continuation must be a finite number >= 0, got {continuation!r}")
    if reproject_every is not None and int(reproject_every) < 0:
        raise ValueError("reproject_every must be >= 0")
    if boundary not in BOUNDARY_MODELS:
        raise ValueError(f"boundary must be one of {BOUNDARY_MODELS}, got {boundary!r}")
    lifted_schur = method == "lifted" and solver == "schur"
    if boundary == "edge" and not lifted_schur:
        raise ValueError("boundary='edge' needs method='lifted' with solver='schur'")
    if not lifted_schur and not (isinstance(continuation, str) or continuation is None):
        raise ValueError("continuation needs method='lifted' with solver='schur'")
    if not lifted_schur and reproject_every is not None:
        raise ValueError("reproject_every needs method='lifted' with solver='schur'")
    if int(boundary_samples) < 1:
        raise ValueError("boundary_samples must be >= 1")
    if int(max_iterations) < 0:
        raise ValueError("max_iterations must be >= 0")
    pts = check_points(points)
    M = pts.shape[0]
    X0 = np.asarray(surface._check_control_points(control_points), np.float64)
    if not np.all(np.isfinite(X0)):
        raise ValueError("control points contain NaN or infinite coordinates")
    if weights is None:
        wts = np.ones(M)
    else:
        wts = np.asarray(weights, np.float64).reshape(-1)
        if wts.shape != (M,) or not np.all(np.isfinite(wts)) or np.any(wts < 0):
            raise ValueError("weights must be M finite non-negative numbers")
        if not np.any(wts > 0):
            raise ValueError(f"weights are all zero: none of the {M} points would be fitted")
    options = dict(method=method, solver=solver, regularization=float(regularization),
                   max_iterations=int(max_iterations), ftol=ftol, atol=atol, cg_tol=cg_tol,
                   cg_max_iterations=cg_max_iterations, short_solve_steps=short_solve_steps,
                   max_uv_step=max_uv_step, tangential_damping=tangential_damping,
                   linear_solver=linear_solver, boundary=boundary,
                   boundary_samples=int(boundary_samples), continuation=continuation,
                   reproject_every=reproject_every)
    t_start = time.perf_counter()
    dtype = jnp.result_type(float)
    # normalise: centre of the points' bounding box at 0, diagonal 1
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    centre = (lo + hi) / 2
    scale = float(safe_norm(hi - lo))
    if not scale > 0:
        scale = max(float(np.abs(pts).max()), 1.0)
    if not np.isfinite(scale):  # a bounding box beyond float64's range (1e308)
        raise ValueError(f"points span {hi - lo}: too large to fit in float64 (the bounding "
                         f"box diagonal overflows); scale the data down")
    pn = (pts - centre) / scale
    Xn = (X0 - centre) / scale
    topo = surface.topology
    tables = walk_tables(topo)
    V = topo.num_vertices
    L = laplacian(topo).tocoo()
    beta_unit = float(np.sum(wts > 0)) / max(np.count_nonzero(topo.vertex_kind), 1)
    beta = float(regularization) * beta_unit

    # initial correspondences
    t0 = time.perf_counter()
    Xj = jnp.asarray(Xn, dtype)
    if correspondences is None:
        pr = project(surface, pn, Xj, max_iterations=20, tol=1e-10, walk_tables_=tables)
        face, u, v = pr.face, pr.u, pr.v
    else:
        face, u, v = (np.array(a).reshape(-1) for a in correspondences)
        if not (face.shape == u.shape == v.shape == (M,)):
            raise ValueError("correspondences must be three arrays of M entries")
        face = face.astype(np.int64)
        u = np.clip(u.astype(np.float64), 0, 1)
        v = np.clip(v.astype(np.float64), 0, 1)
    t_init = time.perf_counter() - t0

    use_edge = (boundary in ("auto", "edge") and lifted_schur and bool(tables.boundary.any()))
    options["boundary"] = "edge" if use_edge else "cover"
    edge = EdgeModel(tables, topo, int(boundary_samples)) if use_edge else None
    ctx = _Problem(surface=surface, tables=tables, pn=pn, wts=wts, V=V, L=L, beta=beta,
                   beta_unit=beta_unit, t_start=t_start, callback=callback, verbose=verbose,
                   options=options, dtype=dtype, scale=scale, edge=edge)
    t0 = time.perf_counter()
    if method == "alternating":
        Xn, face, u, v, history, converged, message, results = _alternating(ctx, Xn, face, u, v)
        solver_used = "alternating"
    elif solver == "schur":
        Xn, face, u, v, history, converged, message, results = _lifted_schur(ctx, Xn, face, u, v)
        solver_used = "schur"
    else:
        from .optx import lifted_optimistix

        Xn, face, u, v, history, converged, message, results = lifted_optimistix(ctx, Xn, face,
                                                                                   u, v)
        solver_used = solver
    t_solve = time.perf_counter() - t0
    # final warm-started projection: distances to the closest points of the fitted surface
    t0 = time.perf_counter()
    pr = project(surface, pn, jnp.asarray(Xn, dtype), init=(face, u, v), max_iterations=20,
                 tol=1e-12, walk_tables_=tables)
    t_final = time.perf_counter() - t0
    dist = pr.distance * scale
    X = Xn * scale + centre
    sel = wts > 0
    rms = float(safe_norm(dist[sel]) / np.sqrt(sel.sum()))
    if not (np.isfinite(rms) and np.all(np.isfinite(X))):
        converged = False
        message = f"failed: non-finite residual or control points (after: {message})"
    return FitResult(
        control_points=X, cage=surface.cage.with_vertices(X), face=pr.face, u=pr.u, v=pr.v,
        distance=dist, rms=rms, max_distance=float(dist[sel].max()) if sel.any() else 0.0,
        history=history, converged=converged, message=message, solver_results=results,
        method=method, solver=solver_used, options=options,
        timings=dict(initial_projection=t_init, solve=t_solve, final_projection=t_final))


def _rms(wts, dist, neff):
    return float(np.sqrt(np.sum(np.where(wts > 0, dist, 0.0) ** 2) / neff))


#: the lifted fit's convergence test also asks that the largest control-point move of the
#: step be at most this fraction of the RMS distance
_STEP_OVER_RMS = 0.5


def _ftol_message(ftol, step=False):
    return (f"converged: the objective fell by less than {ftol:g} of itself per step (ftol)"
            + (f" and no control point moved more than {_STEP_OVER_RMS:g} x the RMS distance"
               if step else ""))


def _record(ctx, history, entry):
    entry["time"] = time.perf_counter() - ctx.t_start
    history.append(entry)
    if ctx.callback is not None:
        ctx.callback(dict(entry))
    if ctx.verbose:
        extra = ""
        if "lambda" in entry:
            extra += f"  lambda {entry['lambda']:.1e}"
        if "cg_iterations" in entry:
            extra += f"  cg {entry['cg_iterations']} ({entry.get('cg_residual', 0.0):.1e})"
        print(f"iter {entry['iteration']:4d}  rms {entry['rms']:.4e}  max {entry['max']:.4e}  "
              f"time {entry['time']:7.2f} s{extra}", flush=True)


def _distances_host(ctx, Xn, face, u, v):
    loc = _Local(ctx.surface, jnp.asarray(Xn, ctx.dtype), face, u, v, ctx.pn)
    return loc.dist


_CONTINUATION_START = 1e-1  # regularization weight of the first continuation stage
_FOLDED_FRACTION = 0.01  # "auto" continuation: starting surface folded in > 1 % of ptex faces
_STAGE_TOL = 1e-3  # a stage ends at an accepted step with relative decrease below this
_REPROJECT_EVERY = 10  # global re-projection period (iterations) when continuation is on


def folded_fraction(surface, X, n: int = 4) -> float:
    """Fraction of ptex faces where the limit surface of control points X folds over.

    The normals of an n x n grid of samples of every ptex face are compared with their grid
    neighbours; a reversal (negative dot product) marks a fold line through the face (on a
    smooth surface neighbouring normals at this spacing agree).
    """
    P = surface.num_ptex
    face, u, v = face_grid(P, n)
    X = jnp.asarray(X, jnp.result_type(float))
    N = _Local(surface, X, face, u, v, np.zeros((face.size, 3))).normal.reshape(P, n, n, 3)
    d = np.minimum(np.sum(N[:, 1:] * N[:, :-1], -1).min(axis=(1, 2)),
                   np.sum(N[:, :, 1:] * N[:, :, :-1], -1).min(axis=(1, 2)))
    return float(np.mean(d < 0))


def _global_reproject(ctx, Xn):
    pr = project(ctx.surface, ctx.pn, jnp.asarray(Xn, ctx.dtype), max_iterations=20,
                 tol=1e-10, walk_tables_=ctx.tables)
    return pr.face, pr.u, pr.v, pr.distance


def _lifted_schur(ctx, Xn, face, u, v):
    surface, tables, pn, wts, opts = ctx.surface, ctx.tables, ctx.pn, ctx.wts, ctx.options
    dtype, V, beta, scale, neff, lap = ctx.dtype, ctx.V, ctx.beta, ctx.scale, ctx.neff, ctx.lap
    M = pn.shape[0]
    d = surface._engine
    edge = ctx.edge
    # rows: the M data points, then the boundary term's J rows (fixed parameters on the
    # boundary curve, targets and weights re-estimated at every accepted state; _fit.edge)
    if edge is not None:
        ef, eu, ev = edge.face, edge.u, edge.v
    else:
        ef, eu, ev = np.zeros(0, np.int64), np.zeros(0), np.zeros(0)
    J = ef.size
    size = _bucket(M + J)

    def padded(a, fill=0, dt=dtype):
        return jnp.asarray(_pad(a, size, fill), dt)

    w_rows = padded(np.concatenate([np.sqrt(wts), np.ones(J)]))  # residuals carry sqrt(weight)
    lock = padded(np.arange(M + J) >= M, False, bool)
    pts0 = padded(np.concatenate([pn, np.zeros((J, 3))]))
    metric0 = padded(np.concatenate([np.broadcast_to(np.eye(3), (M, 3, 3)), np.zeros((J, 3, 3))]))

    lam, nu = 1e-3, 2.0
    # graduated regularisation (continuation): start with a strong smoothness weight, which
    # irons out folds of the starting surface (a folded sheet still passes through the points,
    # a local minimum the data term alone does not leave), and lower it 10x whenever the fit
    # at the current weight stops making progress, down to the user's
    beta_user = beta
    alpha = opts["regularization"]
    cont = opts["continuation"]
    if isinstance(cont, str):
        folded = folded_fraction(surface, Xn)
        cont = _CONTINUATION_START if folded > _FOLDED_FRACTION else None
        if ctx.verbose:
            print(f"  starting surface folded in {100 * folded:.1f} % of its ptex faces: "
                  f"continuation {'on' if cont else 'off'}", flush=True)
    if cont is not None and float(cont) > alpha:
        alpha = float(cont)
    active = alpha > opts["regularization"]
    beta = alpha * ctx.beta_unit if active else beta_user
    k_re = opts["reproject_every"]
    k_re = (_REPROJECT_EVERY if active else 0) if k_re is None else int(k_re)
    dense = opts["linear_solver"] == "dense"
    history, results = [], []
    converged, message = False, "maximum number of iterations reached"
    small = 0
    cost = cost_first = None
    rows = last_info = None

    def build(Xn, face, u, v, dist):
        """Row arrays at the state (Xn, face, u, v)."""
        r = dict(pts=pts0, metric=metric0, info=None)
        if edge is not None:
            tg, mt, r["info"] = edge.rows(surface, jnp.asarray(Xn, dtype), pn, face, u, v,
                                          edge.noise(face, dist, wts), wts)
            r["pts"] = pts0.at[M:M + J].set(jnp.asarray(tg, dtype))
            r["metric"] = metric0.at[M:M + J].set(jnp.asarray(mt, dtype))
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
    for it in range(1, opts["max_iterations"] + 1):
        u, v = _nudge_corners(u, v)
        if rows is None:
            rows = build(Xn, face, u, v, dist)
            last_info = rows["info"]
        rel = 1.0 if cost is None else cost / max(cost_first, 1e-300)
        tol = opts["cg_tol"] if opts["cg_tol"] is not None else float(
            np.clip(np.sqrt(rel), 1e-10, 1e-2))
        out = _schur_step(d, jnp.asarray(Xn, dtype), *row_args(rows), jnp.asarray(lam, dtype),
                          jnp.asarray(min(opts["tangential_damping"], 10.0 * lam), dtype),
                          jnp.asarray(beta, dtype), *lap, jnp.asarray(tol, dtype),
                          num_vertices=V, cg_maxiter=int(opts["cg_max_iterations"]),
                          dense=dense, edge=edge is not None)
        dX, duv, cost0, cost_lin, cg_it, cg_res, dist = out
        dX = np.asarray(dX, np.float64)
        duv = np.array(duv, np.float64)[:M]
        cost0, cost_lin = float(cost0), float(cost_lin)
        dist = np.asarray(dist, np.float64)[:M]
        if cost is None:
            cost_first = cost0
            _record(ctx, history, dict(iteration=0, rms=_rms(wts, dist, neff) * scale,
                                       max=float(dist[wts > 0].max()) * scale, cost=cost0,
                                       **{"lambda": lam},
                                       accepted=True, cg_iterations=0))
        cost = cost0
        if np.sqrt(cost0 / neff) <= opts["atol"]:
            converged, message = True, "residual below atol"
            break
        # step, walk
        n = np.hypot(duv[:, 0], duv[:, 1])
        big = n > opts["max_uv_step"]
        duv[big] *= (opts["max_uv_step"] / n[big])[:, None]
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
            small = small + 1 if decrease <= opts["ftol"] * cost1 and not still else 0
            shown = dist1
            dist = dist1
            rows = None  # the boundary rows follow the new state
            if beta > beta_user and decrease <= _STAGE_TOL * cost1:
                alpha = alpha / 10.0
                if alpha <= max(opts["regularization"], 1e-7):
                    alpha, beta = opts["regularization"], beta_user
                else:
                    beta = alpha * ctx.beta_unit
                small = 0
                if ctx.verbose:
                    print(f"  continuation: regularization -> {alpha:.1e}", flush=True)
        else:
            lam *= nu
            nu *= 2.0
            shown = dist
        results.append("accepted" if accepted else "rejected")
        entry = dict(iteration=it, rms=_rms(wts, shown, neff) * scale,
                     max=float(shown[wts > 0].max()) * scale, cost=cost,
                     **{"lambda": lam}, accepted=accepted,
                     cg_iterations=int(cg_it), cg_residual=float(cg_res),
                     step=float(np.abs(dX).max()) * scale)
        if last_info is not None:
            entry["boundary_windows"] = last_info["windows"]
        _record(ctx, history, entry)
        if accepted and np.sqrt(cost / neff) <= opts["atol"]:
            converged, message = True, "residual below atol"
            break
        if k_re > 0 and it % k_re == 0:
            # global closest points for the current X (dense samples + KD-tree + Newton):
            # a point takes them where they are closer, which can only lower the cost
            nf, nu_, nv_, ndist = _global_reproject(ctx, Xn)
            cur = _distances_host(ctx, Xn, face, u, v)
            better = ndist < cur * (1 - 1e-9)
            if better.any():
                face, u, v = (np.where(better, a, b) for a, b in ((nf, face), (nu_, u), (nv_, v)))
                dist = np.where(better, ndist, cur)
                rows = None
            if ctx.verbose:
                print(f"  reprojection: {int(better.sum())} points moved, rms "
                      f"{_rms(wts, cur, neff) * scale:.4e} -> {_rms(wts, dist, neff) * scale:.4e}",
                      flush=True)
        if small >= 2 and beta <= beta_user:
            converged, message = True, _ftol_message(opts["ftol"], step=True)
            break
        if lam > 1e12:
            message = "damping exceeded 1e12 (no further progress)"
            break
    return Xn, face, u, v, history, converged, message, results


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
    for it in range(1, opts["max_iterations"] + 1):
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
        small = small + 1 if cost - new <= opts["ftol"] * new else 0
        cost = new
        results.append("alternation")
        _record(ctx, history, dict(iteration=it, rms=_rms(wts, dist, neff) * scale,
                                   max=float(dist[wts > 0].max()) * scale, cost=cost, accepted=True))
        if np.sqrt(cost / neff) <= opts["atol"]:
            converged, message = True, "residual below atol"
            break
        if small >= 2:
            converged, message = True, _ftol_message(opts["ftol"])
            break
    return Xn, face, u, v, history, converged, message, results
