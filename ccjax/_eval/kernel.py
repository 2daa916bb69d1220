"""The grid kernel (pure XLA): every query as one bicubic evaluation against a 4x4 grid.

``grid_kernel(cell_f, cell_i, grids, lp, face, u, v, deep, grid, levels, num_regular, order)``
returns ``vals`` (Q, nd, 3) (position; then du, dv; then duu, duv, dvv, in the user's ptex
(u, v)), ``flag`` (Q,) int32 and ``normal`` (Q, 3) (``unit_normals`` of du, dv; zeros for
order 0):

* 0: evaluated;
* 1: DEEP: an eigen leaf's query with 2^(1 - n_cap) <= max(x) < deep[leaf] (x the leaf frame;
  ``deep`` is 2^-L, or 2^-CORNER_LEVELS in the leaves at a boundary vertex of valence 2), to
  be re-evaluated by the exact eigen expansion; the kernel returns the limit point and zero
  derivatives there;
* 2: AT THE VERTEX (max(x) < 2^(1 - n_cap), n_cap = 500 in float64, 60 in float32): the
  limit point, zero parametric derivatives (DESIGN.md section 2). Negative leaf coordinates
  (extrapolation past the vertex, fitting's lifted steps only) count as at the vertex.

The native kernel (``ccjax._eval.native``) computes the same numbers in C++; this function
is its specification, the GPU path and the fallback. Both have a custom JVP of the same
shape: the values are linear in (grids, lp), a map with a transpose of its own
(``_lin_p`` here, the native transpose kernel there), so reverse mode w.r.t. the control
points scatters each query's weights once instead of transposing the blocked evaluation.

Layouts: a grid row holds 48 numbers [j (v), i (u), coordinate], i, j in 0..3 (the
B-spline grid order of ``_eval.bspline``); regular grids are rows 0..R-1, the eigen grid of
(sorted) eigen leaf e, level n, sub-patch k is row R + (e L + n - 1) 3 + k (k = 0, 1, 2 for
the paper's sub-patches 1, 2, 3). Cells: ``cell_f[(face g + i) g + j]`` = (A00, A01, A10,
A11, b0, b1) of the leaf covering ptex cell (i, j) of the face's g x g lookup grid,
``cell_i`` = (kind, index in its class). Plans deeper than the top grid continue in a quadtree:
a cell of kind NODE (2) holds the index of its first child cell (2 x 2 children, (u, v)
order, appended after the top grid's cells).
"""

import functools

import jax
import jax.numpy as jnp
import numpy as np
from jax.custom_derivatives import SymbolicZero
from jax.interpreters import ad, batching, mlir

try:  # jax.extend.core.Primitive (the supported home of Primitive) from jax 0.4.3x
    from jax.extend.core import Primitive
except ImportError:  # pragma: no cover
    from jax.core import Primitive

from .bspline import chain_rule, cubic_basis
from .plan_rows import EIGEN, NODE


BLOCK = 4096  # queries per block: the block's intermediates stay in cache


def n_cap(dtype) -> int:
    """Deepest level evaluated; below 2^(1 - n_cap) a query is 'at the vertex'."""
    return 500 if jnp.dtype(dtype) == jnp.float64 else 60


def pow2(e, dtype):
    """2.0 ** e for small non-negative integers e, from the exponent bits (jnp.ldexp lowers to
    pow on CPU, which is slow)."""
    if jnp.dtype(dtype) == jnp.float64:
        return jax.lax.bitcast_convert_type((e.astype(jnp.int64) + 1023) << 52, jnp.float64)
    return jax.lax.bitcast_convert_type((e.astype(jnp.int32) + 127) << 23, jnp.float32)


def level_of(m):
    """Integer n = floor(-log2 m) + 1 for m in (0, 2)."""
    mant, e = jnp.frexp(m)
    return 1 - e + (mant == 0.5).astype(e.dtype)


