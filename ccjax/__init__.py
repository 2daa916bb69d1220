"""ccjax: exact, differentiable Catmull-Clark limit-surface evaluation and fitting in JAX.

The public names below are imported on first use (PEP 562 ``__getattr__``), so that
``import ccjax`` -- and with it the ``ccjax`` command line's ``--help`` and argument
errors -- does not pay for importing JAX, SciPy and the engine. ``from ccjax import X``,
``ccjax.X`` and ``from ccjax import *`` work as with eager imports.
"""

import importlib
from typing import TYPE_CHECKING

__version__ = "0.1.0"

# public name -> the private module that defines it
_EXPORTS = {
    "Cage": "_cage", "CageError": "_cage", "Tags": "_cage",
    "Topology": "_topology", "VertexKind": "_topology", "analyse": "_topology",
    "Refinement": "_refine", "refine": "_refine", "rotation_matrix": "_refine",
    "read_obj": "_io", "write_obj": "_io",
    "LimitEvaluation": "_surface", "LimitStencils": "_surface", "Surface": "_surface",
    **dict.fromkeys(("IntegralError", "centroid", "control_net_energy", "divergent_faces",
                     "enclosed_volume", "integrals", "integrate", "quadrature_points",
                     "second_moments", "surface_area", "thin_plate_energy", "willmore_energy"),
                    "_integrals"),
    **dict.fromkeys(("AreaSampler", "Samples", "area_samples", "face_areas",
                     "stratified_samples"), "_scatter"),
    "Curvature": "_curvature", "curvature": "_curvature",
    "tessellate": "_tessellate",
    **dict.fromkeys(("Bake", "apply_displacement", "bake_displacement", "bake_to_mesh",
                     "load_bake", "write_atlas_png"), "_bake"),
    "evaluate_sharded": "_sharding", "query_mesh": "_sharding",
    "Projection": "_project", "project": "_project",
    "FitResult": "_fitting", "fit": "_fitting",
}

__all__ = [*_EXPORTS, "backend_info", "__version__"]


def __getattr__(name):
    module = _EXPORTS.get(name)
    if module is not None:
        value = getattr(importlib.import_module(f".{module}", __name__), name)
        globals()[name] = value  # later lookups skip __getattr__
        return value
    if name.startswith("_") and not name.startswith("__"):  # ccjax._io and the like
        try:
            return importlib.import_module(f".{name}", __name__)
        except ModuleNotFoundError as exc:
            if exc.name != f"{__name__}.{name}":
                raise
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def __dir__():
    return sorted(set(globals()) | set(_EXPORTS))


if TYPE_CHECKING:  # what type checkers and IDEs see: the eager imports
    from ._cage import Cage as Cage, CageError as CageError, Tags as Tags
    from ._topology import Topology as Topology, VertexKind as VertexKind, analyse as analyse
    from ._refine import Refinement as Refinement, refine as refine, rotation_matrix as rotation_matrix
    from ._io import read_obj as read_obj, write_obj as write_obj
    from ._surface import (LimitEvaluation as LimitEvaluation, LimitStencils as LimitStencils,
                           Surface as Surface)
    from ._integrals import (IntegralError as IntegralError, centroid as centroid,
                             control_net_energy as control_net_energy,
                             divergent_faces as divergent_faces, enclosed_volume as enclosed_volume,
                             integrals as integrals, integrate as integrate,
                             quadrature_points as quadrature_points,
                             second_moments as second_moments, surface_area as surface_area,
                             thin_plate_energy as thin_plate_energy,
                             willmore_energy as willmore_energy)
    from ._scatter import (AreaSampler as AreaSampler, Samples as Samples,
                           area_samples as area_samples, face_areas as face_areas,
                           stratified_samples as stratified_samples)
    from ._curvature import Curvature as Curvature, curvature as curvature
    from ._tessellate import tessellate as tessellate
    from ._bake import (Bake as Bake, apply_displacement as apply_displacement,
                        bake_displacement as bake_displacement, bake_to_mesh as bake_to_mesh,
                        load_bake as load_bake, write_atlas_png as write_atlas_png)
    from ._sharding import evaluate_sharded as evaluate_sharded, query_mesh as query_mesh
    from ._project import Projection as Projection, project as project
    from ._fitting import FitResult as FitResult, fit as fit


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
