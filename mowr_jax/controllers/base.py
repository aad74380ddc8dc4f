"""Interface of a reaching law: the part of the controller that drives the sliding variable.

A reaching law maps the sliding variable ``z`` (shape (N, C): one per follower and channel) and
its sampled difference quotient ``zdot = (z_k - z_{k-1}) / Ts`` to the commanded rate
``v = dz/dt`` that the distributed equivalent control (:mod:`.equivalent`) then realises on the
nominal model. It is called once per sampling period; its internal state (integrators) is part
of the simulated state. Gains are array leaves (scalars or shape (C,), per team), so a batch can
sweep them without recompiling and ``jax.grad`` reaches them; ``switching`` is phi, the
sign function or a smooth replacement (:mod:`mowr_jax.switching`).
"""

from __future__ import annotations

import abc
from typing import ClassVar

import equinox as eqx
import jax.numpy as jnp
from jaxtyping import Array, ArrayLike, Float

from .._checks import check_nonnegative
from ..switching import AbstractSwitching, Sign


class AbstractReachingLaw(eqx.Module):
    switching: eqx.AbstractVar[AbstractSwitching]

    @abc.abstractmethod
    def init_state(self, z0: Float[Array, "N C"]):
        """Initial internal state (a pytree of arrays shaped like z0)."""

    @abc.abstractmethod
    def __call__(self, state, z: Float[Array, "N C"], zdot: Float[Array, "N C"], Ts):
        """(v, new_state): the commanded dz/dt for this sample."""


class AbstractTwoGainLaw(AbstractReachingLaw):
    """Shared fields, constructor and checks of the laws with gains k1, k2 >= 0."""

    k1: Array
    k2: Array
    switching: AbstractSwitching
    name: ClassVar[str]

    def __init__(self, k1: ArrayLike, k2: ArrayLike, switching: AbstractSwitching | None = None):
        self.k1, self.k2 = jnp.asarray(k1, dtype=float), jnp.asarray(k2, dtype=float)
        self.switching = Sign() if switching is None else switching

    def __check_init__(self):
        check_nonnegative(f"{self.name}.k1", self.k1)
        check_nonnegative(f"{self.name}.k2", self.k2)
