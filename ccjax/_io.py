"""Polygon-preserving Wavefront OBJ reading and writing.

Faces are kept exactly as written -- triangles, quads and n-gons alike, never
triangulated (this module does not use trimesh).  Texture coordinates are kept
as face-varying UVs (``Cage.uvs`` / ``Cage.face_uvs``) and written back.

What :func:`read_obj` understands
---------------------------------
* ``v x y z [w]`` -- the first three numbers are the position; a fourth (w)
  or extra colour components (``v x y z r g b``) are ignored.
* ``vt u [v [w]]`` -- the first two numbers are kept (``v`` defaults to 0).
* ``f`` with corner tokens ``i``, ``i/t``, ``i//n`` or ``i/t/n``; indices are
  1-based, negative indices count back from the last ``v`` / ``vt`` defined
  before the face.  Positive indices may refer to vertices defined later in
  the file.  Normal indices are checked to be integers and otherwise ignored.
* Silently skipped: comments (``#`` to the end of a line), blank lines,
  ``vn``, ``vp``, ``o``, ``g``, ``s``, ``usemtl``, ``mtllib``, ``l`` (polylines)
  and ``p`` (points).  Lines ending with ``\\`` continue on the next line.
  CRLF / CR line endings and a UTF-8 byte-order mark are fine.
* OpenSubdiv tag lines (``t crease ...``, ``t corner ...``, ``t hole ...``,
  ``t interpolateboundary ...``, ...) are refused, since sharpness, creases,
  corners and holes are not supported yet -- unless ``ignore_tags=True``, in
  which case they are skipped without a warning.
* Any other statement (free-form geometry such as ``cstype`` / ``curv`` /
  ``surf``, display attributes, vendor extensions) is skipped with one
  :class:`UserWarning` per file listing the statements and where they are.

Every malformed file raises :class:`~ccjax._cage.CageError` whose message
starts with ``"<path>, line <n>: "`` (1-based line) and says what is wrong.
"""


import warnings
from pathlib import Path

import numpy as np

from ._cage import Cage, CageError
from ._files import check_output, write_atomic

__all__ = ["read_obj", "write_obj"]

# Statements that carry nothing a Cage stores: skipped without a word.
_SILENT = frozenset({"vn", "vp", "o", "g", "s", "usemtl", "mtllib", "l", "p"})


class _CageFileNotFoundError(CageError, FileNotFoundError):
    """A missing cage file: both a CageError and a FileNotFoundError."""


def _where(path, lineno):
    return f"{path}, line {lineno}"


def _numbered_lines(text):
    """(line number, line) pairs, comments stripped, ``\\`` continuations joined.

    A continued statement gets the number of its first physical line.
    """
    lines = text.splitlines()
    if "\\" not in text:
        return enumerate(lines, 1)
    out = []
    pending = None
    start = 0
    for no, line in enumerate(lines, 1):
        hash_at = line.find("#")
        if hash_at >= 0:
            line = line[:hash_at]
        stripped = line.rstrip()
        if pending is None:
            start = no
            pending = ""
        if stripped.endswith("\\"):
            pending += stripped[:-1] + " "
            continue
        out.append((start, pending + line))
        pending = None
    if pending is not None:
        out.append((start, pending))
    return out


def _bad_number(path, no, key, parts, numeric, what):
    for tok in parts[1:numeric + 1] if numeric else parts[1:]:
        try:
            float(tok)
        except ValueError:
            return CageError(f"{_where(path, no)}: bad number {tok!r} in {what} ('{key}' statement)")
    return CageError(f"{_where(path, no)}: bad number in {what} ('{key}' statement)")


def _face_token_error(path, no, parts):
    for tok in parts[1:]:
        pieces = tok.split("/")
        if len(pieces) > 3:
            return CageError(f"{_where(path, no)}: bad face corner {tok!r} "
                             "(expected i, i/t, i//n or i/t/n)")
        for kind, piece in zip(("vertex", "texture", "normal"), pieces):
            if kind == "vertex" and piece == "":
                return CageError(f"{_where(path, no)}: face corner {tok!r} has no vertex index")
            if piece != "":
                try:
                    int(piece)
                except ValueError:
                    return CageError(f"{_where(path, no)}: bad {kind} index {piece!r} "
                                     f"in face corner {tok!r}")
    return CageError(f"{_where(path, no)}: bad face statement")


def _read_text(path):
    try:
        data = Path(path).read_bytes()
    except FileNotFoundError as e:
        raise _CageFileNotFoundError(f"cage file {str(path)!r} does not exist") from e
    except IsADirectoryError as e:
        raise CageError(f"cage file {str(path)!r} is a directory, not an OBJ file") from e
    except OSError as e:
        raise CageError(f"cannot read cage file {str(path)!r}: {e.strerror or e}") from e
    try:
        return data.decode("utf-8-sig")
    except UnicodeDecodeError as e:
        lineno = data.count(b"\n", 0, e.start) + 1
        raise CageError(f"{_where(path, lineno)}: the file is not valid UTF-8 text "
                        f"(byte {data[e.start]:#04x} at offset {e.start})") from None


