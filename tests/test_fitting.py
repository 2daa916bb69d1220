"""Fitting (issue 6): noise-free recovery of known cages, the baseline, the CLI and its errors."""

import json
import sys
from pathlib import Path

import numpy as np
import pytest

import ccjax
from plyfile import read_ply
from ccjax._cli.entry import main
from ccjax import fit
from ccjax import project


def notched_open_cube(k=4, seed=0):
    """Bottomless cube (k x k quads per face) with notches at the bottom of its vertical edges:
    open, one boundary loop with valence-2 corners and valence-4 boundary EVs, plus interior
    valence-3 EVs; jittered (generic geometry)."""
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "examples" / "fitting"))
    from make_demosthenes_template import notched_open_cube as build

    v, f = build(k)
    v = v + 0.03 * np.random.default_rng(seed).normal(size=v.shape)
    return ccjax.Cage(v, f)


def jittered_cube(seed=0):
    v = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0],
                  [0, 0, 1], [1, 0, 1], [1, 1, 1], [0, 1, 1]], float)
    f = [[0, 3, 2, 1], [4, 5, 6, 7], [0, 1, 5, 4], [1, 2, 6, 5], [2, 3, 7, 6], [3, 0, 4, 7]]
    c = ccjax.refine(ccjax.Cage(v, f), 1).cage  # 26 vertices: valence-3 EVs and regular ones
    return c.with_vertices(c.vertices + 0.04 * np.random.default_rng(seed).normal(size=c.vertices.shape))


def _samples(surface, M, seed, X=None):
    rng = np.random.default_rng(seed)
    f = rng.integers(0, surface.num_ptex, M)
    u, v = rng.random(M), rng.random(M)
    return np.asarray(surface.evaluate(f, u, v, order=0, control_points=X).position)


def surface_distance(true_surface, X_fit, per_face=6):
    """Max over a dense sampling of the fitted surface of the distance to the true one,
    relative to the true surface's bounding-box diagonal."""
    P = true_surface.num_ptex
    g = (np.arange(per_face) + 0.5) / per_face
    uu, vv = np.meshgrid(g, g)
    f = np.repeat(np.arange(P), per_face ** 2)
    u, v = np.tile(uu.ravel(), P), np.tile(vv.ravel(), P)
    # include the edges (boundary curve) too
    f = np.concatenate([f, np.repeat(np.arange(P), 4)])
    u = np.concatenate([u, np.tile([0.0, 1.0, 0.5, 0.5], P)])
    v = np.concatenate([v, np.tile([0.5, 0.5, 0.0, 1.0], P)])
    fitted = np.asarray(true_surface.evaluate(f, u, v, order=0, control_points=X_fit).position)
    truth = np.asarray(true_surface.evaluate(f, u, v, order=0).position)
    diag = np.linalg.norm(np.ptp(truth, axis=0))
    pr = project(true_surface, fitted)
    return pr.distance.max() / diag


@pytest.mark.parametrize("which", ["closed", "open"])
def test_noise_free_recovery(which):
    cage = jittered_cube() if which == "closed" else notched_open_cube()
    s = ccjax.Surface(cage)
    topo = s.topology
    if which == "open":
        bval = topo.vertex_valence[topo.vertex_boundary]
        assert (bval == 2).any() and (bval == 4).any()
    pts = _samples(s, 1000 if which == "closed" else 1500, seed=1)
    diag = np.linalg.norm(np.ptp(pts, axis=0))
    X0 = cage.vertices + 0.01 * diag * np.random.default_rng(2).normal(size=cage.vertices.shape)
    # a start 1 % from the truth: no continuation needed
    res = fit(s, pts, control_points=X0, regularization=0.0, max_iterations=200,
              continuation=None)
    assert res.converged, res.message
    assert res.rms <= 1e-10 * diag
    assert surface_distance(s, res.control_points) <= 1e-8
    # the history is complete and monotone in the accepted steps
    assert res.history[0]["iteration"] == 0 and res.history[-1]["rms"] < res.history[0]["rms"]
    assert res.face.shape == (pts.shape[0],) and np.all((res.u >= 0) & (res.u <= 1))
    # exact data: the relative gradient norm falls from O(1) at the start to ~0
    grads = [e["grad"] for e in res.history]
    assert all(np.isfinite(grads)) and grads[0] > 1e-3 and min(grads) < 1e-6 * grads[0], grads


