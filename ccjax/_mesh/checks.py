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


def _plain(x):
    """A number as a user wrote it: 3, 1.5, inf (no numpy repr)."""
    if isinstance(x, (np.integer, int)):
        return str(int(x))
    return repr(float(x)) if np.isfinite(x) else str(float(x))


def check_queries(face, u, v, num_ptex: int, strict: bool = True, holes=None):
    """Concrete ptex queries checked in the caller's own dtype, before any narrowing cast:
    (face int64, u float64, v float64) NumPy arrays, or ValueError naming the first bad query
    (its index in the batch) and how many are bad.

    face: integers (any integer dtype, or floats with integral values); bool, complex,
    string and object arrays are refused. u, v: real numbers, finite, in [0, 1] (strict).
    holes: optional (num_ptex,) cage face id of every ptex face that is a hole (-1 where it
    is part of the surface): queries there are refused."""
    fn, un, vn = np.asarray(face), np.asarray(u), np.asarray(v)
    if fn.ndim != 1 or un.shape != fn.shape or vn.shape != fn.shape:
        raise ValueError(f"face, u and v must be 1-D arrays of one length, got shapes "
                         f"{fn.shape}, {un.shape}, {vn.shape}")
    if fn.dtype == bool or not (np.issubdtype(fn.dtype, np.integer)
                                or np.issubdtype(fn.dtype, np.floating)):
        raise ValueError(f"face must hold integer ptex ids, got dtype {fn.dtype}")
    if np.issubdtype(fn.dtype, np.floating):
        bad = np.flatnonzero(~np.isfinite(fn) | (fn != np.round(fn)))
        if bad.size:
            raise ValueError(f"query {bad[0]}: face id {_plain(fn[bad[0]])} is not an integer "
                             f"({bad.size} such queries)")
    bad = np.flatnonzero((fn < 0) | (fn >= num_ptex))
    if bad.size:
        raise ValueError(f"query {bad[0]}: face id {_plain(fn[bad[0]])} is out of range "
                         f"0..{num_ptex - 1} ({bad.size} such queries)")
    if holes is not None:
        bad = np.flatnonzero(holes[fn.astype(np.int64)] >= 0)
        if bad.size:
            f = int(fn[bad[0]])
            raise ValueError(f"query {bad[0]}: ptex face {f} is a hole (cage face "
                             f"{holes[f]}: not part of the surface) ({bad.size} such queries)")
    out = []
    for name, a in (("u", un), ("v", vn)):
        if a.dtype == bool or not (np.issubdtype(a.dtype, np.floating)
                                   or np.issubdtype(a.dtype, np.integer)):
            raise ValueError(f"{name} must hold real numbers, got dtype {a.dtype}")
        bad = np.flatnonzero(~np.isfinite(a))
        if bad.size:
            raise ValueError(f"query {bad[0]}: {name} = {_plain(a[bad[0]])} is not finite "
                             f"({bad.size} such queries)")
        if strict:
            bad = np.flatnonzero((a < 0) | (a > 1))
            if bad.size:
                raise ValueError(f"query {bad[0]}: {name} = {_plain(a[bad[0]])} is outside "
                                 f"[0, 1] ({bad.size} such queries)")
        out.append(a.astype(np.float64))
    return fn.astype(np.int64), out[0], out[1]


def queries_plainly_valid(face, u, v, num_ptex: int, strict: bool = True) -> bool:
    """True when concrete queries are certainly valid by a few reductions (integer face ids
    within 0..num_ptex - 1, real u and v finite and, if strict, in [0, 1], compared in their
    own dtype): the common case costs a min and a max per array and no copy (JAX arrays are
    reduced where they live). False means "not shown valid": ``check_queries`` then decides,
    and names the first bad query."""
    arrs = [a if hasattr(a, "dtype") and hasattr(a, "shape") else np.asarray(a)
            for a in (face, u, v)]
    fn, un, vn = arrs
    if fn.ndim != 1 or un.shape != fn.shape or vn.shape != fn.shape or fn.shape[0] == 0:
        return False
    if fn.dtype == bool or not np.issubdtype(fn.dtype, np.integer):
        return False
    if not all(np.issubdtype(a.dtype, np.floating) for a in (un, vn)):
        return False
    if not (fn.min() >= 0 and fn.max() < num_ptex):
        return False
    for a in (un, vn):  # NaN propagates through min and max, and fails every comparison
        lo, hi = a.min(), a.max()
        ok = (lo >= 0) & (hi <= 1) if strict else np.isfinite(lo) & np.isfinite(hi)
        if not bool(ok):
            return False
    return True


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
