"""Subdivision matrices of extraordinary-vertex configurations and their Jordan decomposition.

NumPy / SciPy only (no JAX). Used by ``precompute`` to write the shipped tables
and by ``ccjax._eigen.tables`` at run time, to complete the shipped tables when they
are loaded and to generate valences beyond the shipped range on the fly: one
code path for both.

Configurations (the conventions are spelled out in ``ccjax._eigen.tables``):

* ``interior`` valence N >= 3: the face (v0, e_0, f_0, e_1) at an interior
  vertex v0 of valence N, K = 2N + 8 points.
* ``boundary`` valence N >= 2, face index j in 0 .. floor(N/2) - 1: the face
  f_j at a boundary vertex with N - 1 faces around it, K = 2N + 6 (j = 0),
  2N + 7 (inner faces) or 9 (N = 2).
* ``dart`` valence N >= 3, face index k in 0 .. N - 1 (issue 16): the face (v0, e_0, f_0,
  e_1) at an interior vertex v0 of valence N whose ray k (v0 -> e_k) is an infinitely sharp
  edge and the only one at v0 (a dart: v0 keeps the smooth rule), continuing straight
  beyond e_k. K = 2N + 8, less the outer point beyond the crease where it runs along an edge
  of the face (k = 0: (2, -1); k = 1: (-1, 2)); the sub-patch along that edge takes phantom
  points across the crease, as at a boundary (each side of an infinitely sharp edge
  subdivides on its own).
* ``corner`` valence N >= 3, face index j in 0 .. N - 2: the face f_j of a sector of N - 1
  faces between two sharp (or boundary) edges at a sharp corner v0 (v' = v0 at every level):
  the boundary configuration with v0 pinned, K as there; no mirror rule (every j has its
  own configuration).
* ``cone`` valence N >= 3: the face at an interior vertex v0 of valence N that is a sharp
  corner with no sharp edge (an infinitely sharp vertex: v' = v0 at every level, the surface
  a cone point there): the interior configuration with v0 pinned, K = 2N + 8.

Nothing here is typed by hand. For every configuration the matrices A (K x K,
C1 = A C0), Abar (K + m, K: C1 followed by the m extra level-1 points that the
sub-patches need) and the picking matrices P_k (16 x (K + m), k = 1, 2, 3,
phantom rows extrapolating across the boundary) are read off one exact
Catmull-Clark step (``ccjax.refine``) of a canonical local mesh: N (interior)
or N - 1 (boundary) sectors, each a 3 x 3 block of quads, glued around v0.
The configuration uses the sectors' points up to distance 2 from v0; the third
row of quads is an extra ring, so every level-1 point read is computed with
the same rules as in any larger mesh (asserted: the rows read have no weight
outside the configuration's points).

The decomposition A = T J T^-1 follows Stam and Lacewell-Burley (DESIGN.md,
"Decomposing A"): S = U0 Lambda U0^-1 by ``numpy.linalg.eig`` (eigenvalues
sorted in decreasing order, eigenvectors made real, repeated semisimple
eigenvalues given an orthonormal basis, the eigenvalue-1 eigenvector exactly
all ones); where S is defective (a pair of eigenvalues with one eigenvector)
the two nearly parallel eigenvectors are replaced by the null vector v_r of
S - lambda_r I (SVD) and the generalised eigenvector w = pinv(S - lambda_r I) v_r,
with J[r, r+1] = 1; S12 = W1 Delta W1^-1 likewise; the columns of U1 solve
(S12 - lambda_i I) u_i = -S11 U0_i (+ u_(i-1) for the generalised column),
by the pseudo-inverse where lambda_i is also an eigenvalue of S12 (checked
consistent).
"""


import dataclasses
import functools

import numpy as np

from .._mesh.cage import Cage, CageError
from .._mesh.refine import refine  # the project's one implementation of the subdivision rules

