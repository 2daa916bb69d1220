"""Polygon-preserving Wavefront OBJ reading and writing.

Faces are kept exactly as written -- triangles, quads and n-gons alike, never
triangulated (this module does not use trimesh).  Texture coordinates are kept
as face-varying UVs (``Cage.uvs`` / ``Cage.face_uvs``) and written back.

What :func:`read_obj` understands
---------------------------------
* ``v x y z``, ``v x y z w`` or ``v x y z r g b`` (3, 4 or 6 numbers) -- the
  first three are the position; the weight w or the vertex colour is ignored.
  Any other count, or a token that is not a number, is refused.
* ``vt u [v [w]]`` (1 to 3 numbers) -- the first two are kept (``v`` defaults
  to 0).
* Numbers are plain ASCII decimal or scientific notation (``-1``, ``.5``,
  ``2.5e-3``); ``nan`` / ``inf`` are read only to be refused as non-finite.
  What Python's ``float`` / ``int`` accept beyond that (``1_0``, non-ASCII
  digits, surrounding Unicode spaces) is refused.  Tokens are separated by
  spaces and tabs only.
* ``f`` with corner tokens ``i``, ``i/t``, ``i//n`` or ``i/t/n``; indices are
  1-based, negative indices count back from the last ``v`` / ``vt`` defined
  before the face.  Positive indices may refer to vertices defined later in
  the file.  Normal indices are checked to be integers and otherwise ignored.
* Silently skipped: comments (``#`` to the end of a line), blank lines,
  ``vn``, ``vp``, ``o``, ``g``, ``s``, ``usemtl``, ``mtllib``, ``l`` (polylines)
  and ``p`` (points).  Lines ending with ``\\`` continue on the next line (as
  the OBJ specification says; errors name the first physical line), but not
  into a line that starts a ``v`` / ``vt`` / ``vn`` / ``vp`` / ``f`` / ``t``
  statement (refused: the statement would be lost).  Lines
  end at ``\\n``, ``\\r\\n`` or ``\\r`` only (never at form feeds, U+2028 and
  the other breaks of ``str.splitlines``); a UTF-8 byte-order mark is fine.
* OpenSubdiv tag lines, as OpenSubdiv's regression-shape reader reads them:
  ``t NAME nint/nfloat/nstring ints... floats... strings...`` with NAME ``crease``
  (consecutive 0-based vertex pairs, one sharpness for all or one per pair),
  ``corner`` (vertex ids, sharpness as for creases), ``hole`` (0-based face ids),
  ``interpolateboundary`` (0 none, 1 edge-and-corner, 2 edge-only: RenderMan
  numbering), ``facevaryinginterpolateboundary`` / ``facevaryingpropagatecorners``
  (stored), ``creasemethod`` (``normal`` = uniform, or ``chaikin``) and
  ``smoothtriangles catmark`` (the default rule).  They become ``Cage.tags``
  (:class:`~ccjax._mesh.cage.Tags`); identical repeats are read once.  Hierarchical edits
  (``vertexedit`` / ``edgeedit`` / ``faceedit``), ``smoothtriangles smooth``, unknown
  names, malformed counts, bad ids and negative sharpness are refused -- unless
  ``ignore_tags=True``, in which case every ``t`` line is skipped without a warning
  (:func:`read_obj_file` counts them; the command line's ``--ignore-tags`` warns with
  the counts).
* Any other statement (free-form geometry such as ``cstype`` / ``curv`` /
  ``surf``, display attributes, vendor extensions) is skipped with one
  :class:`UserWarning` per file listing the statements and where they are.

Every malformed file raises :class:`~ccjax._mesh.cage.CageError` whose message
starts with ``"<path>, line <n>: "`` (1-based line) and says what is wrong.
"""

import os
import re
import warnings
from pathlib import Path
from typing import NamedTuple

import numpy as np

from .._errors import CageError
from .cage import Cage
from .files import check_output, write_atomic
from .obj_tags import _TagReader, _check_distinct, _nth_statement_line, _resolve, _tag_lines
from .text import _FLOAT, _INT, _LINE_BREAK_BYTES, _numbered_lines, _where


