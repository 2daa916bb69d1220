"""Tests of polygon-preserving OBJ reading / writing (ccjax._mesh.obj)."""

import os
import re
import warnings
from pathlib import Path

import numpy as np
import pytest

from ccjax._mesh.cage import Cage, CageError
from ccjax._mesh.obj import read_obj, write_obj

SHARED = Path(__file__).resolve().parents[2] / "shared"
SPOT = SHARED / "data" / "keenan_spot" / "spot_control_mesh.obj"
OSD_SHAPES = SHARED / "reference" / "opensubdiv_shapes"


def need(path):
    if not path.exists():
        pytest.skip(f"{path} not available")
    return path


def write_text(tmp_path, text, name="cage.obj"):
    path = tmp_path / name
    path.write_bytes(text.encode("utf-8") if isinstance(text, str) else text)
    return path


def bits(a):
    return np.ascontiguousarray(np.asarray(a, dtype=np.float64)).view(np.int64)


def assert_same_cage(a, b):
    assert a.vertices.dtype == b.vertices.dtype == np.float64
    np.testing.assert_array_equal(bits(a.vertices), bits(b.vertices))  # bit-exact, -0.0 too
    np.testing.assert_array_equal(a.face_vertices, b.face_vertices)
    np.testing.assert_array_equal(a.face_offsets, b.face_offsets)
    if a.uvs is None:
        assert b.uvs is None and b.face_uvs is None
    else:
        np.testing.assert_array_equal(bits(a.uvs), bits(b.uvs))
        np.testing.assert_array_equal(a.face_uvs, b.face_uvs)


def mixed_cage():
    """A tri, a quad and a pentagon with face-varying uvs and awkward floats."""
    vertices = np.array([
        [0.1, 0.2, 0.3],
        [1e-300, -0.0, 5e-324],                       # tiny, signed zero, subnormal
        [1.7976931348623157e308, -1 / 3, 2.0 ** -1074],
        [np.float32(0.1), 123456789.123456789, -2.5e-17],
        [np.pi, np.e, -1e300],
        [0.0, 1.0, -1.0],
        [7.0, 8.0, 9.0],
    ])
    faces = [[0, 1, 2], [0, 2, 3, 4], [4, 3, 5, 6, 1]]
    uvs = np.array([[0.1, 0.9], [-0.0, 1 / 3], [0.5, 0.25], [1e-310, 1.0], [0.7, 0.3]])
    face_uvs = np.array([0, 1, 2, 3, 2, 1, 0, 4, 3, 2, 1, 0])
    base = Cage(vertices, faces)
    return Cage.from_flat(vertices, base.face_vertices, base.face_offsets,
                          uvs=uvs, face_uvs=face_uvs)


# --------------------------------------------------------------------- round trips

def test_round_trip_mixed_cage_bit_exact(tmp_path):
    cage = mixed_cage()
    path = tmp_path / "mixed.obj"
    write_obj(path, cage)
    back = read_obj(path)
    assert_same_cage(cage, back)
    assert back.face_sizes.tolist() == [3, 4, 5]
    assert np.signbit(back.vertices[1, 1])           # -0.0 is kept
    text = path.read_text()
    assert "f 1/1 2/2 3/3\n" in text
    assert "f 5/5 4/4 6/3 7/2 2/1\n" in text


def test_round_trip_without_uvs(tmp_path):
    cage = Cage(mixed_cage().vertices, [[0, 1, 2], [0, 2, 3, 4]])
    path = tmp_path / "nouv.obj"
    write_obj(path, cage)
    assert "vt" not in path.read_text()
    assert "f 1 3 4 5\n" in path.read_text()
    assert_same_cage(cage, read_obj(path))


def test_round_trip_float32_vertices(tmp_path):
    v32 = np.array([[0.1, 0.2, 0.3], [1, 0, 0], [0, 1, 0]], dtype=np.float32)
    cage = Cage(v32, [[0, 1, 2]])
    write_obj(tmp_path / "f32.obj", cage)
    back = read_obj(tmp_path / "f32.obj")
    np.testing.assert_array_equal(back.vertices, v32.astype(np.float64))


def test_write_comment(tmp_path):
    path = tmp_path / "c.obj"
    write_obj(path, mixed_cage(), comment="made by a test\nsecond line")
    lines = path.read_text().splitlines()
    assert lines[:2] == ["# made by a test", "# second line"]
    assert_same_cage(mixed_cage(), read_obj(path))


def test_spot_counts_and_round_trip(tmp_path):
    cage = read_obj(need(SPOT))
    assert cage.num_vertices == 188 and cage.num_faces == 180
    sizes, counts = np.unique(cage.face_sizes, return_counts=True)
    assert dict(zip(sizes.tolist(), counts.tolist())) == {3: 4, 4: 160, 5: 16}
    assert cage.uvs is not None and cage.uvs.shape == (267, 2)
    assert cage.face_uvs.shape == cage.face_vertices.shape
    # the first face line of the file, exactly
    first_f = next(line for line in SPOT.read_text().splitlines() if line.startswith("f "))
    toks = [t.split("/") for t in first_f.split()[1:]]
    n0 = cage.face_sizes[0]
    assert cage.face_vertices[:n0].tolist() == [int(t[0]) - 1 for t in toks]
    assert cage.face_uvs[:n0].tolist() == [int(t[1]) - 1 for t in toks]
    out = tmp_path / "spot.obj"
    write_obj(out, cage)
    assert_same_cage(cage, read_obj(out))


