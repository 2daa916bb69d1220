"""The ``ccjax`` command line: eval, info, refine.

Most tests call ``ccjax._cli.entry.main(argv)`` in-process (much faster than a subprocess: JAX is
imported once); ``run_cli`` turns a SystemExit into the exit status the process would have had.
One test runs ``python -m ccjax`` in a subprocess to check a real exit status.
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import corpus
import oracle

ccjax = pytest.importorskip("ccjax")
from ccjax._cli import common as _cli_common  # noqa: E402
from ccjax._cli import entry as _cli  # noqa: E402

REPO = Path(__file__).resolve().parents[1]


def run_cli(argv, capsys):
    """(exit status, stdout, stderr) of ``ccjax argv`` run in-process."""
    capsys.readouterr()
    try:
        rc = _cli.main([str(a) for a in argv])
    except SystemExit as exc:                  # as the interpreter would map it
        code = exc.code
        if code is None:
            rc = 0
        elif isinstance(code, int):
            rc = code
        else:
            print(code, file=sys.stderr)
            rc = 1
    out, err = capsys.readouterr()
    return rc, out, err


def write_case(path, c):
    ccjax.write_obj(path, corpus.to_cage(c), overwrite=True)
    return path


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    d = tmp_path_factory.mktemp("cli")
    torus = write_case(d / "torus.obj", corpus.case("torus"))
    mixed = write_case(d / "mixed.obj", corpus.case("planar_irregular"))
    q = d / "queries.txt"
    q.write_text("# ptexface u v\n"
                 "\n"
                 "0 0.5 0.5\n"
                 "   3 0.125 0.75   # trailing comment\n"
                 "\t\n"
                 "7 0 0\n"
                 "# another comment\n"
                 "29 1 1\n"
                 "12 0.3333333333333333 1e-3\n"
                 "5 1.0 0.999\n")
    qm = d / "queries_mixed.txt"          # EV corners, n-gon sub-faces and their centres
    qm.write_text("0 0 0\n1 1 1\n2 0.5 0.25\n5 0 0\n9 1 1\n12 0.01 0.02\n18 0.7 0.2\n")
    return dict(dir=d, torus=torus, mixed=mixed, q=q, qm=qm)


QUERIES = (np.array([0, 3, 7, 29, 12, 5]), np.array([0.5, 0.125, 0.0, 1.0, 0.3333333333333333, 1.0]),
           np.array([0.5, 0.75, 0.0, 1.0, 1e-3, 0.999]))
QUERIES_MIXED = (np.array([0, 1, 2, 5, 9, 12, 18]), np.array([0, 1, 0.5, 0, 1, 0.01, 0.7]),
                 np.array([0, 1, 0.25, 0, 1, 0.02, 0.2]))


def parse_eval(text, order):
    header, *body = text.splitlines()
    names = ["face", "u", "v"] + [f"{n}_{c}" for n in ("position", "du", "dv", "duu", "duv",
                                                       "dvv")[:(1, 3, 6)[order]] for c in "xyz"]
    assert header == "# " + " ".join(names), header  # the columns are named
    rows = [line.split() for line in body if line.strip()]
    ncol = 3 + 3 * (1, 3, 6)[order]
    assert all(len(r) == ncol for r in rows), f"expected {ncol} columns: {rows[:2]}"
    face = np.array([int(r[0]) for r in rows])
    vals = np.array([[float(x) for x in r[1:]] for r in rows])
    return face, vals[:, 0], vals[:, 1], vals[:, 2:]


def expected_eval(path, queries, order):
    s = corpus.surface_class()(ccjax.read_obj(path))
    out = s.evaluate(*queries, order=order)
    cols = [out.position] + ([out.du, out.dv] if order >= 1 else []) + \
        ([out.duu, out.duv, out.dvv] if order >= 2 else [])
    return np.concatenate([np.asarray(c, np.float64) for c in cols], axis=1)


@pytest.mark.parametrize("order", [0, 1, 2])
def test_eval_matches_surface(files, capsys, order):
    """`ccjax eval cage queries --order k` prints 'ptexface u v P [Du Dv [Duu Duv Dvv]]' with
    %.17g (round-trip exact) equal to Surface.evaluate; comments and blank lines are skipped."""
    rc, out, err = run_cli(["eval", files["torus"], files["q"], "--order", order], capsys)
    assert rc == 0, err
    face, u, v, vals = parse_eval(out, order)
    np.testing.assert_array_equal(face, QUERIES[0])
    np.testing.assert_array_equal(u, QUERIES[1])
    np.testing.assert_array_equal(v, QUERIES[2])
    np.testing.assert_array_equal(vals, expected_eval(files["torus"], QUERIES, order))
    # 17 significant digits
    first = out.splitlines()[1].split()
    assert any(len(re.sub(r"[-.]|e.*", "", x).lstrip("0")) == 17 for x in first[3:]), first


def test_eval_extraordinary_cage(files, capsys):
    rc, out, err = run_cli(["eval", files["mixed"], files["qm"], "--order", "2"], capsys)
    assert rc == 0, err
    face, u, v, vals = parse_eval(out, 2)
    np.testing.assert_array_equal(face, QUERIES_MIXED[0])
    np.testing.assert_array_equal(vals, expected_eval(files["mixed"], QUERIES_MIXED, 2))
    assert np.all(np.isfinite(vals))


def test_eval_default_order_is_one(files, capsys):
    rc, out, err = run_cli(["eval", files["torus"], files["q"]], capsys)
    assert rc == 0, err
    parse_eval(out, 1)


def test_eval_output_file_and_overwrite(files, capsys):
    target = files["dir"] / "out.txt"
    target.write_text("precious\n")
    rc, out, err = run_cli(["eval", files["torus"], files["q"], "--order", "1", "-o", target], capsys)
    assert target.read_text() == "precious\n", "existing output replaced without --overwrite"
    assert "--overwrite" in err, err
    assert rc == 2, f"exit status {rc} (expected 2: a usage error); stderr: {err!r}"


def test_eval_output_file_with_overwrite(files, capsys):
    target = files["dir"] / "out2.txt"
    target.write_text("precious\n")
    rc, out, err = run_cli(["eval", files["torus"], files["q"], "--order", "1", "-o", target,
                            "--overwrite"], capsys)
    assert rc == 0, err
    _, _, _, vals = parse_eval(target.read_text(), 1)
    np.testing.assert_array_equal(vals, expected_eval(files["torus"], QUERIES, 1))
    assert out.strip() == ""
    fresh = files["dir"] / "fresh.txt"
    rc, _, err = run_cli(["eval", files["torus"], files["q"], "--order", "1", "-o", fresh], capsys)
    assert rc == 0, err
    assert fresh.read_text() == target.read_text()


def test_eval_existing_output_exit_status_subprocess(files):
    """The real process: refusing an existing -o without --overwrite exits with status 2."""
    target = files["dir"] / "out3.txt"
    target.write_text("precious\n")
    p = subprocess.run([sys.executable, "-m", "ccjax", "eval", str(files["torus"]), str(files["q"]),
                        "-o", str(target)], capture_output=True, text=True, timeout=300,
                       cwd=str(REPO), env={**os.environ, "JAX_PLATFORMS": "cpu"})
    assert target.read_text() == "precious\n"
    assert "--overwrite" in p.stderr, p.stderr
    assert p.returncode == 2, f"exit status {p.returncode}; stderr: {p.stderr!r}"


@pytest.mark.parametrize("line,lineno", [("0 0.5", 3), ("x 0.5 0.5", 3), ("0 0.5 zz", 3),
                                         ("0 0.5 0.5 0.5", 3), ("1.5 0.5 0.5", 3)])
def test_eval_malformed_query_line(files, capsys, line, lineno):
    q = files["dir"] / "bad_queries.txt"
    q.write_text(f"# header\n0 0.25 0.25\n{line}\n1 0.5 0.5\n")
    rc, out, err = run_cli(["eval", files["torus"], q], capsys)
    assert rc == 2, err
    assert str(q) in err or q.name in err, err
    assert re.search(rf"(line {lineno}\b|:{lineno}\b)", err), err
    assert out == ""


@pytest.mark.parametrize("text,index,word", [("0 0.5 0.5\n1 1.5 0.5\n", 1, "1.5"),
                                             ("0 0.5 0.5\n999 0.5 0.5\n", 1, "999")])
def test_eval_out_of_range_query(files, capsys, text, index, word):
    q = files["dir"] / "range_queries.txt"
    q.write_text(text)
    rc, out, err = run_cli(["eval", files["torus"], q], capsys)
    assert rc == 2, err
    assert word in err, err


@pytest.mark.parametrize("line, what", [
    ("1 1.5 0.5", "line 3: u = 1.5 is outside [0, 1]"),
    ("1 0.5 -0.25", "line 3: v = -0.25 is outside [0, 1]"),
    ("1 nan 0.5", "line 3: u = nan is outside [0, 1]"),
    ("100000000000000000000 0.5 0.5", "line 3: ptex face 100000000000000000000 is out of range 0..29"),
    ("-1 0.5 0.5", "line 3: ptex face -1 is out of range 0..29"),
    ("1e20 0.5 0.5", "line 3: cannot parse '1e20 0.5 0.5'"),
    ("1_0 0.5 0.5", "line 3: cannot parse"),
    ("\uff11 0.5 0.5", "line 3: cannot parse"),
    ("1 0.5 0.5\u20282 0.5 0.5", "line 3: expected 'ptexface u v'"),
])
def test_eval_query_errors_name_file_and_line(files, capsys, line, what):
    q = files["dir"] / "bad_queries2.txt"
    q.write_text(f"# header\x0c\n0 0.25 0.25\n{line}\n1 0.5 0.5\n", encoding="utf-8")
    rc, out, err = run_cli(["eval", files["torus"], q], capsys)
    assert rc == 2, err
    assert err.startswith(f"ccjax eval: error: {q}, {what}") and len(err.splitlines()) == 1, err
    assert out == ""


def test_eval_query_file_not_utf8(files, capsys):
    q = files["dir"] / "latin1_queries.txt"
    q.write_bytes(b"0 0.5 0.5\r# caf\xe9\r1 0.5 0.5\n")
    rc, out, err = run_cli(["eval", files["torus"], q], capsys)
    assert rc == 2 and f"{q}, line 2: not a text query file" in err, err


def test_eval_missing_files(files, capsys):
    rc, _, err = run_cli(["eval", files["dir"] / "nope.obj", files["q"]], capsys)
    assert rc == 2, err
    rc, _, err = run_cli(["eval", files["torus"], files["dir"] / "nope.txt"], capsys)
    assert rc == 2, err
    assert "nope.txt" in err


def _valence_hist(path):
    V, F = corpus.read_obj(path)
    val = oracle.vertex_valences(len(V), F)
    bnb = oracle.boundary_neighbours(len(V), F)
    used = {i for f in F for i in f}
    hist = {"interior": {}, "boundary": {}}
    for i in used:
        key = "boundary" if i in bnb else "interior"
        hist[key][val[i]] = hist[key].get(val[i], 0) + 1
    return hist


def test_info_builtin_spot(capsys):
    rc, out, err = run_cli(["info", "builtin:spot"], capsys)
    assert rc == 0, err
    hist = _valence_hist(corpus.SPOT_PATH)
    assert not hist["boundary"]
    line = next((ln for ln in out.splitlines() if "interior" in ln.lower() and "valence" in ln.lower()), None)
    assert line is not None, out
    pairs = dict((int(a), int(b)) for a, b in re.findall(r"(\d+)\s*:\s*(\d+)", line))
    assert pairs == hist["interior"], (line, hist)


def test_info_open_cage(files, capsys):
    path = write_case(files["dir"] / "bfan6.obj", corpus.case("bfan6"))
    rc, out, err = run_cli(["info", path], capsys)
    assert rc == 0, err
    hist = _valence_hist(path)
    line = next(ln for ln in out.splitlines() if "boundary" in ln.lower() and "valence" in ln.lower())
    pairs = dict((int(a), int(b)) for a, b in re.findall(r"(\d+)\s*:\s*(\d+)", line))
    assert pairs == hist["boundary"], (line, hist)


def test_refine_writes_the_refined_cage(files, capsys):
    out_path = files["dir"] / "refined.obj"
    rc, out, err = run_cli(["refine", files["mixed"], "-o", out_path, "--levels", "2"], capsys)
    assert rc == 0, err
    got = ccjax.read_obj(out_path)
    coarse = ccjax.read_obj(files["mixed"])
    want = ccjax.refine(coarse, 2).cage
    np.testing.assert_array_equal(got.vertices, want.vertices)
    np.testing.assert_array_equal(got.face_vertices, want.face_vertices)
    np.testing.assert_array_equal(got.face_offsets, want.face_offsets)
    # and the independent oracle agrees
    c = corpus.case("planar_irregular")
    X, F = oracle.catmull_clark_levels(c.vertices, c.faces, 2)
    np.testing.assert_allclose(got.vertices, X, rtol=0, atol=1e-14)
    assert [list(map(int, f)) for f in got.faces] == F
    # existing output refused without --overwrite, replaced with it
    rc, _, err = run_cli(["refine", files["mixed"], "-o", out_path, "--levels", "1"], capsys)
    assert rc == 2 and "--overwrite" in err, (rc, err)
    assert ccjax.read_obj(out_path).num_vertices == want.num_vertices
    rc, _, err = run_cli(["refine", files["mixed"], "-o", out_path, "--levels", "1", "--overwrite"], capsys)
    assert rc == 0, err
    np.testing.assert_array_equal(ccjax.read_obj(out_path).vertices, ccjax.refine(coarse, 1).cage.vertices)


# ----------------------------------------------------------------- point files (issue 14)

CORRUPT_PLY = ("ply\nformat ascii 1.0\nelement vertex 6\nproperty float x\nproperty float y\n"
               "property float z\nelement face 0\nproperty list uchar int vertex_indices\n"
               "end_header\n0 0 0\n1 0 0\n1 1 0\n0 1 0\n3 0 1 2\n3 0 2 3\n")


@pytest.mark.parametrize("name, contents, what", [
    ("corrupt.ply", CORRUPT_PLY, r"line 14: 'vertex' row 4 has 1 values more"),
    ("garbage.ply", b"garbage\n", r"cannot read .* as a point set: not a PLY file"),
    ("garbage.bin", bytes(range(256)), r"not a text point file"),
    ("garbage.stl", bytes(range(256)), r"cannot read .* as a point set"),
    ("nan.txt", "0 0 0\n0 nan 0\n", r"line 2: point 1 .* is not finite"),
])
@pytest.mark.parametrize("command", ["project", "fit", "bake"])
def test_bad_point_files_are_one_line_errors(files, capsys, tmp_path, command, name, contents, what):
    path = tmp_path / name
    path.write_bytes(contents.encode() if isinstance(contents, str) else contents)
    argv = [command, files["torus"], path]
    if command == "fit":
        argv += ["-o", tmp_path / "fitted.obj", "--no-plots", "--quiet"]
    if command == "bake":  # bake --mesh reads the same way (read_mesh)
        argv = [command, files["torus"], "--mesh", path, "-o", tmp_path / "b.npz"]
    rc, out, err = run_cli(argv, capsys)
    assert rc == 2, err
    assert "Traceback" not in err and len(err.strip().splitlines()) == 1, err
    assert str(path) in err and re.search(what, err), err
    assert out == ""


# ----------------------------------------------------------------- start-up and messages (issue 15)

ENV = {**os.environ, "JAX_PLATFORMS": "cpu"}


def test_help_is_fast_subprocess():
    """`ccjax --help` and `ccjax SUBCOMMAND --help` import no JAX: well under a second (< 2 s
    wall with the interpreter's own start-up, on a loaded machine)."""
    import time

    for argv in (["--help"], ["fit", "--help"], ["tessellate", "--help"]):
        t0 = time.perf_counter()
        p = subprocess.run([sys.executable, "-m", "ccjax", *argv], capture_output=True,
                           text=True, timeout=60, cwd=str(REPO), env=ENV)
        dt = time.perf_counter() - t0
        assert p.returncode == 0, p.stderr
        assert "usage: ccjax" in p.stdout and p.stderr == ""
        assert dt < 2.0, f"ccjax {' '.join(argv)} took {dt:.2f} s"


def test_parser_imports_no_jax_subprocess():
    """Building the whole parser (every subcommand) imports neither JAX nor NumPy; run in a
    fresh interpreter so that other tests' imports do not interfere."""
    code = ("import sys\n"
            "from ccjax._cli.entry import build_parser\n"
            "build_parser().parse_args(['eval', 'x.obj'])\n"
            "heavy = [m for m in ('jax', 'numpy', 'scipy', 'trimesh') if m in sys.modules]\n"
            "assert not heavy, heavy\n")
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60,
                       cwd=str(REPO), env=ENV)
    assert p.returncode == 0, p.stderr


