"""The per-query eigen kernel: the engine's deep-query math, the ring integrator's layout,
and (``evaluate_kernel``) a second formulation of the evaluator that the tests compare the
engine against.

Every query (ptex face, u, v) finds its leaf in the patch plan's lookup grid,
maps (u, v) into the leaf frame x = A (u, v) + b, and computes the weights of
the leaf's S control points (rows of the plan's sparse matrix M) for the
position and the requested derivatives:

* REGULAR leaf: the bicubic B-spline weights at x.
* EIGEN leaf: level n = floor(-log2 max(x)) + 1 (an integer, from frexp),
  sub-patch k and its parameter t, then weights b(t) G_k J^(n-1) T^-1 with the
  lambda = 1 term kept out of every derivative (so no cancellation near the
  vertex). At the vertex itself (max(x) < 2^-(n_cap - 1), n_cap = 500 in
  float64, 60 in float32) the position is the limit point, the parametric
  derivatives are returned as zero (they are 0 or unbounded there, depending
  on the valence), and the normal is the limit of the normal along the
  diagonal u = v of the configuration (see DESIGN.md section 2).

Derivatives are chained back to the user's (u, v) through A. Data arrays are
pytree leaves of ``SurfaceData`` (arguments of the jitted function, never
closed-over constants).
"""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .bspline import chain_rule as _chain, num_derivatives, patch_weights
from .kernel import n_cap as _n_cap
from .plan_rows import EIGEN, REGULAR


class SurfaceData(eqx.Module):
    """The device-side arrays of a Surface (all pytree leaves)."""

    m_rows: jax.Array  # (nnz,) int32
    m_cols: jax.Array  # (nnz,) int32
    m_vals: jax.Array  # (nnz,) float64 (cast to the control points' dtype)
    lookup: jax.Array  # (P, G, G) int32: leaf id, or -1 - node of lookup_tree (PatchPlan)
    lookup_tree: jax.Array  # (N, 2, 2) int32
    leaf_ptex: jax.Array  # (L,) int32
    leaf_kind: jax.Array  # (L,) int32
    leaf_A: jax.Array  # (L, 2, 2)
    leaf_b: jax.Array  # (L, 2)
    leaf_index: jax.Array  # (L,)
    reg_idx: jax.Array  # (R, 16)
    eig_idx: jax.Array  # (E, Kmax)
    eig_cfg: jax.Array  # (E,)
    lam: jax.Array  # (C, Kmax) eigenvalues, padded with 0
    jordan: jax.Array  # (C,) r of the 2x2 Jordan block, -1 if none
    rot: jax.Array  # (C,) q of the complex-pair rotation block, -1 if none (sharp configurations)
    angle: jax.Array  # (C,) its angle
    tinv: jax.Array  # (C, Kmax, Kmax)
    coef: jax.Array  # (C, 3, 16, Kmax)
    wnormal: jax.Array  # (C, Kmax, Kmax) limit-normal pair weights
    num_points: int = eqx.field(static=True)
    grid: int = eqx.field(static=True)
    kmax: int = eqx.field(static=True)

    def g_times(self, cfg, k, b, dtype):
        """b @ G_k of configuration cfg: (nd, 16) -> (nd, Kmax)."""
        return b @ self.coef[cfg, k].astype(dtype)


