"""Host-side patch plan: every ptex face of a cage as a quadtree of exact patches.

Each leaf is one of

* REGULAR: a bicubic B-spline patch, 16 control points (phantom points
  extrapolated across an open boundary, p = 2 p_boundary - p_inner; beyond a sharp
  corner of the ``edge_and_corner`` rule, q = 4 c - 2 b1 - 2 b2 + inner);
* EIGEN: a face with one extraordinary corner (interior: Stam; boundary:
  Jordan form), its K configuration points in the order of ``_eigen.tables``.

Faces that fit neither (non-quads, faces next to non-quads, several
irregular corners, an interior EV next to the boundary) are refined by exact
Catmull-Clark steps until they do. The control points of every leaf are rows
of one sparse matrix ``M`` applied to the cage vertices (cage vertices,
vertices of refined levels, phantom points), so evaluation stays linear and
differentiable in the cage vertices.

Leaf frames: the leaf's local coordinates x = A @ (u, v) + b, with (u, v) the
ptex coordinates of the user's cage; for EIGEN leaves the frame puts the
extraordinary vertex at x = (0, 0) (and mirrors boundary faces past the
middle of the fan, swapping u and v).

Cost (linear in the cage): the REGULAR quads of the cage itself, the bulk of
any cage, are classified and gathered with whole-array NumPy. Every other
ptex face goes through the per-face classifier (O(1) each). The faces that
must be refined are refined together with ``_RINGS`` rings of cage faces
around them only (a sub-cage), not the whole cage: a refined vertex depends
on less than one cage ring around it over any number of steps, so the
sub-cage reproduces the refined vertices, valences and kinds of those faces
exactly.

Row order: the rows of M are numbered in order of first use by the leaves,
leaves in ptex order and, inside a refined ptex face, in the order of a
depth-first walk of its quadtree (last child first).
"""

import dataclasses

import numpy as np
import scipy.sparse

from .._mesh.cage import Cage, CageError
from .._mesh.refine import subdivision_matrix, _child_faces
from .._mesh.topology import Topology, VertexKind, analyse


REGULAR = 0
EIGEN = 1

# Grid positions of the outer points of a configuration (see _eigen.tables).
OUTER = ((2, -1), (2, 0), (2, 1), (2, 2), (1, 2), (0, 2), (-1, 2))
# Grid positions of the ring around v0 as sector offset s (CCW from the face): e at
# RING[2s], diagonal f at RING[2s + 1] (mod 8).
RING = ((1, 0), (1, 1), (0, 1), (-1, 1), (-1, 0), (-1, -1), (0, -1), (1, -1))
# Frame change for re-listing a quad from its corner m: x' = ROT[m] x + OFF[m].
ROT = np.array([[[1, 0], [0, 1]], [[0, 1], [-1, 0]], [[-1, 0], [0, -1]], [[0, -1], [1, 0]]],
               dtype=np.float64)
OFF = np.array([[0, 0], [0, 1], [1, 1], [1, 0]], dtype=np.float64)
SWAP = np.array([[0.0, 1.0], [1.0, 0.0]])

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

    @property
    def num_codes(self) -> int:  # vertices, then phantom points (b, i) as V + b V + i
        n = self.topo.num_vertices
        return n + n * n


def _level(topo, code0, pinned=None):
    quad_face = topo.face_sizes == 4
    ok = np.ones(topo.num_vertices, dtype=bool)
    ok[topo.face_vertices[~quad_face[topo.corner_face]]] = False
    if pinned is None:
        pinned = np.zeros(topo.num_vertices, dtype=bool)
    return _Level(topo=topo, quad_ok=ok, code0=code0, pinned=pinned)


def _child_pinned(topo, pinned):
    """The sharp corners of the next level: the vertex points (rows F + E + v) of ``pinned``."""
    out = np.zeros(topo.num_faces + topo.num_edges + topo.num_vertices, dtype=bool)
    out[topo.num_faces + topo.num_edges:] = pinned
    return out


