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


import io
import re
import warnings
from pathlib import Path
from typing import NamedTuple

import numpy as np

from .._errors import CageError, PointFileError, TagError
from .cage import Cage, Tags
from .files import check_output, write_atomic

__all__ = ["read_obj", "read_obj_file", "ObjFile", "write_obj", "read_points", "PointFileError"]

# Statements that carry nothing a Cage stores: skipped without a word.
_SILENT = frozenset({"vn", "vp", "o", "g", "s", "usemtl", "mtllib", "l", "p"})


class _CageFileNotFoundError(CageError, FileNotFoundError):
    """A missing cage file: both a CageError and a FileNotFoundError."""


# The only line breaks: str.splitlines would also break at \x0b, \x0c, \x1c-\x1e, \x85, U+2028...
_LINE_BREAK = re.compile(r"\r\n|\r|\n")
_LINE_BREAK_BYTES = re.compile(rb"\r\n|\r|\n")
# Characters a 'v' / 'vt' / 'f' line may hold (keyword included); anything else is looked at
# token by token (nan / inf are allowed there, to be refused as non-finite with their vertex).
_PLAIN = {"v": re.compile(r"[^0-9+\-.eEv \t]"), "vt": re.compile(r"[^0-9+\-.eEvt \t]"),
          "f": re.compile(r"[^0-9+\-/f \t]")}
_FLOAT = re.compile(r"[+-]?(?:(?:[0-9]+\.?[0-9]*|\.[0-9]+)(?:[eE][+-]?[0-9]+)?|nan|inf|infinity)",
                    re.IGNORECASE)
_INT = re.compile(r"[+-]?[0-9]+")
# numbers a 'v' / 'vt' line may have, and what they are
_COUNTS = {"v": ((3, 4, 6), "3 (x y z), 4 (x y z w) or 6 (x y z r g b)"),
           "vt": ((1, 2, 3), "1 to 3 (u [v [w]])")}


def _where(path, lineno):
    return f"{path}, line {lineno}"


# statements a ``\\`` continuation must not run into (they would vanish into the line above)
_NO_CONTINUATION_INTO = frozenset({"v", "vt", "vn", "vp", "f", "t"})


def _numbered_lines(text, path=None):
    """(line number, line) pairs, comments stripped, ``\\`` continuations joined.

    A continued statement gets the number of its first physical line.  With ``path``, a
    continuation into a line that starts a vertex / face / tag statement is refused
    (CageError): that statement would silently become part of the line above.
    """
    lines = _LINE_BREAK.split(text)
    if "\\" not in text:
        return enumerate(lines, 1)
    out = []
    pending = None
    start = 0
    for no, line in enumerate(lines, 1):
        hash_at = line.find("#")
        if hash_at >= 0:
            line = line[:hash_at]
        stripped = line.rstrip(" \t")
        if pending is None:
            start = no
            pending = ""
        elif path is not None:
            key = line.split(None, 1)[:1]
            if key and key[0] in _NO_CONTINUATION_INTO:
                raise CageError(f"{_where(path, no - 1)}: the '\\' at the end of this line "
                                f"continues it into the '{key[0]}' statement of line {no}, "
                                "which would be lost; remove the backslash")
        if stripped.endswith("\\"):
            pending += stripped[:-1] + " "
            continue
        out.append((start, pending + line))
        pending = None
    if pending is not None:
        out.append((start, pending))
    return out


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


def read_obj(path, *, ignore_tags: bool = False) -> Cage:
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
            int64 0-based per-corner uv ids when the faces carry ``vt``
            indices; both None when they don't (``vt`` lines then dropped).

    Raises:
        CageError: on a missing / unreadable file (a missing one is also a
            FileNotFoundError), non-UTF-8 bytes, a bad number (anything but
            plain ASCII decimal / scientific notation) or a character other
            than printable ASCII and tabs on a ``v`` / ``vt`` / ``f`` line, a
            ``v`` line with other than 3, 4 or 6 numbers or a ``vt`` line with
            other than 1 to 3, nan / inf coordinates, a face with fewer than
            3 corners or fewer than 3 distinct vertices, a vertex / uv index of 0 or out of range
            (positive or negative), a malformed corner token, faces that mix
            corners with and without ``vt`` indices (within a face or between
            faces), a malformed or unsupported ``t`` tag line (unless ``ignore_tags``), or a file with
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
    face_has_vt = None     # decided by the first face
    first_face_line = 0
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
    tags = tag_reader.tags(len(vertices), face_vertices, offsets)
    cage = Cage.from_flat(vertices, face_vertices, offsets, uvs=uvs, face_uvs=face_uvs, tags=tags)
    return ObjFile(cage, np.array(face_lines, np.int64), dropped)


