"""Eigenbasis tables for exact evaluation at extraordinary vertices: load once, validate.

NumPy only (no JAX). ``interior_table(N)`` and ``boundary_table(N, j)`` return
an ``EigenTable``; the shipped file ``_data/eigentables_v1.npz`` covers
interior valences 3..MAX_SHIPPED_INTERIOR and boundary valences
2..MAX_SHIPPED_BOUNDARY, and higher valences are generated on the fly by
``ccjax._eigen`` (``config``, ``decompose``) with the same code (cached per process; beyond the
shipped range S is decomposed by the structured O(N^2) route of ``ccjax._eigen.structured``:
about 0.1 s for valence 200, ~1 s at 1000). Every table is completed from the file by
that code, once per process (``functools.lru_cache``).

THE CONTRACT WITH THE EVALUATOR
===============================

Grid coordinates. A configuration is a quad face (v0, v1, v2, v3) with the
extraordinary vertex v0 at ptex (0, 0), u towards v1, v towards v3. In a
regular grid v0 = (0, 0), v1 = (1, 0), v2 = (1, 1), v3 = (0, 1), and the 16
control points of a patch sit at (i, j), i, j in {-1, 0, 1, 2} (i along u),
in row-major order: index 4 * (j + 1) + (i + 1). The rows of ``G[k]`` use this
order, for the sub-patch's own 4 x 4 grid (axes parallel to the face's u, v).

Ring order around v0 (counter-clockwise seen from outside, the order of
``Topology.vertex_fan``):

* interior, valence N >= 3, K = 2N + 8:
  C0 = [v0, e_0, f_0, e_1, f_1, ..., e_(N-1), f_(N-1), o_0 .. o_6]; e_0 = v1,
  f_0 = v2, e_1 = v3, f_1 the far corner of the next face counter-clockwise
  ((-1, 1) in a regular grid), e_2 = (-1, 0), ...; sector i is the face
  (v0, e_i, f_i, e_(i+1)), so e_(N-1) = (0, -1) and f_(N-1) = (1, -1). The
  outer points are at grid positions
  OUTER = [(2, -1), (2, 0), (2, 1), (2, 2), (1, 2), (0, 2), (-1, 2)]
  ((2, -1) is the far corner of the face (f_(N-1), (2, -1), (2, 0), v1)).
* boundary, valence N >= 2 (N - 1 faces f_0 .. f_(N-2) around v0, the fan
  starting at the face whose edge v0 -> e_0 is a boundary edge):
  ring = [v0, e_0, f_0, e_1, f_1, ..., f_(N-2), e_(N-1)] (2N points; e_0 and
  e_(N-1) lie on the boundary), followed by the outer points of the face.
  Face index j (0 <= j <= floor(N/2) - 1) is the face f_j = (v0, e_j, f_j,
  e_(j+1)) with u towards e_j and v towards e_(j+1); its outer points are
  the entries of OUTER that exist, in that order: j = 0 (boundary along its
  v = 0 edge) lacks (2, -1) (K = 2N + 6); inner faces 1 <= j <= N - 3 have
  all 7 (K = 2N + 7); N = 2 (a corner: f_0 has boundary edges at v = 0 and
  u = 0) lacks (2, -1) and (-1, 2) (K = 9). The ring is the same for every
  face index (only the outer points follow the face), so it is always listed
  from e_0.
* Mirror rule (boundary): a face f_m with m > (N - 2) / 2 is evaluated with
  the table of j = N - 2 - m as the mirror image: gather its points as if it
  had its own table and reverse both lists, i.e. ring' = [v0, e_(N-1),
  f_(N-2), e_(N-2), ..., f_0, e_0] (ring'[1:] = ring[1:][::-1]) and the outer
  points at the face's own grid positions OUTER read backwards ((-1, 2),
  (0, 2), (1, 2), (2, 2), (2, 1), (2, 0), (2, -1), those that exist), then
  evaluate the table at (u', v') = (v, u). So d/du of the face is d/dv' of the
  table (second derivatives likewise) and du x dv flips sign. In particular
  f_(N-2) is f_0 with u and v swapped (for N = 3 there is only f_0 and its
  mirror f_1); for even N the middle face f_((N-2)/2) has its own table
  (j = (N-2)/2 < floor(N/2)) and is not mirrored.
* Phantom points: where a sub-patch's 4 x 4 grid reaches beyond the boundary
  (j = 0: the row below v = 0 of sub-patch 1; N = 2: also the column left of
  u = 0 of sub-patch 3), its rows of G extrapolate 2 p_b - p_i
  perpendicular to the boundary (p_b on the boundary, p_i one step inside),
  so the limit boundary is the cubic B-spline of the boundary vertices. This
  is already folded into G; the evaluator does nothing special.

Sub-patches and levels. With n = floor(min(-log2 u, -log2 v)) + 1 (an integer;
compute it from frexp, never from a float log), u' = 2^(n-1) u, v' = 2^(n-1) v:
k = 1 if u' >= 1/2 > v' with t = (2u' - 1, 2v'); k = 2 if both >= 1/2 with
t = (2u' - 1, 2v' - 1); k = 3 otherwise with t = (2u', 2v' - 1). The control
points of sub-patch k at level n are G[k-1] J^(n-1) Chat0, Chat0 = Tinv @ C0
(K x 3), and the surface is b(t) . G[k-1] J^(n-1) Chat0 with b the 16 uniform
bicubic B-spline basis functions in the order above. J = diag(eigenvalues),
plus J[r, r+1] = 1 where jordan = r >= 0: then
[J^(n-1) Chat0]_r = lambda_r^(n-1) Chat0_r + (n-1) lambda_r^(n-2) Chat0_(r+1)
(the second term is 0 for n = 1). Use integer powers (interior N = 3 has an
eigenvalue exactly 0: 0^0 = 1). Each derivative in u or v multiplies by 2^n.
Column 0: eigenvalues[0] == 1.0 exactly, its eigenvector T[:, 0] is exactly
all ones and G[:, :, 0] == 1.0 exactly, so Chat0[0] = Tinv[0] @ C0 is the
limit point of v0 and the eigenfunction x_0 is the constant 1 (its
derivatives are exactly zero: the evaluator may add Chat0[0] to the position
and skip column 0 in derivatives). Every other eigenvalue is < 1 in modulus.

Ordering. eigenvalues are sorted in decreasing order over the whole of A
(stable, so a Jordan pair stays adjacent); T, Tinv and G are permuted alike.
``order`` maps back to the block form T = [[U0, 0], [U1, W1]] (column i of
T is block column order[i]). At most one 2 x 2 Jordan block occurs (checked
to valence 360): boundary N = 0 or 2 mod 4: r = N, lambda_r = 1/4; N = 1
mod 4: r = (N-1)/2, lambda_r = 1/2; N = 3 mod 4 and interior: none (-1).
Several eigenvalues are repeated but semisimple (interior pairs; boundary
1/2 and 1/4 at some valences; 1/8 and 1/16 shared by S and S12): they need
nothing special.

File format (version 1): a zip of .npy arrays read with
``np.load(allow_pickle=False)``:
``format_version`` (int64), ``checksum`` (str: sha256 over every other
array's name, dtype, shape and bytes, sorted by name), ``max_interior``,
``max_boundary`` (int64), ``generator`` (str, informational);
per type t in interior, f0, inner, corner: ``S12_<t>_mu`` (m,),
``S12_<t>_W1`` (m, m) (S12 = W1 diag(mu) W1^-1, shared by all valences);
per (kind, N): ``<kind>_<NNN>_lam`` (ns,) eigenvalues of S (decreasing,
a Jordan pair adjacent), ``<kind>_<NNN>_U0`` (ns, ns) eigenvectors (column 0
exactly ones) and ``<kind>_<NNN>_jordan`` (0 or 1 int64: r). That is the
output of ``numpy.linalg.eig`` plus the Jordan repair, the only step whose
result depends on the LAPACK build; A, Abar, P_k (rebuilt exactly from
``ccjax.refine``), U1, the blocks of T^-1 (U0^-1, the lower-left
-W1^-1 U1 U0^-1, W1^-1) and P_k Abar's nonzero columns (G = P_k Abar T is formed from
them on access) are completed from it on load by
``ccjax._eigen.decompose.complete`` (checking that U0 and W1 really decompose the
rebuilt S and S12). Storage is O(N^2) per valence.
"""


