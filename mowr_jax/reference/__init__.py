"""Independent plain-numpy reference of the mowr_jax closed loop (test oracle, numpy baseline).

Imports numpy and scipy only; never jax and nothing else from mowr_jax. The exception is
``adapter.py`` (``from mowr_jax.reference.adapter import oracle_kwargs``), which turns engine
Teams into this oracle's plain-number arguments; it is not imported here.
"""

from .numpy_sim import simulate_numpy as simulate_numpy

__all__ = ["simulate_numpy"]