# Grid coordinates (level-0 units of the face, v0 at (0, 0), u along the first
# edge): outer points of a configuration, in this order, where they exist.
OUTER = ((2, -1), (2, 0), (2, 1), (2, 2), (1, 2), (0, 2), (-1, 2))
# Extra level-1 points (level-1 grid units) that the sub-patches need beyond C1.
EXTRA = ((3, -1), (3, 0), (3, 1), (3, 2), (3, 3), (2, 3), (1, 3), (0, 3), (-1, 3))
# Level-1 grid offset of sub-patch k = 1, 2, 3 (its local (0, 0) corner).
SUBPATCH_OFFSET = ((1, 0), (1, 1), (0, 1))
# The 16 control points of a patch, row-major: index 4 * (j + 1) + (i + 1).
PATCH_GRID = tuple((i, j) for j in range(-1, 3) for i in range(-1, 3))
# Sector size of the canonical mesh: points up to distance 2 are used, 3 is the extra ring.
_SECTOR = 3

MIN_INTERIOR = 3
MIN_BOUNDARY = 2
KINDS = ("interior", "boundary", "dart", "corner", "cone")
SHARP_KINDS = ("dart", "corner", "cone")


def check_valence(kind: str, valence) -> int:
    """Validate (kind, valence); raises CageError (a ValueError) with the reason."""
    if kind not in KINDS:
        raise CageError(f"configuration kind must be one of {', '.join(map(repr, KINDS))}, "
                        f"got {kind!r}")
    if isinstance(valence, bool) or not isinstance(valence, (int, np.integer)):
        raise CageError(f"valence must be an integer, got {valence!r}")
    n = int(valence)
    if kind == "interior" and n < MIN_INTERIOR:
        raise CageError(
            f"interior vertices of valence {n} are not supported: the eigenbasis method needs "
            f"valence >= {MIN_INTERIOR} (at valence 2 the subdivision matrix is defective with "
            f"eigenvalue 1/8 of algebraic multiplicity 3 and geometric multiplicity 2, which this "
            f"Jordan construction does not cover)")
    if kind == "boundary" and n < MIN_BOUNDARY:
        raise CageError(f"boundary vertices have valence >= {MIN_BOUNDARY}, got {n}")
    if kind in SHARP_KINDS and n < 3:
        raise CageError(f"{kind} configurations have valence >= 3, got {n}"
                        + (" (a sharp corner with one face is a regular patch)"
                           if kind == "corner" else ""))
    return n


def num_faces(kind: str, valence: int) -> int:
    """Number of distinct face indices: 1 (interior), floor(N/2) (boundary), N (dart: the
    sharp ray) or N - 1 (corner: the face of the sector)."""
    return {"interior": 1, "boundary": valence // 2, "dart": valence,
            "corner": valence - 1, "cone": 1}[kind]


def face_type(kind: str, valence: int, face_index: int) -> str:
    """'interior', 'f0' (boundary face with one boundary edge), 'inner' or 'corner' (N = 2).

    Configurations of one type share S12 and hence W1 for every valence.
    """
    if kind in ("interior",) + SHARP_KINDS:
        return kind
    if valence == 2:
        return "corner"
    return "f0" if face_index == 0 else "inner"


# ----------------------------------------------------------------------------------------------
# The canonical local mesh and one subdivision step
# ----------------------------------------------------------------------------------------------

