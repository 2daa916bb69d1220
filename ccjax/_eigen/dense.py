"""Dense Jordan decomposition of a subdivision matrix (``numpy.linalg.eig``, eigenvectors made
real, repeated eigenvalues given an orthonormal basis, defective pairs as Jordan chains);
see the ``config`` module docstring for the conventions."""

import numpy as np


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


def _canonical_sign(U, pairs=(), rotations=()):
    """Flip columns so that each one's largest entry in magnitude is positive (Jordan pairs too;
    a rotation pair (q, q + 1) keeps its signs: flipping one column would reverse its angle)."""
    U = U.copy()
    skip = {r + 1 for r in pairs} | {c for q in rotations for c in (q, q + 1)}
    for c in range(U.shape[1]):
        if c in skip:
            continue
        if U[int(np.argmax(np.abs(U[:, c]))), c] < 0:
            U[:, c] *= -1.0
            if c in pairs:
                U[:, c + 1] *= -1.0
    return U


def eig_decomposition(M, *, exact_dyadic=False, rotations=False):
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
    rotations: allow complex pairs rho exp(+-i theta) (the sharp configurations, which lack
    the rotational symmetry that keeps the others real): each becomes two real columns
    [Re v, Im v] (v the eigenvector of rho exp(+i theta)) with J's block
    rho [[cos theta, sin theta], [-sin theta, cos theta]], both eigenvalue entries rho; the
    result then has a fourth entry, the tuple of (q, theta) with the block at (q, q + 1).
    Clusters of three or more equal eigenvalues with one eigenvector missing (a 2 x 2 Jordan
    block beside semisimple copies) are resolved too: the chain is w in null((M - lam I)^2)
    orthogonal to null(M - lam I), v = (M - lam I) w.
    """
    M = np.asarray(M, dtype=np.float64)
    n = M.shape[0]
    scale = max(1.0, float(np.abs(M).sum(1).max()))
    lam, V = np.linalg.eig(M)
    order = np.lexsort((-lam.imag, -lam.real))
    lam, V = lam[order], V[:, order]
    vals, cols, jordan, rot = [], [], [], []
    i = 0
    while i < n:
        j = i + 1
        while j < n and abs(lam[j] - lam[j - 1]) < _CLUSTER:
            j += 1
        cl = lam[i:j]
        Vc = V[:, i:j]
        m = j - i
        if m == 1 and rotations and cl[0].imag > 1e-10:
            if j >= n or abs(lam[j] - np.conj(cl[0])) > 1e-9 * scale:
                raise ValueError(f"complex eigenvalue {cl[0]} without its conjugate next to it")
            v = Vc[:, 0] / np.linalg.norm(Vc[:, 0])
            k = int(np.argmax(np.abs(v)))
            v = v * (np.abs(v[k]) / v[k])  # a fixed phase: the largest entry real
            rot.append((len(vals), float(np.angle(cl[0]))))
            vals += [float(np.abs(cl[0]))] * 2
            cols += [v.real, v.imag]
            i = j + 1
            continue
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
        elif rotations:
            chain = _cluster_chain(M, float(cl.real.mean()), m, scale)
            if chain is None:
                raise ValueError(f"eigenvalue cluster {cl} with dependent eigenvectors: not a "
                                 f"case this construction handles")
            lam_r, simple, v, w = chain
            vals += [lam_r] * len(simple)
            cols += simple
            jordan.append(len(vals))
            vals += [lam_r, lam_r]
            cols += [v, w]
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
    U = _canonical_sign(U, tuple(jordan), rotations=tuple(q for q, _ in rot))
    if rotations:
        return lam, U, tuple(jordan), tuple(rot)
    return lam, U, tuple(jordan)


def _null_space(B, dim, scale):
    """Orthonormal basis (n, dim) of the null space of B, or None unless B has a clear gap
    after exactly ``dim`` (numerically) zero singular values."""
    _, s, vh = np.linalg.svd(B)
    if dim == 0 or s[-dim] > 1e-11 * scale or (dim < s.size and s[-dim - 1] < 1e-7 * scale):
        return None
    return vh[-dim:].T


def _cluster_chain(M, mean, m, scale):
    """An m-fold eigenvalue (m >= 3) with m - 1 eigenvectors: (lam, [m - 2 eigenvectors
    orthonormal to v], v, w) with (M - lam I) w = v, |v| = 1, w orthogonal to the
    eigenvectors; None when the cluster is not of that form."""
    n = M.shape[0]
    lam_r = _snap_dyadic(mean, 1e-7)
    B = M - lam_r * np.eye(n)
    N1 = _null_space(B, m - 1, scale)
    N2 = _null_space(B @ B, m, scale * scale)
    if N1 is None or N2 is None:
        return None
    rest = N2 - N1 @ (N1.T @ N2)  # N2 with the eigenvectors projected out: rank one
    u_, s_, _ = np.linalg.svd(rest, full_matrices=False)
    if s_[0] < 1e-6 or (s_.size > 1 and s_[1] > 1e-8):
        return None
    w = u_[:, 0]
    v = B @ w
    nv = np.linalg.norm(v)
    v, w = v / nv, w / nv
    # the other eigenvectors: an orthonormal basis of N1 orthogonal to v
    P = N1 - np.outer(v, v @ N1)
    uu, sv, _ = np.linalg.svd(P, full_matrices=False)
    simple = [uu[:, c] for c in range(m - 2)]
    return lam_r, simple, v, w


def jordan_matrix(lam, jordan, rotation=()):
    """J: diag(lam), 1 at (r, r + 1) for r in jordan, and for (q, theta) in rotation the block
    lam[q] [[cos theta, sin theta], [-sin theta, cos theta]] at (q, q + 1)."""
    J = np.diag(np.asarray(lam, dtype=np.float64))
    for r in jordan:
        J[r, r + 1] = 1.0
    for q, theta in rotation:
        c, s = J[q, q] * np.cos(theta), J[q, q] * np.sin(theta)
        J[q:q + 2, q:q + 2] = [[c, s], [-s, c]]
    return J
