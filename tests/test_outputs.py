"""Output safety (issue 14): one atomic writer, one output policy, checked before the work.

``ccjax._mesh.files.write_atomic`` writes every file; ``check_output`` refuses, before any work,
an existing file without --overwrite, a directory, a symbolic link (dangling or not), a
device other than /dev/null (which discards) and a missing directory. The CLI tests replace
the work (reading the inputs, refining, fitting) by a function that fails the test if called,
so they run in milliseconds and prove the refusal came first.
"""

import os
import stat

import numpy as np
import pytest

ccjax = pytest.importorskip("ccjax")
from ccjax._cli import entry as _cli  # noqa: E402
from ccjax._cli import apps as _cli_apps  # noqa: E402
from ccjax._cli import common as _cli_common  # noqa: E402
from ccjax._mesh import files as _files  # noqa: E402


def run_cli(argv, capsys):
    """(exit status, stderr) of ``ccjax argv`` run in-process."""
    capsys.readouterr()
    rc = _cli.main([str(a) for a in argv])
    return rc, capsys.readouterr().err


def listing(d):
    return sorted(p.name for p in d.iterdir())


# ---------------------------------------------------------------------------- write_atomic

@pytest.mark.parametrize("existing", [False, True])
def test_serialiser_error_leaves_no_temp_file(tmp_path, existing):
    path = tmp_path / "out.npz"
    if existing:
        path.write_bytes(b"old")

    def broken(fh):
        fh.write(b"half a file")
        raise RuntimeError("serialiser failed")

    with pytest.raises(RuntimeError, match="serialiser failed"):
        _files.write_atomic(path, broken, overwrite=True)
    assert listing(tmp_path) == (["out.npz"] if existing else [])
    if existing:
        assert path.read_bytes() == b"old"


@pytest.mark.parametrize("overwrite", [False, True])
def test_failed_publish_leaves_no_temp_file(tmp_path, monkeypatch, overwrite):
    def refuse(*args):
        raise PermissionError("no")

    monkeypatch.setattr(_files.os, "replace", refuse)
    monkeypatch.setattr(_files.os, "link", refuse)
    with pytest.raises(PermissionError):
        _files.write_atomic(tmp_path / "out.txt", "text", overwrite=overwrite)
    assert listing(tmp_path) == []


def test_write_atomic_writes_and_refuses_to_clobber(tmp_path):
    path = tmp_path / "out.txt"
    _files.write_atomic(path, "first\n")
    assert path.read_text() == "first\n"
    with pytest.raises(FileExistsError, match="overwrite=True"):
        _files.write_atomic(path, b"second\n")
    assert path.read_text() == "first\n"
    _files.write_atomic(path, lambda fh: fh.write(b"third\n"), overwrite=True)
    assert path.read_text() == "third\n"
    assert listing(tmp_path) == ["out.txt"]


def test_bake_save_and_figure_failures_leave_no_temp_file(tmp_path, monkeypatch):
    """The library's .npz and the fit's PNG writers go through write_atomic too."""
    from ccjax._apps.bake import Bake
    from ccjax._cli.fit import _save_figure

    z = np.zeros((1, 2, 2, 3))
    b = Bake(res=2, levels=1, tangent=z, world=z, base_position=z,
             base_frame=np.zeros((1, 2, 2, 3, 3)), hit=np.ones((1, 2, 2), bool))

    def broken_savez(fh, **arrays):
        fh.write(b"PK half a zip")
        raise MemoryError

    monkeypatch.setattr(np, "savez", broken_savez)
    with pytest.raises(MemoryError):
        b.save(str(tmp_path / "b.npz"))

    class Fig:
        def savefig(self, fh, **kw):
            assert kw["format"] == "png"
            fh.write(b"\x89PNG half")
            raise ValueError("cannot draw")

    class Plt:
        closed = []

        def close(self, fig):
            self.closed.append(fig)

    plt, fig = Plt(), Fig()
    with pytest.raises(ValueError, match="cannot draw"):
        _save_figure(plt, fig, tmp_path / "d.png", overwrite=False)
    assert plt.closed == [fig]
    assert listing(tmp_path) == []


# ---------------------------------------------------------------------------- the policy

