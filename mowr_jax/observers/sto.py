"""``sto``: super-twisting observer / robust exact differentiator form (Levant 1998;
Davila, Fridman, Levant 2005).

    eps = y_k - xhat_k
    xhat_{k+1} = xhat_k + Ts (rhs^(xhat_k, u_k, 0) + l1 |eps|^(1/2) phi(eps) + zeta_k)
    zeta_{k+1} = zeta_k + Ts l2 phi(eps),   zeta_0 = 0

zeta converges to the lumped mismatch (disturbance plus model error) in finite time, for
l2 > C and l1 large enough, C the bound on its rate (the same conditions as the super-twisting
controller).
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, ArrayLike

from .._checks import check_nonnegative
from ..controllers.super_twisting import sqrt_abs
from ..switching import AbstractSwitching, Sign
from .base import AbstractObserver, nominal_rhs


class SuperTwistingObserver(AbstractObserver):
    name = "sto"
    gain_names = ("l1", "l2")
    l1: Array
    l2: Array
    switching: AbstractSwitching

    def __init__(self, l1: ArrayLike, l2: ArrayLike, switching: AbstractSwitching | None = None):
        self.l1, self.l2 = jnp.asarray(l1, dtype=float), jnp.asarray(l2, dtype=float)
        self.switching = Sign() if switching is None else switching

    def __check_init__(self):
        check_nonnegative("sto.l1", self.l1)
        check_nonnegative("sto.l2", self.l2)

    @classmethod
    def design_gains(cls, *, L):
        """l1 = 1.5 sqrt(L), l2 = L (the defaults of both examples, L = 20 and 10)."""
        return {"l1": float(1.5 * np.sqrt(L)), "l2": L}

    def init_state(self, y0):
        return y0, jnp.zeros_like(y0)

    def estimate(self, state):
        return state[0]

    def update(self, state, y, u, d, nominal, Ts):
        xhat, zeta = state
        eps = y - xhat
        phi = self.switching(eps)
        rate = nominal_rhs(nominal, xhat, u, jnp.zeros_like(d))
        xhat_next = xhat + Ts * (rate + self.l1 * sqrt_abs(eps) * phi + zeta)
        return xhat_next, zeta + Ts * self.l2 * phi
