"""Face-varying data (UVs) on the limit surface: ``evaluate_uv``.

The UV channel of a cage has a topology of its own: the corners that share a UV index are
one vertex of it, and a UV seam (an edge whose two faces give different UV indices at
either end) is a boundary of it, as is the cage's own boundary. That topology with the UV
values as (u, v, 0) vertices is a cage of its own, with the same faces in the same order,
so the same ptex faces and (u, v) (``face_varying_cage``). Its limit surface is the
channel's limit, evaluated exactly by the same engine (a ``Surface`` of it, kept per mode),
with OpenSubdiv's ``Sdc::Options::FVarLinearInterpolation`` rules written as tags on it:

* every UV boundary is an edge-only boundary: a smooth boundary value follows the crease
  rule of its side, as OpenSubdiv's face-varying "crease" values do;
* the cage's own tags are carried: a crease on a cage edge on the UV edges of its faces, a
  corner's sharpness on every UV value of that vertex; the edge-and-corner rule's corners and
  the holes (and the faces the ``none`` rule removes) as sharp UV corners and holes;
* the mode sharpens UV values further (infinitely sharp corners), per cage vertex whose UV
  topology differs from its own (a UV seam at it, or a cage-boundary vertex the mode
  changes), as OpenSubdiv's ``FVarLevel`` does:

  - ``none``: nothing more (smooth everywhere);
  - ``corners_only``: values with one face (UV corners);
  - ``corners_plus1``: also every value of a vertex with more than two values (junctions);
  - ``corners_plus2``: also both values of a two-valued vertex where one of them is a
    corner, and a UV dart (a seam ending inside the surface);
  - ``boundaries``: every value on a UV boundary, and UV darts (the boundaries become
    piecewise linear);
  - ``all``: bilinear everywhere (``ccjax.refine``'s rule for UVs), evaluated directly.

Not supported (ValueError): a semi-sharp cage edge at a two-valued seam vertex (not
semi-sharp itself) under ``corners_plus1`` / ``corners_plus2`` (OpenSubdiv's dependent
sharpness), UV layouts whose topology is not a manifold (CageError naming the UV ids).
"""

from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import ArrayLike

from .._mesh.cage import Cage, CageError
from .._mesh.topology import analyse

if TYPE_CHECKING:
    from .surface import LimitEvaluation, Surface

MODES = ("none", "corners_only", "corners_plus1", "corners_plus2", "boundaries", "all")
#: the default where neither the argument nor the cage's ``t facevaryinginterpolateboundary`` /
#: USD ``faceVaryingLinearInterpolation`` says (USD's default)
DEFAULT_MODE = "corners_plus1"
INF = 10.0


def resolve_mode(mode: str | int | None, cage: Cage | None = None) -> str:
    """The mode's name from a name, OpenSubdiv's number (0 none .. 5 all) or None (the
    cage's ``tags.fvar_boundary``, else ``DEFAULT_MODE``)."""
    if mode is None:
        fb = None if cage is None else cage.tags.fvar_boundary
        return DEFAULT_MODE if fb is None else resolve_mode(fb)
    if isinstance(mode, (int, np.integer)) and not isinstance(mode, bool):
        if 0 <= int(mode) < len(MODES):
            return MODES[int(mode)]
    elif isinstance(mode, str) and mode in MODES:
        return mode
    raise ValueError(f"face-varying mode must be one of {', '.join(MODES)} (or OpenSubdiv's "
                     f"number 0-5), got {mode!r}")


def _pairs_unique(a, b, n):
    key = np.unique(a * n + b)
    return key // n, key % n


def _split_disjoint(fu, uvs, fv, ca, cb, nxt):
    """A UV value whose faces around its cage vertex form several fans (split by seams, a
    seam being an edge whose two faces differ at either end: OpenSubdiv's "disjoint" value,
    made a sharp corner) becomes one UV vertex per fan: (face_uvs, uvs with the copies
    appended, (T',) bool: the values that were split, (T',) the UV id each copies). ca, cb: the two corners of every
    interior edge that is no seam."""
    import scipy.sparse
    import scipy.sparse.csgraph

    C = fu.size
    # the corners of one vertex across an interior edge that is no seam are one fan
    a = np.concatenate([ca, nxt[ca]])
    b = np.concatenate([nxt[cb], cb])
    g = scipy.sparse.coo_matrix((np.ones(a.size), (a, b)), shape=(C, C))
    ncomp, comp = scipy.sparse.csgraph.connected_components(g, directed=False)
    # one UV vertex per (vertex, value, fan): the first fan keeps the value's id
    key = np.unique(np.stack([fv * (fu.max() + 1) + fu, comp], axis=1), axis=0)
    first = np.unique(key[:, 0], return_index=True)[1]
    extra = np.setdiff1d(np.arange(key.shape[0]), first)
    T = uvs.shape[0]
    disjoint = np.zeros(T + extra.size, bool)
    if extra.size == 0:
        return fu, uvs, disjoint, np.arange(T)
    new_id = {int(comp_id): T + k for k, comp_id in enumerate(key[extra, 1])}
    out = fu.copy()
    for cid, nid in new_id.items():
        out[comp == cid] = nid
    src = fu[[int(np.flatnonzero(comp == cid)[0]) for cid in new_id]]
    disjoint[np.unique(np.concatenate([src, list(new_id.values())]))] = True
    return out, np.concatenate([uvs, uvs[src]]), disjoint, np.concatenate([np.arange(T), src])