def test_noise_estimate_and_converged_stop():
    """Points with Gaussian noise along the normals, fitted from the true cage, stop by the
    convergence test (not the iteration cap) with small last steps; the noise
    estimate is the noise's sigma (to the sampling error of 1000 points: seeds 7, 8, 9 gave
    0.989, 1.006, 1.031), and RMS / noise is near 1 (0.97 for the three)."""
    cage = jittered_cube()
    s = ccjax.Surface(cage)
    rng = np.random.default_rng(7)
    M = 1000
    f = rng.integers(0, s.num_ptex, M)
    u, v = rng.random(M), rng.random(M)
    ev = s.evaluate(f, u, v, order=1)
    n = np.cross(np.asarray(ev.du), np.asarray(ev.dv))
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    pos = np.asarray(ev.position)
    sigma = 2e-3 * np.linalg.norm(np.ptp(pos, axis=0))
    pts = pos + sigma * rng.standard_normal(M)[:, None] * n
    res = fit(s, pts, regularization=0.0)  # the defaults: stopped by the convergence test
    assert res.converged and "ftol" in res.message, res.message
    assert len(res.history) - 1 < 100
    last = res.history[-2:]
    assert all(e["accepted"] and e["step"] <= 0.5 * e["rms"] for e in last), last
    assert abs(res.noise_estimate / sigma - 1) < 0.12, res.noise_estimate / sigma
    assert 0.8 < res.rms / res.noise_estimate < 1.2


def test_alternating_baseline_and_options():
    cage = jittered_cube()
    s = ccjax.Surface(cage)
    pts = _samples(s, 1000, seed=3)
    diag = np.linalg.norm(np.ptp(pts, axis=0))
    X0 = cage.vertices + 0.01 * diag * np.random.default_rng(4).normal(size=cage.vertices.shape)
    res = fit(s, pts, control_points=X0, method="alternating", regularization=0.0,
              max_iterations=5)
    assert res.solver == "alternating" and len(res.history) == 6
    assert res.rms < 0.5 * res.history[0]["rms"]
    with pytest.raises(ValueError, match="method"):
        fit(s, pts, method="newton")
    with pytest.raises(ValueError, match="empty"):
        fit(s, np.zeros((0, 3)))
    with pytest.raises(ValueError, match="NaN"):
        fit(s, np.full((5, 3), np.nan))
    with pytest.raises(ValueError, match="regularization"):
        fit(s, pts, regularization=-1.0)
    # the options object gives the same run as the keywords, and carries the resolved run
    opts = ccjax.FitOptions(method="alternating", regularization=0.0, max_iterations=5)
    res2 = fit(s, pts, opts, control_points=X0)
    np.testing.assert_array_equal(res2.control_points, res.control_points)
    assert res.options == res2.options and res2.options.boundary == "cover"
    assert fit(s, pts, opts, control_points=X0, max_iterations=0).options.max_iterations == 0
    with pytest.warns(DeprecationWarning, match="options.NAME"):
        assert res.options["method"] == "alternating"


def test_fit_options_are_checked_on_construction():
    FitOptions = ccjax.FitOptions
    assert FitOptions().lifted_schur and FitOptions().boundary == "auto"
    for bad, match in [(dict(solver="sgd"), "solver"), (dict(linear_solver="lu"), "linear_solver"),
                       (dict(continuation="on"), "continuation"), (dict(boundary="clamp"), "boundary"),
                       (dict(boundary="edge", solver="optimistix"), "boundary='edge' needs"),
                       (dict(method="alternating", continuation=0.1), "continuation needs"),
                       (dict(method="alternating", reproject_every=5), "reproject_every needs"),
                       (dict(boundary_samples=0), "boundary_samples"),
                       (dict(max_iterations=-1), "max_iterations")]:
        with pytest.raises(ValueError, match=match):
            FitOptions(**bad)
    with pytest.raises(TypeError, match="regularisation"):
        FitOptions.of(None, regularisation=0.1)
    with pytest.raises(TypeError, match="FitOptions"):
        FitOptions.of({"method": "lifted"})
    assert FitOptions.of(FitOptions(ftol=1e-2), atol=0.0) == FitOptions(ftol=1e-2, atol=0.0)


def _run(argv, capsys):
    code = main(["fit"] + [str(a) for a in argv])
    out = capsys.readouterr()
    return code, out.out, out.err


