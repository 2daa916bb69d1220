"""Vector-displacement baking between a base surface and a detail surface (or a mesh).

**Common structure.** The base cage B and the detail cage D share B's
parameterisation: D is ``ccjax.refine(B, k).cage`` with its vertices moved
(sculpted), same faces in the same order. A point (p, u, v) of B's ptex face p lies
on D's face ``Refinement.map_ptex(p, u, v)`` (the documented child order of
``ccjax.refine``: child j of face f has id face_offsets[f] + j, ...). D's topology
is checked against refine(B, k) face by face (``CageError`` naming the first face
that differs); k is found from the face count unless given.

**Texels.** Every ptex face p of B gets a res x res grid; texel (i, j) has its centre
at (u, v) = ((i + 1/2) / res, (j + 1/2) / res). Arrays are indexed
``[p, i, j, :]``: axis 1 runs along u, axis 2 along v (``texel_u``, ``texel_v``).

**Displacement.** d = D(p, u, v) - B(p, u, v) on the limit surfaces, in world space
and in B's tangent frame (t, b, n) at the texel: t = B_u / |B_u|, n the unit
normal (B_u x B_v normalised), b = n x t (right-handed, orthonormal);
tangent-space components (d.t, d.b, d.n). Re-applying, B + d_t t + d_b b + d_n n
reproduces D's limit surface at the texels to round-off (``apply_displacement``).

**File.** ``Bake.save(path)`` writes one .npz (``numpy.load(path)`` with the default
allow_pickle=False reads it): 'displacement' (P, res, res, 3) tangent space,
'displacement_world' (P, res, res, 3), 'hit' (P, res, res) bool, 'texel_u',
'texel_v' (res,), 'res', 'levels', and the conventions as strings: 'format'
(``ccjax-vector-displacement-1``), 'layout', 'texel_centres', 'tangent_frame',
'space', 'source'. ``write_atlas_png`` draws the tiles (one per ptex face, v up,
RGB = 0.5 + 0.5 d / s of the tangent components t, b, n; misses grey) with the colour
scale s = max|d|, but never below 1e-9 of the base's bounding-box diagonal (round-off
stays mid-grey) or a fixed ``vmax``; it writes s into the PNG and returns it, and
``key=True`` adds a colour key strip.

**UV-space atlas** (``uv_size=``; ``_apps.uvatlas`` for the pixel conventions): an image
in the cage's UV layout, beside the per-ptex-face arrays. Every pixel on a chart shows the
limit-surface point whose limit UV is the pixel centre (found exactly, ``uv_texels``); it
is baked there, in world space and in a UV-aligned tangent frame: t = dB/ds / |dB/ds|
(s the texture's first coordinate, dB/ds = [B_u B_v] (d(s, t)/d(u, v))^-1 e_1), n the
unit normal, b = n x t. Off-chart pixels within ``padding`` pixels of a chart are padded
(``uvatlas.dilate``); the rest are 0. ``write_uv_png`` draws it (0.5 + 0.5 d / s, as the
tile atlas; rows top to bottom from t = 1).

**Baking against a triangle mesh** (a scan): ``bake_to_mesh`` casts a ray from every
texel's base point along +n and -n, up to ``max_distance`` each way (candidate
triangles from trimesh's r-tree, ``mesh.triangles_tree``, which needs ``rtree``;
exact ray-triangle tests), keeps the nearer hit and reports the misses (``hit``
False, displacement 0, ``misses`` count).
"""

from typing import TYPE_CHECKING

import dataclasses
import struct
import zlib

import numpy as np

from .._eval.batch import evaluate_chunked
from .._mesh import progress as _progress
from .._mesh.cage import Cage, CageError
from .._mesh.checks import check_memory
from .._mesh.files import check_output, write_atomic
from .._mesh.frames import tangent_frame
from .._mesh.refine import refine

from numpy.typing import ArrayLike

if TYPE_CHECKING:
    import trimesh
    from .uvatlas import UVTexels
    from .._eval.surface import Surface


FORMAT = "ccjax-vector-displacement-1"
LAYOUT = ("array[p, i, j, c]: p = ptex face of the base cage, i = texel index along u, "
          "j = texel index along v, c = component")
