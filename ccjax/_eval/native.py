"""The native CPU kernel (C++17 through jax.ffi); see ``grid_kernel`` in ``kernel``.

``grid_kernel`` takes the arguments of ``kernel.grid_kernel`` and returns the same
``(vals (Q, nd, 3), flag (Q,) int32, normal (Q, 3))`` (to round-off), computed by the extension
``ccjax._eval._native`` (csrc/native.cc), threaded across queries ($CCJAX_NATIVE_THREADS
threads, default the hardware concurrency). The extension writes each row of vals (position,
d/du, d/dv, ...) to a buffer of its own; ``as_rows=True`` returns them as they are, a tuple
of (Q, 3) arrays (the engine's path into ``Surface.evaluate``'s fields), else stacked.

Derivatives (``jax.custom_jvp``, so jit, grad, jacfwd, jacrev and vmap compose):

* in (grids, lp): the values are linear in them; the tangent is the kernel itself applied to
  the tangents (``_linear_p``, a primitive), whose transpose for reverse mode is the native
  transpose kernel (``ccjax_grid_t``: each query's weights recomputed and accumulated into
  thread-private copies of the cotangent grids, summed at the end);
* in (u, v): d/du of the order-o rows are order-(o + 1) rows (the kernel evaluates up to
  order 6 internally; above that every derivative of a bicubic piece vanishes), so every
  order of (u, v)-derivatives is available; deep / at-vertex queries have zero (u,
  v)-derivatives;
* the normal (computed in the same pass): its tangent is the JVP of ``kernel.unit_normals``
  of du, dv with the values' tangent (JAX, only when differentiated);
* cell_f, cell_i, deep and face are constants (no derivative).

Under vmap the FFI calls see leading batch dimensions (``vmap_method="expand_dims"``),
which the C++ side broadcasts.
"""

import functools
import os

import jax
import jax.numpy as jnp
import numpy as np
from jax.custom_derivatives import SymbolicZero
try:  # jax.extend.core.Primitive (the supported home of Primitive) from jax 0.4.3x
    from jax.extend.core import Primitive
except ImportError:  # pragma: no cover
    from jax.core import Primitive
from jax.interpreters import ad, batching, mlir

from .kernel import unit_normals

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


def backend_info() -> dict:
    """Which evaluation kernel runs: ``default`` ('native' or 'xla': what ``Surface(cage)``
    picks now, honouring $CCJAX_BACKEND), ``native_built`` (whether the C++ extension is
    installed), ``threads`` (threads per native kernel call, $CCJAX_NATIVE_THREADS or the
    hardware concurrency; None without the extension), ``device`` (JAX's default backend)."""
    try:
        default = resolve_backend(None)
    except ValueError as exc:  # CCJAX_BACKEND names a backend that is not available
        default = f"invalid ({exc})"
    return {"default": default, "native_built": available(), "threads": num_threads(),
            "device": jax.default_backend()}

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
    """A symbolic zero tangent: custom_jvp's (SymbolicZero) or a primitive rule's (ad.Zero)."""
    return isinstance(t, SymbolicZero) or type(t) is ad.Zero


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
    """d vals = vals_u du + vals_v dv (a tuple of rows) from the order-(order + 1) rows
    ``nxt`` (a tuple of (..., Q, 3); at MAX_ORDER the order-MAX_ORDER rows, the next ones
    being zero), du, dv (..., Q) (symbolic zeros skipped); None where both are zero."""
    if _is_zero(du) and _is_zero(dv):
        return None
    ru, rv = _next_rows(order)
    terms = [[nxt[rr[i]] * d[..., None] for rr, d in ((ru, du), (rv, dv))
              if not _is_zero(d) and rr[i] < len(nxt)] for i in range(len(rows(order)))]
    zero = jnp.zeros_like(nxt[0])
    return tuple(sum(t[1:], t[0]) if t else zero for t in terms)


# --------------------------------------------------------------------------- FFI calls
# static = (grid, levels, num_regular, order)

