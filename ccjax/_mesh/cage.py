"""The polygon cage: vertices plus faces of any degree, stored flat (CSR style).

A cage never goes through trimesh (which would triangulate its quads).
"""

import dataclasses
import numbers
from collections.abc import Sequence

import numpy as np
from numpy.typing import ArrayLike

from .._errors import CageError, TagError


def _is_real(dtype) -> bool:
    return dtype != bool and (np.issubdtype(dtype, np.integer) or np.issubdtype(dtype, np.floating))


def _real_array(value, what, item):
    """``value`` as a NumPy array of real numbers (integer or float dtype); CageError naming
    the first entry that is not one (a string, a complex number, a bool, None...)."""
    try:
        a = np.asarray(value)
    except (ValueError, TypeError) as exc:  # ragged nesting and the like
        raise CageError(f"{what} must be an array of real numbers ({exc})") from None
    if _is_real(a.dtype):
        return a
    entries = np.asarray(value, dtype=object)  # a list keeps its entries' own types
    for idx in np.ndindex(entries.shape):
        e = entries[idx]
        if isinstance(e, (bool, np.bool_)) or not isinstance(e, numbers.Real):
            where = f"{item} {idx[0]}" if idx else item
            raise CageError(f"{what}: {where} has {e!r} ({type(e).__name__}), not a real number")
    raise CageError(f"{what} must be real numbers, got dtype {a.dtype}")


def _ids(value, what):
    """(n,) int64 ids from an integer array, or from a float array of integral values.

    Returns (ids, None) or (None, (position, value)) for the first entry that is no integer id;
    bools, strings and the like raise CageError (``what`` names the array).
    """
    a = np.asarray(value)
    if a.size == 0:
        return np.zeros(0, np.int64), None
    if a.dtype == bool or not _is_real(a.dtype):
        raise CageError(f"{what} must be integers, got dtype {a.dtype}")
    a = a.reshape(-1)
    if np.issubdtype(a.dtype, np.floating):
        bad = np.flatnonzero(~(np.abs(a) < 2.0 ** 62) | (a != np.round(a)))
        if bad.size:
            return None, (int(bad[0]), float(a[bad[0]]))
    elif a.dtype == np.uint64:
        bad = np.flatnonzero(a >= 2 ** 62)
        if bad.size:
            return None, (int(bad[0]), int(a[bad[0]]))
    return a.astype(np.int64), None


def _checked_ids(value, what, offsets=None):
    """_ids or CageError naming the entry (and its face, given valid offsets)."""
    ids, bad = _ids(value, what)
    if bad is None:
        return ids
    k, x = bad
    where = f"{what}[{k}]"
    if offsets is not None and offsets.size and offsets[0] == 0 and k < offsets[-1]:
        where = f"face {int(np.searchsorted(offsets, k, side='right') - 1)}: {where}"
    raise CageError(f"{where} = {x!r} is not an integer id")


#: Sharpness at or above this is infinitely sharp (OpenSubdiv's ``Sdc::Crease::SHARPNESS_INFINITE``).
INFINITE_SHARPNESS = 10.0

BOUNDARY_RULES = ("edge_only", "edge_and_corner", "none")
CREASE_METHODS = ("uniform", "chaikin")


def _sharpness(value, n, kind):
    s = _real_array(value, f"{kind} sharpness", kind).astype(np.float64).reshape(-1)
    if s.size == 1 and n != 1:
        s = np.full(n, s[0])
    if s.size != n:
        raise TagError(f"{kind} sharpness: {s.size} values for {n} {kind}s (give one for all or "
                       f"one per {kind})", kind)
    bad = np.flatnonzero(~(s >= 0) | ~np.isfinite(s))
    if bad.size:
        k = int(bad[0])
        raise TagError(f"{kind} {k}: sharpness {float(s[k])!r} must be a finite number >= 0 (>= "
                       f"{INFINITE_SHARPNESS:g} is infinitely sharp)", kind, k)
    return s


def _first_duplicate(keys):
    """Index (in the given order) of the first entry whose key appeared before, or None."""
    if keys.size < 2:
        return None
    _, first = np.unique(keys, return_index=True)
    dup = np.setdiff1d(np.arange(keys.size), first)
    return int(dup[0]) if dup.size else None


