"""USD meshes in and out (issue 18): ``read_usd`` of stages written here with ``pxr``
itself (not with ``write_usd``) against the OBJ path of the same cages, leftHanded meshes,
UV primvars, the tags, ``write_usd`` round trips, the refusals, and USD on the command line."""

import sys
from pathlib import Path

import numpy as np
import pytest

import ccjax

pxr = pytest.importorskip("pxr")
from pxr import Sdf, Usd, UsdGeom, Vt  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
from test_cli import run_cli  # noqa: E402

SHAPES = Path(__file__).resolve().parents[2] / "shared" / "reference" / "opensubdiv_shapes"
pytestmark = pytest.mark.skipif(not SHAPES.is_dir(), reason="needs ../shared/reference (the "
                                "OpenSubdiv regression shapes)")
_BOUNDARY = {"edge_only": "edgeOnly", "edge_and_corner": "edgeAndCorner", "none": "none"}


def _r32(x):
    return None if x is None else np.asarray(x, np.float32).astype(np.float64)


def _f32(cage):
    """The cage with float32-representable vertices, UVs and sharpness (USD stores float32)."""
    t = cage.tags
    return ccjax.Cage.from_flat(_r32(cage.vertices), cage.face_vertices, cage.face_offsets,
                                uvs=_r32(cage.uvs), face_uvs=cage.face_uvs, tags=t).with_tags(
        crease_sharpness=_r32(t.crease_sharpness), corner_sharpness=_r32(t.corner_sharpness))


def _stage(path, cage, *, left=False, chains=False, boundary=True, uv="faceVarying", extra=None):
    """A stage with one Mesh prim /World/M written with pxr directly from ``cage``.

    left: author it leftHanded (each face's corners after the first reversed, so that it is
    the same surface); chains: the creases as one chain of all tagged edges where they
    connect (one sharpness per edge); boundary: author interpolateBoundary; uv: the UVs'
    interpolation ('faceVarying', indexed; 'vertex', from per-vertex values; None)."""
    stage = Usd.Stage.CreateNew(str(path))
    UsdGeom.Xform.Define(stage, "/World")
    m = UsdGeom.Mesh.Define(stage, "/World/M")
    off = cage.face_offsets
    fv = np.asarray(cage.face_vertices).copy()
    fu = None if cage.face_uvs is None else np.asarray(cage.face_uvs).copy()
    if left:
        for a, b in zip(off[:-1], off[1:]):
            fv[a + 1:b] = fv[a + 1:b][::-1]
            if fu is not None:
                fu[a + 1:b] = fu[a + 1:b][::-1]
        m.CreateOrientationAttr("leftHanded")
    m.CreatePointsAttr([tuple(map(float, p)) for p in cage.vertices])
    m.CreateFaceVertexCountsAttr(np.diff(off).tolist())
    m.CreateFaceVertexIndicesAttr(fv.tolist())
    t = cage.tags
    if t.creases.size:
        if chains:  # consecutive pairs joined into chains where one ends where the next starts
            idx, lens, sharp = [], [], []
            for (a, b), s in zip(t.creases.tolist(), t.crease_sharpness.tolist()):
                if idx and idx[-1] == a:
                    idx.append(b)
                    lens[-1] += 1
                else:
                    idx += [a, b]
                    lens.append(2)
                sharp.append(s)
        else:
            idx, lens, sharp = t.creases.reshape(-1).tolist(), [2] * len(t.creases), t.crease_sharpness.tolist()
        m.CreateCreaseIndicesAttr(idx)
        m.CreateCreaseLengthsAttr(lens)
        m.CreateCreaseSharpnessesAttr(sharp)
    if t.corners.size:
        m.CreateCornerIndicesAttr(t.corners.tolist())
        m.CreateCornerSharpnessesAttr(t.corner_sharpness.tolist())
    if t.holes.size:
        m.CreateHoleIndicesAttr(t.holes.tolist())
    if boundary:
        m.CreateInterpolateBoundaryAttr(_BOUNDARY[t.boundary])
    if uv == "faceVarying" and cage.uvs is not None:
        pv = UsdGeom.PrimvarsAPI(m.GetPrim()).CreatePrimvar("st", Sdf.ValueTypeNames.TexCoord2fArray,
                                                            UsdGeom.Tokens.faceVarying)
        pv.Set([tuple(map(float, q)) for q in cage.uvs])
        pv.SetIndices(Vt.IntArray(fu.tolist()))
    elif uv == "vertex":
        pv = UsdGeom.PrimvarsAPI(m.GetPrim()).CreatePrimvar("st", Sdf.ValueTypeNames.TexCoord2fArray,
                                                            UsdGeom.Tokens.vertex)
        pv.Set([tuple(map(float, q[:2])) for q in cage.vertices])
    if extra:
        extra(stage, m)
    stage.GetRootLayer().Save()
    return path


