"""``ccjax`` subcommands for the applications: scatter, bake, tessellate, project.

``add_app_parsers(subparsers)`` adds them to the main parser of ``ccjax._cli.entry``; every
subcommand sets ``func`` (called with the parsed args, returns the exit status) and
reads cages through ``ccjax._cli.common.read_cage`` (so ``builtin:NAME`` works). Building the
parsers imports nothing heavy; each handler imports NumPy and the engine itself.

Output formats:

* ``scatter``: ``.npz`` (face, u, v, position, normal, tangent, bitangent arrays), ``.ply``
  (binary point cloud: x y z, nx ny nz, tangent_x tangent_y tangent_z, ptex_face ptex_u
  ptex_v) or text (a ``#`` header, then one line per sample: ``face u v Px Py Pz Nx Ny Nz
  Tx Ty Tz``, ``%.17g``).
* ``bake``: the .npz of ``ccjax._apps.bake.Bake.save`` and optionally a PNG atlas.
* ``tessellate``: .obj, .ply or .glb (``ccjax._apps.tessellate.export``).
* ``project``: ``.ply`` (binary point cloud of the closest points: x y z, ptex_face ptex_u
  ptex_v, distance, point_x point_y point_z (the input point), converged) or text, one
  line per input point: ``face u v distance Px Py Pz``.
"""

import os

from .._mesh.builtin import resolve_points
from .._mesh.files import check_outputs, write_atomic
from .common import (add_common_options, compiling, naming, note, read_cage, surface_of,
                     table_text, write_text, xyz)


def _common(p):
    add_common_options(p, overwrite=True)


def read_points(path, **kw):
    """``ccjax._mesh.points.read_points`` of a POINTS argument (``builtin:NAME`` too)."""
    from .._mesh.points import read_points

    return read_points(resolve_points(path), **kw)


# ---- scatter ---------------------------------------------------------------------------------

def _output_kind(path):
    """'.npz', '.ply' or 'text' (anything else, stdout included) for a point output."""
    ext = os.path.splitext(path)[1].lower() if path not in (None, "-") else ""
    return ext if ext in (".npz", ".ply") else "text"


def _cmd_scatter(args):
    import numpy as np

    from .._apps.scatter import area_samples, stratified_samples

    if (args.per_face is None) == (args.count is None):
        raise ValueError("give exactly one of --per-face N (N x N jittered samples per ptex face) "
                         "and --count N (area-uniform samples)")
    check_outputs([args.output], args.overwrite)
    surface = surface_of(read_cage(args.cage, args))
    compiling(args)
    if args.per_face is not None:
        s = stratified_samples(surface, args.per_face, seed=args.seed)
    else:
        s = area_samples(surface, args.count, seed=args.seed)
    kind = _output_kind(args.output)
    uv = s.uv  # the samples' limit UVs when the cage has UVs
    if kind == ".npz":
        extra = {} if uv is None else dict(uv=uv)
        write_atomic(args.output, lambda fh: np.savez(
            fh, face=s.face, u=s.u, v=s.v, position=s.position, normal=s.normal,
            tangent=s.tangent, bitangent=s.bitangent, seed=np.int64(args.seed), **extra),
            args.overwrite)
    elif kind == ".ply":
        from .._apps.tessellate import ply_bytes

        write_atomic(args.output, ply_bytes(s.position, None, [
            ("normal", s.normal, ["nx", "ny", "nz"]),
            ("tangent", s.tangent, xyz("tangent")),
            ("ptex_face", np.asarray(s.face, np.int64)), ("ptex_u", s.u), ("ptex_v", s.v)]
            + ([] if uv is None else [("uv", uv, ["s", "t"])])),
            args.overwrite)
    else:
        data = np.concatenate([s.position, s.normal, s.tangent] + ([] if uv is None else [uv]),
                              axis=1)
        lines = [f"{f} {u:.17g} {v:.17g} " + " ".join(f"{x:.17g}" for x in row)
                 for f, u, v, row in zip(s.face, s.u, s.v, data)]
        names = ["face", "u", "v", *xyz("position"), *xyz("normal"), *xyz("tangent")] + (
            [] if uv is None else ["s", "t"])
        write_text(args.output, table_text(names, lines), args.overwrite)
    note(args, f"{len(s)} samples on {surface.num_ptex} ptex faces (seed {args.seed})")
    return 0


# ---- bake ------------------------------------------------------------------------------------

