"""USD meshes in and out (``UsdGeom.Mesh``), with ``usd-core`` as an optional extra.

``read_usd(path, prim=None)`` reads one mesh prim into a :class:`Cage` with its tags and
UVs; ``write_usd(path, cage)`` writes a cage as one mesh prim (``.usda`` text, ``.usdc`` /
``.usd`` crate). What maps to what:

* ``points`` (at the earliest time sample, else the default value; the prim's transforms
  are not applied: the cage is in the mesh's own coordinates), ``faceVertexCounts``,
  ``faceVertexIndices``: the vertices and faces, every face as written;
* ``orientation``: ``rightHanded`` (USD's default) is ours; a ``leftHanded`` mesh is flipped
  on reading (each face's corners reversed after its first one, its face-varying values
  with them), so the surface's normals point the same way as a renderer draws them;
* ``subdivisionScheme``: ``catmullClark`` (the default) only; ``loop``, ``bilinear`` and
  ``none`` are refused, and so is ``triangleSubdivisionRule = smooth``;
* ``creaseIndices`` / ``creaseLengths`` / ``creaseSharpnesses`` (chains of vertices, one
  sharpness per chain or one per edge), ``cornerIndices`` / ``cornerSharpnesses``,
  ``holeIndices``: ``Cage.tags``; sharpness >= 10 is infinitely sharp, as in OpenSubdiv;
* ``interpolateBoundary``: ``edgeOnly`` -> ``edge_only``, ``edgeAndCorner`` ->
  ``edge_and_corner`` (USD's default where the attribute is not authored: a USD mesh
  without it keeps its corners), ``none`` -> ``none``;
* ``faceVaryingLinearInterpolation``: ``Tags.fvar_boundary`` in OpenSubdiv's shape numbering
  (0 none, 1 cornersOnly, 2 cornersPlus1, 3 cornersPlus2, 4 boundaries, 5 all); not authored
  -> None (USD's default, cornersPlus1, applies);
* ``primvars:st`` (or the mesh's one texCoord2f primvar when there is no ``st``):
  face-varying (indexed or not) or vertex interpolation -> ``Cage.uvs`` / ``face_uvs``.

Errors: a missing file, a stage USD cannot open, no mesh or several meshes (without
``prim``), a prim that is not a mesh, faces or tags that do not fit the points: a
:class:`CageError` naming the file and the prim.
"""

import os

import numpy as np

from .cage import Cage, CageError

USD_SUFFIXES = (".usd", ".usda", ".usdc")

_BOUNDARY = {"edgeOnly": "edge_only", "edgeAndCorner": "edge_and_corner", "none": "none"}
_FVAR = ("none", "cornersOnly", "cornersPlus1", "cornersPlus2", "boundaries", "all")


def is_usd(path) -> bool:
    """Whether ``path`` names a USD file (by its suffix)."""
    return os.fspath(path).lower().endswith(USD_SUFFIXES)


def _pxr():
    try:
        from pxr import Sdf, Usd, UsdGeom, Vt
    except ImportError as exc:
        raise ImportError("reading and writing USD needs usd-core: pip install 'ccjax[usd]'") from exc
    return Sdf, Usd, UsdGeom, Vt


def _value(attr, time):
    if not attr or not attr.HasAuthoredValue():
        return None
    return attr.Get(time)


def _find_mesh(stage, path, prim, UsdGeom):
    if prim is not None:
        p = stage.GetPrimAtPath(str(prim))
        if not p or not p.IsValid():
            raise CageError(f"{path}: no prim at {prim}")
        if not p.IsA(UsdGeom.Mesh):
            raise CageError(f"{path}: prim {prim} is a {p.GetTypeName() or 'typeless prim'}, "
                            f"not a Mesh")
        return p
    meshes = [p for p in stage.Traverse() if p.IsA(UsdGeom.Mesh)]
    if not meshes:
        raise CageError(f"{path}: the stage has no Mesh prim")
    if len(meshes) > 1:
        names = ", ".join(str(p.GetPath()) for p in meshes[:5])
        raise CageError(f"{path}: the stage has {len(meshes)} Mesh prims ({names}"
                        f"{', ...' if len(meshes) > 5 else ''}); pass prim= to read_usd to pick one")
    return meshes[0]


