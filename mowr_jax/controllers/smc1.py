"""``smc1``: the conventional first-order sliding-mode law  v = -k1 phi(z).

Reaches z = 0 in finite time if k1 exceeds the bound on the matched perturbation of dz/dt;
sampled at Ts it keeps |z| = O(Ts) only (first-order sliding accuracy) and chatters at the
sampling rate.
"""

from __future__ import annotations

import jax.numpy as jnp
from jaxtyping import Array, ArrayLike

from .._checks import check_nonnegative
from ..switching import AbstractSwitching, Sign
from .base import AbstractReachingLaw


class SMC1(AbstractReachingLaw):
    k1: Array
    switching: AbstractSwitching

    def __init__(self, k1: ArrayLike, switching: AbstractSwitching | None = None):
        self.k1 = jnp.asarray(k1, dtype=float)
        self.switching = Sign() if switching is None else switching

    def __check_init__(self):
        check_nonnegative("smc1.k1", self.k1)

    def init_state(self, z0):
        return ()

    def __call__(self, state, z, zdot, Ts):
        return -self.k1 * self.switching(z), state
