"""The configurations without rotational symmetry (issue 16): darts, sharp corners with
sectors of several faces and sharp vertices without sharp edges (cone points). Their
subdivision matrices are read off ``ccjax.refine`` of a tagged canonical mesh and
decomposed numerically on first use (complex pairs as rotation blocks, Jordan blocks beside
semisimple copies); these tests check the decompositions against the matrices, the
matrices against the Sdc rules, and the evaluator's every path (level stencils, the deep
expansion, the normal at the vertex, the integrals' ring series) against the matrices.
OpenSubdiv's limit surface is checked in test_sharp_evaluate.py."""

import sys
from pathlib import Path

import numpy as np
import pytest

import ccjax
from ccjax._eigen import configuration
from ccjax._eigen.tables import sharp_table
from ccjax._eval.bspline import patch_weights

sys.path.insert(0, str(Path(__file__).resolve().parent))
import osd_sharp_reference as ref_mod  # noqa: E402

SHARP = ([("dart", N, k) for N in range(3, 11) for k in range(N)]
         + [("corner", N, j) for N in range(3, 11) for j in range(N - 1)]
         + [("cone", N, 0) for N in range(3, 11)]
         + [("dart", 30, 0), ("dart", 30, 1), ("dart", 30, 13), ("corner", 31, 0),
            ("corner", 31, 15), ("cone", 40, 0)])


def _jordan(t):
    """J of a table, built here from its fields (not EigenTable.J)."""
    ev = np.asarray(t.eigenvalues)
    J = np.diag(ev)
    if t.jordan >= 0:
        J[t.jordan, t.jordan + 1] = 1.0
    q = t.rotation
    if q >= 0:
        c, s = ev[q] * np.cos(t.angle), ev[q] * np.sin(t.angle)
        J[q:q + 2, q:q + 2] = [[c, s], [-s, c]]
    return J


def test_sharp_configurations_reproduce_their_powers():
    """|A - T J T^-1| <= 1e-13 and max_(p <= 60) |A^p - T J^p T^-1| <= 1e-12 (relative) for
    every dart, corner and cone configuration to valence 10 and some at 30 and 40; the
    eigenvalue moduli are those of numpy.linalg.eigvals(A); the structures that need the
    new decompositions occur (a complex pair at darts of valence >= 6, a Jordan block beside
    a semisimple copy at corners with an even number of faces)."""
    worst = [0.0, 0.0, 0.0]
    rotations = jordans = 0
    for key in SHARP:
        t, cfg = sharp_table(*key), configuration(*key)
        A, T, Ti, J = cfg.A, t.T, t.Tinv, _jordan(t)
        e1 = np.abs(A - T @ J @ Ti).max() / np.abs(A).max()
        Ap, Jp, e2 = np.eye(t.K), np.eye(t.K), 0.0
        for _ in range(60):
            Ap, Jp = A @ Ap, J @ Jp
            e2 = max(e2, np.abs(Ap - T @ Jp @ Ti).max() / np.abs(Ap).max())
        mod = np.sort(np.abs(np.linalg.eigvals(A)))[::-1]
        e3 = np.abs(np.sort(np.abs(t.eigenvalues))[::-1] - mod).max()
        assert e1 <= 1e-13 and e2 <= 1e-12 and e3 <= 1e-6, (key, e1, e2, e3)
        assert np.linalg.cond(T) < 1e5, key
        worst = [max(w, e) for w, e in zip(worst, (e1, e2, e3))]
        rotations += t.rotation >= 0
        jordans += (t.jordan >= 0) and key[0] == "corner"
        if key[0] == "dart" and 6 <= key[1] <= 10:
            assert t.rotation >= 0 and 0 < t.angle < np.pi, key
    assert rotations >= 40 and jordans >= 10, (rotations, jordans)
    print("max |A - TJT^-1| %.1e, |A^p - TJ^pT^-1| %.1e, |moduli| %.1e" % tuple(worst))


@pytest.mark.parametrize("N", [3, 5, 8])
def test_sharp_configurations_follow_the_sdc_rules(N):
    """Row 0 (v0) and the spokes' edge points of S: a dart keeps the smooth vertex rule (row 0
    equals the interior configuration's) and its sharp spoke's edge point is the midpoint;
    corners and cones keep v0 (v' = v); the other spokes are smooth edges."""
    interior = configuration("interior", N, 0).S
    for k in range(N):
        S = configuration("dart", N, k).S
        np.testing.assert_array_equal(S[0], interior[0])
        mid = np.zeros(S.shape[1])
        mid[0] = mid[1 + 2 * k] = 0.5
        np.testing.assert_array_equal(S[1 + 2 * k], mid)
        other = 1 + 2 * ((k + 1) % N)
        np.testing.assert_array_equal(S[other], interior[other])
    for key in [("cone", N, 0)] + [("corner", N, j) for j in range(N - 1)]:
        S = configuration(*key).S
        e0 = np.zeros(S.shape[1])
        e0[0] = 1.0
        np.testing.assert_array_equal(S[0], e0)


