"""UV-space texels: the point (ptex face, u, v) of the limit surface that each pixel of an
image in the cage's UV layout shows, found exactly; and the gutter padding of such images.

**Image.** W x H pixels over the unit UV square [0, 1]^2 (UDIM tile 1001). Arrays are
indexed ``[row, column]`` as image files store them: row 0 is the top (t = 1); pixel
(r, c) has its centre at (s, t) = ((c + 1/2) / W, 1 - (r + 1/2) / H).

**Charts.** A pixel is on a chart when a ptex face's limit UV map (``ccjax.evaluate_uv``,
the cage's face-varying rule unless ``mode`` says otherwise) reaches its centre: (face,
u, v) with uv(face, u, v) = centre and u, v in [0, 1], solved by Newton's method with
the exact 2 x 2 derivative to round-off (the largest residual is reported). Starts:
each ptex face's limit UVs on a ``tess`` x ``tess`` grid, two triangles a cell,
rasterised with a margin of ``margin`` pixels plus twice how far that face's limit UVs
bow away from the grid's straight edges (measured at the half-step nodes), so that the
curved edges of a chart are not missed; a candidate whose iteration leaves the face or does not converge is dropped (its
pixel lies on another face, or off the charts). Where two faces reach a pixel strictly
inside both (overlapping or mirrored-and-stacked UV islands) the pixel keeps one and
``overlaps`` counts it. Faces without UVs and the holes' faces are not drawn.

**Padding** (``dilate``): off-chart pixels within ``padding`` pixels of a chart take the
mean of their already-filled 8-neighbours, ring by ring (the usual gutter, so bilinear
and mip-mapped lookups near a seam do not blend in the background).
"""

import dataclasses
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import ArrayLike

from .._mesh import progress as _progress
from .._mesh.checks import check_memory

if TYPE_CHECKING:
    from .._eval.surface import Surface


@dataclasses.dataclass(frozen=True)
class UVTexels:
    """Which limit-surface point each pixel of a UV-layout image shows (see the module
    docstring): face (H, W) int64, -1 off the charts; u, v (H, W) float64, NaN off the
    charts; residual: max |uv(face, u, v) - pixel centre| over the chart pixels (UV
    units); overlaps: pixels inside two faces' charts; outside: ptex faces whose limit UVs
    leave [0, 1]^2 (drawn where they are inside it, if anywhere); mode: the face-varying
    rule used ('all' where the cage's layout made ``uv_at`` fall back to bilinear UVs)."""

    width: int
    height: int
    face: np.ndarray
    u: np.ndarray
    v: np.ndarray
    residual: float
    overlaps: int
    outside: int
    mode: str

    @property
    def on(self) -> np.ndarray:
        """(H, W) bool: the pixels on a chart."""
        return self.face >= 0


def image_size(size: int | tuple[int, int]) -> tuple[int, int]:
    """(width, height) from N (square) or (W, H); ValueError naming the bad value."""
    w, h = (size, size) if np.ndim(size) == 0 else tuple(size) if len(size) == 2 else (None, None)
    for x in (w, h):
        if isinstance(x, bool) or not isinstance(x, (int, np.integer)) or x < 1:
            raise ValueError(f"UV image size must be a positive integer or a pair (width, height) "
                             f"of them, got {size!r}")
    return int(w), int(h)


def pixel_centres(width: int, height: int):
    """(s (W,), t (H,)): the UV coordinates of the pixel centres' columns and rows."""
    return (np.arange(width) + 0.5) / width, 1.0 - (np.arange(height) + 0.5) / height


def _grid_uvs(surface, faces, tess, mode):
    """(F, 2 tess + 1, 2 tess + 1, 2) limit UVs of every face on the half-step grid: the
    even nodes are the rasterised grid, the odd ones measure how far the limit UVs bow
    away from its triangles."""
    from .._eval.facevarying import uv_at

    g = np.linspace(0.0, 1.0, 2 * tess + 1)
    uu, vv = np.meshgrid(g, g, indexing="ij")
    n = g.size ** 2
    f = np.repeat(faces, n)
    u, v = np.tile(uu.ravel(), faces.size), np.tile(vv.ravel(), faces.size)
    st, _ = uv_at(surface, f, u, v, mode=mode, derivatives=True)  # the Newton's compilation
    return st.reshape(faces.size, g.size, g.size, 2)