def _flip(offsets, arr):
    """Each face's corners after its first one reversed (a leftHanded face as ours)."""
    out = arr.copy()
    for a, b in zip(offsets[:-1].tolist(), offsets[1:].tolist()):
        out[a + 1:b] = arr[a + 1:b][::-1]
    return out


def _uv_primvar(mesh, UsdGeom):
    api = UsdGeom.PrimvarsAPI(mesh.GetPrim())
    pv = api.GetPrimvar("st")
    if pv and pv.HasAuthoredValue():
        return pv
    tex = [p for p in api.GetPrimvars() if p.HasAuthoredValue()
           and str(p.GetTypeName().role) == "TextureCoordinate"
           and p.GetTypeName().arraySize == 0 and p.GetTypeName().isArray]
    return tex[0] if len(tex) == 1 else None


def read_usd(path: str | os.PathLike, prim: str | None = None, *, ignore_tags: bool = False) -> Cage:
    """A cage from a USD stage's mesh prim (see the module docstring for what is read).

    Args:
        path: a ``.usd`` / ``.usda`` / ``.usdc`` file.
        prim: the mesh's prim path; default the stage's one Mesh prim.
        ignore_tags: leave creases, corners, holes and the boundary rules out (edge-only
            boundaries, the smooth surface).
    """
    return read_usd_file(path, prim, ignore_tags=ignore_tags)[0]


