"""Vector-displacement baking: Spot's cage B, a sculpted detail cage D = refine(B, 2) + edits.

1. D: Spot refined twice (``ccjax.refine``: documented child order), every vertex moved
   along its refined-cage normal by a bumpy pattern, plus a small tangential swirl (so
   the displacement is a genuine vector displacement, not a height map).
2. Bake D - B at res x res texels of every ptex face of B, in world space and in B's
   tangent frame (t = B_u / |B_u|, b = n x t, n); save ``spot_displacement.npz``, the
   raw PNG atlas ``spot_displacement_atlas.png`` (``ccjax.write_atlas_png`` with its colour
   key strip) and, with matplotlib, the labelled figure ``spot_displacement.png`` (the RGB
   atlas with its key, and each component with a colour bar in model units).
3. Re-apply the tangent-space displacement to B and compare with D's limit surface at
   the texels (round-off).
4. Bake against a triangle mesh (D's limit surface tessellated, standing in for a scan)
   along B's normals; report misses and the difference of the normal components; the same
   two images as ``spot_scan_displacement_atlas.png`` and ``spot_scan_displacement.png``.

Run from the repository root (needs rtree for step 4: ``pip install rtree``):

    .venv/bin/python examples/baking/bake_example.py [--res 16] [--outdir examples/baking]

The same through the command line:

    ccjax refine builtin:spot -o spot2.obj --levels 2      # then edit spot2.obj
    ccjax bake builtin:spot spot2.obj --res 16 -o d.npz --png d.png
    ccjax bake builtin:spot --mesh scan.ply --res 16 -o s.npz --png s.png
"""

import argparse
import importlib.util
import os
import time

import jax

jax.config.update("jax_enable_x64", True)

import numpy as np  # noqa: E402

import ccjax  # noqa: E402
from ccjax._apps import bake as bk  # noqa: E402
from ccjax import builtin_cage  # noqa: E402
from ccjax._eval.batch import evaluate_chunked  # noqa: E402
from ccjax import tessellate  # noqa: E402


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


def tiles(values, res, fill=np.nan):
    """(P, res, res) values laid out like ``ccjax.write_atlas_png`` (tile per ptex face,
    u right, v up, one-pixel gaps), as an (H, W) float image with ``fill`` in the gaps."""
    P = values.shape[0]
    cols = int(np.ceil(np.sqrt(P)))
    rows = int(np.ceil(P / cols))
    img = np.full((rows * (res + 1) + 1, cols * (res + 1) + 1), fill)
    for p in range(P):
        r, c = divmod(p, cols)
        y0, x0 = 1 + r * (res + 1), 1 + c * (res + 1)
        img[y0:y0 + res, x0:x0 + res] = values[p].T[::-1]
    return img


def figure(path, bake, scale, title):
    """The atlas as a labelled figure: RGB tiles with their colour key, then d.t, d.b, d.n
    each on a diverging colour map with one colour bar in model units (+-scale)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rgb = bk.atlas_image(bake.tangent, bake.hit, vmax=scale)
    P, res = bake.tangent.shape[:2]
    fig = plt.figure(figsize=(13, 4.8))
    gs = fig.add_gridspec(2, 4, height_ratios=[1, 0.16], hspace=0.3, wspace=0.12,
                          left=0.06, right=0.99, top=0.87, bottom=0.1)
    ax = fig.add_subplot(gs[0, 0])
    ax.imshow(rgb, interpolation="nearest")
    ax.set_title("RGB = 0.5 + 0.5 d / s of (d.t, d.b, d.n)", fontsize=9)
    labels = ("d.t: along B_u", "d.b = n x t", "d.n: along the normal")
    cmap = matplotlib.colormaps["RdBu_r"].copy()
    cmap.set_bad("0.15")
    for k in range(3):
        a = fig.add_subplot(gs[0, k + 1])
        comp = np.where(bake.hit, bake.tangent[..., k], np.nan)
        im = a.imshow(tiles(comp, res), cmap=cmap, vmin=-scale, vmax=scale,
                      interpolation="nearest")
        a.set_title(labels[k], fontsize=9)
    for a in fig.axes:
        a.set_xticks([])
        a.set_yticks([])
        a.set_xlabel(f"{P} ptex faces, {res} x {res} texels each (u right, v up)", fontsize=8)
    # colour key of the RGB atlas: a ramp per channel, the others at mid-grey
    key = fig.add_subplot(gs[1, 0])
    ramp = np.linspace(0, 1, 256)
    strip = np.full((3, 256, 3), 0.5)
    for c in range(3):
        strip[c, :, c] = ramp
    key.imshow(strip, aspect="auto", extent=(-scale, scale, 2.5, -0.5))
    key.set_yticks([0, 1, 2], ["t (R)", "b (G)", "n (B)"], fontsize=7)
    key.set_xticks([-scale, 0, scale], [f"{-scale:.3g}", "0", f"{scale:.3g}"], fontsize=7)
    for lbl, ha in zip(key.get_xticklabels(), ("left", "center", "right")):
        lbl.set_horizontalalignment(ha)
    key.set_xlabel("displacement component (model units)", fontsize=8)
    cax = fig.add_subplot(gs[1, 1:])
    cb = fig.colorbar(im, cax=cax, orientation="horizontal",
                      ticks=np.linspace(-scale, scale, 5), format="%.3g")
    clipped = np.count_nonzero(np.abs(bake.tangent) > scale)
    cb.set_label(f"displacement component (model units; s = {scale:.3g}, base's bbox diagonal "
                 f"{bk._bbox_diagonal(bake.base_position):.3g}; dark: no tile / missed texel"
                 + (f"; {clipped} components beyond +-s clipped" if clipped else "") + ")",
                 fontsize=8)
    cb.ax.tick_params(labelsize=7)
    lbls = cb.ax.get_xticklabels()
    lbls[0].set_horizontalalignment("left")
    lbls[-1].set_horizontalalignment("right")
    fig.suptitle(title, fontsize=11)
    fig.savefig(path, dpi=80)
    plt.close(fig)


def write_images(outdir, stem, bake, title, vmax=None):
    atlas = os.path.join(outdir, f"{stem}_atlas.png")
    scale = bk.write_atlas_png(atlas, bake, overwrite=True, key=True, vmax=vmax)
    out = [atlas]
    try:
        figure(os.path.join(outdir, f"{stem}.png"), bake, scale, title)
        out.append(os.path.join(outdir, f"{stem}.png"))
    except ImportError:
        print("matplotlib not installed: no labelled figure")
    print(f"wrote {', '.join(out)} (colour scale s = {scale:.4g} model units)")
    return scale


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
    bake.save(npz, overwrite=True)
    z = bk.load_bake(npz)
    print(f"wrote {npz} ({os.path.getsize(npz) / 1e6:.1f} MB; keys {sorted(z)})")
    scale = write_images(args.outdir, "spot_displacement", bake,
                 f"Spot: detail cage D (refined twice, sculpted) - base B, baked at {args.res} x "
                 f"{args.res} texels per ptex face, in B's tangent frame")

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
    if importlib.util.find_spec("rtree") is None:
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
    # the same colour scale as the surface bake (vmax), so the two figures compare directly;
    # the few rays that hit another part of the mesh are clipped
    write_images(args.outdir, "spot_scan_displacement", mb,
                 f"Spot against a scan-like mesh ({len(scan.faces):,} triangles of D) along B's "
                 f"normals: {mb.misses} missed texel(s); colour scale of the surface bake",
                 vmax=scale)


if __name__ == "__main__":
    main()