def face_varying_cage(cage: Cage, mode: str | int | None = None) -> Cage:
    """The UV channel of ``cage`` as a cage of its own (module docstring): vertices
    (T', 3) = (u, v, 0) of ``cage.uvs`` (a UV value split by seams into several fans around
    its vertex repeated once per fan, after the others), faces ``cage.face_uvs`` with the
    cage's offsets, tags for the mode (not ``all``, which is bilinear)."""
    return _uv_cage(cage, mode)[0]


def _uv_cage(cage, mode, topo=None):
    """(face_varying_cage, (T',) the cage's UV id of each of its vertices); ``topo``: the
    cage's Topology when the caller has it (else analysed here)."""
    if cage.uvs is None:
        raise ValueError("the cage has no UVs (no face-varying channel to evaluate)")
    if cage.tags.fvar_propagate_corners:
        raise ValueError("the cage asks for face-varying propagate-corners (t "
                         "facevaryingpropagatecorners): OpenSubdiv 3 has no such option (its "
                         "shape reader stops on it), so there is no rule to follow")
    mode = resolve_mode(mode, cage)
    if mode == "all":
        raise ValueError("the 'all' mode is bilinear: it has no cage of its own")
    if topo is None:
        topo = analyse(cage, check_coordinates=False)
    fu = np.asarray(cage.face_uvs, np.int64).copy()
    fv = np.asarray(topo.face_vertices, np.int64)
    uvs = np.asarray(cage.uvs, np.float64)
    T = int(uvs.shape[0])
    src0 = np.arange(T)
    missing = fu < 0
    if missing.any():  # faces without UVs: a UV vertex of their own per corner, and holes
        fu[missing] = T + np.arange(int(missing.sum()))
        uvs = np.concatenate([uvs, np.zeros((int(missing.sum()), 2))])
        src0 = np.concatenate([src0, np.zeros(int(missing.sum()), np.int64)])
        T = int(uvs.shape[0])
    V = topo.num_vertices
    nxt = topo.corner_next
    tags = cage.tags
    # discontinuous (seam) edges: the two faces give other UVs at either end
    ec = topo.edge_corners
    inner = ec[:, 1] >= 0
    ca, cb = ec[inner, 0], ec[inner, 1]
    seam = (fu[ca] != fu[nxt[cb]]) | (fu[nxt[ca]] != fu[cb])
    seam_edges = np.flatnonzero(inner)[seam]
    mismatch = np.zeros(V, bool)
    mismatch[topo.edges[seam_edges].reshape(-1)] = True
    fu, uvs, disjoint, src = _split_disjoint(fu, uvs, fv, ca[~seam], cb[~seam], nxt)
    src = src0[src]
    T = int(uvs.shape[0])
    # the values of every vertex and the faces of each (its span)
    pv, pu = _pairs_unique(fv, fu, T)  # (vertex, uv) pairs, sorted by vertex
    nval = np.bincount(pv, minlength=V)
    span = np.zeros(pu.size, np.int64)
    np.add.at(span, np.searchsorted(pv * T + pu, fv * T + fu), 1)
    if np.any(np.bincount(pu, minlength=T) > 1):
        u = int(np.flatnonzero(np.bincount(pu, minlength=T) > 1)[0])
        raise CageError(f"UV index {u} is used at several cage vertices "
                        f"({sorted(set(pv[pu == u].tolist()))[:5]}): a UV vertex must belong to "
                        f"one cage vertex")
    nfaces = np.diff(topo.vertex_fan_offsets)
    boundary = np.asarray(topo.vertex_boundary, bool)
    linear_b = mode == "boundaries"
    dependent = mode in ("corners_plus1", "corners_plus2")
    corners_sharp = mode != "none"
    geom_corners_smooth = tags.boundary != "edge_and_corner"
    mismatch |= boundary & (linear_b | ((nfaces == 1) & geom_corners_smooth & corners_sharp))
    # the vertex's own infinite sharpness: a corner tag >= 10 or edge_and_corner's corners
    inf_v = np.zeros(V, bool)
    if tags.corners.size:
        inf_v[tags.corners[tags.corner_sharpness >= INF]] = True
    if tags.boundary == "edge_and_corner":
        inf_v |= boundary & (nfaces == 1)
    sharpen_darts = mode == "corners_plus2" or linear_b
    all_sharp = mismatch & (linear_b | inf_v | (dependent & (nval > 2))
                            | (sharpen_darts & (nval == 1) & ~boundary))
    val_of = np.searchsorted(pv, np.arange(V))  # first pair of every vertex
    two = mismatch & ~all_sharp & dependent & (nval == 2)
    if two.any() and tags.crease_sharpness.size:
        # OpenSubdiv's dependent sharpness: at a two-valued vertex that is not semi-sharp
        # itself, a semi-sharp edge in one value's span (and none in the other's) makes the
        # other value dependent on it; not written as tags here: refused where a semi-sharp
        # edge meets such a vertex
        from .._mesh.sharp import level_sharpness

        sharp = level_sharpness(cage, topo)
        semi_e = (sharp.edge > 0) & (sharp.edge < INF) & inner
        semi_v = (sharp.vertex > 0) & (sharp.vertex < INF)
        near = np.zeros(V, bool)
        near[topo.edges[semi_e].reshape(-1)] = True
        bad = np.flatnonzero(two & ~semi_v & near)
        if bad.size:
            raise ValueError(f"cage vertex {int(bad[0])} has two UV values (a seam through it) "
                             f"and a semi-sharp edge: the {mode} mode's dependent sharpness "
                             f"there is not supported")
    if mode == "corners_plus2":
        lo, hi = span[val_of[two]], span[np.minimum(val_of[two] + 1, span.size - 1)]
        all_sharp[np.flatnonzero(two)[(lo == 1) | (hi == 1)]] = True
    sharp_uv = (all_sharp[pv] | inf_v[pv] | (mismatch[pv] & (span == 1) & corners_sharp)
                | disjoint[pu])
    # the tags of the UV cage: carried corners and creases, the sharpened values
    corner_s = np.zeros(T)
    if tags.corners.size:
        s_v = np.zeros(V)
        s_v[tags.corners] = tags.corner_sharpness
        corner_s[pu] = s_v[pv]
    corner_s[pu[sharp_uv]] = INF
    cr, cs = np.zeros((0, 2), np.int64), np.zeros(0)
    if tags.creases.size:
        from .._mesh.sharp import edge_keys

        want = dict(zip(edge_keys(tags.creases, V).tolist(), tags.crease_sharpness.tolist()))
        a, b = fv, fv[nxt]
        k = edge_keys(np.stack([a, b], axis=1), V)
        hit = np.isin(k, list(want))
        pairs = np.sort(np.stack([fu[hit], fu[nxt][hit]], axis=1), axis=1)
        s = np.array([want[int(x)] for x in k[hit]])
        pairs, first = np.unique(pairs, axis=0, return_index=True)
        cr, cs = pairs, s[first]
    hole = ~cage.uv_faces
    if not tags.empty:
        from .._mesh.sharp import surface_holes

        hole |= surface_holes(cage, topo)
    holes = np.flatnonzero(hole)
    keep = corner_s > 0
    uv3 = np.concatenate([uvs, np.zeros((T, 1))], axis=1)
    out = Cage.from_flat(uv3, fu, cage.face_offsets,
                         tags=dict(creases=cr, crease_sharpness=cs, corners=np.flatnonzero(keep),
                                   corner_sharpness=corner_s[keep], holes=holes,
                                   boundary="edge_only", crease_method=tags.crease_method))
    try:
        analyse(out, check_coordinates=False)
    except CageError as exc:
        raise CageError(f"the UV layout is not a manifold (a UV edge used by more than two "
                        f"faces, or faces that meet at a UV vertex only): {exc} (the ids are UV "
                        f"ids)", faces=exc.faces) from exc
    return out, src


