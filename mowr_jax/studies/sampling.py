"""Per-run random draws: a cell's base team perturbed by the study's random factors.

Every draw comes from the run's key ``fold_in(PRNGKey(seed), run_index)``, split per factor with
``fold_in(run_key, factor_id)``: a run's numbers depend on its index alone, not on the chunk it
is simulated in, the device count or the order, and adding a factor does not change the draws of
the others. The function is written for one run and vmapped over a chunk of run keys.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp

from ..engine.team import Team
from ..graph import Topology
from ..models import Mecanum4, Omni3Params
from ..random_streams import seeds_from_key
from ..randomize.graphs import random_topology

FACTOR_IDS = {"seeds": 0, "noise_scale": 1, "disturbance_amp_scale": 2, "disturbance_omega": 3,
              "disturbance_phase": 4, "param_error": 5, "x0_offset": 6, "graph": 7,
              "link_dropout": 8, "leader_offset": 9, "leader_amp_scale": 10}
_OMNI_PARAMS = ("M", "In", "b", "Bv", "Bvn", "Bw", "Cv", "Cvn", "Cw", "Ra", "r", "l", "Kt")
_MECANUM_PARAMS = ("a", "b", "r")


def _key(run_key, name):
    return jax.random.fold_in(run_key, FACTOR_IDS[name])


def _perturb_plant(plant, dist, key):
    """Every physical parameter of every follower times its own relative-error factor."""
    names = _OMNI_PARAMS if isinstance(plant, Omni3Params) else (
        _MECANUM_PARAMS if isinstance(plant, Mecanum4) else ())
    worst = jnp.zeros(())
    for i, name in enumerate(names):
        value = getattr(plant, name)
        factor = dist.sample(jax.random.fold_in(key, i), value.shape, value.dtype)
        worst = jnp.maximum(worst, jnp.max(jnp.abs(factor - 1)))
        plant = eqx.tree_at(lambda p, n=name: getattr(p, n), plant, value * factor)
    return plant, worst


def perturb(team: Team, run_key, random: dict):
    """(team, sampled values) for one run; `team` is the cell's base team (unbatched)."""
    sampled = {}
    team = eqx.tree_at(lambda t: t.seeds, team, seeds_from_key(_key(run_key, "seeds")))
    if "noise_scale" in random:
        s = random["noise_scale"].sample(_key(run_key, "noise_scale"), (), team.x0.dtype)
        team = eqx.tree_at(lambda t: t.noise_sigma, team, team.noise_sigma * s)
        sampled["noise_scale"] = s
    dist = team.disturbance
    if "disturbance_amp_scale" in random:
        s = random["disturbance_amp_scale"].sample(_key(run_key, "disturbance_amp_scale"), (),
                                                   team.x0.dtype)
        dist = eqx.tree_at(lambda d: (d.amp, d.step_amp, d.colored_sigma), dist,
                           (dist.amp * s, dist.step_amp * s, dist.colored_sigma * s))
        sampled["disturbance_amp_scale"] = s
    if "disturbance_omega" in random:
        w = random["disturbance_omega"].sample(_key(run_key, "disturbance_omega"), (),
                                               team.x0.dtype)
        dist = eqx.tree_at(lambda d: d.omega, dist, jnp.broadcast_to(w, dist.omega.shape))
        sampled["disturbance_omega"] = w
    if "disturbance_phase" in random:
        ph = random["disturbance_phase"].sample(_key(run_key, "disturbance_phase"),
                                                dist.phase.shape, team.x0.dtype)
        dist = eqx.tree_at(lambda d: d.phase, dist, ph)
    team = eqx.tree_at(lambda t: t.disturbance, team, dist)
    if "param_error" in random:
        plant, worst = _perturb_plant(team.plant, random["param_error"],
                                      _key(run_key, "param_error"))
        team = eqx.tree_at(lambda t: t.plant, team, plant)
        sampled["param_error_max"] = worst
    if "x0_offset" in random:
        off = random["x0_offset"].sample(_key(run_key, "x0_offset"), team.x0.shape, team.x0.dtype)
        team = eqx.tree_at(lambda t: t.x0, team, team.x0 + off)
        sampled["x0_offset_rms"] = jnp.sqrt(jnp.mean(off**2))
    if "graph_density" in random or "graph_extra_pin" in random:
        k = _key(run_key, "graph")
        density = random["graph_density"].sample(jax.random.fold_in(k, 1)) \
            if "graph_density" in random else 0.0
        extra = random["graph_extra_pin"].sample(jax.random.fold_in(k, 2)) \
            if "graph_extra_pin" in random else 0.0
        adjacency, pinning = random_topology(jax.random.fold_in(k, 0), team.n_followers,
                                             density, extra)
        topo = eqx.tree_at(lambda g: (g.adjacency, g.pinning), team.topology,
                           (adjacency.astype(team.x0.dtype), pinning.astype(team.x0.dtype)))
        team = eqx.tree_at(lambda t: t.topology, team, topo)
        sampled["graph_density"] = jnp.asarray(density, team.x0.dtype)
    if "leader_offset" in random:  # the leader's reference shifted per channel
        off = random["leader_offset"].sample(_key(run_key, "leader_offset"),
                                             team.leader.p0.shape, team.x0.dtype)
        team = eqx.tree_at(lambda t: t.leader.p0, team, team.leader.p0 + off)
        sampled["leader_offset_rms"] = jnp.sqrt(jnp.mean(off**2))
    if "leader_amp_scale" in random:  # the leader's sinusoidal reference scaled
        s = random["leader_amp_scale"].sample(_key(run_key, "leader_amp_scale"), (),
                                              team.x0.dtype)
        team = eqx.tree_at(lambda t: t.leader.amp, team, team.leader.amp * s)
        sampled["leader_amp_scale"] = s
    if "link_dropout" in random:  # per-sample link dropout at a per-run probability
        p = random["link_dropout"].sample(_key(run_key, "link_dropout"), (), team.x0.dtype)
        topo = team.topology
        team = eqx.tree_at(lambda t: t.topology, team,
                           Topology(topo.adjacency, topo.pinning, p, drops=True))
        sampled["link_dropout"] = p
    return team, sampled


@eqx.filter_jit
def perturb_batch(team: Team, run_keys, random: dict):
    """vmap of :func:`perturb` over a chunk of run keys; (batch of teams, sampled arrays).
    Compiled once per team structure and chunk size (the distributions are static)."""
    return jax.vmap(lambda k: perturb(team, k, random))(run_keys)
