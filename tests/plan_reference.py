"""The patch plan builder as it was before the linear-time rewrite (commit 30f9330): the old
``ccjax/_eval/plan.py`` moved here verbatim (imports made absolute) as the reference that
tests/test_plan.py compares the new ``ccjax._eval.plan.PatchPlan`` against. Its per-face loop costs
O(F) per face: use it on small cages only.
"""

import dataclasses

import numpy as np
import scipy.sparse

from ccjax._mesh.cage import Cage, CageError
from ccjax._mesh.refine import subdivision_matrix, _child_faces
from ccjax._mesh.topology import Topology, VertexKind, analyse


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


@dataclasses.dataclass
class _Level:
    topo: Topology
    quad_ok: np.ndarray  # (V,) every face around the vertex is a quad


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


def _phantoms(grid):
    """Complete a 4x4 grid {pos: vertex} with phantom points.

    Returns {pos: ("v", id) | ("p", boundary id, inner id)} for all 16
    positions, or None when a missing point cannot be extrapolated from two
    real points on its row or column (p = 2 p_boundary - p_inner).
    """
    full = {}
    for i in (-1, 0, 1, 2):
        for j in (-1, 0, 1, 2):
            if (i, j) in grid:
                full[(i, j)] = ("v", grid[(i, j)])
                continue
            cand = []
            if i == -1:
                cand.append(((0, j), (1, j)))
            if i == 2:
                cand.append(((1, j), (0, j)))
            if j == -1:
                cand.append(((i, 0), (i, 1)))
            if j == 2:
                cand.append(((i, 1), (i, 0)))
            for pb, pi in cand:
                if pb in grid and pi in grid:
                    full[(i, j)] = ("p", grid[pb], grid[pi])
                    break
            else:
                return None
    return full


