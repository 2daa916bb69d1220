"""Host-side packing of a ``PatchPlan`` into the engine's device arrays.

Every query that is not within 2^-L of an extraordinary vertex is one bicubic B-spline
evaluation against a 4x4 control grid (48 numbers):

* a REGULAR leaf: its own 16 control points (rows of the plan's sparse matrix M);
* an EIGEN leaf at level n <= L, sub-patch k: the grid  G_k J^(n-1) T^-1 (C0 - C0[0]),
  with the lambda = 1 term kept out (the grid holds s - limit point, so derivatives lose
  no digits near the vertex); the limit point is added to the position separately.

The K-column matrix  S_(n,k) = G_k J^(n-1) T^-1  (16 x K per level and sub-patch) depends
on the configuration only; it is formed here once, in float64, per configuration and
without padding to the largest valence of the cage. Eigen leaves are
grouped by configuration; a group's grids are one matrix product with its leaves' C0.
Beyond a memory budget (``STENCIL_BUDGET``; the stencils of the 500 face tables of a
boundary vertex of valence 1000 would take 4.6 GB) the widest valences keep none:
their grids are G_k J^(n-1) Chat0 from the eigen-coordinates, formed in the jitted graph.

T^-1 is stored blockwise for every configuration, T^-1 = [[U0^-1, 0], [L, W1^-1]] in block
order (rows permuted to the sorted order by ``order``): U0^-1 once per valence (every face
of the valence shares it), [L | W1^-1] (m x K, m <= 7) per configuration, so storage is
O(N^2) per valence instead of O(N^2) per face (DESIGN.md section 3).

The engine numbers the configurations its own way (``_bundles``): configurations that
differ only in their numbers (the faces of one boundary valence) are consecutive and form
one group, evaluated by one batched product.
"""

import equinox as eqx
import jax
import numpy as np

from .eigenbasis import limit_normal_pairs, pair_matrix, rotation_arrays
from .plan import EIGEN, REGULAR
from .plan_rows import NODE

#: levels of precomputed eigen grids; a query deeper than this (a fraction ~4^-L of an
#: eigen leaf) is evaluated by the exact eigen expansion inside the same jitted graph.
LEVELS = 12

#: in the leaves at a boundary vertex of valence 2, du -> -dv at the vertex (a quarter of
#: the parameter plane maps onto a straight boundary), so du x dv loses ~level bits; queries
#: deeper than this level there take the exact eigen expansion, whose normal is formed from
#: the eigen-coordinates without that cancellation.
CORNER_LEVELS = 3

#: bytes of level stencils (L 48 K float64 numbers per configuration) a Surface keeps; beyond
#: it the widest valences' configurations keep none (see the module docstring): their grids are formed
#: from the eigen-coordinates, and limit stencils / fitting's weights there take the exact
#: path. 256 MB: a boundary vertex of valence 200 (100 face tables, 188 MB) keeps them all;
#: the 500 of valence 1000 (4.6 GB) keep none.
STENCIL_BUDGET = 2 ** 28


def keeps_stencils(tables, levels: int = LEVELS, budget: int | None = None) -> np.ndarray:
    """(C,) bool: which configurations keep level stencils. The configurations of one
    (kind, valence) keep them or not together (one group evaluates them alike); all of
    them whose total fits ``budget`` (default STENCIL_BUDGET), dropping the widest
    valences first; configurations with a complex pair (sharp ones, narrow) always keep
    them."""
    budget = STENCIL_BUDGET if budget is None else budget
    K = np.array([t.K for t in tables], np.int64)
    keep = np.ones(K.size, bool)
    total = int(np.sum(K)) * levels * 48 * 8
    droppable = np.array([t.rotation < 0 for t in tables], bool)
    valences = {}
    for c, t in enumerate(tables):
        if droppable[c]:
            valences.setdefault((t.kind, t.valence), []).append(c)
    for cs in sorted(valences.values(), key=lambda cs: -int(K[cs].max())):
        if total <= budget:
            break
        keep[cs] = False
        total -= int(K[cs].sum()) * levels * 48 * 8
    return keep


