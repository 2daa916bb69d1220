"""ccjax.refine with tags (creases, corners, holes, boundary rules): OpenSubdiv's Sdc rules.

The references in tests/data/osd_refine come from OpenSubdiv 3.5 (see its README); the
small cases below are derived by hand from the rules.
"""

import sys
from pathlib import Path

import numpy as np
import pytest

import ccjax
from ccjax._mesh.cage import Cage, CageError

sys.path.insert(0, str(Path(__file__).resolve().parent))
import osd_refine_reference as osd  # noqa: E402


def _shape(name):
    path = osd.SHAPES / f"{name}.obj"
    if not path.exists():
        pytest.skip(f"{path} not available")
    return ccjax.read_obj(path)


@pytest.mark.parametrize("name", sorted(osd.STORED))
def test_refine_matches_opensubdiv(name):
    ref = np.load(osd.DATA / f"{name}.npz")
    cage = osd.float32_sharpness(_shape(name))
    for level in osd.LEVELS:
        err, holes_agree = osd.compare(cage, ref, level)
        assert err <= 1e-12, (name, level, err)
        assert holes_agree, (name, level)


def test_holes_do_not_move_vertices():
    """OpenSubdiv refines a hole like any face: its reference positions are those of the
    untagged refinement (what lets Surface evaluate the other faces as without holes)."""
    ref = np.load(osd.DATA / "catmark_hole_test4.npz")
    cage = _shape("catmark_hole_test4")
    assert cage.tags.holes.size and not cage.tags.creases.size
    for level in osd.LEVELS:
        err, _ = osd.compare(cage.with_tags(None), ref, level)
        assert err <= 1e-12, (level, err)


def test_the_references_see_the_tags():
    """The comparison can fail: without its tags every stored shape but the hole-only one
    is off by far more than the tolerance, and that one's holes disagree."""
    for name in osd.STORED:
        ref = np.load(osd.DATA / f"{name}.npz")
        err, holes_agree = osd.compare(_shape(name).with_tags(None), ref, 2)
        assert err > 1e-3 or not holes_agree, name


needs_harness = pytest.mark.skipif(
    not osd.HARNESS.exists(), reason="benchmarks/opensubdiv/osd_refine not built (sh "
    "benchmarks/opensubdiv/build.sh)")


@needs_harness
def test_stored_references_match_the_harness():
    for name in osd.STORED:
        ref = np.load(osd.DATA / f"{name}.npz")
        for level in osd.LEVELS:
            points, faces, holes = osd.run_harness(osd.SHAPES / f"{name}.obj", level)
            np.testing.assert_array_equal(points, ref[f"points{level}"])
            np.testing.assert_array_equal(faces, ref[f"faces{level}"])
            np.testing.assert_array_equal(holes, ref[f"holes{level}"])


@needs_harness
def test_every_small_tagged_shape_matches_the_harness():
    """Every tagged regression shape of at most 60 faces that ccjax reads and refines
    (manifold, uniform creasing), levels 1..3, straight from the harness."""
    seen = 0
    for path in sorted(osd.SHAPES.glob("*.obj")):
        if "\nt " not in path.read_text():
            continue
        try:
            cage = ccjax.read_obj(path)
            ccjax.analyse(cage)
        except CageError:
            continue  # hierarchical edits, smooth triangles, non-manifold
        if cage.num_faces > 60:
            continue
        cage = osd.float32_sharpness(cage)
        ref = osd.harness_levels(path)
        for level in osd.LEVELS:
            err, holes_agree = osd.compare(cage, ref, level)
            assert err <= 1e-12 and holes_agree, (path.name, level, err, holes_agree)
        seen += 1
    assert seen >= 35, seen


@needs_harness
def test_random_chaikin_grids_match_the_harness(tmp_path):
    """Random semi-sharp creases (0.2 .. 4, float32 values) on a 5 x 5 grid with the Chaikin
    method, levels 1..3: within 1e-8 of the diagonal (OpenSubdiv computes the new sharpness
    in float32: ~1e-9 here), while the uniform method is >= 1e-3 away."""
    rng = np.random.default_rng(0)
    n = 5
    vid = lambda i, j: j * (n + 1) + i  # noqa: E731
    V = np.array([[i, j, 0.0] for j in range(n + 1) for i in range(n + 1)])
    V[:, 2] = 0.3 * rng.normal(size=len(V))
    F = [[vid(i, j), vid(i + 1, j), vid(i + 1, j + 1), vid(i, j + 1)]
         for j in range(n) for i in range(n)]
    edges = [tuple(e) for e in ccjax.analyse(Cage(V, F)).edges.tolist()]
    for trial in range(4):
        pick = rng.choice(len(edges), 14, replace=False)
        sharp = rng.uniform(0.2, 4.0, 14).astype(np.float32).astype(float)
        cage = Cage(V, F).with_tags(creases=[edges[k] for k in pick], crease_sharpness=sharp,
                                    crease_method="chaikin")
        path = tmp_path / f"c{trial}.obj"
        ccjax.write_obj(path, cage)
        ref = osd.harness_levels(path)
        for level in osd.LEVELS:
            err, holes_agree = osd.compare(cage, ref, level)
            assert err <= 1e-8 and holes_agree, (trial, level, err)
        assert osd.compare(cage.with_tags(crease_method="uniform"), ref, 3)[0] > 1e-3


