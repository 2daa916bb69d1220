"""Vector-displacement baking: Spot's cage B, a sculpted detail cage D = refine(B, 2) + edits.

1. D: Spot refined twice (``ccjax.refine``: documented child order), every vertex moved
   along its refined-cage normal by a bumpy pattern, plus a small tangential swirl (so
   the displacement is a genuine vector displacement, not a height map).
2. Bake D - B at res x res texels of every ptex face of B, in world space and in B's
   tangent frame (t = B_u / |B_u|, b = n x t, n); save ``spot_displacement.npz`` and the
   PNG atlas ``spot_displacement.png``.
3. Re-apply the tangent-space displacement to B and compare with D's limit surface at
   the texels (round-off).
4. Bake against a triangle mesh (D's limit surface tessellated, standing in for a scan)
   along B's normals; report misses and the difference of the normal components.

Run from the repository root (needs rtree for step 4: ``pip install rtree``):

    .venv/bin/python examples/baking/bake_example.py [--res 16] [--outdir examples/baking]

The same through the command line:

    ccjax refine builtin:spot -o spot2.obj --levels 2      # then edit spot2.obj
    ccjax bake builtin:spot spot2.obj --res 16 -o d.npz --png d.png
    ccjax bake builtin:spot --mesh scan.ply --res 16 -o s.npz --png s.png
"""

import argparse
import os
import time

import jax

jax.config.update("jax_enable_x64", True)

import numpy as np  # noqa: E402

import ccjax  # noqa: E402
from ccjax import _bake as bk  # noqa: E402
from ccjax._cli import builtin_cage  # noqa: E402
from ccjax._scatter import evaluate_chunked  # noqa: E402
from ccjax._tessellate import tessellate  # noqa: E402


def sculpt(cage):
    """Move each vertex of a refined cage along its (area-weighted) cage normal."""
    V = np.asarray(cage.vertices, np.float64)
    N = np.zeros_like(V)
    for f in cage.faces:
        p = V[f]
        n = np.cross(p[1] - p[0], p[2] - p[0]) + np.cross(p[2] - p[0], p[3] - p[0])
        N[f] += n
    N /= np.linalg.norm(N, axis=1, keepdims=True)
    h = 0.012 * np.sin(25 * V[:, 0]) * np.sin(25 * V[:, 1]) * np.cos(20 * V[:, 2])
    swirl = 0.004 * np.cross(N, [0.0, 0.0, 1.0])
    return cage.with_vertices(V + h[:, None] * N + swirl)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--res", type=int, default=16)
    ap.add_argument("--outdir", default="examples/baking")
    args = ap.parse_args(argv)
    os.makedirs(args.outdir, exist_ok=True)

    base_cage = ccjax.read_obj(builtin_cage("spot"))
    B = ccjax.Surface(base_cage)
    r = ccjax.refine(base_cage, 2)
    D_cage = sculpt(r.cage)
    D = ccjax.Surface(D_cage)
    print(f"base {base_cage!r} ({B.num_ptex} ptex faces), detail {D_cage!r}")

    t0 = time.perf_counter()
    bake = bk.bake_displacement(B, D, args.res)
    print(f"baked {bake.tangent.shape} in {time.perf_counter() - t0:.2f} s; max |d| = "
          f"{np.abs(bake.world).max():.4f}, levels = {bake.levels}")
    npz = os.path.join(args.outdir, "spot_displacement.npz")
    png = os.path.join(args.outdir, "spot_displacement.png")
    bake.save(npz, overwrite=True)
    bk.write_atlas_png(png, bake, overwrite=True)
    z = bk.load_bake(npz)
    print(f"wrote {npz} ({os.path.getsize(npz) / 1e6:.1f} MB; keys {sorted(z)}) and {png}")

    # 3. re-apply
    face, u, v = bk._texel_queries(B.num_ptex, args.res)
    ff, fu, fv, _, _ = r.map_ptex(face, u, v)
    exact = evaluate_chunked(D, D._check_control_points(None), ff, fu, fv, order=0)[0][:, 0]
    exact = exact.reshape(bake.world.shape)
    again = bk.apply_displacement(B, z["displacement"], space="tangent")
    err = np.abs(again - exact).max()
    print(f"re-applied tangent-space displacement vs D's limit surface: max error {err:.2e}")
    assert err < 1e-13

    # 4. against a mesh
    try:
        import rtree  # noqa: F401
    except ImportError:
        print("rtree not installed: skipping the mesh bake")
        return
    scan = tessellate(D, 2)
    t0 = time.perf_counter()
    mb = bk.bake_to_mesh(B, scan, args.res)
    dt = time.perf_counter() - t0
    both = mb.hit
    dn = np.abs(mb.tangent[..., 2] - bake.tangent[..., 2])[both]
    print(f"mesh bake against {len(scan.faces)} triangles in {dt:.2f} s: {mb.misses} miss(es) "
          f"of {mb.hit.size} texels; |normal component - exact| median {np.median(dn):.2e}, "
          f"max {dn.max():.2e} (the mesh ray hits D along B's normal, not at the same (u, v))")
    mesh_png = os.path.join(args.outdir, "spot_scan_displacement.png")
    bk.write_atlas_png(mesh_png, mb, overwrite=True)
    print(f"wrote {mesh_png}")


if __name__ == "__main__":
    main()