def _bow(fine):
    """(F,) the largest distance (same units as ``fine``) between a face's limit UVs at the
    midpoints of its grid edges and diagonals and the midpoints of the straight edges."""
    a = fine[:, 0:-1:2, 0:-1:2]
    mids = [(fine[:, 1::2, 0::2], fine[:, 0:-1:2, 0::2], fine[:, 2::2, 0::2]),   # along u
            (fine[:, 0::2, 1::2], fine[:, 0::2, 0:-1:2], fine[:, 0::2, 2::2]),   # along v
            (fine[:, 1::2, 1::2], a, fine[:, 2::2, 2::2]),                       # diagonal
            (fine[:, 1::2, 1::2], fine[:, 2::2, 0:-1:2], fine[:, 0:-1:2, 2::2])]  # other one
    return np.max([np.max(np.linalg.norm(m - 0.5 * (p + q), axis=-1), axis=(1, 2))
                   for m, p, q in mids], axis=0)


def _triangles(grid_px, tess):
    """Triangles (T, 3, 2) in pixel coordinates with their ptex (u, v) (T, 3, 2) and
    face row (T,) from per-face grids (F, tess+1, tess+1, 2)."""
    F = grid_px.shape[0]
    g = np.linspace(0.0, 1.0, tess + 1)
    a, b = np.meshgrid(np.arange(tess), np.arange(tess), indexing="ij")
    a, b = a.ravel(), b.ravel()
    quads = [(a, b), (a + 1, b), (a + 1, b + 1), (a, b + 1)]
    tri_idx = [(0, 1, 2), (0, 2, 3)]
    pts, par = [], []
    for t in tri_idx:
        pts.append(np.stack([grid_px[:, quads[k][0], quads[k][1]] for k in t], axis=2))
        par.append(np.stack([np.stack([g[quads[k][0]], g[quads[k][1]]], -1) for k in t], 1))
    pts = np.concatenate(pts, axis=1).reshape(-1, 3, 2)          # (F * 2 tess^2, 3, 2)
    par = np.tile(np.concatenate(par, axis=0), (F, 1, 1))        # same order
    row = np.repeat(np.arange(F), 2 * tess * tess)
    return pts, par, row


def _rasterise(pts, par, row, W, H, margin, budget=1 << 22):
    """Candidates (pixel index, face row, u0, v0, inside-ness) of the widened triangles."""
    A, B, C = pts[:, 0], pts[:, 1], pts[:, 2]
    area2 = (B[:, 0] - A[:, 0]) * (C[:, 1] - A[:, 1]) - (B[:, 1] - A[:, 1]) * (C[:, 0] - A[:, 0])
    keep = np.abs(area2) > 1e-12
    margin = np.broadcast_to(np.asarray(margin, np.float64), (pts.shape[0],))
    lo = np.floor(pts.min(1) - margin[:, None]).astype(np.int64)
    hi = np.ceil(pts.max(1) + margin[:, None]).astype(np.int64)
    lo = np.maximum(lo, 0)
    hi = np.minimum(hi, [W - 1, H - 1])
    wx, wy = hi[:, 0] - lo[:, 0] + 1, hi[:, 1] - lo[:, 1] + 1
    keep &= (wx > 0) & (wy > 0)
    idx = np.flatnonzero(keep)
    counts = (wx * wy)[idx]
    out = []
    start = 0
    csum = np.cumsum(counts)
    while start < idx.size:
        stop = max(int(np.searchsorted(csum, (csum[start - 1] if start else 0) + budget)), start + 1)
        k = idx[start:stop]
        c = counts[start:stop]
        tri = np.repeat(np.arange(k.size), c)
        off = np.arange(tri.size) - np.repeat(np.cumsum(c) - c, c)
        kk = k[tri]
        px = lo[kk, 0] + off % wx[kk]
        py = lo[kk, 1] + off // wx[kk]
        P = np.stack([px, py], -1).astype(np.float64)
        a, b, cc = A[kk], B[kk], C[kk]
        # signed distances (pixels) to the three edges, positive inside; lambda_i h_i
        lam = []
        for p0, p1, opp in ((b, cc, a), (cc, a, b), (a, b, cc)):
            e = p1 - p0
            ln = np.hypot(e[:, 0], e[:, 1])
            side = np.sign(area2[kk])
            dist = side * (e[:, 0] * (P[:, 1] - p0[:, 1]) - e[:, 1] * (P[:, 0] - p0[:, 0])) / ln
            hgt = side * (e[:, 0] * (opp[:, 1] - p0[:, 1]) - e[:, 1] * (opp[:, 0] - p0[:, 0])) / ln
            lam.append((dist, hgt))
        inside = np.minimum.reduce([d for d, _ in lam])
        ok = inside >= -margin[kk]
        w = np.stack([d / h for d, h in lam], -1)[ok]                 # barycentric
        uv0 = np.clip(np.einsum("qk,qkc->qc", w, par[kk[ok]]), 0.0, 1.0)
        out.append(_one_per_face(py[ok] * W + px[ok], row[kk[ok]], uv0, inside[ok]))
        start = stop
    if not out:
        return np.empty(0, np.int64), np.empty(0, np.int64), np.empty((0, 2)), np.empty(0)
    return _one_per_face(*(np.concatenate(x) for x in zip(*out)))


