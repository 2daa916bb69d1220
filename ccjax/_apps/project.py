"""Closest points on the exact limit surface: ``project(surface, points)``.

Initial guess: the nearest sample of a dense (u, v) grid on every ptex face
(scipy KD-tree). Refinement: per point, damped Newton on
f(u, v) = |S(u, v) - p|^2 / 2 (Gauss-Newton where the Hessian is not positive
definite), with each step walked across ptex edges (``_mesh.walk``) and accepted
only where it lowers the distance. Open-boundary edges stop the walk, so the
result of a point beyond the surface's edge is its closest point on the
boundary curve.
"""

from typing import TYPE_CHECKING

import dataclasses
import functools
import math

import jax
import jax.numpy as jnp
import numpy as np
from numpy.typing import ArrayLike
import scipy.spatial

from .._eval import evaluate as evaluate_kernel
from .._eval.batch import pad, pieces
from .._mesh.checks import check_points, pow2_scale, safe_norm
from .._mesh.walk import on_boundary, walk, walk_tables

if TYPE_CHECKING:
    from .._eval.surface import Surface


@jax.jit
def _local_kernel(d, X, face, u, v, pts):
    """Position, tangents, normal and r . (Suu, Suv, Svv) with r = S - pts, per point."""
    vals, normal = evaluate_kernel(d, X, face, u, v, order=2)
    r = vals[:, 0] - pts
    hr = jnp.stack([jnp.sum(r * vals[:, 3], -1), jnp.sum(r * vals[:, 4], -1),
                    jnp.sum(r * vals[:, 5], -1)], -1)
    return vals[:, 0], vals[:, 1], vals[:, 2], normal, hr


class _Local:
    """Host copy of ``_local_kernel``'s output for n points (float64 NumPy)."""

    def __init__(self, surface, X, face, u, v, pts):
        parts = []
        for s, e, size in pieces(face.size):  # a few shapes, whatever the loop's sizes
            # padded with (0, 0.5, 0.5): a regular query in most cages, not one at a vertex
            out = _local_kernel(surface._engine, X, jnp.asarray(pad(face[s:e], size), jnp.int32),
                                *(jnp.asarray(pad(a[s:e], size, fill), X.dtype)
                                  for a, fill in ((u, 0.5), (v, 0.5), (pts, 0.0))))
            parts.append([np.asarray(a[:e - s], np.float64) for a in out])
        self.pos, self.tu, self.tv, self.normal, self.hr = (
            np.concatenate(a) if len(parts) > 1 else np.array(a[0]) for a in zip(*parts))
        r = self.pos - pts
        self.dist = safe_norm(r)
        self.g = np.stack([np.sum(self.tu * r, -1), np.sum(self.tv * r, -1)], -1)

    def take(self, idx):
        o = object.__new__(_Local)
        for k in ("pos", "tu", "tv", "normal", "hr", "dist", "g"):
            setattr(o, k, getattr(self, k)[idx])
        return o

    def put(self, idx, other):
        for k in ("pos", "tu", "tv", "normal", "hr", "dist", "g"):
            getattr(self, k)[idx] = getattr(other, k)

    def step(self, mu, fix_u=None, fix_v=None):
        """Damped Newton step (Gauss-Newton where the Hessian is not positive definite);
        ``fix_u`` / ``fix_v``: (Q,) bool, coordinates held (a point on a hole's rim whose
        descent leaves the surface there): the step is the Newton step in the other one."""
        # far points (1e300) overflow the products: such a point takes no step
        with np.errstate(over="ignore", invalid="ignore"):
            a = np.sum(self.tu * self.tu, -1)
            b = np.sum(self.tu * self.tv, -1)
            c = np.sum(self.tv * self.tv, -1)
            fa, fb, fc = a + self.hr[:, 0], b + self.hr[:, 1], c + self.hr[:, 2]
            tr = a + c
            pd = (fa > 0) & (fc > 0) & (fa * fc - fb * fb > 1e-10 * tr * tr)
            ha = np.where(pd, fa, a) + mu * a + 1e-14 * tr
            hb = np.where(pd, fb, b)
            hc = np.where(pd, fc, c) + mu * c + 1e-14 * tr
            det = ha * hc - hb * hb
            ok = det > 0
            det = np.where(ok, det, 1.0)
            g = self.g
            du = np.where(ok, -(hc * g[:, 0] - hb * g[:, 1]) / det, 0.0)
            dv = np.where(ok, -(ha * g[:, 1] - hb * g[:, 0]) / det, 0.0)
            if fix_u is not None:
                fu, fv = fix_u & ~fix_v, fix_v & ~fix_u
                du = np.where(fix_u, 0.0, np.where(fv, -g[:, 0] / np.where(ha > 0, ha, 1.0), du))
                dv = np.where(fix_v, 0.0, np.where(fu, -g[:, 1] / np.where(hc > 0, hc, 1.0), dv))
            fin = np.isfinite(du) & np.isfinite(dv)
            return np.where(fin, du, 0.0), np.where(fin, dv, 0.0)


