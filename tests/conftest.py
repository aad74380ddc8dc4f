"""Test-wide JAX settings: the CLI's XLA flags, float64 available (the engine still defaults
to float32 explicitly).

Rank promotion stays allowed: the per-team code relies on numpy broadcasting of per-team
scalars and vectors against (N, rho, C) arrays.
"""

import os
import shutil
import sys
import tempfile

from mowr_jax.xla_flags import flags_for

# The command line's XLA flags (mowr_jax/xla_flags.py), so that in-process results are
# bit-identical to those of the CLI subprocesses some tests start; they must precede jax.
if "jax" in sys.modules:
    raise RuntimeError("tests/conftest.py: jax was imported before the XLA flags could be set")
os.environ["XLA_FLAGS"] = flags_for(1, os.environ.get("XLA_FLAGS", ""))

# One persistent compilation cache for the whole run (mowr_jax/compile_cache.py), shared by the
# xdist workers and the CLI subprocesses the tests start: many modules compile the same programs
# (jax.clear_caches() below empties the in-memory cache after each module). The first process
# to load this file (the xdist controller) creates it and removes it at the end; the user's own
# cache (~/.cache/mowr_jax) is never touched. MOWR_JAX_TEST_COMPILE_CACHE=off runs without it.
_CACHE_OWNER = "MOWR_JAX_TEST_COMPILE_CACHE" not in os.environ
if _CACHE_OWNER:
    os.environ["MOWR_JAX_TEST_COMPILE_CACHE"] = tempfile.mkdtemp(prefix="mowr_jax_test_cache_")
if os.environ["MOWR_JAX_TEST_COMPILE_CACHE"] != "off":
    os.environ["JAX_COMPILATION_CACHE_DIR"] = os.environ["MOWR_JAX_TEST_COMPILE_CACHE"]
    os.environ["JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS"] = "0"
    os.environ["JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES"] = "0"
else:
    os.environ["MOWR_JAX_COMPILE_CACHE"] = "off"  # nor the CLI's default cache in ~/.cache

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


def pytest_unconfigure(config):
    """The run's compilation cache goes with the process that created it."""
    path = os.environ.get("MOWR_JAX_TEST_COMPILE_CACHE", "off")
    if _CACHE_OWNER and path != "off":
        shutil.rmtree(path, ignore_errors=True)
