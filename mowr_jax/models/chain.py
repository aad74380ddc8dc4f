"""The generic agent of eqs 1-3: a chain of rho integrators per channel.

    d/dt x[l] = x[l+1] (l < rho-1),   d/dt x[rho-1] = F(x) + g u + d
    F(x) = sum_l alpha[l] * x[l] + kappa * sgn(x[rho-1])   (per channel)

With alpha = kappa = 0 and g = 1 this is the pure single (rho = 1) or double (rho = 2)
integrator of the sliding-mode theory tests. Leaves: alpha (rho, C), kappa (C,), g (C,),
u_max (); static rho and C.
"""

from __future__ import annotations

import equinox as eqx
import jax.numpy as jnp
from jaxtyping import Array, ArrayLike

from .._checks import check_int_at_least, check_limit
from .._lanes import lead_sum
from .base import AbstractAgentModel


class IntegratorChain(AbstractAgentModel):
    """rho integrators per channel, C channels, one input per channel."""

    name = "integrator_chain"
    parameters = {"alpha": "real", "kappa": "real", "g": "positive"}
    alpha: Array
    kappa: Array
    g: Array
    u_max: Array
    rho: int = eqx.field(static=True)
    channels: int = eqx.field(static=True)

    def __init__(self, rho: int = 1, channels: int = 1, alpha: ArrayLike | None = None,
                 kappa: ArrayLike | None = None, g: ArrayLike | None = None,
                 u_max: ArrayLike = jnp.inf):
        check_int_at_least("IntegratorChain.rho", rho, 1)
        check_int_at_least("IntegratorChain.channels", channels, 1)
        self.rho, self.channels = rho, channels
        self.alpha = jnp.zeros((rho, channels)) if alpha is None else jnp.asarray(alpha)
        self.kappa = jnp.zeros((channels,)) if kappa is None else jnp.asarray(kappa)
        self.g = jnp.ones((channels,)) if g is None else jnp.asarray(g)
        self.u_max = jnp.asarray(u_max)

    def __check_init__(self):
        self.check_parameters()
        check_limit("IntegratorChain.u_max", self.u_max)

    @property
    def order(self) -> int:
        return self.rho

    @property
    def n_channels(self) -> int:
        return self.channels

    @property
    def n_inputs(self) -> int:
        return self.channels

    def drift(self, x):
        return lead_sum(self.alpha * x, (0,)) + self.kappa * jnp.sign(x[-1])

    def apply_input(self, x, u):
        return self.g * u

    def right_inverse(self, x, w):
        return w / self.g
