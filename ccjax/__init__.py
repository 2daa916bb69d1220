"""ccjax: exact, differentiable Catmull-Clark limit-surface evaluation and fitting in JAX.

The public names below are imported on first use (PEP 562 ``__getattr__``), so that
``import ccjax`` -- and with it the ``ccjax`` command line's ``--help`` and argument
errors -- does not pay for importing JAX, SciPy and the engine. ``from ccjax import X``,
``ccjax.X`` and ``from ccjax import *`` work as with eager imports.
"""

import importlib
from typing import TYPE_CHECKING

from ._version import __version__

# public name -> the private module that defines it
_EXPORTS = {
    **dict.fromkeys(("CageError", "IntegralError", "OutputError", "PointFileError", "TableError",
                     "TagError"), "_errors"),
    "Cage": "_mesh.cage", "Tags": "_mesh.cage",
    "Topology": "_mesh.topology", "VertexKind": "_mesh.topology", "analyse": "_mesh.topology",
    "Refinement": "_mesh.refine", "refine": "_mesh.refine", "rotation_matrix": "_mesh.frames",
    "read_obj": "_mesh.obj", "write_obj": "_mesh.obj", "builtin_cage": "_mesh.builtin",
    "read_usd": "_mesh.usd", "write_usd": "_mesh.usd",
    "evaluate_uv": "_eval.facevarying", "face_varying_cage": "_eval.facevarying",
    **dict.fromkeys(("LimitEvaluation", "LimitStencils", "Surface"), "_eval.surface"),
    **dict.fromkeys(("centroid", "control_net_energy", "divergent_faces",
                     "enclosed_volume", "integrals", "integrate", "quadrature_points",
                     "second_moments", "surface_area", "thin_plate_energy", "willmore_energy"),
                    "_integrals.api"),
    **dict.fromkeys(("AreaSampler", "Samples", "area_samples", "face_areas",
                     "stratified_samples"), "_apps.scatter"),
    "Curvature": "_apps.curvature", "curvature": "_apps.curvature",
    "tessellate": "_apps.tessellate",
    **dict.fromkeys(("Bake", "UVBake", "apply_displacement", "bake_displacement", "bake_to_mesh",
                     "load_bake", "write_atlas_png", "write_uv_png"), "_apps.bake"),
    **dict.fromkeys(("UVTexels", "uv_texels"), "_apps.uvatlas"),
    "backend_info": "_eval.native",
    "evaluate_sharded": "_eval.sharding", "query_mesh": "_eval.sharding",
    "Projection": "_apps.project", "project": "_apps.project",
    "FitResult": "_fit.api", "fit": "_fit.api", "FitOptions": "_fit.options",
}

__all__ = [*_EXPORTS, "__version__"]


def __getattr__(name):
    module = _EXPORTS.get(name)
    if module is not None:
        value = getattr(importlib.import_module(f".{module}", __name__), name)
        globals()[name] = value  # later lookups skip __getattr__
        return value
    if name.startswith("_") and not name.startswith("__"):  # ccjax._mesh.obj and the like
        try:
            return importlib.import_module(f".{name}", __name__)
        except ModuleNotFoundError as exc:
            if exc.name != f"{__name__}.{name}":
                raise
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def __dir__():
    return sorted(set(globals()) | set(_EXPORTS))


if TYPE_CHECKING:  # what type checkers and IDEs see: the eager imports
    from ._errors import (CageError as CageError, IntegralError as IntegralError,
                          OutputError as OutputError, PointFileError as PointFileError,
                          TableError as TableError, TagError as TagError)
    from ._mesh.cage import Cage as Cage, Tags as Tags
    from ._mesh.topology import Topology as Topology, VertexKind as VertexKind, analyse as analyse
    from ._mesh.frames import rotation_matrix as rotation_matrix
    from ._mesh.refine import Refinement as Refinement, refine as refine
    from ._mesh.obj import read_obj as read_obj, write_obj as write_obj
    from ._mesh.usd import read_usd as read_usd, write_usd as write_usd
    from ._eval.facevarying import evaluate_uv as evaluate_uv, face_varying_cage as face_varying_cage
    from ._mesh.builtin import builtin_cage as builtin_cage
    from ._eval.surface import (LimitEvaluation as LimitEvaluation, LimitStencils as LimitStencils,
                           Surface as Surface)
    from ._integrals.api import (centroid as centroid,
                             control_net_energy as control_net_energy,
                             divergent_faces as divergent_faces, enclosed_volume as enclosed_volume,
                             integrals as integrals, integrate as integrate,
                             quadrature_points as quadrature_points,
                             second_moments as second_moments, surface_area as surface_area,
                             thin_plate_energy as thin_plate_energy,
                             willmore_energy as willmore_energy)
    from ._apps.scatter import (AreaSampler as AreaSampler, Samples as Samples,
                           area_samples as area_samples, face_areas as face_areas,
                           stratified_samples as stratified_samples)
    from ._apps.curvature import Curvature as Curvature, curvature as curvature
    from ._apps.tessellate import tessellate as tessellate
    from ._apps.bake import (Bake as Bake, apply_displacement as apply_displacement,
                        bake_displacement as bake_displacement, bake_to_mesh as bake_to_mesh,
                        load_bake as load_bake, write_atlas_png as write_atlas_png,
                        UVBake as UVBake, write_uv_png as write_uv_png)
    from ._apps.uvatlas import UVTexels as UVTexels, uv_texels as uv_texels
    from ._eval.native import backend_info as backend_info
    from ._eval.sharding import evaluate_sharded as evaluate_sharded, query_mesh as query_mesh
    from ._apps.project import Projection as Projection, project as project
    from ._fit.api import FitResult as FitResult, fit as fit
    from ._fit.options import FitOptions as FitOptions

