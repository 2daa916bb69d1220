"""Point sets (``ccjax project`` / ``ccjax fit`` POINTS): text, .npy, PLY and triangle meshes."""

import io
import re
from pathlib import Path

import numpy as np

from .._errors import PointFileError
from .text import _FLOAT, _INT, _LINE_BREAK, _ascii_tokens, _decode, _where


_TEXT_POINTS = (".txt", ".xyz", ".csv", ".pts", ".dat", "")
_MESHES = (".obj", ".off", ".stl", ".glb", ".gltf")
_PLAIN_POINTS = re.compile(r"[^0-9+\-.eE \t,]")
_PLY_TYPES = {"char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1", "short": "i2",
              "int16": "i2", "ushort": "u2", "uint16": "u2", "int": "i4", "int32": "i4",
              "uint": "u4", "uint32": "u4", "float": "f4", "float32": "f4", "double": "f8",
              "float64": "f8"}
_PLY_FORMATS = {"ascii": None, "binary_little_endian": "<", "binary_big_endian": ">"}


def read_points(path, *, samples=None, seed=0):
    """(M, 3) float64 points from a point file, checked; and what the file held.

    Args:
        path: a ``.npy`` file ((M, 3) real array); a text file (``.txt``, ``.xyz``,
            ``.csv``, ``.pts``, ``.dat`` or no suffix: one point a line, the same number
            (>= 3) of plain numbers on every line, separated by spaces, tabs or commas, the
            first three the position, ``#`` comments); a ``.ply`` (ASCII or binary; its
            header is checked against the data); or a mesh trimesh reads (``.obj``,
            ``.off``, ``.stl``, ``.glb``, ``.gltf``).
        samples: None: a mesh gives its vertices. An int: a mesh with faces gives
            ``samples`` points sampled uniformly on its surface (``seed``); one without
            faces (a point cloud) its vertices.

    Returns:
        (points, kind): kind is "point cloud" or "triangle mesh, N samples".

    Raises:
        PointFileError (a ValueError) naming the file, and the 1-based line for text and
        ASCII PLY files: a missing or unreadable file, bytes that are no point set (a
        reader's own exception is reported, never passed on), a PLY header whose element
        counts disagree with the data, face indices out of range, no points, or nan / inf
        coordinates.
    """
    path = str(path)
    pts, faces = _read_checked(path)
    if samples is None or faces is None or not faces.size:
        return pts, "point cloud"
    if samples <= 0:
        raise PointFileError(f"{path}: the number of surface samples must be positive, "
                             f"got {samples}")
    import trimesh

    mesh = trimesh.Trimesh(vertices=pts, faces=faces, process=False)
    if not mesh.area > 0:
        raise PointFileError(f"{path}: the mesh has no surface area to sample")
    try:
        sampled, _ = trimesh.sample.sample_surface(mesh, int(samples), seed=seed)
    except Exception as exc:  # noqa: BLE001
        raise PointFileError(f"cannot sample the surface of {path}: "
                             f"{type(exc).__name__}: {exc}") from None
    return np.asarray(sampled, np.float64), f"triangle mesh, {int(samples)} samples"


def _read_checked(path):
    """(points (M, 3) float64, faces (F, k) int or None) of a point or mesh file, checked
    as ``read_points`` describes."""
    p = Path(path)
    if not p.exists():
        raise PointFileError(f"{path}: no such file")
    if p.is_dir():
        raise PointFileError(f"{path}: is a directory, not a point set")
    ext = p.suffix.lower()
    lines = faces = None
    try:
        if ext == ".npy":
            pts = _npy_points(path)
        elif ext == ".ply":
            pts, faces, lines = _ply_mesh(path, p.read_bytes())
        elif ext in _MESHES:
            pts, faces = _trimesh_mesh(path)
        elif ext in _TEXT_POINTS or ext not in _trimesh_formats():
            pts, lines = _text_points(path, p.read_bytes())
        else:
            pts, faces = _trimesh_mesh(path)
    except PointFileError:
        raise
    except Exception as exc:  # noqa: BLE001 - whatever a reader raises, the file is bad
        raise PointFileError(f"cannot read {path} as a point set: "
                             f"{type(exc).__name__}: {exc}") from None
    pts = _checked_points(path, pts, lines)
    if faces is not None and faces.size:
        faces = np.asarray(faces)
        bad = np.flatnonzero(((faces < 0) | (faces >= len(pts))).any(axis=1))
        if bad.size:
            raise PointFileError(f"{path}: face {int(bad[0])} uses vertex ids "
                                 f"{faces[bad[0]].tolist()} outside 0..{len(pts) - 1}")
    return pts, faces


