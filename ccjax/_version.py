"""The installed distribution's version (pyproject.toml is the one place it is written)."""

try:
    from importlib.metadata import PackageNotFoundError, version as _version

    __version__ = _version("ccjax")
except PackageNotFoundError:  # a source tree on sys.path without an install
    __version__ = "0+unknown"
