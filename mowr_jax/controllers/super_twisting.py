"""``super_twisting``: the super-twisting algorithm (Levant 1993).

    v = -k1 |z|^(1/2) phi(z) + w,   dw/dt = -k2 phi(z)
    sampled:  v_k = -k1 |z_k|^(1/2) phi(z_k) + w_k,   w_{k+1} = w_k - Ts k2 phi(z_k),  w_0 = 0

A continuous control that reaches z = dz/dt = 0 in finite time against a matched perturbation
with |dp/dt| <= C. Common practical gains: k1 = 1.5 sqrt(C), k2 = 1.1 C; Levant's sufficient
condition (k2 > C, k1^2 >= 4 C (k2 + C) / (k2 - C)) is conservative. Sampled at Ts:
|z| = O(Ts^2), |dz/dt| = O(Ts).
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np
from jaxtyping import Array

from .base import AbstractTwoGainLaw, scalar


def sqrt_abs(z):
    """|z|^(1/2) with a finite gradient at 0 (jnp.sqrt has an infinite one there)."""
    safe = jnp.where(z == 0, 1.0, jnp.abs(z))
    return jnp.where(z == 0, 0.0, jnp.sqrt(safe))


class SuperTwisting(AbstractTwoGainLaw):
    name = "super_twisting"
    gain_names = ("k1", "k2")
    colour = "tab:green"

    @classmethod
    def design_gains(cls, *, C, p):
        """The common practical gains k1 = 1.5 sqrt(C), k2 = 1.1 C (p is not used)."""
        return {"k1": float(1.5 * np.sqrt(C)), "k2": 1.1 * C}

    def sufficient_conditions(self, *, C, p):
        k1, k2 = scalar(self.k1), scalar(self.k2)
        ok = k2 > C and k1**2 >= 4 * C * (k2 + C) / (k2 - C)  # short-circuit: k2 = C is False
        return {f"Levant k2>C, k1^2>=4C(k2+C)/(k2-C) (C={C})": bool(ok)}

    def init_state(self, z0):
        return jnp.zeros_like(z0)  # w_0

    def __call__(self, w, z, zdot, Ts):
        phi = self.switching(z)
        v = -self.k1 * sqrt_abs(z) * phi + w
        return v, w - Ts * self.k2 * phi

    def meets_levant_condition(self, C) -> Array:
        """Levant's (conservative) sufficient condition for |dp/dt| <= C."""
        return (self.k2 > C) & (self.k1**2 >= 4 * C * (self.k2 + C) / (self.k2 - C))