import dataclasses
import functools
import hashlib
import io
import os
import zipfile

import numpy as np

from .._errors import TableError
from .._mesh.builtin import DATA_DIR
from .._mesh.files import write_atomic
from .config import (MIN_BOUNDARY, MIN_INTERIOR, SHARP_KINDS, check_face_index, check_valence,
                     configuration, num_faces)
from .decompose import check_s_decomposition, complete, sharp_arrays, valence_arrays
from .dense import jordan_matrix

FORMAT_VERSION = 1
MAX_SHIPPED_INTERIOR = 50
MAX_SHIPPED_BOUNDARY = 50
TABLE_FILE = os.path.join(DATA_DIR, f"eigentables_v{FORMAT_VERSION}.npz")
_REGENERATE = "regenerate it with `python -m precompute` from a ccjax source checkout"


@dataclasses.dataclass(frozen=True, eq=False)
class EigenTable:
    """Eigenbasis table of one configuration (see the module docstring for the conventions).

    Attributes:
        kind: 'interior' or 'boundary'.
        valence: N.
        face_index: j (0 for interior).
        K: number of control points C0.
        eigenvalues: (K,) float64, decreasing, eigenvalues[0] == 1.0.
        jordan: r with J[r, r+1] = 1, or -1 if A is diagonalisable.
        PA, pa_rows: P_k Abar's nonzero ring columns and its outer columns (48, r + m), and
            the ring rows they read (r,) (``decompose.g_factor``).
        G (property): (3, 16, K) float64, G[k-1] = P_k Abar T; G[:, :, 0] == 1.0; formed
            from PA and the blocks of T on each access (48 (r + m) numbers kept per face
            instead of 48 K: 0.77 MB a face at a boundary vertex of valence 1000).
        outer: grid positions of the outer points, in C0 order (C0[2N+1:] or C0[2N:]).
        order: (K,) int64, column i of T is column order[i] of the block form.
        U0, U1, W1: the blocks of T = [[U0, 0], [U1, W1]] (block order); U0 (ns, ns) is
            shared by every face of the valence (the same array), W1 by every face of the type.
        U0inv, L, W1inv: the blocks of T^-1 = [[U0inv, 0], [L, W1inv]] (block order): O(N^2)
            per valence plus O(N) per face, where a dense T^-1 per face is O(N^2) each.
        Tinv (property): (K, K) float64, Chat0 = Tinv @ C0 (sorted rows); formed from the
            blocks on each access (K^2 numbers; the engine uses the blocks).
        T (property): (K, K) float64 (tests; A = T J Tinv), formed likewise.
        rotation: q of a complex pair rho exp(+-i angle) (sharp configurations only), -1 if
            none: eigenvalues[q] == eigenvalues[q+1] == rho and J's block at (q, q+1) is
            rho [[cos angle, sin angle], [-sin angle, cos angle]], so
            [y J^m]_q = rho^m (y_q cos m angle - y_(q+1) sin m angle),
            [y J^m]_(q+1) = rho^m (y_q sin m angle + y_(q+1) cos m angle).
        angle: see rotation (0.0 if none).
    """

    kind: str
    valence: int
    face_index: int
    K: int
    eigenvalues: np.ndarray
    jordan: int
    PA: np.ndarray
    pa_rows: np.ndarray
    outer: tuple
    order: np.ndarray
    U0: np.ndarray
    U1: np.ndarray
    W1: np.ndarray
    U0inv: np.ndarray
    L: np.ndarray
    W1inv: np.ndarray
    rotation: int = -1
    angle: float = 0.0

    def __post_init__(self):
        K = self.K
        ns = self.U0.shape[0]
        m = K - ns
        r = self.pa_rows.shape[0]
        for name, shape in (("eigenvalues", (K,)), ("PA", (48, r + m)), ("pa_rows", (r,)),
                            ("order", (K,)),
                            ("U0", (ns, ns)), ("U1", (m, ns)), ("W1", (m, m)),
                            ("U0inv", (ns, ns)), ("L", (m, ns)), ("W1inv", (m, m))):
            a = getattr(self, name)
            if a.shape != shape:
                raise ValueError(f"EigenTable.{name} has shape {a.shape}, expected {shape}")
            # a shared block (U0, U0inv: read-only, owning its data) is kept, not copied
            if a.flags.writeable or (a.base is not None and getattr(a.base, "flags", None)
                                     is not None and a.base.flags.writeable):
                a = np.array(a)
                a.setflags(write=False)
                object.__setattr__(self, name, a)
        if not np.array_equal(np.sort(self.order), np.arange(K)):
            raise ValueError("EigenTable.order must be a permutation of 0 .. K-1")
        ev = self.eigenvalues
        if ev[0] != 1.0 or np.any(np.abs(ev[1:]) >= 1.0) or np.any(np.diff(ev) > 0):
            raise ValueError("eigenvalues must be decreasing with a simple eigenvalue 1 first")
        if r and not (0 <= self.pa_rows.min() and self.pa_rows.max() < ns):
            raise ValueError("EigenTable.pa_rows must be ring rows (0 .. ns-1)")
        if self.order[0] != 0 or np.any(self.U0[:, 0] != 1.0) \
                or np.any(self.U1[:, 0] != 1.0):
            raise ValueError("the eigenvalue-1 column must be exactly all ones")
        r = self.jordan
        if r != -1 and not (0 < r < K - 1 and ev[r] == ev[r + 1]):
            raise ValueError(f"invalid Jordan block position {r}")
        q = self.rotation
        if q != -1 and not (0 < q < K - 1 and ev[q] == ev[q + 1] and q not in (r, r + 1)
                            and 0.0 < abs(self.angle) < np.pi):
            raise ValueError(f"invalid rotation block position {q}")
        ring = 2 * self.valence + (1 if self.kind in ("interior", "dart", "cone") else 0)
        if len(self.outer) != K - ring:
            raise ValueError("outer points do not match K")

    @property
    def ns(self) -> int:
        """Size of the ring block (S is ns x ns)."""
        return int(self.U0.shape[0])

    def _dense(self, top_left, bottom_left, bottom_right) -> np.ndarray:
        """The (K, K) block lower-triangular matrix [[top_left, 0], [bottom_left,
        bottom_right]] (block order)."""
        ns = self.ns
        B = np.zeros((self.K, self.K))
        B[:ns, :ns], B[ns:, :ns], B[ns:, ns:] = top_left, bottom_left, bottom_right
        return B

    def pa_t(self) -> np.ndarray:
        """(r + m, K) the rows of T (sorted columns) that PA multiplies: U0's rows pa_rows
        (zero beyond the ring), then [U1 | W1]; G = PA @ pa_t(), reshaped."""
        top = np.zeros((self.pa_rows.size, self.K))
        top[:, :self.ns] = self.U0[self.pa_rows]
        return np.concatenate([top, np.concatenate([self.U1, self.W1], axis=1)])[:, self.order]

    @property
    def G(self) -> np.ndarray:
        """(3, 16, K) G_k = P_k Abar T (sorted columns), formed from PA and the rows of T it
        reads (``pa_t``) on every access; column 0 (eigenvalue 1) exactly 1.0."""
        G = (self.PA @ self.pa_t()).reshape(3, 16, self.K)
        G[:, :, 0] = 1.0
        G.setflags(write=False)
        return G

    @property
    def Tinv(self) -> np.ndarray:
        """(K, K) T^-1, rows in the sorted order (Chat0 = Tinv @ C0), formed from the blocks
        on every access (not kept: K^2 numbers per face)."""
        B = self._dense(self.U0inv, self.L, self.W1inv)[self.order]
        B.setflags(write=False)
        return B

    @property
    def T(self) -> np.ndarray:
        """(K, K) T, columns in the sorted order, formed from the blocks on every access."""
        B = self._dense(self.U0, self.U1, self.W1)[:, self.order]
        B.setflags(write=False)
        return B

    def tinv_rows(self, rows) -> np.ndarray:
        """Rows ``rows`` (sorted order) of T^-1, (len(rows), K), without forming T^-1."""
        ns = self.ns
        out = np.zeros((len(rows), self.K))
        for a, i in enumerate(np.asarray(self.order)[np.asarray(rows, np.int64)]):
            if i < ns:
                out[a, :ns] = self.U0inv[i]
            else:
                out[a, :ns], out[a, ns:] = self.L[i - ns], self.W1inv[i - ns]
        return out

    @property
    def J(self) -> np.ndarray:
        """(K, K) the Jordan matrix: diag(eigenvalues), plus J[r, r+1] = 1."""
        return jordan_matrix(self.eigenvalues, [self.jordan] if self.jordan >= 0 else [],
                             [(self.rotation, self.angle)] if self.rotation >= 0 else [])


