"""The engine: control points -> grids -> kernel -> deep queries -> normals, in one graph.

``evaluate(ed, X, face, u, v, order)`` is the one internal entry: pure JAX, traceable,
differentiable in X and (u, v), vmappable; every public evaluation (``Surface.evaluate``,
projection, curvature, scatter, tessellation, baking, fitting, the sharded path) calls
it, concrete or traced.

The kernel flags the special queries: deeper than level L in an eigen leaf (within 2^-L
of an extraordinary vertex but not at it; 2^-CORNER_LEVELS at a boundary vertex of valence
2) and at the vertex. Those are compacted into a buffer of B = deep_buffer(Q) and evaluated
by the exact eigen expansion (the deep ones) or given the limit normal at the vertex;
when more than B are special, a second branch visits all of them in chunks of B (same
numbers). See ``_patch_deep``. Under ``vmap`` with a batched predicate the conditionals
become selects and every branch runs (correct, slower).
"""

import math

import jax
import jax.numpy as jnp

from . import kernel as _k
from .bspline import chain_rule as _chain, patch_weights
from .data import EngineData
from .eigenbasis import _eigen_coefficients
from .plan_rows import EIGEN


def points(ed: EngineData, X, backend: str | None = None):
    """(num_points, 3): every leaf control point (cage, refined and phantom points) = M X
    (the native sparse product on the native backend, float32 / float64)."""
    backend = ed.backend if backend is None else backend
    if backend == "native" and X.dtype in (jnp.float32, jnp.float64):
        from . import native

        return native.spmv(ed.m_indptr, ed.m_cols, ed.m_vals, X, ed.num_points)
    vals = ed.m_vals.astype(X.dtype)
    return jax.ops.segment_sum(vals[:, None] * X[ed.m_cols], ed.m_rows,
                               num_segments=ed.num_points, indices_are_sorted=True)


def points_t(ed: EngineData, Y, num_vertices: int, backend: str | None = None):
    """(num_vertices, C): M^T Y for Y (num_points, C), the transpose of ``points``."""
    backend = ed.backend if backend is None else backend
    if backend == "native" and Y.dtype in (jnp.float32, jnp.float64):
        from . import native

        return native.spmv(ed.m_indptr, ed.m_cols, ed.m_vals, Y, num_vertices, transpose=True)
    return jax.ops.segment_sum(ed.m_vals.astype(Y.dtype)[:, None] * Y[ed.m_rows], ed.m_cols,
                               num_segments=num_vertices)


def weights_products(ed: EngineData, idx, w):
    """(z -> W z, y -> W^T y) for W (Q, num_points), the per-query weights over the plan's
    points of one derivative order (``query_weights``' idx (Q, S) and w[:, k] (Q, S)): z
    (num_points, C) -> (Q, C), y (Q, C) -> (num_points, C). On the native backend both are
    the native CSR product (the transpose with thread-private accumulators); else a gather
    and XLA's segment sum, the same numbers."""
    Q, S = idx.shape
    flat = idx.reshape(-1)
    if ed.backend == "native" and w.dtype in (jnp.float32, jnp.float64) and Q * S < 2 ** 31:
        from . import native

        ptr = jnp.arange(Q + 1, dtype=jnp.int32) * S
        data = w.reshape(-1)
        return (lambda z: native.spmv(ptr, flat, data, z, Q),
                lambda y: native.spmv(ptr, flat, data, y, ed.num_points, transpose=True))
    return (lambda z: jnp.einsum("ms,msc->mc", w, z[idx]),
            lambda y: jax.ops.segment_sum((w[:, :, None] * y[:, None, :]).reshape(-1, y.shape[-1]),
                                          flat, num_segments=ed.num_points))


def _group_points(ed, P):
    """Per group: (C0 - C0[0] (B E_c, K, 3), C0[0] (B E_c, 3)), leaves in sorted order."""
    out = []
    for g in ed.groups:
        C0 = P[g.idx.reshape(-1, g.K)]
        out.append((C0 - C0[:, :1, :], C0[:, 0, :]))
    return out


