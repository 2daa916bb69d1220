"""Eigenbasis tables (ccjax._eigen.tables, ccjax._eigen.config): structure, accuracy, the paper, B-splines.

Accuracy bounds are relative: max-abs entry error / max-abs entry of A (resp. A^p;
max |A^p| >= 2/3 here, so this is also an absolute bound within 1.5x).
"""

import zipfile

import numpy as np
import pytest

from ccjax import _eigen

from ccjax._eigen import tables as _tables
from ccjax._mesh.cage import CageError

SHIPPED = _tables.shipped_configurations()
OUTER = ((2, -1), (2, 0), (2, 1), (2, 2), (1, 2), (0, 2), (-1, 2))


def table(kind, N, j=0):
    return _tables.interior_table(N) if kind == "interior" else _tables.boundary_table(N, j)


def J_power_apply(t, X, p):
    """J^p X for the table's Jordan matrix (p >= 0), without forming J^p."""
    lam = t.eigenvalues
    r = t.jordan
    out = X * (lam ** p)[:, None]
    if r >= 0 and p >= 1:
        out[r] += p * lam[r] ** (p - 1) * X[r + 1]
    return out


# ---------------------------------------------------------------------------------------------
# A tiny eigenbasis evaluator and an independent B-spline patch evaluator
# ---------------------------------------------------------------------------------------------

def bspline_basis(t):
    """Uniform cubic B-spline basis B_-1..B_2 and first derivatives at t (power-basis form)."""
    M = np.array([[-1, 3, -3, 1], [3, -6, 3, 0], [-3, 0, 3, 0], [1, 4, 1, 0]]) / 6.0
    b = np.array([t ** 3, t ** 2, t, 1.0]) @ M
    db = np.array([3 * t ** 2, 2 * t, 1.0, 0.0]) @ M
    return b, db


def patch_eval(grid, u, v):
    """grid[(i, j)] for i, j in -1..2: position, d/du, d/dv of the bicubic B-spline patch."""
    bu, dbu = bspline_basis(u)
    bv, dbv = bspline_basis(v)
    P = np.array([[grid[(i, j)] for j in range(-1, 3)] for i in range(-1, 3)])  # (4, 4, 3)
    return (np.einsum("i,j,ijc->c", bu, bv, P), np.einsum("i,j,ijc->c", dbu, bv, P),
            np.einsum("i,j,ijc->c", bu, dbv, P))


def _subpatch(u, v):
    """Level n (floor(-log2 max(u, v)) + 1, as an integer), sub-patch k and its (tu, tv)."""
    f, e = np.frexp(max(u, v))
    n = (1 - e if f == 0.5 else -e) + 1
    s = 2.0 ** (n - 1)
    uu, vv = s * u, s * v
    if uu >= 0.5 > vv:
        return n, 1, 2 * uu - 1, 2 * vv
    if uu >= 0.5 and vv >= 0.5:
        return n, 2, 2 * uu - 1, 2 * vv - 1
    return n, 3, 2 * uu, 2 * vv - 1


def eigen_eval(t, C0, u, v):
    """The eigenbasis formula of DESIGN.md / _eigen.tables' docstring: position, d/du, d/dv."""
    Chat = t.Tinv @ C0
    if u == 0 and v == 0:
        return Chat[0], None, None
    n, k, tu, tv = _subpatch(u, v)
    coef = J_power_apply(t, Chat, n - 1)
    bu, dbu = bspline_basis(tu)
    bv, dbv = bspline_basis(tv)
    b = np.outer(bv, bu).reshape(16)  # index 4 * (j + 1) + (i + 1)
    bdu = np.outer(bv, dbu).reshape(16)
    bdv = np.outer(dbv, bu).reshape(16)
    G = t.G[k - 1]
    pos = b @ G @ coef
    # column 0 is the constant eigenfunction: no derivative (skip it, its sum of B' is only ~0)
    du = 2.0 ** n * (bdu @ G[:, 1:] @ coef[1:])
    dv = 2.0 ** n * (bdv @ G[:, 1:] @ coef[1:])
    return pos, du, dv