def surface_data(plan) -> SurfaceData:
    """Pack a PatchPlan into SurfaceData (NumPy arrays; jnp conversion at call time)."""
    M = plan.M.tocoo()
    C = max(len(plan.tables), 1)
    K = plan.kmax
    lam = np.zeros((C, K))
    jordan = np.full(C, -1, dtype=np.int32)
    rot, angle = rotation_arrays(plan.tables, C)
    tinv = np.zeros((C, K, K))
    coef = np.zeros((C, 3, 16, K))
    wnormal = np.zeros((C, K, K))
    for c, t in enumerate(plan.tables):
        wnormal[c, :t.K, :t.K] = limit_normal_weights(t)
        lam[c, :t.K] = t.eigenvalues
        jordan[c] = t.jordan
        tinv[c, :t.K, :t.K] = t.Tinv
        coef[c, :, :, :t.K] = t.G
    eig_idx = plan.eig_idx if plan.eig_idx.size else np.zeros((1, K), np.int32)
    reg_idx = plan.reg_idx if plan.reg_idx.size else np.zeros((1, 16), np.int32)
    return SurfaceData(
        m_rows=np.asarray(M.row, np.int32), m_cols=np.asarray(M.col, np.int32),
        m_vals=np.asarray(M.data, np.float64), lookup=plan.lookup,
        lookup_tree=plan.lookup_tree if plan.lookup_tree.size else np.zeros((1, 2, 2), np.int32),
        leaf_ptex=np.asarray(plan.leaf_ptex, np.int32),
        leaf_kind=plan.leaf_kind, leaf_A=plan.leaf_A, leaf_b=plan.leaf_b,
        leaf_index=plan.leaf_index, reg_idx=reg_idx, eig_idx=eig_idx,
        eig_cfg=plan.eig_cfg if plan.eig_cfg.size else np.zeros(1, np.int32),
        lam=lam, jordan=jordan, rot=rot, angle=angle, tinv=tinv, coef=coef, wnormal=wnormal,
        num_points=int(plan.M.shape[0]), grid=int(plan.lookup.shape[1]), kmax=int(K))


def rotation_arrays(tables, C):
    """(C,) int32 rotation positions (-1: none) and (C,) float64 angles of the tables."""
    rot = np.full(C, -1, dtype=np.int32)
    angle = np.zeros(C)
    for c, t in enumerate(tables):
        rot[c], angle[c] = t.rotation, t.angle
    return rot, angle


def _ipow(x, n, bits: int):
    """x ** n for an integer array n in [0, 2^bits) by binary powering: exact-ish, no log, no NaN."""
    x = jax.lax.stop_gradient(x)
    result = jnp.ones_like(x)
    base = x
    for bit in range(bits):
        result = jnp.where((n >> bit) & 1, result * base, result)
        base = base * base
    return result


def _level(m, n_cap):
    """Integer n = floor(-log2 m) + 1 for m in (0, 2), clipped to [1, n_cap]."""
    mant, e = jnp.frexp(m)
    n = 1 - e + (mant == 0.5).astype(e.dtype)
    return jnp.clip(n, 1, n_cap)