def _one_per_face(pix, frow, uv0, ins):
    """One candidate per (pixel, face): the most inside."""
    order = np.lexsort((-ins, frow, pix))
    pix, frow, uv0, ins = pix[order], frow[order], uv0[order], ins[order]
    first = np.ones(pix.size, bool)
    first[1:] = (pix[1:] != pix[:-1]) | (frow[1:] != frow[:-1])
    return pix[first], frow[first], uv0[first], ins[first]


def _newton(surface, mode, face, uv, target, tol, accept, iterations=30):
    """Solve uv(face, u, v) = target for (u, v) in [0, 1]^2: (u, v) (N, 2), converged (N,),
    residual (N,) max |uv(face, u, v) - target| at the returned (u, v): the iteration stops
    below ``tol``; one that ends inside the face without reaching it (more round-off than
    expected) still counts when below ``accept``."""
    from .._eval.facevarying import uv_at

    uv = uv.copy()
    done = np.zeros(face.size, bool)
    alive = np.ones(face.size, bool)
    res = np.full(face.size, np.inf)
    for _ in range(iterations):
        k = np.flatnonzero(alive & ~done)
        if k.size == 0:
            break
        st, J = uv_at(surface, face[k], uv[k, 0], uv[k, 1], mode=mode, derivatives=True)
        r = st - target[k]
        res[k] = np.max(np.abs(r), axis=1)
        conv = res[k] <= tol
        done[k[conv]] = True
        det = J[:, 0, 0] * J[:, 1, 1] - J[:, 0, 1] * J[:, 1, 0]
        good = np.isfinite(det) & (np.abs(det) > 1e-300)
        alive[k[~good & ~conv]] = False
        det = np.where(good, det, 1.0)
        du = (J[:, 1, 1] * r[:, 0] - J[:, 0, 1] * r[:, 1]) / det
        dv = (-J[:, 1, 0] * r[:, 0] + J[:, 0, 0] * r[:, 1]) / det
        new = np.stack([uv[k, 0] - du, uv[k, 1] - dv], -1)
        # a step that wants to leave [0, 1]^2 from its edge: the point is on another face
        stuck = np.any(((new < 0) & (uv[k] <= 0)) | ((new > 1) & (uv[k] >= 1)), axis=1)
        alive[k[stuck & ~conv]] = False
        m = ~conv & good
        uv[k[m]] = np.clip(new[m], 0.0, 1.0)
    k = np.flatnonzero(alive & ~done)
    if k.size:
        st, _ = uv_at(surface, face[k], uv[k, 0], uv[k, 1], mode=mode, derivatives=True)
        res[k] = np.max(np.abs(st - target[k]), axis=1)
        done[k[res[k] <= accept]] = True
    return uv, done, res


