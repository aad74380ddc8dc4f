"""Networked and hardware effects in the engine (issue 12; docs/semantics.md, "Networked and
hardware effects"): each at its neutral value reproduces the run without it bit for bit on both
engine paths, and each shows its known effect on a case with a closed form. The numpy oracle's
agreement is in tests/test_networked_engine_vs_oracle.py."""

from __future__ import annotations

import equinox as eqx
import jax.numpy as jnp
import numpy as np
import pytest

import mowr_jax as mj
from mowr_jax import graph
from mowr_jax.actuators import ActuatorFaults
from mowr_jax.controllers import LinearConsensus
from mowr_jax.controllers.protocol import AbstractProtocol, Outbox
from mowr_jax.engine import SimConfig, broadcast_team, make_team, simulate
from mowr_jax.engine.status import Status
from mowr_jax.leader import LeaderReference
from mowr_jax.models import IntegratorChain
from mowr_jax.network import LinkDelay
from mowr_jax.observers import make_observer
from mowr_jax.paper.builder import EXAMPLE1, EXAMPLE2
from mowr_jax.sensors import Sensor

NONE = lambda v: v is None  # noqa: E731  (eqx.tree_at needs to see the None fields)


def with_field(team, field, value):
    return eqx.tree_at(lambda t: getattr(t, field), team, value, is_leaf=NONE)


def neutral(team, field):
    n, m = team.n_followers, team.nominal.n_inputs
    return {
        "offset": lambda: jnp.zeros_like(team.x0),
        "delay": lambda: LinkDelay.uniform(n, 0, max_delay=4),
        "sensor": lambda: Sensor(team.x0.shape),
        "actuator": lambda: ActuatorFaults(n, m),
    }[field]()


# ------------------------------------------------------------------ neutral = off, bit for bit
@pytest.mark.parametrize("example,path", [(1, "elements"), (2, "elements"), (2, "vmap")])
@pytest.mark.parametrize("field", ["offset", "delay", "sensor", "actuator"])
def test_each_effect_at_its_neutral_value_is_bit_identical_to_none(field, example, path):
    base = (EXAMPLE1 if example == 1 else EXAMPLE2)(scenario="noise_disturbance",
                                                    controller="super_twisting")
    cfg = SimConfig(n_steps=200, path=path)
    off = simulate(broadcast_team(base, 2), cfg)
    on = simulate(broadcast_team(with_field(base, field, neutral(base, field)), 2), cfg)
    for name in off.metrics:
        np.testing.assert_array_equal(on.metrics[name], off.metrics[name], err_msg=name)
    np.testing.assert_array_equal(on.status, off.status)


def test_all_effects_neutral_together_with_link_dropout_are_bit_identical():
    base = EXAMPLE2(scenario="noise", controller="paper_hosm")
    base = eqx.tree_at(lambda t: t.topology, base, graph.Topology(
        base.topology.adjacency, base.topology.pinning, 0.2))
    team = base
    for field in ("offset", "delay", "sensor", "actuator"):
        team = with_field(team, field, neutral(base, field))
    cfg = SimConfig(n_steps=200)
    off, on = simulate(broadcast_team(base, 2), cfg), simulate(broadcast_team(team, 2), cfg)
    for name in off.metrics:
        np.testing.assert_array_equal(on.metrics[name], off.metrics[name], err_msg=name)


def test_the_plant_limit_equal_to_the_nominal_one_changes_nothing():
    """The plant clips to its own u_max (new); with the nominal limit (finite here) that the
    controller already clipped to, the delivered input is the commanded one."""
    base = EXAMPLE2(scenario="noise_disturbance", controller="smc1")
    limited = eqx.tree_at(lambda t: (t.nominal.u_max, t.plant.u_max), base,
                          (jnp.asarray(30.0), jnp.full(3, 30.0)))
    cfg = SimConfig(n_steps=300, dtype="float32")
    a = simulate(broadcast_team(limited, 1), cfg)
    b = simulate(broadcast_team(eqx.tree_at(lambda t: t.nominal.u_max, base, jnp.asarray(30.0)),
                                1), cfg)
    for name in a.metrics:
        np.testing.assert_array_equal(a.metrics[name], b.metrics[name], err_msg=name)
    np.testing.assert_array_equal(a.metrics["peak_control"], 30.0)  # the limit binds


# ------------------------------------------------------------------ known effects (closed forms)
def _single(controller=None, *, k=2.0, x0=1.0, feed_noise=0.0, **fields):
    """One single integrator pinned to a constant leader at 0, linear consensus w = k e."""
    team = make_team(nominal=IntegratorChain(1, 1), topology=graph.Topology(np.zeros((1, 1)),
                                                                              np.ones(1)),
                     x0=[[[x0]]], controller=controller or LinearConsensus(k),
                     observer=make_observer("paper"), leader=LeaderReference.constant([0.0]),
                     noise_sigma=feed_noise, **fields)
    return broadcast_team(team, 1)


