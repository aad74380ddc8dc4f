"""The component registries (CONTROLLERS, OBSERVERS, SWITCHINGS, MODELS): every entry carries
its class variables and design rules, the rules reproduce the paper examples' gains bit for bit,
and every entry runs in a tiny simulation."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from matplotlib.colors import to_hex

from mowr_jax import graph
from mowr_jax import switching as sw
from mowr_jax.controllers import CONTROLLERS, AbstractProtocol, make_controller
from mowr_jax.engine import SimConfig, broadcast_team, make_team, simulate
from mowr_jax.leader import LeaderReference
from mowr_jax.models import MODELS, IntegratorChain, Mecanum4, Omni3, Omni3Params
from mowr_jax.models.base import PARAMETER_RANGES, AbstractAgentModel
from mowr_jax.observers import OBSERVERS, make_observer
from mowr_jax.paper.examples import default_gains, example_spec

REGISTRIES = {"controllers": CONTROLLERS, "observers": OBSERVERS, "switchings": sw.SWITCHINGS,
              "models": MODELS}
PAPER_CONTROLLERS = ("paper_hosm", "twisting", "super_twisting", "smc1", "pid")
EXAMPLE_BOUNDS = {1: dict(C=6.0, p=2.0), 2: dict(C=1.0, p=0.4)}  # examples.design_c, |p| bound
EXAMPLE_MODEL = {  # one instance per registered model class (a new model adds one here)
    "integrator_chain": lambda: IntegratorChain(1, 3, alpha=[[-0.5, 0.0, 0.2]], g=[1, 2, 0.5]),
    "omni3": Omni3.paper_eq42,
    "omni3_params": Omni3Params.table1,
    "mecanum4": Mecanum4,
}


def _fields(cls) -> set[str]:
    return {f.name for f in dataclasses.fields(cls)}


@pytest.mark.parametrize("kind", REGISTRIES)
def test_registry_keys_are_the_class_names(kind):
    registry = REGISTRIES[kind]
    assert registry and all(cls.name == key for key, cls in registry.items())


@pytest.mark.parametrize("name", CONTROLLERS)
def test_controller_class_variables(name):
    cls = CONTROLLERS[name]
    assert issubclass(cls, AbstractProtocol)
    assert isinstance(cls.gain_names, tuple) and set(cls.gain_names) <= _fields(cls)
    for a, b in cls.gain_order:
        assert {a, b} <= set(cls.gain_names)
    gains = cls.design_gains(C=6.0, p=2.0)
    assert list(gains) == list(cls.gain_names)
    assert all(type(v) is float and np.isfinite(v) and v > 0 for v in gains.values())
    ctrl = cls(**gains)
    assert all(gains[a] > gains[b] for a, b in cls.gain_order)
    conditions = ctrl.sufficient_conditions(C=6.0, p=2.0)
    assert all(isinstance(k, str) and type(v) is bool for k, v in conditions.items())
    assert to_hex(cls.colour)  # a matplotlib colour


def test_controller_colours_are_distinct():
    colours = [to_hex(cls.colour) for cls in CONTROLLERS.values()]
    assert len(set(colours)) == len(colours)


@pytest.mark.parametrize("example", [1, 2])
@pytest.mark.parametrize("name", PAPER_CONTROLLERS)
def test_design_gains_reproduce_the_examples_bit_for_bit(name, example):
    ours = CONTROLLERS[name].design_gains(**EXAMPLE_BOUNDS[example])
    theirs = default_gains(example, name)
    assert list(ours) == list(theirs)
    for key in ours:
        assert np.float64(ours[key]).tobytes() == np.float64(theirs[key]).tobytes(), key


@pytest.mark.parametrize("example, L", [(1, 20.0), (2, 10.0)])
def test_observer_design_gains_reproduce_the_examples(example, L):
    theirs = example_spec(example).observer_gains  # the examples' sto
    ours = OBSERVERS["sto"].design_gains(L=L)
    assert ours == theirs and OBSERVERS["smo"].design_gains(L=L) == {"l1": theirs["l1"]}
    assert OBSERVERS["paper"].design_gains(L=L) == {}


@pytest.mark.parametrize("name", OBSERVERS)
def test_observer_class_variables(name):
    cls = OBSERVERS[name]
    gains = cls.design_gains(L=10.0)
    assert tuple(gains) == cls.gain_names and set(cls.gain_names) <= _fields(cls)
    cls(**gains)


# The sufficient conditions of notes §2 (labels as the tuning reports print them).
CONDITIONS = {
    "twisting": lambda k1, k2, C, p: {f"twisting k1-k2>C, k2>C (C={C})": k1 - k2 > C and k2 > C},
    "super_twisting": lambda k1, k2, C, p: {
        f"Levant k2>C, k1^2>=4C(k2+C)/(k2-C) (C={C})":
            k2 > C and k1**2 >= 4 * C * (k2 + C) / (k2 - C)},
    "smc1": lambda k1, C, p: {f"k1>|p| (|p|={p})": k1 > p},
    "paper_hosm": lambda k1, k2, C, p: {f"k1-k2>|p| (|p|={p})": k1 - k2 > p},
    "pid": lambda kp, ki, kd, C, p: {},
    "linear_consensus": lambda k, C, p: {},
}


@pytest.mark.parametrize("scale", [1.0, 0.3, 0.9])
@pytest.mark.parametrize("example", [1, 2])
@pytest.mark.parametrize("name", CONTROLLERS)
def test_sufficient_conditions(name, example, scale):
    bounds = EXAMPLE_BOUNDS[example]
    gains = {k: v * scale for k, v in CONTROLLERS[name].design_gains(**bounds).items()}
    got = CONTROLLERS[name](**gains).sufficient_conditions(**bounds)
    assert got == CONDITIONS[name](**gains, **bounds)
    if scale == 1.0 and name != "super_twisting":  # the designs meet them (Levant's is strict)
        assert all(got.values())


def test_sufficient_conditions_need_scalar_gains():
    with pytest.raises(ValueError, match=r"scalar gains, got shape \(3,\)"):
        make_controller("twisting", k1=[3.0, 3.0, 3.0], k2=1.0).sufficient_conditions(C=1, p=1)


def test_make_switching_uses_the_registry(monkeypatch):
    for name, cls in sw.SWITCHINGS.items():
        assert type(sw.make_switching(name, 0.1)) is cls
    assert type(sw.make_switching("saturation", 0.1)) is sw.Saturation  # the alias

    class Cubic(sw.AbstractSwitching):
        name = "cubic"
        width: float

        def __call__(self, s):
            return np.clip((s / self.width) ** 3, -1, 1)

    monkeypatch.setitem(sw.SWITCHINGS, "cubic", Cubic)
    made = sw.make_switching("cubic", 0.5)
    assert type(made) is Cubic and made.width == 0.5
    with pytest.raises(ValueError, match=r"'sign', 'sat', 'tanh', 'cubic'"):
        sw.make_switching("relay")


@pytest.mark.parametrize("name", MODELS)
def test_model_class_variables(name):
    cls = MODELS[name]
    assert issubclass(cls, AbstractAgentModel)
    assert set(cls.parameters) <= _fields(cls)
    assert set(cls.parameters.values()) <= set(PARAMETER_RANGES)
    assert type(EXAMPLE_MODEL[name]()) is cls


def test_every_model_has_an_example_instance():
    assert set(EXAMPLE_MODEL) == set(MODELS)


# ------------------------------------------------------------ every entry in a tiny simulation
def _tiny_team(*, controller="super_twisting", observer="sto", switching=None,
               model="mecanum4"):
    nominal = EXAMPLE_MODEL[model]()
    ctrl_cls = CONTROLLERS[controller]
    kwargs = {} if switching is None else {"switching": sw.make_switching(switching, 0.05)}
    obs_cls = OBSERVERS[observer]
    c = nominal.n_channels
    return make_team(
        nominal=nominal, topology=graph.from_edges(2, [(-1, 0), (0, 1)]),
        x0=np.linspace(-0.5, 0.5, 2 * c).reshape(2, 1, c),
        controller=ctrl_cls(**ctrl_cls.design_gains(C=1.0, p=0.4), **kwargs),
        observer=make_observer(observer, **obs_cls.design_gains(L=10.0)),
        leader=LeaderReference.constant(np.full(c, 0.2)), noise_sigma=1e-3)


TINY = ([("controllers", n, dict(controller=n)) for n in CONTROLLERS]
        + [("observers", n, dict(observer=n)) for n in OBSERVERS]
        + [("switchings", n, dict(switching=n)) for n in sw.SWITCHINGS]
        + [("models", n, dict(model=n)) for n in MODELS])


@pytest.mark.parametrize("kind, name, options", TINY, ids=[f"{k}-{n}" for k, n, _ in TINY])
def test_every_registry_entry_runs(kind, name, options):
    """2 followers, 50 samples: status ok, and every metric finite (the two first-passage times
    are NaN by definition when 50 samples do not suffice, so they are only required not inf)."""
    cfg = SimConfig(Ts=1e-3, n_steps=50, feed="observer", chunk_size=64)
    res = simulate(broadcast_team(_tiny_team(**options), 2), cfg)
    assert (res.status == 0).all()
    for metric, value in res.metrics.items():
        if metric in ("consensus_time", "reaching_time"):
            assert not np.isinf(value).any(), metric
        else:
            assert np.isfinite(value).all(), metric


def test_tiny_simulations_cover_every_entry():
    covered = {(k, n) for k, n, _ in TINY}
    assert covered == {(k, n) for k, reg in REGISTRIES.items() for n in reg}
