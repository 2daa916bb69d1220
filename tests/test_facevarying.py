"""Face-varying UVs on the limit surface (``ccjax.evaluate_uv``, issue 18): the bilinear mode
against ``ccjax.refine``'s UVs, the smooth modes on seamless layouts against the vertex
evaluator applied to the UV values (with the boundary rule or corner tags each mode stands
for), sharp UV corners interpolated, continuity inside UV islands, derivatives, refusals."""

from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import ccjax
from ccjax._eval.facevarying import MODES

SHAPES = Path(__file__).resolve().parents[2] / "shared" / "reference" / "opensubdiv_shapes"
needs_shapes = pytest.mark.skipif(not SHAPES.is_dir(), reason="needs ../shared/reference (the "
                                  "OpenSubdiv regression shapes)")


def _queries(s, n=40, seed=0):
    rng = np.random.default_rng(seed)
    return rng.integers(0, s.num_ptex, n), rng.random(n), rng.random(n)


def _seamless(cage, seed=1):
    """The cage with one UV per vertex (no seams): random smooth-ish values."""
    rng = np.random.default_rng(seed)
    uvs = cage.vertices[:, :2] + 0.1 * rng.normal(size=(cage.num_vertices, 2))
    return ccjax.Cage.from_flat(cage.vertices, cage.face_vertices, cage.face_offsets, uvs=uvs,
                                face_uvs=cage.face_vertices, tags=cage.tags)


@pytest.fixture(scope="module")
def open_cage():
    """An open cage with corners of one face, an interior extraordinary vertex, a pentagon."""
    c = ccjax.read_obj(SHAPES / "catmark_fvar_bound0.obj")
    return _seamless(ccjax.Cage.from_flat(c.vertices, c.face_vertices, c.face_offsets))


def test_bilinear_mode_on_an_all_triangle_cage():
    """A tetrahedron with one UV island per face: each ptex face (corner j of a triangle) runs
    from the corner's UV (u = v = 0) to the centroid's (u = v = 1)."""
    verts = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1.0]])
    faces = [[0, 2, 1], [0, 1, 3], [1, 2, 3], [0, 3, 2]]
    rng = np.random.default_rng(1)
    uvs = rng.random((12, 2))
    s = ccjax.Surface(ccjax.Cage(verts, faces, uvs=uvs, face_uvs=np.arange(12)))
    f = np.arange(12)
    at0 = np.asarray(ccjax.evaluate_uv(s, f, np.zeros(12), np.zeros(12), mode="all").position)
    at1 = np.asarray(ccjax.evaluate_uv(s, f, np.ones(12), np.ones(12), mode="all").position)
    np.testing.assert_allclose(at0, uvs, atol=1e-15)                 # ptex face 3 k + j
    np.testing.assert_allclose(at1, np.repeat(uvs.reshape(4, 3, 2).mean(1), 3, axis=0),
                               atol=1e-15)


def test_bilinear_mode_is_the_refined_uvs():
    """'all': bilinear in every ptex face, as ``ccjax.refine`` carries UVs (n-gon sub-faces
    are the children of the first step, quads' children cover their quadrants)."""
    verts = np.array([[0, 0, 0], [2, 0, 0], [3, 1.5, 0], [1, 2.5, 0], [-1, 1.5, 0], [4, 0, 0],
                      [4, 2, 0.0]])
    faces = [[0, 1, 2, 3, 4], [1, 5, 6, 2]]
    rng = np.random.default_rng(3)
    uvs = rng.random((9, 2))
    cage = ccjax.Cage(verts, faces, uvs=uvs, face_uvs=[0, 1, 2, 3, 4, 5, 6, 7, 8])
    s = ccjax.Surface(cage)
    ref = ccjax.refine(cage, 1).cage
    fu = ref.uvs[ref.face_uvs].reshape(-1, 4, 2)  # child k of corner k

    def bil(c, u, v):
        return (1 - u) * (1 - v) * c[0] + u * (1 - v) * c[1] + u * v * c[2] + (1 - u) * v * c[3]

    f = np.array([0, 1, 2, 3, 4, 5, 5, 5])
    u = rng.random(8) * np.where(f == 5, 0.5, 1.0)
    v = rng.random(8) * np.where(f == 5, 0.5, 1.0)
    got = np.asarray(ccjax.evaluate_uv(s, f, u, v, order=2, mode="all").position)
    child = np.where(f < 5, f, 5)  # ptex 0-4: the pentagon's children; 5: the quad's corner 0
    want = np.array([bil(fu[c], (2 * uu if ff == 5 else uu), (2 * vv if ff == 5 else vv))
                     for c, ff, uu, vv in zip(child, f, u, v)])
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-15)
    ev = ccjax.evaluate_uv(s, f, u, v, order=2, mode=5)  # OpenSubdiv's number for 'all'
    du = jax.vmap(jax.grad(lambda uu, p, vv: ccjax.evaluate_uv(
        s, p[None], uu[None], vv[None], mode="all").position[0, 0]))(
        jnp.asarray(u), jnp.asarray(f), jnp.asarray(v))
    np.testing.assert_allclose(np.asarray(ev.du[:, 0]), np.asarray(du), rtol=0, atol=1e-14)


