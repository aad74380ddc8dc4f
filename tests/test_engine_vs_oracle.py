"""The JAX engine against the independent numpy oracle (mowr_jax.reference), float64.

Each case runs 3 heterogeneous teams (different seeds, graph weights, initial states and, for the
3-wheel robot, per-follower parameter errors) with measurement noise and a disturbance with all
its terms on (sinusoid, step, bias, band-limited random), for 200 samples, and compares every
recorded trajectory and every metric. Both sides implement docs/semantics.md in float64 with the
same operation order up to reassociation, so they agree to ~1e-12; the tolerance 1e-8 leaves room
for the few-ulp differences that the sign-switched dynamics amplify over 200 steps, while any
semantic difference (one sample of delay, a wrong sign, a missing term) shows up as O(1e-3) or
more.
"""

from __future__ import annotations

import dataclasses
import importlib

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mowr_jax import graph
from mowr_jax.controllers import make_controller
from mowr_jax.disturbance import Disturbance
from mowr_jax.engine import SimConfig, make_team, simulate, simulate_chunk, stack_teams
from mowr_jax.leader import LeaderReference
from mowr_jax.models import IntegratorChain, Mecanum4, Omni3Params
from mowr_jax.observers import make_observer
from mowr_jax.reference import simulate_numpy
from mowr_jax.reference.adapter import oracle_kwargs
from mowr_jax.switching import Saturation, Tanh

GAINS = {
    "paper_hosm": {"k1": 1.5, "k2": 0.5},
    "twisting": {"k1": 6.0, "k2": 3.0},
    "super_twisting": {"k1": 2.0, "k2": 2.0},
    "smc1": {"k1": 1.5},
    "pid": {"kp": 2.0, "ki": 0.25, "kd": 0.2},
    "linear_consensus": {"k": 3.0},
}
NO_SWITCHING = ("pid", "linear_consensus")  # pid has one but does not use it
OBS_GAINS = {"paper": {}, "smo": {"l1": 2.0}, "sto": {"l1": 4.0, "l2": 8.0}}


@dataclasses.dataclass(frozen=True)
class Case:
    model: str
    controller: str
    observer: str = "sto"
    feed: str = "observer"
    solver: str = "euler"
    substeps: int = 1
    switching: str = "sign"


CASES = [
    Case("mecanum4", "paper_hosm"),
    Case("mecanum4", "twisting"),
    Case("mecanum4", "super_twisting"),
    Case("mecanum4", "smc1", observer="smo", feed="measurement"),
    Case("mecanum4", "pid", observer="paper", feed="true"),
    Case("mecanum4_paper", "super_twisting", solver="rk4", substeps=2),
    Case("omni3", "paper_hosm", observer="smo"),
    Case("omni3", "twisting", solver="heun", substeps=3),
    Case("omni3", "super_twisting", observer="paper"),
    Case("omni3", "smc1", feed="true", switching="sat"),
    Case("omni3", "pid"),
    Case("chain2", "super_twisting", solver="midpoint", substeps=2, switching="tanh"),
    Case("chain2", "twisting", observer="smo", solver="ralston", substeps=2),
    Case("mecanum4", "linear_consensus"),
    Case("omni3", "linear_consensus", observer="smo", feed="measurement", solver="rk4",
         substeps=2),
    Case("chain2", "linear_consensus", observer="paper", feed="true", solver="heun", substeps=2),
]


def _switch(name):
    return {"sign": None, "sat": Saturation(0.05), "tanh": Tanh(0.05)}[name]


def _team(case: Case, index: int):
    rng = np.random.default_rng(100 + index)
    n = 3
    if case.model == "omni3":
        nominal = Omni3Params.table1()
        # per-follower parameter errors of up to 20 %
        plant = jax.tree_util.tree_map(lambda v: jnp.asarray(v) * (1 + 0.2 * rng.uniform(-1, 1, n)),
                                       nominal)
        rho, C = 1, 3
        leader = LeaderReference(p0=[0.5, 0.3, 1.0], amp=[0.2, 0.1, 0.0], omega=[1.0, 2.0, 0.0])
    elif case.model.startswith("mecanum4"):
        variant = "paper_jacobian" if case.model.endswith("paper") else "standard"
        nominal, plant = Mecanum4(variant=variant), None
        rho, C = 1, 3
        leader = LeaderReference(p0=[2.0, 2.0, 2.0], slope=[0.1, 0.0, 0.05])
    else:
        nominal, plant = IntegratorChain(rho=2, channels=2, alpha=[[-0.5, 0.0], [-1.0, -0.2]],
                                         kappa=[0.1, 0.0], g=[1.0, 2.0]), None
        rho, C = 2, 2
        leader = LeaderReference(p0=[1.0, -1.0], amp=[0.3, 0.0], omega=[1.5, 0.0])
    adjacency = np.zeros((n, n))
    adjacency[1, 0], adjacency[2, 1], adjacency[2, 0] = rng.uniform(0.5, 1.5, 3)
    pinning = np.array([rng.uniform(0.5, 1.5), 0.0, rng.uniform(0.0, 1.0)])
    dist = Disturbance(n, C, bias=rng.uniform(-0.05, 0.05, (n, C)), step_amp=0.05,
                       step_time=0.1, amp=rng.uniform(0, 0.2, (n, C, 2)), omega=[3.0, 7.0],
                       phase=rng.uniform(0, 6, (n, C, 2)), colored_sigma=0.05,
                       colored_omega=20.0, n_sinusoids=2)
    return make_team(
        nominal=nominal, plant=plant, topology=graph.Topology(adjacency, pinning),
        x0=rng.uniform(-1, 1, (n, rho, C)),
        controller=make_controller(case.controller, **GAINS[case.controller],
                                   **({} if case.controller in NO_SWITCHING else
                                      {"switching": _switch(case.switching)})),
        observer=make_observer(case.observer, **OBS_GAINS[case.observer],
                               **({} if case.observer == "paper" else
                                  {"switching": _switch(case.switching)})),
        leader=leader, disturbance=dist, noise_sigma=0.01, seeds=(11 * index + 1, 7 * index + 3),
    )


