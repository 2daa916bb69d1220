"""Exact quadrature on the limit surface: area, volume, moments, bending energies.

Every ptex face is a quadtree of leaves (``_eval.plan``). A REGULAR leaf is one
bicubic patch; it is integrated with a tensor Gauss-Legendre rule of ``order``
points per direction in its own frame x = A (u, v) + b. An EIGEN leaf (one
extraordinary vertex at x = (0, 0)) is split exactly as in Stam's method: the
leaf minus the corner square [0, 2^-n]^2 is the union over the levels
m = 1 .. n of the three sub-patches k = 1, 2, 3, each a regular bicubic patch
with control points G_k J^(m-1) Chat0 (``_eigen.tables``: G = P_k Abar T). Each
sub-patch gets the same Gauss-Legendre rule, so the integral over the leaf is
the sum of a geometric series in the eigenvalues, cut off at a STATIC depth
(a ``lax.scan``; ``jax.grad`` cannot pass a dynamic ``while_loop``) chosen
from the configurations' eigenvalues so that the dropped tail is below
round-off (see ``default_depth``).

All integrands see the derivatives in the ptex face's own (u, v) (sub-faces of
n-gons are their own ptex faces) and are integrated against du dv; geometric
quantities use the surface element |Xu x Xv| du dv. The frame changes are
powers of two, rotations and a swap, so they are exact in floating point.

Precision near the vertex: the sub-patch control points are built from
Chat0 without its lambda = 1 column (the limit point), which is added to the
positions afterwards, so derivatives at deep levels keep their relative
precision.

Accuracy: on each (sub-)patch the integrand of the volume (degree 8 per
direction), the solid moments (11 and 14), and of the area of a planar cage
(degree 5) are polynomials, integrated exactly by ``order`` >= 5, 6, 8 and 3;
the area, Willmore and thin-plate integrands of a curved surface are not, and
converge spectrally in ``order``.
"""


import functools
import math
import warnings

import jax
import jax.numpy as jnp
import numpy as np

from .._errors import IntegralError
from .._eval.bspline import patch_weights
from .._eval.eigenbasis import all_points, eigen_coordinates

DEFAULT_ORDER = 8
MAX_DEPTH = 400

#: name -> (shape of one value, derivative order needed)
QUANTITIES = {
    "area": ((), 1),
    "volume": ((), 1),
    "volume_moment": ((3,), 1),
    "volume_second_moment": ((3, 3), 1),
    "area_moment": ((3,), 1),
    "area_second_moment": ((3, 3), 1),
    "thin_plate": ((), 2),
    "willmore": ((), 2),
}
_SOLID = ("volume", "volume_moment", "volume_second_moment")


# ----------------------------------------------------------------------------------------------
# Host-side helpers: quadrature rules, depth, divergence checks
# ----------------------------------------------------------------------------------------------

def _check_order(order):
    if order is None:
        return DEFAULT_ORDER
    if isinstance(order, bool) or not isinstance(order, (int, np.integer)) or order < 1:
        raise IntegralError(f"quadrature order must be a positive integer (Gauss-Legendre points "
                            f"per direction), got {order!r}")
    return int(order)


def _check_depth(depth):
    if isinstance(depth, bool) or not isinstance(depth, (int, np.integer)) or depth < 1:
        raise IntegralError(f"ring depth must be a positive integer (levels of Stam's ring "
                            f"decomposition), got {depth!r}")
    if depth > MAX_DEPTH:
        raise IntegralError(f"ring depth {depth} exceeds {MAX_DEPTH}")
    return int(depth)


@functools.lru_cache(maxsize=None)
def gauss_legendre(order: int):
    """(order^2, 2) nodes and (order^2,) weights of the tensor Gauss-Legendre rule on [0, 1]^2.

    Node i * order + j is (t_i, t_j).
    """
    t, w = np.polynomial.legendre.leggauss(order)
    t = 0.5 * (t + 1.0)
    w = 0.5 * w
    nodes = np.stack(np.meshgrid(t, t, indexing="ij"), axis=-1).reshape(-1, 2)
    return nodes, np.outer(w, w).reshape(-1)


