"""studies/sampling.py: when no random factor of a cell uses the controller
(``AbstractRandomFactor.uses_controller``), the batch's draws are compiled without it, one
program for every controller, and give the same arrays as the program that sees it."""

from __future__ import annotations

import math

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mowr_jax.randomize.distributions import Normal, RelativeError, Uniform
from mowr_jax.studies import (
    FaultLocation,
    FormationOffset,
    LinkDelays,
    PlantInputLimit,
    SensorBias,
    SensorDropout,
    Study,
    WheelFault,
    builtin_factors,
    fault_severity,
    sampling,
)
from mowr_jax.studies.factors import AbstractRandomFactor, RandomFactor

CONTROLLERS = ("smc1", "super_twisting")
# every built-in random factor but the controller's own (GainScale), with draws that change
# the team; fault_location needs a grid fault, so it has a study of its own
RANDOM = {"noise_scale": Uniform(0.5, 1.5), "disturbance_amp_scale": Uniform(0.5, 1.5),
          "disturbance_omega": Uniform(0.5, 2.0), "disturbance_phase": Uniform(0.0, 2 * math.pi),
          "param_error": RelativeError(0.1), "x0_offset": Normal(0.0, 0.1),
          "graph_density": Uniform(0.0, 0.5), "link_dropout": Uniform(0.0, 0.2),
          "leader_offset": Normal(0.0, 0.1), "leader_amp_scale": Uniform(0.5, 1.5),
          "link_delays": LinkDelays(5), "sensor_bias": SensorBias(Normal(0.0, 0.01)),
          "sensor_dropout": SensorDropout(Uniform(0.0, 0.2)),
          "formation_offset": FormationOffset(Uniform(-1.0, 1.0), channels=(0, 1)),
          "wheel_fault": WheelFault(Uniform(0.0, 5.0), Uniform(0.2, 0.9)),
          "plant_input_limit": PlantInputLimit(Uniform(5.0, 20.0))}
STUDIES = [
    Study(name="draws", description="d", grid={"example": (2,), "controller": CONTROLLERS},
          random=RANDOM, teams_per_cell=8, horizon=0.05),
    Study(name="loc", description="d", grid={"example": (2,), "controller": CONTROLLERS,
                                             "fault_severity": fault_severity((0.5,)),
                                             "fault_time": (1.0,)},
          random={"fault_location": FaultLocation()}, teams_per_cell=8, horizon=0.05),
]
KEYS = jax.vmap(lambda i: jax.random.fold_in(jax.random.PRNGKey(3), i))(jnp.arange(6))


def _cells(study):
    return [(study.base_team(c).team, tuple(study.cell_factors(c))) for c in study.cells()]


def _assert_same(a, b):
    assert jax.tree_util.tree_structure(a) == jax.tree_util.tree_structure(b)
    for x, y in zip(jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b)):
        assert np.asarray(x).dtype == np.asarray(y).dtype
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))


def test_every_built_in_factor_but_gain_scale_leaves_the_controller_alone():
    """The class of cases: a new built-in factor must say whether it uses the controller and,
    if it does not, appear in this module's draws."""
    built_in = {cls for cls in vars(builtin_factors).values() if isinstance(cls, type)
                and issubclass(cls, AbstractRandomFactor) and not cls.__name__.startswith("_")
                and cls.__module__ == builtin_factors.__name__}
    assert len(built_in) == 19
    assert {c for c in built_in if c.uses_controller} == {builtin_factors.GainScale}
    drawn = {type(f) for study in STUDIES for c in study.cells() for f in study.cell_factors(c)}
    assert built_in - drawn == {builtin_factors.GainScale}
    assert RandomFactor.uses_controller and AbstractRandomFactor.uses_controller  # the default


@pytest.mark.parametrize("study", STUDIES, ids=[s.name for s in STUDIES])
def test_draws_without_the_controller_are_those_with_it(study):
    for team, factors in _cells(study):
        assert not any(f.uses_controller for f in factors)
        _assert_same(sampling.perturb_batch(team, KEYS, factors),
                     sampling._perturb_batch(team, KEYS, factors))  # the program that sees it


