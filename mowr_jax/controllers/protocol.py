r"""Interface of a distributed control protocol: what every follower's controller receives in one
sample and what it produces (docs/semantics.md, steps 2-7).

In sample k, follower i receives

- its own feed xi_i (rho, C): true state, measurement or observer estimate (``SimConfig.feed``);
- from each in-neighbour j of this sample's graph (a_ij(k) > 0): j's feed xi_j and the rate w_j
  (C,) that j broadcast at the previous sample (0 at k = 0);
- from the leader, only if pinned (b_i(k) > 0): its state x_0 (rho, C) and input
  r = d/dt x_0[rho-1] (C,);

and produces its input u_i (M,) and the rate w_i (C,) it broadcasts (the top-derivative rate it
commands). Its internal state (integrators, the previous sample) is part of the simulated state.

Formation offsets and communication delay (docs/semantics.md, "Networked and hardware
effects") change what follower i receives: its neighbours' feeds less their offsets, d samples
late. A protocol sees them through :meth:`Inbox.neighbourhood_error` and
:meth:`Inbox.rate_feedforward`, which are exact in every case, and declares it with
``link_aware = True``; the engine refuses offsets or delays for a protocol that does not (it
would read the undelayed rows of ``xi`` and silently ignore them).

Team-level form. A protocol is called once per team and sample on the whole team's
:class:`Inbox` (arrays with a leading follower axis N) and returns an :class:`Outbox`. What keeps
follower i local is the graph: it may combine row j only through a_ij(k) and the leader only
through b_i(k) (``Topology.neighbourhood_error`` and ``Topology.neighbour_sum`` do exactly
that). tests/test_control_structure.py checks this for every registered protocol. Code here is
per team and unbatched, and must keep the batch-last conventions of
:mod:`mowr_jax.models.base` (the engine's fast path runs it on arrays with a trailing team axis,
and evaluates its jaxpr elementwise: only elementwise arithmetic, small reductions over leading
axes and structural primitives; no tiny matmuls).

Gains are array leaves (scalar, (C,) or (N, C) per team), so a batch sweeps them without
recompiling and ``jax.grad`` reaches them. Class variables of every registered protocol:
``name`` (its key in ``mowr_jax.controllers.CONTROLLERS``), ``gain_names`` (its tunable numeric
gains, in order) and ``colour`` (its matplotlib colour in every plot).
"""

from __future__ import annotations

import abc
from typing import ClassVar

import equinox as eqx
from jaxtyping import Array, Float

from ..graph import Topology
from ..models.base import AbstractAgentModel


class Inbox(eqx.Module):
    """What the followers of one team receive in one sample (shapes per team)."""

    xi: Float[Array, "N rho C"]
    """Every follower's feed; row j reaches follower i only if a_ij(k) > 0."""
    w_prev: Float[Array, "N C"]
    """The rates broadcast at the previous sample (0 at k = 0); row j as for ``xi``."""
    x0: Float[Array, "rho C"]
    """The leader's state at t_k; reaches follower i only if b_i(k) > 0."""
    r: Float[Array, " C"]
    """The leader's input d/dt x0[rho-1] at t_k; as for ``x0``."""
    graph: Topology
    """This sample's graph: the team's, less the links lost to dropout."""
    surface: Float[Array, " rho"]
    """The team's sliding-surface coefficients cs (cs[rho-1] = 1): how the derivatives of the
    neighbourhood error are weighted into one variable z per channel."""
    offset: Float[Array, "N rho C"] | None = None
    """Formation offsets c_i (None: none): follower i tracks x0 + c_i."""
    xi_from: Float[Array, "N N rho C"] | None = None
    """With link delay: [i, j] is what follower i holds of j's broadcast (its feed less its
    offset, d_ij samples old). None without delay: row j of ``xi`` less its offset, now."""
    w_from: Float[Array, "N N C"] | None = None
    """With link delay: [i, j] is the rate j broadcast d_ij + 1 samples ago (else ``w_prev``)."""
    x0_at: Float[Array, "N rho C"] | None = None
    """With link delay: the leader's state as follower i receives it (else ``x0``)."""
    r_at: Float[Array, "N C"] | None = None
    """With link delay: the leader's input as follower i receives it (else ``r``)."""

    def own_broadcast(self) -> Float[Array, "N rho C"]:
        """Each follower's feed less its formation offset: what it compares with the others."""
        return self.xi if self.offset is None else self.xi - self.offset

    def neighbourhood_error(self) -> Float[Array, "N rho C"]:
        """e_i = sum_j a_ij (xi~_j - xi~_i) + b_i (x0 - xi~_i) on this sample's graph, with
        xi~ = xi - c and every received value as delivered (offsets, delays)."""
        own = self.own_broadcast()
        if self.xi_from is None:
            return self.graph.neighbourhood_error(own, self.x0)
        return self.graph.neighbourhood_error_received(own, self.xi_from, self.x0_at)

    def rate_feedforward(self) -> Float[Array, "N C"]:
        """sum_j a_ij w_j^prev + b_i r, each as delivered (the equivalent control's
        feed-forward of the neighbours' and the leader's rates)."""
        if self.w_from is None:
            return self.graph.neighbour_sum(self.w_prev) + self.graph.pinning[:, None] * \
                self.r[None, :]
        return self.graph.neighbour_sum_received(self.w_from) + \
            self.graph.pinning[:, None] * self.r_at


