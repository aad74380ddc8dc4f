"""Known sliding-mode theory (notes §2) reproduced by the sampled-data engine.

Plant: one follower, single integrator dx/dt = u + d, pinned to a constant leader at 0, fed the
true state: the sliding variable z = x0 - x obeys dz/dt = v + p with p = -d, so for the twisting
law on the control derivative d^2z/dt^2 = dv/dt - d'(t): the classical twisting setting on a double
integrator with a perturbation bounded by C = A * omega for d = A sin(omega t).
"""

from __future__ import annotations

import numpy as np
import pytest

from mowr_jax import graph
from mowr_jax.controllers import SuperTwisting, Twisting, make_controller
from mowr_jax.disturbance import Disturbance
from mowr_jax.engine import SimConfig, broadcast_team, make_team, simulate
from mowr_jax.leader import LeaderReference
from mowr_jax.models import IntegratorChain
from mowr_jax.observers import make_observer

A, OMEGA = 1.0, 2.0
C = A * OMEGA  # bound on |d/dt p|


def _sliding_trace(controller: str, gains: dict, Ts: float, horizon: float):
    team = make_team(
        nominal=IntegratorChain(1, 1), topology=graph.chain(1), x0=[[1.0]],
        controller=make_controller(controller, **gains), observer=make_observer("paper"),
        leader=LeaderReference.constant([0.0]), disturbance=Disturbance(1, 1, amp=A, omega=OMEGA))
    n_steps = int(round(horizon / Ts))
    cfg = SimConfig(Ts=Ts, n_steps=n_steps, feed="true", dtype="float64", record_every=1,
                    record_teams=(0,), eps_consensus=1e-3, eps_reach=1e-3)
    result = simulate(broadcast_team(team, 1), cfg)
    return result.trace["z"][0, :, 0, 0], result.metrics


def _steady_state(z, Ts, start_fraction):
    tail = z[int(start_fraction * len(z)):]
    return np.max(np.abs(tail)), np.max(np.abs(np.diff(tail))) / Ts


TWISTING_OK = {"k1": 2.5 * C, "k2": 1.2 * C}  # k1 - k2 = 1.3 C > C, k2 = 1.2 C > C
TWISTING_BAD = {"k1": 0.5 * C, "k2": 0.2 * C}  # violates both conditions by a factor >= 2


def test_twisting_conditions_helper():
    assert bool(Twisting(**TWISTING_OK).meets_conditions(C))
    assert not bool(Twisting(**TWISTING_BAD).meets_conditions(C))


def test_levant_super_twisting_condition_helper():
    """Levant: k2 > C and k1^2 >= 4 C (k2 + C) / (k2 - C). For C = 2, k2 = 2.2 the bound is
    k1^2 >= 168 (k1 >= 12.96): the practical k1 = 1.5 sqrt C = 2.12 does not meet it, 13 does,
    and k2 <= C never does."""
    assert not bool(SuperTwisting(1.5 * np.sqrt(C), 1.1 * C).meets_levant_condition(C))
    assert bool(SuperTwisting(13.0, 1.1 * C).meets_levant_condition(C))
    assert not bool(SuperTwisting(12.9, 1.1 * C).meets_levant_condition(C))
    assert not bool(SuperTwisting(100.0, C).meets_levant_condition(C))


def test_twisting_converges_in_finite_time_only_with_admissible_gains():
    Ts = 1e-3
    z_ok, m_ok = _sliding_trace("twisting", TWISTING_OK, Ts, horizon=8.0)
    z_bad, m_bad = _sliding_trace("twisting", TWISTING_BAD, Ts, horizon=8.0)
    # Finite time: z enters the 1e-3 band and stays there, well inside the horizon.
    assert m_ok["converged"][0] and m_ok["reaching_time"][0] < 6.0
    # Sampled 2-sliding accuracy |z| <= lambda Ts^2 with lambda of the order of the gains
    # (Levant 1993); the measured constant is ~1.7 (k1 + k2), the bound leaves a factor 6.
    z_max, _ = _steady_state(z_ok, Ts, 0.75)
    assert z_max < 10 * (TWISTING_OK["k1"] + TWISTING_OK["k2"]) * Ts**2
    # Gains violating the conditions: the perturbation is not rejected (|z| stays O(1)).
    assert not m_bad["converged"][0]
    assert _steady_state(z_bad, Ts, 0.75)[0] > 0.1


@pytest.mark.parametrize(
    "controller, gains, horizon, z_order, zdot_order",
    [
        ("twisting", TWISTING_OK, 10.0, 2, 1),
        ("super_twisting", {"k1": 1.5 * np.sqrt(C), "k2": 1.1 * C}, 6.0, 2, 1),
        ("smc1", {"k1": 2.5}, 6.0, 1, None),
    ],
)
def test_steady_state_accuracy_orders(controller, gains, horizon, z_order, zdot_order):
    """log-log slope of the steady-state max|z| (and max|dz/dt|) against Ts (notes §2):
    2 and 1 for second-order sliding modes, 1 for the first-order relay. Asymptotic orders,
    measured here between 1.95 and 2.05 (and 0.99-1.05); +-0.3 keeps orders 1 and 2 apart."""
    steps = np.array([4e-3, 2e-3, 1e-3])
    acc = np.array([_steady_state(_sliding_trace(controller, gains, Ts, horizon)[0], Ts, 0.7)
                    for Ts in steps])
    z_slope = np.polyfit(np.log(steps), np.log(acc[:, 0]), 1)[0]
    assert abs(z_slope - z_order) < 0.3, z_slope
    if zdot_order is not None:
        zdot_slope = np.polyfit(np.log(steps), np.log(acc[:, 1]), 1)[0]
        assert abs(zdot_slope - zdot_order) < 0.3, zdot_slope
