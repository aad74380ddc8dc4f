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
from .base import AbstractReachingLaw, scalar


class SMC1(AbstractReachingLaw):
    name = "smc1"
    gain_names = ("k1",)
    colour = "tab:orange"
    k1: Array
    switching: AbstractSwitching

    def __init__(self, k1: ArrayLike, switching: AbstractSwitching | None = None):
        self.k1 = jnp.asarray(k1, dtype=float)
        self.switching = Sign() if switching is None else switching

    def __check_init__(self):
        check_nonnegative("smc1.k1", self.k1)

    @classmethod
    def design_gains(cls, *, C, p):
        """k1 > |p| with margin: k1 = 1.5 |p| + 0.5 (C is not used)."""
        return {"k1": 1.5 * p + 0.5}

    def sufficient_conditions(self, *, C, p):
        return {f"k1>|p| (|p|={p})": scalar(self.k1) > p}

    def init_state(self, z0):
        return ()

    def __call__(self, state, z, zdot, Ts):
        return -self.k1 * self.switching(z), state
