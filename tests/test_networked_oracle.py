"""Self-checks of the numpy oracle's networked and hardware effects (docs/semantics.md,
"Networked and hardware effects") against closed forms and hand-iterated recurrences.

The JAX engine is not involved: every case is built from plain numbers. Each effect at its
neutral value reproduces the run without it bit for bit; each effect has a known consequence
(a quantised measurement is q round(x / q), a constant bias shifts the consensus by the bias,
a delayed link is the delayed recurrence, a faulty wheel delivers its fraction, a stuck wheel
holds its last healthy input, dropouts occur at rate p, offsets shift the converged states).
"""

from __future__ import annotations

import numpy as np
import pytest

from mowr_jax.reference import simulate_numpy
from mowr_jax.reference.numpy_random import (
    STREAM_MEASUREMENT,
    STREAM_SENSOR,
    lane_keys,
    link_uniforms,
    normals,
)

METRICS = ("consensus_time", "converged", "reaching_time", "final_error_rms", "iae", "itae",
           "control_energy", "peak_control", "chatter_tv_rate", "chatter_switch_rate",
           "chatter_hf_fraction", "observer_error_rms", "status")


def _quiet_disturbance(B, N, C, J=1):
    z, zj = np.zeros((B, N, C)), np.zeros((B, N, C, J))
    return dict(bias=z, step_amp=z, step_time=z, colored_sigma=z, colored_omega=z, amp=zj,
                omega=zj, phase=zj)


def _leader(B, C, p0=0.0, slope=0.0, amp=0.0, omega=0.0, phase=0.0):
    f = lambda v: np.broadcast_to(np.asarray(v, dtype=float), (B, C)).copy()  # noqa: E731
    return dict(p0=f(p0), slope=f(slope), amp=f(amp), omega=f(omega), phase=f(phase))


def _chain(*, adjacency, pinning, x_init, controller="linear_consensus", gains=None, Ts=0.01,
           K=200, feed="true", leader=None, noise=0.0, observer="paper", obs_gains=None,
           alpha=0.0, kappa=0.0, g=1.0, cs=None, u_max=None, **extra):
    """A chain team batch from plain numbers: x_init (B, N, rho, C)."""
    x_init = np.asarray(x_init, dtype=float)
    B, N, rho, C = x_init.shape
    gains = {"k": 2.0} if gains is None else gains
    return simulate_numpy(
        model="chain", controller=controller, observer=observer, feed=feed, Ts=Ts, n_steps=K,
        substeps=1,
        plant=dict(alpha=np.full((B, N, rho, C), alpha), kappa=np.full((B, N, C), kappa),
                   g=np.full((B, N, C), g)),
        nominal=dict(alpha=np.full((B, rho, C), alpha), kappa=np.full((B, C), kappa),
                     g=np.full((B, C), g),
                     cs=np.ones((B, rho)) if cs is None else np.broadcast_to(cs, (B, rho))),
        adjacency=np.broadcast_to(np.asarray(adjacency, float), (B, N, N)),
        pinning=np.broadcast_to(np.asarray(pinning, float), (B, N)),
        x0=x_init, leader=_leader(B, C) if leader is None else leader,
        disturbance=_quiet_disturbance(B, N, C),
        noise_sigma=np.full((B, N, rho, C), noise),
        gains={k: np.full(B, v) for k, v in gains.items()},
        observer_gains={k: np.full(B, v) for k, v in (obs_gains or {}).items()},
        seeds=np.array([[11 + 3 * b, 5 + 7 * b] for b in range(B)], dtype=np.uint32),
        u_max=u_max, eps_consensus=1e-3, eps_reach=1e-3, f_cut=5.0, record=True, **extra)


MECANUM = dict(a=0.2, b=0.15, r=0.05)


def _hp(a, b):
    s = a + b
    return 0.25 * np.array([[1, 1, 1, 1], [-1, 1, -1, 1], [-1 / s, 1 / s, 1 / s, -1 / s]])


