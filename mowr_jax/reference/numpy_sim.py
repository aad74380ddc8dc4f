"""Independent plain-numpy reference of the closed loop of `docs/semantics.md`.

This module is the test oracle for the JAX engine and the numpy baseline of the benchmarks. It
imports numpy and scipy only (never jax, never ``mowr_jax.engine``). It is vectorised over the
team axis ``B``; the time loop over samples is a plain Python loop. Everything is float64.

Shape names: ``B`` teams, ``N`` followers, ``rho`` relative degree, ``C`` channels, ``M`` inputs,
``K = n_steps`` samples, ``J`` disturbance sinusoids. Time is in seconds.

Resolutions of points the spec leaves open (also listed in the report that came with this file):
- "mean over followers and channels" of ``|delta_k|`` (iae, itae) is the mean over every element
  of ``delta_k`` (followers x states ``(l, c)``), the same set as ``E_k`` and final_error_rms.
- The observer's ``phi`` is the configured switching function (the same ``phi`` as step 5).
- ``status = 1`` if any true state ``x_k`` (k = 0..K, the final state included) or any applied
  control ``u_k`` is non-finite; the simulation is not stopped. A NaN ``E_k`` or ``|z_k|`` counts
  as outside the tolerance.
- ``ceil(0.8 K)`` in exact integer arithmetic; ``t_k = k * Ts`` (not accumulated).
- A follower with ``D_i = 0`` (no in-edges, unpinned) gives a non-finite ``w_i``, hence status 1.
- ``status = 4`` (invalid parameters) before 1 and 2: a physical parameter of the plant or the
  nominal model outside its range (``numpy_models.parameters_admissible``), a noise standard
  deviation < 0 or non-finite, a dropout probability outside [0, 1], a non-finite x0, a
  non-finite edge or pinning weight; and of
  the optional effects: a delay outside [0, max_delay], a non-finite offset or sensor bias, a
  resolution < 0, a sensor dropout outside [0, 1], a plant limit <= 0 or NaN, a NaN fault time,
  a fault effectiveness outside [0, 1], a stuck flag other than 0 or 1.
- ``status = 2`` (diverged) if it is not 1 and, at some sample k, ``E_k`` exceeds
  ``divergence_factor * max(E_0, eps_consensus, max |leader amp|)`` or any ``|x_{k+1}|`` exceeds
  ``divergence_bound``. With formation offsets ``E_k`` (and ``E_0``) is the formation error
  ``max |x_k - c - x0_k|``; the bound on ``|x_{k+1}|`` is on the raw state.

Networked and hardware effects (docs/semantics.md, each off when its argument is None):
- Delays: the oracle keeps the last ``max_delay + 1`` broadcasts (``xi~ = xi - c``, ``x0``,
  ``r``) and rates ``w`` in Python lists and sums the in-neighbours per delay value,
  ``sum_d (A(k) [delay == d]) @ xi~(k - d)``, so that with every delay 0 the sum is the plain
  ``A(k) @ xi~(k)`` of the undelayed oracle, bit for bit. The diagonal ``link_delay[:, i, i]``
  names no link (``a_ii = 0``); it delays follower i's own broadcast in its own neighbourhood
  error (a processing latency, docs/semantics.md), 0 = current.
- The new arguments are not checked for ``status = 4``: the Status section lists exactly which
  numbers are (the engine's classes refuse out-of-range sensor and fault values when built).
- Measurement dropout holds the last *delivered* (biased, quantised, noisy) measurement ``y``.
- A stuck input holds the input delivered (after the plant's own clip) at the last sample
  before the fault; a stuck input ignores its effectiveness.
"""

from __future__ import annotations

import numpy as np

from .numpy_control import CONTROLLERS, LinearConsensusRate, Observer, ReachingLaw, make_switching
from .numpy_metrics import Metrics
from .numpy_models import chain_rhs, make_model, parameters_admissible
from .numpy_random import (
    STATIONARY_STEP,
    STREAM_COLORED,
    STREAM_LINK,
    STREAM_MEASUREMENT,
    STREAM_SENSOR,
    lane_keys,
    link_uniforms,
    normals_from_keys,
)

