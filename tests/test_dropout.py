"""Per-sample link dropout: engine vs the independent numpy oracle, the draws' rate, the
p = 0 limit, validation, and the study factor."""

from __future__ import annotations

import dataclasses

import equinox as eqx
import jax
import numpy as np
import pytest

from mowr_jax import random_streams as rs
from mowr_jax.commands.simulate_cmd import example_batch
from mowr_jax.controllers import LinearConsensus
from mowr_jax.engine import simulate, simulate_chunk
from mowr_jax.engine.step import LINK_STREAM
from mowr_jax.graph import Topology
from mowr_jax.paper.examples import default_config
from mowr_jax.reference import simulate_numpy
from mowr_jax.reference.adapter import oracle_kwargs
from mowr_jax.reference.numpy_random import lane_keys, link_uniforms

P_DROP = np.array([0.0, 0.2, 0.5, 0.8])


def _teams(p, drops=True, controller="super_twisting"):
    if controller == "linear_consensus":  # Example 2's team with the linear protocol, k = 5 / s
        _, teams = example_batch(2, "noise_disturbance", "super_twisting", len(p), 0)
        teams = eqx.tree_at(lambda x: x.controller, teams, LinearConsensus(np.full(len(p), 5.0)))
    else:
        _, teams = example_batch(2, "noise_disturbance", controller, len(p), 0)
    t = teams.topology
    return eqx.tree_at(lambda x: x.topology, teams,
                       Topology(t.adjacency, t.pinning, np.asarray(p, float), drops=drops))


@pytest.mark.parametrize("controller", ["super_twisting", "paper_hosm", "linear_consensus"])
def test_engine_matches_the_oracle_with_dropout(controller):
    """float64, 300 samples, p up to 0.8 (so followers that hear no one occur, checked below):
    every metric within rtol 1e-9 of the numpy oracle, on the fast and the vmap path."""
    teams = _teams(P_DROP, controller=controller)
    cfg = default_config(2, n_steps=300, dtype="float64", chunk_size=64)
    res = simulate(teams, cfg)  # (the suite runs with x64 enabled, tests/conftest.py)
    slow = simulate_chunk(teams, cfg, path="vmap")
    ref = simulate_numpy(**oracle_kwargs(teams, cfg, record=False))
    for name in ("iae", "itae", "final_error_rms", "control_energy", "chatter_tv_rate",
                 "observer_error_rms", "peak_control"):
        np.testing.assert_allclose(res.metrics[name], ref[name], rtol=1e-9, err_msg=name)
        np.testing.assert_allclose(np.asarray(slow[0][name]), ref[name], rtol=1e-9, err_msg=name)
    assert (res.status == 0).all()
    # the dropout changes the closed loop (p = 0.8 vs p = 0 differ) ...
    assert abs(res.metrics["chatter_tv_rate"][3] / res.metrics["chatter_tv_rate"][0] - 1) > 0.1
    # ... and the hold-the-rate branch (a follower hearing no one) was exercised
    seeds = np.asarray(teams.seeds, np.uint32)
    lanes = lane_keys(seeds, LINK_STREAM, 3 * 4)
    keep = np.stack([link_uniforms(seeds, lanes, k).reshape(4, 3, 4) >= P_DROP[:, None, None]
                     for k in range(300)])
    a = np.asarray(teams.topology.adjacency) > 0
    b = np.asarray(teams.topology.pinning) > 0
    heard = (keep[..., :3] & a[None]).any(-1) | (keep[..., 3] & b[None])
    assert (~heard[:, 3]).any() and heard[:, 0].all()


def test_zero_probability_equals_no_dropout_bit_for_bit():
    cfg = default_config(2, n_steps=200, dtype="float64", chunk_size=64)
    on = simulate(_teams(np.zeros(3), drops=True), cfg)
    off = simulate(_teams(np.zeros(3), drops=False), cfg)
    for name in on.metrics:
        np.testing.assert_array_equal(on.metrics[name], off.metrics[name], err_msg=name)


def test_drop_rate_is_the_probability():
    """Fraction of lost links over 4000 samples x 12 lanes x 8 teams against p: within 5
    binomial standard deviations (a failure chance ~1e-6 for a correct generator)."""
    seeds = np.asarray(jax.random.bits(jax.random.PRNGKey(1), (8, 2), np.uint32))
    lanes = jax.vmap(lambda s: rs.lane_keys(s, LINK_STREAM, 12))(seeds)
    steps = np.arange(4000)
    u = jax.vmap(lambda s, l: jax.vmap(lambda k: rs.first_uniforms(rs.step_key(s, k), l))(
        steps))(seeds, lanes)
    u = np.asarray(u)
    n = u.size
    for p in (0.05, 0.3, 0.7):
        rate = np.mean(u < p)
        assert abs(rate - p) < 5 * np.sqrt(p * (1 - p) / n), (p, rate)


def test_invalid_dropout_is_a_clear_error():
    with pytest.raises(ValueError, match=r"dropout is a probability per link and sample in \[0, 1\)"):
        Topology(np.zeros((1, 1)), np.ones(1), 1.0)
    teams = _teams(np.array([0.1, 0.2]), drops=True)
    bad = eqx.tree_at(lambda t: t.topology, teams, _teams(np.zeros(2), drops=False).topology)
    bad = eqx.tree_at(lambda t: t.topology.dropout, bad, np.array([0.1, 0.2]))
    cfg = default_config(2, n_steps=10, chunk_size=64)
    with pytest.raises(ValueError, match="drops is False"):
        simulate(bad, cfg)
    worse = eqx.tree_at(lambda t: t.topology.dropout, teams, np.array([0.1, -0.5]))
    with pytest.raises(ValueError, match=r"Team.topology.dropout .* got \[-0.5\]"):
        simulate(worse, cfg)


def test_study_factor_link_dropout(tmp_path):
    from mowr_jax.randomize.distributions import Uniform
    from mowr_jax.studies import Study, read_table, run_study

    study = Study(name="drop", description="d", grid={"example": (2,),
                  "controller": ("super_twisting",)}, random={"link_dropout": Uniform(0.0, 0.6)},
                  teams_per_cell=6, horizon=0.05, Ts=1e-3)
    table, _ = read_table(run_study(study, str(tmp_path), quiet=True))
    assert table.link_dropout.between(0.0, 0.6).all() and table.link_dropout.nunique() == 6
    assert (table.status == "ok").all()
    with pytest.raises(ValueError, match=r"'link_dropout' draws probabilities.*valid: \[0, 1\)"):
        dataclasses.replace(study, random={"link_dropout": Uniform(0.0, 1.0)})