class PatchPlan:
    """The host-side plan for one cage (see module docstring).

    Attributes (NumPy):
        M: scipy.sparse.csr_matrix (n_points, V): control points of all leaves.
        leaf_kind (L,), leaf_A (L, 2, 2), leaf_b (L, 2)
        leaf_index (L,): into reg_idx for REGULAR, into eig_idx for EIGEN leaves
        reg_idx (R, 16): rows of M, grid order of _eval.bspline
        eig_idx (Eg, Kmax): rows of M (padded with 0), eig_cfg (Eg,) config id
        configs: list of (kind, N, j) keys, tables: list of EigenTable
        lookup (P, G, G): leaf id of every ptex cell, G = 2**depth
    """

    def __init__(self, cage: Cage, topo: Topology | None = None):
        topo = topo if topo is not None else analyse(cage)
        self.topo = topo
        val2 = np.flatnonzero((topo.vertex_kind == VertexKind.INTERIOR_EV) & (topo.vertex_valence == 2))
        if val2.size:
            raise CageError(
                f"vertices {val2[:10].tolist()} are interior vertices of valence 2: their subdivision "
                f"matrix is defective in a way the eigenbasis method does not cover; remove or merge "
                f"the two faces around each")
        self.levels = [self._level(topo)]
        self.mats = []  # R_L: level L -> L+1 (sparse)
        self._rows = {}  # (level, vertex) or ('ph', level, b, i) -> row in M
        self._row_list = []
        self.leaves = []  # dicts
        self.configs = {}
        P = topo.num_ptex
        cells = []  # (ptex, depth, cell_i, cell_j, leaf)
        fsz = topo.face_sizes
        for p in range(P):
            f = topo.ptex_face[p]
            if fsz[f] == 4:
                start = (0, int(f), np.eye(2), np.zeros(2), 0, (0.0, 0.0))
            else:  # sub-face j of an n-gon is child j of the first refinement, same (u, v)
                self._ensure_level(1)
                start = (1, int(topo.face_offsets[f] + topo.ptex_subface[p]), np.eye(2), np.zeros(2),
                         0, (0.0, 0.0))
            stack = [start]
            while stack:
                lev, face, A, b, depth, origin = stack.pop()
                leaf = self._classify(lev, face, A, b)
                if leaf is not None:
                    cells.append((p, depth, origin, len(self.leaves)))
                    self.leaves.append(leaf)
                    continue
                if depth >= MAX_DEPTH:
                    raise CageError(f"ptex face {p} (cage face {f}) still has no exact patch after "
                                    f"{MAX_DEPTH} refinement steps; is the cage degenerate there?")
                self._ensure_level(lev + 1)
                t = self.levels[lev].topo
                c = int(t.face_offsets[face])
                for j in range(4):
                    A2 = 2.0 * ROT[j] @ A
                    b2 = 2.0 * ROT[j] @ b + 2.0 * OFF[j]
                    # the child's cell in ptex coords: preimage of [0, 1]^2 under x = A2 u + b2
                    pre = np.linalg.solve(A2, (_UNIT - b2).T).T
                    stack.append((lev + 1, c + j, A2, b2, depth + 1, tuple(pre.min(axis=0))))
        depth = max(d for _, d, _, _ in cells)
        G = 2 ** depth
        lookup = np.full((P, G, G), -1, dtype=np.int32)
        for p, d, (ou, ov), leaf in cells:
            n = 2 ** (depth - d)
            i0 = int(round(ou * G))
            j0 = int(round(ov * G))
            lookup[p, i0:i0 + n, j0:j0 + n] = leaf
        assert (lookup >= 0).all()
        self.lookup = lookup
        self.depth = depth
        self._finish()

    # -- levels -------------------------------------------------------------------------
    @staticmethod
    def _level(topo):
        quad_face = topo.face_sizes == 4
        ok = np.ones(topo.num_vertices, dtype=bool)
        bad = ~quad_face[topo.corner_face]
        ok[topo.face_vertices[bad]] = False
        return _Level(topo=topo, quad_ok=ok)

    def _ensure_level(self, lev):
        while len(self.levels) <= lev:
            t = self.levels[-1].topo
            R = subdivision_matrix(t)
            faces = _child_faces(t)
            nv = R.shape[0]
            cage = Cage.from_flat(np.zeros((nv, 3)), faces.reshape(-1), np.arange(0, faces.size + 1, 4))
            self.mats.append(R)
            self.levels.append(self._level(analyse(cage, check_coordinates=False)))

    def _row(self, lev, v):
        key = (lev, int(v))
        if key not in self._rows:
            self._rows[key] = len(self._row_list)
            self._row_list.append(key)
        return self._rows[key]

    def _phantom_row(self, lev, b, i):
        key = ("ph", lev, int(b), int(i))
        if key not in self._rows:
            self._rows[key] = len(self._row_list)
            self._row_list.append(key)
        return self._rows[key]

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
        ev = np.flatnonzero(kinds >= VertexKind.INTERIOR_EV)
        if ev.size == 0:
            full = _phantoms(_regular_grid(t, c))
            if full is None:
                return None
            idx = []
            for jj in (-1, 0, 1, 2):
                for ii in (-1, 0, 1, 2):
                    e = full[(ii, jj)]
                    idx.append(self._row(lev, e[1]) if e[0] == "v" else self._phantom_row(lev, e[1], e[2]))
            return dict(kind=REGULAR, A=A, b=b, idx=np.array(idx))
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
        cfg = self.configs.setdefault(key, len(self.configs))
        return dict(kind=EIGEN, A=A2, b=b2, idx=np.array([self._row(lev, p) for p in pts]), cfg=cfg)

    # -- assembly ------------------------------------------------------------------------
    def _finish(self):
        V = self.topo.num_vertices
        # M_L: level-L vertices as rows over the cage vertices.
        level_maps = [scipy.sparse.identity(V, format="csr")]
        for R in self.mats:
            level_maps.append((R @ level_maps[-1]).tocsr())
        rows = []
        for key in self._row_list:
            if key[0] == "ph":
                _, lev, bb, ii = key
                rows.append(2.0 * level_maps[lev][bb] - level_maps[lev][ii])
            else:
                lev, v = key
                rows.append(level_maps[lev][v])
        self.M = scipy.sparse.vstack(rows).tocsr() if rows else scipy.sparse.csr_matrix((0, V))
        L = len(self.leaves)
        self.leaf_kind = np.array([lf["kind"] for lf in self.leaves], dtype=np.int32)
        self.leaf_A = np.array([lf["A"] for lf in self.leaves], dtype=np.float64).reshape(L, 2, 2)
        self.leaf_b = np.array([lf["b"] for lf in self.leaves], dtype=np.float64).reshape(L, 2)
        reg = [lf for lf in self.leaves if lf["kind"] == REGULAR]
        eig = [lf for lf in self.leaves if lf["kind"] == EIGEN]
        self.reg_idx = np.array([lf["idx"] for lf in reg], dtype=np.int32).reshape(len(reg), 16)
        keys = sorted(self.configs, key=self.configs.get)
        self.config_keys = keys
        self.tables = []
        if keys:
            from ccjax._eigen import tables as _tables

            self.tables = [_tables.interior_table(N) if kind == "interior" else
                           _tables.boundary_table(N, j) for kind, N, j in keys]
        kmax = max([t.K for t in self.tables], default=1)
        self.kmax = kmax
        self.eig_idx = np.zeros((len(eig), kmax), dtype=np.int32)
        for i, lf in enumerate(eig):
            if len(lf["idx"]) != self.tables[lf["cfg"]].K:
                raise AssertionError("configuration size mismatch")
            self.eig_idx[i, :len(lf["idx"])] = lf["idx"]
        self.eig_cfg = np.array([lf["cfg"] for lf in eig], dtype=np.int32)
        index = np.zeros(L, dtype=np.int32)
        index[self.leaf_kind == REGULAR] = np.arange(len(reg))
        index[self.leaf_kind == EIGEN] = np.arange(len(eig))
        self.leaf_index = index