def _np_second_weights(u, v):
    """(3, 16) NumPy float64 weights of d2/du2, d2/dudv, d2/dv2 of a bicubic patch (grid order of
    ``_eval.bspline``); host-side, independent of JAX's precision mode."""
    def basis(t):
        s = 1.0 - t
        b = np.array([s ** 3, 3 * t ** 3 - 6 * t ** 2 + 4, -3 * t ** 3 + 3 * t ** 2 + 3 * t + 1,
                      t ** 3]) / 6.0
        d1 = np.array([-0.5 * s * s, 1.5 * t * t - 2 * t, -1.5 * t * t + t + 0.5, 0.5 * t * t])
        d2 = np.array([s, 3 * t - 2, -3 * t + 1, t])
        return b, d1, d2

    bu, bv = basis(u), basis(v)
    outer = lambda a, b: (b[:, None] * a[None, :]).reshape(16)  # noqa: E731
    return np.stack([outer(bu[2], bv[0]), outer(bu[1], bv[1]), outer(bu[0], bv[2])])


def _second_derivative_content(table) -> np.ndarray:
    """(K,) max |second derivative| of each eigenfunction over sample points of the sub-patches."""
    ts = np.linspace(0.05, 0.95, 7)
    W = np.stack([_np_second_weights(a, b) for a in ts for b in ts])  # (49, 3, 16)
    sec = np.einsum("pds,ksK->pdkK", W, table.G)
    return np.abs(sec).max(axis=(0, 1, 2))


@functools.lru_cache(maxsize=None)
def _table_rates(table):
    """Per-ring decay rates of one configuration: {quantity kind: rho}; inf where it diverges.

    first (area, volume, moments): the surface element of ring n scales as
    lambda_1^(2n), lambda_1 the largest |eigenvalue| below 1.
    thin_plate: the parametric energy of ring n scales as (4 lambda_i^2)^n over the
    eigenfunctions with non-zero second derivatives; it diverges where one of those has
    |lambda_i| >= 1/2 (interior valence >= 5, boundary valence >= 4).
    willmore: ring n spans ~ lambda_1^n by lambda_2^n (the two leading eigenvalues) and
    bends out of its tangent plane by ~ lambda_3^n, so H^2 dA ~ rho^n with
    rho = max(lambda_3^2 lambda_1 / lambda_2^3, (lambda_3 / lambda_1)^2); >= 1 (generic
    geometry diverges) at boundary valences 2 (corners) and 5; measured in the tests.
    """
    lam = np.abs(np.asarray(table.eigenvalues))
    first = float(lam[1] ** 2) if lam.size > 1 else 0.0
    sec = _second_derivative_content(table)
    scale = max(float(sec.max()), 1e-300)
    curved = sec > 1e-9 * scale
    curved[0] = False
    tp = 4.0 * lam[curved] ** 2
    thin = float(tp.max()) if tp.size else 0.0
    srt = np.sort(lam)[::-1]
    if srt.size < 4 or srt[2] == 0:
        will = first
    else:
        l1, l2, mu = srt[1], srt[2], srt[3]
        will = float(max(mu * mu * l1 / l2 ** 3, (mu / l1) ** 2))
    rates = {"first": first, "thin_plate": thin, "willmore": will}
    return {k: (math.inf if v >= 1.0 - 1e-9 else v) for k, v in rates.items()}


def _rate_key(q):
    return q if q in ("thin_plate", "willmore") else "first"


def _depth_for(rho, eps):
    if rho <= 0.0:
        return 1
    # tail after n levels ~ rho^(n+1) / (1 - rho) (times a polynomial for Jordan blocks)
    n = math.log(eps * (1.0 - rho)) / math.log(rho)
    return int(math.ceil(n) + 4)


def default_depth(surface, quantities=("area",), dtype=np.float64) -> int:
    """The static ring depth used when none is given: the dropped tail is below round-off.

    The max over the surface's eigen configurations of the level at which the geometric
    series of the requested quantities (rates from the eigenvalues, see ``_table_rates``)
    falls below the dtype's epsilon, plus a margin for Jordan blocks; at most MAX_DEPTH
    (with a warning where that leaves a tail above round-off: Willmore energy at high
    boundary valences). 1 if the surface has no extraordinary patches.
    """
    eps = float(np.finfo(np.dtype(dtype)).eps)
    depth = 1
    worst = 0.0
    for t in surface.plan.tables:
        rates = _table_rates(t)
        for q in quantities:
            rho = rates[_rate_key(q)]
            if math.isinf(rho):
                continue  # refused elsewhere
            depth = max(depth, _depth_for(rho, eps))
            worst = max(worst, rho)
    if depth > MAX_DEPTH:
        warnings.warn(f"the ring series of {', '.join(quantities)} converges slowly on this cage "
                      f"(rate {worst:.3f} per level): depth capped at {MAX_DEPTH}, truncation "
                      f"error about {worst ** MAX_DEPTH:.1e} of a face's value", stacklevel=3)
        depth = MAX_DEPTH
    return depth


