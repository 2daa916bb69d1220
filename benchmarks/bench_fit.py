"""Fitting benchmarks (issue 6): noise floor at scan size, basin of convergence, open boundary.

    .venv/bin/python benchmarks/bench_fit.py noise-floor [--points 100000] [--levels 2]
    .venv/bin/python benchmarks/bench_fit.py basin [--points 2000] [--seeds 4] [--replot]
    .venv/bin/python benchmarks/bench_fit.py boundary [--points 100000] [--boundary cover,edge]
    .venv/bin/python benchmarks/bench_fit.py solvers [--points 2000]
    .venv/bin/python benchmarks/bench_fit.py truth [--cages bob,blub-open,...] [--seeds 2] [--table]
    .venv/bin/python benchmarks/bench_fit.py truth --cages spot,blub --amplitude 0.1 --seeds 3
        [--method alternating] [--plot]

noise-floor: Spot's cage refined ``--levels`` times (2: 2,882 control points) is the truth;
``--points`` exact limit samples plus isotropic Gaussian noise (sigma = 1e-3 of the bounding
box diagonal per coordinate); start from the truth with every control point moved by
N(0, (2 sigma)^2) per coordinate; lifted fit (Schur solver, no regulariser). Target: RMS
distance of the points to the fitted surface <= 1.05 sigma. The fit runs twice: the first
run includes JAX compilation, the second is warm (compile time = difference).

basin: Spot's cage, noise-free samples, starts perturbed by N(0, (p * diag)^2) per control
point coordinate for several p; success = final RMS <= 1e-7 of the diagonal. Lifted vs
alternating, success rate and median wall-clock time; saves the measurements to
benchmarks/fit_basin.json and draws benchmarks/fit_basin.png from them (``basin --replot``
redraws the figure from the JSON without fitting).

boundary: the notched open cube (boundary corners and boundary EVs) refined once, noisy
area-uniform samples; distance of the fitted limit boundary curve to the true one vs sigma
(target <= 2), for each ``--boundary`` model (default: "cover" and "edge", side by side).

solvers: one small problem through the Schur solver, optimistix LM + lineax.LSMR and optimistix
LM + our lineax Schur-complement solver.
truth (issue 17): recovery of a known surface with the default options, as a user runs
``ccjax fit INIT.obj POINTS.npy``. The truth is a cage of ../shared/data (Bob, Blub, Penguin,
Spot; "-open": with a disk of ~8 % of its faces removed around its lowest face);
``--points`` area-uniform limit samples plus isotropic Gaussian noise (sigma = ``--noise`` x
the bounding-box diagonal); the start is the true cage moved by a smooth random field (six
random sine waves of one to two periods over the diagonal) scaled to a largest move of
``--amplitude`` x the diagonal. Scores: forward = RMS distance of 40,000 area-uniform samples
of the fitted limit surface to the true one (closest points), reverse = the same from the
true to the fitted, both in sigma; uncovered = share of the true surface farther than
3 sigma from the fit; maxima and the folded ptex faces of the fit beside them. Merges
the rows into benchmarks/fit_truth.json; ``truth --table`` prints them as a markdown table
(the worst seed of every score, lifted fits). ``--method alternating``: the closest-point
baseline on the same cases; ``truth --plot`` draws benchmarks/fit_truth_basin.png from the
JSON, the share of seeds recovered (forward and reverse <= 0.5 sigma, uncovered <= 0.2 %)
against the start's amplitude, per cage and method.
Results are printed as JSON lines.
"""

import argparse
import json
import sys
import time
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)
import numpy as np  # noqa: E402
import scipy.spatial  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "examples" / "fitting"))
import ccjax  # noqa: E402
from ccjax import builtin_cage  # noqa: E402
from ccjax import fit  # noqa: E402


def samples(surface, M, rng, X=None):
    f = rng.integers(0, surface.num_ptex, M)
    u, v = rng.random(M), rng.random(M)
    return np.asarray(surface.evaluate(f, u, v, order=0, control_points=X).position)


def emit(**kw):
    print(json.dumps(kw), flush=True)


