"""ccjax: exact, differentiable Catmull-Clark limit-surface evaluation and fitting in JAX."""

from ._cage import Cage as Cage, CageError as CageError
from ._topology import Topology as Topology, VertexKind as VertexKind, analyse as analyse
from ._refine import Refinement as Refinement, refine as refine, rotation_matrix as rotation_matrix

from ._io import read_obj as read_obj, write_obj as write_obj
from ._surface import (LimitEvaluation as LimitEvaluation, LimitStencils as LimitStencils,
                       Surface as Surface)

from ._integrals import (IntegralError as IntegralError, centroid as centroid,
                         control_net_energy as control_net_energy, divergent_faces as divergent_faces,
                         enclosed_volume as enclosed_volume, integrals as integrals,
                         integrate as integrate, quadrature_points as quadrature_points,
                         second_moments as second_moments, surface_area as surface_area,
                         thin_plate_energy as thin_plate_energy, willmore_energy as willmore_energy)
from ._scatter import (AreaSampler as AreaSampler, Samples as Samples, area_samples as area_samples,
                       face_areas as face_areas, stratified_samples as stratified_samples)
from ._curvature import Curvature as Curvature, curvature as curvature
from ._tessellate import tessellate as tessellate
from ._bake import (Bake as Bake, apply_displacement as apply_displacement,
                    bake_displacement as bake_displacement, bake_to_mesh as bake_to_mesh,
                    load_bake as load_bake, write_atlas_png as write_atlas_png)
from ._sharding import evaluate_sharded as evaluate_sharded, query_mesh as query_mesh
from ._project import Projection as Projection, project as project
from ._fitting import FitResult as FitResult, fit as fit

__version__ = "0.1.0"


def backend_info() -> dict:
    """Which evaluation kernel runs: ``default`` ('native' or 'xla': what ``Surface(cage)``
    picks now, honouring $CCJAX_BACKEND), ``native_built`` (whether the C++ extension is
    installed), ``threads`` (threads per native kernel call, $CCJAX_NATIVE_THREADS or the
    hardware concurrency; None without the extension), ``device`` (JAX's default backend)."""
    import jax

    from ._eval import native

    try:
        default = native.resolve_backend(None)
    except ValueError as exc:  # CCJAX_BACKEND names a backend that is not available
        default = f"invalid ({exc})"
    return {"default": default, "native_built": native.available(),
            "threads": native.num_threads(), "device": jax.default_backend()}


def _backend_line() -> str:
    info = backend_info()
    built = (f"native built, {info['threads']} threads" if info["native_built"]
             else "native not built")
    return f"backend: {info['default']} ({built}; jax device {info['device']})"
