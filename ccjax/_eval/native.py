"""The native CPU kernel (C++17 through jax.ffi); see ``grid_kernel`` in ``kernel``.

``grid_kernel`` takes the arguments of ``kernel.grid_kernel`` and returns the same
``(vals (Q, nd, 3), flag (Q,) int32)`` (to round-off), computed by the extension
``ccjax._eval._native`` (csrc/native.cc), threaded across queries ($CCJAX_NATIVE_THREADS
threads, default the hardware concurrency).

Derivatives (``jax.custom_jvp``, so jit, grad, jacfwd, jacrev and vmap compose):

* in (grids, lp): the values are linear in them; the tangent is ``w . dgrids[gid] + dlp[lpi]``
  with the per-query grid row ``gid``, limit-point index ``lpi`` and weights ``w`` (Q, nd,
  16) from the native weights kernel, a gather and an einsum in JAX, which JAX transposes
  for reverse mode;
* in (u, v): d/du of the order-o rows are order-(o + 1) rows (the kernel evaluates up to
  order 6 internally; above that every derivative of a bicubic piece vanishes), so every
  order of (u, v)-derivatives is available; deep / at-vertex queries have zero (u,
  v)-derivatives;
* cell_f, cell_i and face are constants (no derivative).

Under vmap the FFI calls see leading batch dimensions (``vmap_method="expand_dims"``),
which the C++ side broadcasts.
"""

import functools
import os

import jax
import jax.numpy as jnp
import numpy as np
from jax.custom_derivatives import SymbolicZero

try:
    from . import _native
except ImportError:  # built without a C++ compiler, or CCJAX_NATIVE=OFF
    _native = None

# Highest order the kernel evaluates. Orders 3..6 are internal: the (u, v)-derivatives of the
# order-2 rows (a bicubic piece's derivatives d^(a+b)/ds^a dt^b vanish for a > 3 or b > 3,
# so every (u, v)-derivative above order 6 is zero).
MAX_ORDER = 6


def available() -> bool:
    """Whether the native extension is built (and importable) in this installation."""
    return _native is not None


def num_threads() -> int | None:
    """Threads a native kernel call uses ($CCJAX_NATIVE_THREADS, else the hardware
    concurrency); None where the extension is not built."""
    return _native.num_threads() if _native is not None else None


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


@functools.cache
def _register():
    if _native is None:
        raise RuntimeError("the native kernel is not built in this installation; use backend='xla'")
    for name, capsule in _native.registrations().items():
        jax.ffi.register_ffi_target(name, capsule, platform="cpu")
    return True


# --------------------------------------------------------------------------- derivative rows

def rows(order: int):
    """(a, b) of every output row (d^(a + b) / du^a dv^b), in the kernel's order."""
    return [(n - b, b) for n in range(order + 1) for b in range(n + 1)]


@functools.cache
def _next_rows(order: int):
    """Indices in rows(order + 1) of d/du and d/dv of every row of rows(order)."""
    nxt = {ab: i for i, ab in enumerate(rows(order + 1))}
    ru = np.array([nxt[(a + 1, b)] for a, b in rows(order)], np.int32)
    rv = np.array([nxt[(a, b + 1)] for a, b in rows(order)], np.int32)
    return ru, rv


def _is_zero(t):
    return isinstance(t, SymbolicZero)


def _suffix(dtype):
    dtype = jnp.dtype(dtype)
    if dtype == jnp.float64:
        return "f64"
    if dtype == jnp.float32:
        return "f32"
    raise TypeError(f"the native kernel runs float32 or float64, got {dtype}")


def _float0(x):
    return np.zeros(x.shape, dtype=jax.dtypes.float0)


def _uv_tangent(nxt, order, du, dv):
    """d vals = vals_u du + vals_v dv from the order-(order + 1) rows ``nxt``."""
    if order == MAX_ORDER:  # the derivatives of order MAX_ORDER + 1 are zero
        nxt = jnp.concatenate([nxt, jnp.zeros((nxt.shape[0], order + 2) + nxt.shape[2:],
                                              nxt.dtype)], axis=1)
    ru, rv = _next_rows(order)
    shape = (-1,) + (1,) * (nxt.ndim - 1)
    t = None
    for r, d in ((ru, du), (rv, dv)):
        if not _is_zero(d):
            term = nxt[:, r] * d.reshape(shape)
            t = term if t is None else t + term
    return t


# --------------------------------------------------------------------------- FFI calls
# static = (grid, levels, num_regular, order)

def _ffi_values(static, cell_f, cell_i, face, grids, lp, u, v):
    grid, levels, num_regular, order = static
    dtype = grids.dtype
    out = (jax.ShapeDtypeStruct((face.shape[0], len(rows(order)), 3), dtype),
           jax.ShapeDtypeStruct(face.shape, jnp.int32))
    call = jax.ffi.ffi_call("ccjax_grid_" + _suffix(dtype), out, vmap_method="expand_dims")
    return call(cell_f, cell_i, grids, lp, face, u, v, grid=np.int64(grid),
                levels=np.int64(levels), num_regular=np.int64(num_regular), order=np.int64(order))