def noise_floor(args):
    cage = ccjax.refine(ccjax.read_obj(builtin_cage("spot")), args.levels).cage
    s = ccjax.Surface(cage)
    rng = np.random.default_rng(0)
    clean = samples(s, args.points, rng)
    diag = float(np.linalg.norm(np.ptp(clean, axis=0)))
    sigma = 1e-3 * diag
    pts = clean + rng.normal(scale=sigma, size=clean.shape)
    X0 = cage.vertices + rng.normal(scale=2 * sigma, size=cage.vertices.shape)
    runs = []
    for rep in range(args.repeats):
        t0 = time.perf_counter()
        res = fit(s, pts, control_points=X0, regularization=0.0, max_iterations=args.iterations,
                  ftol=1e-6, continuation=None, verbose=args.verbose)  # start near the truth
        wall = time.perf_counter() - t0
        # time to reach the floor (first iteration with RMS of residuals <= 1.05 sigma)
        reach = next((e["time"] for e in res.history if e["rms"] <= 1.05 * sigma), None)
        runs.append(wall)
        emit(part="noise-floor", run=rep, points=args.points, control_points=cage.num_vertices,
             sigma=sigma, rms_over_sigma=res.rms / sigma, wall_s=wall, time_to_floor_s=reach,
             iterations=res.history[-1]["iteration"], message=res.message, timings=res.timings)
    if len(runs) > 1:
        emit(part="noise-floor", compile_s_estimate=runs[0] - runs[1], warm_s=runs[1])


def _spot_problem(M, seed):
    cage = ccjax.read_obj(builtin_cage("spot"))
    s = ccjax.Surface(cage)
    pts = samples(s, M, np.random.default_rng(seed))
    return cage, s, pts


BASIN_JSON = ROOT / "benchmarks" / "fit_basin.json"


def basin(args):
    if args.replot:
        plot_basin(json.loads(BASIN_JSON.read_text()))
        return
    where = _machine()  # the load at the start
    cage, s, pts = _spot_problem(args.points, 0)
    diag = float(np.linalg.norm(np.ptp(pts, axis=0)))
    sizes = [float(x) for x in args.sizes.split(",")]
    table = {m: [] for m in ("lifted", "alternating")}
    # warm up both paths (compilation) once
    for m in table:
        fit(s, pts, control_points=cage.vertices, method=m, regularization=0.0, max_iterations=1)
    for p in sizes:
        for m in table:
            ok, times = 0, []
            for seed in range(args.seeds):
                X0 = cage.vertices + np.random.default_rng(100 + seed).normal(
                    scale=p * diag, size=cage.vertices.shape)
                t0 = time.perf_counter()
                res = fit(s, pts, control_points=X0, method=m, regularization=0.0,
                          max_iterations=args.iterations if m == "lifted" else args.alt_iterations,
                          ftol=1e-12)
                times.append(time.perf_counter() - t0)
                ok += res.rms <= 1e-7 * diag
            rate = ok / args.seeds
            table[m].append((p, rate, float(np.median(times))))
            emit(part="basin", method=m, perturbation=p, success_rate=rate,
                 median_wall_s=float(np.median(times)))
    saved = dict(points=args.points, seeds=args.seeds, iterations=args.iterations,
                 alt_iterations=args.alt_iterations, machine=where,
                 command="python " + " ".join(sys.argv),
                 rows={m: [dict(perturbation=p, success_rate=r, median_wall_s=t) for p, r, t in rows]
                       for m, rows in table.items()})
    BASIN_JSON.write_text(json.dumps(saved, indent=1) + "\n")
    emit(part="basin", saved=str(BASIN_JSON))
    plot_basin(saved)


def _machine():
    sys.path.insert(0, str(ROOT / "benchmarks"))
    from _machine import machine

    return machine()