def read_mesh(path):
    """A triangle mesh file (.ply, .obj, .off, .stl, ...) as a ``trimesh.Trimesh``, checked
    like ``read_points`` (header against data, finite vertices, face ids in range);
    PointFileError naming the file if it holds no triangles."""
    path = str(path)
    pts, faces = _read_checked(path)
    if faces is None or not np.asarray(faces).size:
        raise PointFileError(f"{path}: holds no faces; a triangle mesh is needed here")
    faces = np.asarray(faces)
    if faces.ndim != 2 or faces.shape[1] != 3:
        raise PointFileError(f"{path}: faces must be triangles, got rows of "
                             f"{faces.shape[1] if faces.ndim == 2 else 'mixed'} ids")
    import trimesh

    return trimesh.Trimesh(vertices=pts, faces=faces, process=False)


def _trimesh_formats():
    try:
        import trimesh
    except ImportError:  # pragma: no cover - trimesh is a dependency
        return ()
    return {f".{f}" for f in trimesh.available_formats()}


def _checked_points(path, pts, lines):
    """The (M, 3) float64 points, or PointFileError (``lines``: each point's line)."""
    pts = np.asarray(pts)
    if pts.dtype == bool or not (np.issubdtype(pts.dtype, np.integer)
                                 or np.issubdtype(pts.dtype, np.floating)):
        raise PointFileError(f"{path}: points must be real numbers, got dtype {pts.dtype}")
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise PointFileError(f"{path}: points must be an (M, 3) array, got shape {pts.shape}")
    if pts.shape[0] == 0:
        raise PointFileError(f"{path}: the point set is empty (no points)")
    pts = pts.astype(np.float64)
    bad = np.flatnonzero(~np.isfinite(pts).all(axis=1))
    if bad.size:
        k = int(bad[0])
        where = _where(path, int(lines[k])) if lines is not None else path
        raise PointFileError(f"{where}: point {k} = {pts[k].tolist()} is not finite "
                             f"(NaN or infinite coordinates; {bad.size} such points)")
    return pts


def _npy_points(path):
    try:
        return np.load(path, allow_pickle=False)
    except ValueError as exc:
        raise PointFileError(f"cannot read {path} as a point set: not a .npy array of numbers "
                             f"({exc})") from None


def _trimesh_mesh(path):
    import trimesh

    geom = trimesh.load(path, process=False)
    if isinstance(geom, trimesh.Scene):
        geoms = list(geom.geometry.values())
        if not geoms:
            raise PointFileError(f"{path}: contains no geometry")
        geom = trimesh.util.concatenate(geoms) if len(geoms) > 1 else geoms[0]
    vertices = np.asarray(getattr(geom, "vertices", np.zeros((0, 3))))
    faces = getattr(geom, "faces", None)
    return vertices, None if faces is None else np.asarray(faces, np.int64).reshape(-1, 3)






def _text_points(path, data):
    """(points, line of every point) of a text point file."""
    rows, where = [], []
    ncol = 0
    first = 0
    for no, line in enumerate(_LINE_BREAK.split(_decode(path, data)), 1):
        if "#" in line:
            line = line[:line.index("#")]
        parts = _ascii_tokens(line.replace(",", " "))
        if not parts:
            continue
        if _PLAIN_POINTS.search(line):  # nan / inf are read, to be refused with their line
            for t in parts:
                if not _FLOAT.fullmatch(t):
                    raise PointFileError(f"{_where(path, no)}: bad number {ascii(t)} (expected "
                                         "'x y z': plain ASCII numbers)")
        if not ncol:
            ncol, first = len(parts), no
            if ncol < 3:
                raise PointFileError(f"{_where(path, no)}: expected 'x y z' (3 or more numbers), "
                                     f"got {len(parts)}: {line.strip()!r}")
        elif len(parts) != ncol:
            raise PointFileError(f"{_where(path, no)}: {len(parts)} numbers, but line {first} "
                                 f"has {ncol}; every line must have the same columns")
        rows.append([float(t) for t in parts[:3]])
        where.append(no)
    return np.array(rows, np.float64).reshape(-1, 3), np.array(where, np.int64)


