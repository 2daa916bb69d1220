"""The decompositions a table holds (S = U0 Lambda U0^-1, S12 = W1 Delta W1^-1, the U1 solve),
what the table file stores of them, and completing a table from it (``complete``)."""

import dataclasses

import numpy as np

from .config import check_valence, configuration
from .dense import eig_decomposition
from .structured import DENSE_MAX, _StructureError, _sparse, structured_decomposition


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
    scale = _unit_column(lam, U0, jordan, kind, valence)
    if U0inv is None:
        U0inv = np.linalg.inv(U0)
    else:
        U0inv[0] *= scale  # column 0 scaled by 1 / scale: row 0 of the inverse by scale
    return ValenceDecomposition(kind=kind, valence=valence, lam=lam, U0=U0,
                                U0inv=U0inv, jordan=jordan)


def _unit_column(lam, U0, jordan, kind, valence, rotation=()):
    """Check that eigenvalue 1 is simple and dominant (lam[0]) with a constant eigenvector,
    and make both exact in place: lam[0] = 1, U0[:, 0] = 1. Returns the column's old scale
    U0[0, 0] (row 0 of an inverse computed before this is to be multiplied by it)."""
    if abs(lam[0] - 1.0) > 1e-12 or (len(lam) > 1 and lam[1] > 1.0 - 1e-9) or 0 in jordan \
            or any(q == 0 for q, _ in rotation):
        raise ValueError(f"{kind} valence {valence}: eigenvalue 1 is not simple and dominant")
    scale = U0[0, 0]
    if np.abs(U0[:, 0] / scale - 1.0).max() > 1e-10:
        raise ValueError("the eigenvalue-1 eigenvector is not constant")
    lam[0] = 1.0
    U0[:, 0] = 1.0
    return scale


def decompose_s12(S12, type_) -> TypeDecomposition:
    mu, W1, jordan = eig_decomposition(S12, exact_dyadic=True)
    if jordan:
        raise ValueError(f"S12 of {type_} configurations is defective")
    return TypeDecomposition(type=type_, mu=mu, W1=W1, W1inv=np.linalg.inv(W1))


def solve_u1(S11, S12, lam, U0, jordan, mu, rotation=()):
    """Columns of U1: (S12 - lam_i I) u_i = -S11 U0_i (+ u_(i-1) for the column after v_r).

    Where lam_i is also an eigenvalue of S12 (1/8 and 1/16 at some valences)
    the system is singular and is solved with the pseudo-inverse; the residual
    is checked, so a system without an exact solution (a Jordan chain across
    the two blocks) raises instead of giving a wrong T.
    """
    m, ns = S11.shape
    lam = np.asarray(lam, dtype=np.float64)
    nz = np.flatnonzero(np.any(S11 != 0.0, axis=0))  # the outer points read a few ring points
    rhs = -S11[:, nz] @ U0[nz]  # (m, ns)
    I = np.eye(m)
    dist = np.abs(lam[:, None] - np.asarray(mu)[None, :])  # (ns, m)
    shared = dist.min(1) < 1e-9
    generalised = np.zeros(ns, dtype=bool)
    generalised[[r + 1 for r in jordan]] = True
    U1 = np.zeros((m, ns))
    rotated = np.zeros(ns, dtype=bool)
    for q, theta in rotation:  # the complex pair: (S12 - lam I) u = -S11 v, u = U1_q + i U1_(q+1)
        rotated[[q, q + 1]] = True
        z = lam[q] * np.exp(1j * theta)
        u = np.linalg.solve(S12 - z * I, -S11 @ (U0[:, q] + 1j * U0[:, q + 1]))
        U1[:, q], U1[:, q + 1] = u.real, u.imag
    shared &= ~rotated
    plain = ~shared & ~generalised & ~rotated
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


def _times_j(U, lam, jordan, rotation):
    """U J for J = diag(lam) plus the Jordan entries (r, r+1) and rotation blocks at (q, q+1)
    (``dense.eig_decomposition``), as column operations: O(n^2)."""
    UJ = U * lam[None, :]
    for r in jordan:
        UJ[:, r + 1] += U[:, r]
    for q, theta in rotation:
        c, s_ = lam[q] * np.cos(theta), lam[q] * np.sin(theta)
        UJ[:, q] = c * U[:, q] - s_ * U[:, q + 1]
        UJ[:, q + 1] = s_ * U[:, q] + c * U[:, q + 1]
    return UJ


def check_s_decomposition(S, kind, valence, lam, U0, jordan, rotation=()):
    """Raise ValueError unless U0, lam (and the Jordan / rotation blocks) decompose S, with
    the exact eigenvalue-1 column: S U0 - U0 J with S sparse and J applied as column
    operations, O(N^2), not O(N^3). S is the same for every face of a valence (the ring is),
    so the tables check it once per valence (``tables._valence_data``)."""
    jordan = tuple(int(r) for r in np.asarray(jordan).reshape(-1))
    UJ = _times_j(U0, lam, jordan, rotation)
    res_s = np.abs(_sparse(S) @ U0 - UJ).max() / max(1.0, np.abs(U0).max())
    if not res_s < 1e-10 or lam[0] != 1.0 or np.any(U0[:, 0] != 1.0):
        raise ValueError(f"{kind} valence {valence}: the stored decomposition does not "
                         f"decompose this configuration's S (residual {res_s:.1e})")


