"""The control-point rows of a plan's leaves (host NumPy): the refinement levels of a
sub-cage, the 4 x 4 grids of regular quads (vectorised for the cage's own), the K
configuration points of an eigen leaf, and the phantom points past open boundaries and
sharp corners. Conventions in the ``plan`` module docstring."""

import dataclasses

import numpy as np

from .._mesh.topology import Topology, VertexKind


REGULAR = 0
EIGEN = 1
NODE = 2  # a lookup cell that is split further (the quadtree below the plan's top grid)

# Grid positions of the ring around v0 as sector offset s (CCW from the face): e at
# RING[2s], diagonal f at RING[2s + 1] (mod 8).
RING = ((1, 0), (1, 1), (0, 1), (-1, 1), (-1, 0), (-1, -1), (0, -1), (1, -1))

MAX_DEPTH = 4
_UNIT = np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0], [1.0, 1.0]])
# Rings of cage faces refined around every face that needs refining: a leaf's points lie in
# the first ring, the cut spoils less than one ring inside it (module docstring); one to spare.
_RINGS = 3


@dataclasses.dataclass
class _Level:
    topo: Topology
    quad_ok: np.ndarray  # (V,) every face around the vertex is a quad
    code0: int  # row code of the level's vertex 0 (see PatchPlan._code)
    pinned: np.ndarray  # (V,) sharp corners (edge_and_corner: boundary vertices of one face)
    dart: np.ndarray  # (V,) int: the valence of a dart (its whole, cut-open fan), 0 elsewhere
    # a level with semi-sharp tags: the uncut tagged cage the next level is refined from (its
    # rules), its topology, and the levels the tags last; None / 0 elsewhere
    ucage: object = None
    utopo: Topology | None = None
    semi_levels: int = 0
    src: np.ndarray | None = None  # the uncut vertex of every (cut) vertex; None: the same

    @property
    def num_codes(self) -> int:  # vertices, then phantom points (b, i) as V + b V + i
        n = self.topo.num_vertices
        return n + n * n


def _level(topo, code0, pinned=None, dart=None):
    quad_face = topo.face_sizes == 4
    ok = np.ones(topo.num_vertices, dtype=bool)
    ok[topo.face_vertices[~quad_face[topo.corner_face]]] = False
    if pinned is None:
        pinned = np.zeros(topo.num_vertices, dtype=bool)
    if dart is None:
        dart = np.zeros(topo.num_vertices, dtype=np.int64)
    return _Level(topo=topo, quad_ok=ok, code0=code0, pinned=pinned, dart=dart)


def _child_pinned(topo, pinned):
    """The sharp corners (or darts) of the next level: the vertex points (rows F + E + v) of
    ``pinned`` (a bool or int mask: the values are carried)."""
    out = np.zeros(topo.num_faces + topo.num_edges + topo.num_vertices, dtype=pinned.dtype)
    out[topo.num_faces + topo.num_edges:] = pinned
    return out


def _replace_rows(R, rows):
    """R (sparse) with the rows of ``rows`` ({row: {column: weight}}) replaced."""
    if not rows:
        return R
    R = R.tolil()
    for r, row in rows.items():
        cols = sorted(row)
        R.rows[r] = cols
        R.data[r] = [row[c] for c in cols]
    return R.tocsr()


def _dart_rows(R, topo, dart):
    """The refinement matrix R of a cut topology with the vertex point of every dart given
    the smooth rule of its uncut ring, v' = (Q + 2 M + (N - 3) v) / N (Q the mean of its N
    face points, M of its N spoke midpoints, the sharp spoke's two cut copies counted once)
    instead of the boundary rule the cut gives it. Darts whose fan is not whole here (on the
    rim of a sub-cage, whose rows are not used) keep their row."""
    if not dart.any():
        return R
    F, E = topo.num_faces, topo.num_edges
    src, nxt = topo.face_vertices, topo.corner_next
    Rc = R.tocsr()
    rows = {}
    for v in np.flatnonzero(dart).tolist():
        fan = topo.fan(v)
        N = int(dart[v])
        if fan.size != N:
            continue
        row = {v: (N - 3.0) / N + 1.0 / N}  # the spokes' midpoints give v a weight 1 / N
        for face in topo.corner_face[fan].tolist():
            r = Rc.getrow(face)
            for c, w in zip(r.indices.tolist(), r.data.tolist()):
                row[c] = row.get(c, 0.0) + w / (N * N)
        for e in src[nxt[fan]].tolist():  # the N spokes (the sharp one's first copy)
            row[e] = row.get(e, 0.0) + 1.0 / (N * N)
        rows[F + E + v] = row
    return _replace_rows(Rc, rows)