def divergent_faces(surface, quantity):
    """Ptex faces on which ``quantity`` diverges: a list of (ptex face, kind, valence).

    'thin_plate': faces at interior EVs of valence >= 5 and boundary EVs of valence >= 4
    (an eigenfunction with |lambda| >= 1/2 carries curvature: ring n contributes
    ~ (4 lambda^2)^n). 'willmore': faces at boundary EVs of valence 2 (cage corners) and 5,
    where the rings bend faster than they shrink (generic geometry; a cage that is planar
    around such a corner has zero energy there). Every other quantity: [].
    """
    if quantity not in ("thin_plate", "willmore"):
        return []
    plan = surface.plan
    bad_cfg = {c for c, t in enumerate(plan.tables) if math.isinf(_table_rates(t)[quantity])}
    if not bad_cfg:
        return []
    eig_leaves = np.flatnonzero(plan.leaf_kind == 1)
    leaf_ptex = _leaf_ptex_host(plan)
    out = []
    seen = set()
    for i, leaf in enumerate(eig_leaves):
        c = int(plan.eig_cfg[i])
        if c in bad_cfg:
            kind, N, _ = plan.config_keys[c]
            p = int(leaf_ptex[leaf])
            if (p, kind, N) not in seen and not surface.hole_ptex[p]:
                seen.add((p, kind, N))
                out.append((p, kind, N))
    return out


def _leaf_ptex_host(plan):
    L = len(plan.leaves)
    out = np.zeros(L, dtype=np.int64)
    P = plan.lookup.shape[0]
    out[plan.lookup.reshape(P, -1)] = np.arange(P)[:, None]
    return out


def _is_closed(surface) -> bool:
    return len(surface.topology.boundary_loops) == 0 and not surface.has_holes


# ----------------------------------------------------------------------------------------------
# The device-side engine
# ----------------------------------------------------------------------------------------------

class _Missing:
    """Stands in for a derivative the integrand was not given: any use raises a clear error."""

    def __init__(self, name, derivatives):
        self._msg = (f"the integrand uses {name}, a second derivative, but derivatives="
                     f"{derivatives}: pass derivatives=2 to integrate()")

    def _fail(self, *a, **k):
        raise IntegralError(self._msg)

    __add__ = __radd__ = __sub__ = __rsub__ = __mul__ = __rmul__ = __truediv__ = _fail
    __rtruediv__ = __pow__ = __neg__ = __getitem__ = __array__ = __matmul__ = _fail
    __rmatmul__ = __jax_array__ = _fail

    def __getattr__(self, name):
        if name.startswith("__"):
            raise AttributeError(name)
        raise IntegralError(self._msg)


def _node_weights(order, nd, dtype):
    nodes, w = gauss_legendre(order)
    nodes = jnp.asarray(nodes, dtype)
    B = jax.vmap(lambda t: patch_weights(t[0], t[1], 2 if nd == 6 else 1 if nd == 3 else 0))(nodes)
    return B.astype(dtype), jnp.asarray(w, dtype)


def _ptex_values(vals, A, order_d):
    """vals (..., nd, Q, 3) in a frame x with x = A (u, v) + b -> values in ptex (u, v).

    The chain rule of ``_eval.eigenbasis._chain`` for a batch: d/du = A^T d/dx, H_u = A^T H_x A.
    """
    out = [vals[..., :1, :, :]]
    if order_d >= 1:
        out.append(jnp.einsum("...ca,...cqx->...aqx", A, vals[..., 1:3, :, :]))
    if order_d >= 2:
        xx, xy, yy = vals[..., 3, :, :], vals[..., 4, :, :], vals[..., 5, :, :]
        H = jnp.stack([jnp.stack([xx, xy], -3), jnp.stack([xy, yy], -3)], -4)  # (..., 2, 2, Q, 3)
        Hu = jnp.einsum("...ca,...eb,...ceqx->...abqx", A, A, H)
        out.append(jnp.stack([Hu[..., 0, 0, :, :], Hu[..., 0, 1, :, :], Hu[..., 1, 1, :, :]], -3))
    return jnp.concatenate(out, axis=-3)