def read_obj(path, *, ignore_tags: bool = False) -> Cage:
    """Read a polygon cage from a Wavefront OBJ file, keeping every face as written.

    Args:
        path: str or os.PathLike of the ``.obj`` file (UTF-8 text).
        ignore_tags: skip OpenSubdiv ``t`` tag lines (creases, corners, holes,
            interpolateboundary, ...) instead of refusing the file.

    Returns:
        A :class:`Cage` with
          * ``vertices``: (V, 3) float64, every ``v`` line in file order (also
            vertices no face uses); values are bit-exact what the text says,
            signed zeros kept;
          * ``face_vertices`` (C,) int64 0-based vertex ids, ``face_offsets``
            (F + 1,) int64: every ``f`` line in file order, corners in the
            written order, triangles / quads / n-gons unchanged;
          * ``uvs`` (T, 2) float64 (every ``vt`` line) and ``face_uvs`` (C,)
            int64 0-based per-corner uv ids when the faces carry ``vt``
            indices; both None when they don't (``vt`` lines then dropped).

    Raises:
        CageError: on a missing / unreadable file (a missing one is also a
            FileNotFoundError), non-UTF-8 bytes, a bad number, a ``v`` line
            with fewer than 3 or a ``vt`` line with no coordinates, nan / inf
            coordinates, a face with fewer than 3 corners or fewer than 3
            distinct vertices, a vertex / uv index of 0 or out of range
            (positive or negative), a malformed corner token, faces that mix
            corners with and without ``vt`` indices (within a face or between
            faces), a ``t`` tag line (unless ``ignore_tags``), or a file with
            no faces.  The message names the file and the 1-based line.

    Faces that repeat a vertex but still have 3 distinct ones (OpenSubdiv's
    non-manifold test shapes have them) are read as written; whether the cage
    is usable is for the topology validation to say.
    """
    text = _read_text(path)

    coords = []            # flat x, y, z, x, y, z, ...
    uv_coords = []         # flat u, v, u, v, ...
    corner_v = []          # raw (1-based or negative) vertex indices, flat
    corner_t = []          # raw uv indices, flat (faces with vt only)
    face_sizes = []
    face_nv = []           # vertices defined before each face (for negative ids)
    face_nt = []           # uvs defined before each face
    face_lines = []
    face_has_vt = None     # decided by the first face
    first_face_line = 0
    skipped = {}           # keyword -> [count, first line]
    n_v = 0
    n_vt = 0
    no = 0
    key = ""
    parts = ()

    try:
        for no, line in _numbered_lines(text):
            if "#" in line:
                line = line[:line.index("#")]
            parts = line.split()
            if not parts:
                continue
            key = parts[0]
            if key == "f":
                n = len(parts) - 1
                if n < 3:
                    raise CageError(f"{_where(path, no)}: a face needs at least 3 corners, "
                                    f"this one has {n}")
                if "/" in line:
                    split = [tok.split("/") for tok in parts[1:]]
                    for s in split:
                        if len(s) > 3 or s[0] == "" or (len(s) == 3 and s[2] != "" and not
                                                        s[2].lstrip("+-").isdigit()):
                            raise _face_token_error(path, no, parts)
                    has_vt = [len(s) > 1 and s[1] != "" for s in split]
                    vt_here = has_vt[0]
                    if any(h != vt_here for h in has_vt):
                        raise CageError(f"{_where(path, no)}: face mixes corners with and "
                                        "without texture (vt) indices")
                    corner_v.extend([int(s[0]) for s in split])
                    if vt_here:
                        corner_t.extend([int(s[1]) for s in split])
                else:
                    vt_here = False
                    corner_v.extend(map(int, parts[1:]))
                if face_has_vt is None:
                    face_has_vt = vt_here
                    first_face_line = no
                elif vt_here != face_has_vt:
                    this, first = (("has", "has no") if vt_here else ("has no", "has"))
                    raise CageError(
                        f"{_where(path, no)}: this face {this} texture (vt) indices but the first "
                        f"face (line {first_face_line}) {first}; all faces must agree")
                face_sizes.append(n)
                face_nv.append(n_v)
                face_nt.append(n_vt)
                face_lines.append(no)
            elif key == "v":
                if len(parts) < 4:
                    raise CageError(f"{_where(path, no)}: a vertex needs 3 coordinates, "
                                    f"this 'v' line has {len(parts) - 1}")
                coords.extend(map(float, parts[1:4]))
                n_v += 1
            elif key == "vt":
                if len(parts) < 2:
                    raise CageError(f"{_where(path, no)}: a 'vt' line needs at least 1 coordinate")
                uv_coords.append(float(parts[1]))
                uv_coords.append(float(parts[2]) if len(parts) > 2 else 0.0)
                n_vt += 1
            elif key in _SILENT:
                continue
            elif key == "t":
                if ignore_tags:
                    continue
                tag = parts[1] if len(parts) > 1 else "(unnamed)"
                raise CageError(
                    f"{_where(path, no)}: OpenSubdiv tag '{tag}' refused: sharpness / crease / "
                    "corner / hole tags are not supported yet; pass ignore_tags=True to read "
                    "the cage without its tags (the surface then ignores them)")
            else:
                entry = skipped.setdefault(key, [0, no])
                entry[0] += 1
    except CageError:
        raise
    except ValueError:
        if key == "v":
            raise _bad_number(path, no, key, parts, 3, "vertex coordinates") from None
        if key == "vt":
            raise _bad_number(path, no, key, parts, 2, "texture coordinates") from None
        raise _face_token_error(path, no, parts) from None

    if skipped:
        listed = ", ".join(f"'{k}' x{c} (first at line {first})"
                           for k, (c, first) in skipped.items())
        warnings.warn(f"{path}: skipped unsupported OBJ statements: {listed}", stacklevel=2)
    if not face_sizes:
        extra = f" (skipped statements: {', '.join(skipped)})" if skipped else ""
        raise CageError(f"{path}: the file has no faces ('f' lines){extra}; "
                        f"{n_v} vertices were read")

    vertices = np.array(coords, dtype=np.float64).reshape(-1, 3)
    finite = np.isfinite(vertices).all(axis=1)
    if not finite.all():
        row = int(np.flatnonzero(~finite)[0])
        raise CageError(f"{_where(path, _nth_statement_line(text, 'v', row))}: vertex {row + 1} "
                        f"has a non-finite coordinate {vertices[row].tolist()}")
    uvs = None
    if face_has_vt:
        uvs = np.array(uv_coords, dtype=np.float64).reshape(-1, 2)
        finite = np.isfinite(uvs).all(axis=1)
        if not finite.all():
            row = int(np.flatnonzero(~finite)[0])
            raise CageError(f"{_where(path, _nth_statement_line(text, 'vt', row))}: texture "
                            f"coordinate {row + 1} is non-finite {uvs[row].tolist()}")

    sizes = np.array(face_sizes, dtype=np.int64)
    offsets = np.zeros(sizes.size + 1, dtype=np.int64)
    np.cumsum(sizes, out=offsets[1:])
    face_vertices = _resolve(path, corner_v, sizes, face_nv, n_v, face_lines, "vertex", "vertices")
    face_uvs = None
    if face_has_vt:
        face_uvs = _resolve(path, corner_t, sizes, face_nt, n_vt, face_lines,
                            "texture (vt)", "texture coordinates")
    _check_distinct(path, face_vertices, offsets, sizes, face_lines)
    return Cage.from_flat(vertices, face_vertices, offsets, uvs=uvs, face_uvs=face_uvs)