def test_policy(tmp_path):
    f = tmp_path / "file.txt"
    f.write_text("precious\n")
    (tmp_path / "dir").mkdir()
    os.symlink(tmp_path / "nowhere", tmp_path / "dangling")
    os.symlink(f, tmp_path / "link")
    os.mkfifo(tmp_path / "fifo")
    check = _files.check_output
    check(tmp_path / "new.txt")
    check(f, overwrite=True)
    check(os.devnull)
    with pytest.raises(FileExistsError, match="file.txt"):
        check(f)
    for name in ("dangling", "link"):
        with pytest.raises(OSError, match=f"'{tmp_path / name}' is a symbolic link"):
            check(tmp_path / name, overwrite=True)
    with pytest.raises(IsADirectoryError, match="is a directory"):
        check(tmp_path / "dir", overwrite=True)
    with pytest.raises(OSError, match="not a regular file.*/dev/null"):
        check(tmp_path / "fifo", overwrite=True)
    with pytest.raises(FileNotFoundError, match=f"directory '{tmp_path / 'no'}' does not exist"):
        check(tmp_path / "no" / "x.txt")
    with pytest.raises(OSError, match="is not a directory"):
        check(f / "x.txt")
    with pytest.raises(OSError, match="empty"):
        check("")
    assert stat.S_ISREG(os.lstat(f).st_mode) and f.read_text() == "precious\n"


def test_devnull_discards(tmp_path):
    called = []
    _files.write_atomic(os.devnull, lambda fh: called.append(fh.write(b"x")))
    _files.write_atomic(os.devnull, "text", overwrite=False)
    assert called == [1]
    with pytest.raises(OSError, match="not a regular file"):
        _files.write_atomic("/dev/zero", b"x", overwrite=True)


def test_write_obj_refuses_symlink(tmp_path):
    cage = ccjax.read_obj(ccjax.builtin_cage("spot"))
    target = tmp_path / "real.obj"
    os.symlink(target, tmp_path / "link.obj")
    with pytest.raises(OSError, match="symbolic link"):
        ccjax.write_obj(tmp_path / "link.obj", cage, overwrite=True)
    assert listing(tmp_path) == ["link.obj"]


# ---------------------------------------------------------------------------- the CLI

@pytest.fixture
def no_work(monkeypatch):
    """Any reading of inputs, refinement or fit fails the test: outputs must be refused first."""
    def work(*args, **kw):
        raise AssertionError("the work started before the outputs were checked")

    import ccjax._fit.api
    import ccjax._mesh.obj

    monkeypatch.setattr(_cli, "read_cage", work)
    monkeypatch.setattr(_cli_common, "read_cage", work)  # what fit calls
    monkeypatch.setattr(_cli_apps, "read_cage", work)
    monkeypatch.setattr(_cli_apps, "read_points", work)
    monkeypatch.setattr(ccjax._mesh.obj, "read_obj", work)
    monkeypatch.setattr(ccjax._fit.api, "fit", work)


# every subcommand that writes, with OUT standing for the output path under test
COMMANDS = {
    "eval": ["eval", "builtin:spot", "-o", "OUT"],
    "refine": ["refine", "builtin:spot", "-o", "OUT"],
    "scatter": ["scatter", "builtin:spot", "--count", "10", "-o", "OUT"],
    "bake": ["bake", "builtin:spot", "detail.obj", "-o", "OUT"],
    "bake-png": ["bake", "builtin:spot", "detail.obj", "-o", "fresh.npz", "--png", "OUT"],
    "tessellate": ["tessellate", "builtin:spot", "-o", "OUT"],
    "project": ["project", "builtin:spot", "points.txt", "-o", "OUT"],
    "fit": ["fit", "builtin:spot", "points.txt", "-o", "OUT"],
}


def _argv(name, out, overwrite):
    argv = [out if a == "OUT" else a for a in COMMANDS[name]]
    return argv + (["--overwrite"] if overwrite else [])


@pytest.mark.parametrize("name", COMMANDS)
@pytest.mark.parametrize("case", ["dangling symlink", "symlink", "directory", "missing directory",
                                  "exists", "device"])
