"""Tests of the tag model on ccjax.Cage (creases, corners, holes, boundary rule)."""

import numpy as np
import pytest

from ccjax._mesh.cage import INFINITE_SHARPNESS, Cage, CageError, Tags

# a 2 x 1 strip of quads: vertices 0 1 2 / 3 4 5, faces (0 1 4 3) and (1 2 5 4)
V = [[0, 0, 0], [1, 0, 0], [2, 0, 0], [0, 1, 0], [1, 1, 0], [2, 1, 0]]
F = [[0, 1, 4, 3], [1, 2, 5, 4]]


def strip(**tags):
    return Cage(V, F, tags=tags or None)


def test_untagged_cage_is_as_before():
    cage = Cage(V, F)
    assert cage.tags.empty and cage.tags == Tags()
    assert repr(cage) == "Cage(6 vertices, 2 faces: 2 quad)"
    assert cage == cage and cage != Cage(V, F)  # identity equality, as before
    assert hash(cage) == hash(cage)
    assert cage.with_vertices(np.ones((6, 3))).tags.empty


def test_tags_are_stored_sorted_and_read_only():
    cage = strip(creases=[[4, 1], [1, 0]], crease_sharpness=[2.5, 10.0], corners=[5, 0],
                 corner_sharpness=[1.0, 0.5], holes=[1], boundary="edge_and_corner")
    t = cage.tags
    assert t.creases.tolist() == [[0, 1], [1, 4]] and t.crease_sharpness.tolist() == [10.0, 2.5]
    assert t.corners.tolist() == [0, 5] and t.corner_sharpness.tolist() == [0.5, 1.0]
    assert t.holes.tolist() == [1] and t.boundary == "edge_and_corner"
    assert INFINITE_SHARPNESS == 10.0
    for a in (t.creases, t.crease_sharpness, t.corners, t.corner_sharpness, t.holes):
        with pytest.raises(ValueError):
            a[0] = 0
    with pytest.raises(AttributeError):
        t.boundary = "none"
    with pytest.raises(AttributeError):
        cage.tags = Tags()
    # one sharpness for all, and order-independent equality / hashing
    same = strip(creases=[[1, 0], [1, 4]], crease_sharpness=3.0)
    assert same.tags == strip(creases=[[4, 1], [0, 1]], crease_sharpness=[3.0, 3.0]).tags
    assert hash(same.tags) == hash(Tags(creases=[[0, 1], [1, 4]], crease_sharpness=3))
    assert same.tags != strip(creases=[[1, 0], [1, 4]], crease_sharpness=2.0).tags
    assert cage.with_vertices(np.zeros((6, 3))).tags == t
    assert cage.with_tags(None).tags.empty
    assert cage.with_tags(boundary="none").tags.boundary == "none"
    assert "2 creases (sharpness 2.5..10, 1 infinite)" in repr(cage)


@pytest.mark.parametrize("tags, what", [
    (dict(creases=[[0, 1]], crease_sharpness=-0.5), "crease 0: sharpness -0.5 must be"),
    (dict(creases=[[0, 1]], crease_sharpness=np.nan), "crease 0: sharpness nan must be"),
    (dict(creases=[[0, 1]], crease_sharpness=np.inf), "crease 0: sharpness inf must be"),
    (dict(creases=[[0, 1], [1, 2]], crease_sharpness=[1, 2, 3]), "3 values for 2 creases"),
    (dict(creases=[[0, 4]], crease_sharpness=1), "crease 0: vertices (0, 4) are not joined"),
    (dict(creases=[[1, 2], [0, 2]], crease_sharpness=1), "crease 1: vertices (0, 2) are not"),
    (dict(creases=[[0, 0]], crease_sharpness=1), "the same vertex twice"),
    (dict(creases=[[0, 9]], crease_sharpness=1), "crease 0: vertex 9 is not a vertex"),
    (dict(creases=[[0, 1], [1, 0]], crease_sharpness=1), "crease 1: edge (0, 1) is given more"),
    (dict(creases=[0, 1, 2], crease_sharpness=1), "must be vertex pairs"),
    (dict(corners=[6], corner_sharpness=1), "corner 0: vertex 6 is not a vertex"),
    (dict(corners=[-1], corner_sharpness=1), "corner 0: id -1 is negative"),
    (dict(corners=[2, 3, 2], corner_sharpness=1), "corner 2: vertex 2 is given more than once"),
    (dict(corners=[2], corner_sharpness=-1), "corner 0: sharpness -1.0"),
    (dict(corners=[2.5], corner_sharpness=1), "is not an integer id"),
    (dict(holes=[2]), "hole 0: face 2 is not a face"),
    (dict(holes=[1, 1]), "hole 1: face 1 is given more than once"),
    (dict(holes=[0, 1]), "every face (2) is a hole"),
    (dict(boundary="edge_and_corners"), "boundary rule 'edge_and_corners' is not one of"),
    (dict(crease_method="normal"), "crease method 'normal' is not one of"),
    (dict(fvar_boundary=1.5), "fvar_boundary must be an int"),
])
def test_bad_tags_refused(tags, what):
    with pytest.raises(CageError) as err:
        strip(**tags)
    assert what in str(err.value), str(err.value)


