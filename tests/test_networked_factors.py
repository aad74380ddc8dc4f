"""Study factors of the networked and hardware effects (issue 12): link delay, link dropout as a
grid factor, sensor bias / resolution / dropout, formation offsets, plant input limit, wheel
faults; the three shipped studies (network_robustness, actuator_faults, sensor_robustness).

Each factor at its neutral value reproduces the study without it bit for bit; each impossible
value is refused when the study is defined; draws are per run, independent of the chunk."""

from __future__ import annotations

import dataclasses
import math

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mowr_jax.metrics import METRIC_NAMES
from mowr_jax.randomize.distributions import Choice, Fixed, Normal, Uniform
from mowr_jax.studies import (
    FaultLocation,
    FormationOffset,
    LinkDelays,
    PlantInputLimit,
    SensorBias,
    SensorDropout,
    Study,
    WheelFault,
    fault_severity,
    fault_time,
    formation_radius,
    link_delay,
    link_dropout_p,
    load_study,
    plant_u_max,
    prepare_team,
    read_table,
    run_study,
    sensor_bias_size,
    sensor_resolution,
)
from mowr_jax.studies.factors import BUILTIN_KEY_IDS, key_id
from mowr_jax.studies.sampling import perturb_batch

SHIPPED = ("network_robustness", "actuator_faults", "sensor_robustness")
TEAMS, HORIZON = 4, 0.05
OTHER = {"disturbance_phase": Uniform(0.0, 2 * math.pi), "x0_offset": Normal(0.0, 0.1)}
CELL = {"example": (2,), "scenario": ("noise_disturbance",), "controller": ("smc1",)}


def _run(study, tmp_path, **kw):
    table, _ = read_table(run_study(study, str(tmp_path), quiet=True, **kw))
    return table


def _tiny(name, grid, random=None):
    """The shipped study `name` on the reference cell (Example 2, smc1) with `grid` for its own
    factors (neutral values first, so cell 0 is the neutral cell), 4 teams, 50 ms."""
    study = load_study(name)
    study.check()
    return dataclasses.replace(study, grid={**CELL, **grid},
                               random={**study.random, **(random or {})},
                               teams_per_cell=TEAMS, horizon=HORIZON)


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """The study without any of the new factors: the paper's Example 2 cell."""
    study = Study(name="reference", description="d", grid=CELL, random=OTHER,
                  teams_per_cell=TEAMS, horizon=HORIZON)
    return _run(study, tmp_path_factory.mktemp("reference"))


def _same_metrics(table, reference):
    rows = table.iloc[:TEAMS]
    np.testing.assert_array_equal(rows.run_index.to_numpy(), reference.run_index.to_numpy())
    for m in METRIC_NAMES:
        np.testing.assert_array_equal(rows[m].to_numpy(), reference[m].to_numpy(), err_msg=m)
    assert list(rows.status) == list(reference.status)


def _valid(table):
    assert not (table.status == "invalid_parameters").any()
    assert not (table.status == "invalid_graph").any()


# -- the shipped studies: they load, validate, run tiny, and their neutral cell is the reference

def test_network_robustness_neutral_cell_and_tiny_run(tmp_path):
    study = load_study("network_robustness")
    delay = study.grid_factor("link_delay")
    assert delay.values[0] == 0 and study.grid["link_dropout_p"][0] == 0.0
    tiny = _tiny("network_robustness", {"link_delay": delay, "link_dropout_p": (0.0, 0.3)})
    table = _run(tiny, tmp_path / "tiny")
    _valid(table)
    assert sorted(table.link_delay.unique()) == list(delay.values)
    # the reference has the study's circling leader (its base) and none of the new factors
    reference = _run(Study(name="reference", description="d", grid=CELL, random=OTHER,
                           base=study.base, teams_per_cell=TEAMS, horizon=HORIZON),
                     tmp_path / "reference")
    _same_metrics(table, reference)  # delay 0 (static max 40) and dropout 0 (code on)


def test_actuator_faults_neutral_cell_dead_wheel_and_tiny_run(reference, tmp_path):
    tiny = _tiny("actuator_faults",
                 {"fault_severity": (0.0, 1.0), "fault_time": (0.0, 0.02),
                  "plant_u_max": (math.inf,)})
    table = _run(tiny, tmp_path)
    _valid(table)
    assert table.fault_follower.between(0, 2).all() and table.fault_wheel.between(0, 3).all()
    _same_metrics(table, reference)  # severity 0: no fault; plant limit inf
    dead = table[(table.fault_severity == 1.0) & (table.fault_time == 0.0)]
    healthy = table[table.fault_severity == 0.0]
    assert len(dead) == TEAMS and np.isfinite(dead.final_error_rms).all()
    assert not np.array_equal(dead.final_error_rms.to_numpy(),
                              healthy.final_error_rms.to_numpy()[:TEAMS])


