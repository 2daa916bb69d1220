"""The ``ccjax`` command line (also ``python -m ccjax``).

The CLI prints float64 digits, so it enables x64 at start-up (the library
itself never does).

Outputs: every subcommand passes all its output paths to ``ccjax._files.check_outputs``
right after parsing (before reading inputs), and writes them with
``ccjax._files.write_atomic``; see ``ccjax._files`` for the policy.
"""

import argparse
import sys
import time
from importlib import resources

from ._files import check_outputs, write_atomic


def builtin_cage(name: str) -> str:
    """Path of a cage shipped with ccjax (``spot``)."""
    path = resources.files("ccjax") / "_data" / "cages" / f"{name}.obj"
    if not path.is_file():
        raise SystemExit(f"ccjax: no built-in cage named {name!r}")
    return str(path)


def _resolve(path: str) -> str:
    if path.startswith("builtin:"):
        return builtin_cage(path.split(":", 1)[1])
    return path


def add_common_options(p, overwrite=False):
    """Options every cage-reading subcommand takes."""
    p.add_argument("--ignore-tags", action="store_true",
                   help="skip OpenSubdiv 't' tag lines (creases, corners, holes) instead of refusing")
    if overwrite:
        p.add_argument("--overwrite", action="store_true", help="replace existing output files")


def read_cage(path, args):
    """The cage at ``path`` (or ``builtin:NAME``), honouring --ignore-tags."""
    from ._io import read_obj

    return read_obj(_resolve(path), ignore_tags=args.ignore_tags)


def write_text(path, text, overwrite):
    """Write ``text`` to ``path`` atomically (``ccjax._files``), or to stdout for None / '-'."""
    if path in (None, "-"):
        sys.stdout.write(text)
        return
    write_atomic(path, text, overwrite)


def _cmd_info(args):
    from . import _backend_line
    from ._topology import analyse

    if args.cage is None:
        print(_backend_line())
        return 0
    cage = read_cage(args.cage, args)
    topo = analyse(cage)
    print(f"{args.cage}: {cage!r}")
    print(topo.summary())
    import numpy as np

    for label, mask in (("interior", ~topo.vertex_boundary), ("boundary", topo.vertex_boundary)):
        used = mask & (topo.vertex_kind != 0)
        if used.any():
            vals, counts = np.unique(topo.vertex_valence[used], return_counts=True)
            hist = ", ".join(f"{v}: {c}" for v, c in zip(vals, counts))
            print(f"{label} valences: {hist}")
    if topo.unused_vertices.size:
        print(f"unused vertices: {topo.unused_vertices[:20].tolist()}")
    print(_backend_line())
    return 0


def _cmd_refine(args):
    from ._io import write_obj
    from ._refine import refine

    check_outputs([args.output], args.overwrite)
    cage = read_cage(args.cage, args)
    t0 = time.perf_counter()
    r = refine(cage, args.levels)
    dt = time.perf_counter() - t0
    write_obj(args.output, r.cage, overwrite=args.overwrite,
              comment=f"ccjax refine: {args.levels} Catmull-Clark level(s) of {args.cage}")
    print(f"{cage!r} -> {r.cage!r} in {dt:.2f} s, written to {args.output}", file=sys.stderr)
    return 0


def _read_queries(path, num_ptex):
    """(face, u, v) arrays of a query file: one 'ptexface u v' a line, # comments; CageError
    naming the file and 1-based line of a malformed or out-of-range query."""
    import numpy as np

    from ._cage import CageError
    from ._io import _FLOAT, _INT, _LINE_BREAK, _ascii_tokens, _decode

    try:
        data = open(path, "rb").read()
    except IsADirectoryError:
        raise CageError(f"{path}: is a directory, not a query file") from None
    text = _decode(path, data, what="query file")
    faces, us, vs = [], [], []
    for lineno, line in enumerate(_LINE_BREAK.split(text), 1):
        line = line.split("#", 1)[0].strip(" \t")
        if not line:
            continue
        parts = _ascii_tokens(line)
        where = f"{path}, line {lineno}"
        if len(parts) != 3:
            raise CageError(f"{where}: expected 'ptexface u v', got {line!r}")
        if not (_INT.fullmatch(parts[0]) and _FLOAT.fullmatch(parts[1])
                and _FLOAT.fullmatch(parts[2])):
            raise CageError(f"{where}: cannot parse {line!r} as 'ptexface u v' (an integer and "
                            "two plain numbers)")
        f, u, v = int(parts[0]), float(parts[1]), float(parts[2])
        if not 0 <= f < num_ptex:
            raise CageError(f"{where}: ptex face {f} is out of range 0..{num_ptex - 1}")
        for name, x in (("u", u), ("v", v)):
            if not 0.0 <= x <= 1.0:  # nan too
                raise CageError(f"{where}: {name} = {x!r} is outside [0, 1]")
        faces.append(f)
        us.append(u)
        vs.append(v)
    if not faces:
        raise CageError(f"{path}: no queries")
    return np.array(faces, np.int64), np.array(us), np.array(vs)


