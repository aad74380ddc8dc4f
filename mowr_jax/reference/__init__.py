"""Independent plain-numpy reference of the mowr_jax closed loop (test oracle, numpy baseline).

Imports numpy and scipy only; never jax and nothing else from mowr_jax.
"""

from .numpy_sim import simulate_numpy as simulate_numpy

__all__ = ["simulate_numpy"]
