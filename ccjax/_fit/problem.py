"""What every solver of ``fit`` shares: the normalised problem (``_Problem``), the Laplacian
regulariser, the per-row residual metric and costs, and the history records."""

import dataclasses
import functools
import time

import jax
import jax.numpy as jnp
import numpy as np
import scipy.sparse
import scipy.sparse.linalg
import scipy.spatial

from .._apps.project import _Local, face_grid, project, samples_per_face, surface_samples
from .._eval import evaluate as evaluate_kernel
from .._eval.batch import evaluate_chunked


@dataclasses.dataclass
class _Problem:
    """What every solver of ``fit`` shares: the normalised problem and the run's options.

    pn: (M, 3) points in normalised coordinates (bounding-box centre 0, diagonal ``scale``
    -> 1); wts: (M,) weights; L: (V, V) Laplacian (COO); beta = regularization * beta_unit;
    edge: the boundary term (``EdgeModel``) or None; coverage: the surface-to-data term
    (``Coverage``) or None."""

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
    options: object  # FitOptions
    dtype: object
    scale: float
    edge: object
    coverage: object = None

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


@jax.jit
def _reg_cost(X, beta, lap_r, lap_c, lap_v):
    LX = _seg(lap_v[:, None] * X[lap_c], lap_r, X.shape[0])
    return beta * jnp.sum(LX * LX)


def _rms(wts, dist, neff):
    return float(np.sqrt(np.sum(np.where(wts > 0, dist, 0.0) ** 2) / neff))


#: the lifted fit's convergence test also asks that the largest control-point move of the
#: step be at most this fraction of the RMS distance
_STEP_OVER_RMS = 0.5


#: regularization weight of the first continuation stage (``continuation="auto"``)
_CONTINUATION_START = 1.0
#: a continuation stage ends when the objective falls by less than this of itself
_STAGE_TOL = 1e-3


class _Continuation:
    """The graduated regularisation of the lifted solvers (Schur and optimistix): the weight
    ``alpha`` starts at ``options.continuation`` ("auto": ``_CONTINUATION_START``) where that
    exceeds ``options.regularization``, and ``lower`` divides it by 10 per stage down to it;
    ``beta`` is the Laplacian weight in the objective's units (``ctx.beta`` at the user's)."""

    def __init__(self, ctx):
        opts = ctx.options
        self.user, self.unit, self.beta_user = opts.regularization, ctx.beta_unit, ctx.beta
        cont = _CONTINUATION_START if isinstance(opts.continuation, str) else opts.continuation
        self.alpha = (float(cont) if cont is not None and float(cont) > self.user
                      else self.user)
        self.active = self.alpha > self.user  # at the start: whether continuation runs

    @property
    def beta(self) -> float:
        return self.alpha * self.unit if self.alpha > self.user else self.beta_user

    @property
    def done(self) -> bool:
        """At the user's weight: the convergence tests may stop the fit."""
        return self.beta <= self.beta_user

    def stage_ends(self, decrease: float, cost: float) -> bool:
        return not self.done and decrease <= _STAGE_TOL * cost

    def lower(self, verbose: bool = False) -> None:
        """The next stage: the weight 10x lower, the user's once below max(it, 1e-7)."""
        self.alpha /= 10.0
        if self.alpha <= max(self.user, 1e-7):
            self.alpha = self.user
        if verbose:
            print(f"  continuation: regularization -> {self.alpha:.1e}", flush=True)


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
        if "grad" in entry:
            extra += f"  grad {entry['grad']:.1e}"
        if "cg_iterations" in entry:
            extra += f"  cg {entry['cg_iterations']} ({entry.get('cg_residual', 0.0):.1e})"
        print(f"iter {entry['iteration']:4d}  rms {entry['rms']:.4e}  max {entry['max']:.4e}  "
              f"time {entry['time']:7.2f} s{extra}", flush=True)


def _distances_host(ctx, Xn, face, u, v):
    loc = _Local(ctx.surface, jnp.asarray(Xn, ctx.dtype), face, u, v, ctx.pn)
    return loc.dist


def folded_faces(surface, X, n: int = 4) -> np.ndarray:
    """(P,) bool: the ptex faces where the limit surface of control points X folds over.

    The normals of an n x n grid of samples of every ptex face are compared with their grid
    neighbours; a reversal (negative dot product) marks a fold line through the face (on a
    smooth surface neighbouring normals at this spacing agree). First derivatives only, in
    padded chunks (``_eval.batch.evaluate_chunked``), so a large cage compiles one shape.
    """
    P = surface.num_ptex
    part = np.flatnonzero(~surface.hole_ptex)  # holes are not part of the surface: no folds
    face, u, v = face_grid(part.size, n)
    face = part[face]
    X = jnp.asarray(X, jnp.result_type(float))
    N = evaluate_chunked(surface, X, face, u, v, order=1)[1].reshape(-1, n, n, 3)
    d = np.minimum(np.sum(N[:, 1:] * N[:, :-1], -1).min(axis=(1, 2)),
                   np.sum(N[:, :, 1:] * N[:, :, :-1], -1).min(axis=(1, 2)))
    out = np.zeros(P, dtype=bool)
    out[part] = d < 0
    return out


def folded_fraction(surface, X, n: int = 4) -> float:
    """Fraction of ptex faces where the limit surface of control points X folds over
    (``folded_faces``)."""
    return float(np.mean(folded_faces(surface, X, n)[~surface.hole_ptex]))


def _global_reproject(ctx, Xn, face, u, v, dist):
    """Global closest points for the points with a closer place elsewhere on the surface.

    Dense samples of the surface of Xn and a KD-tree give every point its nearest sample; the
    points whose sample is closer than their current correspondence (distance ``dist``) are
    the ones attached to the wrong part of the surface, and only they are projected (Newton
    from that sample), so the cost is one sampling and one tree query, not a projection of
    all the points. Returns (face, u, v, dist) with the moved points' new ones.
    """
    X = jnp.asarray(Xn, ctx.dtype)
    per_face = samples_per_face(ctx.surface, ctx.pn.shape[0])
    sf, su, sv, spos = surface_samples(ctx.surface, X, per_face)
    d, k = scipy.spatial.cKDTree(spos).query(ctx.pn, workers=-1)
    cand = np.flatnonzero(np.isfinite(d) & (k < spos.shape[0]) & (d < dist))
    face, u, v, dist = face.copy(), u.copy(), v.copy(), dist.copy()
    if cand.size:
        pr = project(ctx.surface, ctx.pn[cand], X, init=(sf[k[cand]], su[k[cand]], sv[k[cand]]),
                     max_iterations=20, tol=1e-10, walk_tables_=ctx.tables)
        face[cand], u[cand], v[cand], dist[cand] = pr.face, pr.u, pr.v, pr.distance
    return face, u, v, dist
