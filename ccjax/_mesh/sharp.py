"""Sharp features on the host: OpenSubdiv 3.x ``Sdc`` semantics of creases, corners, holes and
boundary rules for Catmull-Clark with the uniform crease method (issue 16).

What one refinement level does (``ccjax.refine`` with a tagged cage):

* Sharpness of every edge and vertex at the level: the crease / corner tags; every boundary
  edge is infinitely sharp (10); with ``edge_and_corner`` a boundary vertex with one face
  (and two edges) is an infinitely sharp vertex. With ``none`` the faces at a boundary
  vertex with a boundary edge that is not infinitely sharp (by its tag) become holes, once,
  at the level the rule is applied to (then they are inherited as holes).
* Vertex rule from the sharpness: a sharp vertex (> 0) or 3 or more sharp edges (> 0):
  corner; 2: crease; 1: dart; 0: smooth.
* Face points: centroids. Edge points: s <= 0 the smooth rule, s >= 1 the midpoint,
  0 < s < 1 ``s * midpoint + (1 - s) * smooth``; with the Chaikin method the midpoint
  where both halves stay sharp, else that blend with s itself as the weight (as
  OpenSubdiv's ``ComputeEdgeVertexMask``: s may exceed 1 there).
* Vertex points: the rule of the vertex (parent rule) gives the mask (dart and smooth: the
  smooth mask; crease: ``(a + 6 v + b) / 8`` with a, b the far ends of its two sharp edges;
  corner: v). When the rule of its child (from the decremented sharpness) differs, the
  mask is ``w * parent mask + (1 - w) * child mask`` with w the mean of the sharpness
  values in (0, 1] at the vertex (its own and its incident edges': those that become
  smooth in this step), clamped to 1 -- OpenSubdiv's transitional weight.
* Child sharpness (uniform method): s > 1 and s < 10 become s - 1; s >= 10 becomes 10
  (infinite); s <= 1 becomes 0 (smooth). Both halves of a sharp edge carry it; the child of
  a corner vertex carries it; edges inside faces and new vertices are smooth. Children of
  holes are holes. Chaikin method (``t creasemethod chaikin``, edges only; vertices stay
  uniform): the half of a semi-sharp edge e at its end v takes 0.75 s_e + 0.25 (the mean of
  the other semi-sharp edges at v), when there are any, less 1 (0 if that is <= 0), so the
  two halves of an edge can differ; the vertex rules' child side and the transitional
  weight (the sharpness values that become smooth) use the halves at the vertex.

Everything is linear in the control points: one sparse matrix per level.

Precision: ccjax keeps sharpness in float64; OpenSubdiv stores it as float32 (``0.9``
becomes 0.89999998), which moves its refined points by ~1e-10 of the bounding box for such
values. With the sharpness rounded to float32 first the two agree to ~1e-15
(``tests/test_sharp_refine.py``).
"""

import dataclasses

import numpy as np
import scipy.sparse

from .cage import INFINITE_SHARPNESS, Cage, CageError, Tags
from .topology import Topology, VertexKind, analyse

SMOOTH, DART, CREASE, CORNER = 0, 1, 2, 3


def decrement(s):
    """Child sharpness, uniform crease method (``Sdc::Crease::SubdivideUniformSharpness``)."""
    s = np.asarray(s, dtype=np.float64)
    return np.where(s >= INFINITE_SHARPNESS, INFINITE_SHARPNESS, np.where(s > 1.0, s - 1.0, 0.0))


def child_edge_sharpness(topo: Topology, edge, method: str = "uniform",
                         around=None) -> np.ndarray:
    """(E, 2) the child sharpness of every edge's half at its end 0 and at its end 1
    (``Sdc::Crease::SubdivideEdgeSharpnessAtVertex``; see the module docstring). ``around``:
    the sharpness the Chaikin mean is taken over (default ``edge``)."""
    edge = np.asarray(edge, dtype=np.float64)
    if method == "uniform":
        c = decrement(edge)
        return np.stack([c, c], axis=1)
    nb = edge if around is None else np.asarray(around, dtype=np.float64)
    semi_nb = (nb > 0) & (nb < INFINITE_SHARPNESS)
    semi = (edge > 0) & (edge < INFINITE_SHARPNESS)
    ends = topo.edges
    count = np.zeros(topo.num_vertices)
    total = np.zeros(topo.num_vertices)
    for k in (0, 1):
        np.add.at(count, ends[semi_nb, k], 1.0)
        np.add.at(total, ends[semi_nb, k], nb[semi_nb])
    out = np.empty((edge.size, 2))
    own = np.where(semi_nb, nb, 0.0)  # this edge's own share of the sums
    for k in (0, 1):
        c = count[ends[:, k]] - semi_nb
        t = total[ends[:, k]] - own
        others = t / np.maximum(c, 1.0)
        s = np.where(semi & (c > 0), 0.75 * edge + 0.25 * others, edge) - 1.0
        out[:, k] = np.where(edge >= INFINITE_SHARPNESS, INFINITE_SHARPNESS,
                             np.where(semi & (s > 0), s, 0.0))
    return out


