"""Input checks shared by the library and the command line."""

import os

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


def check_memory(count: int, bytes_per_item: int, what: str,
                 hint: str = "ask for fewer, or split the request (e.g. by faces or seeds)") -> None:
    """Refuse (ValueError) a request of ``count`` items of about ``bytes_per_item`` bytes each
    that would not fit in half the available memory; the message gives both figures."""
    need = int(count) * int(bytes_per_item)
    try:
        avail = os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    except (ValueError, OSError, AttributeError):  # pragma: no cover - non-POSIX
        avail = 8 << 30
    if need > avail // 2:
        raise ValueError(
            f"{count} {what} need about {need / 2**30:.1f} GiB ({bytes_per_item} bytes each), "
            f"more than half of the {avail / 2**30:.1f} GiB of memory available; {hint}")