def _mecanum(*, x_init, Ts=0.01, K=50, controller="super_twisting", gains=None, **extra):
    """Mecanum robots (a velocity-input kinematic model) on a chain graph, pinned at 0."""
    x_init = np.asarray(x_init, dtype=float)
    B, N = x_init.shape[:2]
    plant = {k: np.full((B, N), v) for k, v in MECANUM.items()}
    nominal = {k: np.full((B,), v) for k, v in MECANUM.items()}
    plant["variant"] = nominal["variant"] = "standard"
    adj = np.zeros((B, N, N))
    for i in range(1, N):
        adj[:, i, i - 1] = 1.0
    pin = np.zeros((B, N))
    pin[:, 0] = 1.0
    gains = {"k1": 1.5, "k2": 1.0} if gains is None else gains
    return simulate_numpy(
        model="mecanum4", controller=controller, observer="smo", feed="true", Ts=Ts, n_steps=K,
        substeps=1, plant=plant, nominal=nominal, adjacency=adj, pinning=pin, x0=x_init,
        leader=_leader(B, 3, p0=[1.0, -0.5, 0.3], slope=[0.2, 0.1, 0.05]),
        disturbance=_quiet_disturbance(B, N, 3), noise_sigma=np.zeros((B, N, 1, 3)),
        gains={k: np.full(B, v) for k, v in gains.items()},
        observer_gains=dict(l1=np.full(B, 2.0)),
        seeds=np.array([[3 + b, 4 + 2 * b] for b in range(B)], dtype=np.uint32),
        eps_consensus=1e-2, eps_reach=1e-2, f_cut=5.0, record=True, **extra)


# ----------------------------------------------------------------------------------------------
# neutral values reproduce the run without the effect, bit for bit
# ----------------------------------------------------------------------------------------------
B0, N0, RHO0, C0 = 3, 3, 2, 2
ADJ0 = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.5], [0.0, 1.2, 0.0]])
PIN0 = np.array([1.0, 0.0, 0.4])


def _rich(extra, *, controller="super_twisting", dropout=False):
    """rho = 2 chain with drift, noise, a moving leader, an observer feed and (optionally)
    link dropout: every branch of the loop is exercised."""
    rng = np.random.default_rng(3)
    gains = {"k": 3.0} if controller == "linear_consensus" else {"k1": 2.0, "k2": 1.5}
    return _chain(adjacency=ADJ0, pinning=PIN0, x_init=rng.uniform(-1, 1, (B0, N0, RHO0, C0)),
                  controller=controller, gains=gains, Ts=5e-3, K=150, feed="observer",
                  leader=_leader(B0, C0, p0=[0.5, -0.2], slope=0.1, amp=0.3, omega=2.0),
                  noise=0.01, observer="sto", obs_gains={"l1": 4.0, "l2": 8.0}, alpha=-0.3,
                  kappa=0.05, cs=[2.0, 1.0], u_max=np.full(B0, 5.0),
                  link_dropout=np.array([0.0, 0.3, 0.6]) if dropout else None, **extra)


NEUTRAL = {
    "offset": dict(offset=np.zeros((B0, N0, RHO0, C0))),
    "delay": dict(link_delay=np.zeros((B0, N0, N0 + 1), int), max_delay=3),
    "bias": dict(sensor_bias=np.zeros((B0, N0, RHO0, C0))),
    "resolution": dict(sensor_resolution=np.zeros((B0, N0, RHO0, C0))),
    "sensor_dropout": dict(sensor_dropout=np.zeros(B0)),
    "plant_u_max": dict(plant_u_max=np.full((B0, N0), np.inf)),
    "plant_u_max_per_input": dict(plant_u_max=np.full((B0, N0, C0), np.inf)),
    "fault_time": dict(fault_time=np.full((B0, N0), np.inf),
                       fault_effectiveness=np.full((B0, N0, C0), 0.3),
                       fault_stuck=np.tile([1.0, 0.0], (B0, N0, 1))),
}
NEUTRAL["all"] = {k: v for d in NEUTRAL.values() for k, v in d.items()
                  if d is not NEUTRAL["plant_u_max_per_input"]}


