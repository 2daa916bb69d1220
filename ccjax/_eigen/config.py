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


def check_valence(kind: str, valence) -> int:
    """Validate (kind, valence); raises CageError (a ValueError) with the reason."""
    if kind not in ("interior", "boundary"):
        raise CageError(f"configuration kind must be 'interior' or 'boundary', got {kind!r}")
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
    return n


def num_faces(kind: str, valence: int) -> int:
    """Number of distinct face indices: 1 (interior) or floor(N/2) (boundary)."""
    return 1 if kind == "interior" else valence // 2


def face_type(kind: str, valence: int, face_index: int) -> str:
    """'interior', 'f0' (boundary face with one boundary edge), 'inner' or 'corner' (N = 2).

    Configurations of one type share S12 and hence W1 for every valence.
    """
    if kind == "interior":
        return "interior"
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

    def __init__(self, kind: str, valence: int):
        self.kind = kind
        self.N = valence
        self.nsect = valence if kind == "interior" else valence - 1
        self.ids: dict = {}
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
        out = [self._vertex(0, 0, 0)]
        for i in range(self.nsect):
            out += [self._vertex(i, 1, 0), self._vertex(i, 1, 1)]
        if self.kind == "boundary":
            out.append(self._vertex(self.nsect - 1, 0, 1))
        return out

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
        kind, valence, face_index, type: see ``face_type``.
        K: number of control points; ns: size of S (2N + 1 interior, 2N boundary).
        outer: grid coordinates of the outer points present (a sub-tuple of OUTER).
        extra: level-1 grid coordinates of the extra rows of Abar (a sub-tuple of EXTRA).
        A: (K, K) float64; Abar: (K + m, K); P: (3, 16, K + m) picking matrices.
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
    A: np.ndarray
    Abar: np.ndarray
    P: np.ndarray
    phantom: np.ndarray

    @property
    def S(self):
        return self.A[:self.ns, :self.ns]

    @property
    def S11(self):
        return self.A[self.ns:, :self.ns]

    @property
    def S12(self):
        return self.A[self.ns:, self.ns:]


def _ring_grid(mesh: _LocalMesh, j: int):
    """Level-0 grid coordinates -> vertex id for the ring points around face j."""
    out = {}
    for (a, b) in ((0, 0), (1, 0), (1, 1), (0, 1), (-1, 1), (-1, 0), (0, -1), (1, -1)):
        p = mesh.grid0(j, a, b)
        if p is not None:
            out[(a, b)] = p
    return out


@functools.lru_cache(maxsize=4)
def _mesh(kind: str, valence: int) -> _LocalMesh:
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
    return _configuration(_mesh(kind, N), j)


def configurations(kind: str, valence: int) -> tuple:
    """All distinct configurations of (kind, valence): one (interior) or floor(N/2) (boundary)."""
    N = check_valence(kind, valence)
    return tuple(configuration(kind, N, j) for j in range(num_faces(kind, N)))


def _configuration(mesh: _LocalMesh, j: int) -> Configuration:
    N, kind = mesh.N, mesh.kind
    ring = mesh.ring()
    ns = len(ring)
    outer = tuple(c for c in OUTER if mesh.grid0(j, *c) is not None)
    cols0 = ring + [mesh.grid0(j, *c) for c in outer]
    K = len(cols0)
    assert len(set(cols0)) == K

    # level-1 configuration C1: the same points one level finer, in the same order
    v0 = ring[0]
    rows1 = [mesh.vertex_point(v0)]
    for i in range(mesh.nsect):
        e, f = mesh._vertex(i, 1, 0), mesh._vertex(i, 1, 1)
        e1 = mesh._vertex(i, 0, 1)
        rows1 += [mesh.edge_point(v0, e), mesh.face_point([v0, e, f, e1])]
    if kind == "boundary":
        rows1.append(mesh.edge_point(v0, ring[-1]))
    rows1 += [mesh.level1(j, *c) for c in outer]

    # which level-1 grid points are C1 points: the ring around the face and the outer points
    grid1 = {}
    ring_index = {p: i for i, p in enumerate(ring)}
    for c, p in _ring_grid(mesh, j).items():
        grid1[c] = ring_index[p]
    for i, c in enumerate(outer):
        grid1[c] = ns + i
    for c, r in grid1.items():  # consistency of the two descriptions of C1
        assert mesh.level1(j, *c) == rows1[r], (kind, N, j, c)
    extra = []
    for c in EXTRA:
        r = mesh.level1(j, *c)
        if r is not None:
            grid1[c] = K + len(extra)
            rows1.append(r)
            extra.append(c)
    extra = tuple(extra)

    Msub = mesh.matrix[rows1]  # (K + m, V) sparse
    inside = np.zeros(mesh.V, dtype=bool)
    inside[cols0] = True
    assert np.all(inside[Msub.indices[Msub.data != 0]]), \
        "a level-1 point depends on a point outside the configuration"
    Abar = Msub[:, cols0].toarray()
    A = Abar[:K]
    assert not np.any(A[:ns, ns:]), "S must not depend on the outer points"

    # picking matrices, phantom rows extrapolating 2 p_boundary - p_inner
    P = np.zeros((3, 16, K + len(extra)))
    phantom = np.zeros((3, 16), dtype=bool)
    for k, (ox, oy) in enumerate(SUBPATCH_OFFSET):
        for g, (i, jj) in enumerate(PATCH_GRID):
            a, b = ox + i, oy + jj
            if (a, b) in grid1:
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
    return Configuration(kind=kind, valence=N, face_index=j, type=face_type(kind, N, j), K=K,
                         ns=ns, outer=outer, extra=extra, A=A, Abar=Abar, P=P, phantom=phantom)


# ----------------------------------------------------------------------------------------------
# Decomposition
# ----------------------------------------------------------------------------------------------

