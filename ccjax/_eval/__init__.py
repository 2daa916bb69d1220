"""The evaluation layer: one engine for every call (concrete, traced, grad, vmap, sharded).

Modules, bottom up:

* ``bspline``: the bicubic B-spline weights; ``plan_rows`` / ``plan``: the host-side patch
  plan (every ptex face a quadtree of REGULAR and EIGEN leaves, rows of one sparse matrix).
* ``eigenbasis``: the per-query eigen expansion (Stam / Jordan form) and its layout; the
  exact path of the deepest queries and the integrals' ring engine use it.
* ``data``: host-side packing of a PatchPlan into device arrays (``EngineData``): per
  eigen configuration the grid stencils G_(n,k) J^(n-1) T^-1 for levels 1..L, unpadded.
* ``kernel``: the grid kernel (face, u, v) -> P, Du, Dv, ... as one bicubic evaluation
  against a 4x4 control grid per query (pure XLA; ``native`` is the C++ twin).
* ``engine``: control points -> grids, the kernel, the few queries deeper than level L
  (exact eigen expansion inside the same jitted graph), normals. ``evaluate`` is the one
  internal entry that apps, fitting, integrals and the sharded path call; ``batch`` pads
  and chunks host-side batches for it.
* ``surface``: ``Surface`` (a pytree), ``LimitEvaluation``, ``LimitStencils``;
  ``sharding``: the multi-device path.
"""

from .data import EngineData, build_engine_data
from .engine import evaluate, evaluate_jit, points, points_t, query_weights, weights_products

__all__ = ["EngineData", "build_engine_data", "evaluate", "evaluate_jit", "points", "points_t",
           "query_weights", "weights_products"]