def test_argument_error_is_one_line_subprocess():
    p = subprocess.run([sys.executable, "-m", "ccjax", "eval", "x.obj", "--order", "5"],
                       capture_output=True, text=True, timeout=60, cwd=str(REPO), env=ENV)
    assert p.returncode == 2
    assert p.stderr == ("ccjax eval: error: argument --order: invalid choice: 5 (choose from 0, "
                        "1, 2) (see 'ccjax eval --help')\n"), p.stderr


def test_missing_subcommand(capsys):
    rc, out, err = run_cli([], capsys)
    assert rc == 2 and out == ""
    assert err == ("ccjax: error: the following arguments are required: SUBCOMMAND "
                   "(see 'ccjax --help')\n"), err


TAGGED = ("# a quad with tags\nv 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nf 1 2 3 4\n"
          "t crease 2/1/0 0 1 2.0\nt crease 2/1/0 1 2 2.0\nt corner 1/1/0 0 3.0\n")


def test_tag_refusal_names_the_flag(tmp_path, capsys):
    """A tag the reader does not support (a hierarchical edit): one line, exit 2, the flag."""
    path = tmp_path / "edited.obj"
    path.write_text(TAGGED + "t vertexedit 1/0/1 0 add\n")
    rc, out, err = run_cli(["info", path], capsys)
    assert rc == 2 and out == ""
    assert err == (f"ccjax info: error: {path}, line 10: OpenSubdiv tag 'vertexedit' (a "
                   "hierarchical edit) is not supported; pass --ignore-tags to read the cage "
                   "without its tags\n"), err