def _ffi_values(static, cell_f, cell_i, deep, face, grids, lp, u, v):
    """(vals, flag, normal) of the grid kernel, vals a tuple of its nd rows (..., Q, 3) (the
    kernel writes each row to its own buffer: the caller's fields need no copies); operands
    may carry leading batch dimensions that broadcast (under vmap the FFI call adds them
    itself: "expand_dims")."""
    grid, levels, num_regular, order = static
    dtype = grids.dtype
    bs = _batch_shape([a.shape for a in (grids, lp, cell_f, cell_i, deep, face, u, v)])
    Q = face.shape[-1]
    out = ((jax.ShapeDtypeStruct(bs + (Q,), jnp.int32), jax.ShapeDtypeStruct(bs + (Q, 3), dtype))
           + (jax.ShapeDtypeStruct(bs + (Q, 3), dtype),) * len(rows(order)))
    call = jax.ffi.ffi_call("ccjax_grid_" + _suffix(dtype), out, vmap_method="expand_dims")
    flag, normal, *vals = call(cell_f, cell_i, deep, grids, lp, face, u, v, grid=np.int64(grid),
                               levels=np.int64(levels), num_regular=np.int64(num_regular),
                               order=np.int64(order))
    return tuple(vals), flag, normal


def _stacked(vals):
    return jnp.stack(vals, axis=-2)


def _with_order(static, order):
    return static[:3] + (order,)


# --------------------------------------------------------------------------- the linear map
# The values are linear in (grids, lp): vals = A(u, v) (grids, lp). ``_linear_p`` is that
# map as a primitive, so that reverse mode transposes it with the native transpose kernel
# (ccjax_grid_t: one pass, thread-private accumulators) instead of XLA's serial scatter-add
# of per-query weights. Operands: (dg, dl, cell_f, cell_i, deep, face, u, v), each with
# leading batch dimensions that broadcast (the FFI handlers' convention).

_RANKS = (2, 2, 2, 2, 1, 1, 1, 1)  # core rank of each operand
_typeof = getattr(jax, "typeof", None) or jax.core.get_aval  # jax.typeof from jax 0.6
_linear_p = Primitive("ccjax_grid_linear")


def _batch_shape(shapes):
    return tuple(np.broadcast_shapes(*(sh[:len(sh) - r] for sh, r in zip(shapes, _RANKS))))


def _linear_abstract(*avals, static):
    bs = _batch_shape([a.shape for a in avals])
    return jax.core.ShapedArray(bs + (avals[5].shape[-1], len(rows(static[3])), 3), avals[0].dtype)


def _linear_impl(dg, dl, cell_f, cell_i, deep, face, u, v, *, static):
    return _stacked(_ffi_values(static, cell_f, cell_i, deep, face, dg, dl, u, v)[0])


def _ffi_transpose(static, ct, gshape, lshape, cell_f, cell_i, deep, face, u, v):
    """(dgrids, dlp) = the transpose of the linear map applied to ct, summed to the shapes
    (batch dimensions included) of the operands dg, dl."""
    grid, levels, num_regular, order = static
    bs = ct.shape[:-3]
    out = (jax.ShapeDtypeStruct(bs + tuple(gshape[-2:]), ct.dtype),
           jax.ShapeDtypeStruct(bs + tuple(lshape[-2:]), ct.dtype))
    call = jax.ffi.ffi_call("ccjax_grid_t_" + _suffix(ct.dtype), out, vmap_method="expand_dims")
    dgt, dlt = call(cell_f, cell_i, deep, face, u, v, ct, grid=np.int64(grid),
                    levels=np.int64(levels), num_regular=np.int64(num_regular),
                    order=np.int64(order))

    def fit(x, shape):  # sum the broadcast batch dimensions away
        extra = x.ndim - len(shape)
        x = jnp.sum(x, axis=tuple(range(extra))) if extra else x
        axes = tuple(i for i, n in enumerate(shape[:-2]) if n == 1 and x.shape[i] != 1)
        return jnp.sum(x, axis=axes, keepdims=True) if axes else x

    return fit(dgt, gshape), fit(dlt, lshape)


def _linear_transpose(ct, dg, dl, cell_f, cell_i, deep, face, u, v, *, static):
    consts = (cell_f, cell_i, deep, face, u, v)
    assert not any(ad.is_undefined_primal(c) for c in consts)
    gaval = dg.aval if ad.is_undefined_primal(dg) else _typeof(dg)
    laval = dl.aval if ad.is_undefined_primal(dl) else _typeof(dl)
    if _is_zero(ct):
        dgt, dlt = ad.Zero(gaval), ad.Zero(laval)
    else:
        dgt, dlt = _ffi_transpose(static, ct, gaval.shape, laval.shape, *consts)
    return (dgt if ad.is_undefined_primal(dg) else None,
            dlt if ad.is_undefined_primal(dl) else None) + (None,) * 6


