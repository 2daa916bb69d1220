"""Input checks shared by the library and the command line."""

import numpy as np


def check_points(pts, what="points"):
    """ValueError for an empty set or non-finite coordinates (names the first bad row)."""
    pts = np.asarray(pts)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise ValueError(f"{what}: points must have shape (Q, 3), got {pts.shape}")
    if pts.shape[0] == 0:
        raise ValueError(f"{what}: no points (empty point set)")
    bad = np.flatnonzero(~np.all(np.isfinite(pts), axis=1))
    if bad.size:
        raise ValueError(f"{what}: point {bad[0]} = {pts[bad[0]].tolist()} is not finite "
                         f"({bad.size} such points)")