def test_sensor_robustness_neutral_cell_and_tiny_run(reference, tmp_path):
    tiny = _tiny("sensor_robustness",
                 {"sensor_bias_size": (0.0, 0.05), "sensor_resolution": (0.0, 0.01),
                  "formation_radius": (0.0,)},
                 random={"sensor_dropout": Fixed(0.0),
                         "formation_offset": FormationOffset(Fixed(0.0), channels=(0, 1))})
    table = _run(tiny, tmp_path)
    _valid(table)
    assert (table[table.sensor_bias_size == 0.0].sensor_bias_rms == 0).all()
    biased = table[table.sensor_bias_size == 0.05].sensor_bias_rms
    assert ((biased > 0) & (biased <= 0.05)).all()
    _same_metrics(table, reference)  # bias 0, resolution 0, dropout 0, offsets 0


def test_shipped_studies_fit_the_budget():
    """Full-scale sizes: at least 100 teams per cell, few compiled configurations."""
    for name in SHIPPED:
        study = load_study(name)
        study.check()
        configs = {(c["example"], c["controller"]) for c in study.cells()}
        assert study.teams_per_cell >= 100 and len(configs) <= 8
        assert len(study.cells()) * study.teams_per_cell <= 12_000


# -- random factors: neutral draws change nothing; draws per run, independent of the chunk

def _base_team(factors):
    study = Study(name="draws", description="d", grid=CELL, random=OTHER, teams_per_cell=8,
                  horizon=HORIZON)
    team = study.base_team(study.cells()[0]).team
    return prepare_team(team, factors), study


def _draws(team, factors, index):
    keys = jax.vmap(lambda i: jax.random.fold_in(jax.random.PRNGKey(0), i))(jnp.asarray(index))
    return perturb_batch(team, keys, tuple(factors))


NEUTRAL = (LinkDelays(Fixed(0.0), max_delay=10), SensorBias(Fixed(0.0)), SensorDropout(0.0),
           FormationOffset(Fixed(0.0)), WheelFault(Fixed(0.0), Fixed(0.0)),
           PlantInputLimit(Fixed(1e30)))


def test_neutral_random_factors_leave_the_team_unchanged():
    team, _ = _base_team(NEUTRAL)
    assert team.delay.max_delay == 10 and team.sensor is not None
    assert team.actuator is not None and team.offset is not None
    plain, _ = _draws(team, (), np.arange(3))
    drawn, rec = _draws(team, NEUTRAL[:-1], np.arange(3))
    # a fault of severity 0 is active from its time on with effectiveness 1 (the engine then
    # delivers 1 * u, bit for bit: the actuator_faults test's neutral cell), the rest is equal
    assert np.all(np.asarray(drawn.actuator.effectiveness) == 1)
    assert np.all(np.asarray(drawn.actuator.stuck) == 0)
    same = lambda t: eqx.tree_at(lambda t_: t_.actuator.time, t, plain.actuator.time)
    for a, b in zip(jax.tree_util.tree_leaves(plain), jax.tree_util.tree_leaves(same(drawn))):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    assert float(jnp.max(rec["sensor_bias_rms"])) == 0 and float(jnp.max(rec["link_delay_max"])) == 0
    _, rec = _draws(team, NEUTRAL[-1:], np.arange(3))  # a huge limit (Fixed cannot be inf)
    limit = np.asarray(rec["plant_u_max_min"])
    assert np.all(limit == np.asarray(1e30, limit.dtype))


RANDOM = (LinkDelays(5), SensorBias(Normal(0.0, 0.01)), SensorDropout(Uniform(0.0, 0.2)),
          FormationOffset(Uniform(-1.0, 1.0), channels=(0, 1)),
          WheelFault(Uniform(0.0, 5.0), Uniform(0.2, 0.9)), PlantInputLimit(Uniform(5.0, 20.0)))