def _linear_jvp(primals, tangents, *, static):
    """Linear in (dg, dl); in (u, v) through the next order's rows, as the values."""
    dg, dl, cell_f, cell_i, deep, face, u, v = primals
    tdg, tdl, *_, tu, tv = tangents
    consts = (cell_f, cell_i, deep, face)
    out = _linear_p.bind(*primals, static=static)
    t = None
    if not (_is_zero(tdg) and _is_zero(tdl)):
        t = _linear_p.bind(ad.instantiate_zeros(tdg), ad.instantiate_zeros(tdl), *consts, u, v,
                           static=static)
    if not (_is_zero(tu) and _is_zero(tv)):
        order = static[3]
        nxt = out if order == MAX_ORDER else _linear_p.bind(
            dg, dl, *consts, u, v, static=_with_order(static, order + 1))
        tt = _stacked(_uv_tangent(tuple(nxt[..., r, :] for r in range(nxt.shape[-2])),
                                  order, tu, tv))
        t = tt if t is None else t + tt
    return out, (ad.Zero(_typeof(out)) if t is None else t)


def _linear_batch(args, dims, *, static):
    """Batch dimension to the front of every operand; the earlier batch dimensions
    right-aligned to a common rank, so that they broadcast as the handlers expect."""
    old = [a.ndim - r - (d is not None) for a, d, r in zip(args, dims, _RANKS)]
    R = max(old)
    moved = []
    for a, d, r, o in zip(args, dims, _RANKS, old):
        if d is None:
            a = a.reshape((1,) * (R - o + 1) + a.shape)
        else:
            a = jnp.moveaxis(a, d, 0)
            a = a.reshape(a.shape[:1] + (1,) * (R - o) + a.shape[1:])
        moved.append(a)
    return _linear_p.bind(*moved, static=static), 0


_linear_p.def_impl(_linear_impl)
_linear_p.def_abstract_eval(_linear_abstract)
mlir.register_lowering(_linear_p, mlir.lower_fun(_linear_impl, multiple_results=False),
                       platform="cpu")
ad.primitive_jvps[_linear_p] = _linear_jvp
ad.primitive_transposes[_linear_p] = _linear_transpose
batching.primitive_batchers[_linear_p] = _linear_batch


@functools.partial(jax.custom_jvp, nondiff_argnums=(0,))
def _values(static, cell_f, cell_i, deep, face, grids, lp, u, v):
    return _ffi_values(static, cell_f, cell_i, deep, face, grids, lp, u, v)


def _values_jvp(static, primals, tangents):
    cell_f, cell_i, deep, face, grids, lp, u, v = primals
    dg, dl, du, dv = tangents[4:]
    order = static[3]
    nd = len(rows(order))
    t = None
    if _is_zero(du) and _is_zero(dv):
        vals, flag, normal = _values(static, *primals)
    else:
        if order == MAX_ORDER:
            vals, flag, normal = _values(static, *primals)
            nxt = vals
        else:
            nxt, flag, normal = _values(_with_order(static, order + 1), *primals)
            vals = nxt[:nd]
        t = _uv_tangent(nxt, order, du, dv)
    if not (_is_zero(dg) and _is_zero(dl)):
        tl = _linear_p.bind(jnp.zeros_like(grids) if _is_zero(dg) else dg,
                            jnp.zeros_like(lp) if _is_zero(dl) else dl,
                            cell_f, cell_i, deep, face, u, v, static=static)
        tl = tuple(tl[..., r, :] for r in range(nd))
        t = tl if t is None else tuple(a + b for a, b in zip(t, tl))
    if t is None:
        t = tuple(jnp.zeros_like(r) for r in vals)
    if order >= 1:
        tn = jax.jvp(unit_normals, (vals[1], vals[2]), (t[1], t[2]))[1]
    else:
        tn = jnp.zeros_like(normal)
    return (vals, flag, normal), (t, _float0(flag), tn)


_values.defjvp(_values_jvp, symbolic_zeros=True)


