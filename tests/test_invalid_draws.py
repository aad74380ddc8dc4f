"""A random draw outside its admissible range is a per-run status, never a result that looks like
a robot's (issue 11: "invalid random draws are per-run status values"). The engine and the numpy
oracle decide it independently, from the model classes' declared ranges and the oracle's own
table."""

from __future__ import annotations

import re

import equinox as eqx
import jax.numpy as jnp
import numpy as np
import pytest

import mowr_jax as mj
from mowr_jax.engine.status import STATUS_NAMES, Status
from mowr_jax.paper.builder import EXAMPLE1, EXAMPLE2
from mowr_jax.randomize.distributions import Uniform
from mowr_jax.reference import simulate_numpy
from mowr_jax.reference.adapter import oracle_kwargs
from mowr_jax.studies import RandomFactor, Study, read_table, run_study


def _set(team, where, value):
    return eqx.tree_at(where, team, value)


# name: (builder of a valid team, the same team with one number made inadmissible)
CASES = {
    "plant wheel radius < 0 (one follower)": (
        EXAMPLE2, lambda t: _set(t, lambda t: t.plant.r, t.plant.r.at[1].set(-0.01))),
    "plant half-length 0": (EXAMPLE2, lambda t: _set(t, lambda t: t.plant.a, t.plant.a * 0)),
    "nominal wheel radius NaN": (
        EXAMPLE2, lambda t: _set(t, lambda t: t.nominal.r, jnp.asarray(jnp.nan))),
    "plant mass < 0 (omni3, physical)": (
        EXAMPLE1, lambda t: _set(t, lambda t: t.plant.M, -t.plant.M)),
    "plant friction < 0 (omni3)": (
        EXAMPLE1, lambda t: _set(t, lambda t: t.plant.Bv, -t.plant.Bv - 1.0)),
    "nominal gear ratio inf (omni3)": (
        EXAMPLE1, lambda t: _set(t, lambda t: t.nominal.l, jnp.asarray(jnp.inf))),
    "initial state NaN": (
        EXAMPLE2, lambda t: _set(t, lambda t: t.x0, t.x0.at[0, 0, 1].set(jnp.nan))),
    "noise sigma < 0": (
        EXAMPLE2, lambda t: _set(t, lambda t: t.noise_sigma, -t.noise_sigma - 1e-3)),
    # Example 2's graph: 0 -> 1, 0 -> 2, 1 -> 2, follower 0 pinned; each keeps the leader
    # reaching everyone (a NaN on the only path is invalid_graph, which comes first)
    "edge weight inf": (
        EXAMPLE2, lambda t: _set(t, lambda t: t.topology.adjacency,
                                 t.topology.adjacency.at[1, 0].set(jnp.inf))),
    "edge weight NaN (a second path remains)": (
        EXAMPLE2, lambda t: _set(t, lambda t: t.topology.adjacency,
                                 t.topology.adjacency.at[2, 1].set(jnp.nan))),
    "NaN where there is no edge": (
        EXAMPLE2, lambda t: _set(t, lambda t: t.topology.adjacency,
                                 t.topology.adjacency.at[0, 1].set(jnp.nan))),
    "pinning weight inf": (
        EXAMPLE2, lambda t: _set(t, lambda t: t.topology.pinning,
                                 t.topology.pinning.at[0].set(jnp.inf))),
}


@pytest.mark.filterwarnings("ignore::RuntimeWarning")  # the oracle computing with r < 0, NaN
@pytest.mark.parametrize("name", list(CASES))
def test_an_inadmissible_number_is_flagged_per_team_by_engine_and_oracle(name):
    make, spoil = CASES[name]
    good = make()
    teams = mj.stack_teams([good, spoil(good), good])
    cfg = mj.SimConfig(n_steps=50)
    result = mj.simulate(teams, cfg, invalid="status")
    expected = [Status.OK, Status.INVALID_PARAMETERS, Status.OK]
    np.testing.assert_array_equal(result.status, expected)
    ref = simulate_numpy(**oracle_kwargs(teams, cfg, record=False))
    np.testing.assert_array_equal(ref["status"], [int(s) for s in expected])
    # the good teams are untouched by their neighbour in the batch
    np.testing.assert_array_equal(result.metrics["iae"][[0, 2]],
                                  mj.simulate(mj.stack_teams([good, good]), cfg).metrics["iae"])


def test_a_link_dropout_probability_above_one_is_invalid():
    base = EXAMPLE2()
    team = _set(base, lambda t: t.topology, mj.graph.Topology(base.topology.adjacency,
                                                              base.topology.pinning, 0.1))
    teams = mj.stack_teams([team, _set(team, lambda t: t.topology.dropout, jnp.asarray(1.5))])
    cfg = mj.SimConfig(n_steps=20)
    result = mj.simulate(teams, cfg, invalid="status")
    np.testing.assert_array_equal(result.status, [Status.OK, Status.INVALID_PARAMETERS])
    ref = simulate_numpy(**oracle_kwargs(teams, cfg, record=False))
    np.testing.assert_array_equal(ref["status"], [0, 4])


def test_a_user_factor_drawing_negative_radii_gives_that_status_in_exactly_those_runs(tmp_path):
    """A user's RandomFactor scales every follower's wheel radius by U(-0.5, 1.5): a run is
    invalid iff some follower's factor is <= 0 (the recorded minimum says which), and summaries
    count those runs as failures."""
    from mowr_jax.studies.summary import summarize

    def scale_radius(team, v):
        return eqx.tree_at(lambda t: t.plant.r, team, team.plant.r * v)

    factor = RandomFactor("radius_scale", Uniform(-0.5, 1.5), apply=scale_radius,
                          shape=lambda t: (t.n_followers,),
                          record=lambda v: {"radius_scale_min": jnp.min(v)})
    study = Study(name="radius", description="user factor with an invalid support",
                  grid={"example": (2,), "controller": ("super_twisting",)},
                  random=[factor], teams_per_cell=12, horizon=0.02, seed=5)
    table, _ = read_table(run_study(study, str(tmp_path / "out"), chunk_size=8, quiet=True))
    invalid = table["radius_scale_min"].to_numpy() <= 0
    assert 0 < invalid.sum() < len(table)  # both kinds occur in this seed
    np.testing.assert_array_equal(table["status"].astype(str).to_numpy() == "invalid_parameters",
                                  invalid)
    assert set(table["status"].astype(str)) <= set(STATUS_NAMES.values())
    summary = summarize(table)
    assert float(summary["success"].iloc[0]) <= 1 - invalid.mean() + 1e-12


@pytest.mark.parametrize("name", ["plant wheel radius < 0 (one follower)", "noise sigma < 0",
                                  "initial state NaN", "plant mass < 0 (omni3, physical)"])
def test_a_batch_built_by_hand_is_refused_naming_the_field_value_and_team(name):
    """The same numbers in a batch a user built (simulate's default invalid='raise') are a
    mistake, refused before anything is compiled."""
    make, spoil = CASES[name]
    good = make()
    teams = mj.stack_teams([good, spoil(good), good])
    field = {"plant wheel radius < 0 (one follower)": "Team.plant.r must be finite and > 0, got "
             "[-0.01]", "noise sigma < 0": "Team.noise_sigma must be finite and >= 0",
             "initial state NaN": "Team.x0 must be finite, got [nan]",
             "plant mass < 0 (omni3, physical)": "Team.plant.M must be finite and > 0"}[name]
    with pytest.raises(ValueError, match=re.escape(field) + r".* in teams \[1\]"):
        mj.simulate(teams, mj.SimConfig(n_steps=10))
