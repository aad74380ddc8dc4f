r"""Online (scan-carry) performance metrics of one team.

The engine calls :func:`update_metrics` once per sample ``k = 0 .. K-1`` inside a ``lax.scan``
and :func:`finalize_metrics` once at the end; the carried :class:`MetricsState` has a size that
does not depend on ``K`` (running sums, last-violation indices, the two previous controls and
the high-pass filter state). Everything is written for ONE team; the engine ``vmap``\ s it.

Notation: ``K = n_steps`` samples of period ``Ts`` [s], ``t_k = k Ts``. Per sample the engine
passes ``delta_k = x_k - x0_k`` (followers' true state minus the leader's, shape ``(N, rho, C)``),
``z_k`` (sliding variable of the TRUE neighbourhood error, ``(N, C)``), ``u_k`` (applied control,
``(N, M)``) and ``obs_k = xhat_k - x_k`` (observer error, ``(N, rho, C)``).
``mean`` is the mean over all elements of the array at ONE sample (followers, states, channels,
or followers and inputs); ``[u]`` denotes the unit of the control (V for ``omni3``, rad/s for
``mecanum4``) and ``[x]`` the unit of the state (mixed if ``rho > 1`` or the channels differ).
``E_k = max_{i,l,c} |delta_k|``, ``Z_k = max_{i,c} |z_k|``.

=======================  ==================================================================  =======
metric                   definition                                                          unit
=======================  ==================================================================  =======
``consensus_time``       ``(k* + 1) Ts``, ``k*`` the last ``k`` with                         s
                         ``E_k > eps_consensus``; 0 if there is none; NaN if ``k* = K-1``
                         (outside at the end). A NaN ``E_k`` counts as outside the band.
``converged``            ``isfinite(consensus_time)``                                        bool
``reaching_time``        as ``consensus_time``, with ``Z_k`` and ``eps_reach``               s
``final_error_rms``      ``sqrt(mean of delta_k^2 over followers, states, channels           [x]
                         and samples k >= ceil(0.8 K))``; NaN if that window is empty
                         (K < 5)
``iae``                  ``Ts * sum_k mean|delta_k|`` (left Riemann sum)                     [x] s
``itae``                 ``Ts * sum_k t_k mean|delta_k|``                                    [x] s^2
``control_energy``       ``Ts * sum_k mean(u_k^2)``                                          [u]^2 s
``peak_control``         ``max_{k,i,m} |u_k|``                                               [u]
``chatter_tv_rate``      ``sum_{k>=1} mean|u_k - u_{k-1}| / (K Ts)`` (total                  [u]/s
                         variation per second, averaged over followers and inputs)
``chatter_switch_rate``  ``#{k >= 2, (i, m): (u_k - u_{k-1})(u_{k-1} - u_{k-2}) < 0}         1/s
                         / (N M K Ts)`` (strict sign reversals of the increment, per
                         input and second; a flat stretch, increment 0, is no reversal)
``chatter_hf_fraction``  ``sum_k mean(h_k^2) / sum_k mean(u_k^2)``, ``h`` the                1
                         first-order high-pass filtered control
                         ``h_k = alpha (h_{k-1} + u_k - u_{k-1})``,
                         ``alpha = tau / (tau + Ts)``, ``tau = 1 / (2 pi f_cut)``,
                         ``h_0 = 0`` (``u_{-1} := u_0``); 0 if the control is identically 0
``observer_error_rms``   ``sqrt(mean of obs_k^2 over followers, states, channels,            [x]
                         all k)``
=======================  ==================================================================  =======

Settings (:class:`MetricsSettings`): ``Ts`` [s], ``eps_consensus`` [x], ``eps_reach`` [unit of z],
``f_cut`` [Hz] are array leaves (changing them does not recompile; they may be batched with the
teams); ``n_steps = K`` is static.

Implementation notes
--------------------
* All floating sums are Kahan-compensated, so a float32 run over 1e5-1e6 samples keeps about
  float32 precision instead of losing ``~K eps`` (the addends of a converged run are tiny against
  the running sum). The state's float dtype is that of ``u_like`` / ``x_like`` (at least
  float32); inputs and settings are cast to it, so the scan carry keeps its dtype.
* ``iae``, ``itae``, ``control_energy``, ``peak_control``, ``chatter_tv_rate``,
  ``final_error_rms``, ``observer_error_rms`` and ``chatter_hf_fraction`` are differentiable
  (the square roots and the ratio are guarded, so an all-zero signal gives a zero gradient, not
  NaN); the times, ``converged`` and the switch rate are piecewise constant.
* No data-dependent Python control flow: sample-dependent gating uses ``jnp.where`` on the traced
  ``k``, so :func:`update_metrics` works under ``jit``, ``scan`` and ``vmap``.
"""