def _integrand_builtin(vals, ref, names):
    """Per-point values (..., Q, ncomp) of the requested quantities; vals (..., nd, Q, 3) in ptex."""
    X = vals[..., 0, :, :]
    du = vals[..., 1, :, :]
    dv = vals[..., 2, :, :]
    N = jnp.cross(du, dv)
    nn = jnp.sum(N * N, axis=-1)
    ok = nn > 0
    W = jnp.sqrt(jnp.where(ok, nn, 1.0))
    dA = jnp.where(ok, W, 0.0)
    y = X - ref
    yN = jnp.sum(y * N, axis=-1)
    cols = []
    for name in names:
        if name == "area":
            cols.append(dA[..., None])
        elif name == "volume":
            cols.append((yN / 3.0)[..., None])
        elif name == "volume_moment":
            cols.append(y * (yN / 4.0)[..., None])
        elif name == "volume_second_moment":
            cols.append((y[..., :, None] * y[..., None, :] * (yN / 5.0)[..., None, None])
                        .reshape(y.shape[:-1] + (9,)))
        elif name == "area_moment":
            cols.append(X * dA[..., None])
        elif name == "area_second_moment":
            cols.append((X[..., :, None] * X[..., None, :] * dA[..., None, None])
                        .reshape(X.shape[:-1] + (9,)))
        elif name == "thin_plate":
            uu, uv, vv = vals[..., 3, :, :], vals[..., 4, :, :], vals[..., 5, :, :]
            cols.append((jnp.sum(uu * uu, -1) + 2.0 * jnp.sum(uv * uv, -1)
                         + jnp.sum(vv * vv, -1))[..., None])
        elif name == "willmore":
            uu, uv, vv = vals[..., 3, :, :], vals[..., 4, :, :], vals[..., 5, :, :]
            E = jnp.sum(du * du, -1)
            F = jnp.sum(du * dv, -1)
            G = jnp.sum(dv * dv, -1)
            e = jnp.sum(uu * N, -1)
            f = jnp.sum(uv * N, -1)
            g = jnp.sum(vv * N, -1)
            num = E * g - 2.0 * F * f + G * e
            W5 = jnp.where(ok, W ** 5, 1.0)
            cols.append(jnp.where(ok, num * num / (4.0 * W5), 0.0)[..., None])
        else:  # pragma: no cover
            raise AssertionError(name)
    return jnp.concatenate(cols, axis=-1)


def _integrand_custom(vals, fn, derivatives):
    from .._eval.surface import LimitEvaluation

    def one(v):  # v: (nd, 3)
        kw = dict(position=v[0], du=v[1], dv=v[2])
        n = jnp.cross(v[1], v[2])
        nn = jnp.sum(n * n)
        kw["normal"] = jnp.where(nn > 0, n / jnp.sqrt(jnp.where(nn > 0, nn, 1.0)), 0.0)
        if derivatives >= 2:
            kw.update(duu=v[3], duv=v[4], dvv=v[5])
        else:
            kw.update(duu=_Missing("duu", derivatives), duv=_Missing("duv", derivatives),
                      dvv=_Missing("dvv", derivatives))
        out = jnp.asarray(fn(LimitEvaluation(**kw)))
        return out.reshape(-1)

    nd = vals.shape[-3]
    flat = jnp.moveaxis(vals, -3, -2).reshape((-1, nd, 3))
    out = jax.vmap(one)(flat)
    return out.reshape(vals.shape[:-3] + (vals.shape[-2], -1))


