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
5. The same surface bake in Spot's UV layout (``uv_size=``): a displacement texture
   ``spot_displacement_uv_atlas.png`` (``ccjax.write_uv_png``) with an 8-pixel gutter, the
   labelled figure ``spot_uv_displacement.png``, and the check that every chart pixel
   holds D - B at the limit point whose limit UV is the pixel's centre.
6. Texture projection through the limit UVs: the scan-like mesh's vertices projected onto
   B (``ccjax.project``; ``Projection.uv``), a texture looked up there (a UV checker
   here; any image works the same way), written as a coloured ``spot_scan_textured.ply``
   and drawn in ``spot_texture_projection.png``.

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


def save_figure(fig, path, other, title):
    import matplotlib.pyplot as plt

    fig.suptitle(title, fontsize=11)
    fig.savefig(path, dpi=80)
    plt.close(fig)
    print(f"wrote {other}, {path}")


def uv_texture(outdir, B, D, r, bake, scale):
    """Step 5: the UV-layout texture, its figure and the exactness check at its pixels."""
    uvb = bake.uv
    tx = uvb.texels
    on = tx.on
    f, u, v = tx.face[on], tx.u[on], tx.v[on]
    ff, fu, fv, _, _ = r.map_ptex(f, u, v)
    exact = evaluate_chunked(D, D._check_control_points(None), ff, fu, fv, order=0)[0][:, 0]
    base = evaluate_chunked(B, B._check_control_points(None), f, u, v, order=0)[0][:, 0]
    err = np.abs(base + uvb.world[on] - exact).max()
    print(f"UV texture {tx.width} x {tx.height}: {on.sum()} chart pixels (limit UV = pixel centre "
          f"to {tx.residual:.1e}), {uvb.padded.sum()} gutter pixels, {tx.outside} ptex faces "
          f"partly outside [0, 1]^2, {tx.overlaps} overlapping; B + d vs D at the chart "
          f"pixels: max error {err:.2e}")
    assert err < 1e-13 and tx.residual < 1e-12
    raw = os.path.join(outdir, "spot_displacement_uv_atlas.png")
    bk.write_uv_png(raw, bake, overwrite=True, vmax=scale)
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        print(f"wrote {raw}; matplotlib not installed: no labelled figure")
        return
    rgb = bk.uv_image(bake, vmax=scale)
    fig, axs = plt.subplots(1, 2, figsize=(12, 6.4), gridspec_kw=dict(wspace=0.08))
    ext = (0, 1, 0, 1)
    axs[0].imshow(rgb, extent=ext, interpolation="nearest")
    axs[0].set_title("RGB = 0.5 + 0.5 d / s of (d.t, d.b, d.n), t along dB/ds", fontsize=9)
    cmap = matplotlib.colormaps["RdBu_r"].copy()
    cmap.set_bad("0.85")
    dn = np.where(on | uvb.padded, uvb.tangent[..., 2], np.nan)
    im = axs[1].imshow(dn, extent=ext, cmap=cmap, vmin=-scale, vmax=scale, interpolation="nearest")
    axs[1].contour(np.flipud(on.astype(float)), levels=[0.5], extent=ext, colors="k",
                   linewidths=0.4)
    axs[1].set_title(f"d.n (black: the chart edges; outside them the {uvb.padding}-pixel gutter, "
                     "then background)", fontsize=9)
    for a in axs:
        a.set_xlabel("s")
        a.set_ylabel("t")
    cb = fig.colorbar(im, ax=axs, orientation="horizontal", fraction=0.05, pad=0.1)
    cb.set_label(f"displacement component (model units; s = {scale:.3g}; Spot's bbox diagonal "
                 f"{bk._bbox_diagonal(bake.base_position):.3g})", fontsize=8)
    save_figure(fig, os.path.join(outdir, "spot_uv_displacement.png"), raw,
                f"Spot: D - B baked into a {tx.width} x {tx.height} texture in Spot's UV layout, "
                "each pixel at the limit point whose limit UV is its centre")


def checker(n=512, cells=16):
    """A UV test texture (n x n RGB in [0, 1], row 0 at t = 1): a checkerboard whose hue
    runs along s and brightness along t, so any misplaced lookup shows."""
    s = (np.arange(n) + 0.5) / n
    S, T = np.meshgrid(s, 1 - s)
    check = ((np.floor(S * cells) + np.floor(T * cells)) % 2).astype(float)
    hue = np.stack([0.5 + 0.5 * np.cos(2 * np.pi * (S + k / 3)) for k in range(3)], -1)
    return (0.25 + 0.75 * check[..., None]) * (0.4 + 0.6 * T[..., None]) * hue


