"""Walking correspondences across ptex faces (host-side NumPy, vectorised).

A correspondence is a ptex face and (u, v) in [0, 1]^2. When a step moves
(u, v) out of the square, the point walks along the straight segment in
parameter space, crossing into the neighbouring ptex face with the frame
change between the two faces, until the step is used up:

* ptex edge e of a face: 0 is v = 0, 1 is u = 1, 2 is v = 1, 3 is u = 0. With
  the counter-clockwise edge parameter t and the depth s (distance into the
  face), edge 0 is (u, v) = (t, s), edge 1 (1 - s, t), edge 2 (1 - t, 1 - s),
  edge 3 (s, 1 - t).
* a quad's ptex edge e is its cage edge e (corner e -> e + 1), t the fraction
  from corner e. Sub-face j of an n-gon: edge 0 is the first half of cage
  edge j -> j + 1 (tau = t / 2), edge 3 the second half of cage edge
  j - 1 -> j (tau = 1/2 + t / 2); edges 1 and 2 meet sub-faces j + 1 and
  j - 1 of the same face (P_j(1, t) = P_(j+1)(t, 1)).
* across a cage edge the fraction flips, tau' = 1 - tau, and the depth
  changes sign; a sub-face is half as wide as a quad in (u, v), so lengths
  scale by 2 going from a quad into a sub-face (1/2 the other way).
* at an open-boundary edge the point stays on the boundary: the component of
  the remaining step across the edge is dropped and the point slides along it.

Positions are continuous across every crossing (the limit surface is C0, in
fact C1 away from boundary extraordinary vertices), so walking keeps each
correspondence on the surface.
"""

import dataclasses

import numpy as np

from .frames import ROT
from .topology import Topology

_BOUNDARY, _INTERNAL, _CAGE = 0, 1, 2


def uv_to_ts(e, u, v):
    """Edge parameter t and depth s of (u, v) relative to ptex edge e (vectorised)."""
    t = np.choose(e, [u, v, 1.0 - u, 1.0 - v])
    s = np.choose(e, [v, 1.0 - u, 1.0 - v, u])
    return t, s


def ts_to_uv(e, t, s):
    """Inverse of ``uv_to_ts``."""
    u = np.choose(e, [t, 1.0 - s, 1.0 - t, s])
    v = np.choose(e, [s, t, 1.0 - s, 1.0 - t])
    return u, v


@dataclasses.dataclass(frozen=True, eq=False)
class WalkTables:
    """Per (ptex face, ptex edge) crossing data, shapes (P, 4).

    kind: 0 open boundary, 1 internal edge of an n-gon (to another sub-face),
    2 cage edge (to another cage face). corner: the cage corner (half-edge) of
    the edge for kind 2. alpha, beta: tau = alpha t + beta along that cage
    edge; alpha is also the ptex face's width in cage-face units (1 for a
    quad, 1/2 for a sub-face). internal: the neighbouring ptex face (kind 1).
    """

    kind: np.ndarray
    corner: np.ndarray
    alpha: np.ndarray
    beta: np.ndarray
    internal: np.ndarray
    # per cage corner
    twin: np.ndarray
    corner_face: np.ndarray
    corner_index: np.ndarray
    face_sizes: np.ndarray
    ptex_offsets: np.ndarray

    @property
    def num_ptex(self) -> int:
        return int(self.kind.shape[0])

    @property
    def boundary(self) -> np.ndarray:
        """(P, 4) bool: ptex edge e of face p lies on the open boundary."""
        return self.kind == _BOUNDARY


