"""Curvature of the exact limit surface from its fundamental forms.

With the ptex derivatives P_u, P_v, P_uu, P_uv, P_vv and the unit normal
n = (P_u x P_v) / |P_u x P_v|:

    first form   I  = [[E, F], [F, G]],  E = P_u.P_u, F = P_u.P_v, G = P_v.P_v
    second form  II = [[L, M], [M, N]],  L = n.P_uu, M = n.P_uv, N = n.P_vv
    shape operator S = I^-1 II;  K = det S = (L N - M^2) / (E G - F^2),
    H = tr S / 2 = (E N - 2 F M + G L) / (2 (E G - F^2)),
    k1 = H + sqrt(H^2 - K) >= k2 = H - sqrt(H^2 - K).

Sign convention: the normal curvature n.P_ww / |P_w|^2 is positive where the
surface bends towards n. For z = a x^2 + b y^2 seen from above (normal +z) the
principal curvatures at the apex are 2a and 2b; a sphere with outward normals has
k1 = k2 = -1/r, H = -1/r, K = 1/r^2. Principal directions d1 (for k1) and
d2 = n x d1 are unit 3-vectors in the tangent plane; at an umbilic
(|k1 - k2| <= 1e-10 (|k1| + |k2|)) d1 is P_u normalised. All values are exact to
round-off (the derivatives are); derivatives are rescaled by max(|P_u|, |P_v|)
first (S is invariant), so points very close to an extraordinary vertex, where
the derivatives become tiny or huge, neither underflow nor overflow.

**At an extraordinary vertex.** There the evaluator returns P_u = P_v = 0 (the
parametric derivatives are 0 or unbounded depending on the valence) and the
Catmull-Clark surface has, in general, no finite curvature: it tends to 0 or to
infinity along different directions (the subdominant and sub-subdominant
eigenvalues decide). So a query within ``EV_SNAP`` (2^-400 in float64, 2^-50 in
float32) of an extraordinary corner of its ptex face is evaluated instead at the
point ``EV_OFFSET`` = 2^-16 away along that face's diagonal, towards the face
centre, and flagged in ``at_vertex``: a finite, NaN-free value that depends on the
ptex face used around the vertex. Everywhere else (arbitrarily close to the vertex
included) the curvature is the true one, finite wherever P_u x P_v != 0.
"""

from typing import TYPE_CHECKING

import equinox as eqx
import jax
import jax.numpy as jnp
from numpy.typing import ArrayLike

from .._eval import evaluate as evaluate_kernel
from .._eval.batch import chunked
from .._mesh.topology import ev_corners

if TYPE_CHECKING:
    from .._eval.surface import Surface


EV_OFFSET = 2.0 ** -16


def _ev_snap(dtype):
    """Closer than this to an extraordinary vertex (in ptex units) a curvature query is
    moved EV_OFFSET along the diagonal. Not the evaluator's at-the-vertex threshold
    (``_eval.kernel.n_cap``: 2^-499 in float64), which is where derivatives are returned
    as zero: the curvature itself grows like a power of 1 / distance and overflows first
    (measured at an interior vertex of valence 3: 1e130 at 2^-380, inf from 2^-460 on)."""
    return 2.0 ** -400 if jnp.dtype(dtype) == jnp.float64 else 2.0 ** -50


class Curvature(eqx.Module):
    """Curvature at Q points (arrays of the control points' dtype).

    k1 >= k2 (Q,) principal curvatures, mean = (k1 + k2) / 2, gaussian = k1 k2 (Q,);
    d1, d2 (Q, 3) principal directions (unit, d2 = normal x d1); normal (Q, 3);
    at_vertex (Q,) bool: the query sat on an extraordinary vertex and was moved
    2^-16 along the face diagonal (see the module docstring).
    """

    k1: jax.Array
    k2: jax.Array
    mean: jax.Array
    gaussian: jax.Array
    d1: jax.Array
    d2: jax.Array
    normal: jax.Array
    at_vertex: jax.Array


def _dot(a, b):
    return jnp.sum(a * b, axis=-1)


def _length(a):
    """|a| along the last axis without overflow or underflow (scaled by the largest entry)."""
    m = jnp.max(jnp.abs(a), axis=-1)
    ms = jnp.where(m > 0, m, 1.0)
    return m * jnp.sqrt(jnp.sum((a / ms[..., None]) ** 2, axis=-1))