def _cmd_bake(args):
    import numpy as np

    from .._apps.bake import bake_displacement, bake_to_mesh, write_atlas_png, write_uv_png
    from .._mesh.topology import analyse

    if (args.detail is None) == (args.mesh is None):
        raise ValueError("give exactly one of DETAIL.obj (a detail cage: the base refined k times "
                         "and edited) and --mesh SCAN (a triangle mesh)")
    if args.padding < 0:
        raise ValueError(f"--padding must be >= 0, got {args.padding}")
    if args.uv_size is not None and args.uv_size < 1:
        raise ValueError(f"--uv-size must be >= 1, got {args.uv_size}")
    check_outputs([args.output, args.png, args.uv_png], args.overwrite)
    uv_size = args.uv_size if args.uv_size is not None else (1024 if args.uv_png else None)
    base = surface_of(read_cage(args.base, args))
    if uv_size is not None and base.cage.uvs is None:
        raise ValueError(f"{args.base}: the base cage has no UVs, so --uv-size / --uv-png have "
                         f"no UV layout to bake into")
    uv = dict(uv_size=uv_size, padding=args.padding)
    if args.detail is not None:
        detail = read_cage(args.detail, args)
        with naming(detail):
            analyse(detail)  # its topology errors name its file
        compiling(args)
        b = bake_displacement(base, detail, args.res, levels=args.levels, **uv)
    else:
        from .._mesh.points import read_mesh

        mesh = read_mesh(resolve_points(args.mesh))  # checked: one line naming the file
        compiling(args)
        b = bake_to_mesh(base, mesh, args.res, max_distance=args.max_distance, **uv)
    b.save(args.output, overwrite=args.overwrite)
    scale = write_atlas_png(args.png, b, overwrite=args.overwrite, key=True) if args.png else None
    msg = (f"baked {base.num_ptex} ptex faces x {args.res}^2 texels to {args.output}; "
           f"max |d| = {np.abs(b.world).max():.3g}")
    if scale is not None:
        msg += f"; atlas {args.png}: RGB = 0.5 + 0.5 d / {scale:.3g} of (t, b, n), key below"
    if b.uv is not None:
        t = b.uv.texels
        msg += (f"; UV atlas {t.width} x {t.height}: {int(t.on.sum())} pixels on the charts "
                f"(UV residual {t.residual:.1e}), {int(b.uv.padded.sum())} padded")
        if args.uv_png:
            s = write_uv_png(args.uv_png, b, overwrite=args.overwrite, key=True)
            msg += f", written to {args.uv_png} (RGB = 0.5 + 0.5 d / {s:.3g})"
        if t.overlaps:
            msg += f"; {t.overlaps} pixel(s) lie in two overlapping UV islands (one kept)"
        if t.outside:
            msg += f"; {t.outside} ptex face(s) have UVs outside [0, 1]^2 (drawn only where inside)"
    if args.mesh is not None:
        msg += f"; {b.misses} texel(s) missed the mesh"
    note(args, msg)
    return 0


# ---- tessellate ------------------------------------------------------------------------------

def _cmd_tessellate(args):
    from .._apps.tessellate import export, tessellate

    ext = os.path.splitext(args.output)[1].lower()
    if ext not in (".obj", ".ply", ".glb"):
        raise ValueError(f"output must end in .obj, .ply or .glb, got {args.output!r}")
    check_outputs([args.output], args.overwrite)
    surface = surface_of(read_cage(args.cage, args))
    compiling(args)
    mesh = tessellate(surface, args.rate, curvature=args.curvature)
    export(mesh, args.output, overwrite=args.overwrite,
           dtype="float32" if args.float32 else "float64")
    uv = (f"; the cage's UVs as texture coordinates ({len(mesh.metadata['uv'])} UV vertices)"
          if "uv" in mesh.metadata else "")
    note(args, f"{len(mesh.vertices)} vertices, {len(mesh.faces)} triangles "
               f"(watertight: {mesh.is_watertight}){uv} written to {args.output}")
    return 0


# ---- project ---------------------------------------------------------------------------------