def test_opensubdiv_shapes_read(tmp_path):
    """Every reference shape reads with ignore_tags (bar one deliberately degenerate face)."""
    need(OSD_SHAPES)
    for path in sorted(OSD_SHAPES.glob("*.obj")):
        try:
            cage = read_obj(path, ignore_tags=True)
        except CageError as e:
            # catmark_nonman_edges has `f 67/75 67/76 68/77 68/78` (2 distinct vertices)
            assert path.name == "catmark_nonman_edges.obj", str(e)
            assert "line 215: face has fewer than 3 distinct vertices" in str(e)
            continue
        assert cage.num_faces > 0


# ------------------------------------------------------------------- accepted syntax

def test_syntax_variants(tmp_path):
    text = (
        "# a comment\n"
        "mtllib things.mtl\n"
        "o thing\n"
        "\n"
        "v 0 0 0 1.0\n"                 # w component
        "v 1 0 0 0.5 0.5 0.5\n"         # vertex colours
        "v 1 1 0   # trailing comment\n"
        "v 0 1 0\n"
        "\tv 2 0 0\n"                    # leading whitespace
        "vt 0 0\n"
        "vt 1 0 0\n"                    # vt with w
        "vt 1 1\n"
        "vt 0.5\n"                      # vt with u only (v = 0)
        "vn 0 0 1\n"
        "g group1\n"
        "usemtl red\n"
        "s 1\n"
        "f 1/1/1 2/2/1 3/3/1 4/4/1\n"
        "s off\n"
        "f -4/-4 -3/-3 -1/-1\n"        # relative indices (v and vt)
        "l 1 2\n"
        "p 3\n"
        "f 2/2 5/4 \\\n"                # continuation line
        "  3/3\n"
        "f 3/1/1 5/2/1 4/3/1 \n"
    )
    cage = read_obj(write_text(tmp_path, text))
    assert cage.num_vertices == 5 and cage.num_faces == 4
    np.testing.assert_array_equal(cage.vertices[1], [1, 0, 0])
    np.testing.assert_array_equal(cage.vertices[4], [2, 0, 0])
    np.testing.assert_array_equal(cage.uvs, [[0, 0], [1, 0], [1, 1], [0.5, 0]])
    assert [f.tolist() for f in cage.faces] == [[0, 1, 2, 3], [1, 2, 4], [1, 4, 2], [2, 4, 3]]
    assert cage.face_uvs.tolist() == [0, 1, 2, 3, 0, 1, 3, 1, 3, 2, 0, 1, 2]


def test_crlf_bom_and_vertex_normal_tokens(tmp_path):
    text = "\ufeffv 0 0 0\r\nv 1 0 0\r\nv 0 1 0\r\nvn 0 0 1\r\nf 1//1 2//1 3//1\r\n"
    cage = read_obj(write_text(tmp_path, text))
    assert cage.uvs is None and cage.faces[0].tolist() == [0, 1, 2]


def test_negative_vertex_indices_are_relative(tmp_path):
    text = "v 0 0 0\nv 1 0 0\nv 0 1 0\nf -3 -2 -1\nv 1 1 0\nf -4 -3 -1\nf -1 -2 -3\n"
    cage = read_obj(write_text(tmp_path, text))
    assert [f.tolist() for f in cage.faces] == [[0, 1, 2], [0, 1, 3], [3, 2, 1]]


def test_forward_positive_reference_allowed(tmp_path):
    cage = read_obj(write_text(tmp_path, "v 0 0 0\nf 1 2 3\nv 1 0 0\nv 0 1 0\n"))
    assert cage.faces[0].tolist() == [0, 1, 2]


def test_vt_lines_unused_by_faces_are_dropped(tmp_path):
    cage = read_obj(write_text(tmp_path, "v 0 0 0\nv 1 0 0\nv 0 1 0\nvt 0 0\nf 1 2 3\n"))
    assert cage.uvs is None and cage.face_uvs is None


def test_repeated_vertex_with_three_distinct_is_read(tmp_path):
    text = "v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3 2\n"
    cage = read_obj(write_text(tmp_path, text))
    assert cage.faces[0].tolist() == [0, 1, 2, 1]


def test_unknown_statements_warn_once(tmp_path):
    text = "cstype bspline\nv 0 0 0\nv 1 0 0\nv 0 1 0\ncurv 0 1 1 2\nf 1 2 3\ncurv 0 1 2 3\n"
    path = write_text(tmp_path, text)
    with pytest.warns(UserWarning, match=r"'cstype' x1 \(first at line 1\), 'curv' x2 "
                                         r"\(first at line 5\)") as record:
        cage = read_obj(path)
    assert len(record) == 1
    assert cage.num_faces == 1


# ---------------------------------------------------------------------------- tags

def test_tags_read_and_ignored(tmp_path):
    text = ("v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nf 1 2 3 4\n"
            "t crease 2/1/0 1 0 3.0\nt corner 1/1/0 2 4.0\n")
    path = write_text(tmp_path, text)
    tags = read_obj(path).tags
    assert tags.creases.tolist() == [[0, 1]] and tags.crease_sharpness.tolist() == [3.0]
    assert tags.corners.tolist() == [2] and tags.corner_sharpness.tolist() == [4.0]
    assert tags.holes.size == 0 and tags.boundary == "edge_only"
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        cage = read_obj(path, ignore_tags=True)
    assert cage.num_faces == 1 and cage.tags.empty