FEEDS = ("true", "measurement", "observer")
SOLVERS = ("euler", "heun", "midpoint", "ralston", "rk4", "exact")


# ----------------------------------------------------------------------------------------------
# Leader and disturbance
# ----------------------------------------------------------------------------------------------
def leader_state(leader: dict, t: float, rho: int) -> tuple[np.ndarray, np.ndarray]:
    """Leader ``x0(t)`` (B, rho, C) and input ``r(t) = d/dt x0[rho-1]`` (B, C).

    ``x0[0](t) = p0 + slope t + amp sin(omega t + phase)``; ``x0[l]`` its l-th derivative.
    """
    p0, slope, amp, om, ph = (
        np.asarray(leader[k], dtype=np.float64) for k in ("p0", "slope", "amp", "omega", "phase")
    )
    arg = om * t + ph
    s, c = np.sin(arg), np.cos(arg)
    trig = (s, c, -s, -c)  # d^l/dθ^l sin θ
    derivs = []
    for order in range(rho + 1):
        val = amp * om**order * trig[order % 4]
        if order == 0:
            val = val + p0 + slope * t
        elif order == 1:
            val = val + slope
        derivs.append(val)
    return np.stack(derivs[:rho], axis=1), derivs[rho]


class Disturbance:
    """Matched disturbance ``d_k`` (B, N, C), held over ``[t_k, t_{k+1})``.

    ``d_k = bias + step_amp [t_k >= step_time] + sum_j amp_j sin(omega_j t_k + phase_j) + col_k``,
    ``col_{k+1} = a col_k + sqrt(1 - a^2) sigma n_k``, ``a = exp(-Ts colored_omega)``,
    ``col_0 = sigma n_{-1}`` (stream 1, lane ``i*C + c``, ``n_{-1}`` at k = 0xFFFFFFFF).
    """

    def __init__(self, p: dict, seeds, Ts: float, shape: tuple[int, int, int]):
        f = {k: np.asarray(v, dtype=np.float64) for k, v in p.items()}
        self.bias, self.step_amp, self.step_time = f["bias"], f["step_amp"], f["step_time"]
        self.amp, self.omega, self.phase = f["amp"], f["omega"], f["phase"]
        self.sigma = f["colored_sigma"]
        self.a = np.exp(-Ts * f["colored_omega"])
        self.b = np.sqrt(1.0 - self.a**2) * self.sigma
        self.Ts, self.shape, self.seeds = Ts, shape, seeds
        B, N, C = shape
        self.lanes = lane_keys(seeds, STREAM_COLORED, N * C)
        self.colored = self.sigma * self._n(STATIONARY_STEP)

    def _n(self, k: int) -> np.ndarray:
        return normals_from_keys(self.seeds, self.lanes, k).reshape(self.shape)

    def value(self, k: int) -> np.ndarray:
        t = k * self.Ts
        sines = np.sum(self.amp * np.sin(self.omega * t + self.phase), axis=-1)
        return self.bias + self.step_amp * (t >= self.step_time) + sines + self.colored

    def advance(self, k: int) -> None:
        """``col_k -> col_{k+1}`` using ``n_k``."""
        self.colored = self.a * self.colored + self.b * self._n(k)


# ----------------------------------------------------------------------------------------------
# Plant integration (step 9)
# ----------------------------------------------------------------------------------------------
def _rk_step(f, y, h, solver):
    """One explicit Runge-Kutta step of size h for ``y' = f(y)``."""
    k1 = f(y)
    if solver == "euler":
        return y + h * k1
    if solver == "heun":
        return y + 0.5 * h * (k1 + f(y + h * k1))
    if solver == "midpoint":
        return y + h * f(y + 0.5 * h * k1)
    if solver == "ralston":
        return y + h * (0.25 * k1 + 0.75 * f(y + (2.0 * h / 3.0) * k1))
    k2 = f(y + 0.5 * h * k1)
    k3 = f(y + 0.5 * h * k2)
    k4 = f(y + h * k3)
    return y + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)