def test_info_prints_a_tag_summary(tmp_path, capsys):
    path = tmp_path / "tagged.obj"
    path.write_text(TAGGED + "t interpolateboundary 1/0/0 1\n")
    rc, out, err = run_cli(["info", path], capsys)
    assert rc == 0 and err == "", err
    assert ("tags: 2 creases (sharpness 2), 1 corner (sharpness 3), boundary edge_and_corner\n"
            in out), out
    assert ("semi-sharp tags that shape the surface: 0 edges, 1 vertices, sharpness up to 3: "
            "evaluated exactly, the faces at them refined locally for 3 levels\n") in out, out
    # (the creases are boundary edges: no change)
    assert "not evaluated exactly" not in out


def test_info_names_isolated_sharp_edges(tmp_path, capsys):
    """A cube with one infinitely sharp edge, both its ends darts: info says how it is
    evaluated (its faces refined once) and eval evaluates it; a sharp vertex without sharp
    edges (a cone point) has an eigenbasis of its own."""
    cube = ("v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nv 0 0 1\nv 1 0 1\nv 1 1 1\nv 0 1 1\n"
            "f 1 4 3 2\nf 5 6 7 8\nf 1 2 6 5\nf 2 3 7 6\nf 3 4 8 7\nf 4 1 5 8\n")
    path = tmp_path / "dart.obj"
    path.write_text(cube + "t crease 2/1/0 0 1 10\n")
    rc, out, err = run_cli(["info", path], capsys)
    assert rc == 0 and err == "", err
    assert ("edge (0, 1) is an infinitely sharp edge with darts at both ends (1 such edges): "
            "evaluated exactly, the faces at them refined once\n") in out, out
    rc, out, err = run_cli(["eval", path, "--quiet"], capsys)
    assert rc == 0 and err == "", err
    rc, smooth, err = run_cli(["eval", path, "--quiet", "--ignore-tags"], capsys)
    assert rc == 0 and smooth != out
    cone = tmp_path / "cone.obj"
    cone.write_text(cube + "t corner 1/1/0 0 10\n")
    rc, out, err = run_cli(["info", cone], capsys)
    assert rc == 0 and err == "" and "not evaluated exactly" not in out, (out, err)
    assert "sharp vertices with eigenbases of their own: 1 cone point (valence 3: 1)\n" in out
    shape = Path(__file__).resolve().parents[2] / "shared" / "reference" / "opensubdiv_shapes"
    if (shape / "catmark_inf_crease1.obj").exists():
        rc, out, err = run_cli(["info", shape / "catmark_inf_crease1.obj"], capsys)
        assert ("sharp vertices with eigenbases of their own: 1 dart (valence 6: 1); 2 "
                "sharp-corner sectors of several faces (valence 3: 1, 4: 1)\n") in out, out