def subpatch(x0, x1, use, levels, dtype):
    """Level n (1..levels, from max(x0, x1) where ``use``, else 1), the scale 2^(n - 1), the
    sub-patch k (0, 1, 2 for the paper's 1, 2, 3) and its parameters (s, t) of an eigen
    leaf's frame coordinates."""
    m = jnp.maximum(x0, x1)
    n = jnp.clip(level_of(jnp.where(use, m, 1.0)), 1, levels)
    scale = pow2(n - 1, dtype)
    us = x0 * scale
    vs = x1 * scale
    hu = us >= 0.5
    hv = vs >= 0.5
    k = jnp.where(hu & ~hv, 0, jnp.where(hu & hv, 1, 2))
    s = jnp.where(hu, 2.0 * us - 1.0, 2.0 * us)
    t = jnp.where(hv, 2.0 * vs - 1.0, 2.0 * vs)
    return n, scale, k, s, t


def frame(cell_f, cell_i, face, u, v, grid):
    """(kind, index, A (Q, 4), x0, x1) of every query: its leaf and leaf-frame coordinates."""
    g = grid
    i = jnp.clip(jnp.floor(u * g).astype(jnp.int32), 0, g - 1)
    j = jnp.clip(jnp.floor(v * g).astype(jnp.int32), 0, g - 1)
    cell = (face * g + i) * g + j
    ci = cell_i[cell]

    # below the top grid (plans deeper than it): a NODE cell's index is its first child
    # cell, the 2 x 2 children in (u, v) order; descend to the leaves (integers only: no
    # derivative flows through the loop)
    us, vs = jax.lax.stop_gradient(u), jax.lax.stop_gradient(v)

    def deeper(c):
        return jnp.any(c[2][:, 0] == NODE) & (c[0] < 2 ** 30)

    def down(c):
        gg, cell, ci = c
        gg = 2 * gg
        bi = jnp.clip(jnp.floor(us * gg).astype(jnp.int32), 0, gg - 1) & 1
        bj = jnp.clip(jnp.floor(vs * gg).astype(jnp.int32), 0, gg - 1) & 1
        cell = jnp.where(ci[:, 0] == NODE, ci[:, 1] + 2 * bi + bj, cell)
        return gg, cell, cell_i[cell]

    _, cell, ci = jax.lax.while_loop(deeper, down, (jnp.int32(g), cell, ci))
    cf = cell_f[cell].astype(u.dtype)
    x0 = cf[:, 0] * u + cf[:, 1] * v + cf[:, 4]
    x1 = cf[:, 2] * u + cf[:, 3] * v + cf[:, 5]
    return ci[:, 0], ci[:, 1], cf[:, :4], x0, x1


def unit_normals(du, dv):
    """du x dv normalised, scale-free (each tangent scaled by its largest entry first);
    zero where du x dv is zero."""

    def unit_inf(a):
        m = jnp.max(jnp.abs(a), axis=-1, keepdims=True)
        ok = m > 0
        return jnp.where(ok, a / jnp.where(ok, m, 1.0), 0.0)

    n = jnp.cross(unit_inf(du), unit_inf(dv))
    return normalise(n)


def normalise(n):
    """n / |n| along the last axis, zero where n is zero."""
    nn = jnp.sum(n * n, axis=-1, keepdims=True)
    ok = nn > 0
    return jnp.where(ok, n / jnp.sqrt(jnp.where(ok, nn, 1.0)), 0.0)


