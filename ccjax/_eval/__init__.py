"""The evaluation engine: one kernel for every call (concrete, traced, grad, vmap, sharded).

Layers, bottom up:

* ``data``: host-side packing of a PatchPlan into device arrays (``EngineData``): per
  eigen configuration the grid stencils G_(n,k) J^(n-1) T^-1 for levels 1..L, unpadded.
* ``kernel``: the grid kernel (face, u, v) -> P, Du, Dv, ... as one bicubic evaluation
  against a 4x4 control grid per query (pure XLA; ``native`` is the C++ twin).
* ``engine``: control points -> grids, the kernel, the few queries deeper than level L
  (exact eigen expansion inside the same jitted graph), normals. ``evaluate`` is the one
  internal entry that apps, fitting, integrals and the sharded path call.
"""

from .data import EngineData, build_engine_data
from .engine import evaluate, evaluate_jit, points, query_weights

__all__ = ["EngineData", "build_engine_data", "evaluate", "evaluate_jit", "points", "query_weights"]