class ConfigGroup(eqx.Module):
    """The eigen leaves of B configurations that share U0^-1 (one valence and kind), K,
    their eigenvalues (hence ``order`` and the Jordan index), whether they keep level
    stencils, and their number of leaves E_c:
    engine configurations c0 .. c0 + B - 1, E_c leaves each, evaluated as one batched
    product (a boundary vertex of valence N has ~N / 2 configurations, one per face up to
    mirror symmetry, so this is one product instead of N / 2).

    Its level stencils (sbase >= 0) are the slice [sbase, sbase + B L 48 K) of
    ``EngineData.stencil_flat`` ((B, L 48, K): rows ((n - 1) 3 + k) 16 + p, K columns,
    applied to C0 - C0[0]); without them (sbase = -1) its grids are G_k J^(n-1) Chat0, with
    ``pw`` (L, K) the powers lambda^(n-1) (column 0, the limit point, zero) and ``pj``
    (L,) the Jordan term's (n - 1) lambda_r^(n-2). Its T^-1 blocks: U0^-1 at [ubase,
    ubase + ns^2) of ``tinv_flat``, [L | W1^-1] ((B, K - ns, K)) at lbase; ``order`` (K,)
    maps the sorted eigen-coordinates to block rows.
    """

    idx: jax.Array  # (B, E_c, K) int32 rows of the plan's points (M)
    t0: jax.Array  # (K,) row 0 of T^-1: limit point = t0 . (C0 - C0[0]) + C0[0]
    tn: jax.Array  # (B, S, K) rows of T^-1 that the limit normal at the vertex needs
    wn: jax.Array  # (B, S, S) antisymmetric weights of those rows (see limit_normal_weights)
    order: jax.Array  # (K,) int32 block row of every sorted eigen-coordinate
    pw: jax.Array  # (L, K) lambda^(n-1) (sbase = -1 only; else (1, 1))
    pj: jax.Array  # (L,) (n-1) lambda_r^(n-2) of the Jordan pair (sbase = -1 only)
    K: int = eqx.field(static=True)
    ns: int = eqx.field(static=True)
    sbase: int = eqx.field(static=True)
    ubase: int = eqx.field(static=True)
    lbase: int = eqx.field(static=True)
    c0: int = eqx.field(static=True)  # its first engine configuration
    B: int = eqx.field(static=True)  # its configurations
    E: int = eqx.field(static=True)  # leaves per configuration (E_c)
    jordan: int = eqx.field(static=True)


