"""``ccjax fit``: fit a cage to a point cloud or triangle mesh (the main job).

    ccjax fit CAGE.obj POINTS -o FITTED.obj [--overwrite] [options]
    ccjax fit                                  # the built-in Demosthenes demo

POINTS (read by ``ccjax._mesh.points.read_points``, as ``ccjax project`` reads them): .npy ((M, 3)
float array), .xyz / .txt / .csv (whitespace or comma columns, first three used), .ply
(header checked against the data), or a mesh trimesh loads (.obj, .stl, .off, .glb): a
point cloud is used as is, a triangle mesh's surface is sampled (``--samples``) or its
vertices are taken (``--vertices``). Beside FITTED.obj it writes, named after its stem:

* STEM_limit.ply: the fitted limit surface, ``ccjax.tessellate`` (welded: shared vertices,
  watertight for a closed cage; ``--tessellation`` segments per cage edge), binary, float64
  positions, normals, texture coordinates s t when the cage has UVs, vertex colours of the
  distance to the data (viridis, 0 .. 98th percentile) and the per-vertex properties
  ptex_face ptex_u ptex_v, distance_to_data (to the nearest data point: surface to data)
  and data_rms_of_face (RMS distance of the data points on the vertex's ptex face: data to
  surface; NaN where the face has none);
* STEM_report.json, STEM_convergence.png and STEM_distance.png (both directions).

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
  cg_iterations, step: the largest control-point move of the step in input units, grad: the
  gradient norm at the iteration's start, per sqrt(point), in bbox-diagonal units (lifted
  Schur), far_samples and surface_to_data_max (the coverage term's samples beyond reach
  of the data, and the largest distance of a sample to its nearest data point, input
  units; lifted Schur), solver_result);
* ``final``: rms, max, mean, median, p95, p99 of the distance of every point to the fitted
  limit surface (closest point), rms_over_bbox_diagonal, noise_estimate (1.4826 x the median
  distance: ``FitResult.noise_estimate``), converged, message, iterations,
  folded_ptex_faces (the ptex faces, holes excluded, where the fitted limit surface folds
  over: the normals of a 4 x 4 grid of samples of the face reverse between grid neighbours;
  the command warns about them and outlines them in red on STEM_distance.png), and
  surface_to_data: rms, max, p95, p99 of the distance of the STEM_limit.ply vertices to their
  nearest data point, ptex_faces_without_data, and far_vertices / far_ptex_faces: the
  vertices farther than far_threshold (the larger of 1 % of the bbox diagonal and 3 median
  point spacings) from every point, and their ptex faces (the command warns about them);
* ``solver_results``: the result of every outer iteration / optimistix short solve;
* ``timings``: initial_projection, solve, final_projection, total (s);
* ``outputs``: the paths written.
"""


import argparse
import json
import sys
import time
import warnings
from pathlib import Path

from .._mesh.files import check_outputs, write_atomic

#: Peak memory per grid point of STEM_limit.ply (evaluation and PLY export; measured about
#: 470 bytes on spot).
_BYTES_PER_GRID_POINT = 1024


class FitInputError(ValueError):
    """A bad input for ``ccjax fit``: printed as one line, exit code 2
    (``ccjax._cli.entry.main``)."""


