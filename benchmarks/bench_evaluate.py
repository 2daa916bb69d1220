"""Throughput of ccjax's evaluator: points/second after compilation, compile time apart.

Cage: Spot refined once (many extraordinary vertices: interior valences 3, 5, 6 and
the n-gon centres). Random queries (ptex face, u, v) at batch sizes 1e5 and 1e6, for
positions (order 0) and positions + first derivatives (order 1), float64 and float32.
Side by side in the same run: a naive reference, a Python loop that calls
``surface.evaluate`` once per point (measured on a small batch and reported per point),
so the ratio is measured, not assumed.

Run:  python benchmarks/bench_evaluate.py [--sizes 100000 1000000] [--repeats 5]
"""

import argparse
import statistics
import time

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

import ccjax  # noqa: E402
from ccjax import builtin_cage  # noqa: E402

from _machine import machine  # noqa: E402  (benchmarks/ is the script's folder)


def naive_eval(surface, face, u, v):
    """The naive reference: a Python loop calling the library once per point."""
    out = np.zeros((face.size, 3))
    for q in range(face.size):
        out[q] = np.asarray(surface.evaluate(face[q:q + 1], u[q:q + 1], v[q:q + 1], order=0).position[0])
    return out


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=[100_000, 1_000_000])
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--naive", type=int, default=300, help="queries for the naive loop")
    args = ap.parse_args()
    print("machine:", machine())
    cage = ccjax.refine(ccjax.read_obj(builtin_cage("spot")), 1).cage
    t0 = time.perf_counter()
    surface = ccjax.Surface(cage)
    print(f"cage: Spot refined once, {cage!r}; Surface() host analysis {time.perf_counter() - t0:.2f} s, "
          f"{len(surface.plan.leaves)} patches, {len(surface.plan.config_keys)} eigen configurations")
    rng = np.random.default_rng(0)
    rows = []
    X64 = jnp.asarray(cage.vertices, jnp.float64)
    # naive reference
    fq = rng.integers(0, surface.num_ptex, args.naive)
    uq, vq = rng.random(args.naive), rng.random(args.naive)
    naive_eval(surface, fq[:2], uq[:2], vq[:2])  # warm up (compiles the Q = 1 kernel)
    t0 = time.perf_counter()
    ref = naive_eval(surface, fq, uq, vq)
    naive_rate = args.naive / (time.perf_counter() - t0)
    got = np.asarray(surface.evaluate(fq, uq, vq, order=0).position)
    print(f"naive Python loop: {naive_rate:,.0f} points/s (order 0, float64); "
          f"max |ccjax - naive| = {np.abs(got - ref).max():.1e}")
    for Q in args.sizes:
        face = jnp.asarray(rng.integers(0, surface.num_ptex, Q), jnp.int32)
        u = jnp.asarray(rng.random(Q))
        v = jnp.asarray(rng.random(Q))
        for dtype in (jnp.float64, jnp.float32):
            X = X64.astype(dtype)
            uu, vv = u.astype(dtype), v.astype(dtype)
            for order in (0, 1):
                fn = jax.jit(lambda s, X, f, a, b, order=order:
                             s._evaluate_unchecked(f, a, b, order=order, control_points=X))
                t0 = time.perf_counter()
                jax.block_until_ready(fn(surface, X, face, uu, vv))
                compile_s = time.perf_counter() - t0
                times = []
                for _ in range(args.repeats):
                    t0 = time.perf_counter()
                    jax.block_until_ready(fn(surface, X, face, uu, vv))
                    times.append(time.perf_counter() - t0)
                med = statistics.median(times)
                rate = Q / med
                rows.append((Q, np.dtype(dtype).name, order, compile_s, med, rate, rate / naive_rate))
                print(f"Q={Q:>8} {np.dtype(dtype).name:8} order {order}: compile {compile_s:6.2f} s, "
                      f"median {med * 1e3:8.1f} ms, {rate:12,.0f} points/s, "
                      f"{rate / naive_rate:8.0f}x naive", flush=True)
    print("\n| queries | dtype | order | compile (s) | median (ms) | points/s | vs naive loop |")
    print("|---|---|---|---|---|---|---|")
    for Q, dt, order, c, m, r, x in rows:
        print(f"| {Q:,} | {dt} | {order} | {c:.2f} | {m * 1e3:.1f} | {r:,.0f} | {x:,.0f}x |")


if __name__ == "__main__":
    main()
