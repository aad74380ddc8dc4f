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
from jaxtyping import Array

from .base import AbstractTwoGainLaw, scalar


class Twisting(AbstractTwoGainLaw):
    name = "twisting"
    gain_names = ("k1", "k2")
    gain_order = (("k1", "k2"),)  # the law's structure: k1 > k2
    colour = "tab:blue"

    @classmethod
    def design_gains(cls, *, C, p):
        """k1 - k2 > C and k2 > C with margin: k1 = 2.5 C, k2 = 1.2 C (p is not used)."""
        return {"k1": 2.5 * C, "k2": 1.2 * C}

    def sufficient_conditions(self, *, C, p):
        k1, k2 = scalar(self.k1), scalar(self.k2)
        return {f"twisting k1-k2>C, k2>C (C={C})": k1 - k2 > C and k2 > C}

    def init_state(self, z0):
        return jnp.zeros_like(z0)  # v_{-1}

    def __call__(self, v_prev, z, zdot, Ts):
        phi = self.switching
        v = v_prev + Ts * (-self.k1 * phi(z) - self.k2 * phi(zdot))
        return v, v

    def meets_conditions(self, C) -> Array:
        """Sufficient conditions of the twisting theorem for |dp/dt| <= C (g = 1)."""
        return (self.k1 > self.k2) & (self.k1 - self.k2 > C) & (self.k2 > C)