def edge_keys(edges, num_vertices):
    e = np.asarray(edges, np.int64).reshape(-1, 2)
    return np.minimum(e[:, 0], e[:, 1]) * np.int64(num_vertices) + np.maximum(e[:, 0], e[:, 1])


@dataclasses.dataclass(frozen=True, eq=False)
class LevelSharpness:
    """The sharpness of one level's components (tags only: boundary rules not applied).

    edge: (E,) per ``Topology.edges`` id; vertex: (V,); hole: (F,) bool, the faces that are
    holes by tag (``rule_holes`` adds those of the ``none`` boundary rule).
    """

    edge: np.ndarray
    vertex: np.ndarray
    hole: np.ndarray


def level_sharpness(cage: Cage, topo: Topology) -> LevelSharpness:
    tags = cage.tags
    edge = np.zeros(topo.num_edges)
    if len(tags.creases):
        keys = edge_keys(topo.edges, topo.num_vertices)
        order = np.argsort(keys)
        pos = order[np.searchsorted(keys[order], edge_keys(tags.creases, topo.num_vertices))]
        edge[pos] = tags.crease_sharpness
    vertex = np.zeros(topo.num_vertices)
    vertex[tags.corners] = tags.corner_sharpness
    hole = np.zeros(topo.num_faces, bool)
    hole[tags.holes] = True
    return LevelSharpness(edge, vertex, hole)


def _vertex_faces_count(topo: Topology) -> np.ndarray:
    return np.bincount(topo.face_vertices, minlength=topo.num_vertices)


def rule_holes(topo: Topology, sharp: LevelSharpness, boundary: str) -> np.ndarray:
    """(F,) bool: the faces the ``none`` boundary rule removes (OpenSubdiv: the faces of every
    boundary vertex with a boundary edge whose tag is not infinitely sharp); none otherwise."""
    out = np.zeros(topo.num_faces, bool)
    if boundary != "none":
        return out
    soft = (topo.edge_corners[:, 1] < 0) & (sharp.edge < INFINITE_SHARPNESS)
    bad_vertex = np.zeros(topo.num_vertices, bool)
    bad_vertex[topo.edges[soft].reshape(-1)] = True
    out[np.unique(topo.corner_face[bad_vertex[topo.face_vertices]])] = True
    return out


def rule_corners(topo: Topology, boundary: str) -> np.ndarray:
    """(V,) bool: the vertices ``edge_and_corner`` makes infinitely sharp (one face, two
    edges)."""
    if boundary != "edge_and_corner":
        return np.zeros(topo.num_vertices, bool)
    return (_vertex_faces_count(topo) == 1) & (topo.vertex_valence == 2)


def _effective(topo, sharp, boundary):
    """Edge and vertex sharpness with the boundary rules applied (what the rules see)."""
    edge = np.where(topo.edge_corners[:, 1] < 0, INFINITE_SHARPNESS, sharp.edge)
    vertex = np.where(rule_corners(topo, boundary), INFINITE_SHARPNESS, sharp.vertex)
    return edge, vertex


def _rules(topo, edge, vertex):
    """(V,) rule per vertex, (V,) number of sharp edges; ``edge`` (E,) or (E, 2), the
    sharpness seen from each end."""
    edge = np.asarray(edge)
    if edge.ndim == 1:
        edge = np.stack([edge, edge], axis=1)
    count = np.zeros(topo.num_vertices, np.int64)
    for k in (0, 1):
        count += np.bincount(topo.edges[edge[:, k] > 0, k], minlength=topo.num_vertices)
    rule = np.minimum(count, 3)
    rule = np.where(vertex > 0, CORNER, rule)
    return rule, count


