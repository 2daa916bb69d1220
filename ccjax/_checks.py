"""Input checks shared by the library and the command line."""

import numpy as np


def check_points(pts, what="points"):
    """(M, 3) float64 copy of a point set; ValueError for a non-numeric array, a wrong
    shape, an empty set or non-finite coordinates (names the first bad row)."""
    pts = np.asarray(pts)
    if pts.dtype == object or not np.issubdtype(pts.dtype, np.number):
        raise ValueError(f"{what}: points must be a numeric (M, 3) array")
    pts = pts.astype(np.float64)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise ValueError(f"{what}: points must have shape (M, 3), got {pts.shape}")
    if pts.shape[0] == 0:
        raise ValueError(f"{what}: no points (empty point set)")
    bad = np.flatnonzero(~np.all(np.isfinite(pts), axis=1))
    if bad.size:
        raise ValueError(f"{what}: point {bad[0]} = {pts[bad[0]].tolist()} is not finite "
                         f"(NaN or infinite coordinates; {bad.size} such points)")
    return pts


def safe_norm(a, axis=-1):
    """Euclidean norm along ``axis`` without overflow or underflow (NumPy, float64):
    each vector is divided by its largest |entry| before squaring."""
    a = np.asarray(a, np.float64)
    m = np.max(np.abs(a), axis=axis, keepdims=True)
    ms = np.where(m > 0, m, 1.0)
    return np.squeeze(m, axis) * np.sqrt(np.sum((a / ms) ** 2, axis=axis))


def pow2_scale(*arrays) -> float:
    """A power of two near the largest |entry| of the arrays (1.0 if all are zero): dividing
    by it is exact in binary floating point and brings the data to O(1)."""
    m = max((float(np.max(np.abs(a))) if np.size(a) else 0.0) for a in arrays)
    if not (m > 0 and np.isfinite(m)):
        return 1.0
    return float(np.ldexp(1.0, int(np.frexp(m)[1])))
