"""The boundary term of the lifted fit on open cages: where does the data end?

Point-to-surface distances only say that the surface must cover the data: a
fitted boundary may run on past the scan's edge at no cost, and noisy points
just outside the true edge pull it further out. The edge model adds what the
distances leave out, from the likelihood of the points under "uniform density
on the surface up to its boundary, plus isotropic Gaussian noise sigma":

* every point whose correspondence lies in a ptex face with an open-boundary
  edge, at most 3/4 of the face deep, belongs to one window: the nearest
  boundary edge of its face and one of ``samples_per_edge`` bins along it (its
  edge parameter t);
* window j sits at the sample c_j = S(face_j, t_j, s = 0) of the fitted
  boundary curve, with the outward conormal m_j (in the tangent plane,
  perpendicular to the curve) and depth D_j (half the face's depth there);
  a point's in-plane offset x_i = (p_i - C(t_i)) . m(t_i) is measured from its
  own foot on the curve, and the points with x_i > -D_j count;
* with a points per unit depth (the window's own count over D_j; with fewer
  than 3 points, the density per area of its ptex edge's windows times its
  width along the curve) the posterior of the edge offset e is
  p(e) ~ prod_i Phi((e - x_i) / sigma) exp(-a e), e > -D_j (``edge_posterior``);
  its mean e_j is the estimate. The mean, not the maximum: the outermost
  point lies inside the edge by about 1/a on average, which the maximum
  likelihood estimate inherits as a bias;
* the window's row is K_j ((c_j(X) - c_j) . m_j - e_j)^2 with K_j =
  sigma^2 / var_j (the squared distances are 2 sigma^2 times a negative log
  likelihood): fixed parameters, re-estimated at every accepted state;
* points beyond the fitted boundary keep their correspondence on the edge and
  drop their residual's conormal component (their in-plane offset is already
  in the window's likelihood), see ``_fit.problem._row_metric``.

sigma is the current RMS distance to their correspondences of the points two
face rings or more away from the boundary (``noise``), beyond the reach of
the boundary rows. For exact data it goes to 0 with the residual, K_j with it,
and the fit is the plain covering fit; with the RMS of all points instead, the
rows would hold the boundary off the exact solution and so keep sigma up. The model assumes the point density is uniform across a
window; near sharply curved parts of the boundary and boundary extraordinary
vertices it is only roughly so, and the estimates there are the least good.
"""

import numpy as np
import scipy.spatial
import scipy.special

from .._apps.project import _Local
from .._mesh.frames import ROT
from .._mesh.walk import ts_to_uv, uv_to_ts


def edge_posterior(j, x, num, a, D, sigma, grid: int = 256):
    """Posterior mean and variance of the edge offset e of ``num`` windows (flat prior).

    Window k holds the points ``x[j == k]`` (in-plane offsets, > -D[k]), a[k] points per unit
    depth and the noise sigma: log p(e) = sum_i log Phi((e - x_i) / sigma) - a e for e > -D
    (uniform density up to the edge e, blurred by the noise; no points at all is evidence for
    an edge near -D). Evaluated on a grid of ``grid`` points covering the posterior. Windows
    with D <= 0 or a <= 0 get NaN.
    """
    ok = (D > 0) & (a > 0)
    Dw = np.where(ok, D, 1.0)
    aw = np.where(ok, a, 1.0)
    xmax = np.full(num, -np.inf)
    np.maximum.at(xmax, j, x)
    xm = np.maximum(xmax, -Dw)
    lo = np.maximum(xm - 8 * sigma, -Dw)
    hi = xm + 8 * sigma + 14 / aw
    g = np.linspace(0.0, 1.0, grid)
    E = lo[:, None] + (hi - lo)[:, None] * g[None, :]  # (num, grid)
    lp = -aw[:, None] * E
    np.add.at(lp, j, scipy.special.log_ndtr((E[j] - x[:, None]) / sigma))
    lp -= lp.max(axis=1, keepdims=True)
    wq = np.ones(grid)
    wq[[0, -1]] = 0.5  # trapezoidal rule (the density can be largest at e = -D)
    p = np.exp(lp) * wq
    p /= np.sum(p, axis=1, keepdims=True)
    e = np.sum(p * E, axis=1)
    var = np.maximum(np.sum(p * (E - e[:, None]) ** 2, axis=1), ((hi - lo) / grid) ** 2)
    return np.where(ok, e, np.nan), np.where(ok, var, np.nan)