def _nth_statement_line(text, key, k):
    """Line number of the k-th (0-based) statement with keyword ``key``."""
    seen = 0
    for no, line in _numbered_lines(text):
        parts = line.split("#", 1)[0].split(None, 1)
        if parts and parts[0] == key:
            if seen == k:
                return no
            seen += 1
    return 0  # pragma: no cover - callers only ask for statements that exist


def _resolve(path, raw, sizes, defined_before, total, face_lines, what, plural):
    """0-based (C,) int64 ids from raw OBJ indices, or CageError naming the line."""
    try:
        raw = np.array(raw, dtype=np.int64)
    except OverflowError:
        raw = np.array([r if abs(r) < 2**62 else 2**62 for r in raw], dtype=np.int64)
    before = np.repeat(np.asarray(defined_before, dtype=np.int64), sizes)
    ids = np.where(raw > 0, raw - 1, before + raw)
    bad = (raw == 0) | (ids < 0) | (ids >= total)
    if bad.any():
        corner = int(np.flatnonzero(bad)[0])
        face = int(np.searchsorted(np.cumsum(sizes), corner, side="right"))
        r = int(raw[corner])
        where = _where(path, face_lines[face])
        if r == 0:
            msg = f"{what} index 0 is invalid (OBJ indices start at 1)"
        elif r > 0:
            shown = r if r < 2**62 else "(huge)"
            msg = f"{what} index {shown} is out of range: the file has {total} {plural}"
        else:
            shown = r if r > -2**62 else "(huge negative)"
            msg = (f"relative {what} index {shown} is out of range: only "
                   f"{int(before[corner])} {plural} are defined before this line")
        raise CageError(f"{where}: {msg}")
    return ids