@pytest.mark.parametrize("controller, dropout", [("super_twisting", True),
                                                 ("linear_consensus", False)])
@pytest.mark.parametrize("name", list(NEUTRAL))
def test_neutral_value_reproduces_the_run_bit_for_bit(name, controller, dropout):
    off = _rich({}, controller=controller, dropout=dropout)
    on = _rich(NEUTRAL[name], controller=controller, dropout=dropout)
    assert np.all(off["status"] == 0)
    for key in METRICS + ("x", "xhat", "u", "z", "y", "u_plant"):
        np.testing.assert_array_equal(on[key], off[key], err_msg=key)
    np.testing.assert_array_equal(off["u_plant"], off["u"])


def test_zero_delays_with_dropout_on_mecanum_bit_for_bit():
    x_init = np.array([[[[0.0, 0.0, 0.0]], [[0.5, 0.2, -0.3]]]] * 2)
    extra = dict(link_dropout=np.array([0.0, 0.5]))
    off = _mecanum(x_init=x_init, K=60, **extra)
    on = _mecanum(x_init=x_init, K=60, link_delay=np.zeros((2, 2, 3), int), max_delay=2,
                  offset=np.zeros((2, 2, 1, 3)), **extra)
    for key in METRICS + ("x", "u", "z"):
        np.testing.assert_array_equal(on[key], off[key], err_msg=key)


# ----------------------------------------------------------------------------------------------
# formation offsets
# ----------------------------------------------------------------------------------------------
def test_formation_offsets_shift_the_converged_states_by_c():
    """linear_consensus on single integrators (exact Euler): x_i -> x0 + c_i; the formation error
    is the metric (consensus reached, final error ~ 0) and the unshifted run is the shifted one
    minus c (the dynamics of x - c are those of x without offsets)."""
    C = 2
    adj = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.5, 1.0, 0.0]])
    pin = np.array([1.0, 0.0, 0.0])
    c = np.array([[[0.5, -1.0]], [[-0.3, 0.2]], [[1.0, 1.0]]])[None]  # (1, N, 1, C)
    x_init = np.array([[[[0.1, 0.0]], [[-0.4, 0.8]], [[0.3, -0.6]]]])
    lead = _leader(1, C, p0=[0.7, -0.2])
    on = _chain(adjacency=adj, pinning=pin, x_init=x_init, gains={"k": 5.0}, K=600, leader=lead,
                offset=c)
    np.testing.assert_allclose(on["x"][0, -1] - on["x0"][0, -1], c[0], atol=1e-9)
    assert on["converged"][0] and on["status"][0] == 0
    assert on["final_error_rms"][0] < 1e-8
    # the shifted problem: x~ = x - c starts at x_init - c and follows the offset-free dynamics
    free = _chain(adjacency=adj, pinning=pin, x_init=x_init - c, gains={"k": 5.0}, K=600,
                  leader=lead)
    np.testing.assert_allclose(on["x"] - c[:, None], free["x"], atol=1e-14)
    np.testing.assert_allclose(on["iae"], free["iae"], rtol=1e-12)
    np.testing.assert_allclose(on["consensus_time"], free["consensus_time"], rtol=0)
    np.testing.assert_allclose(on["reaching_time"], free["reaching_time"], rtol=0)
    # the observer error does not see the offsets (xhat - x, feed true, paper observer)
    np.testing.assert_allclose(on["observer_error_rms"], free["observer_error_rms"], atol=1e-12)