def sharp_subdivision_matrix(topo: Topology, smooth: scipy.sparse.csr_matrix,
                             sharp: LevelSharpness, boundary: str,
                             method: str = "uniform") -> scipy.sparse.csr_matrix:
    """One Catmull-Clark step with Sdc's sharp rules, in ``_mesh.refine``'s vertex order (face
    points, edge points, vertex points), from the edge-only matrix ``smooth`` of ``topo``;
    ``method`` the crease method ('uniform' or 'chaikin')."""
    F, E, V = topo.num_faces, topo.num_edges, topo.num_vertices
    edge, vertex = _effective(topo, sharp, boundary)
    child_edge, child_vertex = child_edge_sharpness(topo, edge, method), decrement(vertex)
    scale = np.ones(F + E + V)
    rows, cols, vals = [], [], []

    # Edge points of sharp interior edges (boundary rows are midpoints already).
    interior = topo.edge_corners[:, 1] >= 0
    sel = np.flatnonzero(interior & (edge > 0))
    # the midpoint where the child stays sharp (uniform: s >= 1; Chaikin: both halves > 0),
    # else the blend with weight s (OpenSubdiv's, unclamped: Chaikin halves can fall to 0
    # from s > 1)
    stays = (child_edge[sel] > 0).all(axis=1) if method != "uniform" else edge[sel] >= 1.0
    w = np.where(stays, 1.0, edge[sel])
    scale[F + sel] = 1.0 - w
    for end in (0, 1):
        rows.append(F + sel)
        cols.append(topo.edges[sel, end])
        vals.append(0.5 * w)

    # Vertex points.
    p_rule, _ = _rules(topo, edge, vertex)
    c_rule, _ = _rules(topo, child_edge, child_vertex)
    p_rule = np.where(p_rule == DART, SMOOTH, p_rule)  # a dart takes the smooth mask
    c_rule = np.where(c_rule == DART, SMOOTH, c_rule)
    special = np.flatnonzero((p_rule != SMOOTH) & (topo.vertex_kind != VertexKind.UNUSED))
    if special.size:
        # transitional weight: mean of the sharpness values that become smooth, clamped to 1
        trans_sum = np.where((vertex > 0) & (vertex <= 1), vertex, 0.0)
        trans_cnt = ((vertex > 0) & (vertex <= 1)).astype(np.float64)
        for end in (0, 1):  # the edges whose half at this end becomes smooth
            fading = np.flatnonzero((edge > 0) & (child_edge[:, end] <= 0))
            np.add.at(trans_sum, topo.edges[fading, end], edge[fading])
            np.add.at(trans_cnt, topo.edges[fading, end], 1.0)
        blend = c_rule != p_rule
        pw = np.where(blend, np.minimum(trans_sum / np.maximum(trans_cnt, 1.0), 1.0), 1.0)
        if np.any(blend[special] & (trans_cnt[special] == 0)):  # cannot happen (rules only fall)
            raise CageError("internal error: a vertex rule changes with no sharpness fading")
        vp = F + E
        # parent mask (crease or corner) with weight pw, child mask with 1 - pw
        parent_edge = np.stack([edge, edge], axis=1)
        for rule_of, weight, sharp_edges in ((p_rule, pw, parent_edge),
                                             (c_rule, 1.0 - pw, child_edge)):
            r = rule_of[special]
            crease_v = special[r == CREASE]
            corner_v = special[r == CORNER]
            rows += [vp + crease_v, vp + corner_v]
            cols += [crease_v, corner_v]
            vals += [0.75 * weight[crease_v], weight[corner_v]]
            is_crease = np.zeros(V, bool)
            is_crease[crease_v] = True
            for end in (0, 1):  # the edges sharp as seen from this end
                sharp_e = np.flatnonzero(sharp_edges[:, end] > 0)
                v = topo.edges[sharp_e, end]
                far = topo.edges[sharp_e, 1 - end]
                keep = is_crease[v]
                rows.append(vp + v[keep])
                cols.append(far[keep])
                vals.append(0.125 * weight[v[keep]])
        # the smooth part stays only where the child rule is smooth (interior vertices)
        scale[vp + special] = np.where(c_rule[special] == SMOOTH, 1.0 - pw[special], 0.0)

    m = scipy.sparse.diags(scale) @ smooth
    if rows:
        add = scipy.sparse.coo_matrix(
            (np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))),
            shape=m.shape).tocsr()
        m = m + add
    m = m.tocsr()
    m.eliminate_zeros()
    m.sum_duplicates()
    return m