# ----------------------------------------------------------------------------------------------
# The file
# ----------------------------------------------------------------------------------------------

def array_checksum(arrays: dict) -> str:
    """sha256 hex digest of the arrays' names, dtypes, shapes and bytes (sorted by name)."""
    h = hashlib.sha256()
    for name in sorted(arrays):
        if name == "checksum":
            continue
        a = np.ascontiguousarray(arrays[name])
        h.update(f"{name}|{a.dtype.str}|{a.shape}|".encode())
        h.update(a.tobytes())
    return h.hexdigest()


def write_table_file(path, arrays: dict) -> str:
    """Write ``arrays`` (plus format_version and checksum) as a reproducible compressed .npz.

    The zip entries get a fixed timestamp, so the same arrays give the same bytes.
    Returns the checksum.
    """
    arrays = dict(arrays)
    arrays["format_version"] = np.array(FORMAT_VERSION, dtype=np.int64)
    arrays.pop("checksum", None)
    checksum = array_checksum(arrays)
    arrays["checksum"] = np.array(checksum)

    def write(fh):
        with zipfile.ZipFile(fh, "w", compression=zipfile.ZIP_DEFLATED) as zf:
            for name in sorted(arrays):
                buf = io.BytesIO()
                np.lib.format.write_array(buf, np.asarray(arrays[name]), allow_pickle=False)
                info = zipfile.ZipInfo(f"{name}.npy", date_time=(1980, 1, 1, 0, 0, 0))
                info.compress_type = zipfile.ZIP_DEFLATED
                info.external_attr = 0o644 << 16
                zf.writestr(info, buf.getvalue(), compresslevel=9)

    write_atomic(path, write, overwrite=True)
    return checksum