def _pin_rows(R, topo, pinned):
    """The refinement matrix R of ``topo`` with the vertex points of ``pinned`` fixed (the
    corner rule: v' = v). Vertex points are rows F + E + v (``_mesh.refine``)."""
    F, E = topo.num_faces, topo.num_edges
    return _replace_rows(R, {F + E + v: {v: 1.0} for v in np.flatnonzero(pinned).tolist()})


def first_appearance(key):
    """(id of every entry, first entry of every id) of the distinct entries of ``key`` (1-D)
    or rows (2-D), numbered in the order of their first appearance."""
    _, first, inverse = np.unique(key, axis=0 if np.ndim(key) > 1 else None,
                                  return_index=True, return_inverse=True)
    order = np.argsort(first, kind="stable")
    rank = np.empty(order.size, dtype=np.int64)
    rank[order] = np.arange(order.size)
    return rank[inverse.reshape(-1)], first[order]


def _outer_points(topo: Topology, c0: int) -> list:
    """Vertex ids (or -1) of the outer points (``_eigen.config.OUTER``) of face(c0) seen from
    corner c0."""
    nxt, prv, tw = topo.corner_next, topo.corner_prev, topo.corner_twin
    src = topo.face_vertices
    c1 = nxt[c0]
    c2 = nxt[c1]
    out = {}
    tE = tw[c1]
    if tE >= 0:
        out[(2, 0)] = src[nxt[nxt[tE]]]
        out[(2, 1)] = src[prv[tE]]
        tNE = tw[prv[tE]]
        if tNE >= 0:
            out[(2, 2)] = src[nxt[nxt[tNE]]]
        tSE = tw[nxt[tE]]
        if tSE >= 0:
            out[(2, -1)] = src[prv[tSE]]
    tN = tw[c2]
    if tN >= 0:
        out[(1, 2)] = src[nxt[nxt[tN]]]
        out[(0, 2)] = src[prv[tN]]
        tNW = tw[prv[tN]]
        if tNW >= 0:
            out[(-1, 2)] = src[nxt[nxt[tNW]]]
        if (2, 2) not in out:
            tNE2 = tw[nxt[tN]]
            if tNE2 >= 0:
                out[(2, 2)] = src[prv[tNE2]]
    return out


def _ring(topo: Topology, c0: int):
    """Fan of v0 = src(c0): list of (e_i, f_i) per sector, the position of c0 in the fan."""
    fan = topo.fan(topo.face_vertices[c0])
    pos = int(np.flatnonzero(fan == c0)[0])
    src = topo.face_vertices
    nxt, prv = topo.corner_next, topo.corner_prev
    e = src[nxt[fan]].tolist()
    f = src[nxt[nxt[fan]]].tolist()
    last = int(src[prv[fan[-1]]])
    return fan, pos, e, f, last


def _closed_ring(v0, e, f, pos):
    """The ring [v0, e_0, f_0, e_1, f_1, ...] of an interior vertex (or a dart) with e_0 the
    spoke of fan position ``pos``: ``_eigen.tables``' interior order, from ``_ring``'s lists."""
    ef = np.roll(np.stack([e, f], axis=1), -pos, axis=0)
    return [int(v0)] + ef.reshape(-1).tolist()


def _open_ring(v0, e, f, last):
    """The ring [v0, e_0, f_0, ..., f_(n-1), e_n] of a boundary vertex (or a sharp corner's
    sector) from its fan's start (``_eigen.tables``' boundary order; e_n = ``last``)."""
    return [int(v0)] + np.stack([e, f], axis=1).reshape(-1).tolist() + [int(last)]


def _open_ring_kinds(j, N):
    """The vertex kinds that face f_j's other corners (e_j, f_j, e_(j+1)) must have for a
    boundary configuration of valence N: on the boundary at its ends, else interior."""
    RB, RI = VertexKind.REGULAR_BOUNDARY, VertexKind.REGULAR_INTERIOR
    return (RB if j == 0 else RI, RI, RB if j == N - 2 else RI)


def _regular_grid(topo: Topology, c0: int):
    """16 vertex ids of the grid around face(c0) (or -1 where beyond a boundary)."""
    v0 = topo.face_vertices[c0]
    grid = {(0, 0): v0}
    fan, pos, e, f, last = _ring(topo, c0)
    boundary = topo.vertex_boundary[v0]
    for i in range(len(fan)):
        s = (i - pos) % 4
        grid[RING[2 * s]] = e[i]
        grid[RING[2 * s + 1]] = f[i]
    if boundary:
        s = (len(fan) - pos) % 4
        grid[RING[2 * s]] = last
    grid.update(_outer_points(topo, c0))
    return grid


