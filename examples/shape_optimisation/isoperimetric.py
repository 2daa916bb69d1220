"""(a) Minimise the area of a closed limit surface at fixed enclosed volume.

The cage is a 2 x 1 x 0.6 box refined once (26 control points). At fixed volume V0,
minimising the area is the same as minimising the scale-invariant A / V^(2/3) and then
scaling the result to volume V0, so the optimisation is unconstrained: optimistix BFGS on
the exact, differentiable area and volume of the limit surface (ccjax integrals, ring
decomposition at the extraordinary vertices). The surface approaches a sphere: the
isoperimetric ratio 36 pi V^2 / A^3 (1 for a sphere) goes to 1.

    python examples/shape_optimisation/isoperimetric.py [--steps 80] [--out DIR]

Writes isoperimetric_ratio.png, isoperimetric_energy.png, isoperimetric_surface.png and
prints the ratio per iteration.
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


def box_cage(a=2.0, b=1.0, c=0.6):
    v = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0],
                  [0, 0, 1], [1, 0, 1], [1, 1, 1], [0, 1, 1]], dtype=np.float64) * [a, b, c]
    f = [[0, 3, 2, 1], [4, 5, 6, 7], [0, 1, 5, 4], [1, 2, 6, 5], [2, 3, 7, 6], [3, 0, 4, 7]]
    return ccjax.refine(ccjax.Cage(v, f), 1).cage


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--steps", type=int, default=80)
    p.add_argument("--out", default=os.path.dirname(os.path.abspath(__file__)))
    args = p.parse_args(argv)

    cage = box_cage()
    surface = ccjax.Surface(cage)
    X0 = jnp.asarray(cage.vertices)

    def fn(X, surface):
        r = ccjax.integrals(surface, X, ("area", "volume"))
        A, V = r["area"], r["volume"]
        return A / V ** (2.0 / 3.0), (A, V)

    _, (A0, V0) = jax.jit(fn)(X0, surface)
    t0 = time.perf_counter()
    X1, hist = common.bfgs(fn, X0, surface, args.steps)
    dt = time.perf_counter() - t0
    ratio = [36 * np.pi * float(V) ** 2 / float(A) ** 3 for _, _, (A, V) in hist]
    for (k, val, (A, V)), q in zip(hist, ratio):
        if k % 5 == 0 or k == hist[-1][0]:
            print(f"iter {k:3d}  A/V^(2/3) = {val:.12f}  isoperimetric ratio = {q:.12f}")
    # back to the initial volume
    _, (A1, V1) = jax.jit(fn)(X1, surface)
    c = jnp.mean(X1, axis=0)
    X1 = c + (X1 - c) * (V0 / V1) ** (1.0 / 3.0)
    r = ccjax.integrals(surface, X1, ("area", "volume"))
    print(f"{len(hist) - 1} BFGS iterations in {dt:.1f} s (including compilation)")
    print(f"start: area {float(A0):.6f}, volume {float(V0):.6f}, ratio {ratio[0]:.6f}")
    print(f"end:   area {float(r['area']):.6f}, volume {float(r['volume']):.6f}, ratio {ratio[-1]:.9f}")
    sphere_area = (36 * np.pi * float(V0) ** 2) ** (1 / 3)
    print(f"a sphere of that volume has area {sphere_area:.6f}")

    ks = [k for k, _, _ in hist]
    common.curve(os.path.join(args.out, "isoperimetric_ratio.png"), ks, ratio,
                 r"isoperimetric ratio $36\pi V^2 / A^3$ (1 = sphere)",
                 "Isoperimetric ratio of the limit surface", extra=(1.0, "sphere"))
    common.curve(os.path.join(args.out, "isoperimetric_energy.png"), ks,
                 [v - (36 * np.pi) ** (1 / 3) for _, v, _ in hist],
                 r"$A / V^{2/3} - (36\pi)^{1/3}$ (dimensionless)",
                 "Area at fixed volume (excess over a sphere)", logy=True)
    common.before_after(os.path.join(args.out, "isoperimetric_surface.png"), surface, X0, X1,
                        (f"start: ratio {ratio[0]:.4f}",
                         f"after {ks[-1]} BFGS iterations: ratio {ratio[-1]:.6f}"),
                        note=f"model units (2 x 1 x 0.6 box; result scaled back to the start's "
                             f"volume {float(V0):.3f})")
    return ratio


if __name__ == "__main__":
    main()
