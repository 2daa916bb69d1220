"""Prototype fast path for ``Surface.evaluate`` on concrete query batches (benchmark issue 5).

Idea: every query that does not sit within 2^-L of an extraordinary vertex is a plain
bicubic B-spline evaluation against *some* 4x4 control grid:

* a REGULAR leaf: its own 16 control points (rows of the plan's M);
* an EIGEN leaf at level n <= L, sub-patch k: the grid  coef_k J^(n-1) Chat0  with the
  lambda = 1 term kept out (so the grid holds s - limit point, small near the vertex, and
  the derivatives lose no digits), plus the limit point Chat0[0] added to the position.
  This is exactly the kernel's  b(t) G_k J^(n-1) Chat0  re-associated: the K-wide
  eigen product is done once per (leaf, n, k) when the control points are set, not once
  per query.

So one jitted kernel, with no per-query branch on the patch class, evaluates all
queries as "gather 48 numbers, 16 tensor-product weights"; the queries that fall
deeper than level L (within 2^-L of the vertex, the vertex itself included: a fraction
~4^-L of an eigen leaf's area) are flagged, and the host re-evaluates just those with
the exact kernel (``evaluate_jit``), bucketed to a power-of-two size so that the exact
kernel compiles for few shapes.

The tables are a linear function of the control points X, built in JAX, so
``prepare`` is differentiable in X; ``evaluate`` needs concrete queries (it does the
host-side split of the deep ones). Numbers agree with ``Surface.evaluate`` to round-off
(tests/test_fastpath.py).
"""

import functools

import jax
import jax.numpy as jnp
import numpy as np

from ._bspline import cubic_basis
from ._evaluate import SurfaceData, all_points, eigen_coordinates, evaluate_jit
from ._surface import LimitEvaluation, _pack

def _host_powers(lam, jordan, K, L):
    """(C, L, K, K) per-configuration level matrices: J^(n-1) without the lambda = 1 term.

    D_n = Jn @ Chat0 with Jn = diag(lambda^(n-1)) (entry 0 zeroed) plus, for a Jordan
    block at (r, r+1), (n-1) lambda_r^(n-2) at (r, r+1): exactly the kernel's
    coefficients c = y p + [i = r+1] y_r jt, read as weights of Chat0.
    """
    C = lam.shape[0]
    J = np.zeros((C, L, K, K))
    for c in range(C):
        for n in range(1, L + 1):
            p = lam[c] ** (n - 1)
            J[c, n - 1][np.arange(K), np.arange(K)] = p
            r = int(jordan[c])
            if r >= 0 and n >= 2:
                J[c, n - 1, r, r + 1] = (n - 1) * lam[c, r] ** (n - 2)
            J[c, n - 1, 0, :] = 0.0
            J[c, n - 1, :, 0] = 0.0
    return J

@jax.tree_util.register_pytree_node_class
class FastData:
    """Device arrays of the fast path that do not depend on the control points."""

    def __init__(self, lookup, leaf_kind, leaf_A, leaf_b, leaf_index, levels_J, cell_int, grid, L, R):
        self.lookup, self.leaf_kind, self.leaf_A, self.leaf_b = lookup, leaf_kind, leaf_A, leaf_b
        self.leaf_index, self.levels_J, self.cell_int = leaf_index, levels_J, cell_int
        self.grid, self.L, self.R = grid, L, R

    def tree_flatten(self):
        return ((self.lookup, self.leaf_kind, self.leaf_A, self.leaf_b, self.leaf_index,
                 self.levels_J, self.cell_int), (self.grid, self.L, self.R))

    @classmethod
    def tree_unflatten(cls, aux, ch):
        return cls(*ch, *aux)

def build_tables(d: SurfaceData, fd: FastData, X):
    """(grids (R + 3 E L, 48), offsets (L_leaves, 3)) for control points X (differentiable)."""
    dtype = X.dtype
    P = all_points(d, X)
    greg = P[d.reg_idx].reshape(d.reg_idx.shape[0], 48)
    chat = eigen_coordinates(d, P)  # (E, K, 3)
    E = chat.shape[0]
    Jn = fd.levels_J[d.eig_cfg].astype(dtype)  # (E, L, K, K)
    D = jnp.einsum("enij,ejc->enic", Jn, chat)  # (E, L, K, 3)
    coef = d.coef[d.eig_cfg].astype(dtype)  # (E, 3, 16, K)
    geig = jnp.einsum("ekpi,enic->enkpc", coef, D).reshape(E * fd.L * 3, 48)
    grids = jnp.concatenate([greg, geig], axis=0)
    lp = chat[:, 0, :]  # limit points of the eigen leaves
    off = jnp.where((fd.leaf_kind == 1)[:, None], lp[jnp.where(fd.leaf_kind == 1, fd.leaf_index, 0)],
                    0.0).astype(dtype)
    # one packed float row per lookup cell: A (4), b (2), offset (3)
    leaf_rows = jnp.concatenate([fd.leaf_A.reshape(-1, 4).astype(dtype), fd.leaf_b.astype(dtype), off],
                                axis=1)
    cells = leaf_rows[fd.lookup.reshape(-1)]
    return grids, cells

