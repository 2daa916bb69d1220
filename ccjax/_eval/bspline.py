"""Uniform cubic B-spline basis functions and their derivatives (JAX, one query).

Grid order of a bicubic patch: control point (i, j), i along u and j along v,
both in {-1, 0, 1, 2}, sits at index ``4 * (j + 1) + (i + 1)``; the patch
domain is the middle cell [0, 1]^2.
"""

import jax.numpy as jnp


def cubic_basis(t, order: int):
    """Uniform cubic B-spline basis at t in [0, 1] (extrapolates outside).

    Returns a tuple of up to 3 arrays of shape t.shape + (4,): the values and,
    for ``order >= 1`` / ``2``, the first and second derivatives.
    """
    s = 1.0 - t
    t2 = t * t
    t3 = t2 * t
    b = jnp.stack([s * s * s, 3.0 * t3 - 6.0 * t2 + 4.0, -3.0 * t3 + 3.0 * t2 + 3.0 * t + 1.0, t3],
                  axis=-1) / 6.0
    out = [b]
    if order >= 1:
        out.append(jnp.stack([-0.5 * s * s, 1.5 * t2 - 2.0 * t, -1.5 * t2 + t + 0.5, 0.5 * t2],
                             axis=-1))
    if order >= 2:
        out.append(jnp.stack([s, 3.0 * t - 2.0, -3.0 * t + 1.0, t], axis=-1))
    return tuple(out)


def patch_weights(u, v, order: int):
    """Weights (nd, 16) of a bicubic patch's 16 control points at one (u, v).

    Rows: position; then d/du, d/dv (order >= 1); then d2/du2, d2/dudv,
    d2/dv2 (order 2). ``nd`` = 1, 3 or 6.
    """
    bu = cubic_basis(u, order)
    bv = cubic_basis(v, order)

    def outer(a, b):  # a along u (fast index), b along v
        return (b[:, None] * a[None, :]).reshape(16)

    rows = [outer(bu[0], bv[0])]
    if order >= 1:
        rows += [outer(bu[1], bv[0]), outer(bu[0], bv[1])]
    if order >= 2:
        rows += [outer(bu[2], bv[0]), outer(bu[1], bv[1]), outer(bu[0], bv[2])]
    return jnp.stack(rows)


def chain_rule(w, A, order):
    """Map weights (nd, ...) from the leaf frame x to the user's (u, v): x = A (u, v) + b,
    A (2, 2)."""
    out = [w[0]]
    if order >= 1:
        out += [A[0, 0] * w[1] + A[1, 0] * w[2], A[0, 1] * w[1] + A[1, 1] * w[2]]
    if order >= 2:
        xx, xy, yy = w[3], w[4], w[5]

        def h(c, e):
            return (A[0, c] * A[0, e] * xx + (A[0, c] * A[1, e] + A[1, c] * A[0, e]) * xy
                    + A[1, c] * A[1, e] * yy)

        out += [h(0, 0), h(0, 1), h(1, 1)]
    return jnp.stack(out)


def num_derivatives(order: int) -> int:
    return (1, 3, 6)[order]
