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


try:
    import gc

    import pytest

    @pytest.fixture(autouse=True, scope="module")
    def _release_compiled_code():
        """Drop JAX's compiled executables after every test module. Each one holds a few
        memory mappings (~3.4 on the CPU backend), and the whole suite compiles enough to
        pass Linux's default vm.max_map_count (65530) in one process, after which XLA's
        compiler segfaults. Later modules recompile what they need."""
        yield
        if "jax" in sys.modules:
            sys.modules["jax"].clear_caches()
            gc.collect()
except ImportError:  # pragma: no cover
    pass
