"""Scattering points ("hairs") on the exact limit surface.

Two samplers, both reproducible from an integer seed (NumPy ``PCG64``):

* ``stratified_samples(surface, n, seed)``: jittered stratified samples, n x n per
  ptex face: stratum (i, j) of face p holds one point at
  u = (i + xi) / n, v = (j + eta) / n with xi, eta uniform in [0, 1). Order: face
  major, then i, then j (sample ``p n^2 + i n + j``). This is how the paper grows
  its 20 x 20 and 70 x 70 hairs per face.
* ``area_samples(surface, count, seed)``: independent samples with density
  proportional to the surface element |P_u x P_v| over the whole limit surface
  (area-uniform). Every ptex face is cut into cells (a 4 x 4 grid, and at a corner
  that is an extraordinary vertex, the corner cell is cut further into the L-shaped
  dyadic rings of Stam's method, ``RING_LEVELS`` of them, on which the surface
  element is smooth); the cell areas come from a Gauss-Legendre rule of
  |P_u x P_v| (``face_areas`` sums them per face. Measured on Spot: 9e-9 relative per
  face against the same scheme with 8 x 8 cells and 10 points, 6e-7 per face and 6e-10
  in total against ``ccjax._integrals.api`` at its default order 8 on whole leaves, 1e-14 on
  the open test sheet of tests/test_apps.py; within 1e-9 of the exact area of planar
  cages). A cell is drawn with
  probability proportional to its area, then a point inside it by rejection
  against a bound of |P_u x P_v| on the cell. The bound is verified on every
  proposal: if a proposal exceeds it, the cell's bound is raised and all of its
  samples are drawn again, so the accepted points follow the density exactly
  (up to the quadrature error of the cell areas). The innermost square at an
  extraordinary corner, 2^-(2 + RING_LEVELS) wide, gets the geometric tail of the ring
  areas as its area (ratio of the last two levels; ~1e-10 of the face or less for
  usual valences); inside it the density is uniform in (u, v).

Both return a ``Samples``: (face, u, v), positions, first derivatives, unit normals
and the tangent frame (t, b, n): t = du / |du|, b = n x t, n the unit normal
(du x dv normalised). At an extraordinary vertex itself, where the evaluator
returns du = dv = 0, t is a fixed fallback: the coordinate axis least aligned with n,
projected onto the tangent plane (samplers hit that point with probability 0).

Evaluation runs in fixed-size padded chunks (``_eval.batch.evaluate_chunked``) so the
jitted kernel compiles for a handful of shapes only.
"""

from typing import TYPE_CHECKING

import dataclasses
import functools

import numpy as np

from .._eval.batch import evaluate_chunked
from .._mesh.checks import check_memory
from .._mesh.frames import tangent_frame
from .._mesh.topology import ev_corners

from numpy.typing import ArrayLike

if TYPE_CHECKING:
    from .._eval.surface import Surface


#: Dyadic ring levels cut at an extraordinary corner for area sampling.
RING_LEVELS = 20
#: Base cells per side of a ptex face for area sampling.
BASE_CELLS = 4
#: Gauss-Legendre points per direction per cell.
GL_ORDER = 6
#: float64 numbers held per returned sample (face, u, v, position, du, dv, normal, t, b).
_FLOATS_PER_SAMPLE = 3 + 6 * 3


# ----------------------------------------------------------------------------------------------
# Samples
# ----------------------------------------------------------------------------------------------