def test_cli_demo_tiny(tmp_path, monkeypatch, capsys):
    """`ccjax fit` with no inputs runs the built-in demo into a fresh directory each time."""
    monkeypatch.chdir(tmp_path)
    errs = []
    for _ in range(2):
        code, out, err = _run(["--max-points", 400, "--iterations", 3, "--tessellation", 2],
                              capsys)
        assert code == 0, err
        errs.append(err)
        assert "iteration   1" in out and "RMS" in out and "max" in out and "time" in out
    dirs = sorted(tmp_path.glob("ccjax_fit_demo_*"))
    assert len(dirs) == 2
    d = dirs[0]
    names = {p.name for p in d.iterdir()}
    assert names == {"demosthenes_fitted.obj", "demosthenes_fitted_limit.ply",
                     "demosthenes_fitted_report.json", "demosthenes_fitted_convergence.png",
                     "demosthenes_fitted_distance.png"}
    rep = json.loads((d / "demosthenes_fitted_report.json").read_text())
    assert rep["inputs"]["num_points"] == 400
    assert rep["inputs"]["boundary_loops"] == 1
    assert [e["iteration"] for e in rep["iterations"]][:2] == [0, 1]
    assert rep["final"]["rms"] > 0 and "timings" in rep and "solver_results" in rep
    fitted = ccjax.read_obj(d / "demosthenes_fitted.obj")
    assert fitted.num_vertices == 189
    import trimesh

    mesh = trimesh.load(d / "demosthenes_fitted_limit.ply", process=False)
    assert len(mesh.faces) == 172 * 2 * 2 * 2
    # welded: each boundary cage edge gives 2 open edges (rate 2), no other edge is open
    _, counts = np.unique(mesh.edges_sorted, axis=0, return_counts=True)
    assert np.sum(counts == 1) == 2 * 32 and set(counts.tolist()) == {1, 2}
    ply = read_ply(d / "demosthenes_fitted_limit.ply")["vertex"]
    assert ply["x"].dtype == np.float64 and len(ply["x"]) == len(mesh.vertices)
    pos = np.stack([ply["x"], ply["y"], ply["z"]], 1)
    assert len(np.unique(pos, axis=0)) == len(pos)
    # surface to data: the distance of every vertex to its nearest data point, recomputed
    from ccjax._mesh.points import read_points

    pts = read_points(rep["inputs"]["points"], samples=20000)[0]     # --max-points 400 of them
    pts = pts[np.sort(np.random.default_rng(0).choice(len(pts), 400, replace=False))]
    some = np.r_[np.argmax(ply["distance_to_data"]), np.arange(0, len(pos), 97)]
    brute = np.linalg.norm(pos[some, None] - pts[None], axis=2).min(1)
    np.testing.assert_allclose(ply["distance_to_data"][some], brute, rtol=1e-12)
    assert rep["final"]["surface_to_data"]["max"] == pytest.approx(ply["distance_to_data"].max())
    assert {"ptex_face", "ptex_u", "ptex_v", "data_rms_of_face", "data_distance_nearby", "red",
            "alpha"} <= set(ply)
    sd = rep["final"]["surface_to_data"]
    far = ply["distance_to_data"] > sd["far_threshold"]
    assert sd["far_vertices"] == far.sum()
    assert sd["far_ptex_faces"] == sorted(set(ply["ptex_face"][far].tolist()))
    assert sd["far_threshold"] >= 0.01 * rep["inputs"]["bbox_diagonal"]
    assert ("WARNING" in errs[0]) == (sd["far_vertices"] > 0)
    if sd["far_vertices"]:
        assert f"{sd['far_vertices']} of the {len(pos)} limit-surface vertices" in errs[0]
    folds = rep["final"]["folded_ptex_faces"]
    assert all(0 <= f < 172 for f in folds)
    assert ("folds over" in errs[0]) == bool(folds)
    near = ply["data_distance_nearby"]
    assert np.isfinite(near).mean() > 0.5 and np.nanmax(near) <= rep["final"]["max"] * (1 + 1e-12)


def test_far_from_data_threshold():
    """The vertices the command warns about: farther than the larger of 1 % of the diagonal
    and 3 median point spacings from every point."""
    from types import SimpleNamespace

    from ccjax._cli.fit import _far_from_data

    g = np.arange(11) * 0.1
    pts = np.stack(np.meshgrid(g, g, [0.0], indexing="ij"), -1).reshape(-1, 3)  # spacing 0.1
    d = np.array([0.0, 0.29, 0.31, 0.5, 0.31])
    mesh = SimpleNamespace(vertex_attributes=dict(distance_to_data=d,
                                                  ptex_face=np.array([0, 1, 2, 3, 2])))
    got = _far_from_data(mesh, pts, bbox=1.0)  # 1 % of 1 < 3 x 0.1
    assert got == dict(far_threshold=pytest.approx(0.3), far_vertices=3, far_ptex_faces=[2, 3])
    assert _far_from_data(mesh, pts, bbox=40.0)["far_vertices"] == 1  # 1 % of 40 = 0.4