def _cmd_eval(args):
    import numpy as np

    from ._surface import Surface

    check_outputs([args.output], args.overwrite)
    cage = read_cage(args.cage, args)
    if args.queries is None:
        rng = np.random.default_rng(0)
        surface = Surface(cage)
        face = np.arange(min(5, surface.num_ptex))
        u = rng.random(face.size)
        v = rng.random(face.size)
    else:
        surface = Surface(cage)
        face, u, v = _read_queries(args.queries, surface.num_ptex)
    out = surface.evaluate(face, u, v, order=args.order)
    cols = [out.position]
    if args.order >= 1:
        cols += [out.du, out.dv]
    if args.order >= 2:
        cols += [out.duu, out.duv, out.dvv]
    data = np.concatenate([np.asarray(c, np.float64) for c in cols], axis=1)
    lines = [f"{f} {uu:.17g} {vv:.17g} " + " ".join(f"{x:.17g}" for x in row)
             for f, uu, vv, row in zip(face, u, v, data)]
    write_text(args.output, "\n".join(lines) + "\n", args.overwrite)
    return 0


class _VersionAction(argparse.Action):
    def __call__(self, parser, namespace, values, option_string=None):
        from . import __version__, _backend_line

        print(f"ccjax {__version__}")
        print(_backend_line())
        parser.exit()


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(
        prog="ccjax", description="Exact Catmull-Clark limit surfaces: evaluation, fitting and tools.")
    parser.add_argument("--version", action=_VersionAction, nargs=0,
                        help="print the version and the active evaluation backend, and exit")
    sub = parser.add_subparsers(dest="command", required=True)

    common = add_common_options

    p = sub.add_parser("info", help="validate a cage and print its topology (and the active "
                       "evaluation backend); without a cage, the backend only")
    p.add_argument("cage", nargs="?", help="polygon OBJ file, or builtin:spot")
    common(p)
    p.set_defaults(func=_cmd_info)

    p = sub.add_parser("refine", help="exact Catmull-Clark refinement (edge-only boundary rule)")
    p.add_argument("cage")
    p.add_argument("-o", "--output", required=True)
    p.add_argument("--levels", type=int, default=1)
    p.add_argument("--overwrite", action="store_true")
    common(p)
    p.set_defaults(func=_cmd_refine)

    p = sub.add_parser("eval", help="evaluate the exact limit surface at (ptexface, u, v) queries")
    p.add_argument("cage")
    p.add_argument("queries", nargs="?", help="text file of 'ptexface u v' lines (# comments); "
                   "without it, 5 random points of the first faces")
    p.add_argument("--order", type=int, choices=(0, 1, 2), default=1)
    p.add_argument("-o", "--output")
    p.add_argument("--overwrite", action="store_true")
    common(p)
    p.set_defaults(func=_cmd_eval)

    from ._cli_apps import add_app_parsers
    from ._cli_fit import add_fit_parser

    add_fit_parser(sub)
    add_app_parsers(sub)

    argv = list(sys.argv[1:] if argv is None else argv)
    args = parser.parse_args(argv)
    args.argv = argv[1:]  # recorded in reports (ccjax fit)
    import jax

    jax.config.update("jax_enable_x64", True)
    from ._cage import CageError

    try:
        return args.func(args)
    except FileExistsError as exc:
        print(f"ccjax: error: {exc.filename or exc} exists; pass --overwrite to replace it",
              file=sys.stderr)
        return 2
    except (CageError, ValueError, OSError) as exc:
        print(f"ccjax: error: {exc}", file=sys.stderr)
        return 2