def child_tags(cage: Cage, topo: Topology, sharp: LevelSharpness) -> Tags:
    """The tags of the refined cage (``_mesh.refine``'s child numbering)."""
    F, E = topo.num_faces, topo.num_edges
    tags = cage.tags
    # creases: the halves of the tagged edges whose sharpness stays > 0 (Chaikin: each
    # half its own, from its end vertex's neighbourhood)
    cs = child_edge_sharpness(topo, sharp.edge, tags.crease_method,
                              around=_effective(topo, sharp, tags.boundary)[0])
    k0, k1 = np.flatnonzero(cs[:, 0] > 0), np.flatnonzero(cs[:, 1] > 0)
    creases = np.concatenate([np.stack([F + E + topo.edges[k0, 0], F + k0], 1),
                              np.stack([F + k1, F + E + topo.edges[k1, 1]], 1)])
    crease_s = np.concatenate([cs[k0, 0], cs[k1, 1]])
    vs = decrement(sharp.vertex)
    vkeep = np.flatnonzero(vs > 0)
    hole = sharp.hole | rule_holes(topo, sharp, tags.boundary)
    holes = np.concatenate([np.arange(topo.face_offsets[f], topo.face_offsets[f + 1])
                            for f in np.flatnonzero(hole)] or [np.zeros(0, np.int64)])
    return Tags(creases=creases, crease_sharpness=crease_s, corners=F + E + vkeep,
                corner_sharpness=vs[vkeep], holes=holes, boundary=tags.boundary,
                crease_method=tags.crease_method, fvar_boundary=tags.fvar_boundary,
                fvar_propagate_corners=tags.fvar_propagate_corners)


def semi_sharp(cage: Cage, topo: Topology):
    """``(edges (E,) bool, vertices (V,) bool)``: the semi-sharp tags that change the limit
    surface (sharpness in (0, 10) on an interior edge or a used vertex) and the largest such
    sharpness (0 when none)."""
    sharp = level_sharpness(cage, topo)
    semi = lambda x: (x > 0) & (x < INFINITE_SHARPNESS)  # noqa: E731
    e = (topo.edge_corners[:, 1] >= 0) & semi(sharp.edge)
    v = semi(sharp.vertex) & (topo.vertex_kind != VertexKind.UNUSED)
    top = float(max(sharp.edge[e].max(initial=0.0), sharp.vertex[v].max(initial=0.0)))
    return e, v, top


def has_semi_sharp(cage: Cage, topo: Topology) -> bool:
    e, v, _ = semi_sharp(cage, topo)
    return bool(e.any() or v.any())


def semi_vertices(cage: Cage, topo: Topology) -> np.ndarray:
    """(V,) bool: the vertices whose rule, or the edge points of whose edges, the semi-sharp
    tags change: the faces at them are not smooth patches at this level (``_eval.plan``)."""
    e, v, _ = semi_sharp(cage, topo)
    out = v.copy()
    out[topo.edges[e].reshape(-1)] = True
    return out


def sub_cage(cage: Cage, topo: Topology, keep, verts, local, offsets):
    """The faces ``keep`` of a tagged cage as a cage of their own (vertex ``verts[i]`` becomes
    i; ``local``, ``offsets`` its faces), with the creases and corners among them, the same
    rules and no holes (holes change no rule), and its topology."""
    sub = Cage.from_flat(np.zeros((verts.size, 3)), local, offsets)
    st = analyse(sub, check_coordinates=False)
    tags = cage.tags
    cr = tags.creases
    inside = np.isin(cr, verts).all(axis=1) & (tags.crease_sharpness > 0)
    cr_l = np.searchsorted(verts, cr[inside])
    have = np.isin(edge_keys(cr_l, verts.size), edge_keys(st.edges, verts.size))
    co = tags.corners
    cin = np.isin(co, verts) & (tags.corner_sharpness > 0)
    sub = sub.with_tags(creases=cr_l[have], crease_sharpness=tags.crease_sharpness[inside][have],
                        corners=np.searchsorted(verts, co[cin]),
                        corner_sharpness=tags.corner_sharpness[cin],
                        holes=np.zeros(0, np.int64), boundary=tags.boundary,
                        crease_method=tags.crease_method)
    return sub, st