def _trace(teams, K, Ts=1e-2, feed="true"):
    cfg = SimConfig(Ts=Ts, n_steps=K, feed=feed, dtype="float64", record_every=1,
                    record_teams=(0,))
    res = simulate(teams, cfg)
    return res, res.trace["x"][0, :, 0, 0, 0], res.trace["u"][0, :, 0, 0]


def test_loss_of_effectiveness_slows_the_decay_exactly():
    """Effectiveness e from t_f = 0.5 s: x_{k+1} = (1 - Ts k e) x_k afterwards (Euler is exact
    for a held input on an integrator), (1 - Ts k) x_k before."""
    K, Ts, k, e, tf = 200, 1e-2, 2.0, 0.25, 0.5
    faults = ActuatorFaults(1, 1, time=tf, effectiveness=e)
    res, x, _ = _trace(_single(k=k, actuator=faults), K, Ts)
    kf = int(round(tf / Ts))
    expect = np.concatenate([(1 - Ts * k) ** np.arange(kf + 1),
                             (1 - Ts * k) ** kf * (1 - Ts * k * e) ** np.arange(1, K - kf)])
    np.testing.assert_allclose(x, expect, rtol=1e-12)
    assert res.status[0] == Status.OK


def test_a_stuck_wheel_keeps_its_last_healthy_input_and_a_dead_one_delivers_nothing():
    K, Ts, k, tf = 120, 1e-2, 2.0, 0.3
    kf = int(round(tf / Ts))
    _, x, u = _trace(_single(k=k, actuator=ActuatorFaults(1, 1, time=tf, stuck=1.0)), K, Ts)
    stuck = u[kf - 1]  # the input delivered in the last sample before the fault
    np.testing.assert_allclose(np.diff(x)[kf:], Ts * stuck, rtol=1e-12)
    assert x[-1] < -0.1  # drives through the leader: the controller cannot stop it
    _, x, _ = _trace(_single(k=k, actuator=ActuatorFaults(1, 1, time=tf, effectiveness=0.0)),
                     K, Ts)
    np.testing.assert_array_equal(x[kf:], x[kf])  # dead: the robot stops where it is


def test_the_plant_input_limit_makes_the_robot_move_at_its_limit():
    """|u| <= U = 0.5 in the plant only (the controller does not know it): from x = 1 with
    k = 2 the command 2 (0 - x) exceeds U until x <= 0.25, so x falls by Ts U per sample."""
    K, Ts, U = 100, 1e-2, 0.5
    teams = _single(k=2.0)
    teams = eqx.tree_at(lambda t: t.plant.u_max, teams, jnp.full((1, 1), U))
    _, x, u = _trace(teams, K, Ts)
    saturated = 2.0 * np.abs(x[:-1]) > U
    assert saturated.sum() > 50
    np.testing.assert_allclose(np.diff(x)[saturated], -Ts * U, rtol=1e-12)
    assert np.all(np.abs(u[:10]) > U)  # the commanded input (what the metrics see) is not clipped


def test_a_sensor_bias_shifts_the_equilibrium_by_minus_the_bias():
    """Feed = measurement y = x + beta: the follower regulates y to the leader, x -> -beta."""
    beta = 0.07
    teams = _single(k=2.0, sensor=Sensor((1, 1, 1), bias=beta))
    res, x, _ = _trace(teams, 1500, feed="measurement")
    np.testing.assert_allclose(x[-1], -beta, rtol=0, atol=1e-12)
    np.testing.assert_allclose(res.metrics["final_error_rms"][0], beta, rtol=1e-9)


def test_quantisation_leaves_an_error_of_at_most_half_a_step_plus_one_move():
    """y = q round(x / q): the follower cannot resolve the leader's position better than q / 2;
    with the leader off the grid (x0 = 0.013, q = 0.01) it keeps moving within q / 2 + Ts k q."""
    q, Ts, k = 0.01, 1e-2, 2.0
    team = make_team(nominal=IntegratorChain(1, 1), topology=graph.Topology(np.zeros((1, 1)),
                                                                              np.ones(1)),
                     x0=[[[1.0]]], controller=LinearConsensus(k), observer=make_observer("paper"),
                     leader=LeaderReference.constant([0.013]),
                     sensor=Sensor((1, 1, 1), resolution=q))
    _, x, _ = _trace(broadcast_team(team, 1), 1500, Ts, feed="measurement")
    late = np.abs(x[-500:] - 0.013)
    assert late.max() <= q / 2 + Ts * k * q + 1e-12
    assert late.max() > 1e-4  # it does not converge to the leader


