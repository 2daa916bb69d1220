"""OpenSubdiv tag lines (``t NAME ...``) of an OBJ file: reading them into ``Tags`` and writing
them back (see ``obj`` for the format)."""

import re

import numpy as np

from .._errors import CageError, TagError
from .cage import Tags
from .text import _FLOAT, _INT, _numbered_lines, _where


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