def walk_tables(topo: Topology, holes=None) -> WalkTables:
    """Build the crossing tables of a cage's ptex faces from its topology. ``holes``: optional
    (F,) bool cage faces that are not part of the surface: their edges with the other faces
    are open boundaries there (a walk slides along them and never enters a hole)."""
    P = topo.num_ptex
    pf = topo.ptex_face
    sub = topo.ptex_subface
    n = topo.face_sizes[pf]
    quad = n == 4
    fo = topo.face_offsets
    kind = np.full((P, 4), _CAGE, dtype=np.int8)
    corner = np.full((P, 4), -1, dtype=np.int64)
    alpha = np.ones((P, 4))
    beta = np.zeros((P, 4))
    internal = np.full((P, 4), -1, dtype=np.int64)
    # quads: ptex edge e = cage edge e
    qi = np.flatnonzero(quad)
    for e in range(4):
        corner[qi, e] = fo[pf[qi]] + e
    # n-gon sub-faces
    si = np.flatnonzero(~quad)
    j, nn, base = sub[si], n[si], fo[pf[si]]
    corner[si, 0] = base + j
    alpha[si, 0] = 0.5
    beta[si, 0] = 0.0
    corner[si, 3] = base + (j - 1) % nn
    alpha[si, 3] = 0.5
    beta[si, 3] = 0.5
    po = topo.ptex_offsets[pf[si]]
    kind[si, 1] = _INTERNAL
    internal[si, 1] = po + (j + 1) % nn
    kind[si, 2] = _INTERNAL
    internal[si, 2] = po + (j - 1) % nn
    alpha[si, 1] = alpha[si, 2] = 0.5
    has = corner >= 0
    tw = np.full((P, 4), -1, dtype=np.int64)
    tw[has] = topo.corner_twin[corner[has]]
    kind[(kind == _CAGE) & (tw < 0)] = _BOUNDARY
    if holes is not None and np.any(holes):
        into = np.zeros((P, 4), dtype=bool)
        into[has] = np.asarray(holes, bool)[topo.corner_face[np.maximum(tw[has], 0)]] & (tw[has] >= 0)
        kind[(kind == _CAGE) & into] = _BOUNDARY
    return WalkTables(kind=kind, corner=corner, alpha=alpha, beta=beta, internal=internal,
                      twin=topo.corner_twin.copy(), corner_face=topo.corner_face.copy(),
                      corner_index=topo.corner_index.copy(), face_sizes=topo.face_sizes.copy(),
                      ptex_offsets=topo.ptex_offsets.copy())


def cross_edge(tables: WalkTables, face, edge, t, s=0.0):
    """Map the point (t, s) of ptex edge ``edge`` of ``face`` into the neighbouring ptex face.

    s is the depth (negative outside ``face``). Returns (face', edge', t', s', scale, ok):
    the neighbour, its edge, the point there, the length ratio (neighbour units per
    own unit) and ``ok`` (False at an open boundary, where the inputs come back).
    """
    face = np.asarray(face, np.int64)
    edge = np.asarray(edge, np.int64)
    t = np.asarray(t, np.float64)
    s = np.broadcast_to(np.asarray(s, np.float64), t.shape)
    kind = tables.kind[face, edge]
    nf, ne, nt, ns = face.copy(), edge.copy(), t.copy(), s.copy()
    scale = np.ones(t.shape)
    # internal n-gon edges: 1 -> 2 of the next sub-face, 2 -> 1 of the previous
    m = kind == _INTERNAL
    nf[m] = tables.internal[face[m], edge[m]]
    ne[m] = 3 - edge[m]
    nt[m] = 1.0 - t[m]
    ns[m] = -s[m]
    # cage edges
    m = kind == _CAGE
    if m.any():
        f0, e0 = face[m], edge[m]
        a = tables.alpha[f0, e0]
        tau = a * t[m] + tables.beta[f0, e0]
        depth = a * s[m]
        c = tables.twin[tables.corner[f0, e0]]
        g = tables.corner_face[c]
        i = tables.corner_index[c]
        ng = tables.face_sizes[g]
        taup = 1.0 - tau
        isq = ng == 4
        first = taup < 0.5
        q = np.where(isq, tables.ptex_offsets[g],
                     tables.ptex_offsets[g] + np.where(first, i, (i + 1) % ng))
        eq = np.where(isq, i, np.where(first, 0, 3))
        tq = np.where(isq, taup, np.where(first, 2.0 * taup, 2.0 * taup - 1.0))
        aq = np.where(isq, 1.0, 0.5)
        nf[m], ne[m], nt[m], ns[m] = q, eq, tq, -depth / aq
        scale[m] = a / aq
    return nf, ne, nt, ns, scale, kind != _BOUNDARY


@dataclasses.dataclass
class WalkResult:
    """Result of ``walk``: new (face, u, v) and per point: crossings made, and whether
    the walk was stopped by an open boundary (the point slid along it)."""

    face: np.ndarray
    u: np.ndarray
    v: np.ndarray
    crossings: np.ndarray
    hit_boundary: np.ndarray