CENTRES = "texel (i, j) centre: (u, v) = ((i + 0.5) / res, (j + 0.5) / res)"
FRAME = ("tangent frame at the texel on the base limit surface: t = B_u / |B_u|, "
         "n = (B_u x B_v) / |B_u x B_v|, b = n x t; components (d.t, d.b, d.n)")


def _check_res(res):
    if isinstance(res, bool) or not isinstance(res, (int, np.integer)):
        raise ValueError(f"texel resolution must be a positive integer, got {res!r}")
    if res <= 0:
        raise ValueError(f"texel resolution must be >= 1, got {res}")
    return int(res)


def texel_grid(res: int):
    """(u, v) texel centres (res,) each: (i + 1/2) / res."""
    res = _check_res(res)
    c = (np.arange(res) + 0.5) / res
    return c, c.copy()


def _texel_queries(P, res):
    c = (np.arange(res) + 0.5) / res
    face = np.repeat(np.arange(P), res * res)
    u = np.tile(np.repeat(c, res), P)
    v = np.tile(np.tile(c, res), P)
    return face, u, v


@dataclasses.dataclass(frozen=True)
class Bake:
    """Baked displacements (NumPy, float64), see the module docstring for the conventions.

    tangent, world: (P, res, res, 3); base_position, base_frame ((P, res, res, 3, 3):
    rows t, b, n); hit (P, res, res) bool (surface-to-surface baking: True except on the
    base's holes, whose texels are not part of the surface: displacement 0, base position
    and frame NaN);
    misses: number of texels without a hit; levels: refinement levels between base and
    detail (-1 for a mesh); source: a description; uv: the UV-space atlas (``UVBake``) when
    one was asked for (``uv_size``), else None.
    """

    res: int
    levels: int
    tangent: np.ndarray
    world: np.ndarray
    base_position: np.ndarray
    base_frame: np.ndarray
    hit: np.ndarray
    source: str = ""
    uv: "UVBake | None" = None

    @property
    def misses(self) -> int:
        return int(np.size(self.hit) - np.count_nonzero(self.hit))

    @property
    def texel_u(self):
        return texel_grid(self.res)[0]

    @property
    def texel_v(self):
        return texel_grid(self.res)[1]

    def save(self, path: str, overwrite: bool = False) -> None:
        """One .npz (uncompressed), loadable with allow_pickle=False, written atomically
        (``ccjax._mesh.files.write_atomic``: an existing file is refused unless ``overwrite``)."""
        uv = {} if self.uv is None else self.uv.arrays()

        def write(fh):
            np.savez(fh, displacement=self.tangent, displacement_world=self.world, hit=self.hit,
                     texel_u=self.texel_u, texel_v=self.texel_v, res=np.int64(self.res),
                     levels=np.int64(self.levels), format=np.str_(FORMAT),
                     layout=np.str_(LAYOUT), texel_centres=np.str_(CENTRES),
                     tangent_frame=np.str_(FRAME),
                     space=np.str_("'displacement': tangent space (t, b, n); "
                                   "'displacement_world': world space (x, y, z)"),
                     source=np.str_(self.source), **uv)

        write_atomic(path, write, overwrite)


UV_LAYOUT = ("uv_*: array[row, column, c] over the unit UV square; row 0 at the top (t = 1); "
             "pixel (r, c) centre: (s, t) = ((c + 0.5) / W, 1 - (r + 0.5) / H)")
UV_FRAME = ("UV-aligned tangent frame at the pixel's limit point: t = dB/ds / |dB/ds|, n = unit "
            "normal, b = n x t; components (d.t, d.b, d.n)")


@dataclasses.dataclass(frozen=True)
class UVBake:
    """A bake in the cage's UV layout (module docstring): texels (``uvatlas.UVTexels``: the
    (face, u, v) of each pixel), tangent, world (H, W, 3) (UV-aligned frame; padded gutter;
    0 elsewhere off the charts), hit (H, W) bool (on a chart and baked: for a mesh, its ray
    hit), padded (H, W) bool (the gutter pixels), padding (pixels)."""

    texels: "UVTexels"
    tangent: np.ndarray
    world: np.ndarray
    hit: np.ndarray
    padded: np.ndarray
    padding: int

    def arrays(self) -> dict:
        """The .npz entries of ``Bake.save`` (names starting with ``uv_``)."""
        t = self.texels
        return dict(uv_displacement=self.tangent, uv_displacement_world=self.world,
                    uv_hit=self.hit, uv_padded=self.padded, uv_face=t.face, uv_u=t.u, uv_v=t.v,
                    uv_padding=np.int64(self.padding), uv_mode=np.str_(t.mode),
                    uv_layout=np.str_(UV_LAYOUT), uv_tangent_frame=np.str_(UV_FRAME))