def test_offset_divergence_uses_the_formation_error():
    """The divergence rule and its scale use the formation error x - c - x0: a follower that
    starts near the leader (raw error 0.4) and moves 5 away into its formation slot (formation
    error from 5.4 to 0) is not divergence, although its raw error grows past 10 x 0.4."""
    c = np.full((1, 1, 1, 1), -5.0)
    out = _chain(adjacency=np.zeros((1, 1)), pinning=[1.0], x_init=np.full((1, 1, 1, 1), 0.4),
                 gains={"k": 5.0}, K=400, offset=c)
    assert np.abs(out["x"][0, -1, 0, 0, 0] + 5.0) < 1e-6
    assert out["status"][0] == 0 and out["converged"][0]
    np.testing.assert_allclose(out["iae"], 0.01 * np.sum(
        np.abs(out["x"][0, :, 0, 0, 0] + 5.0 - out["x0"][0, :, 0, 0])), rtol=1e-12)


# ----------------------------------------------------------------------------------------------
# communication delay
# ----------------------------------------------------------------------------------------------
def test_delayed_pin_linear_consensus_is_the_delayed_recurrence():
    """One follower, rho = 1, pinned to a ramp with delay d: x_{k+1} = x_k + Ts k b
    (x0(max(k - d, 0)) - x_k)."""
    Ts, kg, bpin, d, K = 0.05, 2.0, 1.5, 3, 12
    lead = _leader(1, 1, p0=0.4, slope=0.8)
    out = _chain(adjacency=np.zeros((1, 1)), pinning=[bpin], x_init=np.zeros((1, 1, 1, 1)),
                 gains={"k": kg}, Ts=Ts, K=K, leader=lead,
                 link_delay=np.array([[[0, d]]]), max_delay=5)
    x0 = lambda m: 0.4 + 0.8 * max(m, 0) * Ts  # noqa: E731
    x = [0.0]
    for k in range(K - 1):
        x.append(x[-1] + Ts * kg * bpin * (x0(k - d) - x[-1]))
    np.testing.assert_allclose(out["x"][0, :, 0, 0, 0], x, rtol=0, atol=1e-14)
    # the metric uses the undelayed leader
    np.testing.assert_allclose(out["iae"][0], Ts * np.sum(np.abs(
        np.array(x) - (0.4 + 0.8 * Ts * np.arange(K)))), rtol=1e-12)


def test_the_diagonal_of_the_delays_is_the_own_state_latency():
    """samples[i, i] = d delays follower i's own broadcast in its own neighbourhood error
    (docs/semantics.md): one follower pinned to a ramp with pin delay dp and own latency d,
    x_{k+1} = x_k + Ts k b (x0(max(k - dp, 0)) - x_{max(k - d, 0)}), by hand."""
    Ts, kg, bpin, d, dp, K = 0.05, 2.0, 1.5, 2, 3, 14
    lead = _leader(1, 1, p0=0.4, slope=0.8)
    out = _chain(adjacency=np.zeros((1, 1)), pinning=[bpin], x_init=np.zeros((1, 1, 1, 1)),
                 gains={"k": kg}, Ts=Ts, K=K, leader=lead,
                 link_delay=np.array([[[d, dp]]]), max_delay=5)
    x0 = lambda m: 0.4 + 0.8 * max(m, 0) * Ts  # noqa: E731
    x = [0.0]
    for k in range(K - 1):
        x.append(x[-1] + Ts * kg * bpin * (x0(k - dp) - x[max(k - d, 0)]))
    np.testing.assert_allclose(out["x"][0, :, 0, 0, 0], x, rtol=0, atol=1e-14)