@dataclasses.dataclass(frozen=True)
class Samples:
    """Points on the limit surface (NumPy arrays, float64).

    face (N,) int32 ptex ids, u, v (N,); position, du, dv, normal, tangent, bitangent
    (N, 3). (tangent, bitangent, normal) is a right-handed orthonormal frame:
    tangent = du / |du|, bitangent = normal x tangent. ``uv``: (N, 2) the limit UVs of the
    samples (``ccjax.evaluate_uv``, the cage's face-varying rule), computed on first use;
    None when the cage has no UVs.
    """

    face: np.ndarray
    u: np.ndarray
    v: np.ndarray
    position: np.ndarray
    du: np.ndarray
    dv: np.ndarray
    normal: np.ndarray
    tangent: np.ndarray
    bitangent: np.ndarray
    surface: object = dataclasses.field(default=None, repr=False, compare=False)

    def __len__(self):
        return int(self.face.size)

    @functools.cached_property
    def uv(self) -> np.ndarray | None:
        if self.surface is None:
            return None
        from .._eval.facevarying import uv_at

        return uv_at(self.surface, self.face, self.u, self.v)

    @property
    def frame(self) -> np.ndarray:
        """(N, 3, 3): rows tangent, bitangent, normal."""
        return np.stack([self.tangent, self.bitangent, self.normal], axis=1)


def samples_at(surface, face, u, v, control_points=None) -> Samples:
    """A ``Samples`` at given ptex queries (checked like ``Surface.evaluate``)."""
    X = surface._check_control_points(control_points)
    f, uu, vv = surface._check_queries(face, u, v, host=True)
    vals, nrm = evaluate_chunked(surface, X, f, uu, vv, order=1)
    return _make_samples(f, uu, vv, vals, nrm, surface)


def _make_samples(face, u, v, vals, normal, surface=None):
    t, b = tangent_frame(vals[:, 1], normal)
    return Samples(face=np.asarray(face, np.int32), u=np.asarray(u, np.float64),
                   v=np.asarray(v, np.float64), position=vals[:, 0], du=vals[:, 1],
                   dv=vals[:, 2], normal=normal, tangent=t, bitangent=b, surface=surface)


def _check_int(name, value, minimum):
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < minimum:
        raise ValueError(f"{name} must be an integer >= {minimum}, got {value!r}")
    return int(value)


def _check_faces(surface, faces):
    P = surface.num_ptex
    holes = surface.hole_ptex
    if faces is None:
        return np.flatnonzero(~holes).astype(np.int32)
    faces = np.asarray(faces).reshape(-1)
    if faces.size == 0:
        raise ValueError("faces is empty: no ptex faces to scatter on")
    if not np.issubdtype(faces.dtype, np.integer):
        raise ValueError(f"faces must hold integer ptex ids, got dtype {faces.dtype}")
    bad = np.flatnonzero((faces < 0) | (faces >= P))
    if bad.size:
        raise ValueError(f"faces[{bad[0]}] = {faces[bad[0]]} is out of range 0..{P - 1}")
    bad = np.flatnonzero(holes[faces])
    if bad.size:
        raise ValueError(f"faces[{bad[0]}] = {faces[bad[0]]} is a hole (not part of the "
                         "surface)")
    return faces.astype(np.int32)


def stratified_samples(surface: "Surface", n: int, seed: int = 0,
                       control_points: ArrayLike | None = None, faces: ArrayLike | None = None,
                       jitter: bool = True) -> Samples:
    """n x n jittered stratified samples on every ptex face (or on ``faces``), holes left
    out (``faces`` must not name them).

    Stratum (i, j) of face p gets u = (i + xi) / n, v = (j + eta) / n, xi and eta
    uniform in [0, 1) from ``numpy.random.default_rng(seed)`` (jitter=False: the
    stratum centres). Sample index = k n^2 + i n + j for the k-th face.
    """
    n = _check_int("n (samples per side of a face)", n, 1)
    fids = _check_faces(surface, faces)
    total = fids.size * n * n
    check_memory(total, 8 * _FLOATS_PER_SAMPLE, "samples")
    X = surface._check_control_points(control_points)
    rng = np.random.default_rng(seed)
    i = np.repeat(np.arange(n), n)
    j = np.tile(np.arange(n), n)
    face = np.repeat(fids, n * n)
    if jitter:
        xi = rng.random((fids.size, n * n))
        eta = rng.random((fids.size, n * n))
    else:
        xi = eta = np.full((fids.size, n * n), 0.5)
    u = ((i + xi) / n).reshape(-1)
    v = ((j + eta) / n).reshape(-1)
    vals, nrm = evaluate_chunked(surface, X, face, u, v, order=1)
    return _make_samples(face, u, v, vals, nrm, surface)


