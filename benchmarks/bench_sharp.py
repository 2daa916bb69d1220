"""Evaluation speed of tagged cages against the same cages untagged (issue 16).

    python benchmarks/bench_sharp.py [--queries 200000] [--rounds 5] [--cases NAME ...]

Cages: the stored sharp-feature references of tests/data/osd_sharp (tests/osd_sharp_reference.py).
P + D1, float64, random queries, after compilation; tagged and untagged measured side by
side in one run (the ratio is the figure; absolute rates move with the machine's load);
``Surface`` setup times beside them.
"""

import argparse
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

CASES = ("box_edges", "box_bottom_loop", "holey_grid_edge_and_corner",
         # darts, wide corner sectors, cone points: their own eigenbases (issue 16)
         "fan7_dart", "fan6_corner", "grid_dart_tee", "catmark_inf_crease1",
         # semi-sharp tags, refined locally by the plan
         "catmark_cubes_semisharp", "catmark_chaikin2", "catmark_car")


def rate(surface, f, u, v, rounds, X=None):
    import jax

    jax.block_until_ready(surface.evaluate(f, u, v, order=1, control_points=X).du)  # compile
    ts = []
    for _ in range(rounds):
        t = time.perf_counter()
        jax.block_until_ready(surface.evaluate(f, u, v, order=1, control_points=X).du)
        ts.append(time.perf_counter() - t)
    return len(f) / np.median(ts) / 1e6


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--queries", type=int, default=200_000)
    p.add_argument("--rounds", type=int, default=5)
    p.add_argument("--cases", nargs="+", default=list(CASES), choices=CASES)
    p.add_argument("--control-points", action="store_true",
                   help="pass the vertices as control_points (the grids are rebuilt at every "
                        "call, as in fitting); default: the Surface's own, kept between calls")
    args = p.parse_args(argv)
    import jax

    jax.config.update("jax_enable_x64", True)
    import ccjax
    import osd_sharp_reference as ref

    print(f"{platform.machine()}, {os.cpu_count()} cores, load {os.getloadavg()[0]:.1f}; "
          f"{args.queries} random queries, P + D1, float64, median of {args.rounds}; "
          f"{'control_points given' if args.control_points else 'the Surface own vertices'}")
    print(f"{'cage':28s} {'tagged':>8s} {'untagged':>9s} {'time ratio':>11s} "
          f"{'setup tagged / untagged (s)':>28s}")
    for name in args.cases:
        cage, _ = ref.load(name)
        rng = np.random.default_rng(0)
        rates, setup = [], []
        for c in (cage, cage.with_tags(None)):
            t = time.perf_counter()
            s = ccjax.Surface(c)
            setup.append(time.perf_counter() - t)
            f = rng.integers(0, s.num_ptex, args.queries)
            X = np.array(c.vertices) if args.control_points else None
            rates.append(rate(s, f, rng.random(args.queries), rng.random(args.queries),
                              args.rounds, X))
        print(f"{name:28s} {rates[0]:8.2f} {rates[1]:9.2f} {rates[1] / rates[0]:11.2f} "
              f"{setup[0]:17.2f} / {setup[1]:.2f}")


if __name__ == "__main__":
    main()