def _engine(surface, X, ref, *, order, depth, nd, integrand, with_rings):
    """Per-leaf-class integrals: (reg (R, c), eig (E, c), reg ptex, eig ptex, rings (depth, c))."""
    d = surface._data
    plan = surface.plan
    dtype = X.dtype
    order_d = {1: 0, 3: 1, 6: 2}[nd]
    B, wq = _node_weights(order, nd, dtype)  # (Q, nd, 16), (Q,)
    P = all_points(d, X)
    L = d.leaf_kind.shape[0]
    G2 = d.lookup.shape[1] * d.lookup.shape[2]
    Pn = d.lookup.shape[0]
    leaf_ptex = jnp.zeros(L, jnp.int32).at[d.lookup.reshape(-1)].set(
        jnp.repeat(jnp.arange(Pn, dtype=jnp.int32), G2))
    R = plan.reg_idx.shape[0]
    E = plan.eig_idx.shape[0]
    out = {}
    if R:
        reg_leaf = jnp.nonzero(d.leaf_kind == 0, size=R)[0]
        A = d.leaf_A[reg_leaf].astype(dtype)  # (R, 2, 2)
        det = jnp.abs(A[:, 0, 0] * A[:, 1, 1] - A[:, 0, 1] * A[:, 1, 0])
        Pr = P[d.reg_idx[:R]]  # (R, 16, 3)
        vals = jnp.einsum("qds,rsc->rdqc", B, Pr)
        vals = _ptex_values(vals, A, order_d)
        f = integrand(vals)  # (R, Q, c)
        out["reg"] = jnp.einsum("rqc,q,r->rc", f, wq, 1.0 / det)
        out["reg_ptex"] = leaf_ptex[reg_leaf]
    if E:
        eig_leaf = jnp.nonzero(d.leaf_kind == 1, size=E)[0]
        A = d.leaf_A[eig_leaf].astype(dtype)  # (E, 2, 2)
        det = jnp.abs(A[:, 0, 0] * A[:, 1, 1] - A[:, 0, 1] * A[:, 1, 0])
        chat = eigen_coordinates(d, P)[:E]  # (E, K, 3)
        limit = chat[:, 0, :]
        c0 = chat.at[:, 0, :].set(0.0)
        cfg = d.eig_cfg[:E]
        lam = d.lam[cfg].astype(dtype)  # (E, K)
        r = d.jordan[cfg]
        K = d.kmax
        jmask = ((jnp.arange(K)[None, :] == r[:, None]) & (r[:, None] >= 0)).astype(dtype)
        coef = d.coef[cfg].astype(dtype)  # (E, 3, 16, K)
        dscale = jnp.asarray([0, 1, 1, 2, 2, 2][:nd])

        def body(c, n):
            Q = jnp.einsum("eksK,eKc->eksc", coef, c)
            vals = jnp.einsum("qds,eksc->ekdqc", B, Q)  # (E, 3, nd, Q, 3)
            s = jnp.ldexp(jnp.ones((), dtype), n)  # 2^n: d/dx = 2^n d/dt
            vals = vals * (s ** dscale).astype(dtype)[:, None, None]
            vals = vals.at[:, :, 0].add(limit[:, None, None, :])
            vals = _ptex_values(vals, A[:, None, :, :], order_d)
            f = integrand(vals)  # (E, 3, Q, c)
            wn = 1.0 / (s * s)
            contrib = jnp.einsum("ekqc,q,e->ec", f, wq, wn / det)
            c_next = lam[:, :, None] * c + jmask[:, :, None] * jnp.roll(c, -1, axis=1)
            return c_next, contrib

        # rematerialise each level in the backward pass: its residuals (values at every node of
        # every sub-patch) would otherwise be stored for all levels
        _, contribs = jax.lax.scan(jax.checkpoint(body), c0, jnp.arange(1, depth + 1))
        out["eig"] = jnp.sum(contribs, axis=0)
        out["eig_ptex"] = leaf_ptex[eig_leaf]
        if with_rings:
            out["rings"] = jnp.sum(contribs, axis=1)
    return out


def _reduce(parts, per_face, num_ptex, ncomp, dtype, holes=None):
    """Sum the contributions (per ptex face with ``per_face``); ``holes``: (P,) bool of the
    ptex faces that are not part of the surface, whose contributions are dropped (0)."""
    if holes is not None and np.any(holes):
        keep = jnp.asarray(~np.asarray(holes), dtype)
        parts = dict(parts)
        for k in ("reg", "eig"):
            if k in parts:
                parts[k] = parts[k] * keep[parts[k + "_ptex"]][:, None]
    if per_face:
        tot = jnp.zeros((num_ptex, ncomp), dtype)
        if "reg" in parts:
            tot = tot.at[parts["reg_ptex"]].add(parts["reg"])
        if "eig" in parts:
            tot = tot.at[parts["eig_ptex"]].add(parts["eig"])
        return tot
    tot = jnp.zeros((ncomp,), dtype)
    for k in ("reg", "eig"):
        if k in parts:
            tot = tot + jnp.sum(parts[k], axis=0)
    return tot


@functools.partial(jax.jit, static_argnames=("names", "order", "depth", "per_face", "with_rings"))
def _integrals_jit(surface, X, ref, *, names, order, depth, per_face, with_rings):
    nd = 6 if any(QUANTITIES[q][1] == 2 for q in names) else 3
    parts = _engine(surface, X, ref, order=order, depth=depth, nd=nd,
                    integrand=lambda v: _integrand_builtin(v, ref, names), with_rings=with_rings)
    sizes = [int(np.prod(QUANTITIES[q][0], dtype=int)) for q in names]
    tot = _reduce(parts, per_face, surface.num_ptex, sum(sizes), X.dtype, surface.hole_ptex)
    lead = tot.shape[:-1]
    out = {}
    i = 0
    for q, s in zip(names, sizes):
        out[q] = tot[..., i:i + s].reshape(lead + QUANTITIES[q][0])
        i += s
    # solid moments about the origin from those about the reference point
    if "volume_moment" in out or "volume_second_moment" in out:
        V = out["volume"]
        m1 = out["volume_moment"]
        bshape = (1,) * len(lead)
        rr = ref.reshape(bshape + (3,))
        if "volume_second_moment" in out:
            out["volume_second_moment"] = (out["volume_second_moment"]
                                           + m1[..., :, None] * rr[..., None, :]
                                           + rr[..., :, None] * m1[..., None, :]
                                           + V[..., None, None] * rr[..., :, None] * rr[..., None, :])
        out["volume_moment"] = m1 + V[..., None] * rr
    rings = None
    if with_rings and "rings" in parts:
        rings = parts["rings"]
    return out, rings