def plot_basin(saved):
    """fit_basin.png from the saved measurements (``basin --replot`` redraws it)."""
    try:
        import matplotlib
    except ImportError:
        return
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.ticker import FixedLocator, NullLocator

    fig, ax = plt.subplots(1, 2, figsize=(10, 4))
    sizes = sorted({r["perturbation"] for rows in saved["rows"].values() for r in rows})
    for (m, rows), marker in zip(saved["rows"].items(), ("o-", "s--")):
        p = [100 * r["perturbation"] for r in rows]
        ax[0].plot(p, [r["success_rate"] for r in rows], marker, label=m)
        ax[1].plot(p, [r["median_wall_s"] for r in rows], marker, label=m)
    for a in ax:
        a.set_xscale("log")
        a.xaxis.set_major_locator(FixedLocator([100 * p for p in sizes]))
        a.xaxis.set_minor_locator(NullLocator())
        a.set_xticklabels([f"{100 * p:g}" for p in sizes])
        a.set_xlabel("start: cage + N(0, σ²) per coordinate; σ (% of the bbox diagonal)",
                     fontsize=9)
        a.grid(True, alpha=0.3)
        a.legend()
    ax[0].set_ylim(-0.05, 1.05)
    ax[0].set_ylabel(f"success rate (fraction of {saved['seeds']} seeds\nreaching RMS ≤ 1e-7 diagonal)")
    ax[0].set_title("convergence to the exact surface")
    ax[1].set_ylim(0, None)
    ax[1].set_ylabel("median wall-clock time per fit (s, warm)")
    ax[1].set_title(f"time (lifted ≤ {saved['iterations']} iterations, "
                    f"alternating ≤ {saved['alt_iterations']})")
    fig.suptitle(f"Spot cage, {saved['points']:,} noise-free points: basin of convergence")
    fig.text(0.5, 0.01, f"{saved['machine']}; {saved['command']}", ha="center", fontsize=7,
             color="0.35")
    fig.tight_layout(rect=(0, 0.03, 1, 1))
    out = ROOT / "benchmarks" / "fit_basin.png"
    fig.savefig(out, dpi=100)
    emit(part="basin", figure=str(out))


def boundary(args):
    from make_demosthenes_template import notched_open_cube

    v, f = notched_open_cube(4)
    v = v + 0.03 * np.random.default_rng(0).normal(size=v.shape)
    cage = ccjax.refine(ccjax.Cage(v, f), 1).cage
    s = ccjax.Surface(cage)
    rng = np.random.default_rng(1)
    # area-uniform samples, as a scanner gives (the edge model assumes a locally uniform density)
    from ccjax import AreaSampler

    smp = AreaSampler(s).sample(args.points, seed=1)
    clean = np.asarray(s.evaluate(smp.face, smp.u, smp.v, order=0).position)
    diag = float(np.linalg.norm(np.ptp(clean, axis=0)))
    sigma = 1e-3 * diag
    pts = clean + rng.normal(scale=sigma, size=clean.shape)
    X0 = cage.vertices + rng.normal(scale=2 * sigma, size=cage.vertices.shape)
    for model in args.boundary.split(","):
        t0 = time.perf_counter()
        res = fit(s, pts, control_points=X0, regularization=0.0, max_iterations=args.iterations,
                  ftol=1e-7, boundary=model, continuation=None,  # start near the truth
                  verbose=args.verbose)
        _boundary_report(s, res, args, cage, sigma, model, time.perf_counter() - t0)


def _boundary_report(s, res, args, cage, sigma, model, wall):
    # boundary curves: dense samples of every boundary ptex edge, true vs fitted
    from ccjax._mesh.walk import ts_to_uv, walk_tables

    T = walk_tables(s.topology)
    bp, be = np.nonzero(T.boundary)
    t = np.linspace(0, 1, 50)
    P = np.repeat(bp, t.size)
    E = np.repeat(be, t.size)
    tt = np.tile(t, bp.size)
    u, vv = ts_to_uv(E, tt, 0 * tt)
    truth = np.asarray(s.evaluate(P, u, vv, order=0).position)
    fitted = np.asarray(s.evaluate(P, u, vv, order=0, control_points=res.control_points).position)
    dense_t = np.linspace(0, 1, 2000)
    P2 = np.repeat(bp, dense_t.size)
    E2 = np.repeat(be, dense_t.size)
    u2, v2 = ts_to_uv(E2, np.tile(dense_t, bp.size), 0 * P2)
    truth_dense = np.asarray(s.evaluate(P2, u2, v2, order=0).position)
    dist, _ = scipy.spatial.cKDTree(truth_dense).query(fitted)
    emit(part="boundary", boundary=model, points=args.points, control_points=cage.num_vertices,
         sigma=sigma, wall_s=wall, iterations=res.history[-1]["iteration"],
         rms_over_sigma=res.rms / sigma, boundary_max_over_sigma=float(dist.max() / sigma),
         boundary_rms_over_sigma=float(np.sqrt(np.mean(dist ** 2)) / sigma),
         same_parameter_max_over_sigma=float(np.linalg.norm(fitted - truth, axis=1).max() / sigma),
         message=res.message)


