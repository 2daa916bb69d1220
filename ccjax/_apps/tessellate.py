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

Holes (``Surface.hole_ptex``) are left out: the mesh covers the rest of the surface.
Vertices on infinitely sharp creases are split, one per side with that side's normal (a
hard edge; both copies at the same position), so a creased closed cage gives a closed
surface whose mesh is open along its creases.

Vertex order: the unique grid points in the order of their first appearance
walking the ptex faces, i, then j. ``vertex_normals`` are the exact limit normals
(at extraordinary vertices the limit normal along the diagonal, see
``Surface.evaluate``). ``mesh.vertex_attributes`` holds 'ptex_face', 'ptex_u', 'ptex_v'
(one (face, u, v) of each vertex: a vertex shared by several ptex faces names the first) and,
with ``curvature=True``, 'k1', 'k2', 'mean', 'gaussian' (``ccjax._apps.curvature``; at an
extraordinary vertex the value 2^-16 along the diagonal of the face the vertex was taken
from); ``mesh.metadata["triangle_ptex_face"]`` the ptex face of every triangle.
"""

from typing import TYPE_CHECKING

import numpy as np

from .._eval.batch import evaluate_chunked
from .._eval.plan import first_appearance
from .._mesh.checks import check_memory
from .._mesh.files import check_output, write_atomic

from numpy.typing import ArrayLike

if TYPE_CHECKING:
    import trimesh
    from .._eval.surface import Surface


# key types
_V, _E, _I, _C, _F = 0, 1, 2, 3, 4


def _grid_keys(topo, rate, face_uvs=None, skip=None):
    """Per ptex face grid: (face, u, v, keys (N, 6)) for all grid points, and the grid sizes.

    Columns 0..3 identify the point on the surface; with ``face_uvs`` (per-corner UV ids)
    columns 4, 5 add the UV ids it has on this face (a cage vertex: its corner's; a point on
    a cage edge: the corners' at the edge's two ends), so the same point on both sides of a
    UV seam gets two keys. Without UVs (and for face-interior points) they are -1.
    skip: optional (P,) bool, ptex faces left out (holes)."""
    pf = np.asarray(topo.ptex_face)
    ps = np.asarray(topo.ptex_subface)
    sizes = np.asarray(topo.face_sizes)
    fo = np.asarray(topo.face_offsets)
    fv = np.asarray(topo.face_vertices)
    cprev = np.asarray(topo.corner_prev)
    cedge = np.asarray(topo.corner_edge)
    edges = np.asarray(topo.edges)
    cnext = np.asarray(topo.corner_next)
    quad = sizes[pf] == 4
    g = np.where(quad, rate, rate // 2)
    faces, us, vs, keys, cells = [], [], [], [], []
    keep = np.ones(quad.shape, bool) if skip is None else ~np.asarray(skip)
    for gsize, mask in ((rate, quad), (rate // 2, ~quad)):
        ids = np.flatnonzero(mask & keep)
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
        key = np.full((p.size, 6), -1, np.int64)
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
            key[internal_u, :4] = np.stack([np.full(internal_u.sum(), _I), c[internal_u],
                                        j[internal_u], np.zeros(internal_u.sum(), np.int64)], -1)
            lower = base + (sub - 1) % n
            key[internal_v, :4] = np.stack([np.full(internal_v.sum(), _I), lower[internal_v],
                                        i[internal_v], np.zeros(internal_v.sum(), np.int64)], -1)
            centre = (i == gsize) & (j == gsize)
            key[centre, :4] = np.stack([np.full(centre.sum(), _C), f[centre],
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
            key[isv, :4] = np.stack([np.full(isv.sum(), _V), vert[isv], np.zeros(isv.sum(),
                                     np.int64), np.zeros(isv.sum(), np.int64)], -1)
            key[ise, :4] = np.stack([np.full(ise.sum(), _E), e[ise], t[ise],
                                     np.zeros(ise.sum(), np.int64)], -1)
            if face_uvs is not None:
                # UV ids at the edge's start / end vertex (edges[e, 0] / edges[e, 1]) here
                here, there = face_uvs[corner], face_uvs[cnext[corner]]
                uv0 = np.where(forward, here, there)
                uv1 = np.where(forward, there, here)
                key[isv, 4] = np.where(at_start, uv0, uv1)[isv]
                key[ise, 4] = uv0[ise]
                key[ise, 5] = uv1[ise]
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


def tessellate(surface: "Surface", rate: int = 8, control_points: ArrayLike | None = None,
               curvature: bool = False, uv_mode: str | int | None = None) -> "trimesh.Trimesh":
    """The limit surface as a ``trimesh.Trimesh`` with shared vertices (see module docstring).

    rate: segments per cage edge (>= 1; even if the cage has non-quad faces).
    uv_mode: the face-varying rule of the texture coordinates of a cage with UVs: the limit
        UVs (``ccjax.evaluate_uv``; default the cage's own rule, else corners_plus1), or
        'all' for bilinear ones. On faces without UVs they are 0 0, flagged in
        ``metadata["uv_missing"]``.
    """
    import trimesh

    if isinstance(rate, bool) or not isinstance(rate, (int, np.integer)) or rate < 1:
        raise ValueError(f"rate must be an integer >= 1 (segments per cage edge), got {rate!r}")
    rate = int(rate)
    # the plan's topology: the cage cut open along its infinitely sharp creases, so the
    # vertices on a crease are split, one per side, each with its side's normal
    topo = surface.plan.topo
    has_ngon = np.any(np.asarray(topo.face_sizes) != 4)
    if has_ngon and rate % 2:
        raise ValueError(f"rate must be even for a cage with non-quad faces (each ptex sub-face "
                         f"of an n-gon spans half a cage edge), got {rate}")
    X = surface._check_control_points(control_points)
    approx = topo.num_ptex * (rate + 1) ** 2
    # peak about 500 bytes per grid point (measured: spot at rate 64, export included)
    check_memory(approx, 512, f"tessellation grid points (rate {rate} on {topo.num_ptex} "
                 "ptex faces)", hint="lower the rate")
    cage = surface.cage
    has_uv = cage.uvs is not None
    faces, us, vs, keys, cells, _ = _grid_keys(topo, rate, cage.face_uvs if has_uv else None,
                                               surface.hole_ptex)
    face = np.concatenate(faces)
    u = np.concatenate(us)
    v = np.concatenate(vs)
    key = np.concatenate(keys)
    vid, rep = first_appearance(key[:, :4])
    vals, normal = evaluate_chunked(surface, X, face[rep], u[rep], v[rep], order=1)
    gidx, tface = [], []
    off = 0
    for ids, m, tri in cells:
        gidx.append((off + np.arange(ids.size)[:, None, None] * m + tri[None]).reshape(-1, 3))
        tface.append(np.repeat(ids, len(tri)))
        off += ids.size * m
    gidx = np.concatenate(gidx)
    mesh = trimesh.Trimesh(vertices=vals[:, 0], faces=vid[gidx], vertex_normals=normal,
                           process=False, validate=False)
    mesh.vertex_attributes["ptex_face"] = face[rep].astype(np.int64)
    mesh.vertex_attributes["ptex_u"] = u[rep]
    mesh.vertex_attributes["ptex_v"] = v[rep]
    mesh.metadata["triangle_ptex_face"] = np.concatenate(tface).astype(np.int64)
    if has_uv:
        wid, wrep = first_appearance(key)
        from .._eval.facevarying import uv_at

        uv = uv_at(surface, face[wrep], u[wrep], v[wrep], mode=uv_mode)
        missing = np.isnan(uv[:, 0])  # on faces without UVs: 0 0 in the files
        uv[missing] = 0.0
        mesh.metadata["uv"] = uv
        mesh.metadata["uv_missing"] = missing
        mesh.metadata["uv_faces"] = wid[gidx]
        mesh.metadata["uv_vertex"] = vid[wrep]
    if curvature:
        from .curvature import curvature as curv

        c = curv(surface, face[rep], u[rep], v[rep], control_points=X)
        for name in ("k1", "k2", "mean", "gaussian"):
            mesh.vertex_attributes[name] = np.asarray(getattr(c, name), np.float64)
    return mesh


def split_at_uv_seams(mesh):
    """The tessellation with one vertex per (vertex, UV) pair: what formats with per-vertex
    texture coordinates need (PLY, glTF). Positions, normals and ``vertex_attributes`` are
    copied to the copies, the triangles keep their order (and ``triangle_ptex_face``);
    ``mesh.visual`` holds the UVs. A mesh without UVs is returned as is."""
    import trimesh

    if "uv" not in mesh.metadata:
        return mesh
    src = mesh.metadata["uv_vertex"]
    out = trimesh.Trimesh(vertices=np.asarray(mesh.vertices)[src],
                          faces=mesh.metadata["uv_faces"],
                          vertex_normals=np.asarray(mesh.vertex_normals)[src], process=False,
                          validate=False)
    for name, a in mesh.vertex_attributes.items():
        out.vertex_attributes[name] = np.asarray(a)[src]
    out.metadata["triangle_ptex_face"] = mesh.metadata["triangle_ptex_face"]
    out.visual = trimesh.visual.TextureVisuals(uv=mesh.metadata["uv"])
    return out


_PLY_NAMES = {"f8": "double", "f4": "float", "i4": "int", "u1": "uchar"}


def ply_bytes(vertices, faces=None, properties=(), *, dtype=np.float64) -> bytes:
    """A binary little-endian PLY: ``vertices`` (N, 3) as x, y, z in ``dtype`` (float64 or
    float32), then ``properties`` ((name, (N,) or (N, k) array, [names of the k columns]) in
    order: integer arrays as int, uint8 as uchar, the rest as double), then the triangles
    ``faces`` (T, 3) (none for a point cloud)."""
    dtype = np.dtype(dtype)
    if dtype not in (np.dtype(np.float64), np.dtype(np.float32)):
        raise ValueError(f"dtype must be float64 or float32, got {dtype}")
    vertices = np.asarray(vertices)
    n = vertices.shape[0]
    fields = [(c, "<" + dtype.str[1:]) for c in "xyz"]
    cols = [vertices[:, k] for k in range(3)]
    for name, a, *names in properties:
        a = np.asarray(a)
        if a.shape[0] != n:
            raise ValueError(f"PLY property {name!r}: {a.shape[0]} values for {n} vertices")
        kind = "u1" if a.dtype == np.uint8 else "i4" if a.dtype.kind in "iub" else "f8"
        a = a.reshape(n, -1)
        col_names = names[0] if names else ([name] if a.shape[1] == 1 else
                                             [f"{name}_{k}" for k in range(a.shape[1])])
        for k, cn in enumerate(col_names):
            fields.append((cn, "<" + kind))
            cols.append(a[:, k])
    rec = np.empty(n, dtype=fields)
    for (name, _), col in zip(fields, cols):
        rec[name] = col
    head = ["ply", "format binary_little_endian 1.0", "comment written by ccjax",
            f"element vertex {n}"]
    head += [f"property {_PLY_NAMES[t[1:]]} {name}" for name, t in fields]
    body = [rec.tobytes()]
    if faces is not None:
        faces = np.asarray(faces)
        head += [f"element face {faces.shape[0]}", "property list uchar int vertex_indices"]
        frec = np.empty(faces.shape[0], dtype=[("n", "u1"), ("i", "<i4", (3,))])
        frec["n"] = 3
        frec["i"] = faces
        body.append(frec.tobytes())
    return ("\n".join(head) + "\nend_header\n").encode("ascii") + b"".join(body)


def _mesh_ply(mesh, colours=None, dtype=np.float64) -> bytes:
    m = split_at_uv_seams(mesh)
    props = [("normal", np.asarray(m.vertex_normals, np.float64), ["nx", "ny", "nz"])]
    if "uv" in mesh.metadata:
        props.append(("uv", np.asarray(m.visual.uv, np.float64), ["s", "t"]))
    if colours is not None:
        c = np.asarray(colours)
        if "uv" in mesh.metadata:
            c = c[mesh.metadata["uv_vertex"]]
        props.append(("colour", c.astype(np.uint8), ["red", "green", "blue", "alpha"]))
    props += [(name, a) for name, a in m.vertex_attributes.items()]
    return ply_bytes(m.vertices, m.faces, props, dtype=dtype)


def _mesh_obj(mesh, dtype=np.float64) -> str:
    """OBJ text: welded positions (17 significant digits, 9 for float32), per-vertex normals
    and, when the mesh carries UVs, one ``vt`` per UV vertex and ``f v/vt/vn`` corners."""
    digits = 17 if np.dtype(dtype) == np.float64 else 9
    fmt = f"%.{digits}g"
    out = ["# ccjax tessellation of the exact limit surface"]
    out += ["v " + " ".join(fmt % x for x in row) for row in np.asarray(mesh.vertices)]
    out += ["vn " + " ".join(fmt % x for x in row) for row in np.asarray(mesh.vertex_normals)]
    f = np.asarray(mesh.faces) + 1
    if "uv" in mesh.metadata:
        out += ["vt " + " ".join(fmt % x for x in row) for row in mesh.metadata["uv"]]
        t = mesh.metadata["uv_faces"] + 1
        out += [f"f {a}/{ta}/{a} {b}/{tb}/{b} {c}/{tc}/{c}"
                for (a, b, c), (ta, tb, tc) in zip(f.tolist(), t.tolist())]
    else:
        out += [f"f {a}//{a} {b}//{b} {c}//{c}" for a, b, c in f.tolist()]
    return "\n".join(out) + "\n"


def export(mesh, path: str, overwrite: bool = False, *, colours=None,
           dtype=np.float64) -> None:
    """Write a tessellation to .obj, .ply or .glb (by extension), refusing to overwrite
    (the output policy of ``ccjax._mesh.files``).

    .ply: binary, positions in ``dtype`` (float64 by default, or float32), normals nx ny nz,
    texture coordinates s t when the cage has UVs (vertices split at UV seams), ``colours``
    ((N, 4) uint8 per vertex, optional) as red green blue alpha, and every
    ``mesh.vertex_attributes`` entry as a named property (ptex_face, ptex_u, ptex_v,
    curvature...). .obj: welded positions, normals and per-corner UVs (``f v/vt/vn``);
    no extra attributes. .glb: glTF's float32, vertices split at UV seams.
    """
    import os

    ext = os.path.splitext(path)[1].lower()
    if ext not in (".obj", ".ply", ".glb"):
        raise ValueError(f"output must end in .obj, .ply or .glb, got {path!r}")
    check_output(path, overwrite)
    if ext == ".ply":
        data = _mesh_ply(mesh, colours, dtype)
    elif ext == ".obj":
        data = _mesh_obj(mesh, dtype)
    else:
        m = split_at_uv_seams(mesh)
        if colours is not None and "uv" not in mesh.metadata:
            m = m.copy()
            m.visual.vertex_colors = colours
        data = m.export(file_type="glb")
    write_atomic(path, data, overwrite)