def _uv_bake(base, X, size, padding, mode, displace) -> UVBake:
    """Bake ``displace(face, u, v, position, normal) -> (world d (N, 3), hit (N,))`` at the
    pixels of a UV-layout image of ``size`` and pad the gutter."""
    from .._eval.facevarying import uv_at
    from .uvatlas import dilate, uv_texels

    tex = uv_texels(base, size, mode=mode)
    on = tex.on
    f, u, v = tex.face[on], tex.u[on], tex.v[on]
    vals, nrm = evaluate_chunked(base, X, f, u, v, order=1)
    _, J = uv_at(base, f, u, v, mode=tex.mode, derivatives=True)
    det = J[:, 0, 0] * J[:, 1, 1] - J[:, 0, 1] * J[:, 1, 0]
    # dB/ds = B_u du/ds + B_v dv/ds, (du/ds, dv/ds) the first column of J^-1
    ok = np.abs(det) > 1e-300
    dds = np.where(ok[:, None], (vals[:, 1] * J[:, 1, 1, None] - vals[:, 2] * J[:, 1, 0, None])
                   / np.where(ok, det, 1.0)[:, None], vals[:, 1])
    t, b = tangent_frame(dds, nrm)
    frame = np.stack([t, b, nrm], axis=1)
    d, hit = displace(f, u, v, vals[:, 0], nrm)
    H, W = on.shape
    world = np.zeros((H, W, 3))
    tan = np.zeros((H, W, 3))
    world[on], tan[on] = d, _to_tangent(d, frame)
    hit_img = np.zeros((H, W), bool)
    hit_img[on] = hit
    both, padded = dilate(np.concatenate([tan, world], axis=-1), on, padding)
    return UVBake(texels=tex, tangent=both[..., :3], world=both[..., 3:], hit=hit_img,
                  padded=padded, padding=int(padding))


def load_bake(path: str) -> dict:
    """The arrays of a saved bake as a dict (checks the format string)."""
    with np.load(path, allow_pickle=False) as z:
        out = {k: z[k] for k in z.files}
    if str(out.get("format", "")) != FORMAT:
        raise ValueError(f"{path}: not a {FORMAT} file (format = {out.get('format')!r})")
    return out


def _levels_between(base: Cage, detail: Cage, levels):
    F0 = base.num_faces
    C0 = int(np.asarray(base.face_offsets)[-1])
    if levels is None:
        counts = [F0] + [C0 * 4 ** (k - 1) for k in range(1, 12)]
        if detail.num_faces not in counts:
            raise CageError(
                f"the detail cage's topology does not match the base: it has {detail.num_faces} "
                f"faces, and refining the base ({F0} faces) k times gives "
                f"{', '.join(str(c) for c in counts[:5])}, ... faces")
        levels = counts.index(detail.num_faces)
    if isinstance(levels, bool) or not isinstance(levels, (int, np.integer)) or levels < 0:
        raise ValueError(f"levels must be a non-negative integer, got {levels!r}")
    return int(levels)


