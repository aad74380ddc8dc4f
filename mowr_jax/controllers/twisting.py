"""``twisting``: the twisting algorithm applied to the control derivative (Levant 1993).

    dv/dt = -k1 phi(z) - k2 phi(zdot),   sampled:  v_k = v_{k-1} + Ts (-k1 phi(z_k) - k2 phi(zdot_k))

For a relative-degree-1 sliding variable, d^2z/dt^2 = dv/dt + dp/dt (p the matched perturbation
of dz/dt), so this is the classical twisting controller on a double integrator with control dv/dt,
and v (hence u) is continuous. Finite-time convergence of z and dz/dt for |dp/dt| <= C needs
k1 > k2 > 0, k1 - k2 > C and k2 > C (g = 1; Levant 2003, Shtessel et al. 2014 ch. 4). Sampled at
Ts: |z| = O(Ts^2), |dz/dt| = O(Ts).
"""

from __future__ import annotations

import jax.numpy as jnp
from jaxtyping import Array, ArrayLike

from .._checks import check_nonnegative
from ..switching import AbstractSwitching, Sign
from .base import AbstractReachingLaw


class Twisting(AbstractReachingLaw):
    k1: Array
    k2: Array
    switching: AbstractSwitching

    def __init__(self, k1: ArrayLike, k2: ArrayLike, switching: AbstractSwitching | None = None):
        self.k1, self.k2 = jnp.asarray(k1, dtype=float), jnp.asarray(k2, dtype=float)
        self.switching = Sign() if switching is None else switching

    def __check_init__(self):
        check_nonnegative("twisting.k1", self.k1)
        check_nonnegative("twisting.k2", self.k2)

    def init_state(self, z0):
        return jnp.zeros_like(z0)  # v_{-1}

    def __call__(self, v_prev, z, zdot, Ts):
        phi = self.switching
        v = v_prev + Ts * (-self.k1 * phi(z) - self.k2 * phi(zdot))
        return v, v

    def meets_conditions(self, C) -> Array:
        """Sufficient conditions of the twisting theorem for |dp/dt| <= C (g = 1)."""
        return (self.k1 > self.k2) & (self.k1 - self.k2 > C) & (self.k2 > C)