def read_table_file(path) -> dict:
    """Read and verify a table file; returns {name: read-only array}. Raises TableError."""
    try:
        with np.load(path, allow_pickle=False) as z:
            arrays = {name: z[name] for name in z.files}
    except FileNotFoundError:
        raise TableError(f"eigenbasis table file {path} is missing; {_REGENERATE}") from None
    except Exception as exc:  # BadZipFile, truncated members, bad headers, CRC errors...
        raise TableError(f"eigenbasis table file {path} is corrupted or truncated "
                         f"({type(exc).__name__}: {exc}); {_REGENERATE}") from None
    version = arrays.get("format_version")
    if version is None or version.shape != () or not np.issubdtype(version.dtype, np.integer):
        raise TableError(f"eigenbasis table file {path} has no format version; {_REGENERATE}")
    if int(version) != FORMAT_VERSION:
        raise TableError(f"eigenbasis table file {path} has format version {int(version)}, this "
                         f"ccjax reads version {FORMAT_VERSION}; {_REGENERATE}")
    stored = arrays.get("checksum")
    if stored is None or stored.shape != () or stored.dtype.kind != "U":
        raise TableError(f"eigenbasis table file {path} has no checksum; {_REGENERATE}")
    if str(stored) != array_checksum(arrays):
        raise TableError(f"eigenbasis table file {path} fails its checksum (corrupted); "
                         f"{_REGENERATE}")
    for a in arrays.values():
        a.setflags(write=False)
    return arrays