def sample_uv(rng, count=60):
    uv = list(rng.random((count, 2)))
    for s in (1e-3, 1e-7, 2.0 ** -30, 1e-12, 1e-15, 3e-300):
        uv += [(s, s), (s * 0.3, s), (s, s * 0.7), (0.0, s), (s, 0.0)]
    uv += [(0.5, 0.5), (0.5, 0.0), (1.0, 1.0), (1.0, 0.0), (0.0, 1.0), (0.25, 0.5), (0.0, 0.0)]
    return uv


def check_against_patch(t, C0, reference, rng, scale=1.0):
    """Compare eigen_eval with reference(u, v) -> (pos, du, dv) over many samples."""
    worst = 0.0
    for u, v in sample_uv(rng):
        p, du, dv = eigen_eval(t, C0, u, v)
        q, qu, qv = reference(u, v)
        worst = max(worst, np.abs(p - q).max())
        if du is not None:
            worst = max(worst, np.abs(du - qu).max(), np.abs(dv - qv).max())
    assert worst <= 1e-13 * scale, worst


def test_regular_interior_is_bspline():
    rng = np.random.default_rng(1)
    grid = {(i, j): rng.standard_normal(3) for i in range(-1, 3) for j in range(-1, 3)}
    t = _tables.interior_table(4)
    ring = [(0, 0)]
    for s in range(4):  # e_s, f_s: (1, 0), (1, 1) rotated s quarter turns counter-clockwise
        for x, y in ((1, 0), (1, 1)):
            for _ in range(s):
                x, y = -y, x
            ring.append((x, y))
    C0 = np.array([grid[c] for c in ring + list(OUTER)])
    check_against_patch(t, C0, lambda u, v: patch_eval(grid, u, v), rng)


def _boundary_grid(rng, xs):
    """Regular boundary region: real points for y = 0..2, phantom row y = -1 extrapolated."""
    g = {(x, y): rng.standard_normal(3) for x in xs for y in range(0, 3)}
    for x in xs:
        g[(x, -1)] = 2 * g[(x, 0)] - g[(x, 1)]
    return g


def test_regular_boundary_f0_is_bspline():
    rng = np.random.default_rng(2)
    g = _boundary_grid(rng, range(-1, 3))
    t = _tables.boundary_table(3, 0)
    ring = [(0, 0), (1, 0), (1, 1), (0, 1), (-1, 1), (-1, 0)]
    C0 = np.array([g[c] for c in ring + [c for c in OUTER if c[1] >= 0]])
    assert t.outer == tuple(c for c in OUTER if c[1] >= 0)
    check_against_patch(t, C0, lambda u, v: patch_eval(g, u, v), rng)


def test_regular_boundary_f1_by_mirror_is_bspline():
    """Face f_1 at a valence-3 boundary vertex, evaluated with f_0's table by the mirror rule."""
    rng = np.random.default_rng(3)
    g = _boundary_grid(rng, range(-2, 3))  # frame of f_0: boundary along y = 0
    # f_1 = (v0, e_1, f_1, e_2) = (0,0), (0,1), (-1,1), (-1,0): own (a, b) -> frame (-b, a)
    own = {(a, b): g.get((-b, a)) for a in range(-1, 3) for b in range(-1, 3)}
    ring = [(0, 0), (1, 0), (1, 1), (0, 1), (-1, 1), (-1, 0)]  # v0, e_0, f_0, e_1, f_1, e_2 (frame)
    ring_m = [ring[0]] + ring[1:][::-1]  # mirror: v0, e_2, f_1, e_1, f_0, e_0
    outer_own = [c for c in OUTER[::-1] if c[0] >= 0]  # own (a, b) exists iff frame y = a >= 0
    C0 = np.array([g[c] for c in ring_m] + [own[c] for c in outer_own])
    t = _tables.boundary_table(3, 0)
    assert len(C0) == t.K

    # reference: the patch of the frame's square [-1, 0] x [0, 1] (lower-left (-1, 0))
    pg = {(i, j): g[(i - 1, j)] for i in range(-1, 3) for j in range(-1, 3)}

    def reference(u, v):  # own (u, v) -> frame (x, y) = (-v, u); local (x + 1, y)
        p, px, py = patch_eval(pg, 1.0 - v, u)
        return p, py, -px

    def mirrored(u, v):  # the table at (v, u): d/du = d/dv' and d/dv = d/du'
        p, du_, dv_ = eigen_eval(t, C0, v, u)
        return p, dv_, du_

    worst = 0.0
    for u, v in sample_uv(rng):
        p, du, dv = mirrored(u, v)
        q, qu, qv = reference(u, v)
        worst = max(worst, np.abs(p - q).max())
        if du is not None:
            worst = max(worst, np.abs(du - qu).max(), np.abs(dv - qv).max())
    assert worst <= 1e-13, worst


