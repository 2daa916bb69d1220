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


from typing import TYPE_CHECKING

import jax
import jax.numpy as jnp
import numpy as np

from .._errors import IntegralError
from .engine import _integrals_jit, _integrate_jit
from .quadrature import (QUANTITIES, _SOLID, _check_depth, _check_order, _is_closed,
                         default_depth, divergent_faces, gauss_legendre)

from collections.abc import Callable, Sequence
from numpy.typing import ArrayLike

if TYPE_CHECKING:
    from .._eval.surface import Surface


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


def integrals(surface: "Surface", control_points: ArrayLike | None = None,
              quantities: str | Sequence[str] = ("area", "volume"), *, order: int | None = None,
              depth: int | None = None, reference: ArrayLike | None = None, per_face: bool = False,
              return_rings: bool = False) -> dict:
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
    surface.eigen_layout  # the ring integrator's layout, built outside the jit
    out, rings = _integrals_jit(surface, X, ref, names=need, order=order, depth=depth,
                                per_face=bool(per_face), with_rings=bool(return_rings))
    out = {q: out[q] for q in names}
    if return_rings:
        return out, rings
    return out


def integrate(surface: "Surface", integrand: Callable, control_points: ArrayLike | None = None, *,
              derivatives: int = 1, order: int | None = None, depth: int | None = None,
              per_face: bool = False) -> jax.Array:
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
    surface.eigen_layout  # the ring integrator's layout, built outside the jit
    tot = _integrate_jit(surface, X, fn=integrand, derivatives=int(derivatives), order=order,
                         depth=depth, per_face=bool(per_face))
    return tot[..., 0] if tot.shape[-1] == 1 else tot


def quadrature_points(surface: "Surface", order: int | None = None,
                      depth: int | None = None) -> tuple[np.ndarray, ...]:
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
    leaf_ptex = plan.leaf_ptex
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

def surface_area(surface: "Surface", control_points: ArrayLike | None = None, **kw) -> jax.Array:
    """Area of the limit surface (see ``integrals`` for the keywords)."""
    return integrals(surface, control_points, ("area",), **kw)["area"]


def enclosed_volume(surface: "Surface", control_points: ArrayLike | None = None, **kw) -> jax.Array:
    """Enclosed volume of a closed cage, or the signed cap volume against ``reference``."""
    return integrals(surface, control_points, ("volume",), **kw)["volume"]


def centroid(surface: "Surface", control_points: ArrayLike | None = None, kind: str = "volume",
             **kw) -> jax.Array:
    """(3,) centroid of the enclosed solid (kind='volume') or of the surface (kind='area')."""
    if kind == "volume":
        r = integrals(surface, control_points, ("volume", "volume_moment"), **kw)
        return r["volume_moment"] / r["volume"][..., None]
    if kind == "area":
        r = integrals(surface, control_points, ("area", "area_moment"), **kw)
        return r["area_moment"] / r["area"][..., None]
    raise IntegralError(f"kind must be 'volume' or 'area', got {kind!r}")


def second_moments(surface: "Surface", control_points: ArrayLike | None = None, kind: str = "volume",
                   central: bool = False, **kw) -> jax.Array:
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


def thin_plate_energy(surface: "Surface", control_points: ArrayLike | None = None, **kw) -> jax.Array:
    """Parametric thin-plate energy (refused where it diverges; see ``integrals``)."""
    return integrals(surface, control_points, ("thin_plate",), **kw)["thin_plate"]


def willmore_energy(surface: "Surface", control_points: ArrayLike | None = None, **kw) -> jax.Array:
    """Willmore energy: integral of the squared mean curvature over the limit surface."""
    return integrals(surface, control_points, ("willmore",), **kw)["willmore"]


def control_net_energy(surface: "Surface", control_points: ArrayLike | None = None) -> jax.Array:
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
