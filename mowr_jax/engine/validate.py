"""Checks of a batch of teams against a config, before anything is compiled."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from ..controllers.protocol import AbstractProtocol
from ..models.base import AbstractAgentModel
from ..observers.base import AbstractObserver
from .config import SimConfig
from .team import Team


def validate_team(teams: Team, cfg: SimConfig) -> None:
    """Raise ValueError naming the field if the batch's shapes or dtypes do not fit."""
    if not isinstance(teams, Team):
        raise ValueError(f"teams must be a Team batch, got {type(teams).__name__}")
    for field, base in (("controller", AbstractProtocol), ("observer", AbstractObserver),
                        ("nominal", AbstractAgentModel), ("plant", AbstractAgentModel)):
        if not isinstance(getattr(teams, field), base):
            raise ValueError(f"Team.{field} must be a {base.__name__} (mowr_jax."
                             f"{base.__module__.split('.')[1]}), got "
                             f"{type(getattr(teams, field)).__name__}")
    if cfg.dtype == "float64" and not jax.config.jax_enable_x64:
        raise ValueError("SimConfig.dtype 'float64' needs jax.config.update('jax_enable_x64', "
                         "True) before any array is created (CLI: --float64)")
    if teams.seeds.ndim != 2 or teams.seeds.shape[-1] != 2:
        raise ValueError(f"Team.seeds must have shape (B, 2) (a batch), got {teams.seeds.shape}"
                         f"; build a batch with stack_teams or broadcast_team")
    b = teams.seeds.shape[0]
    if teams.seeds.dtype != jnp.uint32:
        raise ValueError(f"Team.seeds must be uint32, got {teams.seeds.dtype}")
    nominal = teams.nominal
    rho, c = nominal.order, nominal.n_channels
    if teams.x0.ndim != 4 or teams.x0.shape[0] != b or teams.x0.shape[2:] != (rho, c):
        raise ValueError(f"Team.x0 must have shape (B, N, rho, C) = ({b}, N, {rho}, {c}), got "
                         f"{teams.x0.shape}")
    n = teams.x0.shape[1]
    expect = {
        "topology.adjacency": (teams.topology.adjacency, (b, n, n)),
        "topology.pinning": (teams.topology.pinning, (b, n)),
        "topology.dropout": (teams.topology.dropout, (b,)),
        "noise_sigma": (teams.noise_sigma, (b, n, rho, c)),
        "surface": (teams.surface, (b, rho)),
        "leader.p0": (teams.leader.p0, (b, c)),
        "disturbance.bias": (teams.disturbance.bias, (b, n, c)),
    }
    for field, (value, shape) in expect.items():
        if tuple(value.shape) != shape:
            raise ValueError(f"Team.{field} must have shape {shape}, got {tuple(value.shape)}")
    for leaf_path, leaf in jax.tree_util.tree_leaves_with_path(teams.plant):
        if jnp.shape(leaf)[:2] != (b, n):
            raise ValueError(f"Team.plant{jax.tree_util.keystr(leaf_path)} must have leading "
                             f"axes (B, N) = ({b}, {n}) (one robot per follower), got "
                             f"{jnp.shape(leaf)}")
    j = teams.disturbance.amp.shape[-1] if teams.disturbance.amp.ndim == 4 else None
    for name in ("slope", "amp", "omega", "phase"):
        _expect_shape(f"leader.{name}", getattr(teams.leader, name), (b, c))
    for name in ("step_amp", "step_time", "colored_sigma", "colored_omega"):
        _expect_shape(f"disturbance.{name}", getattr(teams.disturbance, name), (b, n, c))
    for name in ("amp", "omega", "phase"):
        _expect_shape(f"disturbance.{name}", getattr(teams.disturbance, name), (b, n, c, j))
    # Gains: per team a scalar, one per channel (C,) or one per follower and channel (N, C).
    for part in ("controller", "observer"):
        for path, leaf in jax.tree_util.tree_leaves_with_path(getattr(teams, part)):
            shape = tuple(jnp.shape(leaf))
            try:
                ok = shape[:1] == (b,) and np.broadcast_shapes(shape[1:], (n, c)) == (n, c)
            except ValueError:
                ok = False
            if not ok:
                raise ValueError(f"Team.{part}{jax.tree_util.keystr(path)} must have shape (B,),"
                                 f" (B, C) or (B, N, C) = ({b},), ({b}, {c}) or ({b}, {n}, {c}),"
                                 f" got {shape}")
    # The nominal model has the per-robot shapes of the plant, without the follower axis.
    plant_leaves = jax.tree_util.tree_leaves_with_path(teams.plant)
    nominal_leaves = jax.tree_util.tree_leaves_with_path(teams.nominal)
    if len(plant_leaves) != len(nominal_leaves):
        raise ValueError("Team.plant and Team.nominal must be the same kind of model")
    for (path, nom), (_, pl) in zip(nominal_leaves, plant_leaves):
        want = (b,) + tuple(jnp.shape(pl))[2:]
        if tuple(jnp.shape(nom)) != want:
            raise ValueError(f"Team.nominal{jax.tree_util.keystr(path)} must have shape {want} "
                             f"(the plant's per-robot shape), got {tuple(jnp.shape(nom))}")
    # Numbers that are out of range for some teams (noise sigma < 0, a dropout probability
    # outside [0, 1], a non-finite x0 or model parameter) are per-team statuses, not errors: a
    # study's random factors draw them inside the batch (engine/status.py, admissible_draws).
    p_drop = np.asarray(teams.topology.dropout)
    if np.any(p_drop != 0) and not teams.topology.drops:
        raise ValueError("Team.topology.dropout is nonzero but the static flag "
                         "Topology.drops is False (build the Topology with drops=True)")
    _validate_networked_hardware(teams, b, n, rho, c)
    surf = np.asarray(teams.surface)
    if not np.allclose(surf[:, -1], 1.0):
        raise ValueError(f"Team.surface[-1] must be 1 (cs_(rho-1) = 1), got {surf[:, -1]}")