def _stencil(ed, g, dtype):
    n = ed.levels * 48
    return jax.lax.slice(ed.stencil_flat, (g.sbase,), (g.sbase + g.B * n * g.K,)) \
        .reshape(g.B, n, g.K).astype(dtype)


def _eigen_coordinates(ed, g, D):
    """Chat0 - (limit point in column 0) = T^-1 D for a group's centred C0, D (B E_c, K, 3):
    the blocks U0^-1 (ring rows, shared) and [L | W1^-1] (the other rows, per configuration),
    then rows to the sorted order. Returns (B E_c, K, 3)."""
    dtype = D.dtype
    ns, m, K = g.ns, g.K - g.ns, g.K
    U = jax.lax.slice(ed.tinv_flat, (g.ubase,), (g.ubase + ns * ns,)).reshape(ns, ns)
    top = jnp.einsum("ij,ejc->eic", U.astype(dtype), D[:, :ns]).reshape(g.B, g.E, ns, 3)
    Db = D.reshape(g.B, g.E, K, 3)
    if m:
        LW = jax.lax.slice(ed.tinv_flat, (g.lbase,), (g.lbase + g.B * m * K,)).reshape(g.B, m, K)
        top = jnp.concatenate([top, jnp.einsum("bij,bejc->beic", LW.astype(dtype), Db)], axis=2)
    return top[:, :, g.order].reshape(g.B * g.E, K, 3)


#: bytes of the level-scaled eigen-coordinates (E_c L K 3 numbers per configuration) that
#: one step of ``_grids_from_coordinates`` forms: a wide group (the 498 configurations of a
#: boundary vertex of valence 1000, 0.58 GB) is visited in chunks of configurations
GRID_CHUNK_BYTES = 2 ** 26


