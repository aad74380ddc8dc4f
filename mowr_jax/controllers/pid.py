"""``pid``: the paper's PID baseline (K_p = 2, K_i = 0.25, K_d = 0.2) on the sliding variable.

    v = -(kp z + ki I + kd zdot),   I_k = I_{k-1} + Ts z_k,   zdot = (z_k - z_{k-1}) / Ts

It replaces the reaching law and keeps the same distributed equivalent control, so a comparison
with the sliding-mode laws isolates the reaching law. No switching function is used.
"""

from __future__ import annotations

import jax.numpy as jnp
from jaxtyping import Array, ArrayLike

from .._checks import check_nonnegative
from ..switching import AbstractSwitching, Sign
from .base import AbstractReachingLaw


class PID(AbstractReachingLaw):
    name = "pid"
    gain_names = ("kp", "ki", "kd")
    colour = "tab:gray"
    kp: Array
    ki: Array
    kd: Array
    switching: AbstractSwitching

    def __init__(self, kp: ArrayLike = 2.0, ki: ArrayLike = 0.25, kd: ArrayLike = 0.2,
                 switching: AbstractSwitching | None = None):
        self.kp = jnp.asarray(kp, dtype=float)
        self.ki = jnp.asarray(ki, dtype=float)
        self.kd = jnp.asarray(kd, dtype=float)
        self.switching = Sign() if switching is None else switching  # unused by the law

    def __check_init__(self):
        for name in ("kp", "ki", "kd"):
            check_nonnegative(f"pid.{name}", getattr(self, name))

    @classmethod
    def design_gains(cls, *, C, p):
        """The paper's fixed gains kp = 2, ki = 0.25, kd = 0.2, whatever the bounds."""
        return {"kp": 2.0, "ki": 0.25, "kd": 0.2}

    def sufficient_conditions(self, *, C, p):
        return {}  # no sliding-mode condition

    def init_state(self, z0):
        return jnp.zeros_like(z0)  # I_{-1}

    def __call__(self, integral, z, zdot, Ts):
        integral = integral + Ts * z
        return -(self.kp * z + self.ki * integral + self.kd * zdot), integral
