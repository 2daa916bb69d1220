"""Tests of the tag model on ccjax.Cage (creases, corners, holes, boundary rule)."""

import numpy as np
import pytest

from ccjax._cage import INFINITE_SHARPNESS, Cage, CageError, Tags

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


@pytest.mark.parametrize("tags, what", [
    (dict(creases=[[6, 5], [9, 10]], crease_sharpness=[0.5, 10]),
     "creases with positive sharpness: 2 (first: edge (5, 6), sharpness 0.5)"),
    (dict(corners=[10, 0], corner_sharpness=[0, 3]),
     "corners with positive sharpness: 1 (first: vertex 0, sharpness 3)"),
    (dict(holes=[4, 2]), "holes: 2 (first: face 2)"),
    (dict(boundary="edge_and_corner"),
     "boundary corners of one face under boundary rule edge_and_corner: 4 (first: vertex 0)"),
    (dict(boundary="none"), "faces at the boundary removed by boundary rule none: 8 (first: "
                            "face 0)"),
])
def test_surface_refuses_tags_that_change_it(tags, what):
    from ccjax import Surface

    with pytest.raises(CageError) as err:
        Surface(Cage(GV, GF, tags=tags))
    msg = str(err.value)
    assert "the cage's tags change its limit surface, which ccjax.Surface does not evaluate " \
           "exactly yet: " + what in msg, msg
    assert "ignore_tags=True (--ignore-tags on the command line)" in msg
    if "sharpness 3" in what:  # finite sharpness only: the exact route through refine
        assert "the surface is exactly the limit of ccjax.refine(cage, 3).cage ('ccjax refine " \
               "--levels 3')" in msg, msg
    else:
        assert "ccjax.refine(cage, levels)" in msg
    assert "\n" not in msg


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
    surface is the tagged one. One level fewer still carries sharpness (refused); one level
    more gives the same surface at every (face, u, v) of the coarse cage; the tags matter."""
    import ccjax
    from ccjax import Surface
    from ccjax._sharp import exact_levels

    cube_v = [[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0], [0, 0, 1], [1, 0, 1], [1, 1, 1],
              [0, 1, 1]]
    cube_f = [[0, 3, 2, 1], [4, 5, 6, 7], [0, 1, 5, 4], [1, 2, 6, 5], [2, 3, 7, 6], [3, 0, 4, 7]]
    tags = dict(creases=[[4, 5], [5, 6], [6, 7], [7, 4]], crease_sharpness=1.5,
                corners=[0], corner_sharpness=0.7)
    cage = Cage(cube_v, cube_f, tags=tags)
    assert exact_levels(cage, ccjax.analyse(cage)) == 2
    assert exact_levels(Cage(cube_v, cube_f), ccjax.analyse(Cage(cube_v, cube_f))) == 0
    inf = Cage(cube_v, cube_f, tags=dict(creases=[[4, 5]], crease_sharpness=10.0))
    assert exact_levels(inf, ccjax.analyse(inf)) is None
    with pytest.raises(CageError, match=r"ccjax.refine\(cage, 2\).cage"):
        Surface(cage)
    with pytest.raises(CageError, match="sharpness 0.5"):   # 1.5 - 1 left after one level
        Surface(ccjax.refine(cage, 1).cage)
    r2, r3 = ccjax.refine(cage, 2), ccjax.refine(cage, 3)
    rng = np.random.default_rng(3)
    f = rng.integers(0, 6, 40)
    u, v = rng.random(40), rng.random(40)
    pos = []
    for r in (r2, r3):
        ff, fu, fv, _, _ = r.map_ptex(f, u, v)
        pos.append(np.asarray(Surface(r.cage).evaluate(ff, fu, fv, order=0).position))
    np.testing.assert_allclose(pos[0], pos[1], rtol=0, atol=1e-14)
    smooth = np.asarray(Surface(Cage(cube_v, cube_f)).evaluate(f, u, v, order=0).position)
    assert np.abs(smooth - pos[0]).max() > 1e-2
