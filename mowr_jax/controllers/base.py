"""Reaching laws: the protocol "distributed equivalent control + reaching law" of the paper.

A reaching law maps the sliding variable ``z`` (shape (N, C): one per follower and channel) and
its sampled difference quotient ``zdot = (z_k - z_{k-1}) / Ts`` to the commanded rate
``v = dz/dt`` that the distributed equivalent control (:mod:`.equivalent`) then realises on the
nominal model. Every reaching law is therefore a complete :class:`~.protocol.AbstractProtocol`
(steps 3-7 of docs/semantics.md, in :meth:`AbstractReachingLaw.step`); a concrete law only
writes ``init_state`` and ``__call__``. It is called once per sampling period; its internal
state (integrators) is part of the simulated state. Gains are array leaves (scalars or shape
(C,), per team), so a batch can sweep them without recompiling and ``jax.grad`` reaches them;
``switching`` is phi, the sign function or a smooth replacement (:mod:`mowr_jax.switching`).
"""

from __future__ import annotations

import abc

import equinox as eqx
import jax.numpy as jnp
from jaxtyping import Array, ArrayLike, Float

from .._checks import check_nonnegative
from ..switching import AbstractSwitching, Sign
from .equivalent import control_input, desired_rate, sliding_variable
from .protocol import AbstractProtocol, Outbox


class AbstractReachingLaw(AbstractProtocol):
    switching: eqx.AbstractVar[AbstractSwitching]
    link_aware = True

    @abc.abstractmethod
    def init_state(self, z0: Float[Array, "N C"]):
        """Initial internal state (a pytree of arrays shaped like z0)."""

    @abc.abstractmethod
    def __call__(self, state, z: Float[Array, "N C"], zdot: Float[Array, "N C"], Ts):
        """(v, new_state): the commanded dz/dt for this sample."""

    # The protocol: the law's state plus z of the previous sample (for zdot).
    def initial_state(self, inbox):
        z0, _ = sliding_variable(inbox.neighbourhood_error(), inbox.surface)
        return self.init_state(z0), z0

    def step(self, state, inbox, nominal, Ts, k):
        law_state, z_prev = state
        # 3-4. neighbourhood error on this sample's graph, sliding variable, surface drift
        z, s_drift = sliding_variable(inbox.neighbourhood_error(), inbox.surface)
        # z_{-1} := z_0 exactly (not by recomputation, which can differ by an ulp and flip
        # sgn(zdot))
        zdot = jnp.where(k == 0, jnp.zeros_like(z), (z - z_prev) / Ts)
        # 5-7. reaching law, distributed equivalent control, input through G^+
        v, law_state = self(law_state, z, zdot, Ts)
        w = desired_rate(inbox.graph, inbox.w_prev, inbox.r, s_drift, v,
                         feedforward=inbox.rate_feedforward())
        u = control_input(nominal, inbox.xi, w)
        return Outbox(u=u, w=w, z=z), (law_state, z)


class AbstractTwoGainLaw(AbstractReachingLaw):
    """Shared fields, constructor and checks of the laws with gains k1, k2 >= 0."""

    k1: Array
    k2: Array
    switching: AbstractSwitching

    def __init__(self, k1: ArrayLike, k2: ArrayLike, switching: AbstractSwitching | None = None):
        self.k1, self.k2 = jnp.asarray(k1, dtype=float), jnp.asarray(k2, dtype=float)
        self.switching = Sign() if switching is None else switching

    def __check_init__(self):
        check_nonnegative(f"{self.name}.k1", self.k1)
        check_nonnegative(f"{self.name}.k2", self.k2)


def scalar(gain) -> float:
    """A scalar gain leaf as a Python float (sufficient conditions are stated for scalar gains;
    a per-channel gain raises, naming its shape)."""
    value = jnp.asarray(gain)
    if value.size != 1:
        raise ValueError(f"sufficient conditions need scalar gains, got shape {value.shape}")
    return float(value.reshape(()))