def _pin_rows(R, topo, pinned):
    """The refinement matrix R of ``topo`` with the vertex points of ``pinned`` fixed (the
    corner rule: v' = v). Vertex points are rows F + E + v (``_mesh.refine``)."""
    if not pinned.any():
        return R
    v = np.flatnonzero(pinned)
    rows = topo.num_faces + topo.num_edges + v
    R = R.tolil()
    for r, c in zip(rows.tolist(), v.tolist()):
        R.rows[r] = [c]
        R.data[r] = [1.0]
    return R.tocsr()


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
    """Vertex ids (or -1) of the outer points OUTER of face(c0) seen from corner c0."""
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
    e = [src[nxt[s]] for s in fan]
    f = [src[nxt[nxt[s]]] for s in fan]
    last = src[prv[fan[-1]]]
    return fan, pos, e, f, last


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


class PatchPlan:
    """The host-side plan for one cage (see module docstring).

    Attributes (NumPy):
        M: scipy.sparse.csr_matrix (n_points, V): control points of all leaves.
        leaf_kind (L,), leaf_A (L, 2, 2), leaf_b (L, 2)
        leaf_index (L,): into reg_idx for REGULAR, into eig_idx for EIGEN leaves
        reg_idx (R, 16): rows of M, grid order of _bspline
        eig_idx (Eg, Kmax): rows of M (padded with 0), eig_cfg (Eg,) config id
        configs: {(kind, N, j): config id}, config_keys: the keys by id, tables: list of EigenTable
        lookup (P, G, G): leaf id of every ptex cell, G = 2**depth
        leaves: a sequence of L dicts (kind, A, b, idx: rows of M, cfg for EIGEN), built on access
        levels: level 0 is the cage; level L >= 1 the L-th refinement of the sub-cage around the
            faces that need refining (``mats[L - 1]`` maps that sub-cage's level L - 1 to level L)
    """

    def __init__(self, cage: Cage, topo: Topology | None = None):
        topo = topo if topo is not None else analyse(cage)
        # sharp features: infinitely sharp edges cut the cage open (each side an edge-only
        # boundary, ``_mesh.sharp.cut_sharp``); sharp corners (edge_and_corner's vertices of one
        # face, corners of sharp edges) are pinned at every level
        self._src = None  # cut vertex -> cage vertex, when cut
        self._num_cage_vertices = topo.num_vertices
        pinned = np.zeros(topo.num_vertices, dtype=bool)
        if not cage.tags.empty:
            from .._mesh import sharp as _sharp

            cut = _sharp.cut_sharp(cage, topo)
            if cut is not None:
                cut_cage, self._src, pinned = cut
                topo = analyse(cut_cage, check_coordinates=False)
            else:
                pinned = _sharp.rule_corners(topo, cage.tags.boundary)
        self.topo = topo
        self._doubles = []  # the "q" phantoms: (level, corner, b1, b2, inner); code -1 - k
        val2 = np.flatnonzero((topo.vertex_kind == VertexKind.INTERIOR_EV) & (topo.vertex_valence == 2))
        if val2.size:
            raise CageError(
                f"vertices {val2[:10].tolist()} are interior vertices of valence 2: their subdivision "
                f"matrix is defective in a way the eigenbasis method does not cover; remove or merge "
                f"the two faces around each")
        self.levels = [_level(topo, 0, pinned)]
        self.mats = []  # R_L: level L -> L+1 of the sub-cage (sparse)
        self._sub = None  # (sub-cage topology, its vertices' cage ids, cage face -> sub-cage face)
        P = topo.num_ptex
        fsz, pface = topo.face_sizes, topo.ptex_face
        fast, fast_codes = _regular_quads(topo, self.levels[0].quad_ok, pface, fsz[pface] == 4)
        slow = np.ones(P, dtype=bool)
        slow[fast] = False
        trees = {}  # ptex face -> its leaves [(leaf, depth, cell origin)] in leaf order
        refine = []
        for p in np.flatnonzero(slow).tolist():
            f = int(pface[p])
            if fsz[f] == 4:
                leaf = self._classify(0, f, np.eye(2), np.zeros(2))
                if leaf is not None:
                    trees[p] = [(leaf, 0, (0.0, 0.0))]
                    continue
            refine.append(p)
        if refine:
            self._sub_cage(np.unique(pface[refine]))
        for p in refine:
            trees[p] = self._quadtree(p)
        self._assemble(fast, fast_codes, trees)
        if self._src is not None:  # rows over the cut vertices -> over the cage vertices
            n = self._src.size
            S = scipy.sparse.csr_matrix((np.ones(n), (np.arange(n), self._src)),
                                        shape=(n, self._num_cage_vertices))
            self.M = (self.M @ S).tocsr()

    def _quadtree(self, p):
        """The leaves of ptex face p, refined until every cell is a leaf (depth-first)."""
        topo = self.topo
        f = int(topo.ptex_face[p])
        if topo.face_sizes[f] == 4:
            start = (0, f, np.eye(2), np.zeros(2), 0, (0.0, 0.0))
        else:  # sub-face j of an n-gon is child j of the first refinement, same (u, v)
            self._ensure_level(1)
            start = (1, self._first_child(0, f) + int(topo.ptex_subface[p]), np.eye(2), np.zeros(2),
                     0, (0.0, 0.0))
        leaves = []
        stack = [start]
        while stack:
            lev, face, A, b, depth, origin = stack.pop()
            leaf = self._classify(lev, face, A, b)
            if leaf is not None:
                leaves.append((leaf, depth, origin))
                continue
            if depth >= MAX_DEPTH:
                raise CageError(f"ptex face {p} (cage face {f}) still has no exact patch after "
                                f"{MAX_DEPTH} refinement steps; is the cage degenerate there?")
            self._ensure_level(lev + 1)
            c = self._first_child(lev, face)
            for j in range(4):
                A2 = 2.0 * ROT[j] @ A
                b2 = 2.0 * ROT[j] @ b + 2.0 * OFF[j]
                # the child's cell in ptex coords: preimage of [0, 1]^2 under x = A2 u + b2
                pre = np.linalg.solve(A2, (_UNIT - b2).T).T
                stack.append((lev + 1, c + j, A2, b2, depth + 1, tuple(pre.min(axis=0))))
        return leaves

    # -- levels -------------------------------------------------------------------------
    def _sub_cage(self, faces):
        """Cut out the cage faces around ``faces`` (the ones to refine) as the sub-cage that
        levels 1, 2, ... refine."""
        topo = self.topo
        keep = _neighbourhood(topo, faces, _RINGS)
        fo = topo.face_offsets
        sizes = fo[keep + 1] - fo[keep]
        offsets = np.concatenate([[0], np.cumsum(sizes)])
        corners = np.repeat(fo[keep] - offsets[:-1], sizes) + np.arange(offsets[-1])
        verts, local = np.unique(topo.face_vertices[corners], return_inverse=True)
        sub = Cage.from_flat(np.zeros((verts.size, 3)), local.reshape(-1), offsets)
        face_map = np.full(topo.num_faces, -1, dtype=np.int64)
        face_map[keep] = np.arange(keep.size)
        self._sub = (analyse(sub, check_coordinates=False), verts, face_map)

    def _first_child(self, lev, face):
        """The first of the four children (level lev + 1) of face ``face`` of level ``lev``."""
        if lev == 0:
            sub, _, face_map = self._sub
            return int(sub.face_offsets[face_map[face]])
        return int(self.levels[lev].topo.face_offsets[face])

    def _ensure_level(self, lev):
        while len(self.levels) <= lev:
            if len(self.levels) == 1:  # the sub-cage around the faces to refine
                t, ids = self._sub[0], self._sub[1]
                pin = self.levels[0].pinned[ids]
            else:
                t, pin = self.levels[-1].topo, self.levels[-1].pinned
            R = _pin_rows(subdivision_matrix(t), t, pin)
            faces = _child_faces(t)
            nv = R.shape[0]
            cage = Cage.from_flat(np.zeros((nv, 3)), faces.reshape(-1), np.arange(0, faces.size + 1, 4))
            self.mats.append(R)
            code0 = self.levels[-1].code0 + self.levels[-1].num_codes
            self.levels.append(_level(analyse(cage, check_coordinates=False), code0,
                                      _child_pinned(t, pin)))

    def _code(self, lev, v, inner=None):
        """Row code of vertex v of level lev, or of the phantom point 2 v - inner."""
        L = self.levels[lev]
        if inner is None:
            return L.code0 + int(v)
        n = L.topo.num_vertices
        return L.code0 + n + int(v) * n + int(inner)

    def _double(self, lev, pts):
        """Row code of the corner phantom 4 c - 2 b1 - 2 b2 + inner of level lev."""
        self._doubles.append((lev,) + tuple(int(p) for p in pts))
        return -len(self._doubles)

    # -- classification -------------------------------------------------------------------
    def _classify(self, lev, face, A, b):
        L = self.levels[lev]
        t = L.topo
        if t.face_sizes[face] != 4:
            return None
        c = int(t.face_offsets[face])
        corners = [c, c + 1, c + 2, c + 3]
        verts = t.face_vertices[corners]
        if not L.quad_ok[verts].all():
            return None
        kinds = t.vertex_kind[verts]
        ev = np.flatnonzero((kinds >= VertexKind.INTERIOR_EV) & ~L.pinned[verts])
        if ev.size == 0:
            full = _phantoms(_regular_grid(t, c), L.pinned)
            if full is None:
                return None
            idx = []
            for jj in (-1, 0, 1, 2):
                for ii in (-1, 0, 1, 2):
                    e = full[(ii, jj)]
                    idx.append(self._code(lev, e[1]) if e[0] == "v" else
                               self._code(lev, e[1], e[2]) if e[0] == "p" else
                               self._double(lev, e[1:]))
            return dict(kind=REGULAR, A=A, b=b, codes=idx)
        if L.pinned[verts].any():
            return None  # a sharp corner and an extraordinary vertex: refine
        if ev.size > 1:
            return None
        m = int(ev[0])
        c0 = corners[m]
        v0 = verts[m]
        others = [verts[(m + k) % 4] for k in (1, 2, 3)]
        N = int(t.vertex_valence[v0])
        A2 = ROT[m] @ A
        b2 = ROT[m] @ b + OFF[m]
        if kinds[m] == VertexKind.INTERIOR_EV:
            if not all(t.vertex_kind[o] == VertexKind.REGULAR_INTERIOR for o in others):
                return None
            fan, pos, e, f, _ = _ring(t, c0)
            order = list(range(pos, len(fan))) + list(range(pos))
            ring = [v0] + [x for i in order for x in (e[i], f[i])]
            outer = _outer_points(t, c0)
            if len(outer) != 7:
                return None
            pts = ring + [outer[k] for k in OUTER]
            key = ("interior", N, 0)
        else:
            fan, pos, e, f, last = _ring(t, c0)
            j = pos
            RB, RI = VertexKind.REGULAR_BOUNDARY, VertexKind.REGULAR_INTERIOR
            need1 = RB if j == 0 else RI
            need3 = RB if j == N - 2 else RI
            if not (t.vertex_kind[others[0]] == need1 and t.vertex_kind[others[1]] == RI
                    and t.vertex_kind[others[2]] == need3):
                return None
            e_all = e + [last]
            outer = _outer_points(t, c0)
            mirror = j > (N - 2) / 2
            if mirror:
                jm = N - 2 - j
                ring = [v0] + [x for i in range(N - 1) for x in (e_all[N - 1 - i], f[N - 2 - i])] + [e_all[0]]
                wanted = [(q, p) for (p, q) in OUTER]  # mirrored grid
                A2 = SWAP @ A2
                b2 = SWAP @ b2
            else:
                jm = j
                ring = [v0] + [x for i in range(N - 1) for x in (e_all[i], f[i])] + [e_all[N - 1]]
                wanted = list(OUTER)
            keep = []
            for k, w in enumerate(wanted):
                if (k == 0 and jm == 0) or (k == 6 and N == 2):
                    continue  # beyond the boundary
                if w not in outer:
                    return None
                keep.append(outer[w])
            pts = ring + keep
            key = ("boundary", N, jm)
        return dict(kind=EIGEN, A=A2, b=b2, codes=[self._code(lev, p) for p in pts], key=key)

    # -- assembly ------------------------------------------------------------------------
    def _assemble(self, fast, fast_codes, trees):
        """Number the leaves (ptex order, each tree depth-first) and the rows of M (first use),
        and build every output array."""
        P = self.topo.num_ptex
        count = np.ones(P, dtype=np.int64)
        for p, tree in trees.items():
            count[p] = len(tree)
        first = np.concatenate([[0], np.cumsum(count)[:-1]])  # first leaf of every ptex face
        L = int(count.sum())
        kind = np.full(L, REGULAR, dtype=np.int32)
        A = np.zeros((L, 2, 2))
        A[:, 0, 0] = A[:, 1, 1] = 1.0
        b = np.zeros((L, 2))
        size = np.full(L, 16, dtype=np.int64)  # codes per leaf
        slow = []  # (leaf id, leaf) in leaf order
        for p in sorted(trees):
            for k, (leaf, _, _) in enumerate(trees[p]):
                i = int(first[p]) + k
                kind[i], A[i], b[i], size[i] = leaf["kind"], leaf["A"], leaf["b"], len(leaf["codes"])
                slow.append((i, leaf))
        start = np.concatenate([[0], np.cumsum(size)])
        codes = np.empty(start[-1], dtype=np.int64)
        codes[start[first[fast]][:, None] + np.arange(16)] = fast_codes
        for i, leaf in slow:
            codes[start[i]:start[i + 1]] = leaf["codes"]
        # rows of M: the distinct codes in order of first use
        rows, first_use = first_appearance(codes)
        self.M = self._rows_matrix(codes[first_use])

        self.leaf_kind, self.leaf_A, self.leaf_b = kind, A, b
        reg = np.flatnonzero(kind == REGULAR)
        eig = np.flatnonzero(kind == EIGEN)
        self.reg_idx = rows[start[reg][:, None] + np.arange(16)].astype(np.int32).reshape(reg.size, 16)
        self.configs = {}
        cfg = np.array([self.configs.setdefault(leaf["key"], len(self.configs))
                        for _, leaf in slow if leaf["kind"] == EIGEN], dtype=np.int32)
        keys = sorted(self.configs, key=self.configs.get)
        self.config_keys = keys
        self.tables = []
        if keys:
            from .._eigen import tables as _tables

            self.tables = [_tables.interior_table(N) if shape == "interior" else
                           _tables.boundary_table(N, j) for shape, N, j in keys]
        kmax = max([t.K for t in self.tables], default=1)
        self.kmax = kmax
        if any(self.tables[c].K != size[i] for c, i in zip(cfg.tolist(), eig.tolist())):
            raise AssertionError("configuration size mismatch")
        col = np.arange(kmax)
        at = np.minimum(start[eig][:, None] + col, rows.size - 1)
        self.eig_idx = np.where(col < size[eig][:, None], rows[at], 0).astype(np.int32).reshape(eig.size, kmax)
        self.eig_cfg = cfg
        index = np.zeros(L, dtype=np.int32)
        index[reg] = np.arange(reg.size)
        index[eig] = np.arange(eig.size)
        self.leaf_index = index
        self.leaves = _Leaves(self)

        depth = max([d for tree in trees.values() for _, d, _ in tree], default=0)
        G = 2 ** depth
        lookup = np.empty((P, G, G), dtype=np.int32)
        lookup[:] = first.astype(np.int32)[:, None, None]
        for p, tree in trees.items():
            if len(tree) > 1:
                lookup[p] = -1
                for k, (_, d, (ou, ov)) in enumerate(tree):
                    n = 2 ** (depth - d)
                    i0 = int(round(ou * G))
                    j0 = int(round(ov * G))
                    lookup[p, i0:i0 + n, j0:j0 + n] = first[p] + k
        assert (lookup >= 0).all()
        self.lookup = lookup
        self.depth = depth

    def _rows_matrix(self, codes):
        """M: row r is the point of code ``codes[r]`` over the cage vertices (a negative code
        -1 - k: the corner phantom ``_doubles[k]``)."""
        V = self.topo.num_vertices
        lev_of = np.searchsorted([L.code0 for L in self.levels], codes, side="right") - 1
        lev_of[codes < 0] = -1
        doubles = np.flatnonzero(codes < 0)
        dbl = [self._doubles[-1 - int(codes[r])] for r in doubles]
        rows, cols, vals = [], [], []
        for r, (lev, c, b1, b2, inner) in zip(doubles.tolist(), dbl):
            if lev == 0:
                rows.append(np.full(4, r))
                cols.append(np.array([c, b1, b2, inner]))
                vals.append(np.array([4.0, -2.0, -2.0, 1.0]))
        maps = None  # level lev of the sub-cage as rows over the cage vertices
        for lev, L in enumerate(self.levels):
            if lev >= 1:
                if maps is None:
                    ids = self._sub[1]
                    maps = scipy.sparse.csr_matrix((np.ones(ids.size), (np.arange(ids.size), ids)),
                                                   shape=(ids.size, V))
                maps = (self.mats[lev - 1] @ maps).tocsr()
                for r, (dl, c, b1, b2, inner) in zip(doubles.tolist(), dbl):
                    if dl == lev:
                        part = (4.0 * maps[c] - 2.0 * maps[b1] - 2.0 * maps[b2]
                                + maps[inner]).tocoo()
                        rows.append(np.full(part.nnz, r))
                        cols.append(part.col)
                        vals.append(part.data)
            r = np.flatnonzero(lev_of == lev)
            n = L.topo.num_vertices
            local = codes[r] - L.code0
            point = local < n
            pb, pi = np.divmod(local[~point] - n, n)  # phantom 2 p_b - p_i
            if lev == 0:
                rows += [r[point], r[~point], r[~point]]
                cols += [local[point], pb, pi]
                vals += [np.ones(point.sum()), np.full(pb.size, 2.0), np.full(pi.size, -1.0)]
            else:
                part = scipy.sparse.vstack([maps[local[point]], 2.0 * maps[pb] - maps[pi]]).tocoo()
                rows.append(np.concatenate([r[point], r[~point]])[part.row])
                cols.append(part.col)
                vals.append(part.data)
        return scipy.sparse.csr_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))),
                                       shape=(codes.size, V))


class _Leaves:
    """``plan.leaves``: leaf k as a dict (kind, A, b, idx: its rows of M, cfg for EIGEN leaves),
    built on access (the plan keeps the arrays only)."""

    def __init__(self, plan):
        self._plan = plan

    def __len__(self):
        return int(self._plan.leaf_kind.size)

    def __getitem__(self, k):
        plan = self._plan
        k = range(len(self))[k]  # IndexError past the end, negative k from the end
        i = int(plan.leaf_index[k])
        leaf = dict(kind=int(plan.leaf_kind[k]), A=plan.leaf_A[k], b=plan.leaf_b[k])
        if leaf["kind"] == REGULAR:
            leaf["idx"] = plan.reg_idx[i]
        else:
            leaf["cfg"] = int(plan.eig_cfg[i])
            leaf["idx"] = plan.eig_idx[i, :plan.tables[leaf["cfg"]].K]
        return leaf

    def __iter__(self):
        return (self[k] for k in range(len(self)))
