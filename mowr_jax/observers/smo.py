"""``smo``: first-order sliding-mode observer (Utkin; notes §3).

    xhat_{k+1} = xhat_k + Ts (rhs^(xhat_k, u_k, 0) + l1 phi(y_k - xhat_k))

With l1 above the bound on the model mismatch, the output error slides to an O(Ts) band;
with noisy y it passes the noise through sign-switching (choose phi = saturation to filter).
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, ArrayLike

from .._checks import check_nonnegative
from ..switching import AbstractSwitching, Sign
from .base import AbstractObserver, nominal_rhs


class SlidingModeObserver(AbstractObserver):
    name = "smo"
    gain_names = ("l1",)
    l1: Array
    switching: AbstractSwitching

    def __init__(self, l1: ArrayLike, switching: AbstractSwitching | None = None):
        self.l1 = jnp.asarray(l1, dtype=float)
        self.switching = Sign() if switching is None else switching

    def __check_init__(self):
        check_nonnegative("smo.l1", self.l1)

    @classmethod
    def design_gains(cls, *, L):
        """l1 = 1.5 sqrt(L): the super-twisting observer's proportional gain, so that ``smo``
        and ``sto`` are compared at the same injection level (a first-order observer strictly
        needs l1 above the mismatch itself, which the rate bound L does not give)."""
        return {"l1": float(1.5 * np.sqrt(L))}

    def init_state(self, y0):
        return y0

    def estimate(self, state):
        return state

    def update(self, xhat, y, u, d, nominal, Ts):
        rate = nominal_rhs(nominal, xhat, u, jnp.zeros_like(d))
        return xhat + Ts * (rate + self.l1 * self.switching(y - xhat))
