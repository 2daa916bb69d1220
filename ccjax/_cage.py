"""The polygon cage: vertices plus faces of any degree, stored flat (CSR style).

A cage never goes through trimesh (which would triangulate its quads).
"""

import dataclasses
import numbers

import numpy as np


class CageError(ValueError):
    """Raised for every invalid cage, malformed cage file or unsupported feature.

    The message names what is wrong and where (file and line, face / edge /
    vertex ids).  ``faces``: the 0-based ids of the faces the message names (the
    topology checks set it), so that a caller can name their lines in a file.
    """

    def __init__(self, *args, faces=()):
        super().__init__(*args)
        self.faces = tuple(int(f) for f in faces)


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
        face_uvs: optional (C,) int64 array, per-corner indices into uvs
            (face-varying UVs), same layout as face_vertices.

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

    def __init__(self, vertices, faces=None, *, face_vertices=None,
                 face_offsets=None, uvs=None, face_uvs=None):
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
            if face_uvs.size and (face_uvs.min() < 0 or face_uvs.max() >= len(uvs)):
                raise CageError("face_uvs index outside uvs")
        elif face_uvs is not None:
            raise CageError("face_uvs given without uvs")
        for name, value in (("vertices", vertices), ("face_vertices", face_vertices),
                            ("face_offsets", face_offsets), ("uvs", uvs), ("face_uvs", face_uvs)):
            if value is not None:
                value = np.array(value)  # own copy: nothing the user holds is aliased
                value.setflags(write=False)
            object.__setattr__(self, name, value)

    @classmethod
    def from_flat(cls, vertices, face_vertices, face_offsets, **kw):
        return cls(vertices, face_vertices=face_vertices, face_offsets=face_offsets, **kw)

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

    def with_vertices(self, vertices) -> "Cage":
        """The same topology (and UVs) with other vertex positions."""
        return Cage.from_flat(vertices, self.face_vertices, self.face_offsets,
                              uvs=self.uvs, face_uvs=self.face_uvs)

    def __repr__(self):
        hist = np.bincount(self.face_sizes) if self.num_faces else np.zeros(0, int)
        kinds = ", ".join(f"{c} {'tri' if n == 3 else 'quad' if n == 4 else f'{n}-gon'}"
                          for n, c in enumerate(hist) if c)
        return f"Cage({self.num_vertices} vertices, {self.num_faces} faces: {kinds})"
