"""The polygon cage: vertices plus faces of any degree, stored flat (CSR style).

A cage never goes through trimesh (which would triangulate its quads).
"""

import dataclasses

import numpy as np


class CageError(ValueError):
    """Raised for every invalid cage, malformed cage file or unsupported feature.

    The message names what is wrong and where (file and line, face / edge /
    vertex ids).
    """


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
            faces = [np.asarray(f, dtype=np.int64).reshape(-1) for f in faces]
            sizes = np.array([len(f) for f in faces], dtype=np.int64)
            face_offsets = np.concatenate([[0], np.cumsum(sizes)]).astype(np.int64)
            face_vertices = (np.concatenate(faces) if faces else np.zeros(0, np.int64))
        if face_vertices is None or face_offsets is None:
            raise CageError("a cage needs faces")
        vertices = np.asarray(vertices)
        if not np.issubdtype(vertices.dtype, np.floating):
            vertices = vertices.astype(np.float64)
        if vertices.ndim != 2 or vertices.shape[1] != 3:
            raise CageError(f"vertices must have shape (V, 3), got {vertices.shape}")
        face_vertices = np.asarray(face_vertices, dtype=np.int64).reshape(-1)
        face_offsets = np.asarray(face_offsets, dtype=np.int64).reshape(-1)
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
            uvs = np.asarray(uvs, dtype=np.float64).reshape(-1, 2)
            if face_uvs is None:
                raise CageError("uvs given without face_uvs")
            face_uvs = np.asarray(face_uvs, dtype=np.int64).reshape(-1)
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
