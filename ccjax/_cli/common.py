"""What every ``ccjax`` subcommand shares: the common options, the one-line messages and
warnings, reading a cage (and naming its file's lines in a topology error), building its
Surface, and writing text outputs. Standard library only at import (see ``entry``)."""

import contextlib
import sys
import weakref

from .._mesh.builtin import resolve_cage
from .._mesh.files import OVERWRITE_HINT, OutputError, write_atomic


#: the first jitted evaluation, as measured on the 2-core development machine: 5 s
#: (``tessellate builtin:spot``) to 26 s (the fit demo's first iteration)
COMPILE_SECONDS = "5-30 s"


def add_common_options(p, overwrite=False):
    """Options every cage-reading subcommand takes."""
    p.add_argument("--ignore-tags", action="store_true",
                   help="skip OpenSubdiv 't' tag lines (creases, corners, holes, boundary "
                        "rules): the smooth surface without them (the surface commands "
                        "evaluate the tags exactly otherwise); a warning says how many were "
                        "dropped")
    p.add_argument("--quiet", action="store_true", help="no progress or status lines on stderr")
    if overwrite:
        p.add_argument("--overwrite", action="store_true", help="replace existing output files")


# --------------------------------------------------------------------------- messages
def _prog(args) -> str:
    return f"ccjax {getattr(args, 'command', None) or ''}".rstrip()


def note(args, line: str) -> None:
    """A status line on stderr (``ccjax SUBCOMMAND: line``), unless --quiet."""
    if not getattr(args, "quiet", False):
        print(f"{_prog(args)}: {line}", file=sys.stderr, flush=True)


def warn(args, line: str) -> None:
    """A warning on stderr, --quiet or not."""
    print(f"{_prog(args)}: warning: {_one_line(line)}", file=sys.stderr, flush=True)


def compiling(args, what: str = "the evaluation kernel") -> None:
    """The line before the first jitted evaluation of a long subcommand."""
    note(args, f"compiling {what} (first call, {COMPILE_SECONDS} on a 2-core CPU) ...")


def _one_line(msg) -> str:
    return " / ".join(part.strip() for part in str(msg).splitlines() if part.strip())


def _cli_message(exc) -> str:
    """The one-line message of a refused input, in the CLI's words."""
    if isinstance(exc, OSError) and not isinstance(exc, (OutputError, ValueError)) \
            and exc.filename and exc.strerror:
        msg = f"{exc.filename}: {exc.strerror}"
    elif isinstance(exc, MemoryError):
        msg = "out of memory" + (f" ({exc})" if str(exc) else "") + "; ask for less"
    else:
        msg = str(exc) or type(exc).__name__
    return _one_line(msg.replace(OVERWRITE_HINT, "pass --overwrite to replace it"))


# --------------------------------------------------------------------------- cages
_SOURCES = weakref.WeakKeyDictionary()  # Cage -> (path as given, face_lines)


def _tag_counts(dropped) -> str:
    total = sum(dropped.values())
    kinds = ", ".join(f"{n} {tag}" for tag, n in dropped.items())
    return f"{kinds} tag{'s' if total != 1 else ''}"


def read_cage(path, args):
    """The cage at ``path`` (or ``builtin:NAME``), honouring --ignore-tags (with a warning
    counting what was dropped); topology errors of it raised inside ``naming(cage)`` name
    the file."""
    from .._mesh.obj import read_obj_file
    from .._mesh.usd import is_usd, read_usd_file

    if is_usd(path):  # no line numbers: errors name the file, the prim and face ids
        cage, dropped = read_usd_file(path, ignore_tags=args.ignore_tags)
        lines = ()
    else:
        obj = read_obj_file(resolve_cage(path), ignore_tags=args.ignore_tags,
                            tag_hint="pass --ignore-tags")
        cage, dropped, lines = obj.cage, obj.dropped_tags, obj.face_lines
    if dropped:
        warn(args, f"--ignore-tags dropped {_tag_counts(dropped)} from {path}; "
                   "the surface is the untagged one")
    _SOURCES[cage] = (str(path), lines)
    return cage


def _located(exc, path, face_lines) -> str:
    msg = f"{path}: {exc}"
    faces = [f for f in getattr(exc, "faces", ()) if 0 <= f < len(face_lines)]
    if faces:
        msg += "; " + ", ".join(f"face {f} is line {int(face_lines[f])}" for f in faces) + \
            " (ids are 0-based)"
    return msg


@contextlib.contextmanager
def naming(cage):
    """Inside: a CageError about ``cage`` (a topology error) is re-raised naming its file
    (read by ``read_cage``) and the OBJ lines of the faces it names."""
    from .._mesh.cage import CageError

    try:
        yield
    except CageError as exc:
        src = _SOURCES.get(cage)
        if src is None or str(exc).startswith(src[0]):
            raise
        raise CageError(_located(exc, *src), faces=exc.faces) from exc


def surface_of(cage):
    """``Surface(cage)``, its topology errors naming the cage's file."""
    from .._eval.surface import Surface

    with naming(cage):
        return Surface(cage)


def table_text(columns, lines):
    """A text table: a ``# col col ...`` header line naming the columns, then the rows."""
    return "# " + " ".join(columns) + "\n" + "".join(line + "\n" for line in lines)


def xyz(name):
    return [f"{name}_{c}" for c in "xyz"]


def write_text(path, text, overwrite):
    """Write ``text`` to ``path`` atomically (``ccjax._mesh.files``), or to stdout for None /
    '-'."""
    if path in (None, "-"):
        sys.stdout.write(text)
        return
    write_atomic(path, text, overwrite)
