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

import equinox as eqx
from jaxtyping import Array, Float

from ..switching import AbstractSwitching


class AbstractReachingLaw(eqx.Module):
    switching: eqx.AbstractVar[AbstractSwitching]

    @abc.abstractmethod
    def init_state(self, z0: Float[Array, "N C"]):
        """Initial internal state (a pytree of arrays shaped like z0)."""

    @abc.abstractmethod
    def __call__(self, state, z: Float[Array, "N C"], zdot: Float[Array, "N C"], Ts):
        """(v, new_state): the commanded dz/dt for this sample."""
