"""Checks of a batch of teams against a config, before anything is compiled."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from .config import SimConfig
from .team import Team


def validate_team(teams: Team, cfg: SimConfig) -> None:
    """Raise ValueError naming the field if the batch's shapes or dtypes do not fit."""
    if not isinstance(teams, Team):
        raise ValueError(f"teams must be a Team batch, got {type(teams).__name__}")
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
    sigma = np.asarray(teams.noise_sigma)
    if not (np.all(np.isfinite(sigma)) and np.all(sigma >= 0)):
        raise ValueError("Team.noise_sigma must be finite and >= 0")
    surf = np.asarray(teams.surface)
    if not np.allclose(surf[:, -1], 1.0):
        raise ValueError(f"Team.surface[-1] must be 1 (cs_(rho-1) = 1), got {surf[:, -1]}")