def _block_frame(cell_f, cell_i, face, u, v, deep, grid, levels, num_regular, dtype):
    """The queries' grid rows and frames: (fr (C, 8): s, t, ds keep, A00, A01, A10, A11, keep;
    gid (C,) their grid rows; lix (C,) their eigen leaf, whose limit point they add, or -1;
    flag (C,))."""
    L = levels
    kind, li, A, x0, x1 = frame(cell_f, cell_i, face, u, v, grid)
    a00, a01, a10, a11 = A[:, 0], A[:, 1], A[:, 2], A[:, 3]
    is_e = kind == EIGEN
    m = jnp.maximum(x0, x1)
    thr = deep[jnp.where(is_e, li, 0)].astype(dtype)
    near = is_e & ~(m >= thr)  # NaN-safe: m < the leaf's threshold or not a number
    at_v = is_e & ~(m >= 2.0 ** (1 - n_cap(dtype)))
    flag = jnp.where(at_v, 2, jnp.where(near, 1, 0)).astype(jnp.int32)
    n, scale, k, se, te = subpatch(x0, x1, ~(near | ~is_e), L, dtype)
    s = jnp.where(is_e, se, x0)
    t = jnp.where(is_e, te, x1)
    gid = jnp.where(is_e, num_regular + (li * L + (n - 1)) * 3 + k, li)
    ds = jnp.where(is_e, 2.0 * scale, 1.0)  # d(leaf frame)/d(sub-patch frame)
    keep = (~near).astype(dtype)  # zero grid contribution at / near the vertex
    fr = jnp.stack([s, t, ds * keep, a00, a01, a10, a11, keep], axis=1)
    return fr, gid, jnp.where(is_e, li, -1), flag


def _block_eval(fr, Gq, offp, order):
    """Outputs (list of (C,) arrays: P, [Du, Dv, [Duu, Duv, Dvv]] x 3 coordinates) of queries
    with frames fr, grid rows Gq (C, 48) and added limit points offp (C, 3): linear in (Gq,
    offp).

    XLA's CPU backend emits one loop per output and recomputes a fused producer in every
    consumer, so the work is split in stages whose results are materialised
    (optimization_barrier): frame -> gathered grid rows -> basis -> u-contraction ->
    v-contraction + chain rule.
    """
    C = fr.shape[0]
    s, t, ds, a00, a01, a10, a11, keep = (fr[:, q] for q in range(8))
    bu = jax.lax.optimization_barrier(jnp.stack(cubic_basis(s, order), axis=1))  # (C, nu, 4)
    bv = jax.lax.optimization_barrier(jnp.stack(cubic_basis(t, order), axis=1))
    nu = order + 1
    G4 = Gq.reshape(C, 4, 4, 3)
    r = [[[bu[:, du, 0] * G4[:, jv, 0, c] + bu[:, du, 1] * G4[:, jv, 1, c]
           + bu[:, du, 2] * G4[:, jv, 2, c] + bu[:, du, 3] * G4[:, jv, 3, c]
           for c in range(3)] for jv in range(4)] for du in range(nu)]
    r = jax.lax.optimization_barrier(r)

    def vc(dv, du, c):
        return (bv[:, dv, 0] * r[du][0][c] + bv[:, dv, 1] * r[du][1][c]
                + bv[:, dv, 2] * r[du][2][c] + bv[:, dv, 3] * r[du][3][c])

    outs = [vc(0, 0, c) * keep + offp[:, c] for c in range(3)]
    if order >= 1:
        xu = [vc(0, 1, c) * ds for c in range(3)]
        xv = [vc(1, 0, c) * ds for c in range(3)]
        outs += [a00 * xu[c] + a10 * xv[c] for c in range(3)]
        outs += [a01 * xu[c] + a11 * xv[c] for c in range(3)]
    if order >= 2:
        ds2 = ds * ds
        xx = [vc(0, 2, c) * ds2 for c in range(3)]
        xy = [vc(1, 1, c) * ds2 for c in range(3)]
        yy = [vc(2, 0, c) * ds2 for c in range(3)]
        Am = ((a00, a01), (a10, a11))

        def h(p, e, c):
            return (Am[0][p] * Am[0][e] * xx[c] + (Am[0][p] * Am[1][e] + Am[1][p] * Am[0][e]) * xy[c]
                    + Am[1][p] * Am[1][e] * yy[c])

        outs += [h(0, 0, c) for c in range(3)] + [h(0, 1, c) for c in range(3)] + \
            [h(1, 1, c) for c in range(3)]
    return outs


