"""The ``ccjax`` command line (also ``python -m ccjax``).

Start-up: this module and the parsers of ``_cli.apps`` / ``_cli.fit`` import only the
standard library (and ``ccjax._mesh.files``), so ``--help`` and argument errors answer at once;
JAX, NumPy and the engine are imported by the subcommand after parsing. The CLI prints
float64 digits, so it enables x64 then (the library itself never does).

Messages: every bad input exits with status 2 and one line on stderr,
``ccjax SUBCOMMAND: error: message`` (argument errors included); warnings are one line
too (``ccjax SUBCOMMAND: warning: ...``). Messages name CLI flags (``--overwrite``,
``--ignore-tags``), and a topology error names the cage's file and the OBJ line of every
face it names. Progress and status lines go to stderr; ``--quiet`` silences them.

Outputs: every subcommand passes all its output paths to ``ccjax._mesh.files.check_outputs``
right after parsing (before reading inputs), and writes them with
``ccjax._mesh.files.write_atomic``; see ``ccjax._mesh.files`` for the policy.
"""

import argparse
import contextlib
import os
import sys
import time
import warnings

from .._mesh.builtin import BUILTIN_CAGES
from .._mesh.files import check_outputs
from .common import (_cli_message, _one_line, _prog, add_common_options,
                     compiling, naming, note, read_cage, surface_of, table_text, write_text, xyz)


def _sharp_vertices(cut):
    """The line naming the vertices with eigenbases of their own (darts, sharp corners with
    sectors of several faces, cone points), or '' when there are none."""
    if cut is None:
        return ""
    import numpy as np

    cage, src, pinned, dart = cut
    from .._mesh.topology import analyse

    t = analyse(cage, check_coordinates=False)
    nfan = np.diff(t.vertex_fan_offsets)
    parts = []

    def count(mask, what, extra=0):
        if mask.any():
            hist = np.bincount(nfan[mask] + extra)
            n = np.count_nonzero(mask)
            what = what[0] if n == 1 else what[1]
            parts.append(f"{n} {what} (valence "
                         + ", ".join(f"{n}: {c}" for n, c in enumerate(hist) if c) + ")")

    count(dart > 0, ("dart", "darts"))
    count(pinned & t.vertex_boundary & (nfan >= 2),
          ("sharp-corner sector of several faces", "sharp-corner sectors of several faces"), 1)
    count(pinned & ~t.vertex_boundary, ("cone point", "cone points"))
    return ("sharp vertices with eigenbases of their own: " + "; ".join(parts)) if parts else ""


def _backend_line() -> str:
    from .._eval.native import backend_info

    info = backend_info()
    built = (f"native built, {info['threads']} threads" if info["native_built"]
             else "native not built")
    return f"backend: {info['default']} ({built}; jax device {info['device']})"


def _cmd_info(args):
    import numpy as np

    from .._mesh.topology import VertexKind, analyse

    if args.cage is None:
        print(_backend_line())
        return 0
    cage = read_cage(args.cage, args)
    with naming(cage):
        topo = analyse(cage)
    print(f"{args.cage}: {cage!r}")
    print(topo.summary())
    if not cage.tags.empty:
        from .._mesh.cage import CageError
        from .._mesh.sharp import cut_sharp, semi_sharp

        print(f"tags: {cage.tags.summary()}")
        se, sv, top = semi_sharp(cage, topo)
        if top > 0:
            levels = int(np.ceil(top))
            print(f"semi-sharp tags that shape the surface: {int(se.sum())} edges, "
                  f"{int(sv.sum())} vertices, sharpness up to {top:g}: evaluated exactly, "
                  f"the faces at them refined locally for {levels} level{'s' * (levels > 1)}")
        try:
            cut = cut_sharp(cage, topo)  # the infinitely sharp tags
        except CageError as exc:  # a sharp edge with darts at both ends
            print(str(exc).split(", which")[0] + ": evaluated exactly, the faces at them "
                  "refined once")
        else:
            line = _sharp_vertices(cut)
            if line:
                print(line)

    for label, mask in (("interior", ~topo.vertex_boundary), ("boundary", topo.vertex_boundary)):
        used = mask & (topo.vertex_kind != VertexKind.UNUSED)
        if used.any():
            vals, counts = np.unique(topo.vertex_valence[used], return_counts=True)
            hist = ", ".join(f"{v}: {c}" for v, c in zip(vals, counts))
            print(f"{label} valences: {hist}")
    if topo.unused_vertices.size:
        print(f"unused vertices: {topo.unused_vertices[:20].tolist()}")
    print(_backend_line())
    return 0


def _cmd_refine(args):
    from .._mesh.refine import refine
    from .._mesh.usd import write_cage

    if args.levels < 0:
        raise ValueError(f"--levels must be >= 0, got {args.levels}")
    check_outputs([args.output], args.overwrite)
    cage = read_cage(args.cage, args)
    t0 = time.perf_counter()
    with naming(cage):
        r = refine(cage, args.levels)
    dt = time.perf_counter() - t0
    write_cage(args.output, r.cage, overwrite=args.overwrite,
               comment=f"ccjax refine: {args.levels} Catmull-Clark level(s) of {args.cage}")
    note(args, f"{cage!r} -> {r.cage!r} in {dt:.2f} s, written to {args.output}")
    return 0


def _read_queries(path, num_ptex):
    """(face, u, v) arrays of a query file: one 'ptexface u v' a line, # comments; CageError
    naming the file and 1-based line of a malformed or out-of-range query."""
    import numpy as np

    from .._mesh.cage import CageError
    from .._mesh.text import _FLOAT, _INT, _LINE_BREAK, _ascii_tokens, _decode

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