def _grids_from_coordinates(ed, g, ch):
    """(B E_c L 3, 48) grids G_k J^(n-1) Chat0 (limit point left out) of a group without
    level stencils, from its eigen-coordinates ch (B E_c, K, 3): chunks of its
    configurations (GRID_CHUNK_BYTES), so no intermediate holds all of them."""
    dtype = ch.dtype
    K, E, L, r = g.K, g.E, ed.levels, g.jordan
    ch = ch.reshape(g.B, E, K, 3)
    pw = g.pw.astype(dtype)

    def grids(b0, n):  # configurations b0 .. b0 + n - 1 of the group: (n, E, L, 48, 3)
        G = ed.g_block(g.c0 + b0, n, K, dtype)
        c = jax.lax.dynamic_slice_in_dim(ch, b0, n)
        out = jnp.einsum("bqi,ni,beic->benqc", G, pw, c)
        if r >= 0:  # [J^(n-1) Chat0]_r gains (n-1) lambda_r^(n-2) Chat0_(r+1)
            out = out + jnp.einsum("bq,n,bec->benqc", G[:, :, r], g.pj.astype(dtype),
                                   c[:, :, r + 1])
        return out

    step = max(1, GRID_CHUNK_BYTES // (E * L * K * 3 * 8))
    full = g.B // step if g.B > step else 0
    parts = []
    if full:  # checkpointed: reverse mode keeps no chunk's G (B 48 K numbers in all)
        chunks = jax.lax.map(jax.checkpoint(lambda b0: grids(b0, step)), jnp.arange(full) * step)
        parts.append(chunks.reshape((full * step,) + chunks.shape[2:]))
    if g.B - full * step:
        parts.append(grids(full * step, g.B - full * step))
    out = parts[0] if len(parts) == 1 else jnp.concatenate(parts, axis=0)
    return out.reshape(-1, 48)


def build_grids(ed: EngineData, X, backend: str | None = None):
    """(grids (R + 3 E L, 48), limit points (max(E, 1), 3), per group (centred C0, C0[0],
    eigen-coordinates or None)) for X."""
    dtype = X.dtype
    P = points(ed, X, backend)
    parts = [P[ed.reg_idx].reshape(ed.num_regular, 48)]
    lps = []
    gp = []
    for g, (D, ref) in zip(ed.groups, _group_points(ed, P)):
        ch = None  # the eigen-coordinates where the grids are made from them (kept for reuse)
        if g.sbase >= 0:
            S = _stencil(ed, g, dtype)
            Db = D.reshape(g.B, g.E, g.K, 3)
            parts.append(jnp.einsum("bqi,beic->beqc", S, Db).reshape(-1, 48))
        else:
            ch = _eigen_coordinates(ed, g, D)
            parts.append(_grids_from_coordinates(ed, g, ch))
        lps.append(jnp.einsum("i,eic->ec", g.t0.astype(dtype), D) + ref)
        gp.append((D, ref, ch))
    lp = jnp.concatenate(lps, axis=0) if lps else jnp.zeros((1, 3), dtype)
    return jnp.concatenate(parts, axis=0), lp, gp


def _vertex_normals(ed, gp, dtype):
    """(E, 3) unnormalised limit normal at the vertex of every eigen leaf (leaf frame)."""
    out = []
    for g, (D, _, _) in zip(ed.groups, gp):
        # the normal's direction does not depend on the scale of D: divide each leaf by its
        # largest entry, so the cross products neither overflow nor underflow
        m = jax.lax.stop_gradient(jnp.max(jnp.abs(D), axis=(1, 2), keepdims=True))
        D = (D / jnp.where(m > 0, m, 1.0)).reshape(g.B, g.E, g.K, 3)
        ch = jnp.einsum("bsi,beic->besc", g.tn.astype(dtype), D)
        wc = jnp.einsum("bst,betc->besc", g.wn.astype(dtype), ch)
        out.append(jnp.sum(jnp.cross(ch, wc), axis=2).reshape(-1, 3))
    return jnp.concatenate(out, axis=0)


def _chat_flat(ed, gp, dtype):
    """Chat0 = T^-1 C0 of every eigen leaf, flat (sum E_c K_c, 3) (see chat_base)."""
    out = []
    for g, (D, ref, ch) in zip(ed.groups, gp):
        ch = _eigen_coordinates(ed, g, D.astype(dtype)) if ch is None else ch
        out.append(ch.at[:, 0, :].add(ref).reshape(-1, 3))
    return jnp.concatenate(out, axis=0)


def _unit_inf(a):
    m = jax.lax.stop_gradient(jnp.max(jnp.abs(a)))
    return a / jnp.where(m > 0, m, 1.0)


def _eigen_normal_raw(a, b, ch):
    """Unit du x dv of du = a . ch, dv = b . ch (a, b: (K,) leaf-frame derivative
    coefficients of the eigen-coordinates ch (K, 3); a[0] = b[0] = 0).

    Written as J12 (ch1 x ch2) + aL x bR + aR x bL + aR x bR, with aL, bL the parts on
    the two leading eigen-coordinates and J12 = a1 b2 - a2 b1: the pair term that cancels
    when du and dv are nearly (anti)parallel (at a boundary vertex of valence 2) is formed
    from the coefficients, never as the difference of two rounded cross products. Every
    input is scaled by its largest entry first (the direction does not depend on it).
    """
    a, b, ch = _unit_inf(a), _unit_inf(b), _unit_inf(ch)
    aL = a[1] * ch[1] + a[2] * ch[2]
    bL = b[1] * ch[1] + b[2] * ch[2]
    aR = a[3:] @ ch[3:]
    bR = b[3:] @ ch[3:]
    j12 = a[1] * b[2] - a[2] * b[1]
    m = (j12 * jnp.cross(ch[1], ch[2]) + jnp.cross(aL, bR) + jnp.cross(aR, bL)
         + jnp.cross(aR, bR))
    return _direction(_unit_inf(m))


@jax.custom_vjp
def _direction(m):
    """m / |m| (0 for m = 0), whose pullback projects the cotangent with a triple product,
    n x (ct x n) / |m|: no 1 - n_k^2 cancellation when the cotangent is nearly along n."""
    return _direction_fwd(m)[0]


def _direction_fwd(m):
    r = jnp.sqrt(jnp.sum(m * m))
    ok = r > 0
    rs = jnp.where(ok, r, 1.0)
    n = jnp.where(ok, m / rs, 0.0)
    return n, (n, rs)


def _direction_bwd(res, ct):
    n, rs = res
    return (jnp.cross(n, jnp.cross(ct, n)) / rs,)


_direction.defvjp(_direction_fwd, _direction_bwd)


@jax.custom_jvp
def _eigen_normal(a, b, ch):
    return _eigen_normal_raw(a, b, ch)


@_eigen_normal.defjvp
def _eigen_normal_jvp(primals, tangents):
    """Forward mode through the normal's Jacobian rows taken in reverse mode: near an
    extraordinary vertex du and dv's tangents are 2^n times du and dv, and their part
    along the normal, which the normalisation removes, is formed before it is removed in
    plain forward mode (an error of ~2^n eps); the pullback of a unit cotangent projects
    first, so forward and reverse mode give the same numbers."""
    n, pull = jax.vjp(_eigen_normal_raw, *primals)
    eye = jnp.eye(3, dtype=n.dtype)
    rows = jax.vmap(pull)(eye)  # each (3, ...) like a, b, ch
    dn = sum(jnp.tensordot(r, t, axes=t.ndim) if t.ndim else r * t
             for r, t in zip(rows, tangents))
    return n, dn


def _exact(ed, chat, fr, order):
    """Exact eigen-expansion values of eigen-leaf queries (any depth) with frames ``fr``
    (``kernel.frame``): (vals (B, nd, 3), normal (B, 3) for order >= 1, else None)."""
    dtype = chat.dtype
    kind, li, A, x0, x1 = fr
    K = ed.kmax
    last = chat.shape[0] - 1

    def one(li, A, x0, x1):
        c, _ = _eigen_coefficients(ed, li, jnp.stack([x0, x1]), order, dtype)
        rows = jnp.minimum(ed.chat_base[li] + jnp.arange(K), last)
        ch = chat[rows]
        vals = _chain(c @ ch, A.reshape(2, 2), order)
        if order == 0:
            return vals, None
        ch = ch * (jnp.arange(K) < ed.cfg_K[ed.eig_cfg[li]])[:, None]  # this leaf's rows
        sign = jnp.sign(A[0] * A[3] - A[1] * A[2])  # du x dv = det(A) (dx0 x dx1)
        return vals, sign * _eigen_normal(c[1], c[2], ch)

    return jax.vmap(one)(jnp.where(kind == EIGEN, li, 0), A, x0, x1)


def deep_buffer(Q: int, kmax: int = 16, share: float = 0.0) -> int:
    """Queries per chunk of the special-query pass (and of query_weights' eigen pass, with
    its share ``EngineData.eigen_share`` and its S-wide rows) for a batch of Q: Q / 4096, at least 256,
    at least twice the expected number of special ones among Q uniformly random queries
    (``share`` Q, ``EngineData.deep_share``: the valence-2 corner leaves' deep regions, 2^-3
    wide, make ~1e-3 Q where a crease isolates corners), and small enough that a chunk's
    K-wide rows (16 kmax numbers per query: ``EngineData.deep_width``) stay under 2^21
    numbers (16 MB in float64) at high valence. Random queries make ~3e-5 Q special ones on a cage whose every face
    touches an extraordinary vertex: one chunk."""
    want = max(256, Q // 4096, int(math.ceil(2.0 * share * Q)))
    return int(max(1, min(Q, want, max(16, 2 ** 21 // (16 * kmax)))))


#: queries per block of the one-chunk case's two-level compaction
BLOCK = 1024


def _compact_small(special, F: int):
    """(F,) int32 indices of the first F special queries in ascending order (fill Q), by a
    two-level compaction (which blocks of BLOCK hold one, then where in the first F such
    blocks): O(Q / BLOCK + F BLOCK) work, no pass over the Q queries but a reduction.
    Exact when at most F queries are special (they then lie in at most F blocks)."""
    Q = special.shape[0]
    nblk = -(-Q // BLOCK)
    nb = min(F, nblk)
    d = jnp.pad(special, (0, nblk * BLOCK - Q)).reshape(nblk, BLOCK)
    anyb = jnp.any(d, axis=1)
    bi = jnp.nonzero(anyb, size=nb, fill_value=nblk)[0]
    sel = jnp.where((bi < nblk)[:, None], d[jnp.minimum(bi, nblk - 1)], False)
    loc = jnp.nonzero(sel.reshape(-1), size=F, fill_value=nb * BLOCK)[0]
    ok = loc < nb * BLOCK
    idx = jnp.where(ok, bi[jnp.minimum(loc // BLOCK, nb - 1)] * BLOCK + loc % BLOCK, Q)
    return idx.astype(jnp.int32)


def _patch_deep(deep, out, exact, kmax, share=0.0):
    """Replace the entries of ``out`` (arrays with leading axis Q) where ``deep`` by
    ``exact(sel)`` (sel: (B,) query indices, B = deep_buffer(Q)).

    * at most B deep queries (the common case): compacted by ``_compact_small``, evaluated
      in one buffer of B under a conditional that returns those B rows only, and scattered
      into ``out`` outside it, in place;
    * more: a conditional on ``out`` (an identity otherwise) compacts them
      (``jnp.nonzero(size=Q)``) and visits them in chunks of B, a scan (no carry) whose body
      evaluates a chunk only when it holds deep queries, then scatters them.

    No exact work when no query is deep; reverse-mode differentiable (the scan's residuals
    are per chunk, O(Q) numbers in all, as its outputs).
    """
    Q = deep.shape[0]
    B = deep_buffer(Q, kmax, share)
    nb = -(-Q // B)
    count = jnp.sum(deep.astype(jnp.int32))

    def zeros_like(sel):
        return jax.tree_util.tree_map(lambda p: jnp.zeros(p.shape, p.dtype),
                                      jax.eval_shape(exact, sel))

    def put(out, idx, sub):
        # unique: the compacted queries, each once (the fill Q, out of range, is dropped);
        # their derivatives are then a scatter and a gather, not JAX's general scheme for
        # colliding updates (scattered ids compared back: several passes over the Q queries)
        return jax.tree_util.tree_map(
            lambda o, s: o.at[idx].set(s.reshape(idx.shape + o.shape[1:]), mode="drop",
                                       unique_indices=True), out, sub)

    def many(out):
        idx = jnp.nonzero(deep, size=nb * B, fill_value=Q)[0].astype(jnp.int32).reshape(nb, B)

        def body(carry, xs):
            c, sel = xs
            return carry, jax.lax.cond(c * B < count, exact, zeros_like, jnp.minimum(sel, Q - 1))

        # checkpointed: reverse mode keeps the scan's inputs, not its per-chunk residuals
        # (O(Q K) numbers, which the other branch of the conditional would have to fill with
        # zeros whenever few queries are deep), and re-runs it when this branch was taken
        sub = jax.checkpoint(lambda idx: jax.lax.scan(body, None, (jnp.arange(nb), idx))[1])(idx)
        return put(out, idx.reshape(-1), sub)

    out = jax.lax.cond(count > B, many, lambda out: out, out)
    small = _compact_small(deep, B)
    fits = count <= B
    sub = jax.lax.cond((count > 0) & fits, exact, zeros_like, jnp.minimum(small, Q - 1))
    return put(out, jnp.where(fits, small, Q), sub)


def _fix_special(ed, X, gp, vals, normal, flag, face, u, v, order):
    """(vals, normal) with the special queries replaced, in one compacted pass (vals an array
    (Q, nd, 3) or a tuple of its rows, as the kernel gave them): the deep ones
    (flag 1) by the exact eigen expansion; at the vertex (flag 2, order >= 1) the normal by
    the limit normal at the vertex (the kernel's values there, the limit point and zero
    derivatives, are the expansion's too)."""
    dtype = X.dtype

    # per leaf, once (not per chunk: a chunk's residuals in reverse mode are its indices)
    chat = _chat_flat(ed, gp, dtype)
    if order:
        vn = _vertex_normals(ed, gp, dtype)
        vn = vn / jnp.maximum(jnp.max(jnp.abs(vn), axis=-1, keepdims=True), jnp.finfo(dtype).tiny)

    def exact(sel):
        fr = _k.frame(ed.cell_f, ed.cell_i, face[sel], u[sel], v[sel], ed.grid)
        vals_s, normal_s = _exact(ed, chat, fr, order)
        if isinstance(vals, tuple):  # as the kernel's rows
            vals_s = tuple(vals_s[:, r] for r in range(len(vals)))
        if not order:
            return vals_s
        _, li, A, _, _ = fr
        sign = jnp.sign(A[:, 0] * A[:, 3] - A[:, 1] * A[:, 2])
        at_v = (flag[sel] == 2)[:, None]
        nv = _k.normalise(sign[:, None] * vn[jnp.where(at_v[:, 0], li, 0)])
        return vals_s, jnp.where(at_v, nv, normal_s)

    if order == 0:
        return _patch_deep(flag == 1, vals, exact, ed.deep_width, ed.deep_share), normal
    return _patch_deep(flag != 0, (vals, normal), exact, ed.deep_width, ed.deep_share)


def _kernel_fn(backend):
    if backend == "native":
        from . import native

        return native.grid_kernel
    if backend == "xla":
        return _k.grid_kernel
    raise ValueError(f"backend must be 'xla' or 'native', got {backend!r}")


def evaluate(ed: EngineData, X, face, u, v, order: int, backend: str | None = None,
             grids=None, as_rows: bool = False):
    """(vals (Q, nd, 3), normal (Q, 3)) at ptex queries for control points X (V, 3).

    vals rows: position; du, dv (order >= 1); duu, duv, dvv (order 2), in the dtype of X.
    normal: unit du x dv (zeros for order 0); at an extraordinary vertex the limit normal.
    No checks: face must be in range; (u, v) outside [0, 1]^2 extrapolate the border leaf.
    backend: the kernel ('xla' or 'native'); default the one the data was built for.
    grids: ``build_grids(ed, X)`` when the caller keeps them (fixed control points).
    as_rows: vals as a tuple of its nd rows (Q, 3), as the kernel returns them (the native
    kernel writes them apart: fields without copies).
    """
    backend = ed.backend if backend is None else backend
    dtype = X.dtype
    face = jnp.asarray(face, jnp.int32)
    u = jnp.asarray(u, dtype)
    v = jnp.asarray(v, dtype)
    grids, lp, gp = build_grids(ed, X, backend) if grids is None else grids
    vals, flag, normal = _kernel_fn(backend)(ed.cell_f, ed.cell_i, grids, lp, face, u, v,
                                             ed.leaf_deep, grid=ed.grid, levels=ed.levels,
                                             num_regular=ed.num_regular, order=order,
                                             as_rows=as_rows)
    if ed.num_eigen:
        vals, normal = _fix_special(ed, X, gp, vals, normal, flag, face, u, v, order)
    return vals, normal


evaluate_jit = jax.jit(evaluate, static_argnames=("order", "backend", "as_rows"))
build_grids_jit = jax.jit(build_grids)


#: query_weights compacts its eigen-leaf queries where they are at most this share of
#: uniformly random queries (``EngineData.eigen_share``); above it, every query takes both
#: branches (the compaction's buffer would overflow into its chunked branch)
EIGEN_COMPACT_BELOW = 0.25


def query_weights(ed: EngineData, face, u, v, order: int, dtype):
    """Per-query weights over the plan's points: (idx (Q, S) int32, w (Q, nd, S)), S = max(16, Kmax).

    vals = einsum('qks,qsc->qkc', w, points(ed, X)[idx]) equals ``evaluate``'s vals.
    Regular leaves: the bicubic weights; eigen leaves: b(t) S_(n,k) from the level
    stencils plus the limit point's weights, or b(t) G_k J^(n-1) T^-1 deeper than level L
    (through the deep-query buffer, as in ``evaluate``).
    """
    face = jnp.asarray(face, jnp.int32)
    u = jnp.asarray(u, dtype)
    v = jnp.asarray(v, dtype)
    kind, li, A, x0, x1 = _k.frame(ed.cell_f, ed.cell_i, face, u, v, ed.grid)
    K = ed.kmax
    S = max(16, K)
    L = ed.levels
    cap = _k.n_cap(dtype)
    nd = (1, 3, 6)[order]
    has_e = ed.num_eigen > 0
    flat_idx = (jnp.concatenate([g.idx.reshape(-1) for g in ed.groups]) if has_e
                else jnp.zeros(1, jnp.int32))
    col = jnp.arange(S)

    def config(li):
        cfg = ed.eig_cfg[li]
        Kc = ed.cfg_K[cfg]
        return cfg, Kc, col < Kc, jnp.minimum(col, Kc - 1)

    def times_tinv(c, cfg, Kc, valid, colc):
        """c (nd, S) weights of the sorted eigen-coordinates times T^-1 of configuration cfg
        (from its blocks, as _eigen_coordinates): (nd, S) weights over C0."""
        ns = ed.cfg_ns[cfg]
        order = jnp.where(valid, ed.order_flat[ed.cfg_obase[cfg] + colc], S)
        cb = jnp.zeros((c.shape[0], S + 1), c.dtype).at[:, order].set(c)[:, :S]  # block order
        ring = col < ns
        cr = jnp.minimum(col, ns - 1)
        U = ed.tinv_flat[ed.cfg_ubase[cfg] + cr[:, None] * ns + cr[None, :]]
        w = (cb * ring) @ jnp.where(ring[:, None] & ring[None, :], U.astype(dtype), 0.0)
        if ed.mmax:
            rows = jnp.arange(ed.mmax)
            inside = rows < Kc - ns
            LW = ed.tinv_flat[ed.cfg_lbase[cfg] + jnp.minimum(rows, Kc - ns - 1)[:, None] * Kc
                              + colc[None, :]]
            LW = jnp.where(inside[:, None] & valid[None, :], LW.astype(dtype), 0.0)
            co = cb[:, jnp.minimum(ns + rows, S - 1)] * inside
            w = w + co @ LW
        return w

    def regular(li, x0, x1):
        return (jnp.pad(ed.reg_idx[li], (0, S - 16)),
                jnp.pad(patch_weights(x0, x1, order).astype(dtype), ((0, 0), (0, S - 16))))

    is_e = kind == EIGEN
    idx, w = jax.vmap(regular)(jnp.where(is_e, 0, li), x0, x1)
    if not has_e:
        return idx, jax.vmap(lambda w, a: _chain(w, a, order))(w, A.reshape(-1, 2, 2))

    def one_eigen(el, x0, x1):
        """The level-stencil weights of a query in eigen leaf el (the limit point's weights
        where it is near the vertex or its configuration keeps no stencils: the deep pass
        below replaces those)."""
        cfg, Kc, valid, colc = config(el)
        near = ~(jnp.maximum(x0, x1) >= 2.0 ** (-L))
        n, scale, k, s, t = _k.subpatch(x0, x1, ~near, L, dtype)
        b = patch_weights(s, t, order).astype(dtype)  # (nd, 16)
        has_s = ed.cfg_sbase[cfg] >= 0  # else: every query of the leaf takes the exact path
        rows = ed.cfg_sbase[cfg] + (((n - 1) * 3 + k) * 16 + jnp.arange(16))[:, None] * Kc + colc
        St = jnp.where(valid & has_s, ed.stencil_flat[jnp.maximum(rows, 0)].astype(dtype), 0.0)
        powers = jnp.array([0, 1, 1, 2, 2, 2][:nd])
        dsc = jnp.where(powers == 0, 1.0, jnp.where(powers == 1, 2.0 * scale, 4.0 * scale * scale))
        wg = (b @ St) * dsc[:, None] * (~near).astype(dtype)  # (nd, S), over C0 - C0[0]
        ns = ed.cfg_ns[cfg]  # row 0 of T^-1: row 0 of U0^-1, zeros beyond the ring
        t0 = jnp.where(col < ns, ed.tinv_flat[ed.cfg_ubase[cfg] + jnp.minimum(col, ns - 1)]
                       .astype(dtype), 0.0)
        first = col == 0
        pos = wg[0] + t0 + first * (1.0 - jnp.sum(wg[0]) - jnp.sum(t0))
        der = wg[1:] - first[None, :] * jnp.sum(wg[1:], axis=1, keepdims=True)
        we = jnp.concatenate([pos[None], der], axis=0)
        ie = jnp.where(valid, flat_idx[jnp.minimum(ed.chat_base[el] + colc, flat_idx.shape[0] - 1)],
                       0)
        return ie, we

    def eigen(sel):
        return jax.vmap(one_eigen)(jnp.where(is_e[sel], li[sel], 0), x0[sel], x1[sel])

    if ed.eigen_share <= EIGEN_COMPACT_BELOW:
        # the eigen leaves' queries only (the corners at extraordinary vertices), compacted
        # into a buffer as the deep queries are, so a regular query gathers no stencils
        idx, w = _patch_deep(is_e, (idx, w), eigen, S, ed.eigen_share)
    else:  # most queries are in eigen leaves (a cube, triangles, n-gons): every query
        ie, we = jax.vmap(one_eigen)(jnp.where(is_e, li, 0), x0, x1)
        idx = jnp.where(is_e[:, None], ie, idx)
        w = jnp.where(is_e[:, None, None], we, w)
    m = jnp.maximum(x0, x1)
    near = ~(m >= 2.0 ** (-L))
    at_v = ~(m >= 2.0 ** (1 - cap))
    has_s = ed.cfg_sbase[ed.eig_cfg[jnp.where(is_e, li, 0)]] >= 0
    deep = is_e & (near | ~has_s) & ~at_v

    def exact(sel):  # c T^-1, c the eigen coefficients of the level-n expansion
        def one_deep(el, x0, x1):
            cfg, Kc, valid, colc = config(el)
            c, _ = _eigen_coefficients(ed, el, jnp.stack([x0, x1]), order, dtype)
            return times_tinv(jnp.pad(c, ((0, 0), (0, S - K))), cfg, Kc, valid, colc)

        return jax.vmap(one_deep)(jnp.where(kind[sel] == 1, li[sel], 0), x0[sel], x1[sel])

    # a deep query gathers S x S entries of T^-1 (not 16 K): size the chunks for that
    w = _patch_deep(deep, w, exact, max(ed.deep_width, S * S // 16), ed.deep_share)
    Am = A.reshape(-1, 2, 2)
    w = jax.vmap(lambda w, a: _chain(w, a, order))(w, Am)
    return idx, w