def _added(lp, lix):
    """(C, 3): the limit point of eigen leaf lix (zeros where lix = -1)."""
    return jnp.where((lix >= 0)[:, None], lp[jnp.maximum(lix, 0)], 0.0)


def _block(cell_f, cell_i, grids, lp, face, u, v, deep, grid, levels, num_regular, order):
    """(outputs, flag, fr, gid, lix) of one block of queries (``_block_frame``,
    ``_block_eval``)."""
    fr, gid, lix, flag = _block_frame(cell_f, cell_i, face, u, v, deep, grid, levels,
                                      num_regular, grids.dtype)
    fr, gid, lix = jax.lax.optimization_barrier((fr, gid, lix))
    Gq = jax.lax.optimization_barrier(grids[gid])  # (C, 48)
    return _block_eval(fr, Gq, _added(lp, lix), order), flag, fr, gid, lix


def _blocked(fn, xs, Q, block):
    """fn over the queries' arrays xs (leading axis Q) in blocks of ``block`` (lax.map), the
    outputs cut back to Q rows."""
    if Q <= block:
        return fn(*xs)
    nb = -(-Q // block)
    pad = nb * block - Q

    def padr(a):
        return jnp.pad(a, ((0, pad),) + ((0, 0),) * (a.ndim - 1)).reshape((nb, block) + a.shape[1:])

    out = jax.lax.map(lambda b: fn(*b), tuple(padr(a) for a in xs))
    return jax.tree_util.tree_map(lambda o: o.reshape((nb * block,) + o.shape[2:])[:Q], out)


def _stack(outs, Q, nd):
    return jnp.stack(outs, axis=-1).reshape(Q, nd, 3)


def _values_frames(static, cell_f, cell_i, grids, lp, face, u, v, deep):
    grid, levels, num_regular, order, block = static
    Q = face.shape[0]
    outs, flag, fr, gid, lix = _blocked(
        lambda f, uu, vv: _block(cell_f, cell_i, grids, lp, f, uu, vv, deep, grid, levels,
                                 num_regular, order), (face, u, v), Q, block)
    return _stack(outs, Q, (1, 3, 6)[order]), flag, (fr, gid, lix)


# --------------------------------------------------------------------------- the linear map
# The values are linear in (grids, lp): at fixed frames fr (and grid rows gid, eigen leaves
# lix), vals = W(fr) grids[gid] + [position row] lp[lix]. ``_lin_p`` is that map as a
# primitive, so that reverse mode transposes it query by query (``_lin_t_grids``: the
# cotangent times the query's bicubic weights), scattered once into the grids, not as XLA's
# transpose of the blocked evaluation (a full-size accumulation per block of the map, or,
# unblocked, a fused loop that recomputes the basis for every one of a query's 48 outputs:
# ~15x the forward time, against ~3x).

_lin_p = Primitive("ccjax_xla_grid_linear")


def _lin_impl(dg, dl, fr, gid, lix, *, order, block):
    Q = fr.shape[0]
    outs = _blocked(lambda f, g, e: _block_eval(f, dg[g], _added(dl, e), order), (fr, gid, lix),
                    Q, block)
    return _stack(outs, Q, (1, 3, 6)[order])


def _lin_abstract(dg, dl, fr, gid, lix, *, order, block):
    return jax.core.ShapedArray((fr.shape[0], (1, 3, 6)[order], 3), dg.dtype)


def _lin_t_grids(fr, ct, order):
    """(Q, 48): the transpose of ``_block_eval`` in its grid rows applied to ct (Q, nd, 3):
    the chain rule's transpose (its vjp) takes ct to the leaf frame, then each row's
    bicubic weights, an outer product of the u and v bases, times it."""
    s, t, ds, a00, a01, a10, a11, keep = (fr[:, q] for q in range(8))
    A = jnp.stack([a00, a01, a10, a11], axis=1).reshape(-1, 2, 2)
    _, pull = jax.vjp(lambda x: jax.vmap(lambda w, a: chain_rule(w, a, order))(x, A), ct)
    ds2 = ds * ds
    cx = pull(ct)[0] * jnp.stack([keep, ds, ds, ds2, ds2, ds2][:ct.shape[1]], axis=1)[:, :, None]
    bu = jax.lax.optimization_barrier(jnp.stack(cubic_basis(s, order), axis=1))  # (Q, nu, 4)
    bv = jax.lax.optimization_barrier(jnp.stack(cubic_basis(t, order), axis=1))
    cx = jax.lax.optimization_barrier(cx)
    # the rows of patch_weights: (u order, v order) of each
    pairs = [(0, 0), (1, 0), (0, 1), (2, 0), (1, 1), (0, 2)][:ct.shape[1]]
    g = sum(bv[:, b, :, None, None] * bu[:, a, None, :, None] * cx[:, r, None, None, :]
            for r, (a, b) in enumerate(pairs))
    return g.reshape(-1, 48)


def _lin_transpose(ct, dg, dl, fr, gid, lix, *, order, block):
    assert not any(ad.is_undefined_primal(a) for a in (fr, gid, lix))
    gaval = dg.aval if ad.is_undefined_primal(dg) else None
    laval = dl.aval if ad.is_undefined_primal(dl) else None
    if type(ct) is ad.Zero:
        return (gaval and ad.Zero(gaval), laval and ad.Zero(laval), None, None, None)
    out_g = out_l = None
    if gaval is not None:
        out_g = jnp.zeros(gaval.shape, gaval.dtype).at[gid].add(_lin_t_grids(fr, ct, order))
    if laval is not None:
        out_l = jnp.zeros(laval.shape, laval.dtype).at[jnp.maximum(lix, 0)].add(
            jnp.where((lix >= 0)[:, None], ct[:, 0], 0.0))
    return out_g, out_l, None, None, None


def _lin_jvp(primals, tangents, *, order, block):
    """Linear in (dg, dl); in the frames through JAX's derivative of the evaluation."""
    dg, dl, fr, gid, lix = primals
    tdg, tdl, tfr = tangents[:3]
    kw = dict(order=order, block=block)
    out = _lin_p.bind(*primals, **kw)
    t = None
    if not (type(tdg) is ad.Zero and type(tdl) is ad.Zero):
        t = _lin_p.bind(ad.instantiate_zeros(tdg), ad.instantiate_zeros(tdl), fr, gid, lix, **kw)
    if type(tfr) is not ad.Zero:
        tt = jax.jvp(lambda f: _lin_impl(dg, dl, f, gid, lix, **kw), (fr,), (tfr,))[1]
        t = tt if t is None else t + tt
    return out, (ad.Zero(_lin_abstract(*primals, **kw)) if t is None else t)


def _lin_batch(args, dims, *, order, block):
    """A batch of n maps folded into one of n Q queries (so that reverse mode still
    transposes query by query): batched grids (lp) stacked to (n G, 48) ((n E, 3)), each
    batch element's grid rows gid (eigen leaves lix) offset by its block; unbatched query
    operands broadcast."""
    dg, dl, fr, gid, lix = args
    n = next(a.shape[d] for a, d in zip(args, dims) if d is not None)

    def front(a, d):
        return (jnp.broadcast_to(a, (n,) + a.shape) if d is None
                else jnp.moveaxis(a, d, 0))

    fr, gid, lix = (front(a, d) for a, d in zip((fr, gid, lix), dims[2:]))
    if dims[0] is not None:
        dg = front(dg, dims[0])
        gid = gid + (jnp.arange(n, dtype=gid.dtype) * dg.shape[1])[:, None]
        dg = dg.reshape((-1,) + dg.shape[2:])
    if dims[1] is not None:
        dl = front(dl, dims[1])
        lix = jnp.where(lix >= 0, lix + (jnp.arange(n, dtype=lix.dtype) * dl.shape[1])[:, None], -1)
        dl = dl.reshape((-1,) + dl.shape[2:])
    Q = fr.shape[1]
    out = _lin_p.bind(dg, dl, fr.reshape((n * Q,) + fr.shape[2:]), gid.reshape(-1),
                      lix.reshape(-1), order=order, block=block)
    return out.reshape((n, Q) + out.shape[1:]), 0


_lin_p.def_impl(functools.partial(jax.jit, static_argnames=("order", "block"))(_lin_impl))
_lin_p.def_abstract_eval(_lin_abstract)
mlir.register_lowering(_lin_p, mlir.lower_fun(_lin_impl, multiple_results=False))
ad.primitive_jvps[_lin_p] = _lin_jvp
ad.primitive_transposes[_lin_p] = _lin_transpose
batching.primitive_batchers[_lin_p] = _lin_batch


def _with_normal(vals, order):
    return unit_normals(vals[:, 1], vals[:, 2]) if order else jnp.zeros_like(vals[:, 0])


@functools.partial(jax.custom_jvp, nondiff_argnums=(0,))
def _values(static, cell_f, cell_i, grids, lp, face, u, v, deep):
    vals, flag, _ = _values_frames(static, cell_f, cell_i, grids, lp, face, u, v, deep)
    return vals, flag, _with_normal(vals, static[3])


def _values_jvp(static, primals, tangents):
    """Linear in (grids, lp): the tangent is ``_lin_p`` of their tangents at the queries'
    frames (its transpose: per-query weights, one scatter-add); in (u, v) through JAX's
    derivative of the evaluation."""
    cell_f, cell_i, grids, lp, face, u, v, deep = primals
    dg, dl, du, dv = tangents[2], tangents[3], tangents[5], tangents[6]
    order = static[3]
    t = None
    if _is_zero(du) and _is_zero(dv):
        vals, flag, (fr, gid, lix) = _values_frames(static, *primals)
    else:
        du = jnp.zeros_like(u) if _is_zero(du) else du
        dv = jnp.zeros_like(v) if _is_zero(dv) else dv
        (vals, flag, (fr, gid, lix)), (t, *_) = jax.jvp(
            lambda uu, vv: _values_frames(static, cell_f, cell_i, grids, lp, face, uu, vv, deep),
            (u, v), (du, dv))
    if not (_is_zero(dg) and _is_zero(dl)):
        dg = jnp.zeros_like(grids) if _is_zero(dg) else dg
        dl = jnp.zeros_like(lp) if _is_zero(dl) else dl
        tl = _lin_p.bind(dg, dl, fr, gid, lix, order=order, block=static[4])
        t = tl if t is None else t + tl
    if t is None:
        t = jnp.zeros_like(vals)
    normal = _with_normal(vals, order)
    tn = (jax.jvp(unit_normals, (vals[:, 1], vals[:, 2]), (t[:, 1], t[:, 2]))[1] if order
          else jnp.zeros_like(normal))
    return (vals, flag, normal), (t, np.zeros(flag.shape, jax.dtypes.float0), tn)


_values.defjvp(_values_jvp, symbolic_zeros=True)


def _is_zero(t):
    return isinstance(t, SymbolicZero)


def grid_kernel(cell_f, cell_i, grids, lp, face, u, v, deep, *, grid: int, levels: int,
                num_regular: int, order: int, block: int = BLOCK, as_rows: bool = False):
    """(vals (Q, nd, 3), flag (Q,) int32, normal (Q, 3)); see the module docstring.
    as_rows: vals as a tuple of its nd rows (Q, 3), as ``native.grid_kernel``'s."""
    u = u.astype(grids.dtype)
    v = v.astype(grids.dtype)
    lp = lp.astype(grids.dtype)
    static = (int(grid), int(levels), int(num_regular), int(order), int(block))
    vals, flag, normal = _values(static, cell_f, cell_i, grids, lp, face, u, v, deep)
    return (tuple(vals[:, r] for r in range(vals.shape[1])) if as_rows else vals), flag, normal