def direct_eval(cfg, C0, u, v):
    """Subdivide n - 1 times with A, pick sub-patch k with P_k Abar, evaluate the B-spline."""
    n, k, tu, tv = _subpatch(u, v)
    C = C0
    for _ in range(n - 1):
        C = cfg.A @ C
    ctrl = cfg.P[k - 1] @ (cfg.Abar @ C)
    grid = {PATCH[g]: ctrl[g] for g in range(16)}
    p, pu, pv = patch_eval(grid, tu, tv)
    return p, 2.0 ** n * pu, 2.0 ** n * pv


PATCH = [(i, j) for j in range(-1, 3) for i in range(-1, 3)]


@pytest.mark.parametrize("N", [4, 5, 6, 9])
def test_mirror_rule_for_faces_past_the_middle(N):
    """Face f_m, m > (N-2)/2, == f_(N-2-m)'s table with the ring and outer points reversed
    and (u, v) swapped (compared with the face's own subdivision matrices)."""
    rng = np.random.default_rng(N)
    mesh = _eigen._mesh("boundary", N)
    for m in range(N - 1):
        if 2 * m <= N - 2:
            continue
        own = _eigen._configuration(mesh, m)  # the face's own (unshipped) configuration
        assert own.outer == tuple(c for c in OUTER if c[0] >= 0 or m < N - 2)
        C0 = rng.standard_normal((own.K, 3))
        ns = own.ns
        mirrored = np.concatenate([C0[:1], C0[1:ns][::-1], C0[ns:][::-1]])
        t = _tables.boundary_table(N, N - 2 - m)
        assert t.K == own.K
        for u, v in list(rng.random((12, 2))) + [(1e-5, 0.3), (0.2, 1e-6), (0.0, 0.4)]:
            p, pu, pv = direct_eval(own, C0, u, v)
            q, qdu, qdv = eigen_eval(t, mirrored, v, u)  # table at (v, u)
            assert np.abs(p - q).max() <= 1e-12
            assert np.abs(pu - qdv).max() <= 1e-10 * 2.0 ** -np.floor(np.log2(max(u, v)))
            assert np.abs(pv - qdu).max() <= 1e-10 * 2.0 ** -np.floor(np.log2(max(u, v)))


# ---------------------------------------------------------------------------------------------
# Every shipped configuration
# ---------------------------------------------------------------------------------------------