# ---------------------------------------------------------------- rules by hand
# A 3 x 3 grid of quads in the plane z = 0 with bumps: vertices (i, j) -> 4 j + i.
def grid(**tags):
    rng = np.random.default_rng(1)
    v = np.array([[i, j, 0.0] for j in range(4) for i in range(4)])
    v[:, 2] = rng.normal(size=16)
    f = [[4 * j + i, 4 * j + i + 1, 4 * (j + 1) + i + 1, 4 * (j + 1) + i]
         for j in range(3) for i in range(3)]
    return Cage(v, f, tags=tags or None)


def rows(r, coarse):
    """The fine vertices of refine result r as a dict: vertex point / edge point ids."""
    topo = r.topologies[0]
    F, E = topo.num_faces, topo.num_edges
    edge_id = {tuple(sorted(e)): k for k, e in enumerate(topo.edges.tolist())}
    P = np.asarray(r.cage.vertices)
    return (lambda v: P[F + E + v]), (lambda a, b: P[F + edge_id[tuple(sorted((a, b)))]])


def test_infinitely_sharp_crease_rules():
    # the middle row j = 1 from (0,1) to (3,1): vertices 4..7, a crease across the grid
    cage = grid(creases=[[4, 5], [5, 6], [6, 7]], crease_sharpness=10.0)
    X = cage.vertices
    vp, ep = rows(ccjax.refine(cage, 1), cage)
    # crease vertices: (a + 6 v + b) / 8 along the crease; the edge points are midpoints
    np.testing.assert_allclose(vp(5), (X[4] + 6 * X[5] + X[6]) / 8, atol=1e-15)
    np.testing.assert_allclose(vp(6), (X[5] + 6 * X[6] + X[7]) / 8, atol=1e-15)
    np.testing.assert_allclose(ep(5, 6), (X[5] + X[6]) / 2, atol=1e-15)
    # boundary vertex 4 has three sharp edges (two boundary, one crease): a corner
    np.testing.assert_allclose(vp(4), X[4], atol=1e-15)
    # an interior vertex off the crease keeps the smooth rule
    smooth_vp, _ = rows(ccjax.refine(cage.with_tags(None), 1), cage)
    np.testing.assert_allclose(vp(9), smooth_vp(9), atol=1e-15)


def test_dart_and_sharp_vertex():
    X = grid().vertices
    # a crease ending at interior vertex 5: 5 is a dart (smooth rule), 6 a crease end too
    cage = grid(creases=[[5, 6]], crease_sharpness=10.0)
    vp, ep = rows(ccjax.refine(cage, 1), cage)
    smooth_vp, _ = rows(ccjax.refine(cage.with_tags(None), 1), cage)
    np.testing.assert_allclose(vp(5), smooth_vp(5), atol=1e-15)
    np.testing.assert_allclose(ep(5, 6), (X[5] + X[6]) / 2, atol=1e-15)
    # an infinitely sharp vertex stays put, a corner of sharpness 0 changes nothing
    vp, _ = rows(ccjax.refine(grid(corners=[5, 6], corner_sharpness=[10, 0]), 1), cage)
    np.testing.assert_allclose(vp(5), X[5], atol=1e-15)
    np.testing.assert_allclose(vp(6), smooth_vp(6), atol=1e-15)