@functools.partial(jax.jit, static_argnames=("fn", "derivatives", "order", "depth", "per_face"))
def _integrate_jit(surface, X, *, fn, derivatives, order, depth, per_face):
    nd = 6 if derivatives >= 2 else 3
    parts = _engine(surface, X, None, order=order, depth=depth, nd=nd,
                    integrand=lambda v: _integrand_custom(v, fn, derivatives), with_rings=False)
    ncomp = parts["reg"].shape[-1] if "reg" in parts else parts["eig"].shape[-1]
    return _reduce(parts, per_face, surface.num_ptex, ncomp, X.dtype, surface.hole_ptex)


# ----------------------------------------------------------------------------------------------
# Public API
# ----------------------------------------------------------------------------------------------

def _check_names(quantities):
    if isinstance(quantities, str):
        quantities = (quantities,)
    names = tuple(quantities)
    if not names:
        raise IntegralError("no quantities requested")
    for q in names:
        if q not in QUANTITIES:
            raise IntegralError(f"unknown quantity {q!r}; choose from {', '.join(QUANTITIES)}")
    # the solid moments need the volume (for the shift to the origin) and the first moment
    need = list(dict.fromkeys(names))
    if "volume_second_moment" in need and "volume_moment" not in need:
        need.insert(0, "volume_moment")
    if ("volume_moment" in need) and "volume" not in need:
        need.insert(0, "volume")
    return tuple(names), tuple(need)


def _reference(surface, X, reference, names):
    solid = [q for q in names if q in _SOLID]
    if reference is None:
        if solid and not _is_closed(surface) and not surface.topology.boundary_loops:
            raise IntegralError(
                f"{solid[0]} of a surface with holes ({int(surface.hole_ptex.sum())} ptex faces "
                f"are holes) needs a reference point: pass reference=(x, y, z) for the signed "
                f"volume of the cone from that point over the surface (the 'cap' volume)")
        if solid and not _is_closed(surface):
            loops = surface.topology.boundary_loops
            raise IntegralError(
                f"{solid[0]} of an open cage ({len(loops)} boundary loop(s), e.g. through vertices "
                f"{np.asarray(loops[0])[:5].tolist()}) needs a reference point: pass reference="
                f"(x, y, z) for the signed volume of the cone from that point over the surface "
                f"(the 'cap' volume)")
        # closed: the result does not depend on it; the centroid of the control points
        # keeps the integrand small (no cancellation against the cage's offset)
        return jax.lax.stop_gradient(jnp.mean(X, axis=0))
    ref = jnp.asarray(reference, X.dtype)
    if ref.shape != (3,):
        raise IntegralError(f"reference must be one point of shape (3,), got {ref.shape}")
    return ref


