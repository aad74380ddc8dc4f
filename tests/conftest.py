"""Test-wide JAX settings: float64 available (the engine still defaults to float32 explicitly).

Rank promotion stays allowed: the per-team code relies on numpy broadcasting of per-team
scalars and vectors against (N, rho, C) arrays.
"""

import os
import sys

import jax

jax.config.update("jax_enable_x64", True)
sys.path.insert(0, os.path.dirname(__file__))  # test helpers (oracle_bridge)
