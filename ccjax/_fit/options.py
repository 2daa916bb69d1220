"""The options of ``fit``: one frozen object, checked once, carried by every solver."""

import dataclasses
import warnings

import numpy as np

METHODS = ("lifted", "alternating")
SOLVERS = ("schur", "optimistix", "optimistix-schur")
BOUNDARY_MODELS = ("auto", "edge", "cover")
LINEAR_SOLVERS = ("auto", "cg", "dense")


@dataclasses.dataclass(frozen=True)
class FitOptions:
    """How ``fit`` runs (``ccjax.fit(surface, points, FitOptions(...))``, or the same names as
    keywords of ``fit``). Every value is checked on construction (ValueError naming it),
    including the combinations only one solver supports.

    Attributes:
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
    continuation: graduated regularisation (lifted method, either solver; optimistix lowers
        the weight between its short solves): the fit starts with this
        regularization weight (e.g. 0.1) and lowers it 10x whenever the fit stops making
        progress, down to ``regularization``; smoothing irons out folds of a poor starting
        surface, which the data term alone does not (a folded sheet still passes through
        the points) and keeps a displaced start from twisting thin parts (fins, flippers)
        whose points first project onto the wrong side. ``"auto"`` (default): on, from 1;
        None: off (a start already near the data: fewer iterations).
    reproject_every: every that many iterations, replace a point's correspondence by its
        global closest point (dense samples and a KD-tree; Newton for the points that have
        a closer sample elsewhere) where that is closer. None (default): every 5 iterations
        when continuation is on, else never; 0: never.
    coverage: weight of the surface-to-data term (lifted method, either solver: the rows
        are fixed during each optimistix short solve; the alternating method ignores it;
        0: off): samples of the fitted surface farther than a few point spacings
        from every data point are pulled back towards the data along the surface normal,
        weighted by the area they stand for as if it carried points at the data's density
        (1, the default: as much as those points would), so that no part of the surface --
        a sheet spanning a concavity of the scan -- sits far from the data while the
        data-to-surface RMS looks fine. Where the surface runs through the data the term is
        zero. With the ``"edge"`` boundary model the faces at the boundary are left to that
        model (``_fit.coverage``).
    """

    method: str = "lifted"
    solver: str = "schur"
    regularization: float = 1e-4
    max_iterations: int = 200
    ftol: float = 1e-3
    atol: float = 1e-14
    cg_tol: float | None = None
    cg_max_iterations: int = 200
    short_solve_steps: int = 5
    max_uv_step: float = 0.5
    tangential_damping: float = 0.1
    linear_solver: str = "auto"
    boundary: str = "auto"
    boundary_samples: int = 4
    continuation: float | str | None = "auto"
    reproject_every: int | None = None
    coverage: float = 1.0

    def __post_init__(self):
        method, solver, continuation = self.method, self.solver, self.continuation
        if method not in METHODS:
            raise ValueError(f"method must be one of {METHODS}, got {method!r}")
        if solver not in SOLVERS:
            raise ValueError(f"solver must be one of {SOLVERS}, got {solver!r}")
        if not (np.isfinite(self.regularization) and self.regularization >= 0):
            raise ValueError(f"regularization must be a finite number >= 0, got "
                             f"{self.regularization!r}")
        if self.linear_solver not in LINEAR_SOLVERS:
            raise ValueError(f"linear_solver must be one of {LINEAR_SOLVERS}, got "
                             f"{self.linear_solver!r}")
        if isinstance(continuation, str):
            if continuation != "auto":
                raise ValueError(f"continuation must be 'auto', None or a number, got "
                                 f"{continuation!r}")
        elif continuation is not None and not (np.isfinite(continuation) and continuation >= 0):
            raise ValueError(f"continuation must be a finite number >= 0, got {continuation!r}")
        if self.reproject_every is not None and int(self.reproject_every) < 0:
            raise ValueError("reproject_every must be >= 0")
        if self.boundary not in BOUNDARY_MODELS:
            raise ValueError(f"boundary must be one of {BOUNDARY_MODELS}, got {self.boundary!r}")
        if self.boundary == "edge" and not self.lifted_schur:
            raise ValueError("boundary='edge' needs method='lifted' with solver='schur'")
        if method != "lifted" and not (isinstance(continuation, str) or continuation is None):
            raise ValueError("continuation needs method='lifted'")
        if not self.lifted_schur and self.reproject_every is not None:
            raise ValueError("reproject_every needs method='lifted' with solver='schur'")
        if not (np.isfinite(self.coverage) and self.coverage >= 0):
            raise ValueError(f"coverage must be a finite number >= 0, got {self.coverage!r}")
        if int(self.boundary_samples) < 1:
            raise ValueError("boundary_samples must be >= 1")
        if int(self.max_iterations) < 0:
            raise ValueError("max_iterations must be >= 0")
        for name in ("regularization", "coverage"):
            object.__setattr__(self, name, float(getattr(self, name)))
        for name in ("max_iterations", "boundary_samples"):
            object.__setattr__(self, name, int(getattr(self, name)))

    @property
    def lifted_schur(self) -> bool:
        """The lifted method with the Schur solver (the only one with the edge model and
        re-projection)."""
        return self.method == "lifted" and self.solver == "schur"

    @classmethod
    def of(cls, options=None, **keywords) -> "FitOptions":
        """``options`` (a FitOptions, or None for the defaults) with ``keywords`` replaced;
        TypeError naming an unknown keyword."""
        if options is None:
            options = cls()
        elif not isinstance(options, cls):
            raise TypeError(f"options must be a ccjax.FitOptions, got {type(options).__name__}")
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(keywords) - names)
        if unknown:
            raise TypeError(f"fit got unexpected keyword argument(s) {', '.join(unknown)}; the "
                            f"options are {', '.join(sorted(names))}")
        return dataclasses.replace(options, **keywords) if keywords else options

    def asdict(self) -> dict:
        return dataclasses.asdict(self)

    def __getitem__(self, name):
        """Dict-style access, as ``FitResult.options`` was a dict: deprecated (one release)."""
        warnings.warn("FitResult.options is a FitOptions now: read options.NAME instead of "
                      "options['NAME']", DeprecationWarning, stacklevel=2)
        return getattr(self, name)