@pytest.mark.parametrize("cmd", [["eval"], ["tessellate", "-o", "{tmp}/t.obj"],
                                 ["scatter", "--count", "4"]])
def test_surface_commands_honour_semi_sharp_tags(tmp_path, capsys, cmd):
    path = tmp_path / "creased.obj"
    path.write_text("v 0 0 0\nv 1 0 0\nv 2 0 0\nv 0 1 0\nv 1 1 0.5\nv 2 1 0\nv 0 2 0\nv 1 2 0\n"
                    "v 2 2 0\nf 1 2 5 4\nf 2 3 6 5\nf 4 5 8 7\nf 5 6 9 8\nt crease 2/1/0 1 4 2.5\n")
    argv = [cmd[0], path] + [a.format(tmp=tmp_path) for a in cmd[1:]] + ["--quiet"]
    rc, out, err = run_cli(argv, capsys)
    assert rc == 0 and err == "", (out, err)
    if cmd[0] == "eval":  # the tags change the numbers; --ignore-tags drops them
        rc, smooth, err = run_cli(argv[:-1] + ["--ignore-tags"], capsys)
        assert rc == 0 and "--ignore-tags dropped 1 crease tag from" in err
        assert smooth != out


def test_cli_on_catmark_car_with_its_tags(tmp_path, capsys):
    """OpenSubdiv's car (314 creases of sharpness 6): info names the semi-sharp tags and eval
    gives OpenSubdiv's limit points (the stored reference's first queries)."""
    import ccjax
    import osd_sharp_reference as ref_mod

    cage, z = ref_mod.load("catmark_car")
    path = tmp_path / "car.obj"
    ccjax.write_obj(path, cage)
    rc, out, err = run_cli(["info", path], capsys)
    assert rc == 0 and ("semi-sharp tags that shape the surface: 314 edges, 0 vertices, "
                        "sharpness up to 6: evaluated exactly, the faces at them refined "
                        "locally for 6 levels\n") in out, out
    q = tmp_path / "q.txt"
    np.savetxt(q, np.c_[z["face"][:20], z["u"][:20], z["v"][:20]], fmt=["%d", "%.17g", "%.17g"])
    rc, out, err = run_cli(["eval", path, q, "--order", "0", "-o", tmp_path / "p.txt", "--quiet"], capsys)
    assert rc == 0, err
    got = np.loadtxt(tmp_path / "p.txt", comments="#")
    diag = np.linalg.norm(np.ptp(cage.vertices, axis=0))
    assert np.abs(got[:, -3:] - z["position"][:20]).max() <= 1e-14 * diag