def test_tags_argument_types():
    with pytest.raises(CageError, match="tags must be a ccjax.Tags or a dict"):
        Cage(V, F, tags=[1, 2])
    t = Tags(corners=[0], corner_sharpness=1)
    assert Cage(V, F, tags=t).tags is t
    with pytest.raises(CageError, match="vertex 0 is not a vertex"):  # checked against each cage
        Cage(np.zeros((0, 3)), face_vertices=[], face_offsets=[0], tags=t)


# ---------------------------------------------------------------- Surface stays honest
# a 3 x 3 grid: interior vertices 5, 6, 9, 10; interior edge (5, 6); boundary edge (0, 1)
GV = [[i, j, 0.1 * i * j] for j in range(4) for i in range(4)]
GF = [[4 * j + i, 4 * j + i + 1, 4 * (j + 1) + i + 1, 4 * (j + 1) + i]
      for j in range(3) for i in range(3)]


@pytest.mark.parametrize("tags, levels", [
    (dict(creases=[[6, 5], [9, 10]], crease_sharpness=[0.5, 10]), 1),  # (9, 10): darts at both ends
    (dict(corners=[10, 0], corner_sharpness=[0, 3]), 3),
])
def test_surface_evaluates_semi_sharp_and_isolated_sharp_edges(tags, levels):
    """Semi-sharp tags and an infinitely sharp edge with darts at both ends, evaluated as
    they are: the surface of refine(cage, levels) (whose tags are used up / split) at the
    mapped queries, and not the untagged surface."""
    from ccjax import Surface
    from osd_sharp_reference import through_refine

    rng = np.random.default_rng(5)
    lifted = np.asarray(GV, float) + np.c_[0 * rng.random((len(GV), 2)), rng.random(len(GV))]
    cage = Cage(lifted, GF, tags=tags)  # (not flat: a flat cage's creases change nothing)
    f, u, v = rng.integers(0, 9, 40), rng.random(40), rng.random(40)
    got = np.asarray(Surface(cage).evaluate(f, u, v, order=0).position)
    want = through_refine(cage, (levels,), f, u, v)[0]
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-14)
    smooth = np.asarray(Surface(cage.with_tags(None)).evaluate(f, u, v, order=0).position)
    assert np.abs(smooth - want).max() > 1e-3


def test_surface_accepts_tags_that_leave_it():
    from ccjax import Surface

    ring = [0, 1, 2, 3, 7, 11, 15, 14, 13, 12, 8, 4, 0]
    for tags in (dict(boundary="edge_only"),
                 dict(creases=[[5, 6]], crease_sharpness=0.0, corners=[9], corner_sharpness=0),
                 dict(creases=[[0, 1], [1, 2]], crease_sharpness=4.0),  # boundary: sharp anyway
                 dict(boundary="none", creases=list(zip(ring[:-1], ring[1:])),
                      crease_sharpness=10.0),  # no face removed
                 dict(fvar_boundary=1, crease_method="chaikin")):
        cage = Cage(GV, GF, tags=tags)
        assert Surface(cage).cage is cage  # (the plan does not read tags: the same surface)