@needs_shapes
@needs_shapes
@pytest.mark.parametrize("mode", ["none", "corners_only", "corners_plus1", "corners_plus2",
                                  "boundaries"])
def test_smooth_modes_on_a_seamless_layout_are_the_vertex_surface(open_cage, mode):
    """Without seams the UV channel is the vertex surface of the UV values: 'none' with the
    edge-only rule, the corner modes with edge_and_corner (UV corners of one face sharp),
    'boundaries' with every boundary vertex an infinitely sharp corner."""
    cage = open_cage
    topo = ccjax.analyse(cage)
    if mode == "none":
        ref = cage
    elif mode == "boundaries":
        b = np.flatnonzero(topo.vertex_boundary)
        ref = cage.with_tags(corners=b, corner_sharpness=np.full(b.size, 10.0))
    else:
        ref = cage.with_tags(boundary="edge_and_corner")
    s = ccjax.Surface(cage)
    f, u, v = _queries(s)
    X = np.c_[cage.uvs, np.zeros(cage.num_vertices)]
    want = ccjax.Surface(ref).evaluate(f, u, v, order=2, control_points=X)
    got = ccjax.evaluate_uv(s, f, u, v, order=2, mode=mode)
    for k in ("position", "du", "dv", "duu", "duv", "dvv"):
        np.testing.assert_allclose(np.asarray(getattr(got, k)), np.asarray(getattr(want, k))[:, :2],
                                   rtol=0, atol=1e-13, err_msg=k)
    assert got.normal is None
    if mode != "none":  # and it is not the smooth one: the UV corners are interpolated
        smooth = ccjax.evaluate_uv(s, f, u, v, mode="none").position
        assert np.abs(np.asarray(smooth) - np.asarray(got.position)).max() > 1e-4


@needs_shapes
def test_seams_corners_and_islands():
    """A layout with seams (catmark_fvar_bound1): the channel is continuous across the
    cage edges inside a UV island and jumps across seams; in the corner modes a UV corner
    (one face in its UV fan) is interpolated, in 'none' it is not; linear in the UV values."""
    cage = ccjax.read_obj(SHAPES / "catmark_fvar_bound1.obj")
    s = ccjax.Surface(cage)
    topo = ccjax.analyse(cage)
    fu, nxt = cage.face_uvs, topo.corner_next
    ec = topo.edge_corners
    inner = np.flatnonzero(ec[:, 1] >= 0)
    seam = (fu[ec[inner, 0]] != fu[nxt[ec[inner, 1]]]) | (fu[nxt[ec[inner, 0]]] != fu[ec[inner, 1]])
    assert seam.any() and not seam.all()
    # the middle of every interior edge, from both of its faces (quads: ptex = face)
    pts = {0: (lambda s_: (s_, 0.0)), 1: (lambda s_: (1.0, s_)), 2: (lambda s_: (1 - s_, 1.0)),
           3: (lambda s_: (0.0, 1 - s_))}
    fo = cage.face_offsets
    for mode in ("none", "corners_plus1"):
        jumps = []
        for e in inner:
            vals = []
            for side, c in enumerate(ec[e]):
                f = int(topo.corner_face[c])
                k = int(c - fo[f])
                uu, vv = pts[k](0.5)
                vals.append(np.asarray(ccjax.evaluate_uv(s, [f], [uu], [vv], mode=mode).position)[0])
            jumps.append(np.abs(vals[0] - vals[1]).max())
        jumps = np.array(jumps)
        assert jumps[~seam].max() <= 1e-15 and jumps[seam].min() > 1e-3, (mode, jumps)
    # a UV corner: a value with one face around its cage vertex, at a seam
    corners = [c for c in range(fu.size)
               if np.count_nonzero(fu == fu[c]) == 1 and not topo.vertex_boundary[topo.face_vertices[c]]]
    assert corners
    c = corners[0]
    f, k = int(topo.corner_face[c]), int(c - fo[topo.corner_face[c]])
    uv = [(0.0, 0.0), (1.0, 0.0), (1.0, 1.0), (0.0, 1.0)][k]
    sharp = np.asarray(ccjax.evaluate_uv(s, [f], [uv[0]], [uv[1]], mode="corners_only").position)[0]
    smooth = np.asarray(ccjax.evaluate_uv(s, [f], [uv[0]], [uv[1]], mode="none").position)[0]
    np.testing.assert_allclose(sharp, cage.uvs[fu[c]], rtol=0, atol=1e-15)
    assert np.abs(smooth - cage.uvs[fu[c]]).max() > 1e-3
    # linear and differentiable in the UV values, under jit
    f, u, v = _queries(s, 10, seed=4)
    A, B = np.random.default_rng(5).random((2,) + cage.uvs.shape)
    ev = jax.jit(lambda U: ccjax.evaluate_uv(s, f, u, v, uvs=U).position)
    np.testing.assert_allclose(np.asarray(ev(2 * A - B)), 2 * np.asarray(ev(A)) - np.asarray(ev(B)),
                               rtol=0, atol=1e-14)
    g = jax.grad(lambda U: jnp.sum(ev(U)))(jnp.asarray(A))
    np.testing.assert_allclose(np.asarray(g).sum(axis=0), [len(f), len(f)], rtol=1e-13)