def solvers(args):
    cage, s, pts = _spot_problem(args.points, 0)
    diag = float(np.linalg.norm(np.ptp(pts, axis=0)))
    X0 = cage.vertices + np.random.default_rng(5).normal(scale=0.01 * diag,
                                                         size=cage.vertices.shape)
    for solver in ("schur", "optimistix", "optimistix-schur"):
        for rep in range(2):
            t0 = time.perf_counter()
            res = fit(s, pts, control_points=X0, solver=solver, regularization=0.0,
                      max_iterations=args.iterations, continuation=None)
            emit(part="solvers", solver=solver, run=rep, wall_s=time.perf_counter() - t0,
                 rms_over_diag=res.rms / diag, iterations=res.history[-1]["iteration"],
                 message=res.message, last_result=res.solver_results[-1])


SHARED = ROOT.parent / "shared" / "data"
TRUTH_CAGES = {"bob": "keenan_bob/bob_controlmesh.obj", "blub": "keenan_blub/blub_control_mesh.obj",
               "spot": "keenan_spot/spot_control_mesh.obj",
               "penguin": "oded_stein_penguin/penguin_control_mesh.obj"}
TRUTH_JSON = ROOT / "benchmarks" / "fit_truth.json"


def opened(cage, fraction=0.08):
    """The cage with a disk of about ``fraction`` of its faces removed: grown by edge adjacency
    from the face with the lowest centroid (y), lowest first, skipping any face whose removal
    would leave a bow-tie vertex."""
    from ccjax._mesh.topology import analyse

    V = cage.vertices
    faces = [list(f) for f in cage.faces]
    centre_y = np.array([V[f].mean(0)[1] for f in faces])
    by_edge = {}
    for k, f in enumerate(faces):
        for a, b in zip(f, f[1:] + f[:1]):
            by_edge.setdefault(frozenset((a, b)), []).append(k)

    def without(removed):
        keep = [f for k, f in enumerate(faces) if k not in removed]
        used = sorted({i for f in keep for i in f})
        new = {old: i for i, old in enumerate(used)}
        return ccjax.Cage(V[used], [[new[i] for i in f] for f in keep])

    removed, tried = {int(np.argmin(centre_y))}, set()
    target = max(2, round(fraction * len(faces)))
    while len(removed) < target:
        ring = {n for k in removed for a, b in zip(faces[k], faces[k][1:] + faces[k][:1])
                for n in by_edge[frozenset((a, b))]} - removed - tried
        if not ring:
            break
        k = min(ring, key=lambda k: centre_y[k])
        tried.add(k)
        try:
            analyse(without(removed | {k}))
            removed.add(k)
        except ccjax.CageError:
            pass
    return without(removed)


def smooth_field(V, amplitude, rng, waves=6):
    """A smooth random displacement of the points V: ``waves`` random sine waves (one to two
    periods over the bounding-box diagonal, random directions, phases and amplitudes), scaled
    so that the largest move is ``amplitude`` x the diagonal."""
    diag = np.linalg.norm(np.ptp(V, axis=0))
    d = np.zeros_like(V)
    for _ in range(waves):
        k = rng.normal(size=3)
        k *= 2 * np.pi * rng.uniform(1, 2) / (diag * np.linalg.norm(k))
        d += rng.normal(size=3) * np.sin(V @ k + rng.uniform(0, 2 * np.pi))[:, None]
    return d * (amplitude * diag / np.linalg.norm(d, axis=1).max())


def _one_way(src, X_src, dst, X_dst, count, seed):
    """Distances of ``count`` area-uniform samples of (src, X_src) to (dst, X_dst)."""
    from ccjax import AreaSampler

    smp = AreaSampler(src, X_src).sample(count, seed=seed)
    pos = np.asarray(src.evaluate(smp.face, smp.u, smp.v, order=0, control_points=X_src).position)
    return np.asarray(ccjax.project(dst, pos, X_dst).distance)