def test_delayed_edge_and_rate_with_equivalent_control():
    """Two followers, rho = 1, smc1 through the distributed equivalent control, feed true:
    follower 0 is pinned with delay d0, follower 1 hears follower 0 with delay d1 and
    (D_1 = a). Hand-iterated from step 6 with delays:
    w_0 = (b r(k - d0) + 0 - v_0) / b, v_0 = -k1 sign(b (x0(k - d0) - x_0)),
    w_1 = (a w_0(k - 1 - d1) - v_1) / a, v_1 = -k1 sign(a (x_0(k - d1) - x_1)), x+ = x + Ts w."""
    Ts, k1, a, b, d0, d1, K = 0.02, 0.7, 0.8, 1.3, 2, 3, 25
    lead = _leader(1, 1, p0=0.3, amp=0.5, omega=3.0)
    delays = np.array([[[0, 0, d0], [d1, 0, 0]]])
    out = _chain(adjacency=[[0.0, 0.0], [a, 0.0]], pinning=[b, 0.0],
                 x_init=np.array([[[[-0.2]], [[0.6]]]]), controller="smc1", gains={"k1": k1},
                 Ts=Ts, K=K, leader=lead, link_delay=delays, max_delay=4)
    L0 = lambda m: 0.3 + 0.5 * np.sin(3.0 * max(m, 0) * Ts)  # noqa: E731
    R0 = lambda m: 0.5 * 3.0 * np.cos(3.0 * max(m, 0) * Ts)  # noqa: E731
    x = [np.array([-0.2, 0.6])]
    w_hist = []
    for k in range(K - 1):
        x0k = x[-1]
        v0 = -k1 * np.sign(b * (L0(k - d0) - x0k[0]))
        w0 = (b * R0(k - d0) - v0) / b
        past = x[max(k - d1, 0)][0]
        v1 = -k1 * np.sign(a * (past - x0k[1]))
        w0_old = w_hist[k - 1 - d1][0] if k - 1 - d1 >= 0 else 0.0
        w1 = (a * w0_old - v1) / a
        w_hist.append((w0, w1))
        x.append(x0k + Ts * np.array([w0, w1]))
    np.testing.assert_allclose(out["x"][0, :, :, 0, 0], np.array(x), rtol=0, atol=1e-13)
    np.testing.assert_allclose(out["u"][0, :-1, :, 0], np.array(w_hist), rtol=0, atol=1e-13)


@pytest.mark.parametrize("d", [0, 2, 7])
def test_delayed_pin_adds_slope_times_delay_to_the_ramp_lag(d):
    """Known effect: one follower pinned to a ramp (slope s) with linear_consensus gain k and pin
    b has the steady lag s / (k b) + s d Ts (x_{k+1} = x_k + Ts k b (x0(k - d) - x_k): the
    error obeys e+ = (1 - Ts k b) e + s Ts (1 + Ts k b d)), in every metric's error too."""
    Ts, kg, bpin, s = 0.01, 4.0, 1.0, 0.6
    out = _chain(adjacency=np.zeros((1, 1)), pinning=[bpin], x_init=np.zeros((1, 1, 1, 1)),
                 gains={"k": kg}, Ts=Ts, K=1000, leader=_leader(1, 1, slope=s),
                 link_delay=np.array([[[0, d]]]), max_delay=8)
    lag = s / (kg * bpin) + s * d * Ts
    np.testing.assert_allclose(out["x0"][0, -1, 0, 0] - out["x"][0, -1, 0, 0, 0], lag,
                               rtol=1e-9)
    np.testing.assert_allclose(out["final_error_rms"], lag, rtol=1e-6)