@dataclasses.dataclass(frozen=True, eq=False)
class Tags:
    """OpenSubdiv-style tags of a cage (``Cage.tags``): creases, corners, holes and rules.

    Attributes (arrays read-only, stored sorted; what you give is validated against the cage):
        creases: (K, 2) int64 vertex pairs (lower id first), each an edge of the cage.
        crease_sharpness: (K,) float64 >= 0 per crease.
        corners: (M,) int64 vertex ids; corner_sharpness: (M,) float64 >= 0.
        holes: (H,) int64 face ids of faces that are not part of the surface (their
            vertices still shape their neighbours); not every face.
        boundary: 'edge_only' (the default: boundaries are B-spline curves, corners of one
            face are smoothed), 'edge_and_corner' (boundary vertices of one face are
            infinitely sharp corners) or 'none' (faces at a boundary vertex whose boundary
            edges are not all infinitely sharp are not part of the surface).
        crease_method: 'uniform' (sharpness drops by 1 per level) or 'chaikin'.
        fvar_boundary, fvar_propagate_corners: OpenSubdiv's face-varying (UV) options as
            read from ``t facevaryinginterpolateboundary`` / ``t facevaryingpropagatecorners``
            (int, or None when absent); stored only.

    Sharpness is a number >= 0; 0 is smooth, values >= ``INFINITE_SHARPNESS`` (10) are
    infinitely sharp (the number itself is kept, so files round-trip); semi-sharp values
    s in (0, 10) are sharp for s levels of refinement and then blend into smooth.
    """

    creases: np.ndarray
    crease_sharpness: np.ndarray
    corners: np.ndarray
    corner_sharpness: np.ndarray
    holes: np.ndarray
    boundary: str = "edge_only"
    crease_method: str = "uniform"
    fvar_boundary: int | None = None
    fvar_propagate_corners: int | None = None

    def __init__(self, creases: ArrayLike = (), crease_sharpness: ArrayLike = (),
                 corners: ArrayLike = (), corner_sharpness: ArrayLike = (), holes: ArrayLike = (),
                 boundary: str = "edge_only", crease_method: str = "uniform",
                 fvar_boundary: int | None = None,
                 fvar_propagate_corners: int | None = None) -> None:
        if boundary not in BOUNDARY_RULES:
            raise TagError(f"boundary rule {boundary!r} is not one of {', '.join(BOUNDARY_RULES)}",
                           "interpolateboundary")
        if crease_method not in CREASE_METHODS:
            raise TagError(f"crease method {crease_method!r} is not one of "
                           f"{', '.join(CREASE_METHODS)}", "creasemethod")
        for name, value in (("fvar_boundary", fvar_boundary),
                            ("fvar_propagate_corners", fvar_propagate_corners)):
            if value is not None and (isinstance(value, bool) or not isinstance(value, numbers.Integral)):
                raise TagError(f"{name} must be an int or None, got {value!r}", name)
        pairs = _checked_ids(np.asarray(creases).reshape(-1), "crease vertex ids")
        if pairs.size % 2:
            raise TagError(f"creases must be vertex pairs, got {pairs.size} ids", "crease")
        pairs = pairs.reshape(-1, 2)
        cs = _sharpness(crease_sharpness, len(pairs), "crease")
        vids = _checked_ids(corners, "corner vertex ids")
        vs = _sharpness(corner_sharpness, vids.size, "corner")
        hids = _checked_ids(holes, "hole face ids")
        for kind, ids in (("crease", pairs.reshape(-1)), ("corner", vids), ("hole", hids)):
            neg = np.flatnonzero(ids < 0)
            if neg.size:
                k = int(neg[0]) // (2 if kind == "crease" else 1)
                raise TagError(f"{kind} {k}: id {int(ids[neg[0]])} is negative", kind, k)
        same = np.flatnonzero(pairs[:, 0] == pairs[:, 1])
        if same.size:
            k = int(same[0])
            raise TagError(f"crease {k}: ({pairs[k, 0]}, {pairs[k, 1]}) is not an edge (the "
                           "same vertex twice)", "crease", k)
        lo, hi = pairs.min(axis=1), pairs.max(axis=1)
        big = int(max(hi.max(initial=0), 0)) + 1
        for kind, keys, show in (("crease", lo * big + hi, lambda k: f"edge ({lo[k]}, {hi[k]})"),
                                 ("corner", vids, lambda k: f"vertex {vids[k]}"),
                                 ("hole", hids, lambda k: f"face {hids[k]}")):
            k = _first_duplicate(keys)
            if k is not None:
                raise TagError(f"{kind} {k}: {show(k)} is given more than once", kind, k)
        order = np.lexsort((hi, lo))
        vorder = np.argsort(vids, kind="stable")
        horder = np.argsort(hids, kind="stable")
        # sorted position -> position as given, so that errors name the entry as given
        object.__setattr__(self, "_given", {"crease": order, "corner": vorder, "hole": horder})
        values = {"creases": np.stack([lo, hi], axis=1)[order].reshape(-1, 2),
                  "crease_sharpness": cs[order], "corners": vids[vorder],
                  "corner_sharpness": vs[vorder], "holes": hids[horder]}
        for name, value in values.items():
            value = np.array(value)
            value.setflags(write=False)
            object.__setattr__(self, name, value)
        object.__setattr__(self, "boundary", boundary)
        object.__setattr__(self, "crease_method", crease_method)
        object.__setattr__(self, "fvar_boundary", None if fvar_boundary is None else int(fvar_boundary))
        object.__setattr__(self, "fvar_propagate_corners",
                           None if fvar_propagate_corners is None else int(fvar_propagate_corners))

    @property
    def empty(self) -> bool:
        """No tag at all (the state of a cage read without ``t`` lines)."""
        return self == _NO_TAGS

    def _key(self):
        return (self.creases.tobytes(), self.crease_sharpness.tobytes(), self.corners.tobytes(),
                self.corner_sharpness.tobytes(), self.holes.tobytes(), self.boundary,
                self.crease_method, self.fvar_boundary, self.fvar_propagate_corners,
                self.creases.shape)

    def __eq__(self, other):
        return isinstance(other, Tags) and self._key() == other._key()

    def __hash__(self):
        return hash(self._key())

    def check(self, num_vertices: int, face_vertices: np.ndarray, face_offsets: np.ndarray) -> None:
        """TagError naming the first entry that does not fit the cage (unknown vertex,
        a crease pair that is no edge, an unknown face, every face a hole); entries are
        numbered as given to the constructor."""
        given = getattr(self, "_given", {})

        def error(msg, kind, k):
            k0 = int(given[kind][k]) if kind in given else k
            return TagError(f"{kind} {k0}: " + msg, kind, k0)

        for kind, ids in (("crease", self.creases.reshape(-1)), ("corner", self.corners)):
            bad = np.flatnonzero(ids >= num_vertices)
            if bad.size:
                k = int(bad[0]) // (2 if kind == "crease" else 1)
                raise error(f"vertex {int(ids[bad[0]])} is not a vertex of the cage (ids "
                            f"0..{num_vertices - 1})", kind, k)
        num_faces = len(face_offsets) - 1
        bad = np.flatnonzero(self.holes >= num_faces)
        if bad.size:
            k = int(bad[0])
            raise error(f"face {int(self.holes[k])} is not a face of the cage (ids "
                        f"0..{num_faces - 1})", "hole", k)
        if num_faces and self.holes.size == num_faces:
            raise TagError(f"every face ({num_faces}) is a hole: nothing is left of the surface",
                           "hole", 0)
        if self.creases.size:
            fv = np.asarray(face_vertices, np.int64)
            fo = np.asarray(face_offsets, np.int64)
            nxt = np.arange(fv.size) + 1
            ends = fo[1:] - 1
            nxt[ends] = fo[:-1]
            a, b = fv, fv[nxt]
            big = np.int64(num_vertices)
            edge_keys = np.unique(np.minimum(a, b) * big + np.maximum(a, b))
            keys = self.creases[:, 0] * big + self.creases[:, 1]
            missing = np.flatnonzero(~np.isin(keys, edge_keys))
            if missing.size:
                k = int(missing[0])
                raise error(f"vertices ({self.creases[k, 0]}, {self.creases[k, 1]}) are not "
                            "joined by an edge of the cage", "crease", k)

    def summary(self) -> str:
        """One line: counts per kind, sharpness range, rules."""
        parts = []
        for kind, n, s in (("crease", len(self.creases), self.crease_sharpness),
                           ("corner", len(self.corners), self.corner_sharpness)):
            if n:
                rng = f"{s.min():g}" if s.min() == s.max() else f"{s.min():g}..{s.max():g}"
                inf = int(np.sum(s >= INFINITE_SHARPNESS))
                parts.append(f"{n} {kind}{'s' if n != 1 else ''} (sharpness {rng}"
                             + (f", {inf} infinite" if inf else "") + ")")
        if self.holes.size:
            parts.append(f"{self.holes.size} hole{'s' if self.holes.size != 1 else ''}")
        parts.append(f"boundary {self.boundary}")
        if self.crease_method != "uniform":
            parts.append(f"crease method {self.crease_method}")
        if self.fvar_boundary is not None:
            parts.append(f"face-varying boundary {self.fvar_boundary}")
        if self.fvar_propagate_corners is not None:
            parts.append(f"face-varying propagate corners {self.fvar_propagate_corners}")
        return ", ".join(parts)