def test_read_obj_file_lines_and_dropped_tags(tmp_path):
    """read_obj_file: the same cage, the 1-based line of every face, the tags it skipped, and
    the caller's words in a refusal (the CLI's ``pass --ignore-tags``)."""
    from ccjax._mesh.obj import read_obj_file

    text = ("v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\n# faces\nf 1 2 3\n\nf 1 3 4\n"
            "t crease 2/1/0 0 1 3.0\nt crease 2/1/0 1 2 3.0\nt corner 1/1/0 2 4.0\n")
    path = write_text(tmp_path, text)
    obj = read_obj_file(path, ignore_tags=True)
    assert obj.face_lines.tolist() == [6, 8]
    assert obj.dropped_tags == {"crease": 2, "corner": 1}
    np.testing.assert_array_equal(obj.cage.face_vertices,
                                  read_obj(path, ignore_tags=True).face_vertices)
    assert read_obj_file(path).dropped_tags == {}
    edit = write_text(tmp_path, text + "t vertexedit 1/0/1 0 add\n", "edit.obj")
    with pytest.raises(CageError, match=re.escape("line 12: OpenSubdiv tag 'vertexedit' (a "
                                                  "hierarchical edit) is not supported; pass "
                                                  "--ignore-tags to read")):
        read_obj_file(edit, tag_hint="pass --ignore-tags")
    plain = write_text(tmp_path, "v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n")
    assert read_obj_file(plain).dropped_tags == {}


def test_opensubdiv_crease_file():
    path = need(OSD_SHAPES / "catmark_cube_creases0.obj")
    cage = read_obj(path)
    assert cage.num_vertices == 8 and cage.num_faces == 6 and cage.uvs.shape == (14, 2)
    assert len(cage.tags.creases) == 2 and cage.tags.boundary == "edge_only"  # t interpolateboundary 2
    assert read_obj(path, ignore_tags=True).tags.empty


def _tag_lines_of(path):
    return [line.split() for line in path.read_text().splitlines() if line.startswith("t ")]


def test_tags_match_the_file_text():
    """Every tagged reference shape: the tags read equal what the t lines say (parsed here
    independently of the reader, only for the 2/1/0 crease and 1/1/0 corner lines they use)."""
    shapes = sorted(need(OSD_SHAPES).glob("*.obj"))
    seen = 0
    for path in shapes:
        lines = _tag_lines_of(path)
        if not lines or any(p[1] in ("vertexedit", "edgeedit", "faceedit") or
                            p[1:] == ["smoothtriangles", "0/0/1", "smooth"] for p in lines):
            continue
        try:
            tags = read_obj(path).tags
        except CageError:
            continue  # the non-manifold shape the reader refuses for its faces
        creases = {tuple(sorted(map(int, p[3:5]))): float(p[5]) for p in lines
                   if p[1] == "crease"}
        corners = {int(p[3]): float(p[4]) for p in lines if p[1] == "corner"}
        holes = sorted(int(x) for p in lines if p[1] == "hole" for x in p[3:])
        ib = [int(p[3]) for p in lines if p[1] == "interpolateboundary"]
        assert {tuple(e): s for e, s in zip(tags.creases.tolist(),
                                            tags.crease_sharpness.tolist())} == creases, path
        assert dict(zip(tags.corners.tolist(), tags.corner_sharpness.tolist())) == corners, path
        assert tags.holes.tolist() == holes, path
        assert tags.boundary == {(): "edge_only", (0,): "none", (1,): "edge_and_corner",
                                 (2,): "edge_only"}[tuple(ib)], path
        seen += 1
    assert seen >= 50


def test_tags_round_trip_every_tagged_shape(tmp_path):
    seen = 0
    for path in sorted(need(OSD_SHAPES).glob("*.obj")):
        if not _tag_lines_of(path):
            continue
        try:
            cage = read_obj(path)
        except CageError:
            continue  # hierarchical edits, smooth triangles, a non-manifold face
        out = tmp_path / f"{path.stem}.obj"
        write_obj(out, cage)
        back = read_obj(out)
        assert back.tags == cage.tags, path
        for name in ("creases", "crease_sharpness", "corners", "corner_sharpness", "holes"):
            a, b = getattr(back.tags, name), getattr(cage.tags, name)
            assert a.dtype == b.dtype and a.shape == b.shape and np.array_equal(a, b), (path, name)
        assert (back.tags.boundary, back.tags.crease_method, back.tags.fvar_boundary) == \
            (cage.tags.boundary, cage.tags.crease_method, cage.tags.fvar_boundary)
        assert_same_cage(back, cage)
        seen += 1
    assert seen >= 50


def test_tag_syntax_variants(tmp_path):
    """Several pairs per line with one or per-pair sharpness, several corners per line,
    identical repeats, the rules and the stored face-varying options."""
    text = ("v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nv 2 0 0\nv 2 1 0\nf 1 2 3 4\nf 2 5 6 3\n"
            "t crease 4/1/0 0 1 1 2 0.5\nt crease 4/2/0 2 3 1 4 1.5 12\nt crease 2/1/0 1 0 0.5\n"
            "t corner 2/2/0 5 4 2 0\nt hole 1/0/0 1\nt interpolateboundary 1/0/0 0\n"
            "t creasemethod 0/0/1 chaikin\nt facevaryinginterpolateboundary 1/0/0 3\n"
            "t facevaryingpropagatecorners 1/0/0 1\nt smoothtriangles 0/0/1 catmark\n")
    tags = read_obj(write_text(tmp_path, text)).tags
    assert tags.creases.tolist() == [[0, 1], [1, 2], [1, 4], [2, 3]]
    assert tags.crease_sharpness.tolist() == [0.5, 0.5, 12.0, 1.5]
    assert tags.corners.tolist() == [4, 5] and tags.corner_sharpness.tolist() == [0.0, 2.0]
    assert tags.holes.tolist() == [1]
    assert (tags.boundary, tags.crease_method, tags.fvar_boundary,
            tags.fvar_propagate_corners) == ("none", "chaikin", 3, 1)


