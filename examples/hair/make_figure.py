"""Figure-1-style hairs on the exact limit surface of an open cage with many boundary EVs.

An open, bumpy 7 x 7 quad sheet with two holes and three notches cut out, so that its
boundary has extraordinary vertices of valence 2 (convex corners) and 4 (concave
corners, hole corners) all around, plus one pentagon on the boundary (an n-gon: an
interior EV of valence 5 at its centre). Panels: the cage, hairs at area-uniform roots
(``ccjax.area_samples(surface, N)``: density uniform on the surface, whatever the size of a
face) drawn as short segments along the normal, for two counts, and the hair density of
every ptex face (hairs per unit area) for those roots against a fixed n x n per face
(``ccjax.stratified_samples(surface, n)``), which crowds small faces.

The hair roots are checked to lie on the limit surface: their closest points found
by ``ccjax._apps.project.project`` from a KD-tree start (not from the roots' own (u, v))
are at round-off distance.

Run (from the repository root; matplotlib comes with ccjax):

    .venv/bin/python examples/hair/make_figure.py [-o examples/hair/hair.png]
"""

import argparse
import time

import jax

jax.config.update("jax_enable_x64", True)

import matplotlib  # noqa: E402

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from mpl_toolkits.mplot3d.art3d import Line3DCollection, Poly3DCollection  # noqa: E402

import ccjax  # noqa: E402
from ccjax import area_samples, face_areas, project, stratified_samples, tessellate  # noqa: E402