_CLUSTER = 1e-6  # eigenvalues closer than this are examined as one cluster
_DEGENERATE = 1e-9  # a cluster this tight with independent eigenvectors is one repeated eigenvalue


def _snap_dyadic(x, tol, max_power=12):
    """x rounded to the nearest k / 2^p (p <= max_power) if that is within tol, else x."""
    for p in range(max_power + 1):
        d = np.round(x * 2.0 ** p) / 2.0 ** p
        if abs(d - x) <= tol:
            return float(d)
    return float(x)


def _real_vector(v):
    """A real vector spanning the same line as the complex eigenvector v (of a real eigenvalue)."""
    k = int(np.argmax(np.abs(v)))
    v = v * (np.abs(v[k]) / v[k])
    return v.real


def _canonical_sign(U, pairs=()):
    """Flip columns so that each one's largest entry in magnitude is positive (Jordan pairs too)."""
    U = U.copy()
    skip = {r + 1 for r in pairs}
    for c in range(U.shape[1]):
        if c in skip:
            continue
        if U[int(np.argmax(np.abs(U[:, c]))), c] < 0:
            U[:, c] *= -1.0
            if c in pairs:
                U[:, c + 1] *= -1.0
    return U


def eig_decomposition(M, *, exact_dyadic=False):
    """Real Jordan decomposition M = U J U^-1 with at most 2 x 2 Jordan blocks.

    Returns (lam, U, jordan): lam (n,) real eigenvalues in decreasing order,
    U (n, n) real (unit columns, except that a generalised eigenvector w keeps
    the scale fixed by (M - lam_r I) w = v_r), and jordan, a tuple of the
    indices r with J[r, r+1] = 1. A cluster of (numerically) equal eigenvalues
    with independent eigenvectors gets an orthonormal basis of its
    eigenspace; a pair with one eigenvector gets the null vector v_r of
    M - lam_r I (SVD) and w = pinv(M - lam_r I) v_r, the shortest solution.
    exact_dyadic: every eigenvalue is known to be k / 2^p (the small blocks
    S12): snap to it.
    """
    M = np.asarray(M, dtype=np.float64)
    n = M.shape[0]
    scale = max(1.0, float(np.abs(M).sum(1).max()))
    lam, V = np.linalg.eig(M)
    order = np.lexsort((-lam.imag, -lam.real))
    lam, V = lam[order], V[:, order]
    vals, cols, jordan = [], [], []
    i = 0
    while i < n:
        j = i + 1
        while j < n and abs(lam[j] - lam[j - 1]) < _CLUSTER:
            j += 1
        cl = lam[i:j]
        Vc = V[:, i:j]
        m = j - i
        if m == 1:
            if abs(cl[0].imag) > 1e-10:
                raise ValueError(f"complex eigenvalue {cl[0]} (not expected for these matrices)")
            x = cl[0].real
            vals.append(0.0 if abs(x) < 1e-15 * scale else x)  # interior N = 3: exactly 0
            cols.append(_real_vector(Vc[:, 0]))
            i = j
            continue
        mean = float(cl.real.mean())
        spread = float(np.abs(cl - mean).max())
        sv = np.linalg.svd(Vc / np.linalg.norm(Vc, axis=0), compute_uv=False)
        independent = sv[-1] > 1e-2 * sv[0]  # clearly independent computed eigenvectors
        if independent and spread < _DEGENERATE:
            # one repeated, semisimple eigenvalue: orthonormal real basis of its eigenspace
            lam_c = _snap_dyadic(mean, 1e-13)
            span = np.concatenate([Vc.real, Vc.imag], axis=1)
            uu, sr, _ = np.linalg.svd(span / np.linalg.norm(span, axis=0).clip(1e-300),
                                      full_matrices=False)
            if m < sr.size and sr[m] > 1e-6 * sr[0]:
                raise ValueError(f"eigenvalue cluster {cl}: no real eigenbasis")
            basis = uu[:, :m]
            vals += [lam_c] * m
            cols += [basis[:, c] for c in range(m)]
        elif independent:
            # close but distinct eigenvalues: keep them apart
            if np.abs(cl.imag).max() > 1e-10:
                raise ValueError(f"complex eigenvalues {cl} (not expected for these matrices)")
            for c in range(m):
                vals.append(cl[c].real)
                cols.append(_real_vector(Vc[:, c]))
        elif m == 2:
            # nearly parallel eigenvectors: decide from the singular values of M - lam I at
            # the (dyadic, where it is one) eigenvalue whether this is a Jordan block
            lam_r = _snap_dyadic(mean, 1e-7)
            u_, s_, vh = np.linalg.svd(M - lam_r * np.eye(n))
            if s_[-1] < 1e-12 * scale and s_[-2] > 1e-8 * scale:
                # defective pair: one eigenvector v_r, generalised eigenvector w (shortest)
                v = vh[-1]
                w = vh[:-1].T @ ((u_[:, :-1].T @ v) / s_[:-1])
                jordan.append(len(vals))
                vals += [lam_r, lam_r]
                cols += [v, w]
            elif s_[-2] < 1e-12 * scale and s_[-3] > 1e-8 * scale:
                # semisimple after all: the null space of M - lam I
                vals += [lam_r, lam_r]
                cols += [vh[-2], vh[-1]]
            else:
                raise ValueError(f"eigenvalues {cl}: singular values {s_[-3:]} of M - lam I "
                                 f"show neither a 2 x 2 Jordan block nor a double eigenvalue")
        else:
            raise ValueError(f"eigenvalue cluster {cl} with dependent eigenvectors: not a case "
                             f"this construction handles")
        i = j
    lam = np.array(vals)
    U = np.stack(cols, axis=1)
    if exact_dyadic:
        snapped = np.array([_snap_dyadic(x, 1e-10) for x in lam])
        if np.any(snapped != lam) and not np.allclose(snapped, lam, atol=1e-10):
            raise ValueError("eigenvalues are not dyadic rationals")
        lam = snapped
    U = _canonical_sign(U, tuple(jordan))
    return lam, U, tuple(jordan)