def test_reconstruction_and_powers_every_shipped_table():
    """|A - T J T^-1| <= 1e-13 and max_(p <= 60) |A^p - T J^p T^-1| <= 1e-12, relative.

    Both sides are block lower-triangular with the S-block rows [S^p, 0] shared by all the
    faces of a valence, so the S rows are checked on the first face of each type and shown
    identical (T's and T^-1's entries involved) for the others; the outer rows are checked
    for every face.
    """
    worst1 = worst2 = 0.0
    valences = sorted({(kind, N) for kind, N, _ in SHIPPED})
    for kind, N in valences:
        cfg0 = _eigen.configuration(kind, N, 0)
        ns = cfg0.ns
        S = cfg0.S
        Spow = [np.eye(ns)]
        for _ in range(60):
            Spow.append(S @ Spow[-1])
        pad = {}  # K -> [S^p, 0] (ns, K)
        ref_by_type = {}
        for j in range(_eigen.num_faces(kind, N)):
            t = table(kind, N, j)
            cfg = _eigen.configuration(kind, N, j)
            A, K = cfg.A, cfg.K
            e1 = np.abs(A - t.T @ J_power_apply(t, t.Tinv, 1)).max() / np.abs(A).max()
            if K not in pad:
                pad[K] = [np.hstack([Sp, np.zeros((ns, K - ns))]) for Sp in Spow]
            ref = ref_by_type.get(cfg.type)
            full = ref is None
            if full:
                ref_by_type[cfg.type] = t
            else:  # the S rows of T J^p T^-1 are those of the reference face
                cols = np.flatnonzero(np.any(ref.T[:ns] != 0, axis=0))
                assert np.array_equal(t.T[:ns], ref.T[:ns])
                assert np.array_equal(t.Tinv[cols], ref.Tinv[cols])
                assert np.array_equal(t.eigenvalues[cols], ref.eigenvalues[cols])
            X = t.Tinv
            L = A[ns:].copy()  # rows ns: of A^p
            e2 = 0.0
            for p in range(1, 61):
                X = J_power_apply(t, X, 1)  # J^p T^-1
                if p > 1:
                    L = A[ns:, :ns] @ pad[K][p - 1] + A[ns:, ns:] @ L
                scale = max(np.abs(Spow[p]).max(), np.abs(L).max())
                e2 = max(e2, np.abs(L - t.T[ns:] @ X).max() / scale)
                if full:
                    up = t.T[:ns] @ X
                    e2 = max(e2, np.abs(up[:, :ns] - Spow[p]).max() / scale,
                             np.abs(up[:, ns:]).max() / scale)
            assert e1 <= 1e-13, (kind, N, j, e1)
            assert e2 <= 1e-12, (kind, N, j, e2)
            worst1, worst2 = max(worst1, e1), max(worst2, e2)
    print(f"max rel |A - T J T^-1| = {worst1:.1e}, max_p |A^p - T J^p T^-1| = {worst2:.1e}")


def test_structure_of_every_shipped_table():
    for kind, N, j in SHIPPED:
        t = table(kind, N, j)
        cfg = _eigen.configuration(kind, N, j)
        K = {"interior": 2 * N + 8, "f0": 2 * N + 6, "inner": 2 * N + 7, "corner": 9}[cfg.type]
        assert t.K == cfg.K == K
        assert (t.kind, t.valence, t.face_index) == (kind, N, j)
        # eigenvalue 1 first, exactly, with the exactly-all-ones eigenvector; G's column 0 is 1
        assert t.eigenvalues[0] == 1.0 and np.all(np.abs(t.eigenvalues[1:]) < 1.0)
        assert np.all(np.diff(t.eigenvalues) <= 0)
        assert np.all(t.T[:, 0] == 1.0) and np.all(t.G[:, :, 0] == 1.0)
        assert t.G.shape == (3, 16, K) and t.Tinv.shape == (K, K)
        # rows sum to 1: A, Abar and every picking row (phantom rows too)
        for M in (cfg.A, cfg.Abar, cfg.P.reshape(48, -1)):
            np.testing.assert_allclose(M.sum(axis=1), 1.0, rtol=0, atol=4e-15)
        # Tinv[0] is the limit-point mask (DESIGN.md section 5 oracle)
        mask = np.zeros(K)
        if kind == "interior":
            mask[0] = N * N
            mask[1:2 * N + 1:2] = 4.0
            mask[2:2 * N + 1:2] = 1.0
            mask /= N * (N + 5)
        else:
            mask[[0, 1, 2 * N - 1]] = [4 / 6, 1 / 6, 1 / 6]
        np.testing.assert_allclose(t.Tinv[0], mask, rtol=0, atol=1e-13)
        # phantom rows exactly where the sub-patch grid crosses the boundary
        expect = np.zeros((3, 16), dtype=bool)
        if cfg.type in ("f0", "corner"):
            expect[0, 0:4] = True  # sub-patch 1, row j = -1
        if cfg.type == "corner":
            expect[2, [0, 4, 8, 12]] = True  # sub-patch 3, column i = -1
        assert np.array_equal(cfg.phantom, expect)