def test_cli_refuses_bad_outputs_before_the_work(tmp_path, capsys, monkeypatch, no_work, name,
                                                 case):
    monkeypatch.chdir(tmp_path)  # bake-png's fresh.npz
    out = tmp_path / "out.obj"
    overwrite = True
    if case == "dangling symlink":
        os.symlink(tmp_path / "nowhere.obj", out)
    elif case == "symlink":
        (tmp_path / "real.obj").write_text("precious\n")
        os.symlink(tmp_path / "real.obj", out)
    elif case == "directory":   # used to leave out.obj.tmp behind (eval, tessellate)
        out.mkdir()
    elif case == "missing directory":
        out = tmp_path / "nodir" / "out.obj"
    elif case == "exists":
        out.write_text("precious\n")
        overwrite = False
    elif case == "device":
        out = "/dev/zero"
    before = listing(tmp_path)
    rc, err = run_cli(_argv(name, out, overwrite), capsys)
    assert rc == 2, err
    assert str(out) in err, err
    want = {"dangling symlink": "symbolic link", "symlink": "symbolic link",
            "directory": "is a directory", "missing directory": f"'{tmp_path / 'nodir'}' does not",
            "exists": "--overwrite", "device": "not a regular file"}[case]
    if name == "tessellate" and case == "device":
        want = ".obj, .ply or .glb"
    if name == "fit" and case == "device":
        want = "name it *.obj, *.usd, *.usda or *.usdc"
    assert want in err, err
    assert listing(tmp_path) == before
    if case in ("symlink", "exists"):
        assert (tmp_path / ("real.obj" if case == "symlink" else "out.obj")).read_text() == "precious\n"


@pytest.mark.parametrize("other", ["limit.ply", "report.json", "convergence.png", "distance.png"])
def test_fit_checks_every_output_first(tmp_path, capsys, no_work, other):
    os.symlink(tmp_path / "nowhere", tmp_path / f"fitted_{other}")
    rc, err = run_cli(["fit", "builtin:spot", "points.txt", "-o", tmp_path / "fitted.obj",
                       "--overwrite"], capsys)
    assert rc == 2 and f"fitted_{other}" in err and "symbolic link" in err, err
    if other.endswith(".png"):  # not written with --no-plots, so not checked either
        with pytest.raises(AssertionError, match="the work started"):
            run_cli(["fit", "builtin:spot", "points.txt", "-o", tmp_path / "fitted.obj",
                     "--overwrite", "--no-plots"], capsys)
    assert listing(tmp_path) == [f"fitted_{other}"]


def test_same_output_twice(tmp_path, capsys, no_work):
    _files.check_outputs([os.devnull, None, "-", os.devnull, "-"])
    out = tmp_path / "b.npz"
    rc, err = run_cli(["bake", "builtin:spot", "detail.obj", "-o", out, "--png",
                       tmp_path / "." / "b.npz"], capsys)
    assert rc == 2 and "given twice" in err, err


def test_cli_devnull_is_a_discard_target(capsys):
    rc, err = run_cli(["refine", "builtin:spot", "-o", os.devnull], capsys)
    assert rc == 0, err


def test_refine_levels_refused_up_front(capsys, monkeypatch):
    import ccjax._mesh.refine

    monkeypatch.setattr(ccjax._mesh.refine, "subdivision_matrix", None)  # TypeError if called
    rc, err = run_cli(["refine", "builtin:spot", "-o", os.devnull, "--levels", "12"], capsys)
    assert rc == 2, err
    # 732 corners -> 732 * 4^11 faces, about 2 KB each
    assert f"{732 * 4 ** 11} faces (12 levels" in err and "GiB" in err, err
    assert "more than half of the" in err and "fewer levels" in err, err


def test_fit_tessellation_refused_before_the_fit(tmp_path, capsys, monkeypatch):
    import ccjax._cli.fit
    import ccjax._fit.api

    def work(*args, **kw):
        raise AssertionError("the fit started")

    monkeypatch.setattr(ccjax._fit.api, "fit", work)
    monkeypatch.setattr(ccjax._cli.fit, "load_points", work)
    rc, err = run_cli(["fit", "builtin:spot", "points.txt", "-o", tmp_path / "f.obj",
                       "--tessellation", "100000"], capsys)
    assert rc == 2, err
    assert "--tessellation 100000" in err and "252 ptex faces" in err and "GiB" in err, err
    assert listing(tmp_path) == []


def test_tessellate_rate_refused_before_the_work(tmp_path, capsys, monkeypatch):
    import ccjax._apps.tessellate

    monkeypatch.setattr(ccjax._apps.tessellate, "_grid_keys", None)  # TypeError if called
    rc, err = run_cli(["tessellate", "builtin:spot", "-o", tmp_path / "t.ply", "--rate", "2000"],
                      capsys)
    assert rc == 2, err
    assert f"{252 * 2001 ** 2} tessellation grid points (rate 2000" in err and "GiB" in err, err
    assert listing(tmp_path) == []