def _eigen_coefficients(d: SurfaceData, eidx, x, order, dtype):
    """(nd, Kmax) coefficients of the eigen-coordinates Chat0 in the configuration frame x.

    Position and derivatives are ``c @ Chat0`` (Chat0 = T^-1 C0); their weights
    over the configuration points are ``c @ T^-1``. Returns (c, at_vertex).
    """
    n_cap = _n_cap(dtype)
    bits = 9 if dtype == jnp.float64 else 6  # n - 1 < 2^bits
    cfg = d.eig_cfg[eidx]
    lam = d.lam[cfg].astype(dtype)
    r = d.jordan[cfg]
    K = d.kmax
    m = jnp.maximum(x[0], x[1])
    at_vertex = m < 2.0 ** (1 - n_cap)
    m_safe = jnp.where(at_vertex, 1.0, m)
    n = _level(m_safe, n_cap)
    scale = jnp.ldexp(jnp.ones((), dtype), n - 1)
    us = x[0] * scale
    vs = x[1] * scale
    hu = us >= 0.5
    hv = vs >= 0.5
    k = jnp.where(hu & ~hv, 0, jnp.where(hu & hv, 1, 2))
    tu = jnp.where(hu, 2.0 * us - 1.0, 2.0 * us)
    tv = jnp.where(hv, 2.0 * vs - 1.0, 2.0 * vs)
    b = patch_weights(tu, tv, order).astype(dtype)  # (nd, 16)
    y = d.g_times(cfg, k, b, dtype)  # (nd, K)
    idx = jnp.arange(K)
    nm1 = n - 1
    p = _ipow(lam, nm1, bits)
    # Jordan block at (r, r+1): Chat_(r+1) gains y_r (n-1) lambda_r^(n-2)
    rr = jnp.maximum(r, 0)
    jt = jnp.where((r >= 0) & (nm1 >= 1),
                   nm1.astype(dtype) * _ipow(lam[rr], jnp.maximum(nm1 - 1, 0), bits), 0.0)
    c = y * p[None, :] + ((idx == r + 1) & (r >= 0))[None, :] * (y[:, rr] * jt)[:, None]
    # rotation block at (q, q+1) (a complex pair rho e^(+-i angle)):
    # [y J^m]_q = rho^m (y_q cos m angle - y_(q+1) sin m angle), _(q+1): (y_q sin + y_(q+1) cos)
    q = d.rot[cfg]
    qq = jnp.maximum(q, 0)
    turn = nm1.astype(dtype) * d.angle[cfg].astype(dtype)
    cs, sn = jnp.cos(turn), jnp.sin(turn)
    yq, yq1, pq = y[:, qq], y[:, qq + 1], p[qq]
    c = jnp.where(((idx == qq) & (q >= 0))[None, :], (pq * (yq * cs - yq1 * sn))[:, None], c)
    c = jnp.where(((idx == qq + 1) & (q >= 0))[None, :], (pq * (yq * sn + yq1 * cs))[:, None], c)
    nd = num_derivatives(order)
    row = jnp.arange(nd)[:, None]
    # lambda = 1 term: exactly 1 in the position, exactly 0 in every derivative
    c = jnp.where(idx[None, :] == 0, jnp.where(row == 0, 1.0, 0.0), c)
    # each derivative in u or v multiplies by 2^n = 2 * 2^(n-1) (exact)
    powers = jnp.array([0, 1, 1, 2, 2, 2][:nd])[:, None]
    c = c * jnp.where(powers == 0, 1.0, jnp.where(powers == 1, 2.0 * scale, 4.0 * scale * scale))
    c = jnp.where(at_vertex, jnp.where((row == 0) & (idx[None, :] == 0), 1.0, 0.0), c)
    return c, at_vertex


def locate(d: SurfaceData, face, u, v, dtype):
    """Leaf of a query and its frame: (kind, leaf index in its class, A, x)."""
    g = d.grid
    i = jnp.clip(jnp.floor(u * g).astype(jnp.int32), 0, g - 1)
    j = jnp.clip(jnp.floor(v * g).astype(jnp.int32), 0, g - 1)
    leaf = d.lookup[face, i, j]
    us, vs = jax.lax.stop_gradient(u), jax.lax.stop_gradient(v)

    def down(c):  # below the top grid: the quadtree (PatchPlan.locate)
        gg, leaf = c
        gg = 2 * gg
        a = jnp.clip(jnp.floor(us * gg).astype(jnp.int32), 0, gg - 1) & 1
        b = jnp.clip(jnp.floor(vs * gg).astype(jnp.int32), 0, gg - 1) & 1
        return gg, jnp.where(leaf < 0, d.lookup_tree[jnp.maximum(-1 - leaf, 0), a, b], leaf)

    _, leaf = jax.lax.while_loop(lambda c: jnp.any(c[1] < 0), down, (jnp.int32(g), leaf))
    A = d.leaf_A[leaf].astype(dtype)
    x = A @ jnp.stack([u, v]).astype(dtype) + d.leaf_b[leaf].astype(dtype)
    return d.leaf_kind[leaf], d.leaf_index[leaf], A, x


def _orientation(A):
    return jnp.sign(A[0, 0] * A[1, 1] - A[0, 1] * A[1, 0])