TAG_QUAD = "v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nv 5 5 5\nf 1 2 3 4\nf 4 3 5\n"

BAD_TAGS = [
    ("t crease 2/1/0 0 2 1.0", "vertices (0, 2) are not joined by an edge"),
    ("t crease 2/1/0 0 9 1.0", "vertex 9 is not a vertex of the cage"),
    ("t crease 2/1/0 0 1 -1.0", "sharpness -1.0 is negative"),
    ("t crease 2/1/0 0 1 nan", "'nan' is not a finite number"),
    ("t crease 3/1/0 0 1 2 1.0", "cannot take 3 integer arguments"),
    ("t crease 4/3/0 0 1 1 2 1 2 3", "cannot take 3 float arguments"),
    ("t crease 2/1/0 0 1", "announces 3 arguments but the line has 2"),
    ("t crease 2/1/0 0 x 1.0", "'x' is not an integer"),
    ("t crease 2/1/0 0 1 1.0\nt crease 2/1/0 1 0 2.0", "crease (0, 1) is given again with "
                                                        "sharpness 2.0 (line 8 gives 1.0)"),
    ("t crease 1 0 1", "expected the argument counts 'nint/nfloat/nstring'"),
    ("t corner 1/1/0 -1 1.0", "id -1 is negative"),
    ("t corner 1/1/0 7 1.0", "vertex 7 is not a vertex"),
    ("t hole 1/0/0 2", "face 2 is not a face of the cage"),
    ("t hole 2/0/0 0 1", "every face (2) is a hole"),
    ("t interpolateboundary 1/0/0 3", "3 is not one of 0..2"),
    ("t interpolateboundary 1/0/0 1\nt interpolateboundary 1/0/0 2", "given twice (first at "
                                                                     "line 8)"),
    ("t creasemethod 0/0/1 bogus", "'bogus' is not 'normal' (uniform) or 'chaikin'"),
    ("t edgeedit 1/0/1 0 set", "'edgeedit' (a hierarchical edit) is not supported"),
    ("t faceedit 1/0/1 0 hole", "'faceedit' (a hierarchical edit) is not supported"),
    ("t smoothtriangles 0/0/1 smooth", "smooth-triangle rule) is not supported"),
    ("t sharpness 1/1/0 0 1", "unknown tag 'sharpness'"),
    ("t", "needs a tag name"),
]


@pytest.mark.parametrize("line, what", BAD_TAGS)
def test_bad_tags_name_file_and_line(tmp_path, line, what):
    path = write_text(tmp_path, TAG_QUAD + line + "\n")
    no = 8 + line.count("\n")
    with pytest.raises(CageError) as err:
        read_obj(path)
    msg = str(err.value)
    assert msg.startswith(f"{path}, line {no}: "), msg
    assert what in msg, msg
    read_obj(path, ignore_tags=True)  # ignore_tags still reads the faces


# ---------------------------------------------------------------------- malformed

TRI = "v 0 0 0\nv 1 0 0\nv 0 1 0\n"