def test_a_sensor_that_always_drops_out_holds_the_first_measurement():
    """dropout = 1: only y_0 is ever delivered, so u = k (0 - y_0) forever (feed measurement)."""
    K, Ts, k = 50, 1e-2, 2.0
    teams = _single(k=k, sensor=Sensor((1, 1, 1), dropout=1.0))
    _, x, u = _trace(teams, K, Ts, feed="measurement")
    np.testing.assert_array_equal(u, -k * 1.0)
    np.testing.assert_allclose(x[-1], 1.0 - (K - 1) * Ts * k, rtol=1e-12)


def test_followers_take_their_formation_slots_and_the_metrics_measure_the_formation_error():
    x0 = [[[0.3, -1.0]], [[-0.5, 2.0]], [[1.2, 0.4]]]
    offset = np.array([[[1.0, 0.0]], [[0.0, 1.0]], [[-1.0, -1.0]]])
    path = graph.from_edges(3, [(-1, 0), (0, 1), (1, 0), (1, 2), (2, 1)])
    team = make_team(nominal=IntegratorChain(1, 2), topology=path, x0=x0,
                     controller=LinearConsensus(4.0), observer=make_observer("paper"),
                     leader=LeaderReference.constant([1.0, -2.0]), offset=offset)
    cfg = SimConfig(Ts=1e-3, n_steps=20_000, feed="true", dtype="float64", record_every=1000,
                    record_teams=(0,))
    res = simulate(broadcast_team(team, 1), cfg)
    final = res.trace["x"][0, -1, :, 0, :]
    np.testing.assert_allclose(final, np.array([1.0, -2.0]) + offset[:, 0], atol=1e-6)
    assert res.metrics["converged"][0] and res.metrics["final_error_rms"][0] < 1e-5


# ------------------------------------------------------------------ delay margin
# Undirected path 0 - 1 - 2, the leader pins follower 0: L + B symmetric with eigenvalues
# 0.198, 1.555, 3.247 (tests/test_linear_consensus.py).
PATH = graph.from_edges(3, [(-1, 0), (0, 1), (1, 0), (1, 2), (2, 1)])


def _discrete_margin(h_lambda: float) -> int:
    """Smallest d for which x_{k+1} = x_k - h lambda x_{k-d} is unstable: some root of
    z^(d+1) - z^d + h lambda outside the unit circle."""
    for d in range(1, 10_000):
        if np.max(np.abs(np.roots([1.0, -1.0] + [0.0] * (d - 1) + [h_lambda]))) > 1:
            return d
    raise AssertionError("no margin found")


def test_the_delay_margin_of_linear_consensus_is_olfati_saber_murrays():
    """Uniform delay tau on every link and in each follower's own state (self_delay), linear
    consensus k = 1 on single integrators, undirected graph: stable iff
    tau < pi / (2 k lambda_max(L + B)) (Olfati-Saber & Murray 2004; with a static leader the
    pinned Laplacian plays L's role). Sampled at Ts = 10 ms the margin is 48.4 samples; the
    engine's boundary must be the exact discrete one (roots of the characteristic polynomial of
    the Euler recursion, which is exact for held inputs on integrators) and within one sample of
    the continuous margin. Growth is judged by the error envelope over [40, 60] s against
    [20, 40] s, when only the lambda_max mode is left near the boundary (the other modes' own
    margins are 1.0 s and 7.9 s: they decay)."""
    Ts, k = 1e-2, 1.0
    lam = np.linalg.eigvalsh(np.asarray(PATH.pinned_laplacian()))
    continuous = np.pi / (2 * k * lam[-1]) / Ts
    exact = _discrete_margin(Ts * k * lam[-1])
    assert abs(exact - continuous) <= 1.0, (exact, continuous)
    delays = list(range(exact - 2, exact + 2))
    x0 = [[[0.3]], [[-0.5]], [[1.2]]]
    teams = []
    for d in delays:
        teams.append(make_team(nominal=IntegratorChain(1, 1), topology=PATH, x0=x0,
                               controller=LinearConsensus(k), observer=make_observer("paper"),
                               leader=LeaderReference.constant([0.0]),
                               delay=LinkDelay.uniform(3, d, max_delay=exact + 2,
                                                       self_delay=True)))
    K = 6000
    cfg = SimConfig(Ts=Ts, n_steps=K, feed="true", dtype="float64", record_every=10,
                    record_teams=tuple(range(len(teams))), path="vmap",
                    divergence_factor=1e6)
    trace = simulate(mj.stack_teams(teams), cfg).trace
    env = np.abs(trace["x"][:, :, :, 0, 0]).max(axis=2)  # (teams, samples)
    t = trace["t"][0]
    mid, late = (t >= 20) & (t < 40), t >= 40
    growth = env[:, late].max(axis=1) / env[:, mid].max(axis=1)
    for d, g in zip(delays, growth):
        assert (g > 1) == (d >= exact), (d, g, exact)