def walk(tables: WalkTables, face, u, v, du, dv, max_crossings: int = 64) -> WalkResult:
    """Move (face, u, v) by the parameter step (du, dv), walking across ptex edges.

    The step is a straight segment in the current face's (u, v); at an edge it
    continues in the neighbour's frame with the remaining length. At an open
    boundary the point stays on the boundary (the outward component of the step
    is dropped and it slides along the edge). After ``max_crossings`` crossings
    the rest of the step is clamped into the current face.
    """
    face = np.array(face, dtype=np.int64, copy=True).reshape(-1)
    u = np.array(u, dtype=np.float64, copy=True).reshape(-1)
    v = np.array(v, dtype=np.float64, copy=True).reshape(-1)
    du = np.array(np.broadcast_to(du, u.shape), dtype=np.float64)
    dv = np.array(np.broadcast_to(dv, u.shape), dtype=np.float64)
    crossings = np.zeros(u.shape, np.int64)
    hit = np.zeros(u.shape, bool)
    act = np.flatnonzero((du != 0) | (dv != 0))
    for _ in range(2 * max_crossings + 8):
        if act.size == 0:
            break
        f, uu, vv, a, b = face[act], u[act], v[act], du[act], dv[act]
        tu, tv = uu + a, vv + b
        inside = (tu >= 0) & (tu <= 1) & (tv >= 0) & (tv <= 1)
        u[act[inside]] = tu[inside]
        v[act[inside]] = tv[inside]
        du[act[inside]] = 0.0
        dv[act[inside]] = 0.0
        out = ~inside
        act, f, uu, vv, a, b = act[out], f[out], uu[out], vv[out], a[out], b[out]
        if act.size == 0:
            break
        # fraction of the step to each edge (inf where not crossed)
        with np.errstate(divide="ignore", invalid="ignore"):
            h = np.stack([np.where(b < 0, -vv / b, np.inf),          # edge 0: v = 0
                          np.where(a > 0, (1 - uu) / a, np.inf),     # edge 1: u = 1
                          np.where(b > 0, (1 - vv) / b, np.inf),     # edge 2: v = 1
                          np.where(a < 0, -uu / a, np.inf)], axis=1)  # edge 3: u = 0
        h = np.clip(h, 0.0, None)
        e = np.argmin(h, axis=1)
        frac = np.minimum(h[np.arange(e.size), e], 1.0)
        pu = np.clip(uu + frac * a, 0.0, 1.0)
        pv = np.clip(vv + frac * b, 0.0, 1.0)
        pu = np.where(e == 1, 1.0, np.where(e == 3, 0.0, pu))
        pv = np.where(e == 0, 0.0, np.where(e == 2, 1.0, pv))
        ra, rb = (1 - frac) * a, (1 - frac) * b
        t, _ = uv_to_ts(e, pu, pv)
        R = ROT[e]
        dt = R[:, 0, 0] * ra + R[:, 0, 1] * rb
        ds = R[:, 1, 0] * ra + R[:, 1, 1] * rb
        nf, ne, nt, _, scale, ok = cross_edge(tables, f, e, t, np.zeros_like(t))
        ok = ok & (crossings[act] < max_crossings)
        # open boundary (or out of crossings): stay on the edge, drop the outward component
        bnd = ~ok
        ds = np.where(bnd, 0.0, ds)
        hit[act[bnd]] = True
        # in the neighbour: t' = 1 - t direction flips (dt' = -scale dt), depth goes inward
        dtn = np.where(bnd, dt, -scale * dt)
        dsn = np.where(bnd, ds, -scale * ds)
        fe = np.where(bnd, e, ne)
        tt = np.where(bnd, t, nt)
        u2, v2 = ts_to_uv(fe, tt, np.zeros_like(tt))
        Rn = ROT[fe]
        # (du, dv) = R^T (dt, ds)
        nu = Rn[:, 0, 0] * dtn + Rn[:, 1, 0] * dsn
        nv = Rn[:, 0, 1] * dtn + Rn[:, 1, 1] * dsn
        face[act] = np.where(bnd, f, nf)
        u[act], v[act] = u2, v2
        du[act], dv[act] = nu, nv
        crossings[act[~bnd]] += 1
        # a boundary slide that has nothing left along the edge is done
        stuck = bnd & (np.abs(dtn) == 0)
        du[act[stuck]] = 0.0
        dv[act[stuck]] = 0.0
        act = act[~stuck]
    # anything left (pathological): clamp
    u = np.clip(u, 0.0, 1.0)
    v = np.clip(v, 0.0, 1.0)
    return WalkResult(face=face, u=u, v=v, crossings=crossings, hit_boundary=hit)


def on_boundary(tables: WalkTables, face, u, v, holes_only: bool = False):
    """(Q, 2) bool: whether u (column 0) / v (column 1) sits on an open-boundary edge
    (``holes_only``: only on a hole's rim, an edge the cage's faces share with a hole)."""
    face = np.asarray(face, np.int64)
    b = tables.kind[face] == _BOUNDARY
    if holes_only:
        c = tables.corner[face]
        b &= (c >= 0) & (tables.twin[np.maximum(c, 0)] >= 0)
    bu = ((u <= 0) & b[:, 3]) | ((u >= 1) & b[:, 1])
    bv = ((v <= 0) & b[:, 0]) | ((v >= 1) & b[:, 2])
    return np.stack([bu, bv], axis=1)
