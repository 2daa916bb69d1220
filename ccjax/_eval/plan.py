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
any cage, and of every refined level are classified and gathered with
whole-array NumPy. Every other cell goes through the per-face classifier (O(1)
each). The faces that
must be refined are refined together with ``_RINGS`` rings of faces
around them only (a sub-cage), not the whole cage, at every level: a refined
vertex depends on one ring around it, and a leaf's points and the kinds its
classification reads lie in the first ring of its parent, so the sub-cage
reproduces them exactly (its rim, whose rules differ, is two rings away).

Refinement is level by level (breadth first): level L + 1 refines only the faces of level
L within ``_RINGS`` rings of the ones that need it. Tags: infinitely sharp edges cut each
level open (``_mesh.sharp.cut_sharp``); while semi-sharp tags remain (and at level 0 for an
infinitely sharp edge with darts at both ends), a level keeps its uncut tagged cage, the
next level follows OpenSubdiv's tagged rules (``_mesh.sharp.sharp_subdivision_matrix``)
and the faces at those tags are refined further (``_tagged_level``). The leaf lookup is a
dense grid to depth ``LOOKUP_TOP`` and a quadtree below (``_lookup``).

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
        lookup (P, G, G): leaf id of every ptex cell of the top grid, G = 2**min(depth,
            LOOKUP_TOP), or -1 - n: node n of lookup_tree (N, 2, 2), split further
            (``_lookup``; ``locate`` finds the leaf of a query); leaf_ptex (L,) their ptex face
        leaves: a sequence of L dicts (kind, A, b, idx: rows of M, cfg for EIGEN), built on access
        levels: level 0 is the cage (cut open); level L + 1 is one step of the sub-cage of level
            L around the faces that need refining there (``_subs[L]``; ``mats[L]`` maps that
            sub-cage's vertices to level L + 1)
    """

    def __init__(self, cage: Cage, topo: Topology | None = None):
        topo = topo if topo is not None else analyse(cage)
        # sharp features: infinitely sharp edges cut the cage open (each side an edge-only
        # boundary, ``_mesh.sharp.cut_sharp``); sharp corners (edge_and_corner's vertices of one
        # face, corners of sharp edges) are pinned at every level. Semi-sharp tags: the levels
        # are refined with the tagged rules (``_mesh.sharp``) until they are used up, each
        # level cut again for its classification (``_tagged_level``)
        self._num_cage_vertices = topo.num_vertices
        self._doubles = []  # the "q" phantoms: (level, corner, b1, b2, inner); code -1 - k
        self.mats = []  # R_L: the sub-cage of level L -> level L + 1 (sparse)
        self._subs = []  # per refined level: (sub-cage topology, its vertices, face -> sub face)
        if cage.tags.empty:
            lev0 = _level(topo, 0)
        else:
            lev0 = _tagged_level(cage, topo, 0)
            topo = lev0.topo
        self.topo = topo
        val2 = np.flatnonzero((topo.vertex_kind == VertexKind.INTERIOR_EV) & (topo.vertex_valence == 2))
        if val2.size:
            raise CageError(
                f"vertices {val2[:10].tolist()} are interior vertices of valence 2: their subdivision "
                f"matrix is defective in a way the eigenbasis method does not cover; remove or merge "
                f"the two faces around each")
        self.levels = [lev0]
        P = topo.num_ptex
        fsz, pface = topo.face_sizes, topo.ptex_face
        # sharp corners and darts of regular valence are not regular: the per-face classifier
        fast, fast_codes = _regular_quads(topo, lev0.quad_ok & ~lev0.pinned & (lev0.dart == 0),
                                          pface, fsz[pface] == 4)
        slow = np.ones(P, dtype=bool)
        slow[fast] = False
        trees = {}  # ptex face -> its leaves [(leaf, depth, cell origin)] in leaf order
        # cells still to classify: (ptex face, level, face, A, b, depth, origin, path)
        todo = []
        ngons = []
        for p in np.flatnonzero(slow).tolist():
            f = int(pface[p])
            if fsz[f] == 4:
                leaf = self._classify(0, f, np.eye(2), np.zeros(2))
                if leaf is not None:
                    trees[p] = [(leaf, 0, (0.0, 0.0))]
                    continue
                todo.append((p, 0, f, np.eye(2), np.zeros(2), 0, (0.0, 0.0), ()))
            else:  # sub-face j of an n-gon is child j of the first refinement, same (u, v)
                ngons.append(p)
        self._build_trees(todo, ngons, trees)
        self._assemble(fast, fast_codes, trees)

    def _build_trees(self, todo, ngons, trees):
        """Refine the unclassified cells level by level (each level's sub-cage around the
        faces refined there only) until every cell is a leaf; the leaves of every ptex face
        in the order of a depth-first walk of its quadtree (last child first)."""
        topo = self.topo
        max_depth = MAX_DEPTH + int(self.levels[0].semi_levels)
        found = {}  # ptex face -> [(walk key, leaf, depth, origin)]
        lev = 0
        while todo or (lev == 0 and ngons):
            faces = [t[2] for t in todo] + ([int(topo.ptex_face[p]) for p in ngons] if lev == 0 else [])
            self._refine_level(lev, np.unique(np.asarray(faces, np.int64)))
            nxt = []
            if lev == 0:
                for p in ngons:
                    f = int(topo.ptex_face[p])
                    nxt.append((p, 1, self._first_child(0, f) + int(topo.ptex_subface[p]),
                                np.eye(2), np.zeros(2), 0, (0.0, 0.0), ()))
            for p, _, face, A, b, depth, _, path in todo:
                if depth >= max_depth:
                    raise CageError(f"ptex face {p} (cage face {topo.ptex_face[p]}) still has no "
                                    f"exact patch after {max_depth} refinement steps; is the cage "
                                    f"degenerate there?")
                c = self._first_child(lev, face)
                for j in range(4):
                    A2 = 2.0 * ROT[j] @ A
                    b2 = 2.0 * ROT[j] @ b + 2.0 * OFF[j]
                    # the child's cell in ptex coords: preimage of [0, 1]^2 under x = A2 u + b2
                    # (A2 is 2^d times a rotation: its inverse is exact)
                    inv = np.array([[A2[1, 1], -A2[0, 1]], [-A2[1, 0], A2[0, 0]]]) / (
                        A2[0, 0] * A2[1, 1] - A2[0, 1] * A2[1, 0])
                    pre = (_UNIT - b2) @ inv.T
                    nxt.append((p, lev + 1, c + j, A2, b2, depth + 1, tuple(pre.min(axis=0)),
                                path + (3 - j,)))
            todo = []
            # the regular quads among them all at once (as ``_classify`` finds them), the rest
            # one by one
            L = self.levels[lev + 1]
            faces = np.array([item[2] for item in nxt], np.int64)
            fast, codes = _regular_quads(L.topo, L.quad_ok & ~L.pinned & (L.dart == 0), faces,
                                         np.ones(faces.size, bool))
            reg = dict(zip(fast.tolist(), codes + L.code0))
            for k, item in enumerate(nxt):
                p, lv, face, A, b, depth, origin, path = item
                if k in reg:
                    leaf = dict(kind=REGULAR, A=A, b=b, codes=reg[k])
                else:
                    leaf = self._classify(lv, face, A, b)
                if leaf is None:
                    todo.append(item)
                else:
                    found.setdefault(p, []).append((path, leaf, depth, origin))
            lev += 1
        for p, items in found.items():
            items.sort(key=lambda t: t[0])
            trees[p] = [(leaf, depth, origin) for _, leaf, depth, origin in items]

    # -- levels -------------------------------------------------------------------------
    def _refine_level(self, lev, faces):
        """Level lev + 1: one step of the faces of level lev within ``_RINGS`` rings of
        ``faces`` (a sub-cage; vertices near its rim are not used)."""
        L = self.levels[lev]
        t = L.topo if L.ucage is None else L.utopo
        keep = _neighbourhood(t, faces, _RINGS)
        fo = t.face_offsets
        sizes = fo[keep + 1] - fo[keep]
        offsets = np.concatenate([[0], np.cumsum(sizes)])
        corners = np.repeat(fo[keep] - offsets[:-1], sizes) + np.arange(offsets[-1])
        verts, local = np.unique(t.face_vertices[corners], return_inverse=True)
        face_map = np.full(t.num_faces, -1, dtype=np.int64)
        face_map[keep] = np.arange(keep.size)
        local = local.reshape(-1)
        code0 = L.code0 + L.num_codes
        if L.ucage is None:
            sub = Cage.from_flat(np.zeros((verts.size, 3)), local, offsets)
            st = analyse(sub, check_coordinates=False)
            pin, dart = L.pinned[verts], L.dart[verts]
            R = _dart_rows(_pin_rows(subdivision_matrix(st), st, pin), st, dart)
            faces_c = _child_faces(st)
            nv = R.shape[0]
            child = Cage.from_flat(np.zeros((nv, 3)), faces_c.reshape(-1), np.arange(0, faces_c.size + 1, 4))
            nlev = _level(analyse(child, check_coordinates=False), code0,
                          _child_pinned(st, pin), _child_pinned(st, dart))
        else:
            from .._mesh import sharp as _sharp

            sub, st = _sharp.sub_cage(L.ucage, L.utopo, keep, verts, local, offsets)
            sharp = _sharp.level_sharpness(sub, st)
            R = _sharp.sharp_subdivision_matrix(st, subdivision_matrix(st), sharp, sub.tags.boundary,
                                                sub.tags.crease_method)
            faces_c = _child_faces(st)
            child = Cage.from_flat(np.zeros((R.shape[0], 3)), faces_c.reshape(-1),
                                   np.arange(0, faces_c.size + 1, 4),
                                   tags=_sharp.child_tags(sub, st, sharp))
            nlev = _tagged_level(child, analyse(child, check_coordinates=False), code0)
        self._subs.append((st, verts, face_map))
        self.mats.append(R.tocsr())
        self.levels.append(nlev)

    def _first_child(self, lev, face):
        """The first of the four children (level lev + 1) of face ``face`` of level ``lev``."""
        st, _, face_map = self._subs[lev]
        return int(st.face_offsets[face_map[face]])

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
        return dict(kind=EIGEN, A=A2, b=b2, codes=L.code0 + np.asarray(pts, np.int64), key=key)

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
                    codes=L.code0 + np.asarray(pts, np.int64), key=key)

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
        self.leaf_ptex = np.repeat(np.arange(P, dtype=np.int64), count)
        self.lookup, self.lookup_tree = _lookup(P, first, trees, depth)
        self.depth = depth

    def locate(self, face, u, v):
        """Leaf ids of ptex queries (host NumPy; the kernels' lookup: the top grid, then the
        quadtree)."""
        face = np.asarray(face, np.int64)
        u, v = np.asarray(u, np.float64), np.asarray(v, np.float64)
        g = self.lookup.shape[1]
        cell = lambda x, n: np.clip(np.floor(x * n), 0, n - 1).astype(np.int64)  # noqa: E731
        leaf = self.lookup[face, cell(u, g), cell(v, g)].astype(np.int64)
        while (leaf < 0).any():
            g *= 2
            node = leaf < 0
            n = -1 - leaf[node]
            leaf[node] = self.lookup_tree[n, cell(u[node], g) & 1, cell(v[node], g) & 1]
        return leaf

    def _rows_matrix(self, codes):
        """M: row r is the point of code ``codes[r]`` over the cage vertices (a negative code
        -1 - k: the corner phantom ``_doubles[k]``)."""
        lev_of = np.searchsorted([L.code0 for L in self.levels], codes, side="right") - 1
        lev_of[codes < 0] = -1
        doubles = np.flatnonzero(codes < 0)
        dbl = [self._doubles[-1 - int(codes[r])] for r in doubles]
        rows, cols, vals = [], [], []
        # every level's vertices as rows over the columns of M, the cage's vertices (a tagged
        # level is cut open for its classification, ``_Level.src``): ``base`` over the vertices
        # the level is refined from, ``maps`` over its (cut) ones
        n0 = self._num_cage_vertices
        bases = []
        for lev, L in enumerate(self.levels):
            if lev == 0:
                base = scipy.sparse.identity(n0, format="csr")
            else:
                ids = self._subs[lev - 1][1]
                base = (self.mats[lev - 1] @ bases[lev - 1][ids]).tocsr()
            maps = base if L.src is None else base[L.src]
            bases.append(base if L.ucage is not None else maps)
            for r, (dl, c, b1, b2, inner) in zip(doubles.tolist(), dbl):
                if dl == lev:
                    part = (4.0 * maps[c] - 2.0 * maps[b1] - 2.0 * maps[b2] + maps[inner]).tocoo()
                    rows.append(np.full(part.nnz, r))
                    cols.append(part.col)
                    vals.append(part.data)
            r = np.flatnonzero(lev_of == lev)
            n = L.topo.num_vertices
            local = codes[r] - L.code0
            point = local < n
            pb, pi = np.divmod(local[~point] - n, n)  # phantom 2 p_b - p_i
            part = scipy.sparse.vstack([maps[local[point]], 2.0 * maps[pb] - maps[pi]]).tocoo()
            rows.append(np.concatenate([r[point], r[~point]])[part.row])
            cols.append(part.col)
            vals.append(part.data)
        return scipy.sparse.csr_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))),
                                       shape=(codes.size, n0))


def _tagged_level(cage, topo, code0):
    """A level from a tagged (uncut) cage: cut open along its infinitely sharp edges for the
    classification (``_mesh.sharp.cut_sharp``), the vertices its semi-sharp tags touch marked
    as not smooth (their faces are refined further); the uncut cage is kept while semi-sharp
    tags remain (the next level follows its tagged rules)."""
    from .._mesh import sharp as _sharp

    # an infinitely sharp edge with darts at both ends cannot be cut open: cut without it,
    # and refine its faces (one level splits it)
    semi = _sharp.semi_vertices(cage, topo)
    both = _sharp.double_dart_edges(cage, topo)
    cut_from = cage
    if both.any():
        semi[topo.edges[both].reshape(-1)] = True
        keep = ~np.isin(_sharp.edge_keys(cage.tags.creases, topo.num_vertices),
                        _sharp.edge_keys(topo.edges[both], topo.num_vertices))
        t = cage.tags
        cut_from = cage.with_tags(creases=t.creases[keep], crease_sharpness=t.crease_sharpness[keep])
    cut = _sharp.cut_sharp(cut_from, topo)
    if cut is None:
        ct, src, pinned, dart = topo, None, _sharp.rule_corners(topo, cage.tags.boundary), None
    else:
        cut_cage, src, pinned, dart = cut
        ct = analyse(cut_cage, check_coordinates=False)
    L = _level(ct, code0, pinned, dart)
    L.src = src
    _, _, top = _sharp.semi_sharp(cage, topo)
    if semi.any():
        L.quad_ok = L.quad_ok & ~(semi if src is None else semi[src])
        L.ucage, L.utopo, L.semi_levels = cage, topo, max(int(np.ceil(top)), int(both.any()))
    return L


LOOKUP_TOP = 3  # depth of the dense top lookup grid (deeper plans continue in a quadtree)


def _lookup(P, first, trees, depth, top=None):
    """The leaf lookup: ``grid`` (P, G, G) int32, G = 2^min(depth, top), the leaf id of every
    cell of the top grid, or -1 - n for a cell split further: node n of ``tree`` (N, 2, 2)
    int32, whose entries (the halves in u, then in v) are again leaf ids or -1 - node."""
    top = LOOKUP_TOP if top is None else top
    t0 = min(depth, top)
    G = 2 ** t0
    grid = np.empty((P, G, G), dtype=np.int32)
    grid[:] = first.astype(np.int32)[:, None, None]
    nodes = []
    node_of = {}  # (ptex face, level t, i, j) -> node id of that cell (t > t0)
    unset = np.iinfo(np.int32).min

    def node(p, t, i, j):
        key = (p, t, i, j)
        if key not in node_of:
            node_of[key] = len(nodes)
            nodes.append(np.full((2, 2), unset, np.int32))
            ref = -1 - node_of[key]
            if t == t0:
                grid[p, i, j] = ref
            else:
                nodes[node(p, t - 1, i >> 1, j >> 1)][i & 1, j & 1] = ref
        return node_of[key]

    for p, tree in trees.items():
        if len(tree) == 1:
            continue
        grid[p] = unset
        for k, (_, d, (ou, ov)) in enumerate(tree):
            leaf = int(first[p]) + k
            if d <= t0:
                n = 2 ** (t0 - d)
                i0, j0 = int(round(ou * G)), int(round(ov * G))
                grid[p, i0:i0 + n, j0:j0 + n] = leaf
            else:
                i, j = int(round(ou * 2 ** d)), int(round(ov * 2 ** d))
                nodes[node(p, d - 1, i >> 1, j >> 1)][i & 1, j & 1] = leaf
    tree = np.array(nodes, np.int32).reshape(-1, 2, 2)
    assert (grid != unset).all() and (tree != unset).all()
    return grid, tree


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
