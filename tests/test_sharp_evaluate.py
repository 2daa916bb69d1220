"""Sharp features evaluated exactly (issue 16): the ``edge_and_corner`` boundary rule
(boundary vertices of one face are sharp corners), infinitely sharp creases and corners
(the cage cut open along them, corners pinned), darts, corners with sectors of several
faces and sharp vertices without sharp edges (their own numerically decomposed tables),
against OpenSubdiv's limit surface (stored references, tests/osd_sharp_reference.py)."""

import sys
from pathlib import Path

import numpy as np
import pytest

import ccjax
from ccjax import Surface

sys.path.insert(0, str(Path(__file__).resolve().parent))
import osd_sharp_reference as ref_mod  # noqa: E402

NAMES = sorted(p.stem for p in ref_mod.DATA.glob("*.npz"))
DART_NAMES = sorted(ref_mod.dart_cases())


def _case(name):
    return ref_mod.load(name)


def _refined_agrees(cage, levels, seed, ptex, n=30):
    """Seeded random (face, u, v) on the ``ptex`` faces of ``cage``: its limit positions
    through refine at the two ``levels`` (``through_refine``) agree to round-off; returns the
    queries and positions."""
    rng = np.random.default_rng(seed)
    f = rng.integers(0, ptex, n)
    u, v = rng.random(n), rng.random(n)
    pos = ref_mod.through_refine(cage, levels, f, u, v)
    np.testing.assert_allclose(pos[0], pos[1], rtol=0, atol=1e-14)
    return f, u, v, pos


def _direct_agrees(cage, f, u, v, pos):
    """Surface(cage), its semi-sharp tags refined locally, equals the refined cage's surface."""
    got = np.asarray(Surface(cage).evaluate(f, u, v, order=0).position)
    np.testing.assert_allclose(got, pos[0], rtol=0, atol=1e-14)


