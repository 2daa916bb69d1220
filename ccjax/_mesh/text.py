"""Lexing shared by the text formats ccjax reads (OBJ cages, point files, the command line's
query files): line breaks, numbers, continuation lines, line-numbered error locations."""

import re

from .._errors import CageError, PointFileError

# The only line breaks: str.splitlines would also break at \x0b, \x0c, \x1c-\x1e, \x85, U+2028...
_LINE_BREAK = re.compile(r"\r\n|\r|\n")
_LINE_BREAK_BYTES = re.compile(rb"\r\n|\r|\n")
# a decimal or scientific number (nan / inf read, to be refused as non-finite), an integer
_FLOAT = re.compile(r"[+-]?(?:(?:[0-9]+\.?[0-9]*|\.[0-9]+)(?:[eE][+-]?[0-9]+)?|nan|inf|infinity)",
                    re.IGNORECASE)
_INT = re.compile(r"[+-]?[0-9]+")


def _where(path, lineno):
    return f"{path}, line {lineno}"


# statements a ``\\`` continuation must not run into (they would vanish into the line above)
_NO_CONTINUATION_INTO = frozenset({"v", "vt", "vn", "vp", "f", "t"})


def _numbered_lines(text, path=None):
    """(line number, line) pairs, comments stripped, ``\\`` continuations joined.

    A continued statement gets the number of its first physical line.  With ``path``, a
    continuation into a line that starts a vertex / face / tag statement is refused
    (CageError): that statement would silently become part of the line above.
    """
    lines = _LINE_BREAK.split(text)
    if "\\" not in text:
        return enumerate(lines, 1)
    out = []
    pending = None
    start = 0
    for no, line in enumerate(lines, 1):
        hash_at = line.find("#")
        if hash_at >= 0:
            line = line[:hash_at]
        stripped = line.rstrip(" \t")
        if pending is None:
            start = no
            pending = ""
        elif path is not None:
            key = line.split(None, 1)[:1]
            if key and key[0] in _NO_CONTINUATION_INTO:
                raise CageError(f"{_where(path, no - 1)}: the '\\' at the end of this line "
                                f"continues it into the '{key[0]}' statement of line {no}, "
                                "which would be lost; remove the backslash")
        if stripped.endswith("\\"):
            pending += stripped[:-1] + " "
            continue
        out.append((start, pending + line))
        pending = None
    if pending is not None:
        out.append((start, pending))
    return out


def _decode(path, data, start=0, base=0, what="point file"):
    """Text of data[start:] (UTF-8, BOM dropped), or PointFileError naming the line."""
    try:
        return data[start:].decode("utf-8-sig")
    except UnicodeDecodeError as e:
        lineno = base + len(_LINE_BREAK_BYTES.findall(data, start, start + e.start)) + 1
        raise PointFileError(f"{_where(path, lineno)}: not a text {what} (byte "
                             f"{data[start + e.start]:#04x} is not UTF-8 text)") from None


def _ascii_tokens(line):
    """Tokens of a line split at spaces and tabs only (str.split would also split at U+2028,
    \\x1c and the like, which then pass unnoticed)."""
    return [t for t in line.replace("\t", " ").split(" ") if t]