class EngineData(eqx.Module):
    """Device arrays of one Surface (pytree leaves) and its static shape facts."""

    m_rows: jax.Array  # (nnz,) int32   M as COO (rows sorted): points = M @ X
    m_indptr: jax.Array  # (num_points + 1,) int32: the same M as CSR (with m_cols, m_vals)
    m_cols: jax.Array  # (nnz,) int32
    m_vals: jax.Array  # (nnz,) float64
    reg_idx: jax.Array  # (R, 16) int32
    groups: tuple  # of ConfigGroup, one per group of configurations (``_bundles``)
    cell_f: jax.Array  # (P * g * g, 6): leaf frame A (4), b (2) of every lookup cell
    cell_i: jax.Array  # (P * g * g, 2) int32: kind, index in its class (eigen: sorted by config)
    stencil_flat: jax.Array  # level stencils of the configurations that keep them, flat
    tinv_flat: jax.Array  # T^-1 blocks, flat (see ConfigGroup): U0^-1 per valence, [L | W1^-1]
    order_flat: jax.Array  # the configurations' ``order`` arrays, flat
    cfg_sbase: jax.Array  # (C,) int32 offset of configuration c in stencil_flat (-1: none)
    cfg_ubase: jax.Array  # (C,) int32 offset of its U0^-1 in tinv_flat
    cfg_lbase: jax.Array  # (C,) int32 offset of its [L | W1^-1] in tinv_flat
    cfg_obase: jax.Array  # (C,) int32 offset of its order in order_flat
    cfg_ns: jax.Array  # (C,) int32 ring size ns of configuration c
    cfg_K: jax.Array  # (C,) int32 K of configuration c
    g_pa: jax.Array  # (C, 3, 16, R) G_k = g_pa[c, k] @ g_rows[c] (``g_factors``), zero-padded
    g_rows: jax.Array  # (C, R, Kmax)
    lam: jax.Array  # (C, Kmax) eigenvalues, zero-padded
    jordan: jax.Array  # (C,) r of the 2x2 Jordan block, -1 if none
    rot: jax.Array  # (C,) q of the complex-pair rotation block, -1 if none
    angle: jax.Array  # (C,) its angle
    eig_cfg: jax.Array  # (E,) engine configuration (``_bundles``) of every eigen leaf (sorted)
    chat_base: jax.Array  # (E,) int32 offset of the leaf's K rows in the flat Chat0 array
    leaf_deep: jax.Array  # (E,) per eigen leaf: queries with max(x) below this are DEEP (exact)
    num_points: int = eqx.field(static=True)
    grid: int = eqx.field(static=True)
    levels: int = eqx.field(static=True)
    num_regular: int = eqx.field(static=True)  # R (>= 1: padded)
    num_eigen: int = eqx.field(static=True)  # E (0: no eigen leaves)
    kmax: int = eqx.field(static=True)
    mmax: int = eqx.field(static=True)  # the largest K - ns (rows of [L | W1^-1])
    backend: str = eqx.field(static=True, default="xla")  # kernel: 'xla' or 'native'
    # the share of uniformly random queries that are special (deeper than their leaf's
    # leaf_deep): sizes the special-query buffer (engine.deep_buffer)
    deep_share: float = eqx.field(static=True, default=0.0)
    # the share of uniformly random queries that fall in eigen leaves: sizes the buffer of
    # query_weights' eigen pass
    eigen_share: float = eqx.field(static=True, default=0.0)

    @property
    def deep_width(self) -> int:
        """A deep query's K-wide rows in units of 16 Kmax numbers (``engine.deep_buffer``):
        it gathers g_rows[cfg], R x Kmax."""
        return self.kmax * max(16, self.g_rows.shape[1]) // 16

    def g_times(self, cfg, k, b, dtype):
        """b @ G_k of configuration cfg: (nd, 16) -> (nd, Kmax) (the deep queries)."""
        return (b @ self.g_pa[cfg, k].astype(dtype)) @ self.g_rows[cfg].astype(dtype)

    def g_block(self, c0, n, K, dtype):
        """(n, 48, K) G of configurations c0 .. c0 + n - 1 (c0 may be traced)."""
        R = self.g_pa.shape[-1]
        pa = jax.lax.dynamic_slice(self.g_pa, (c0, 0, 0, 0), (n, 3, 16, R)).reshape(n, 48, R)
        rows = jax.lax.dynamic_slice(self.g_rows, (c0, 0, 0), (n, R, K))
        return jax.numpy.einsum("bqr,brk->bqk", pa.astype(dtype), rows.astype(dtype))


def level_powers(table, L: int):
    """((L, K) lambda^(n-1) with column 0 (the limit point) zero, (L,) (n-1) lambda_r^(n-2)
    of the Jordan pair r (zeros if none)) for n = 1 .. L."""
    lam = np.asarray(table.eigenvalues, np.float64)
    n = np.arange(1, L + 1)
    pw = lam[None, :] ** (n - 1)[:, None]
    pw[:, 0] = 0.0
    r = int(table.jordan)
    pj = np.zeros(L)
    if r >= 0:
        pj[1:] = (n[1:] - 1) * lam[r] ** (n[1:] - 2)
    return pw, pj


