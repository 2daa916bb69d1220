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
  solves (face ids cannot live in the solver state; the damping and the
  continuation stage carry over between them, ``_fit.optx``).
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
  10x whenever progress stalls (from 1 by default, down to ``regularization``),
  with a global re-projection of the correspondences (closest points from a
  dense sampling, Schur solver) every 5 iterations. The coverage rows
  (``_fit.coverage``) pull samples of the surface far from every data point
  back along their normal.
* ``"alternating"``: the classic baseline. Closest points (``project``), then
  the linear least-squares solve for X with those correspondences fixed
  (limit stencils, one sparse factorisation for the three coordinates).

Library code never flips jax_enable_x64: the fit runs in the dtype of the
cage's control points as JAX sees them (float64 with x64 enabled).
"""


from typing import TYPE_CHECKING

import dataclasses
import time

import jax.numpy as jnp
import numpy as np

from .._apps.project import project, surface_walk_tables
from .._mesh.checks import check_points, safe_norm
from .alternating import _alternating
from .coverage import Coverage
from .edge import EdgeModel
from .options import FitOptions
from .problem import _Problem, laplacian
from .schur import _lifted_schur

from collections.abc import Callable
from numpy.typing import ArrayLike

if TYPE_CHECKING:
    from .._eval.surface import Surface




# ----------------------------------------------------------------------------- results
@dataclasses.dataclass(frozen=True)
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
            solver_result, regularization (the continuation stage's weight; optimistix),
            far_samples and surface_to_data_max (coverage: samples beyond reach, the
            largest sample-to-data distance). The Schur solver also records ``step`` (largest
            control-point move of the step, input units) and ``grad`` (the objective's gradient
            norm over the free control-point and (u, v) coordinates, halved and divided by
            sqrt(number of points), in units of the points' bounding-box diagonal, at the state
            the iteration started from: 0 at a stationary point).
        converged: whether a convergence test (not the iteration limit) stopped the fit.
        message: why it stopped.
        solver_results: optimistix result names of every short solve (``"optimistix"``),
            else the stop reason of every outer iteration.
        method, solver: what ran; options: the ``FitOptions`` used (boundary resolved to
            "edge" or "cover"); timings: seconds spent in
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
    options: FitOptions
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

    def surface(self) -> "Surface":
        """The fitted limit surface (a new ``Surface``; analyses the cage again)."""
        from .._eval.surface import Surface

        return Surface(self.cage)

    def folded_faces(self, surface: "Surface | None" = None) -> np.ndarray:
        """(P,) bool: the ptex faces where the fitted limit surface folds over (its normal
        reverses between neighbours of a 4 x 4 grid of samples of the face; holes excluded).
        A fold is a sheet doubled back on itself, which the data term does not pull out again
        (``ccjax fit`` warns about them). ``surface``: the Surface that was fitted (saves
        analysing the cage again)."""
        from .problem import folded_faces

        return folded_faces(self.surface() if surface is None else surface, self.control_points)


# ----------------------------------------------------------------------------- the fit
def fit(surface: "Surface", points: ArrayLike, options: FitOptions | None = None, *,
        control_points: ArrayLike | None = None, correspondences: tuple | None = None,
        weights: ArrayLike | None = None, callback: Callable[[dict], None] | None = None,
        verbose: bool = False, **option_keywords) -> FitResult:
    """Fit the control points of ``surface``'s cage to ``points`` (M, 3).

    Args:
        surface: a ``ccjax.Surface`` (its cage gives the topology and, unless
            ``control_points`` is given, the starting control points).
        points: (M, 3) finite data points.
        control_points: optional (V, 3) starting control points.
        options: how the fit runs (``FitOptions``: method, solver, regularization,
            tolerances, boundary model, continuation, ...); its fields may also be given
            as keywords of ``fit`` (``fit(s, pts, regularization=0.0)``), which replace
            those of ``options``.
        correspondences: optional initial (face, u, v); else ``project``.
        weights: optional (M,) non-negative per-point weights.
        callback: called with every history entry (a dict). verbose: print them.
    """
    from .._eval.surface import Surface

    if not isinstance(surface, Surface):
        raise TypeError(f"fit expects a ccjax.Surface, got {type(surface).__name__}")
    opts = FitOptions.of(options, **option_keywords)
    method, solver = opts.method, opts.solver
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
    tables = surface_walk_tables(surface)
    V = topo.num_vertices
    L = laplacian(topo).tocoo()
    beta_unit = float(np.sum(wts > 0)) / max(np.count_nonzero(topo.vertex_kind), 1)
    beta = opts.regularization * beta_unit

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

    use_edge = (opts.boundary in ("auto", "edge") and opts.lifted_schur
                and bool(tables.boundary.any()))
    opts = dataclasses.replace(opts, boundary="edge" if use_edge else "cover")
    edge = EdgeModel(tables, topo, opts.boundary_samples) if use_edge else None
    coverage = (Coverage(surface, pn, wts, opts.coverage, skip_boundary=use_edge)
                if method == "lifted" and opts.coverage > 0 else None)
    ctx = _Problem(surface=surface, tables=tables, pn=pn, wts=wts, V=V, L=L, beta=beta,
                   beta_unit=beta_unit, t_start=t_start, callback=callback, verbose=verbose,
                   options=opts, dtype=dtype, scale=scale, edge=edge, coverage=coverage)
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
        method=method, solver=solver_used, options=opts,
        timings=dict(initial_projection=t_init, solve=t_solve, final_projection=t_final))
