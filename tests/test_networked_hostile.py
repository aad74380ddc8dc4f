"""Networked and hardware effects (issue 12), an independent hostile pass: user studies that
combine the effects in ways the other test files do not name, engine against the numpy oracle
on them, invariants (a fault after the horizon changes nothing bit for bit), and a regression
test for each defect this pass found:

- LinkDelays recorded its mean/max delay over the *base* graph's links when a random graph was
  drawn after it (silently wrong columns);
- a grid factor that sets a random factor (sensor_bias_size, param_error_size) silently
  replaced the study's own random factor of that name;
- WheelFault silently replaced the faults of the grid factors fault_severity / fault_time, and
  with FaultLocation one of the two was void or misrecorded;
- LinkDelay truncated non-integer delays (1.5 samples -> 1) silently;
- in float32 a fault time on a sample instant (Ts = 0.01, t_f = 0.1) started one sample late;
- and the grid factor fault_mode ("loss" / "stuck"), which was missing.
"""

from __future__ import annotations

import math

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import mowr_jax as mj
from mowr_jax.actuators import ActuatorFaults
from mowr_jax.engine.simulate import cast_floats
from mowr_jax.network import LinkDelay
from mowr_jax.paper.builder import EXAMPLE2
from mowr_jax.paper.examples import default_config
from mowr_jax.random_streams import root_key
from mowr_jax.randomize.distributions import Normal, RelativeError, Uniform
from mowr_jax.reference import simulate_numpy
from mowr_jax.reference.adapter import oracle_kwargs
from mowr_jax.studies import (
    FaultLocation,
    FormationOffset,
    LinkDelays,
    LinkDropout,
    ParameterError,
    PlantInputLimit,
    RandomGraph,
    SensorBias,
    SensorDropout,
    Study,
    WheelFault,
    fault_mode,
    fault_severity,
    fault_time,
    formation_radius,
    link_delay,
    sensor_resolution,
)
from mowr_jax.studies.sampling import perturb_batch

CELL2 = {"example": (2,), "controller": ("super_twisting",), "scenario": ("noise_disturbance",)}
NONE = lambda v: v is None  # noqa: E731


def _study(grid, random, horizon=0.1, teams=2, **kw):
    return Study(name="hostile", description="d", grid=grid, random=random,
                 teams_per_cell=teams, horizon=horizon, seed=7, **kw)


def _batch(study, cell=0, n=2, dtype=jnp.float64):
    """The runs 0..n-1 of a cell as the runner draws them (sampling.perturb_batch)."""
    cells = study.cells()
    built = study.base_team(cells[cell])
    cfg = study.cell_config(cells[cell], built)
    keys = jax.vmap(lambda i: jax.random.fold_in(root_key(study.seed), i))(np.arange(n))
    teams, sampled = perturb_batch(cast_floats(built.team, dtype), keys,
                                   study.cell_factors(cells[cell]))
    return teams, cfg, sampled


def _engine_matches_oracle(teams, cfg):
    cfg = cfg.replace(dtype="float64")
    result = mj.simulate(teams, cfg, invalid="status")
    ref = simulate_numpy(**oracle_kwargs(teams, cfg, record=False))
    np.testing.assert_array_equal(result.status, ref["status"])
    assert np.all(ref["status"] == 0), ref["status"]
    for metric, value in result.metrics.items():
        np.testing.assert_allclose(np.asarray(value, float), np.asarray(ref[metric], float),
                                   rtol=1e-8, atol=1e-12, err_msg=metric)
    return result, ref


# -- engine = oracle on combinations no other test names -------------------------------------
COMBINATIONS = {
    # per-link random delays on a random graph (drawn after the delays) with link dropout,
    # five Mecanum followers
    "delays-random-graph-dropout": (
        {**CELL2, "n_followers": (5,)},
        [LinkDelays(4), RandomGraph(Uniform(0.0, 0.6), Uniform(0.0, 0.5)),
         LinkDropout(Uniform(0.0, 0.3))]),
    # the 3-wheel robot: parameter errors, the plant's own limit and a loss of effectiveness
    "omni3-param-error-plant-limit-loss": (
        {"example": (1,), "controller": ("super_twisting",), "scenario": ("noise_disturbance",)},
        [ParameterError(RelativeError(0.3)), PlantInputLimit(Uniform(2.0, 4.0)),
         WheelFault(Uniform(0.0, 0.05), Uniform(0.3, 0.9))]),
    # sensor dropout + quantisation + bias with delayed links
    "sensor-dropout-quantised-biased-delayed": (
        {**CELL2, "controller": ("paper_hosm",), "sensor_resolution": sensor_resolution((0.004,))},
        [SensorBias(Uniform(-0.01, 0.01)), SensorDropout(Uniform(0.1, 0.5)), LinkDelays(3)]),
    # a formation circle plus drawn offsets, uniform delay, a circling leader, four followers,
    # a stuck wheel from a grid fault moved per run
    "formation-delay-moving-leader-stuck": (
        {**CELL2, "controller": ("smc1",), "n_followers": (4,),
         "formation_radius": formation_radius((0.5,)),
         "link_delay": link_delay((3,), max_delay=6), "fault_mode": fault_mode(("stuck",)),
         "fault_time": fault_time((0.04,))},
        [FormationOffset(Uniform(-0.1, 0.1), channels=(0, 1)), FaultLocation()]),
}
LEADER = {"leader": {"p0": (1.0, 0.5, 0.0), "amp": (0.5, 0.5, 0.0), "omega": (0.5, 0.5, 0.0),
                     "phase": (0.0, math.pi / 2, 0.0)}}