@dataclasses.dataclass(frozen=True)
class Projection:
    """Closest points of Q query points on the limit surface.

    face, u, v: (Q,) ptex coordinates of the closest point; position, normal:
    (Q, 3); distance: (Q,) Euclidean distance; converged: (Q,) bool (the last
    Newton step was below tolerance); iterations: Newton iterations run. ``uv``: (Q, 2)
    the limit UVs of the closest points (``ccjax.evaluate_uv``, the cage's face-varying
    rule: texture projection), computed on first use; None when the cage has no UVs.
    """

    face: np.ndarray
    u: np.ndarray
    v: np.ndarray
    position: np.ndarray
    normal: np.ndarray
    distance: np.ndarray
    converged: np.ndarray
    iterations: int
    surface: object = dataclasses.field(default=None, repr=False, compare=False)

    @functools.cached_property
    def uv(self) -> np.ndarray | None:
        if self.surface is None:
            return None
        from .._eval.facevarying import uv_at

        return uv_at(self.surface, self.face, np.clip(self.u, 0.0, 1.0), np.clip(self.v, 0.0, 1.0))


def face_grid(num_ptex: int, per_face: int):
    """Cell centres of a per_face x per_face grid on every ptex face: (face, u, v), face-major
    with u the slower index (reshape to (num_ptex, per_face, per_face))."""
    g = (np.arange(per_face) + 0.5) / per_face
    uu, vv = np.meshgrid(g, g, indexing="ij")
    face = np.repeat(np.arange(num_ptex), per_face * per_face)
    return face, np.tile(uu.reshape(-1), num_ptex), np.tile(vv.reshape(-1), num_ptex)


def surface_samples(surface, X, per_face: int):
    """Cell-centre samples of every ptex face that is part of the surface (holes left out):
    (face, u, v, position) NumPy arrays."""
    face, u, v = without_holes(surface, *face_grid(surface.num_ptex, per_face))
    return face, u, v, _positions(surface, X, face, u, v)


def without_holes(surface, face, u, v):
    """The (face, u, v) samples that do not lie on a hole (``Surface.hole_ptex``)."""
    if not surface.has_holes:
        return face, u, v
    keep = ~surface.hole_ptex[face]
    return face[keep], u[keep], v[keep]


def surface_walk_tables(surface):
    """``walk_tables`` of a surface's cage, its holes as open boundaries (walks slide along
    their rims and never enter them)."""
    if not surface.has_holes:
        return walk_tables(surface.topology)
    topo = surface.topology
    holes = np.zeros(topo.num_faces, dtype=bool)
    holes[topo.ptex_face[surface.hole_ptex]] = True
    return walk_tables(topo, holes=holes)


def _positions(surface, X, face, u, v):
    """Limit positions in padded, reusable batches (the projection kernel, one compilation)."""
    return _Local(surface, X, np.asarray(face), np.asarray(u, np.float64), np.asarray(v, np.float64),
                  np.zeros((np.size(face), 3))).pos


def samples_per_face(surface, num_points: int) -> int:
    """Samples per side of every ptex face for a global closest-point search of num_points
    points: about four samples per point, 4 to 10 per side."""
    return int(np.clip(math.ceil(math.sqrt(4.0 * num_points / max(surface.num_ptex, 1))), 4, 10))


def initial_correspondences(surface, X, points, per_face=None):
    """Nearest dense sample of the surface for every point: (face, u, v)."""
    if per_face is None:
        per_face = samples_per_face(surface, points.shape[0])
    sf, su, sv, spos = surface_samples(surface, X, per_face)
    tree = scipy.spatial.cKDTree(spos)
    d, k = tree.query(points, workers=-1)
    far = np.flatnonzero(~np.isfinite(d) | (k >= spos.shape[0]))
    for i in far:  # the tree's squared distance overflowed: compare scaled distances
        r = spos - points[i]
        k[i] = int(np.argmin(safe_norm(r / pow2_scale(r))))
    return sf[k], su[k], sv[k]