def test_cli_warns_about_folds(tmp_path, capsys):
    """A fit stopped while its surface still folds over: the report lists the folded ptex
    faces, each really turned inside out (checked against the convex cube's outward
    direction, not the detector), and the command warns about them."""
    from ccjax._fit.problem import folded_faces

    cage = jittered_cube(0)
    s = ccjax.Surface(cage)
    np.save(tmp_path / "pts.npy", _samples(s, 300, 1))
    X = cage.vertices.copy()
    ctr = X.mean(0)
    k = int(np.argmax(np.linalg.norm(X - ctr, axis=1)))
    X[k] = ctr + 1.5 * (ctr - X[k])  # a corner pushed through the cube to the far side
    ccjax.write_obj(tmp_path / "start.obj", cage.with_vertices(X))
    code, out, err = _run([tmp_path / "start.obj", tmp_path / "pts.npy", "-o",
                           tmp_path / "out.obj", "--iterations", 1, "--continuation", "off",
                           "--regularization", 0, "--tessellation", 2, "--quiet"], capsys)
    assert code == 0, err
    folds = json.loads((tmp_path / "out_report.json").read_text())["final"]["folded_ptex_faces"]
    Xf = ccjax.read_obj(tmp_path / "out.obj").vertices
    assert folds == list(np.flatnonzero(folded_faces(s, Xf)))
    assert folds, "the constructed start no longer folds after one step: make it fold more"
    g = (np.arange(8) + 0.5) / 8
    uu, vv = (a.ravel() for a in np.meshgrid(g, g))
    for f in folds:
        ev = s.evaluate(np.full(64, f), uu, vv, control_points=Xf)
        inward = np.sum(np.asarray(ev.normal) * (np.asarray(ev.position) - Xf.mean(0)), -1) < 0
        assert inward.any(), f
    assert f"folds over on {len(folds)} of its 24 ptex faces" in err
    assert (tmp_path / "out_distance.png").stat().st_size > 0  # drawn with the fold outlines


def test_nearby_rms_against_brute_force():
    """The smooth data-to-surface shading of the distance figure: the RMS of the distances
    of the points whose foot lies within the radius, NaN where none does."""
    from ccjax._cli.fit import _nearby_rms

    rng = np.random.default_rng(3)
    verts, feet, dist = rng.random((60, 3)), rng.random((200, 3)), rng.random(200)
    verts[0] = 5.0  # nothing near it
    got = _nearby_rms(verts, feet, dist, 0.15)
    inside = np.linalg.norm(verts[:, None] - feet[None], axis=2) <= 0.15
    with np.errstate(invalid="ignore"):
        want = np.sqrt((inside * dist ** 2).sum(1) / inside.sum(1))
    assert np.isnan(got[0]) and inside.any(1).sum() > 40  # both cases are exercised
    np.testing.assert_allclose(got, want, rtol=1e-13)


def test_cli_bad_inputs(tmp_path, capsys):
    from ccjax import builtin_cage

    spot = builtin_cage("spot")
    good = tmp_path / "pts.npy"
    np.save(good, np.random.default_rng(0).random((50, 3)))
    empty = tmp_path / "empty.npy"
    np.save(empty, np.zeros((0, 3)))
    nan = tmp_path / "nan.xyz"
    nan.write_text("0 0 0\n1 nan 2\n")
    wrong = tmp_path / "wrong.npy"
    np.save(wrong, np.zeros((4, 2)))
    garbage = tmp_path / "garbage.ply"
    garbage.write_bytes(b"\x00\x01 this is not a ply file")
    bad_cage = tmp_path / "bad.obj"
    bad_cage.write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nv 0 0 1\nf 1 2 3\nf 1 2 4\nf 1 2 3\n")
    exists = tmp_path / "out.obj"
    exists.write_text("# already here\n")
    cases = [
        ([spot, tmp_path / "missing.npy", "-o", tmp_path / "a.obj"], "no such file"),
        ([tmp_path / "missing.obj", good, "-o", tmp_path / "a.obj"], "missing.obj"),
        ([spot, garbage, "-o", tmp_path / "a.obj"], "as a point set"),
        ([spot, empty, "-o", tmp_path / "a.obj"], "empty"),
        ([spot, nan, "-o", tmp_path / "a.obj"], "NaN"),
        ([spot, wrong, "-o", tmp_path / "a.obj"], "(M, 3)"),
        ([bad_cage, good, "-o", tmp_path / "a.obj"], "face"),
        ([spot, good, "-o", exists], "; pass --overwrite to replace it"),
        ([spot, good, "-o", tmp_path / "nodir" / "a.obj"], "does not exist"),
        ([spot], "give both"),
        ([spot, good, "-o", tmp_path / "a.obj", "--continuation", "sometimes"],
         "--continuation: expected auto, off or a number"),
    ]
    for argv, words in cases:
        code, out, err = _run(argv, capsys)
        assert code == 2, (argv, err)
        assert words in err, (argv, err)
        assert "Traceback" not in err
    assert exists.read_text() == "# already here\n"