class _LocalMesh:
    """N (interior) or N - 1 (boundary) sectors of _SECTOR x _SECTOR quads around v0.

    Sector s has local coordinates (x, y), x along the edge v0 -> e_s, y along
    v0 -> e_(s+1) (counter-clockwise), its quad (x, y) .. (x+1, y+1) listed
    counter-clockwise; its point (x, 0) is sector s-1's (0, x). Rays (edges
    out of v0) are numbered 0 .. N-1, e_i the point at distance 1 on ray i and
    f_i the point (1, 1) of sector i.
    """

    def __init__(self, kind: str, valence: int, sharp_ray=None, pinned=False):
        """kind 'interior' or 'boundary'; sharp_ray: ray made infinitely sharp out to the
        mesh's edge (a dart at v0); pinned: v0 an infinitely sharp vertex (a corner)."""
        self.kind = kind
        self.N = valence
        self.nsect = valence if kind == "interior" else valence - 1
        self.sharp_ray = sharp_ray
        self.ids: dict = {}
        self._ring = self._ring_rows1 = None
        faces = []
        for s in range(self.nsect):
            for y in range(_SECTOR):
                for x in range(_SECTOR):
                    faces.append([self._vertex(s, x, y, create=True),
                                  self._vertex(s, x + 1, y, create=True),
                                  self._vertex(s, x + 1, y + 1, create=True),
                                  self._vertex(s, x, y + 1, create=True)])
        nv = len(self.ids)
        cage = Cage(np.zeros((nv, 3)), faces)
        tags = {}
        if sharp_ray is not None:
            ray = [self.ids[(0,)]] + [self.ids[("r", sharp_ray, x)] for x in range(1, _SECTOR + 1)]
            tags.update(creases=np.array([ray[:-1], ray[1:]]).T,
                        crease_sharpness=np.full(_SECTOR, 10.0))
        if pinned:
            tags.update(corners=np.array([self.ids[(0,)]]), corner_sharpness=np.array([10.0]))
        if tags:
            cage = cage.with_tags(**tags)
        ref = refine(cage, 1)
        topo = ref.topologies[0]
        self.matrix = ref.matrix.tocsr()
        self.F = topo.num_faces
        self.E = topo.num_edges
        self.V = nv
        self.edge_id = {(int(min(a, b)), int(max(a, b))): e for e, (a, b) in enumerate(topo.edges)}
        self.face_id = {frozenset(f): i for i, f in enumerate(faces)}
        # sanity: v0 has the requested valence and kind
        v0 = self.ids[(0,)]
        assert topo.vertex_valence[v0] == valence
        assert bool(topo.vertex_boundary[v0]) == (kind == "boundary")

    def _vertex(self, s, x, y, create=False):
        if x == 0 and y == 0:
            key = (0,)
        elif y == 0:
            key = ("r", self._ray(s), x)
        elif x == 0:
            key = ("r", self._ray(s + 1), y)
        else:
            key = ("s", s, x, y)
        if key not in self.ids:
            if not create:
                raise KeyError(key)
            self.ids[key] = len(self.ids)
        return self.ids[key]

    def _ray(self, i):
        return i % self.N if self.kind == "interior" else i

    def sector_exists(self, s):
        return self.kind == "interior" or 0 <= s < self.nsect

    def ring(self):
        """Vertex ids [v0, e_0, f_0, e_1, ..., ] (2N + 1 interior, 2N boundary)."""
        if self._ring is None:
            out = [self._vertex(0, 0, 0)]
            for i in range(self.nsect):
                out += [self._vertex(i, 1, 0), self._vertex(i, 1, 1)]
            if self.kind == "boundary":
                out.append(self._vertex(self.nsect - 1, 0, 1))
            self._ring = tuple(out)
        return list(self._ring)

    def ring_rows1(self):
        """Rows of the refinement matrix of the ring one level finer, in ring order (the
        same for every face of the mesh, so computed once)."""
        if self._ring_rows1 is None:
            ring = self.ring()
            v0 = ring[0]
            rows1 = [self.vertex_point(v0)]
            for i in range(self.nsect):
                e, f = self._vertex(i, 1, 0), self._vertex(i, 1, 1)
                e1 = self._vertex(i, 0, 1)
                rows1 += [self.edge_point(v0, e), self.face_point([v0, e, f, e1])]
            if self.kind == "boundary":
                rows1.append(self.edge_point(v0, ring[-1]))
            self._ring_rows1 = tuple(rows1)
        return list(self._ring_rows1)

    def grid0(self, j, a, b):
        """Vertex id at grid coordinates (a, b) of face j (level 0), None where none exists."""
        if a >= 0 and b >= 0:
            s, x, y = j, a, b
        elif a >= 0:  # b < 0: the sector before, clockwise
            s, x, y = j - 1, -b, a
        elif b >= 0:  # a < 0: the sector after, counter-clockwise
            s, x, y = j + 1, b, -a
        else:
            raise ValueError("the quadrant a < 0, b < 0 belongs to other sectors")
        if not self.sector_exists(s):
            return None
        if self.kind == "interior":
            s %= self.N
        if max(x, y) > _SECTOR:
            raise ValueError("outside the canonical mesh")
        return self._vertex(s, x, y)

    # rows of the refinement matrix ------------------------------------------------------
    def face_point(self, vids):
        return self.face_id[frozenset(vids)]

    def edge_point(self, a, b):
        return self.F + self.edge_id[(min(a, b), max(a, b))]

    def vertex_point(self, a):
        return self.F + self.E + a

    def level1(self, j, a, b):
        """Row of the refinement matrix of the level-1 point at level-1 grid (a, b) of face j."""
        ea, eb = a % 2 == 0, b % 2 == 0
        if ea and eb:
            p = self.grid0(j, a // 2, b // 2)
            return None if p is None else self.vertex_point(p)
        if ea or eb:
            if ea:
                p, q = self.grid0(j, a // 2, (b - 1) // 2), self.grid0(j, a // 2, (b + 1) // 2)
            else:
                p, q = self.grid0(j, (a - 1) // 2, b // 2), self.grid0(j, (a + 1) // 2, b // 2)
            return None if p is None or q is None else self.edge_point(p, q)
        lo_a, lo_b = (a - 1) // 2, (b - 1) // 2
        corners = [self.grid0(j, lo_a + da, lo_b + db)
                   for da, db in ((0, 0), (1, 0), (1, 1), (0, 1))]
        if any(c is None for c in corners):
            return None
        return self.face_point(corners)


@dataclasses.dataclass(frozen=True, eq=False)
class Configuration:
    """The subdivision and picking matrices of one configuration.

    Entries are dyadic rationals (exact in float64) except the interior vertex
    rule's weights (N - 2)/N, 1/N^2, 1/(4 N^2) (rounded; rows sum to 1 within 4e-15).

    Attributes:
        kind, valence, face_index, type: see ``face_type`` (dart: face_index is the sharp ray).
        K: number of control points; ns: size of S (2N + 1 interior, 2N boundary).
        outer: grid coordinates of the outer points present (a sub-tuple of OUTER).
        extra: level-1 grid coordinates of the extra rows of Abar (a sub-tuple of EXTRA).
        abar: Abar as a scipy CSR matrix (a few entries per row but the ring's: the dense
            form is K^2 numbers, 32 MB at a boundary vertex of valence 1000, for each face);
            Abar (K + m, K) and A (K, K): dense float64 views of it, formed on access.
        P: (3, 16, K + m) picking matrices.
        phantom: (3, 16) bool, True where the row of P_k extrapolates across the boundary.
    """

    kind: str
    valence: int
    face_index: int
    type: str
    K: int
    ns: int
    outer: tuple
    extra: tuple
    abar: object
    P: np.ndarray
    phantom: np.ndarray

    @functools.cached_property
    def Abar(self) -> np.ndarray:
        return self.abar.toarray()

    @property
    def A(self) -> np.ndarray:
        return self.Abar[:self.K]

    @property
    def S(self) -> np.ndarray:
        return self.abar[:self.ns, :self.ns].toarray()

    @property
    def S11(self) -> np.ndarray:
        return self.abar[self.ns:self.K, :self.ns].toarray()

    @property
    def S12(self) -> np.ndarray:
        return self.abar[self.ns:self.K, self.ns:self.K].toarray()


def _ring_grid(mesh: _LocalMesh, j: int):
    """Level-0 grid coordinates -> vertex id for the ring points around face j."""
    out = {}
    for (a, b) in ((0, 0), (1, 0), (1, 1), (0, 1), (-1, 1), (-1, 0), (0, -1), (1, -1)):
        p = mesh.grid0(j, a, b)
        if p is not None:
            out[(a, b)] = p
    return out


@functools.lru_cache(maxsize=4)
def _mesh(kind: str, valence: int, face_index: int = 0) -> _LocalMesh:
    if kind == "dart":
        return _LocalMesh("interior", valence, sharp_ray=face_index)
    if kind == "corner":
        return _LocalMesh("boundary", valence, pinned=True)
    if kind == "cone":
        return _LocalMesh("interior", valence, pinned=True)
    return _LocalMesh(kind, valence)


def check_face_index(kind: str, valence: int, face_index) -> int:
    nf = num_faces(kind, valence)
    if isinstance(face_index, bool) or not isinstance(face_index, (int, np.integer)) \
            or not 0 <= face_index < nf:
        extra = ""
        if kind == "boundary":
            extra = (f" (a boundary vertex of valence {valence} has faces f_0..f_{valence - 2}; "
                     f"face f_j with j > {(valence - 2) / 2:g} is the mirror image of face "
                     f"f_({valence - 2}-j): swap u and v and reverse the ring)")
        raise CageError(f"{kind} valence {valence} has face indices 0..{nf - 1}, "
                        f"got {face_index!r}{extra}")
    return int(face_index)


@functools.lru_cache(maxsize=16)
def configuration(kind: str, valence: int, face_index: int = 0) -> Configuration:
    """The configuration (kind, valence, face index): its exact A, Abar and P_k."""
    N = check_valence(kind, valence)
    j = check_face_index(kind, N, face_index)
    if kind == "dart":  # the face is always face 0; the index is the sharp ray
        return _configuration(_mesh(kind, N, j), 0, kind=kind, face_index=j)
    return _configuration(_mesh(kind, N), j, kind=kind)


def configurations(kind: str, valence: int) -> tuple:
    """All distinct configurations of (kind, valence): one (interior) or floor(N/2) (boundary)."""
    N = check_valence(kind, valence)
    return tuple(configuration(kind, N, j) for j in range(num_faces(kind, N)))


def _configuration(mesh: _LocalMesh, j: int, kind=None, face_index=None) -> Configuration:
    N, mkind = mesh.N, mesh.kind
    label = mkind if kind is None else kind
    face_index = j if face_index is None else face_index
    ring = mesh.ring()
    ns = len(ring)
    # a dart's crease along an edge of the face: the points beyond it are not this side's
    ray = mesh.sharp_ray

    def across(a, b):
        return (ray == 0 and b < 0) or (ray == 1 and a < 0)

    outer = tuple(c for c in OUTER if mesh.grid0(j, *c) is not None and not across(*c))
    cols0 = ring + [mesh.grid0(j, *c) for c in outer]
    K = len(cols0)
    assert len(set(cols0)) == K

    # level-1 configuration C1: the same points one level finer, in the same order
    rows1 = mesh.ring_rows1() + [mesh.level1(j, *c) for c in outer]

    # which level-1 grid points are C1 points: the ring around the face and the outer points
    grid1 = {}
    ring_index = {p: i for i, p in enumerate(ring)}
    for c, p in _ring_grid(mesh, j).items():
        grid1[c] = ring_index[p]
    for i, c in enumerate(outer):
        grid1[c] = ns + i
    for c, r in grid1.items():  # consistency of the two descriptions of C1
        assert mesh.level1(j, *c) == rows1[r], (label, N, j, c)
    extra = []
    for c in EXTRA:
        r = mesh.level1(j, *c)
        if r is not None and not across(*c):
            grid1[c] = K + len(extra)
            rows1.append(r)
            extra.append(c)
    extra = tuple(extra)

    Msub = mesh.matrix[rows1]  # (K + m, V) sparse
    inside = np.zeros(mesh.V, dtype=bool)
    inside[cols0] = True
    assert np.all(inside[Msub.indices[Msub.data != 0]]), \
        "a level-1 point depends on a point outside the configuration"
    abar = Msub[:, cols0].tocsr()
    abar.eliminate_zeros()
    assert abar[:ns, ns:].nnz == 0, "S must not depend on the outer points"

    # picking matrices, phantom rows extrapolating 2 p_boundary - p_inner
    P = np.zeros((3, 16, K + len(extra)))
    phantom = np.zeros((3, 16), dtype=bool)
    for k, (ox, oy) in enumerate(SUBPATCH_OFFSET):
        for g, (i, jj) in enumerate(PATCH_GRID):
            a, b = ox + i, oy + jj
            if (a, b) in grid1 and not across(a, b):
                P[k, g, grid1[(a, b)]] = 1.0
                continue
            phantom[k, g] = True
            # extrapolate across the boundary: p(-1) = 2 p(0) - p(1), perpendicular to it
            if b < 0 <= a:
                src = (((a, 0), 2.0), ((a, 1), -1.0))
            elif a < 0 <= b:
                src = (((0, b), 2.0), ((1, b), -1.0))
            else:
                raise AssertionError(f"unexpected missing point {(a, b)}")
            for c, w in src:
                P[k, g, grid1[c]] += w
    return Configuration(kind=label, valence=N, face_index=face_index,
                         type=face_type(label, N, face_index), K=K,
                         ns=ns, outer=outer, extra=extra, abar=abar, P=P, phantom=phantom)
