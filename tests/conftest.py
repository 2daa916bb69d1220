"""Test setup: float64 in JAX (later tests need it) and the tests folder on sys.path (for the
`oracle` and `cages` helper modules)."""

import sys
from pathlib import Path

_HERE = Path(__file__).resolve().parent
if str(_HERE) not in sys.path:
    sys.path.insert(0, str(_HERE))

try:
    import jax

    jax.config.update("jax_enable_x64", True)
except ImportError:  # the topology / refinement tests need no JAX
    pass
