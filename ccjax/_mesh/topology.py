"""Cage topology: validation, half-edges, valences, fans, boundary loops, ptex ids.

Host-side NumPy, vectorised (no per-face Python loop), run once per cage.

A *corner* ``c`` is a flat index into ``face_vertices``; it is also the
half-edge from ``face_vertices[c]`` to ``face_vertices[corner_next[c]]``.
"""

import dataclasses
import enum
import functools

import numpy as np
import scipy.sparse
import scipy.sparse.csgraph

from .cage import Cage, CageError


class VertexKind(enum.IntEnum):
    UNUSED = 0
    REGULAR_INTERIOR = 1  # interior, valence 4
    REGULAR_BOUNDARY = 2  # boundary, valence 3
    INTERIOR_EV = 3  # interior, valence != 4
    BOUNDARY_EV = 4  # boundary, valence != 3 (valence-2 corners included)


def _ids(a, limit=10):
    a = np.asarray(a).reshape(-1).tolist()
    more = f" (and {len(a) - limit} more)" if len(a) > limit else ""
    return f"{a[:limit]}{more}"


def _cached(method):
    """A derived array computed once per Topology and handed out read-only (a Topology is
    immutable: frozen, and nothing writes into its arrays)."""
    @functools.wraps(method)
    def compute(self):
        a = method(self)
        a.setflags(write=False)
        return a
    return functools.cached_property(compute)


@dataclasses.dataclass(frozen=True, eq=False)
class Topology:
    """The analysed connectivity of a valid cage. All arrays are NumPy int64/bool.

    See the module docstring for what a corner is. Shapes: C corners, F faces,
    E edges, V vertices, P ptex faces.
    """

    num_vertices: int
    face_offsets: np.ndarray  # (F+1,)
    face_vertices: np.ndarray  # (C,)
    corner_face: np.ndarray  # (C,)
    corner_index: np.ndarray  # (C,) position of the corner in its face
    corner_next: np.ndarray  # (C,)
    corner_prev: np.ndarray  # (C,)
    corner_twin: np.ndarray  # (C,) opposite half-edge, -1 on the boundary
    corner_edge: np.ndarray  # (C,) undirected edge id
    edges: np.ndarray  # (E, 2) vertex ids, as first met in corner order
    edge_corners: np.ndarray  # (E, 2) the corners traversing the edge (second -1 on boundary)
    vertex_valence: np.ndarray  # (V,) number of incident edges
    vertex_boundary: np.ndarray  # (V,) bool
    vertex_kind: np.ndarray  # (V,) int8 VertexKind
    vertex_fan_offsets: np.ndarray  # (V+1,)
    vertex_fan: np.ndarray  # (C,) outgoing corners per vertex, counter-clockwise
    boundary_loops: tuple  # of (L,) vertex-id arrays
    ptex_offsets: np.ndarray  # (F+1,)

    # ---- derived sizes and maps -------------------------------------------------
    @property
    def num_faces(self) -> int:
        return int(self.face_offsets.size - 1)

    @property
    def num_corners(self) -> int:
        return int(self.face_vertices.size)

    @property
    def num_edges(self) -> int:
        return int(self.edges.shape[0])

    @property
    def num_ptex(self) -> int:
        return int(self.ptex_offsets[-1])

    @_cached
    def face_sizes(self) -> np.ndarray:
        return np.diff(self.face_offsets)

    @_cached
    def edge_faces(self) -> np.ndarray:
        """(E, 2) faces on either side of every edge (second -1 on boundary)."""
        ec = self.edge_corners
        return np.where(ec >= 0, self.corner_face[np.maximum(ec, 0)], -1)

    @_cached
    def face_neighbor(self) -> np.ndarray:
        """(C,) the face across the edge of corner c, -1 on the boundary."""
        t = self.corner_twin
        return np.where(t >= 0, self.corner_face[np.maximum(t, 0)], -1)

    @_cached
    def face_neighbor_edge(self) -> np.ndarray:
        """(C,) index (0..n-1) of the shared edge inside the neighbouring face, -1 on boundary."""
        t = self.corner_twin
        return np.where(t >= 0, self.corner_index[np.maximum(t, 0)], -1)

    @_cached
    def unused_vertices(self) -> np.ndarray:
        return np.flatnonzero(self.vertex_kind == VertexKind.UNUSED)

    @_cached
    def ptex_face(self) -> np.ndarray:
        """(P,) the cage face of every ptex face."""
        return np.repeat(np.arange(self.num_faces), np.diff(self.ptex_offsets))

    @_cached
    def ptex_subface(self) -> np.ndarray:
        """(P,) the sub-face (corner) index within its face; 0 for quads."""
        return np.arange(self.num_ptex) - self.ptex_offsets[self.ptex_face]

    def ptex_id(self, face: int, subface: int = 0) -> np.ndarray:
        """Ptex id of sub-face ``subface`` of cage face ``face`` (Far::PtexIndices)."""
        return self.ptex_offsets[np.asarray(face)] + np.asarray(subface)

    def fan(self, vertex: int) -> np.ndarray:
        """Outgoing corners of ``vertex`` in counter-clockwise order."""
        return self.vertex_fan[self.vertex_fan_offsets[vertex]:self.vertex_fan_offsets[vertex + 1]]

    def summary(self) -> str:
        kinds = np.bincount(self.vertex_kind, minlength=5)
        return (f"{self.num_vertices} vertices ({kinds[3]} interior and {kinds[4]} boundary "
                f"extraordinary, {kinds[0]} unused), {self.num_faces} faces, {self.num_edges} edges, "
                f"{len(self.boundary_loops)} boundary loops, {self.num_ptex} ptex faces")


