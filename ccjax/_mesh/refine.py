"""Exact Catmull-Clark refinement as a sparse linear map (edge-only boundary rule; a
tagged cage -- creases, corners, holes, boundary rules -- with OpenSubdiv's Sdc rules,
``ccjax._mesh.sharp``).

Order of the refined cage (one level), the contract users bake and texture against:

* new vertices: face points ``[0, F)`` in face order, then edge points
  ``[F, F + E)`` in edge-id order (``Topology.edges``: numbered by first
  appearance walking the faces in order and each face's edges j -> j+1), then
  vertex points ``[F + E, F + E + V)`` in vertex order (an unused vertex keeps
  its position);
* child faces: face f of degree n gives n quads, child j of face f has id
  ``face_offsets[f] + j`` (= the id of the parent corner) and vertices
  ``(vertex point of corner j, edge point of edge j -> j+1, face point of f,
  edge point of edge j-1 -> j)``. Ptex sub-face j of an n-gon is therefore child
  j with the same (u, v); a quad's child j is the quadrant at its corner j.

Rules: face point = centroid; interior edge point = (a + b + fa + fb) / 4;
boundary edge point = (a + b) / 2; interior vertex of valence n =
(Q + 2 R + (n - 3) v) / n (Q mean of the adjacent face points, R mean of the
incident edge midpoints); boundary vertex = (prev + 6 v + next) / 8 along its
boundary, corners of valence 2 included (nothing pinned): OpenSubdiv's
``VTX_BOUNDARY_EDGE_ONLY`` without creases.
"""

import dataclasses

import numpy as np
import scipy.sparse
from numpy.typing import ArrayLike

from . import sharp as _sharp
from .cage import Cage, CageError
from .checks import check_memory
from .topology import Topology, VertexKind, analyse

#: Peak memory per face of a refined cage (matrix, topology and `ccjax refine`'s OBJ text
#: included; measured about 1.8 KB on spot refined 6 times).
_BYTES_PER_REFINED_FACE = 2048

def _face_corner_pairs(topo: Topology):
    """For every corner c, every corner w of the same face: arrays (c, w), sum n^2 entries."""
    n = topo.face_sizes[topo.corner_face]
    c = np.repeat(np.arange(topo.num_corners), n)
    start = np.repeat(topo.face_offsets[topo.corner_face], n)
    within = np.arange(c.size) - np.repeat(np.cumsum(n) - n, n)
    return c, start + within


def subdivision_matrix(topo: Topology) -> scipy.sparse.csr_matrix:
    """The (F + E + V, V) sparse matrix of one Catmull-Clark step, in the module's order."""
    F, E, V = topo.num_faces, topo.num_edges, topo.num_vertices
    fv = topo.face_vertices
    size = topo.face_sizes.astype(np.float64)
    cf = topo.corner_face
    rows, cols, vals = [], [], []

    # Face points.
    rows.append(cf)
    cols.append(fv)
    vals.append(1.0 / size[cf])

    # Edge points.
    interior = topo.edge_corners[:, 1] >= 0
    a, b = topo.edges[:, 0], topo.edges[:, 1]
    w_ab = np.where(interior, 0.25, 0.5)
    rows += [F + np.arange(E), F + np.arange(E)]
    cols += [a, b]
    vals += [w_ab, w_ab]
    cpair, wpair = _face_corner_pairs(topo)
    # every corner c's edge, if interior, receives its face's points with weight 1/(4 n)
    e_of_c = topo.corner_edge[cpair]
    keep = interior[e_of_c]
    rows.append(F + e_of_c[keep])
    cols.append(fv[wpair[keep]])
    vals.append(0.25 / size[cf[cpair[keep]]])

    # Vertex points.
    val = topo.vertex_valence.astype(np.float64)
    bnd = topo.vertex_boundary
    used = topo.vertex_kind != VertexKind.UNUSED
    inner = used & ~bnd
    vp = F + E
    vids = np.arange(V)
    w_self = np.where(inner, (val - 2.0) / np.maximum(val, 1.0), np.where(bnd, 0.75, 1.0))
    rows.append(vp + vids)
    cols.append(vids)
    vals.append(w_self)
    # interior: edge neighbours 1/n^2 (one outgoing corner per edge at an interior vertex)
    src = fv
    dst = fv[topo.corner_next]
    sel = inner[src]
    rows.append(vp + src[sel])
    cols.append(dst[sel])
    vals.append(1.0 / val[src[sel]] ** 2)
    # interior: points of every incident face, 1/(n^2 |f|)
    vc = src[cpair]
    sel = inner[vc]
    rows.append(vp + vc[sel])
    cols.append(fv[wpair[sel]])
    vals.append(1.0 / (val[vc[sel]] ** 2 * size[cf[cpair[sel]]]))
    # boundary: (prev + 6 v + next) / 8 along the boundary
    bc = np.flatnonzero(topo.corner_twin < 0)  # boundary half-edges src -> dst
    rows += [vp + src[bc], vp + dst[bc]]
    cols += [dst[bc], src[bc]]
    vals += [np.full(bc.size, 0.125), np.full(bc.size, 0.125)]

    m = scipy.sparse.coo_matrix(
        (np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))),
        shape=(F + E + V, V)).tocsr()
    m.sum_duplicates()
    return m


