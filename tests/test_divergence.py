"""A run is trusted only when it is: divergence relative to the run's scale, against the numpy
oracle; seeds without aliasing; horizons long enough for every metric (issue 11, section 1)."""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import mowr_jax as mj
from mowr_jax.engine.status import Status
from mowr_jax.paper.builder import EXAMPLE2
from mowr_jax.random_streams import check_seed, root_key
from mowr_jax.reference import simulate_numpy
from mowr_jax.reference.adapter import oracle_kwargs
from mowr_jax.studies import Study


def _wrong_sign():
    team = EXAMPLE2(controller="super_twisting")
    return eqx.tree_at(lambda t: (t.controller.k1, t.controller.k2), team,
                       (jnp.asarray(-1.5), jnp.asarray(-1.1)))


CASES = {  # name: (team, status, horizon samples)
    "wrong-sign gains": (_wrong_sign, Status.DIVERGED, 10_000),
    "k1 = k2 = 1e6": (lambda: EXAMPLE2(controller="paper_hosm", gains={"k1": 1e6, "k2": 1e6}),
                      Status.DIVERGED, 2_000),
    "nominal wheel radius 0": (lambda: eqx.tree_at(lambda t: t.nominal.r, EXAMPLE2(),
                                                   jnp.asarray(0.0)), Status.INVALID_PARAMETERS, 200),
    "plant wheel radius 0": (lambda: eqx.tree_at(lambda t: t.plant.r, EXAMPLE2(), jnp.zeros(3)),
                             Status.INVALID_PARAMETERS, 2_000),
    "default gains": (lambda: EXAMPLE2(controller="super_twisting"), Status.OK, 10_000),
}


@pytest.mark.filterwarnings("ignore:divide by zero:RuntimeWarning")  # the oracle at r = 0
@pytest.mark.parametrize("name", list(CASES))
def test_divergence_is_flagged_relative_to_the_run_and_matches_the_oracle(name):
    make, expected, steps = CASES[name]
    teams = mj.broadcast_team(make(), 2)
    cfg = mj.SimConfig(n_steps=steps)
    result = mj.simulate(teams, cfg, invalid="status")
    assert np.all(result.status == expected), (name, result.status)
    if name == "plant wheel radius 0":  # the robots cannot move: bounded, but not a robot
        assert not result.metrics["converged"].any()
        np.testing.assert_allclose(result.metrics["final_error_rms"], 2.95, rtol=0.01)
    ref = simulate_numpy(**oracle_kwargs(teams, cfg, record=False))
    assert np.all(ref["status"] == int(expected)), ref["status"]


def test_the_divergence_rule_is_configurable():
    teams = mj.broadcast_team(_wrong_sign(), 1)
    loose = mj.simulate(teams, mj.SimConfig(n_steps=10_000, divergence_factor=1e3))
    assert loose.status[0] == Status.OK and loose.metrics["final_error_rms"][0] > 100
    with pytest.raises(ValueError, match="divergence_factor must be a finite number > 0"):
        mj.SimConfig(divergence_factor=0.0)


def test_seeds_have_one_stream_each_and_earlier_seeds_keep_theirs():
    for s in (0, 1, 7, 2**32 - 1):
        np.testing.assert_array_equal(np.asarray(root_key(s)),
                                      np.asarray(jax.random.PRNGKey(s)))
    keys = {tuple(np.asarray(root_key(s)).tolist())
            for s in (0, 1, 2**32, 2**32 + 1, 2**63, 2**64 - 1)}
    assert len(keys) == 6
    for bad in (-1, 2**64, 1.5, True, "3"):
        with pytest.raises(ValueError, match=r"seed must be an integer in \[0, 2\^64 - 1\]"):
            check_seed(bad)
    with pytest.raises(ValueError, match=r"seed must be an integer in \[0, 2\^64 - 1\], got "
                                         "18446744073709551616"):
        Study(name="s", description="d", grid={}, seed=2**64, teams_per_cell=1, horizon=0.01)


def test_a_horizon_too_short_for_the_final_window_is_refused_everywhere():
    with pytest.raises(ValueError, match="is 4 samples of Ts = 0.001; at least 5"):
        Study(name="h", description="d", grid={}, teams_per_cell=1, horizon=0.004)
    from mowr_jax.tuning.worst_case import study_problem

    study = Study(name="h", description="d", grid={}, teams_per_cell=1, horizon=0.01)
    with pytest.raises(ValueError, match=r"horizon \(0.003\) is 3 samples"):
        study_problem(study, "paper_hosm", horizon=0.003)
    with pytest.raises(ValueError, match="must be a positive multiple of Ts"):
        study_problem(study, "paper_hosm", horizon=0.0105)
