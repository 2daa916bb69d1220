"""Accuracy of the sharp configurations' decompositions (darts, corner sectors, cone points),
which are not shipped but decomposed on first use (``ccjax._eigen.tables.sharp_table``).

    python -m precompute.sharp_report [--max-valence 50] [--powers 60]

For every valence N and every configuration of it (a dart's sharp ray k = 0..N-1, a corner
sector's face j = 0..N-2, the cone point), relative to the largest entry of A (resp. A^p):
|A - T J T^-1|, max over p <= P of |A^p - T J^p T^-1|, and cond(T) (2-norm); printed as one
markdown row per valence and kind with the worst configuration's figures, for
precompute/README.md.
"""

import argparse
import sys
import time

import numpy as np


def measure(kind, N, j, powers):
    from ccjax._eigen import configuration
    from ccjax._eigen.tables import sharp_table

    t, cfg = sharp_table(kind, N, j), configuration(kind, N, j)
    A, T, Ti, J = cfg.A, np.asarray(t.T), np.asarray(t.Tinv), np.asarray(t.J)
    e1 = np.abs(A - T @ J @ Ti).max() / np.abs(A).max()
    Ap, Jp, e2 = np.eye(A.shape[0]), np.eye(A.shape[0]), 0.0
    for _ in range(powers):
        Ap, Jp = A @ Ap, J @ Jp
        e2 = max(e2, np.abs(Ap - T @ Jp @ Ti).max() / np.abs(Ap).max())
    return e1, e2, np.linalg.cond(T), t.rotation >= 0, t.jordan >= 0


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--max-valence", type=int, default=50)
    p.add_argument("--powers", type=int, default=60)
    args = p.parse_args(argv)
    t0 = time.perf_counter()
    print("| kind | valence | configurations | max |A - T J T^-1| | max |A^p - T J^p T^-1| "
          f"(p <= {args.powers}) | max cond(T) | complex pair / Jordan block |")
    print("|---|---|---|---|---|---|---|")
    worst = {}
    for kind in ("dart", "corner", "cone"):
        for N in range(3, args.max_valence + 1):
            js = range(N) if kind == "dart" else range(N - 1) if kind == "corner" else [0]
            rows = [measure(kind, N, j, args.powers) for j in js]
            e1, e2, c = (max(r[i] for r in rows) for i in range(3))
            rot, jor = any(r[3] for r in rows), any(r[4] for r in rows)
            w = worst.setdefault(kind, [0.0, 0.0, 0.0])
            worst[kind] = [max(w[0], e1), max(w[1], e2), max(w[2], c)]
            print(f"| {kind} | {N} | {len(rows)} | {e1:.1e} | {e2:.1e} | {c:.1e} | "
                  f"{'yes' if rot else 'no'} / {'yes' if jor else 'no'} |", flush=True)
    for kind, (e1, e2, c) in worst.items():
        print(f"worst {kind}: {e1:.1e} {e2:.1e} cond {c:.1e}", file=sys.stderr)
    print(f"{time.perf_counter() - t0:.0f} s", file=sys.stderr)


if __name__ == "__main__":
    main()