def level_stencils(table, L: int) -> np.ndarray:
    """(L, 3, 16, K) float64: S_(n,k) = G_k J^(n-1) T^-1 with the lambda = 1 term removed."""
    K = table.K
    lam = np.asarray(table.eigenvalues, np.float64)
    r = int(table.jordan)
    Tinv = np.asarray(table.Tinv, np.float64)
    G48 = np.asarray(table.G, np.float64).reshape(48, K)
    # G_k J^(n-1): J is diagonal plus the Jordan entry (r, r+1); the lambda = 1 term (the
    # limit point, column 0) is left out: it is added apart
    pw, pj = level_powers(table, L)
    GJ = G48[None] * pw[:, None, :]
    if r >= 0:
        GJ[:, :, r + 1] += pj[:, None] * G48[None, :, r]
    q, angle = int(table.rotation), float(table.angle)
    if q >= 0:  # and the rotation block of a complex pair (EigenTable.rotation)
        for n in range(1, L + 1):
            cs, sn, p = np.cos((n - 1) * angle), np.sin((n - 1) * angle), lam[q] ** (n - 1)
            GJ[n - 1, :, q] = p * (G48[:, q] * cs - G48[:, q + 1] * sn)
            GJ[n - 1, :, q + 1] = p * (G48[:, q] * sn + G48[:, q + 1] * cs)
    # one (L 48 x K) @ (K x K) product: O(L K^2) per configuration
    return (GJ.reshape(L * 48, K) @ Tinv).reshape(L, 3, 16, K)


def g_factors(table):
    """G_k = P_k Abar T of a configuration as pa (48, R) @ rows (R, K): where P_k Abar reads
    fewer than 48 of T's rows (``EigenTable.pa_rows`` and the outer ones: ~21 at a boundary
    vertex, whatever its valence), pa is ``EigenTable.PA`` and rows those rows of T
    (``EigenTable.pa_t``); else the identity and G itself. The engine pads every configuration's rows to
    the cage's largest R (at most 48): 0.17 GB instead of 0.39 GB at a boundary vertex of
    valence 1000, no saving where an interior vertex of valence >= 20 sets R = 48."""
    if table.PA.shape[1] >= 48:
        return np.eye(48), np.asarray(table.G, np.float64).reshape(48, table.K)
    return np.asarray(table.PA, np.float64), table.pa_t()


def _normal_rows(table):
    """(rows of T^-1 the limit normal at the vertex needs, their (S, S) weights)."""
    i, j, w = limit_normal_pairs(table)
    S = np.unique(np.concatenate([i, j]))
    if S.size == 0:
        S = np.array([1 if table.K > 1 else 0])
    return table.tinv_rows(S), pair_matrix(np.searchsorted(S, i), np.searchsorted(S, j), w,
                                           S.size)


def _bundles(plan, L: int):
    """Engine configurations: the plan's, renumbered so that every bundle (configurations
    sharing U0^-1, K, the eigenvalues and their order, whether they keep level stencils
    and their number of eigen leaves; see ConfigGroup) is consecutive. Returns (tables in engine order, the
    eigen leaves' engine configurations (E,), bundles [(first, count, keeps stencils)])."""
    tables = list(plan.tables)
    eig_cfg = np.asarray(plan.eig_cfg, np.int32).reshape(-1)
    kept = keeps_stencils(tables, L)
    leaves = np.bincount(eig_cfg, minlength=len(tables))
    keys = {}
    for c, t in enumerate(tables):
        key = (id(t.U0inv), t.K, np.asarray(t.eigenvalues, np.float64).tobytes(),
               np.asarray(t.order).tobytes(), int(t.jordan), bool(kept[c]), int(leaves[c]))
        keys.setdefault(key, []).append(c)
    perm = np.array([c for cs in keys.values() for c in cs], np.int64)  # engine -> plan
    new_id = np.empty(len(tables), np.int32)
    new_id[perm] = np.arange(len(tables))
    bundles, c0 = [], 0
    for key, cs in keys.items():
        keep = key[-2]
        bundles.append((c0, len(cs), keep))
        c0 += len(cs)
    return [tables[c] for c in perm], new_id[eig_cfg], bundles