def _slice_params(params: dict, b: int) -> dict:
    return {k: (v if isinstance(v, str) else np.asarray(v)[b : b + 1]) for k, v in params.items()}


class Plant:
    """True plant, per-follower parameters: x (B, N, rho, C), u (B, N, M), d (B, N, C)."""

    def __init__(
        self, model_name: str, params: dict, solver: str, Ts: float, substeps: int, n_teams: int
    ):
        if solver not in SOLVERS:
            raise ValueError(f"solver={solver!r}; valid: {SOLVERS}")
        if solver != "exact" and (int(substeps) != substeps or substeps < 1):
            raise ValueError(f"substeps={substeps!r} must be an integer >= 1")
        self.model = make_model(model_name, params, team_axis_only=False, where="plant")
        self.solver, self.Ts, self.substeps = solver, Ts, int(substeps)
        if solver == "exact":
            self.team_models = [
                make_model(
                    model_name, _slice_params(params, b), team_axis_only=False, where="plant"
                )
                for b in range(n_teams)
            ]

    def step(self, x, u, d, t):
        """Integrate from ``t`` to ``t + Ts`` with u, d held; returns the new x."""
        if self.solver == "exact":
            return self._exact(x, u, d, t)
        h = self.Ts / self.substeps
        f = lambda y: chain_rhs(self.model, y, u, d)  # noqa: E731
        for _ in range(self.substeps):
            x = _rk_step(f, x, h, self.solver)
        return x

    def _exact(self, x, u, d, t):
        """scipy DOP853 (rtol 1e-11, atol 1e-12) per team over the sample interval."""
        from scipy.integrate import solve_ivp  # here: scipy.integrate takes 0.5 s to import

        out = np.full_like(x, np.nan)
        for b, model in enumerate(self.team_models):
            xb, ub, db = x[b : b + 1], u[b : b + 1], d[b : b + 1]
            if not (np.all(np.isfinite(xb)) and np.all(np.isfinite(ub))):
                continue
            shape = xb.shape
            fun = lambda _t, y: chain_rhs(model, y.reshape(shape), ub, db).ravel()  # noqa: B023,E731
            sol = solve_ivp(
                fun, (t, t + self.Ts), xb.ravel(), method="DOP853", rtol=1e-11, atol=1e-12
            )
            if sol.success:
                out[b] = sol.y[:, -1].reshape(shape[1:])
        return out


# ----------------------------------------------------------------------------------------------
# Consensus layer (steps 3-4)
# ----------------------------------------------------------------------------------------------
def neighbourhood_error(adjacency, pinning, xi, x0):
    """``e_i = sum_j a_ij (xi_j - xi_i) + b_i (x0 - xi_i)``: (B, N, rho, C)."""
    B, N = pinning.shape
    flat = xi.reshape(B, N, -1)
    nb = (adjacency @ flat).reshape(xi.shape)
    deg = np.sum(adjacency, axis=2)[:, :, None, None]
    return nb - deg * xi + pinning[:, :, None, None] * (x0[:, None] - xi)


def sliding_variable(e, cs):
    """``z = sum_l cs[l] e[l]`` and drift ``S = sum_{l<rho-1} cs[l] e[l+1]``: each (B, N, C)."""
    c = cs[:, None, :, None]  # (B, 1, rho, 1)
    z = np.sum(c * e, axis=2)
    S = np.sum(c[:, :, :-1] * e[:, :, 1:], axis=2)
    return z, S


class _History:
    """The last ``L`` values of a per-sample quantity (index ``m`` = sample), with a fixed value
    for samples ``m < 0`` (nothing was broadcast before sample 0)."""

    def __init__(self, length: int, before=None):
        self.length, self.before, self.vals, self.k = length, before, [], -1

    def push(self, value):
        self.vals.append(value)
        self.k += 1
        if len(self.vals) > self.length:
            del self.vals[0]

    def at(self, m: int):
        """Value of sample ``m`` (``k - length < m <= k``); ``before`` (or sample 0) for m < 0."""
        if m < 0:
            return self.vals[0] if self.before is None else self.before
        return self.vals[m - self.k - 1]