@pytest.mark.parametrize("name", list(COMBINATIONS))
def test_engine_matches_oracle_on_combined_effects(name):
    grid, random = COMBINATIONS[name]
    study = _study(grid, random, base=LEADER if "leader" in name else {})
    study.check()
    teams, cfg, _ = _batch(study)
    _engine_matches_oracle(teams, cfg)


# -- defect: the link-delay summary over the run's graph, whatever the factors' order ---------
@pytest.mark.parametrize("delays_first", [True, False])
def test_the_link_delay_summary_is_over_the_graph_of_the_run(delays_first):
    random = [LinkDelays(4), RandomGraph(Uniform(0.0, 0.6))]
    study = _study({**CELL2, "n_followers": (5,)}, random if delays_first else random[::-1],
                   horizon=0.01)
    teams, _, sampled = _batch(study, n=4, dtype=jnp.float32)
    d, a, p = (np.asarray(v) for v in (teams.delay.samples, teams.topology.adjacency,
                                       teams.topology.pinning))
    for b in range(4):
        links = np.concatenate([(a[b] > 0) & ~np.eye(5, dtype=bool), (p[b] > 0)[:, None]], 1)
        assert float(sampled["link_delay_mean"][b]) == pytest.approx(d[b][links].mean())
        assert float(sampled["link_delay_max"][b]) == d[b][links].max()


# -- defect: factors that silently voided one another are refused when defined ----------------
@pytest.mark.parametrize("grid, random, match", [
    ({"sensor_bias_size": (0.0, 0.05)}, {"sensor_bias": Normal(0.0, 0.01)},
     "grid factor 'sensor_bias_size' sets the random factor 'sensor_bias'"),
    ({"param_error_size": (0.0, 0.3)}, {"param_error": Uniform(0.5, 0.6)},
     "grid factor 'param_error_size' sets the random factor 'param_error'"),
    ({}, [WheelFault(Uniform(0.0, 0.01), mode="dead"), FaultLocation()],
     "'wheel_fault' and 'fault_location' both place the wheel fault"),
])
def test_factors_that_would_void_each_other_are_refused(grid, random, match):
    with pytest.raises(ValueError, match=match):
        _study({**CELL2, **grid}, random)


@pytest.mark.parametrize("grid", [{"fault_severity": (0.0, 0.5)}, {"fault_time": (0.02,)},
                                  {"fault_mode": ("stuck",)}])
def test_wheel_fault_over_the_grid_faults_is_refused(grid):
    study = _study({**CELL2, **grid}, [WheelFault(Uniform(0.0, 0.01), mode="dead")])
    with pytest.raises(ValueError, match="'wheel_fault' replaces the cell's wheel faults"):
        study.check()
    _study({**CELL2, "fault_time": (math.inf,)},  # never: nothing to replace
           [WheelFault(Uniform(0.0, 0.01), mode="dead")]).check()


# -- defect: non-integer delays --------------------------------------------------------------
def test_link_delays_must_be_whole_numbers_of_samples():
    with pytest.raises(ValueError, match=r"whole numbers of samples .*1\.5"):
        LinkDelay(np.full((3, 4), 1.5))
    with pytest.raises(ValueError, match="whole numbers"):
        LinkDelay(np.full((3, 4), np.nan), max_delay=2)
    assert LinkDelay(np.full((3, 4), 2.0)).max_delay == 2  # whole floats are fine
    with pytest.raises(ValueError, match="max_delay must be an integer >= 1, got 0"):
        LinkDelay(np.zeros((3, 4), int), max_delay=0)


# -- fault times: on a sample instant in float32, at and beyond the horizon's end -------------
def _faulty(times, *, stuck=False, n_steps=30, dtype="float32", Ts=0.01):
    team = EXAMPLE2(controller="super_twisting")
    n = team.n_followers
    teams = [eqx.tree_at(lambda t: t.actuator, team, ActuatorFaults.single(
        n, 4, follower=1, wheel=2, time=tf, stuck=stuck), is_leaf=NONE) for tf in times]
    cfg = default_config(2, n_steps=n_steps, dtype=dtype).replace(Ts=Ts)
    return mj.simulate(mj.stack_teams(teams), cfg), team, cfg