def test_cli_tessellate_and_bake_on_catmark_car_with_its_tags(tmp_path, capsys):
    """tessellate and scatter write the tagged surface (the library's tessellation and
    samples of it, not the untagged one's); bake of the car refined once (sharpness 5: another plan of the same
    surface) over the car finds no displacement, to round-off."""
    import trimesh

    import ccjax
    import osd_sharp_reference as ref_mod

    cage, s = ref_mod.surface("catmark_car")
    path = tmp_path / "car.obj"
    ccjax.write_obj(path, cage)
    rc, out, err = run_cli(["tessellate", path, "--rate", "1", "-o", tmp_path / "t.ply", "--quiet"],
                           capsys)
    assert rc == 0 and err == "", err
    got = np.asarray(trimesh.load(tmp_path / "t.ply", process=False).vertices)
    want = ccjax.tessellate(s, 1)
    diag = np.linalg.norm(np.ptp(cage.vertices, axis=0))
    assert got.shape == want.vertices.shape
    assert np.abs(got - want.vertices).max() <= 1e-15 * diag
    plain = ccjax.tessellate(ccjax.Surface(cage.with_tags(None)), 1)
    assert np.abs(plain.vertices - want.vertices).max() > 1e-3 * diag
    rc, out, err = run_cli(["scatter", path, "--per-face", "1", "--seed", "2", "-o",
                            tmp_path / "s.npz", "--quiet"], capsys)
    assert rc == 0 and err == "", err
    smp = ccjax.stratified_samples(s, 1, seed=2)
    np.testing.assert_array_equal(np.load(tmp_path / "s.npz")["position"], smp.position)
    rc, out, err = run_cli(["refine", path, "--levels", "1", "-o", tmp_path / "car1.obj", "--quiet"],
                           capsys)
    assert rc == 0, err
    rc, out, err = run_cli(["bake", path, tmp_path / "car1.obj", "--res", "3", "-o",
                            tmp_path / "d.npz", "--quiet"], capsys)
    assert rc == 0 and err == "", err
    d = np.load(tmp_path / "d.npz")
    disp = max(np.abs(d[k]).max() for k in d.files if k.startswith("disp"))
    assert disp <= 1e-13 * diag, {k: d[k].shape for k in d.files}