def check_common_structure(base: Cage, detail: Cage, levels=None):
    """The Refinement of ``base`` whose faces ``detail`` must have; CageError if they differ."""
    levels = _levels_between(base, detail, levels)
    r = refine(base, levels)
    ref = r.cage
    if ref.num_vertices != detail.num_vertices:
        raise CageError(f"the detail cage's topology does not match the base refined {levels} "
                        f"time(s): {detail.num_vertices} vertices instead of {ref.num_vertices}")
    if ref.num_faces != detail.num_faces:
        raise CageError(f"the detail cage's topology does not match the base refined {levels} "
                        f"time(s): {detail.num_faces} faces instead of {ref.num_faces}")
    ro, do = np.asarray(ref.face_offsets), np.asarray(detail.face_offsets)
    rv, dv = np.asarray(ref.face_vertices), np.asarray(detail.face_vertices)
    if not np.array_equal(ro, do) or not np.array_equal(rv, dv):
        sizes_r, sizes_d = np.diff(ro), np.diff(do)
        bad = np.flatnonzero(sizes_r != sizes_d)
        if bad.size == 0:
            corner = np.flatnonzero(rv != dv)[0]
            bad = [int(np.searchsorted(ro, corner, side="right") - 1)]
        f = int(bad[0])
        raise CageError(
            f"the detail cage's topology does not match the base refined {levels} time(s) "
            f"(ccjax.refine's child order): face {f} has vertices "
            f"{dv[do[f]:do[f + 1]].tolist()}, expected {rv[ro[f]:ro[f + 1]].tolist()}")
    return r


def _base_texels(base, res, control_points):
    """Every texel's (face, u, v), base point and frame, and (Q,) bool ``on``: the texels
    on the surface (NaN point and frame on its holes, which are not part of it)."""
    X = base._check_control_points(control_points)
    P = base.num_ptex
    check_memory(P * res * res, 8 * 3 * 9, "texels")
    face, u, v = _texel_queries(P, res)
    on = ~np.asarray(base.hole_ptex)[face]
    vals, nrm = evaluate_chunked(base, X, face[on], u[on], v[on], order=1)
    t, b = tangent_frame(vals[:, 1], nrm)
    pos = np.full((face.size, 3), np.nan)
    frame = np.full((face.size, 3, 3), np.nan)
    pos[on], frame[on] = vals[:, 0], np.stack([t, b, nrm], axis=1)
    return face, u, v, pos, frame, on


def _to_tangent(d, frame):
    return np.einsum("qkc,qc->qk", frame, d)


def _check_uv_args(base, uv_size, padding, uv_mode):
    from .._eval.facevarying import resolve_mode
    from .uvatlas import image_size

    if uv_size is None:
        return
    image_size(uv_size)
    if base.cage.uvs is None:
        raise ValueError("uv_size: the base cage has no UVs, so there is no UV layout to bake "
                         "into (the per-ptex-face arrays need none)")
    if isinstance(padding, bool) or not isinstance(padding, (int, np.integer)) or padding < 0:
        raise ValueError(f"padding must be a non-negative integer, got {padding!r}")
    resolve_mode(uv_mode, base.cage)


def bake_displacement(base: "Surface", detail: Cage, res: int, levels: int | None = None,
                      control_points: ArrayLike | None = None,
                      detail_control_points: ArrayLike | None = None, *,
                      uv_size: int | tuple[int, int] | None = None, padding: int = 8,
                      uv_mode: str | int | None = None) -> Bake:
    """Vector displacements D - B at res x res texels of every ptex face of ``base``.

    base: a ccjax.Surface (B); detail: a ccjax.Surface or Cage (D) with the faces of
    ``refine(B.cage, levels)`` (levels found from the face count when None). Texels on B's
    holes are not baked (``Bake.hit`` False there). ``uv_size`` (N or (W, H)): also bake
    into an image in B's UV layout (``Bake.uv``), with a gutter of ``padding`` pixels;
    ``uv_mode``: the face-varying rule of the UVs (default the cage's own).
    """
    from .._eval.surface import Surface

    res = _check_res(res)
    _check_uv_args(base, uv_size, padding, uv_mode)
    dsurf = detail if isinstance(detail, Surface) else None
    dcage = detail.cage if dsurf is not None else detail
    if not isinstance(dcage, Cage):
        raise CageError(f"detail must be a ccjax.Surface or Cage, got {type(detail).__name__}")
    r = check_common_structure(base.cage, dcage, levels)
    if dsurf is None:
        dsurf = Surface(dcage)
    face, u, v, pos, frame, on = _base_texels(base, res, control_points)
    XD = dsurf._check_control_points(detail_control_points)

    def displace(f, u, v, p, n):
        ff, fu, fv, _, _ = r.map_ptex(f, u, v)
        return evaluate_chunked(dsurf, XD, ff, fu, fv, order=0)[0][:, 0] - p, np.ones(f.size, bool)

    d = np.zeros((face.size, 3))
    d[on] = displace(face[on], u[on], v[on], pos[on], None)[0]
    P = base.num_ptex
    shape = (P, res, res, 3)
    tan = np.zeros_like(d)
    tan[on] = _to_tangent(d[on], frame[on])
    return Bake(res=res, levels=r.levels, tangent=tan.reshape(shape),
                world=d.reshape(shape), base_position=pos.reshape(shape),
                base_frame=frame.reshape(P, res, res, 3, 3),
                hit=on.reshape(P, res, res),
                source=f"detail surface: base refined {r.levels} time(s), "
                       f"{dcage.num_vertices} vertices",
                uv=None if uv_size is None else _uv_bake(
                    base, base._check_control_points(control_points), uv_size, padding, uv_mode,
                    displace))