def test_a_fault_on_a_sample_instant_starts_at_that_sample_in_float32():
    """Ts = 0.01, t_f = 0.1 = sample 10: in float32 10 * 0.01 < 0.1, and the fault started at
    sample 11. Now t_f = 0.1 runs exactly as t_f = 0.095 (also sample 10), not as 0.105."""
    res, _, _ = _faulty((0.1, 0.095, 0.105))
    for metric, v in res.metrics.items():
        v = np.asarray(v, float)
        np.testing.assert_array_equal(v[0], v[1], err_msg=metric)
    assert res.metrics["iae"][0] != res.metrics["iae"][2]


@pytest.mark.parametrize("stuck", [False, True])
def test_a_fault_at_the_last_sample_or_after_the_horizon_changes_nothing(stuck):
    """A fault from the last sample on changes only x_K, which no metric reads; one at the
    horizon's end, beyond it or never: bit for bit the healthy run (metrics and status)."""
    K, Ts = 30, 0.01
    res, team, cfg = _faulty(((K - 1) * Ts, K * Ts, 1e9, math.inf, 0.0), stuck=stuck,
                             n_steps=K)
    healthy = mj.simulate(mj.stack_teams([team]), cfg)
    for metric, v in healthy.metrics.items():
        got = np.asarray(res.metrics[metric], float)
        np.testing.assert_array_equal(got[:4], np.repeat(np.asarray(v, float), 4),
                                      err_msg=metric)
    assert res.metrics["iae"][4] != healthy.metrics["iae"][0]  # the fault at 0 does act
    np.testing.assert_array_equal(res.status, 0)


# -- the grid factor fault_mode --------------------------------------------------------------
def test_fault_mode_values_are_checked():
    with pytest.raises(ValueError, match="grid factor 'fault_mode' has invalid value 'dead'"):
        fault_mode(("loss", "dead"))
    with pytest.raises(ValueError, match="wheel must be an index >= 0"):
        fault_mode(("stuck",), wheel=-1)
    study = _study({**CELL2, "fault_mode": fault_mode(("stuck",), wheel=4)}, {})
    with pytest.raises(ValueError, match="wheel 4 does not exist"):
        study.check()


def test_fault_mode_loss_is_neutral_and_stuck_ignores_the_severity():
    """'loss' without a severity is the healthy cell bit for bit (no stuck code compiled in);
    a stuck wheel is the same whatever the cell's severity."""
    grid = {**CELL2, "fault_severity": fault_severity((0.0, 0.5)),
            "fault_mode": fault_mode(("loss", "stuck")), "fault_time": fault_time((0.03,))}
    study = _study(grid, {}, horizon=0.06)
    cells = study.cells()
    runs = {}
    for c, cell in enumerate(cells):
        teams, cfg, _ = _batch(study, c, dtype=jnp.float32)
        assert teams.actuator.sticks == (cell["fault_mode"] == "stuck")
        runs[cell["fault_severity"], cell["fault_mode"]] = mj.simulate(teams, cfg)
    plain = _study(CELL2, {}, horizon=0.06)
    teams, cfg, _ = _batch(plain, dtype=jnp.float32)
    healthy = mj.simulate(teams, cfg)
    for metric, v in healthy.metrics.items():
        np.testing.assert_array_equal(runs[0.0, "loss"].metrics[metric], v, err_msg=metric)
        np.testing.assert_array_equal(runs[0.0, "stuck"].metrics[metric],
                                      runs[0.5, "stuck"].metrics[metric], err_msg=metric)
    iae = np.asarray(healthy.metrics["iae"])
    assert np.all(runs[0.5, "loss"].metrics["iae"] != iae)
    assert np.all(runs[0.0, "stuck"].metrics["iae"] != iae)


def test_a_stuck_grid_wheel_keeps_its_last_healthy_input():
    """fault_mode 'stuck' from t_f = 0.02 s (sample 20) on follower 1, wheel 2: the engine
    equals the oracle, and the wheel delivers what it delivered in sample 19 from then on,
    while the controller's command keeps changing."""
    grid = {**CELL2, "fault_mode": fault_mode(("stuck",), follower=1, wheel=2),
            "fault_time": fault_time((0.02,))}
    study = _study(grid, {}, horizon=0.06)
    teams, cfg, _ = _batch(study)
    cfg = cfg.replace(dtype="float64")
    _engine_matches_oracle(teams, cfg)
    ref = simulate_numpy(**oracle_kwargs(teams, cfg))
    delivered, command = ref["u_plant"][:, :, 1, 2], ref["u"][:, :, 1, 2]
    np.testing.assert_array_equal(delivered[:, 20:], np.repeat(delivered[:, 19:20], 40, 1))
    assert np.all(np.ptp(command[:, 20:], axis=1) > 0)
    np.testing.assert_array_equal(ref["u_plant"][:, :, 0], ref["u"][:, :, 0])  # healthy