def test_s12_is_shared_by_every_configuration_of_a_type():
    for kind, N, j in SHIPPED:
        cfg = _eigen.configuration(kind, N, j)
        ref = _eigen.configuration(*_eigen.TYPE_REFERENCE[cfg.type]).S12
        assert np.array_equal(cfg.S12, ref)
    # and inner boundary faces use the interior S12 (paper: "the same as in the interior case")
    assert np.array_equal(_eigen.configuration("boundary", 6, 1).S12,
                          _eigen.configuration("interior", 6).S12)


def test_interior_subdominant_is_stams_closed_form():
    for N in list(range(3, _tables.MAX_SHIPPED_INTERIOR + 1)) + [64]:
        t = _tables.interior_table(N)
        c = np.cos(2 * np.pi / N)
        lam = (5 + c + np.cos(np.pi / N) * np.sqrt(2 * (9 + c))) / 16
        np.testing.assert_allclose(t.eigenvalues[1:3], lam, rtol=0, atol=1e-14)
        assert t.jordan == -1


def test_boundary_jordan_block_where_design_says():
    for N in range(2, _tables.MAX_SHIPPED_BOUNDARY + 1):
        if N % 4 in (0, 2):
            r, lam = N, 0.25
        elif N % 4 == 1:
            r, lam = (N - 1) // 2, 0.5
        else:
            r, lam = -1, None
        for j in range(N // 2):
            t = _tables.boundary_table(N, j)
            assert t.jordan == r, (N, j, t.jordan)
            if r >= 0:
                assert t.eigenvalues[r] == t.eigenvalues[r + 1] == lam
        if N <= 14 and r >= 0:  # it really is a 2 x 2 block (ranks of the exact S - lam I)
            S = _eigen.configuration("boundary", N, 0).S
            M = S - lam * np.eye(2 * N)
            s1 = np.linalg.svd(M, compute_uv=False)
            s2 = np.linalg.svd(M @ M, compute_uv=False)
            assert s1[-1] < 1e-14 and s1[-2] > 1e-4, (N, s1[-2:])
            assert s2[-2] < 1e-14 and s2[-3] > 1e-6, (N, s2[-3:])


def _paper_S(N):
    """Lacewell-Burley appendix: S for boundary valence N (order v0, e0, f0, e1, ..., e_(N-1))."""
    n = 2 * N
    S = np.zeros((n, n))
    S[0, [0, 1, n - 1]] = [3 / 4, 1 / 8, 1 / 8]
    S[1, [0, 1]] = [1 / 2, 1 / 2]
    for i in range(N - 1):  # face point of sector i
        S[2 * i + 2, [0, 2 * i + 1, 2 * i + 2, 2 * i + 3]] = 1 / 4
    for i in range(1, N - 1):  # interior edge point of edge v0 - e_i
        S[2 * i + 1, [0, 2 * i - 1, 2 * i, 2 * i + 1, 2 * i + 2, 2 * i + 3]] = \
            [3 / 8, 1 / 16, 1 / 16, 3 / 8, 1 / 16, 1 / 16]
    S[n - 1, [0, n - 1]] = [1 / 2, 1 / 2]
    return S


def test_boundary_S_reproduces_the_paper():
    # the paper's ordering is ours: the permutation is the identity
    for N in range(2, 13):
        for j in range(N // 2):
            assert np.array_equal(_eigen.configuration("boundary", N, j).S, _paper_S(N)), (N, j)
    # the corner's S11 (paper: 5 rows), up to the order of the outer points
    paper = np.array([[1 / 64, 3 / 32, 9 / 16, 3 / 32], [1 / 16, 1 / 16, 3 / 8, 3 / 8],
                      [1 / 8, 0, 0, 3 / 4], [1 / 16, 3 / 8, 3 / 8, 1 / 16], [1 / 8, 3 / 4, 0, 0]])
    ours = _eigen.configuration("boundary", 2, 0).S11
    assert sorted(map(tuple, ours)) == sorted(map(tuple, paper))
    # and its S12: the last row is (0, ..., 1/8)
    assert np.array_equal(_eigen.configuration("boundary", 2, 0).S12[-1], [0, 0, 0, 0, 1 / 8])


def test_f0_picking_order_reproduces_the_paper():
    N = 4
    cfg = _eigen.configuration("boundary", N, 0)
    n = 2 * N
    R = "R"
    # q3 of the appendix; R(m, n) = 2 v_n - v_m (extrapolated); rows of 4 run across the boundary
    q3 = [(R, 3, 0), 0, 3, n + 2, (R, 2, 1), 1, 2, n + 1,
          (R, n + 4, n + 5), n + 5, n + 4, n, (R, n + 12, n + 13), n + 13, n + 12, n + 11]
    P = cfg.P[0]  # sub-patch k = 1 (u in [1/2, 1], v in [0, 1/2]) touches the boundary v = 0
    sigma = {}

    def bind(a, b):
        assert sigma.setdefault(a, b) == b, (a, b)

    for pos, entry in enumerate(q3):
        i, j = divmod(pos, 4)  # paper layout: position 4 (i + 1) + (j + 1), transposed to ours
        row = P[4 * j + i]
        nz = np.flatnonzero(row)
        if isinstance(entry, tuple):
            assert pos in (0, 4, 8, 12)
            _, m, nn = entry
            assert sorted(row[nz]) == [-1.0, 2.0]
            bind(m, int(nz[row[nz] == -1.0][0]))
            bind(nn, int(nz[row[nz] == 2.0][0]))
        else:
            assert len(nz) == 1 and row[nz[0]] == 1.0
            bind(entry, int(nz[0]))
    assert len(set(sigma.values())) == len(sigma)  # a renumbering: injective
    for a, b in sigma.items():
        if a < n:
            assert a == b  # the ring is numbered alike
        elif a < cfg.K:
            assert n <= b < cfg.K  # outer points of C1 to outer points
        else:
            assert b >= cfg.K  # extra rows of Abar to extra rows


# ---------------------------------------------------------------------------------------------
# Regeneration, on-the-fly valences, errors, the file
# ---------------------------------------------------------------------------------------------

REGEN = [("interior", 3, 0), ("interior", 5, 0), ("interior", 50, 0), ("boundary", 2, 0),
         ("boundary", 5, 1), ("boundary", 8, 0), ("boundary", 8, 3), ("boundary", 50, 12)]


@pytest.mark.parametrize("kind,N,j", REGEN)
def test_regenerated_tables_agree_basis_free(kind, N, j):
    """Regenerate from scratch (eig may pick another basis) and compare what the evaluator sees."""
    shipped = table(kind, N, j)
    d = _eigen.valence_arrays(kind, N)
    ty = _eigen.type_arrays(_eigen.face_type(kind, N, j))
    fresh = _tables.make_table(kind, N, j, d["lam"], d["U0"], d["jordan"], ty["mu"], ty["W1"])
    np.testing.assert_allclose(fresh.eigenvalues, shipped.eigenvalues, rtol=0, atol=1e-13)
    assert fresh.jordan == shipped.jordan
    rng = np.random.default_rng(N)
    C0 = rng.standard_normal((shipped.K, 3))
    for p in (0, 1, 2, 5, 20, 60):
        a = shipped.T @ J_power_apply(shipped, shipped.Tinv, p)
        b = fresh.T @ J_power_apply(fresh, fresh.Tinv, p)
        assert np.abs(a - b).max() <= 1e-12
        a = np.einsum("kgi,ix->kgx", shipped.G, J_power_apply(shipped, shipped.Tinv @ C0, p))
        b = np.einsum("kgi,ix->kgx", fresh.G, J_power_apply(fresh, fresh.Tinv @ C0, p))
        assert np.abs(a - b).max() <= 1e-12
    for u, v in sample_uv(rng, 10):
        pa = eigen_eval(shipped, C0, u, v)
        pb = eigen_eval(fresh, C0, u, v)
        assert np.abs(pa[0] - pb[0]).max() <= 1e-12


def test_evaluation_matches_subdivision_directly():
    """G J^(n-1) Tinv C0 == P_k Abar A^(n-1) C0 (the surface the tables stand for)."""
    rng = np.random.default_rng(7)
    for kind, N, j in [("interior", 3, 0), ("interior", 7, 0), ("boundary", 2, 0),
                       ("boundary", 6, 0), ("boundary", 6, 2), ("boundary", 9, 1)]:
        t = table(kind, N, j)
        cfg = _eigen.configuration(kind, N, j)
        C = rng.standard_normal((t.K, 3))
        Cn = C.copy()
        for n in range(1, 30):
            direct = cfg.P @ (cfg.Abar @ Cn)
            eig = t.G @ J_power_apply(t, t.Tinv @ C, n - 1)
            assert np.abs(direct - eig).max() <= 1e-12 * max(1.0, np.abs(C).max())
            Cn = cfg.A @ Cn


def test_beyond_the_shipped_range_is_generated():
    for t in (_tables.interior_table(_tables.MAX_SHIPPED_INTERIOR + 1),
              _tables.boundary_table(_tables.MAX_SHIPPED_BOUNDARY + 1, 0),
              _tables.boundary_table(_tables.MAX_SHIPPED_BOUNDARY + 2, 7),
              _tables.boundary_table(100, 49)):
        A = _eigen.configuration(t.kind, t.valence, t.face_index).A
        assert np.abs(A - t.T @ t.J @ t.Tinv).max() <= 1e-13
        assert t.eigenvalues[0] == 1.0 and np.all(t.G[:, :, 0] == 1.0)
    assert _tables.boundary_table(100, 49).jordan == 100
    assert _tables.boundary_table(100, 49) is _tables.boundary_table(100, 49)  # cached


def test_unsupported_valences_and_faces_raise():
    with pytest.raises(CageError, match="valence 2"):
        _tables.interior_table(2)
    assert issubclass(CageError, ValueError)
    for bad in (1, 0, -3):
        with pytest.raises(CageError):
            _tables.interior_table(bad)
    with pytest.raises(CageError):
        _tables.boundary_table(1, 0)
    with pytest.raises(CageError, match="mirror"):
        _tables.boundary_table(5, 2)
    with pytest.raises(CageError):
        _tables.boundary_table(4, -1)
    with pytest.raises(CageError):
        _tables.interior_table(4.0)


def test_shipped_file_format():
    arrays = _tables.read_table_file(_tables.TABLE_FILE)
    assert int(arrays["format_version"]) == _tables.FORMAT_VERSION
    assert int(arrays["max_interior"]) == _tables.MAX_SHIPPED_INTERIOR
    assert int(arrays["max_boundary"]) == _tables.MAX_SHIPPED_BOUNDARY
    for a in arrays.values():
        assert a.dtype != object


def _write_raw(path, arrays):
    with zipfile.ZipFile(path, "w") as zf:
        for name, a in arrays.items():
            with zf.open(f"{name}.npy", "w") as f:
                np.lib.format.write_array(f, np.asarray(a))


def test_corrupted_truncated_or_other_version_files_raise(tmp_path):
    data = open(_tables.TABLE_FILE, "rb").read()
    arrays = dict(_tables.read_table_file(_tables.TABLE_FILE))

    truncated = tmp_path / "truncated.npz"
    truncated.write_bytes(data[: len(data) // 2])
    with pytest.raises(_tables.TableError, match="corrupted or truncated"):
        _tables.read_table_file(truncated)

    flipped = tmp_path / "flipped.npz"
    b = bytearray(data)
    b[len(b) // 3] ^= 0xFF
    flipped.write_bytes(bytes(b))
    with pytest.raises(_tables.TableError):
        _tables.read_table_file(flipped)

    tampered = tmp_path / "tampered.npz"
    changed = dict(arrays)
    U0 = np.array(changed["boundary_007_U0"])
    U0[3, 4] += 1e-9
    changed["boundary_007_U0"] = U0
    _write_raw(tampered, changed)  # keeps the old checksum
    with pytest.raises(_tables.TableError, match="checksum"):
        _tables.read_table_file(tampered)

    other = tmp_path / "v2.npz"
    v2 = dict(arrays)
    v2["format_version"] = np.array(_tables.FORMAT_VERSION + 1, dtype=np.int64)
    v2["checksum"] = np.array(_tables.array_checksum(v2))
    _write_raw(other, v2)
    with pytest.raises(_tables.TableError, match="format version"):
        _tables.read_table_file(other)

    with pytest.raises(_tables.TableError, match="missing"):
        _tables.read_table_file(tmp_path / "absent.npz")

    # round trip: write_table_file is reproducible and read back equal
    a1, a2 = tmp_path / "a1.npz", tmp_path / "a2.npz"
    _tables.write_table_file(a1, arrays)
    _tables.write_table_file(a2, arrays)
    assert a1.read_bytes() == a2.read_bytes()
    back = _tables.read_table_file(a1)
    assert back.keys() == arrays.keys()


def test_loader_reports_a_broken_file(tmp_path, monkeypatch):
    broken = tmp_path / "broken.npz"
    broken.write_bytes(b"not a zip file")
    caches = (_tables._shipped, _tables._type_data, _tables._valence_data, _tables._table)
    monkeypatch.setattr(_tables, "TABLE_FILE", str(broken))
    for c in caches:
        c.cache_clear()
    try:
        with pytest.raises(_tables.TableError, match="python -m precompute"):
            _tables.interior_table(5)
    finally:
        monkeypatch.undo()
        for c in caches:
            c.cache_clear()
    assert _tables.interior_table(5).K == 18


def test_mismatched_decomposition_is_refused():
    """A stored U0 that does not decompose the rebuilt S (other rules, mangled data) raises."""
    d = _eigen.valence_arrays("boundary", 6)
    ty = _eigen.type_arrays("f0")
    U0 = d["U0"].copy()
    U0[:, [3, 4]] = U0[:, [4, 3]]
    with pytest.raises(_tables.TableError, match="does not decompose"):
        _tables.make_table("boundary", 6, 0, d["lam"], U0, d["jordan"], ty["mu"], ty["W1"])


@pytest.mark.parametrize("name, value, what", [
    ("boundary_006_jordan", np.array([999]), r"boundary_006_jordan = 999 is out of range 1\.\.10"),
    ("boundary_006_jordan", np.array([-5]), r"boundary_006_jordan = -5 is out of range"),
    ("boundary_006_jordan", np.array([3]), r"boundary_006_jordan = 3 is no Jordan pair"),
    ("boundary_006_jordan", np.array([6.0]), r"boundary_006_jordan must be 0 or 1 integer"),
    ("boundary_006_jordan", np.array([6, 6]), r"boundary_006_jordan must be 0 or 1 integer"),
    ("boundary_006_lam", np.zeros(5), r"boundary_006_U0 has shape \(12, 12\), expected \(5, 5\)"),
    ("boundary_006_lam", np.full(12, np.nan), r"boundary_006_lam holds nan"),
    ("boundary_006_U0", np.zeros((12, 12), complex), r"boundary_006_U0 has dtype complex128"),
    ("S12_f0_W1", np.zeros(3), r"S12_f0_W1 has shape \(3,\)"),
    ("max_boundary", np.array([50]), r"max_boundary must be one integer"),
])
def test_crafted_table_with_valid_checksum_is_refused(tmp_path, monkeypatch, name, value, what):
    """A tampered field whose checksum was recomputed fails with a TableError, not an IndexError."""
    arrays = dict(_tables.read_table_file(_tables.TABLE_FILE))
    arrays[name] = value
    crafted = tmp_path / "crafted.npz"
    _tables.write_table_file(crafted, arrays)
    caches = (_tables._shipped, _tables._type_data, _tables._valence_data, _tables._table)
    monkeypatch.setattr(_tables, "TABLE_FILE", str(crafted))
    for c in caches:
        c.cache_clear()
    try:
        with pytest.raises(_tables.TableError, match=what):
            _tables.boundary_table(6, 0)
    finally:
        monkeypatch.undo()
        for c in caches:
            c.cache_clear()
