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

__version__ = "0.1.0"