MALFORMED = [
    # (file text, 1-based line of the error, regex for what is wrong)
    ("v 0 0 0\nv 1 x 0\nv 0 1 0\nf 1 2 3\n", 2, r"bad number 'x' in vertex coordinates"),
    ("v 0 0 0\nv 1 0\nv 0 1 0\nf 1 2 3\n", 2, r"needs 3 coordinates.* has 2"),
    ("v 0 0 0\nv\nv 0 1 0\nf 1 2 3\n", 2, r"needs 3 coordinates.* has 0"),
    (TRI + "vt 0 zero\nf 1/1 2/1 3/1\n", 4, r"bad number 'zero' in texture coordinates"),
    (TRI + "vt\nf 1/1 2/1 3/1\n", 4, r"'vt' line needs at least 1 coordinate"),
    (TRI + "f 0 1 2\n", 4, r"vertex index 0 is invalid"),
    (TRI + "f 1 2 3\nf 1 2 4\n", 5, r"vertex index 4 is out of range: the file has 3 vertices"),
    (TRI + "f 1 2 99999999999999999999999\n", 4, r"vertex index \(huge\) is out of range"),
    ("v 0 0 0\nv 1 0 0\nf -1 -2 -3\nv 0 1 0\n", 3,
     r"relative vertex index -3 is out of range: only 2 vertices are defined before"),
    (TRI + "vt 0 0\nf 1/1 2/2 3/1\n", 5,
     r"texture \(vt\) index 2 is out of range: the file has 1 texture coordinates"),
    (TRI + "vt 0 0\nf 1/1 2/-2 3/1\n", 5, r"relative texture \(vt\) index -2 is out of range"),
    (TRI + "vt 0 0\nf 1/0 2/1 3/1\n", 5, r"texture \(vt\) index 0 is invalid"),
    (TRI + "f 1/1 2/1 3/1\n", 4, r"texture \(vt\) index 1 is out of range: the file has 0"),
    (TRI + "f 1 2 3\nf 1 2 2\n", 5, r"fewer than 3 distinct vertices"),
    (TRI + "f 1 -1 3\n", 4, r"fewer than 3 distinct vertices"),
    (TRI + "f 1 2\n", 4, r"at least 3 corners, this one has 2"),
    (TRI + "f\n", 4, r"at least 3 corners, this one has 0"),
    ("v 0 0 0\nv 1 nan 0\nv 0 1 0\nf 1 2 3\n", 2, r"vertex 2 has a non-finite coordinate"),
    ("v 0 0 0\nv 1 0 0\nv 0 1 -inf\nf 1 2 3\n", 3, r"vertex 3 has a non-finite coordinate"),
    ("v 0 0 0\nv 1 0 0\nv 0 1 1e999\nf 1 2 3\n", 3, r"non-finite"),
    (TRI + "vt 0 0\nvt inf 0\nf 1/1 2/2 3/1\n", 5, r"texture coordinate 2 is non-finite"),
    (TRI + "vt 0 0\nf 1/1 2 3/1\n", 5, r"mixes corners with and without texture"),
    (TRI + "f 1/1/1/1 2 3\n", 4, r"bad face corner '1/1/1/1'"),
    (TRI + "f 1 two 3\n", 4, r"bad vertex index 'two'"),
    (TRI + "f 1 2.0 3\n", 4, r"bad vertex index '2.0'"),
    (TRI + "vt 0 0\nf 1/1 2/x 3/1\n", 5, r"bad texture index 'x'"),
    (TRI + "f 1//n 2//1 3//1\n", 4, r"bad normal index 'n'"),
    (TRI + "f /1 2 3\n", 4, r"has no vertex index"),
    # strict syntax (issue 14): what float() / int() accept beyond plain ASCII numbers
    ("v 0 0 0\nv 1_0 0 0\nv 0 1 0\nf 1 2 3\n", 2, r"bad number '1_0' in vertex coordinates"),
    ("v 0 0 0\nv \uff11 0 0\nv 0 1 0\nf 1 2 3\n", 2, r"unexpected character '\\uff11'"),
    ("v 0 0 0\nv 0x1p3 0 0\nv 0 1 0\nf 1 2 3\n", 2, r"bad number '0x1p3'"),
    (TRI + "f 1 1_0 3\n", 4, r"bad vertex index '1_0'"),
    (TRI + "f 1 \uff12 3\n", 4, r"unexpected character '\\uff12'"),
    (TRI + "vt 0 0\nf 1/1 2/1 3/1/+-1\n", 5, r"bad normal index '\+-1'"),
    (TRI + "f 1 2 3\u20284\n", 4, r"unexpected character '\\u2028'"),
    (TRI + "f 1 2 3\x0b4\n", 4, r"unexpected character '\\x0b'"),
    ("v 0 0 0\x1c\nv 1 0 0\nv 0 1 0\nf 1 2 3\n", 1, r"unexpected character '\\x1c'"),
    # trailing garbage and wrong counts
    ("v 0 0 0 GARBAGE\nv 1 0 0\nv 0 1 0\nf 1 2 3\n", 1, r"bad number 'GARBAGE'"),
    ("v 0 0 0 1 1\nv 1 0 0\nv 0 1 0\nf 1 2 3\n", 1,
     r"'v' line has 3 \(x y z\), 4 \(x y z w\) or 6 \(x y z r g b\) numbers, this one has 5"),
    ("v 0 0 0 1 1 1 1\nv 1 0 0\nv 0 1 0\nf 1 2 3\n", 1, r"this one has 7"),
    (TRI + "vt 0 0 0 0\nf 1/1 2/1 3/1\n", 4, r"'vt' line has 1 to 3 .* this one has 4"),
    (TRI + "vt 0 0 x\nf 1/1 2/1 3/1\n", 4, r"bad number 'x' in texture coordinates"),
    (TRI + "f 1 2 3 GARBAGE\n", 4, r"bad vertex index 'GARBAGE'"),
    # a continuation that runs into the next statement is refused
    ("v 0 0 0\nv 1 0 0 \\\nv 0 1 0\nf 1 2 3\n", 2, r"continues it into the 'v' statement of line 3"),
    (TRI + "g group \\\nf 1 2 3\n", 4, r"continues it into the 'f' statement of line 5"),
    (TRI + "f 1 2 3 \\\n\\\n  f 1 2 3\n", 5, r"continues it into the 'f' statement of line 6"),
    # nan / inf spelled any way Python knows are refused as non-finite, with their vertex
    ("v 0 0 0\nv 1 0 0\nv 0 1 Infinity\nf 1 2 3\n", 3, r"vertex 3 has a non-finite coordinate"),
    ("v 0 0 0\nv -NaN 0 0\nv 0 1 0\nf 1 2 3\n", 2, r"vertex 2 has a non-finite coordinate"),
]


@pytest.mark.parametrize("text, line, what", MALFORMED)
def test_malformed(tmp_path, text, line, what):
    path = write_text(tmp_path, text, name="bad_cage.obj")
    with pytest.raises(CageError, match=re.escape(f"{path}, line {line}: ") + ".*" + what):
        read_obj(path)


def test_malformed_line_numbers_survive_crlf_and_comments(tmp_path):
    text = "# header\r\n\r\nv 0 0 0\r\nv 1 0 0\r\n# c\r\nv 0 1 0\r\nf 1 2 4\r\n"
    path = write_text(tmp_path, text)
    with pytest.raises(CageError, match=re.escape(f"{path}, line 7: vertex index 4")):
        read_obj(path)


def test_malformed_after_continuation(tmp_path):
    text = "v 0 0 \\\n 0\nv 1 0 0\nv 0 1 0\nf 1 2 \\\n 3\nf 1 2 4\n"
    path = write_text(tmp_path, text)
    assert read_obj(write_text(tmp_path, text[:-8], "ok.obj")).num_faces == 1
    with pytest.raises(CageError, match=re.escape(f"{path}, line 7: vertex index 4")):
        read_obj(path)