def key(kind: str, valence: int, what: str) -> str:
    return f"{kind}_{valence:03d}_{what}"


@functools.lru_cache(maxsize=1)
def _shipped() -> dict:
    arrays = read_table_file(TABLE_FILE)
    for name in ("max_interior", "max_boundary"):
        a = _get(arrays, name)
        if a.shape != () or a.dtype.kind not in "iu":
            raise _bad_field(name, f"must be one integer, got dtype {a.dtype} shape {a.shape}")
    if (int(arrays["max_interior"]), int(arrays["max_boundary"])) != \
            (MAX_SHIPPED_INTERIOR, MAX_SHIPPED_BOUNDARY):
        raise TableError(f"eigenbasis table file {TABLE_FILE} covers valences up to "
                         f"{int(arrays['max_interior'])} / {int(arrays['max_boundary'])}, "
                         f"expected {MAX_SHIPPED_INTERIOR} / {MAX_SHIPPED_BOUNDARY}; "
                         f"{_REGENERATE}")
    return arrays


def _get(arrays: dict, name: str):
    try:
        return arrays[name]
    except KeyError:
        raise TableError(f"eigenbasis table file {TABLE_FILE} lacks {name}; {_REGENERATE}") \
            from None


# ----------------------------------------------------------------------------------------------
# Tables
# ----------------------------------------------------------------------------------------------