def truth_case(name, seed, args):
    """One run of the protocol: cage ``name`` ("-open" suffix: opened), seed -> result dict."""
    from ccjax import AreaSampler
    from ccjax._fit.problem import folded_faces

    cage = ccjax.read_obj(SHARED / TRUTH_CAGES[name.removesuffix("-open")], ignore_tags=True)
    if name.endswith("-open"):
        cage = opened(cage)
    s = ccjax.Surface(cage)
    rng = np.random.default_rng(1000 + seed)
    smp = AreaSampler(s).sample(args.points, seed=seed)
    clean = np.asarray(s.evaluate(smp.face, smp.u, smp.v, order=0).position)
    diag = float(np.linalg.norm(np.ptp(clean, axis=0)))
    sigma = args.noise * diag
    pts = clean + rng.normal(scale=sigma, size=clean.shape)
    X0 = cage.vertices + smooth_field(cage.vertices, args.amplitude, rng)
    t0 = time.perf_counter()
    res = fit(s, pts, control_points=X0, verbose=args.verbose,
              **({} if args.method == "lifted" else dict(method=args.method)))
    wall = time.perf_counter() - t0
    fwd = _one_way(s, res.control_points, s, None, 40000, seed + 1) / sigma
    rev = _one_way(s, None, s, res.control_points, 40000, seed + 2) / sigma
    return dict(cage=name, seed=seed, points=args.points, amplitude=args.amplitude,
                method=args.method,
                control_points=cage.num_vertices, ptex_faces=s.num_ptex,
                forward=float(np.sqrt(np.mean(fwd ** 2))), reverse=float(np.sqrt(np.mean(rev ** 2))),
                uncovered=float(np.mean(rev > 3)), forward_max=float(fwd.max()),
                reverse_max=float(rev.max()), forward_p99=float(np.quantile(fwd, 0.99)),
                reverse_p99=float(np.quantile(rev, 0.99)), data_rms=res.rms / sigma,
                noise_estimate=res.noise_estimate / sigma,
                folded_faces=int(folded_faces(s, res.control_points).sum()),
                starting_folded_faces=int(folded_faces(s, X0).sum()),
                wall_s=wall, iterations=res.history[-1]["iteration"], converged=res.converged,
                message=res.message)