def _phantom_sources(i, j):
    """The (boundary, inner) grid positions a missing point (i, j) of a 4x4 grid can be
    extrapolated from, p = 2 p_boundary - p_inner, in the order they are tried."""
    cand = []
    if i == -1:
        cand.append(((0, j), (1, j)))
    if i == 2:
        cand.append(((1, j), (0, j)))
    if j == -1:
        cand.append(((i, 0), (i, 1)))
    if j == 2:
        cand.append(((i, 1), (i, 0)))
    return cand


def _phantoms(grid, pinned=None):
    """Complete a 4x4 grid {pos: vertex} with phantom points.

    Returns {pos: ("v", id) | ("p", boundary id, inner id) | ("q", corner, b1, b2, inner)}
    for all 16 positions, or None when a missing point cannot be extrapolated from two
    real points on its row or column (p = 2 p_boundary - p_inner). ``pinned`` (a vertex
    mask): a missing diagonal point beyond a sharp corner c of the face is the reflection
    through c in both directions, q = 4 c - 2 b1 - 2 b2 + inner (c's neighbours b1, b2 on
    the two boundary edges, inner the face's opposite corner): the tensor product of two
    curves with interpolated (pinned) ends, which is what the corner rule subdivides to.
    """
    full = {}
    for i in (-1, 0, 1, 2):
        for j in (-1, 0, 1, 2):
            if (i, j) in grid:
                full[(i, j)] = ("v", grid[(i, j)])
                continue
            cand = _phantom_sources(i, j)
            for pb, pi in cand:
                if pb in grid and pi in grid:
                    full[(i, j)] = ("p", grid[pb], grid[pi])
                    break
            else:
                if pinned is None or i not in (-1, 2) or j not in (-1, 2):
                    return None
                ci, cj = (0 if i == -1 else 1), (0 if j == -1 else 1)
                ni, nj = 1 - ci, 1 - cj
                pts = [(ci, cj), (ni, cj), (ci, nj), (ni, nj)]
                if not all(q in grid for q in pts) or not pinned[grid[(ci, cj)]]:
                    return None
                full[(i, j)] = ("q",) + tuple(grid[q] for q in pts)
    return full


# -- the vectorised REGULAR quads of the cage ----------------------------------------------

def _regular_quads(topo: Topology, quad_ok, ptex_face, quad_ptex):
    """The REGULAR leaves among the level-0 quads, all at once.

    Returns (ptex ids, (n, 16) level-0 row codes in the order of ``_eval.bspline``) for the quad
    ptex faces whose corners are regular, whose corners' faces are all quads and whose 4x4
    grid is complete up to phantom points: exactly the faces that ``PatchPlan._classify``
    turns into REGULAR leaves at level 0, with the same control points.
    """
    fo, src = topo.face_offsets, topo.face_vertices
    p = np.flatnonzero(quad_ptex)
    c0 = fo[ptex_face[p]]
    corners = c0[:, None] + np.arange(4)
    verts = src[corners]
    regular = (topo.vertex_kind[verts] < VertexKind.INTERIOR_EV) & quad_ok[verts]
    keep = regular.all(axis=1)
    p, c0 = p[keep], c0[keep]
    grid = _grids(topo, c0)
    kind, b, i = _phantom_grid(grid)
    ok = (kind >= 0).all(axis=(1, 2))
    V = topo.num_vertices
    codes = np.where(kind == 0, grid, V + b * V + i)[ok]  # level 0: code0 = 0
    # (ii, jj) -> position jj * 4 + ii: the 16 points for jj in (-1..2), for ii in (-1..2)
    return p[ok], codes.transpose(0, 2, 1).reshape(-1, 16)