def integrals(surface, control_points=None, quantities=("area", "volume"), *, order=None,
              depth=None, reference=None, per_face=False, return_rings=False):
    """Integrals of the exact limit surface; differentiable in the control points.

    surface: a ccjax.Surface (a pytree: pass it through your own jit as an argument).
    control_points: (V, 3) array (default the cage's vertices).
    quantities: names among
        'area'                  integral of dA
        'volume'                enclosed volume (1/3) integral of (x - r) . n dA; closed cages
                                (any r), or open ones with ``reference`` r: the signed volume
                                of the cone from r over the surface (the "cap" volume)
        'volume_moment'         (3,) integral of x dV over that solid (centroid = / volume)
        'volume_second_moment'  (3, 3) integral of x x^T dV
        'area_moment'           (3,) integral of x dA (surface centroid = / area)
        'area_second_moment'    (3, 3) integral of x x^T dA
        'thin_plate'            integral of |Xuu|^2 + 2 |Xuv|^2 + |Xvv|^2 du dv over every ptex
                                face's own (u, v) (refused where it diverges: faces at
                                interior EVs of valence >= 5, boundary EVs of valence >= 4)
        'willmore'              integral of H^2 dA, H the mean curvature (4 pi for a sphere);
                                refused at boundary EVs of valence 2 (cage corners) and 5,
                                where it diverges (see divergent_faces)
    order: Gauss-Legendre points per direction on every patch and ring sub-patch
        (default 8: exact for the volume and the solid moments).
    depth: levels of the ring decomposition at extraordinary vertices (static; default
        ``default_depth``: the dropped tail is below round-off).
    per_face: return (P, ...) arrays, one value per ptex face.
    return_rings: also return the (depth, ncomp) per-level sums over all eigen patches
        (diagnostics; None without extraordinary patches).

    Returns {name: array} (and the rings, if asked).
    """
    names, need = _check_names(quantities)
    order = _check_order(order)
    X = surface._check_control_points(control_points)
    for q, alt in (("thin_plate", "'willmore' (geometric; converges there) or "
                                  "ccjax.control_net_energy"),
                   ("willmore", "'thin_plate' (parametric; converges at corners) or "
                                "ccjax.control_net_energy")):
        if q not in need:
            continue
        bad = divergent_faces(surface, q)
        if bad:
            desc = ", ".join(f"ptex {p} ({k} valence {N})" for p, k, N in bad[:6])
            why = ("an eigenfunction with |lambda| >= 1/2 carries curvature, ring n contributes "
                   "~ (4 lambda^2)^n" if q == "thin_plate" else
                   "the rings of the ring decomposition bend faster than they shrink")
            raise IntegralError(
                f"the {q} energy is infinite on {len(bad)} ptex face(s) at extraordinary vertices "
                f"({why}): {desc}{' ...' if len(bad) > 6 else ''}; use {alt} instead")
    ref = _reference(surface, X, reference, need)
    depth = default_depth(surface, need, X.dtype) if depth is None else _check_depth(depth)
    surface._data  # the ring integrator's layout, built outside the jit
    out, rings = _integrals_jit(surface, X, ref, names=need, order=order, depth=depth,
                                per_face=bool(per_face), with_rings=bool(return_rings))
    out = {q: out[q] for q in names}
    if return_rings:
        return out, rings
    return out


def integrate(surface, integrand, control_points=None, *, derivatives=1, order=None,
              depth=None, per_face=False):
    """Integral of a user integrand over the parameter domain of every ptex face.

    integrand(e) receives one point as a ``LimitEvaluation`` (position, du, dv, normal,
    and duu, duv, dvv if ``derivatives=2``; derivatives in the ptex face's own (u, v))
    and returns a scalar or a small array; the result is the sum over ptex faces of
    the integral of it du dv. For a surface integral multiply by the surface element,
    e.g. ``lambda e: f(e.position) * jnp.linalg.norm(jnp.cross(e.du, e.dv))``. Using a
    second derivative with derivatives=1 raises IntegralError. The integrand is a
    static argument of the jitted function: pass the same function object to reuse the
    compiled code. The ring depth defaults to that of the area; an integrand that
    decays more slowly near extraordinary vertices needs a larger ``depth``.
    """
    if derivatives not in (1, 2):
        raise IntegralError(f"derivatives must be 1 or 2, got {derivatives!r}")
    if not callable(integrand):
        raise IntegralError(f"integrand must be callable, got {type(integrand).__name__}")
    order = _check_order(order)
    X = surface._check_control_points(control_points)
    depth = default_depth(surface, ("area",), X.dtype) if depth is None else _check_depth(depth)
    surface._data  # the ring integrator's layout, built outside the jit
    tot = _integrate_jit(surface, X, fn=integrand, derivatives=int(derivatives), order=order,
                         depth=depth, per_face=bool(per_face))
    return tot[..., 0] if tot.shape[-1] == 1 else tot