from __future__ import annotations

import equinox as eqx
import jax.numpy as jnp
from jax import Array, lax

from ._agents import UNROLLED
from ._lanes import lead_max, lead_sum

__all__ = [
    "METRIC_NAMES",
    "MetricsSettings",
    "MetricsState",
    "finalize_metrics",
    "init_metrics",
    "update_metrics",
]

METRIC_NAMES: tuple[str, ...] = (
    "consensus_time",
    "converged",
    "reaching_time",
    "final_error_rms",
    "iae",
    "itae",
    "control_energy",
    "peak_control",
    "chatter_tv_rate",
    "chatter_switch_rate",
    "chatter_hf_fraction",
    "observer_error_rms",
)

# Order of the compensated running sums in MetricsState.sums / .comp.
_SUMS: tuple[str, ...] = (
    "abs_err",  # sum_k mean|delta_k|
    "t_abs_err",  # sum_k t_k mean|delta_k|
    "u_sq",  # sum_k mean(u_k^2)
    "du_abs",  # sum_{k>=1} mean|u_k - u_{k-1}|
    "h_sq",  # sum_k mean(h_k^2)
    "final_sq",  # sum_{k >= ceil(0.8K)} mean(delta_k^2)
    "obs_sq",  # sum_k mean(obs_k^2)
)

# Per-team axes of the signals: (N, rho, C) states and (N, M) / (N, C) controls. Reducing over
# these leading axes only keeps the functions valid on batch-last arrays (a trailing team axis),
# the layout the engine's time loop uses.
# The follower axis 0 is reduced by update_metrics' ``agents``; these are the other axes.
_X = (1, 2)
_U = (1,)


class MetricsSettings(eqx.Module):
    """Metric settings of one team. Numeric fields are array leaves; ``n_steps`` is static."""

    Ts: Array = eqx.field(converter=jnp.asarray)  # sampling period [s]
    eps_consensus: Array = eqx.field(converter=jnp.asarray)  # band on max|x_i - x0| [x]
    eps_reach: Array = eqx.field(converter=jnp.asarray)  # band on max|z| [unit of z]
    f_cut: Array = eqx.field(converter=jnp.asarray)  # high-pass cutoff [Hz]
    n_steps: int = eqx.field(static=True)  # K

    def __check_init__(self):
        if int(self.n_steps) < 1:
            raise ValueError(f"n_steps must be >= 1, got {self.n_steps}")


class MetricsState(eqx.Module):
    """Scan carry of the online metrics; size independent of the number of steps."""

    sums: tuple  # len(_SUMS) running sums, one () array each
    comp: tuple  # len(_SUMS) Kahan compensations
    k_last_cons: Array  # int32 (), last k with E_k > eps_consensus (-1: none)
    k_last_reach: Array  # int32 (), last k with Z_k > eps_reach (-1: none)
    peak: Array  # (), running max |u|
    n_switch: Array  # int32 (), count of increment sign reversals
    u_prev: Array  # (N, M), u_{k-1}
    du_prev: Array  # (N, M), u_{k-1} - u_{k-2}
    h: Array  # (N, M), high-pass filter state h_{k-1}


def _float_dtype(*arrays) -> jnp.dtype:
    return jnp.result_type(*(jnp.asarray(a).dtype for a in arrays), jnp.float32)


def init_metrics(settings: MetricsSettings, u_like: Array, x_like: Array) -> MetricsState:
    """Zero state for a team with controls shaped like ``u_like`` (N, M) and states like
    ``x_like`` (N, rho, C). Only shapes and dtypes of the two arrays are used."""
    del settings
    u_like = jnp.asarray(u_like)
    dt = _float_dtype(u_like, x_like)
    n = len(_SUMS)
    zeros_u = jnp.zeros(u_like.shape, dt)
    return MetricsState(
        sums=tuple(jnp.zeros((), dt) for _ in range(n)),
        comp=tuple(jnp.zeros((), dt) for _ in range(n)),
        k_last_cons=jnp.asarray(-1, jnp.int32),
        k_last_reach=jnp.asarray(-1, jnp.int32),
        peak=jnp.zeros((), dt),
        n_switch=jnp.asarray(0, jnp.int32),
        u_prev=zeros_u,
        du_prev=zeros_u,
        h=zeros_u,
    )