def apply_displacement(base: "Surface", displacement: ArrayLike, space: str = "tangent",
                       control_points: ArrayLike | None = None) -> np.ndarray:
    """Base limit points at the texels plus a (P, res, res, 3) displacement -> positions
    (NaN at the texels on the base's holes, which are not part of the surface)."""
    d = np.asarray(displacement, np.float64)
    P = base.num_ptex
    if d.ndim != 4 or d.shape[0] != P or d.shape[1] != d.shape[2] or d.shape[3] != 3:
        raise ValueError(f"displacement must have shape ({P}, res, res, 3), got {d.shape}")
    if not np.all(np.isfinite(d)):
        raise ValueError("displacement contains NaN or infinite values")
    if space not in ("tangent", "world"):
        raise ValueError(f"space must be 'tangent' or 'world', got {space!r}")
    res = d.shape[1]
    _, _, _, pos, frame, _ = _base_texels(base, res, control_points)
    dd = d.reshape(-1, 3)
    if space == "tangent":
        dd = np.einsum("qkc,qk->qc", frame, dd)
    return (pos + dd).reshape(d.shape)


def _segment_hits(mesh, origins, dirs, reach, chunk=8192):
    """Signed distance t in [-reach, reach] to the nearest triangle along o + t d (inf: miss).

    Candidates: trimesh's r-tree of triangle boxes (``mesh.triangles_tree``, needs rtree)
    against each segment's box; exact Moller-Trumbore tests on the candidates (vectorised).
    The segment keeps the candidate sets small; an unbounded ray would test a large part
    of the mesh for every texel (memory ~ texels x triangles).
    """
    try:
        tree = mesh.triangles_tree
    except (ImportError, ModuleNotFoundError, ValueError) as exc:
        raise ImportError("baking against a mesh needs trimesh's triangle r-tree: "
                          "pip install rtree") from exc
    tris = np.asarray(mesh.triangles, np.float64)
    Q = origins.shape[0]
    best = np.full(Q, np.inf)
    progress = _progress.start("ray-cast", Q, "texels")
    for s0 in range(0, Q, chunk):
        progress.update(s0)
        o = origins[s0:s0 + chunk]
        d = dirs[s0:s0 + chunk]
        a, b = o - reach * d, o + reach * d
        ids, counts = tree.intersection_v(np.minimum(a, b), np.maximum(a, b))
        ids, counts = ids.astype(np.int64), counts.astype(np.int64)
        if ids.size == 0:
            continue
        ray = np.repeat(np.arange(o.shape[0]), counts)
        tri = tris[ids]
        oo, dd = o[ray], d[ray]
        e1 = tri[:, 1] - tri[:, 0]
        e2 = tri[:, 2] - tri[:, 0]
        pv = np.cross(dd, e2)
        det = np.einsum("kc,kc->k", e1, pv)
        ok = np.abs(det) > 1e-300
        inv = 1.0 / np.where(ok, det, 1.0)
        tv = oo - tri[:, 0]
        bu = np.einsum("kc,kc->k", tv, pv) * inv
        qv = np.cross(tv, e1)
        bv = np.einsum("kc,kc->k", dd, qv) * inv
        t = np.einsum("kc,kc->k", e2, qv) * inv
        eps = 1e-12
        inside = ok & (bu >= -eps) & (bv >= -eps) & (bu + bv <= 1 + eps) & (np.abs(t) <= reach)
        if not np.any(inside):
            continue
        ray, t = ray[inside], t[inside]
        # nearest |t| per ray, keeping its sign
        order = np.lexsort((np.abs(t), ray))
        ray, t = ray[order], t[order]
        first = np.ones(ray.size, bool)
        first[1:] = ray[1:] != ray[:-1]
        sel = s0 + ray[first]
        cur = best[sel]
        tt = t[first]
        best[sel] = np.where(np.abs(tt) < np.abs(cur), tt, cur)
    progress.close()
    return best