# ----------------------------------------------------------------------------------------------
# Area-uniform samples
# ----------------------------------------------------------------------------------------------

def _gauss_legendre(order):
    x, w = np.polynomial.legendre.leggauss(order)
    return 0.5 * (x + 1.0), 0.5 * w


@dataclasses.dataclass
class _Cells:
    face: np.ndarray   # (C,) ptex id
    lo: np.ndarray     # (C, 2) lower (u, v) corner
    size: np.ndarray   # (C,) side length (square cells)
    area: np.ndarray   # (C,) quadrature area
    bound: np.ndarray  # (C,) bound of |Pu x Pv| for rejection


def _cell_layout(topology, levels, base=BASE_CELLS):
    """Cells (face, lo, size) of every ptex face (a base grid, rings at EV corners) and the
    tail squares: (index of the tail cell, first cell of its corner's ring block)."""
    P = topology.num_ptex
    evc = ev_corners(topology)
    h = 1.0 / base
    gi, gj = np.meshgrid(np.arange(base), np.arange(base), indexing="ij")
    gi, gj = gi.reshape(-1), gj.reshape(-1)
    # the ring block of one corner, in the corner's frame ((0, 0) at the EV, inside [0, h]^2):
    # levels m = 1..levels, three cells each, then the innermost square (the tail)
    ring_lo, ring_size = [], []
    for m in range(1, levels + 1):
        s = h * 2.0 ** -m
        for lo in ((s, 0.0), (s, s), (0.0, s)):
            ring_lo.append(lo)
            ring_size.append(s)
    ring_lo.append((0.0, 0.0))
    ring_size.append(h * 2.0 ** -levels)
    ring_lo = np.array(ring_lo)
    ring_size = np.array(ring_size)
    nb = ring_size.size
    corner_cell = {0: (0, 0), 1: (base - 1, 0), 2: (base - 1, base - 1), 3: (0, base - 1)}
    corner_sign = {0: (1, 1), 1: (-1, 1), 2: (-1, -1), 3: (1, -1)}
    # base cells; a face with an EV at corner k drops that corner's base cell (rings instead)
    drop = np.zeros((P, base * base), bool)
    for k in range(4):
        ci, cj = corner_cell[k]
        drop[:, ci * base + cj] |= evc[:, k]
    pf, cell = np.nonzero(~drop)
    faces = [pf]
    los = [np.stack([gi[cell] * h, gj[cell] * h], -1)]
    sizes = [np.full(pf.size, h)]
    starts = []
    n = pf.size
    for k in range(4):
        ps = np.flatnonzero(evc[:, k])
        if ps.size == 0:
            continue
        su, sv = corner_sign[k]
        lu = (0.0 if su > 0 else 1.0) + su * ring_lo[:, 0] - (ring_size if su < 0 else 0.0)
        lv = (0.0 if sv > 0 else 1.0) + sv * ring_lo[:, 1] - (ring_size if sv < 0 else 0.0)
        faces.append(np.repeat(ps, nb))
        los.append(np.tile(np.stack([lu, lv], -1), (ps.size, 1)))
        sizes.append(np.tile(ring_size, ps.size))
        starts.append(n + nb * np.arange(ps.size))
        n += nb * ps.size
    starts = np.concatenate(starts) if starts else np.zeros(0, np.int64)
    return (np.concatenate(faces).astype(np.int32), np.concatenate(los), np.concatenate(sizes),
            starts + nb - 1, starts)


def _jacobian(vals):
    return np.linalg.norm(np.cross(vals[:, 1], vals[:, 2]), axis=-1)