def bilinear_corners(cage: Cage, topo=None):
    """(idx (P, 4, N) int, w (P, 4, N), has (P,) bool): the four corner UVs of every ptex
    face as weighted sums of the cage's UV values (a quad's own; the sub-face of corner j of
    an n-gon: corner j, the middle of its next edge, the centroid, the middle of its previous
    edge, as ``ccjax.refine`` carries UVs); ``has``: the ptex face's cage face has UVs.
    ``topo``: the cage's Topology when the caller has it."""
    if topo is None:
        topo = analyse(cage, check_coordinates=False)
    fo = np.asarray(cage.face_offsets)
    fu = np.maximum(np.asarray(cage.face_uvs, np.int64), 0)
    pf, sub = np.asarray(topo.ptex_face), np.asarray(topo.ptex_subface)
    sizes = np.diff(fo)
    N = max(int(sizes.max()), 4)  # 4: a quad's corners, also on an all-triangle cage
    n, j = sizes[pf], sub
    k = np.arange(N)[None, :]
    inside = k < n[:, None]
    c = np.where(inside, fu[fo[pf][:, None] + np.minimum(k, n[:, None] - 1)], 0)   # (P, N)
    idx = np.repeat(c[:, None, :], 4, axis=1)
    w = np.zeros(idx.shape)
    q = np.flatnonzero(n == 4)                   # a quad: its own four corners
    idx[q] = 0
    idx[q, :, 0] = c[q, :4]
    w[q, :, 0] = 1.0
    g = np.flatnonzero(n != 4)                   # a sub-face of an n-gon
    ng, jg = n[g], j[g]
    w[g, 0, jg] = 1.0
    w[g, 1, jg] = w[g, 1, (jg + 1) % ng] = 0.5
    w[g, 2] = np.where(inside[g], 1.0 / ng[:, None], 0.0)
    w[g, 3, jg] = w[g, 3, (jg - 1) % ng] = 0.5
    return idx, w, cage.uv_faces[pf]


