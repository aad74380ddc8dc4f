"""A team: every number that may differ between the teams of a batch, as one pytree.

Leaves of a single team (N followers, relative degree rho, C channels, M inputs):

=================  ======================  ==================================================
field              shape                   meaning
=================  ======================  ==================================================
plant              model, leaves (N, ...)  true robot of each follower (parameter errors)
nominal            model, leaves (...)     model the controller and observer use
topology           (N, N), (N,)            edge weights a_ij and pinning gains b_i
leader             (C,) each               reference generator (eq 4)
disturbance        (N, C) / (N, C, J)      matched disturbance d(t)
noise_sigma        (N, rho, C)             measurement-noise standard deviation
x0                 (N, rho, C)             follower initial states
controller         control protocol        gains (and switching width) per team
observer           observer                gains per team
surface            (rho,)                  sliding-surface coefficients cs, cs[-1] = 1
seeds              (2,) uint32             counter-based random-stream seeds
offset             (N, rho, C) or None     formation offset c_i: follower i tracks x0 + c_i
delay              LinkDelay or None       per-link communication delay (samples)
sensor             Sensor or None          measurement bias, resolution, dropout
actuator           ActuatorFaults or None  wheel faults from a time on
=================  ======================  ==================================================

The last four are off when None (no code in the time loop; docs/semantics.md, "Networked and
hardware effects"); a study that draws them sets them on its base team.

A *batch* is the same pytree with a leading team axis on every leaf (:func:`stack_teams`,
:func:`broadcast_team`). The kind of model, controller and observer is part of the pytree's
structure, so it is the same for all teams of a batch.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array

from .._checks import concrete
from ..actuators import ActuatorFaults
from ..controllers.protocol import AbstractProtocol
from ..disturbance import Disturbance
from ..graph import Topology
from ..leader import LeaderReference
from ..models.actuation import actuation_residuals, actuation_tolerance
from ..models.base import AbstractAgentModel
from ..network import LinkDelay
from ..observers.base import AbstractObserver
from ..sensors import Sensor


class Team(eqx.Module):
    plant: AbstractAgentModel
    nominal: AbstractAgentModel
    topology: Topology
    leader: LeaderReference
    disturbance: Disturbance
    noise_sigma: Array
    x0: Array
    controller: AbstractProtocol
    observer: AbstractObserver
    surface: Array
    seeds: Array
    offset: Array | None = None
    delay: LinkDelay | None = None
    sensor: Sensor | None = None
    actuator: ActuatorFaults | None = None

    @property
    def n_followers(self) -> int:
        return self.x0.shape[-3]


def make_team(*, nominal: AbstractAgentModel, topology: Topology, x0, controller,
              observer, leader: LeaderReference, plant: AbstractAgentModel | None = None,
              disturbance: Disturbance | None = None, noise_sigma=0.0, surface=None,
              seeds=(0, 0), offset=None, delay: LinkDelay | None = None,
              sensor: Sensor | None = None, actuator: ActuatorFaults | None = None) -> Team:
    """One team with defaults: the plant equals the nominal model for every follower, no
    disturbance, no noise, surface coefficients [1] (rho = 1) or binomial (rho > 1), no
    formation offset (``offset``: (N, rho, C), or (N, C) for rho = 1), no link delay, ideal
    sensors and actuators.

    Refuses (ValueError naming the model class and the residual) a nominal model or a follower's
    plant that cannot produce every commanded rate at that follower's initial state, i.e. with
    max |G(x) G^+(x) - I| above rounding (:mod:`mowr_jax.models.actuation`); checked only on
    concrete values, not under ``jit`` tracing."""
    rho, C = nominal.order, nominal.n_channels
    x0 = jnp.asarray(x0, dtype=float)
    n = topology.n_followers
    if x0.shape == (n, C) and rho == 1:
        x0 = x0[:, None, :]
    if x0.shape != (n, rho, C):
        raise ValueError(f"x0 must have shape (N, rho, C) = {(n, rho, C)} (or (N, C) for rho = 1),"
                         f" got {x0.shape}")
    check_actuation(nominal, plant, x0)
    if plant is None:
        plant = jax.tree_util.tree_map(lambda v: jnp.broadcast_to(v, (n,) + jnp.shape(v)), nominal)
    if disturbance is None:
        disturbance = Disturbance(n, C)
    if surface is None:  # (s + 1)^(rho-1) coefficients, lowest derivative first
        surface = np.polynomial.polynomial.polypow([1.0, 1.0], rho - 1)
    sigma = jnp.broadcast_to(jnp.asarray(noise_sigma, dtype=float), (n, rho, C))
    if offset is not None:
        offset = jnp.asarray(offset, dtype=float)
        if offset.shape == (n, C) and rho == 1:
            offset = offset[:, None, :]
        if offset.shape != (n, rho, C):
            raise ValueError(f"offset must have shape (N, rho, C) = {(n, rho, C)} (or (N, C) for "
                             f"rho = 1), got {offset.shape}")
    return Team(plant=plant, nominal=nominal, topology=topology, leader=leader,
                disturbance=disturbance, noise_sigma=sigma, x0=x0, controller=controller,
                observer=observer, surface=jnp.asarray(surface, dtype=float),
                seeds=jnp.asarray(seeds, dtype=jnp.uint32), offset=offset, delay=delay,
                sensor=sensor, actuator=actuator)


def check_actuation(nominal: AbstractAgentModel, plant: AbstractAgentModel | None,
                    x0) -> None:
    """Raise ValueError if the nominal model or a follower's plant (if given: leaves with a
    leading axis N) is not fully actuated at a follower's initial state x0[i] (x0 (N, rho, C))."""
    if any(concrete(leaf) is None for leaf in jax.tree_util.tree_leaves((nominal, plant, x0))):
        return  # traced: the values are not known here
    if any(jnp.shape(leaf)[:1] != x0.shape[:1] for leaf in jax.tree_util.tree_leaves(plant)):
        plant = None  # not one robot per follower: validate_team names the leaf
    tol = actuation_tolerance(jnp.result_type(x0))
    checks = [("nominal model", nominal, False)]
    if plant is not None:
        checks.append(("plant", plant, True))
    for who, model, per_follower in checks:
        res = np.asarray(actuation_residuals(model, x0, per_agent=per_follower))
        if not np.all(res <= tol):  # NaN fails too
            i = int(np.argmax(np.where(np.isnan(res), np.inf, res)))
            raise ValueError(
                f"{type(model).__name__} ({who}) cannot produce every commanded rate at the "
                f"initial state of follower {i}: max |G(x) G^+(x) - I| = {res[i]:.3g} > {tol:.1e}"
                f" (under-actuated, or right_inverse is not a right inverse of apply_input); "
                f"every controller realises its rate w through u = G^+(x)(w - F(x)), which "
                f"needs G(x) G^+(x) = I (docs/semantics.md, step 7)")


def stack_teams(teams: list[Team]) -> Team:
    """A batch from a list of teams of identical structure and shapes."""
    return jax.tree_util.tree_map(lambda *leaves: jnp.stack(leaves), *teams)


def broadcast_team(team: Team, n: int) -> Team:
    """A batch of n copies of one team."""
    return jax.tree_util.tree_map(lambda v: jnp.broadcast_to(v, (n,) + jnp.shape(v)), team)


def batch_size(teams: Team) -> int:
    return int(teams.seeds.shape[0])


def take_teams(teams: Team, index) -> Team:
    """Teams at `index` (an int, slice or index array) of a batch."""
    return jax.tree_util.tree_map(lambda v: v[index], teams)
