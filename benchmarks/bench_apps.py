"""Throughput of the applications: scattering, projection, sharded evaluation.

Cage: Keenan Crane's Spot (252 ptex faces, interior EVs of valence 3 and 5, n-gons).

* scattering: jittered stratified samples (n x n per ptex face, n chosen so the total
  is ~1e5 / ~1e6) and area-uniform samples (rejection, exact cell areas; once with the
  cell quadrature included, once drawing from a reused ``AreaSampler``), points/s
  including positions, normals and tangent frames, after one warm-up run;
* projection (closest point, ``ccjax._apps.project.project``) of points scattered at random
  normal offsets (+-0.02) from the surface, points/s, KD-tree start included;
* sharded evaluation (``ccjax.evaluate_sharded``) on 4 simulated CPU devices
  (``XLA_FLAGS=--xla_force_host_platform_device_count=4``, in a subprocess) against
  plain ``Surface.evaluate`` in the same process: time and max difference.

Median of ``--repeats`` runs. Run:  python benchmarks/bench_apps.py [--sizes 100000 1000000]
"""

import argparse
import os
import statistics
import subprocess
import sys
import textwrap
import time

import jax

jax.config.update("jax_enable_x64", True)

import numpy as np  # noqa: E402

import ccjax  # noqa: E402
from ccjax import builtin_cage  # noqa: E402
from ccjax import project  # noqa: E402
from ccjax import AreaSampler, area_samples, stratified_samples  # noqa: E402

sys.path.insert(0, os.path.dirname(__file__))
from _machine import machine  # noqa: E402


def timed(fn, repeats):
    fn()  # warm-up / compile
    ts = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t0)
    return statistics.median(ts)


SHARD_SCRIPT = textwrap.dedent("""
    import time, statistics, jax
    jax.config.update("jax_enable_x64", True)
    import numpy as np, ccjax
    from ccjax import builtin_cage
    from ccjax import evaluate_sharded
    s = ccjax.Surface(ccjax.read_obj(builtin_cage("spot")))
    Q = {Q}
    rng = np.random.default_rng(0)
    f = rng.integers(0, s.num_ptex, Q); u = rng.random(Q); v = rng.random(Q)
    def one():
        return s.evaluate(f, u, v, order=1).position.block_until_ready()
    def shard():
        return evaluate_sharded(s, f, u, v, order=1).position.block_until_ready()
    res = {{}}
    for name, fn in (("one", one), ("sharded", shard)):
        t0 = time.perf_counter(); fn(); first = time.perf_counter() - t0
        ts = []
        for _ in range({R}):
            t0 = time.perf_counter(); fn(); ts.append(time.perf_counter() - t0)
        res[name] = (first, statistics.median(ts))
    a = evaluate_sharded(s, f, u, v, order=1); b = s.evaluate(f, u, v, order=1)
    diff = max(float(np.max(np.abs(np.asarray(getattr(a, k)) - np.asarray(getattr(b, k)))))
               for k in ("position", "du", "dv", "normal"))
    print(len(jax.devices()), res["one"][0], res["one"][1], res["sharded"][0], res["sharded"][1], diff)
""")


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("--sizes", type=int, nargs="+", default=[100_000, 1_000_000])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--devices", type=int, default=4)
    args = ap.parse_args(argv)
    s = ccjax.Surface(ccjax.read_obj(builtin_cage("spot")))
    P = s.num_ptex
    print(f"machine: {machine()}")
    print(f"cage: Spot, {P} ptex faces\n")
    rows = []
    for N in args.sizes:
        n = max(1, int(round(np.sqrt(N / P))))
        M = P * n * n
        t = timed(lambda: stratified_samples(s, n, seed=1), args.repeats)
        rows.append(("stratified scatter", M, t))
        t = timed(lambda: area_samples(s, N, seed=1), args.repeats)
        rows.append(("area-uniform scatter", N, t))
        sampler = AreaSampler(s)
        t = timed(lambda: sampler.sample(N, seed=1), args.repeats)
        rows.append(("area-uniform, AreaSampler reused", N, t))
        base = stratified_samples(s, n, seed=2)
        rng = np.random.default_rng(0)
        pts = base.position + rng.uniform(-0.02, 0.02, (len(base), 1)) * base.normal
        pr = [None]

        def run():
            pr[0] = project(s, pts)

        t = timed(run, 1 if M > 200_000 else args.repeats)
        conv = float(np.mean(pr[0].converged))
        rows.append((f"projection (converged {conv:.4f})", M, t))
        for name, m, t in rows[-4:]:
            print(f"{name:34s} {m:>9d} points  {t:8.2f} s  {m / t:12.0f} points/s")
    print()
    for N in args.sizes:
        env = dict(os.environ)
        env["XLA_FLAGS"] = f"--xla_force_host_platform_device_count={args.devices}"
        env["JAX_PLATFORMS"] = "cpu"
        out = subprocess.run([sys.executable, "-c", SHARD_SCRIPT.format(Q=N, R=args.repeats)],
                             env=env, capture_output=True, text=True, check=True).stdout.split()
        nd, f1, t1, f2, t2, diff = int(out[0]), *map(float, out[1:])
        print(f"evaluate order 1, {N} queries: one device {t1:.3f} s ({N / t1:.0f}/s, first call "
              f"{f1:.2f} s); {nd} simulated devices {t2:.3f} s ({N / t2:.0f}/s, first call "
              f"{f2:.2f} s); ratio {t2 / t1:.2f}; max |difference| {diff:.1e}")


if __name__ == "__main__":
    main()