def _ply_header(path, data):
    """(format, elements, offset of the data, lines in the header); elements are
    [name, count, [(property, dtype or (count dtype, item dtype))], header line]."""
    if not data.startswith(b"ply"):
        raise PointFileError(f"cannot read {path} as a point set: not a PLY file (it does not "
                             "start with 'ply')")
    m = re.search(rb"(?:^|\r\n|\r|\n)end_header[ \t]*(?:\r\n|\r|\n)", data[:1 << 20])
    if m is None:
        raise PointFileError(f"cannot read {path} as a point set: its PLY header has no "
                             "'end_header' line")
    try:
        head = data[:m.end()].decode("ascii")
    except UnicodeDecodeError:
        raise PointFileError(f"cannot read {path} as a point set: its PLY header is not "
                             "ASCII text") from None
    lines = _LINE_BREAK.split(head)[:-1]
    fmt = None
    elements = []
    for no, line in enumerate(lines, 1):
        parts = line.split()
        key = parts[0] if parts else ""
        bad = None
        if no == 1:
            bad = None if parts == ["ply"] else "the first line must be 'ply'"
        elif key in ("comment", "obj_info", "end_header"):
            continue
        elif key == "format":
            if len(parts) != 3 or parts[1] not in _PLY_FORMATS or fmt is not None:
                bad = f"bad format line {line.strip()!r}"
            fmt = parts[1] if bad is None else fmt
        elif key == "element":
            if len(parts) != 3 or not _INT.fullmatch(parts[2]) or int(parts[2]) < 0:
                bad = f"bad element line {line.strip()!r} (expected 'element NAME COUNT', " \
                      "COUNT >= 0)"
            else:
                elements.append([parts[1], int(parts[2]), [], no])
        elif key == "property":
            if not elements:
                bad = "a property before any element"
            elif len(parts) == 3 and parts[1] in _PLY_TYPES:
                elements[-1][2].append((parts[2], _PLY_TYPES[parts[1]]))
            elif (len(parts) == 5 and parts[1] == "list" and parts[2] in _PLY_TYPES
                  and parts[3] in _PLY_TYPES and _PLY_TYPES[parts[2]][0] in "iu"):
                elements[-1][2].append((parts[4], (_PLY_TYPES[parts[2]], _PLY_TYPES[parts[3]])))
            else:
                bad = f"bad property line {line.strip()!r}"
        else:
            bad = f"unknown header line {line.strip()!r}"
        if bad is not None:
            raise PointFileError(f"{_where(path, no)}: {bad}")
    if fmt is None:
        raise PointFileError(f"{path}: the PLY header has no 'format' line")
    vertex = next((e for e in elements if e[0] == "vertex"), None)
    if vertex is None or not {"x", "y", "z"} <= {name for name, _ in vertex[2]}:
        raise PointFileError(f"{path}: the PLY header declares no 'vertex' element with "
                             "x, y, z properties")
    return fmt, elements, m.end(), len(lines)


def _ply_mesh(path, data):
    """(vertices, faces or None, line of every vertex or None) of a PLY file."""
    fmt, elements, start, nhead = _ply_header(path, data)
    if fmt == "ascii":
        return _ply_ascii(path, data, elements, start, nhead)
    order = _PLY_FORMATS[fmt]
    size = len(data) - start
    fixed = [sum(np.dtype(t if isinstance(t, str) else t[0]).itemsize for _, t in props) * n
             for _, n, props, _ in elements]
    declared = ", ".join(f"{n} {name}" for name, n, _, _ in elements)
    if size < sum(fixed):
        raise PointFileError(f"{path}: truncated PLY: its header declares {declared}, at least "
                             f"{sum(fixed)} bytes of data, but the file has {size}")
    if all(isinstance(t, str) for e in elements for _, t in e[2]):  # no lists: read it here
        if size != sum(fixed):
            raise PointFileError(f"{path}: its PLY header declares {declared} ({sum(fixed)} "
                                 f"bytes of data) but the file has {size} bytes of data")
        offset = start
        for name, n, props, _ in elements:
            dt = np.dtype([(f"p{i}", order + t) for i, (_, t) in enumerate(props)])
            if name == "vertex":
                rows = np.frombuffer(data, dt, count=n, offset=offset)
                cols = [f"p{[q for q, _ in props].index(c)}" for c in "xyz"]
                return np.stack([rows[c].astype(np.float64) for c in cols], axis=1), None, None
            offset += dt.itemsize * n
    import trimesh

    mesh = trimesh.load(io.BytesIO(data), file_type="ply", process=False)
    counts = {name: n for name, n, _, _ in elements}
    vertices = np.asarray(getattr(mesh, "vertices", np.zeros((0, 3))))
    if len(vertices) != counts["vertex"]:
        raise PointFileError(f"{path}: its PLY header declares {counts['vertex']} vertices but "
                             f"{len(vertices)} were read")
    faces = getattr(mesh, "faces", None)
    if faces is not None and len(faces) < counts.get("face", 0):
        raise PointFileError(f"{path}: its PLY header declares {counts['face']} faces but "
                             f"{len(faces)} were read")
    return vertices, None if faces is None else np.asarray(faces, np.int64).reshape(-1, 3), None