def open_cage():
    n = 7
    vid = lambda i, j: j * (n + 1) + i  # noqa: E731
    removed = {(1, 1), (4, 4), (5, 4), (0, 6), (3, 0), (6, 2)}
    faces = [[vid(i, j), vid(i + 1, j), vid(i + 1, j + 1), vid(i, j + 1)]
             for j in range(n) for i in range(n) if (i, j) not in removed]
    V = []
    for j in range(n + 1):
        for i in range(n + 1):
            x, y = 2 * i / n - 1, 2 * j / n - 1
            V.append([x, y, 0.35 * np.exp(-3 * (x * x + y * y)) + 0.12 * np.sin(3 * x) * np.cos(2 * y)])
    V = np.array(V)
    # turn the top-row quad (2, 6) into a pentagon: add a point on its boundary edge
    a, b = vid(3, 7), vid(2, 7)
    mid = len(V)
    V = np.vstack([V, 0.5 * (V[a] + V[b]) + [0, 0, 0.05]])
    for f in faces:
        for k in range(len(f)):
            if f[k] == a and f[(k + 1) % len(f)] == b:
                f.insert(k + 1, mid)
                break
            if f[k] == b and f[(k + 1) % len(f)] == a:
                f.insert(k + 1, mid)
                break
    used = np.unique(np.concatenate(faces))
    remap = -np.ones(len(V), int)
    remap[used] = np.arange(used.size)
    return ccjax.Cage(V[used], [remap[f] for f in faces])


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("-o", "--output", default="examples/hair/hair.png")
    ap.add_argument("--length", type=float, default=0.035, help="hair length")
    ap.add_argument("--counts", type=int, nargs=2, default=(15_000, 60_000),
                    help="hairs in the two hair panels (area-uniform roots)")
    args = ap.parse_args(argv)

    cage = open_cage()
    surface = ccjax.Surface(cage)
    topo = surface.topology
    kind = np.asarray(topo.vertex_kind)
    val = np.asarray(topo.vertex_valence)
    bev = np.flatnonzero(kind == 4)
    hist = {int(k): int(c) for k, c in zip(*np.unique(val[bev], return_counts=True))}
    print(f"{cage!r}: {surface.num_ptex} ptex faces; boundary EVs by valence {hist}, "
          f"interior EVs {int(np.sum(kind == 3))}")

    mesh = tessellate(surface, 8)
    area = face_areas(surface)
    hairs = {}
    for n in args.counts:
        t0 = time.perf_counter()
        s = area_samples(surface, n, seed=n)
        dt = time.perf_counter() - t0
        t0 = time.perf_counter()
        pr = project(surface, s.position)
        dtp = time.perf_counter() - t0
        print(f"{n} area-uniform hairs in {dt:.2f} s; roots projected in {dtp:.2f} s, "
              f"max distance to the limit surface {pr.distance.max():.2e}, "
              f"all converged: {bool(np.all(pr.converged))}")
        assert pr.distance.max() < 1e-12, "hair roots must lie on the limit surface"
        hairs[n] = s
    per_face = 20
    strat = stratified_samples(surface, per_face, seed=per_face)

    fig = plt.figure(figsize=(15, 4.2), dpi=100)
    gs = fig.add_gridspec(1, 3, left=0.0, right=0.75, top=0.9, bottom=0.05, wspace=0.02)
    view = dict(elev=38, azim=-62)
    lim = (-1.05, 1.05)

    def panel(k, title):
        ax = fig.add_subplot(gs[0, k], projection="3d")
        ax.view_init(**view)
        ax.set_xlim(*lim)
        ax.set_ylim(*lim)
        ax.set_zlim(-0.45, 0.75)
        ax.set_box_aspect((1, 1, 0.55))
        ax.set_axis_off()
        ax.set_title(title, fontsize=10)
        return ax

    ax = panel(0, f"cage, 2 x 2 model units ({cage.num_faces} faces;\n"
                  f"red: the {len(bev)} boundary extraordinary vertices)")
    polys = [cage.vertices[f] for f in cage.faces]
    ax.add_collection3d(Poly3DCollection(polys, facecolor=(0.8, 0.85, 0.95, 0.4),
                                         edgecolor="k", linewidth=0.6))
    ax.scatter(*cage.vertices[bev].T, color="crimson", s=8, depthshade=False)

    light = np.array([0.3, -0.5, 0.8]) / np.linalg.norm([0.3, -0.5, 0.8])

    def shaded(ax, alpha=1.0):
        tri = mesh.vertices[mesh.faces]
        nrm = mesh.vertex_normals[mesh.faces].mean(1)
        shade = 0.35 + 0.65 * np.clip(np.abs(nrm @ light), 0, 1)
        col = np.stack([0.55 * shade, 0.7 * shade, 0.9 * shade, np.full(shade.size, alpha)], 1)
        ax.add_collection3d(Poly3DCollection(tri, facecolors=col, linewidth=0))

    total = float(area.sum())
    for k, n in enumerate(args.counts):
        s = hairs[n]
        ax = panel(1 + k, f"{n:,} hairs on the exact limit surface\n"
                          f"(area-uniform roots, {n / total:,.0f} per unit area)")
        shaded(ax, 0.9)
        seg = np.stack([s.position, s.position + args.length * s.normal], 1)
        ax.add_collection3d(Line3DCollection(seg, colors=(0.25, 0.12, 0.02, 0.8),
                                             linewidths=0.3 if k == 0 else 0.12))
    # density per ptex face: hairs / area, for the area-uniform roots and a fixed n x n per face
    ax = fig.add_axes((0.8, 0.14, 0.185, 0.74))
    n0 = args.counts[0]
    cnt = np.bincount(hairs[n0].face, minlength=surface.num_ptex)
    cst = np.bincount(strat.face, minlength=surface.num_ptex)
    ax.scatter(area, cst / area, s=9, color="0.55", marker="s",
               label=f"{per_face} x {per_face} per ptex face ({len(strat):,})")
    ax.scatter(area, cnt / area, s=9, color=(0.45, 0.22, 0.04),
               label=f"area-uniform ({n0:,}, as drawn)")
    ax.axhline(n0 / total, color="k", lw=0.8, ls="--", label="uniform density N / area")
    ax.set_yscale("log")
    fmt = matplotlib.ticker.ScalarFormatter()
    fmt.set_scientific(False)
    ax.yaxis.set_major_locator(matplotlib.ticker.FixedLocator(
        [1000, 2000, 3000, 5000, 10_000, 20_000, 30_000, 50_000, 100_000]))
    ax.yaxis.set_major_formatter(fmt)
    ax.yaxis.set_minor_formatter(matplotlib.ticker.NullFormatter())
    ax.set_xlabel("ptex face area (model units$^2$)")
    ax.set_ylabel("hairs per unit area (model units$^{-2}$)")
    ax.set_title(f"hair density of each of the {surface.num_ptex} ptex faces", fontsize=10)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=7, loc="upper right")
    fig.savefig(args.output)
    print(f"written {args.output}")


if __name__ == "__main__":
    main()
