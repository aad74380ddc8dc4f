"""``paper_hosm``: the paper's "high-order" reaching law, eq 23, as printed.

    v = -k1 phi(z) - k2 phi(zdot),     zdot = (z_k - z_{k-1}) / Ts

For the relative-degree-1 sliding variables of both examples, dz/dt contains u itself, so
``phi(dz/dt)`` in continuous time is an algebraic loop; sampled, with zdot from the difference
quotient, the law is a discontinuous first-order relay with two levels (k1 - k2, k1 + k2) and
chatters like ``smc1`` (notes §2). Implemented as printed so the claim can be tested.
"""

from __future__ import annotations

import jax.numpy as jnp
from jaxtyping import Array, ArrayLike

from .._checks import check_nonnegative
from ..switching import AbstractSwitching, Sign
from .base import AbstractReachingLaw


class PaperHOSM(AbstractReachingLaw):
    k1: Array
    k2: Array
    switching: AbstractSwitching

    def __init__(self, k1: ArrayLike, k2: ArrayLike, switching: AbstractSwitching | None = None):
        self.k1, self.k2 = jnp.asarray(k1, dtype=float), jnp.asarray(k2, dtype=float)
        self.switching = Sign() if switching is None else switching

    def __check_init__(self):
        check_nonnegative("paper_hosm.k1", self.k1)
        check_nonnegative("paper_hosm.k2", self.k2)

    def init_state(self, z0):
        return ()

    def __call__(self, state, z, zdot, Ts):
        phi = self.switching
        return -self.k1 * phi(z) - self.k2 * phi(zdot), state
