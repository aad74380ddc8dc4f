"""Every invalid user input raises a clear ValueError (naming the field and the value) BEFORE
anything is compiled.

"Before compiling" is enforced, not assumed: an autouse fixture replaces the engine's compiled
entry point ``simulate_chunk`` (as looked up by ``mowr_jax.engine.simulate.simulate``) with a stub
that records the call and raises ``_Compiled`` (not a ValueError). An input that is only caught
while tracing or after running therefore fails the ``pytest.raises(ValueError)`` below, and
``test_stub_intercepts_valid_batch`` proves the stub is really on the call path.
"""

from __future__ import annotations

import importlib

import equinox as eqx
import jax.numpy as jnp
import numpy as np
import pytest

from mowr_jax.controllers import make_controller
from mowr_jax.disturbance import Disturbance
from mowr_jax.engine import SimConfig, broadcast_team
from mowr_jax.leader import LeaderReference
from mowr_jax.models import TABLE1, Omni3Params
from mowr_jax.observers import make_observer
from mowr_jax.paper.examples import build_team, example_spec
from mowr_jax.switching import Saturation, Tanh, make_switching

# mowr_jax.engine re-exports the function `simulate` under the submodule's name, so the module
# itself is fetched from sys.modules
SIM_MODULE = importlib.import_module("mowr_jax.engine.simulate")


class _Compiled(Exception):
    """Raised by the stub: the engine got as far as calling the compiled function."""


@pytest.fixture(autouse=True)
def no_compile(monkeypatch):
    calls = []

    def stub(*args, **kwargs):
        calls.append((args, kwargs))
        raise _Compiled("simulate_chunk was called: the input reached the compiled engine")

    monkeypatch.setattr(SIM_MODULE, "simulate_chunk", stub)
    return calls


@pytest.fixture(scope="module")
def teams():
    """A valid batch: 2 teams of Example 2 (3 Mecanum followers, rho = 1, C = 3)."""
    return broadcast_team(build_team(example_spec(2)), 2)


CFG = SimConfig(n_steps=10)


def _raises(fn, *fragments):
    """fn() raises ValueError whose message contains every fragment; returns the message."""
    with pytest.raises(ValueError) as err:
        fn()
    msg = str(err.value)
    for fragment in fragments:
        assert fragment in msg, f"{fragment!r} not in {msg!r}"
    return msg


def test_stub_intercepts_valid_batch(teams, no_compile):
    with pytest.raises(_Compiled):
        SIM_MODULE.simulate(teams, CFG)
    assert len(no_compile) == 1


# ------------------------------------------------------------------ SimConfig
@pytest.mark.parametrize("kwargs, fragments", [
    (dict(Ts=0), ["SimConfig.Ts", "got 0"]),
    (dict(Ts=-1e-3), ["SimConfig.Ts", "-0.001"]),
    (dict(Ts=float("nan")), ["SimConfig.Ts", "nan"]),
    (dict(Ts=float("inf")), ["SimConfig.Ts", "inf"]),
    (dict(substeps=0), ["SimConfig.substeps", ">= 1", "got 0"]),
    (dict(n_steps=0), ["SimConfig.n_steps", ">= 1", "got 0"]),
    (dict(n_steps=2.5), ["SimConfig.n_steps", "2.5"]),
    (dict(chunk_size=0), ["SimConfig.chunk_size", "got 0"]),
    (dict(solver="nope"), ["SimConfig.solver", "'nope'", "euler", "rk4", "tsit5"]),
    (dict(feed="nope"), ["SimConfig.feed", "'nope'", "observer", "measurement", "true"]),
    (dict(dtype="float16"), ["SimConfig.dtype", "'float16'", "float32", "float64"]),
    (dict(n_steps=10, record_every=3), ["record_every", "(3)", "n_steps", "(10)"]),
    (dict(record_every=-1), ["SimConfig.record_every", "-1"]),
    (dict(eps_consensus=0.0), ["SimConfig.eps_consensus", "0.0"]),
    (dict(f_cut=-5.0), ["SimConfig.f_cut", "-5.0"]),
    (dict(record_teams=[0]), ["SimConfig.record_teams", "[0]"]),
], ids=lambda v: str(v) if isinstance(v, dict) else "")
def test_simconfig_rejects(kwargs, fragments, no_compile):
    _raises(lambda: SimConfig(**kwargs), *fragments)
    assert no_compile == []