def _bench_fit():
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
    import bench_fit

    return bench_fit


def _distance_to(surface, X, pts, per_face=48):
    """Distances of ``pts`` to the limit surface (surface, X) without ``project``: a dense
    grid of surface samples, the nearest one (KD-tree), and the distance to its tangent plane
    (error ~ spacing^2 x curvature / 8: ~1e-5 of the diagonal here, 1 % of sigma)."""
    import scipy.spatial

    P = surface.num_ptex
    g = (np.arange(per_face) + 0.5) / per_face
    uu, vv = np.meshgrid(g, g)
    f = np.repeat(np.arange(P), per_face ** 2)
    u, v = np.tile(uu.ravel(), P), np.tile(vv.ravel(), P)
    ev = surface.evaluate(f, u, v, order=1, control_points=X)
    pos, n = np.asarray(ev.position), np.asarray(ev.normal)
    _, k = scipy.spatial.cKDTree(pos).query(pts)
    return np.abs(np.sum((pts - pos[k]) * n[k], axis=1))


@pytest.mark.parametrize("which, amplitude", [("closed", 0.03), ("open", 0.03),
                                               ("closed", 0.1)])
def test_truth_recovered_with_the_defaults(which, amplitude):
    """The benchmark's protocol (benchmarks/bench_fit.py truth) in small: area-uniform limit
    samples of a known cage plus isotropic Gaussian noise (sigma = 0.2 % of the diagonal),
    the start moved by a smooth field of 3 % (and 10 %: the basin) of the diagonal, ``fit``
    with its defaults.
    The fitted limit surface is within 0.5 sigma RMS of the truth both ways (fitted to true
    and true to fitted: a one-sided score hides flaps and membranes), nothing of the truth is
    left uncovered beyond 3 sigma, and the fit stops by its convergence test."""
    bf = _bench_fit()
    cage = jittered_cube() if which == "closed" else notched_open_cube()
    s = ccjax.Surface(cage)
    rng = np.random.default_rng(11)
    smp = ccjax.AreaSampler(s).sample(3000, seed=11)
    clean = np.asarray(s.evaluate(smp.face, smp.u, smp.v, order=0).position)
    sigma = 2e-3 * np.linalg.norm(np.ptp(clean, axis=0))
    pts = clean + rng.normal(scale=sigma, size=clean.shape)
    X0 = cage.vertices + bf.smooth_field(cage.vertices, amplitude, rng)
    res = fit(s, pts, control_points=X0)
    assert res.converged, res.message
    fitted = ccjax.AreaSampler(s, res.control_points).sample(4000, seed=12)
    fitted = np.asarray(s.evaluate(fitted.face, fitted.u, fitted.v, order=0,
                                   control_points=res.control_points).position)
    true = ccjax.AreaSampler(s).sample(4000, seed=13)
    true = np.asarray(s.evaluate(true.face, true.u, true.v, order=0).position)
    forward = _distance_to(s, None, fitted) / sigma
    reverse = _distance_to(s, res.control_points, true) / sigma
    rms = lambda a: float(np.sqrt(np.mean(a ** 2)))  # noqa: E731
    assert rms(forward) <= 0.5 and rms(reverse) <= 0.5, (rms(forward), rms(reverse))
    assert np.mean(reverse > 3) <= 0.002, np.mean(reverse > 3)
    # the oracle agrees with project (the benchmark's score) where both apply: away from
    # the ptex edges (beyond an open boundary the tangent-plane distance drops the overshoot)
    pr = project(s, fitted[:400])
    inside = (np.minimum(pr.u, pr.v) > 0.02) & (np.maximum(pr.u, pr.v) < 0.98)
    assert inside.sum() > 300
    np.testing.assert_allclose(forward[:400][inside] * sigma, pr.distance[inside],
                               atol=0.02 * sigma)