def eigen_coordinates(d: SurfaceData, P):
    """(E, Kmax, 3) Chat0 = T^-1 C0 of every eigen patch.

    Computed from C0 - C0[0] (exact in exact arithmetic, since T^-1 1 = e_0) so
    that the derivative coordinates do not lose digits to the cage's offset
    from the origin.
    """
    C0 = P[d.eig_idx]
    ref = C0[:, :1, :]
    chat = jnp.einsum("eij,ejc->eic", d.tinv[d.eig_cfg].astype(P.dtype), C0 - ref)
    return chat.at[:, 0, :].add(ref[:, 0, :])


def all_points(d: SurfaceData, X):
    """(num_points, 3): every leaf control point (cage, refined and phantom points)."""
    vals = d.m_vals.astype(X.dtype)
    return jax.ops.segment_sum(vals[:, None] * X[d.m_cols], d.m_rows, num_segments=d.num_points)


def vertex_normals(d: SurfaceData, chat):
    """(E, 3) limit normal (unnormalised) at the extraordinary vertex of every eigen patch.

    sum_ij W_ij Chat_i x Chat_j in the configuration frame, with W the leading
    pairs of the tangents' eigen-expansion (see ``limit_normal_weights``).
    """
    wc = jnp.einsum("eij,ejc->eic", d.wnormal[d.eig_cfg].astype(chat.dtype), chat)
    return jnp.sum(jnp.cross(chat, wc), axis=1)


def _diagonal_weights():
    """(3, 16) float64 bicubic weights (value, d/du, d/dv) at (1/2, 1/2) in the grid order of
    ``bspline`` (index 4 (j + 1) + (i + 1), i along u), in NumPy whatever jax_enable_x64 says:
    the cubic B-spline basis at 1/2 and its derivative."""
    b = np.array([1.0, 23.0, 23.0, 1.0]) / 48.0
    d = np.array([-1.0, -5.0, 5.0, 1.0]) / 8.0
    return np.stack([np.outer(b, b).ravel(), np.outer(b, d).ravel(), np.outer(d, b).ravel()])


def limit_normal_weights(table, tol=1e-10):
    """(K, K) antisymmetric W with limit normal at the vertex = sum_ij W_ij Chat_i x Chat_j
    (``limit_normal_pairs`` as a dense matrix)."""
    return pair_matrix(*limit_normal_pairs(table, tol), table.K)


def pair_matrix(i, j, w, n: int) -> np.ndarray:
    """(n, n) antisymmetric W = sum over the pairs of w (E_ij - E_ji) / 2 (indices in 0..n-1)."""
    W = np.zeros((n, n))
    np.add.at(W, (i, j), w)
    np.add.at(W, (j, i), -w)
    return W / 2.0