def test_semi_sharp_cage_is_exactly_a_refined_one():
    """With finite sharpness only, refine(cage, ceil(s)) leaves the smooth rules: its limit
    surface is the tagged one; one level more gives the same surface at every (face, u, v) of
    the coarse cage; Surface evaluates the tagged cage (and the cage refined once, which still
    carries sharpness) to the same numbers; the tags matter."""
    import ccjax
    from ccjax import Surface

    cube_v = [[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0], [0, 0, 1], [1, 0, 1], [1, 1, 1],
              [0, 1, 1]]
    cube_f = [[0, 3, 2, 1], [4, 5, 6, 7], [0, 1, 5, 4], [1, 2, 6, 5], [2, 3, 7, 6], [3, 0, 4, 7]]
    tags = dict(creases=[[4, 5], [5, 6], [6, 7], [7, 4]], crease_sharpness=1.5,
                corners=[0], corner_sharpness=0.7)
    cage = Cage(cube_v, cube_f, tags=tags)
    from osd_sharp_reference import through_refine

    rng = np.random.default_rng(3)
    f = rng.integers(0, 6, 40)
    u, v = rng.random(40), rng.random(40)
    pos = through_refine(cage, (2, 3), f, u, v)
    np.testing.assert_allclose(pos[0], pos[1], rtol=0, atol=1e-14)
    # Surface evaluates the tags as they are (levels refined locally): the same surface
    got = np.asarray(Surface(cage).evaluate(f, u, v, order=0).position)
    np.testing.assert_allclose(got, pos[0], rtol=0, atol=1e-14)
    r = ccjax.refine(cage, 1)  # sharpness 0.5 left
    ff, fu, fv, _, _ = r.map_ptex(f, u, v)
    got1 = np.asarray(Surface(r.cage).evaluate(ff, fu, fv, order=0).position)
    np.testing.assert_allclose(got1, pos[0], rtol=0, atol=1e-14)
    smooth = np.asarray(Surface(Cage(cube_v, cube_f)).evaluate(f, u, v, order=0).position)
    assert np.abs(smooth - pos[0]).max() > 1e-2


# ---------------------------------------------------------------- holes
def _box(holes=(), boundary="edge_only", n=1):
    """A jittered cube refined n times (closed; valence-3 EVs), with holes (cage face ids)."""
    import ccjax

    cube_v = [[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0], [0, 0, 1], [1, 0, 1], [1, 1, 1],
              [0, 1, 1]]
    cube_f = [[0, 3, 2, 1], [4, 5, 6, 7], [0, 1, 5, 4], [1, 2, 6, 5], [2, 3, 7, 6],
              [3, 0, 4, 7]]
    c = ccjax.refine(Cage(cube_v, cube_f), n).cage
    v = c.vertices + 0.03 * np.random.default_rng(1).normal(size=c.vertices.shape)
    return c.with_vertices(v).with_tags(dict(holes=list(holes), boundary=boundary) if holes
                                         else None)


@pytest.fixture(scope="module")
def holed():
    from ccjax import Surface

    return Surface(_box(holes=[2, 7, 11])), Surface(_box())


def test_holes_leave_the_rest_of_the_surface(holed):
    """A hole is not part of the surface and changes nothing else (OpenSubdiv refines every
    face alike: tests/test_sharp_refine.py's catmark_hole_test4 reference matches the untagged
    refinement): the other faces evaluate bit for bit as without the holes; queries on a
    hole are refused, concrete or traced."""
    import jax

    s, plain = holed
    assert s.has_holes and np.flatnonzero(s.hole_ptex).tolist() == [2, 7, 11]
    rng = np.random.default_rng(0)
    f = rng.choice(np.flatnonzero(~s.hole_ptex), 50)
    u, v = rng.random(50), rng.random(50)
    a, b = s.evaluate(f, u, v, order=2), plain.evaluate(f, u, v, order=2)
    for name in ("position", "du", "dv", "duu", "duv", "dvv"):
        np.testing.assert_array_equal(np.asarray(getattr(a, name)), np.asarray(getattr(b, name)))
    with pytest.raises(ValueError, match=r"query 1: ptex face 7 is a hole \(cage face 7: not "
                                         r"part of the surface\) \(2 such queries\)"):
        s.evaluate([0, 7, 11], [0.5] * 3, [0.5] * 3)
    with pytest.raises(ValueError, match="is a hole"):
        s.limit_stencils([2], [0.5], [0.5])
    with pytest.raises(Exception, match="hole"):
        jax.block_until_ready(jax.jit(lambda f: s.evaluate(f, jnp_half(), jnp_half()).position)(
            np.array([7], np.int32)))
    assert np.all(np.isfinite(np.asarray(
        jax.jit(lambda f: s.evaluate(f, jnp_half(), jnp_half()).position)(np.array([3],
                                                                              np.int32)))))


