"""The surface-to-data term of the lifted fit: no part of the fitted surface far from the data.

The data term measures the points' distances to the surface, so a part of the surface no
point is attached to costs nothing: a sheet bridging a concavity of the scan (the demo's
template spans the hollow under the chin) or a region of the start that no point projects
to stays wherever the start and the regulariser left it, far from the data, while the
data-to-surface RMS looks fine.

Coverage rows measure the other direction. A fixed grid of samples (face, u, v) of every
ptex face (``per_face`` x ``per_face``) is pulled towards the data where it is farther than
``reach`` from its nearest data point p: the row's residual is n . (S(face, u, v; X) - t),
n the surface's unit normal there and t the point at distance ``reach`` from p towards the
sample, so the cost is ((n . d / |d|) (|d| - reach))^2 with d = S - p for a sample beyond
reach and 0 within it. Along the normal only: a sheet spanning a concavity has the data
behind it and is pulled in, while a sheet spanning a hole in the data (its nearest points
on the hole's rim, beside it) is left nearly alone, and no sample drags the surface along
itself towards a discrete point. ``reach`` is a few point spacings (``REACH`` x the local
spacing at p: its distance to its 6th neighbour over sqrt(6 / pi), at least the median
nearest-neighbour distance), so it follows the density of the scan: a surface that runs
through the data has a point within about one local spacing of every sample, so where the
data are, the term is exactly zero and biases nothing. The row weights are the samples' shares of the surface area times ``weight`` x the
sum of the data weights: a stretch of surface beyond reach weighs as much as the points it
would carry at the data's density. Targets and weights are re-found at every accepted
state (nearest neighbours from a KD-tree of the points).

With the ``"edge"`` boundary model, the ptex faces of the cage faces that touch the boundary
have no samples: the edge model decides where the rim goes, and samples there pulled the rim
towards the data sideways and held it in a bad state (the opened Blub, seed 0, of the
known-truth benchmark ended at 1.7 / 2.7 sigma with them, 0.21 / 0.18 without).
"""

import numpy as np
import scipy.spatial

from .._apps.project import _Local, face_grid, without_holes

#: reach = REACH x the local point spacing at the nearest data point
REACH = 3.0
_K = 6  # neighbours of the local spacing estimate


class Coverage:
    """Coverage rows for ``surface``, targets among the points ``pn`` with positive weight.

    per_face: samples per side of every ptex face (default: 4, fewer when the surface has
    more ptex faces than a sixteenth of the points, so that the rows never outnumber them).
    skip_boundary: no samples on the ptex faces of cage faces that touch a boundary vertex
    (the fit passes it with the ``"edge"`` boundary model, which decides where the boundary
    goes: a sample there pulls the rim sideways towards points of its own edge model).
    """

    def __init__(self, surface, pn, wts, weight: float, per_face: int | None = None,
                 skip_boundary: bool = False):
        keep = wts > 0
        self.points = np.asarray(pn[keep], np.float64)
        self.tree = scipy.spatial.cKDTree(self.points)
        n = self.points.shape[0]
        if n > 1:
            d, _ = self.tree.query(self.points, k=min(n, _K + 1))
            self.spacing = float(np.median(d[:, 1]))
            # the local spacing at every point: its distance to its K-th neighbour over
            # sqrt(K / pi) (uniform density in the plane), at least the median spacing
            local = d[:, -1] / np.sqrt((d.shape[1] - 1) / np.pi)
            self.local_reach = REACH * np.maximum(local, self.spacing)
        else:
            self.spacing = 0.0
            self.local_reach = np.zeros(n)
        self.reach = REACH * self.spacing
        P = surface.num_ptex
        if per_face is None:
            per_face = int(np.clip(np.floor(np.sqrt(self.points.shape[0] / P)), 1, 4))
        self.per_face = per_face
        self.face, self.u, self.v = without_holes(surface, *face_grid(P, per_face))
        if skip_boundary:
            topo = surface.topology
            touches = np.logical_or.reduceat(topo.vertex_boundary[topo.face_vertices],
                                             topo.face_offsets[:-1])
            inner = ~touches[topo.ptex_face[self.face]]
            self.face, self.u, self.v = self.face[inner], self.u[inner], self.v[inner]
        self.total = float(weight) * float(np.sum(wts[keep]))

    @property
    def size(self) -> int:
        return int(self.face.size)

    def rows(self, surface, X):
        """(targets (K, 3), metrics (K, 3, 3), info) at control points X (normalised units);
        info: ``far`` (samples beyond reach), ``max`` (largest sample-to-data distance)."""
        loc = _Local(surface, X, self.face, self.u, self.v, np.zeros((self.size, 3)))
        area = np.linalg.norm(np.cross(loc.tu, loc.tv), axis=-1)
        dist, idx = self.tree.query(loc.pos)
        near = self.points[idx]
        reach = self.local_reach[idx]
        far = dist > reach
        off = loc.pos - near
        with np.errstate(invalid="ignore", divide="ignore"):
            target = near + np.where(far, reach / np.where(far, dist, 1.0), 0.0)[:, None] * off
        k = self.total * area / max(float(area.sum()), 1e-300)
        n = loc.normal
        metric = np.sqrt(np.where(far, k, 0.0))[:, None, None] * (n[:, :, None] * n[:, None, :])
        return target, metric, dict(far=int(far.sum()), max=float(dist.max()) if dist.size else 0.0)
