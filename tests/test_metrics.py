"""Online metrics (mowr_jax.metrics) against closed forms on synthetic signals.

Every test drives init/update/finalize over a whole synthetic trajectory (lax.scan, or a Python
loop for the eager comparison) and checks values, not shapes.
"""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mowr_jax.metrics import (
    METRIC_NAMES,
    MetricsSettings,
    MetricsState,
    finalize_metrics,
    init_metrics,
    update_metrics,
)

N, RHO, C, M = 2, 2, 2, 3
# Per-element weights of the error signal, max |w| = 1 (so max|delta| = amplitude).
W = np.array([[[1.0, -0.5], [0.25, -0.8]], [[0.3, 0.9], [-0.6, 0.1]]])
W_MEAN_ABS = float(np.mean(np.abs(W)))
A_U = np.array([[1.0, 2.0, 0.5], [1.5, 0.25, 3.0]])  # per-input amplitudes of u


def _settings(K, Ts=1e-3, eps_consensus=1e-2, eps_reach=1e-2, f_cut=10.0):
    return MetricsSettings(
        Ts=Ts, eps_consensus=eps_consensus, eps_reach=eps_reach, f_cut=f_cut, n_steps=K
    )


def _fill(K, delta=None, z=None, u=None, obs=None, dtype=jnp.float64):
    delta = np.zeros((K, N, RHO, C)) if delta is None else delta
    z = np.zeros((K, N, C)) if z is None else z
    u = np.zeros((K, N, M)) if u is None else u
    obs = np.zeros((K, N, RHO, C)) if obs is None else obs
    return tuple(jnp.asarray(a, dtype) for a in (delta, z, u, obs))


def _scan_impl(settings, delta, z, u, obs):
    K = delta.shape[0]
    s0 = init_metrics(settings, u[0], delta[0])

    def body(s, xs):
        k, d, zz, uu, oo = xs
        return update_metrics(s, settings, k, delta=d, z_true=zz, u=uu, obs_err=oo), None

    s, _ = jax.lax.scan(body, s0, (jnp.arange(K, dtype=jnp.int32), delta, z, u, obs))
    return finalize_metrics(s, settings)


_scan = jax.jit(_scan_impl)


def run(settings, **signals):
    K = settings.n_steps
    dtype = signals.pop("dtype", jnp.float64)
    out = _scan(settings, *_fill(K, dtype=dtype, **signals))
    return {k: np.asarray(v) for k, v in out.items()}


def run_eager(settings, **signals):
    """Plain Python loop, no jit, no scan."""
    K = settings.n_steps
    delta, z, u, obs = _fill(K, **signals)
    s = init_metrics(settings, u[0], delta[0])
    for k in range(K):
        s = update_metrics(
            s, settings, jnp.int32(k), delta=delta[k], z_true=z[k], u=u[k], obs_err=obs[k]
        )
    return {k: np.asarray(v) for k, v in finalize_metrics(s, settings).items()}


def _decay(K, Ts, E0, lam):
    t = np.arange(K) * Ts
    return E0 * np.exp(-lam * t)


# --------------------------------------------------------------------------- consensus / reaching


def test_consensus_and_reaching_time_of_exponential_decay():
    K, Ts = 3000, 1e-3
    E0, lam, eps = 1.5, 2.0, 1e-2
    Z0, mu, eps_r = 0.7, 5.0, 1e-3
    env = _decay(K, Ts, E0, lam)
    zenv = _decay(K, Ts, Z0, mu)
    delta = env[:, None, None, None] * W
    z = zenv[:, None, None] * np.array([[0.2, -1.0], [0.5, 0.9]])
    out = run(_settings(K, Ts, eps, eps_r), delta=delta, z=z)

    for got, t_c in (
        (out["consensus_time"], math.log(E0 / eps) / lam),
        (out["reaching_time"], math.log(Z0 / eps_r) / mu),
    ):
        # k* = last k with t_k < t_c, so the metric is the first grid time >= t_c.
        frac = t_c / Ts - math.floor(t_c / Ts)
        assert 1e-6 < frac < 1 - 1e-6  # t_c not on the grid: the closed form is unambiguous
        assert t_c <= got < t_c + Ts
        assert got == pytest.approx(math.ceil(t_c / Ts) * Ts, abs=1e-12)
    assert out["converged"]


