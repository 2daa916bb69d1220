"""Figure-1-style hairs on the exact limit surface of an open cage with many boundary EVs.

An open, bumpy 7 x 7 quad sheet with two holes and three notches cut out, so that its
boundary has extraordinary vertices of valence 2 (convex corners) and 4 (concave
corners, hole corners) all around, plus one pentagon on the boundary (an n-gon: an
interior EV of valence 5 at its centre). Panels: the cage, its limit surface, and hairs grown at 20 x 20 and 70 x 70
jittered stratified (u, v) per ptex face as short segments along the normal.

The hair roots are checked to lie on the limit surface: their closest points found
by ``ccjax._project.project`` from a KD-tree start (not from the roots' own (u, v))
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
from ccjax._project import project  # noqa: E402
from ccjax._scatter import stratified_samples  # noqa: E402
from ccjax._tessellate import tessellate  # noqa: E402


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
    hairs = {}
    for n in (20, 70):
        t0 = time.perf_counter()
        s = stratified_samples(surface, n, seed=n)
        dt = time.perf_counter() - t0
        t0 = time.perf_counter()
        pr = project(surface, s.position)
        dtp = time.perf_counter() - t0
        print(f"{n} x {n} per face: {len(s)} hairs in {dt:.2f} s; roots projected in {dtp:.2f} s, "
              f"max distance to the limit surface {pr.distance.max():.2e}, "
              f"all converged: {bool(np.all(pr.converged))}")
        assert pr.distance.max() < 1e-12, "hair roots must lie on the limit surface"
        hairs[n] = s

    fig = plt.figure(figsize=(16, 4.6), dpi=130)
    view = dict(elev=38, azim=-62)
    lim = (-1.05, 1.05)

    def panel(k, title):
        ax = fig.add_subplot(1, 4, k, projection="3d")
        ax.view_init(**view)
        ax.set_xlim(*lim)
        ax.set_ylim(*lim)
        ax.set_zlim(-0.45, 0.75)
        ax.set_box_aspect((1, 1, 0.55))
        ax.set_axis_off()
        ax.set_title(title, fontsize=10)
        return ax

    ax = panel(1, "cage (boundary EVs: red)")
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

    ax = panel(2, "exact limit surface")
    shaded(ax)
    for n, k in ((20, 3), (70, 4)):
        s = hairs[n]
        ax = panel(k, f"{n} x {n} hairs per face ({len(s)})")
        shaded(ax, 0.9)
        seg = np.stack([s.position, s.position + args.length * s.normal], 1)
        ax.add_collection3d(Line3DCollection(seg, colors=(0.25, 0.12, 0.02, 0.8),
                                             linewidths=0.35 if n == 20 else 0.12))
    fig.tight_layout()
    fig.savefig(args.output)
    print(f"written {args.output}")


if __name__ == "__main__":
    main()