def cut_sharp(cage: Cage, topo: Topology):
    """The cage cut open along its infinitely sharp interior edges: ``(cut cage, src,
    pinned, dart)`` with ``src`` (Vc,) the cage vertex of every cut vertex, ``pinned`` (Vc,)
    the cut vertices that are sharp corners and ``dart`` (Vc,) int the darts' valence (0
    elsewhere); None when the cage has no infinitely sharp edge or vertex.

    Each side of an infinitely sharp edge subdivides on its own, exactly like an edge-only
    boundary (a crease vertex, two sharp edges: (a + 6 v + b) / 8 along the crease, the
    boundary rule of each side), so the limit surface is that of the cut cage with the
    control points shared. Corners (three or more sharp edges counting boundary edges, an
    infinitely sharp vertex, or edge_and_corner's vertices of one face) keep their position
    (pinned) in every sector. A dart (one sharp edge ending inside the surface) is not cut:
    its one cut vertex has its whole fan, open at the sharp edge (whose far end is cut),
    and keeps the smooth rule of its uncut ring (the plan overrides the boundary rule the cut
    topology would give it). Refused (CageError): a sharp edge with darts at both ends, which
    the cut cannot open (one level of ``ccjax.refine`` splits it at its midpoint)."""
    tags = cage.tags
    sharp = level_sharpness(cage, topo)
    interior = topo.edge_corners[:, 1] >= 0
    inf_e = interior & (sharp.edge >= INFINITE_SHARPNESS)
    used = topo.vertex_kind != VertexKind.UNUSED
    inf_v = (sharp.vertex >= INFINITE_SHARPNESS) & used
    if not inf_e.any() and not inf_v.any():
        return None
    V = topo.num_vertices
    both = double_dart_edges(cage, topo)
    if both.any():
        e = np.flatnonzero(both)
        a, b = topo.edges[e[0]]
        raise CageError(f"edge ({min(a, b)}, {max(a, b)}) is an infinitely sharp edge with darts "
                        f"at both ends ({e.size} such edges), which ccjax.Surface does not "
                        f"evaluate as it is; after one level of ccjax.refine its midpoint is a "
                        f"crease vertex, so Surface(ccjax.refine(cage, 1).cage) is exact "
                        f"(Refinement.map_ptex maps the queries)")
    k = np.bincount(topo.edges[inf_e].reshape(-1), minlength=V)
    bnd = topo.vertex_boundary
    dart = (k == 1) & ~bnd & ~inf_v
    corner = (k + np.where(bnd, 2, 0) >= 3) | inf_v | rule_corners(topo, tags.boundary)
    ce = topo.corner_edge
    prev = topo.corner_prev
    new_id = np.empty(topo.face_vertices.size, np.int64)
    src, pinned, darts = [], [], []
    for v in range(V):
        fan = topo.fan(v)
        if fan.size == 0:
            src.append(v)
            pinned.append(False)
            darts.append(0)
            continue
        if k[v] == 0:
            sectors = [fan]
        else:
            # the spoke between fan corners i and i + 1 is corner i's incoming edge
            cut_after = inf_e[ce[prev[fan]]]
            if not bnd[v]:
                start = int(np.flatnonzero(cut_after)[0]) + 1
                fan, cut_after = np.roll(fan, -start), np.roll(cut_after, -start)
            ends = np.flatnonzero(cut_after[:-1]) + 1
            sectors = np.split(fan, ends)
        for sec in sectors:
            new_id[sec] = len(src)
            src.append(v)
            pinned.append(bool(corner[v]))
            darts.append(int(fan.size) if dart[v] else 0)
    cut = Cage.from_flat(np.asarray(cage.vertices)[src], new_id, cage.face_offsets)
    return cut, np.array(src, np.int64), np.array(pinned, bool), np.array(darts, np.int64)


def double_dart_edges(cage: Cage, topo: Topology) -> np.ndarray:
    """(E,) bool: the infinitely sharp interior edges with darts at both ends (an isolated
    sharp edge), which ``cut_sharp`` cannot open; one level of refinement splits them."""
    sharp = level_sharpness(cage, topo)
    inf_e = (topo.edge_corners[:, 1] >= 0) & (sharp.edge >= INFINITE_SHARPNESS)
    inf_v = (sharp.vertex >= INFINITE_SHARPNESS) & (topo.vertex_kind != VertexKind.UNUSED)
    k = np.bincount(topo.edges[inf_e].reshape(-1), minlength=topo.num_vertices)
    dart = (k == 1) & ~topo.vertex_boundary & ~inf_v
    return inf_e & dart[topo.edges[:, 0]] & dart[topo.edges[:, 1]]


def surface_holes(cage: Cage, topo: Topology) -> np.ndarray:
    """(F,) bool: the faces that are not part of the limit surface: the cage's holes and
    the faces the ``none`` boundary rule removes. Neither changes the rest of the surface
    (OpenSubdiv refines and weighs every face alike, holes included), so ``Surface``
    evaluates the other faces as without them and refuses queries on these."""
    out = np.zeros(topo.num_faces, bool)
    tags = cage.tags
    if tags.empty:
        return out
    out[tags.holes] = True
    return out | rule_holes(topo, level_sharpness(cage, topo), tags.boundary)