def _pow2(e, dtype):
    """2.0 ** e for small non-negative integers e, built from the exponent bits (jnp.ldexp
    lowers to pow on CPU, which is slow)."""
    if dtype == jnp.float64:
        return jax.lax.bitcast_convert_type((e.astype(jnp.int64) + 1023) << 52, jnp.float64)
    return jax.lax.bitcast_convert_type((e.astype(jnp.int32) + 127) << 23, jnp.float32)

def _level(m):
    mant, e = jnp.frexp(m)
    return 1 - e + (mant == 0.5).astype(e.dtype)

def _kernel_block(fd: FastData, grids, off, face, u, v, order: int, normals: bool = True):
    """Outputs (tuple of (C,) arrays: P, [Du, Dv, [Duu, Duv, Dvv]] per coordinate, then the
    normal) and deep (C,) bool, for one block of C queries.

    XLA's CPU backend emits one loop per output and recomputes a fused producer in every
    consumer, so the work is split in stages whose results are materialised
    (optimization_barrier), each small enough to stay in cache for one block:
    frame -> gathered grid rows -> basis -> u-contraction -> v-contraction + chain rule.
    """
    dtype = grids.dtype
    g = fd.grid
    C = face.shape[0]
    u = u.astype(dtype)
    v = v.astype(dtype)
    i = jnp.clip(jnp.floor(u * g).astype(jnp.int32), 0, g - 1)
    j = jnp.clip(jnp.floor(v * g).astype(jnp.int32), 0, g - 1)
    cell = (face * g + i) * g + j
    ci = fd.cell_int[cell]  # (C, 2): kind, index in its class
    kind, li = ci[:, 0], ci[:, 1]
    cf = off[cell]  # (C, 9): A, b, offset  (``off`` is the packed cell table)
    a00, a01, a10, a11 = cf[:, 0], cf[:, 1], cf[:, 2], cf[:, 3]
    b = cf[:, 4:6]
    x0 = a00 * u + a01 * v + b[:, 0]
    x1 = a10 * u + a11 * v + b[:, 1]
    is_e = kind == 1
    m = jnp.maximum(x0, x1)
    L = fd.L
    deep = is_e & ~(m >= 2.0 ** (-L))
    n = jnp.clip(_level(jnp.where(deep | ~is_e, 1.0, m)), 1, L)
    scale = _pow2(n - 1, dtype)
    us = x0 * scale
    vs = x1 * scale
    hu = us >= 0.5
    hv = vs >= 0.5
    k = jnp.where(hu & ~hv, 0, jnp.where(hu & hv, 1, 2))
    s = jnp.where(is_e, jnp.where(hu, 2.0 * us - 1.0, 2.0 * us), x0)
    t = jnp.where(is_e, jnp.where(hv, 2.0 * vs - 1.0, 2.0 * vs), x1)
    gid = jnp.where(is_e, fd.R + (li * L + (n - 1)) * 3 + k, li)
    ds = jnp.where(is_e, 2.0 * scale, 1.0)  # d(leaf frame)/d(sub-patch frame) scale
    offp = cf[:, 6:9]
    frame = jnp.stack([s, t, ds, a00, a01, a10, a11], axis=1)
    frame, gid, offp, deep = jax.lax.optimization_barrier((frame, gid, offp, deep))
    s, t, ds, a00, a01, a10, a11 = (frame[:, q] for q in range(7))
    Gq = jax.lax.optimization_barrier(grids[gid])  # (C, 48): [j (v), i (u), coordinate]
    bu = jax.lax.optimization_barrier(jnp.stack(cubic_basis(s, order), axis=1))  # (C, nu, 4)
    bv = jax.lax.optimization_barrier(jnp.stack(cubic_basis(t, order), axis=1))
    nu = order + 1
    # u-contraction r[q, du, j, c] = sum_i bu[q, du, i] G[q, j, i, c]
    G4 = Gq.reshape(C, 4, 4, 3)
    r = [[[bu[:, du, 0] * G4[:, jv, 0, c] + bu[:, du, 1] * G4[:, jv, 1, c]
           + bu[:, du, 2] * G4[:, jv, 2, c] + bu[:, du, 3] * G4[:, jv, 3, c]
           for c in range(3)] for jv in range(4)] for du in range(nu)]
    r = jax.lax.optimization_barrier(r)

    def vc(dv, du, c):
        return (bv[:, dv, 0] * r[du][0][c] + bv[:, dv, 1] * r[du][1][c]
                + bv[:, dv, 2] * r[du][2][c] + bv[:, dv, 3] * r[du][3][c])

    outs = [vc(0, 0, c) + offp[:, c] for c in range(3)]
    if order >= 1:
        xu = [vc(0, 1, c) * ds for c in range(3)]
        xv = [vc(1, 0, c) * ds for c in range(3)]
        du_ = [a00 * xu[c] + a10 * xv[c] for c in range(3)]
        dv_ = [a01 * xu[c] + a11 * xv[c] for c in range(3)]
        outs += du_ + dv_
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
    outs = jax.lax.optimization_barrier(outs)
    if order >= 1 and normals:
        a_, b_ = outs[3:6], outs[6:9]
        nrm = [a_[1] * b_[2] - a_[2] * b_[1], a_[2] * b_[0] - a_[0] * b_[2],
               a_[0] * b_[1] - a_[1] * b_[0]]
        nn = nrm[0] * nrm[0] + nrm[1] * nrm[1] + nrm[2] * nrm[2]
        ok = nn > 0
        inv = jnp.where(ok, 1.0 / jnp.sqrt(jnp.where(ok, nn, 1.0)), 0.0)
        outs = list(outs) + [q * inv for q in nrm]
    return tuple(outs), deep