def read_usd_file(path, prim=None, *, ignore_tags: bool = False):
    """(cage, {tag name: count}) of :func:`read_usd`: with ``ignore_tags`` the counts of the
    tags left out (as ``read_obj_file`` counts the ``t`` lines it skips)."""
    Sdf, Usd, UsdGeom, Vt = _pxr()
    path = os.fspath(path)
    if not os.path.exists(path):
        raise CageError(f"{path}: no such file")
    try:
        stage = Usd.Stage.Open(path)
    except Exception as exc:  # pxr raises Tf errors of its own type
        raise CageError(f"{path}: USD cannot open it ({str(exc).strip().splitlines()[-1]})") from exc
    if stage is None:
        raise CageError(f"{path}: USD cannot open it")
    p = _find_mesh(stage, path, prim, UsdGeom)
    where = f"{path}, prim {p.GetPath()}"
    mesh = UsdGeom.Mesh(p)
    t = Usd.TimeCode.EarliestTime()
    scheme = _value(mesh.GetSubdivisionSchemeAttr(), t) or "catmullClark"
    if scheme != "catmullClark":
        raise CageError(f"{where}: subdivisionScheme is {scheme!r}; ccjax evaluates "
                        f"Catmull-Clark surfaces only (catmullClark)")
    tri = _value(mesh.GetTriangleSubdivisionRuleAttr(), t) or "catmullClark"
    if tri != "catmullClark" and not ignore_tags:
        raise CageError(f"{where}: triangleSubdivisionRule {tri!r} is not supported (only "
                        f"catmullClark); pass ignore_tags to read it with the standard rule")
    pts = _value(mesh.GetPointsAttr(), t)
    counts = _value(mesh.GetFaceVertexCountsAttr(), t)
    idx = _value(mesh.GetFaceVertexIndicesAttr(), t)
    if pts is None or counts is None or idx is None:
        missing = [n for n, a in (("points", pts), ("faceVertexCounts", counts),
                                  ("faceVertexIndices", idx)) if a is None]
        raise CageError(f"{where}: the mesh has no {', '.join(missing)}")
    X = np.asarray(pts, np.float64).reshape(-1, 3)
    counts = np.asarray(counts, np.int64).reshape(-1)
    idx = np.asarray(idx, np.int64).reshape(-1)
    if counts.size == 0:
        raise CageError(f"{where}: the mesh has no faces")
    if np.any(counts < 3):
        f = int(np.flatnonzero(counts < 3)[0])
        raise CageError(f"{where}: face {f} has {int(counts[f])} corners (at least 3)", faces=[f])
    offsets = np.concatenate([[0], np.cumsum(counts)])
    if offsets[-1] != idx.size:
        raise CageError(f"{where}: faceVertexCounts add up to {int(offsets[-1])} corners but "
                        f"faceVertexIndices has {idx.size}")
    bad = np.flatnonzero((idx < 0) | (idx >= X.shape[0]))
    if bad.size:
        f = int(np.searchsorted(offsets, bad[0], side="right") - 1)
        raise CageError(f"{where}: face {f} uses vertex {int(idx[bad[0]])}, but the mesh has "
                        f"{X.shape[0]} points", faces=[f])
    left = (_value(mesh.GetOrientationAttr(), t) or "rightHanded") == "leftHanded"
    uvs = face_uvs = None
    pv = _uv_primvar(mesh, UsdGeom)
    if pv is not None:
        vals = np.asarray(pv.Get(t), np.float64).reshape(-1, 2)
        interp = pv.GetInterpolation()
        if interp == "faceVarying":
            fu = np.asarray(pv.GetIndices(t), np.int64) if pv.IsIndexed() else np.arange(vals.shape[0])
            if fu.size != idx.size:
                raise CageError(f"{where}: {pv.GetName()} has {fu.size} face-varying values for "
                                f"{idx.size} face corners")
        elif interp in ("vertex", "varying"):
            if pv.IsIndexed():
                vals = vals[np.asarray(pv.GetIndices(t), np.int64)]
            if vals.shape[0] != X.shape[0]:
                raise CageError(f"{where}: {pv.GetName()} has {vals.shape[0]} vertex values for "
                                f"{X.shape[0]} points")
            fu = idx.copy()
        else:
            raise CageError(f"{where}: {pv.GetName()} has {interp} interpolation; texture "
                            f"coordinates must be faceVarying or vertex")
        # an index of -1 (USD's unauthored value) marks a face without UVs: all its corners
        if fu.size and (fu.min() < -1 or fu.max() >= vals.shape[0]):
            raise CageError(f"{where}: {pv.GetName()}'s indices leave its {vals.shape[0]} values")
        uvs, face_uvs = vals, (_flip(offsets, fu) if left else fu)
    fv = _flip(offsets, idx) if left else idx
    tags = None if ignore_tags else _read_tags(mesh, t, where, offsets.size - 1)
    try:
        cage = Cage.from_flat(X, fv, offsets, uvs=uvs, face_uvs=face_uvs, tags=tags)
    except CageError as exc:
        raise CageError(f"{where}: {exc}", faces=exc.faces) from exc
    return cage, (_tag_counts(mesh, t) if ignore_tags else {})


def _tag_counts(mesh, t):
    """{tag name: count} of the tags a mesh authors (what ``ignore_tags`` leaves out)."""
    dropped = {}
    for name, attr in (("crease", mesh.GetCreaseLengthsAttr()), ("corner", mesh.GetCornerIndicesAttr()),
                       ("hole", mesh.GetHoleIndicesAttr())):
        v = _value(attr, t)
        if v is not None and len(v):
            dropped[name] = len(v)
    for name, attr in (("interpolateBoundary", mesh.GetInterpolateBoundaryAttr()),
                       ("faceVaryingLinearInterpolation",
                        mesh.GetFaceVaryingLinearInterpolationAttr()),
                       ("triangleSubdivisionRule", mesh.GetTriangleSubdivisionRuleAttr())):
        if _value(attr, t) is not None:
            dropped[name] = 1
    return dropped