# ----------------------------------------------------------------------------- tags
_TAG_COUNTS = re.compile(r"([0-9]+)/([0-9]+)/([0-9]+)")
_HIERARCHICAL = frozenset({"vertexedit", "edgeedit", "faceedit"})
#: RenderMan / OpenSubdiv shape numbering of ``t interpolateboundary``
_BOUNDARY_CODES = {0: "none", 1: "edge_and_corner", 2: "edge_only"}
_BOUNDARY_NUMBERS = {v: k for k, v in _BOUNDARY_CODES.items()}
_CREASE_METHODS = {"normal": "uniform", "uniform": "uniform", "chaikin": "chaikin"}


class _TagReader:
    """Collects the ``t`` lines of one file (with their lines) into Tags fields."""

    def __init__(self, path, hint):
        self.path, self.hint = path, hint
        self.creases, self.crease_s, self.crease_lines = [], [], []
        self.corners, self.corner_s, self.corner_lines = [], [], []
        self.holes, self.hole_lines = [], []
        self.single = {}  # tag name -> (value, line)

    def error(self, no, msg):
        return CageError(f"{_where(self.path, no)}: {msg}")

    def add(self, no, parts):
        """Parse one ``t NAME nint/nfloat/nstring ints floats strings`` statement."""
        if len(parts) < 2:
            raise self.error(no, "a 't' statement needs a tag name ('t NAME nint/nfloat/nstring "
                                 "ints floats strings')")
        name = parts[1]
        if name in _HIERARCHICAL:
            raise self.error(no, f"OpenSubdiv tag '{name}' (a hierarchical edit) is not supported; "
                                 f"{self.hint} to read the cage without its tags")
        known = ("crease", "corner", "hole", "interpolateboundary", "creasemethod",
                 "facevaryinginterpolateboundary", "facevaryingpropagatecorners", "smoothtriangles")
        if name not in known:
            raise self.error(no, f"unknown tag '{name}' (known: {', '.join(known)}; hierarchical "
                                 "edits are not supported)")
        m = _TAG_COUNTS.fullmatch(parts[2]) if len(parts) > 2 else None
        if m is None:
            raise self.error(no, f"tag '{name}': expected the argument counts "
                                 "'nint/nfloat/nstring' after the name, got "
                                 f"{parts[2] if len(parts) > 2 else 'nothing'!r}")
        ni, nf, ns = map(int, m.groups())
        args = parts[3:]
        if len(args) != ni + nf + ns:
            raise self.error(no, f"tag '{name}': {ni}/{nf}/{ns} announces {ni + nf + ns} "
                                 f"arguments but the line has {len(args)}")
        for tok in args[:ni]:
            if not _INT.fullmatch(tok):
                raise self.error(no, f"tag '{name}': {tok!r} is not an integer")
        for tok in args[ni:ni + nf]:
            if not _FLOAT.fullmatch(tok) or not np.isfinite(float(tok)):
                raise self.error(no, f"tag '{name}': {tok!r} is not a finite number")
        ints = [int(t) for t in args[:ni]]
        floats = [float(t) for t in args[ni:ni + nf]]
        strings = args[ni + nf:]

        def want(i=None, f=None, s=None):
            for what, n, ok in (("integer", ni, i), ("float", nf, f), ("string", ns, s)):
                if ok is not None and not ok(n):
                    raise self.error(no, f"tag '{name}' cannot take {n} {what} argument"
                                         f"{'s' if n != 1 else ''} ({ni}/{nf}/{ns})")

        def sharp(count):
            for x in floats:
                if x < 0:
                    raise self.error(no, f"tag '{name}': sharpness {x!r} is negative")
            return floats * count if nf == 1 else floats

        if name == "crease":
            want(i=lambda n: n >= 2 and n % 2 == 0, f=lambda n: n in (1, ni // 2), s=lambda n: n == 0)
            self.creases += [ints[k:k + 2] for k in range(0, ni, 2)]
            self.crease_s += sharp(ni // 2)
            self.crease_lines += [no] * (ni // 2)
        elif name == "corner":
            want(i=lambda n: n >= 1, f=lambda n: n in (1, ni), s=lambda n: n == 0)
            self.corners += ints
            self.corner_s += sharp(ni)
            self.corner_lines += [no] * ni
        elif name == "hole":
            want(i=lambda n: n >= 1, f=lambda n: n == 0, s=lambda n: n == 0)
            self.holes += ints
            self.hole_lines += [no] * ni
        elif name in ("interpolateboundary", "facevaryinginterpolateboundary",
                      "facevaryingpropagatecorners"):
            want(i=lambda n: n == 1, f=lambda n: n == 0, s=lambda n: n == 0)
            top = {"interpolateboundary": 2, "facevaryinginterpolateboundary": 5,
                   "facevaryingpropagatecorners": 1}[name]
            if not 0 <= ints[0] <= top:
                raise self.error(no, f"tag '{name}': {ints[0]} is not one of 0..{top}"
                                 + (" (0 none, 1 edge-and-corner, 2 edge-only)"
                                    if name == "interpolateboundary" else ""))
            self.set_single(no, name, ints[0])
        elif name == "creasemethod":
            want(i=lambda n: n == 0, f=lambda n: n == 0, s=lambda n: n == 1)
            method = _CREASE_METHODS.get(strings[0])
            if method is None:
                raise self.error(no, f"tag 'creasemethod': {strings[0]!r} is not 'normal' "
                                     "(uniform) or 'chaikin'")
            self.set_single(no, name, method)
        else:  # smoothtriangles
            want(i=lambda n: n == 0, f=lambda n: n == 0, s=lambda n: n == 1)
            if strings[0] != "catmark":
                raise self.error(no, f"tag 'smoothtriangles {strings[0]}' (OpenSubdiv's "
                                     "smooth-triangle rule) is not supported, only 'catmark' "
                                     "(the Catmull-Clark rule); "
                                     f"{self.hint} to read the cage without its tags")

    def set_single(self, no, name, value):
        if name in self.single:
            raise self.error(no, f"tag '{name}' is given twice (first at line "
                                 f"{self.single[name][1]})")
        self.single[name] = (value, no)

    @staticmethod
    def _dedupe(keys, values, lines, what, error):
        """Identical repeats (same id, same sharpness) kept once, as OpenSubdiv reads them;
        a repeat with another value is refused."""
        seen = {}
        keep = []
        for k, (key, val, no) in enumerate(zip(keys, values, lines)):
            if key in seen:
                first_val, first_no = seen[key]
                if val != first_val:
                    raise error(no, f"{what(key)} is given again with sharpness {val!r} (line "
                                    f"{first_no} gives {first_val!r})")
                continue
            seen[key] = (val, no)
            keep.append(k)
        return keep

    def tags(self, num_vertices, face_vertices, offsets):
        """The Tags (None when the file has no ``t`` line), checked against the cage."""
        if not (self.creases or self.corners or self.holes or self.single):
            return None
        pairs = [tuple(sorted(p)) for p in self.creases]
        keep_c = self._dedupe(pairs, self.crease_s, self.crease_lines,
                              lambda e: f"crease ({e[0]}, {e[1]})", self.error)
        keep_v = self._dedupe(self.corners, self.corner_s, self.corner_lines,
                              lambda v: f"corner {v}", self.error)
        keep_h = self._dedupe(self.holes, [0] * len(self.holes), self.hole_lines,
                              lambda f: f"hole {f}", self.error)
        lines = {"crease": [self.crease_lines[k] for k in keep_c],
                 "corner": [self.corner_lines[k] for k in keep_v],
                 "hole": [self.hole_lines[k] for k in keep_h]}
        single = {k: v for k, (v, _) in self.single.items()}
        try:
            tags = Tags(creases=np.array([self.creases[k] for k in keep_c], np.int64).reshape(-1, 2),
                        crease_sharpness=np.array([self.crease_s[k] for k in keep_c], np.float64),
                        corners=np.array([self.corners[k] for k in keep_v], np.int64),
                        corner_sharpness=np.array([self.corner_s[k] for k in keep_v], np.float64),
                        holes=np.array([self.holes[k] for k in keep_h], np.int64),
                        boundary=_BOUNDARY_CODES[single.get("interpolateboundary", 2)],
                        crease_method=single.get("creasemethod", "uniform"),
                        fvar_boundary=single.get("facevaryinginterpolateboundary"),
                        fvar_propagate_corners=single.get("facevaryingpropagatecorners"))
            tags.check(num_vertices, face_vertices, offsets)
        except TagError as exc:
            at = lines.get(exc.kind)
            if at and exc.index is not None and exc.index < len(at):
                no = at[exc.index]
            elif at:
                no = at[0]
            else:
                no = self.single.get(exc.kind, (None, None))[1]
            msg = str(exc)
            prefix = f"{exc.kind} {exc.index}:"
            if msg.startswith(prefix):  # "crease 3: ..." (its 4th entry) -> "tag 'crease': ..."
                msg = f"tag '{exc.kind}':" + msg[len(prefix):]
            raise (self.error(no, msg) if no is not None else CageError(f"{self.path}: {msg}")) \
                from None
        return tags


def _tag_lines(tags: Tags):
    """The ``t`` lines that give ``tags`` back (OpenSubdiv's shape syntax, 0-based ids)."""
    out = []
    if tags.boundary != "edge_only":
        out.append(f"t interpolateboundary 1/0/0 {_BOUNDARY_NUMBERS[tags.boundary]}")
    if tags.crease_method != "uniform":
        out.append(f"t creasemethod 0/0/1 {tags.crease_method}")
    if tags.fvar_boundary is not None:
        out.append(f"t facevaryinginterpolateboundary 1/0/0 {tags.fvar_boundary}")
    if tags.fvar_propagate_corners is not None:
        out.append(f"t facevaryingpropagatecorners 1/0/0 {tags.fvar_propagate_corners}")
    # one line per entry, one sharpness each: what every OpenSubdiv shape reader reads alike
    out.extend(f"t crease 2/1/0 {a} {b} {s!r}"
               for (a, b), s in zip(tags.creases.tolist(), tags.crease_sharpness.tolist()))
    out.extend(f"t corner 1/1/0 {v} {s!r}"
               for v, s in zip(tags.corners.tolist(), tags.corner_sharpness.tolist()))
    if tags.holes.size:
        out.append(f"t hole {tags.holes.size}/0/0 " + " ".join(map(str, tags.holes.tolist())))
    return out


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


# ----------------------------------------------------------------------------------------------
# Point sets (``ccjax project`` / ``ccjax fit``)
# ----------------------------------------------------------------------------------------------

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


def _decode(path, data, start=0, base=0, what="point file"):
    """Text of data[start:] (UTF-8, BOM dropped), or PointFileError naming the line."""
    try:
        return data[start:].decode("utf-8-sig")
    except UnicodeDecodeError as e:
        lineno = base + len(_LINE_BREAK_BYTES.findall(data, start, start + e.start)) + 1
        raise PointFileError(f"{_where(path, lineno)}: not a text {what} (byte "
                             f"{data[start + e.start]:#04x} is not UTF-8 text)") from None


def _ascii_tokens(line):
    """Tokens of a line split at spaces and tabs only (str.split would also split at U+2028,
    \\x1c and the like, which then pass unnoticed)."""
    return [t for t in line.replace("\t", " ").split(" ") if t]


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


def _format_floats(array):
    """Shortest round-trip (repr) text of every float64 value, row by row."""
    return [" ".join(map(repr, row)) for row in np.asarray(array, dtype=np.float64).tolist()]


def write_obj(path, cage: Cage, *, overwrite: bool = False, comment: str | None = None) -> None:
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
    if cage.tags is not None and not cage.tags.empty:
        out.extend(_tag_lines(cage.tags))
    out.append("")
    data = "\n".join(out).encode("utf-8")

    write_atomic(path, data, overwrite)
