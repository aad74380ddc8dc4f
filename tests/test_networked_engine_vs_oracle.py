"""The JAX engine against the independent numpy oracle with the networked and hardware effects
of docs/semantics.md ("Networked and hardware effects"), float64.

Each case is a small heterogeneous batch (3 teams: different seeds and per-team values of the
effect) of the paper's examples (3-wheel and Mecanum robots) or of the test_engine_vs_oracle
teams (a rho = 2 integrator chain, omni3 with parameter errors, noise and every disturbance
term), one case per effect (formation offsets, link delay with and without link dropout, sensor
bias / quantisation / dropout, the plant's input limit, wheel faults) and two combined. The
tolerances are those of tests/test_engine_vs_oracle.py: both sides implement the same text in
float64 up to reassociation, so they agree to rounding, which the switched dynamics amplify
over a few hundred samples to well below 1e-8; a semantic difference (one sample of delay, a
fault one sample late, a missing offset) shows as 1e-3 or more.
"""

from __future__ import annotations

import equinox as eqx
import jax.numpy as jnp
import numpy as np
import pytest
from test_engine_vs_oracle import Case, _team

import mowr_jax as mj
from mowr_jax.actuators import ActuatorFaults
from mowr_jax.controllers import LinearConsensus
from mowr_jax.graph import Topology
from mowr_jax.network import LinkDelay
from mowr_jax.paper.builder import EXAMPLE1, EXAMPLE2
from mowr_jax.paper.examples import default_config
from mowr_jax.reference import simulate_numpy
from mowr_jax.reference.adapter import oracle_kwargs
from mowr_jax.sensors import Sensor

B = 3
TRACE = ("x", "xhat", "u", "z", "d", "x0")


def _with(team, **fields):
    """A team with its optional fields (None by default) set."""
    for name, value in fields.items():
        team = eqx.tree_at(lambda t, n=name: getattr(t, n), team, value,
                           is_leaf=lambda v: v is None)
    return team


def _base(kind):
    """B teams of one kind, each its own seeds: 'ex1' / 'ex2' (the paper's examples, super-
    twisting), 'ex2_linear' (Example 2, linear consensus), 'chain' / 'omni3' (the heterogeneous
    teams of test_engine_vs_oracle)."""
    if kind in ("chain", "omni3"):
        case = Case("chain2" if kind == "chain" else "omni3", "super_twisting")
        return [_team(case, i) for i in range(B)]
    example = EXAMPLE1 if kind == "ex1" else EXAMPLE2
    team = example(controller="super_twisting")
    if kind == "ex2_linear":
        team = eqx.tree_at(lambda t: t.controller, team, LinearConsensus(jnp.asarray(5.0)))
    return [eqx.tree_at(lambda t: t.seeds, team, jnp.asarray([17 * i + 1, 5 * i + 2],
                                                             dtype=jnp.uint32))
            for i in range(B)]


def _config(kind, n_steps):
    if kind.startswith("ex"):
        cfg = default_config(1 if kind == "ex1" else 2, n_steps=n_steps, dtype="float64")
    else:
        cfg = mj.SimConfig(Ts=2e-3, n_steps=n_steps, substeps=1, solver="euler",
                           feed="observer", dtype="float64", eps_consensus=0.05,
                           eps_reach=0.05, f_cut=20.0)
    return cfg.replace(record_every=1, record_teams=tuple(range(B)))


def _shape(team):
    return tuple(team.x0.shape)  # (N, rho, C)


def _inputs(team):
    return int(team.nominal.n_inputs)


# per-team settings of each effect: team index i -> fields of make_team --------------------------
def _offset(team, i):
    rng = np.random.default_rng(10 + i)
    n, rho, c = _shape(team)
    off = np.zeros((n, rho, c))
    off[:, 0] = rng.uniform(-0.5, 0.5, (n, c))  # a constant formation: c[l] = 0 for l >= 1
    return dict(offset=jnp.asarray(off))