def bake_to_mesh(base: "Surface", mesh: "trimesh.Trimesh", res: int,
                 max_distance: float | None = None,
                 control_points: ArrayLike | None = None, *,
                 uv_size: int | tuple[int, int] | None = None, padding: int = 8,
                 uv_mode: str | int | None = None) -> Bake:
    """Displacements along B's normals to the nearest hit of a triangle mesh (both sides).

    From every texel's base point p with unit normal n, the nearest intersection of the
    segment p + s n, |s| <= max_distance (default: 10 % of the diagonal of the base
    limit surface's bounding box at the texels) with the mesh gives d = s n
    (tangent components (0, 0, s)). Texels with no hit get d = 0 and hit = False;
    ``Bake.misses`` counts them (and the texels on B's holes, which are not cast).
    ``uv_size``, ``padding``, ``uv_mode``: a UV-space atlas as in ``bake_displacement``.
    """
    import trimesh

    res = _check_res(res)
    _check_uv_args(base, uv_size, padding, uv_mode)
    if not isinstance(mesh, trimesh.Trimesh):
        raise ValueError(f"mesh must be a trimesh.Trimesh, got {type(mesh).__name__}")
    if len(mesh.faces) == 0:
        raise ValueError("mesh has no triangles")
    if not np.all(np.isfinite(mesh.vertices)):
        raise ValueError("mesh vertices contain NaN or infinite coordinates")
    if max_distance is not None and not (np.isfinite(max_distance) and max_distance > 0):
        raise ValueError(f"max_distance must be a positive number, got {max_distance!r}")
    face, u, v, pos, frame, on = _base_texels(base, res, control_points)
    if max_distance is None:
        max_distance = 0.1 * float(np.linalg.norm(pos[on].max(0) - pos[on].min(0)))
    n = frame[:, 2]

    def hits(p, nn):  # (signed distance along nn, 0 for a miss; hit)
        sd = _segment_hits(mesh, p, nn, float(max_distance))
        ok = np.isfinite(sd)
        return np.where(ok, sd, 0.0), ok

    def displace(f, u, v, p, nn):
        sd, ok = hits(p, nn)
        return sd[:, None] * nn, ok

    signed = np.zeros(face.size)
    hit = np.zeros(face.size, bool)
    signed[on], hit[on] = hits(pos[on], n[on])
    d = np.where(hit[:, None], signed[:, None] * n, 0.0)
    P = base.num_ptex
    Q = pos.shape[0]
    shape = (P, res, res, 3)
    tan = np.zeros((Q, 3))
    tan[:, 2] = signed
    return Bake(res=res, levels=-1, tangent=tan.reshape(shape), world=d.reshape(shape),
                base_position=pos.reshape(shape), base_frame=frame.reshape(P, res, res, 3, 3),
                hit=hit.reshape(P, res, res),
                source=f"triangle mesh, {len(mesh.vertices)} vertices, {len(mesh.faces)} "
                       f"triangles, segments along +-n up to {max_distance:.6g}",
                uv=None if uv_size is None else _uv_bake(
                    base, base._check_control_points(control_points), uv_size, padding, uv_mode,
                    displace))


# ----------------------------------------------------------------------------------------------
# PNG atlas (no matplotlib needed)
# ----------------------------------------------------------------------------------------------

#: Displacements below this fraction of the base surface's size (bounding-box diagonal) are
#: round-off (a detail cage equal to the base bakes to ~1e-16): the atlas does not stretch
#: them to full colour.
ROUNDOFF_RTOL = 1e-9