def limit_normal_pairs(table, tol=1e-10):
    """The leading pairs (i, j, w) (arrays, i != j): 2 W = sum over pairs of w (E_ij - E_ji),
    W of ``limit_normal_weights``.

    Along the diagonal (t = (1/2, 1/2) of sub-patch k = 2 at level n), the
    tangents are sum_i c_i(n) a_i Chat_i with c_i = lambda_i^(n-1), plus, for a
    Jordan block at (r, r+1), a term (n-1) lambda_r^(n-2) a_r Chat_(r+1). The
    cross product of the tangents is dominated, as n grows, by the pairs of
    terms with the largest growth (lambda_s lambda_t, polynomial degree) whose
    weight a^u_s a^v_t - a^u_t a^v_s is non-zero: W keeps exactly those.
    (Vectorised over pairs of terms: the pairs of the 64 largest terms first, then of 4
    times as many while those cannot hold the leading ones.)
    """
    b = _diagonal_weights()
    G1 = table.G[1]
    yu = b[1] @ G1
    yv = b[2] @ G1
    lam = np.asarray(table.eigenvalues)
    # the terms: (index of Chat, lambda, polynomial degree, a^u, a^v)
    idx = np.flatnonzero(lam[1:] != 0) + 1
    t_i, t_l, t_p, t_u, t_v = idx, lam[idx], np.zeros(idx.size, np.int64), yu[idx], yv[idx]
    q = table.rotation  # a complex pair: must stay below the leading pair (checked below)
    r = table.jordan
    if r >= 0 and lam[r] != 0:
        t_i = np.append(t_i, r + 1)
        t_l = np.append(t_l, lam[r])
        t_p = np.append(t_p, 1)
        t_u = np.append(t_u, yu[r] / lam[r])
        t_v = np.append(t_v, yv[r] / lam[r])
    scale = max(np.max(np.abs(yu)), np.max(np.abs(yv)))
    none = (np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0))

    def leading(terms):
        """The leading pairs (i, j, weight) among the terms ``terms``, and their growth."""
        a, c = np.triu_indices(terms.size, k=1)  # pairs a < c, in the order of the terms
        a, c = terms[a], terms[c]
        w = t_u[a] * t_v[c] - t_u[c] * t_v[a]
        keep = (t_i[a] != t_i[c]) & (np.abs(w) > tol * scale * scale)
        if not keep.any():
            return None, -np.inf
        a, c, w = a[keep], c[keep], w[keep]
        growth = t_l[a] * t_l[c]
        deg = t_p[a] + t_p[c]
        top = growth.max()
        group = growth >= top * (1 - 1e-9)
        sel = group & (deg == deg[group].max())
        return (t_i[a[sel]], t_i[c[sel]], w[sel]), top

    # high valence: the pairs of the largest terms first (64, then 4 times more), not all
    # O(K^2) pairs; a pair with a term outside the first m grows at most |lambda|max times
    # that term's |lambda|, so the first m give the full result when their leading growth is
    # clearly above that bound
    by_size = np.argsort(-np.abs(t_l), kind="stable")
    bound = np.abs(t_l).max(initial=0.0)
    m = 64
    while True:
        if m >= t_i.size:
            found, top = leading(np.arange(t_i.size))
            break
        found, top = leading(np.sort(by_size[:m]))
        if found is not None and top > (1 + 1e-6) * bound * np.abs(t_l[by_size[m]]):
            break
        m *= 4
    if found is None:
        return none
    i, j, wsel = found
    if q >= 0 and np.isin([q, q + 1], np.concatenate([i, j])).any():
        raise ValueError(f"{table.kind} valence {table.valence}: a complex eigenvalue pair "
                         f"leads the tangents, so the normal at the vertex has no limit")
    return i, j, wsel


def _safe_normalise(n):
    nn = jnp.sum(n * n, axis=-1, keepdims=True)
    ok = nn > 0
    return jnp.where(ok, n / jnp.sqrt(jnp.where(ok, nn, 1.0)), 0.0), ok[..., 0]


def evaluate_kernel(d: SurfaceData, X, face, u, v, order: int):
    """Positions and derivatives (Q, nd, 3) and unit normals (Q, 3) (zeros for order 0)."""
    dtype = X.dtype
    P = all_points(d, X)
    chat = eigen_coordinates(d, P)
    vnormal = vertex_normals(d, chat) if order >= 1 else None

    def one(f, uu, vv):
        kind, li, A, x = locate(d, f, uu, vv, dtype)
        reg_rows = d.reg_idx[jnp.where(kind == REGULAR, li, 0)]
        reg = patch_weights(x[0], x[1], order).astype(dtype) @ P[reg_rows]
        eidx = jnp.where(kind == EIGEN, li, 0)
        c, at_vertex = _eigen_coefficients(d, eidx, x, order, dtype)
        eig = c @ chat[eidx]
        is_e = kind == EIGEN
        vals = _chain(jnp.where(is_e, eig, reg), A, order)  # (nd, 3)
        if order == 0:
            return vals, jnp.zeros(3, dtype)
        n, ok = _safe_normalise(jnp.cross(vals[1], vals[2]))
        nv, _ = _safe_normalise(_orientation(A) * vnormal[eidx])
        return vals, jnp.where(is_e & at_vertex, nv, n)

    return jax.vmap(one)(face, u.astype(dtype), v.astype(dtype))