def _cmd_project(args):
    import numpy as np

    from .._apps.project import project

    if args.samples is not None and args.samples <= 0:
        raise ValueError(f"--samples must be positive, got {args.samples}")
    check_outputs([args.output], args.overwrite)
    pts, _ = read_points(args.points, samples=args.samples)  # a mesh: vertices, or --samples
    surface = surface_of(read_cage(args.cage, args))
    compiling(args, "the projection")
    pr = project(surface, pts)
    if _output_kind(args.output) == ".ply":
        from .._apps.tessellate import ply_bytes

        write_atomic(args.output, ply_bytes(pr.position, None, [
            ("ptex_face", np.asarray(pr.face, np.int64)), ("ptex_u", pr.u), ("ptex_v", pr.v),
            ("distance", pr.distance), ("point", pts, xyz("point")),
            ("converged", np.asarray(pr.converged, np.uint8))]), args.overwrite)
    else:
        lines = [f"{f} {u:.17g} {v:.17g} {d:.17g} {p[0]:.17g} {p[1]:.17g} {p[2]:.17g}"
                 for f, u, v, d, p in zip(pr.face, pr.u, pr.v, pr.distance, pr.position)]
        names = ["face", "u", "v", "distance", *xyz("position")]
        write_text(args.output, table_text(names, lines), args.overwrite)
    nc = int(np.count_nonzero(~np.asarray(pr.converged)))
    note(args, f"projected {pts.shape[0]} points; max distance {np.max(pr.distance):.6g}"
               + (f"; {nc} not converged" if nc else ""))
    return 0


def add_app_parsers(sub, cage_help="polygon OBJ or USD (.usd, .usda, .usdc) file, or "
                                      "builtin:NAME") -> None:
    """Add the scatter, bake, tessellate and project subcommands to ``sub`` (add_subparsers)."""
    p = sub.add_parser("scatter", help="jittered stratified or area-uniform samples ('hairs')")
    p.add_argument("cage", help=cage_help)
    p.add_argument("--per-face", type=int, help="N: N x N jittered stratified samples per ptex face")
    p.add_argument("--count", type=int, help="N area-uniform samples over the whole surface")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("-o", "--output", help=".npz, .ply (point cloud: x y z, nx ny nz, "
                   "tangent_x.., ptex_face ptex_u ptex_v, and s t: the limit UVs when the cage "
                   "has UVs) or text (default: text on stdout)")
    _common(p)
    p.set_defaults(func=_cmd_scatter)

    p = sub.add_parser("bake", help="vector displacements of a detail cage (or a mesh) over a base")
    p.add_argument("base", help="base cage B: " + cage_help)
    p.add_argument("detail", nargs="?", help="detail cage D: B refined k times, then edited")
    p.add_argument("--mesh", help="bake against this triangle mesh (e.g. a scan) along B's normals")
    p.add_argument("--max-distance", type=float, help="with --mesh: ray reach each way "
                   "(default 10%% of the base's bounding-box diagonal)")
    p.add_argument("--levels", type=int, help="k (default: from the face counts)")
    p.add_argument("--res", type=int, default=16, help="texels per side of every ptex face")
    p.add_argument("-o", "--output", required=True, help="output .npz")
    p.add_argument("--png", help="also write a PNG atlas (one tile per ptex face)")
    p.add_argument("--uv-size", type=int, help="also bake into an N x N image in the base's UV "
                   "layout (stored in the .npz as uv_*; default 1024 with --uv-png)")
    p.add_argument("--uv-png", help="write the UV-layout displacement texture as a PNG")
    p.add_argument("--padding", type=int, default=8,
                   help="gutter pixels around the UV charts (default 8)")
    _common(p)
    p.set_defaults(func=_cmd_bake)

    p = sub.add_parser("tessellate", help="triangle mesh of the limit surface (.obj/.ply/.glb)")
    p.add_argument("cage", help=cage_help)
    p.add_argument("-o", "--output", required=True)
    p.add_argument("--rate", type=int, default=8, help="segments per cage edge (even with n-gons)")
    p.add_argument("--curvature", action="store_true",
                   help="add per-vertex curvature k1 k2 mean gaussian (.ply properties)")
    p.add_argument("--float32", action="store_true",
                   help="positions in float32 (default float64; .glb is always float32)")
    _common(p)
    p.set_defaults(func=_cmd_tessellate)

    p = sub.add_parser("project", help="closest points on the limit surface")
    p.add_argument("cage", help=cage_help)
    p.add_argument("points", help="text file of 'x y z' lines (.txt/.xyz/.csv), .npy, or a "
                   ".ply/.obj/.off/.stl/.glb (its vertices), or builtin:demosthenes")
    p.add_argument("--samples", type=int, help="sample N points on a triangle mesh's surface "
                   "instead of taking its vertices")
    p.add_argument("-o", "--output", help=".ply (point cloud of the closest points: x y z, "
                   "ptex_face ptex_u ptex_v, distance, point_x.., converged) or text "
                   "(default: text on stdout)")
    _common(p)
    p.set_defaults(func=_cmd_project)