def _child_faces(topo: Topology) -> np.ndarray:
    """(C, 4) vertex ids of the child quads, child id = parent corner id."""
    F, E = topo.num_faces, topo.num_edges
    fv = topo.face_vertices
    return np.stack([F + E + fv, F + topo.corner_edge, topo.corner_face,
                     F + topo.corner_edge[topo.corner_prev]], axis=1).astype(np.int64)


def _child_uvs(cage: Cage, topo: Topology):
    """Face-varying UVs of the children (bilinear rule), deduplicated; the children of a face
    without UVs (face_uvs -1) have none either."""
    has = cage.face_uvs >= 0  # per corner (a face has UVs on every corner or on none)
    uv = cage.uvs[np.maximum(cage.face_uvs, 0)]  # (C, 2) per corner
    size = topo.face_sizes.astype(np.float64)
    centre = np.zeros((topo.num_faces, 2))
    np.add.at(centre, topo.corner_face, uv)
    centre /= size[:, None]
    nxt = uv[topo.corner_next]
    prv = uv[topo.corner_prev]
    child = np.stack([uv, 0.5 * (uv + nxt), centre[topo.corner_face], 0.5 * (prv + uv)], axis=1)
    flat = child[has].reshape(-1, 2)
    uniq, inv = np.unique(flat, axis=0, return_inverse=True)
    out = np.full((child.shape[0], 4), -1, np.int64)
    out[has] = inv.reshape(-1, 4)
    return uniq, out.reshape(-1)


