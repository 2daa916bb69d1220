"""Structured decompositions of S for high valences: O(N^2) instead of dense eig's O(N^3)."""

import numpy as np

from .dense import _CLUSTER, _DEGENERATE, _snap_dyadic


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