@needs_shapes
def test_face_varying_refusals():
    cage = ccjax.read_obj(SHAPES / "catmark_fvar_bound1.obj")
    s = ccjax.Surface(cage)
    with pytest.raises(ValueError, match="face-varying mode must be one of"):
        ccjax.evaluate_uv(s, [0], [0.5], [0.5], mode="smooth")
    with pytest.raises(ValueError, match="uvs must be"):
        ccjax.evaluate_uv(s, [0], [0.5], [0.5], uvs=np.zeros((3, 2)))
    with pytest.raises(ValueError, match="face id 99 is out of range"):
        ccjax.evaluate_uv(s, [99], [0.5], [0.5])
    plain = ccjax.Surface(ccjax.Cage.from_flat(cage.vertices, cage.face_vertices, cage.face_offsets))
    with pytest.raises(ValueError, match="no UVs"):
        ccjax.evaluate_uv(plain, [0], [0.5], [0.5])
    # two quads sharing an edge whose UV edges are used three times: not a manifold
    quads = ccjax.Cage(np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0], [2, 0, 0], [2, 1, 0.0]]),
                       [[0, 1, 2, 3], [1, 4, 5, 2]], uvs=np.random.default_rng(0).random((6, 2)),
                       face_uvs=[0, 1, 2, 3, 0, 4, 5, 3])
    with pytest.raises(ccjax.CageError, match="UV"):
        ccjax.evaluate_uv(ccjax.Surface(quads), [0], [0.5], [0.5], mode="none")
    # a semi-sharp edge ending at a vertex with two UV values: OpenSubdiv's dependent sharpness
    c = ccjax.read_obj(SHAPES / "catmark_fvar_bound1.obj")
    topo = ccjax.analyse(c)
    two = [v for v in range(c.num_vertices) if not topo.vertex_boundary[v]
           and len(set(c.face_uvs[topo.face_vertices == v].tolist())) == 2]
    e = next(e for e in topo.edges.tolist() if two[0] in e)
    semi = c.with_tags(creases=[e], crease_sharpness=[1.5])
    with pytest.raises(ValueError, match="dependent sharpness"):
        ccjax.evaluate_uv(ccjax.Surface(semi), [0], [0.5], [0.5], mode="corners_plus1")
    assert ccjax.evaluate_uv(ccjax.Surface(semi), [0], [0.5], [0.5], mode="none").position.shape == (1, 2)
    prop = ccjax.Surface(c.with_tags(fvar_propagate_corners=1))
    with pytest.raises(ValueError, match="propagate-corners"):
        ccjax.evaluate_uv(prop, [0], [0.5], [0.5], mode="none")
    assert set(MODES) == {"none", "corners_only", "corners_plus1", "corners_plus2", "boundaries", "all"}


@pytest.mark.parametrize("name", ["catmark_fvar_bound0", "catmark_fvar_bound1", "catmark_fvar_bound2",
                                  "catmark_fvar_bound3", "catmark_fvar_bound4",
                                  "catmark_fvar_project0", "spot"])