__all__ = ["read_obj", "read_obj_file", "ObjFile", "write_obj"]

# Statements that carry nothing a Cage stores: skipped without a word.
_SILENT = frozenset({"vn", "vp", "o", "g", "s", "usemtl", "mtllib", "l", "p"})


class _CageFileNotFoundError(CageError, FileNotFoundError):
    """A missing cage file: both a CageError and a FileNotFoundError."""


# Characters a 'v' / 'vt' / 'f' line may hold (keyword included); anything else is looked at
# token by token (nan / inf are allowed there, to be refused as non-finite with their vertex).
_PLAIN = {"v": re.compile(r"[^0-9+\-.eEv \t]"), "vt": re.compile(r"[^0-9+\-.eEvt \t]"),
          "f": re.compile(r"[^0-9+\-/f \t]")}
# numbers a 'v' / 'vt' line may have, and what they are
_COUNTS = {"v": ((3, 4, 6), "3 (x y z), 4 (x y z w) or 6 (x y z r g b)"),
           "vt": ((1, 2, 3), "1 to 3 (u [v [w]])")}








def _strange_character(path, no, key, line):
    """CageError for a character outside printable ASCII on a 'v' / 'vt' / 'f' line, or None."""
    for ch in line:
        if not (" " <= ch <= "~" or ch == "\t"):
            return CageError(f"{_where(path, no)}: unexpected character {ascii(ch)} in a "
                             f"'{key}' statement (only ASCII numbers, spaces and tabs belong there)")
    return None


def _bad_number(path, no, key, parts, what):
    """CageError for the first token of a 'v' / 'vt' line that is not a plain number, or None."""
    for tok in parts[1:]:
        if not _FLOAT.fullmatch(tok):
            return CageError(f"{_where(path, no)}: bad number {tok!r} in {what} ('{key}' statement)")
    return None


def _numbers(path, no, key, line, parts, what):
    """The numbers of a 'v' / 'vt' line, checked for syntax and count (CageError)."""
    if _PLAIN[key].search(line):
        err = _strange_character(path, no, key, line) or _bad_number(path, no, key, parts, what)
        if err is not None:
            raise err
    try:
        values = [float(tok) for tok in parts[1:]]
    except ValueError:
        raise _bad_number(path, no, key, parts, what) or CageError(
            f"{_where(path, no)}: bad number in {what} ('{key}' statement)") from None
    counts, words = _COUNTS[key]
    if len(values) not in counts:
        if key == "v" and len(values) < 3:
            msg = f"a vertex needs 3 coordinates, this 'v' line has {len(values)}"
        elif key == "vt" and not values:
            msg = "a 'vt' line needs at least 1 coordinate"
        else:
            msg = f"a '{key}' line has {words} numbers, this one has {len(values)}"
        raise CageError(f"{_where(path, no)}: {msg}")
    return values


def _face_token_error(path, no, parts):
    for tok in parts[1:]:
        pieces = tok.split("/")
        if len(pieces) > 3:
            return CageError(f"{_where(path, no)}: bad face corner {tok!r} "
                             "(expected i, i/t, i//n or i/t/n)")
        for kind, piece in zip(("vertex", "texture", "normal"), pieces):
            if kind == "vertex" and piece == "":
                return CageError(f"{_where(path, no)}: face corner {tok!r} has no vertex index")
            if piece != "" and not _INT.fullmatch(piece):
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
        lineno = len(_LINE_BREAK_BYTES.findall(data, 0, e.start)) + 1
        raise CageError(f"{_where(path, lineno)}: the file is not valid UTF-8 text "
                        f"(byte {data[e.start]:#04x} at offset {e.start})") from None