def _validate_networked_hardware(teams: Team, b: int, n: int, rho: int, c: int) -> None:
    """Shapes of the optional offset, delay, sensor and actuator fields; a protocol that cannot
    see offsets or delays is refused rather than silently ignoring them."""
    m = teams.nominal.n_inputs
    protocol = type(teams.controller)
    for field in ("offset", "delay"):
        if getattr(teams, field) is not None and not protocol.link_aware:
            raise ValueError(
                f"Team.{field} is set but the control protocol {protocol.__name__} is not "
                f"link_aware: it would ignore formation offsets and link delays (read the "
                f"neighbours through Inbox.neighbourhood_error / Inbox.rate_feedforward and set "
                f"link_aware = True; mowr_jax.controllers.protocol)")
    if teams.offset is not None:
        _expect_shape("offset", teams.offset, (b, n, rho, c))
    if teams.delay is not None:
        _expect_shape("delay.samples", teams.delay.samples, (b, n, n + 1))
        if not jnp.issubdtype(teams.delay.samples.dtype, jnp.integer):
            raise ValueError(f"Team.delay.samples must be integers (samples), got "
                             f"{teams.delay.samples.dtype}")
    if teams.sensor is not None:
        _expect_shape("sensor.bias", teams.sensor.bias, (b, n, rho, c))
        _expect_shape("sensor.resolution", teams.sensor.resolution, (b, n, rho, c))
        _expect_shape("sensor.dropout", teams.sensor.dropout, (b,))
    if teams.actuator is not None:
        _expect_shape("actuator.time", teams.actuator.time, (b, n))
        _expect_shape("actuator.effectiveness", teams.actuator.effectiveness, (b, n, m))
        _expect_shape("actuator.stuck", teams.actuator.stuck, (b, n, m))
        if not teams.actuator.sticks and np.any(np.asarray(teams.actuator.stuck) != 0):
            raise ValueError("Team.actuator.stuck is nonzero but the static flag "
                             "ActuatorFaults.sticks is False (build it with sticks=True)")
    limit = tuple(jnp.shape(teams.plant.u_max))
    if limit not in ((b, n), (b, n, m)):
        raise ValueError(f"Team.plant.u_max must have shape (B, N) or (B, N, M) = ({b}, {n}) "
                         f"or ({b}, {n}, {m}) (each follower's input limit), got {limit}")


def _expect_shape(field: str, value, shape) -> None:
    if tuple(jnp.shape(value)) != tuple(shape):
        raise ValueError(f"Team.{field} must have shape {tuple(shape)}, got "
                         f"{tuple(jnp.shape(value))}")
