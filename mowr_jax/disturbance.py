"""Matched disturbances d(t) per follower and channel (the d of eq 1).

    d_k = bias + step_amp [t_k >= step_time] + sum_j amp_j sin(omega_j t_k + phase_j) + colored_k

``colored`` is band-limited random noise: a stationary first-order (Ornstein-Uhlenbeck, exactly
discretised) process of standard deviation ``colored_sigma`` and corner frequency
``colored_omega`` [rad/s], driven by the counter-based normal draws of stream 1. The families
none / sinusoid / sum of sinusoids / step / band-limited random are all special cases of these
leaves (zeros switch a term off), so a batch can mix them without recompiling.

d is evaluated at the sampling instants and held over each sampling period (the plant sees it
piecewise constant); for the disturbance frequencies of interest omega T_s << 1 this differs from
the continuous signal by at most |d'| T_s. Units: those of d/dt x[rho-1] (m/s^2 or rad/s^2 for
the 3-wheel robot, m/s or rad/s for the Mecanum pose rates).
"""

from __future__ import annotations

import equinox as eqx
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, ArrayLike, Float

from ._checks import check_finite, check_nonnegative
from ._lanes import lead_sum


class Disturbance(eqx.Module):
    """Leaves bias, step_amp, step_time, colored_sigma, colored_omega: (N, C);
    amp, omega, phase: (N, C, J) for J sinusoids."""

    bias: Array
    step_amp: Array
    step_time: Array
    amp: Array
    omega: Array
    phase: Array
    colored_sigma: Array
    colored_omega: Array
    colored: bool = eqx.field(static=True)
    """Whether the band-limited random term exists (static: it costs a random draw per lane and
    sample). Set automatically when ``colored_sigma`` is given as a nonzero number."""

    def __init__(self, n_followers: int, n_channels: int, *, bias: ArrayLike = 0.0,
                 step_amp: ArrayLike = 0.0, step_time: ArrayLike = 0.0, amp: ArrayLike = 0.0,
                 omega: ArrayLike = 0.0, phase: ArrayLike = 0.0, colored_sigma: ArrayLike = 0.0,
                 colored_omega: ArrayLike = 1.0, n_sinusoids: int = 1,
                 colored: bool | None = None):
        nc, ncj = (n_followers, n_channels), (n_followers, n_channels, n_sinusoids)
        full = lambda v, shape: jnp.broadcast_to(jnp.asarray(v, dtype=float), shape)
        self.bias, self.step_amp, self.step_time = full(bias, nc), full(step_amp, nc), full(step_time, nc)
        self.amp, self.omega, self.phase = full(amp, ncj), full(omega, ncj), full(phase, ncj)
        self.colored_sigma, self.colored_omega = full(colored_sigma, nc), full(colored_omega, nc)
        self.colored = bool(np.any(np.asarray(colored_sigma) != 0)) if colored is None else colored

    def __check_init__(self):
        for name in ("bias", "step_amp", "step_time", "amp", "phase"):
            check_finite(f"Disturbance.{name}", getattr(self, name))
        check_nonnegative("Disturbance.omega", self.omega)
        check_nonnegative("Disturbance.colored_sigma", self.colored_sigma)
        check_nonnegative("Disturbance.colored_omega", self.colored_omega)

    def deterministic(self, t, sin_terms=None) -> Float[Array, "N C"]:
        """bias + step + sinusoids at time t. ``sin_terms`` = sin(omega t + phase), (N, C, J),
        if the caller tracks it by a rotation recurrence."""
        s = jnp.sin(self.omega * t + self.phase) if sin_terms is None else sin_terms
        step = jnp.where(t >= self.step_time, self.step_amp, 0.0)
        return self.bias + step + lead_sum(self.amp * s, (2,))
