"""Every exception ccjax raises on purpose, in one module at the bottom of the layers (every
layer may import it; it imports nothing of ccjax). All are exported as ``ccjax.NAME``."""

from collections.abc import Iterable


class CageError(ValueError):
    """Raised for every invalid cage, malformed cage file or unsupported feature.

    The message names what is wrong and where (file and line, face / edge /
    vertex ids).  ``faces``: the 0-based ids of the faces the message names (the
    topology checks set it), so that a caller can name their lines in a file.
    """

    def __init__(self, *args, faces: Iterable[int] = ()) -> None:
        super().__init__(*args)
        self.faces = tuple(int(f) for f in faces)


class TagError(CageError):
    """A CageError about one tag entry: ``kind`` ('crease', 'corner', 'hole', ...) and
    ``index`` (its position in the tag arrays as given), so a reader can name its line."""

    def __init__(self, msg: str, kind: str, index: int | None = None) -> None:
        super().__init__(msg)
        self.kind, self.index = kind, index


class TableError(RuntimeError):
    """The eigenbasis table file is missing, corrupted, truncated or of another format version."""


class IntegralError(ValueError):
    """A quantity that cannot be integrated on this cage (or bad integration settings)."""


class OutputError(OSError):
    """An output path that cannot be written; ``str()`` is the message, which names the path."""

    def __str__(self):
        return self.strerror


class PointFileError(ValueError):
    """A point file that cannot be read as a point set; the message names the file (and line)."""
