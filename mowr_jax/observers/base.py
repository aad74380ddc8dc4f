"""Interface of a state observer (paper §4, eq 14; notes §3).

Every follower runs its own observer on its own measurement y_i = x_i + noise (full state
measured, shape (rho, C)) and the input it applied. Observers update once per sampling period by
explicit Euler at Ts; their state is part of the simulated state. ``rhs^`` is the nominal model's
chain right-hand side. Shapes: y, xhat (N, rho, C); u (N, M); d (N, C).

Class variables of every registered observer: ``name`` (its key in
``mowr_jax.observers.OBSERVERS``) and ``gain_names`` (its tunable numeric gains, in order).
"""

from __future__ import annotations

import abc
from typing import ClassVar

import equinox as eqx
import jax
from jaxtyping import Array, Float

from ..models.base import AbstractAgentModel


def nominal_rhs(nominal: AbstractAgentModel, x, u, d):
    """rhs^(x, u, d) for every follower, shape (N, rho, C)."""
    return jax.vmap(nominal.rhs)(x, u, d)


class AbstractObserver(eqx.Module):
    name: ClassVar[str]
    gain_names: ClassVar[tuple[str, ...]]

    @classmethod
    @abc.abstractmethod
    def design_gains(cls, *, L: float) -> dict[str, float]:
        """The gain design rule for a lumped mismatch (disturbance plus model error) whose rate
        is bounded by L [state/s^2]: gain name -> Python float."""

    @abc.abstractmethod
    def init_state(self, y0: Float[Array, "N rho C"]):
        """Initial observer state; the estimate starts at the first measurement."""

    @abc.abstractmethod
    def estimate(self, state) -> Float[Array, "N rho C"]:
        """x^ held by the state."""

    @abc.abstractmethod
    def update(self, state, y, u, d, nominal: AbstractAgentModel, Ts):
        """State at the next sample."""
