"""Evaluation of query batches larger than one device, sharded with ``jax.sharding``.

``evaluate_sharded(surface, face, u, v, order, control_points, devices)`` splits
the queries over a 1-D device mesh (axis ``"q"``): face, u and v are placed with
``NamedSharding(mesh, P("q"))``, the surface's tables (the Surface pytree leaves)
and the control points are replicated (``P()``), and the jitted, vmapped kernel
runs SPMD, each device evaluating its own slice; the outputs stay sharded along
``"q"``. The batch is padded to a multiple of the number of devices (with query
(0, 0, 0)) and the padding removed afterwards. Numbers are those of
``Surface.evaluate`` to the last bit on CPU (same kernel, same per-query arithmetic).

On several hosts, call ``jax.distributed.initialize()`` first on every host;
``jax.devices()`` then lists the devices of all hosts and the same call shards
over all of them (each host passes the same global query arrays, or build the
global arrays with ``jax.make_array_from_process_local_data`` and call
``evaluate_sharded_arrays``). See the README section "Batches bigger than one
device".
"""


from typing import TYPE_CHECKING


import functools

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec as P

from . import evaluate as evaluate_kernel
from .surface import _pack

from collections.abc import Sequence
from numpy.typing import ArrayLike

if TYPE_CHECKING:
    from .._eval.surface import LimitEvaluation, Surface


def query_mesh(devices: Sequence | None = None) -> Mesh:
    """A 1-D mesh with axis name "q" over ``devices`` (default: all of ``jax.devices()``)."""
    devs = np.asarray(jax.devices() if devices is None else list(devices))
    if devs.size == 0:
        raise ValueError("no devices to shard over")
    return Mesh(devs.reshape(-1), ("q",))


@functools.lru_cache(maxsize=16)
def _sharded_fn(mesh, order):
    rep = NamedSharding(mesh, P())
    q = NamedSharding(mesh, P("q"))
    qv = NamedSharding(mesh, P("q", None, None))
    qn = NamedSharding(mesh, P("q", None))

    def fn(data, X, face, u, v):
        return evaluate_kernel(data, X, face, u, v, order=order)

    return jax.jit(fn, in_shardings=(rep, rep, q, q, q), out_shardings=(qv, qn))


def evaluate_sharded_arrays(surface, X, face, u, v, order=1, mesh=None):
    """Sharded evaluation of device arrays whose length is a multiple of the mesh size.

    Returns (vals (Q, nd, 3), normal (Q, 3)) sharded along "q". No checks, no padding.
    """
    mesh = query_mesh() if mesh is None else mesh
    return _sharded_fn(mesh, int(order))(surface._engine, X, face, u, v)


def evaluate_sharded(surface: "Surface", face: ArrayLike, u: ArrayLike, v: ArrayLike, order: int = 1,
                     control_points: ArrayLike | None = None, devices: Sequence | None = None,
                     mesh: Mesh | None = None) -> "LimitEvaluation":
    """Like ``Surface.evaluate`` (same checks, same result type), queries split over devices."""
    if order not in (0, 1, 2):
        raise ValueError(f"order must be 0, 1 or 2, got {order!r}")
    X = surface._check_control_points(control_points)
    face, u, v = surface._check_queries(face, u, v)
    mesh = query_mesh(devices) if mesh is None else mesh
    ndev = mesh.devices.size
    Q = int(face.shape[0])
    if Q == 0:
        raise ValueError("no queries: face, u and v are empty")
    pad = (-Q) % ndev
    face = jnp.pad(jnp.asarray(face, jnp.int32), (0, pad))
    u = jnp.pad(jnp.asarray(u, X.dtype), (0, pad))
    v = jnp.pad(jnp.asarray(v, X.dtype), (0, pad))
    q = NamedSharding(mesh, P("q"))
    rep = NamedSharding(mesh, P())
    face, u, v = (jax.device_put(a, q) for a in (face, u, v))
    X = jax.device_put(X, rep)
    data = jax.device_put(surface._engine, rep)
    vals, normal = _sharded_fn(mesh, int(order))(data, X, face, u, v)
    if pad:
        vals, normal = vals[:Q], normal[:Q]
    return _pack(tuple(vals[:, r] for r in range(vals.shape[1])), normal, order)