def read_obj(path: str | os.PathLike, *, ignore_tags: bool = False) -> Cage:
    """Read a polygon cage from a Wavefront OBJ file, keeping every face as written.

    Args:
        path: str or os.PathLike of the ``.obj`` file (UTF-8 text).
        ignore_tags: skip OpenSubdiv ``t`` tag lines (creases, corners, holes,
            interpolateboundary, ...) instead of reading them into ``Cage.tags``.

    Returns:
        A :class:`Cage` with
          * ``vertices``: (V, 3) float64, every ``v`` line in file order (also
            vertices no face uses); values are bit-exact what the text says,
            signed zeros kept;
          * ``face_vertices`` (C,) int64 0-based vertex ids, ``face_offsets``
            (F + 1,) int64: every ``f`` line in file order, corners in the
            written order, triangles / quads / n-gons unchanged;
          * ``uvs`` (T, 2) float64 (every ``vt`` line) and ``face_uvs`` (C,)
            int64 0-based per-corner uv ids when faces carry ``vt``
            indices; both None when none does (``vt`` lines then dropped).
            Where only some faces do, the others' corners get -1 and a
            UserWarning names the first of them and its line.

    Raises:
        CageError: on a missing / unreadable file (a missing one is also a
            FileNotFoundError), non-UTF-8 bytes, a bad number (anything but
            plain ASCII decimal / scientific notation) or a character other
            than printable ASCII and tabs on a ``v`` / ``vt`` / ``f`` line, a
            ``v`` line with other than 3, 4 or 6 numbers or a ``vt`` line with
            other than 1 to 3, nan / inf coordinates, a face with fewer than
            3 corners or fewer than 3 distinct vertices, a vertex / uv index of 0 or out of range
            (positive or negative), a malformed corner token, a face that mixes
            corners with and without ``vt`` indices, a malformed or unsupported ``t`` tag line (unless ``ignore_tags``), or a file with
            no faces.  The message names the file and the 1-based line.

    Faces that repeat a vertex but still have 3 distinct ones (OpenSubdiv's
    non-manifold test shapes have them) are read as written; whether the cage
    is usable is for the topology validation to say.
    """
    return read_obj_file(path, ignore_tags=ignore_tags, _stacklevel=3).cage


class ObjFile(NamedTuple):
    """What :func:`read_obj_file` read: the cage and where its parts came from."""

    cage: Cage
    #: (F,) int64, the 1-based line of every face's ``f`` statement
    face_lines: np.ndarray
    #: {tag name: count} of the ``t`` lines skipped with ``ignore_tags`` (in file order)
    dropped_tags: dict


