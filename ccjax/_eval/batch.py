"""Batching: the one padding rule for jitted calls, and evaluation in padded chunks.

Every new batch shape costs a compilation (seconds on a small CPU), every padded query costs
a kernel evaluation. ``bucket`` rounds a batch up to 1024 queries, or above that to the next
of four sizes per octave (2^k times 1, 1.25, 1.5, 1.75): at most 25 % padding and a handful
of shapes. Host-side loops over many queries go through ``pieces``: ``CHUNK``-sized pieces,
the last one padded to a power of four (at most ``len(LADDER)`` shapes, whatever the sizes a
loop meets: a Newton loop whose active set shrinks call by call compiles four kernels, not
one per size; the price, at most 4x padding of the last piece, is a few ms of evaluation
against seconds per compilation), so a million queries compile at most two shapes.
"""

import jax
import jax.numpy as jnp
import numpy as np

from .._mesh import progress as _progress
from .engine import evaluate_jit

#: queries per jitted call of a chunked loop (a bucket size itself)
CHUNK = 65536
#: the smallest bucket
MIN_BUCKET = 1024
#: the padded sizes of ``pieces``: powers of four from MIN_BUCKET, and CHUNK
LADDER = (1024, 4096, 16384, 65536)


def bucket(n: int) -> int:
    """The padded size of a batch of n queries (see the module docstring)."""
    n = int(n)
    if n <= MIN_BUCKET:
        return MIN_BUCKET
    step = 1 << (n - 1).bit_length() - 3  # a quarter of the octave [2^(k-1), 2^k)
    return -(-n // step) * step


def pieces(n: int):
    """(start, end, padded size) of the pieces a host loop over n queries evaluates: CHUNK
    queries each, the last padded to the smallest LADDER size that holds it (at most 4x
    padding, on a piece below CHUNK)."""
    out = []
    for s in range(0, max(int(n), 1), CHUNK):
        e = min(int(n), s + CHUNK)
        out.append((s, e, next((b for b in LADDER if e - s <= b <= CHUNK), CHUNK)))
    return out


def pad(a, size: int, fill=0) -> np.ndarray:
    """a (host array) padded along its first axis to ``size`` rows of ``fill``."""
    a = np.asarray(a)
    if a.shape[0] == size:
        return a
    extra = np.full((size - a.shape[0],) + a.shape[1:], fill, dtype=a.dtype)
    return np.concatenate([a, extra])


def chunked(fn, face, u, v, *, what="evaluated"):
    """``fn(face, u, v)`` (a jitted function of padded device arrays returning a pytree of
    (B, ...) arrays) over the queries in ``pieces``, padded with (0, 0.5, 0.5) queries; the
    results as NumPy arrays cut to the Q queries. Progress lines (``_mesh.progress``) say how
    far a long run is."""
    face = np.asarray(face, np.int32).reshape(-1)
    u = np.asarray(u, np.float64).reshape(-1)
    v = np.asarray(v, np.float64).reshape(-1)
    Q = face.size
    parts = []
    progress = _progress.start(what, Q)
    for s, e, size in pieces(Q):
        out = fn(jnp.asarray(pad(face[s:e], size)), pad(u[s:e], size, 0.5),
                 pad(v[s:e], size, 0.5))
        parts.append(jax.tree_util.tree_map(lambda a, n=e - s: np.asarray(a)[:n], out))
        progress.update(e)
    progress.close()
    if len(parts) == 1:
        return parts[0]
    return jax.tree_util.tree_map(lambda *a: np.concatenate(a), *parts)


def evaluate_chunked(surface, X, face, u, v, order: int = 1):
    """The engine at many host queries, in padded chunks: (vals (Q, nd, 3), normal (Q, 3))
    float64 NumPy arrays (whatever the control points' dtype). No range checks here (callers build valid queries); u, v outside [0, 1]
    extrapolate."""
    dt = X.dtype
    Q = np.asarray(face).size
    if Q == 0:
        return np.empty((0, (1, 3, 6)[order], 3)), np.empty((0, 3))
    vals, normal = chunked(lambda f, uu, vv: evaluate_jit(surface._engine, X, f,
                                                          jnp.asarray(uu, dt), jnp.asarray(vv, dt),
                                                          order=order), face, u, v)
    return np.asarray(vals, np.float64), np.asarray(normal, np.float64)