def jordan_matrix(lam, jordan):
    J = np.diag(np.asarray(lam, dtype=np.float64))
    for r in jordan:
        J[r, r + 1] = 1.0
    return J


# ----------------------------------------------------------------------------------------------
# Structured decompositions of S (high valences): O(N^2) instead of dense eig's O(N^3)
# ----------------------------------------------------------------------------------------------
#
# Interior: S is block-circulant over the N sectors (e_i, f_i) after v0. A discrete Fourier
# transform over the sectors splits it into a 3 x 3 block (frequency 0, with v0) and one 2 x 2
# block S_w = sum_k C_k omega^(k w) per frequency w (C_k the 2 x 2 block coupling sector 0 to
# sector k, omega = exp(2 pi i / N)). A complex eigenvector z of S_w gives the ring vector
# x_i = z omega^(w i); its real and imaginary parts (cosine / sine modes) are two orthonormal
# real eigenvectors of the same eigenvalue, which is also that of frequency N - w. Modes of
# distinct frequencies are orthogonal, so U0^T U0 is block diagonal over the frequencies (3, 4
# or 2 columns each) and U0^-1 (by a thin QR of each frequency's columns) costs O(N^2).
#
# Boundary: with B = (v0, e_0, e_(N-1)) and I = (f_0, e_1, f_1, ..., e_(N-2), f_(N-2)) (ring
# positions 2 .. 2N-2), S = [[S_BB, 0], [S_IB, S_II]] (the boundary rules use no inner point).
# S_II is diagonalised by sine modes at angles theta_j = pi j / (N - 1): e_i = sin(i theta_j)
# (j = 1 .. N-2, zero at both boundary edges) and f_i = sin((i + 1/2) theta_j) (j = 1 .. N-1),
# each pair spanning an invariant 2-space (j = N-1: f only, 1 x 1). With P the orthonormal sine
# basis, S_II = P blockdiag(B_j) P^T, so (S_II - mu I)^-1 = P (B - mu I)^-1 P^T in O(N^2). The
# eigenvectors of S are (0, y) for the eigenpairs of S_II and (x_B, y) with
# y = -(S_II - mu I)^-1 S_IB x_B for the three eigenpairs of S_BB (mu = 1, 1/2, 1/4). Where mu
# is also an eigenvalue of S_II (1/4 always, from j = N-1; 1/2 for odd N, from j = (N-1)/2) the
# pair is either semisimple (an orthonormal basis of the 2-dimensional eigenspace) or a 2 x 2
# Jordan block, decided by whether the left eigenvector of S_II annihilates S_IB x_B; the
# Jordan pair is built exactly as the dense route builds it: v_r the unit null vector (0, y)
# and w the shortest solution of (S - lambda_r I) w = v_r. U0 = [[X, 0], [Y, V]] (rows B / I,
# columns with / without a B part) is block triangular with V = P C, C block diagonal, so U0^-1
# also costs O(N^2).
#
# Nothing about the rules is assumed without a check: the block-circulant / block-triangular
# pattern and the block-diagonality of S_II in the sine basis are verified on the generated S,
# and so are the final residual |S U0 - U0 J| and U0^-1 U0 = I (on a random probe). Any failure
# raises _StructureError and decompose_s falls back to the dense route.

#: valences above this are decomposed with the structured route by default (valence_arrays,
#: decompose_s). It equals the shipped range, so ``python -m precompute`` reproduces the shipped
#: file with the dense route it was made with.
DENSE_MAX = 50


class _StructureError(ValueError):
    """S does not have the structure the fast route relies on (decompose_s falls back)."""


def _sparse(M):
    import scipy.sparse as sp
    return sp.csr_matrix(M)


def _finish(S, lam, U, Uinv, pairs, semisimple_ok):
    """Sort decreasingly, snap equal eigenvalues, canonical signs; check the residuals.

    lam, U, Uinv in construction order; pairs: construction indices (v, w) of Jordan pairs
    (eigenvalues already equal). Returns (lam, U0, jordan, U0inv) in eig_decomposition's form.
    """
    n = len(lam)
    scale = max(1.0, float(np.abs(S).sum(1).max()))
    order = np.argsort(-lam, kind="stable")
    lam, U, Uinv = lam[order], U[:, order], Uinv[order]
    pos = np.empty(n, np.int64)
    pos[order] = np.arange(n)
    jordan = []
    for v, w in pairs:
        r = int(pos[v])
        if pos[w] != r + 1:
            raise _StructureError("Jordan pair not adjacent after sorting")
        jordan.append(r)
    # groups of equal eigenvalues: one snapped value, orthonormal vectors (checked). Distinct
    # eigenvalues closer than _CLUSTER (high valences: the modes theta_j near 0 crowd together)
    # are kept apart, as eig_decomposition keeps apart a close pair with independent vectors.
    gaps = np.abs(np.diff(lam))
    i = 0
    lam = lam.copy()
    in_pair = set(jordan) | {r + 1 for r in jordan}
    while i < n:
        j = i + 1
        while j < n and gaps[j - 1] < _DEGENERATE:
            j += 1
        if j - i > 1:
            members = set(range(i, j))
            if members & in_pair:
                if members != {jordan[0], jordan[0] + 1} or len(jordan) != 1:
                    raise _StructureError("Jordan pair inside a larger cluster")
                lam[i:j] = _snap_dyadic(float(lam[i:j].mean()), 1e-7)
            else:
                g = U[:, i:j].T @ U[:, i:j]
                if np.abs(g - np.eye(j - i)).max() > 1e-12 or not semisimple_ok:
                    raise _StructureError("repeated eigenvalue without an orthonormal basis")
                lam[i:j] = _snap_dyadic(float(lam[i:j].mean()), 1e-13)
        elif abs(lam[i]) < 1e-15 * scale:
            lam[i] = 0.0  # interior N = 3: exactly 0, as in eig_decomposition
        i = j
    # canonical signs (the Jordan partner follows its eigenvector)
    sign = np.ones(n)
    skip = {r + 1 for r in jordan}
    big = U[np.argmax(np.abs(U), axis=0), np.arange(n)]
    for c in np.flatnonzero(big < 0):
        if c in skip:
            continue
        sign[c] = -1.0
        if c in jordan:
            sign[c + 1] = -1.0
    U = U * sign[None, :]
    Uinv = Uinv * sign[:, None]
    # checks: S U = U J (sparse S) and Uinv U = I on a probe
    Ss = _sparse(S)
    SU = np.asarray(Ss @ U)
    UJ = U * lam[None, :]
    for r in jordan:
        UJ[:, r + 1] += U[:, r]
    res = np.abs(SU - UJ).max() / max(1.0, np.abs(U).max())
    x = np.random.default_rng(0).standard_normal(n)
    probe = np.abs(Uinv @ (U @ x) - x).max() / np.abs(x).max()
    if not (res < 1e-12 * scale and probe < 1e-10):
        raise _StructureError(f"structured decomposition fails its checks (residual {res:.1e}, "
                              f"inverse {probe:.1e})")
    return lam, U, tuple(jordan), Uinv