# ----------------------------------------------------------------------------------------------
# sensors
# ----------------------------------------------------------------------------------------------
def test_quantised_biased_measurement_is_q_round():
    """y = Q(x + bias + sigma n) with Q(v) = q round(v / q) (half to even), exact where q = 0."""
    B, N, rho, C, K = 2, 2, 2, 2, 30
    rng = np.random.default_rng(0)
    bias = rng.uniform(-0.1, 0.1, (B, N, rho, C))
    q = np.array([0.05, 0.0, 0.01, 0.2])[None, None].reshape(1, 1, rho, C) * np.ones((B, N, 1, 1))
    out = _chain(adjacency=[[0.0, 0.0], [1.0, 0.0]], pinning=[1.0, 0.0],
                 x_init=rng.uniform(-1, 1, (B, N, rho, C)), controller="paper_hosm",
                 gains={"k1": 1.0, "k2": 0.5}, K=K, feed="measurement", noise=0.02,
                 leader=_leader(B, C, p0=0.3, amp=0.2, omega=1.0), sensor_bias=bias,
                 sensor_resolution=q)
    seeds = np.array([[11 + 3 * b, 5 + 7 * b] for b in range(B)], dtype=np.uint32)
    for k in range(K):
        n = normals(seeds, STREAM_MEASUREMENT, k, N * rho * C).reshape(B, N, rho, C)
        v = out["x"][:, k] + bias + 0.02 * n
        want = np.where(q > 0, q * np.round(v / np.where(q > 0, q, 1.0)), v)
        np.testing.assert_array_equal(out["y"][:, k], want)
    # on the grid, and exact where q = 0
    y = out["y"]
    assert np.allclose(y[..., 0, 0] / 0.05, np.round(y[..., 0, 0] / 0.05), atol=1e-9)
    assert np.allclose(y[..., 1, 1] / 0.2, np.round(y[..., 1, 1] / 0.2), atol=1e-9)
    # round half to even: 0.25 / 0.1 -> 2 (not 3); 0.35 / 0.1 -> 4
    half = _chain(adjacency=np.zeros((1, 1)), pinning=[1.0], x_init=np.full((1, 1, 1, 1), 0.25),
                  K=1, sensor_resolution=np.full((1, 1, 1, 1), 0.5))
    assert half["y"][0, 0, 0, 0, 0] == 0.0  # 0.25 / 0.5 = 0.5 -> 0
    half = _chain(adjacency=np.zeros((1, 1)), pinning=[1.0], x_init=np.full((1, 1, 1, 1), 0.75),
                  K=1, sensor_resolution=np.full((1, 1, 1, 1), 0.5))
    assert half["y"][0, 0, 0, 0, 0] == 1.0  # 1.5 -> 2