def _uv_surface(surface, mode):
    """The Surface of the UV cage for ``mode``, kept on the surface's host-side data."""
    static = surface._static
    cache = static.__dict__.setdefault("uv_surfaces", {})
    if mode not in cache:
        from .surface import Surface

        uc, src = _uv_cage(static.cage, mode, static.topology)
        cache[mode] = Surface(uc, backend=static.backend), src
    return cache[mode]


def evaluate_uv(surface: "Surface", face: ArrayLike, u: ArrayLike, v: ArrayLike, order: int = 0, *,
                mode: str | int | None = None, uvs: ArrayLike | None = None) -> "LimitEvaluation":
    """The limit of the cage's UV channel (``cage.uvs`` / ``face_uvs``) and its derivatives
    with respect to the ptex (u, v) at ptex queries (face, u, v), exactly, as a
    ``LimitEvaluation`` with (Q, 2) fields (no normal).

    mode: OpenSubdiv's face-varying linear interpolation (``MODES``, or its number 0-5);
        default the cage's own (``tags.fvar_boundary``, from OBJ or USD), else
        ``corners_plus1`` (USD's default).
    uvs: (T, 2) UV values to use instead of ``cage.uvs`` (same layout): the result is
        linear and differentiable in them, and in (u, v); jit- and vmap-able.

    Raises ValueError for a cage without UVs, an unknown mode or bad queries (as
    ``Surface.evaluate``: ids out of range, (u, v) outside [0, 1]^2, holes), and for queries
    on faces without UVs (``Cage.uv_faces``; traced ones: NaN in the 'all' mode, the hole
    check of the UV cage in the others, whose holes those faces are).
    """
    import jax.numpy as jnp

    from .surface import LimitEvaluation, _is_concrete

    cage = surface.cage
    if cage.uvs is None:
        raise ValueError("the surface's cage has no UVs: no face-varying channel to evaluate")
    if order not in (0, 1, 2):
        raise ValueError(f"order must be 0, 1 or 2, got {order!r}")
    mode = resolve_mode(mode, cage)
    T = int(cage.uvs.shape[0])
    values = jnp.asarray(cage.uvs if uvs is None else uvs)
    if not jnp.issubdtype(values.dtype, jnp.floating):
        values = values.astype(jnp.result_type(float))
    if values.shape != (T, 2):
        raise ValueError(f"uvs must be ({T}, 2) like the cage's, got {tuple(values.shape)}")
    face, u, v = surface._check_queries(face, u, v, strict=True)
    no_uv = ~cage.uv_faces
    if no_uv.any() and _is_concrete(face):
        pf = np.asarray(surface.topology.ptex_face)[np.asarray(face)]
        bad = np.flatnonzero(no_uv[pf])
        if bad.size:
            q = int(bad[0])
            raise ValueError(f"query {q}: ptex face {int(np.asarray(face)[q])} (cage face "
                             f"{int(pf[q])}) has no UVs ({bad.size} such queries)")
    if mode != "all":
        s, src = _uv_surface(surface, mode)
        X = jnp.concatenate([values[src], jnp.zeros((src.size, 1), values.dtype)], axis=1)
        ev = s.evaluate(face, u, v, order=order, control_points=X)
        return LimitEvaluation(**{k: (None if k == "normal" or getattr(ev, k) is None
                                      else getattr(ev, k)[:, :2])
                                  for k in ("position", "du", "dv", "duu", "duv", "dvv", "normal")})
    static = surface._static
    if "uv_bilinear" not in static.__dict__:
        static.uv_bilinear = bilinear_corners(cage, static.topology)
    idx, w, has = static.uv_bilinear
    f = jnp.asarray(face)
    c = jnp.einsum("qkn,qknc->qkc", jnp.asarray(w, values.dtype)[f], values[jnp.asarray(idx)[f]])
    u = jnp.asarray(u, values.dtype)[:, None]
    v = jnp.asarray(v, values.dtype)[:, None]
    c0, c1, c2, c3 = c[:, 0], c[:, 1], c[:, 2], c[:, 3]
    kw = dict(position=(1 - u) * (1 - v) * c0 + u * (1 - v) * c1 + u * v * c2 + (1 - u) * v * c3)
    if order >= 1:
        kw.update(du=(1 - v) * (c1 - c0) + v * (c2 - c3), dv=(1 - u) * (c3 - c0) + u * (c2 - c1))
    if order >= 2:
        z = jnp.zeros_like(c0)
        kw.update(duu=z, duv=c0 - c1 + c2 - c3, dvv=z)
    if not has.all():  # traced queries on faces without UVs: NaN (concrete ones are refused)
        ok = jnp.asarray(has)[f][:, None]
        kw = {k: jnp.where(ok, x, jnp.nan) for k, x in kw.items()}
    return LimitEvaluation(**kw)