def _interior_structured(S, N):
    n = 2 * N + 1
    if S.shape != (n, n):
        raise _StructureError("S has the wrong size")
    tol = 8 * np.finfo(float).eps * max(1.0, float(np.abs(S).max()))
    Ssec = S[1:, 1:].reshape(N, 2, N, 2).transpose(0, 2, 1, 3)  # block (i, k)
    C = Ssec[0]  # (N, 2, 2): C_k couples sector 0 to sector k
    shift = (np.arange(N)[None, :] - np.arange(N)[:, None]) % N
    col0 = S[1:, 0].reshape(N, 2)
    row0 = S[0, 1:].reshape(N, 2)
    if np.abs(Ssec - C[shift]).max() > tol or np.abs(col0 - col0[0]).max() > tol \
            or np.abs(row0 - row0[0]).max() > tol:
        raise _StructureError("interior S is not block-circulant over the sectors")
    ks = np.flatnonzero(np.any(C != 0, axis=(1, 2)))
    ksigned = np.where(ks > N // 2, ks - N, ks)
    W = N // 2 + 1  # frequencies 0 .. floor(N/2)
    w = np.arange(W)
    # S_w = sum_k C_k omega^(k w), angles reduced exactly in integers
    ang = 2.0 * np.pi * (np.outer(w, ksigned) % N) / N  # (W, nk)
    Sw = np.einsum("wk,kab->wab", np.exp(1j * ang), C[ks].astype(complex))
    nyq = N % 2 == 0  # frequency N/2 is real: one real mode per eigenvector
    i_s = np.arange(N)
    lam_list, cols = [], []
    freq = []  # frequency of every column (columns of distinct frequencies are orthogonal)
    # frequency 0, with v0: S restricted to the orthonormal basis (v0, (1, 0) tiled / sqrt(N),
    # (0, 1) tiled / sqrt(N)) is B0 (balanced: the sqrt(N) factors on both sides)
    B0 = np.zeros((3, 3))
    B0[0, 0] = S[0, 0]
    B0[0, 1:] = np.sqrt(N) * row0[0]
    B0[1:, 0] = np.sqrt(N) * col0[0]
    B0[1:, 1:] = Sw[0].real
    mu0, V0 = np.linalg.eig(B0)
    if np.abs(mu0.imag).max() > 1e-12 or np.abs(np.diff(np.sort(mu0.real))).min() < _CLUSTER:
        raise _StructureError("frequency-0 block has complex or repeated eigenvalues")
    V0 = V0.real / np.linalg.norm(V0.real, axis=0)  # unit columns in the orthonormal basis
    for a in range(3):
        c, z = V0[0, a], V0[1:, a] / np.sqrt(N)
        freq.append(0)
        lam_list.append(mu0[a].real)
        cols.append(np.concatenate([[c], np.tile(z, N)]))
    # frequencies 1 .. floor(N/2)
    if W > 1:
        mu, Z = np.linalg.eig(Sw[1:])  # (W-1, 2), (W-1, 2, 2)
        if np.abs(mu.imag).max() > 1e-12:
            raise _StructureError("complex eigenvalues in a frequency block")
        mu = mu.real
        for wi in range(1, W):
            last = nyq and wi == N // 2
            Zw, muw = Z[wi - 1], mu[wi - 1]
            if abs(muw[0] - muw[1]) < _CLUSTER:
                # a double eigenvalue inside one block: it must be a scalar block
                m = float(muw.mean())
                if np.abs(Sw[wi] - m * np.eye(2)).max() > 1e-12:
                    raise _StructureError("defective frequency block")
                Zw = np.eye(2, dtype=complex)
                muw = np.array([m, m])
            phase = np.exp(2j * np.pi * ((wi * i_s) % N) / N)  # omega^(w i)
            for a in range(2):
                x = (phase[:, None] * Zw[:, a][None, :]).reshape(-1)  # (2N,) e_i, f_i interleaved
                parts = [x.real] if last else [x.real, x.imag]
                for p in parts:
                    u = np.concatenate([[0.0], p])
                    freq.append(wi)
                    lam_list.append(muw[a])
                    cols.append(u / np.linalg.norm(u))
    lam = np.array(lam_list)
    U = np.stack(cols, axis=1)
    if U.shape != (n, n):
        raise _StructureError("wrong number of modes")
    # U^-1 = (U^T U)^-1 U^T with U^T U block diagonal over the frequencies (the two
    # eigenvectors of one block S_w are not orthogonal, S_w being non-Hermitian); per
    # frequency U_g = Q R (thin QR, not the normal equations: no squared condition number)
    # gives the rows R^-1 Q^T
    Uinv = np.empty((n, n))
    freq = np.array(freq)
    for wi in range(W):
        g = np.flatnonzero(freq == wi)
        if wi == 0:  # U_g = Q0 V0 with Q0 the orthonormal basis above: rows V0^-1 Q0^T
            V0inv = np.linalg.inv(V0)
            Uinv[g] = np.concatenate(
                [V0inv[:, :1], np.tile(V0inv[:, 1:] / np.sqrt(N), (1, N))], axis=1)
            continue
        Q, Rg = np.linalg.qr(U[:, g])
        Uinv[g] = np.linalg.solve(Rg, Q.T)
    return _finish(S, lam, U, Uinv, pairs=(), semisimple_ok=True)


def _sine_basis(N):
    """Orthonormal sine modes of the inner chain I (2N - 3 points) and their block structure.

    Returns P (nI, nI) and the column indices (e_cols, f_cols) of the 2 x 2 blocks j = 1..N-2
    and last (j = N - 1, f only). I-local index: f_i -> 2 i, e_i -> 2 i - 1.
    """
    nI = 2 * N - 3
    P = np.zeros((nI, nI))
    L = 4 * (N - 1)  # angles pi m / (2 (N - 1)) with m reduced mod 4 (N - 1)
    i_e = np.arange(1, N - 1)
    i_f = np.arange(0, N - 1)
    for j in range(1, N):
        if j < N - 1:
            m = (2 * i_e * j) % L
            P[2 * i_e - 1, 2 * (j - 1)] = np.sin(np.pi * m / (2 * (N - 1)))
        m = ((2 * i_f + 1) * j) % L
        c = 2 * (j - 1) + 1 if j < N - 1 else nI - 1
        P[2 * i_f, c] = np.sin(np.pi * m / (2 * (N - 1)))
    P /= np.linalg.norm(P, axis=0)[None, :]
    e_cols = np.arange(0, 2 * (N - 2), 2)
    return P, e_cols, e_cols + 1, nI - 1


def _boundary_structured(S, N):
    n = 2 * N
    if S.shape != (n, n) or N < 2:
        raise _StructureError("S has the wrong size")
    Bi = np.array([0, 1, n - 1])
    Ii = np.arange(2, n - 1)
    nI = n - 3
    if np.any(S[np.ix_(Bi, Ii)] != 0):
        raise _StructureError("boundary rows depend on inner points")
    SBB = S[np.ix_(Bi, Bi)]
    SIB = S[np.ix_(Ii, Bi)]
    SII = _sparse(S[np.ix_(Ii, Ii)])
    P, ec, fc, lc = _sine_basis(N)
    SP = np.asarray(SII @ P)
    nb = len(ec)
    # the 2 x 2 blocks B_j = P_j^T S_II P_j, and the check S_II P = P blockdiag(B)
    Bj = np.empty((nb, 2, 2))
    for a, ca in enumerate((ec, fc)):
        for b, cb in enumerate((ec, fc)):
            Bj[:, a, b] = np.einsum("ij,ij->j", P[:, ca], SP[:, cb])
    blast = float(P[:, lc] @ SP[:, lc])
    R = SP.copy()
    R[:, ec] -= P[:, ec] * Bj[:, 0, 0] + P[:, fc] * Bj[:, 1, 0]
    R[:, fc] -= P[:, ec] * Bj[:, 0, 1] + P[:, fc] * Bj[:, 1, 1]
    R[:, lc] -= P[:, lc] * blast
    if np.abs(R).max() > 1e-13 * max(1.0, float(np.abs(S).max())):
        raise _StructureError("S_II is not block-diagonal in the sine basis")
    # eigenpairs of S_II in P coordinates: d (nI,), block id, coefficient 2-vectors
    if nb:
        dj, Ej = np.linalg.eig(Bj)
        if np.abs(dj.imag).max() > 1e-12 or np.abs(dj[:, 0] - dj[:, 1]).min() < _CLUSTER:
            raise _StructureError("complex or repeated eigenvalues in a sine block")
        dj, Ej = dj.real, Ej.real
        Ejinv = np.linalg.inv(Ej)
    else:
        dj = np.zeros((0, 2))
        Ej = Ejinv = np.zeros((0, 2, 2))

    def solve_shifted(q, mu, drop=None):
        """P-coordinates t of (S_II - mu I)^+ applied to P-coordinates q; drop = (block, k)
        (or 'last') is the singular mode, left out (its component of q must be ~0)."""
        t = np.zeros(nI)
        if nb:
            qe = np.stack([q[ec], q[fc]], axis=1)  # (nb, 2)
            g = np.einsum("jab,jb->ja", Ejinv, qe)  # eigen coordinates
            den = dj - mu
            if drop is not None and drop != "last":
                den[drop] = np.inf
            g = g / den
            te = np.einsum("jab,jb->ja", Ej, g)
            t[ec], t[fc] = te[:, 0], te[:, 1]
        t[lc] = 0.0 if drop == "last" else q[lc] / (blast - mu)
        return t

    muB, XB = np.linalg.eig(SBB)
    if np.abs(muB.imag).max() > 1e-12:
        raise _StructureError("complex eigenvalues of S_BB")
    muB, XB = muB.real, XB.real
    lam_list, cols = [], []
    coef = {}  # construction column -> (P coordinate vector) for the I-type columns
    pairs = []
    btype = []
    used = set()  # S_II modes already placed (as part of a coincident pair)

    def add_I(d, t):
        sup = np.flatnonzero(t)  # one sine block: 1 or 2 coordinates
        y = P[:, sup] @ t[sup]
        nrm = np.linalg.norm(y)
        u = np.zeros(n)
        u[Ii] = y / nrm
        coef[len(cols)] = t / nrm
        lam_list.append(d)
        cols.append(u)

    for a in range(3):
        mu, xb = float(muB[a]), XB[:, a]
        q = P.T @ (SIB @ xb)  # P coordinates of S_IB x_B
        near_b = np.flatnonzero(np.abs(dj - mu).min(axis=1) < _CLUSTER) if nb else []
        hit = None
        if abs(blast - mu) < _CLUSTER:
            hit = "last"
        if len(near_b):
            if hit is not None or len(near_b) > 1:
                raise _StructureError("eigenvalue of S_BB shared by several modes of S_II")
            jb = int(near_b[0])
            hit = (jb, int(np.argmin(np.abs(dj[jb] - mu))))
        if hit is None:
            y = P @ solve_shifted(-q, mu)
            u = np.zeros(n)
            u[Bi], u[Ii] = xb, y
            btype.append(len(cols))
            lam_list.append(mu)
            cols.append(u / np.linalg.norm(u))
            continue
        d = blast if hit == "last" else float(dj[hit])
        if abs(d - mu) >= _DEGENERATE:
            raise _StructureError("eigenvalues closer than 1e-6 but not equal")
        lam_r = _snap_dyadic(0.5 * (mu + d), 1e-7)
        # right / left eigenvector of S_II for this mode, in P coordinates
        er = np.zeros(nI)
        el = np.zeros(nI)
        if hit == "last":
            er[lc] = el[lc] = 1.0
        else:
            jb, k = hit
            er[ec[jb]], er[fc[jb]] = Ej[jb, :, k]
            el[ec[jb]], el[fc[jb]] = Ejinv[jb, k, :]
        used.add(hit)
        drop = hit if hit == "last" else hit
        s_ = float(el @ q) / (np.linalg.norm(el) * max(np.linalg.norm(q), 1e-300))
        if abs(s_) < 1e-10:
            # semisimple: (0, y_j) and the eigenvector (x_B, y), orthonormalised
            add_I(lam_r, er)
            v1 = cols[-1]
            y = P @ solve_shifted(-q, lam_r, drop)
            u = np.zeros(n)
            u[Bi], u[Ii] = xb, y
            u -= (u @ v1) * v1
            btype.append(len(cols))
            lam_list.append(lam_r)
            cols.append(u / np.linalg.norm(u))
        elif abs(s_) > 1e-6:
            # 2 x 2 Jordan block: v = (0, y_j) unit, w the shortest solution of (S - lam) w = v
            add_I(lam_r, er)
            v = cols[-1]
            p = coef[len(cols) - 1]  # P coordinates of v's I part
            cc = float(el @ p) / float(el @ q)
            t = solve_shifted(p - cc * q, lam_r, drop)
            wv = np.zeros(n)
            wv[Bi], wv[Ii] = cc * xb, P @ t
            wv -= (wv @ v) * v
            btype.append(len(cols))
            pairs.append((len(cols) - 1, len(cols)))
            lam_list.append(lam_r)
            cols.append(wv)
        else:
            raise _StructureError(f"eigenvalue {mu}: neither semisimple nor a clear Jordan block")
    # the remaining eigenpairs of S_II: (0, y)
    for jb in range(nb):
        for k in range(2):
            if (jb, k) in used:
                continue
            t = np.zeros(nI)
            t[ec[jb]], t[fc[jb]] = Ej[jb, :, k]
            add_I(float(dj[jb, k]), t)
    if "last" not in used:
        t = np.zeros(nI)
        t[lc] = 1.0
        add_I(blast, t)
    lam = np.array(lam_list)
    U = np.stack(cols, axis=1)
    if U.shape != (n, n) or len(btype) != 3:
        raise _StructureError("wrong number of modes")
    # U = [[X, 0], [Y, V]] (rows B / I, columns btype / itype), V = P C with C block diagonal
    bset = set(btype)
    itype = np.array([c for c in range(n) if c not in bset])
    bt = np.array(btype)
    if np.any(U[np.ix_(Bi, itype)] != 0):
        raise _StructureError("inner modes with a boundary part")
    Cm = np.stack([coef[c] for c in itype], axis=1)  # (nI, nI) P coordinates, block diagonal
    # invert C blockwise: group rows (P columns) by block
    Cinv = np.zeros((nI, nI))
    block = np.empty(nI, np.int64)  # sine block of every P coordinate
    block[ec], block[fc], block[lc] = np.arange(nb), np.arange(nb), nb
    nzr, nzc = np.nonzero(Cm)
    col_block = np.full(nI, -1)
    col_block[nzc] = block[nzr]
    if np.any(block[nzr] != col_block[nzc]):
        raise _StructureError("inner modes are not block-diagonal in the sine basis")
    groups = [np.array([ec[jb], fc[jb]]) for jb in range(nb)] + [np.array([lc])]
    cols_of = [[] for _ in range(nb + 1)]
    for c in range(nI):
        cols_of[col_block[c]].append(c)
    for b_, rows in enumerate(groups):
        cs = np.array(cols_of[b_])
        if len(cs) != len(rows):
            raise _StructureError("inner modes are not block-diagonal in the sine basis")
        Cinv[np.ix_(cs, rows)] = np.linalg.inv(Cm[np.ix_(rows, cs)])
    Vinv = np.asarray(_sparse(Cinv) @ P.T)  # (nI, nI)
    X = U[np.ix_(Bi, bt)]
    Y = U[np.ix_(Ii, bt)]
    Xinv = np.linalg.inv(X)
    Uinv = np.zeros((n, n))
    Uinv[np.ix_(bt, Bi)] = Xinv
    Uinv[np.ix_(itype, Ii)] = Vinv
    Uinv[np.ix_(itype, Bi)] = -Vinv @ (Y @ Xinv)
    return _finish(S, lam, U, Uinv, pairs=pairs, semisimple_ok=True)


def structured_decomposition(S, kind, valence):
    """(lam, U, jordan, Uinv) of S by the structured route (same form as eig_decomposition,
    plus U^-1); raises _StructureError where S lacks the structure (see the section comment)."""
    S = np.asarray(S, dtype=np.float64)
    if kind == "interior":
        return _interior_structured(S, int(valence))
    return _boundary_structured(S, int(valence))


@dataclasses.dataclass(frozen=True, eq=False)
class ValenceDecomposition:
    """S = U0 Lambda U0^-1 for one (kind, valence): shared by all its face indices."""

    kind: str
    valence: int
    lam: np.ndarray  # (ns,)
    U0: np.ndarray  # (ns, ns), column 0 exactly all ones
    U0inv: np.ndarray
    jordan: tuple  # r with J[r, r+1] = 1 (indices into lam)


@dataclasses.dataclass(frozen=True, eq=False)
class TypeDecomposition:
    """S12 = W1 Delta W1^-1 for one configuration type (shared by all valences)."""

    type: str
    mu: np.ndarray  # (K - ns,)
    W1: np.ndarray
    W1inv: np.ndarray


def decompose_s(S, kind, valence, method="auto") -> ValenceDecomposition:
    """S = U0 J U0^-1 for (kind, valence).

    method: 'dense' (numpy.linalg.eig and the Jordan repair, ``eig_decomposition``),
    'structured' (the block-circulant / sine-mode route, O(N^2); raises if S lacks the
    structure) or 'auto' (structured above DENSE_MAX, falling back to dense if its checks
    fail; dense up to DENSE_MAX, the shipped range).
    """
    if method not in ("auto", "dense", "structured"):
        raise ValueError(f"method must be 'auto', 'dense' or 'structured', got {method!r}")
    U0inv = None
    if method == "structured" or (method == "auto" and valence > DENSE_MAX):
        try:
            lam, U0, jordan, U0inv = structured_decomposition(S, kind, valence)
        except _StructureError:
            if method == "structured":
                raise
    if U0inv is None:
        lam, U0, jordan = eig_decomposition(S)
    if abs(lam[0] - 1.0) > 1e-12 or (len(lam) > 1 and lam[1] > 1.0 - 1e-9) or 0 in jordan:
        raise ValueError(f"{kind} valence {valence}: eigenvalue 1 is not simple and dominant")
    u = U0[:, 0] / U0[0, 0]
    if np.abs(u - 1.0).max() > 1e-10:
        raise ValueError("the eigenvalue-1 eigenvector is not constant")
    lam[0] = 1.0
    if U0inv is None:
        U0[:, 0] = 1.0
        U0inv = np.linalg.inv(U0)
    else:
        U0inv[0] *= U0[0, 0]  # column 0 scaled by 1 / U0[0, 0]: row 0 of the inverse by U0[0, 0]
        U0[:, 0] = 1.0
    return ValenceDecomposition(kind=kind, valence=valence, lam=lam, U0=U0,
                                U0inv=U0inv, jordan=jordan)


def decompose_s12(S12, type_) -> TypeDecomposition:
    mu, W1, jordan = eig_decomposition(S12, exact_dyadic=True)
    if jordan:
        raise ValueError(f"S12 of {type_} configurations is defective")
    return TypeDecomposition(type=type_, mu=mu, W1=W1, W1inv=np.linalg.inv(W1))


def solve_u1(S11, S12, lam, U0, jordan, mu):
    """Columns of U1: (S12 - lam_i I) u_i = -S11 U0_i (+ u_(i-1) for the column after v_r).

    Where lam_i is also an eigenvalue of S12 (1/8 and 1/16 at some valences)
    the system is singular and is solved with the pseudo-inverse; the residual
    is checked, so a system without an exact solution (a Jordan chain across
    the two blocks) raises instead of giving a wrong T.
    """
    m, ns = S11.shape
    lam = np.asarray(lam, dtype=np.float64)
    rhs = -S11 @ U0  # (m, ns)
    I = np.eye(m)
    dist = np.abs(lam[:, None] - np.asarray(mu)[None, :])  # (ns, m)
    shared = dist.min(1) < 1e-9
    generalised = np.zeros(ns, dtype=bool)
    generalised[[r + 1 for r in jordan]] = True
    U1 = np.zeros((m, ns))
    plain = ~shared & ~generalised
    if plain.any():
        Mb = S12[None] - lam[plain, None, None] * I  # (p, m, m)
        U1[:, plain] = np.linalg.solve(Mb, rhs[:, plain].T[..., None])[..., 0].T
    for i in np.flatnonzero(shared | generalised):
        b = rhs[:, i] + (U1[:, i - 1] if generalised[i] else 0.0)
        if shared[i]:
            mu_i = mu[int(np.argmin(dist[i]))]
            u_, s_, vh = np.linalg.svd(S12 - mu_i * I)
            keep = s_ > 1e-10 * s_[0]
            u = vh[keep].T @ ((u_[:, keep].T @ b) / s_[keep])
            res = np.abs((S12 - lam[i] * I) @ u - b).max()
            if res > 1e-11 * max(1.0, np.abs(b).max(), np.abs(u).max()):
                raise ValueError(f"eigenvalue {lam[i]} is shared by S and S12 and the system for "
                                 f"U1 has no solution (residual {res:.2e}): A is more defective "
                                 f"than this construction handles")
        else:
            u = np.linalg.solve(S12 - lam[i] * I, b)
        U1[:, i] = u
    return U1


# ----------------------------------------------------------------------------------------------
# What the table file holds, and completing a table from it
# ----------------------------------------------------------------------------------------------

# A configuration of each type, whose S12 (identical for the whole type) gives W1.
TYPE_REFERENCE = {"interior": ("interior", 5, 0), "f0": ("boundary", 5, 0),
                  "inner": ("boundary", 5, 1), "corner": ("boundary", 2, 0)}
TYPES = tuple(TYPE_REFERENCE)


def valence_arrays(kind: str, valence: int, method: str = "auto") -> dict:
    """The decomposition of S for (kind, valence): {'lam', 'U0', 'jordan', 'U0inv'}.

    This (numpy.linalg.eig and the Jordan repair up to DENSE_MAX, the structured
    O(N^2) route beyond: see ``decompose_s``) is the only step whose result
    depends on the LAPACK build (the basis of a repeated eigenvalue is not
    unique); everything else is completed from it by ``complete``. The table
    file stores lam, U0 and jordan; U0inv is returned so that the loader need
    not invert U0 (O(N^3)) for valences generated on the fly.
    """
    N = check_valence(kind, valence)
    S = configuration(kind, N, 0).S
    dec = decompose_s(S, kind, N, method=method)
    return {"lam": dec.lam, "U0": dec.U0, "jordan": np.array(dec.jordan, dtype=np.int64),
            "U0inv": dec.U0inv}


def type_arrays(type_: str) -> dict:
    """The decomposition of S12 shared by every configuration of one type: {'mu', 'W1'}."""
    S12 = configuration(*TYPE_REFERENCE[type_]).S12
    dec = decompose_s12(S12, type_)
    return {"mu": dec.mu, "W1": dec.W1}


def complete(kind: str, valence: int, face_index: int, lam, U0, jordan, mu, W1,
             check: bool = True, U0inv=None) -> dict:
    """Everything the evaluator needs for one configuration, from the two decompositions.

    Returns a dict: eigenvalues (K,) in decreasing order, jordan (int r with
    J[r, r+1] = 1, or -1), T and Tinv (K, K), G (3, 16, K) = P_k Abar T,
    order (K,): column i of the result is column order[i] of the block form
    T = [[U0, 0], [U1, W1]], and the blocks U0inv, L (= -W1^-1 U1 U0^-1),
    W1inv of T^-1. Column 0 (eigenvalue 1) of T is exactly all ones and
    G[:, :, 0] exactly 1.0.

    check: verify that U0 and W1 decompose this configuration's S and S12
    (catches tables made for other subdivision matrices or mangled data).
    U0inv: inv(U0) if the caller has it (it is shared by all faces of a valence).
    """
    cfg = configuration(kind, valence, face_index)
    ns, K = cfg.ns, cfg.K
    lam = np.asarray(lam, dtype=np.float64)
    mu = np.asarray(mu, dtype=np.float64)
    U0 = np.asarray(U0, dtype=np.float64)
    W1 = np.asarray(W1, dtype=np.float64)
    jordan = tuple(int(r) for r in np.asarray(jordan).reshape(-1))
    if lam.shape != (ns,) or U0.shape != (ns, ns) or mu.shape != (K - ns,) \
            or W1.shape != (K - ns, K - ns):
        raise ValueError(f"{kind} valence {valence}: decomposition arrays have the wrong shapes")
    if len(jordan) > 1:
        raise ValueError("more than one Jordan block is not supported")
    if check:
        # S U0 - U0 J with S sparse and J applied as a column scaling: O(N^2), not O(N^3)
        UJ = U0 * lam[None, :]
        for r in jordan:
            UJ[:, r + 1] += U0[:, r]
        res_s = np.abs(_sparse(cfg.S) @ U0 - UJ).max() / max(1.0, np.abs(U0).max())
        res_w = np.abs(cfg.S12 @ W1 - W1 * mu[None, :]).max() / max(1.0, np.abs(W1).max())
        if not (res_s < 1e-10 and res_w < 1e-12) or lam[0] != 1.0 or np.any(U0[:, 0] != 1.0):
            raise ValueError(f"{kind} valence {valence}: the stored decomposition does not "
                             f"decompose this configuration's S / S12 (residuals {res_s:.1e}, "
                             f"{res_w:.1e})")
    U0inv = np.linalg.inv(U0) if U0inv is None else np.asarray(U0inv, dtype=np.float64)
    W1inv = np.linalg.inv(W1)
    U1 = solve_u1(cfg.S11, cfg.S12, lam, U0, jordan, mu)
    if np.abs(U1[:, 0] - 1.0).max() > 1e-12:
        raise ValueError("the eigenvalue-1 column of U1 is not all ones")
    U1[:, 0] = 1.0
    L = -W1inv @ (U1 @ U0inv)
    T = np.zeros((K, K))
    T[:ns, :ns], T[ns:, :ns], T[ns:, ns:] = U0, U1, W1
    Tinv = np.zeros((K, K))
    Tinv[:ns, :ns], Tinv[ns:, :ns], Tinv[ns:, ns:] = U0inv, L, W1inv
    ev = np.concatenate([lam, mu])
    # G = P_k Abar T, contracted as (P_k Abar) T: 48 rows instead of K + m (O(K^2))
    G = ((cfg.P.reshape(48, -1) @ cfg.Abar) @ T).reshape(3, 16, K)
    # decreasing eigenvalues over the whole of A; stable, so a Jordan pair stays adjacent
    order = np.argsort(-ev, kind="stable")
    r = -1
    if jordan:
        r = int(np.flatnonzero(order == jordan[0])[0])
        assert order[r + 1] == jordan[0] + 1
    assert order[0] == 0 and ev[0] == 1.0
    G = G[:, :, order]
    G[:, :, 0] = 1.0
    return {"eigenvalues": ev[order], "jordan": r, "T": T[:, order], "Tinv": Tinv[order],
            "G": G, "order": order, "U0inv": U0inv, "L": L, "W1inv": W1inv}