class EdgeModel:
    """Boundary samples of a cage and the per-window edge estimates (see the module doc)."""

    def __init__(self, tables, topology, samples_per_edge: int = 4):
        bp, be = np.nonzero(tables.boundary)
        n = int(samples_per_edge)
        self.n = n
        t = (np.arange(n) + 0.5) / n
        self.face = np.repeat(bp, n)
        self.edge = np.repeat(be, n)
        tt = np.tile(t, bp.size)
        self.u, self.v = ts_to_uv(self.edge, tt, np.zeros_like(tt))
        self.slot = np.full(tables.boundary.shape, -1, dtype=np.int64)
        self.slot[bp, be] = np.arange(bp.size) * n
        self.boundary = tables.boundary
        self.num_rows = self.face.size
        # ptex faces two rings or more away from the boundary (outside the reach of the
        # boundary control points): their residuals give the noise level sigma
        fo, fv = topology.face_offsets, topology.face_vertices
        fid = np.repeat(np.arange(topology.num_faces), np.diff(fo))
        near_v = topology.vertex_boundary.copy()
        for _ in range(2):
            near_f = np.zeros(topology.num_faces, bool)
            np.logical_or.at(near_f, fid, near_v[fv])
            near_v = near_v | np.bincount(fv, near_f[fid], minlength=near_v.size).astype(bool)
        self.interior = ~near_f[topology.ptex_face]

    def windows(self, face, u, v):
        """Window (-1: not near the boundary), nearest boundary ptex edge and edge parameter t
        of every point."""
        b = self.boundary[face]
        best_s = np.full(face.shape, np.inf)
        best = np.full(face.shape, -1, dtype=np.int64)
        edge = np.zeros(face.shape, dtype=np.int64)
        tb = np.zeros(face.shape)
        for e in range(4):
            t, s = uv_to_ts(np.full(face.shape, e), u, v)
            take = b[:, e] & (s < best_s)
            best_s = np.where(take, s, best_s)
            k = np.minimum((t * self.n).astype(np.int64), self.n - 1)
            best = np.where(take, self.slot[face, e] + k, best)
            edge = np.where(take, e, edge)
            tb = np.where(take, t, tb)
        return np.where(best_s <= 0.75, best, -1), edge, tb

    @staticmethod
    def _frame(loc, edge):
        """Outward conormal (unit), depth |d S / d s| (orthogonal to the curve) and speed
        |d S / d t| along the curve."""
        R = ROT[edge]
        dt = R[:, 0, 0, None] * loc.tu + R[:, 0, 1, None] * loc.tv
        ds = R[:, 1, 0, None] * loc.tu + R[:, 1, 1, None] * loc.tv
        cross = ds - dt * (np.sum(dt * ds, -1) / np.maximum(np.sum(dt * dt, -1), 1e-300))[:, None]
        depth = np.linalg.norm(cross, axis=1)
        return -cross / np.maximum(depth, 1e-300)[:, None], depth, np.linalg.norm(dt, axis=1)

    def noise(self, face, dist, wts):
        """RMS distance of the points in faces away from the boundary (all points when fewer
        than 50 are): the noise level sigma for the windows' likelihood. Away from the boundary
        the boundary rows cannot hold the fit off the data, so for exact data sigma goes to 0."""
        sel = self.interior[face] & (wts > 0)
        if np.count_nonzero(sel) < 50:
            sel = wts > 0
        if not sel.any():
            return 0.0
        return float(np.sqrt(np.sum(wts[sel] * dist[sel] ** 2) / np.sum(wts[sel])))

    def rows(self, surface, X, pts, face, u, v, sigma, wts=None, grid: int = 256):
        """The boundary term's rows at the current state (one per window).

        Points of zero weight (``wts``) do not count. Returns targets (J, 3) and metrics
        sqrt(K) m m^T (J, 3, 3) of the rows at the windows' samples (``face``, ``u``, ``v``) and
        a summary dict.
        """
        J = self.num_rows
        loc = _Local(surface, X, self.face, self.u, self.v, np.zeros((J, 3)))
        m, depth, speed = self._frame(loc, self.edge)
        D = 0.5 * depth
        win, edge, t = self.windows(face, u, v)
        sel = np.flatnonzero((win >= 0) & (True if wts is None else wts > 0))
        # each point's in-plane offset from its own foot on the boundary curve
        fu, fv = ts_to_uv(edge[sel], t[sel], np.zeros(sel.size))
        foot = _Local(surface, X, face[sel], fu, fv, np.zeros((sel.size, 3)))
        mi, _, _ = self._frame(foot, edge[sel])
        x = np.sum((pts[sel] - foot.pos) * mi, -1)
        j = win[sel]
        keep = x > -D[j]
        j, x = j[keep], x[keep]
        cnt = np.bincount(j, minlength=J).astype(np.float64)
        sigma = max(float(sigma), 1e-15)
        # points per unit depth of each window: its own count over D, or (fewer than 3 points)
        # the point density per area of its ptex edge's windows times its width along the curve
        width = speed / self.n
        edge_of = np.arange(J) // self.n
        rho = np.bincount(edge_of, cnt) / np.maximum(np.bincount(edge_of, width * D), 1e-300)
        a = np.where(cnt >= 3, cnt / np.maximum(D, 1e-300), rho[edge_of] * width)
        e, var = edge_posterior(j, x, J, a, D, sigma, grid)
        ok = np.isfinite(var)
        K = np.where(ok, sigma ** 2 / np.where(ok, var, 1.0), 0.0)
        e = np.where(ok, e, 0.0)
        targets = loc.pos + e[:, None] * m
        metric = np.sqrt(K)[:, None, None] * (m[:, :, None] * m[:, None, :])
        info = dict(windows=int(ok.sum()), points=int(cnt[ok].sum()),
                    mean_offset=float(np.mean(e[ok]) / sigma) if ok.any() else 0.0)
        return targets, metric, info