def test_every_mode_matches_opensubdiv(name):
    """Against OpenSubdiv's face-varying patches (tests/osd_fvar_reference.py: adaptive level
    10, the stored queries half random, half 2^-9.5 .. 2^-8 from a ptex corner) in every
    mode: UVs to round-off of the UV box, first derivatives to round-off of their size. Seams,
    UV corners, junctions, darts, a UV value split into two fans (bound4), semi-sharp corners
    on seams (bound2), n-gons and triangles (Spot)."""
    import sys

    sys.path.insert(0, str(Path(__file__).resolve().parent))
    import osd_fvar_reference as ref

    cage, z = ref.load(name)
    s = ccjax.Surface(cage)
    box = np.ptp(cage.uvs, axis=0).max()
    topo = ccjax.analyse(cage)
    # OpenSubdiv 3.5's first derivatives on the sub-faces of non-quad faces are 2x too large
    # (DESIGN.md section 5: a scaling slip in its patch basis; face-varying patches too)
    slip = np.where(topo.face_sizes[topo.ptex_face[z["face"]]] != 4, 0.5, 1.0)[:, None]
    for m, mode in enumerate(MODES):
        ev = ccjax.evaluate_uv(s, z["face"], z["u"], z["v"], order=1, mode=mode)
        assert np.abs(np.asarray(ev.position) - z[f"uv_{m}"]).max() <= 1e-14 * box, mode
        for d in ("du", "dv"):
            want = z[f"{d}_{m}"] * slip
            assert np.abs(np.asarray(getattr(ev, d)) - want).max() <= 1e-12 * np.abs(want).max(), (mode, d)
    smooth = np.asarray(ccjax.evaluate_uv(s, z["face"], z["u"], z["v"], mode="none").position)
    assert np.abs(smooth - z["uv_5"]).max() > 1e-4 * box  # the modes differ: the test can fail


@needs_shapes
def test_applications_write_the_limit_uvs(tmp_path, capsys):
    """tessellate's texture coordinates, scatter's samples and project's closest points carry
    the limit UVs (``evaluate_uv`` at their ptex coordinates, the cage's rule), bilinear with
    uv_mode='all'; the CLI's scatter writes them."""
    import sys

    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from test_cli import run_cli

    cage = ccjax.read_obj(SHAPES / "catmark_fvar_bound1.obj")
    s = ccjax.Surface(cage)
    m = ccjax.tessellate(s, 2)
    f, u, v = (m.vertex_attributes[k] for k in ("ptex_face", "ptex_u", "ptex_v"))
    src = m.metadata["uv_vertex"]  # the mesh vertex of every (vertex, UV) copy
    one = np.bincount(src)[src] == 1  # vertices off the seams (one UV copy): their own ptex point
    want = np.asarray(ccjax.evaluate_uv(s, f[src], u[src], v[src]).position)
    np.testing.assert_allclose(m.metadata["uv"][one], want[one], rtol=0, atol=1e-15)
    assert (~one).any() and one.sum() > 20
    lin = ccjax.tessellate(s, 2, uv_mode="all").metadata["uv"]
    assert np.abs(lin - m.metadata["uv"]).max() > 1e-3
    smp = ccjax.stratified_samples(s, 2, seed=1)
    np.testing.assert_allclose(smp.uv, np.asarray(ccjax.evaluate_uv(s, smp.face, smp.u, smp.v).position),
                               rtol=0, atol=1e-15)
    pr = ccjax.project(s, smp.position + 1e-3 * smp.normal)
    np.testing.assert_allclose(pr.uv, smp.uv, rtol=0, atol=1e-9)
    plain = ccjax.Surface(ccjax.Cage.from_flat(cage.vertices, cage.face_vertices, cage.face_offsets))
    assert ccjax.stratified_samples(plain, 1).uv is None
    path = tmp_path / "c.obj"
    ccjax.write_obj(path, cage)
    rc, out, err = run_cli(["scatter", path, "--per-face", "2", "--seed", "1", "-o", tmp_path / "s.npz",
                            "--quiet"], capsys)
    assert rc == 0, err
    np.testing.assert_array_equal(np.load(tmp_path / "s.npz")["uv"], smp.uv)