def _png_bytes(rgb, text=None) -> bytes:
    """An (H, W, 3) uint8 array as a PNG file's bytes (zlib, no dependencies); ``text``: a
    dict of tEXt entries (Latin-1 keys and values)."""
    h, w, _ = rgb.shape
    raw = b"".join(b"\x00" + rgb[y].tobytes() for y in range(h))

    def chunk(tag, data):
        c = struct.pack(">I", len(data)) + tag + data
        return c + struct.pack(">I", zlib.crc32(tag + data) & 0xFFFFFFFF)

    texts = b"".join(chunk(b"tEXt", k.encode("latin-1") + b"\x00" + v.encode("latin-1"))
                     for k, v in (text or {}).items())
    return (b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", struct.pack(">IIBBBBB", w, h, 8, 2, 0, 0, 0))
            + texts + chunk(b"IDAT", zlib.compress(raw, 6)) + chunk(b"IEND", b""))


def colour_scale(displacement, size=None, vmax=None) -> float:
    """The displacement (model units) that the atlas maps to full colour.

    ``vmax`` given: that value (a fixed scale, e.g. to compare several bakes; larger
    components are clipped). Otherwise max |d| over the components, but never below
    ``ROUNDOFF_RTOL * size`` (``size``: the base surface's bounding-box diagonal), so a
    displacement at round-off stays mid-grey instead of being stretched to full colour.
    """
    if vmax is not None:
        vmax = float(vmax)
        if not vmax > 0 or not np.isfinite(vmax):
            raise ValueError(f"vmax must be a positive number, got {vmax}")
        return vmax
    d = np.asarray(displacement, np.float64)
    m = float(np.max(np.abs(d))) if d.size else 0.0
    floor = ROUNDOFF_RTOL * float(size) if size is not None and np.isfinite(size) else 0.0
    m = max(m, floor)
    return m if m > 0 else 1.0


def _key_strip(width, gap, scale_px):
    """Three ramps (R = t, G = b, B = n) from -vmax (left) to +vmax (right), grey elsewhere."""
    h = max(6, 2 * scale_px)
    ramp = np.round(255 * np.linspace(0.0, 1.0, width - 2 * gap)).astype(np.uint8)
    out = np.full((3 * (h + gap) + gap, width, 3), 32, np.uint8)
    for c in range(3):
        y0 = gap + c * (h + gap)
        band = np.full((h, width - 2 * gap, 3), 128, np.uint8)
        band[:, :, c] = ramp[None, :]
        out[y0:y0 + h, gap:width - gap] = band
    return out