@pytest.mark.parametrize("name", NAMES)
def test_sharp_features_match_opensubdiv(name):
    """Positions to round-off of the bounding box and first derivatives to round-off of
    their size; the untagged surface is far from it, so the test can fail. The dart cases'
    second half of queries lies 2^-9.5 .. 2^-8 from a ptex corner (levels 8-10 of the eigen
    expansion at the darts, corners and cone points): derivatives there to 1e-11 of their
    size (they grow or vanish like lambda^n 2^n towards the vertex)."""
    assert len(NAMES) == 24 and set(DART_NAMES) | set(ref_mod.SEMI_SHAPES) <= set(NAMES)
    _, z = _case(name)
    cage, s = ref_mod.surface(name)
    ev = s.evaluate(z["face"], z["u"], z["v"], order=1)
    diag = np.linalg.norm(np.ptp(cage.vertices, axis=0))
    assert np.abs(np.asarray(ev.position) - z["position"]).max() <= 1e-14 * diag
    topo = ccjax.analyse(cage)
    # OpenSubdiv 3.5's first derivatives on the sub-faces of non-quad faces are 2x too large
    # (DESIGN.md section 5: a scaling slip in its patch basis)
    slip = np.where(topo.face_sizes[topo.ptex_face[z["face"]]] != 4, 0.5, 1.0)[:, None]
    for d in ("du", "dv"):
        ref, got = z[d] * slip, np.asarray(getattr(ev, d))
        if name in DART_NAMES:  # relative to each query's own derivative
            size = np.linalg.norm(ref, axis=1)
            tol = np.where(np.arange(size.size) >= size.size // 2, 1e-11, 1e-13)
            assert np.all(np.linalg.norm(got - ref, axis=1) <= tol * size), d
        else:
            assert np.abs(got - ref).max() <= 1e-13 * np.abs(ref).max(), d
    smooth = Surface(cage.with_tags(None)).evaluate(z["face"], z["u"], z["v"], order=0).position
    assert np.abs(np.asarray(smooth) - z["position"]).max() > 1e-3 * diag


def test_sharp_corners_are_interpolated_and_smooth_elsewhere():
    """At every sharp corner the limit is the cage vertex itself, with the tangent plane of
    its two boundary edges; queries close to the corners and to the extraordinary vertices
    next to them are finite and continuous across the patches (the corner faces next to
    an extraordinary vertex are refined into B-spline patches)."""
    cage, _ = _case("holey_grid_edge_and_corner")
    s = Surface(cage)
    topo = s.topology
    corner = np.flatnonzero(topo.vertex_boundary & (topo.vertex_valence == 2))
    assert corner.size >= 4
    fo = np.asarray(topo.face_offsets)
    fv = np.asarray(topo.face_vertices)
    ptex = []
    uv = []
    for c in corner:
        k = int(np.flatnonzero(fv == c)[0])
        f = int(np.searchsorted(fo, k, side="right") - 1)
        ptex.append(f)    # holey_grid is all quads: ptex face = face
        uv.append([(0.0, 0.0), (1.0, 0.0), (1.0, 1.0), (0.0, 1.0)][k - fo[f]])
    uv = np.array(uv)
    ev = s.evaluate(ptex, uv[:, 0], uv[:, 1], order=1)
    np.testing.assert_allclose(np.asarray(ev.position), cage.vertices[corner], rtol=0,
                               atol=1e-15)
    n = np.cross(np.asarray(ev.du), np.asarray(ev.dv))
    assert np.all(np.linalg.norm(n, axis=1) > 1e-6)
    # the plan: every corner face is a REGULAR (bicubic) leaf, refined where an EV is near
    from ccjax._eval.plan import REGULAR

    plan = s.plan
    G = plan.lookup.shape[1]
    for p, (cu, cv) in zip(ptex, uv):
        leaf = plan.lookup[p, 0 if cu == 0 else G - 1, 0 if cv == 0 else G - 1]
        assert plan.leaf_kind[leaf] == REGULAR
    # continuity across a refined corner face: both sides of each internal quadtree edge
    u = np.linspace(0, 1, 33)
    for p in ptex:
        a = s.evaluate(np.full(33, p), u, np.full(33, 0.5 - 1e-13), order=0).position
        b = s.evaluate(np.full(33, p), u, np.full(33, 0.5 + 1e-13), order=0).position
        assert np.abs(np.asarray(a) - np.asarray(b)).max() < 1e-10


def test_edge_and_corner_with_semi_sharp_creases_goes_through_refine():
    """Semi-sharp creases on an edge_and_corner cage: refine(cage, ceil(s)) carries the rule
    and Surface evaluates the refined cage; one more level gives the same surface."""
    cage, _ = _case("grid_edge_and_corner")
    topo = ccjax.analyse(cage)
    inner = [e for e in np.asarray(topo.edges) if not (topo.vertex_boundary[e[0]] and
                                                       topo.vertex_boundary[e[1]])][:3]
    c = cage.with_tags(boundary="edge_and_corner", creases=[list(map(int, e)) for e in inner],
                       crease_sharpness=1.0)
    assert ccjax.refine(c, 1).cage.tags.boundary == "edge_and_corner"
    _direct_agrees(c, *_refined_agrees(c, (1, 2), 4, topo.num_ptex))


def test_infinitely_sharp_creases():
    """Across a crease the surface is continuous and its normals differ; a crease vertex's
    limit lies on the crease curve; a sharp edge with darts at both ends is refused naming
    it (one level of refine makes it exact), and sharp tags go through refine with
    semi-sharp ones."""
    cage, _ = _case("box_edges")
    s = Surface(cage)
    topo = s.topology
    t = cage.tags
    # one crease edge: the two ptex faces beside it, at the same edge points
    a, b = (int(x) for x in t.creases[0])
    e = int(np.flatnonzero((topo.edges[:, 0] == min(a, b)) & (topo.edges[:, 1] == max(a, b))
                           | (topo.edges[:, 0] == max(a, b)) & (topo.edges[:, 1] == min(a, b)))[0])
    c0, c1 = topo.edge_corners[e]
    w = np.linspace(0.1, 0.9, 5)
    sides = []
    for c in (c0, c1):
        f = int(topo.corner_face[c])
        k = int(c - topo.face_offsets[f])
        uv = [(w, 0 * w), (1 + 0 * w, w), (1 - w, 1 + 0 * w), (0 * w, 1 - w)][k]
        ev = s.evaluate(np.full(5, f), uv[0], uv[1], order=1)
        n = np.cross(np.asarray(ev.du), np.asarray(ev.dv))
        sides.append((np.asarray(ev.position), n / np.linalg.norm(n, axis=1, keepdims=True)))
    p0, n0 = sides[0]
    p1, n1 = sides[1]
    np.testing.assert_allclose(p0, p1[::-1], rtol=0, atol=1e-14)   # the edge runs both ways
    assert np.all(np.abs(np.sum(n0 * n1[::-1], axis=1)) < 0.9)       # a real crease
    # an isolated sharp edge (darts at both ends): its faces refined once
    b3, lat = ref_mod.box()
    edges = [tuple(map(int, x)) for x in ccjax.analyse(b3).edges]
    lone = b3.with_tags(creases=[edges[0]], crease_sharpness=10.0)
    _direct_agrees(lone, *_refined_agrees(lone, (1, 2), 3, 54))  # exact from one level on
    # semi-sharp and infinitely sharp together: refine by the semi-sharp levels only
    loop = _case("box_equator")[0].tags
    c = b3.with_tags(creases=loop.creases.tolist() + [list(_case("box_bottom_loop")[0].tags
                                                          .creases[0])],
                     crease_sharpness=[10.0] * len(loop.creases) + [1.5])
    _direct_agrees(c, *_refined_agrees(c, (2, 3), 8, 54))


def test_chaikin_creases_through_refine():
    """Semi-sharp creases with the Chaikin method: Surface evaluates them as refine(cage, L) after
    which they are used up, and from there on refining further leaves the surface as it is;
    it differs from the uniform method's."""
    b3, _ = ref_mod.box()
    loop = _case("box_bottom_loop")[0].tags.creases.tolist()
    c = b3.with_tags(creases=loop, crease_sharpness=np.linspace(0.6, 1.9, len(loop)),
                     crease_method="chaikin")
    f, u, v, pos = _refined_agrees(c, (2, 3), 9, 54, n=40)
    _direct_agrees(c, f, u, v, pos)
    uniform = ref_mod.through_refine(c.with_tags(crease_method="uniform"), (2,), f, u, v)[0]
    assert np.abs(uniform - pos[0]).max() > 1e-4


def test_tags_are_part_of_the_jit_key():
    """Two Surfaces of one connectivity with different tags never share a trace: a jitted
    function of the surface gives each its own answer."""
    import jax

    cage, z = _case("grid_edge_and_corner")
    tagged, plain = Surface(cage), Surface(cage.with_tags(None))
    assert tagged._static != plain._static
    f = jax.jit(lambda s, face, u, v: s.evaluate(face, u, v, order=0).position)
    args = (np.asarray(z["face"][:8], np.int32), z["u"][:8], z["v"][:8])
    a, b = np.asarray(f(tagged, *args)), np.asarray(f(plain, *args))
    np.testing.assert_allclose(a, z["position"][:8], rtol=0, atol=1e-14)
    assert np.abs(a - b).max() > 1e-3


def test_tessellation_splits_the_creases():
    """Along an infinitely sharp crease the tessellation has one vertex per side, with that
    side's normal, both at the same point; elsewhere it stays welded."""
    cage, _ = _case("box_equator")
    s = Surface(cage)
    rate = 2
    m = ccjax.tessellate(s, rate)
    crease_edges = len(cage.tags.creases)
    _, counts = np.unique(m.edges_sorted, axis=0, return_counts=True)
    assert set(counts.tolist()) == {1, 2}
    assert np.sum(counts == 1) == 2 * rate * crease_edges      # open only along the crease
    plain = ccjax.tessellate(Surface(cage.with_tags(None)), rate)
    assert plain.is_watertight
    assert len(m.vertices) == len(plain.vertices) + (rate * crease_edges)  # a loop: one copy each
    # the copies: same position, different normals
    pos = np.round(np.asarray(m.vertices), 12)
    _, inv, cnt = np.unique(pos, axis=0, return_inverse=True, return_counts=True)
    dup = np.flatnonzero(cnt[inv.reshape(-1)] == 2)
    assert dup.size == 2 * rate * crease_edges
    n = np.asarray(m.vertex_normals)
    order = dup[np.argsort(inv.reshape(-1)[dup], kind="stable")].reshape(-1, 2)
    np.testing.assert_allclose(m.vertices[order[:, 0]], m.vertices[order[:, 1]], atol=1e-14)
    # (the crease runs across flat sides of the box: a shallow one, but one)
    assert np.all(np.abs(n[order[:, 0]] - n[order[:, 1]]).max(axis=1) > 1e-4)


def test_integrals_and_area_sampling_on_creased_cages():
    """The exact integrals (Stam's rings on the cut cage's crease EVs) and the area
    sampler's Gauss-Legendre cells (rings at the same EVs) agree on creased corpus."""
    from ccjax._apps.scatter import area_samples, face_areas

    for name, tol in (("box_bottom_loop", 1e-8), ("box_edges", 1e-13)):
        cage, _ = _case(name)
        s = Surface(cage)
        exact = float(ccjax.surface_area(s))
        assert abs(face_areas(s).sum() - exact) <= tol * exact, name
        assert abs(exact - float(ccjax.surface_area(Surface(cage.with_tags(None))))) > 1e-3
    assert len(area_samples(s, 50, seed=1)) == 50


def test_catmark_car_integrals_and_fit_honour_its_tags():
    """OpenSubdiv's car (314 creases of sharpness 6, refined locally for 6 levels): the exact
    volume integral equals that of the cage refined once by ``ccjax.refine`` (sharpness 5:
    another plan of the same surface) to round-off, and not the untagged one's; a fit from
    the true cage and correspondences starts at round-off and stays there."""
    cage, s = ref_mod.surface("catmark_car")
    _, s1 = ref_mod.surface("catmark_car", 1)
    ref = (0.1, 0.2, 0.3)  # the car is open: the signed cone volume from this point
    vol = float(ccjax.enclosed_volume(s, reference=ref))
    assert abs(vol - float(ccjax.enclosed_volume(s1, reference=ref))) <= 1e-14 * abs(vol)
    smooth = float(ccjax.enclosed_volume(Surface(cage.with_tags(None)), reference=ref))
    assert abs(vol - smooth) > 1e-3 * abs(vol)
    rng = np.random.default_rng(3)
    n = 2000
    f, u, v = rng.integers(0, s.num_ptex, n), rng.random(n), rng.random(n)
    pts = np.asarray(s.evaluate(f, u, v, order=0).position)
    res = ccjax.fit(s, pts, correspondences=(f, u, v), regularization=0.0, continuation=None,
                    coverage=0.0, boundary="cover", max_iterations=2)
    diag = np.linalg.norm(np.ptp(cage.vertices, axis=0))
    assert res.history[0]["rms"] <= 1e-13 * diag, res.history[0]
    assert np.abs(np.asarray(res.control_points) - cage.vertices).max() <= 1e-12 * diag