def _config(case: Case, n_steps=200):
    return SimConfig(Ts=2e-3, n_steps=n_steps, substeps=case.substeps, solver=case.solver,
                     feed=case.feed, dtype="float64", eps_consensus=0.05, eps_reach=0.05,
                     f_cut=20.0, record_every=1, record_teams=(0, 1, 2))


@pytest.mark.parametrize("case", CASES, ids=lambda c: "-".join(str(v) for v in
                                                             dataclasses.astuple(c)))
def test_engine_matches_oracle(case):
    teams = stack_teams([_team(case, i) for i in range(3)])
    cfg = _config(case)
    result = simulate(teams, cfg)
    ref = simulate_numpy(**oracle_kwargs(teams, cfg))
    assert np.all(result.status == 0) and np.all(ref["status"] == 0)
    for key in ("x", "xhat", "u", "z", "d", "x0"):
        np.testing.assert_allclose(result.trace[key], ref[key], rtol=1e-8, atol=1e-10,
                                   err_msg=f"trajectory {key}")
    for name, value in result.metrics.items():
        np.testing.assert_allclose(value, ref[name], rtol=1e-8, atol=1e-12, err_msg=name)


@pytest.mark.parametrize("solver, controller", [("euler", "super_twisting"),
                                                ("tsit5", "super_twisting"),
                                                ("euler", "linear_consensus")])
def test_vmap_path_equals_elements_path(solver, controller):
    """The fast engine path (one array per scalar, Runge-Kutta stages unrolled from the diffrax
    tableau) and the plain vmapped path (diffrax ``solver.step``) agree."""
    case = Case("omni3", controller, solver=solver, substeps=2)
    teams = stack_teams([_team(case, i) for i in range(3)])
    cfg = dataclasses.replace(_config(case), record_every=0, record_teams=())
    fast = simulate_chunk(teams, cfg, False, "elements")
    slow = simulate_chunk(teams, cfg, False, "vmap")
    for name in fast[0]:
        np.testing.assert_allclose(fast[0][name], slow[0][name], rtol=1e-10, atol=1e-13,
                                   err_msg=name)
    np.testing.assert_array_equal(fast[1], slow[1])


SIM_MODULE = importlib.import_module("mowr_jax.engine.simulate")


def _counting(monkeypatch, calls):
    """Record which of the two engine paths simulate_chunk traces."""
    def counted(name, real):
        def wrapped(*args):
            calls.append(name)
            return real(*args)
        return wrapped

    for name in ("_run_elements", "_run_vmapped"):
        monkeypatch.setattr(SIM_MODULE, name, counted(name, getattr(SIM_MODULE, name)))


@pytest.mark.parametrize("case", CASES, ids=lambda c: "-".join(str(v) for v in
                                                             dataclasses.astuple(c)))
def test_vmap_path_agrees_on_every_oracle_case(case):
    """The plain vmapped path (``SimConfig.path='vmap'``) agrees with the fast path on every
    oracle configuration, trajectories and metrics (200 samples, float64; the fast side is the
    oracle test's own call, so its programs come from the jit cache when both run in one
    process). The paths differ only in summation order and in the Runge-Kutta stages (unrolled
    from the tableau vs diffrax's loop), so they agree to rounding: the tolerance is that of
    test_vmap_path_equals_elements_path; a semantic difference shows as 1e-3 or more."""
    teams = stack_teams([_team(case, i) for i in range(3)])
    cfg = _config(case)
    fast = simulate(teams, cfg)
    metrics, status, trace = simulate_chunk(teams, cfg.replace(path="vmap"), True)
    np.testing.assert_array_equal(fast.status, status)
    for key in ("x", "xhat", "u", "z", "d", "x0"):
        np.testing.assert_allclose(fast.trace[key], trace[key], rtol=1e-10, atol=1e-13,
                                   err_msg=f"trajectory {key}")
    for name in fast.metrics:
        np.testing.assert_allclose(fast.metrics[name], metrics[name], rtol=1e-10, atol=1e-13,
                                   err_msg=name)


def test_simulate_runs_the_path_of_the_config(monkeypatch):
    """simulate() traces the path that ``SimConfig.path`` names, and only that one."""
    case = Case("chain2", "super_twisting")
    teams = stack_teams([_team(case, i) for i in range(2)])
    cfg = _config(case, n_steps=3).replace(record_every=0, record_teams=())  # a fresh program
    calls = []
    _counting(monkeypatch, calls)
    simulate(teams, cfg)
    assert calls == ["_run_elements"]
    simulate(teams, cfg.replace(path="vmap"))
    assert calls == ["_run_elements", "_run_vmapped"]
    with pytest.raises(ValueError, match="path"):
        SimConfig(path="scalar")