def build_engine_data(plan, levels: int = LEVELS, backend: str = "xla") -> EngineData:
    """Pack a PatchPlan (NumPy) into EngineData (NumPy leaves; jnp conversion by the caller)."""
    L = int(levels)
    Mc = plan.M.tocsr()
    Mc.sort_indices()
    if Mc.nnz >= 2 ** 31:
        raise ValueError(f"the plan's matrix has {Mc.nnz} entries, more than int32 indices hold")
    M = Mc.tocoo()
    kind = np.asarray(plan.leaf_kind)
    index = np.asarray(plan.leaf_index).copy()
    E = int(np.count_nonzero(kind == EIGEN))
    C = max(len(plan.tables), 1)
    tables, eig_cfg, bundles = _bundles(plan, L)
    order = np.argsort(eig_cfg, kind="stable")  # eigen leaves grouped by configuration
    rank = np.empty(E, np.int64)
    rank[order] = np.arange(E)
    is_e = kind == EIGEN
    index[is_e] = rank[index[is_e]]
    cfg_sorted = eig_cfg[order]
    groups = []
    chat_base = np.zeros(max(E, 1), np.int32)
    cfg_sbase = np.full(C, -1, np.int32)
    cfg_ubase = np.zeros(C, np.int32)
    cfg_lbase = np.zeros(C, np.int32)
    cfg_obase = np.zeros(C, np.int32)
    cfg_ns = np.ones(C, np.int32)
    cfg_K = np.ones(C, np.int32)
    stencils, tinvs, orders = [np.zeros(0)], [np.zeros(0)], [np.zeros(0, np.int32)]
    shared = {}  # id(U0^-1) -> its offset: one copy per valence
    base = sbase = tbase = obase = 0
    for c0, B, keep in bundles:
        cs = range(c0, c0 + B)
        t = tables[c0]
        K, ns = t.K, t.ns
        if id(t.U0inv) not in shared:
            shared[id(t.U0inv)] = tbase
            tinvs.append(np.asarray(t.U0inv, np.float64).reshape(-1))
            tbase += ns * ns
        lbase = tbase
        for c in cs:  # each configuration's blocks, consecutive within the bundle
            tc = tables[c]
            cfg_K[c], cfg_ns[c], cfg_obase[c] = K, ns, obase
            cfg_ubase[c], cfg_lbase[c] = shared[id(t.U0inv)], tbase
            tinvs.append(np.concatenate([tc.L, tc.W1inv], axis=1).reshape(-1))
            tbase += (K - ns) * K
            orders.append(np.asarray(tc.order, np.int32))
            obase += K
            if keep:
                cfg_sbase[c] = sbase
                stencils.append(level_stencils(tc, L).reshape(-1))
                sbase += L * 48 * K
        e0 = np.flatnonzero((cfg_sorted >= c0) & (cfg_sorted < c0 + B))
        if e0.size:
            normal = [_normal_rows(tables[c]) for c in cs]
            S = max(tn.shape[0] for tn, _ in normal)
            tn = np.zeros((B, S, K))
            wn = np.zeros((B, S, S))
            for b, (tb, wb) in enumerate(normal):  # zero rows and weights pad to S
                tn[b, :tb.shape[0]] = tb
                wn[b, :wb.shape[0], :wb.shape[1]] = wb
            pw, pj = (np.zeros((1, 1)), np.zeros(1)) if keep else level_powers(t, L)
            groups.append(ConfigGroup(
                idx=np.asarray(plan.eig_idx[order[e0], :K], np.int32).reshape(B, -1, K),
                t0=np.concatenate([t.U0inv[0], np.zeros(K - ns)]), tn=tn, wn=wn,
                order=np.asarray(t.order, np.int32), pw=pw,
                pj=pj, K=int(K), ns=int(ns), sbase=int(cfg_sbase[c0]), ubase=int(cfg_ubase[c0]),
                lbase=int(lbase), c0=int(c0), B=int(B), E=int(e0.size // B),
                jordan=int(t.jordan)))
            chat_base[e0] = base + K * np.arange(e0.size)
            base += K * e0.size
    # the bundles are consecutive engine configurations, so the groups follow the sorted
    # leaf order
    K = max([t.K for t in tables], default=1)
    factors = [g_factors(t) for t in tables]
    R = max([pa.shape[1] for pa, _ in factors], default=1)
    g_pa = np.zeros((C, 48, R))
    g_rows = np.zeros((C, R, K))
    lam = np.zeros((C, K))
    jordan = np.full(C, -1, np.int32)
    for c, t in enumerate(tables):
        pa, rows = factors[c]
        g_pa[c, :, :pa.shape[1]] = pa
        g_rows[c, :rows.shape[0], :t.K] = rows
        lam[c, :t.K] = t.eigenvalues
        jordan[c] = t.jordan
    rot, angle = rotation_arrays(tables, C)
    corner = np.array([t.kind == "boundary" and t.valence == 2 for t in tables] or [False])
    cfg_deep = np.where(corner, 2.0 ** -CORNER_LEVELS, 2.0 ** -L)
    leaf_deep = cfg_deep[cfg_sorted] if E else np.full(1, 2.0 ** -L)
    # the deep region of an eigen leaf is [0, leaf_deep)^2 in its frame x = A (u, v) + b:
    # ptex area leaf_deep^2 / |det A|
    deep_share = eigen_share = 0.0
    if E:
        A_e = np.asarray(plan.leaf_A)[kind == EIGEN][order]
        det = np.abs(A_e[:, 0, 0] * A_e[:, 1, 1] - A_e[:, 0, 1] * A_e[:, 1, 0])
        deep_share = float(np.sum(leaf_deep ** 2 / det) / max(int(plan.lookup.shape[0]), 1))
        eigen_share = float(np.sum(1.0 / det) / max(int(plan.lookup.shape[0]), 1))
    # cells: the top grid, then the quadtree's nodes (4 cells each); a cell split further is
    # (NODE, its first child cell)
    ncell = np.asarray(plan.lookup).size
    lookup = np.concatenate([np.asarray(plan.lookup).reshape(-1),
                             np.asarray(plan.lookup_tree).reshape(-1)]).astype(np.int64)
    split = lookup < 0
    leaf = np.where(split, 0, lookup)
    cell_f = np.concatenate([np.asarray(plan.leaf_A).reshape(-1, 4), np.asarray(plan.leaf_b)],
                            axis=1)[leaf]
    cell_f[split] = 0.0
    cell_i = np.stack([kind, index], axis=1).astype(np.int32)[leaf]
    cell_i[split] = np.stack([np.full(split.sum(), NODE), ncell + 4 * (-1 - lookup[split])], axis=1)
    reg_idx = plan.reg_idx if plan.reg_idx.size else np.zeros((1, 16), np.int32)
    assert not (kind == REGULAR).any() or plan.reg_idx.shape[0] == np.count_nonzero(kind == REGULAR)
    return EngineData(
        m_rows=np.asarray(M.row, np.int32), m_indptr=np.asarray(Mc.indptr, np.int32),
        m_cols=np.asarray(M.col, np.int32),
        m_vals=np.asarray(M.data, np.float64), reg_idx=np.asarray(reg_idx, np.int32),
        groups=tuple(groups), stencil_flat=np.concatenate(stencils + [np.zeros(1)]),
        tinv_flat=np.concatenate(tinvs), order_flat=np.concatenate(orders).astype(np.int32),
        cfg_sbase=cfg_sbase, cfg_ubase=cfg_ubase, cfg_lbase=cfg_lbase, cfg_obase=cfg_obase,
        cfg_ns=cfg_ns, cfg_K=cfg_K,
        cell_f=cell_f.astype(np.float64), cell_i=cell_i, g_pa=g_pa.reshape(C, 3, 16, R),
        g_rows=g_rows, lam=lam,
        jordan=jordan, rot=rot, angle=angle, eig_cfg=(cfg_sorted if E else np.zeros(1, np.int32)).astype(np.int32),
        chat_base=chat_base, leaf_deep=leaf_deep, num_points=int(plan.M.shape[0]), grid=int(plan.lookup.shape[1]),
        levels=L, num_regular=int(reg_idx.shape[0]), num_eigen=E, kmax=int(K),
        mmax=max([t.K - t.ns for t in tables], default=1), backend=backend,
        deep_share=round(deep_share, 6), eigen_share=round(eigen_share, 6))