def add_fit_parser(subparsers, cage_help="polygon OBJ or USD (.usd, .usda, .usdc) file, or "
                                         "builtin:NAME"):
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
    p.add_argument("-o", "--output", help="fitted cage, .obj or .usd/.usda/.usdc (other outputs go beside it)")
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
                        "progress stalls, re-projecting the points globally every 5 iterations "
                        "(irons out folds and twists of a displaced start); auto: from 1 "
                        "(default; the demo uses 1e-2); off: a start already near the data")
    p.add_argument("--coverage", type=float, default=None, metavar="W",
                   help="weight of the surface-to-data term (default 1; 0: off): parts of the "
                        "fitted surface farther than a few point spacings from the data are "
                        "pulled back to it along their normal (schur solver)")
    p.add_argument("--regularization", type=float, default=None,
                   help="weight of the cage-Laplacian smoothness term (default 1e-3 for the "
                        "demo, 1e-4 otherwise; 0 for exact data)")
    p.add_argument("--iterations", type=int, default=None,
                   help="at most this many iterations (default 200, a safety net: the fit stops "
                        "when the objective falls by less than 0.1 %% per step)")
    p.add_argument("--samples", type=int, default=20000,
                   help="points sampled on a triangle mesh's surface (default 20000)")
    p.add_argument("--seed", type=int, default=0, help="random seed for sampling")
    p.add_argument("--tessellation", type=int, default=8,
                   help="segments per cage edge of STEM_limit.ply (default 8; even for cages "
                        "with n-gons)")
    p.add_argument("--vertices", action="store_true",
                   help="use a triangle mesh's vertices as the points instead of sampling its "
                        "surface")
    p.add_argument("--no-plots", action="store_true", help="skip the PNG figures")
    p.add_argument("--quiet", action="store_true", help="no progress lines")
    p.add_argument("--ignore-tags", action="store_true",
                   help="skip OpenSubdiv 't' tag lines in the cage instead of refusing")
    # hidden: for tests and quick runs
    p.add_argument("--max-points", type=int, default=None, help=argparse.SUPPRESS)
    p.set_defaults(func=cmd_fit)
    return p


# ----------------------------------------------------------------------------- inputs
def load_points(path, samples=20000, seed=0, vertices=False):
    """(M, 3) float64 points and a description: ``ccjax._mesh.points.read_points`` (a triangle
    mesh's surface is sampled, or its vertices taken; ``builtin:NAME`` too). A bad file raises its
    PointFileError (a ValueError naming the file)."""
    from .._mesh.builtin import resolve_points
    from .._mesh.points import read_points

    path = resolve_points(path)
    if samples <= 0:
        raise FitInputError("--samples must be positive")
    return read_points(path, samples=None if vertices else samples, seed=seed)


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
def _face_distance(surface, result):
    """RMS distance of the data points per ptex face (NaN where a face has no points)."""
    import numpy as np

    P = surface.num_ptex
    s = np.bincount(result.face, weights=result.distance ** 2, minlength=P)
    c = np.bincount(result.face, minlength=P)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.sqrt(s / c)


def _nearby_rms(vertices, feet, distance, radius):
    """(N,) RMS of ``distance`` over the data points whose closest surface point (``feet``)
    lies within ``radius`` of each of ``vertices``; NaN where none does."""
    import numpy as np
    from scipy.spatial import cKDTree

    pairs = cKDTree(np.asarray(vertices)).sparse_distance_matrix(
        cKDTree(np.asarray(feet)), radius, output_type="ndarray")
    n = len(vertices)
    s = np.bincount(pairs["i"], weights=np.asarray(distance)[pairs["j"]] ** 2, minlength=n)
    c = np.bincount(pairs["i"], minlength=n)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.sqrt(s / c)


def _data_feet(surface, X, result):
    """(positions, spacing, distances): the data points' closest points on the fitted
    surface (their final correspondences), the median distance between neighbouring ones and
    the points' distances to them; what ``_limit_mesh`` shades the data-to-surface side
    with (computed once for both tessellations)."""
    import numpy as np
    from scipy.spatial import cKDTree

    feet = np.asarray(surface.evaluate(result.face, result.u, result.v, order=0,
                                       control_points=X).position)
    spacing = float(np.median(cKDTree(feet).query(feet, k=2)[0][:, 1])) if len(feet) > 1 else 0.0
    return feet, spacing, np.asarray(result.distance)


def _limit_mesh(surface, X, rate, points, feet, face_rms):
    """The fitted limit surface tessellated (``ccjax.tessellate``, welded) with per-vertex
    'distance_to_data' (to the nearest data point: the surface-to-data side),
    'data_distance_nearby' (the data-to-surface side, smooth: the RMS distance of the data
    points whose closest surface point lies within the shading radius of the vertex, NaN
    where none does) and 'data_rms_of_face' (the data-to-surface RMS of the vertex's ptex
    face, NaN without data). ``feet``: ``_data_feet``. The shading radius
    (``mesh.metadata["data_shading_radius"]``) is the larger of the mesh's median edge
    length and twice the feet's median spacing."""
    import numpy as np
    from scipy.spatial import cKDTree

    from .._apps.tessellate import tessellate

    mesh = tessellate(surface, rate, control_points=X)
    verts = np.asarray(mesh.vertices)
    d, _ = cKDTree(points).query(verts)
    mesh.vertex_attributes["distance_to_data"] = d
    mesh.vertex_attributes["data_rms_of_face"] = face_rms[mesh.vertex_attributes["ptex_face"]]
    pos, spacing, distance = feet
    edges = np.linalg.norm(verts[mesh.edges_unique[:, 0]] - verts[mesh.edges_unique[:, 1]], axis=1)
    radius = max(float(np.median(edges)), 2 * spacing)
    mesh.vertex_attributes["data_distance_nearby"] = _nearby_rms(verts, pos, distance, radius)
    mesh.metadata["data_shading_radius"] = radius
    return mesh


