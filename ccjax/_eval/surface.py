"""``ccjax.Surface``: the exact limit surface of a cage, evaluated in JAX."""


from typing import TYPE_CHECKING

import functools
import hashlib
import warnings

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import scipy.sparse

from .._mesh.cage import Cage, CageError
from .._mesh.checks import check_queries, queries_plainly_valid
from .._mesh.topology import analyse
from . import build_engine_data
from . import engine as _engine
from . import batch
from .eigenbasis import surface_data
from .plan import PatchPlan

from numpy.typing import ArrayLike

if TYPE_CHECKING:
    import trimesh

    from .._apps.curvature import Curvature  # the deprecated forwarders' results
    from .._apps.project import Projection
    from .._apps.scatter import Samples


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


def _pack(rows, normal, order):
    kw = dict(position=rows[0])
    if order >= 1:
        kw.update(du=rows[1], dv=rows[2], normal=normal)
    if order >= 2:
        kw.update(duu=rows[3], duv=rows[4], dvv=rows[5])
    return LimitEvaluation(**kw)


_FIELDS = ("position", "du", "dv", "duu", "duv", "dvv")


class LimitStencils:
    """Limit stencils: the limit surface at fixed queries as a linear map of the cage vertices.

    ``apply(X)`` evaluates the stored queries for control points X (V, 3) through the
    engine (the same decomposition as ``Surface.evaluate``: setup costs nothing but the
    checks, and each new X one grid build plus one kernel call). The weights themselves,
    ``position``, ``du``, ... as scipy.sparse.csr_matrix of shape (Q, V) (so
    ``stencils.position @ X`` is the limit position), are formed on first access, in
    chunks; the weights of the position sum to 1 per query, those of the derivatives to 0.
    """

    def __init__(self, surface: "Surface", face: ArrayLike, u: ArrayLike, v: ArrayLike,
                 order: int) -> None:
        self.surface = surface
        self.order = order
        self.face, self.u, self.v = face, u, v
        self.names = _FIELDS[: (1, 3, 6)[order]]
        self._mats = None

    @property
    def num_queries(self) -> int:
        return int(self.face.shape[0])

    def apply(self, X: ArrayLike) -> dict:
        """{name: (Q, 3) NumPy array} for control points X (V, 3)."""
        s = self.surface
        X = s._check_control_points(X)
        e = s._evaluate(X, self.face, self.u, self.v, self.order)
        return {k: np.asarray(getattr(e, k)) for k in self.names}

    @property
    def matrices(self) -> dict:
        """{name: csr_matrix (Q, V)} (built on first access)."""
        if self._mats is None:
            s = self.surface
            dtype = jnp.result_type(float)
            M = s.plan.M
            parts = {k: [] for k in self.names}
            Q = self.num_queries
            for a, b, B in (batch.pieces(Q) if Q else []):
                n = b - a
                f, uu, vv = (jnp.pad(x[a:b], (0, B - n), constant_values=c)
                             for x, c in ((self.face, 0), (self.u, 0.5), (self.v, 0.5)))
                idx, w = _weights_jit(s._engine, f, uu.astype(dtype), vv.astype(dtype),
                                      order=self.order, dtype=dtype)
                idx = np.asarray(idx[:n])
                w = np.asarray(w[:n], np.float64)
                rows = np.repeat(np.arange(n), idx.shape[1])
                for k, name in enumerate(self.names):
                    local = scipy.sparse.csr_matrix((w[:, k, :].reshape(-1), (rows, idx.reshape(-1))),
                                                    shape=(n, M.shape[0]))
                    parts[name].append((local @ M).tocsr())
            self._mats = {k: scipy.sparse.vstack(v).tocsr() if v else
                          scipy.sparse.csr_matrix((0, M.shape[1])) for k, v in parts.items()}
        return self._mats

    def __getattr__(self, name):
        if name in _FIELDS:
            if name not in self.names:
                return None
            return self.matrices[name]
        raise AttributeError(name)