def test_draws_are_per_run_and_independent_of_the_chunk():
    team, _ = _base_team(RANDOM)
    whole = _draws(team, RANDOM, np.arange(6))
    parts = [_draws(team, RANDOM, np.arange(6)[s]) for s in (slice(0, 4), slice(4, 6))]
    for i, (teams, rec) in enumerate(parts):
        rows = slice(0, 4) if i == 0 else slice(4, 6)
        for a, b in zip(jax.tree_util.tree_leaves(whole), jax.tree_util.tree_leaves((teams, rec))):
            np.testing.assert_array_equal(np.asarray(a)[rows], np.asarray(b))
    again = _draws(team, RANDOM, np.arange(6))
    for a, b in zip(jax.tree_util.tree_leaves(whole), jax.tree_util.tree_leaves(again)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    teams, rec = whole
    d = np.asarray(teams.delay.samples)
    assert d.min() >= 0 and d.max() <= 5 and len(np.unique(d)) > 1
    assert np.all(d[:, np.arange(3), np.arange(3)] == 0)  # no self delay
    off = np.asarray(teams.offset)
    assert np.all(off[:, :, :, 2] == 0) and np.all(np.abs(off[:, :, 0, :2]) <= 1)
    eff = np.asarray(teams.actuator.effectiveness)
    assert np.all((eff < 1).sum((1, 2)) == 1)  # one faulty wheel per run
    follower = np.asarray(rec["wheel_fault_follower"]).astype(int)
    t = np.asarray(teams.actuator.time)
    assert np.all(np.isfinite(t[np.arange(6), follower])) and np.isinf(t).sum() == 6 * 2
    p = np.asarray(teams.sensor.dropout)
    assert p.shape == (6,) and np.all((p >= 0) & (p <= 0.2)) and len(np.unique(p)) == 6
    limit = np.asarray(teams.plant.u_max)
    assert limit.shape == (6, 3) and np.all((limit >= 5) & (limit <= 20))
    assert np.allclose(np.asarray(rec["plant_u_max_min"]), limit.min(1))


def test_fault_location_moves_the_grid_fault():
    grid = fault_severity((0.5,))
    study = Study(name="loc", description="d", grid={**CELL, "fault_severity": grid,
                                                     "fault_time": (1.0,)},
                  random={"fault_location": FaultLocation()}, teams_per_cell=8,
                  horizon=HORIZON)
    cell = study.cells()[0]
    base = study.base_team(cell).team
    assert float(base.actuator.effectiveness[0, 0]) == 0.5 and np.all(base.actuator.time == 1.0)
    teams, rec = _draws(base, study.cell_factors(cell)[1:], np.arange(16))
    eff = np.asarray(teams.actuator.effectiveness)
    i, m = (np.asarray(rec[k]).astype(int) for k in ("fault_follower", "fault_wheel"))
    assert np.all(eff[np.arange(16), i, m] == 0.5) and np.all((eff < 1).sum((1, 2)) == 1)
    assert len(set(zip(i, m))) > 4  # spread over the followers and wheels


def test_new_factor_names_get_hashed_keys():
    names = ("link_delays", "plant_input_limit", "plant_input_limit_scale", "sensor_bias",
             "sensor_dropout", "formation_offset", "wheel_fault", "fault_location")
    ids = [key_id(n) for n in names]
    assert all(i >= 1024 for i in ids) and len(set(ids)) == len(ids)
    assert max(BUILTIN_KEY_IDS.values()) == 10 and key_id("link_dropout") == 8


# -- refusals: one-line ValueErrors naming the factor, the value and what is valid

@pytest.mark.parametrize("make, match", [
    (lambda: link_delay((0, -1)), "grid factor 'link_delay' has invalid value -1; valid: "
                                  "integers >= 0"),
    (lambda: link_delay((0, 12), max_delay=10), r"invalid value 12; valid: integers in "
                                                r"\[0, max_delay = 10\]"),
    (lambda: link_delay((1.5,)), "invalid value 1.5"),
    (lambda: link_delay((1,), max_delay=0), "invalid max_delay 0"),
    (lambda: LinkDelays(-2), "invalid largest delay -2"),
    (lambda: LinkDelays(Uniform(0, 12), max_delay=10), r"valid: delays in \[0, max_delay = 10\]"),
    (lambda: LinkDelays(Choice((-1, 2))), r"valid: delays in \[0"),
    (lambda: LinkDelays(Normal(0, 1)), "unbounded; give max_delay"),
    (lambda: link_dropout_p((0.2, 1.0)), r"'link_dropout_p' has invalid value 1.0; valid: "
                                         r"numbers in \[0, 1\)"),
    (lambda: SensorDropout(Uniform(0.0, 1.5)), r"'sensor_dropout' draws probabilities.*valid: "
                                               r"\[0, 1\]"),
    (lambda: sensor_resolution((0.0, -0.01)), "'sensor_resolution' has invalid value -0.01; "
                                              "valid: finite numbers >= 0"),
    (lambda: sensor_bias_size((-0.1,)), "'sensor_bias_size' has invalid value -0.1"),
    (lambda: fault_severity((0.5, 1.5)), r"'fault_severity' has invalid value 1.5; valid: "
                                         r"numbers in \[0, 1\]"),
    (lambda: fault_time((-1.0,)), "'fault_time' has invalid value -1.0; valid: times >= 0"),
    (lambda: WheelFault(Fixed(0.0), Uniform(0.0, 2.0)), r"severities.*valid: \[0, 1\]"),
    (lambda: WheelFault(Uniform(-1.0, 1.0), Fixed(0.5)), "valid: times >= 0 s"),
    (lambda: WheelFault(Fixed(0.0)), "needs a severity"),
    (lambda: WheelFault(Fixed(0.0), Fixed(1.0), mode="dead"), "mode 'dead' has no severity"),
    (lambda: WheelFault(Fixed(0.0), mode="broken"), "invalid mode 'broken'"),
    (lambda: WheelFault(Fixed(0.0), mode="dead", wheel=-1), "wheel must be an index >= 0"),
    (lambda: PlantInputLimit(Uniform(0.0, 1.0)), "'plant_input_limit' draws input limits"),
    (lambda: plant_u_max((0.0,)), "'plant_u_max' has invalid value 0.0; valid: numbers > 0"),
    (lambda: formation_radius((-1.0,)), "'formation_radius' has invalid value -1.0"),
    (lambda: FormationOffset(Fixed(0.0), channels=(0, 0)), "distinct channel indices"),
    (lambda: Study(name="s", description="d", grid=CELL, random={"sensor_dropout": 2.0}),
     r"Study s: random factor 'sensor_dropout'.*valid: \[0, 1\]"),
])
def test_impossible_values_are_refused_when_defined(make, match):
    with pytest.raises(ValueError, match=match) as err:
        make()
    assert "\n" not in str(err.value)


def _study(grid=None, random=None):
    return Study(name="s", description="d", grid={**CELL, **(grid or {})},
                 random=random or {}, teams_per_cell=2, horizon=HORIZON)


@pytest.mark.parametrize("grid, random, match", [
    ({"link_delay": link_delay((0, 2))}, {"link_delays": 5},
     "draws delays up to 5 samples, but the base team's static max_delay is 2"),
    ({}, {"wheel_fault": WheelFault(Fixed(1.0), mode="dead", wheel=4)},  # (a grid fault_time
     # with wheel_fault is refused: wheel_fault replaces it, tests/test_networked_hostile.py)
     "wheel 4 does not exist in this team"),
    ({}, {"plant_input_limit_scale": Uniform(0.5, 1.0)}, "has none \\(u_max = inf\\)"),
    ({"fault_severity": fault_severity((0.5,), wheel=3), "example": (1,)}, {},
     "wheel 3 does not exist in this team \\(Omni3Params"),
    ({"formation_radius": (0.0,)}, {"formation_offset": FormationOffset(Fixed(0.1), channels=(5,))},
     r"channels \[5\] do not exist"),
])
def test_factors_that_cannot_apply_are_refused_by_check(grid, random, match):
    with pytest.raises(ValueError, match=match) as err:
        _study(grid, random).check()
    assert "\n" not in str(err.value)


@pytest.mark.parametrize("random", [{"sensor_bias": Normal(0.0, 0.01)}, {"link_delays": 3},
                                    {"sensor_dropout": Uniform(0.0, 0.2)},
                                    {"link_dropout": Uniform(0.0, 0.3)}])
def test_a_random_factor_alone_switches_its_effect_on_in_the_base_team(random, tmp_path):
    """Without a grid factor that sets the field, the factor's ``prepare`` puts it on the
    cell's base team at its neutral value (Study.base_team), so every run has the base team's
    structure; the study checks and runs."""
    study = _study({}, random)
    study.check()
    table, _ = read_table(run_study(study, str(tmp_path / "out"), quiet=True))
    assert set(table["status"].astype(str)) == {"ok"}


def test_options_of_a_grid_factor_are_part_of_the_digest():
    """Two studies that differ only in an option a grid factor's function carries (the static
    maximum delay, the faulty wheel) must not share a digest, or --resume could mix them."""
    def digest(**grid):
        return _study(grid).digest()

    assert digest(link_delay=link_delay((0, 2), max_delay=5)) != \
        digest(link_delay=link_delay((0, 2), max_delay=10))
    assert digest(link_delay=link_delay((0, 2), max_delay=5)) == \
        digest(link_delay=link_delay((0, 2), max_delay=5))
    assert digest(fault_severity=fault_severity((0.5,), wheel=1)) != \
        digest(fault_severity=fault_severity((0.5,), wheel=2))


def test_the_markdown_summary_shows_every_grid_factor_of_the_study(tmp_path):
    """A study's own grid factors (not only the paper's columns) label the summary's rows:
    without them two cells would print as identical rows."""
    from mowr_jax.reports.study_summary import summary_markdown
    from mowr_jax.studies.summary import summarize

    study = _study({"fault_severity": (0.0, 0.5), "fault_time": (1.0,)})
    table, meta = read_table(run_study(study, str(tmp_path / "out"), quiet=True))
    text = summary_markdown(summarize(table, cell_columns=meta["cell_columns"]))
    head = text.splitlines()[0]
    assert "fault_severity" in head and "fault_time" in head
    rows = [line for line in text.splitlines()[2:] if line.startswith("|")]  # the table's
    assert len(rows) == 2 and len(set(rows)) == 2