def test_only_cr_lf_crlf_break_lines(tmp_path):
    """Form feeds, U+2028, \\x85, \\x1e in comments are no line breaks (line numbers hold)."""
    text = ("# a\x0cb\u2028c\x85d\x1ee\n"
            "v 0 0 0\rv 1 0 0\r\nv 0 1 0 # \x0c\x0b\u2029\n"
            "f 1 2 4\n")
    path = write_text(tmp_path, text)
    with pytest.raises(CageError, match=re.escape(f"{path}, line 5: vertex index 4")):
        read_obj(path)
    cage = read_obj(write_text(tmp_path, text.replace("f 1 2 4", "f 1 2 3"), "ok.obj"))
    assert cage.num_vertices == 3 and cage.faces[0].tolist() == [0, 1, 2]


def test_continuation_joins_lines_and_keeps_first_line_number(tmp_path):
    text = "v 0 0 \\\n 0\nv 1 \\\n\\\n 0 0\nv 0 1 0\nf 1 \\\n 2 3\nf 1 \\\n 2 9\n"
    path = write_text(tmp_path, text)
    with pytest.raises(CageError, match=re.escape(f"{path}, line 9: vertex index 9")):
        read_obj(path)
    cage = read_obj(write_text(tmp_path, text[:text.index("f 1 \\\n 2 9")], "ok.obj"))
    np.testing.assert_array_equal(cage.vertices, [[0, 0, 0], [1, 0, 0], [0, 1, 0]])
    assert cage.faces[0].tolist() == [0, 1, 2]


def test_four_and_six_number_vertices_accepted(tmp_path):
    cage = read_obj(write_text(tmp_path, "v 0 0 0 1\nv 1 0 0 .5 .5 .5\nv 0 1 0e0 1.\n"
                                         "f +1 2 -1\n"))
    np.testing.assert_array_equal(cage.vertices, [[0, 0, 0], [1, 0, 0], [0, 1, 0]])


def test_non_utf8(tmp_path):
    path = write_text(tmp_path, b"v 0 0 0\nv 1 0 0\n# caf\xe9\nv 0 1 0\nf 1 2 3\n")
    with pytest.raises(CageError, match=re.escape(f"{path}, line 3: ") + ".*not valid UTF-8"):
        read_obj(path)
    cr = write_text(tmp_path, b"v 0 0 0\rv 1 0 0\r# caf\xe9\rv 0 1 0\rf 1 2 3\r", "cr.obj")
    with pytest.raises(CageError, match=re.escape(f"{cr}, line 3: ") + ".*not valid UTF-8"):
        read_obj(cr)


def test_no_faces(tmp_path):
    path = write_text(tmp_path, TRI + "# no faces here\n")
    with pytest.raises(CageError, match=re.escape(str(path)) + r".*no faces"):
        read_obj(path)
    empty = write_text(tmp_path, "", name="empty.obj")
    with pytest.raises(CageError, match=re.escape(str(empty)) + r".*no faces"):
        read_obj(empty)


def test_missing_and_unreadable_files(tmp_path):
    missing = tmp_path / "nope.obj"
    with pytest.raises(CageError, match=re.escape(repr(str(missing))) + " does not exist"):
        read_obj(missing)
    with pytest.raises(FileNotFoundError):         # also a FileNotFoundError
        read_obj(missing)
    with pytest.raises(CageError, match="is a directory"):
        read_obj(tmp_path)


# ------------------------------------------------------------------------- writing

def test_write_refuses_existing_file(tmp_path):
    path = tmp_path / "keep.obj"
    path.write_text("precious\n")
    with pytest.raises(FileExistsError, match=re.escape(repr(str(path))) + ".*overwrite=True"):
        write_obj(path, mixed_cage())
    assert path.read_text() == "precious\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["keep.obj"]   # no temp file left
    write_obj(path, mixed_cage(), overwrite=True)
    assert_same_cage(mixed_cage(), read_obj(path))
    assert sorted(p.name for p in tmp_path.iterdir()) == ["keep.obj"]


def test_write_refuses_non_finite_and_keeps_old_file(tmp_path):
    path = tmp_path / "keep.obj"
    path.write_text("precious\n")
    bad = mixed_cage().with_vertices(np.where(np.eye(7, 3, dtype=bool), np.nan, 1.0))
    with pytest.raises(CageError, match=r"vertices \[0, 1, 2\] have nan"):
        write_obj(path, bad, overwrite=True)
    assert path.read_text() == "precious\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["keep.obj"]


def test_write_missing_directory(tmp_path):
    with pytest.raises(FileNotFoundError):
        write_obj(tmp_path / "no" / "such" / "dir.obj", mixed_cage())
    assert list(tmp_path.iterdir()) == []


def test_write_accepts_str_path_and_respects_umask(tmp_path):
    path = str(tmp_path / "s.obj")
    write_obj(path, mixed_cage())
    umask = os.umask(0)
    os.umask(umask)
    assert os.stat(path).st_mode & 0o777 == 0o666 & ~umask


# ------------------------------------------------------------------ Cage arguments

V5 = np.zeros((5, 3))


