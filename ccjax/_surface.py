"""``ccjax.Surface``: the exact limit surface of a cage, evaluated in JAX."""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import scipy.sparse

from ._cage import Cage, CageError
from ._evaluate import evaluate_jit, surface_data, weights_jit
from ._patches import PatchPlan
from ._topology import analyse


class LimitEvaluation(eqx.Module):
    """Limit-surface values at Q queries; fields not computed are None.

    position, du, dv, duu, duv, dvv, normal: (Q, 3) arrays in the dtype of
    the control points. Derivatives are with respect to the ptex face's own
    (u, v). ``normal`` is du x dv normalised (order >= 1); at an extraordinary
    vertex, where du and dv are returned as zero, it is the limit normal along
    the diagonal u = v of the face (unique at interior vertices; at boundary
    vertices of valence >= 6 the edge-only surface has no unique tangent plane).
    """

    position: jax.Array
    du: jax.Array | None = None
    dv: jax.Array | None = None
    duu: jax.Array | None = None
    duv: jax.Array | None = None
    dvv: jax.Array | None = None
    normal: jax.Array | None = None


def _pack(vals, normal, order):
    kw = dict(position=vals[:, 0])
    if order >= 1:
        kw.update(du=vals[:, 1], dv=vals[:, 2], normal=normal)
    if order >= 2:
        kw.update(duu=vals[:, 3], duv=vals[:, 4], dvv=vals[:, 5])
    return LimitEvaluation(**kw)


class LimitStencils:
    """Sparse limit stencils: weights over the cage vertices at fixed queries.

    ``position``, ``du``, ... are scipy.sparse.csr_matrix of shape (Q, V), so
    ``stencils.position @ X`` evaluates the limit positions for control
    points X (V, 3); ``apply(X)`` does all of them. Weights of the position
    sum to 1 per query, those of the derivatives to 0.
    """

    def __init__(self, mats, order):
        names = ["position", "du", "dv", "duu", "duv", "dvv"][: (1, 3, 6)[order]]
        self.order = order
        self.matrices = dict(zip(names, mats))
        for k, m in self.matrices.items():
            setattr(self, k, m)
        for k in ["du", "dv", "duu", "duv", "dvv"]:
            if k not in self.matrices:
                setattr(self, k, None)

    def apply(self, X) -> dict:
        """{name: (Q, 3) array} for control points X (V, 3) (NumPy)."""
        return {k: m @ np.asarray(X) for k, m in self.matrices.items()}


# Concrete (not traced) batches at least this large go through ccjax._fastpath: every query
# as one bicubic evaluation against per-(patch, level, sub-patch) grids built once per call,
# the few queries within 2^-12 of an extraordinary vertex through the exact kernel. Same
# numbers to round-off; traced calls (jit, grad, vmap) always use the exact kernel.
FAST_PATH_MIN_QUERIES = 16384


def _is_concrete(*xs):
    return not any(isinstance(x, jax.core.Tracer) for x in xs)


