"""``ccjax fit``: fit a cage to a point cloud or triangle mesh (the main job).

    ccjax fit CAGE.obj POINTS -o FITTED.obj [--overwrite] [options]
    ccjax fit                                  # the built-in Demosthenes demo

POINTS (read by ``ccjax._io.read_points``, as ``ccjax project`` reads them): .npy ((M, 3)
float array), .xyz / .txt / .csv (whitespace or comma columns, first three used), .ply
(header checked against the data), or a mesh trimesh loads (.obj, .stl, .off, .glb): a
point cloud is used as is, a triangle mesh's surface is sampled (``--samples``). Beside
FITTED.obj it writes, named after its stem: STEM_limit.ply (the fitted limit surface
tessellated, coloured by distance), STEM_report.json, STEM_convergence.png and
STEM_distance.png.

The report (STEM_report.json) holds:

* ``ccjax_version``, ``command`` (the argument list);
* ``inputs``: cage (path), points (path), points_kind ("point cloud" or
  "triangle mesh, N samples"), num_points (used), num_points_input, cage_vertices,
  cage_faces, ptex_faces, boundary_loops, bbox_diagonal (of the points);
* ``options``: the fit options (method, solver, regularization, max_iterations, ...) and
  seed, max_points;
* ``iterations``: one entry per iteration: iteration, rms and max (distance of the points to
  their correspondences, input units), cost (normalised objective), time (s since the start
  of the fit, compilation included), accepted, and solver-specific fields (lambda,
  cg_iterations, solver_result);
* ``final``: rms, max, mean, median, p95 of the distance of every point to the fitted limit
  surface (closest point), rms_over_bbox_diagonal, converged, message, iterations;
* ``solver_results``: the result of every outer iteration / optimistix short solve;
* ``timings``: initial_projection, solve, final_projection, total (s);
* ``outputs``: the paths written.
"""


import argparse
import json
import sys
import time
from pathlib import Path

from ._files import check_outputs, write_atomic

#: Peak memory per grid point of STEM_limit.ply (evaluation and PLY export; measured about
#: 470 bytes on spot).
_BYTES_PER_GRID_POINT = 1024


class FitInputError(ValueError):
    """A bad input for ``ccjax fit``: printed as one line, exit code 2 (``ccjax._cli.main``)."""


def add_fit_parser(subparsers, cage_help="polygon OBJ file, or builtin:NAME"):
    """Add the ``fit`` sub-command to an argparse ``subparsers`` object."""
    p = subparsers.add_parser(
        "fit", help="fit a cage to a point cloud / triangle mesh (no arguments: built-in demo)",
        description="Fit the control points of CAGE so that its exact Catmull-Clark limit "
                    "surface fits POINTS. With no arguments, runs the built-in demo (the "
                    "Demosthenes scan, CC BY 4.0 ryanfb / odedstein-meshes) into a fresh "
                    "directory ./ccjax_fit_demo_YYYYmmdd-HHMMSS/.")
    p.add_argument("cage", nargs="?", help="the starting control points: " + cage_help)
    p.add_argument("points", nargs="?", help="point cloud (.npy, .xyz, .ply, ...) or triangle "
                   "mesh (sampled), or builtin:demosthenes")
    p.add_argument("-o", "--output", help="fitted cage OBJ (other outputs go beside it)")
    p.add_argument("--overwrite", action="store_true", help="replace existing outputs")
    p.add_argument("--method", choices=("lifted", "alternating"), default="lifted",
                   help="lifted (control points and correspondences together, default) or the "
                        "alternating closest-point baseline")
    p.add_argument("--solver", choices=("schur", "optimistix", "optimistix-schur"),
                   default="schur",
                   help="lifted solver: schur (own Levenberg-Marquardt with the per-point "
                        "blocks eliminated, default), optimistix (LevenbergMarquardt + LSMR) or "
                        "optimistix-schur (LevenbergMarquardt + our Schur-complement lineax "
                        "solver)")
    p.add_argument("--boundary", choices=("auto", "edge", "cover"), default="auto",
                   help="open cages: edge (the fitted boundary follows the edge of the data, "
                        "estimated from the points near it) or cover (the surface only has to "
                        "cover the points); auto (default): edge for the schur solver")
    p.add_argument("--continuation", default=None, metavar="auto|off|W",
                   help="graduated regularisation: start at weight W and lower it 10x whenever "
                        "progress stalls (irons out folds of the fit); auto: when the start "
                        "is folded (default; the demo uses 1e-2)")
    p.add_argument("--regularization", type=float, default=None,
                   help="weight of the cage-Laplacian smoothness term (default 1e-3 for the "
                        "demo, 1e-4 otherwise; 0 for exact data)")
    p.add_argument("--iterations", type=int, default=None,
                   help="maximum number of iterations (default 40; the demo 60)")
    p.add_argument("--samples", type=int, default=20000,
                   help="points sampled on a triangle mesh's surface (default 20000)")
    p.add_argument("--seed", type=int, default=0, help="random seed for sampling")
    p.add_argument("--tessellation", type=int, default=8,
                   help="grid points per side of every ptex face in STEM_limit.ply")
    p.add_argument("--no-plots", action="store_true", help="skip the PNG figures")
    p.add_argument("--quiet", action="store_true", help="no progress lines")
    p.add_argument("--ignore-tags", action="store_true",
                   help="skip OpenSubdiv 't' tag lines in the cage instead of refusing")
    # hidden: for tests and quick runs
    p.add_argument("--max-points", type=int, default=None, help=argparse.SUPPRESS)
    p.set_defaults(func=cmd_fit)
    return p