def _level(x):
    m = max(x)
    n = 1
    while m < 0.5:  # the dyadic level, by halving (exact), not by a log
        m *= 2.0
        n += 1
    s = 2.0 ** (n - 1)
    us, vs = x[0] * s, x[1] * s
    if us >= 0.5 and vs < 0.5:
        return n, 0, (2 * us - 1, 2 * vs)
    if us >= 0.5:
        return n, 1, (2 * us - 1, 2 * vs - 1)
    return n, 2, (2 * us, 2 * vs - 1)


@pytest.mark.parametrize("name", ["fan7_dart", "fan6_corner", "fan5_cone"])
def test_every_depth_matches_the_subdivision_matrices(name):
    """Surface.evaluate on the sharp leaves at levels 1 .. 40 (the engine's level stencils
    to 12, the deep eigen expansion beyond) equals b(t) P_k Abar A^(n-1) C0 computed with the
    plain matrices; the normal at the vertex itself is the limit of the normals towards it."""
    cage, _ = ref_mod.load(name)
    s = ccjax.Surface(cage)
    plan = s.plan
    pts = plan.M @ np.asarray(cage.vertices)
    checked = set()
    for li in range(len(plan.leaves)):
        leaf = plan.leaves[li]
        if leaf["kind"] != 1 or not np.allclose(leaf["A"], np.eye(2)) or np.any(leaf["b"]):
            continue  # eigen leaves in the ptex face's own frame (the vertex at (0, 0))
        key = plan.config_keys[leaf["cfg"]]
        if key[0] not in ("dart", "corner", "cone") or key in checked:
            continue
        checked.add(key)
        face = int(np.flatnonzero(plan.lookup[:, 0, 0] == li)[0])
        cfg = configuration(*key)
        C0 = pts[leaf["idx"]]
        xs, want = [], []
        for n_target in (1, 2, 5, 12, 13, 20, 40):
            for frac in ((0.7, 0.2), (0.6, 0.9), (0.1, 0.8)):
                x = (frac[0] * 2.0 ** (1 - n_target), frac[1] * 2.0 ** (1 - n_target))
                n, k, (tu, tv) = _level(x)
                b = np.asarray(patch_weights(np.float64(tu), np.float64(tv), 0))[0]
                Cn = C0
                for _ in range(n - 1):
                    Cn = cfg.A @ Cn
                xs.append(x)
                want.append(b @ (cfg.P[k] @ (cfg.Abar @ Cn)))
        xs = np.array(xs)
        ev = s.evaluate(np.full(len(xs), face), xs[:, 0], xs[:, 1], order=1)
        got = np.asarray(ev.position)
        assert np.abs(got - np.array(want)).max() <= 1e-13 * np.abs(C0).max(), key
        # the normal at the vertex and beside it, at the middles of the diagonal's level-n
        # pieces (the family the vertex normal is the limit of: at sharp corners the normal
        # has no limit independent of the approach); converging like lambda_3 / lambda_2 per
        # level, or like 1 / n where a Jordan block leads (corners of two-face sectors)
        d = 1.5 * 2.0 ** -np.array([0.0, 61.0, 241.0, 481.0])
        d[0] = 0.0
        nv = np.asarray(s.evaluate(np.full(4, face), d, d, order=1).normal)
        assert abs(np.linalg.norm(nv[0]) - 1) < 1e-12, key
        gap = np.linalg.norm(nv[1:] - nv[0], axis=1)
        t = plan.tables[leaf["cfg"]]
        if t.jordan >= 0 and t.eigenvalues[t.jordan] == t.eigenvalues[1]:
            assert gap[2] < 0.2 * gap[0] and gap[2] < 1e-2, (key, gap)
        else:
            assert gap[1] < 1e-12, (key, gap)
    assert checked, "no sharp leaf in its ptex face's own frame"


def test_dart_integrals_equal_their_refinement():
    """The integrals' ring series at darts (a complex pair's rotation block, valence 7):
    area and volume of each face at the dart equal the sums over its four children after
    one exact refinement step (whose darts are one level deeper in the series)."""
    from ccjax._integrals import api as I

    cage, _ = ref_mod.load("fan7_dart")
    coarse = ccjax.Surface(cage)
    r1 = ccjax.refine(cage, 1)
    fine = ccjax.Surface(r1.cage)
    assert any(t.rotation >= 0 for t in coarse.plan.tables)
    ref = np.array([0.1, 0.2, 0.5])
    q = ("area", "volume")
    rc = I.integrals(coarse, quantities=q, per_face=True, reference=ref)
    rf = I.integrals(fine, quantities=q, per_face=True, reference=ref)
    fv = np.asarray(cage.face_vertices).reshape(-1, 4)
    at_dart = np.flatnonzero((fv == 0).any(axis=1))
    assert at_dart.size == 7
    for p in at_dart:
        kids, *_ = r1.map_ptex(np.full(4, p), np.array([0.25, 0.75, 0.75, 0.25]),
                               np.array([0.25, 0.25, 0.75, 0.75]))
        assert len(set(kids.tolist())) == 4
        for k in q:
            a, b = float(rc[k][p]), float(np.sum(np.asarray(rf[k])[kids]))
            assert abs(a - b) <= 1e-14 * max(1.0, abs(a)), (p, k, a, b)