@jax.tree_util.register_pytree_node_class
class Surface:
    """The exact Catmull-Clark limit surface of a cage (edge-only boundary rule).

    ``Surface(cage)`` validates the cage and analyses it once on the host:
    topology, the exact patch of every ptex face (refining where needed) and
    the eigenbasis tables it uses. ``evaluate`` then runs one jitted, vmapped
    kernel; with ``control_points=X`` it is a pure function of X, u and v that
    jax.jit / grad / jacfwd / vmap go through.

    A Surface is a pytree whose leaves are its device arrays: pass it as an
    argument to your own jitted functions (``jax.jit(f)(surface, X)``) rather
    than closing over it, so the tables are not baked into the executable.
    """

    def tree_flatten(self):
        return (self._data,), (self.cage, self.topology, self.plan)

    @classmethod
    def tree_unflatten(cls, aux, children):
        obj = object.__new__(cls)
        obj.cage, obj.topology, obj.plan = aux
        (obj._data,) = children
        return obj

    def __init__(self, cage: Cage):
        if not isinstance(cage, Cage):
            raise CageError(f"Surface expects a ccjax.Cage, got {type(cage).__name__}")
        self.cage = cage
        self.topology = analyse(cage)
        self.plan = PatchPlan(cage, self.topology)
        self._data = jax.tree_util.tree_map(
            lambda a: jnp.asarray(a) if isinstance(a, np.ndarray) else a, surface_data(self.plan))

    @property
    def num_ptex(self) -> int:
        return self.topology.num_ptex

    @property
    def num_vertices(self) -> int:
        return self.topology.num_vertices

    def __repr__(self):
        return f"Surface({self.cage!r}, {self.num_ptex} ptex faces, {len(self.plan.leaves)} patches)"

    # -- checks ----------------------------------------------------------------------
    def _check_control_points(self, X):
        if X is None:
            return jnp.asarray(self.cage.vertices)
        shape = tuple(np.shape(X))
        if shape != (self.num_vertices, 3):
            raise ValueError(f"control_points must have shape ({self.num_vertices}, 3) "
                             f"(the cage's vertices), got {shape}")
        X = jnp.asarray(X)
        if not jnp.issubdtype(X.dtype, jnp.floating):
            X = X.astype(jnp.result_type(float))
        return X

    def _check_queries(self, face, u, v, strict=True):
        face = jnp.asarray(face)
        if not jnp.issubdtype(face.dtype, jnp.integer):
            if _is_concrete(face) and np.all(np.asarray(face) == np.round(np.asarray(face))):
                face = face.astype(jnp.int32)
            else:
                raise ValueError(f"face must hold integer ptex ids, got dtype {face.dtype}")
        u = jnp.asarray(u)
        v = jnp.asarray(v)
        if face.ndim != 1 or u.shape != face.shape or v.shape != face.shape:
            raise ValueError(f"face, u and v must be 1-D arrays of one length, got shapes "
                             f"{face.shape}, {u.shape}, {v.shape}")
        P = self.num_ptex
        if _is_concrete(face, u, v):
            fn, un, vn = np.asarray(face), np.asarray(u), np.asarray(v)
            bad = np.flatnonzero((fn < 0) | (fn >= P))
            if bad.size:
                raise ValueError(f"query {bad[0]}: face id {fn[bad[0]]} is out of range 0..{P - 1}"
                                 f" ({bad.size} such queries)")
            for name, a in (("u", un), ("v", vn)):
                bad = np.flatnonzero(~np.isfinite(a))
                if bad.size:
                    raise ValueError(f"query {bad[0]}: {name} = {a[bad[0]]} is not finite "
                                     f"({bad.size} such queries)")
                if strict:
                    bad = np.flatnonzero((a < 0) | (a > 1))
                    if bad.size:
                        raise ValueError(f"query {bad[0]}: {name} = {a[bad[0]]!r} is outside [0, 1] "
                                         f"({bad.size} such queries)")
        else:
            face = eqx.error_if(face, (face < 0) | (face >= P), f"face id out of range 0..{P - 1}")
            u = eqx.error_if(u, ~jnp.isfinite(u), "u is not finite")
            v = eqx.error_if(v, ~jnp.isfinite(v), "v is not finite")
            if strict:
                u = eqx.error_if(u, (u < 0) | (u > 1), "u is outside [0, 1]")
                v = eqx.error_if(v, (v < 0) | (v > 1), "v is outside [0, 1]")
        return face.astype(jnp.int32), u, v

    # -- evaluation --------------------------------------------------------------------
    def evaluate(self, face, u, v, order: int = 1, control_points=None) -> LimitEvaluation:
        """Limit positions (and derivatives for order 1, 2) at ptex (face, u, v).

        face: (Q,) int ptex ids; u, v: (Q,) in [0, 1]. Returns a
        LimitEvaluation in the dtype of the control points (the cage's, or X).
        Bad queries raise ValueError naming the first offending query (eagerly)
        or fail through equinox.error_if under jit.
        """
        if order not in (0, 1, 2):
            raise ValueError(f"order must be 0, 1 or 2, got {order!r}")
        X = self._check_control_points(control_points)
        face, u, v = self._check_queries(face, u, v, strict=True)
        if face.shape[0] >= FAST_PATH_MIN_QUERIES and _is_concrete(X, face, u, v):
            return self._fast().evaluate(face, u, v, order=order, control_points=X)
        vals, normal = evaluate_jit(self._data, X, face, u.astype(X.dtype), v.astype(X.dtype),
                                    order=order)
        return _pack(vals, normal, order)

    def _fast(self):
        """The fast evaluator for large concrete batches (ccjax._fastpath), built once."""
        fast = getattr(self, "_fast_evaluator", None)
        if fast is None:
            from ._fastpath import FastEvaluator

            fast = self._fast_evaluator = FastEvaluator(self)
        return fast

    def _evaluate_unchecked(self, face, u, v, order: int = 1, control_points=None):
        """Like evaluate, but (u, v) may lie outside [0, 1]^2 (the patch is extrapolated).

        For fitting's lifted steps; no range checks, no errors.
        """
        X = self._check_control_points(control_points)
        face = jnp.asarray(face, jnp.int32)
        vals, normal = evaluate_jit(self._data, X, face, jnp.asarray(u, X.dtype),
                                    jnp.asarray(v, X.dtype), order=order)
        return _pack(vals, normal, order)

    def project(self, points, control_points=None, **kw):
        """Closest points on the limit surface (see ``ccjax.project``)."""
        from ._checks import check_points
        from ._project import project

        check_points(points)
        return project(self, points, control_points, **kw)

    def curvature(self, face, u, v, control_points=None):
        """Principal curvatures and directions, mean and Gaussian curvature (``ccjax.curvature``)."""
        from ._curvature import curvature

        return curvature(self, face, u, v, control_points)

    def tessellate(self, rate=8, control_points=None, curvature=False):
        """The limit surface as a trimesh.Trimesh with shared vertices (``ccjax.tessellate``)."""
        from ._tessellate import tessellate

        return tessellate(self, rate, control_points, curvature=curvature)

    def scatter(self, per_face=None, count=None, seed=0, control_points=None):
        """n x n jittered samples per ptex face (``per_face``) or ``count`` area-uniform samples."""
        from ._scatter import area_samples, stratified_samples

        if (per_face is None) == (count is None):
            raise ValueError("give exactly one of per_face and count")
        if per_face is not None:
            return stratified_samples(self, per_face, seed, control_points)
        return area_samples(self, count, seed, control_points)

    def limit_stencils(self, face, u, v, order: int = 1) -> LimitStencils:
        """Sparse weights over the cage vertices at fixed queries (see LimitStencils)."""
        if order not in (0, 1, 2):
            raise ValueError(f"order must be 0, 1 or 2, got {order!r}")
        face, u, v = self._check_queries(np.asarray(face), np.asarray(u, np.float64),
                                         np.asarray(v, np.float64))
        dtype = jnp.result_type(float)
        idx, w = weights_jit(self._data, face, u.astype(dtype), v.astype(dtype), order=order,
                             dtype=dtype)
        idx = np.asarray(idx)
        w = np.asarray(w, np.float64)
        Q, nd, S = w.shape
        rows = np.repeat(np.arange(Q), S)
        mats = []
        for k in range(nd):
            local = scipy.sparse.csr_matrix((w[:, k, :].reshape(-1), (rows, idx.reshape(-1))),
                                            shape=(Q, self.plan.M.shape[0]))
            mats.append((local @ self.plan.M).tocsr())
        return LimitStencils(mats, order)