@pytest.mark.parametrize("vertices, faces, kw, what", [
    (V5, [[0, 1, 2], [0.5, 1, 4, 3]], {}, r"face 1: vertex id 0\.5 \(corner 0\) is not an integer"),
    (V5, [[0, 1, np.nan]], {}, r"face 0: vertex id nan"),
    (V5, [[0, 1, 1e300]], {}, r"face 0: vertex id 1e\+300"),
    (V5, [np.array([True, False, True])], {}, r"face 0 vertex ids must be integers, got dtype bool"),
    (V5, [["0", "1", "2"]], {}, r"face 0 vertex ids must be integers, got dtype <U1"),
    (V5, None, dict(face_vertices=[0, 1, 2, 0, 1.5, 3], face_offsets=[0, 3, 6]),
     r"face 1: face_vertices\[4\] = 1\.5 is not an integer id"),
    (V5, None, dict(face_vertices=[0, 1, 2], face_offsets=[0, 2.5]), r"face_offsets\[1\] = 2\.5"),
    (V5, None, dict(face_vertices=np.ones(3, bool), face_offsets=[0, 3]),
     r"face_vertices must be integers, got dtype bool"),
    (V5, [[0, 1, 2]], dict(uvs=[[0, 0]], face_uvs=[0, 0, 0.5]), r"face 0: face_uvs\[2\] = 0\.5"),
    ([[0, 0, 0], [1, "x", 0], [0, 1, 0]], [[0, 1, 2]], {}, r"vertex 1 has 'x' \(str\), not a real"),
    (np.array([["0", "0", "0"]] * 3), [[0, 1, 2]], {}, r"vertex 0 has '0' \(str\)"),
    ([[0, 0, 0], [1, 1j, 0], [0, 1, 0]], [[0, 1, 2]], {}, r"vertex 1 has 1j \(complex\)"),
    (V5.astype(complex), [[0, 1, 2]], {}, r"vertex 0 has 0j \(complex\)"),
    (np.ones((3, 3), bool), [[0, 1, 2]], {}, r"vertex 0 has True \(bool\)"),
    ([[0, 0, 0], [1, 0], [0, 1, 0]], [[0, 1, 2]], {}, r"vertices must be an array of real numbers"),
    (V5, [[0, 1, 2]], dict(uvs=[["a", 0]], face_uvs=[0, 0, 0]), r"uvs: uv 0 has 'a'"),
])
def test_cage_refuses_non_integer_ids_and_non_real_coordinates(vertices, faces, kw, what):
    with pytest.raises(CageError, match=what):
        Cage(vertices, faces, **kw)


def test_cage_accepts_integral_float_ids():
    cage = Cage(V5, [np.array([0.0, 1.0, 4.0, 3.0]), np.array([0, 1, 2], np.uint8)])
    assert cage.face_vertices.dtype == np.int64
    assert cage.face_vertices.tolist() == [0, 1, 4, 3, 0, 1, 2]
    flat = Cage.from_flat(V5, np.array([0.0, 1, 2]), np.array([0.0, 3.0]))
    assert flat.face_offsets.dtype == np.int64 and flat.face_offsets.tolist() == [0, 3]


# ------------------------------------------------------------------- point files

from ccjax import PointFileError  # noqa: E402
from ccjax._mesh.points import read_points  # noqa: E402

QUAD_V = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], float)


def ply_header(fmt="ascii", nv=4, nf=2, extra=""):
    return (f"ply\nformat {fmt} 1.0\ncomment test\nelement vertex {nv}\nproperty float x\n"
            f"property float y\nproperty float z\n"
            + (f"element face {nf}\nproperty list uchar int vertex_indices\n" if nf is not None
               else "") + extra + "end_header\n")


ASCII_DATA = "0 0 0\n1 0 0\n1 1 0\n0 1 0\n3 0 1 2\n3 0 2 3\n"


def test_read_points_formats_agree(tmp_path):
    np.save(tmp_path / "p.npy", QUAD_V)
    np.savetxt(tmp_path / "p.txt", QUAD_V)
    (tmp_path / "p.csv").write_text("\n".join(",".join(map(str, r)) for r in QUAD_V) + "\n")
    (tmp_path / "p.xyz").write_text("# x y z nx ny nz\n"
                                    + "".join(f"{x} {y} {z} 0 0 1\n" for x, y, z in QUAD_V))
    write_text(tmp_path, ply_header() + ASCII_DATA, "a.ply")
    dt = np.dtype([("x", "<f4"), ("y", "<f4"), ("z", "<f4")])
    write_text(tmp_path, ply_header("binary_little_endian", nf=None).encode()
               + np.array([tuple(r) for r in QUAD_V], dt).tobytes(), "b.ply")
    big = np.dtype([("x", ">f8"), ("y", ">f8"), ("z", ">f8")])
    write_text(tmp_path, ply_header("binary_big_endian", nf=None).replace("float", "double").encode()
               + np.array([tuple(r) for r in QUAD_V], big).tobytes(), "c.ply")
    for name in ("p.npy", "p.txt", "p.csv", "p.xyz", "a.ply", "b.ply", "c.ply"):
        pts, kind = read_points(tmp_path / name)
        np.testing.assert_array_equal(pts, QUAD_V, err_msg=name)
        assert kind == "point cloud"
    pts, kind = read_points(tmp_path / "a.ply", samples=50, seed=1)
    assert kind == "triangle mesh, 50 samples" and pts.shape == (50, 3)
    assert np.all((pts >= 0) & (pts <= 1)) and np.all(pts[:, 2] == 0)


def test_read_points_binary_ply_with_faces(tmp_path):
    import trimesh

    mesh = trimesh.Trimesh(QUAD_V, [[0, 1, 2], [0, 2, 3]], process=False)
    data = mesh.export(file_type="ply")
    path = write_text(tmp_path, data, "m.ply")
    np.testing.assert_array_equal(read_points(path)[0], QUAD_V)
    assert read_points(path, samples=10)[1] == "triangle mesh, 10 samples"
    short = write_text(tmp_path, data[:-20], "short.ply")
    with pytest.raises(PointFileError, match=re.escape(str(short))):
        read_points(short)
    over = write_text(tmp_path, data.replace(b"element vertex 4", b"element vertex 9"), "over.ply")
    with pytest.raises(PointFileError, match=re.escape(str(over)) + ".*9 vertex"):
        read_points(over)
    far = write_text(tmp_path, data.replace(b"element vertex 4", b"element vertex 2"), "far.ply")
    with pytest.raises(PointFileError, match=re.escape(str(far))):
        read_points(far)


