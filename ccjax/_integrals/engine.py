"""The device-side integration engine: Gauss-Legendre nodes on every leaf and, on eigen
leaves, the geometric series over the levels as a static ``lax.scan`` (see ``api``)."""

import functools

import jax
import jax.numpy as jnp
import numpy as np

from .._errors import IntegralError
from .._eval.bspline import patch_weights
from .._eval.eigenbasis import all_points, eigen_coordinates
from .._eval.plan_rows import EIGEN, REGULAR
from .quadrature import QUANTITIES, gauss_legendre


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

    The chain rule of ``_eval.bspline.chain_rule`` for a batch: d/du = A^T d/dx, H_u = A^T H_x A.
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
    d = surface.eigen_layout
    plan = surface.plan
    dtype = X.dtype
    order_d = {1: 0, 3: 1, 6: 2}[nd]
    B, wq = _node_weights(order, nd, dtype)  # (Q, nd, 16), (Q,)
    P = all_points(d, X)
    leaf_ptex = d.leaf_ptex
    R = plan.reg_idx.shape[0]
    E = plan.eig_idx.shape[0]
    out = {}
    if R:
        reg_leaf = jnp.nonzero(d.leaf_kind == REGULAR, size=R)[0]
        A = d.leaf_A[reg_leaf].astype(dtype)  # (R, 2, 2)
        det = jnp.abs(A[:, 0, 0] * A[:, 1, 1] - A[:, 0, 1] * A[:, 1, 0])
        Pr = P[d.reg_idx[:R]]  # (R, 16, 3)
        vals = jnp.einsum("qds,rsc->rdqc", B, Pr)
        vals = _ptex_values(vals, A, order_d)
        f = integrand(vals)  # (R, Q, c)
        out["reg"] = jnp.einsum("rqc,q,r->rc", f, wq, 1.0 / det)
        out["reg_ptex"] = leaf_ptex[reg_leaf]
    if E:
        eig_leaf = jnp.nonzero(d.leaf_kind == EIGEN, size=E)[0]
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
        # a complex pair's rotation block at (q, q+1): (J c)_q = rho (cos c_q + sin c_(q+1)),
        # (J c)_(q+1) = rho (-sin c_q + cos c_(q+1))
        q = d.rot[cfg]
        qmask = (jnp.arange(K)[None, :] == q[:, None]) & (q[:, None] >= 0)
        q1mask = (jnp.arange(K)[None, :] == q[:, None] + 1) & (q[:, None] >= 0)
        rho = jnp.take_along_axis(lam, jnp.maximum(q, 0)[:, None], axis=1)[:, 0]
        rc = (rho * jnp.cos(d.angle[cfg].astype(dtype)))[:, None]
        rs = (rho * jnp.sin(d.angle[cfg].astype(dtype)))[:, None]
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
            cq = jnp.sum(jnp.where(qmask[:, :, None], c, 0.0), axis=1)  # (E, 3)
            cq1 = jnp.sum(jnp.where(q1mask[:, :, None], c, 0.0), axis=1)
            c_next = jnp.where(qmask[:, :, None], (rc * cq + rs * cq1)[:, None, :], c_next)
            c_next = jnp.where(q1mask[:, :, None], (-rs * cq + rc * cq1)[:, None, :], c_next)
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
