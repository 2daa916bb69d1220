"""Host-side quadrature settings: Gauss-Legendre rules, the quantities, the static depth of
the eigen-leaf series from the tables' eigenvalue rates, and the divergence checks (see
``api`` for the method)."""

from typing import TYPE_CHECKING

import functools
import math
import warnings

import numpy as np

from .._errors import IntegralError
from .._eval.plan_rows import EIGEN

if TYPE_CHECKING:
    from .._eval.surface import Surface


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


def divergent_faces(surface: "Surface", quantity: str) -> list:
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
    eig_leaves = np.flatnonzero(plan.leaf_kind == EIGEN)
    leaf_ptex = plan.leaf_ptex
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


def _is_closed(surface) -> bool:
    return len(surface.topology.boundary_loops) == 0 and not surface.has_holes