def complete(kind: str, valence: int, face_index: int, lam, U0, jordan, mu, W1,
             check: bool = True, U0inv=None, rotation=(), check_s: bool = True) -> dict:
    """Everything the evaluator needs for one configuration, from the two decompositions.

    Returns a dict: eigenvalues (K,) in decreasing order, jordan (int r with
    J[r, r+1] = 1, or -1), PA and pa_rows (``g_factor``: G = P_k Abar T is formed from
    them and the blocks of T on access, ``EigenTable.G``), order (K,): column i of the
    result is column order[i] of the block form T = [[U0, 0], [U1, W1]], the blocks U0,
    U1, W1 of T and U0inv, L (= -W1^-1 U1 U0^-1), W1inv of T^-1 (U0 and U0inv are the
    arrays passed in, shared by all faces of a valence; no dense K x K matrix is formed).
    Column 0 (eigenvalue 1) of T is exactly all ones and G[:, :, 0] exactly 1.0. rotation: the complex pairs of S as (q, theta) (sharp
    configurations; ``dense.eig_decomposition(rotations=True)``); the result's 'rotation' is
    the position of the (at most one) pair in the sorted order, -1 if none, and 'angle' its
    theta.

    check: verify that U0 and W1 decompose this configuration's S and S12
    (catches tables made for other subdivision matrices or mangled data); check_s=False
    leaves S out (the caller checked it for the valence: ``check_s_decomposition``).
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
    rotation = tuple((int(q), float(t)) for q, t in rotation)
    if len(jordan) > 1:
        raise ValueError("more than one Jordan block is not supported")
    if len(rotation) > 1:
        raise ValueError("more than one complex eigenvalue pair is not supported")
    if check:
        if check_s:
            check_s_decomposition(cfg.S, kind, valence, lam, U0, jordan, rotation)
        res_w = np.abs(cfg.S12 @ W1 - W1 * mu[None, :]).max() / max(1.0, np.abs(W1).max())
        if not res_w < 1e-12:
            raise ValueError(f"{kind} valence {valence}: the stored decomposition does not "
                             f"decompose this configuration's S12 (residual {res_w:.1e})")
    U0inv = np.linalg.inv(U0) if U0inv is None else np.asarray(U0inv, dtype=np.float64)
    W1inv = np.linalg.inv(W1)
    U1 = solve_u1(cfg.S11, cfg.S12, lam, U0, jordan, mu, rotation)
    if np.abs(U1[:, 0] - 1.0).max() > 1e-12:
        raise ValueError("the eigenvalue-1 column of U1 is not all ones")
    U1[:, 0] = 1.0
    L = -W1inv @ (U1 @ U0inv)
    ev = np.concatenate([lam, mu])
    # G = P_k Abar T is kept as P_k Abar's nonzero columns (``g_factor``; G is formed from
    # them and the blocks of T on access, ``EigenTable.G``). Column 0 of G (eigenvalue 1)
    # is P_k Abar's row sums (column 0 of T is all ones)
    PA, pa_rows = g_factor(cfg)
    if np.abs(PA.sum(axis=1) - 1.0).max() > 1e-12:
        raise ValueError("the eigenvalue-1 column of G is not all ones")
    # decreasing eigenvalues over the whole of A; stable, so a Jordan pair stays adjacent
    order = np.argsort(-ev, kind="stable")
    r = -1
    if jordan:
        r = int(np.flatnonzero(order == jordan[0])[0])
        assert order[r + 1] == jordan[0] + 1
    q, angle = -1, 0.0
    if rotation:
        q = int(np.flatnonzero(order == rotation[0][0])[0])
        angle = rotation[0][1]
        if order[q + 1] != rotation[0][0] + 1:
            raise ValueError("a complex pair's modulus equals another eigenvalue")
    assert order[0] == 0 and ev[0] == 1.0
    return {"eigenvalues": ev[order], "jordan": r, "PA": PA, "pa_rows": pa_rows,
            "order": order, "U0": U0, "U1": U1, "W1": W1, "U0inv": U0inv, "L": L,
            "W1inv": W1inv, "rotation": q, "angle": angle}


def g_factor(cfg):
    """P_k Abar (48 x K, from the sparse Abar) as (its columns that are not all zero among
    the ring's, then its m outer columns: (48, r + m); the ring rows read, (r,)). The
    sub-patches read the ring at a few points near the face (and, at an interior vertex,
    through the vertex rule, all of it), so G = P_k Abar T costs O(r K), not O(K^2), and
    needs 48 (r + m) numbers per face instead of 48 K."""
    ns = cfg.ns
    PA = np.asarray((cfg.abar.T @ cfg.P.reshape(48, -1).T).T)
    rows = np.flatnonzero(np.any(PA[:, :ns] != 0.0, axis=0))
    return np.concatenate([PA[:, rows], PA[:, ns:]], axis=1), rows


def sharp_arrays(kind: str, valence: int, face_index: int) -> dict:
    """``complete``'s dict for a sharp configuration (dart, corner, cone), decomposed on the fly:
    S by ``eig_decomposition(rotations=True)`` (no symmetry: complex pairs and Jordan
    blocks beside semisimple copies occur), S12 by ``decompose_s12`` as the shipped types'
    (diagonalisable, dyadic eigenvalues: checked to valence 50)."""
    cfg = configuration(kind, valence, face_index)
    lam, U0, jordan, rotation = eig_decomposition(cfg.S, rotations=True)
    _unit_column(lam, U0, jordan, kind, valence, rotation)
    s12 = decompose_s12(cfg.S12, cfg.type)
    return complete(kind, valence, face_index, lam, U0, jordan, s12.mu, s12.W1,
                    rotation=rotation)
