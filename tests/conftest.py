"""Test-wide JAX settings: the CLI's XLA flags, float64 available (the engine still defaults
to float32 explicitly).

Rank promotion stays allowed: the per-team code relies on numpy broadcasting of per-team
scalars and vectors against (N, rho, C) arrays.
"""

import os
import sys

from mowr_jax.xla_flags import flags_for

# The command line's XLA flags (mowr_jax/xla_flags.py), so that in-process results are
# bit-identical to those of the CLI subprocesses some tests start; they must precede jax.
if "jax" in sys.modules:
    raise RuntimeError("tests/conftest.py: jax was imported before the XLA flags could be set")
os.environ["XLA_FLAGS"] = flags_for(1, os.environ.get("XLA_FLAGS", ""))

import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)
sys.path.insert(0, os.path.dirname(__file__))  # test helpers (oracle_bridge)


import pytest  # noqa: E402


@pytest.fixture(autouse=True, scope="module")
def _free_compiled_programs():
    """Drop JAX's compiled executables after each test module: the suite compiles hundreds of
    programs, and keeping them all alive in one process grows memory without bound."""
    yield
    jax.clear_caches()