def _kahan_add(s: Array, c: Array, x: Array) -> tuple[Array, Array]:
    """Compensated (Kahan) summation step, elementwise."""
    y = x - c
    t = s + y
    return t, (t - s) - y


def _final_window_start(n_steps: int) -> int:
    """``ceil(0.8 K)`` in exact integer arithmetic."""
    return (4 * n_steps + 4) // 5


def update_metrics(
    state: MetricsState,
    settings: MetricsSettings,
    k: Array,
    *,
    delta: Array,
    z_true: Array,
    u: Array,
    obs_err: Array,
    agents=UNROLLED,
) -> MetricsState:
    """Fold sample ``k`` (int32 scalar, may be traced) into the running metrics.

    ``delta = x_k - x0_k`` (N, rho, C), ``z_true`` (N, C), ``u`` applied control (N, M),
    ``obs_err = xhat_k - x_k`` (N, rho, C). Must be called for ``k = 0, 1, ..., K-1`` in order.
    ``agents`` says how to reduce over the followers (:mod:`mowr_jax._agents`; the default
    folds axis 0, after the other axes, which is the order of a fold over all of them).
    """
    def team_max(a, axes):  # max over followers of the max over the per-follower axes
        return agents.max(lead_max(a, axes))

    def team_sum(a, axes):
        return agents.sum(lead_sum(a, axes))

    def team_mean(a, axes):
        count = agents.count(a)
        for axis in axes:
            count *= a.shape[axis]
        return team_sum(a, axes) / count

    dt = state.peak.dtype
    k = jnp.asarray(k, jnp.int32)
    Ts = jnp.asarray(settings.Ts).astype(dt)
    eps_c = jnp.asarray(settings.eps_consensus).astype(dt)
    eps_r = jnp.asarray(settings.eps_reach).astype(dt)
    f_cut = jnp.asarray(settings.f_cut).astype(dt)
    delta = jnp.asarray(delta).astype(dt)
    z_true = jnp.asarray(z_true).astype(dt)
    u = jnp.asarray(u).astype(dt)
    obs_err = jnp.asarray(obs_err).astype(dt)

    # Last violations; "not <= eps" so that a NaN (diverged) sample counts as a violation.
    e_max = compared_max_magnitude(delta, _X, agents)
    z_max = compared_max_magnitude(z_true, _U, agents)
    k_last_cons = jnp.where(e_max <= eps_c, state.k_last_cons, k)
    k_last_reach = jnp.where(z_max <= eps_r, state.k_last_reach, k)

    # Control increments, with u_{-1} := u_0 (so du_0 = 0, h_0 = 0).
    u_prev = jnp.where(k == 0, u, state.u_prev)
    du = u - u_prev
    reversal = (du * state.du_prev < 0) & (k >= 2)
    n_switch = state.n_switch + team_sum(reversal.astype(jnp.int32), _U)

    # First-order high-pass: alpha = tau / (tau + Ts) = 1 / (1 + 2 pi f_cut Ts).
    alpha = 1.0 / (1.0 + 2.0 * jnp.pi * f_cut * Ts)
    h_prev = jnp.where(k == 0, jnp.zeros_like(u), state.h)
    h = alpha * (h_prev + du)

    abs_mean = team_mean(jnp.abs(delta), _X)
    t_k = k.astype(dt) * Ts
    zero = jnp.zeros_like(abs_mean)
    terms = {
        "abs_err": abs_mean,
        "t_abs_err": t_k * abs_mean,
        "u_sq": team_mean(u * u, _U),
        "du_abs": jnp.where(k >= 1, team_mean(jnp.abs(du), _U), zero),
        "h_sq": team_mean(h * h, _U),
        "final_sq": jnp.where(
            k >= _final_window_start(settings.n_steps), team_mean(delta * delta, _X), zero
        ),
        "obs_sq": team_mean(obs_err * obs_err, _X),
    }
    # One array per sum (not a stacked vector: a stack is a slow concatenate in XLA CPU loops).
    added = [_kahan_add(s, c, terms[name]) for s, c, name in zip(state.sums, state.comp, _SUMS)]
    sums, comp = tuple(a for a, _ in added), tuple(b for _, b in added)

    return MetricsState(
        sums=sums,
        comp=comp,
        k_last_cons=k_last_cons,
        k_last_reach=k_last_reach,
        peak=jnp.maximum(state.peak, team_max(jnp.abs(u), _U)),
        n_switch=n_switch,
        u_prev=u,
        du_prev=du,
        h=h,
    )