def delayed_neighbour_sum(Ak, delay, past, max_delay):
    """``sum_j a_ij(k) s_j(k - d_ij)`` as ``sum_d (A(k) [delay == d]) @ s(k - d)``.

    Ak, delay: (B, N, N); ``past(d)`` gives the senders' values ``s(k - d)`` (B, N, F).
    Only the delay values that occur are summed, so with every delay 0 this is ``Ak @ s(k)``.
    """
    total = None
    for dd in range(max_delay + 1):
        mask = delay == dd
        if not mask.any():
            continue
        term = np.where(mask, Ak, 0.0) @ past(dd)
        total = term if total is None else total + term
    return total


def per_follower_delayed(delay_pin, past, max_delay, shape):
    """``s(k - d_i0)`` per follower: delay_pin (B, N); ``past(d)`` (B, ...) -> (B, N, ...)."""
    out = None
    for dd in range(max_delay + 1):
        mask = delay_pin == dd
        if not mask.any():
            continue
        val = np.broadcast_to(past(dd)[:, None], shape)
        m = mask.reshape(mask.shape + (1,) * (len(shape) - 2))
        out = np.where(m, val, 0.0 if out is None else out)
    return out


def quantise(v, q):
    """``Q(v) = q round(v / q)`` (round half to even) where ``q > 0``, ``v`` where ``q = 0``."""
    pos = q > 0
    return np.where(pos, q * np.round(v / np.where(pos, q, 1.0)), v)


# ----------------------------------------------------------------------------------------------
def _f64(d: dict) -> dict:
    return {k: (v if isinstance(v, str) else np.asarray(v, dtype=np.float64)) for k, v in d.items()}


def _surface_coefficients(nominal: dict, B: int, rho: int) -> np.ndarray:
    if "cs" not in nominal:
        if rho != 1:
            raise ValueError(f"nominal['cs'] (B, rho) is required for rho={rho}")
        return np.ones((B, 1))
    cs = np.broadcast_to(np.asarray(nominal["cs"], dtype=np.float64), (B, rho))
    if not np.all(cs[:, -1] == 1.0):
        raise ValueError(f"nominal['cs'][:, rho-1] must be 1, got {cs[:, -1]}")
    return cs