def test_valid_simconfig_accepted():
    cfg = SimConfig(Ts=2e-3, n_steps=12, record_every=4, solver="rk4", feed="true")
    assert cfg.horizon == pytest.approx(0.024)


# ------------------------------------------------------------------ controllers, observers
def test_unknown_controller_names_the_choices():
    msg = _raises(lambda: make_controller("nope"), "'nope'")
    for name in ("paper_hosm", "twisting", "super_twisting", "smc1", "pid"):
        assert name in msg


def test_unknown_observer_names_the_choices():
    msg = _raises(lambda: make_observer("nope"), "'nope'")
    for name in ("paper", "smo", "sto"):
        assert name in msg


@pytest.mark.parametrize("name, gains, field, value", [
    ("paper_hosm", dict(k1=-1.0, k2=0.5), "paper_hosm.k1", "-1.0"),
    ("paper_hosm", dict(k1=1.0, k2=-0.5), "paper_hosm.k2", "-0.5"),
    ("twisting", dict(k1=6.0, k2=-3.0), "twisting.k2", "-3.0"),
    ("super_twisting", dict(k1=-2.0, k2=2.0), "super_twisting.k1", "-2.0"),
    ("smc1", dict(k1=-1.5), "smc1.k1", "-1.5"),
    ("pid", dict(ki=-0.25), "pid.ki", "-0.25"),
    ("pid", dict(kd=float("nan")), "pid.kd", "nan"),
])
def test_negative_controller_gains(name, gains, field, value):
    _raises(lambda: make_controller(name, **gains), field, value)


@pytest.mark.parametrize("name, gains, field, value", [
    ("smo", dict(l1=-2.0), "smo.l1", "-2.0"),
    ("sto", dict(l1=4.0, l2=-8.0), "sto.l2", "-8.0"),
])
def test_negative_observer_gains(name, gains, field, value):
    _raises(lambda: make_observer(name, **gains), field, value)


def test_unknown_gain_names_rejected():
    _raises(lambda: make_controller("smc1", k1=1.0, k9=2.0), "smc1", "k9")
    _raises(lambda: make_observer("smo", l1=1.0, l3=2.0), "smo", "l3")


@pytest.mark.parametrize("build, fragments", [
    (lambda: Saturation(0), ["Saturation.width", "got 0"]),
    (lambda: Saturation(-0.1), ["Saturation.width", "-0.1"]),
    (lambda: Tanh(float("nan")), ["Tanh.width", "nan"]),
    (lambda: make_switching("sat"), ["'sat'", "width", "None"]),
    (lambda: make_switching("relay"), ["'relay'", "sign", "sat", "tanh"]),
])
def test_switching_rejects(build, fragments):
    _raises(build, *fragments)


# ------------------------------------------------------------------ models, references
def test_omni3_negative_mass():
    _raises(lambda: Omni3Params(**{**TABLE1, "M": -1}), "Omni3Params.M", "-1")


def test_leader_and_disturbance_values():
    _raises(lambda: LeaderReference([0.0, 0.0, 0.0], omega=-1.0), "LeaderReference.omega", "-1.")
    _raises(lambda: LeaderReference([0.0, float("nan"), 0.0]), "LeaderReference.p0", "nan")
    _raises(lambda: Disturbance(2, 3, colored_sigma=-0.1), "Disturbance.colored_sigma", "-0.1")


def test_example_spec_rejects():
    _raises(lambda: example_spec(3), "example", "3")
    _raises(lambda: example_spec(2, scenario="storm"), "scenario", "'storm'")


# ------------------------------------------------------------------ Team batch vs config
@pytest.mark.parametrize("where, value, fragments", [
    (lambda t: t.x0, jnp.zeros((2, 3, 2, 3)), ["Team.x0", "(2, 3, 2, 3)", "(2, N, 1, 3)"]),
    (lambda t: t.x0, jnp.zeros((2, 3, 1, 4)), ["Team.x0", "(2, 3, 1, 4)"]),
    (lambda t: t.x0, jnp.zeros((3, 1, 3)), ["Team.x0", "(3, 1, 3)"]),
    (lambda t: t.noise_sigma, jnp.zeros((2, 3, 1, 2)), ["Team.noise_sigma", "(2, 3, 1, 2)"]),
    (lambda t: t.topology.adjacency, jnp.zeros((2, 2, 2)),
     ["Team.topology.adjacency", "(2, 2, 2)"]),
    (lambda t: t.leader.p0, jnp.zeros((2, 2)), ["Team.leader.p0", "(2, 2)"]),
    (lambda t: t.plant.a, jnp.ones((2, 2)), ["Team.plant", ".a", "(2, 2)"]),
    (lambda t: t.seeds, jnp.zeros((2, 2), jnp.int32), ["Team.seeds", "int32"]),
    (lambda t: t.seeds, jnp.zeros((2, 3), jnp.uint32), ["Team.seeds", "(2, 3)"]),
    (lambda t: t.surface, jnp.full((2, 1), 2.0), ["Team.surface", "2."]),
], ids=["x0_rho", "x0_channels", "x0_unbatched", "noise_sigma_shape", "adjacency_shape",
        "leader_p0_shape", "plant_leaf_axes", "seeds_dtype", "seeds_shape", "surface_last"])
