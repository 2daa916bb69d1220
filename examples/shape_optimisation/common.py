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


def draw_surface(ax, surface, X, title, cage=True, n=6):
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
    lo, hi = quads.reshape(-1, 3).min(0), quads.reshape(-1, 3).max(0)
    c, r = (lo + hi) / 2, (hi - lo).max() / 2
    ax.set_xlim(c[0] - r, c[0] + r)
    ax.set_ylim(c[1] - r, c[1] + r)
    ax.set_zlim(c[2] - r, c[2] + r)
    ax.set_box_aspect((1, 1, 1))
    ax.set_title(title, fontsize=9)
    ax.set_axis_off()


def before_after(path, surface, X0, X1, titles):
    fig = plt.figure(figsize=(9, 4.5))
    for i, (X, t) in enumerate(((X0, titles[0]), (X1, titles[1]))):
        ax = fig.add_subplot(1, 2, i + 1, projection="3d")
        ax.view_init(elev=22, azim=-60)
        draw_surface(ax, surface, X, t)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def curve(path, xs, ys, ylabel, title, logy=False, extra=None):
    fig, ax = plt.subplots(figsize=(5.5, 3.6))
    ax.plot(xs, ys, "o-", ms=3)
    if extra is not None:
        ax.axhline(extra[0], color="0.5", ls="--", lw=1, label=extra[1])
        ax.legend()
    if logy:
        ax.set_yscale("log")
    ax.set_xlabel("BFGS iteration")
    ax.set_ylabel(ylabel)
    ax.set_title(title, fontsize=10)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