def simulate_numpy(
    *,
    model: str,
    controller: str,
    observer: str,
    feed: str,
    switching: str = "sign",
    switching_width: float = 0.0,
    solver: str = "euler",
    Ts: float,
    n_steps: int,
    substeps: int,
    plant: dict,
    nominal: dict,
    adjacency,
    pinning,
    x0,
    leader: dict,
    disturbance: dict,
    noise_sigma,
    gains: dict,
    observer_gains: dict,
    seeds,
    u_max=None,
    link_dropout=None,
    offset=None,
    link_delay=None,
    max_delay: int | None = None,
    sensor_bias=None,
    sensor_resolution=None,
    sensor_dropout=None,
    plant_u_max=None,
    fault_time=None,
    fault_effectiveness=None,
    fault_stuck=None,
    eps_consensus: float,
    eps_reach: float,
    f_cut: float,
    record: bool = False,
    divergence_factor: float = 10.0,
    divergence_bound: float = 1e6,
) -> dict:
    """Simulate ``B`` teams of the sampled-data closed loop (steps 1-9 of the spec).

    Args:
        model: "omni3" | "mecanum4" | "chain".
        controller: "paper_hosm" | "twisting" | "super_twisting" | "smc1" | "pid" (reaching
            laws through the distributed equivalent control) | "linear_consensus" (w = k z).
        observer: "paper" | "smo" | "sto".
        feed: what the controller uses: "true" (x), "measurement" (y) or "observer" (xhat).
        switching, switching_width: phi = sign, sat (clip(s/w, -1, 1)) or tanh(s/w).
        solver: "euler" | "heun" | "midpoint" | "ralston" | "rk4" (``substeps`` fixed steps per
            sample) | "exact" (scipy DOP853 per team and sample; substeps ignored; slow).
        Ts: sampling period [s]. n_steps: K samples. substeps: plant steps per sample.
        plant: true parameters, each (B, N, ...). nominal: nominal parameters, each (B, ...),
            plus ``cs`` (B, rho) for chain. Mecanum ``variant`` is a plain str.
        adjacency: (B, N, N), a_ij weight of edge j -> i. pinning: (B, N), b_i.
        x0: (B, N, rho, C) follower initial states.
        leader: p0, slope, amp, omega, phase, each (B, C).
        disturbance: bias, step_amp, step_time, colored_sigma, colored_omega (B, N, C);
            amp, omega, phase (B, N, C, J).
        noise_sigma: (B, N, rho, C) measurement noise standard deviation.
        gains: k1, k2 / kp, ki, kd / k, each (B,). observer_gains: l1, l2, each (B,).
        seeds: (B, 2) uint32. u_max: None or (B,) actuator limit.
        link_dropout: None or (B,) probability that a link (edge or pin) loses its packet in a
            sample; the controller then uses only the links kept in that sample, and a follower
            that hears no one holds its previous rate w (metrics use the whole graph).
        offset: None or (B, N, rho, C) formation offsets c: follower i tracks x0 + c_i (it
            broadcasts and compares ``xi - c``; metrics and divergence use ``x - c - x0``).
        link_delay: None or (B, N, N + 1) int delays in samples (column j: edge j -> i, column
            N: the leader's pin), each in [0, max_delay]; max_delay: int (default: the largest
            delay). Follower i uses ``xi~_j(k - d)``, ``w_j(k - 1 - d)``, ``x0(k - d)``,
            ``r(k - d)``; before sample 0 the sample-0 broadcast (w: 0).
        sensor_bias, sensor_resolution: None or (B, N, rho, C): ``y = Q(x + bias + noise)``
            with ``Q(v) = q round(v / q)`` (q = 0: exact). sensor_dropout: None or (B,):
            probability that a follower's sensor delivers nothing in a sample k >= 1 (stream 3,
            lane i); it then holds its last measurement.
        plant_u_max: None or (B, N) / (B, N, M): the plant clips its input to +-plant_u_max.
        fault_time: None or (B, N) [s] (inf = never); fault_effectiveness (B, N, M) in [0, 1]
            (default 1); fault_stuck (B, N, M) in {0, 1} (default 0). From the first sample with
            ``t_k >= fault_time`` input m delivers ``effectiveness * u_a`` or, if stuck, the
            input it delivered at the last sample before the fault (0 if none). Controller,
            observer and metrics see the commanded u.
        eps_consensus, eps_reach: tolerances; f_cut: high-pass cut-off [Hz].
        record: also return trajectories.

    Returns:
        dict of (B,) metrics (``converged`` bool), ``status`` (B,) int (0 ok, 1 non-finite,
        2 diverged, 4 invalid parameters), and
        with ``record``: ``t`` (K,), ``x`` (B,K,N,rho,C), ``x0`` (B,K,rho,C), ``xhat``
        (B,K,N,rho,C), ``u`` (B,K,N,M), ``z`` (B,K,N,C) (fed sliding variable), ``d`` (B,K,N,C),
        ``y`` (B,K,N,rho,C) (measurement) and ``u_plant`` (B,K,N,M) (what the wheels deliver).
    """
    if feed not in FEEDS:
        raise ValueError(f"feed={feed!r}; valid: {FEEDS}")
    x = np.array(x0, dtype=np.float64)
    B, N, rho, C = x.shape
    Ts, K = float(Ts), int(n_steps)
    plant_, nominal_ = _f64(plant), _f64(nominal)
    true_sys = Plant(model, plant_, solver, Ts, substeps, B)
    nom = make_model(model, nominal_, team_axis_only=True, where="nominal")
    if (true_sys.model.rho, true_sys.model.n_channels) != (rho, C):
        raise ValueError(
            f"x0 has (rho, C)=({rho}, {C}); model {model} needs "
            f"({true_sys.model.rho}, {true_sys.model.n_channels})"
        )
    cs = _surface_coefficients(nominal_, B, rho)
    A = np.asarray(adjacency, dtype=np.float64)
    bpin = np.asarray(pinning, dtype=np.float64)
    D = (np.sum(A, axis=2) + bpin)[:, :, None]  # (B, N, 1)
    seeds = np.asarray(seeds, dtype=np.uint32)
    sigma_y = np.asarray(noise_sigma, dtype=np.float64)
    phi = make_switching(switching, switching_width)
    if controller not in CONTROLLERS:
        raise ValueError(f"controller={controller!r}; valid: {CONTROLLERS}")
    if controller == "linear_consensus":
        law, linear = None, LinearConsensusRate(gains)
    else:
        law, linear = ReachingLaw(controller, gains, phi, Ts), None
    obs = Observer(observer, observer_gains, phi, Ts, nom)
    dist = Disturbance(disturbance, seeds, Ts, (B, N, C))
    noise_lanes = lane_keys(seeds, STREAM_MEASUREMENT, N * rho * C)
    umax = None if u_max is None else np.asarray(u_max, dtype=np.float64)[:, None, None]
    metrics = Metrics(B, K, Ts, eps_consensus, eps_reach, f_cut)
    bad = ~np.all(np.isfinite(x.reshape(B, -1)), axis=1)
    xl0, _ = leader_state(leader, 0.0, rho)
    c_off = None if offset is None else np.broadcast_to(
        np.asarray(offset, dtype=np.float64), (B, N, rho, C))
    dev = x if c_off is None else x - c_off  # formation deviation x - c
    scale = np.maximum(np.abs(dev - xl0[:, None]).reshape(B, -1).max(axis=1),
                       np.maximum(np.abs(np.asarray(leader["amp"], np.float64)).max(axis=-1),
                                  eps_consensus))
    big = np.zeros(B, dtype=bool)
    rec = {k: [] for k in ("x", "x0", "xhat", "u", "z", "d", "y", "u_plant")} if record else None
    w_prev = np.zeros((B, N, C))
    z_prev = xhat = None
    if link_dropout is not None:
        p_drop = np.asarray(link_dropout, dtype=np.float64).reshape(B, 1, 1)
        link_lanes = lane_keys(seeds, STREAM_LINK, N * (N + 1))
    # communication delay: histories of the broadcasts (xi~, x0, r) and of the rates w
    if link_delay is not None:
        dly = np.broadcast_to(np.asarray(link_delay), (B, N, N + 1))
        if not np.all(dly == np.round(dly)):
            raise ValueError("link_delay must be integers (samples)")
        dly = dly.astype(np.int64)
        L = int(dly.max(initial=0)) if max_delay is None else int(max_delay)
        # a team with a delay outside [0, max_delay] gets status 4 (its run uses the clipped
        # delays; its metrics are not meaningful)
        bad_delay = np.any(((dly < 0) | (dly > L)).reshape(B, -1), axis=1)
        dly = np.clip(dly, 0, L)
        d_edge, d_pin = dly[:, :, :N].copy(), dly[:, :, N]
        d_self = d_edge[:, np.arange(N), np.arange(N)].copy()  # (B, N) own-state latency
        d_edge[:, np.arange(N), np.arange(N)] = 0  # a_ii = 0: no link; d_self is used below
        h_xi, h_xl, h_r = _History(L + 1), _History(L + 1), _History(L + 1)
        h_w = _History(L + 1, before=np.zeros((B, N, C)))
    # sensors
    bias = None if sensor_bias is None else np.broadcast_to(
        np.asarray(sensor_bias, dtype=np.float64), (B, N, rho, C))
    resol = None if sensor_resolution is None else np.broadcast_to(
        np.asarray(sensor_resolution, dtype=np.float64), (B, N, rho, C))
    if sensor_dropout is not None:
        p_sensor = np.asarray(sensor_dropout, dtype=np.float64).reshape(B, 1)
        sensor_lanes = lane_keys(seeds, STREAM_SENSOR, N)
    y_prev = None
    # actuators: the plant's own limit and faults
    pumax = None
    if plant_u_max is not None:
        pumax = np.asarray(plant_u_max, dtype=np.float64)
        pumax = pumax[..., None] if pumax.ndim == 2 else pumax  # (B, N, 1) or (B, N, M)
    faulty = fault_time is not None
    if faulty:
        f_time = np.asarray(fault_time, dtype=np.float64).reshape(B, N)
        f_eff = 1.0 if fault_effectiveness is None else np.asarray(fault_effectiveness,
                                                                   dtype=np.float64)
        f_stuck = np.zeros((1, 1, 1), bool) if fault_stuck is None else \
            np.asarray(fault_stuck, dtype=np.float64) == 1
        u_healthy = None  # input delivered at the last sample before the fault

    with np.errstate(all="ignore"):
        for k in range(K):
            t = k * Ts
            # 1. leader, disturbance, measurement
            xl, r = leader_state(leader, t, rho)
            d = dist.value(k)
            noise = sigma_y * normals_from_keys(seeds, noise_lanes, k).reshape(B, N, rho, C)
            y = x + noise if bias is None else x + bias + noise
            if resol is not None:
                y = quantise(y, resol)
            if sensor_dropout is not None and k >= 1:  # a lost sample holds the last value
                lost = link_uniforms(seeds, sensor_lanes, k) < p_sensor  # (B, N)
                y = np.where(lost[:, :, None, None], y_prev, y)
            y_prev = y
            if xhat is None:
                xhat = y.copy()
            # 2. feed
            xi = {"true": x, "measurement": y, "observer": xhat}[feed]
            xit = xi if c_off is None else xi - c_off  # what follower i broadcasts: xi - c
            # 3-4. neighbourhood error and sliding variable
            if link_dropout is None:
                Ak, bk, Dk = A, bpin, D
            else:  # this sample's graph: links whose uniform is below p are lost
                keep = link_uniforms(seeds, link_lanes, k).reshape(B, N, N + 1) >= p_drop
                Ak, bk = np.where(keep[:, :, :N], A, 0.0), np.where(keep[:, :, N], bpin, 0.0)
                Dk = (np.sum(Ak, axis=2) + bk)[:, :, None]
            if link_delay is None:
                e = neighbourhood_error(Ak, bk, xit, xl)
            else:  # neighbours' broadcasts d samples old, own feed current
                h_xi.push(xit)
                h_xl.push(xl)
                h_r.push(r)
                nb = delayed_neighbour_sum(
                    Ak, d_edge, lambda dd, k=k: h_xi.at(k - dd).reshape(B, N, -1), L
                ).reshape(xit.shape)
                xl_d = per_follower_delayed(d_pin, lambda dd, k=k: h_xl.at(k - dd), L, (B, N, rho, C))
                deg = np.sum(Ak, axis=2)[:, :, None, None]
                mine = xit  # own broadcast, d_ii samples old (current unless d_ii > 0)
                for dd in range(1, L + 1):
                    mine = np.where((d_self == dd)[:, :, None, None], h_xi.at(k - dd), mine)
                e = nb - deg * mine + bk[:, :, None, None] * (xl_d - mine)
            z, S = sliding_variable(e, cs)
            zdot = (z - (z if z_prev is None else z_prev)) / Ts
            if linear is not None:  # 5-6. linear consensus: w = k z (z = 0 if heard no one)
                w = linear(z)
            else:
                # 5. reaching law
                v = law(z, zdot)
                # 6. distributed equivalent control (a follower hearing no one holds its rate)
                if link_delay is None:
                    num = Ak @ w_prev + bk[:, :, None] * r[:, None] + S - v
                else:  # w_j(k - 1 - d_ij), r(k - d_i0)
                    nw = delayed_neighbour_sum(Ak, d_edge, lambda dd, k=k: h_w.at(k - 1 - dd), L)
                    r_d = per_follower_delayed(d_pin, lambda dd, k=k: h_r.at(k - dd), L, (B, N, C))
                    num = nw + bk[:, :, None] * r_d + S - v
                w = np.where(Dk > 0, num / np.where(Dk > 0, Dk, 1.0), w_prev)
            if link_delay is not None:
                h_w.push(w)
            # 7. control through the nominal right inverse, then the actuator limit
            u = nom.right_inverse(xi, w - nom.drift(xi))
            if umax is not None:
                u = np.clip(u, -umax, umax)
            # what the wheels deliver: the plant's own limit, then faults
            ua = u if pumax is None else np.clip(u, -pumax, pumax)
            if faulty:
                active = (t >= f_time)[:, :, None]  # (B, N, 1)
                if u_healthy is None:
                    u_healthy = np.zeros_like(ua)
                ua = np.where(active, np.where(f_stuck, u_healthy, f_eff * ua), ua)
                u_healthy = np.where(active, u_healthy, ua)
            # metrics (true error, true sliding variable; the commanded u)
            dev = x if c_off is None else x - c_off
            z_true, _ = sliding_variable(neighbourhood_error(A, bpin, dev, xl), cs)
            metrics.update(k, x, xl, xhat, u, z_true, c_off)
            big |= np.abs(dev - xl[:, None]).reshape(B, -1).max(axis=1) > divergence_factor * scale
            bad |= ~np.all(np.isfinite(u.reshape(B, -1)), axis=1)
            if record:
                for key, val in dict(x=x, x0=xl, xhat=xhat, u=u, z=z, d=d, y=y,
                                     u_plant=ua).items():
                    rec[key].append(val)
            # 8. observer (the commanded u)
            xhat = obs(xhat, y, u, d)
            # 9. plant (the delivered input)
            x = true_sys.step(x, ua, d, t)
            bad |= ~np.all(np.isfinite(x.reshape(B, -1)), axis=1)
            big |= np.abs(x.reshape(B, -1)).max(axis=1) > divergence_bound
            dist.advance(k)
            w_prev, z_prev = w, z

    out = metrics.result()
    invalid = ~(parameters_admissible(plant_, B) & parameters_admissible(nominal_, B)
                & np.all(np.isfinite(sigma_y.reshape(B, -1)) & (sigma_y.reshape(B, -1) >= 0),
                         axis=1)
                & np.all(np.isfinite(np.asarray(x0, dtype=np.float64).reshape(B, -1)), axis=1)
                & np.all(np.isfinite(A.reshape(B, -1)), axis=1)
                & np.all(np.isfinite(bpin.reshape(B, -1)), axis=1))
    if link_dropout is not None:
        q = np.asarray(link_dropout, dtype=np.float64)
        invalid |= ~(np.isfinite(q) & (q >= 0) & (q <= 1))
    per_team = lambda ok: np.all(np.asarray(ok).reshape(B, -1), axis=1)  # noqa: E731
    if link_delay is not None:
        invalid |= bad_delay
    if offset is not None:
        invalid |= ~per_team(np.isfinite(np.asarray(offset, dtype=np.float64)))
    if sensor_bias is not None:
        invalid |= ~per_team(np.isfinite(bias))
    if sensor_resolution is not None:
        invalid |= ~per_team(np.isfinite(resol) & (resol >= 0))
    if sensor_dropout is not None:
        invalid |= ~per_team((p_sensor >= 0) & (p_sensor <= 1))
    if plant_u_max is not None:
        invalid |= ~per_team(np.broadcast_to(pumax > 0, (B,) + pumax.shape[1:]))
    if faulty:
        invalid |= ~per_team(~np.isnan(f_time))
        if fault_effectiveness is not None:
            e = np.broadcast_to(f_eff, (B,) + np.shape(f_eff)[1:])
            invalid |= ~per_team((e >= 0) & (e <= 1))
        if fault_stuck is not None:
            st = np.asarray(fault_stuck, dtype=np.float64)
            invalid |= ~per_team((st == 0) | (st == 1))
    out["status"] = np.where(invalid, 4, np.where(bad, 1, np.where(big, 2, 0))).astype(np.int64)
    if record:
        out["t"] = np.arange(K) * Ts
        for key, vals in rec.items():
            out[key] = np.stack(vals, axis=1)
    return out