def jnp_half():
    import jax.numpy as jnp

    return jnp.full((1,), 0.5)


def test_holes_in_the_applications(holed):
    """tessellate, scatter, area sampling, the integrals and the bakes leave the holes out."""
    import ccjax
    from ccjax._integrals.api import IntegralError
    from ccjax._apps.scatter import area_samples, stratified_samples

    s, plain = holed
    keep = ~s.hole_ptex
    m = ccjax.tessellate(s, 2)
    assert len(m.faces) == keep.sum() * 8 and not m.is_watertight
    assert not np.isin(m.vertex_attributes["ptex_face"], np.flatnonzero(s.hole_ptex)).any()
    ref = plain.evaluate(m.vertex_attributes["ptex_face"], m.vertex_attributes["ptex_u"],
                         m.vertex_attributes["ptex_v"], order=0).position
    np.testing.assert_allclose(m.vertices, np.asarray(ref), rtol=0, atol=1e-15)
    st = stratified_samples(s, 2)
    assert len(st) == keep.sum() * 4 and keep[st.face].all()
    with pytest.raises(ValueError, match="is a hole"):
        stratified_samples(s, 2, faces=[7])
    assert keep[area_samples(s, 300, seed=2).face].all()
    per = np.asarray(ccjax.integrals(plain, quantities=("area",), per_face=True)["area"])
    got = ccjax.integrals(s, quantities=("area",), per_face=True)["area"]
    np.testing.assert_allclose(np.asarray(got), np.where(keep, per, 0.0), rtol=1e-13, atol=0)
    np.testing.assert_allclose(float(ccjax.surface_area(s)), per[keep].sum(), rtol=1e-13)
    with pytest.raises(IntegralError, match="holes"):
        ccjax.enclosed_volume(s)
    assert np.isfinite(float(ccjax.enclosed_volume(s, reference=np.zeros(3))))
    # bakes: the texels on the holes are not baked (hit False, displacement 0, base point NaN);
    # the others are those of the surface without holes
    detail = ccjax.refine(plain.cage, 1).cage
    dv = np.asarray(detail.vertices).copy()
    dv[:, 2] += 0.01 * np.sin(3 * dv[:, 0])
    detail = ccjax.Cage.from_flat(dv, detail.face_vertices, detail.face_offsets)
    b, ref = ccjax.bake_displacement(s, detail, 3), ccjax.bake_displacement(plain, detail, 3)
    assert (~b.hit[s.hole_ptex]).all() and b.hit[keep].all() and b.misses == 3 * 9
    np.testing.assert_array_equal(b.world[keep], ref.world[keep])
    assert not b.world[s.hole_ptex].any() and np.isnan(b.base_position[s.hole_ptex]).all()
    pos = ccjax.apply_displacement(s, b.tangent)
    np.testing.assert_allclose(pos[keep], ccjax.apply_displacement(plain, ref.tangent)[keep],
                               rtol=0, atol=1e-15)
    m = ccjax.tessellate(plain, 4)
    bm = ccjax.bake_to_mesh(s, m, 3)
    assert (~bm.hit[s.hole_ptex]).all() and bm.hit[keep].mean() > 0.9


