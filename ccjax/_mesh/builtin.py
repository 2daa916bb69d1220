"""The data shipped with ccjax: built-in cages and point sets (``builtin:NAME`` on the
command line), and where the package's data folder is."""

import os

#: the package's data folder (built-in cages and scans, the eigenbasis tables)
DATA_DIR = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "_data")
#: ``builtin:NAME`` cages, the same for every subcommand
BUILTIN_CAGES = {"spot": "cages/spot.obj", "demosthenes": "scans/demosthenes_template.obj"}
#: ``builtin:NAME`` point sets (``fit`` / ``project`` POINTS)
BUILTIN_POINTS = {"demosthenes": "scans/demosthenes-low-res.obj"}
_ALIASES = {"demo": "demosthenes"}


def _builtin(table, name, what):
    rel = table.get(_ALIASES.get(name, name))
    if rel is None:
        raise ValueError(f"no built-in {what} named {name!r}; the built-in {what}s are "
                         + ", ".join(f"builtin:{n}" for n in table))
    return os.path.join(DATA_DIR, rel)


def builtin_cage(name: str) -> str:
    """Path of a cage shipped with ccjax (``BUILTIN_CAGES``); ValueError listing them for
    another name."""
    return _builtin(BUILTIN_CAGES, name, "cage")


def resolve_cage(path: str) -> str:
    """The file of a cage argument: ``builtin:NAME`` or a path."""
    if path.startswith("builtin:"):
        return builtin_cage(path.split(":", 1)[1])
    return path


def resolve_points(path: str) -> str:
    """The file of a POINTS argument: ``builtin:NAME`` (``BUILTIN_POINTS``) or a path."""
    if path.startswith("builtin:"):
        return _builtin(BUILTIN_POINTS, path.split(":", 1)[1], "point set")
    return path