class Outbox(eqx.Module):
    """What the followers of one team produce in one sample."""

    u: Float[Array, "N M"]
    """Inputs applied over [t_k, t_k + Ts) (after the actuator limit)."""
    w: Float[Array, "N C"]
    """Rates broadcast to the out-neighbours (read by them at the next sample)."""
    z: Float[Array, "N C"]
    """The sliding variable z_i = sum_l cs_l e_i[l] of the fed neighbourhood error on this
    sample's graph (recorded as trace 'z'; the engine reuses it for the metrics when the feed is
    the true state and no link drops, so every protocol reports exactly this quantity)."""


class AbstractProtocol(eqx.Module):
    """A distributed control protocol (see the module docstring)."""

    name: ClassVar[str]
    gain_names: ClassVar[tuple[str, ...]]
    colour: ClassVar[str]
    link_aware: ClassVar[bool] = False
    """True if the protocol reads neighbours only through Inbox.neighbourhood_error and
    Inbox.rate_feedforward (so formation offsets and link delays reach it)."""
    gain_order: ClassVar[tuple[tuple[str, str], ...]] = ()
    """Pairs (a, b) of gains whose order is part of the law's structure: a > b (twisting's
    k1 > k2). A tuner keeps them ordered; the sufficient conditions may ask for more."""

    @abc.abstractmethod
    def initial_state(self, inbox: Inbox):
        """Internal state before sample 0 (a pytree of arrays), from the sample-0 inbox with the
        team's whole graph and no rates received yet."""

    @abc.abstractmethod
    def step(self, state, inbox: Inbox, nominal: AbstractAgentModel, Ts: float,
             k: Array) -> tuple[Outbox, object]:
        """(outbox, new state) of sample ``k`` (an int32 scalar); ``nominal`` is the team's
        nominal model in its prepared form, ``Ts`` the sampling period [s]."""

    @classmethod
    def design_gains(cls, *, C: float, p: float) -> dict[str, float]:
        """The gain design rule for a matched perturbation of dz/dt bounded by |p| <= p with
        rate |dp/dt| <= C (units of z/s and z/s^2): gain name -> Python float. A protocol
        without a rule (a user's, say) refuses: give its gains explicitly."""
        raise ValueError(f"controller {getattr(cls, 'name', cls.__name__)!r} has no gain "
                         f"design rule (design_gains); construct it with explicit gains")

    def sufficient_conditions(self, *, C: float, p: float) -> dict[str, bool]:
        """Known sufficient conditions of the protocol's convergence theorem for these bounds,
        label -> whether the (scalar) gains meet them; {} if the protocol has none (the
        default, e.g. for a user's protocol)."""
        return {}

    def gains(self) -> dict[str, Array]:
        """gain name -> leaf, in ``gain_names`` order."""
        return {n: getattr(self, n) for n in self.gain_names}