def _cells(surface, X, order=GL_ORDER, levels=RING_LEVELS):
    # the plan's topology: a creased cage's crease EVs (boundary EVs of the cut) get rings too
    face, lo, size, tail, block = _cell_layout(surface.plan.topo, levels)
    x, w = _gauss_legendre(order)
    # bound probes: the Gauss-Legendre nodes and a 3 x 3 grid of the closed cell
    g = np.array([0.0, 0.5, 1.0])
    nu = np.concatenate([np.repeat(x, order), np.repeat(g, 3)])
    nv = np.concatenate([np.tile(x, order), np.tile(g, 3)])
    ng = order * order
    k = nu.size
    qu = np.clip((lo[:, :1] + size[:, None] * nu[None]).reshape(-1), 0.0, 1.0)
    qv = np.clip((lo[:, 1:] + size[:, None] * nv[None]).reshape(-1), 0.0, 1.0)
    vals, _ = evaluate_chunked(surface, X, np.repeat(face, k), qu, qv, order=1)
    J = _jacobian(vals).reshape(-1, k)
    ww = np.outer(w, w).reshape(-1)
    area = (J[:, :ng] @ ww) * size * size
    area = np.where(surface.hole_ptex[face], 0.0, area)  # holes are not part of the surface
    bound = 1.25 * J.max(axis=1) + 1e-300
    if tail.size:
        # innermost square: the geometric tail of the ring areas, ratio of the last two levels
        last = area[block[:, None] + 3 * (levels - 1) + np.arange(3)].sum(1)
        prev = area[block[:, None] + 3 * (levels - 2) + np.arange(3)].sum(1)
        rho = np.clip(np.where(prev > 0, last / np.where(prev > 0, prev, 1.0), 0.0), 0.0, 0.95)
        area[tail] = last * rho / (1.0 - rho)
    return _Cells(face=face, lo=lo, size=size, area=area, bound=bound)


def face_areas(surface: "Surface", control_points: ArrayLike | None = None,
               order: int = GL_ORDER) -> np.ndarray:
    """(P,) area of every ptex face of the limit surface (Gauss-Legendre per cell, see
    module); 0 for holes."""
    X = surface._check_control_points(control_points)
    c = _cells(surface, X, order)
    return np.bincount(c.face, weights=c.area, minlength=surface.num_ptex)


class AreaSampler:
    """Area-uniform sampler of one surface (and control points): the cell areas and bounds
    are computed once (the expensive part, ~P x (16 + 61 per EV corner) cells x 45
    evaluations), then ``sample(count, seed)`` draws as often as needed."""

    def __init__(self, surface: "Surface", control_points: ArrayLike | None = None) -> None:
        self.surface = surface
        self.X = surface._check_control_points(control_points)
        self.cells = _cells(surface, self.X)
        total = float(self.cells.area.sum())
        if not np.isfinite(total) or total <= 0:
            raise ValueError(f"the limit surface has no area to sample (area estimate {total!r})")
        self.area = total

    @property
    def face_areas(self) -> np.ndarray:
        return np.bincount(self.cells.face, weights=self.cells.area,
                           minlength=self.surface.num_ptex)

    def sample(self, count: int, seed: int = 0, max_rounds: int = 64) -> Samples:
        """``count`` independent area-uniform samples (reproducible from ``seed``)."""
        count = _check_int("count (number of samples)", count, 1)
        check_memory(count, 8 * _FLOATS_PER_SAMPLE * 3, "samples (with rejection proposals)")
        return _area_draw(self.surface, self.X, self.cells, count, seed, max_rounds)


def area_samples(surface: "Surface", count: int, seed: int = 0,
                 control_points: ArrayLike | None = None, max_rounds: int = 64) -> Samples:
    """``count`` independent samples, uniform with respect to the area of the limit surface.

    For repeated draws on one surface use ``AreaSampler(surface).sample(count, seed)``
    (the cell areas are then computed once).
    """
    count = _check_int("count (number of samples)", count, 1)
    check_memory(count, 8 * _FLOATS_PER_SAMPLE * 3, "samples (with rejection proposals)")
    return AreaSampler(surface, control_points).sample(count, seed, max_rounds)


