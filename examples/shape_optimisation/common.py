"""Shared helpers of the shape-optimisation examples: a BFGS loop that records its history,
and matplotlib (Agg) plots of limit surfaces and energy curves."""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")
import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import optimistix as optx  # noqa: E402
from mpl_toolkits.mplot3d.art3d import Poly3DCollection  # noqa: E402


def bfgs(fn, y0, args, steps, rtol=1e-10, atol=1e-12, callback=None):
    """Run optimistix.BFGS step by step on fn(y, args) -> (value, aux); returns (y, history).

    history: list of (step, value, aux) at every iterate (step 0 = start).
    """
    solver = optx.BFGS(rtol=rtol, atol=atol)
    f_struct, aux_struct = jax.eval_shape(lambda y: fn(y, args), y0)
    tags = frozenset()
    state = solver.init(fn, y0, args, {}, f_struct, aux_struct, tags)
    step = jax.jit(lambda y, state, args: solver.step(fn, y, args, {}, state, tags))
    term = jax.jit(lambda y, state, args: solver.terminate(fn, y, args, {}, state, tags))
    feval = jax.jit(fn)
    y = y0
    history = []
    for k in range(steps + 1):
        val, aux = feval(y, args)
        history.append((k, float(val), jax.tree_util.tree_map(np.asarray, aux)))
        if callback is not None:
            callback(k, float(val), aux)
        if k == steps:
            break
        y, state, _ = step(y, state, args)
        done, _ = term(y, state, args)
        if bool(done):
            val, aux = feval(y, args)
            history.append((k + 1, float(val), jax.tree_util.tree_map(np.asarray, aux)))
            break
    return y, history


def surface_quads(surface, X, n=6):
    """(F * n * n, 4, 3) quads of the limit surface, n x n per ptex face."""
    t = np.linspace(0.0, 1.0, n + 1)
    uu, vv = np.meshgrid(t, t, indexing="ij")
    P = surface.num_ptex
    face = np.repeat(np.arange(P), (n + 1) ** 2)
    pos = np.asarray(surface.evaluate(face, np.tile(uu.ravel(), P), np.tile(vv.ravel(), P),
                                      order=0, control_points=jnp.asarray(X)).position)
    pos = pos.reshape(P, n + 1, n + 1, 3)
    q = np.stack([pos[:, :-1, :-1], pos[:, 1:, :-1], pos[:, 1:, 1:], pos[:, :-1, 1:]], axis=3)
    return q.reshape(-1, 4, 3)


def bounds(surface, Xs, n=6):
    """(centre, half-width) of a cube holding the limit surfaces and cages of every X in Xs."""
    pts = np.concatenate([np.concatenate([surface_quads(surface, X, n).reshape(-1, 3),
                                          np.asarray(X)]) for X in Xs])
    lo, hi = pts.min(0), pts.max(0)
    return (lo + hi) / 2, 0.52 * (hi - lo).max()


def draw_surface(ax, surface, X, title, cage=True, n=6, box=None):
    """Shaded limit surface (shading = lighting only) and its cage; ``box``: (centre,
    half-width) of the axes cube, shared by panels that must be compared."""
    quads = surface_quads(surface, X, n)
    nrm = np.cross(quads[:, 2] - quads[:, 0], quads[:, 3] - quads[:, 1])
    nrm /= np.maximum(np.linalg.norm(nrm, axis=1, keepdims=True), 1e-300)
    light = np.array([0.4, -0.5, 0.75])
    light /= np.linalg.norm(light)
    shade = 0.35 + 0.65 * np.abs(nrm @ light)
    colors = plt.cm.Blues(0.35 + 0.5 * shade)
    ax.add_collection3d(Poly3DCollection(quads, facecolors=colors, edgecolors="none"))
    Xn = np.asarray(X)
    if cage:
        for f in surface.cage.faces:
            loop = Xn[np.r_[f, f[:1]]]
            ax.plot(loop[:, 0], loop[:, 1], loop[:, 2], color="0.3", lw=0.5)
    c, r = box if box is not None else bounds(surface, [X], n)
    ax.set_xlim(c[0] - r, c[0] + r)
    ax.set_ylim(c[1] - r, c[1] + r)
    ax.set_zlim(c[2] - r, c[2] + r)
    ax.set_box_aspect((1, 1, 1))
    ax.set_title(title, fontsize=10, pad=0)
    for name, axis in (("x", ax.xaxis), ("y", ax.yaxis), ("z", ax.zaxis)):
        axis.set_pane_color((1, 1, 1, 0))
        axis.set_tick_params(labelsize=7, pad=0)
        axis.label.set_size(8)
    ax.set_xlabel("x", labelpad=-4)
    ax.set_ylabel("y", labelpad=-4)
    ax.set_zlabel("z", labelpad=-4)


def before_after(path, surface, X0, X1, titles, note="model units"):
    """Start and result side by side, on the same axes (same limits, same view)."""
    box = bounds(surface, [X0, X1])
    fig = plt.figure(figsize=(9, 4.8))
    for i, (X, t) in enumerate(((X0, titles[0]), (X1, titles[1]))):
        ax = fig.add_subplot(1, 2, i + 1, projection="3d")
        ax.view_init(elev=22, azim=-60)
        draw_surface(ax, surface, X, t, box=box)
    fig.subplots_adjust(left=0.0, right=0.97, bottom=0.06, top=0.9, wspace=0.08)
    fig.text(0.5, 0.015, f"limit surface (shaded) and control cage (lines); same axes in both "
             f"panels, {note}", ha="center", fontsize=8, color="0.3")
    fig.savefig(path, dpi=100)
    plt.close(fig)


def curve(path, xs, ys, ylabel, title, logy=False, extra=None):
    from matplotlib.ticker import LogLocator, ScalarFormatter

    fig, ax = plt.subplots(figsize=(5.5, 3.6))
    ax.plot(xs, ys, "o-", ms=3)
    if extra is not None:
        ax.axhline(extra[0], color="0.5", ls="--", lw=1, label=extra[1])
        ax.legend()
    if logy:
        ax.set_yscale("log")
        if max(ys) / min(ys) < 20:  # under ~a decade: label the minor ticks in plain numbers
            ax.yaxis.set_major_locator(LogLocator(subs=(1.0, 2.0, 3.0, 4.0, 5.0, 7.0)))
            fmt = ScalarFormatter()
            fmt.set_scientific(False)
            ax.yaxis.set_major_formatter(fmt)
            ax.yaxis.set_minor_formatter(plt.NullFormatter())
    ax.set_xlabel("BFGS iteration")
    ax.set_ylabel(ylabel)
    ax.set_title(title, fontsize=10)
    ax.grid(alpha=0.3, which="both" if logy else "major")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