def test_ignore_tags_warns_with_counts(tmp_path, capsys):
    path = tmp_path / "tagged.obj"
    path.write_text(TAGGED)
    rc, out, err = run_cli(["info", path, "--ignore-tags"], capsys)
    assert rc == 0, err
    assert err == (f"ccjax info: warning: --ignore-tags dropped 2 crease, 1 corner tags from "
                   f"{path}; the surface is the untagged one\n"), err
    assert "Cage(4 vertices, 1 faces" in out


def test_existing_output_names_the_flag(tmp_path, capsys):
    out_path = tmp_path / "refined.obj"
    out_path.write_text("precious\n")
    rc, out, err = run_cli(["refine", "builtin:spot", "-o", out_path], capsys)
    assert rc == 2 and out_path.read_text() == "precious\n"
    assert err == (f"ccjax refine: error: refusing to overwrite existing file '{out_path}'; "
                   "pass --overwrite to replace it\n"), err


# two quads sharing the edge 2-5; the second listed clockwise
FLIPPED = ("# flipped\nv 0 0 0\nv 1 0 0\nv 2 0 0\nv 0 1 0\nv 1 1 0\nv 2 1 0\n\n"
           "f 1 2 5 4\n# the bad one\nf 5 6 3 2\n")


@pytest.mark.parametrize("command", ["info", "eval", "refine"])
def test_topology_error_names_file_and_lines(tmp_path, capsys, command):
    path = tmp_path / "flipped.obj"
    path.write_text(FLIPPED)
    with pytest.raises(ccjax.CageError) as raised:
        ccjax.analyse(ccjax.read_obj(path))
    assert raised.value.faces == (0, 1)
    argv = [command, path] + (["-o", tmp_path / "r.obj"] if command == "refine" else [])
    rc, out, err = run_cli(argv, capsys)
    assert rc == 2 and out == ""
    assert err == (f"ccjax {command}: error: {path}: {raised.value}; face 0 is line 9, face 1 is "
                   "line 11 (ids are 0-based)\n"), err
    assert "badly oriented faces" in err