def _delay(team, i, max_delay=3, diagonal=False):
    """Random delays in [0, max_delay] on every link; the diagonal [i, i] (the own-state
    latency) is 0 unless ``diagonal``."""
    rng = np.random.default_rng(20 + i)
    n = _shape(team)[0]
    samples = rng.integers(0, max_delay + 1, (n, n + 1))
    if not diagonal:
        samples[np.arange(n), np.arange(n)] = 0
    return dict(delay=LinkDelay(samples, max_delay=max_delay))


def _sensor(team, i):
    rng = np.random.default_rng(30 + i)
    shape = _shape(team)
    return dict(sensor=Sensor(shape, bias=rng.uniform(-0.02, 0.02, shape),
                              resolution=[0.0, 1e-3, 5e-3][i], dropout=[0.0, 0.2, 0.5][i]))


def _faults(team, i, t_f=0.1005):
    n, m = _shape(team)[0], _inputs(team)
    eff = np.ones((n, m))
    stuck = np.zeros((n, m))
    if i == 0:  # a dead wheel of the last follower
        eff[n - 1, 0] = 0.0
    elif i == 1:  # loss of effectiveness on two wheels of follower 0
        eff[0, 1], eff[0, m - 1] = 0.5, 0.3
    else:  # a stuck wheel on the last follower, a weak one on follower 0
        stuck[n - 1, 1], eff[0, 0] = 1.0, 0.6
    time = np.full(n, np.inf)
    time[0], time[n - 1] = t_f, t_f / 2
    return dict(actuator=ActuatorFaults(n, m, time=time, effectiveness=eff, stuck=stuck,
                                             sticks=True))


def _plant_limit(team, i, limit):
    n = _shape(team)[0]
    lim = jnp.asarray(np.full(n, limit * (1.0 + 0.25 * i)))
    return eqx.tree_at(lambda t: t.plant.u_max, team, lim)


def _dropout(team, i):
    topo = team.topology
    return eqx.tree_at(lambda t: t.topology, team,
                       Topology(topo.adjacency, topo.pinning, [0.0, 0.3, 0.6][i], drops=True))


def _batch(kind, effects, plant_limit=None, link_dropout=False):
    teams = []
    for i, team in enumerate(_base(kind)):
        fields = {}
        for effect in effects:
            fields.update(effect(team, i))
        team = _with(team, **fields)
        if plant_limit is not None:
            team = _plant_limit(team, i, plant_limit)
        if link_dropout:
            team = _dropout(team, i)
        teams.append(team)
    return mj.stack_teams(teams)


CASES = {  # name: (kind, effects, plant limit, link dropout, samples)
    "offset-ex2": ("ex2", (_offset,), None, False, 300),
    "offset-chain": ("chain", (_offset,), None, False, 200),
    "delay-ex2": ("ex2", (_delay,), None, False, 300),
    "delay-ex2-linear": ("ex2_linear", (_delay,), None, False, 300),
    "delay-dropout-ex2": ("ex2", (_delay,), None, True, 300),
    "delay-chain": ("chain", (_delay,), None, False, 200),
    "sensor-ex1": ("ex1", (_sensor,), None, False, 300),
    "sensor-chain": ("chain", (_sensor,), None, False, 200),
    "plant_u_max-ex1": ("ex1", (), 2.0, False, 300),
    "plant_u_max-ex2": ("ex2", (), 60.0, False, 300),
    "faults-ex2": ("ex2", (_faults,), None, False, 300),
    "faults-omni3": ("omni3", (_faults,), None, False, 200),
    "combined-ex2": ("ex2", (_offset, _delay, _sensor, _faults), 80.0, True, 300),
    "combined-chain": ("chain", (_offset, _delay, _sensor, _faults), 3.0, False, 200),
}


@pytest.mark.parametrize("name", list(CASES))
def test_engine_matches_oracle_with_networked_effects(name):
    kind, effects, limit, drops, steps = CASES[name]
    teams = _batch(kind, effects, limit, drops)
    cfg = _config(kind, steps)
    result = mj.simulate(teams, cfg)
    ref = simulate_numpy(**oracle_kwargs(teams, cfg))
    np.testing.assert_array_equal(result.status, ref["status"])
    assert np.all(ref["status"] == 0), ref["status"]
    for key in TRACE:
        np.testing.assert_allclose(result.trace[key], ref[key], rtol=1e-8, atol=1e-10,
                                   err_msg=f"trajectory {key}")
    for metric, value in result.metrics.items():
        np.testing.assert_allclose(value, ref[metric], rtol=1e-8, atol=1e-12, err_msg=metric)