def test_consensus_time_outside_at_end_inside_always_and_boundary():
    K, Ts, eps = 400, 1e-2, 0.1
    # Slow decay that is still outside the band at the last sample -> NaN, not converged.
    slow = _decay(K, Ts, 1.0, 0.1)
    assert slow[-1] > eps
    out = run(
        _settings(K, Ts, eps, eps),
        delta=slow[:, None, None, None] * W,
        z=slow[:, None, None] * np.ones((N, C)),
    )
    assert np.isnan(out["consensus_time"]) and not out["converged"]
    assert np.isnan(out["reaching_time"])

    # Always inside -> 0, converged.
    out = run(_settings(K, Ts, eps, eps), delta=np.full((K, N, RHO, C), 0.5 * eps))
    assert out["consensus_time"] == 0.0 and out["converged"]
    assert out["reaching_time"] == 0.0

    # Last violation at k = K-2 -> (K-1) Ts, finite; a single violation at K-1 -> NaN.
    d = np.zeros((K, N, RHO, C))
    d[K - 2, 1, 0, 1] = 2 * eps
    out = run(_settings(K, Ts, eps, eps), delta=d)
    assert out["consensus_time"] == pytest.approx((K - 1) * Ts, rel=1e-12) and out["converged"]
    d[K - 1, 0, 1, 0] = -2 * eps
    out = run(_settings(K, Ts, eps, eps), delta=d)
    assert np.isnan(out["consensus_time"]) and not out["converged"]

    # A NaN (diverged) sample counts as outside the band.
    d = np.zeros((K, N, RHO, C))
    d[K // 2, 0, 0, 0] = np.nan
    out = run(_settings(K, Ts, eps, eps), delta=d)
    assert out["consensus_time"] == pytest.approx((K // 2 + 1) * Ts, rel=1e-12)


# --------------------------------------------------------------------------- error integrals


def test_iae_itae_of_exponential_closed_forms():
    K, Ts, E0, lam = 2000, 2e-3, 1.3, 1.7
    T = K * Ts
    delta = _decay(K, Ts, E0, lam)[:, None, None, None] * W
    out = run(_settings(K, Ts), delta=delta)
    a = W_MEAN_ABS * E0  # mean|delta_k| = a exp(-lam t_k)

    # Exact discrete (geometric-series) closed forms of the left Riemann sums.
    q = math.exp(-lam * Ts)
    iae_sum = Ts * a * (1 - q**K) / (1 - q)
    itae_sum = Ts**2 * a * q * (1 - K * q ** (K - 1) + (K - 1) * q**K) / (1 - q) ** 2
    assert out["iae"] == pytest.approx(iae_sum, rel=1e-11)
    assert out["itae"] == pytest.approx(itae_sum, rel=1e-11)

    # Continuous integrals. f(t) = a e^{-lam t} is decreasing, so the left Riemann sum S over
    # [0, T] satisfies 0 <= S - I <= Ts (f(0) - f(T)) (telescoping the per-interval bound).
    iae_int = a * (1 - math.exp(-lam * T)) / lam
    assert 0.0 <= out["iae"] - iae_int <= Ts * a * (1 - math.exp(-lam * T))
    # g(t) = t f(t) rises to g_max = a / (lam e) at t = 1/lam < T and then decays, so
    # |S - I| <= sum_k Ts * osc_k(g) <= Ts * TV(g, [0, T]) = Ts * (2 g_max - g(T)).
    itae_int = a * (1 - math.exp(-lam * T) * (1 + lam * T)) / lam**2
    tv_g = 2 * a / (lam * math.e) - a * T * math.exp(-lam * T)
    assert abs(out["itae"] - itae_int) <= Ts * tv_g
    # A right Riemann sum (t_{k+1}) would undershoot the decreasing integrand: excluded above.


def test_final_error_rms_window_and_observer_rms():
    K, Ts = 1003, 1e-3  # ceil(0.8 K) = ceil(802.4) = 803
    k0 = 803
    c = 0.37
    delta = np.broadcast_to(c * W, (K, N, RHO, C)).copy()
    delta[:k0] = 100.0  # before the window (k = 802 included): must not count
    obs_off = np.array([[[0.1, -0.2], [0.05, 0.0]], [[-0.3, 0.4], [0.2, -0.1]]])
    obs = np.broadcast_to(obs_off, (K, N, RHO, C))
    out = run(_settings(K, Ts), delta=delta, obs=obs)
    assert out["final_error_rms"] == pytest.approx(c * math.sqrt(np.mean(W**2)), rel=1e-12)
    assert out["observer_error_rms"] == pytest.approx(math.sqrt(np.mean(obs_off**2)), rel=1e-12)

    # Empty window (K < 5): NaN by definition (mean over no samples).
    out = run(_settings(4, Ts), delta=np.ones((4, N, RHO, C)))
    assert np.isnan(out["final_error_rms"])


# --------------------------------------------------------------------------- control metrics


def test_control_energy_and_peak_on_sinusoid():
    K, Ts, P = 4000, 1e-3, 200  # 20 whole periods; P divisible by 4 -> a sample at each crest
    k = np.arange(K)
    u = A_U * np.sin(2 * np.pi * k / P)[:, None, None]
    out = run(_settings(K, Ts), u=u)
    # sum_k sin^2 over whole periods = K/2 exactly.
    assert out["control_energy"] == pytest.approx(Ts * K * np.mean(A_U**2) / 2, rel=1e-12)
    assert out["peak_control"] == pytest.approx(A_U.max(), rel=1e-12)
    # Negative crest dominates if it is larger: flip sign of one input.
    out = run(_settings(K, Ts), u=-u)
    assert out["peak_control"] == pytest.approx(A_U.max(), rel=1e-12)


def test_chatter_square_waves_and_triangle():
    K, Ts = 1001, 1e-3
    k = np.arange(K)
    KT = K * Ts

    # Square wave, period P = 8 samples: jumps of 2A at k = 4, 8, ..., <= K-1.
    P = 8
    u = A_U * np.where(k % P < P // 2, 1.0, -1.0)[:, None, None]
    n_jumps = (K - 1) // (P // 2)  # = 250
    out = run(_settings(K, Ts), u=u)
    assert out["chatter_tv_rate"] == pytest.approx(np.mean(2 * A_U) * n_jumps / KT, rel=1e-12)
    # Between jumps the increment is 0, so no strict reversal ever happens.
    assert out["chatter_switch_rate"] == 0.0

    # Period 2 (alternates every sample): reversal at every k = 2..K-1 of every input.
    u = A_U * np.where(k % 2 == 0, 1.0, -1.0)[:, None, None]
    out = run(_settings(K, Ts), u=u)
    assert out["chatter_tv_rate"] == pytest.approx(np.mean(2 * A_U) * (K - 1) / KT, rel=1e-12)
    assert out["chatter_switch_rate"] == pytest.approx((K - 2) / KT, rel=1e-12)

    # Triangle 0,1,..,5,4,..,1,0,.. (period 10), |du| = A/5 at every k >= 1; the increment's
    # sign flips at k = 6 (after the crest at 5) and k = 11 (after the trough at 10), mod 10.
    tri = np.abs((k + 5) % 10 - 5) / 5.0
    u = A_U * tri[:, None, None]
    out = run(_settings(K, Ts), u=u)
    n_rev = len(range(6, K, 5))  # k in {6, 11, 16, ...} <= K-1
    assert out["chatter_tv_rate"] == pytest.approx(np.mean(A_U) / 5 * (K - 1) / KT, rel=1e-12)
    assert out["chatter_switch_rate"] == pytest.approx(n_rev / KT, rel=1e-12)


@pytest.mark.parametrize("ratio", [1 / 20, 20.0])
def test_chatter_hf_fraction_of_sinusoid(ratio):
    Ts, fc = 1e-4, 10.0
    f = ratio * fc  # 0.5 Hz (20000 samples/period) or 200 Hz (50 samples/period)
    K = 200_000  # a whole number of periods for both -> sum u^2 = K A^2 / 2 exactly
    k = np.arange(K)
    w = 2 * np.pi * f * Ts
    amps, phases = np.array([1.0, 2.0]), np.array([0.3, 1.1])
    u = np.zeros((K, N, M))
    u[:, 0, 0] = amps[0] * np.sin(w * k + phases[0])
    u[:, 1, 2] = amps[1] * np.sin(w * k + phases[1])
    out = run(_settings(K, Ts, f_cut=fc), u=u)
    got = float(out["chatter_hf_fraction"])

    g_cont = ratio**2 / (1 + ratio**2)  # continuous first-order high-pass power gain
    # The filter is the backward-Euler discretisation H(z) = alpha (1 - z^-1) / (1 - alpha z^-1);
    # its exact steady-state power gain at omega = 2 pi f Ts:
    alpha = 1 / (1 + 2 * np.pi * fc * Ts)
    s2 = 4 * np.sin(w / 2) ** 2
    g_disc = alpha**2 * s2 / ((1 - alpha) ** 2 + alpha * s2)
    # Start-up transient: h_k = h_ss_k + e_k with e_k = -h_ss_0 alpha^k, |h_ss| <= A sqrt(g).
    # sum h^2 - sum h_ss^2 = 2 sum h_ss e + sum e^2, bounded by
    # A^2 g (2 / (1 - alpha) + 1 / (1 - alpha^2)), against sum h_ss^2 = g K A^2 / 2 (whole periods).
    rel_transient = (2 / (1 - alpha) + 1 / (1 - alpha**2)) / (K / 2)  # ~4e-3 here
    assert abs(got / g_disc - 1) <= rel_transient + 1e-9
    # Against the continuous gain: add the discretisation error (~0.6 % at f = 20 fc).
    assert abs(got / g_cont - 1) <= abs(g_disc / g_cont - 1) + rel_transient + 1e-9
    assert abs(got / g_cont - 1) < 0.02


def test_hf_fraction_zero_control_is_zero():
    out = run(_settings(50), u=np.zeros((50, N, M)))
    assert out["chatter_hf_fraction"] == 0.0
    assert out["control_energy"] == 0.0 and out["chatter_tv_rate"] == 0.0


# --------------------------------------------------------------------------- transforms


def _random_signals(K, seed=0):
    rng = np.random.default_rng(seed)
    t = np.arange(K)[:, None, None, None] * 1e-2
    delta = rng.normal(size=(K, N, RHO, C)) * np.exp(-10 * t)
    z = rng.normal(size=(K, N, C)) * np.exp(-12 * t[..., 0])
    u = rng.normal(size=(K, N, M))
    obs = 0.1 * rng.normal(size=(K, N, RHO, C))
    return dict(delta=delta, z=z, u=u, obs=obs)


def test_jit_scan_equals_eager_loop():
    K = 60
    st = _settings(K, Ts=1e-2, eps_consensus=0.05, eps_reach=0.05, f_cut=3.0)
    sig = _random_signals(K)
    a, b = run(st, **sig), run_eager(st, **sig)
    assert set(a) == set(b) == set(METRIC_NAMES)
    for name in METRIC_NAMES:
        np.testing.assert_allclose(
            a[name], b[name], rtol=1e-13, atol=0, equal_nan=True, err_msg=name
        )
    assert 0 < a["consensus_time"] < K * 1e-2  # a non-trivial value was compared


def test_settings_are_leaves_vmap_over_teams_no_retrace():
    K = 80
    traces = []

    def f(settings, delta, z, u, obs):
        traces.append(1)
        return _scan_impl(settings, delta, z, u, obs)

    fj = jax.jit(f)
    sig = _fill(K, **_random_signals(K, seed=1))
    eps = [0.02, 0.05, 0.2]
    fcs = [1.0, 5.0, 30.0]
    singles = [fj(_settings(K, 1e-2, e, e, fc), *sig) for e, fc in zip(eps, fcs, strict=True)]
    assert len(traces) == 1  # changing numeric settings did not retrace
    assert len({float(s["consensus_time"]) for s in singles}) == 3

    batched = MetricsSettings(
        Ts=jnp.full((3,), 1e-2),
        eps_consensus=jnp.asarray(eps),
        eps_reach=jnp.asarray(eps),
        f_cut=jnp.asarray(fcs),
        n_steps=K,
    )
    bsig = tuple(jnp.stack([s] * 3) for s in sig)
    out = jax.jit(jax.vmap(_scan_impl))(batched, *bsig)
    for i, single in enumerate(singles):
        for name in METRIC_NAMES:
            np.testing.assert_allclose(out[name][i], single[name], rtol=1e-13, equal_nan=True)


def test_grad_iae_wrt_decay_rate_matches_finite_differences():
    K, Ts, E0 = 500, 1e-2, 1.2
    st = _settings(K, Ts)
    t = jnp.arange(K) * Ts
    Wj = jnp.asarray(W)

    def metrics(lam):
        delta = E0 * jnp.exp(-lam * t)[:, None, None, None] * Wj[None]
        return _scan_impl(st, *_fill(K, delta=delta))

    @jax.jit
    def iae(lam):
        return metrics(lam)["iae"]

    lam0, h = 1.3, 1e-5
    g = float(jax.grad(iae)(lam0))
    fd = (float(iae(lam0 + h)) - float(iae(lam0 - h))) / (2 * h)
    assert g == pytest.approx(fd, rel=1e-7)
    # Analytically d(iae)/d(lam) = -Ts sum t_k mean|delta_k| = -itae.
    assert g == pytest.approx(-float(jax.jit(metrics)(lam0)["itae"]), rel=1e-12)


DIFFERENTIABLE = (
    "iae",
    "itae",
    "control_energy",
    "peak_control",
    "chatter_tv_rate",
    "final_error_rms",
    "observer_error_rms",
    "chatter_hf_fraction",
)


@pytest.mark.parametrize("scale", [0.0, 1.0])
def test_gradients_finite_including_all_zero_signals(scale):
    K = 40
    st = _settings(K, Ts=1e-2, f_cut=3.0)
    base = _fill(K, **_random_signals(K, seed=2))

    @jax.jit
    def vec(s):  # all signals scaled by s; s = 0 makes every signal identically zero
        out = _scan_impl(st, *(s * b for b in base))
        return jnp.stack([out[name] for name in DIFFERENTIABLE])

    g = np.asarray(jax.jit(jax.jacfwd(vec))(scale))
    gr = np.asarray(jax.jit(jax.jacrev(vec))(scale))
    assert np.all(np.isfinite(g)) and np.all(np.isfinite(gr))
    np.testing.assert_allclose(g, gr, rtol=1e-12, atol=1e-14)
    if scale == 0.0:
        return
    h = 1e-6
    fd = (np.asarray(vec(1.0 + h)) - np.asarray(vec(1.0 - h))) / (2 * h)
    for i, name in enumerate(DIFFERENTIABLE):
        assert g[i] == pytest.approx(fd[i], rel=1e-6), name
    # Homogeneity in the scale at s = 1: rms/iae/peak/tv are degree 1, energy degree 2, the hf
    # fraction degree 0 -- a cross-check of the gradient values themselves.
    v = np.asarray(vec(1.0))
    degree = {"control_energy": 2, "chatter_hf_fraction": 0}
    for i, name in enumerate(DIFFERENTIABLE):
        assert g[i] == pytest.approx(degree.get(name, 1) * v[i], rel=1e-10, abs=1e-12), name


def test_float32_long_run_keeps_precision_and_dtype():
    """Compensated sums: 2e5 float32 samples stay at float32 accuracy (a naive float32 running
    sum of a constant 0.01 would be off by ~1e-2 relative near a sum of 2000)."""
    K, Ts = 200_000, 1e-4
    st = _settings(K, Ts)  # float64 settings leaves, cast inside
    k = np.arange(K)
    u = np.broadcast_to(0.1 * np.ones((N, M)), (K, N, M))
    delta = (0.5 + 0.5 * np.sin(2 * np.pi * k / 1000))[:, None, None, None] * W
    out32 = run(st, u=u, delta=delta, dtype=jnp.float32)
    out64 = run(st, u=u, delta=delta)
    assert out32["iae"].dtype == np.float32
    for name in ("iae", "itae", "control_energy", "final_error_rms"):
        assert float(out32[name]) == pytest.approx(float(out64[name]), rel=2e-6), name


def test_state_size_independent_of_n_steps():
    u, x = jnp.zeros((N, M)), jnp.zeros((N, RHO, C))
    s1 = init_metrics(_settings(10), u, x)
    s2 = init_metrics(_settings(10**6), u, x)
    assert isinstance(s1, MetricsState)
    shapes = lambda s: [a.shape for a in jax.tree_util.tree_leaves(s)]
    assert shapes(s1) == shapes(s2)
    assert sum(a.size for a in jax.tree_util.tree_leaves(s2)) < 100