def test_simulate_rejects_corrupted_batch(teams, no_compile, where, value, fragments):
    bad = eqx.tree_at(where, teams, value)
    _raises(lambda: SIM_MODULE.simulate(bad, CFG), *fragments)
    assert no_compile == []


def test_simulate_rejects_non_team_and_bad_devices(teams, no_compile):
    _raises(lambda: SIM_MODULE.simulate({"x0": 1}, CFG), "Team", "dict")
    _raises(lambda: SIM_MODULE.simulate(teams, CFG, devices=0), "devices", "got 0")
    _raises(lambda: SIM_MODULE.simulate(teams, CFG, devices=10_000), "devices", "10000")
    assert no_compile == []


# ------------------------------------------------------------------ known bugs
def test_record_teams_out_of_range_rejected_before_compiling(teams, no_compile):
    cfg = SimConfig(n_steps=10, record_every=5, record_teams=(7,))
    _raises(lambda: SIM_MODULE.simulate(teams, cfg), "record_teams", "(7,)")
    assert no_compile == []


def test_negative_noise_sigma_message_names_the_value(teams, no_compile):
    bad = eqx.tree_at(lambda t: t.noise_sigma, teams, jnp.full((2, 3, 1, 3), -0.25))
    _raises(lambda: SIM_MODULE.simulate(bad, CFG), "Team.noise_sigma", "-0.25")
    assert no_compile == []


@pytest.mark.parametrize("where, value, field", [
    (lambda t: t.leader.slope, jnp.ones((2, 4)), "leader.slope"),
    (lambda t: t.disturbance.omega, jnp.ones((2, 3, 4, 1)), "disturbance.omega"),
    (lambda t: t.nominal.a, jnp.ones((2, 2)), "nominal"),
    (lambda t: t.controller.k1, jnp.ones((2, 5)), "controller.k1"),
    (lambda t: t.observer.l1, jnp.ones((2, 7)), "observer.l1"),
], ids=["leader_slope", "disturbance_omega", "nominal_a", "controller_k1", "observer_l1"])
def test_unchecked_leaf_shapes_rejected_before_compiling(teams, no_compile, where, value, field):
    bad = eqx.tree_at(where, teams, value)
    _raises(lambda: SIM_MODULE.simulate(bad, CFG), field)
    assert no_compile == []


def test_nan_initial_state_rejected_before_compiling(teams, no_compile):
    bad = eqx.tree_at(lambda t: t.x0, teams, jnp.full((2, 3, 1, 3), np.nan))
    _raises(lambda: SIM_MODULE.simulate(bad, CFG), "x0", "nan")
    assert no_compile == []


def test_a_model_without_u_max_says_what_to_set():
    """A user's model that never sets u_max: Equinox's 'Field ... was not initialized' comes
    with a cause that names the field, what it means and what to set for no limit."""
    from mowr_jax.models.base import AbstractAgentModel

    class Point(AbstractAgentModel):
        m: jnp.ndarray
        order, n_channels, n_inputs = (property(lambda self, k=k: k) for k in (1, 2, 2))

        def __init__(self):
            self.m = jnp.asarray(1.0)

        def drift(self, x):
            return jnp.zeros(2, x.dtype)

        def apply_input(self, x, u):
            return u / self.m

        def right_inverse(self, x, w):
            return w * self.m

    with pytest.raises(TypeError, match="u_max") as err:
        Point()
    cause = str(err.value.__cause__)
    assert "Point.u_max is not set" in cause and "self.u_max = jnp.inf" in cause
    with pytest.raises(AttributeError, match="'Point' object has no attribute 'other'"):
        AbstractAgentModel.__getattr__(object.__new__(Point), "other")