#: eval prints the compiling line from this many queries on
EVAL_MANY = 1000


def _cmd_eval(args):
    import numpy as np

    check_outputs([args.output], args.overwrite)
    surface = surface_of(read_cage(args.cage, args))
    if args.queries is None:
        rng = np.random.default_rng(0)
        face = np.arange(min(5, surface.num_ptex))
        u = rng.random(face.size)
        v = rng.random(face.size)
    else:
        face, u, v = _read_queries(args.queries, surface.num_ptex)
    if face.size >= EVAL_MANY:
        compiling(args)
    out = surface.evaluate(face, u, v, order=args.order)
    cols = [out.position]
    if args.order >= 1:
        cols += [out.du, out.dv]
    if args.order >= 2:
        cols += [out.duu, out.duv, out.dvv]
    data = np.concatenate([np.asarray(c, np.float64) for c in cols], axis=1)
    lines = [f"{f} {uu:.17g} {vv:.17g} " + " ".join(f"{x:.17g}" for x in row)
             for f, uu, vv, row in zip(face, u, v, data)]
    names = ["face", "u", "v"] + [c for n in ("position", "du", "dv", "duu", "duv", "dvv")
                                  [:(1, 3, 6)[args.order]] for c in xyz(n)]
    write_text(args.output, table_text(names, lines), args.overwrite)
    return 0


class _VersionAction(argparse.Action):
    def __call__(self, parser, namespace, values, option_string=None):
        from .._version import __version__

        print(f"ccjax {__version__}")
        print(_backend_line())
        parser.exit()


class _Parser(argparse.ArgumentParser):
    """argparse with one-line errors: ``ccjax SUBCOMMAND: error: message (see --help)``."""

    def error(self, message):
        self.exit(2, f"{self.prog}: error: {_one_line(message)} (see '{self.prog} --help')\n")


def build_parser() -> argparse.ArgumentParser:
    """The ``ccjax`` parser with every subcommand; imports nothing heavy (no JAX, no NumPy)."""
    from .apps import add_app_parsers
    from .fit import add_fit_parser

    parser = _Parser(
        prog="ccjax", description="Exact Catmull-Clark limit surfaces: evaluation, fitting and "
        "tools. CAGE arguments are polygon OBJ or USD files or builtin:NAME ("
        + ", ".join(BUILTIN_CAGES) + ").")
    parser.add_argument("--version", action=_VersionAction, nargs=0,
                        help="print the version and the active evaluation backend, and exit")
    sub = parser.add_subparsers(dest="command", required=True, metavar="SUBCOMMAND")
    cage_help = ("polygon OBJ or USD (.usd, .usda, .usdc) file, or builtin:NAME ("
                 + ", ".join(BUILTIN_CAGES) + ")")

    p = sub.add_parser("info", help="validate a cage and print its topology (and the active "
                       "evaluation backend); without a cage, the backend only")
    p.add_argument("cage", nargs="?", help=cage_help)
    add_common_options(p)
    p.set_defaults(func=_cmd_info)

    p = sub.add_parser("refine", help="exact Catmull-Clark refinement (honours the cage's "
                           "creases, corners, holes and boundary rule as OpenSubdiv does)")
    p.add_argument("cage", help=cage_help)
    p.add_argument("-o", "--output", required=True,
                   help="the refined cage: .obj, or .usd / .usda / .usdc")
    p.add_argument("--levels", type=int, default=1)
    add_common_options(p, overwrite=True)
    p.set_defaults(func=_cmd_refine)

    p = sub.add_parser("eval", help="evaluate the exact limit surface at (ptexface, u, v) queries")
    p.add_argument("cage", help=cage_help)
    p.add_argument("queries", nargs="?", help="text file of 'ptexface u v' lines (# comments); "
                   "without it, 5 random points of the first faces")
    p.add_argument("--order", type=int, choices=(0, 1, 2), default=1)
    p.add_argument("-o", "--output")
    add_common_options(p, overwrite=True)
    p.set_defaults(func=_cmd_eval)

    add_fit_parser(sub, cage_help)
    add_app_parsers(sub, cage_help)
    return parser


def _input_errors():
    """The exceptions that mean a bad input (or environment), printed as one line."""
    from .._mesh.cage import CageError
    from .._errors import PointFileError
    from .._eigen.tables import TableError

    return (CageError, PointFileError, TableError, ValueError, OSError, MemoryError)


def main(argv=None) -> int:
    """Run ``ccjax argv``; returns the exit status (2, one line on stderr, for a bad input)."""
    argv = list(sys.argv[1:] if argv is None else argv)
    args = build_parser().parse_args(argv)
    args.argv = argv[1:]  # recorded in reports (ccjax fit)
    prog = _prog(args)

    def show(message, category, filename, lineno, file=None, line=None):
        print(f"{prog}: warning: {_one_line(message)}", file=sys.stderr, flush=True)

    def sink(line):
        print(f"{prog}: {line}", file=sys.stderr, flush=True)

    with warnings.catch_warnings():
        warnings.showwarning = show
        try:
            import jax

            jax.config.update("jax_enable_x64", True)
            from .._mesh import progress as _progress

            with _progress.reporting(None if getattr(args, "quiet", False) else sink):
                return args.func(args)
        except BrokenPipeError:  # stdout closed early (ccjax ... | head): not an error to report
            with contextlib.suppress(OSError, ValueError):
                os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
            return 141
        except KeyboardInterrupt:
            print(f"{prog}: interrupted", file=sys.stderr)
            return 130
        except Exception as exc:
            if not isinstance(exc, _input_errors()):
                raise  # a bug: the traceback is wanted
            print(f"{prog}: error: {_cli_message(exc)}", file=sys.stderr, flush=True)
            return 2