def _read_tags(mesh, t, where, num_faces):
    def arr(attr, dtype):
        v = _value(attr, t)
        return np.zeros(0, dtype) if v is None else np.asarray(v, dtype).reshape(-1)

    ci, cl = arr(mesh.GetCreaseIndicesAttr(), np.int64), arr(mesh.GetCreaseLengthsAttr(), np.int64)
    cs = arr(mesh.GetCreaseSharpnessesAttr(), np.float64)
    if cl.sum() != ci.size or np.any(cl < 2):
        raise CageError(f"{where}: creaseLengths (sum {int(cl.sum())}, each >= 2) do not fit the "
                        f"{ci.size} creaseIndices")
    edges, sharp = [], []
    per_edge = cs.size == int(np.sum(cl - 1)) and cs.size != cl.size
    if cs.size not in (cl.size, int(np.sum(cl - 1))):
        raise CageError(f"{where}: {cs.size} creaseSharpnesses for {cl.size} creases of "
                        f"{int(np.sum(cl - 1))} edges (one per crease or one per edge)")
    start = k = 0
    for c, n in enumerate(cl.tolist()):
        chain = ci[start:start + n]
        for e in range(n - 1):
            edges.append((chain[e], chain[e + 1]))
            sharp.append(cs[k] if per_edge else cs[c])
            k += 1
        start += n
    corners = arr(mesh.GetCornerIndicesAttr(), np.int64)
    csharp = arr(mesh.GetCornerSharpnessesAttr(), np.float64)
    if corners.size != csharp.size:
        raise CageError(f"{where}: {corners.size} cornerIndices but {csharp.size} cornerSharpnesses")
    holes = arr(mesh.GetHoleIndicesAttr(), np.int64)
    if holes.size and (holes.min() < 0 or holes.max() >= num_faces):
        raise CageError(f"{where}: holeIndices name face {int(holes.max() if holes.max() >= num_faces else holes.min())} "
                        f"of {num_faces}")
    ib = _value(mesh.GetInterpolateBoundaryAttr(), t) or "edgeAndCorner"
    if ib not in _BOUNDARY:
        raise CageError(f"{where}: unknown interpolateBoundary {ib!r}")
    fv = _value(mesh.GetFaceVaryingLinearInterpolationAttr(), t)
    if fv is not None and fv not in _FVAR:
        raise CageError(f"{where}: unknown faceVaryingLinearInterpolation {fv!r}")
    # the creases merged: an edge given twice keeps its last sharpness (as a later tag line)
    keep = {}
    for (a, b), s in zip(edges, sharp):
        keep[(min(a, b), max(a, b))] = s
    return dict(creases=np.array(list(keep), np.int64).reshape(-1, 2),
                crease_sharpness=np.array(list(keep.values()), np.float64),
                corners=corners, corner_sharpness=csharp, holes=np.unique(holes),
                boundary=_BOUNDARY[ib], fvar_boundary=None if fv is None else _FVAR.index(fv))


def write_cage(path, cage: Cage, *, overwrite: bool = False, comment: str | None = None) -> None:
    """The cage to ``path``: USD by its suffix (:func:`write_usd`), else OBJ (``write_obj``)."""
    if is_usd(path):
        write_usd(path, cage, overwrite=overwrite, comment=comment)
    else:
        from .obj import write_obj

        write_obj(path, cage, overwrite=overwrite, comment=comment)