_NO_TAGS = None  # set below (Tags() needs the class)


@dataclasses.dataclass(frozen=True, eq=False)
class Cage:
    """A polygon cage.

    Attributes:
        vertices: (V, 3) float array of control points.
        face_vertices: (C,) int64 array, the vertex ids of every face corner,
            faces one after another, each listed counter-clockwise seen from
            outside. C is the total number of corners.
        face_offsets: (F + 1,) int64 array; face f has corners
            face_offsets[f] : face_offsets[f + 1].
        uvs: optional (T, 2) float array of texture coordinates.
        face_uvs: optional (C,) int64 array, per-corner indices into uvs (-1 on every corner
            of a face without UVs, ``uv_faces``)
            (face-varying UVs), same layout as face_vertices.
        tags: the :class:`Tags` (creases, corners, holes, boundary rule, crease
            method); an untagged cage has empty tags (``cage.tags.empty``).

    Build one with ``Cage(vertices, faces)`` where faces is a list of
    sequences of vertex ids, or with ``Cage.from_flat``.

    Ids (faces, face_vertices, face_offsets, face_uvs) must be integers: an
    integer array, or a float one whose values are all integral (``2.0``);
    ``0.5``, nan, bools and strings are refused. Vertices and uvs must be real
    numbers (no strings, bools or complex numbers). Every refusal is a
    CageError naming the face / vertex.
    """

    vertices: np.ndarray
    face_vertices: np.ndarray
    face_offsets: np.ndarray
    uvs: np.ndarray | None = None
    face_uvs: np.ndarray | None = None
    tags: Tags = None

    def __init__(self, vertices: ArrayLike, faces: Sequence[Sequence[int]] | None = None, *,
                 face_vertices: ArrayLike | None = None, face_offsets: ArrayLike | None = None,
                 uvs: ArrayLike | None = None, face_uvs: ArrayLike | None = None,
                 tags: Tags | None = None) -> None:
        if faces is not None:
            if face_vertices is not None or face_offsets is not None:
                raise CageError("give either faces or face_vertices/face_offsets, not both")
            checked = []
            for i, f in enumerate(faces):
                ids = np.asarray(f)
                if ids.dtype.kind != "i":  # signed integers need no checks
                    ids, bad = _ids(ids, f"face {i} vertex ids")
                    if bad is not None:
                        raise CageError(f"face {i}: vertex id {bad[1]!r} (corner {bad[0]}) is not "
                                        "an integer")
                checked.append(ids.reshape(-1))
            faces = checked
            sizes = np.array([len(f) for f in faces], dtype=np.int64)
            face_offsets = np.concatenate([[0], np.cumsum(sizes)]).astype(np.int64)
            face_vertices = (np.concatenate(faces) if faces else np.zeros(0, np.int64))
        if face_vertices is None or face_offsets is None:
            raise CageError("a cage needs faces")
        vertices = _real_array(vertices, "vertices", "vertex")
        if not np.issubdtype(vertices.dtype, np.floating):
            vertices = vertices.astype(np.float64)
        if vertices.ndim != 2 or vertices.shape[1] != 3:
            raise CageError(f"vertices must have shape (V, 3), got {vertices.shape}")
        face_offsets = _checked_ids(face_offsets, "face_offsets")
        face_vertices = _checked_ids(face_vertices, "face_vertices", face_offsets)
        if face_offsets.size < 1 or face_offsets[0] != 0 or face_offsets[-1] != face_vertices.size:
            raise CageError("face_offsets must start at 0 and end at len(face_vertices)")
        sizes = np.diff(face_offsets)
        if np.any(sizes < 3):
            bad = np.flatnonzero(sizes < 3)
            raise CageError(f"faces {bad[:10].tolist()} have fewer than 3 corners")
        if face_vertices.size and (face_vertices.min() < 0 or face_vertices.max() >= len(vertices)):
            bad = np.flatnonzero((face_vertices < 0) | (face_vertices >= len(vertices)))
            fids = np.searchsorted(face_offsets, bad, side="right") - 1
            raise CageError(
                f"faces {np.unique(fids)[:10].tolist()} use vertex ids outside 0..{len(vertices) - 1}")
        if uvs is not None:
            uvs = _real_array(uvs, "uvs", "uv").astype(np.float64).reshape(-1, 2)
            if face_uvs is None:
                raise CageError("uvs given without face_uvs")
            face_uvs = _checked_ids(face_uvs, "face_uvs", face_offsets)
            if face_uvs.shape != face_vertices.shape:
                raise CageError("face_uvs must have one entry per face corner")
            if face_uvs.size and (face_uvs.min() < -1 or face_uvs.max() >= len(uvs)):
                raise CageError("face_uvs index outside uvs (-1, for every corner of a face "
                                "without UVs, is the only negative id)")
            none = face_uvs < 0
            if none.any():  # a face has UVs on every corner or on none
                per_face = np.add.reduceat(none.astype(np.int64), face_offsets[:-1])
                mixed = np.flatnonzero((per_face > 0) & (per_face < sizes))
                if mixed.size:
                    raise CageError(f"faces {mixed[:10].tolist()} mix corners with and without "
                                    f"UVs (face_uvs -1): a face has UVs on every corner or on none")
        elif face_uvs is not None:
            raise CageError("face_uvs given without uvs")
        for name, value in (("vertices", vertices), ("face_vertices", face_vertices),
                            ("face_offsets", face_offsets), ("uvs", uvs), ("face_uvs", face_uvs)):
            if value is not None:
                value = np.array(value)  # own copy: nothing the user holds is aliased
                value.setflags(write=False)
            object.__setattr__(self, name, value)
        if tags is None:
            tags = _NO_TAGS
        elif isinstance(tags, dict):
            tags = Tags(**tags)
        elif not isinstance(tags, Tags):
            raise CageError(f"tags must be a ccjax.Tags or a dict of its fields, got "
                            f"{type(tags).__name__}")
        if tags is not _NO_TAGS:
            tags.check(len(vertices), face_vertices, face_offsets)
        object.__setattr__(self, "tags", tags)

    @classmethod
    def from_flat(cls, vertices, face_vertices, face_offsets, **kw):
        return cls(vertices, face_vertices=face_vertices, face_offsets=face_offsets, **kw)

    @property
    def uv_faces(self) -> np.ndarray | None:
        """(F,) bool: the faces that have UVs (None when the cage has none)."""
        if self.face_uvs is None:
            return None
        return self.face_uvs[self.face_offsets[:-1]] >= 0

    @property
    def num_vertices(self) -> int:
        return int(self.vertices.shape[0])

    @property
    def num_faces(self) -> int:
        return int(self.face_offsets.size - 1)

    @property
    def face_sizes(self) -> np.ndarray:
        """(F,) number of corners of every face."""
        return np.diff(self.face_offsets)

    @property
    def faces(self) -> list[np.ndarray]:
        """The faces as a list of vertex-id arrays (slow for big cages)."""
        return [self.face_vertices[a:b] for a, b in zip(self.face_offsets[:-1], self.face_offsets[1:])]

    def with_vertices(self, vertices: ArrayLike) -> "Cage":
        """The same topology (and UVs) with other vertex positions."""
        return Cage.from_flat(vertices, self.face_vertices, self.face_offsets,
                              uvs=self.uvs, face_uvs=self.face_uvs, tags=self.tags)

    def with_tags(self, tags: Tags | None = None, **changes) -> "Cage":
        """The same cage with other tags: ``tags`` (a Tags, a dict, or None for none), or
        the current tags with some fields replaced (``cage.with_tags(boundary='none')``)."""
        if changes:
            base = self.tags if tags is None else (Tags(**tags) if isinstance(tags, dict) else tags)
            fields = {f.name: getattr(base, f.name) for f in dataclasses.fields(Tags)}
            fields.update(changes)
            tags = Tags(**fields)
        return Cage.from_flat(self.vertices, self.face_vertices, self.face_offsets,
                              uvs=self.uvs, face_uvs=self.face_uvs, tags=tags)

    def __repr__(self):
        hist = np.bincount(self.face_sizes) if self.num_faces else np.zeros(0, int)
        kinds = ", ".join(f"{c} {'tri' if n == 3 else 'quad' if n == 4 else f'{n}-gon'}"
                          for n, c in enumerate(hist) if c)
        extra = "" if self.tags.empty else f"; tags: {self.tags.summary()}"
        return f"Cage({self.num_vertices} vertices, {self.num_faces} faces: {kinds}{extra})"


_NO_TAGS = Tags()
