"""ccjax: exact, differentiable Catmull-Clark limit-surface evaluation and fitting in JAX."""

from ._cage import Cage as Cage, CageError as CageError
from ._topology import Topology as Topology, VertexKind as VertexKind, analyse as analyse
from ._refine import Refinement as Refinement, refine as refine, rotation_matrix as rotation_matrix

from ._io import read_obj as read_obj, write_obj as write_obj
from ._surface import (LimitEvaluation as LimitEvaluation, LimitStencils as LimitStencils,
                       Surface as Surface)

__version__ = "0.1.0"
