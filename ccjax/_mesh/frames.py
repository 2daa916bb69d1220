"""The quarter-turn frames of a quad: the one table behind every change of ptex frame.

``ROT[m]`` is the linear part of re-listing a quad from its corner m (m quarter turns):
x' = ROT[m] x + OFF[m] maps the unit square onto itself. The same matrices are the linear
part of (u, v) -> (t, s) for ptex edge m (``walk``: t along the edge, s the depth into the
face) and d(child uv) / d(parent uv) / 2 of the quadrant child m of a refined quad
(``refine``)."""

import numpy as np
from numpy.typing import ArrayLike

ROT = np.array([[[1, 0], [0, 1]], [[0, 1], [-1, 0]], [[-1, 0], [0, -1]], [[0, -1], [1, 0]]],
               dtype=np.int64)
ROT.setflags(write=False)
OFF = np.array([[0, 0], [0, 1], [1, 1], [1, 0]], dtype=np.int64)
OFF.setflags(write=False)
#: swapping u and v (the mirror of a boundary fan past its middle)
SWAP = np.array([[0, 1], [1, 0]], dtype=np.int64)
SWAP.setflags(write=False)


def rotation_matrix(r: ArrayLike) -> np.ndarray:
    """(..., 2, 2) integer matrices ROT[r % 4]: d(fine uv)/d(coarse uv) = scale * ROT(r)."""
    return ROT[np.asarray(r) % 4].copy()  # the caller's to change, never the table


def tangent_frame(du, normal):
    """(t, b) of the frame (t, b, n): t = du / |du|, b = n x t (NumPy, (Q, 3) each).

    Where du is zero (at an extraordinary vertex) t is the coordinate axis least
    aligned with n, projected onto the tangent plane.
    """
    du = np.asarray(du, np.float64)
    n = np.asarray(normal, np.float64)
    t = du - np.sum(du * n, -1, keepdims=True) * n  # du is tangent already; guards round-off
    ln = np.linalg.norm(t, axis=-1, keepdims=True)
    bad = ln[:, 0] <= 1e-300
    if np.any(bad):
        axis = np.eye(3)[np.argmin(np.abs(n[bad]), axis=-1)]
        alt = axis - np.sum(axis * n[bad], -1, keepdims=True) * n[bad]
        t[bad] = alt
        ln[bad] = np.linalg.norm(alt, axis=-1, keepdims=True)
    t = t / ln
    b = np.cross(n, t)
    return t, b