def fast_kernel(fd: FastData, grids, off, face, u, v, order: int, block: int = 4096,
                normals: bool = True):
    """(vals (Q, nd, 3), normal (Q, 3), deep (Q,) bool) for all queries; deep ones are wrong.

    Queries are processed in blocks of ``block`` (lax.map) so that the intermediates of a
    block stay in cache; Q need not be a multiple of the block (padded here).
    """
    Q = face.shape[0]
    nd = (1, 3, 6)[order]
    if Q <= block:
        outs, deep = _kernel_block(fd, grids, off, face, u, v, order, normals)
    else:
        nb = -(-Q // block)
        pad = nb * block - Q

        def padr(a):
            return jnp.pad(a, (0, pad)).reshape(nb, block)

        outs, deep = jax.lax.map(lambda xs: _kernel_block(fd, grids, off, *xs, order, normals),
                                 (padr(face), padr(u), padr(v)))
        outs = [o.reshape(-1)[:Q] for o in outs]
        deep = deep.reshape(-1)[:Q]
    vals = jnp.stack(outs[:3 * nd], axis=-1).reshape(Q, nd, 3)
    if order >= 1 and normals:
        normal = jnp.stack(outs[3 * nd:], axis=-1)
    else:
        normal = jnp.zeros((Q, 3), grids.dtype)
    return vals, normal, deep

build_tables_jit = jax.jit(build_tables)
fast_kernel_jit = jax.jit(fast_kernel, static_argnames=("order", "block", "normals"))

@functools.partial(jax.jit, static_argnames=("order",))
def _fused(d, fd, X, face, u, v, order):
    grids, off = build_tables(d, fd, X)
    return fast_kernel(fd, grids, off, face, u, v, order)

def _bucket(n):
    return max(16, 1 << int(np.ceil(np.log2(max(n, 1)))))

class FastEvaluator:
    """Fast evaluation of a ``Surface`` at concrete query batches (see module docstring).

    ``FastEvaluator(surface, levels=12).evaluate(face, u, v, order, control_points)``
    returns the same ``LimitEvaluation`` as ``surface.evaluate``.
    """

    def __init__(self, surface, levels: int = 12):
        self.surface = surface
        d = surface._data
        plan = surface.plan
        L = int(levels)
        K = int(d.kmax)
        lam = np.asarray(d.lam, np.float64)
        jordan = np.asarray(d.jordan)
        self.fd = FastData(
            lookup=jnp.asarray(plan.lookup), leaf_kind=jnp.asarray(plan.leaf_kind),
            leaf_A=jnp.asarray(plan.leaf_A), leaf_b=jnp.asarray(plan.leaf_b),
            leaf_index=jnp.asarray(plan.leaf_index),
            levels_J=jnp.asarray(_host_powers(lam, jordan, K, L)),
            cell_int=jnp.asarray(np.stack([plan.leaf_kind[plan.lookup.reshape(-1)],
                                           plan.leaf_index[plan.lookup.reshape(-1)]], axis=1)
                                 .astype(np.int32)),
            grid=int(plan.lookup.shape[1]), L=L, R=int(max(plan.reg_idx.shape[0], 1)))
        self.has_eigen = plan.eig_idx.size > 0

    def tables(self, X):
        return build_tables_jit(self.surface._data, self.fd, X)

    def evaluate(self, face, u, v, order: int = 1, control_points=None, tables=None):
        s = self.surface
        X = s._check_control_points(control_points)
        face, u, v = s._check_queries(face, u, v, strict=True)
        u = u.astype(X.dtype)
        v = v.astype(X.dtype)
        if tables is None:
            vals, normal, deep = _fused(s._data, self.fd, X, face, u, v, order=order)
        else:
            vals, normal, deep = fast_kernel_jit(self.fd, *tables, face, u, v, order=order)
        if self.has_eigen:
            deep_idx = np.flatnonzero(np.asarray(deep))
            if deep_idx.size:
                B = _bucket(deep_idx.size)
                sel = np.concatenate([deep_idx, np.full(B - deep_idx.size, deep_idx[0])])
                sel_j = jnp.asarray(sel)
                dv, dn = evaluate_jit(s._data, X, face[sel_j], u[sel_j], v[sel_j], order=order)
                di = jnp.asarray(deep_idx)
                vals = vals.at[di].set(dv[:deep_idx.size])
                normal = normal.at[di].set(dn[:deep_idx.size])
        return _pack(vals, normal, order)
