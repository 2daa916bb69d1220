"""The structured decomposition of S (ccjax._eigen.structured.structured_decomposition) against dense eig.

Basis-free comparisons (eigenvalues, Jordan placement, U J^p U^-1, A^p, evaluated sub-patch
control points), since a repeated eigenvalue's basis is not unique. Also the vectorised
limit_normal_weights against the pair-by-pair definition.
"""

import numpy as np
import pytest

from ccjax import _eigen
from ccjax._eigen import decompose
from ccjax._eval import eigenbasis as _evaluate

from ccjax._eigen import tables as _tables

INTERIOR = list(range(3, 13)) + [51, 64, 100]
BOUNDARY = list(range(2, 14)) + [51, 53, 64, 100]
CASES = [("interior", N) for N in INTERIOR] + [("boundary", N) for N in BOUNDARY]


def jpow(lam, jordan, X, p):
    """J^p X (p >= 0) for diag(lam) plus J[r, r+1] = 1, r in jordan."""
    out = X * (lam ** p)[:, None]
    for r in jordan:
        if p >= 1:
            out[r] += p * lam[r] ** (p - 1) * X[r + 1]
    return out


@pytest.fixture(scope="module")
def decompositions():
    out = {}
    for kind, N in CASES:
        S = _eigen.configuration(kind, N, 0).S
        out[kind, N] = (S, _eigen.decompose_s(S, kind, N, method="dense"),
                        _eigen.decompose_s(S, kind, N, method="structured"))
    return out


