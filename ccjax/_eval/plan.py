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

import numpy as np
import scipy.sparse

from .._eigen.config import OUTER  # grid positions of a configuration's outer points
from .._eigen.config import configuration as _configuration
from .._mesh.cage import Cage, CageError
from .._mesh.frames import OFF, ROT, SWAP
from .._mesh.refine import _child_faces, subdivision_matrix
from .._mesh.topology import Topology, VertexKind, analyse
from .plan_rows import (EIGEN, MAX_DEPTH, REGULAR, _RINGS, _UNIT, _child_pinned, _closed_ring,
                        _dart_rows, _level, _neighbourhood, _open_ring, _open_ring_kinds,
                        _outer_points, _phantoms, _pin_rows, _regular_grid, _regular_quads,
                        _ring, first_appearance)


class PatchPlan:
    """The host-side plan for one cage (see module docstring).

    Attributes (NumPy):
        M: scipy.sparse.csr_matrix (n_points, V): control points of all leaves.
        leaf_kind (L,), leaf_A (L, 2, 2), leaf_b (L, 2)
        leaf_index (L,): into reg_idx for REGULAR, into eig_idx for EIGEN leaves
        reg_idx (R, 16): rows of M, grid order of _eval.bspline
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
        dart = None
        if not cage.tags.empty:
            from .._mesh import sharp as _sharp

            cut = _sharp.cut_sharp(cage, topo)
            if cut is not None:
                cut_cage, self._src, pinned, dart = cut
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
        self.levels = [_level(topo, 0, pinned, dart)]
        self.mats = []  # R_L: level L -> L+1 of the sub-cage (sparse)
        self._sub = None  # (sub-cage topology, its vertices' cage ids, cage face -> sub-cage face)
        P = topo.num_ptex
        fsz, pface = topo.face_sizes, topo.ptex_face
        # sharp corners and darts of regular valence are not regular: the per-face classifier
        lev0 = self.levels[0]
        fast, fast_codes = _regular_quads(topo, lev0.quad_ok & ~lev0.pinned & (lev0.dart == 0),
                                          pface, fsz[pface] == 4)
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
                pin, dart = self.levels[0].pinned[ids], self.levels[0].dart[ids]
            else:
                t, pin, dart = self.levels[-1].topo, self.levels[-1].pinned, self.levels[-1].dart
            R = _dart_rows(_pin_rows(subdivision_matrix(t), t, pin), t, dart)
            faces = _child_faces(t)
            nv = R.shape[0]
            cage = Cage.from_flat(np.zeros((nv, 3)), faces.reshape(-1), np.arange(0, faces.size + 1, 4))
            self.mats.append(R)
            code0 = self.levels[-1].code0 + self.levels[-1].num_codes
            self.levels.append(_level(analyse(cage, check_coordinates=False), code0,
                                      _child_pinned(t, pin), _child_pinned(t, dart)))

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
        nfan = t.vertex_fan_offsets[verts + 1] - t.vertex_fan_offsets[verts]
        special = (L.pinned[verts] & (nfan >= 2)) | (L.dart[verts] > 0)
        if special.any():  # a dart, or a sharp corner with a sector of several faces
            return self._classify_sharp(lev, corners, verts, special, A, b)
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
            _, pos, e, f, _ = _ring(t, c0)
            ring = _closed_ring(v0, e, f, pos)
            outer = _outer_points(t, c0)
            if len(outer) != 7:
                return None
            pts = ring + [outer[k] for k in OUTER]
            key = ("interior", N, 0)
        else:
            fan, pos, e, f, last = _ring(t, c0)
            j = pos
            if tuple(t.vertex_kind[others]) != _open_ring_kinds(j, N):
                return None
            e_all = e + [last]
            outer = _outer_points(t, c0)
            mirror = j > (N - 2) / 2
            if mirror:
                jm = N - 2 - j
                ring = _open_ring(v0, e_all[:0:-1], f[::-1], e_all[0])  # read backwards
                wanted = [(q, p) for (p, q) in OUTER]  # mirrored grid
                A2 = SWAP @ A2
                b2 = SWAP @ b2
            else:
                jm = j
                ring = _open_ring(v0, e, f, last)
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

    def _classify_sharp(self, lev, corners, verts, special, A, b):
        """The EIGEN leaf of a face whose one irregular corner is a dart, a sharp corner with
        a sector of several faces or a sharp vertex with no sharp edge (``_eigen.config``:
        kinds 'dart', 'corner', 'cone'), or None."""
        L = self.levels[lev]
        t = L.topo
        if special.sum() != 1:
            return None
        m = int(np.flatnonzero(special)[0])
        others = [verts[(m + k) % 4] for k in (1, 2, 3)]
        if L.pinned[others].any() or L.dart[others].any():
            return None
        c0 = corners[m]
        v0 = verts[m]
        fan, pos, e, f, last = _ring(t, c0)
        RB, RI = VertexKind.REGULAR_BOUNDARY, VertexKind.REGULAR_INTERIOR
        if L.dart[v0]:
            N = int(L.dart[v0])
            k = (N - pos) % N  # the sharp spoke e[0] (cut copy e[0] / last) seen from the face
            need = (RB if k == 0 else RI, RI, RB if k == 1 else RI)
            ring = _closed_ring(v0, e, f, pos)
            key = ("dart", N, k)
        elif not t.vertex_boundary[v0]:  # a sharp vertex with no sharp edge: a cone point
            need = (RI, RI, RI)
            ring = _closed_ring(v0, e, f, pos)
            key = ("cone", len(fan), 0)
        else:
            need = _open_ring_kinds(pos, len(fan) + 1)
            ring = _open_ring(v0, e, f, last)
            key = ("corner", len(fan) + 1, pos)
        if tuple(t.vertex_kind[others]) != need:
            return None
        outer = _outer_points(t, c0)
        wanted = _configuration(*key).outer
        if not all(w in outer for w in wanted):
            return None
        pts = ring + [outer[w] for w in wanted]
        return dict(kind=EIGEN, A=ROT[m] @ A, b=ROT[m] @ b + OFF[m],
                    codes=[self._code(lev, p) for p in pts], key=key)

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
                           _tables.boundary_table(N, j) if shape == "boundary" else
                           _tables.sharp_table(shape, N, j) for shape, N, j in keys]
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
