"""The paper's two examples with documented defaults for everything the paper leaves open.

The paper gives no graph, gains, observer gains, sampling period, reference, disturbance or noise
level (notes §6). The defaults below are what the README's table "Choices the paper leaves open"
justifies; every number is an argument, so studies can vary them.

Scenarios (the paper's three): ``clean`` (no noise, no disturbance), ``noise`` (measurement
noise), ``noise_disturbance`` (measurement noise and a matched sinusoidal disturbance).

Gains follow the sufficient conditions of notes §2 for the perturbation bound C of the scenario:
on the nominal model, dz_i/dt = v_i + p_i with p_i = sum_j a_ij d_j - D_i d_i, so
|p_i| <= 2 D_i A and |dp_i/dt| <= 2 D_i A omega for a disturbance A sin(omega t). With D_i <= 2:
Example 1 (A = 0.5 m/s^2, omega = 3 rad/s): |p| <= 2, C = |dp/dt| <= 6 -> design C = 6;
Example 2 (A = 0.1 m/s, omega = 2 rad/s): |p| <= 0.4, C <= 0.8 -> design C = 1.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from .. import graph
from ..controllers import CONTROLLERS, make_controller
from ..disturbance import Disturbance
from ..engine.config import SimConfig
from ..engine.team import Team, make_team
from ..leader import LeaderReference
from ..models import Mecanum4, Omni3, Omni3Params
from ..observers import OBSERVERS, make_observer

SCENARIOS = ("clean", "noise", "noise_disturbance")
DISTURBANCE_FAMILIES = ("sinusoid", "step", "colored", "sinusoid+colored")
"""How the disturbance of amplitude A and frequency omega is realised (build_team): ``sinusoid``
A sin(omega t + phase_i,c); ``step`` a step of height A at t = 1 s; ``colored`` band-limited random
noise of the same RMS as the sinusoid (sigma = A / sqrt 2, corner frequency omega); and
``sinusoid+colored`` both."""
CONTROLLER_NAMES = tuple(CONTROLLERS)
"""Every registered controller (the paper's comparison runs them all)."""


@dataclasses.dataclass(frozen=True)
class ExampleSpec:
    """Everything that defines one example run; written to config.json by `reproduce`."""

    example: int
    scenario: str
    controller: str
    gains: dict
    observer: str
    observer_gains: dict
    noise_sigma: float
    disturbance_amp: float
    disturbance_omega: float
    edges: tuple
    n_followers: int
    x0: tuple
    leader: dict
    model: str
    disturbance_family: str = "sinusoid"


def design_c(example: int) -> float:
    """The perturbation-rate bound C the default gains are designed for."""
    return {1: 6.0, 2: 1.0}[example]


FIRST_ORDER_BOUND = {1: 2.0, 2: 0.4}
"""|p| bound of the first-order laws per example (|p| <= 2 D_i A, module docstring)."""
OBSERVER_L = {1: 20.0, 2: 10.0}
"""Injection level L of the observers per example (above the disturbance-rate bound)."""


def default_gains(example: int, controller: str) -> dict:
    """Gains meeting the conditions of notes §2 for C = design_c(example): each controller's
    own design rule (its ``design_gains``, mowr_jax.controllers)."""
    if controller not in CONTROLLERS:
        raise ValueError(f"unknown controller {controller!r}; valid: {sorted(CONTROLLERS)}")
    return CONTROLLERS[controller].design_gains(C=design_c(example),
                                                p=FIRST_ORDER_BOUND[example])


def default_observer_gains(example: int, observer: str = "sto") -> dict:
    """The observer's design rule for the example's injection level L."""
    return OBSERVERS[observer].design_gains(L=OBSERVER_L[example])


def _gains(example: int, controller) -> dict:
    """Default gains of a registered controller; a controller object keeps its own."""
    return default_gains(example, controller) if isinstance(controller, str) else {}


def example_spec(example: int, scenario: str = "noise_disturbance",
                 controller: str = "paper_hosm", **overrides) -> ExampleSpec:
    """The default specification of Example 1 or 2 for a scenario and controller."""
    if example not in (1, 2):
        raise ValueError(f"example must be 1 or 2, got {example!r}")
    if scenario not in SCENARIOS:
        raise ValueError(f"scenario must be one of {list(SCENARIOS)}, got {scenario!r}")
    noisy = scenario != "clean"
    disturbed = scenario == "noise_disturbance"
    if example == 1:
        spec = ExampleSpec(
            example=1, scenario=scenario, controller=controller,
            gains=_gains(1, controller), observer="sto",
            observer_gains=default_observer_gains(1),
            noise_sigma=0.005 if noisy else 0.0,
            disturbance_amp=0.5 if disturbed else 0.0, disturbance_omega=3.0,
            edges=((-1, 0), (0, 1)), n_followers=2,
            x0=((0.0, 0.0, 0.0), (-0.3, 0.5, -1.0)),
            leader={"p0": (0.5, 0.3, 1.0), "amp": (0.2, 0.0, 0.0), "omega": (1.0, 0.0, 0.0)},
            model="table1",
        )
    else:
        spec = ExampleSpec(
            example=2, scenario=scenario, controller=controller,
            gains=_gains(2, controller), observer="sto",
            observer_gains=default_observer_gains(2),
            noise_sigma=0.002 if noisy else 0.0,
            disturbance_amp=0.1 if disturbed else 0.0, disturbance_omega=2.0,
            edges=((-1, 0), (0, 1), (1, 2), (0, 2)), n_followers=3,
            x0=((1.0, 1.0, 1.0), (-1.0, -1.0, -1.0), (-2.0, -2.0, -2.0)),
            leader={"p0": (2.0, 2.0, 2.0)},
            model="mecanum4",
        )
    _check_team_size(overrides, spec.n_followers)
    n = overrides.pop("n_followers", spec.n_followers)
    if n != spec.n_followers:  # other team sizes: a chain and states spread like the paper's
        if isinstance(n, bool) or not isinstance(n, int) or n < 1:
            raise ValueError(f"n_followers must be an integer >= 1, got {n!r}")
        first, last = np.asarray(spec.x0[0]), np.asarray(spec.x0[-1])
        x0 = tuple(tuple(float(v) for v in first + (last - first) * f)
                   for f in np.linspace(0.0, 1.0, n))
        edges = ((-1, 0),) + tuple((i, i + 1) for i in range(n - 1))
        spec = dataclasses.replace(spec, n_followers=n, x0=x0, edges=edges)
    return dataclasses.replace(spec, **overrides)


def _check_team_size(overrides: dict, default_n: int) -> None:
    """Given edges or initial states must agree with the team size: no silent fallback to the
    default chain or to spread initial states."""
    n = overrides.get("n_followers", default_n)
    if "edges" in overrides:
        named = max([max(e[0], e[1]) for e in overrides["edges"]], default=-1) + 1
        if named != n:
            raise ValueError(f"the edges name followers 0..{named - 1} ({named} followers) but "
                             f"n_followers is {n}" + ("" if "n_followers" in overrides else
                                                      " (the example's)")
                             + f"; give n_followers={named} or edges for {n} followers")
    if "x0" in overrides and len(overrides["x0"]) != n:
        raise ValueError(f"x0 has {len(overrides['x0'])} initial states but n_followers is {n}")


def _model(name):
    if not isinstance(name, str):  # a model object (a user's, or a preset with other numbers)
        return name
    if name == "table1":
        return Omni3Params.table1()
    if name == "paper_eq42":
        return Omni3.paper_eq42()
    if name == "mecanum4":
        return Mecanum4()
    if name == "mecanum4_paper_jacobian":
        return Mecanum4(variant="paper_jacobian")
    raise ValueError(f"unknown model {name!r}; valid: table1, paper_eq42, mecanum4, "
                     f"mecanum4_paper_jacobian")


def build_team(spec: ExampleSpec, seeds=(0, 0)) -> Team:
    """The Team of a specification (one team; batch it with broadcast_team)."""
    n = spec.n_followers
    phases = np.linspace(0.0, np.pi, n)[:, None] + np.arange(3)[None, :] * np.pi / 3
    family = spec.disturbance_family
    if family not in DISTURBANCE_FAMILIES:
        raise ValueError(f"disturbance_family must be one of {list(DISTURBANCE_FAMILIES)}, got "
                         f"{family!r}")
    A, omega = spec.disturbance_amp, spec.disturbance_omega
    sinusoid = family in ("sinusoid", "sinusoid+colored")
    colored = family in ("colored", "sinusoid+colored")
    dist = Disturbance(n, 3, amp=A if sinusoid else 0.0, omega=omega, phase=phases[:, :, None],
                       step_amp=A if family == "step" else 0.0, step_time=1.0,
                       colored_sigma=A / np.sqrt(2.0) if colored else 0.0,
                       colored_omega=omega, colored=colored and A > 0)
    return make_team(
        nominal=_model(spec.model),
        topology=graph.from_edges(n, spec.edges),
        x0=np.asarray(spec.x0, dtype=float),
        controller=make_controller(spec.controller, **spec.gains)
        if isinstance(spec.controller, str) else spec.controller,
        observer=make_observer(spec.observer, **spec.observer_gains)
        if isinstance(spec.observer, str) else spec.observer,
        leader=LeaderReference(**{k: np.asarray(v, dtype=float) for k, v in spec.leader.items()}),
        disturbance=dist,
        noise_sigma=spec.noise_sigma,
        seeds=seeds,
    )


def default_config(example: int, **overrides) -> SimConfig:
    """T_s = 1 ms, 10 s horizon, one Euler substep (the plant is smooth between samples at this
    T_s; `substeps`/`solver` are options), controller fed by the observer."""
    return SimConfig(Ts=1e-3, n_steps=10_000, substeps=1, solver="euler", feed="observer",
                     eps_consensus=0.05, eps_reach=0.05, f_cut=50.0).replace(**overrides)