def test_fractional_sharpness_blends():
    X = grid().vertices
    smooth = grid()
    s_vp, s_ep = rows(ccjax.refine(smooth, 1), smooth)
    # an edge of sharpness 0.25: edge point 0.25 midpoint + 0.75 smooth
    c = grid(creases=[[5, 6]], crease_sharpness=0.25)
    vp, ep = rows(ccjax.refine(c, 1), c)
    np.testing.assert_allclose(ep(5, 6), 0.25 * (X[5] + X[6]) / 2 + 0.75 * s_ep(5, 6),
                               atol=1e-15)
    # a vertex of sharpness 0.25: 0.25 corner (fixed) + 0.75 smooth
    c = grid(corners=[5], corner_sharpness=0.25)
    vp, _ = rows(ccjax.refine(c, 1), c)
    np.testing.assert_allclose(vp(5), 0.25 * X[5] + 0.75 * s_vp(5), atol=1e-15)
    # crease 4-5-6-7 of sharpness 0.5 at 5: parent crease, child smooth, weight 0.5
    c = grid(creases=[[4, 5], [5, 6], [6, 7]], crease_sharpness=0.5)
    vp, _ = rows(ccjax.refine(c, 1), c)
    np.testing.assert_allclose(vp(5), 0.5 * (X[4] + 6 * X[5] + X[6]) / 8 + 0.5 * s_vp(5),
                               atol=1e-15)
    # sharpness 1.5 and 0.5 meeting at 5: weight = 0.5 (only 0.5 fades); child rule dart
    c = grid(creases=[[4, 5], [5, 6]], crease_sharpness=[1.5, 0.5])
    vp, _ = rows(ccjax.refine(c, 1), c)
    np.testing.assert_allclose(vp(5), 0.5 * (X[4] + 6 * X[5] + X[6]) / 8 + 0.5 * s_vp(5),
                               atol=1e-15)
    # a corner of sharpness 0.6 on a crease of 10: corner -> crease, weight 0.6
    c = grid(creases=[[4, 5], [5, 6]], crease_sharpness=10, corners=[5], corner_sharpness=0.6)
    vp, _ = rows(ccjax.refine(c, 1), c)
    np.testing.assert_allclose(vp(5), 0.6 * X[5] + 0.4 * (X[4] + 6 * X[5] + X[6]) / 8,
                               atol=1e-15)


def test_semi_sharp_is_sharp_for_whole_levels():
    """Sharpness 2: two levels of the sharp rules, the same as infinitely sharp so far."""
    tags = dict(creases=[[4, 5], [5, 6], [6, 7]])
    two = ccjax.refine(grid(crease_sharpness=2.0, **tags), 2).cage
    inf = ccjax.refine(grid(crease_sharpness=10.0, **tags), 2).cage
    np.testing.assert_allclose(two.vertices, inf.vertices, atol=1e-15)
    three = ccjax.refine(grid(crease_sharpness=2.0, **tags), 3).cage
    assert three.tags.creases.size == 0  # after two levels the crease is smooth
    assert np.abs(three.vertices - ccjax.refine(grid(crease_sharpness=10.0, **tags),
                                                3).cage.vertices).max() > 1e-3


def test_child_tags_and_repeated_refinement():
    cage = grid(creases=[[5, 6]], crease_sharpness=2.5, corners=[9], corner_sharpness=1.25,
                holes=[4], boundary="edge_and_corner")
    one = ccjax.refine(cage, 1).cage
    t = one.tags
    assert t.crease_sharpness.tolist() == [1.5, 1.5] and t.corner_sharpness.tolist() == [0.25]
    assert t.holes.tolist() == [16, 17, 18, 19]  # the children of face 4 (corners 16..19)
    assert t.boundary == "edge_and_corner"
    two = ccjax.refine(one, 1).cage
    assert two.tags.crease_sharpness.tolist() == [0.5] * 4 and two.tags.corners.size == 0
    assert len(two.tags.holes) == 16
    np.testing.assert_allclose(two.vertices, ccjax.refine(cage, 2).cage.vertices, atol=1e-15)
    r = ccjax.refine(cage, 2)
    np.testing.assert_allclose(r.matrix @ cage.vertices, r.cage.vertices, atol=1e-14)
    np.testing.assert_allclose(r.matrix.sum(axis=1), 1.0, atol=1e-14)  # affine


