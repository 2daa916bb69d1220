"""Time topology analysis and one refinement step of an n x n quad grid (default 1e6 faces).

Run: python benchmarks/topology_scale.py [n]
"""

import os
import platform
import sys
import time

import numpy as np

import ccjax


def grid(n):
    i, j = np.meshgrid(np.arange(n), np.arange(n))
    i, j = i.ravel(), j.ravel()
    xs = np.arange(n + 1, dtype=np.float64)
    V = np.stack([np.tile(xs, n + 1), np.repeat(xs, n + 1), np.zeros((n + 1) ** 2)], axis=1)
    F = np.stack([j * (n + 1) + i, j * (n + 1) + i + 1, (j + 1) * (n + 1) + i + 1,
                  (j + 1) * (n + 1) + i], axis=1)
    return ccjax.Cage.from_flat(V, F.reshape(-1), np.arange(0, F.size + 1, 4))


def main():
    n = int(sys.argv[1]) if len(sys.argv) > 1 else 1000
    cage = grid(n)
    print(f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores")
    for _ in range(2):
        t0 = time.perf_counter()
        ccjax.analyse(cage)
        t1 = time.perf_counter()
        r = ccjax.refine(cage, 1)
        t2 = time.perf_counter()
        print(f"{cage.num_faces} quads: analyse {t1 - t0:.2f} s, refine once {t2 - t1:.2f} s "
              f"(-> {r.cage.num_faces} faces)")


if __name__ == "__main__":
    main()
