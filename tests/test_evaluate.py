"""Surface.evaluate against the independent brute-force oracle (float64).

Every cage is refined with the plain Catmull-Clark of ``oracle``; a regular face of the refined
mesh is a bicubic B-spline patch, exact, and its (s, t) maps affinely into the coarse ptex face
(``face_domain_corners``). Positions must agree to 1e-12 of the bounding-box diagonal, first
and second derivatives to 1e-10 relative. Near extraordinary vertices the mesh is refined deep
(k up to 9) in a crop around them, so the comparison reaches (u, v) ~ 2^-k.

All queries of one cage go through ONE evaluate call (order 2), cached per session.
"""

from __future__ import annotations

import numpy as np
import pytest

import corpus
import evalhelp as eh
import oracle

ccjax = pytest.importorskip("ccjax")

CASES = corpus.case_params(corpus.ALL_CASES)


def _case_or_skip(name):
    c = corpus.case(name)
    if c is None:
        pytest.skip(f"{name}: shared data folder missing")
    return c


# --------------------------------------------------------------------------- query sets

limit_point_queries = eh.vertex_corner_queries


def evaluated(name):
    return eh.case_evaluation(name)


# --------------------------------------------------------------------------- tests

@pytest.mark.parametrize("name", CASES)
def test_against_refinement_oracle(name):
    """Random regular faces of the mesh refined k = 1, 2, 3 times, 9 (s, t) each (near corners
    included): positions, du, dv, duu, duv, dvv in the coarse ptex frame."""
    c = _case_or_skip(name)
    got, ref = evaluated(name)["global"]
    assert len(ref) > 100
    eh.compare(got, ref, eh.bbox_diag(c.vertices))


@pytest.mark.parametrize("name", corpus.case_params([n for n in corpus.ALL_CASES if n not in corpus.REGULAR_ONLY]))
def test_deep_near_extraordinary_vertices(name):
    """Regular faces 2-3 rings from every EV and n-gon centre after k = 4, 6, 9 refinements (the
    mesh cropped around them): (u, v) within a few 2^-k of the EV corner of the ptex face."""
    c = _case_or_skip(name)
    got, ref = evaluated(name)["deep"]
    assert len(ref) > 0
    # the samples really are close to a corner of their ptex face
    k_max = max(w[0] for w in ref.where)
    corner_dist = np.maximum(np.minimum(ref.u, 1 - ref.u), np.minimum(ref.v, 1 - ref.v))
    deepest = np.array([w[0] == k_max for w in ref.where])
    assert np.all(corner_dist[deepest] <= 4.0 * 2.0 ** -k_max + 1e-15)
    # ... and every ptex face around every EV / n-gon centre is sampled at the deepest level
    P, _, _, _, who = eh.vertex_corner_queries(name)
    evs = set(eh.ev_targets(c))
    needed = {int(p) for p, w in zip(P, who) if w in evs or w < 0}
    missing = needed - set(ref.ptex[deepest].tolist())
    assert not missing, f"ptex faces {sorted(missing)} next to an EV have no deep samples"
    eh.compare(got, ref, eh.bbox_diag(c.vertices))


@pytest.mark.parametrize("name", CASES)
def test_limit_points(name):
    """At every vertex (its corner of each ptex face) the position is the oracle's limit-point
    mask, at every n-gon centre ((1, 1) of each sub-face) the limit point of the face point of the
    once-refined cage; everything else there comes back finite."""
    c = _case_or_skip(name)
    got, (P, U, V, E, who) = evaluated(name)["limit"]
    diag = eh.bbox_diag(c.vertices)
    err = np.linalg.norm(got["position"] - E, axis=1) / diag
    bad = np.flatnonzero(~(err <= 1e-13))
    assert not bad.size, (f"{bad.size} limit points off; worst: query ptex {P[bad[0]]} "
                          f"({U[bad[0]]}, {V[bad[0]]}) vertex {who[bad[0]]}: got {got['position'][bad[0]]}, "
                          f"expected {E[bad[0]]} (rel {err[bad[0]]:.3g})")
    for k in eh.FIELDS + ("normal",):
        assert np.all(np.isfinite(got[k])), f"{k} not finite at a vertex"
    n = np.linalg.norm(got["normal"], axis=1)
    np.testing.assert_allclose(n, 1.0, atol=1e-12)