# ----------------------------------------------------------------------------- inputs
def load_points(path, samples=20000, seed=0):
    """(M, 3) float64 points and a description: ``ccjax._io.read_points`` (a triangle mesh's
    surface is sampled; ``builtin:NAME`` too). A bad file raises its PointFileError (a
    ValueError naming the file)."""
    from ._cli import resolve_points
    from ._io import read_points

    path = resolve_points(path)
    if samples <= 0:
        raise FitInputError("--samples must be positive")
    return read_points(path, samples=samples, seed=seed)


def _outputs(fitted: Path, plots: bool = True):
    """{name: path} of every file ``ccjax fit -o FITTED`` writes."""
    stem = fitted.with_suffix("")
    out = {"cage": fitted, "limit_surface": Path(f"{stem}_limit.ply"),
           "report": Path(f"{stem}_report.json")}
    if plots:
        out.update(convergence_plot=Path(f"{stem}_convergence.png"),
                   distance_plot=Path(f"{stem}_distance.png"))
    return out


def _fresh_demo_dir():
    base = Path.cwd() / time.strftime("ccjax_fit_demo_%Y%m%d-%H%M%S")
    d, k = base, 1
    while d.exists():
        d = Path(f"{base}-{k}")
        k += 1
    d.mkdir(parents=True)
    return d


# ----------------------------------------------------------------------------- outputs
def tessellate(surface, X, n):
    """(vertices, triangles, ptex face of every vertex) of an n x n grid per ptex face."""
    import numpy as np

    from ._project import _positions

    P = surface.num_ptex
    g = np.linspace(0.0, 1.0, n)
    uu, vv = np.meshgrid(g, g, indexing="ij")
    face = np.repeat(np.arange(P), n * n)
    pos = _positions(surface, X, face, np.tile(uu.reshape(-1), P), np.tile(vv.reshape(-1), P))
    i, j = np.meshgrid(np.arange(n - 1), np.arange(n - 1), indexing="ij")
    a = (i * n + j).reshape(-1)
    b, c, d = a + n, a + n + 1, a + 1
    local = np.concatenate([np.stack([a, b, c], 1), np.stack([a, c, d], 1)])
    tris = (local[None] + (np.arange(P) * n * n)[:, None, None]).reshape(-1, 3)
    return pos, tris, face


def _face_distance(surface, result):
    """RMS distance of the data points per ptex face (NaN where a face has no points)."""
    import numpy as np

    P = surface.num_ptex
    s = np.bincount(result.face, weights=result.distance ** 2, minlength=P)
    c = np.bincount(result.face, minlength=P)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.sqrt(s / c)