def _same(a, b, uvs=True):
    np.testing.assert_array_equal(a.vertices, b.vertices)
    np.testing.assert_array_equal(a.face_vertices, b.face_vertices)
    np.testing.assert_array_equal(a.face_offsets, b.face_offsets)
    for f in ("creases", "crease_sharpness", "corners", "corner_sharpness", "holes"):
        np.testing.assert_array_equal(getattr(a.tags, f), getattr(b.tags, f), err_msg=f)
    assert a.tags.boundary == b.tags.boundary
    if uvs:
        assert (a.uvs is None) == (b.uvs is None)
        if a.uvs is not None:
            np.testing.assert_array_equal(a.uvs, b.uvs)
            np.testing.assert_array_equal(a.face_uvs, b.face_uvs)


@pytest.mark.parametrize("name,left,chains", [("catmark_cube_creases1", False, True),
                                              ("catmark_hole_test1", True, False),
                                              ("catmark_fvar_bound1", True, True),
                                              ("catmark_cube_corner4", False, False)])
def test_read_usd_equals_the_obj_path(tmp_path, name, left, chains):
    """A stage written with pxr from a regression shape's OBJ cage reads back as that cage
    (float32 vertices, tags, UVs, holes), leftHanded meshes flipped to ours; its Surface
    evaluates to the same numbers."""
    obj = _f32(ccjax.read_obj(SHAPES / f"{name}.obj"))
    got = ccjax.read_usd(_stage(tmp_path / "s.usda", obj, left=left, chains=chains))
    _same(got, obj)
    rng = np.random.default_rng(0)
    s, t = ccjax.Surface(obj), ccjax.Surface(got)
    f = rng.integers(0, s.num_ptex, 50)
    holes = set(ccjax.analyse(obj).ptex_face[f].tolist()) & set(obj.tags.holes.tolist())
    keep = ~np.isin(ccjax.analyse(obj).ptex_face[f], list(holes))
    f, u, v = f[keep], rng.random(keep.sum()), rng.random(keep.sum())
    np.testing.assert_array_equal(np.asarray(s.evaluate(f, u, v).position),
                                  np.asarray(t.evaluate(f, u, v).position))


def test_usd_defaults_and_primvar_kinds(tmp_path):
    """interpolateBoundary not authored is USD's edgeAndCorner; vertex-interpolated st
    becomes per-corner UVs; per-edge crease sharpness along a chain; prim= picks a mesh."""
    cage = _f32(ccjax.read_obj(SHAPES / "catmark_cube_creases1.obj"))
    cage = cage.with_tags(crease_sharpness=_r32(np.linspace(1, 5, cage.tags.creases.shape[0])))
    got = ccjax.read_usd(_stage(tmp_path / "d.usda", cage, chains=True, boundary=False, uv="vertex"),
                         prim="/World/M")
    assert got.tags.boundary == "edge_and_corner"
    np.testing.assert_array_equal(got.tags.crease_sharpness, cage.tags.crease_sharpness)
    np.testing.assert_array_equal(got.uvs[got.face_uvs], cage.vertices[cage.face_vertices, :2])


def test_write_usd_round_trip(tmp_path):
    """write_usd -> read_usd gives the same cage (float32 vertices exactly), tags, UVs and the
    face-varying rule; .usdc too; existing files are refused without overwrite; float64
    vertices that float32 cannot hold are written with a warning."""
    cage = _f32(ccjax.read_obj(SHAPES / "catmark_fvar_bound1.obj"))
    cage = cage.with_tags(corners=[0], corner_sharpness=[2.5], holes=[1], boundary="edge_and_corner",
                          fvar_boundary=3)
    for ext in ("usda", "usdc"):
        path = tmp_path / f"c.{ext}"
        ccjax.write_usd(path, cage)
        back = ccjax.read_usd(path)
        _same(back, cage)
        assert back.tags.fvar_boundary == 3
        with pytest.raises(FileExistsError, match="refusing to overwrite"):
            ccjax.write_usd(path, cage)
        ccjax.write_usd(path, cage, overwrite=True)
    odd = ccjax.Cage.from_flat(cage.vertices + 0.1, cage.face_vertices, cage.face_offsets)
    with pytest.warns(UserWarning, match="rounded to float32"):
        ccjax.write_usd(tmp_path / "odd.usda", odd)
    np.testing.assert_allclose(ccjax.read_usd(tmp_path / "odd.usda").vertices, odd.vertices,
                               rtol=1e-7, atol=1e-7)