def is_shipped(kind: str, valence: int) -> bool:
    return valence <= (MAX_SHIPPED_INTERIOR if kind == "interior" else MAX_SHIPPED_BOUNDARY)


def _bad_field(name: str, problem: str):
    return TableError(f"eigenbasis table file {TABLE_FILE}: {name} {problem}; {_REGENERATE}")


def _check_fields(prefix: str, values, vectors, jordan=None):
    """Types, shapes and ranges of one stored decomposition (eigenvalues ``values`` (n,),
    ``vectors`` (n, n), Jordan positions ``jordan``), so that a crafted file with a valid
    checksum fails here with a TableError and not deep inside the completion."""
    if jordan is None:
        v_name, u_name = prefix + "mu", prefix + "W1"
    else:
        v_name, u_name = prefix + "lam", prefix + "U0"
    for name, a, ndim in ((v_name, values, 1), (u_name, vectors, 2)):
        if a.dtype.kind != "f":
            raise _bad_field(name, f"has dtype {a.dtype}, expected float64")
        if a.ndim != ndim or a.size == 0:
            raise _bad_field(name, f"has shape {a.shape}")
        if not np.all(np.isfinite(a)):
            raise _bad_field(name, "holds nan / inf")
    n = values.shape[0]
    if vectors.shape != (n, n):
        raise _bad_field(u_name, f"has shape {vectors.shape}, expected ({n}, {n}) to match {v_name}")
    if jordan is None:
        return
    j_name = prefix + "jordan"
    if jordan.dtype.kind not in "iu" or jordan.ndim != 1 or jordan.size > 1:
        raise _bad_field(j_name, f"must be 0 or 1 integer, got dtype {jordan.dtype} shape "
                         f"{jordan.shape}")
    for r in jordan.tolist():
        if not 0 < r < n - 1:
            raise _bad_field(j_name, f"= {r} is out of range 1..{n - 2}")
        if values[r] != values[r + 1]:
            raise _bad_field(j_name, f"= {r} is no Jordan pair: {v_name}[{r}] != "
                             f"{v_name}[{r + 1}]")


@functools.lru_cache(maxsize=None)
def _type_data(type_: str):
    arrays = _shipped()
    mu, W1 = _get(arrays, f"S12_{type_}_mu"), _get(arrays, f"S12_{type_}_W1")
    _check_fields(f"S12_{type_}_", mu, W1)
    return mu, W1


@functools.lru_cache(maxsize=None)
def _valence_data(kind: str, valence: int):
    """(lam, U0, jordan, inv(U0)) of a valence, from the file or generated beyond it, checked
    once per valence against the rebuilt S (every face index of the valence has the same S:
    its ring), read-only (every face table of the valence shares them)."""
    U0inv = None
    if is_shipped(kind, valence):
        arrays = _shipped()
        lam, U0, jordan = (_get(arrays, key(kind, valence, w)) for w in ("lam", "U0", "jordan"))
        _check_fields(key(kind, valence, ""), lam, U0, jordan)
    else:
        d = valence_arrays(kind, valence)  # beyond the shipped range: generate
        lam, U0, jordan = d["lam"], d["U0"], d["jordan"]
        U0inv = d.get("U0inv")  # the structured route's O(N^2) inverse
    if U0inv is None:
        try:
            U0inv = np.linalg.inv(U0)
        except np.linalg.LinAlgError:
            raise TableError(f"eigenbasis table for {kind} valence {valence}: U0 is singular; "
                             f"{_REGENERATE}") from None
    try:
        check_s_decomposition(configuration(kind, valence, 0).S, kind, valence, lam, U0, jordan)
    except ValueError as exc:
        raise TableError(f"eigenbasis table for {kind} valence {valence} is inconsistent: "
                         f"{exc}; {_REGENERATE}") from None
    for a in (lam, U0, jordan, U0inv):
        a.setflags(write=False)
    return lam, U0, jordan, U0inv