# ------------------------------------------------------------------ refusals and statuses
class _Blind(AbstractProtocol):
    """A protocol that reads rows of xi directly (not link aware)."""

    name = "blind"
    gain_names = ()
    colour = "k"

    def initial_state(self, inbox):
        return ()

    def step(self, state, inbox, nominal, Ts, k):
        e = inbox.graph.neighbourhood_error(inbox.xi, inbox.x0)
        w = e[:, 0]
        return Outbox(u=w, w=w, z=w), state


@pytest.mark.parametrize("field", ["offset", "delay"])
def test_a_protocol_that_is_not_link_aware_is_refused_offsets_and_delays(field):
    teams = _single(controller=_Blind())
    teams = with_field(teams, field, jnp.zeros((1, 1, 1, 1)) if field == "offset"
                       else LinkDelay(jnp.zeros((1, 1, 2), jnp.int32), max_delay=2))
    with pytest.raises(ValueError, match=f"Team.{field} is set but the control protocol _Blind "
                                         "is not link_aware"):
        simulate(teams, SimConfig(n_steps=10))
    simulate(_single(controller=_Blind()), SimConfig(n_steps=10))  # without them it runs


@pytest.mark.parametrize("field,spoil", [
    ("delay", lambda t: eqx.tree_at(lambda d: d.samples, LinkDelay.uniform(1, 0, max_delay=2),
                                    jnp.full((1, 2), 3, jnp.int32))),
    ("sensor", lambda t: eqx.tree_at(lambda s: s.resolution, Sensor((1, 1, 1)),
                                     jnp.full((1, 1, 1), -0.1))),
    ("sensor", lambda t: eqx.tree_at(lambda s: s.dropout, Sensor((1, 1, 1)), jnp.asarray(1.5))),
    ("actuator", lambda t: eqx.tree_at(lambda a: a.effectiveness, ActuatorFaults(1, 1),
                                       jnp.full((1, 1), 2.0))),
    ("offset", lambda t: jnp.full((1, 1, 1), jnp.nan)),
    ("actuator", lambda t: eqx.tree_at(lambda a: a.time, ActuatorFaults(1, 1),
                                       jnp.full((1,), jnp.nan))),
])
def test_out_of_range_draws_of_the_new_fields_are_invalid_parameters(field, spoil):
    """What a user's random factor can draw inside a batch (traced, so not refused by the
    constructors) is flagged per team."""
    from mowr_jax.reference import simulate_numpy
    from mowr_jax.reference.adapter import oracle_kwargs

    good = _single()
    bad = with_field(good, field, jax_batch(spoil(None)))
    cfg = SimConfig(n_steps=10)
    assert simulate(bad, cfg, invalid="status").status[0] == Status.INVALID_PARAMETERS
    with np.errstate(all="ignore"):
        ref = simulate_numpy(**oracle_kwargs(bad, cfg, record=False))
    assert ref["status"][0] == Status.INVALID_PARAMETERS  # decided independently


def jax_batch(tree):
    """A leading team axis of 1 on every leaf."""
    import jax

    return jax.tree_util.tree_map(lambda v: jnp.asarray(v)[None], tree)


def test_leaving_out_the_clip_of_infinite_plant_limits_changes_nothing():
    """simulate() compiles without the plant's clip when every plant limit is +inf (the clip
    is then the identity, NaN included); the two programs agree bit for bit."""
    from mowr_jax.engine.simulate import has_plant_limits, simulate_chunk

    teams = broadcast_team(EXAMPLE2(scenario="noise_disturbance", controller="smc1"), 64)
    assert not has_plant_limits(teams)
    cfg = SimConfig(n_steps=100)
    a = simulate_chunk(teams, cfg, plant_limit=True)[0]
    b = simulate_chunk(teams, cfg, plant_limit=False)[0]
    for name in a:
        np.testing.assert_array_equal(np.asarray(a[name]), np.asarray(b[name]), err_msg=name)
    limited = eqx.tree_at(lambda t: t.plant.u_max, teams, jnp.full((64, 3), 5.0))
    assert has_plant_limits(limited)


def test_a_stuck_wheel_without_the_static_stuck_code_is_refused_not_ignored():
    """A stuck flag set inside a batch (tree_at, or a user's factor) on faults built without
    ``sticks`` would silently not stick: refused before compiling, for studies too."""
    teams = _single(actuator=ActuatorFaults(1, 1, time=0.1))
    bad = eqx.tree_at(lambda t: t.actuator.stuck, teams, jnp.ones((1, 1, 1)))
    for invalid in ("raise", "status"):
        with pytest.raises(ValueError, match="stuck is nonzero but the static flag "
                                             "ActuatorFaults.sticks is False"):
            simulate(bad, SimConfig(n_steps=10), invalid=invalid)