def test_faces_without_uvs(tmp_path):
    """An OBJ whose faces mix faces with and without vt (merged assets): the geometry is read,
    the UVs of the faces that have them kept (face_uvs -1 elsewhere), one warning naming the
    first face without and its line; write_obj, refine and USD keep that; evaluate_uv refuses
    queries on those faces naming the query and evaluates the others as if those faces had a
    UV island of their own (holes of the UV cage); tessellate writes 0 0 there, flagged."""
    quads = ("v 0 0 0\nv 1 0 0\nv 2 0 0\nv 0 1 0\nv 1 1 0\nv 2 1 0\nv 0 2 0\nv 1 2 0\nv 2 2 0\n"
             "vt 0 0\nvt 0.5 0\nvt 0 0.5\nvt 0.5 0.5\nvt 1 0\nvt 1 0.5\n")
    path = tmp_path / "mixed.obj"
    path.write_text(quads + "f 1/1 2/2 5/4 4/3\nf 2/2 3/5 6/6 5/4\nf 4 5 8 7\nf 5 6 9 8\n")
    with pytest.warns(UserWarning, match=r"line 18: face 2 has no texture \(vt\) indices \(2 of the 4"):
        cage = ccjax.read_obj(path)
    np.testing.assert_array_equal(cage.uv_faces, [True, True, False, False])
    assert (cage.face_uvs[8:] == -1).all()
    ccjax.write_obj(tmp_path / "back.obj", cage)
    with pytest.warns(UserWarning, match="face 2 has no texture"):
        back = ccjax.read_obj(tmp_path / "back.obj")
    np.testing.assert_array_equal(back.face_uvs, cage.face_uvs)
    r = ccjax.refine(cage, 1).cage
    np.testing.assert_array_equal(r.uv_faces, np.repeat([True, True, False, False], 4))
    s = ccjax.Surface(cage)
    with pytest.raises(ValueError, match=r"query 1: ptex face 3 \(cage face 3\) has no UVs"):
        ccjax.evaluate_uv(s, [0, 3], [0.5, 0.5], [0.5, 0.5])
    # the two faces with UVs are a 2 x 1 island: the same as that island alone
    alone = ccjax.Surface(ccjax.Cage(cage.vertices[:6], [[0, 1, 4, 3], [1, 2, 5, 4]],
                                     uvs=cage.uvs, face_uvs=cage.face_uvs[:8]))
    f, u, v = [0, 1, 1], [0.3, 0.9, 0.0], [0.7, 0.2, 1.0]
    for mode in ("none", "corners_plus1", "boundaries", "all"):
        np.testing.assert_allclose(np.asarray(ccjax.evaluate_uv(s, f, u, v, mode=mode).position),
                                   np.asarray(ccjax.evaluate_uv(alone, f, u, v, mode=mode).position),
                                   rtol=0, atol=1e-15, err_msg=mode)
    m = ccjax.tessellate(s, 2)
    miss = m.metadata["uv_missing"]
    assert miss.any() and not miss.all() and np.all(m.metadata["uv"][miss] == 0)
    pytest.importorskip("pxr")
    ccjax.write_usd(tmp_path / "m.usda", cage)
    np.testing.assert_array_equal(ccjax.read_usd(tmp_path / "m.usda").face_uvs, cage.face_uvs)


@needs_shapes
def test_jit_vmap_grad_and_the_cages_own_rule():
    """evaluate_uv under jit, vmap and grad in u gives the eager values and du; with no mode
    the cage's own rule (``t facevaryinginterpolateboundary``: Tags.fvar_boundary) is used."""
    cage = ccjax.read_obj(SHAPES / "catmark_fvar_bound1.obj")
    s = ccjax.Surface(cage)
    f, u, v = jnp.asarray([0, 3, 5]), jnp.asarray([0.2, 0.5, 0.9]), jnp.asarray([0.3, 0.1, 0.6])
    ref = ccjax.evaluate_uv(s, f, u, v, order=1)
    one = lambda ff, uu, vv: ccjax.evaluate_uv(s, ff[None], uu[None], vv[None]).position[0]  # noqa: E731
    np.testing.assert_allclose(np.asarray(jax.vmap(one)(f, u, v)), np.asarray(ref.position), rtol=0, atol=1e-15)
    du = jax.jit(jax.vmap(jax.grad(lambda uu, ff, vv: one(ff, uu, vv)[1])))(u, f, v)
    np.testing.assert_allclose(np.asarray(du), np.asarray(ref.du[:, 1]), rtol=0, atol=1e-14)
    tagged = ccjax.Surface(cage.with_tags(fvar_boundary=4))
    np.testing.assert_array_equal(np.asarray(ccjax.evaluate_uv(tagged, f, u, v).position),
                                  np.asarray(ccjax.evaluate_uv(s, f, u, v, mode="boundaries").position))
    assert np.abs(np.asarray(ccjax.evaluate_uv(tagged, f, u, v).position)
                  - np.asarray(ref.position)).max() > 1e-6