def read_obj_file(path, *, ignore_tags: bool = False, tag_hint: str = "pass ignore_tags=True",
                  _stacklevel: int = 2) -> ObjFile:
    """:func:`read_obj`, also returning the OBJ line of every face and the tags skipped.

    tag_hint: how the refusal of an unsupported ``t`` line (hierarchical edits, smooth
    triangles) tells the caller to skip tags (the command line says ``pass --ignore-tags``).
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
    face_vt = []           # per face: whether it carries vt indices
    skipped = {}           # keyword -> [count, first line]
    dropped = {}           # tag name -> count (ignore_tags)
    tag_reader = _TagReader(path, tag_hint)
    n_v = 0
    n_vt = 0
    no = 0
    key = ""
    parts = ()

    try:
        for no, line in _numbered_lines(text, path):
            if "#" in line:
                line = line[:line.index("#")]
            parts = line.split()
            if not parts:
                continue
            key = parts[0]
            if key == "f":
                if _PLAIN["f"].search(line):
                    raise (_strange_character(path, no, key, line)
                           or _face_token_error(path, no, parts))
                n = len(parts) - 1
                if n < 3:
                    raise CageError(f"{_where(path, no)}: a face needs at least 3 corners, "
                                    f"this one has {n}")
                if "/" in line:
                    split = [tok.split("/") for tok in parts[1:]]
                    for s in split:
                        if len(s) > 3 or s[0] == "" or (len(s) == 3 and s[2] != "" and not
                                                        _INT.fullmatch(s[2])):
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
                face_vt.append(vt_here)
                face_sizes.append(n)
                face_nv.append(n_v)
                face_nt.append(n_vt)
                face_lines.append(no)
            elif key == "v":
                if len(parts) == 4 and not _PLAIN["v"].search(line):  # the common case, fast
                    coords.extend(map(float, parts[1:]))
                else:
                    coords.extend(_numbers(path, no, key, line, parts, "vertex coordinates")[:3])
                n_v += 1
            elif key == "vt":
                values = _numbers(path, no, key, line, parts, "texture coordinates")
                uv_coords.append(values[0])
                uv_coords.append(values[1] if len(values) > 1 else 0.0)
                n_vt += 1
            elif key in _SILENT:
                continue
            elif key == "t":
                tag = parts[1] if len(parts) > 1 else "(unnamed)"
                if ignore_tags:
                    dropped[tag] = dropped.get(tag, 0) + 1
                    continue
                tag_reader.add(no, parts)
            else:
                entry = skipped.setdefault(key, [0, no])
                entry[0] += 1
    except CageError:
        raise
    except ValueError:
        if key in ("v", "vt"):
            what = "vertex coordinates" if key == "v" else "texture coordinates"
            raise (_bad_number(path, no, key, parts, what) or CageError(
                f"{_where(path, no)}: bad number in {what} ('{key}' statement)")) from None
        raise _face_token_error(path, no, parts) from None

    if skipped:
        listed = ", ".join(f"'{k}' x{c} (first at line {first})"
                           for k, (c, first) in skipped.items())
        warnings.warn(f"{path}: skipped unsupported OBJ statements: {listed}",
                      stacklevel=_stacklevel)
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
    face_vt = np.array(face_vt, dtype=bool)
    face_has_vt = bool(face_vt.any())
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
        lines = np.array(face_lines, np.int64)
        ids = _resolve(path, corner_t, sizes[face_vt], np.array(face_nt, np.int64)[face_vt], n_vt,
                       lines[face_vt], "texture (vt)", "texture coordinates")
        face_uvs = np.full(int(sizes.sum()), -1, np.int64)
        face_uvs[np.repeat(face_vt, sizes)] = ids
        if not face_vt.all():  # merged assets: keep the geometry and the UVs there are
            first = int(np.flatnonzero(~face_vt)[0])
            n_without = int(np.count_nonzero(~face_vt))
            warnings.warn(f"{_where(path, face_lines[first])}: face {first} has no texture (vt) "
                          f"indices ({n_without} of the {face_vt.size} faces have none); the cage "
                          f"keeps the UVs of the faces that have them (face_uvs -1 elsewhere)",
                          stacklevel=_stacklevel)
    _check_distinct(path, face_vertices, offsets, sizes, face_lines)
    tags = tag_reader.tags(len(vertices), face_vertices, offsets)
    cage = Cage.from_flat(vertices, face_vertices, offsets, uvs=uvs, face_uvs=face_uvs, tags=tags)
    return ObjFile(cage, np.array(face_lines, np.int64), dropped)


def _format_floats(array):
    """Shortest round-trip (repr) text of every float64 value, row by row."""
    return [" ".join(map(repr, row)) for row in np.asarray(array, dtype=np.float64).tolist()]


def write_obj(path: str | os.PathLike, cage: Cage, *, overwrite: bool = False,
              comment: str | None = None) -> None:
    """Write a cage to a Wavefront OBJ file, every face as one ``f`` line.

    Writes ``v x y z`` for all (V, 3) vertices, ``vt u v`` for all (T, 2) uvs
    when the cage has them, one ``f`` line per face with its corners in
    order (``f a b c ...``, or ``f a/t b/t ...`` with uvs; 1-based), and the
    cage's tags as OpenSubdiv ``t`` lines (0-based ids; one ``t crease 2/1/0`` /
    ``t corner 1/1/0`` line per entry, which every shape reader reads alike), so
    ``read_obj`` gives the same ``Cage.tags`` back.  Numbers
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

    The file is written by :func:`ccjax._mesh.files.write_atomic` (a temporary file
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
    if uvs is not None:  # corners of faces without UVs (face_uvs -1) without a vt index
        corner_t = (np.asarray(cage.face_uvs, dtype=np.int64) + 1).tolist()
        tokens = [f"{a}/{t}" if t > 0 else str(a) for a, t in zip(corner_v, corner_t)]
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
    if cage.tags is not None and not cage.tags.empty:
        out.extend(_tag_lines(cage.tags))
    out.append("")
    data = "\n".join(out).encode("utf-8")

    write_atomic(path, data, overwrite)
