"""The pure-JAX engine on a GPU: throughput of P + D1 and of jit(value_and_grad), f32 and f64.

Run:  python benchmarks/bench_gpu.py [--sizes 1000000 10000000 100000000] [--cages spot car]

Needs a GPU visible to JAX (``pip install -e . 'jax[cuda12]'`` on the GPU machine); on a
machine without one it says so and exits with status 2. Random queries (ptex face, u, v),
after compilation (compile time reported apart), median of ``--repeats`` runs; beside
each figure, OpenSubdiv's single-threaded CPU figure for the same cage and P + D1 from
benchmarks/opensubdiv_results.md (measured on the 2-core CPU machine, not here).
"""

import argparse
import os
import re
import statistics
import sys
import time

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

import ccjax  # noqa: E402
from ccjax import builtin_cage  # noqa: E402

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)
from _machine import machine  # noqa: E402

SHAPES = os.path.join(HERE, "..", "..", "shared", "reference", "opensubdiv_shapes")
TITLES = {"car": "catmark_car", "spot": "Spot", "spot2": "Spot refined twice",
          "gregory6": "catmark_gregory_test6"}


def load(key):
    if key == "spot":
        return ccjax.read_obj(builtin_cage("spot"))
    if key == "spot2":
        return ccjax.refine(ccjax.read_obj(builtin_cage("spot")), 2).cage
    name = {"car": "catmark_car.obj", "gregory6": "catmark_gregory_test6.obj"}[key]
    return ccjax.read_obj(os.path.join(SHAPES, name), ignore_tags=True)


def osd_figure(key):
    """OpenSubdiv P+D1 M points/s at 1e6 queries from the recorded CPU comparison, or None."""
    path = os.path.join(HERE, "opensubdiv_results.md")
    if not os.path.exists(path):
        return None
    title = TITLES[key]
    section = None
    for line in open(path):
        if line.startswith("### "):
            section = line[4:]
        elif section and section.startswith(title) and line.startswith("| 1,000,000 | OpenSubdiv P+D1 |"):
            return float(re.split(r"\s*\|\s*", line)[3])
    return None


def median_time(fn, repeats):
    ts = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(fn())
        ts.append(time.perf_counter() - t0)
    return statistics.median(ts)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=[1_000_000, 10_000_000, 100_000_000])
    ap.add_argument("--cages", nargs="+", default=["spot", "car"])
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args()
    if not any(d.platform == "gpu" for d in jax.devices()):
        print(f"bench_gpu: no GPU visible to JAX (devices: {jax.devices()}); run it on a machine "
              f"with one (jax[cuda12] installed). Nothing measured.")
        sys.exit(2)
    print("machine:", machine())
    loss = jax.jit(jax.value_and_grad(
        lambda X, s, f, u, v: jnp.sum(s.evaluate(f, u, v, order=1, control_points=X).du ** 2)))
    fwd = jax.jit(lambda X, s, f, u, v: s.evaluate(f, u, v, order=1, control_points=X).du)
    print("| cage | queries | dtype | forward M pts/s | value_and_grad M pts/s | compile fwd / grad (s) "
          "| OpenSubdiv CPU P+D1 M pts/s |")
    print("|---|---|---|---|---|---|---|")
    for key in args.cages:
        cage = load(key)
        s = ccjax.Surface(cage, backend="xla")
        osd = osd_figure(key)
        rng = np.random.default_rng(0)
        for Q in args.sizes:
            f = jnp.asarray(rng.integers(0, s.num_ptex, Q), jnp.int32)
            u64 = jnp.asarray(rng.random(Q))
            v64 = jnp.asarray(rng.random(Q))
            for dt in (jnp.float32, jnp.float64):
                X = jnp.asarray(cage.vertices, dt)
                u, v = u64.astype(dt), v64.astype(dt)
                t0 = time.perf_counter()
                jax.block_until_ready(fwd(X, s, f, u, v))
                c_f = time.perf_counter() - t0
                t0 = time.perf_counter()
                jax.block_until_ready(loss(X, s, f, u, v))
                c_g = time.perf_counter() - t0
                tf = median_time(lambda: fwd(X, s, f, u, v), args.repeats)
                tg = median_time(lambda: loss(X, s, f, u, v), args.repeats)
                print(f"| {TITLES[key]} | {Q:,} | {np.dtype(dt).name} | {Q / tf / 1e6:.1f} | "
                      f"{Q / tg / 1e6:.1f} | {c_f - tf:.1f} / {c_g - tg:.1f} | "
                      f"{'n/a' if osd is None else f'{osd:.2f}'} |", flush=True)


if __name__ == "__main__":
    main()