def write_usd(path: str | os.PathLike, cage: Cage, *, prim: str = "/Cage", overwrite: bool = False,
              comment: str | None = None) -> None:
    """Write ``cage`` as one Mesh prim (``prim``, the stage's default prim) of a new stage:
    points, faces, orientation rightHanded, subdivisionScheme catmullClark, the tags (one
    crease of two vertices per tagged edge), interpolateBoundary (always authored: USD's own
    default is edgeAndCorner), faceVaryingLinearInterpolation where the cage has one, and the
    UVs as an indexed face-varying ``primvars:st``; ``read_usd`` gives the same cage back.
    An existing file is not replaced unless ``overwrite``."""
    import tempfile
    import warnings

    from .files import check_output, write_atomic

    Sdf, Usd, UsdGeom, Vt = _pxr()
    path = os.fspath(path)
    if not is_usd(path):
        raise ValueError(f"{path}: a USD file name ends in {', '.join(USD_SUFFIXES)}")
    check_output(path, overwrite)
    X = np.asarray(cage.vertices, np.float64)
    if not np.isfinite(X).all():
        raise CageError(f"cannot write {path}: the cage has nan / inf vertices")
    X32 = X.astype(np.float32)
    if np.any(X32.astype(np.float64) != X):
        rel = float(np.max(np.abs(X32 - X)) / max(float(np.max(np.abs(X))), 1e-300))
        warnings.warn(f"{path}: USD mesh points are float32 (point3f[]); the vertices are "
                      f"rounded to float32 (largest change {rel:.1e} of the largest coordinate)",
                      stacklevel=2)
    stage = Usd.Stage.CreateInMemory()
    if comment:
        stage.GetRootLayer().comment = comment
    mesh = UsdGeom.Mesh.Define(stage, prim)
    stage.SetDefaultPrim(mesh.GetPrim())
    mesh.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(X32))
    mesh.CreateFaceVertexCountsAttr(np.diff(cage.face_offsets).astype(np.int32).tolist())
    mesh.CreateFaceVertexIndicesAttr(np.asarray(cage.face_vertices, np.int32).tolist())
    mesh.CreateOrientationAttr("rightHanded")
    mesh.CreateSubdivisionSchemeAttr("catmullClark")
    if X.size:
        mesh.CreateExtentAttr([tuple(map(float, X.min(axis=0))), tuple(map(float, X.max(axis=0)))])
    tags = cage.tags
    inv = {v: k for k, v in _BOUNDARY.items()}
    mesh.CreateInterpolateBoundaryAttr(inv[tags.boundary])
    if tags.creases.size:
        mesh.CreateCreaseIndicesAttr(np.asarray(tags.creases, np.int32).reshape(-1).tolist())
        mesh.CreateCreaseLengthsAttr([2] * int(tags.creases.shape[0]))
        mesh.CreateCreaseSharpnessesAttr([float(s) for s in tags.crease_sharpness])
    if tags.corners.size:
        mesh.CreateCornerIndicesAttr(np.asarray(tags.corners, np.int32).tolist())
        mesh.CreateCornerSharpnessesAttr([float(s) for s in tags.corner_sharpness])
    if tags.holes.size:
        mesh.CreateHoleIndicesAttr(np.asarray(tags.holes, np.int32).tolist())
    if tags.fvar_boundary is not None:
        mesh.CreateFaceVaryingLinearInterpolationAttr(_FVAR[tags.fvar_boundary])
    if cage.uvs is not None:
        pv = UsdGeom.PrimvarsAPI(mesh.GetPrim()).CreatePrimvar(
            "st", Sdf.ValueTypeNames.TexCoord2fArray, UsdGeom.Tokens.faceVarying)
        pv.Set(Vt.Vec2fArray.FromNumpy(np.asarray(cage.uvs, np.float32)))
        pv.SetIndices(Vt.IntArray(np.asarray(cage.face_uvs, np.int32).tolist()))
        if (np.asarray(cage.face_uvs) < 0).any():  # faces without UVs: unauthored (-1)
            pv.SetUnauthoredValuesIndex(-1)
    with tempfile.TemporaryDirectory() as tmp:  # USD writes files by name: then atomically
        out = os.path.join(tmp, "stage" + os.path.splitext(path)[1].lower())
        if not stage.GetRootLayer().Export(out):
            raise OSError(f"USD could not write {path}")
        with open(out, "rb") as fh:
            data = fh.read()
    write_atomic(path, data, overwrite)