def test_limit_points_cover_every_vertex_and_centre():
    """Sanity of the query construction on a cage with triangles, a pentagon and every EV kind."""
    c = corpus.case("planar_irregular")
    P, U, V, E, who = limit_point_queries("planar_irregular")
    assert set(who[who >= 0]) == set(range(len(c.vertices)))
    assert set(-1 - who[who < 0]) == {fi for fi, f in enumerate(c.faces) if len(f) != 4}
    assert P.max() == eh.ptex_offsets(c.faces)[-1] - 1


def test_cropped_refinement_is_exact():
    """The cropped deep refinement (helper of the deep test) equals the whole refinement on the
    faces the deep test uses (rings <= 3 of the targets, and their 1-rings)."""
    for name in ("planar_irregular", "iev5", "bfan6"):
        whole = eh.whole_refinement(name, 3)
        crop = eh.cropped_refinements(name, (3,))[3]
        index = {(int(p), tuple(np.round(D, 12).ravel())): fi
                 for fi, (p, D) in enumerate(zip(whole.ptex, whole.D))}
        near = set()
        for t in crop.targets:
            near |= set(eh.face_ring_distance(crop.F, crop.vertex_faces, t, 4))
        assert near
        for g in near:
            fi = index[(int(crop.ptex[g]), tuple(np.round(crop.D[g], 12).ravel()))]
            np.testing.assert_allclose(crop.X[crop.F[g]], whole.X[whole.F[fi]], rtol=0, atol=1e-14)
        # and the regular grids of the ring 2-3 faces agree
        for t in crop.targets:
            for g, d in eh.face_ring_distance(crop.F, crop.vertex_faces, t, 3).items():
                if d < 2:
                    continue
                Pc = crop.regular_grid(g)
                fi = index[(int(crop.ptex[g]), tuple(np.round(crop.D[g], 12).ravel()))]
                Pw = whole.regular_grid(fi)
                assert (Pc is None) == (Pw is None)
                if Pc is not None:
                    np.testing.assert_allclose(Pc, Pw, rtol=0, atol=1e-14)


def test_local_regular_grid_matches_whole_mesh():
    """regular_patch_points on a face's 1-ring of faces equals the call on the whole mesh."""
    mesh = eh.whole_refinement("planar_irregular", 2)
    n_reg = 0
    for fi in range(0, len(mesh.F), 3):
        try:
            Pw = oracle.regular_patch_points(mesh.X, mesh.F, fi)
        except oracle.OracleError:
            Pw = None
        Pl = mesh.regular_grid(fi)
        assert (Pw is None) == (Pl is None), fi
        if Pw is not None:
            n_reg += 1
            np.testing.assert_array_equal(Pw, Pl)
    assert n_reg > 5


def test_interior_valence2_refused():
    c = corpus.interior_valence2()
    with pytest.raises(ccjax.CageError, match=r"(?i)valence[ -]?2|valence 2") as info:
        corpus.surface_class()(corpus.to_cage(c))
    assert "8" in str(info.value)          # names the vertex


def test_orders_agree():
    """order 0 and 1 give the same fields as order 2 (one mixed cage)."""
    name = "planar_irregular"
    s = corpus.surface(name)
    glob = eh.global_reference(name)
    f, u, v = glob.ptex[:256], glob.u[:256], glob.v[:256]
    o2 = eh.evaluate_np(s, f, u, v, order=2)
    o1 = eh.evaluate_np(s, f, u, v, order=1)
    o0 = eh.evaluate_np(s, f, u, v, order=0)
    for k in ("position", "du", "dv", "normal"):
        np.testing.assert_allclose(o1[k], o2[k], rtol=1e-13, atol=1e-13)
    np.testing.assert_allclose(o0["position"], o2["position"], rtol=1e-13, atol=1e-13)
    assert set(o0) == {"position"}
    assert set(o1) == {"position", "du", "dv", "normal"}