def _far_from_data(mesh, points, bbox):
    """The limit mesh's vertices far from the data: farther than the larger of 1 % of the
    bounding-box diagonal and 3 median point spacings (below that, the nearest-point
    distance of a surface through the data is sampling, not misfit) from every point."""
    import numpy as np
    from scipy.spatial import cKDTree

    pts = np.asarray(points)
    spacing = (float(np.median(cKDTree(pts).query(pts, k=2)[0][:, 1]))
               if len(pts) > 1 else 0.0)
    threshold = max(0.01 * bbox, 3 * spacing)
    far = np.asarray(mesh.vertex_attributes["distance_to_data"]) > threshold
    faces = np.unique(np.asarray(mesh.vertex_attributes["ptex_face"])[far])
    return dict(far_threshold=threshold, far_vertices=int(far.sum()),
                far_ptex_faces=[int(f) for f in faces])


def _colours(values, vmax):
    """(N, 4) uint8 viridis colours of ``values`` / ``vmax`` (clipped to [0, 1])."""
    import numpy as np

    t = np.clip(np.nan_to_num(np.asarray(values) / vmax, nan=0.0), 0, 1)
    try:
        from matplotlib import colormaps

        rgba = colormaps["viridis"](t)
    except ImportError:
        rgba = np.stack([t, 0.3 + 0 * t, 1 - t, 1 + 0 * t], 1)
    return np.round(rgba * 255).astype(np.uint8)


