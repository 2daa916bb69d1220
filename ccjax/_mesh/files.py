"""Writing output files: one pre-flight check and one atomic writer for every file ccjax writes.

Policy, the same for the library and every ``ccjax`` subcommand:

* an output path that exists is refused unless ``overwrite``;
* an output path that is a directory, a symbolic link (dangling or not) or a
  device, pipe or socket is refused, overwrite or not -- except ``/dev/null``
  (``os.devnull``), accepted as a target that discards what is written;
* the directory it goes in must exist and be writable.

:func:`check_output` applies the policy without writing anything, so the
command line calls it for every output before the work starts; :func:`write_atomic`
applies it again and then writes a uniquely named temporary file (``O_EXCL``) in
the target's directory, fsyncs it and moves it into place -- ``os.replace`` with
``overwrite``, a hard link otherwise, so a file that appeared meanwhile is not
clobbered.  The temporary file is removed on every failure, an exception raised
while serialising included, so a failed write leaves neither a half-written
output nor a stray temporary file, and never destroys the old file.

Every refusal is an :class:`OutputError` (an ``OSError``; the missing-directory,
existing-file and is-a-directory cases are also ``FileNotFoundError``,
``FileExistsError`` and ``IsADirectoryError``) whose message names the path.
"""

import errno
import io
import os
import secrets
import stat

from .._errors import OutputError

#: how an existing-file refusal says to replace it (the command line rewrites it as
#: ``pass --overwrite ...``)
OVERWRITE_HINT = "pass overwrite=True to replace it"


class _Exists(OutputError, FileExistsError):
    pass


class _NoDirectory(OutputError, FileNotFoundError):
    pass


class _IsDirectory(OutputError, IsADirectoryError):
    pass


def is_discard(path) -> bool:
    """True for ``os.devnull``: an output that is accepted and thrown away."""
    return os.path.abspath(os.fspath(path)) == os.devnull


def check_output(path, overwrite: bool = False) -> None:
    """Refuse ``path`` as an output (OutputError) before anything is written; see the module."""
    path = os.fspath(path)
    shown = repr(str(path))
    if not path:
        raise _NoDirectory(errno.ENOENT, "the output path is empty", path)
    if is_discard(path):
        return
    try:
        st = os.lstat(path)
    except FileNotFoundError:
        st = None
    except NotADirectoryError:
        st = None  # a parent is not a directory: reported below
    if st is not None:
        if stat.S_ISLNK(st.st_mode):
            raise OutputError(errno.ELOOP, f"output {shown} is a symbolic link (to "
                              f"{os.readlink(path)!r}); refusing to write through or replace "
                              "it: give the real path", path)
        if stat.S_ISDIR(st.st_mode):
            raise _IsDirectory(errno.EISDIR, f"output {shown} is a directory; give a file name",
                               path)
        if not stat.S_ISREG(st.st_mode):
            raise OutputError(errno.EINVAL, f"output {shown} is not a regular file (a device, "
                              f"pipe or socket); the only such output accepted is {os.devnull}, "
                              "to discard it", path)
        if not overwrite:
            raise _Exists(errno.EEXIST, f"refusing to overwrite existing file {shown}; "
                          + OVERWRITE_HINT, path)
    directory = os.path.dirname(path) or "."
    if not os.path.isdir(directory):
        if os.path.lexists(directory):
            raise OutputError(errno.ENOTDIR, f"cannot write {shown}: {directory!r} is not a "
                              "directory", path)
        raise _NoDirectory(errno.ENOENT, f"cannot write {shown}: directory {directory!r} does "
                           "not exist", path)
    if not os.access(directory, os.W_OK | os.X_OK):
        raise OutputError(errno.EACCES, f"cannot write {shown}: directory {directory!r} is not "
                          "writable", path)


def check_outputs(paths, overwrite: bool = False) -> None:
    """:func:`check_output` for every path (None and ``-``, standard output, skipped); the
    same file given twice is refused too (the second write would replace the first)."""
    seen = {}
    for path in paths:
        if path is None or path == "-":
            continue
        check_output(path, overwrite)
        key = os.path.abspath(os.fspath(path))
        if key in seen and not is_discard(key):
            raise OutputError(errno.EINVAL, f"output {str(path)!r} is given twice (also as "
                              f"{str(seen[key])!r})", os.fspath(path))
        seen[key] = path


def write_atomic(path, data, overwrite: bool = False) -> None:
    """Write ``data`` to ``path`` atomically under the module's policy.

    data: bytes, str (written as UTF-8), or a callable ``data(fh)`` that writes into
    a binary file object (``np.savez``, ``fig.savefig``, ``zipfile.ZipFile``): the
    temporary file is removed whatever it raises.
    """
    path = os.fspath(path)
    check_output(path, overwrite)
    if isinstance(data, str):
        data = data.encode("utf-8")
    if is_discard(path):
        if callable(data):
            data(io.BytesIO())  # serialised all the same, so its errors surface
        return
    directory, name = os.path.split(path)
    while True:
        tmp = os.path.join(directory, f".{name}.{secrets.token_hex(6)}.tmp")
        try:
            # mode 0o666 so the umask applies as for any new file
            fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666)
            break
        except FileExistsError:
            continue
    try:
        with os.fdopen(fd, "wb") as fh:
            if callable(data):
                data(fh)
            else:
                fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        if overwrite:
            os.replace(tmp, path)
        else:
            _publish_new(tmp, path)
    finally:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass


def _publish_new(tmp, path):
    """Move ``tmp`` to ``path`` unless ``path`` exists (link() fails if it appeared meanwhile)."""
    exists = _Exists(errno.EEXIST, f"refusing to overwrite existing file {str(path)!r}; "
                     + OVERWRITE_HINT, path)
    try:
        os.link(tmp, path)
    except FileExistsError:
        raise exists from None
    except OSError:  # no hard links on this file system
        if os.path.lexists(path):
            raise exists from None
        os.replace(tmp, path)