@pytest.mark.parametrize("kind", ["ex2", "chain"])
def test_the_diagonal_delays_the_own_state_in_engine_and_oracle(kind):
    """samples[i, i] > 0 is follower i's own-state latency (docs/semantics.md): it changes the
    run, and the engine still matches the oracle."""
    cfg = _config(kind, 150)
    with_diag = _batch(kind, (lambda t, i: _delay(t, i, diagonal=True),))
    without = _batch(kind, (_delay,))
    assert np.any(np.diagonal(np.asarray(with_diag.delay.samples), axis1=1, axis2=2) > 0)
    a, b = mj.simulate(with_diag, cfg), mj.simulate(without, cfg)
    assert np.any(a.metrics["iae"] != b.metrics["iae"])
    ref = simulate_numpy(**oracle_kwargs(with_diag, cfg, record=False))
    for metric, value in a.metrics.items():
        np.testing.assert_allclose(value, ref[metric], rtol=1e-8, atol=1e-12, err_msg=metric)


def test_the_effects_change_the_run():
    """The cases above are not vacuous: in the oracle each effect changes the closed loop of
    the team it is set on (the plant limit clips, the faults bite, the delays and sensor act)."""
    for name in ("offset-ex2", "delay-ex2", "sensor-ex1", "plant_u_max-ex1", "faults-ex2"):
        kind, effects, limit, drops, steps = CASES[name]
        cfg = _config(kind, steps)
        on = simulate_numpy(**oracle_kwargs(_batch(kind, effects, limit, drops), cfg))
        off = simulate_numpy(**oracle_kwargs(_batch(kind, (), None, drops), cfg))
        assert np.all(np.abs(on["iae"] / off["iae"] - 1) > 1e-6), (name, on["iae"], off["iae"])
        if name == "plant_u_max-ex1":
            assert np.all(np.abs(on["u_plant"]).max(axis=(1, 2, 3)) < np.abs(on["u"]).max(
                axis=(1, 2, 3)))


@pytest.mark.parametrize("kind", ["ex2", "chain"])
def test_neutral_effects_match_the_oracle_without_them(kind):
    """Every effect at its neutral value (offsets 0, delays 0 with max_delay 3, bias 0,
    resolution 0, sensor dropout 0, fault time inf, plant u_max inf): the engine equals the
    engine without them bit for bit, and the oracle without them to rounding."""
    cfg = _config(kind, 150)
    base = _base(kind)
    plain = mj.stack_teams(base)

    def neutral(team):
        n, rho, c = _shape(team)
        return _with(team, offset=jnp.zeros((n, rho, c)),
                     delay=LinkDelay(np.zeros((n, n + 1), int), max_delay=3),
                     sensor=Sensor((n, rho, c)),
                     actuator=ActuatorFaults(n, _inputs(team), effectiveness=0.5, stuck=0.0))

    on = mj.simulate(mj.stack_teams([neutral(t) for t in base]), cfg)
    off = mj.simulate(plain, cfg)
    for metric in off.metrics:
        if kind == "chain":
            # All four at once on the heterogeneous rho = 2 chain: XLA fuses the larger step
            # differently and contracts one multiply-add of a metric sum into an FMA (seen:
            # chatter_tv_rate 1 ulp off, 1.4e-16 relative). Each effect alone is bit-identical
            # here too (tests/test_networked_hardware.py checks the paper's examples).
            np.testing.assert_allclose(on.metrics[metric], off.metrics[metric], rtol=1e-14,
                                       atol=0, err_msg=metric)
        else:
            np.testing.assert_array_equal(on.metrics[metric], off.metrics[metric],
                                          err_msg=metric)
    np.testing.assert_array_equal(on.status, off.status)
    ref = simulate_numpy(**oracle_kwargs(plain, cfg))
    for metric, value in on.metrics.items():
        np.testing.assert_allclose(value, ref[metric], rtol=1e-8, atol=1e-12, err_msg=metric)