def project(surface: "Surface", points: ArrayLike, control_points: ArrayLike | None = None, *,
            init: tuple | None = None, samples_per_face: int | None = None,
            max_iterations: int = 50, tol: float = 1e-12,
            walk_tables_: object = None) -> Projection:
    """Closest points on the limit surface of ``surface`` (optionally with ``control_points``).

    points: (Q, 3). init: optional (face, u, v) warm start (else dense samples
    and a KD-tree, ``samples_per_face`` per side of every ptex face, default
    from the number of points). Newton iterations stop when every point's step
    is below ``tol`` (in (u, v)) or after ``max_iterations``. Runs in the dtype
    of the control points. Never flips jax_enable_x64. On a surface with holes the closest
    points lie on the rest of it (the walk slides along a hole's rim).
    """
    X = surface._check_control_points(control_points)
    pts = check_points(points)
    # Solve the problem divided by a power of two near the cage's largest coordinate (exact
    # in binary floating point), so tiny or huge cages (1e-150, 1e150) are O(1); distances
    # are taken without squaring overflow (safe_norm), so far points (1e155) are fine too.
    s = pow2_scale(np.asarray(X))
    if s != 1.0:
        pts = pts / s
        X = X / jnp.asarray(s, X.dtype)
    tables = walk_tables_ if walk_tables_ is not None else surface_walk_tables(surface)
    if init is None:
        face, u, v = initial_correspondences(surface, X, pts, samples_per_face)
    else:
        face, u, v = (np.array(a).reshape(-1) for a in init)
    face = np.asarray(face, np.int64).copy()
    u = np.asarray(u, np.float64).copy()
    v = np.asarray(v, np.float64).copy()
    loc, face, u, v, conv, it = _newton_loop(surface, X, tables, pts, face, u, v, max_iterations,
                                             tol)
    return Projection(face=face, u=u, v=v, position=loc.pos * s, normal=loc.normal,
                      distance=loc.dist * s, converged=conv, iterations=it, surface=surface)


def _newton_loop(surface, X, tables, pts, face, u, v, max_iterations, tol, max_step=0.5):
    Q = pts.shape[0]
    mu = np.zeros(Q)
    conv = np.zeros(Q, bool)
    loc = _Local(surface, X, face, u, v, pts)
    act = np.arange(Q)
    it = 0
    for it in range(1, max_iterations + 1):
        if act.size == 0:
            it -= 1
            break
        cur = loc.take(act)
        # on a hole's rim where the descent points into the hole: hold that coordinate and
        # take the Newton step along the rim (so such points converge). Not at the cage's own
        # open boundary: there the steps stay as they were, which the fit's edge model and
        # its measured results (the demo) rest on; holding them there too moved the demo's
        # data-to-surface RMS from 0.25 % to 0.38 % of the diagonal
        ua, va, g = u[act], v[act], cur.g
        ob = on_boundary(tables, face[act], ua, va, holes_only=True)
        fix_u = ob[:, 0] & (((ua <= 0) & (g[:, 0] > 0)) | ((ua >= 1) & (g[:, 0] < 0)))
        fix_v = ob[:, 1] & (((va <= 0) & (g[:, 1] > 0)) | ((va >= 1) & (g[:, 1] < 0)))
        du, dv = cur.step(mu[act], fix_u, fix_v)
        step = np.hypot(du, dv)
        big = step > max_step
        du = np.where(big, du * max_step / np.maximum(step, 1e-300), du)
        dv = np.where(big, dv * max_step / np.maximum(step, 1e-300), dv)
        w = walk(tables, face[act], u[act], v[act], du, dv)
        trial = _Local(surface, X, w.face, w.u, w.v, pts[act])
        accept = trial.dist <= cur.dist * (1 + 1e-14) + 1e-300
        ia = act[accept]
        face[ia], u[ia], v[ia] = w.face[accept], w.u[accept], w.v[accept]
        loc.put(ia, trial.take(accept))
        mu[ia] = mu[ia] * 0.25
        mu[ia] = np.where(mu[ia] < 1e-8, 0.0, mu[ia])
        rej = act[~accept]
        mu[rej] = np.maximum(mu[rej] * 10.0, 1e-3)
        done = (accept & (step <= tol)) | (mu[act] > 1e12)
        conv[act[done & accept]] = True
        act = act[~done]
    return loc, face, u, v, conv, it