def test_boundary_rules():
    X = grid().vertices
    edge_only = rows(ccjax.refine(grid(), 1), grid())[0]
    np.testing.assert_allclose(edge_only(0), (X[1] + 6 * X[0] + X[4]) / 8, atol=1e-15)
    c = grid(boundary="edge_and_corner")
    vp = rows(ccjax.refine(c, 1), c)[0]
    np.testing.assert_allclose(vp(0), X[0], atol=1e-15)  # a boundary vertex of one face
    np.testing.assert_allclose(vp(1), edge_only(1), atol=1e-15)
    c = grid(boundary="none")
    r = ccjax.refine(c, 1)
    np.testing.assert_array_equal(r.cage.vertices, ccjax.refine(grid(), 1).cage.vertices)
    # every face touches the boundary of a 3 x 3 grid but the middle one (4): 32 child holes
    assert r.cage.tags.holes.tolist() == [k for k in range(36) if k // 4 != 4]
    # infinitely sharp boundary edges keep their faces (OpenSubdiv's rule)
    ring = [0, 1, 2, 3, 7, 11, 15, 14, 13, 12, 8, 4, 0]
    c = grid(boundary="none", creases=list(zip(ring[:-1], ring[1:])), crease_sharpness=10)
    assert ccjax.refine(c, 1).cage.tags.holes.size == 0


def test_chaikin_child_sharpness_and_edge_points():
    """Chaikin: the half of a semi-sharp edge at a vertex takes 3/4 of its sharpness plus 1/4
    of the mean of the other semi-sharp edges there, less 1 (worked by hand: edges of
    sharpness 1, 2, 3 meeting at vertex 5 of the grid); the edge point is the midpoint only
    where both halves stay sharp, else the blend with weight s itself (OpenSubdiv's, even
    for s > 1); uniform creasing is unchanged."""
    s1, s2, s3 = 1.0, 2.0, 3.0
    tags = dict(creases=[[5, 6], [5, 9], [1, 5]], crease_sharpness=[s1, s2, s3])
    r = ccjax.refine(grid(crease_method="chaikin", **tags), 1)
    topo = r.topologies[0]
    F, E = topo.num_faces, topo.num_edges
    edge_id = {tuple(sorted(e)): k for k, e in enumerate(topo.edges.tolist())}
    got = {tuple(map(int, c)): float(x) for c, x in zip(r.cage.tags.creases,
                                                       r.cage.tags.crease_sharpness)}
    at5 = {(5, 6): 0.75 * 1 + 0.25 * 2.5 - 1, (5, 9): 0.75 * 2 + 0.25 * 2.0 - 1,
           (1, 5): 0.75 * 3 + 0.25 * 1.5 - 1}  # 0.375, 1.0, 1.625
    far = {(5, 6): 0.0, (5, 9): 1.0, (1, 5): 2.0}  # one semi-sharp edge there: s - 1
    for (a, b), want in at5.items():
        ep = F + edge_id[tuple(sorted((a, b)))]
        assert got.get((F + E + 5, ep), got.get((ep, F + E + 5), 0.0)) == pytest.approx(want, abs=1e-15)
        other = a if b == 5 else b
        half = got.get((F + E + other, ep), got.get((ep, F + E + other), 0.0))
        assert half == pytest.approx(far[(a, b)], abs=1e-15)
    # edge points: (5, 6) (s = 1, its far half falls to 0) and (5, 9) (s = 2, both stay)
    smooth = ccjax.refine(grid(), 1).cage.vertices
    P, X = np.asarray(r.cage.vertices), grid().vertices
    for (a, b), w in (((5, 6), 1.0), ((5, 9), 1.0), ((1, 5), 1.0)):
        ep = F + edge_id[tuple(sorted((a, b)))]
        mid = 0.5 * (X[a] + X[b])
        np.testing.assert_allclose(P[ep], w * mid + (1 - w) * smooth[ep], atol=1e-15)
    c = grid(crease_method="chaikin", creases=[[5, 6], [5, 9]], crease_sharpness=[1.5, 0.5])
    r = ccjax.refine(c, 1)  # (5, 6): at 5: 0.75 * 1.5 + 0.25 * 0.5 - 1 = 0.25; at 6: 0.5
    ep = F + edge_id[(5, 6)]
    np.testing.assert_allclose(np.asarray(r.cage.vertices)[ep], 0.5 * (X[5] + X[6]), atol=1e-15)
    c = grid(crease_method="chaikin", creases=[[5, 6], [5, 9]], crease_sharpness=[1.5, 3.5])
    r = ccjax.refine(c, 1)  # (5, 6): at 5: 1.125 + 0.875 - 1 = 1; at 6: 0.5: both sharp
    np.testing.assert_allclose(np.asarray(r.cage.vertices)[ep], 0.5 * (X[5] + X[6]), atol=1e-15)
    c = grid(crease_method="chaikin", creases=[[5, 6], [6, 7]], crease_sharpness=[1.2, 0.2])
    r = ccjax.refine(c, 1)  # (5, 6): at 6: 0.9 + 0.05 - 1 < 0: the blend with w = 1.2
    np.testing.assert_allclose(np.asarray(r.cage.vertices)[ep],
                               1.2 * 0.5 * (X[5] + X[6]) - 0.2 * smooth[ep], atol=1e-14)
    u = ccjax.refine(grid(creases=[[5, 6], [6, 7]], crease_sharpness=[1.2, 0.2]), 1)
    np.testing.assert_allclose(np.asarray(u.cage.vertices)[ep], 0.5 * (X[5] + X[6]), atol=1e-15)


def test_refine_cli_keeps_tags(tmp_path):
    from ccjax._cli.entry import main

    src = tmp_path / "c.obj"
    ccjax.write_obj(src, grid(creases=[[5, 6]], crease_sharpness=3.0, boundary="none"))
    out = tmp_path / "r.obj"
    assert main(["refine", str(src), "-o", str(out), "--levels", "1"]) == 0
    back = ccjax.read_obj(out)
    assert back.tags == ccjax.refine(ccjax.read_obj(src), 1).cage.tags
