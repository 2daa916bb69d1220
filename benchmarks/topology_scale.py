"""Host-side setup at scale: topology analysis, refinement, the patch plan and ``Surface(cage)``.

Run:
    python benchmarks/topology_scale.py [n]
        analyse and refine once an n x n quad grid (default 1000: 1e6 faces)
    python benchmarks/topology_scale.py --setup [--faces 1e4 1e5 1e6] [--obj PATH --levels L]
        [--reference MAX_FACES]
        time ``analyse``, ``PatchPlan`` and ``ccjax.Surface(cage)`` in full on square grids of
        about that many faces with a few extraordinary vertices and n-gons (``grid_with_evs``),
        and on an OBJ cage refined L times (tag lines ignored). Every cage runs in its own
        process, so the peak resident memory (ru_maxrss) is that cage's; the traced peak is what
        NumPy and SciPy hold during ``PatchPlan`` (tracemalloc, a second run). --reference also
        times the old per-face builder (tests/plan_reference.py, quadratic) on the cages of at
        most MAX_FACES faces.
"""

import argparse
import json
import os
import resource
import subprocess
import sys
import time
import tracemalloc
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)
HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))
import numpy as np  # noqa: E402

import ccjax  # noqa: E402


def grid(n):
    i, j = np.meshgrid(np.arange(n), np.arange(n))
    i, j = i.ravel(), j.ravel()
    xs = np.arange(n + 1, dtype=np.float64)
    V = np.stack([np.tile(xs, n + 1), np.repeat(xs, n + 1), np.zeros((n + 1) ** 2)], axis=1)
    F = np.stack([j * (n + 1) + i, j * (n + 1) + i + 1, (j + 1) * (n + 1) + i + 1,
                  (j + 1) * (n + 1) + i], axis=1)
    return ccjax.Cage.from_flat(V, F.reshape(-1), np.arange(0, F.size + 1, 4))