def test_constant_bias_gives_the_known_steady_state_offset():
    """linear_consensus, single integrators, feed measurement: the loop drives y = x + bias to
    the leader, so every follower settles at x_i = x0 - bias_i (connected, pinned graph)."""
    B, N, C = 2, 3, 2
    rng = np.random.default_rng(1)
    bias = rng.uniform(-0.2, 0.2, (B, N, 1, C))
    adj = np.array([[0.0, 0.5, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
    out = _chain(adjacency=adj, pinning=[1.0, 0.0, 0.0], x_init=rng.uniform(-1, 1, (B, N, 1, C)),
                 gains={"k": 5.0}, K=800, feed="measurement", leader=_leader(B, C, p0=0.4),
                 sensor_bias=bias)
    np.testing.assert_allclose(out["x"][:, -1], 0.4 - bias, atol=1e-9)
    # the metric sees the true (biased) consensus error: rms of the bias
    np.testing.assert_allclose(out["final_error_rms"], np.sqrt(np.mean(bias.reshape(B, -1) ** 2,
                                                                       axis=1)), rtol=1e-6)


def test_measurement_dropout_holds_and_follows_stream_3():
    """The sensor of follower i delivers nothing in sample k >= 1 iff u_lo(k, 3, i, 0) < p; it
    then holds its last value (every state of i); y_0 always arrives. The rate is p within five
    binomial standard deviations."""
    B, N, rho, C, K, p = 4, 3, 2, 1, 400, 0.3
    out = _chain(adjacency=[[0, 0, 0], [1.0, 0, 0], [0, 1.0, 0]], pinning=[1.0, 0, 0],
                 x_init=np.full((B, N, rho, C), 0.2), controller="smc1", gains={"k1": 0.5},
                 K=K, feed="measurement", noise=0.05, sensor_dropout=np.full(B, p))
    seeds = np.array([[11 + 3 * b, 5 + 7 * b] for b in range(B)], dtype=np.uint32)
    lanes = lane_keys(seeds, STREAM_SENSOR, N)
    lost = np.stack([link_uniforms(seeds, lanes, k) < p for k in range(K)], axis=1)  # (B, K, N)
    lost[:, 0] = False
    y = out["y"]
    held = np.all(y[:, 1:] == y[:, :-1], axis=(-2, -1))  # (B, K-1, N), noise: else never equal
    np.testing.assert_array_equal(held, lost[:, 1:])
    # the held value is the last delivered one, and what the controller uses (feed measurement)
    k_lost = np.argwhere(lost[0, :, 1])[0, 0]
    np.testing.assert_array_equal(y[0, k_lost, 1], y[0, k_lost - 1, 1])
    rate, n = lost[:, 1:].mean(), lost[:, 1:].size
    assert abs(rate - p) < 5 * np.sqrt(p * (1 - p) / n), rate
    # the uniforms of one sample are not shared between followers
    assert not np.all(lost[..., 0] == lost[..., 1])


def test_measurement_dropout_feeds_the_observer_the_held_value():
    """The paper observer integrates rhs^(y_k, u_k, d_k): with y held, its increment is computed
    from the held measurement."""
    B, N, rho, C, K, Ts = 1, 1, 1, 1, 60, 0.01
    out = _chain(adjacency=np.zeros((1, 1)), pinning=[1.0], x_init=np.full((B, N, rho, C), 0.5),
                 controller="smc1", gains={"k1": 0.5}, K=K, Ts=Ts, feed="observer", noise=0.05,
                 observer="paper", alpha=-1.0, sensor_dropout=np.full(B, 0.5))
    y, u, xhat = out["y"][0, :, 0, 0, 0], out["u"][0, :, 0, 0], out["xhat"][0, :, 0, 0, 0]
    np.testing.assert_allclose(xhat[1:], xhat[:-1] + Ts * (-1.0 * y[:-1] + u[:-1]), atol=1e-14)
    assert np.sum(y[1:] == y[:-1]) > 10


# ----------------------------------------------------------------------------------------------
# actuators
# ----------------------------------------------------------------------------------------------
def _mecanum_G(theta, r=MECANUM["r"]):
    c, s = np.cos(theta), np.sin(theta)
    rot_t = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    return r * rot_t @ _hp(MECANUM["a"], MECANUM["b"])


@pytest.mark.parametrize("effectiveness", [0.5, 0.0])
def test_faulty_wheel_one_step_on_mecanum(effectiveness):
    """Fault active from k = 0 on follower 1, wheel FR: x_1 = x_0 + Ts G(theta_0) (e * u),
    the commanded u (metrics, observer) unchanged."""
    x_init = np.array([[[[0.0, 0.0, 0.0]], [[0.5, 0.2, 0.4]]]])
    eff = np.ones((1, 2, 4))
    eff[0, 1, 1] = effectiveness
    Ts = 0.02
    out = _mecanum(x_init=x_init, Ts=Ts, K=3, fault_time=np.array([[np.inf, 0.0]]),
                   fault_effectiveness=eff)
    ref = _mecanum(x_init=x_init, Ts=Ts, K=3)
    u0 = out["u"][0, 0, 1]
    np.testing.assert_array_equal(u0, ref["u"][0, 0, 1])  # same command at k = 0
    delivered = u0 * eff[0, 1]
    np.testing.assert_allclose(out["u_plant"][0, 0, 1], delivered, rtol=0, atol=0)
    x1 = x_init[0, 1, 0] + Ts * _mecanum_G(x_init[0, 1, 0, 2]) @ delivered
    np.testing.assert_allclose(out["x"][0, 1, 1, 0], x1, rtol=0, atol=1e-15)
    # the healthy follower is untouched in that step
    np.testing.assert_array_equal(out["x"][0, 1, 0], ref["x"][0, 1, 0])
    np.testing.assert_array_equal(out["u_plant"][0, :, 0], out["u"][0, :, 0])


def test_stuck_wheel_holds_its_last_healthy_input():
    """Fault at t_f = 5.5 Ts (first faulty sample k = 6): the stuck wheel delivers the input it
    delivered at k = 5 from then on; the other wheels deliver effectiveness * u; before the
    fault everything is delivered as commanded. Stuck from k = 0 delivers 0."""
    Ts, K = 0.01, 30
    x_init = np.array([[[[0.0, 0.0, 0.0]], [[0.5, 0.2, 0.4]]]] * 2)
    stuck = np.zeros((2, 2, 4))
    stuck[:, 1, 2] = 1.0
    eff = np.ones((2, 2, 4))
    eff[:, 1, 0] = 0.25
    eff[:, 1, 2] = 0.5  # ignored where stuck
    out = _mecanum(x_init=x_init, Ts=Ts, K=K, fault_time=np.array([[np.inf, 5.5 * Ts],
                                                                  [np.inf, 0.0]]),
                   fault_effectiveness=eff, fault_stuck=stuck)
    u, ua = out["u"], out["u_plant"]
    np.testing.assert_array_equal(ua[0, :6], u[0, :6])
    np.testing.assert_array_equal(ua[0, 6:, 1, 2], np.full(K - 6, u[0, 5, 1, 2]))
    np.testing.assert_array_equal(ua[0, 6:, 1, 0], 0.25 * u[0, 6:, 1, 0])
    np.testing.assert_array_equal(ua[0, 6:, 1, [1, 3]], u[0, 6:, 1, [1, 3]])
    np.testing.assert_array_equal(ua[:, :, 0], u[:, :, 0])  # follower 0 never faulty
    np.testing.assert_array_equal(ua[1, :, 1, 2], np.zeros(K))
    assert np.ptp(u[0, 6:, 1, 2]) > 0  # the command keeps changing; the wheel does not
    # the plant integrates the delivered input: x_{k+1} = x_k + Ts G(theta_k) ua_k
    for k in (5, 6, 20):
        xk = out["x"][0, k, 1, 0]
        np.testing.assert_allclose(out["x"][0, k + 1, 1, 0],
                                   xk + Ts * _mecanum_G(xk[2]) @ ua[0, k, 1], atol=1e-14)


def test_plant_input_limit_clips_what_the_plant_receives():
    """The plant clips to its own u_max (per follower, or per input), separately from the
    nominal limit of step 7; the metrics see the commanded u."""
    x_init = np.array([[[[2.0, -2.0]], [[-3.0, 1.0]]]])
    common = dict(adjacency=[[0.0, 0.0], [1.0, 0.0]], pinning=[1.0, 0.0], x_init=x_init,
                  gains={"k": 4.0}, K=100, u_max=np.array([6.0]))
    out = _chain(plant_u_max=np.array([[1.0, 2.5]]), **common)
    u, ua = out["u"], out["u_plant"]
    assert np.abs(u).max() == 6.0  # the nominal limit
    np.testing.assert_array_equal(ua[0, :, 0], np.clip(u[0, :, 0], -1.0, 1.0))
    np.testing.assert_array_equal(ua[0, :, 1], np.clip(u[0, :, 1], -2.5, 2.5))
    np.testing.assert_allclose(out["x"][0, 1:, :, 0], out["x"][0, :-1, :, 0] + 0.01 * ua[0, :-1],
                               atol=1e-15)
    np.testing.assert_allclose(out["peak_control"], 6.0)
    per_input = _chain(plant_u_max=np.array([[[1.0, 1.0], [2.5, 2.5]]]), **common)
    for key in METRICS + ("x", "u_plant"):
        np.testing.assert_array_equal(per_input[key], out[key], err_msg=key)
    per_ch = _chain(plant_u_max=np.array([[[0.5, 3.0], [3.0, 0.5]]]), **common)
    np.testing.assert_array_equal(per_ch["u_plant"][0, :, 0, 0],
                                  np.clip(per_ch["u"][0, :, 0, 0], -0.5, 0.5))
    np.testing.assert_array_equal(per_ch["u_plant"][0, :, 1, 1],
                                  np.clip(per_ch["u"][0, :, 1, 1], -0.5, 0.5))
