"""Spot experiments (issue 6): fit Spot's cage topology to points sampled from Spot.

Two experiments, the truth known in both:

1. closed: the original cage's limit surface is sampled (``--points``, plus optional noise
   ``--sigma`` as a fraction of the bounding-box diagonal); the fit starts from a
   perturbed and smoothed copy of the cage (every vertex moved by N(0, (0.02 diag)^2) per
   coordinate, then 3 umbrella-smoothing steps of weight 1/2) and reports how close the
   fitted limit surface gets to the original (max and RMS distance of a dense sampling of
   the fitted surface to the true one, over the bbox diagonal).
2. open: the same with a band of faces removed (the faces whose centroid lies in a slab
   across the body), so the cage is open, with boundary extraordinary vertices.

    .venv/bin/python examples/fitting/spot_experiments.py [--points 20000] [--sigma 0]
"""

import argparse
import json
import sys
import time
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)
import numpy as np  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))
import ccjax  # noqa: E402
from ccjax import builtin_cage  # noqa: E402
from ccjax import fit  # noqa: E402
from ccjax._fit.problem import laplacian  # noqa: E402
from ccjax import project  # noqa: E402


def remove_band(cage, axis=0, lo=-0.05, hi=0.05):
    """Drop the faces whose centroid's coordinate ``axis`` (normalised to the bbox) is in
    [lo, hi]; keep the largest remaining piece's vertices (reindexed)."""
    V = cage.vertices
    c0, c1 = V.min(0), V.max(0)
    keep = []
    for f in cage.faces:
        x = (V[f].mean(0)[axis] - (c0[axis] + c1[axis]) / 2) / (c1[axis] - c0[axis])
        if not (lo <= x <= hi):
            keep.append(list(f))
    used = sorted({i for f in keep for i in f})
    remap = {o: k for k, o in enumerate(used)}
    return ccjax.Cage(V[used], [[remap[i] for i in f] for f in keep])


def perturbed_start(cage, scale, seed=0):
    rng = np.random.default_rng(seed)
    X = cage.vertices + rng.normal(scale=scale, size=cage.vertices.shape)
    L = laplacian(ccjax.analyse(cage))
    for _ in range(3):
        X = X - 0.5 * (L @ X)
    return X


def surface_error(surface, X_fit, per_face=6):
    P = surface.num_ptex
    g = (np.arange(per_face) + 0.5) / per_face
    uu, vv = np.meshgrid(g, g)
    f = np.repeat(np.arange(P), per_face ** 2)
    u, v = np.tile(uu.ravel(), P), np.tile(vv.ravel(), P)
    fitted = np.asarray(surface.evaluate(f, u, v, order=0, control_points=X_fit).position)
    truth = np.asarray(surface.evaluate(f, u, v, order=0).position)
    diag = float(np.linalg.norm(np.ptp(truth, axis=0)))
    d = project(surface, fitted).distance
    return float(d.max() / diag), float(np.sqrt(np.mean(d ** 2)) / diag)


def run(name, cage, args):
    s = ccjax.Surface(cage)
    rng = np.random.default_rng(1)
    f = rng.integers(0, s.num_ptex, args.points)
    pts = np.asarray(s.evaluate(f, rng.random(args.points), rng.random(args.points),
                                order=0).position)
    diag = float(np.linalg.norm(np.ptp(pts, axis=0)))
    if args.sigma > 0:
        pts = pts + rng.normal(scale=args.sigma * diag, size=pts.shape)
    X0 = perturbed_start(cage, 0.02 * diag)
    before = surface_error(s, X0)
    t0 = time.perf_counter()
    res = fit(s, pts, control_points=X0, regularization=args.regularization,
              max_iterations=args.iterations, verbose=args.verbose)
    wall = time.perf_counter() - t0
    after = surface_error(s, res.control_points)
    topo = s.topology
    print(json.dumps(dict(
        experiment=name, cage=repr(cage), boundary_loops=len(topo.boundary_loops),
        boundary_ev=int(np.sum(topo.vertex_kind == ccjax.VertexKind.BOUNDARY_EV)),
        points=args.points, sigma_over_diag=args.sigma,
        start_error_max=before[0], start_error_rms=before[1],
        fitted_error_max=after[0], fitted_error_rms=after[1],
        rms_over_diag=res.rms / diag, iterations=res.history[-1]["iteration"],
        message=res.message, wall_s=wall)), flush=True)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--points", type=int, default=20000)
    ap.add_argument("--sigma", type=float, default=0.0)
    ap.add_argument("--regularization", type=float, default=0.0)
    ap.add_argument("--iterations", type=int, default=150)
    ap.add_argument("--verbose", action="store_true")
    args = ap.parse_args()
    cage = ccjax.read_obj(builtin_cage("spot"))
    run("closed", cage, args)
    run("open (band removed)", remove_band(cage), args)


if __name__ == "__main__":
    main()