def _colours(values, vmax):
    import numpy as np

    try:
        from matplotlib import colormaps

        cmap = colormaps["viridis"]
        rgba = cmap(np.clip(np.nan_to_num(values / vmax, nan=0.0), 0, 1))
    except ImportError:
        t = np.clip(np.nan_to_num(values / vmax, nan=0.0), 0, 1)
        rgba = np.stack([t, 0.3 + 0 * t, 1 - t, 1 + 0 * t], 1)
    rgba[np.isnan(values)] = (0.6, 0.6, 0.6, 1.0)
    return (rgba * 255).astype(np.uint8)


def _write_ply(path, pos, tris, colours, overwrite):
    import trimesh

    mesh = trimesh.Trimesh(vertices=pos, faces=tris, vertex_colors=colours, process=False)
    write_atomic(path, mesh.export(file_type="ply"), overwrite)


def _plots(paths, result, pos, tris, tri_face, face_rms, bbox_diag, overwrite, title):
    import numpy as np

    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
        from mpl_toolkits.mplot3d.art3d import Poly3DCollection
    except ImportError:
        print("ccjax fit: matplotlib is not installed (pip install matplotlib); "
              "skipping the PNG figures", file=sys.stderr)
        return []
    written = []
    h = result.history
    it = [e["iteration"] for e in h]
    rms = [e["rms"] for e in h]
    tt = [e["time"] for e in h]
    fig, ax = plt.subplots(1, 2, figsize=(10, 4))
    ax[0].semilogy(it, rms, "o-")
    ax[0].set_xlabel("iteration")
    ax[0].set_ylabel("RMS distance")
    ax[1].semilogy(tt, rms, "o-")
    ax[1].set_xlabel("time since start (s, compilation included)")
    ax[1].set_ylabel("RMS distance")
    for a in ax:
        a.grid(True, which="both", alpha=0.3)
    fig.suptitle(f"{title}: {result.method}/{result.solver}, final RMS {result.rms:.3g}")
    fig.tight_layout()
    written.append(_save_figure(plt, fig, paths["convergence_plot"], overwrite))

    fig = plt.figure(figsize=(12, 6.5))
    tri_val = face_rms[tri_face]
    vmax = np.nanpercentile(face_rms, 98) if np.isfinite(face_rms).any() else 1.0
    vmax = vmax if vmax > 0 else 1.0
    for k, (elev, azim) in enumerate(((10, -60), (10, 120))):
        ax = fig.add_subplot(1, 2, k + 1, projection="3d")
        coll = Poly3DCollection(pos[tris], linewidths=0)
        vals = tri_val
        cm = plt.get_cmap("viridis")
        colours = cm(np.clip(np.nan_to_num(vals / vmax, nan=0), 0, 1))
        colours[np.isnan(vals)] = (0.6, 0.6, 0.6, 1)
        coll.set_facecolor(colours)
        ax.add_collection3d(coll)
        lo, hi = pos.min(0), pos.max(0)
        c, r = (lo + hi) / 2, (hi - lo).max() / 2
        ax.set_xlim(c[0] - r, c[0] + r)
        ax.set_ylim(c[1] - r, c[1] + r)
        ax.set_zlim(c[2] - r, c[2] + r)
        ax.view_init(elev=elev, azim=azim, vertical_axis="y")
        ax.set_box_aspect((1, 1, 1), zoom=1.6)
        ax.set_axis_off()
    fig.subplots_adjust(left=0.0, right=0.86, bottom=0.0, top=0.92, wspace=0.0)
    sm = plt.cm.ScalarMappable(cmap="viridis", norm=plt.Normalize(0, vmax))
    fig.colorbar(sm, ax=fig.axes, shrink=0.7, label="RMS distance of the data per ptex face")
    fig.suptitle(f"{title}: fitted limit surface coloured by distance to the data "
                 f"(bbox diagonal {bbox_diag:.3g})")
    written.append(_save_figure(plt, fig, paths["distance_plot"], overwrite))
    return written