def lookup(image, st):
    """Bilinear lookup of an (H, W, C) image (row 0 at t = 1) at (N, 2) UVs, clamped."""
    H, W = image.shape[:2]
    x = np.clip(st[:, 0] * W - 0.5, 0, W - 1)
    y = np.clip((1 - st[:, 1]) * H - 0.5, 0, H - 1)
    x0, y0 = np.minimum(np.floor(x).astype(int), W - 2), np.minimum(np.floor(y).astype(int), H - 2)
    ax, ay = (x - x0)[:, None], (y - y0)[:, None]
    return ((1 - ay) * ((1 - ax) * image[y0, x0] + ax * image[y0, x0 + 1])
            + ay * ((1 - ax) * image[y0 + 1, x0] + ax * image[y0 + 1, x0 + 1]))


def texture_projection(outdir, B, scan):
    """Step 6: colour the scan's vertices with a texture through the limit UVs of their
    closest points on B."""
    from ccjax._apps.tessellate import ply_bytes

    tex = checker()
    t0 = time.perf_counter()
    pr = ccjax.project(B, np.asarray(scan.vertices))
    st = pr.uv
    colour = lookup(tex, st)
    dt = time.perf_counter() - t0
    print(f"projected {len(scan.vertices)} scan vertices onto B in {dt:.1f} s (max distance "
          f"{pr.distance.max():.3g}, {int((~pr.converged).sum())} not converged); UVs in "
          f"[{st.min():.3f}, {st.max():.3f}]")
    ply = os.path.join(outdir, "spot_scan_textured.ply")
    rgb8 = np.round(255 * colour).astype(np.uint8)
    with open(ply, "wb") as fh:
        fh.write(ply_bytes(np.asarray(scan.vertices), np.asarray(scan.faces),
                           [(c, rgb8[:, k]) for k, c in enumerate(("red", "green", "blue"))]))
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
        from mpl_toolkits.mplot3d.art3d import Poly3DCollection
    except ImportError:
        print(f"wrote {ply}; matplotlib not installed: no figure")
        return
    fig = plt.figure(figsize=(14, 5.2))
    gs = fig.add_gridspec(1, 3, width_ratios=[1, 1.6, 1.6], wspace=0.02, left=0.04, right=1.0,
                          top=0.88, bottom=0.1)
    a0 = fig.add_subplot(gs[0])
    a0.imshow(tex, extent=(0, 1, 0, 1))
    a0.scatter(st[::7, 0], st[::7, 1], s=1.0, c="w", edgecolors="none", alpha=0.8)
    a0.set_title("texture, and the limit UVs of the\nprojected scan vertices (every 7th)",
                 fontsize=9)
    a0.set_xlabel("s")
    a0.set_ylabel("t")
    V, F = np.asarray(scan.vertices), np.asarray(scan.faces)
    fc = colour[F].mean(1)
    for k, (elev, azim) in enumerate(((15, -60), (15, 120))):
        a = fig.add_subplot(gs[k + 1], projection="3d")
        a.add_collection3d(Poly3DCollection(V[F], facecolors=fc, edgecolors="none"))
        lo, hi = V.min(0), V.max(0)
        c, h = (lo + hi) / 2, (hi - lo).max() / 2.6
        a.set_xlim(c[0] - h, c[0] + h)
        a.set_ylim(c[1] - h, c[1] + h)
        a.set_zlim(c[2] - h, c[2] + h)
        a.view_init(elev=elev, azim=azim, vertical_axis="y")
        a.set_axis_off()
    save_figure(fig, os.path.join(outdir, "spot_texture_projection.png"), ply,
                f"Texture projection: {len(V)} vertices of the scan-like mesh coloured through "
                "the limit UVs of their closest points on Spot's limit surface")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--res", type=int, default=16)
    ap.add_argument("--uv-size", type=int, default=512, help="side of the UV-layout texture")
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
    bake = bk.bake_displacement(B, D, args.res, uv_size=args.uv_size, padding=8)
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

    # 5. the UV-layout texture (baked in step 2)
    uv_texture(args.outdir, B, D, r, bake, scale)

    # 6. texture projection; 4. the bake against a mesh
    scan = tessellate(D, 2)
    texture_projection(args.outdir, B, scan)
    if importlib.util.find_spec("rtree") is None:
        print("rtree not installed: skipping the mesh bake")
        return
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
