"""Tessellation of the exact limit surface into a ``trimesh.Trimesh``.

``tessellate(surface, rate)`` samples every quad ptex face on a (rate + 1)^2 grid
(u, v) = (i / rate, j / rate) and every sub-face of an n-gon (n != 4) on a
(rate / 2 + 1)^2 grid (a sub-face spans half of each of its cage edges), so every
cage edge is cut into ``rate`` segments from both sides; ``rate`` must be even when
the cage has non-quad faces. Grid points are identified *topologically*, not by
position: a cage vertex, a point k / rate along a cage edge, a point on the edge
between two sub-faces of an n-gon and the n-gon's centre each become one mesh
vertex, evaluated once. So seams have no cracks and a closed cage gives a
watertight mesh. Each grid cell becomes two triangles (diagonal (i, j)-(i+1, j+1)),
oriented like du x dv (outwards for a cage listed counter-clockwise seen from
outside).

Vertex order: the unique grid points in the order of their first appearance
walking the ptex faces, i, then j. ``vertex_normals`` are the exact limit normals
(at extraordinary vertices the limit normal along the diagonal, see
``Surface.evaluate``). ``mesh.vertex_attributes`` holds 'ptex_face', 'u', 'v' (one
(face, u, v) of each vertex) and, with ``curvature=True``, 'k1', 'k2', 'mean',
'gaussian' (``ccjax._curvature``; at an extraordinary vertex the value 2^-16 along
the diagonal of the face the vertex was taken from).
"""


import numpy as np

from ._checks import check_memory
from ._files import check_output, write_atomic
from ._scatter import evaluate_chunked

# key types
_V, _E, _I, _C, _F = 0, 1, 2, 3, 4