def test_cells_that_differ_by_controller_share_one_program():
    traced = []

    class Counted(AbstractRandomFactor):
        """Adds a draw to the initial state, counting its traces."""

        name: str = "counted"
        uses_controller = False

        def sample(self, key, team):
            traced.append(type(team.controller).__name__)
            shift = jax.random.normal(key, (), team.x0.dtype)
            return eqx.tree_at(lambda t: t.x0, team, team.x0 + shift), {"counted": shift}

    study = Study(name="count", description="d", grid={"example": (2,), "controller": CONTROLLERS},
                  random={"counted": Counted()}, teams_per_cell=8, horizon=0.05)
    batches = [sampling.perturb_batch(team, KEYS, factors) for team, factors in _cells(study)]
    assert traced == ["_Withheld"]  # one trace for both controllers
    for (team, _), (batch, _) in zip(_cells(study), batches):
        assert type(batch.controller) is type(team.controller)
        for x, y in zip(jax.tree_util.tree_leaves(batch.controller),
                        jax.tree_util.tree_leaves(team.controller)):
            np.testing.assert_array_equal(np.asarray(x), np.broadcast_to(y, (6,) + np.shape(y)))


class _Reads(AbstractRandomFactor):
    name: str = "reads"
    uses_controller = False

    def sample(self, key, team):
        return team, {"k1": team.controller.k1}


class _Replaces(AbstractRandomFactor):
    name: str = "replaces"
    uses_controller = False

    def sample(self, key, team):
        return eqx.tree_at(lambda t: t.controller, team, jnp.zeros(()),
                           is_leaf=lambda x: x is sampling.WITHHELD), {}


def test_a_factor_that_says_it_leaves_the_controller_alone_but_uses_it_is_an_error():
    team, _ = _cells(STUDIES[0])[0]
    with pytest.raises(AttributeError, match=r"team.controller is withheld.*\.k1.*"
                                             r"uses_controller = True"):
        sampling.perturb_batch(team, KEYS, (_Reads(),))
    with pytest.raises(RuntimeError, match="uses_controller = False replaced team.controller"):
        sampling.perturb_batch(team, KEYS, (_Replaces(),))


class _Normalised(AbstractRandomFactor):
    """A user's factor whose change of the team goes through a reduction: an initial offset
    of 120 numbers scaled to an RMS of 0.05, recorded with its mean square."""

    name: str = "normalised"
    uses_controller = False

    def sample(self, key, team):
        raw = jax.random.normal(key, (120,), team.x0.dtype)
        mean_square = jnp.mean(raw**2)
        shift = 0.05 * raw[: team.x0.size].reshape(team.x0.shape) / jnp.sqrt(mean_square)
        return eqx.tree_at(lambda t: t.x0, team, team.x0 + shift), {"mean_square": mean_square}


def test_a_run_s_draws_are_the_same_bits_in_a_chunk_of_any_size():
    """XLA orders a reduction by the array's shape: a vmap over the chunk itself gave runs of
    a chunk of 5 other last bits than in a chunk of 70 (both the recorded mean square and the
    team it scaled). Blocks of DRAW_BLOCK runs: the same bits for every split of the runs."""
    study = Study(name="norm", description="d", grid={"example": (2,), "controller": ("smc1",)},
                  random=[_Normalised()], teams_per_cell=8, horizon=0.05)
    (team, factors), = _cells(study)
    keys = jax.vmap(lambda i: jax.random.fold_in(jax.random.PRNGKey(11), i))(jnp.arange(70))
    whole = jax.device_get(sampling.perturb_batch(team, keys, factors))
    for lo, hi in ((0, 5), (5, 21), (21, 70), (33, 34), (64, 70)):
        part = jax.device_get(sampling.perturb_batch(team, keys[lo:hi], factors))
        for x, y in zip(jax.tree_util.tree_leaves(whole), jax.tree_util.tree_leaves(part)):
            np.testing.assert_array_equal(np.asarray(x)[lo:hi], np.asarray(y))
    assert np.ptp(whole[1]["mean_square"]) > 0  # 70 different draws


def test_a_chunk_of_no_runs_is_refused():
    (team, factors), = _cells(Study(name="none", description="d",
                                    grid={"example": (2,), "controller": ("smc1",)},
                                    random=[_Normalised()], teams_per_cell=8, horizon=0.05))
    with pytest.raises(ValueError, match="no run keys"):
        sampling.perturb_batch(team, KEYS[:0], factors)