def _deprecated(method, replacement):
    warnings.warn(f"Surface.{method} is deprecated and will be removed in the next release; "
                  f"call {replacement} instead", DeprecationWarning, stacklevel=3)


def _is_concrete(*xs):
    return not any(isinstance(x, jax.core.Tracer) for x in xs)


def _device(tree):
    return jax.tree_util.tree_map(lambda a: jnp.asarray(a) if isinstance(a, np.ndarray) else a, tree)


class _Static:
    """The static (aux) part of a Surface: compares and hashes by a digest of the topology
    (and the backend), so that jit reuses one executable for every Surface of one topology.
    The host objects it carries (cage, topology, plan) are for host-side code only: inside a
    jitted function they may belong to another Surface of the same topology."""

    def __init__(self, digest, backend, cage, topology, plan, holes):
        self.key = (digest, backend)
        self.backend = backend
        self.cage, self.topology, self.plan = cage, topology, plan
        self.holes = holes  # (P,) cage face of every ptex face that is a hole, else -1

    def __eq__(self, other):
        return isinstance(other, _Static) and self.key == other.key

    def __hash__(self):
        return hash(self.key)


def topology_digest(cage: Cage) -> str:
    """sha256 of the cage's connectivity (vertex count, face offsets, face vertices), of
    its tags (they change the plan -- cut edges, pinned corners -- and, with the
    connectivity, decide the holes) and of its UVs (``evaluate_uv`` reads them on the host),
    so that jit never reuses a trace across them."""
    h = hashlib.sha256()
    h.update(np.int64(cage.num_vertices).tobytes())
    h.update(np.ascontiguousarray(cage.face_offsets, np.int64).tobytes())
    h.update(np.ascontiguousarray(cage.face_vertices, np.int64).tobytes())
    t = cage.tags
    if not t.empty:
        h.update(f"tags {t.boundary} {t.crease_method}".encode())
        for a in (t.creases, t.crease_sharpness, t.corners, t.corner_sharpness, t.holes):
            h.update(np.ascontiguousarray(a).tobytes())
        h.update(f"fvar {t.fvar_boundary}".encode())
    if cage.uvs is not None:  # evaluate_uv reads the host-side UVs (a constant of the trace)
        h.update(b"uvs")
        h.update(np.ascontiguousarray(cage.face_uvs, np.int64).tobytes())
        h.update(np.ascontiguousarray(cage.uvs, np.float64).tobytes())
    return h.hexdigest()


PAD_BELOW = 65536


@functools.partial(jax.jit, static_argnames=("order",))
def _evaluate_packed(engine, X, face, u, v, order, grids=None):
    return _pack(*_engine.evaluate(engine, X, face, u, v, order, grids=grids, as_rows=True), order)


@functools.partial(jax.jit, static_argnames=("order", "dtype"))
def _weights_jit(engine, face, u, v, order, dtype):
    return _engine.query_weights(engine, face, u, v, order, dtype)