def usable_mode(surface: "Surface", mode: str | int | None = None, stacklevel: int = 3) -> str:
    """The face-varying rule the applications evaluate for ``mode`` (default the cage's):
    that rule, or 'all' (bilinear) with a warning saying why where ``evaluate_uv`` refuses
    the layout in that rule (a UV edge of more than two faces, OpenSubdiv's dependent
    sharpness)."""
    import warnings

    mode = resolve_mode(mode, surface.cage)
    try:
        if mode != "all":
            _uv_surface(surface, mode)
    except (CageError, ValueError) as exc:
        warnings.warn(f"the UVs are bilinear, not the limit ({mode} mode): {exc}",
                      stacklevel=stacklevel)
        mode = "all"
    return mode


def uv_at(surface: "Surface", face, u, v, mode: str | int | None = None,
          derivatives: bool = False):
    """(N, 2) NumPy limit UVs at (checked) ptex queries, in chunks (NaN on faces without UVs),
    or None when the cage has no UVs; with ``derivatives``, also (N, 2, 2) d(s, t)/d(u, v)
    (columns: the ptex u and v derivatives). In the rule ``usable_mode`` picks (bilinear,
    with a warning, where ``evaluate_uv`` refuses the layout): for the applications
    (tessellate, scatter, project, the UV atlas) that write UVs beside what was asked."""
    if surface.cage.uvs is None:
        return None
    face = np.asarray(face).reshape(-1)
    u, v = np.asarray(u).reshape(-1), np.asarray(v).reshape(-1)
    mode = usable_mode(surface, mode, stacklevel=4)
    out = np.full((face.size, 2), np.nan)  # NaN on faces without UVs
    jac = np.full((face.size, 2, 2), np.nan) if derivatives else None
    ok = np.flatnonzero(surface.cage.uv_faces[np.asarray(surface.topology.ptex_face)[face]])
    step = 1 << 16
    for a in range(0, ok.size, step):
        k = ok[a:a + step]
        n = k.size
        kp = np.concatenate([k, np.full(step - n, k[0])])  # one size: one compilation per
        # order (the UV atlas's Newton loop calls this with every size)
        ev = evaluate_uv(surface, face[kp], u[kp], v[kp], order=int(derivatives), mode=mode)
        out[k] = np.asarray(ev.position, np.float64)[:n]
        if derivatives:
            jac[k] = np.stack([np.asarray(ev.du, np.float64), np.asarray(ev.dv, np.float64)],
                              -1)[:n]
    return (out, jac) if derivatives else out