def test_project_and_fit_on_a_surface_with_holes(holed):
    """The closest points on a holed surface lie on the rest of it: for points off the other
    faces they are those of the surface without holes; for points over a hole they are on
    the rest, no farther than its nearest dense sample (brute force) and no nearer than the
    whole surface's closest point. A fit (no smoothing) to points of the rest stays at the
    cage (RMS ~ 0) with no correspondence on a hole; coverage samples skip the holes."""
    import ccjax
    from ccjax._apps.project import face_grid

    s, plain = holed
    holes = np.flatnonzero(s.hole_ptex)
    rng = np.random.default_rng(5)
    face = rng.integers(0, s.num_ptex, 60)
    u, v = rng.uniform(0.1, 0.9, (2, 60))
    ev = plain.evaluate(face, u, v, order=1)
    pts = np.asarray(ev.position) + 0.05 * np.asarray(ev.normal)
    got = ccjax.project(s, pts)
    ref = ccjax.project(plain, pts)
    assert not np.isin(got.face, holes).any() and got.converged.all()
    np.testing.assert_allclose(got.position, np.asarray(s.evaluate(got.face, got.u, got.v,
                                                                    order=0).position),
                               rtol=0, atol=1e-14)
    on_rest = ~np.isin(ref.face, holes)
    np.testing.assert_allclose(got.distance[on_rest], ref.distance[on_rest], rtol=1e-9, atol=1e-12)
    over = np.isin(ref.face, holes)
    assert over.sum() >= 5
    sf, su, sv = face_grid(s.num_ptex, 24)
    keep = ~s.hole_ptex[sf]
    dense = np.asarray(plain.evaluate(sf[keep], su[keep], sv[keep], order=0).position)
    brute = np.min(np.linalg.norm(pts[over][:, None] - dense[None], axis=2), axis=1)
    assert np.all(got.distance[over] <= brute + 1e-9)
    assert np.all(got.distance[over] >= ref.distance[over] - 1e-12)
    assert np.all(got.distance[over] > ref.distance[over] + 1e-3)  # the hole matters
    data = np.asarray(plain.evaluate(face[~np.isin(face, holes)], u[~np.isin(face, holes)],
                                     v[~np.isin(face, holes)], order=0).position)
    res = ccjax.fit(s, data, max_iterations=3, regularization=0.0, continuation=None)
    assert not np.isin(res.face, holes).any()
    assert res.rms < 1e-8, res.rms
    np.testing.assert_allclose(res.control_points, s.cage.vertices, rtol=0, atol=1e-6)


def test_boundary_rule_none_removes_the_boundary_faces():
    """'none': the faces at a boundary vertex are not part of the surface; the others are
    as with the edge-only rule. A cage where that leaves nothing is refused."""
    from ccjax import Surface

    n = 5
    gv = [[i, j, 0.05 * i * j - 0.1 * i] for j in range(n + 1) for i in range(n + 1)]
    gf = [[(n + 1) * j + i, (n + 1) * j + i + 1, (n + 1) * (j + 1) + i + 1, (n + 1) * (j + 1) + i]
          for j in range(n) for i in range(n)]
    s = Surface(Cage(gv, gf, tags=dict(boundary="none")))
    plain = Surface(Cage(gv, gf))
    inner = [n * j + i for j in range(1, n - 1) for i in range(1, n - 1)]
    assert np.flatnonzero(~s.hole_ptex).tolist() == inner
    f = np.repeat(inner, 3)
    u = np.tile([0.0, 0.4, 1.0], len(inner))
    np.testing.assert_array_equal(np.asarray(s.evaluate(f, u, u[::-1]).position),
                                  np.asarray(plain.evaluate(f, u, u[::-1]).position))
    with pytest.raises(ValueError, match="ptex face 0 is a hole"):
        s.evaluate([0], [0.5], [0.5])
    with pytest.raises(CageError, match="no face of the cage is part of the surface: all 4"):
        Surface(Cage([[i, j, 0] for j in range(3) for i in range(3)],
                     [[3 * j + i, 3 * j + i + 1, 3 * j + i + 4, 3 * j + i + 3]
                      for j in range(2) for i in range(2)], tags=dict(boundary="none")))


def test_semi_sharp_with_holes_goes_through_refine():
    import ccjax

    c = _box(holes=[1])
    c = c.with_tags(creases=[[int(a), int(b)] for a, b in ccjax.analyse(c).edges[:2]],
                    crease_sharpness=2.0)
    r = ccjax.refine(c, 2)
    s = ccjax.Surface(r.cage)      # sharpness used up; the hole's 16 children are holes
    assert int(s.hole_ptex.sum()) == 16
    direct = ccjax.Surface(c)  # the same surface, the hole refused as it is
    assert np.flatnonzero(direct.hole_ptex).tolist() == [1]
    rng = np.random.default_rng(8)
    f = rng.choice([0, 2, 3, 4, 5], 30)
    u, v = rng.random(30), rng.random(30)
    ff, fu, fv, _, _ = r.map_ptex(f, u, v)
    np.testing.assert_allclose(np.asarray(direct.evaluate(f, u, v, order=0).position),
                               np.asarray(s.evaluate(ff, fu, fv, order=0).position), rtol=0, atol=1e-14)