def make_table(kind: str, valence: int, face_index: int, lam, U0, jordan, mu, W1,
               U0inv=None, check_s: bool = True) -> EigenTable:
    """Complete an EigenTable from the two decompositions (the loader's one code path)."""
    try:
        d = complete(kind, valence, face_index, lam, U0, jordan, mu, W1, U0inv=U0inv,
                     check_s=check_s)
    except ValueError as exc:
        raise TableError(f"eigenbasis table for {kind} valence {valence} face {face_index} is "
                         f"inconsistent: {exc}; {_REGENERATE}") from None
    return _from_completed(kind, valence, face_index, d)


def _from_completed(kind: str, valence: int, face_index: int, d: dict) -> EigenTable:
    """The EigenTable of ``decompose.complete``'s dict for the configuration."""
    cfg = configuration(kind, valence, face_index)
    return EigenTable(kind=kind, valence=valence, face_index=face_index, K=cfg.K,
                      eigenvalues=d["eigenvalues"], jordan=int(d["jordan"]), PA=d["PA"],
                      pa_rows=np.asarray(d["pa_rows"], np.int64),
                      outer=cfg.outer, order=d["order"],
                      **{k: d[k] for k in ("U0", "U1", "W1", "U0inv", "L", "W1inv")},
                      rotation=int(d["rotation"]), angle=float(d["angle"]))


@functools.lru_cache(maxsize=None)
def _table(kind: str, valence: int, face_index: int) -> EigenTable:
    cfg = configuration(kind, valence, face_index)
    mu, W1 = _type_data(cfg.type)
    lam, U0, jordan, U0inv = _valence_data(kind, valence)
    return make_table(kind, valence, face_index, lam, U0, jordan, mu, W1, U0inv, check_s=False)


def interior_table(valence) -> EigenTable:
    """The table of the face at an interior vertex of valence N >= 3 (CageError otherwise)."""
    N = check_valence("interior", valence)
    return _table("interior", N, 0)


def boundary_table(valence, face_index) -> EigenTable:
    """The table of face f_j (0 <= j < floor(N/2)) at a boundary vertex of valence N >= 2."""
    N = check_valence("boundary", valence)
    j = check_face_index("boundary", N, face_index)
    return _table("boundary", N, j)


@functools.lru_cache(maxsize=None)
def sharp_table(kind: str, valence, face_index) -> EigenTable:
    """The table of a sharp configuration (``config``: 'dart' with its sharp ray k, 'corner'
    with its face j, 'cone'), decomposed on first use and cached per process (dense, O(K^3): about
    a millisecond at valence 10); not shipped, so the result follows this machine's LAPACK
    like the generated valences beyond the shipped range."""
    if kind not in SHARP_KINDS:
        raise TableError(f"sharp_table: kind must be 'dart', 'corner' or 'cone', got {kind!r}")
    N = check_valence(kind, valence)
    j = check_face_index(kind, N, face_index)
    try:
        d = sharp_arrays(kind, N, j)
    except ValueError as exc:
        raise TableError(f"{kind} valence {N} face {j}: the subdivision matrix could not be "
                         f"decomposed ({exc})") from None
    return _from_completed(kind, N, j, d)


def shipped_configurations():
    """All shipped (kind, N, j)."""
    out = [("interior", N, 0) for N in range(MIN_INTERIOR, MAX_SHIPPED_INTERIOR + 1)]
    out += [("boundary", N, j) for N in range(MIN_BOUNDARY, MAX_SHIPPED_BOUNDARY + 1)
            for j in range(num_faces("boundary", N))]
    return out