def _plots(paths, result, mesh, face_rms, bbox_diag, overwrite, title, folded=()):
    """STEM_convergence.png and STEM_distance.png (``mesh``: ``_limit_mesh`` at a low rate;
    ``folded``: the ptex faces where the surface folds over, outlined in red on the
    surface-to-data views)."""
    import numpy as np

    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
        from matplotlib.patches import Patch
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
    ax[0].set_ylabel("RMS distance (data units)")
    ax[1].semilogy(tt, rms, "o-")
    ax[1].set_xlabel("time since start (s, compilation included)")
    ax[1].set_ylabel("RMS distance (data units)")
    for a in ax:
        a.grid(True, which="both", alpha=0.3)
    fig.suptitle(f"{title}: {result.method}/{result.solver}, final RMS {result.rms:.3g}")
    fig.tight_layout()
    written.append(_save_figure(plt, fig, paths["convergence_plot"], overwrite))

    pos = np.asarray(mesh.vertices)
    tris = np.asarray(mesh.faces)
    attr = mesh.vertex_attributes
    # both sides per vertex, each triangle shaded with the mean of its corners; data ->
    # surface: NaN (grey) where no data point's closest point lies within the radius
    near = np.asarray(attr["data_distance_nearby"])[tris]
    with np.errstate(invalid="ignore"), warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # all-NaN triangles stay NaN
        face_val = np.nanmean(near, axis=1)
    surf_val = np.asarray(attr["distance_to_data"])[tris].mean(1)
    radius = mesh.metadata["data_shading_radius"]
    fold_tri = np.isin(mesh.metadata["triangle_ptex_face"], np.asarray(folded, int))
    rows = [(face_val, "data to surface: RMS distance of the data points within "
                       f"{radius:.3g} of each place"),
            (surf_val, "surface to data: distance of the limit surface to the nearest data "
                       "point")]
    vmax = max(float(np.nanpercentile(v, 98)) if np.isfinite(v).any() else 0.0
               for v, _ in rows)
    vmax = vmax if vmax > 0 else 1.0
    cm = plt.get_cmap("viridis")
    lo, hi = pos.min(0), pos.max(0)
    c, r = (lo + hi) / 2, (hi - lo).max() / 2
    fig = plt.figure(figsize=(11, 10))
    axes = []
    for row, (vals, label) in enumerate(rows):
        for k, (elev, azim) in enumerate(((10, -60), (10, 120))):
            ax = fig.add_subplot(2, 2, 2 * row + k + 1, projection="3d")
            axes.append(ax)
            coll = Poly3DCollection(pos[tris], linewidths=0)
            colours = cm(np.clip(np.nan_to_num(vals / vmax, nan=0), 0, 1))
            colours[np.isnan(vals)] = (0.6, 0.6, 0.6, 1)
            coll.set_facecolor(colours)
            edges = colours.copy()  # the face colours: no hairline gaps between the triangles
            if row == 1:
                edges[fold_tri] = (0.85, 0.1, 0.1, 1)
            coll.set_edgecolor(edges)
            coll.set_linewidth(0.3)
            ax.add_collection3d(coll)
            ax.set_xlim(c[0] - r, c[0] + r)
            ax.set_ylim(c[1] - r, c[1] + r)
            ax.set_zlim(c[2] - r, c[2] + r)
            ax.view_init(elev=elev, azim=azim, vertical_axis="y")
            ax.set_box_aspect((1, 1, 1), zoom=1.5)
            ax.set_axis_off()
            if k == 0:
                ax.set_title(label, loc="left", fontsize=10)
    fig.subplots_adjust(left=0.0, right=0.84, bottom=0.04, top=0.93, wspace=0.0, hspace=0.08)
    sm = plt.cm.ScalarMappable(cmap="viridis", norm=plt.Normalize(0, vmax))
    cb = fig.colorbar(sm, ax=axes, shrink=0.6,
                      label=f"distance (data units; bbox diagonal {bbox_diag:.3g})")
    sec = cb.ax.secondary_yaxis("left", functions=(lambda x: 100 * x / bbox_diag,
                                                lambda y: y * bbox_diag / 100))
    sec.set_ylabel("% of the bbox diagonal")
    n_empty = int(np.isnan(face_rms).sum())
    handles = [Patch(color=(0.6, 0.6, 0.6),
                     label=f"no data point's closest point within {radius:.3g} "
                           f"({n_empty} ptex faces without data)")]
    if len(folded):
        handles.append(Patch(facecolor="none", edgecolor=(0.85, 0.1, 0.1),
                             label=f"red edges (surface to data): the surface folds over "
                                   f"({len(folded)} ptex faces)"))
    fig.legend(handles=handles, loc="lower left", fontsize=9)
    fig.suptitle(f"{title}: fitted limit surface, both ways (colour scale to the 98th "
                 f"percentile, {vmax:.3g})")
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
    ``ccjax._cli.entry.main`` prints as one line with exit code 2."""
    import jax

    jax.config.update("jax_enable_x64", True)  # the CLI works in float64 (the library never flips it)
    import numpy as np

    from .._fit.api import fit
    from .._mesh.builtin import resolve_cage, resolve_points
    from .._mesh.checks import check_memory
    from .._mesh.usd import write_cage
    from .._version import __version__
    from . import common as _cli
    from .._apps.tessellate import export

    t_total = time.perf_counter()
    demo = args.cage is None and args.points is None
    if (args.cage is None) != (args.points is None):
        raise FitInputError("give both CAGE and POINTS (or neither, for the built-in demo)")
    if args.iterations is not None and args.iterations < 0:
        raise FitInputError("--iterations must be >= 0")
    if args.max_points is not None and args.max_points <= 0:
        raise FitInputError("--max-points must be positive")
    if args.tessellation < 1:
        raise FitInputError("--tessellation must be at least 1")
    cage_arg = "builtin:demosthenes" if demo else args.cage
    cage_path = resolve_cage(cage_arg)
    # the demo's inputs are the built-ins (ccjax._mesh.builtin.BUILTIN_CAGES / BUILTIN_POINTS)
    points_path = resolve_points("builtin:demosthenes" if demo else args.points)
    if demo and args.output is None:
        out_dir = None  # created after the inputs are read
        fitted = None
    else:
        if args.output is None:
            raise FitInputError("-o/--output FITTED.obj (or .usda) is required")
        fitted = Path(args.output)
        if fitted.suffix.lower() not in (".obj", ".usd", ".usda", ".usdc"):
            raise FitInputError(f"{fitted}: the fitted cage is written as OBJ or USD; name it "
                                f"*.obj, *.usd, *.usda or *.usdc")
    if fitted is not None:  # every output, before any work
        check_outputs(_outputs(fitted, plots=not args.no_plots).values(), args.overwrite)

    if not Path(cage_path).exists():
        raise FitInputError(f"{cage_path}: no such file")
    cage = _cli.read_cage(cage_arg, args)
    surface = _cli.surface_of(cage)  # validates (CageError names the file and offending ids)
    n = args.tessellation
    if n % 2 and np.any(np.asarray(surface.topology.face_sizes) != 4):
        raise FitInputError(f"--tessellation must be even for a cage with non-quad faces, "
                            f"got {n}")
    check_memory(surface.num_ptex * (n + 1) ** 2, _BYTES_PER_GRID_POINT,
                 f"grid points in the limit-surface PLY (--tessellation {n}: {n} segments per "
                 f"cage edge on {surface.num_ptex} ptex faces)", hint="lower --tessellation")
    samples = args.samples
    points, kind = load_points(points_path, samples=samples, seed=args.seed,
                               vertices=args.vertices)
    n_input = points.shape[0]
    if args.max_points is not None and n_input > args.max_points:
        rng = np.random.default_rng(args.seed)
        points = points[np.sort(rng.choice(n_input, args.max_points, replace=False))]
    reg = args.regularization
    if reg is None:
        reg = 1e-3 if demo else 1e-4
    iters = 200 if args.iterations is None else args.iterations  # a safety net: ftol stops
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

    seen = []  # (iteration, time) of the progress lines so far

    def progress(e):
        seen.append((e["iteration"], e["time"]))
        if args.quiet:
            return
        eta = ""
        if len(seen) >= 3:  # the rate from the iterations after the first (compilation)
            (k1, t1), (k, t) = seen[1], seen[-1]
            per = (t - t1) / max(k - k1, 1)
            eta = (f"   {per:.2f} s/iteration, <= {per * max(iters - k, 0):.1f} s to the cap "
                   f"of {iters}")
        step = f"   step {e['step']:.2g}" if "step" in e else ""
        step += f"   grad {e['grad']:.1e}" if "grad" in e else ""
        if "surface_to_data_max" in e:
            step += f"   surface-to-data max {e['surface_to_data_max']:.5g}"
        print(f"  iteration {e['iteration']:3d}   RMS {e['rms']:.5g}   max {e['max']:.5g}{step}   "
              f"time {e['time']:7.2f} s{eta}", flush=True)

    result = fit(surface, points, method=args.method, solver=args.solver, regularization=reg,
                 max_iterations=iters, boundary=args.boundary, continuation=cont,
                 **({} if args.coverage is None else dict(coverage=args.coverage)),
                 callback=progress)
    X = result.control_points
    d = result.distance
    final = dict(rms=result.rms, max=result.max_distance, mean=float(d.mean()),
                 median=float(np.median(d)), p95=float(np.percentile(d, 95)),
                 p99=float(np.percentile(d, 99)),
                 rms_over_bbox_diagonal=result.rms / bbox if bbox > 0 else None,
                 noise_estimate=result.noise_estimate,
                 converged=result.converged, message=result.message,
                 iterations=result.history[-1]["iteration"] if result.history else 0)
    # outputs
    write_cage(paths["cage"], result.cage, overwrite=args.overwrite,
               comment=f"ccjax fit: {cage_path} fitted to {points_path} "
                       f"(RMS {result.rms:.6g}, max {result.max_distance:.6g})")
    written = {"cage": str(paths["cage"])}
    face_rms = _face_distance(surface, result)
    feet = _data_feet(surface, X, result)
    mesh = _limit_mesh(surface, X, args.tessellation, points, feet, face_rms)
    to_data = mesh.vertex_attributes["distance_to_data"]
    vmax = float(np.percentile(to_data, 98)) or 1.0
    export(mesh, str(paths["limit_surface"]), args.overwrite, colours=_colours(to_data, vmax))
    written["limit_surface"] = str(paths["limit_surface"])
    final["surface_to_data"] = dict(rms=float(np.sqrt(np.mean(to_data ** 2))),
                                    max=float(to_data.max()),
                                    p95=float(np.percentile(to_data, 95)),
                                    p99=float(np.percentile(to_data, 99)),
                                    ptex_faces_without_data=int(np.isnan(face_rms).sum()))
    final["surface_to_data"].update(_far_from_data(mesh, points, bbox))
    # folds: where the fitted surface doubles back on itself (its normal reverses), a sheet
    # that no data term pulls out again (the demo's Z-fold across the undercut under the chin)
    final["folded_ptex_faces"] = [int(i) for i in np.flatnonzero(result.folded_faces(surface))]
    if not args.no_plots:
        small = _limit_mesh(surface, X, 4, points, feet, face_rms)
        shown = _plots(paths, result, small, face_rms, bbox, args.overwrite,
                       Path(points_path).stem, folded=final["folded_ptex_faces"])
        for p in shown:
            written["convergence_plot" if p.endswith("_convergence.png") else "distance_plot"] = p
    timings = dict(result.timings)
    timings["total"] = time.perf_counter() - t_total
    report = {
        "ccjax_version": __version__,
        "command": ["ccjax", "fit"] + list(getattr(args, "argv", []) or []),
        "inputs": dict(cage=cage_path, points=points_path, points_kind=kind,
                       num_points=int(points.shape[0]), num_points_input=int(n_input),
                       cage_vertices=cage.num_vertices, cage_faces=cage.num_faces,
                       ptex_faces=surface.num_ptex,
                       boundary_loops=len(surface.topology.boundary_loops), bbox_diagonal=bbox),
        "options": dict(result.options.asdict(), seed=args.seed, max_points=args.max_points,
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
        print(f"ccjax fit: noise estimate (1.4826 x median distance) "
              f"{result.noise_estimate:.5g}; RMS / noise {result.rms / result.noise_estimate:.3g} "
              "(near 1: at the noise floor)")
        sd = final["surface_to_data"]
        print(f"ccjax fit: surface to data ({paths['limit_surface'].name} vertices to the nearest "
              f"point): RMS "
              f"{sd['rms']:.5g}, max {sd['max']:.5g}; {sd['ptex_faces_without_data']} ptex "
              "faces without data")
        print(f"ccjax fit: wrote {', '.join(str(p) for p in report['outputs'].values())}")
        print(f"ccjax fit: total {timings['total']:.1f} s")
    sd = final["surface_to_data"]
    if sd["far_vertices"]:  # a warning: printed with --quiet too
        far, faces = sd["far_vertices"], sd["far_ptex_faces"]
        listed = _first_ids(faces)
        print(f"ccjax fit: WARNING: {far} of the {len(to_data)} limit-surface vertices "
              f"({100 * far / len(to_data):.1f} %) lie farther than {sd['far_threshold']:.4g} "
              f"(the larger of 1 % of the bbox diagonal and 3 point spacings) from every "
              f"data point, up to {sd['max']:.4g} ({100 * sd['max'] / bbox:.2g} % of the "
              f"diagonal), on {len(faces)} ptex faces ({listed}): there the surface does not "
              "follow the data (a cage too coarse for a concavity, or a hole in the data); "
              f"see {paths.get('distance_plot', paths['limit_surface']).name}",
              file=sys.stderr)
    folds = final["folded_ptex_faces"]
    if folds:  # a warning: printed with --quiet too
        listed = _first_ids(folds)
        print(f"ccjax fit: WARNING: the fitted limit surface folds over on {len(folds)} of its "
              f"{surface.num_ptex} ptex faces ({listed}): its normal reverses there, so the "
              "surface doubles back on itself (typically a sheet across a concavity the start "
              "did not follow, which the data term does not pull out again); a start that "
              "follows the data there is the remedy", file=sys.stderr)
    return 0


def _first_ids(ids, n=12):
    """The first ``n`` ids, comma-separated, "..." after them if there are more (warnings)."""
    return ", ".join(map(str, ids[:n])) + (", ..." if len(ids) > n else "")


def _jsonable(e):
    out = {}
    for k, v in e.items():
        if hasattr(v, "item"):
            v = v.item()
        out[k] = v
    return out