def _save_figure(plt, fig, path, overwrite):
    """Write ``fig`` to ``path`` as a PNG atomically (refusing an existing file), close it."""
    try:
        write_atomic(path, lambda fh: fig.savefig(fh, format="png", dpi=110), overwrite)
    finally:
        plt.close(fig)
    return str(path)


# ----------------------------------------------------------------------------- the command
def cmd_fit(args) -> int:
    """Run ``ccjax fit``; a bad input raises (FitInputError, CageError, OSError...), which
    ``ccjax._cli.main`` prints as one line with exit code 2."""
    import jax

    jax.config.update("jax_enable_x64", True)  # the CLI works in float64 (the library never flips it)
    import numpy as np

    import ccjax

    from . import _cli
    from ._checks import check_memory
    from ._fitting import fit

    t_total = time.perf_counter()
    demo = args.cage is None and args.points is None
    if (args.cage is None) != (args.points is None):
        raise FitInputError("give both CAGE and POINTS (or neither, for the built-in demo)")
    if args.iterations is not None and args.iterations < 0:
        raise FitInputError("--iterations must be >= 0")
    if args.max_points is not None and args.max_points <= 0:
        raise FitInputError("--max-points must be positive")
    if args.tessellation < 2:
        raise FitInputError("--tessellation must be at least 2")
    cage_arg = "builtin:demosthenes" if demo else args.cage
    cage_path = _cli.resolve_cage(cage_arg)
    # the demo's inputs are the built-ins (ccjax._cli.BUILTIN_CAGES / BUILTIN_POINTS)
    points_path = _cli.resolve_points("builtin:demosthenes" if demo else args.points)
    if demo and args.output is None:
        out_dir = None  # created after the inputs are read
        fitted = None
    else:
        if args.output is None:
            raise FitInputError("-o/--output FITTED.obj is required")
        fitted = Path(args.output)
        if fitted.suffix.lower() != ".obj":
            raise FitInputError(f"{fitted}: the fitted cage is written as OBJ; name it *.obj")
    if fitted is not None:  # every output, before any work
        check_outputs(_outputs(fitted, plots=not args.no_plots).values(), args.overwrite)

    if not Path(cage_path).exists():
        raise FitInputError(f"{cage_path}: no such file")
    cage = _cli.read_cage(cage_arg, args)
    surface = _cli.surface_of(cage)  # validates (CageError names the file and offending ids)
    n = args.tessellation
    check_memory(surface.num_ptex * n * n, _BYTES_PER_GRID_POINT,
                 f"grid points in the limit-surface PLY (--tessellation {n}: {n} x {n} on each "
                 f"of {surface.num_ptex} ptex faces)", hint="lower --tessellation")
    samples = args.samples
    points, kind = load_points(points_path, samples=samples, seed=args.seed)
    n_input = points.shape[0]
    if args.max_points is not None and n_input > args.max_points:
        rng = np.random.default_rng(args.seed)
        points = points[np.sort(rng.choice(n_input, args.max_points, replace=False))]
    reg = args.regularization
    if reg is None:
        reg = 1e-3 if demo else 1e-4
    iters = (60 if demo else 40) if args.iterations is None else args.iterations
    cont = args.continuation
    if cont is None:
        # the demo's template is coarse and its fit folds over without graduated
        # regularisation (measured: 17 % of the ptex faces folded, RMS 0.37 % of the diagonal,
        # against 0.26 % with continuation from 1e-2)
        cont = 1e-2 if demo else "auto"
    elif cont == "auto":
        pass
    elif cont == "off":
        cont = None
    else:
        try:
            cont = float(cont)
        except ValueError:
            raise FitInputError(f"--continuation: expected auto, off or a number, got {cont!r}")
    if fitted is None:
        out_dir = _fresh_demo_dir()
        fitted = out_dir / "demosthenes_fitted.obj"
    paths = _outputs(fitted, plots=not args.no_plots)
    bbox = float(np.linalg.norm(points.max(0) - points.min(0)))
    if not args.quiet:
        print(f"ccjax fit: {cage!r} ({surface.topology.summary()})")
        print(f"ccjax fit: {points.shape[0]} points ({kind}) from {points_path}, "
              f"bbox diagonal {bbox:.4g}")
        print(f"ccjax fit: method {args.method}, solver {args.solver}, regularization {reg:g}, "
              f"boundary {args.boundary}, continuation {'off' if cont is None else cont}, "
              f"at most {iters} iterations (the first ones include JAX compilation)")
    _cli.compiling(args, "the fit")

    def progress(e):
        if not args.quiet:
            print(f"  iteration {e['iteration']:3d}   RMS {e['rms']:.5g}   max {e['max']:.5g}   "
                  f"time {e['time']:7.2f} s", flush=True)

    result = fit(surface, points, method=args.method, solver=args.solver, regularization=reg,
                 max_iterations=iters, boundary=args.boundary, continuation=cont,
                 callback=progress)
    X = result.control_points
    d = result.distance
    final = dict(rms=result.rms, max=result.max_distance, mean=float(d.mean()),
                 median=float(np.median(d)), p95=float(np.percentile(d, 95)),
                 rms_over_bbox_diagonal=result.rms / bbox if bbox > 0 else None,
                 converged=result.converged, message=result.message,
                 iterations=result.history[-1]["iteration"] if result.history else 0)
    # outputs
    ccjax.write_obj(paths["cage"], result.cage, overwrite=args.overwrite,
                    comment=f"ccjax fit: {cage_path} fitted to {points_path} "
                            f"(RMS {result.rms:.6g}, max {result.max_distance:.6g})")
    written = {"cage": str(paths["cage"])}
    face_rms = _face_distance(surface, result)
    pos, tris, vface = tessellate(surface, jax.numpy.asarray(X), args.tessellation)
    vmax = np.nanpercentile(face_rms, 98) if np.isfinite(face_rms).any() else 1.0
    _write_ply(paths["limit_surface"], pos, tris, _colours(face_rms[vface], vmax or 1.0),
               args.overwrite)
    written["limit_surface"] = str(paths["limit_surface"])
    if not args.no_plots:
        ppos, ptris, pface = tessellate(surface, jax.numpy.asarray(X), 4)
        shown = _plots(paths, result, ppos, ptris, pface[ptris[:, 0]], face_rms, bbox,
                       args.overwrite,
                       Path(points_path).stem)
        for p in shown:
            written["convergence_plot" if p.endswith("_convergence.png") else "distance_plot"] = p
    timings = dict(result.timings)
    timings["total"] = time.perf_counter() - t_total
    report = {
        "ccjax_version": ccjax.__version__,
        "command": ["ccjax", "fit"] + list(getattr(args, "argv", []) or []),
        "inputs": dict(cage=cage_path, points=points_path, points_kind=kind,
                       num_points=int(points.shape[0]), num_points_input=int(n_input),
                       cage_vertices=cage.num_vertices, cage_faces=cage.num_faces,
                       ptex_faces=surface.num_ptex,
                       boundary_loops=len(surface.topology.boundary_loops), bbox_diagonal=bbox),
        "options": dict(result.options, seed=args.seed, max_points=args.max_points,
                        samples=samples if kind != "point cloud" else None),
        "iterations": [_jsonable(e) for e in result.history],
        "final": final,
        "solver_results": list(result.solver_results),
        "timings": timings,
        "outputs": dict(written, report=str(paths["report"])),
    }
    write_atomic(paths["report"], json.dumps(report, indent=2) + "\n", args.overwrite)
    if not args.quiet:
        print(f"ccjax fit: final RMS {result.rms:.5g}, max {result.max_distance:.5g} "
              f"({final['rms_over_bbox_diagonal']:.3g} of the bbox diagonal); {result.message}")
        print(f"ccjax fit: wrote {', '.join(str(p) for p in report['outputs'].values())}")
        print(f"ccjax fit: total {timings['total']:.1f} s")
    return 0


def _jsonable(e):
    out = {}
    for k, v in e.items():
        if hasattr(v, "item"):
            v = v.item()
        out[k] = v
    return out