@pytest.mark.parametrize("argv", [["info", "builtin:nope"], ["eval", "builtin:nope"],
                                  ["tessellate", "builtin:nope", "-o", "OUT.ply"],
                                  ["fit", "builtin:nope", "builtin:demosthenes", "-o", "OUT.obj"]])
def test_unknown_builtin_lists_the_names(tmp_path, capsys, argv):
    argv = [str(tmp_path / a) if a.startswith("OUT") else a for a in argv]
    rc, out, err = run_cli(argv, capsys)
    assert rc == 2 and out == ""
    assert err == (f"ccjax {argv[0]}: error: no built-in cage named 'nope'; the built-in cages "
                   "are builtin:spot, builtin:demosthenes\n"), err


def test_unknown_builtin_points(tmp_path, capsys):
    rc, out, err = run_cli(["project", "builtin:spot", "builtin:spot"], capsys)
    assert rc == 2
    assert err == ("ccjax project: error: no built-in point set named 'spot'; the built-in point "
                   "sets are builtin:demosthenes\n"), err


def test_every_builtin_works_in_info(capsys):
    for name in _cli.BUILTIN_CAGES:
        rc, out, err = run_cli(["info", f"builtin:{name}"], capsys)
        assert rc == 0 and err == "", err
        assert out.startswith(f"builtin:{name}: Cage(")