def grid_with_evs(n):
    """An n x n quad grid (n >= 8) with a few extraordinary vertices: four quad pairs merged into
    hexagons (two valence-3 vertices each), four quads split into two triangles (two valence-5
    vertices each), one hexagon and one split on the boundary; the four corners have valence 2.
    The n-gons and the faces around them need refining; every other face is a regular patch or,
    at the corners, an eigenbasis patch."""
    vid = lambda i, j: j * (n + 1) + i                                           # noqa: E731
    xs = np.arange(n + 1, dtype=np.float64)
    V = np.stack([np.tile(xs, n + 1), np.repeat(xs, n + 1), np.zeros((n + 1) ** 2)], axis=1)
    q = lambda i, j: [vid(i, j), vid(i + 1, j), vid(i + 1, j + 1), vid(i, j + 1)]  # noqa: E731
    fr = lambda a: int(a * n)                                                     # noqa: E731
    merges = [(fr(.2), fr(.2)), (fr(.6), fr(.3)), (fr(.3), fr(.7)), (fr(.7), fr(.8)), (n // 2, 0)]
    splits = [(fr(.4), fr(.4)), (fr(.8), fr(.2)), (fr(.2), fr(.5)), (fr(.5), fr(.9)), (0, n // 2)]
    removed, extra = set(), []
    for i, j in merges:
        a, b = q(i, j), q(i + 1, j)
        removed |= {(i, j), (i + 1, j)}
        extra.append([a[0], a[1], b[1], b[2], a[2], a[3]])
    for i, j in splits:
        a, b, c, d = q(i, j)
        removed.add((i, j))
        extra += [[a, b, c], [a, c, d]]
    keep = np.ones((n, n), dtype=bool)  # [j, i]
    for i, j in removed:
        keep[j, i] = False
    j, i = np.nonzero(keep)
    quads = np.stack([vid(i, j), vid(i + 1, j), vid(i + 1, j + 1), vid(i, j + 1)], axis=1)
    sizes = np.concatenate([np.full(len(quads), 4), [len(f) for f in extra]])
    fv = np.concatenate([quads.reshape(-1), np.concatenate(extra)])
    return ccjax.Cage.from_flat(V, fv, np.concatenate([[0], np.cumsum(sizes)]))


def _timed(fn):
    t0 = time.perf_counter()
    out = fn()
    return out, time.perf_counter() - t0


def measure(spec, reference_max):
    """One cage, in this process: a dict of figures."""
    from ccjax._eval.plan import PatchPlan

    if spec["kind"] == "grid":
        n = int(round(np.sqrt(spec["faces"])))
        cage = grid_with_evs(n)
        name = f"grid {n} x {n} with EVs"
    else:
        cage = ccjax.read_obj(spec["path"], ignore_tags=True)
        if spec["levels"]:
            cage = ccjax.refine(cage, spec["levels"]).cage
        name = f"{Path(spec['path']).stem} refined x{spec['levels']}"
    topo, t_analyse = _timed(lambda: ccjax.analyse(cage))
    plan, t_plan = _timed(lambda: PatchPlan(cage, topo))
    out = dict(name=name, faces=cage.num_faces, ptex=topo.num_ptex, leaves=len(plan.leaves),
               eigen=int(plan.eig_idx.shape[0]), depth=plan.depth,
               refined=plan.levels[1].topo.num_faces if len(plan.levels) > 1 else 0,
               analyse=t_analyse, plan=t_plan)
    del plan
    _, out["surface"] = _timed(lambda: ccjax.Surface(cage))
    out["rss_mib"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    tracemalloc.start()
    PatchPlan(cage, topo)
    out["traced_mib"] = tracemalloc.get_traced_memory()[1] / 2 ** 20
    tracemalloc.stop()
    if cage.num_faces <= reference_max:
        sys.path.insert(0, str(HERE.parent / "tests"))
        import plan_reference

        _, out["reference"] = _timed(lambda: plan_reference.PatchPlan(cage, topo))
    return out


def setup_main(args):
    from _machine import machine

    specs = [dict(kind="grid", faces=float(f)) for f in args.faces]
    if args.obj:
        specs += [dict(kind="obj", path=args.obj, levels=lv) for lv in args.levels]
    print(f"machine: {machine()}")
    print("| cage | faces | ptex | leaves (eigen) | depth, refined level-1 faces | analyse (s) | "
          "PatchPlan (s) | Surface(cage) (s) | old PatchPlan (s) | peak RSS (MiB) | traced peak, plan (MiB) |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for spec in specs:
        res = subprocess.run([sys.executable, __file__, "--one", json.dumps(spec),
                              "--reference", str(args.reference)],
                             capture_output=True, text=True, check=True)
        r = json.loads(res.stdout.strip().splitlines()[-1])
        ref = f"{r['reference']:.2f}" if "reference" in r else "-"
        print(f"| {r['name']} | {r['faces']:,} | {r['ptex']:,} | {r['leaves']:,} ({r['eigen']:,}) | "
              f"{r['depth']}, {r['refined']:,} | {r['analyse']:.2f} | {r['plan']:.2f} | "
              f"{r['surface']:.2f} | {ref} | {r['rss_mib']:.0f} | {r['traced_mib']:.0f} |", flush=True)


def topology_main(n):
    cage = grid(n)
    print(f"machine: {os.uname().machine}, {os.cpu_count()} cores")
    for _ in range(2):
        t0 = time.perf_counter()
        ccjax.analyse(cage)
        t1 = time.perf_counter()
        r = ccjax.refine(cage, 1)
        t2 = time.perf_counter()
        print(f"{cage.num_faces} quads: analyse {t1 - t0:.2f} s, refine once {t2 - t1:.2f} s "
              f"(-> {r.cage.num_faces} faces)")


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("n", nargs="?", type=int, default=1000)
    ap.add_argument("--setup", action="store_true")
    ap.add_argument("--faces", nargs="+", default=["1e4", "1e5", "1e6"])
    ap.add_argument("--obj")
    ap.add_argument("--levels", nargs="+", type=int, default=[0])
    ap.add_argument("--reference", type=float, default=0)
    ap.add_argument("--one", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.one:
        print(json.dumps(measure(json.loads(args.one), args.reference)))
    elif args.setup:
        setup_main(args)
    else:
        topology_main(args.n)


if __name__ == "__main__":
    sys.path.insert(0, str(HERE))
    main()