def curvature_from_derivatives(du, dv, duu, duv, dvv, normal=None):
    """(k1, k2, H, K, d1, d2, n) from ptex derivatives (..., 3) (pure jnp; jit / grad safe)."""
    # scale-free: divide by the largest tangent entry (no squares before the division)
    s = jnp.maximum(jnp.max(jnp.abs(du), axis=-1), jnp.max(jnp.abs(dv), axis=-1))
    ok = s > 0
    s = jnp.where(ok, s, 1.0)[..., None]
    du, dv = du / s, dv / s
    duu, duv, dvv = duu / s ** 2, duv / s ** 2, dvv / s ** 2
    c = jnp.cross(du, dv)
    cn = jnp.linalg.norm(c, axis=-1, keepdims=True)
    good = ok & (cn[..., 0] > 0)
    n = jnp.where(good[..., None], c / jnp.where(cn > 0, cn, 1.0), 0.0)
    if normal is not None:
        n = jnp.where(good[..., None], n, normal)
    E, F, G = _dot(du, du), _dot(du, dv), _dot(dv, dv)
    L, M, N = _dot(n, duu), _dot(n, duv), _dot(n, dvv)
    det = E * G - F * F
    det = jnp.where(good, det, 1.0)
    K = jnp.where(good, (L * N - M * M) / det, 0.0)
    H = jnp.where(good, (E * N - 2 * F * M + G * L) / (2 * det), 0.0)
    disc2 = H * H - K
    disc = jnp.sqrt(jnp.where(disc2 > 0, disc2, 0.0))
    k1, k2 = H + disc, H - disc
    # eigenvector of (II - k1 I): two candidate null vectors, take the longer one in 3D
    wa = jnp.stack([M - k1 * F, -(L - k1 * E)], -1)
    wb = jnp.stack([N - k1 * G, -(M - k1 * F)], -1)
    va = wa[..., :1] * du + wa[..., 1:] * dv
    vb = wb[..., :1] * du + wb[..., 1:] * dv
    la, lb = _length(va), _length(vb)
    vec = jnp.where((la >= lb)[..., None], va, vb)
    lv = jnp.maximum(la, lb)
    umbilic = (k1 - k2) <= 1e-10 * (jnp.abs(k1) + jnp.abs(k2)) + jnp.finfo(du.dtype).tiny
    lu = jnp.linalg.norm(du, axis=-1)
    fallback = du / jnp.where(lu > 0, lu, 1.0)[..., None]
    use_vec = ~umbilic & (lv > 0)
    d1 = jnp.where(use_vec[..., None], vec / jnp.where(lv > 0, lv, 1.0)[..., None], fallback)
    d1 = d1 - _dot(d1, n)[..., None] * n
    l1 = jnp.linalg.norm(d1, axis=-1, keepdims=True)
    d1 = jnp.where(l1 > 0, d1 / jnp.where(l1 > 0, l1, 1.0), d1)
    d2 = jnp.cross(n, d1)
    return k1, k2, H, K, d1, d2, n


def _curvature_kernel(d, X, evc, face, u, v):
    dtype = X.dtype
    snap = _ev_snap(dtype)
    corner_u = jnp.asarray([0.0, 1.0, 1.0, 0.0], dtype)
    corner_v = jnp.asarray([0.0, 0.0, 1.0, 1.0], dtype)
    dist = jnp.maximum(jnp.abs(u[:, None] - corner_u), jnp.abs(v[:, None] - corner_v))  # (Q, 4)
    hit = evc[face] & (dist < snap)
    at_vertex = jnp.any(hit, axis=-1)
    k = jnp.argmax(hit, axis=-1)
    off = jnp.asarray(EV_OFFSET, dtype)
    u2 = jnp.where(at_vertex, corner_u[k] + jnp.where(corner_u[k] > 0, -off, off), u)
    v2 = jnp.where(at_vertex, corner_v[k] + jnp.where(corner_v[k] > 0, -off, off), v)
    vals, normal = evaluate_kernel(d, X, face, u2, v2, order=2)
    k1, k2, H, K, d1, d2, n = curvature_from_derivatives(vals[:, 1], vals[:, 2], vals[:, 3],
                                                         vals[:, 4], vals[:, 5], normal)
    return Curvature(k1=k1, k2=k2, mean=H, gaussian=K, d1=d1, d2=d2, normal=n,
                     at_vertex=at_vertex)


curvature_jit = jax.jit(_curvature_kernel)


def ev_corner_table(surface):
    """(P, 4) bool table of extraordinary ptex corners (host NumPy)."""
    return ev_corners(surface.plan.topo)  # the plan's: crease EVs of a cut cage included


def curvature(surface: "Surface", face: ArrayLike, u: ArrayLike, v: ArrayLike,
              control_points: ArrayLike | None = None) -> Curvature:
    """Principal curvatures and directions, mean and Gaussian curvature at ptex queries.

    face (Q,) ptex ids, u, v (Q,) in [0, 1] (checked like ``Surface.evaluate``).
    Works under jax.jit / grad when the surface is passed as an argument (traced
    queries); concrete queries run in padded chunks (few compilations) and come back
    as NumPy arrays. See the module docstring for the conventions and the behaviour at
    extraordinary vertices.
    """
    X = surface._check_control_points(control_points)
    face, u, v = surface._check_queries(face, u, v)
    evc = jnp.asarray(ev_corner_table(surface))
    traced = any(isinstance(a, jax.core.Tracer) for a in (face, u, v, X))
    if traced:
        return curvature_jit(surface._engine, X, evc, face, jnp.asarray(u, X.dtype),
                             jnp.asarray(v, X.dtype))
    dt = X.dtype
    return chunked(lambda f, uu, vv: curvature_jit(surface._engine, X, evc, f, jnp.asarray(uu, dt),
                                                   jnp.asarray(vv, dt)), face, u, v)