def compared_max_magnitude(a: Array, axes, agents=UNROLLED) -> Array:
    """max over the followers (``agents``) and the per-follower ``axes`` of |a|, for a value
    that is only compared (a threshold test): no derivative.

    The same comparisons as ``agents.max(lead_max(jnp.abs(a), axes))`` give, for every input:
    a non-negative float's bits, read as an integer of its width, order as the float does,
    with NaN above inf, so the integer max of the bits is the max of the magnitudes, and NaN
    if one of them is NaN. It costs one integer max instruction an element, where a float max
    with XLA's NaN and signed-zero rules costs seven in the native kernel. (A subnormal
    magnitude can be the result where a float max would give 0; XLA and the kernel compute
    with subnormal numbers read as zeros, so every comparison with it is the same.)"""
    mag = jnp.abs(a)
    bits = lax.bitcast_convert_type(mag, {4: jnp.int32, 8: jnp.int64}[mag.dtype.itemsize])
    return lax.bitcast_convert_type(agents.max(lead_max(bits, axes)), mag.dtype)


def _safe_sqrt(x: Array) -> Array:
    """sqrt with gradient 0 (not inf/NaN) at x = 0; NaN propagates."""
    pos = x > 0
    return jnp.where(pos, jnp.sqrt(jnp.where(pos, x, 1.0)), x * 0)


def _safe_div(num: Array, den: Array) -> Array:
    """num / den, 0 where den == 0, with finite gradients there."""
    nz = den != 0
    return jnp.where(nz, num / jnp.where(nz, den, 1.0), num * 0)


def _settle_time(k_last: Array, Ts: Array, n_steps: int) -> Array:
    t = (k_last + 1).astype(Ts.dtype) * Ts
    t = jnp.where(k_last < 0, jnp.zeros_like(t), t)
    return jnp.where(k_last >= n_steps - 1, jnp.full_like(t, jnp.nan), t)


def finalize_metrics(state: MetricsState, settings: MetricsSettings) -> dict[str, Array]:
    """Scalar metrics (keys :data:`METRIC_NAMES`) from the state after ``K`` updates."""
    dt = state.peak.dtype
    K = settings.n_steps
    Ts = jnp.asarray(settings.Ts).astype(dt)
    s = dict(zip(_SUMS, state.sums))

    n_u = state.u_prev.shape[0] * state.u_prev.shape[1]  # N * M
    horizon = K * Ts  # K Ts [s]

    consensus_time = _settle_time(state.k_last_cons, Ts, K)
    reaching_time = _settle_time(state.k_last_reach, Ts, K)

    # Every sample has the same number of elements: the mean of the per-sample means is the mean
    # over all elements and samples.
    n_final = K - _final_window_start(K)  # static
    if n_final > 0:
        final_rms = _safe_sqrt(s["final_sq"] / n_final)
    else:
        final_rms = jnp.full((), jnp.nan, dt)
    out = {
        "consensus_time": consensus_time,
        "converged": jnp.isfinite(consensus_time),
        "reaching_time": reaching_time,
        "final_error_rms": final_rms,
        "iae": Ts * s["abs_err"],
        "itae": Ts * s["t_abs_err"],
        "control_energy": Ts * s["u_sq"],
        "peak_control": state.peak,
        "chatter_tv_rate": s["du_abs"] / horizon,
        "chatter_switch_rate": state.n_switch.astype(dt) / (n_u * horizon),
        "chatter_hf_fraction": _safe_div(s["h_sq"], s["u_sq"]),
        "observer_error_rms": _safe_sqrt(s["obs_sq"] / K),
    }
    return {name: out[name] for name in METRIC_NAMES}
