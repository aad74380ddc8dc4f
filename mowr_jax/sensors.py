"""Sensor defects of each follower (docs/semantics.md, "Sensors"): a constant bias, a
resolution (quantisation) and measurement dropout.

``y_k = Q(x_k + bias + noise_sigma n_k)`` with ``Q`` rounding to multiples of ``resolution``
(0 = exact); in each sample k >= 1 a follower's sensor delivers nothing with probability
``dropout`` (random stream 3), and the follower then holds its last measurement.
"""

from __future__ import annotations

import equinox as eqx
import jax.numpy as jnp
from jaxtyping import Array, ArrayLike, Float

from ._checks import check_finite, check_nonnegative, concrete


class Sensor(eqx.Module):
    bias: Float[Array, "N rho C"]
    """Constant additive measurement bias (state units)."""
    resolution: Float[Array, "N rho C"]
    """Quantisation step q >= 0 of each measured element (0 = not quantised)."""
    dropout: Float[Array, ""]
    """Probability in [0, 1] that a follower's sensor delivers nothing in a sample."""

    def __init__(self, shape: tuple[int, int, int], *, bias: ArrayLike = 0.0,
                 resolution: ArrayLike = 0.0, dropout: ArrayLike = 0.0):
        """``shape`` = (N, rho, C) of the team's states; bias and resolution broadcast to it."""
        self.bias = jnp.broadcast_to(jnp.asarray(bias, dtype=float), shape)
        self.resolution = jnp.broadcast_to(jnp.asarray(resolution, dtype=float), shape)
        self.dropout = jnp.asarray(dropout, dtype=float)

    def __check_init__(self):
        check_finite("Sensor.bias", self.bias)
        check_nonnegative("Sensor.resolution", self.resolution)
        p = concrete(self.dropout)
        if p is not None and not ((p >= 0) & (p <= 1)).all():
            raise ValueError(f"Sensor.dropout is a probability per follower and sample in "
                             f"[0, 1], got {p.reshape(-1)[:4].tolist()}")
