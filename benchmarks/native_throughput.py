"""Throughput of the grid kernel backends: 1e6 random queries on Spot, position + first
derivatives (order 1), float64, after compilation; the full engine.evaluate and the kernel alone.

    python benchmarks/native_throughput.py                  # all threads
    CCJAX_NATIVE_THREADS=1 taskset -c 0 python benchmarks/native_throughput.py   # one thread
"""

import time
from importlib import resources

import jax
import jax.numpy as jnp
import numpy as np

jax.config.update("jax_enable_x64", True)

import ccjax  # noqa: E402
from ccjax._eval import engine, kernel, native  # noqa: E402


def best(fn, *args, reps=3):
    jax.block_until_ready(fn(*args))  # compile
    times = []
    for _ in range(reps):
        t = time.perf_counter()
        jax.block_until_ready(fn(*args))
        times.append(time.perf_counter() - t)
    return min(times)


def main(Q=1_000_000, order=1):
    cage = ccjax.read_obj(str(resources.files("ccjax") / "_data" / "cages" / "spot.obj"))
    rng = np.random.default_rng(0)
    print(ccjax.backend_info())
    for backend in ("xla", "native"):
        s = ccjax.Surface(cage, backend=backend)
        ed = s._engine
        X = jnp.asarray(cage.vertices)
        f = jnp.asarray(rng.integers(0, s.num_ptex, Q), jnp.int32)
        u, v = jnp.asarray(rng.random(Q)), jnp.asarray(rng.random(Q))
        t_eval = best(lambda *a: engine.evaluate_jit(*a, order=order), ed, X, f, u, v)
        grids, lp, _ = engine.build_grids(ed, X)
        kfn = native.grid_kernel if backend == "native" else kernel.grid_kernel
        kj = jax.jit(lambda *a: kfn(*a, grid=ed.grid, levels=ed.levels,
                                     num_regular=ed.num_regular, order=order))
        t_k = best(kj, ed.cell_f, ed.cell_i, grids, lp, f, u, v, ed.leaf_deep)
        print(f"{backend:6s}: evaluate {t_eval * 1e3:7.1f} ms ({Q / t_eval / 1e6:5.2f} M/s), "
              f"kernel {t_k * 1e3:7.1f} ms ({Q / t_k / 1e6:5.2f} M/s)")


if __name__ == "__main__":
    main()