BAD_POINT_FILES = [
    # (name, contents, regex after the path, or a whole-message regex starting with ^)
    ("nan.txt", "0 0 0\n1 nan 0\n", r", line 2: point 1 = \[1\.0, nan, 0\.0\] is not finite"),
    ("inf.csv", "# c\n0,0,0\n\n1,0,-inf\n", r", line 4: point 1 .* is not finite"),
    ("two.txt", "0 0 0\n0 0\n", r", line 2: 2 numbers, but line 1 has 3"),
    ("short.txt", "0 0\n", r", line 1: expected 'x y z' \(3 or more numbers\), got 2"),
    ("junk.txt", "0 0 0\n0 0 0 GARBAGE\n", r", line 2: bad number 'GARBAGE'"),
    ("under.txt", "0 0 1_0\n", r", line 1: bad number '1_0'"),
    ("wide.txt", "0 0 \uff11\n", r", line 1: bad number '\\uff11'"),
    ("ls.txt", "0 0 0\u20281 1 1\n", r", line 1: bad number"),
    ("empty.txt", "# nothing\n", r": the point set is empty"),
    ("latin1.txt", b"0 0 0\n# caf\xe9\n", r", line 2: not a text point file"),
    ("garbage.bin", bytes(range(256)) * 4, r", line 3: not a text point file"),
    ("garbage.ply", b"\x00\x01garbage", r"^cannot read .* as a point set: not a PLY file"),
    ("nohead.ply", b"ply\nformat ascii 1.0\n0 0 0\n", r"^cannot read .* has no 'end_header' line"),
    ("neg.ply", ply_header(nv=-4) + ASCII_DATA, r", line 4: bad element line"),
    # the header's vertex count exceeds the data: face rows are no points
    ("over.ply", ply_header(nv=6, nf=0) + ASCII_DATA, r", line 15: 'vertex' row 4 has 1 values more"),
    ("overall.ply", ply_header(nv=9, nf=None) + ASCII_DATA[:24],
     r": its PLY header \(line 4\) declares 9 'vertex' rows but the file ends after 4"),
    ("under.ply", ply_header(nv=3, nf=2) + ASCII_DATA, r", line 14: 'face' row 0 has 2 values more"),
    ("extra.ply", ply_header(nf=1) + ASCII_DATA, r", line 16: data beyond what the PLY header"),
    ("range.ply", ply_header() + ASCII_DATA.replace("3 0 2 3", "3 0 2 4"),
     r": face 1 uses vertex ids \[0, 2, 4\] outside 0..3"),
    ("lsply.ply", ply_header() + ASCII_DATA.replace("1 1 0", "1 1\u20280"),
     r", line 13: bad 'vertex' row 2"),
    ("nanply.ply", ply_header() + ASCII_DATA.replace("1 1 0", "1 nan 0"),
     r", line 13: point 2 .* is not finite"),
    ("binshort.ply", ply_header("binary_little_endian", nf=None).encode() + bytes(47),
     r": truncated PLY: its header declares 4 vertex, at least 48 bytes"),
    ("binlong.ply", ply_header("binary_little_endian", nf=None).encode() + bytes(60),
     r": its PLY header declares 4 vertex \(48 bytes of data\) but the file has 60"),
    ("bad.npy", b"\x93NUMPY garbage", r"^cannot read .* as a point set"),
    ("garbage.stl", bytes(range(256)), r"^cannot read .* as a point set: "),
]


@pytest.mark.parametrize("name, contents, what", BAD_POINT_FILES)
def test_read_points_refuses_bad_files(tmp_path, name, contents, what):
    path = write_text(tmp_path, contents, name)
    with pytest.raises(PointFileError) as info:
        read_points(path)
    msg = str(info.value)
    if what.startswith("^"):      # a whole-message pattern; the path is inside
        assert str(path) in msg and re.search(what, msg), msg
    else:                         # the message starts with the path
        assert re.match(re.escape(str(path)) + what, msg), msg


def test_read_points_npy_checks(tmp_path):
    for name, a, what in [("shape.npy", np.zeros((4, 2)), r"shape \(4, 2\)"),
                          ("bool.npy", np.zeros((4, 3), bool), r"dtype bool"),
                          ("complex.npy", np.zeros((4, 3), complex), r"dtype complex128"),
                          ("nan.npy", np.array([[0, 0, 0], [0, np.nan, 0]]), r"point 1 .* not finite"),
                          ("obj.npy", np.array([[0, "a", 0]], object), r"not a \.npy array")]:
        np.save(tmp_path / name, a)
        with pytest.raises(PointFileError, match=re.escape(str(tmp_path / name)) + ".*" + what):
            read_points(tmp_path / name)
    with pytest.raises(PointFileError, match="no such file"):
        read_points(tmp_path / "missing.npy")
    with pytest.raises(PointFileError, match="is a directory"):
        read_points(tmp_path)


def test_bad_tag_line_is_the_entry_as_written(tmp_path):
    """Tags are stored sorted; the error still names the line of the entry in the file."""
    text = TAG_QUAD + "t crease 2/1/0 3 2 1.0\nt crease 2/1/0 0 2 1.0\n"
    with pytest.raises(CageError, match=r"line 9: tag 'crease': vertices \(0, 2\) are not"):
        read_obj(write_text(tmp_path, text))
    text = TAG_QUAD + "t hole 1/0/0 1\nt hole 1/0/0 7\n"
    with pytest.raises(CageError, match=r"line 9: tag 'hole': face 7 is not a face"):
        read_obj(write_text(tmp_path, text))