def _ffi_weights(static, sizes, cell_f, cell_i, face, u, v):
    grid, levels, num_regular, order = static
    num_grids, num_lp = sizes
    dtype = u.dtype
    out = (jax.ShapeDtypeStruct(face.shape, jnp.int32),
           jax.ShapeDtypeStruct(face.shape, jnp.int32),
           jax.ShapeDtypeStruct((face.shape[0], len(rows(order)), 16), dtype))
    call = jax.ffi.ffi_call("ccjax_weights_" + _suffix(dtype), out, vmap_method="expand_dims")
    return call(cell_f, cell_i, face, u, v, grid=np.int64(grid), levels=np.int64(levels),
                num_regular=np.int64(num_regular), num_grids=np.int64(num_grids),
                num_limit_points=np.int64(num_lp), order=np.int64(order))


def _with_order(static, order):
    return static[:3] + (order,)


@functools.partial(jax.custom_jvp, nondiff_argnums=(0, 1))
def _weights(static, sizes, cell_f, cell_i, face, u, v):
    """(gid (Q,), lpi (Q,), w (Q, nd, 16)): the values' linear map in (grids, lp)."""
    return _ffi_weights(static, sizes, cell_f, cell_i, face, u, v)


def _weights_jvp(static, sizes, primals, tangents):
    cell_f, cell_i, face, u, v = primals
    du, dv = tangents[3:]
    order = static[3]
    if _is_zero(du) and _is_zero(dv):
        gid, lpi, w = _weights(static, sizes, *primals)
        dw = jnp.zeros_like(w)
    elif order == MAX_ORDER:
        gid, lpi, w = _weights(static, sizes, *primals)
        dw = _uv_tangent(w, order, du, dv)
    else:
        gid, lpi, wn = _weights(_with_order(static, order + 1), sizes, *primals)
        w = wn[:, :len(rows(order))]
        dw = _uv_tangent(wn, order, du, dv)
    return (gid, lpi, w), (_float0(gid), _float0(lpi), dw)


_weights.defjvp(_weights_jvp, symbolic_zeros=True)


@functools.partial(jax.custom_jvp, nondiff_argnums=(0,))
def _values(static, cell_f, cell_i, face, grids, lp, u, v):
    return _ffi_values(static, cell_f, cell_i, face, grids, lp, u, v)


def _values_jvp(static, primals, tangents):
    cell_f, cell_i, face, grids, lp, u, v = primals
    dg, dl, du, dv = tangents[3:]
    order = static[3]
    t = None
    if _is_zero(du) and _is_zero(dv):
        vals, flag = _values(static, *primals)
    else:
        if order == MAX_ORDER:
            vals, flag = _values(static, *primals)
            nxt = vals
        else:
            nxt, flag = _values(_with_order(static, order + 1), *primals)
            vals = nxt[:, :len(rows(order))]
        t = _uv_tangent(nxt, order, du, dv)
    if not (_is_zero(dg) and _is_zero(dl)):
        sizes = (grids.shape[0], lp.shape[0])
        gid, lpi, w = _weights(static, sizes, cell_f, cell_i, face, u, v)
        tl = jnp.zeros_like(vals)
        if not _is_zero(dg):
            tl = jnp.einsum("qrs,qsc->qrc", w, dg[gid].reshape(-1, 16, 3))
        if not _is_zero(dl):
            dlp = jnp.where((lpi >= 0)[:, None], dl[jnp.maximum(lpi, 0)], 0.0)
            tl = tl.at[:, 0, :].add(dlp)
        t = tl if t is None else t + tl
    if t is None:
        t = jnp.zeros_like(vals)
    return (vals, flag), (t, _float0(flag))


_values.defjvp(_values_jvp, symbolic_zeros=True)


def grid_kernel(cell_f, cell_i, grids, lp, face, u, v, *, grid: int, levels: int,
                num_regular: int, order: int):
    """(vals (Q, nd, 3), flag (Q,) int32), as ``kernel.grid_kernel``, in the dtype of grids."""
    if order not in (0, 1, 2):
        raise ValueError(f"order must be 0, 1 or 2, got {order!r}")
    _register()
    dtype = grids.dtype
    _suffix(dtype)
    static = (int(grid), int(levels), int(num_regular), int(order))
    return _values(static, jnp.asarray(cell_f).astype(dtype), jnp.asarray(cell_i, jnp.int32),
                   jnp.asarray(face, jnp.int32), grids, jnp.asarray(lp).astype(dtype),
                   jnp.asarray(u).astype(dtype), jnp.asarray(v).astype(dtype))
