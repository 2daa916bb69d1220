"""The eigen layer: extraordinary-vertex configurations (``config``), their Jordan decompositions
(``dense``, ``structured``, ``decompose``) and the eigenbasis tables (``tables``). Host NumPy /
SciPy only. The names below are the layer's namespace (``from ccjax import _eigen``), used by
``precompute`` and the tests."""

from .config import (MIN_BOUNDARY, MIN_INTERIOR, _configuration, _mesh, check_face_index,
                     check_valence, configuration, face_type, num_faces)
from .decompose import TYPES, TYPE_REFERENCE, complete, decompose_s, type_arrays, valence_arrays
from .dense import jordan_matrix
from .structured import DENSE_MAX, _StructureError

__all__ = ["DENSE_MAX", "MIN_BOUNDARY", "MIN_INTERIOR", "TYPES", "TYPE_REFERENCE",
           "_StructureError", "_configuration", "_mesh", "check_face_index", "check_valence",
           "complete", "configuration", "decompose_s", "face_type", "jordan_matrix", "num_faces",
           "type_arrays", "valence_arrays"]