@pytest.mark.parametrize("kind,N", CASES)
def test_structured_matches_dense(decompositions, kind, N):
    S, d, f = decompositions[kind, N]
    n = S.shape[0]
    np.testing.assert_allclose(f.lam, d.lam, rtol=0, atol=1e-13)
    assert np.all(np.diff(f.lam) <= 0) and f.lam[0] == 1.0
    assert f.jordan == d.jordan
    r = -1 if not f.jordan else f.jordan[0]
    if kind == "boundary" and N % 4 != 3:
        assert (r, f.lam[r]) == ((N, 0.25) if N % 2 == 0 else ((N - 1) // 2, 0.5))
        assert f.lam[r] == f.lam[r + 1]
    else:
        assert r == -1
    assert np.all(f.U0[:, 0] == 1.0)
    # unit columns (but the generalised vector, whose scale is fixed by (S - lam) w = v)
    norms = np.linalg.norm(f.U0[:, 1:], axis=0)
    skip = {r + 1 - 1} if r >= 0 else set()  # index into columns 1..
    keep = [c for c in range(n - 1) if c not in skip]
    np.testing.assert_allclose(norms[keep], 1.0, atol=1e-13)
    if r >= 0:  # the Jordan pair: (S - lam_r) w = v_r and w orthogonal to v_r (shortest)
        v, w = f.U0[:, r], f.U0[:, r + 1]
        assert np.abs(S @ w - f.lam[r] * w - v).max() < 1e-13
        assert abs(v @ w) < 1e-13
        np.testing.assert_allclose(np.abs(w), np.abs(d.U0[:, r + 1]), atol=1e-10)
    # the structured inverse
    assert np.abs(f.U0inv @ f.U0 - np.eye(n)).max() < 1e-12
    J = _eigen.jordan_matrix(f.lam, f.jordan)
    scale = np.abs(S).max()
    assert np.abs(S - f.U0 @ J @ f.U0inv).max() / scale < 2e-14
    # basis free: U J^p U^-1 of both routes, and S^p
    Sp = np.eye(n)
    for p in range(61):
        a = f.U0 @ jpow(f.lam, f.jordan, f.U0inv, p)
        b = d.U0 @ jpow(d.lam, d.jordan, d.U0inv, p)
        assert np.abs(a - b).max() < 1e-13, p
        assert np.abs(a - Sp).max() / np.abs(Sp).max() < 2e-13, p  # dense: 1.1e-13 at N = 100
        Sp = S @ Sp


TABLES = [("interior", 5, 0), ("interior", 12, 0), ("interior", 50, 0), ("boundary", 2, 0),
          ("boundary", 5, 1), ("boundary", 8, 0), ("boundary", 8, 3), ("boundary", 11, 2),
          ("boundary", 50, 12)]


@pytest.mark.parametrize("kind,N,j", TABLES)
def test_structured_tables_agree_with_shipped(kind, N, j):
    """Tables completed from the structured decomposition give what the shipped ones give."""
    shipped = _tables.interior_table(N) if kind == "interior" else _tables.boundary_table(N, j)
    d = _eigen.valence_arrays(kind, N, method="structured")
    ty = _eigen.type_arrays(_eigen.face_type(kind, N, j))
    fresh = _tables.make_table(kind, N, j, d["lam"], d["U0"], d["jordan"], ty["mu"], ty["W1"],
                               U0inv=d["U0inv"])
    np.testing.assert_allclose(fresh.eigenvalues, shipped.eigenvalues, rtol=0, atol=1e-13)
    assert fresh.jordan == shipped.jordan
    A = _eigen.configuration(kind, N, j).A
    assert np.abs(A - fresh.T @ fresh.J @ fresh.Tinv).max() / np.abs(A).max() < 2e-14
    C0 = np.random.default_rng(N).standard_normal((shipped.K, 3))
    jt = (fresh.jordan,) if fresh.jordan >= 0 else ()
    js = (shipped.jordan,) if shipped.jordan >= 0 else ()
    for p in (0, 1, 2, 5, 20, 60):
        a = np.einsum("kgi,ix->kgx", shipped.G, jpow(shipped.eigenvalues, js, shipped.Tinv @ C0, p))
        b = np.einsum("kgi,ix->kgx", fresh.G, jpow(fresh.eigenvalues, jt, fresh.Tinv @ C0, p))
        assert np.abs(a - b).max() <= 1e-12
    # the limit normal at the vertex, sum_ij W_ij Chat_i x Chat_j (W itself depends on the basis)
    normals = []
    for t in (shipped, fresh):
        W, Ch = _evaluate.limit_normal_weights(t), t.Tinv @ C0
        normals.append(np.sum(np.cross(Ch, W @ Ch), axis=0))  # as _evaluate.vertex_normals
    np.testing.assert_allclose(normals[1], normals[0], rtol=1e-10,
                               atol=1e-12 * np.abs(normals[0]).max())


@pytest.mark.parametrize("kind,N", [("interior", 200), ("boundary", 200), ("boundary", 201)])
def test_high_valence_accuracy(kind, N):
    """Valence 200 on the fly: the structured route at the accuracy of the shipped tables."""
    S = _eigen.configuration(kind, N, 0).S
    f = _eigen.decompose_s(S, kind, N)  # auto: structured above DENSE_MAX
    n = S.shape[0]
    J = _eigen.jordan_matrix(f.lam, f.jordan)
    assert np.abs(S - f.U0 @ J @ f.U0inv).max() < 3e-14
    rng = np.random.default_rng(1)
    X = rng.standard_normal((n, 4))
    Y, Z = X.copy(), f.U0inv @ X
    for p in range(1, 61):
        Y = S @ Y
        Z = jpow(f.lam, f.jordan, Z, 1) if p else Z
        assert np.abs(f.U0 @ Z - Y).max() / np.abs(Y).max() < 1e-13, p


def test_auto_uses_structured_route_beyond_dense_max(monkeypatch):
    def boom(*a, **k):
        raise AssertionError("dense eig called")

    monkeypatch.setattr(decompose, "eig_decomposition", boom)
    for kind in ("interior", "boundary"):
        d = _eigen.valence_arrays(kind, _eigen.DENSE_MAX + 1)
        assert d["U0inv"].shape == d["U0"].shape


def test_structure_checked_and_fallback():
    """An S without the structure is refused by the structured route; auto falls back."""
    for kind, N in (("interior", 60), ("boundary", 60)):
        S = _eigen.configuration(kind, N, 0).S.copy()
        S[5, 9] += 1e-3
        S[5, 5] -= 1e-3  # keep the row sum (the eigenvalue 1 stays)
        with pytest.raises(_eigen._StructureError):
            _eigen.decompose_s(S, kind, N, method="structured")
        dec = _eigen.decompose_s(S, kind, N)  # auto: dense fallback
        J = _eigen.jordan_matrix(dec.lam, dec.jordan)
        assert np.abs(S - dec.U0 @ J @ dec.U0inv).max() < 1e-12
    with pytest.raises(ValueError, match="method"):
        _eigen.decompose_s(S, "boundary", 60, method="qr")


# ---------------------------------------------------------------------------------------------
# limit_normal_weights: the vectorised version against the pair-by-pair definition
# ---------------------------------------------------------------------------------------------

def normal_weights_reference(table, tol=1e-10):
    """The definition, pair by pair (the former implementation)."""
    from ccjax._eval.bspline import patch_weights

    b = np.asarray(patch_weights(np.float64(0.5), np.float64(0.5), 1))
    yu, yv = b[1] @ table.G[1], b[2] @ table.G[1]
    lam = table.eigenvalues
    terms = [(i, lam[i], 0, yu[i], yv[i]) for i in range(1, table.K) if lam[i] != 0]
    r = table.jordan
    if r >= 0 and lam[r] != 0:
        terms.append((r + 1, lam[r], 1, yu[r] / lam[r], yv[r] / lam[r]))
    scale = max(np.max(np.abs(yu)), np.max(np.abs(yv)))
    pairs = []
    for a in range(len(terms)):
        for c in range(a + 1, len(terms)):
            i, li, pi, ui, vi = terms[a]
            j, lj, pj, uj, vj = terms[c]
            w = ui * vj - uj * vi
            if i != j and abs(w) > tol * scale * scale:
                pairs.append((li * lj, pi + pj, i, j, w))
    W = np.zeros((table.K, table.K))
    if not pairs:
        return W
    top = max(p[0] for p in pairs)
    group = [p for p in pairs if p[0] >= top * (1 - 1e-9)]
    deg = max(p[1] for p in group)
    for _, dg, i, j, w in group:
        if dg == deg:
            W[i, j] += w
            W[j, i] -= w
    return W / 2.0


class _Fake:
    """A table-like object with chosen eigenvalues / Jordan block and random G."""

    def __init__(self, lam, jordan, seed):
        self.K = len(lam)
        self.eigenvalues = np.asarray(lam, float)
        self.jordan = jordan
        self.rotation = -1
        self.G = np.random.default_rng(seed).standard_normal((3, 16, self.K))


@pytest.mark.parametrize("kind,N,j", [("interior", 3, 0), ("interior", 6, 0), ("boundary", 2, 0),
                                      ("boundary", 4, 1), ("boundary", 5, 0), ("boundary", 9, 3),
                                      ("boundary", 7, 2), ("interior", 60, 0),
                                      ("boundary", 61, 5)])
def test_limit_normal_weights_vectorised(kind, N, j):
    """Valence 60 / 61 (more than 64 terms) take the leading-terms-first route."""
    t = _tables.interior_table(N) if kind == "interior" else _tables.boundary_table(N, j)
    W, ref = _evaluate.limit_normal_weights(t), normal_weights_reference(t)
    np.testing.assert_array_equal(W != 0, ref != 0)
    np.testing.assert_allclose(W, ref, rtol=1e-13, atol=0)


def test_limit_normal_weights_ties_and_jordan():
    # repeated top eigenvalues (several pairs in the top group), a Jordan pair on top, zeros
    for lam, r in (([1, .5, .5, .5, .25, .25, 0], -1), ([1, .5, .5, .25, .1, 0], 1),
                   ([1, .6, .25, .25, .2], 2), ([1, 0, 0], -1), ([1.0], -1),
                   # more than 64 terms: leading terms first; all equal, so that bound fails
                   # and every pair is searched; and a clear leader among 100
                   ([1] + [.5] * 99, -1), ([1, .9, .8] + [.1] * 97, -1)):
        for seed in range(3):
            t = _Fake(lam, r, seed)
            np.testing.assert_allclose(_evaluate.limit_normal_weights(t),
                                       normal_weights_reference(t), rtol=0, atol=1e-15)