def _grid_keys(topo, rate):
    """Per ptex face grid: (face, u, v, keys (N, 4)) for all grid points, and the grid sizes."""
    P = topo.num_ptex
    pf = np.asarray(topo.ptex_face)
    ps = np.asarray(topo.ptex_subface)
    sizes = np.asarray(topo.face_sizes)
    fo = np.asarray(topo.face_offsets)
    fv = np.asarray(topo.face_vertices)
    cprev = np.asarray(topo.corner_prev)
    cedge = np.asarray(topo.corner_edge)
    edges = np.asarray(topo.edges)
    quad = sizes[pf] == 4
    g = np.where(quad, rate, rate // 2)
    faces, us, vs, keys, cells = [], [], [], [], []
    for gsize, mask in ((rate, quad), (rate // 2, ~quad)):
        ids = np.flatnonzero(mask)
        if ids.size == 0:
            continue
        ii, jj = np.meshgrid(np.arange(gsize + 1), np.arange(gsize + 1), indexing="ij")
        ii, jj = ii.reshape(-1), jj.reshape(-1)
        m = ii.size
        p = np.repeat(ids, m)
        i = np.tile(ii, ids.size)
        j = np.tile(jj, ids.size)
        f = pf[p]
        base = fo[f]
        key = np.zeros((p.size, 4), np.int64)
        key[:, 0] = _F
        key[:, 1] = p
        key[:, 2] = i
        key[:, 3] = j
        if gsize == rate:  # quads: every border point is on a cage edge
            # (half-edge corner, index along it from its start, in units of 1 / rate)
            on = [(j == 0, base + 0, i), (i == gsize, base + 1, j),
                  (j == gsize, base + 2, gsize - i), (i == 0, base + 3, gsize - j)]
        else:
            sub = ps[p]
            n = sizes[f]
            c = base + sub
            on = [(j == 0, c, i), (i == 0, cprev[c], rate - j)]
            # internal edges: u = 1 is between sub-faces sub and sub + 1, v = 1 between sub - 1
            # and sub; the key is (corner of the lower sub-face, index from the edge midpoint)
            internal_u = (i == gsize) & (j > 0) & (j < gsize)
            internal_v = (j == gsize) & (i > 0) & (i < gsize)
            key[internal_u] = np.stack([np.full(internal_u.sum(), _I), c[internal_u],
                                        j[internal_u], np.zeros(internal_u.sum(), np.int64)], -1)
            lower = base + (sub - 1) % n
            key[internal_v] = np.stack([np.full(internal_v.sum(), _I), lower[internal_v],
                                        i[internal_v], np.zeros(internal_v.sum(), np.int64)], -1)
            centre = (i == gsize) & (j == gsize)
            key[centre] = np.stack([np.full(centre.sum(), _C), f[centre],
                                    np.zeros(centre.sum(), np.int64),
                                    np.zeros(centre.sum(), np.int64)], -1)
        for sel, corner, idx in on:
            e = cedge[corner]
            forward = edges[e, 0] == fv[corner]
            t = np.where(forward, idx, rate - idx)
            at_start = t == 0
            at_end = t == rate
            vert = np.where(at_start, edges[e, 0], edges[e, 1])
            isv = sel & (at_start | at_end)
            ise = sel & ~(at_start | at_end)
            key[isv] = np.stack([np.full(isv.sum(), _V), vert[isv],
                                 np.zeros(isv.sum(), np.int64), np.zeros(isv.sum(), np.int64)], -1)
            key[ise] = np.stack([np.full(ise.sum(), _E), e[ise], t[ise],
                                 np.zeros(ise.sum(), np.int64)], -1)
        faces.append(p)
        us.append(i / gsize)
        vs.append(j / gsize)
        keys.append(key)
        # cells: two triangles per cell, local grid ids
        ci, cj = np.meshgrid(np.arange(gsize), np.arange(gsize), indexing="ij")
        ci, cj = ci.reshape(-1), cj.reshape(-1)
        loc = lambda a, b: a * (gsize + 1) + b  # noqa: E731
        tri = np.concatenate([np.stack([loc(ci, cj), loc(ci + 1, cj), loc(ci + 1, cj + 1)], -1),
                              np.stack([loc(ci, cj), loc(ci + 1, cj + 1), loc(ci, cj + 1)], -1)])
        cells.append((ids, m, tri))
    return faces, us, vs, keys, cells, g


def tessellate(surface, rate: int = 8, control_points=None, curvature: bool = False):
    """The limit surface as a ``trimesh.Trimesh`` with shared vertices (see module docstring).

    rate: segments per cage edge (>= 1; even if the cage has non-quad faces).
    """
    import trimesh

    if isinstance(rate, bool) or not isinstance(rate, (int, np.integer)) or rate < 1:
        raise ValueError(f"rate must be an integer >= 1 (segments per cage edge), got {rate!r}")
    rate = int(rate)
    topo = surface.topology
    has_ngon = np.any(np.asarray(topo.face_sizes) != 4)
    if has_ngon and rate % 2:
        raise ValueError(f"rate must be even for a cage with non-quad faces (each ptex sub-face "
                         f"of an n-gon spans half a cage edge), got {rate}")
    X = surface._check_control_points(control_points)
    approx = topo.num_ptex * (rate + 1) ** 2
    # peak about 500 bytes per grid point (measured: spot at rate 64, export included)
    check_memory(approx, 512, f"tessellation grid points (rate {rate} on {topo.num_ptex} "
                 "ptex faces)", hint="lower the rate")
    faces, us, vs, keys, cells, _ = _grid_keys(topo, rate)
    face = np.concatenate(faces)
    u = np.concatenate(us)
    v = np.concatenate(vs)
    key = np.concatenate(keys)
    uniq, first, inverse = np.unique(key, axis=0, return_index=True, return_inverse=True)
    inverse = inverse.reshape(-1)
    # renumber in order of first appearance
    order = np.argsort(first, kind="stable")
    rank = np.empty_like(order)
    rank[order] = np.arange(order.size)
    vid = rank[inverse]
    rep = first[order]
    vals, normal = evaluate_chunked(surface, X, face[rep], u[rep], v[rep], order=1)
    tris = []
    off = 0
    for ids, m, tri in cells:
        gidx = off + np.arange(ids.size)[:, None, None] * m + tri[None]
        tris.append(vid[gidx.reshape(-1, 3)])
        off += ids.size * m
    tri = np.concatenate(tris)
    mesh = trimesh.Trimesh(vertices=vals[:, 0], faces=tri, vertex_normals=normal, process=False,
                           validate=False)
    mesh.vertex_attributes["ptex_face"] = face[rep].astype(np.int64)
    mesh.vertex_attributes["u"] = u[rep]
    mesh.vertex_attributes["v"] = v[rep]
    if curvature:
        from ._curvature import curvature as curv

        c = curv(surface, face[rep], u[rep], v[rep], control_points=X)
        for name in ("k1", "k2", "mean", "gaussian"):
            mesh.vertex_attributes[name] = np.asarray(getattr(c, name), np.float64)
    return mesh


def export(mesh, path: str, overwrite: bool = False) -> None:
    """Write a tessellation to .obj, .ply or .glb (by extension), refusing to overwrite
    (the output policy of ``ccjax._files``)."""
    import os

    ext = os.path.splitext(path)[1].lower()
    if ext not in (".obj", ".ply", ".glb"):
        raise ValueError(f"output must end in .obj, .ply or .glb, got {path!r}")
    check_output(path, overwrite)
    kw = {}
    if ext == ".obj":
        kw = dict(include_normals=True, digits=17)
    write_atomic(path, mesh.export(file_type=ext[1:], **kw), overwrite)
