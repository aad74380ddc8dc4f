"""The agent-model interface shared by every robot model.

An agent's state is an array ``x`` of shape ``(rho, C)``: ``rho`` is the relative degree (the
length of the integrator chain of eq 1-3) and ``C`` the number of channels; ``x[l, c]`` is the
``l``-th time derivative of channel ``c``. The input ``u`` has shape ``(M,)``. Every model is

    d/dt x[l]       = x[l+1]                     (l < rho - 1)
    d/dt x[rho-1]   = F(x) + G(x) u + d          (d: matched disturbance, shape (C,))

Models are written for ONE agent (unbatched) and are batched on the outside with ``vmap``; a
team's true plant holds one parameter set per follower (leading axis N), its nominal model one
set per team. Numeric parameters are array leaves, so ``jax.grad`` and ``vmap`` over parameter
draws work; structure (which variant, chain length) is static.

No tiny matrix products here: XLA's CPU backend is ~30x slower on 3x3 dots inside a scan than on
the same arithmetic written elementwise (see shared notes, performance.md), so products with
small matrices are written as broadcast-multiply-and-sum.

Batch-last convention. The engine runs these per-agent functions on arrays that carry an extra
*trailing* team axis (so that the team axis is the vectorised, contiguous one). Code here
therefore indexes, stacks and reduces only over leading axes counted from the front (``x[0, 2]``,
``axis=0``), inserts broadcast axes explicitly in front of the trailing ones (``v[None]``), and
never reshapes: the same function then works unbatched and batch-last.
"""

from __future__ import annotations

import abc
from typing import ClassVar

import equinox as eqx
import jax.numpy as jnp
from jaxtyping import Array, Float

from .._checks import check_finite, check_nonnegative, check_positive
from .._lanes import lead_sum

PARAMETER_RANGES = {"positive": check_positive, "nonnegative": check_nonnegative,
                    "real": check_finite}
"""Admissible range of an uncertain physical parameter (``parameters`` of a model class) ->
its check: "positive" must stay > 0, "nonnegative" >= 0, "real" finite."""


def matvec(mat: Float[Array, "m n"], vec: Float[Array, " n"]) -> Float[Array, " m"]:
    """mat @ vec as an elementwise multiply and a sum (no dot_general); batch-last safe."""
    return lead_sum(mat * vec[None], (1,))


class AbstractAgentModel(eqx.Module):
    """One robot (or generic agent): dimensions, drift F, input map G and its right inverse.

    Class variables of the registered models (``mowr_jax.models.MODELS``): ``name``, the registry
    key, and ``parameters``, the uncertain physical parameter leaves IN ORDER, each mapped to its
    admissible range (a key of :data:`PARAMETER_RANGES`). The order is part of reproducibility:
    a study derives one random key per parameter from it. A user's model may leave both out.
    """

    name: ClassVar[str]
    parameters: ClassVar[dict[str, str]] = {}

    u_max: eqx.AbstractVar[Array]
    """Actuator limit: |u_m| <= u_max (same units as u); +inf for none."""

    def __getattr__(self, name: str):
        # only for attributes that ordinary lookup did not find: a user's model that never
        # sets u_max gets Equinox's "Field 'u_max' was not initialized" with this as its cause
        if name == "u_max":
            raise AttributeError(
                f"{type(self).__name__}.u_max is not set: every agent model has an actuator "
                f"limit |u_m| <= u_max (same units as u); set self.u_max = jnp.inf in "
                f"__init__ for no limit, or the limit (a scalar or one per input)")
        raise AttributeError(f"{type(self).__name__!r} object has no attribute {name!r}")

    @property
    @abc.abstractmethod
    def order(self) -> int:
        """Relative degree rho (1 for the velocity and kinematic robot models)."""

    @property
    @abc.abstractmethod
    def n_channels(self) -> int:
        """Number of channels C."""

    @property
    @abc.abstractmethod
    def n_inputs(self) -> int:
        """Number of inputs M."""

    @abc.abstractmethod
    def drift(self, x: Float[Array, "rho C"]) -> Float[Array, " C"]:
        """F(x): the input-free part of d/dt x[rho-1]."""

    @abc.abstractmethod
    def apply_input(self, x: Float[Array, "rho C"], u: Float[Array, " M"]) -> Float[Array, " C"]:
        """G(x) u."""

    @abc.abstractmethod
    def right_inverse(self, x: Float[Array, "rho C"], w: Float[Array, " C"]) -> Float[Array, " M"]:
        """G(x)^+ w, with G(x) G(x)^+ = I_C: the input that produces the rate w (no drift)."""

    def check_parameters(self) -> None:
        """Raise ValueError naming the field if a concrete parameter leaves its range."""
        for field, admissible in self.parameters.items():
            PARAMETER_RANGES[admissible](f"{type(self).__name__}.{field}", getattr(self, field))

    def prepare(self) -> AbstractAgentModel:
        """The form used inside the time loop (e.g. physical parameters -> matrices). Called once
        per team inside ``jit``, so derived quantities stay differentiable and per-team."""
        return self

    def rhs(self, x: Float[Array, "rho C"], u: Float[Array, " M"], d: Float[Array, " C"]):
        """d/dt x for the chain above, shape (rho, C)."""
        top = self.drift(x) + self.apply_input(x, u) + d
        if self.order == 1:  # no concatenate in the common case (slow in XLA CPU loops)
            return top[None]
        return jnp.concatenate([x[1:], top[None]], axis=0)