def atlas_image(displacement, hit=None, scale: int | None = None, gap: int = 1, *,
                vmax=None, size=None, key: bool = False) -> np.ndarray:
    """(H, W, 3) uint8 atlas of (P, res, res, 3) displacements: one tile per ptex face.

    RGB = 0.5 + 0.5 d / s of the components, s = ``colour_scale(displacement, size, vmax)``
    (clipped to [0, 1]); misses grey (96). ``scale``: pixels per texel. ``key``: append a
    colour key below the tiles, three ramps (t in red, b in green, n in blue) from -s on the
    left to +s on the right.
    """
    d = np.asarray(displacement, np.float64)
    P, res = d.shape[0], d.shape[1]
    if scale is None:
        scale = max(1, 16 // res)
    s = colour_scale(d, size, vmax)
    col = 0.5 + 0.5 * d / s
    img_t = np.clip(np.round(col * 255), 0, 255).astype(np.uint8)
    if hit is not None:
        img_t[~np.asarray(hit, bool)] = 96
    cols = int(np.ceil(np.sqrt(P)))
    rows = int(np.ceil(P / cols))
    ts = res * scale
    H = rows * (ts + gap) + gap
    W = cols * (ts + gap) + gap
    img = np.full((H, W, 3), 32, np.uint8)
    for p in range(P):
        r, c = divmod(p, cols)
        tile = img_t[p].transpose(1, 0, 2)[::-1]  # rows = v (up), columns = u
        tile = np.repeat(np.repeat(tile, scale, 0), scale, 1)
        y0, x0 = gap + r * (ts + gap), gap + c * (ts + gap)
        img[y0:y0 + ts, x0:x0 + ts] = tile
    if key:
        img = np.concatenate([img, _key_strip(W, max(gap, 1), scale)[max(gap, 1):]], axis=0)
    return img


def _bbox_diagonal(points) -> float:
    p = np.asarray(points, np.float64).reshape(-1, 3)
    p = p[np.all(np.isfinite(p), axis=1)]
    return float(np.linalg.norm(p.max(0) - p.min(0))) if len(p) else float("nan")


def write_atlas_png(path: str, bake_or_displacement: Bake | ArrayLike, overwrite: bool = False, *,
                    vmax: float | None = None, size: int | None = None, key: bool = False,
                    **kw) -> float:
    """PNG atlas of a Bake's tangent-space displacement (or of a (P, res, res, 3) array).

    Colours: RGB = 0.5 + 0.5 d / s of (t, b, n), s from ``colour_scale``: ``vmax`` if given,
    else max |d| but at least ``ROUNDOFF_RTOL`` times ``size`` (default for a Bake: the
    bounding-box diagonal of its base points), so round-off is not drawn as full colour.
    ``key=True`` appends the colour key strip (``atlas_image``). The scale is written into
    the PNG (tEXt "Comment") and returned, in model units.
    """
    check_output(path, overwrite)
    if isinstance(bake_or_displacement, Bake):
        b = bake_or_displacement
        if size is None:
            size = _bbox_diagonal(b.base_position)
        d, hit = b.tangent, b.hit
    else:
        d, hit = bake_or_displacement, None
    s = colour_scale(d, size, vmax)
    img = atlas_image(d, hit, vmax=s, key=key, **kw)
    text = {"Comment": f"ccjax displacement atlas: one tile per ptex face (u right, v up); "
                       f"RGB = 0.5 + 0.5 d / {s:.6g} (model units, clipped) of the tangent-space "
                       f"components (d.t, d.b, d.n); misses grey"
                       + ("; key below: ramps of t, b, n from -s to +s" if key else "")}
    write_atomic(path, _png_bytes(img, text), overwrite)
    return s


def _uv_scale(bake, vmax, size):
    """``colour_scale`` of a Bake's UV-space atlas (``size`` default: the diagonal of its
    base points); ValueError for a bake without one."""
    if not isinstance(bake, Bake) or bake.uv is None:
        raise ValueError("this bake has no UV-space atlas: bake with uv_size=N")
    return colour_scale(bake.uv.tangent,
                        size if size is not None else _bbox_diagonal(bake.base_position), vmax)


def uv_image(bake: Bake, *, vmax: float | None = None, size: float | None = None,
             key: bool = False) -> np.ndarray:
    """(H, W, 3) uint8 image of a Bake's UV-space atlas (``Bake.uv``): RGB = 0.5 + 0.5 d / s
    of the UV-frame components (t, b, n), s = ``colour_scale`` (clipped); zero displacement
    (mid-grey) off the charts and their gutter; ``key``: the colour key strip below."""
    s = _uv_scale(bake, vmax, size)
    img = np.clip(np.round((0.5 + 0.5 * bake.uv.tangent / s) * 255), 0, 255).astype(np.uint8)
    if key and img.shape[1] >= 16:  # (no room for the ramps in a narrower image)
        W = img.shape[1]
        img = np.concatenate([img, _key_strip(W, 2, max(2, W // 128))[2:]], axis=0)
    return img


def write_uv_png(path: str, bake: Bake, overwrite: bool = False, *, vmax: float | None = None,
                 size: float | None = None, key: bool = False) -> float:
    """PNG of a Bake's UV-space atlas (``uv_image``), a texture in the cage's UV layout (row 0
    at t = 1, as image files store it). The colour scale s (model units) is written into
    the PNG (tEXt "Comment") and returned."""
    check_output(path, overwrite)
    s = _uv_scale(bake, vmax, size)
    img = uv_image(bake, vmax=s, key=key)
    text = {"Comment": f"ccjax displacement texture in the cage's UV layout (row 0 at t = 1); "
                       f"RGB = 0.5 + 0.5 d / {s:.6g} (model units, clipped) of the components "
                       f"(d.t, d.b, d.n) in the UV-aligned frame (t along dB/ds); gutter of "
                       f"{bake.uv.padding} pixels; zero displacement elsewhere"
                       + ("; key below: ramps of t, b, n from -s to +s" if key else "")}
    write_atomic(path, _png_bytes(img, text), overwrite)
    return s