def grid_kernel(cell_f, cell_i, grids, lp, face, u, v, deep, *, grid: int, levels: int,
                num_regular: int, order: int, as_rows: bool = False):
    """(vals (Q, nd, 3), flag (Q,) int32, normal (Q, 3)), as ``kernel.grid_kernel``, in the
    dtype of grids; as_rows: vals as a tuple of its nd rows (Q, 3), without the copy that
    stacks them."""
    if order not in (0, 1, 2):
        raise ValueError(f"order must be 0, 1 or 2, got {order!r}")
    _register()
    dtype = grids.dtype
    _suffix(dtype)
    static = (int(grid), int(levels), int(num_regular), int(order))
    vals, flag, normal = _values(
        static, jnp.asarray(cell_f).astype(dtype), jnp.asarray(cell_i, jnp.int32),
        jnp.asarray(deep).astype(dtype), jnp.asarray(face, jnp.int32), grids,
        jnp.asarray(lp).astype(dtype), jnp.asarray(u).astype(dtype), jnp.asarray(v).astype(dtype))
    return (vals if as_rows else _stacked(vals)), flag, normal


# --------------------------------------------------------------------------- sparse M
# points = M X (engine.points): M (n, V) in CSR, a constant of the Surface; linear in X, so
# the JVP is the same product and the transpose is M^T ct (the native scatter with
# thread-private accumulators, not XLA's serial scatter-add). Under vmap the batch axis
# becomes more columns of X.

_spmv_p = Primitive("ccjax_spmv")


def _spmv_abstract(x, indptr, indices, data, *, rows, transpose):
    return jax.core.ShapedArray((rows, x.shape[1]), x.dtype)


def _spmv_impl(x, indptr, indices, data, *, rows, transpose):
    out = jax.ShapeDtypeStruct((rows, x.shape[1]), x.dtype)
    call = jax.ffi.ffi_call("ccjax_spmv_" + _suffix(x.dtype), out)
    return call(indptr, indices, data, x, transpose=np.int64(transpose))


def _spmv_jvp(primals, tangents, *, rows, transpose):
    x, *csr = primals
    out = _spmv_p.bind(x, *csr, rows=rows, transpose=transpose)
    tx = tangents[0]
    if _is_zero(tx):
        return out, ad.Zero(_typeof(out))
    return out, _spmv_p.bind(tx, *csr, rows=rows, transpose=transpose)


def _spmv_transpose(ct, x, indptr, indices, data, *, rows, transpose):
    assert ad.is_undefined_primal(x) and not any(
        ad.is_undefined_primal(a) for a in (indptr, indices, data))
    if _is_zero(ct):
        return ad.Zero(x.aval), None, None, None
    return _spmv_p.bind(ct, indptr, indices, data, rows=x.aval.shape[0],
                        transpose=not transpose), None, None, None


def _spmv_batch(args, dims, *, rows, transpose):
    x, *csr = args
    if any(d is not None for d in dims[1:]):
        raise NotImplementedError("the plan's sparse matrix cannot be batched")
    x = jnp.moveaxis(x, dims[0], -1)  # (R, C, B)
    R, C, B = x.shape
    y = _spmv_p.bind(x.reshape(R, C * B), *csr, rows=rows, transpose=transpose)
    return y.reshape(rows, C, B), 2


_spmv_p.def_impl(_spmv_impl)
_spmv_p.def_abstract_eval(_spmv_abstract)
mlir.register_lowering(_spmv_p, mlir.lower_fun(_spmv_impl, multiple_results=False),
                       platform="cpu")
ad.primitive_jvps[_spmv_p] = _spmv_jvp
ad.primitive_transposes[_spmv_p] = _spmv_transpose
batching.primitive_batchers[_spmv_p] = _spmv_batch


def spmv(indptr, indices, data, X, rows: int, transpose: bool = False):
    """M X for M (rows, V) in CSR (int32 indptr (rows + 1,), indices (nnz,); data (nnz,) in
    the dtype of X, float32 or float64) and X (V, C); ``transpose``: M^T X for X (n, C), M's
    n rows in CSR and its ``rows`` columns (thread-private accumulators, no serial
    scatter-add). Differentiable in X (the transpose runs natively too), vmappable over X."""
    _register()
    # an array made with x64 on keeps float64 when x64 is turned off; jnp casts to the
    # canonical dtype (float32 then): X and data must agree for the handler
    X = jnp.asarray(X, jax.dtypes.canonicalize_dtype(X.dtype))
    _suffix(X.dtype)
    return _spmv_p.bind(X, jnp.asarray(indptr, jnp.int32), jnp.asarray(indices, jnp.int32),
                        jnp.asarray(data).astype(X.dtype), rows=int(rows),
                        transpose=bool(transpose))