def _check_distinct(path, face_vertices, offsets, sizes, face_lines):
    """Refuse faces with fewer than 3 distinct vertices (e.g. ``f 1 2 2``)."""
    face_of = np.repeat(np.arange(sizes.size), sizes)
    order = np.lexsort((face_vertices, face_of))
    v_sorted = face_vertices[order]
    f_sorted = face_of[order]
    dup = (v_sorted[1:] == v_sorted[:-1]) & (f_sorted[1:] == f_sorted[:-1])
    if not dup.any():
        return
    n_dup = np.bincount(f_sorted[1:][dup], minlength=sizes.size)
    distinct = sizes - n_dup
    bad = np.flatnonzero(distinct < 3)
    if bad.size:
        f = int(bad[0])
        ids = (face_vertices[offsets[f]:offsets[f + 1]] + 1).tolist()
        raise CageError(f"{_where(path, face_lines[f])}: face has fewer than 3 distinct "
                        f"vertices (vertices {ids}, 1-based)")


def _format_floats(array):
    """Shortest round-trip (repr) text of every float64 value, row by row."""
    return [" ".join(map(repr, row)) for row in np.asarray(array, dtype=np.float64).tolist()]


def write_obj(path, cage: Cage, *, overwrite: bool = False, comment: str | None = None) -> None:
    """Write a cage to a Wavefront OBJ file, every face as one ``f`` line.

    Writes ``v x y z`` for all (V, 3) vertices, ``vt u v`` for all (T, 2) uvs
    when the cage has them, and one ``f`` line per face with its corners in
    order (``f a b c ...``, or ``f a/t b/t ...`` with uvs; 1-based).  Numbers
    are written with Python's shortest round-trip ``repr``, so
    ``read_obj(path)`` gives back bit-identical float64 vertices and uvs
    (signed zeros, subnormals and float32 values included) and the same faces.

    Args:
        path: str or os.PathLike of the file to write (UTF-8, ``\\n`` endings).
        cage: the :class:`Cage`.
        overwrite: replace an existing file; without it an existing path is
            refused with FileExistsError and left untouched.
        comment: optional text written as ``#`` comment lines at the top
            (each line of it gets its own ``#``).

    The file is written by :func:`ccjax._files.write_atomic` (a temporary file
    beside ``path`` moved into place), so a failed write never leaves a
    half-written file or destroys the old one.

    Raises:
        FileExistsError: ``path`` exists and ``overwrite`` is False.
        OSError: ``path`` is a directory, a symbolic link or a device (other than
            ``/dev/null``, which discards), or its directory is missing or not
            writable (all checked before the cage is formatted).
        CageError: the cage has nan / inf vertices or uvs (the file could not
            be read back).
    """
    path = Path(path)
    check_output(path, overwrite)
    vertices = np.asarray(cage.vertices, dtype=np.float64)
    bad = ~np.isfinite(vertices).all(axis=1)
    if bad.any():
        raise CageError(f"cannot write {str(path)!r}: vertices "
                        f"{np.flatnonzero(bad)[:10].tolist()} have nan / inf coordinates")
    uvs = cage.uvs
    if uvs is not None:
        uvs = np.asarray(uvs, dtype=np.float64)
        bad = ~np.isfinite(uvs).all(axis=1)
        if bad.any():
            raise CageError(f"cannot write {str(path)!r}: uvs "
                            f"{np.flatnonzero(bad)[:10].tolist()} are nan / inf")

    offsets = np.asarray(cage.face_offsets).tolist()
    corner_v = (np.asarray(cage.face_vertices, dtype=np.int64) + 1).tolist()
    if uvs is not None:
        corner_t = (np.asarray(cage.face_uvs, dtype=np.int64) + 1).tolist()
        tokens = list(map("{}/{}".format, corner_v, corner_t))
    else:
        tokens = list(map(str, corner_v))

    out = []
    if comment is not None:
        out.extend(f"# {line}".rstrip() for line in str(comment).splitlines() or [""])
    num_faces = len(offsets) - 1
    out.append(f"# {len(vertices)} vertices, {num_faces} faces"
               + (f", {len(uvs)} uvs" if uvs is not None else ""))
    out.extend("v " + s for s in _format_floats(vertices))
    if uvs is not None:
        out.extend("vt " + s for s in _format_floats(uvs))
    out.extend("f " + " ".join(tokens[a:b]) for a, b in zip(offsets[:-1], offsets[1:]))
    out.append("")
    data = "\n".join(out).encode("utf-8")

    write_atomic(path, data, overwrite)