def truth_table(saved):
    """The saved rows as a markdown table (``truth --table``), one line per cage and
    amplitude: the seeds recovered (``recovered``) and the worst over the seeds of every
    score."""
    groups = {}
    for r in saved["rows"]:
        if r.get("method", "lifted") == "lifted":
            groups.setdefault((r["amplitude"], r["cage"]), []).append(r)
    lines = ["| cage | start | recovered | forward (sigma) | reverse (sigma) | uncovered | "
             "forward / reverse max (sigma) | iterations | wall time (s) | stop |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for (amp, cage), rows in sorted(groups.items()):
        worst = lambda k: max(r[k] for r in rows)  # noqa: E731
        stops = "converged" if all(r["converged"] for r in rows) else (
            f"{sum(not r['converged'] for r in rows)} capped")
        lines.append(
            f"| {cage} | {100 * amp:g} % | {sum(map(recovered, rows))} / {len(rows)} | "
            f"{worst('forward'):.2f} | "
            f"{worst('reverse'):.2f} | {100 * worst('uncovered'):.2f} % | "
            f"{worst('forward_max'):.1f} / {worst('reverse_max'):.1f} | "
            f"{min(r['iterations'] for r in rows)}-{worst('iterations')} | "
            f"{min(r['wall_s'] for r in rows):.0f}-{worst('wall_s'):.0f} | {stops} |")
    return "\n".join(lines)


def _key(row):
    return row["cage"], row["seed"], row["amplitude"], row.get("method", "lifted")


def recovered(row):
    """A truth fit's success: forward and reverse <= 0.5 sigma, uncovered <= 0.2 %."""
    return row["forward"] <= 0.5 and row["reverse"] <= 0.5 and row["uncovered"] <= 0.002


def plot_truth(saved):
    """fit_truth_basin.png: the share of seeds recovered vs the start's amplitude, per cage
    and method, from fit_truth.json (``truth --plot``)."""
    try:
        import matplotlib
    except ImportError:
        return
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    groups = {}
    for r in saved["rows"]:
        groups.setdefault((r["cage"], r.get("method", "lifted")), {}).setdefault(
            r["amplitude"], []).append(r)
    fig, ax = plt.subplots(1, 2, figsize=(11, 4.2))
    colours = {}
    for (cage, method), by_amp in sorted(groups.items()):
        amps = sorted(by_amp)
        if len(amps) < 2 and method == "lifted":
            continue  # the 3 % table's other cages: no curve
        colour = colours.setdefault(cage, f"C{len(colours)}")
        style = dict(color=colour, marker="o" if method == "lifted" else "s",
                     ls="-" if method == "lifted" else "--")
        rate = [np.mean([recovered(r) for r in by_amp[a]]) for a in amps]
        worst = [max(max(r["forward"], r["reverse"]) for r in by_amp[a]) for a in amps]
        label = f"{cage}, {method} ({', '.join(str(len(by_amp[a])) for a in amps)} seeds)"
        ax[0].plot([100 * a for a in amps], rate, label=label, **style)
        ax[1].semilogy([100 * a for a in amps], worst, label=label, **style)
    ax[0].set_ylim(-0.05, 1.05)
    ax[0].set_ylabel("share of seeds recovered\n(forward, reverse <= 0.5 sigma, uncovered <= 0.2 %)")
    ax[1].axhline(0.5, color="0.5", lw=0.8, ls=":")
    ax[1].set_ylabel("worst seed: max(forward, reverse) RMS (sigma)")
    for a in ax:
        a.set_xlabel("start: truth + smooth field; largest move (% of the diagonal)")
        a.grid(True, alpha=0.3)
        a.legend(fontsize=7)
    fig.suptitle("Known-truth fits (20,000 noisy points, sigma = 0.2 % of the diagonal): "
                 "basin of the smooth start", fontsize=10)
    fig.tight_layout()
    out = ROOT / "benchmarks" / "fit_truth_basin.png"
    fig.savefig(out, dpi=100)
    emit(part="truth", figure=str(out))


def truth(args):
    """Runs the protocol for every cage and seed; the rows are merged into fit_truth.json
    (a row replaces the saved one of the same cage, seed and amplitude), each with the
    machine and command it ran with."""
    if args.table:
        print(truth_table(json.loads(TRUTH_JSON.read_text())))
        return
    if args.plot:
        plot_truth(json.loads(TRUTH_JSON.read_text()))
        return
    where, command = _machine(), "python " + " ".join(sys.argv)
    saved = json.loads(TRUTH_JSON.read_text()) if TRUTH_JSON.exists() else dict(rows=[])
    for name in args.cages.split(","):
        for seed in range(args.seeds):
            row = dict(truth_case(name, seed, args), machine=where, command=command)
            emit(part="truth", **row)
            saved["rows"] = [r for r in saved["rows"] if _key(r) != _key(row)] + [row]
            TRUTH_JSON.write_text(json.dumps(saved, indent=1) + "\n")
            # every case compiles its own kernels: drop them (a process that compiles
            # without end runs out of memory mappings, vm.max_map_count)
            jax.clear_caches()
    emit(part="truth", saved=str(TRUTH_JSON))


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("part", choices=("noise-floor", "basin", "boundary", "solvers", "truth"))
    ap.add_argument("--points", type=int, default=None)
    ap.add_argument("--levels", type=int, default=2)
    ap.add_argument("--iterations", type=int, default=60)
    ap.add_argument("--alt-iterations", type=int, default=60)
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument("--seeds", type=int, default=4)
    ap.add_argument("--sizes", default="0.005,0.01,0.02,0.05,0.1")
    ap.add_argument("--boundary", default="cover,edge",
                    help="boundary models to compare (boundary part)")
    ap.add_argument("--cages", default="bob,bob-open,blub,blub-open,penguin,spot,spot-open",
                    help="truth: the cages (names of TRUTH_CAGES, '-open' for opened)")
    ap.add_argument("--noise", type=float, default=2e-3,
                    help="truth: noise sigma as a fraction of the bounding-box diagonal")
    ap.add_argument("--amplitude", type=float, default=0.03,
                    help="truth: largest move of the smooth start field (fraction of the diagonal)")
    ap.add_argument("--method", default="lifted", choices=("lifted", "alternating"),
                    help="truth: the fitting method (the alternating baseline for the basin)")
    ap.add_argument("--plot", action="store_true",
                    help="truth: draw fit_truth_basin.png from fit_truth.json without fitting")
    ap.add_argument("--verbose", action="store_true")
    ap.add_argument("--table", action="store_true",
                    help="truth: print the markdown table of fit_truth.json without fitting")
    ap.add_argument("--replot", action="store_true",
                    help="basin: redraw fit_basin.png from fit_basin.json without fitting")
    args = ap.parse_args()
    default_points = {"noise-floor": 100000, "basin": 2000, "boundary": 100000, "solvers": 2000,
                      "truth": 20000}
    if args.part == "truth" and "--seeds" not in sys.argv:
        args.seeds = 2
    if args.points is None:
        args.points = default_points[args.part]
    {"noise-floor": noise_floor, "basin": basin, "boundary": boundary, "solvers": solvers,
     "truth": truth}[args.part](args)


if __name__ == "__main__":
    main()
