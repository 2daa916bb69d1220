"""Cost of exact integrals over the limit surface: area + volume, and their gradient.

Cages: Keenan Crane's Spot (180 faces, 252 ptex faces; interior extraordinary vertices of
valence 3, 5, 6) and Spot refined once and twice by exact Catmull-Clark steps (720 and
2880 quads). For each: the jitted forward pass (area and volume at the default quadrature
order 8 and the default ring depth), and value + gradient (jax.value_and_grad of
area + volume w.r.t. the control points, reverse mode), median of --repeats runs after
compilation; compile times apart; the ratio gradient / forward. float64 on the CPU.

Run:  python benchmarks/bench_integrals.py [--repeats 7] [--levels 0 1 2] [--order 8]
"""

import argparse
import os
import platform
import statistics
import time

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402

import ccjax  # noqa: E402
from ccjax._integrals import api as integ  # noqa: E402

SPOT = os.path.join(os.path.dirname(ccjax.__file__), "_data", "cages", "spot.obj")


def timed(fn, *args, repeats):
    t = time.perf_counter()
    jax.block_until_ready(fn(*args))
    compile_s = time.perf_counter() - t
    ts = []
    for _ in range(repeats):
        t = time.perf_counter()
        jax.block_until_ready(fn(*args))
        ts.append(time.perf_counter() - t)
    return compile_s, statistics.median(ts)


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--repeats", type=int, default=7)
    p.add_argument("--levels", type=int, nargs="+", default=[0, 1, 2])
    p.add_argument("--order", type=int, default=8)
    args = p.parse_args()
    print(f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
          f"jax {jax.__version__} on {jax.devices()[0].platform}")
    base = ccjax.read_obj(SPOT)
    order = args.order

    def fwd(surface, X):
        r = integ.integrals(surface, X, ("area", "volume"), order=order)
        return r["area"], r["volume"]

    def total(X, surface):
        a, v = fwd(surface, X)
        return a + v

    fwd_j = jax.jit(fwd)
    grad_j = jax.jit(jax.value_and_grad(total))
    rows = []
    for lev in args.levels:
        cage = ccjax.refine(base, lev).cage if lev else base
        t = time.perf_counter()
        surface = ccjax.Surface(cage)
        setup = time.perf_counter() - t
        X = jnp.asarray(cage.vertices)
        plan = surface.plan
        depth = integ.default_depth(surface, ("area", "volume"))
        cf, tf = timed(fwd_j, surface, X, repeats=args.repeats)
        cg, tg = timed(grad_j, X, surface, repeats=args.repeats)
        a, v = fwd_j(surface, X)
        name = "Spot" + (f" refined x{lev}" if lev else "")
        row = dict(name=name, faces=cage.num_faces, ptex=surface.num_ptex,
                   regular=plan.reg_idx.shape[0], eigen=plan.eig_idx.shape[0], depth=depth,
                   setup=setup, cf=cf, tf=tf, cg=cg, tg=tg, area=float(a), volume=float(v))
        rows.append(row)
        print(f"{name}: {row['faces']} faces, {row['ptex']} ptex, {row['regular']} regular + "
              f"{row['eigen']} eigen patches (ring depth {depth}); area {row['area']:.12f} "
              f"volume {row['volume']:.12f}")
        print(f"  forward  {tf * 1e3:8.1f} ms (compile {cf:.1f} s)")
        print(f"  grad     {tg * 1e3:8.1f} ms (compile {cg:.1f} s)   grad / forward = {tg / tf:.2f}")
    print()
    print("| cage | faces | patches (regular + eigen) | ring depth | forward (ms) | value + grad (ms) | "
          "grad / forward | compile fwd / grad (s) |")
    print("|---|---|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['name']} | {r['faces']} | {r['regular']} + {r['eigen']} | {r['depth']} | "
              f"{r['tf'] * 1e3:.1f} | {r['tg'] * 1e3:.1f} | {r['tg'] / r['tf']:.2f} | "
              f"{r['cf']:.1f} / {r['cg']:.1f} |")


if __name__ == "__main__":
    main()