@dataclasses.dataclass(frozen=True, eq=False)
class Refinement:
    """The result of ``refine``: the refined cage and the linear map that made it.

    Attributes:
        cage: the refined Cage (all quads).
        matrix: scipy.sparse.csr_matrix (V_fine, V_coarse), fine vertices = matrix @ coarse.
        levels: number of Catmull-Clark steps applied.
        coarse: the input cage; topologies: the Topology of every level's input.
    """

    cage: Cage
    matrix: scipy.sparse.csr_matrix
    levels: int
    coarse: Cage
    topologies: tuple

    def map_ptex(self, ptex_face: ArrayLike, u: ArrayLike,
                 v: ArrayLike) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Map coarse (ptex face, u, v) to the refined cage.

        Returns ``(fine_face, fu, fv, rotation, scale)`` (NumPy arrays): the fine
        face (a quad, so its ptex id is its face id) that holds the point, the
        local coordinates there, and the frame change: d(fu, fv)/d(u, v) =
        ``scale * rotation_matrix(rotation)``. Derivatives map back by the chain
        rule: dP/d(u, v) = dP/d(fu, fv) @ (scale * rotation_matrix(rotation)).
        """
        p = np.asarray(ptex_face, dtype=np.int64)
        u = np.asarray(u, dtype=np.float64)
        v = np.asarray(v, dtype=np.float64)
        rot = np.zeros(p.shape, dtype=np.int64)
        scale = np.ones(p.shape, dtype=np.float64)
        for topo in self.topologies:
            if np.any((p < 0) | (p >= topo.num_ptex)):
                raise CageError(f"ptex face ids must be in 0..{topo.num_ptex - 1}")
            face = topo.ptex_face[p]
            sub = topo.ptex_subface[p]
            quad = topo.face_sizes[face] == 4
            hu = u >= 0.5
            hv = v >= 0.5
            j = np.where(hv, np.where(hu, 2, 3), np.where(hu, 1, 0))
            # quadrant child j of a quad: fine = 2 * Rot(j) (u, v) + offset
            a = np.choose(j, [2 * u, 2 * v, 2 - 2 * u, 2 - 2 * v])
            b = np.choose(j, [2 * v, 2 - 2 * u, 2 - 2 * v, 2 * u])
            corner = topo.face_offsets[face] + np.where(quad, j, sub)
            u = np.where(quad, a, u)
            v = np.where(quad, b, v)
            rot = np.where(quad, rot + j, rot) % 4
            scale = np.where(quad, 2 * scale, scale)
            p = corner  # child id = corner id; the refined cage is all quads (ptex = face)
        return p, u, v, rot, scale


def refine(cage: Cage, levels: int = 1) -> Refinement:
    """Refine ``cage`` by ``levels`` exact Catmull-Clark steps.

    Returns a Refinement with the refined cage, the sparse matrix R with
    ``refined.vertices == R @ cage.vertices`` and ``map_ptex``. Face-varying UVs,
    if present, are refined bilinearly (centroids and midpoints) alongside.

    A cage with tags (``cage.tags``: creases, corners, holes, boundary rule) is refined
    with OpenSubdiv's Sdc rules, uniform crease method (``ccjax._mesh.sharp``): crease / corner /
    dart vertex rules, semi-sharp sharpness falling by 1 per level with the fractional
    blend, sharp edge points at midpoints, ``edge_and_corner`` pinning boundary vertices of
    one face. The refined cage carries the child tags (decremented sharpness, holes as the
    children of holes, the faces ``none`` removes marked as holes, the same rules), so
    refining it again continues the same surface. Every face is refined, holes included
    (their vertices shape their neighbours). The Chaikin crease method (``crease_method=
    'chaikin'``) changes only how edge sharpness falls (``_mesh.sharp``).
    Without tags the rules are the edge-only ones above, unchanged.
    """
    if not isinstance(levels, (int, np.integer)) or levels < 0:
        raise CageError(f"levels must be a non-negative integer, got {levels!r}")
    if levels:
        faces = int(np.asarray(cage.face_offsets)[-1]) * 4 ** (int(levels) - 1)
        check_memory(faces, _BYTES_PER_REFINED_FACE, f"faces ({levels} levels of {cage!r})",
                     hint="ask for fewer levels")
    tagged = not cage.tags.empty
    current = cage
    total = scipy.sparse.identity(cage.num_vertices, format="csr")
    topos = []
    for _ in range(levels):
        topo = analyse(current)
        m = subdivision_matrix(topo)
        kw = {}
        if tagged:
            sharp = _sharp.level_sharpness(current, topo)
            m = _sharp.sharp_subdivision_matrix(topo, m, sharp, current.tags.boundary,
                                                current.tags.crease_method)
            kw["tags"] = _sharp.child_tags(current, topo, sharp)
        faces = _child_faces(topo)
        verts = m @ np.asarray(current.vertices, dtype=np.float64)
        if current.uvs is not None:
            kw["uvs"], kw["face_uvs"] = _child_uvs(current, topo)
        current = Cage.from_flat(verts.astype(current.vertices.dtype), faces.reshape(-1),
                                 np.arange(0, faces.size + 1, 4), **kw)
        total = (m @ total).tocsr()
        topos.append(topo)
    return Refinement(cage=current, matrix=total, levels=levels, coarse=cage,
                      topologies=tuple(topos))