@jax.tree_util.register_pytree_node_class
class Surface:
    """The exact Catmull-Clark limit surface of a cage (edge-only boundary rule).

    Holes (``cage.tags.holes``) and the faces the boundary rule ``none`` removes are not
    part of the surface and change nothing else: the other faces evaluate as without them;
    queries on them are refused (``hole_ptex``). The boundary rule ``edge_and_corner``
    (boundary vertices of one face are sharp corners) is evaluated exactly
    (``_eval.plan``: the corner phantom), and so are infinitely sharp creases and corners
    (the plan cuts the cage open along them, ``_mesh.sharp.cut_sharp``), darts, corners with
    sectors of several faces and sharp vertices without sharp edges (eigenbases of their own,
    ``_eigen.config`` kinds 'dart', 'corner', 'cone'). Semi-sharp tags (sharpness < 10, either
    crease method) and infinitely sharp edges with darts at both ends are evaluated exactly
    too: the plan refines the faces at them with the tagged rules, locally, until the
    semi-sharp tags are used up (ceil(s) levels; ``_eval.plan``). Read the cage with
    ``ignore_tags=True`` for the smooth surface without the tags. Tags that leave the
    surface as it is (zero sharpness, ``edge_only``, sharpness on boundary edges) change
    nothing.

    ``Surface(cage)`` validates the cage and analyses it once on the host:
    topology, the exact patch of every ptex face (refining where needed) and
    the eigenbasis tables it uses. ``evaluate`` then runs one jitted kernel (the engine,
    ``ccjax._eval``); with ``control_points=X`` it is a pure function of X, u and v that
    jax.jit / grad / jacfwd / vmap go through.

    A Surface is a pytree whose leaves are its device arrays (tables and the cage's
    vertices): pass it as an argument to your own jitted functions
    (``jax.jit(f)(surface, X)``) rather than closing over it, so the tables are not baked
    into the executable. Its static part compares by a digest of the topology, so a new
    Surface of the same connectivity reuses the compiled executable.

    backend: 'native' (the C++ kernel, CPU), 'xla' (pure JAX: GPU, or where the extension
    is absent) or None: the environment variable CCJAX_BACKEND, else native where it is
    built and the default device is a CPU, else xla (``ccjax.backend_info()``).
    """

    def tree_flatten(self) -> tuple:
        return (self._engine, self._X0, self._layout), self._static

    @classmethod
    def tree_unflatten(cls, aux, children):
        obj = object.__new__(cls)
        obj._static = aux
        obj._engine, obj._X0, obj._layout = children
        return obj

    def __init__(self, cage: Cage, backend: str | None = None):
        if not isinstance(cage, Cage):
            raise CageError(f"Surface expects a ccjax.Cage, got {type(cage).__name__}")
        from . import native

        backend = native.resolve_backend(backend)
        topology = analyse(cage)
        hole_faces = np.zeros(cage.num_faces, bool)
        if not cage.tags.empty:
            from .._mesh.sharp import surface_holes

            hole_faces = surface_holes(cage, topology)
            if hole_faces.all():
                raise CageError(f"no face of the cage is part of the surface: all "
                                f"{cage.num_faces} are holes or removed by the boundary rule "
                                f"{cage.tags.boundary!r}")
        pf = np.asarray(topology.ptex_face)
        holes = np.where(hole_faces[pf], pf, -1).astype(np.int64)
        holes.flags.writeable = False
        plan = PatchPlan(cage, topology)
        self._static = _Static(topology_digest(cage), backend, cage, topology, plan, holes)
        self._engine = _device(build_engine_data(plan, backend=backend))
        self._X0 = jnp.asarray(cage.vertices)
        self._layout = None

    cage = property(lambda self: self._static.cage, doc="the ccjax.Cage (host side)")
    topology = property(lambda self: self._static.topology, doc="its Topology (host side)")
    plan = property(lambda self: self._static.plan, doc="its PatchPlan (host side)")
    backend = property(lambda self: self._static.backend,
                       doc="the kernel this Surface runs: 'native' or 'xla'")

    @property
    def hole_ptex(self) -> np.ndarray:
        """(P,) bool: the ptex faces that are not part of the surface (the cage's holes and
        the faces its boundary rule 'none' removes); queries there are refused."""
        return self._static.holes >= 0

    @property
    def has_holes(self) -> bool:
        return bool(np.any(self._static.holes >= 0))

    def _refuse_holes(self, what):
        """A ValueError for ``what`` on a surface with holes (not supported there yet)."""
        if self.has_holes:
            n = int(np.count_nonzero(self.hole_ptex))
            raise ValueError(f"{what} does not support surfaces with holes yet ({n} ptex faces "
                             f"are holes, e.g. ptex face {int(np.argmax(self.hole_ptex))})")

    @property
    def eigen_layout(self):
        """The per-leaf eigen layout (``_eval.eigenbasis.SurfaceData``: leaf frames and the
        eigenbasis tables of every configuration) that the ring integrator (``_integrals``)
        and the test oracles use: part of the evaluation layer's internal API. Built on first
        use, eagerly even when that use is inside a jit (``jax.ensure_compile_time_eval``: the
        layout is data, never a tracer)."""
        if self._layout is None:
            with jax.ensure_compile_time_eval():
                self._layout = _device(surface_data(self.plan))
        return self._layout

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
            return self._X0
        shape = tuple(np.shape(X))
        if shape != (self.num_vertices, 3):
            raise ValueError(f"control_points must have shape ({self.num_vertices}, 3) "
                             f"(the cage's vertices), got {shape}")
        X = jnp.asarray(X)
        if not jnp.issubdtype(X.dtype, jnp.floating):
            X = X.astype(jnp.result_type(float))
        return X

    def _check_queries(self, face, u, v, strict=True, host=False):
        """Checked (face int32, u, v): concrete queries are checked in their own dtype
        (float64 / int64 as given) before any cast (``_mesh.checks.check_queries``), traced ones
        through equinox.error_if. host: return concrete queries as NumPy (int64, float64)."""
        P = self.num_ptex
        holes = self._static.holes if self.has_holes else None
        if _is_concrete(face, u, v):
            if not host and holes is None and queries_plainly_valid(face, u, v, P, strict):
                # valid as given: no copies on the host (face ids fit int32: < num_ptex)
                dt = jax.dtypes.canonicalize_dtype(np.float64)  # as check_queries' float64
                return jnp.asarray(face).astype(jnp.int32), jnp.asarray(u, dt), jnp.asarray(v, dt)
            fn, un, vn = check_queries(face, u, v, P, strict, holes)
            if host:
                return fn, un, vn
            return jnp.asarray(fn.astype(np.int32)), jnp.asarray(un), jnp.asarray(vn)
        face, u, v = jnp.asarray(face), jnp.asarray(u), jnp.asarray(v)
        if face.ndim != 1 or u.shape != face.shape or v.shape != face.shape:
            raise ValueError(f"face, u and v must be 1-D arrays of one length, got shapes "
                             f"{face.shape}, {u.shape}, {v.shape}")
        if not jnp.issubdtype(face.dtype, jnp.integer):
            raise ValueError(f"face must hold integer ptex ids, got dtype {face.dtype}")
        face = eqx.error_if(face, (face < 0) | (face >= P), f"face id out of range 0..{P - 1}")
        if holes is not None:
            face = eqx.error_if(face, jnp.asarray(holes >= 0)[jnp.clip(face, 0, P - 1)],
                                "face id is a hole (not part of the surface)")
        u = eqx.error_if(u, ~jnp.isfinite(u), "u is not finite")
        v = eqx.error_if(v, ~jnp.isfinite(v), "v is not finite")
        if strict:
            u = eqx.error_if(u, (u < 0) | (u > 1), "u is outside [0, 1]")
            v = eqx.error_if(v, (v < 0) | (v > 1), "v is outside [0, 1]")
        return face.astype(jnp.int32), u, v

    # -- evaluation --------------------------------------------------------------------
    def _evaluate(self, X, face, u, v, order) -> LimitEvaluation:
        """The engine at checked queries, packed inside the jitted call. Concrete batches
        below PAD_BELOW queries are padded to a few sizes (few compilations); larger ones
        run at their own size (no copies)."""
        Q = int(face.shape[0])
        concrete = _is_concrete(X, face, u, v)
        grids = self._own_grids() if concrete and X is self._X0 else None
        if concrete and 0 < Q < PAD_BELOW:
            B = batch.bucket(Q)
            if B != Q:
                face, u, v = (np.pad(np.asarray(a), (0, B - Q)) for a in (face, u, v))
            e = _evaluate_packed(self._engine, X, face, jnp.asarray(u, X.dtype),
                                 jnp.asarray(v, X.dtype), order=order, grids=grids)
            return jax.tree_util.tree_map(lambda a: a[:Q], e) if B != Q else e
        return _evaluate_packed(self._engine, X, face, jnp.asarray(u, X.dtype),
                                jnp.asarray(v, X.dtype), order=order, grids=grids)

    def _own_grids(self):
        """The engine's grids of the cage's own vertices, built once per dtype the calls see
        (float32 with x64 off), for concrete calls without control_points: nothing to
        rebuild per call; not part of the pytree."""
        cache = getattr(self, "_grids0", None)
        if cache is None:
            cache = self._grids0 = {}
        dt = jax.dtypes.canonicalize_dtype(self._X0.dtype)
        if dt not in cache:
            cache[dt] = _engine.build_grids_jit(self._engine, self._X0)
        return cache[dt]

    def evaluate(self, face: ArrayLike, u: ArrayLike, v: ArrayLike, order: int = 1,
                 control_points: ArrayLike | None = None) -> LimitEvaluation:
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
        return self._evaluate(X, face, u, v, order)

    def _evaluate_unchecked(self, face, u, v, order: int = 1, control_points=None):
        """Like evaluate, but (u, v) may lie outside [0, 1]^2 (the patch is extrapolated).

        For fitting's lifted steps; no range checks, no errors.
        """
        X = self._check_control_points(control_points)
        face = jnp.asarray(face, jnp.int32)
        return self._evaluate(X, face, jnp.asarray(u), jnp.asarray(v), order)

    # -- deprecated conveniences: the operations are functions (one way to call each); these
    # -- methods forward to them for one release, with a DeprecationWarning. They (and the
    # -- type-only imports of their results) are the only imports from this layer up into
    # -- _apps (tests/test_layers.py lists them).
    def project(self, points: ArrayLike, control_points: ArrayLike | None = None,
                **kw) -> "Projection":
        """Deprecated: ``ccjax.project(surface, points, ...)``."""
        from .._apps.project import project

        _deprecated("project", "ccjax.project(surface, points, ...)")
        return project(self, points, control_points, **kw)

    def curvature(self, face: ArrayLike, u: ArrayLike, v: ArrayLike,
                  control_points: ArrayLike | None = None) -> "Curvature":
        """Deprecated: ``ccjax.curvature(surface, face, u, v, ...)``."""
        from .._apps.curvature import curvature

        _deprecated("curvature", "ccjax.curvature(surface, face, u, v, ...)")
        return curvature(self, face, u, v, control_points)

    def tessellate(self, rate: int = 8, control_points: ArrayLike | None = None,
                   curvature: bool = False) -> "trimesh.Trimesh":
        """Deprecated: ``ccjax.tessellate(surface, rate, ...)``."""
        from .._apps.tessellate import tessellate

        _deprecated("tessellate", "ccjax.tessellate(surface, rate, ...)")
        return tessellate(self, rate, control_points, curvature=curvature)

    def scatter(self, per_face: int | None = None, count: int | None = None, seed: int = 0,
                control_points: ArrayLike | None = None) -> "Samples":
        """Deprecated: ``ccjax.stratified_samples(surface, per_face, ...)`` (n x n jittered
        samples per ptex face) or ``ccjax.area_samples(surface, count, ...)`` (area-uniform)."""
        from .._apps.scatter import area_samples, stratified_samples

        _deprecated("scatter", "ccjax.stratified_samples(surface, per_face, ...) or "
                               "ccjax.area_samples(surface, count, ...)")
        if (per_face is None) == (count is None):
            raise ValueError("give exactly one of per_face and count")
        if per_face is not None:
            return stratified_samples(self, per_face, seed, control_points)
        return area_samples(self, count, seed, control_points)

    def limit_stencils(self, face: ArrayLike, u: ArrayLike, v: ArrayLike,
                       order: int = 1) -> LimitStencils:
        """Sparse weights over the cage vertices at fixed queries (see LimitStencils)."""
        if order not in (0, 1, 2):
            raise ValueError(f"order must be 0, 1 or 2, got {order!r}")
        face, u, v = self._check_queries(face, u, v, host=True)
        return LimitStencils(self, face, u, v, order)