def uv_texels(surface: "Surface", size: int | tuple[int, int], *, mode: str | int | None = None,
              tess: int = 8, margin: float = 1.5) -> UVTexels:
    """The (ptex face, u, v) each pixel of a ``size`` (N or (W, H)) image in the cage's UV
    layout shows (module docstring). ValueError for a cage without UVs."""
    from .._eval.facevarying import usable_mode

    cage = surface.cage
    if cage.uvs is None:
        raise ValueError("the surface's cage has no UVs: there is no UV layout to draw")
    W, H = image_size(size)
    if isinstance(tess, bool) or not isinstance(tess, (int, np.integer)) or tess < 1:
        raise ValueError(f"tess must be a positive integer, got {tess!r}")
    if not (np.isfinite(margin) and margin >= 0):
        raise ValueError(f"margin must be a finite number >= 0 (pixels), got {margin!r}")
    check_memory(W * H, 8 * 16, "UV image pixels")
    mode = usable_mode(surface, mode)
    pf = np.asarray(surface.topology.ptex_face)
    faces = np.flatnonzero(cage.uv_faces[pf] & ~np.asarray(surface.hole_ptex))
    progress = _progress.start("UV charts", 3, "steps")
    fine = _grid_uvs(surface, faces, tess, mode)
    progress.update(1)
    fin = np.all(np.isfinite(fine), axis=(1, 2, 3))
    outside = int(np.count_nonzero(fin & np.any((fine < 0) | (fine > 1), axis=(1, 2, 3))))
    faces, fine = faces[fin], fine[fin]
    px = np.stack([fine[..., 0] * W - 0.5, (1.0 - fine[..., 1]) * H - 0.5], -1)
    # each face's triangles widened by the margin plus twice its limit UVs' bow (pixels),
    # so that the pixels between a triangle's straight edge and the curved chart edge
    # have a candidate on their own face
    widen = margin + 2.0 * np.repeat(_bow(px), 2 * tess * tess)
    pts, par, row = _triangles(px[:, ::2, ::2], tess)
    pix, frow, uv0, ins = _rasterise(pts, par, row, W, H, widen)
    progress.update(2)
    s, t = pixel_centres(W, H)
    target = np.stack([s[pix % W], t[pix // W]], -1)
    scale = max(1.0, float(np.max(np.abs(cage.uvs[np.isfinite(cage.uvs).all(1)]), initial=0.0)))
    # the UV evaluation's own round-off reaches 16 eps on Spot: a margin, so no pixel is lost
    tol = 64 * np.finfo(np.float64).eps * scale
    uv, ok, res = _newton(surface, mode, faces[frow], uv0, target, tol, accept=1e-12 * scale)
    progress.close()
    pix, frow, uv, res = pix[ok], frow[ok], uv[ok], res[ok]
    margin_in = np.min(np.stack([uv[:, 0], 1 - uv[:, 0], uv[:, 1], 1 - uv[:, 1]], -1), axis=1)
    order = np.lexsort((-margin_in, pix))
    pix, frow, uv, margin_in, res = (pix[order], frow[order], uv[order], margin_in[order],
                                     res[order])
    first = np.ones(pix.size, bool)
    first[1:] = pix[1:] != pix[:-1]
    # two faces strictly inside (not a shared edge): overlapping islands
    overlaps = int(np.count_nonzero(np.bincount(pix[margin_in > 1e-6], minlength=W * H) >= 2))
    if overlaps:
        import warnings

        warnings.warn(f"{overlaps} pixel(s) of the {W} x {H} UV image lie inside two or more "
                      f"faces' UV charts (overlapping or stacked islands): each keeps one face",
                      stacklevel=2)
    face = np.full(W * H, -1, np.int64)
    U = np.full(W * H, np.nan)
    V = np.full(W * H, np.nan)
    face[pix[first]] = faces[frow[first]]
    U[pix[first]], V[pix[first]] = uv[first, 0], uv[first, 1]
    return UVTexels(width=W, height=H, face=face.reshape(H, W), u=U.reshape(H, W),
                    v=V.reshape(H, W), residual=float(np.max(res[first], initial=0.0)),
                    overlaps=overlaps, outside=outside, mode=mode)


def dilate(values: ArrayLike, known: ArrayLike, padding: int) -> tuple[np.ndarray, np.ndarray]:
    """Gutter padding: (values (H, W, C) with the off-``known`` pixels within ``padding``
    pixels filled ring by ring with the mean of their filled 8-neighbours, filled (H, W)
    bool: the pixels that got a value this way)."""
    if isinstance(padding, bool) or not isinstance(padding, (int, np.integer)) or padding < 0:
        raise ValueError(f"padding must be a non-negative integer, got {padding!r}")
    vals = np.array(values, np.float64)
    have = np.array(known, bool)
    H, W = have.shape
    filled = np.zeros_like(have)
    for _ in range(int(padding)):
        hp = np.pad(have, 1)
        vp = np.pad(np.where(have[..., None], vals, 0.0), ((1, 1), (1, 1), (0, 0)))
        cnt = np.zeros((H, W))
        acc = np.zeros_like(vals)
        for dy in (0, 1, 2):
            for dx in (0, 1, 2):
                if dy == 1 and dx == 1:
                    continue
                cnt += hp[dy:dy + H, dx:dx + W]
                acc += vp[dy:dy + H, dx:dx + W]
        ring = ~have & (cnt > 0)
        if not ring.any():
            break
        vals[ring] = acc[ring] / cnt[ring][:, None]
        have |= ring
        filled |= ring
    return vals, filled