def analyse(cage: Cage, *, check_coordinates: bool = True) -> Topology:
    """Validate ``cage`` and analyse its connectivity.

    Raises CageError naming the offending ids for: non-finite coordinates,
    degenerate faces (a repeated vertex), repeated faces, edges with more than
    two faces, edges traversed twice in the same direction (badly oriented
    faces), and vertices whose faces form more than one fan (bow-ties).
    Unused vertices are allowed (``Topology.unused_vertices``).
    """
    if not isinstance(cage, Cage):
        raise CageError(f"expected a ccjax.Cage, got {type(cage).__name__}")
    V = cage.num_vertices
    fo = np.asarray(cage.face_offsets, dtype=np.int64)
    fv = np.asarray(cage.face_vertices, dtype=np.int64)
    F = fo.size - 1
    C = fv.size
    if F == 0:
        raise CageError("the cage has no faces")
    if check_coordinates:
        bad = ~np.all(np.isfinite(cage.vertices), axis=1)
        if bad.any():
            raise CageError(f"vertices {_ids(np.flatnonzero(bad))} have NaN or infinite coordinates")

    sizes = np.diff(fo)
    corner_face = np.repeat(np.arange(F, dtype=np.int64), sizes)
    corner_index = np.arange(C, dtype=np.int64) - fo[corner_face]
    corner_next = np.where(corner_index + 1 == sizes[corner_face], fo[corner_face], np.arange(C) + 1)
    corner_prev = np.where(corner_index == 0, fo[corner_face + 1] - 1, np.arange(C) - 1)

    src = fv
    dst = fv[corner_next]

    # Degenerate faces: a vertex repeated within a face (sort by (face, vertex)).
    fkey = np.sort(corner_face * V + fv)
    same = fkey[1:] == fkey[:-1]
    if same.any():
        faces = np.unique(fkey[1:][same] // V)
        raise CageError(f"degenerate faces {_ids(faces)}: a vertex appears more than once "
                        f"(face {faces[0]} = {fv[fo[faces[0]]:fo[faces[0] + 1]].tolist()})",
                        faces=faces[:10])
    sorted_face_vertices = fkey % V  # every face's vertices in increasing order
    rep = _repeated_faces(sorted_face_vertices, fo, fv)
    if rep is not None:
        raise CageError(f"repeated faces: faces {rep[0]} and {rep[1]} use the same vertices",
                        faces=rep)

    # Edges: key on the unordered pair.
    lo = np.minimum(src, dst)
    hi = np.maximum(src, dst)
    key = lo * V + hi
    order = np.argsort(key, kind="stable")  # equal keys keep corner order
    skey = key[order]
    head = np.concatenate([[True], skey[1:] != skey[:-1]])
    group = np.cumsum(head) - 1  # edge group of every sorted corner
    starts = np.flatnonzero(head)
    counts = np.diff(np.append(starts, C))
    if np.any(counts > 2):
        bad = np.flatnonzero(counts > 2)
        k = skey[starts[bad[0]]]
        faces = np.unique(corner_face[order[starts[bad[0]]:starts[bad[0]] + counts[bad[0]]]])
        raise CageError(f"non-manifold edges: {len(bad)} edges have more than two faces, e.g. edge "
                        f"({k // V}, {k % V}) is shared by faces {_ids(faces)}", faces=faces[:10])
    first = order[starts]  # first corner (in corner order) of every edge group
    # Number edges by first appearance in corner order.
    by_first = np.argsort(first)
    rank = np.empty(first.size, dtype=np.int64)
    rank[by_first] = np.arange(first.size)
    E = first.size
    corner_edge = np.empty(C, dtype=np.int64)
    corner_edge[order] = rank[group]
    edges = np.stack([src, dst], axis=1)[first[by_first]]
    has2 = np.zeros(E, dtype=bool)
    has2[rank] = counts == 2
    c0 = np.empty(E, dtype=np.int64)
    c0[rank] = first
    c1 = np.full(E, -1, dtype=np.int64)
    two = counts == 2
    c1[rank[two]] = order[starts[two] + 1]
    edge_corners = np.stack([c0, c1], axis=1)
    # Orientation: the two corners of an interior edge must run in opposite directions.
    pair = has2
    same_dir = pair.copy()
    same_dir[pair] = src[c0[pair]] == src[c1[pair]]
    if same_dir.any():
        e = np.flatnonzero(same_dir)
        fa = corner_face[c0[e]]
        fb = corner_face[c1[e]]
        raise CageError(
            f"badly oriented faces: {len(e)} edges are traversed twice in the same direction, e.g. "
            f"edge ({edges[e[0], 0]}, {edges[e[0], 1]}) by faces {fa[0]} and {fb[0]}; "
            f"faces must all be listed counter-clockwise (flip face {fb[0]}?)",
            faces=(fa[0], fb[0]))
    corner_twin = np.full(C, -1, dtype=np.int64)
    corner_twin[c0[pair]] = c1[pair]
    corner_twin[c1[pair]] = c0[pair]

    # Fans: outgoing corners of a vertex linked c -> twin(prev(c)).
    rot = corner_twin[corner_prev]
    has = rot >= 0
    graph = scipy.sparse.coo_matrix((np.ones(has.sum()), (np.flatnonzero(has), rot[has])),
                                    shape=(C, C)).tocsr()
    ncomp, comp = scipy.sparse.csgraph.connected_components(graph, directed=True, connection="weak")
    comp_vertex = np.empty(ncomp, dtype=np.int64)
    comp_vertex[comp] = src  # every fan component lies at one vertex
    comps_per_vertex = np.bincount(comp_vertex, minlength=V)
    if np.any(comps_per_vertex > 1):
        bad = np.flatnonzero(comps_per_vertex > 1)
        faces = np.unique(corner_face[src == bad[0]])
        raise CageError(f"non-manifold vertices {_ids(bad)}: their faces form more than one fan "
                        f"(a bow-tie), e.g. vertex {bad[0]} in faces {_ids(faces)}",
                        faces=faces[:10])

    # Valence and boundary flag.
    valence = np.bincount(edges.reshape(-1), minlength=V).astype(np.int64)
    bnd_edge = ~has2
    vertex_boundary = np.zeros(V, dtype=bool)
    vertex_boundary[edges[bnd_edge].reshape(-1)] = True
    used = np.bincount(fv, minlength=V) > 0
    kind = np.full(V, VertexKind.UNUSED, dtype=np.int8)
    kind[used & ~vertex_boundary] = np.where(valence[used & ~vertex_boundary] == 4,
                                             VertexKind.REGULAR_INTERIOR, VertexKind.INTERIOR_EV)
    kind[used & vertex_boundary] = np.where(valence[used & vertex_boundary] == 3,
                                            VertexKind.REGULAR_BOUNDARY, VertexKind.BOUNDARY_EV)

    # Ordered fans: rank every corner within its fan, starting from the corner whose own
    # half-edge is a boundary edge (boundary vertices) or from the smallest corner id.
    start = np.zeros(C, dtype=bool)
    is_bnd_start = corner_twin < 0  # own half-edge on the boundary
    start[is_bnd_start] = True
    interior_vertex = ~vertex_boundary
    first_corner = np.full(V, C, dtype=np.int64)
    np.minimum.at(first_corner, src, np.arange(C))
    sel = interior_vertex[src] & (np.arange(C) == first_corner[src])
    start[sel] = True
    pos = _chain_rank(rot, start)
    fan_counts = np.bincount(src, minlength=V)
    fan_offsets = np.concatenate([[0], np.cumsum(fan_counts)]).astype(np.int64)
    fan_order = np.empty(C, dtype=np.int64)
    fan_order[fan_offsets[src] + pos] = np.arange(C)

    # Boundary loops: follow boundary half-edges head to tail.
    bc = np.flatnonzero(corner_twin < 0)
    loops = []
    if bc.size:
        nxt_of_vertex = np.full(V, -1, dtype=np.int64)
        nxt_of_vertex[src[bc]] = bc  # a manifold vertex starts at most one boundary half-edge
        nb = nxt_of_vertex[dst[bc]]  # next boundary corner after each one
        pos_of = np.full(C, -1, dtype=np.int64)
        pos_of[bc] = np.arange(bc.size)
        succ = pos_of[nb]
        graph = scipy.sparse.coo_matrix((np.ones(bc.size), (np.arange(bc.size), succ)),
                                        shape=(bc.size, bc.size)).tocsr()
        nl, lab = scipy.sparse.csgraph.connected_components(graph, directed=True, connection="weak")
        # rank inside each loop: start from the smallest corner id in the loop
        lstart = np.zeros(bc.size, dtype=bool)
        firstpos = np.full(nl, bc.size, dtype=np.int64)
        np.minimum.at(firstpos, lab, np.arange(bc.size))
        lstart[firstpos] = True
        r = _chain_rank(succ, lstart)
        o = np.lexsort((r, lab))
        splits = np.cumsum(np.bincount(lab, minlength=nl))[:-1]
        loops = [src[bc[g]] for g in np.split(o, splits)]
        loops.sort(key=lambda lp: int(lp.min()))

    ptex_sizes = np.where(sizes == 4, 1, sizes)
    ptex_offsets = np.concatenate([[0], np.cumsum(ptex_sizes)]).astype(np.int64)

    return Topology(
        num_vertices=V, face_offsets=fo.copy(), face_vertices=fv.copy(), corner_face=corner_face,
        corner_index=corner_index, corner_next=corner_next, corner_prev=corner_prev,
        corner_twin=corner_twin, corner_edge=corner_edge, edges=edges, edge_corners=edge_corners,
        vertex_valence=valence, vertex_boundary=vertex_boundary, vertex_kind=kind,
        vertex_fan_offsets=fan_offsets, vertex_fan=fan_order.astype(np.int64),
        boundary_loops=tuple(loops), ptex_offsets=ptex_offsets)


def _repeated_faces(sorted_fv, fo, fv):
    """First pair of faces with the same vertex set, or None.

    ``sorted_fv`` holds every face's vertex ids in increasing order (same
    layout as ``fv``). Faces are hashed (int64, wrapping) and only hash
    collisions are compared exactly.
    """
    mixed = (sorted_fv.astype(np.uint64) + np.uint64(0x9E3779B97F4A7C15)) * np.uint64(0xBF58476D1CE4E5B9)
    mixed ^= mixed >> np.uint64(31)
    pos = (np.arange(sorted_fv.size) - np.repeat(fo[:-1], np.diff(fo))).astype(np.uint64)
    mixed *= pos * np.uint64(2) + np.uint64(0x94D049BB133111EB)
    h = np.add.reduceat(mixed, fo[:-1]) ^ np.diff(fo).astype(np.uint64)
    srt = np.argsort(h, kind="stable")
    dup = np.flatnonzero(h[srt][1:] == h[srt][:-1])
    for d in dup:
        f, g = int(srt[d]), int(srt[d + 1])
        if np.array_equal(sorted_fv[fo[f]:fo[f + 1]], sorted_fv[fo[g]:fo[g + 1]]):
            return min(f, g), max(f, g)
    return None


def _chain_rank(succ, start):
    """Position of every node along chains/cycles given successor links.

    succ[i] is the next node (-1 at a chain's end); ``start`` marks one node
    per chain or cycle (the head). Pointer doubling: O(n log n), vectorised.
    """
    n = succ.size
    # Work with predecessors: pred[j] = i if succ[i] == j, cut the link into a start node.
    pred = np.full(n, -1, dtype=np.int64)
    ok = succ >= 0
    pred[succ[ok]] = np.flatnonzero(ok)
    pred[start] = -1
    rank = np.where(pred >= 0, 1, 0).astype(np.int64)
    ptr = pred.copy()
    while np.any(ptr >= 0):
        has = ptr >= 0
        rank[has] += rank[ptr[has]]
        nxt = np.full(n, -1, dtype=np.int64)
        nxt[has] = ptr[ptr[has]]
        ptr = nxt
    return rank


def ev_corners(topology) -> np.ndarray:
    """(P, 4) bool: is the ptex corner (0,0), (1,0), (1,1), (0,1) an extraordinary vertex?"""
    topo = topology
    P = topo.num_ptex
    out = np.zeros((P, 4), bool)
    kind = np.asarray(topo.vertex_kind)
    ev = (kind == VertexKind.INTERIOR_EV) | (kind == VertexKind.BOUNDARY_EV)
    fo = np.asarray(topo.face_offsets)
    fv = np.asarray(topo.face_vertices)
    sizes = np.asarray(topo.face_sizes)
    pf = np.asarray(topo.ptex_face)
    ps = np.asarray(topo.ptex_subface)
    quad = sizes[pf] == 4
    base = fo[pf]
    for k in range(4):
        c = np.where(quad, base + k, base + ps)
        out[:, k] = np.where(quad, ev[fv[c]], ev[fv[c]] if k == 0 else (k == 2))
    return out