def _area_draw(surface, X, cells, count, seed, max_rounds):
    total = cells.area.sum()
    rng = np.random.default_rng(seed)
    need = rng.multinomial(count, cells.area / total)
    bound = cells.bound.copy()
    got = {}   # cell -> list of (u, v, vals, normal) blocks
    have = np.zeros(cells.face.size, np.int64)
    acc_rate = np.full(cells.face.size, 0.5)
    for _ in range(max_rounds):
        missing = need - have
        todo = np.flatnonzero(missing > 0)
        if todo.size == 0:
            break
        nprop = np.ceil(missing[todo] / acc_rate[todo] * 1.2 + 4).astype(np.int64)
        cid = np.repeat(todo, nprop)
        ru = rng.random(cid.size)
        rv = rng.random(cid.size)
        ra = rng.random(cid.size)
        pu = np.clip(cells.lo[cid, 0] + cells.size[cid] * ru, 0.0, 1.0)
        pv = np.clip(cells.lo[cid, 1] + cells.size[cid] * rv, 0.0, 1.0)
        vals, nrm = evaluate_chunked(surface, X, cells.face[cid], pu, pv, order=1)
        J = _jacobian(vals)
        viol = J > bound[cid]
        if np.any(viol):
            bad = np.unique(cid[viol])
            jmax = np.zeros(cells.face.size)
            np.maximum.at(jmax, cid[viol], J[viol])
            bound[bad] = 1.5 * jmax[bad]
            for c in bad:      # restart those cells: their accepted samples used a wrong bound
                got.pop(int(c), None)
            have[bad] = 0
        accept = (ra * bound[cid] < J) & ~np.isin(cid, np.unique(cid[viol]) if np.any(viol) else [])
        # per cell: keep only the first `missing` accepted proposals
        acc_idx = np.flatnonzero(accept)
        acc_c = cid[acc_idx]
        order_ = np.argsort(acc_c, kind="stable")
        acc_idx, acc_c = acc_idx[order_], acc_c[order_]
        starts = np.searchsorted(acc_c, acc_c, side="left")
        rank = np.arange(acc_c.size) - starts
        keep = rank < (need - have)[acc_c]
        acc_idx, acc_c = acc_idx[keep], acc_c[keep]
        props = np.bincount(cid, minlength=cells.face.size)
        nacc = np.bincount(cid[accept], minlength=cells.face.size)
        seen = props > 0
        acc_rate[seen] = np.clip(nacc[seen] / props[seen], 0.02, 1.0)
        if acc_idx.size:
            blocks = np.split(np.arange(acc_idx.size), np.flatnonzero(np.diff(acc_c)) + 1)
            for blk in blocks:
                c = int(acc_c[blk[0]])
                got.setdefault(c, []).append((pu[acc_idx[blk]], pv[acc_idx[blk]],
                                              vals[acc_idx[blk]], nrm[acc_idx[blk]]))
            have += np.bincount(acc_c, minlength=cells.face.size)
    else:
        if np.any(have < need):
            raise RuntimeError("area_samples: rejection sampling did not finish "
                               f"in {max_rounds} rounds")
    keys = sorted(got)
    parts = [b for c in keys for b in got[c]]
    cf = np.concatenate([np.full(b[0].size, cells.face[c], np.int32) for c in keys for b in got[c]])
    u = np.concatenate([b[0] for b in parts])
    v = np.concatenate([b[1] for b in parts])
    vals = np.concatenate([b[2] for b in parts])
    nrm = np.concatenate([b[3] for b in parts])
    perm = rng.permutation(u.size)
    return _make_samples(cf[perm], u[perm], v[perm], vals[perm], nrm[perm], surface)