def _ply_ascii(path, data, elements, start, nhead):
    text = _decode(path, data, start, nhead)
    rows = ((nhead + i, _ascii_tokens(line)) for i, line in enumerate(_LINE_BREAK.split(text), 1))
    rows = ((no, parts) for no, parts in rows if parts)
    vertices = lines = faces = None
    for name, n, props, header_line in elements:
        names = [q for q, _ in props]
        want = [names.index(c) for c in "xyz"] if name == "vertex" else None
        face_list = None
        if name == "face":
            face_list = next((i for i, (q, t) in enumerate(props) if not isinstance(t, str)
                              and q in ("vertex_indices", "vertex_index")), None)
        values, where, polys = [], [], []
        for k in range(n):
            no, parts = next(rows, (None, None))
            if no is None:
                raise PointFileError(f"{path}: its PLY header (line {header_line}) declares {n} "
                                     f"'{name}' rows but the file ends after {k}")
            at = 0
            row = []
            for q, t in props:
                count = 1
                if not isinstance(t, str):
                    if at < len(parts) and _INT.fullmatch(parts[at]) and int(parts[at]) >= 0:
                        count = int(parts[at])
                        at += 1
                    else:
                        count = -1
                tokens = parts[at:at + count] if count >= 0 else []
                kind = t if isinstance(t, str) else t[1]
                pattern = _INT if kind[0] in "iu" else _FLOAT
                if count < 0 or len(tokens) != count or not all(map(pattern.fullmatch, tokens)):
                    raise PointFileError(f"{_where(path, no)}: bad '{name}' row {k}: "
                                         f"{' '.join(parts)!r} (property '{q}')")
                row.append(tokens)
                at += count
            if at != len(parts):
                raise PointFileError(f"{_where(path, no)}: '{name}' row {k} has "
                                     f"{len(parts) - at} values more than its properties")
            if want is not None:
                values.append([float(row[i][0]) for i in want])
                where.append(no)
            elif face_list is not None:
                poly = [int(x) for x in row[face_list]]
                if len(poly) < 3:
                    raise PointFileError(f"{_where(path, no)}: face {k} has {len(poly)} "
                                         "vertices; a face needs at least 3")
                polys.append(poly)
        if want is not None:
            vertices, lines = np.array(values, np.float64).reshape(-1, 3), np.array(where)
        elif face_list is not None:
            faces = [[p[0], p[i], p[i + 1]] for p in polys for i in range(1, len(p) - 1)]
            faces = np.array(faces, np.int64).reshape(-1, 3)
            bad = next((k for k, p in enumerate(polys)
                        if min(p) < 0 or (vertices is not None and max(p) >= len(vertices))), None)
            if bad is not None:
                raise PointFileError(f"{path}: face {bad} uses vertex ids {polys[bad]} outside "
                                     f"0..{len(vertices) - 1 if vertices is not None else '?'}")
    extra = next(rows, None)
    if extra is not None:
        declared = ", ".join(f"{n} {name}" for name, n, _, _ in elements)
        raise PointFileError(f"{_where(path, extra[0])}: data beyond what the PLY header "
                             f"declares ({declared})")
    return vertices, faces, lines
