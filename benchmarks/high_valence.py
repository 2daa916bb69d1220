"""Setup time, evaluation time and peak memory at one extraordinary vertex of high valence.

Run:
    python benchmarks/high_valence.py [--cases interior:200 boundary:1000 ...] [--queries 1e6]

Each case is the cage of ``tests/corpus.py``'s ``interior_ev(N)`` (an interior vertex of
valence N inside N 2 x 2 sectors) or ``boundary_fan(N)`` (a boundary vertex with N - 1 faces
around it), run in its own process so that the peak resident memory (ru_maxrss) is that
case's alone. Reported: ``ccjax.Surface(cage)`` wall time (the eigen decomposition of the
valence, the face tables, the plan and the engine's arrays), the first ``evaluate`` of Q
random queries (P + D1, float64; compilation included), a second one (after compilation),
and the peak RSS of the process (one result alive at a time).
"""

import argparse
import json
import resource
import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent


def one(kind: str, N: int, Q: int) -> dict:
    import jax

    jax.config.update("jax_enable_x64", True)
    sys.path.insert(0, str(HERE.parent))
    sys.path.insert(0, str(HERE.parent / "tests"))
    import numpy as np

    import ccjax
    from corpus import boundary_fan, interior_ev

    case = (interior_ev if kind == "interior" else boundary_fan)(N)
    cage = ccjax.Cage(case.vertices, case.faces)
    t = time.perf_counter()
    s = ccjax.Surface(cage)
    setup = time.perf_counter() - t
    rng = np.random.default_rng(0)
    f = rng.integers(0, s.num_ptex, Q)
    u, v = rng.random(Q), rng.random(Q)
    times = []
    finite = True
    for _ in range(2):
        t = time.perf_counter()
        e = s.evaluate(f, u, v, order=1)
        jax.block_until_ready(e.position)
        times.append(time.perf_counter() - t)
        finite &= bool(np.isfinite(np.asarray(e.position)).all()
                       and np.isfinite(np.asarray(e.du)).all())
        del e  # one result alive at a time: the peak is one evaluation's
    return {"kind": kind, "valence": N, "ptex faces": int(s.num_ptex), "queries": Q,
            "setup_s": round(setup, 2), "first_evaluate_s": round(times[0], 2),
            "evaluate_s": round(times[1], 2), "finite": finite,
            "peak_rss_GB": round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1e6, 2)}


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--cases", nargs="+", default=["interior:200", "boundary:200",
                                                    "interior:1000", "boundary:1000"],
                    help="KIND:VALENCE, KIND interior or boundary")
    ap.add_argument("--queries", type=float, default=1e6)
    ap.add_argument("--one", help=argparse.SUPPRESS)
    args = ap.parse_args()
    Q = int(args.queries)
    if args.one:
        kind, N = args.one.split(":")
        print(json.dumps(one(kind, int(N), Q)))
        return
    sys.path.insert(0, str(HERE))
    from _machine import machine

    print(machine())
    for c in args.cases:
        kind, _, N = c.partition(":")
        if kind not in ("interior", "boundary") or not N.isdigit():
            ap.error(f"--cases: expected interior:N or boundary:N, got {c!r}")
        r = subprocess.run([sys.executable, __file__, "--one", c, "--queries", str(Q)],
                           capture_output=True, text=True)
        if r.returncode:
            print(f"{c}: failed (exit {r.returncode}): {r.stderr.strip().splitlines()[-1:]}")
            continue
        print(r.stdout.strip().splitlines()[-1])


if __name__ == "__main__":
    main()