def _grids(topo: Topology, c0):
    """``_regular_grid`` for the faces of corners ``c0`` (regular corner vertices) at once:
    (n, 4, 4) vertex ids, point (i, j) at [i + 1, j + 1], -1 where beyond a boundary."""
    src, nxt, prv, tw = topo.face_vertices, topo.corner_next, topo.corner_prev, topo.corner_twin

    def at(a, idx):  # a[idx], -1 (missing) stays -1
        return np.where(idx >= 0, a[np.maximum(idx, 0)], -1)

    n = c0.size
    rows = np.arange(n)
    ri = np.array([r[0] for r in RING]) + 1
    rj = np.array([r[1] for r in RING]) + 1
    grid = np.full((n, 4, 4), -1, dtype=np.int64)
    v0 = src[c0]
    grid[:, 1, 1] = v0
    fan, offs = topo.vertex_fan, topo.vertex_fan_offsets
    start = offs[v0]
    nfan = offs[v0 + 1] - start  # 4 (interior) or 2 (boundary): the corners are regular
    slot = np.empty(fan.size, dtype=np.int64)
    slot[fan] = np.arange(fan.size)
    pos = slot[c0] - start
    for k in range(4):  # the fan, as in _ring / _regular_grid
        has = k < nfan
        s = fan[start[has] + k]
        sec = (k - pos[has]) % 4
        grid[rows[has], ri[2 * sec], rj[2 * sec]] = src[nxt[s]]
        grid[rows[has], ri[2 * sec + 1], rj[2 * sec + 1]] = src[nxt[nxt[s]]]
    bnd = topo.vertex_boundary[v0]
    last = src[prv[fan[start[bnd] + nfan[bnd] - 1]]]
    sec = (nfan[bnd] - pos[bnd]) % 4
    grid[rows[bnd], ri[2 * sec], rj[2 * sec]] = last
    # the outer points, as in _outer_points
    tE = tw[nxt[c0]]
    grid[:, 3, 1] = at(src, at(nxt, at(nxt, tE)))  # (2, 0)
    grid[:, 3, 2] = at(src, at(prv, tE))  # (2, 1)
    grid[:, 3, 3] = at(src, at(nxt, at(nxt, at(tw, at(prv, tE)))))  # (2, 2)
    grid[:, 3, 0] = at(src, at(prv, at(tw, at(nxt, tE))))  # (2, -1)
    tN = tw[nxt[nxt[c0]]]
    grid[:, 2, 3] = at(src, at(nxt, at(nxt, tN)))  # (1, 2)
    grid[:, 1, 3] = at(src, at(prv, tN))  # (0, 2)
    grid[:, 0, 3] = at(src, at(nxt, at(nxt, at(tw, at(prv, tN)))))  # (-1, 2)
    grid[:, 3, 3] = np.where(grid[:, 3, 3] >= 0, grid[:, 3, 3],
                             at(src, at(prv, at(tw, at(nxt, tN)))))  # (2, 2) seen from the north
    return grid


def _phantom_grid(grid):
    """``_phantoms`` for (n, 4, 4) grids at once: kind (0 point, 1 phantom 2 p_b - p_i, -1 none)
    and the phantom's boundary and inner vertex ids b, i."""
    kind = np.where(grid >= 0, 0, -1)
    b = np.full_like(grid, -1)
    inner = np.full_like(grid, -1)
    for i in (-1, 0, 1, 2):
        for j in (-1, 0, 1, 2):
            cand = _phantom_sources(i, j)
            k = kind[:, i + 1, j + 1]  # a view: written in place
            for (bi, bj), (ii, ij) in cand:
                gb, gi = grid[:, bi + 1, bj + 1], grid[:, ii + 1, ij + 1]
                use = (k < 0) & (gb >= 0) & (gi >= 0)
                k[use] = 1
                b[use, i + 1, j + 1] = gb[use]
                inner[use, i + 1, j + 1] = gi[use]
    return kind, b, inner


def _neighbourhood(topo: Topology, faces, rings):
    """The faces within ``rings`` vertex rings of ``faces``, grown further where needed so that
    the faces chosen around every vertex form a single fan (so they make a valid cage)."""
    cf, src = topo.corner_face, topo.face_vertices
    sel = np.zeros(topo.num_faces, dtype=bool)
    sel[faces] = True
    for _ in range(rings):
        touched = np.zeros(topo.num_vertices, dtype=bool)
        touched[src[sel[cf]]] = True
        sel[cf[touched[src]]] = True
    fan, offs = topo.vertex_fan, topo.vertex_fan_offsets
    owner = src[fan]
    prev = np.arange(fan.size) - 1  # the previous slot in the same fan, cyclic at interior vertices
    head = offs[owner] == np.arange(fan.size)
    prev[head] = np.where(topo.vertex_boundary[owner[head]], -1, offs[owner[head] + 1] - 1)
    while True:
        inc = sel[cf[fan]]
        runs = np.bincount(owner[inc & ~np.where(prev >= 0, inc[prev], False)],
                           minlength=topo.num_vertices)
        split = runs > 1
        if not split.any():
            return np.flatnonzero(sel)
        sel[cf[fan[split[owner]]]] = True
