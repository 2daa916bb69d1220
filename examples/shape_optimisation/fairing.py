"""(b) Surface fairing: minimise the bending energy of an open limit surface whose boundary
control points are fixed.

The cage is an open box (a cube without its top) refined once, with a wavy rim
z = 1 + 0.25 cos(2 theta) and noisy interior control points. Its limit boundary is the
cubic B-spline of the rim vertices, exactly, so fixing those vertices fixes the boundary
curve of the limit surface. The free (interior) control points minimise, with optimistix
BFGS, the exact bending energy of the limit surface: by default the parametric thin-plate
energy (integral of |Xuu|^2 + 2|Xuv|^2 + |Xvv|^2, a quadratic form in the control points;
finite here because the extraordinary vertices have valence 3), or with
--energy willmore the Willmore energy (integral of H^2 dA, geometric, non-convex).

    python examples/shape_optimisation/fairing.py [--energy thin_plate|willmore] [--steps 80]

Writes fairing_energy.png and fairing_surface.png.
"""

from __future__ import annotations

import argparse
import os
import sys
import time

import jax

jax.config.update("jax_enable_x64", True)
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import ccjax  # noqa: E402
import common  # noqa: E402


def open_box(seed=0, noise=0.08):
    v = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0],
                  [0, 0, 1], [1, 0, 1], [1, 1, 1], [0, 1, 1]], dtype=np.float64)
    f = [[0, 3, 2, 1], [0, 1, 5, 4], [1, 2, 6, 5], [2, 3, 7, 6], [3, 0, 4, 7]]
    cage = ccjax.refine(ccjax.Cage(v, f), 1).cage
    topo = ccjax.analyse(cage)
    X = np.asarray(cage.vertices).copy()
    rim = np.asarray(topo.boundary_loops[0])
    th = np.arctan2(X[rim, 1] - 0.5, X[rim, 0] - 0.5)
    X[rim, 2] = 1.0 + 0.25 * np.cos(2 * th)
    free = np.setdiff1d(np.arange(len(X)), rim)
    X[free] += np.random.default_rng(seed).uniform(-noise, noise, (len(free), 3))
    return cage.with_vertices(X), rim, free


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--steps", type=int, default=80)
    p.add_argument("--energy", choices=("thin_plate", "willmore"), default="thin_plate")
    p.add_argument("--out", default=os.path.dirname(os.path.abspath(__file__)))
    args = p.parse_args(argv)

    cage, rim, free = open_box()
    surface = ccjax.Surface(cage)
    X0 = jnp.asarray(cage.vertices)
    free_idx = jnp.asarray(free)
    names = ("thin_plate", "willmore", "area")
    energy = args.energy

    def full(y, X0):
        return X0.at[free_idx].set(y)

    def fn(y, a):
        surface, X0 = a
        r = ccjax.integrals(surface, full(y, X0), names)
        return r[energy], (r["thin_plate"], r["willmore"], r["area"])

    y0 = X0[free_idx]
    t0 = time.perf_counter()
    y1, hist = common.bfgs(fn, y0, (surface, X0), args.steps)
    dt = time.perf_counter() - t0
    X1 = full(y1, X0)
    for k, val, (T, W, A) in hist:
        if k % 5 == 0 or k == hist[-1][0]:
            print(f"iter {k:3d}  thin plate {float(T):.10f}  Willmore {float(W):.10f}  "
                  f"area {float(A):.6f}")
    print(f"{len(hist) - 1} BFGS iterations in {dt:.1f} s (including compilation); "
          f"{len(free)} free control points, {len(rim)} fixed boundary control points")
    assert np.array_equal(np.asarray(X1)[rim], np.asarray(X0)[rim])
    ks = [k for k, _, _ in hist]
    label = {"thin_plate": "thin-plate energy\n"
                           r"$\int |X_{uu}|^2 + 2|X_{uv}|^2 + |X_{vv}|^2\,du\,dv$ (model units$^2$)",
             "willmore": "Willmore energy\n" r"$\int H^2\,dA$ (dimensionless)"}[energy]
    name = energy.replace("_", "-")
    common.curve(os.path.join(args.out, "fairing_energy.png"), ks, [v for _, v, _ in hist],
                 label, f"Fairing with a fixed B-spline boundary ({len(free)} free control points)",
                 logy=True)
    common.before_after(os.path.join(args.out, "fairing_surface.png"), surface, X0, X1,
                        (f"start: {name} energy {hist[0][1]:.4f}",
                         f"after {ks[-1]} BFGS iterations: {hist[-1][1]:.4f}"),
                        note="model units (open box 1 x 1, rim fixed)")
    return hist


if __name__ == "__main__":
    main()