@pytest.mark.parametrize("exc, line", [
    (MemoryError(), "out of memory; ask for less"),
    (OSError(2, "No such file or directory", "pts.txt"), "pts.txt: No such file or directory"),
    ("TableError", "eigenbasis tables broken"),
    ("PointFileError", "pts.txt, line 3: bad"),
    (ccjax.CageError("bad cage\nsecond line"), "bad cage / second line"),
])
def test_input_errors_are_one_line(capsys, monkeypatch, exc, line):
    from ccjax import PointFileError
    from ccjax._eigen.tables import TableError

    if exc == "TableError":
        exc = TableError("eigenbasis tables broken")
    elif exc == "PointFileError":
        exc = PointFileError("pts.txt, line 3: bad")

    def fail(args):
        raise exc

    monkeypatch.setattr(_cli, "_cmd_info", fail)
    rc, out, err = run_cli(["info"], capsys)
    assert rc == 2 and err == f"ccjax info: error: {line}\n", err


def test_bugs_keep_their_traceback(capsys, monkeypatch):
    def fail(args):
        raise RuntimeError("a bug")

    monkeypatch.setattr(_cli, "_cmd_info", fail)
    with pytest.raises(RuntimeError, match="a bug"):
        _cli.main(["info"])


def test_compiling_line_and_quiet(tmp_path, capsys, monkeypatch):
    """tessellate says it is compiling before the first evaluation; --quiet silences status
    lines (the work is replaced by a stub: this test is about the messages)."""
    import ccjax._apps.tessellate

    class Mesh:
        vertices = faces = range(3)
        is_watertight = True
        metadata = {}

    monkeypatch.setattr(ccjax._apps.tessellate, "tessellate", lambda *a, **k: Mesh())
    monkeypatch.setattr(ccjax._apps.tessellate, "export", lambda *a, **k: None)
    out_path = tmp_path / "t.ply"
    rc, out, err = run_cli(["tessellate", "builtin:spot", "-o", out_path], capsys)
    assert rc == 0, err
    assert err == (f"ccjax tessellate: compiling the evaluation kernel (first call, "
                   f"{_cli_common.COMPILE_SECONDS} on a 2-core CPU) ...\n"
                   f"ccjax tessellate: 3 vertices, 3 triangles (watertight: True) written to "
                   f"{out_path}\n"), err
    rc, out, err = run_cli(["tessellate", "builtin:spot", "-o", out_path, "--quiet"], capsys)
    assert rc == 0 and err == "" and out == "", err


def test_progress_lines():
    from ccjax._mesh import progress as _progress

    lines = []
    assert isinstance(_progress.start("evaluated", 10), _progress._Silent)  # no sink: silent
    with _progress.reporting(lines.append, every=0.0):
        p = _progress.start("evaluated", 300000)
        p.update(100000)   # the first chunk (compilation): no rate yet, it sets its origin
        p.update(200000)
        p.update(300000)   # the end: no line, close() sums up
        p.close()
    assert len(lines) == 3, lines
    assert lines[0] == "evaluated 100000 / 300000 points (33 %)", lines
    assert re.fullmatch(r"evaluated 200000 / 300000 points \(67 %\), [0-9.]+[kM]? points/s, "
                        r"ETA \d+ s", lines[1]), lines
    assert re.fullmatch(r"evaluated 300000 points in [0-9.]+ s", lines[2]), lines


def test_bake_mesh_needs_faces(files, capsys, tmp_path):
    path = tmp_path / "cloud.txt"
    path.write_text("0 0 0\n1 0 0\n0 1 0\n")
    rc, out, err = run_cli(["bake", files["torus"], "--mesh", path, "-o", tmp_path / "b.npz"],
                           capsys)
    assert rc == 2 and len(err.strip().splitlines()) == 1, err
    assert f"{path}: holds no faces; a triangle mesh is needed here" in err, err