def _mesh_attr(name, value):
    def set_(stage, m):
        getattr(m, f"Create{name[0].upper()}{name[1:]}Attr")(value)
    return set_


@pytest.mark.parametrize("extra,match", [
    (_mesh_attr("subdivisionScheme", "loop"), "subdivisionScheme is 'loop'"),
    (_mesh_attr("triangleSubdivisionRule", "smooth"), "triangleSubdivisionRule 'smooth'"),
    (_mesh_attr("faceVertexIndices", [0, 1, 2, 99]), "face 0 uses vertex 99"),
    (_mesh_attr("creaseLengths", [3]), "creaseLengths"),
    (_mesh_attr("holeIndices", [7]), "holeIndices name face 7"),
    (lambda stage, m: UsdGeom.Mesh.Define(stage, "/World/N"), "2 Mesh prims"),
])
def test_bad_stages_refused(tmp_path, extra, match):
    quad = ccjax.Cage(np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0.0]]), [[0, 1, 2, 3]],
                      tags=dict(creases=[[0, 1]], crease_sharpness=[2.0]))
    path = _stage(tmp_path / "bad.usda", quad, extra=extra)
    with pytest.raises(ccjax.CageError, match=match) as raised:
        ccjax.read_usd(path)
    assert str(path) in str(raised.value)


def test_missing_and_unreadable_files(tmp_path):
    with pytest.raises(ccjax.CageError, match="no such file"):
        ccjax.read_usd(tmp_path / "none.usda")
    bad = tmp_path / "bad.usda"
    bad.write_text("#usda 1.0\ndef Mesh \"M\" {\n  int[] faceVertexCounts = [4\n")
    with pytest.raises(ccjax.CageError, match="USD cannot open it"):
        ccjax.read_usd(bad)
    empty = tmp_path / "e.usda"
    stage = Usd.Stage.CreateNew(str(empty))
    stage.GetRootLayer().Save()
    with pytest.raises(ccjax.CageError, match="no Mesh prim"):
        ccjax.read_usd(empty)
    with pytest.raises(ccjax.CageError, match="no prim at /Nope"):
        ccjax.read_usd(empty, prim="/Nope")


def test_cli_reads_and_writes_usd(tmp_path, capsys):
    """info and eval read a .usda cage as the OBJ path does; refine and fit write .usda
    outputs with the tags and UVs."""
    obj = _f32(ccjax.read_obj(SHAPES / "catmark_fvar_bound1.obj"))
    obj = obj.with_tags(creases=[[0, 1]], crease_sharpness=[1.5])
    ccjax.write_obj(tmp_path / "c.obj", obj)
    usd = _stage(tmp_path / "c.usda", obj)
    rc, out, err = run_cli(["info", usd], capsys)
    assert rc == 0 and "tags: 1 crease (sharpness 1.5)" in out, (out, err)
    outs = []
    for path in (tmp_path / "c.obj", usd):
        rc, out, err = run_cli(["eval", path, "--quiet"], capsys)
        assert rc == 0, err
        outs.append(out)
    assert outs[0] == outs[1]
    rc, out, err = run_cli(["refine", usd, "-o", tmp_path / "r.usda", "--quiet"], capsys)
    assert rc == 0, err
    ref = ccjax.refine(obj, 1).cage
    _same(ccjax.read_usd(tmp_path / "r.usda"), _f32(ref), uvs=False)  # USD keeps float32
    s = ccjax.Surface(obj)
    rng = np.random.default_rng(1)
    f, u, v = rng.integers(0, s.num_ptex, 300), rng.random(300), rng.random(300)
    np.save(tmp_path / "p.npy", np.asarray(s.evaluate(f, u, v, order=0).position))
    rc, out, err = run_cli(["fit", usd, tmp_path / "p.npy", "-o", tmp_path / "fit.usda",
                            "--iterations", "2", "--no-plots", "--quiet"], capsys)
    assert rc == 0, err
    fitted = ccjax.read_usd(tmp_path / "fit.usda")
    np.testing.assert_array_equal(fitted.tags.creases, obj.tags.creases)
    np.testing.assert_array_equal(fitted.uvs, obj.uvs)
    np.testing.assert_array_equal(fitted.face_vertices, obj.face_vertices)