def quadrature_points(surface, order=None, depth=None):
    """The integrator's nodes as ptex queries: (face, u, v, weight) NumPy arrays.

    sum_i weight_i f(face_i, u_i, v_i) is the rule that ``integrals`` applies to an
    integrand f defined per ptex face against du dv (so the area is
    sum w |Xu x Xv|). Host-side; use it with ``Surface.evaluate`` or
    ``Surface.limit_stencils``. Holes are left out.
    """
    order = _check_order(order)
    depth = default_depth(surface, ("area",)) if depth is None else _check_depth(depth)
    plan = surface.plan
    nodes, w = gauss_legendre(order)
    leaf_ptex = _leaf_ptex_host(plan)
    faces, us, ws = [], [], []
    for leaf in range(len(plan.leaves)):
        if surface.hole_ptex[leaf_ptex[leaf]]:
            continue  # not part of the surface
        A = plan.leaf_A[leaf]
        b = plan.leaf_b[leaf]
        Ainv = np.linalg.inv(A)
        det = abs(np.linalg.det(A))
        if plan.leaf_kind[leaf] == 0:
            xs = [(nodes, w / det)]
        else:
            xs = []
            offs = {1: (1.0, 0.0), 2: (1.0, 1.0), 3: (0.0, 1.0)}
            for n in range(1, depth + 1):
                s = 2.0 ** -n
                for k in (1, 2, 3):
                    xs.append(((nodes + np.array(offs[k])) * s, w * s * s / det))
        for x, wx in xs:
            uv = (x - b) @ Ainv.T
            faces.append(np.full(len(x), leaf_ptex[leaf]))
            us.append(uv)
            ws.append(wx)
    uv = np.concatenate(us)
    return (np.concatenate(faces).astype(np.int32), np.clip(uv[:, 0], 0.0, 1.0),
            np.clip(uv[:, 1], 0.0, 1.0), np.concatenate(ws))


# ---- one function per quantity ----------------------------------------------------------------

def surface_area(surface, control_points=None, **kw):
    """Area of the limit surface (see ``integrals`` for the keywords)."""
    return integrals(surface, control_points, ("area",), **kw)["area"]


def enclosed_volume(surface, control_points=None, **kw):
    """Enclosed volume of a closed cage, or the signed cap volume against ``reference``."""
    return integrals(surface, control_points, ("volume",), **kw)["volume"]


def centroid(surface, control_points=None, kind="volume", **kw):
    """(3,) centroid of the enclosed solid (kind='volume') or of the surface (kind='area')."""
    if kind == "volume":
        r = integrals(surface, control_points, ("volume", "volume_moment"), **kw)
        return r["volume_moment"] / r["volume"][..., None]
    if kind == "area":
        r = integrals(surface, control_points, ("area", "area_moment"), **kw)
        return r["area_moment"] / r["area"][..., None]
    raise IntegralError(f"kind must be 'volume' or 'area', got {kind!r}")


def second_moments(surface, control_points=None, kind="volume", central=False, **kw):
    """(3, 3) integral of x x^T dV (kind='volume') or dA (kind='area'); central=True: about
    the centroid."""
    if kind not in ("volume", "area"):
        raise IntegralError(f"kind must be 'volume' or 'area', got {kind!r}")
    m0, m1, m2 = (("volume", "volume_moment", "volume_second_moment") if kind == "volume"
                  else ("area", "area_moment", "area_second_moment"))
    r = integrals(surface, control_points, (m0, m1, m2), **kw)
    if not central:
        return r[m2]
    c = r[m1] / r[m0][..., None]
    return r[m2] - r[m0][..., None, None] * c[..., :, None] * c[..., None, :]


def thin_plate_energy(surface, control_points=None, **kw):
    """Parametric thin-plate energy (refused where it diverges; see ``integrals``)."""
    return integrals(surface, control_points, ("thin_plate",), **kw)["thin_plate"]


def willmore_energy(surface, control_points=None, **kw):
    """Willmore energy: integral of the squared mean curvature over the limit surface."""
    return integrals(surface, control_points, ("willmore",), **kw)["willmore"]


def control_net_energy(surface, control_points=None):
    """A discrete bending energy of the cage itself: sum over vertices of |umbrella Laplacian|^2.

    sum_v |mean of v's edge neighbours - X_v|^2 over the used vertices. Finite on every
    cage (an alternative to the parametric thin-plate energy where that diverges);
    differentiable, jit-able (pass the surface as an argument).
    """
    X = surface._check_control_points(control_points)
    topo = surface.topology
    e = np.asarray(topo.edges)
    V = topo.num_vertices
    deg = np.bincount(e.reshape(-1), minlength=V).astype(np.float64)
    used = deg > 0
    i = jnp.asarray(np.concatenate([e[:, 0], e[:, 1]]))
    j = jnp.asarray(np.concatenate([e[:, 1], e[:, 0]]))
    s = jax.ops.segment_sum(X[j], i, num_segments=V)
    lap = s / jnp.asarray(np.maximum(deg, 1.0), X.dtype)[:, None] - X
    return jnp.sum(jnp.where(jnp.asarray(used)[:, None], lap * lap, 0.0))
