"""The native CPU kernel (C++17 through jax.ffi); see ``grid_kernel`` in ``kernel``.

Placeholder until the extension lands: ``available()`` is False and every Surface runs the
pure-XLA kernel.
"""

import os

import jax


def available() -> bool:
    return False


def resolve_backend(backend):
    """The backend a Surface runs: the argument, else $CCJAX_BACKEND, else native where it
    is built and the default device is a CPU, else xla."""
    if backend is None:
        backend = os.environ.get("CCJAX_BACKEND") or None
    if backend is None:
        return "native" if available() and jax.default_backend() == "cpu" else "xla"
    if backend not in ("xla", "native"):
        raise ValueError(f"backend must be 'xla' or 'native', got {backend!r}")
    if backend == "native" and not available():
        raise ValueError("the native backend is not built in this installation (see the README: "
                         "a C++17 compiler and cmake at install time); use backend='xla'")
    return backend


def grid_kernel(*args, **kw):
    raise RuntimeError("the native kernel is not built")
