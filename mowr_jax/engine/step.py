"""One sampling period of one team: the numbered steps of docs/semantics.md.

Everything here is written for one team; :mod:`.simulate` batches it (``vmap`` for the
reference path, one array per scalar for the fast path). Work that does not change between
samples is done once in ``prepare``; the sinusoids of the leader and of the disturbance are
advanced by a rotation recurrence (a phasor times a fixed rotation each sample, renormalised)
instead of evaluating sin and cos every sample (performance notes: sin alone caps the loop).
"""

from __future__ import annotations

import dataclasses

import equinox as eqx
import jax
import jax.numpy as jnp
from jaxtyping import Array

from .. import random_streams as rs
from .._agents import UNROLLED, edge_take, history_take
from .._lanes import lead_any, lead_sum
from ..controllers.equivalent import sliding_variable
from ..controllers.protocol import Inbox
from ..metrics import MetricsSettings, MetricsState, compared_max_magnitude, init_metrics, update_metrics
from .config import SimConfig
from .solvers import integrate_held
from .swarm_graph import Received, SwarmGraph
from .team import Team

NOISE_STREAM, DISTURBANCE_STREAM, LINK_STREAM, SENSOR_STREAM = 0, 1, 2, 3


class DelayBuffer(eqx.Module):
    """The last ``max_delay`` broadcasts (slot m - 1 holds sample k - m; ring buffer shifted
    each sample): feeds less offsets, rates (one sample older: slot m - 1 holds the rate of
    k - 1 - m), leader state and input."""

    xi: Array   # (D, N, rho, C)
    w: Array    # (D, N, C)
    x0: Array   # (D, rho, C)
    r: Array    # (D, C)


class Carry(eqx.Module):
    """Simulated state of one team at the start of sample k."""

    x: Array          # (N, rho, C) true follower states
    obs: object       # observer state (pytree)
    ctrl: object      # control-protocol state (pytree)
    w_prev: Array     # (N, C) rates broadcast at the previous sample
    colored: Array    # (N, C) band-limited random disturbance
    lead_phasor: tuple  # (sin, cos) of omega t_k + phase of the leader, (C,) each
    dist_phasor: tuple  # (sin, cos) of omega_j t_k + phase_j of the disturbance, (N, C, J)
    metrics: MetricsState
    bad: Array        # () bool: a non-finite value was seen
    big: Array        # () bool: |x| or the consensus error exceeded its divergence bound
    delayed: DelayBuffer | None = None  # with link delay
    y_prev: Array | None = None         # (N, rho, C) last measurement (with a sensor model)
    u_stuck: Array | None = None        # (N, M) last healthy delivered input (with faults)


class Prepared(eqx.Module):
    """Per-team constants computed once before the time loop."""

    team: Team        # with plant/nominal in their prepared (loop) form
    noise_lanes: Array
    dist_lanes: Array
    link_lanes: Array | None  # (2, N, N + 1): edges i <- j in columns 0..N-1, the pin in N
    settings: MetricsSettings
    lead_rotation: tuple  # (cos, sin) of omega Ts, (C,)
    dist_rotation: tuple  # (cos, sin) of omega_j Ts, (N, C, J)
    ou_decay: Array       # exp(-Ts colored_omega), (N, C)
    ou_gain: Array        # sqrt(1 - decay^2) colored_sigma, (N, C)
    error_limit: Array    # () consensus error above which the run has diverged
    sensor_lanes: Array | None = None  # (2, N) measurement-dropout lanes (with a sensor model)
    agents: object = eqx.field(static=True, default=UNROLLED)  # reductions over followers


def _rotation(omega, Ts):
    return jnp.cos(omega * Ts), jnp.sin(omega * Ts)


def _advance(phasor, rotation):
    """(sin, cos)(th + dth) from (sin, cos)(th) and (cos, sin)(dth), renormalised to |.| = 1 by
    one Newton step (keeps the recurrence's rounding from growing the amplitude)."""
    (s, c), (cr, sr) = phasor, rotation
    s, c = s * cr + c * sr, c * cr - s * sr
    norm = 1.5 - 0.5 * (s * s + c * c)
    return s * norm, c * norm


def _all_finite(agents, *parts):
    """Whether every element of ``parts`` (per-follower arrays, followers on axis 0) is finite,
    as the finiteness of one sum: v * 0 is a signed zero for a finite v and NaN for an infinite
    or NaN one, and a sum of signed zeros is a zero while a sum with a NaN is NaN. So the sum
    is finite exactly when every element is: the same boolean as ``all(isfinite(v))`` for every
    input, at one multiply-add an element (contracted into an FMA) instead of a test and an and
    (tests/test_native.py checks it on every path). Neither XLA nor the C++ kernel folds
    ``v * 0`` for floats (IEEE: it is not 0 for inf or NaN)."""
    total = None
    for a in parts:
        zeros = lead_sum(a * jnp.zeros((), a.dtype), tuple(range(1, a.ndim)))
        total = agents.sum(zeros) if total is None else total + agents.sum(zeros)
    return jnp.isfinite(total)


def prepare(team: Team, cfg: SimConfig) -> Prepared:
    plant = jax.vmap(lambda m: m.prepare())(team.plant)
    team = eqx.tree_at(lambda t: (t.plant, t.nominal), team, (plant, team.nominal.prepare()))
    n, rho, c = team.x0.shape
    dtype = team.x0.dtype
    settings = MetricsSettings(Ts=jnp.asarray(cfg.Ts, dtype), eps_consensus=jnp.asarray(
        cfg.eps_consensus, dtype), eps_reach=jnp.asarray(cfg.eps_reach, dtype),
        f_cut=jnp.asarray(cfg.f_cut, dtype), n_steps=cfg.n_steps)
    noise_lanes = rs.lane_keys(team.seeds, NOISE_STREAM, n * rho * c).reshape(2, n, rho, c)
    dist_lanes = rs.lane_keys(team.seeds, DISTURBANCE_STREAM, n * c).reshape(2, n, c)
    link_lanes = rs.lane_keys(team.seeds, LINK_STREAM, n * (n + 1)).reshape(2, n, n + 1) \
        if team.topology.drops else None
    sensor_lanes = rs.lane_keys(team.seeds, SENSOR_STREAM, n).reshape(2, n) \
        if team.sensor is not None else None
    dist = team.disturbance
    decay = jnp.exp(-cfg.Ts * dist.colored_omega)
    return Prepared(team=team, noise_lanes=noise_lanes, dist_lanes=dist_lanes,
                    link_lanes=link_lanes, settings=settings,
                    lead_rotation=_rotation(team.leader.omega, cfg.Ts),
                    dist_rotation=_rotation(dist.omega, cfg.Ts), ou_decay=decay,
                    ou_gain=jnp.sqrt(1 - decay**2) * dist.colored_sigma,
                    error_limit=_error_limit(team, cfg), sensor_lanes=sensor_lanes)


def _error_limit(team: Team, cfg: SimConfig):
    """divergence_factor x the run's scale: max(initial consensus error, eps_consensus, the
    leader's sinusoid amplitude). A stable loop stays within a few times its initial error (plus
    what the leader's motion and the perturbations excite); a consensus error ten times
    that has grown without bound (docs/semantics.md, "Status")."""
    n, rho, c = team.x0.shape
    lead0 = team.leader.derivatives(0.0, rho)[:-1]
    scale = jnp.maximum(jnp.max(jnp.abs(_less_offset(team, team.x0) - lead0[None])),
                        jnp.maximum(jnp.max(jnp.abs(team.leader.amp)), cfg.eps_consensus))
    return (cfg.divergence_factor * scale).astype(team.x0.dtype)


def _less_offset(team: Team, x):
    """x - c: a state relative to its formation slot (x itself without offsets)."""
    return x if team.offset is None else x - team.offset


def _measure(p: Prepared, x, key, y_prev=None, k=None):
    """y_k = Q(x_k + bias + noise); with a sensor model and k >= 1, a follower whose sensor
    drops out in this sample holds y_prev (docs/semantics.md, "Sensors")."""
    sensor = p.team.sensor
    if sensor is None:
        return x + p.team.noise_sigma * rs.normals(key, p.noise_lanes, x.dtype)
    y = x + sensor.bias + p.team.noise_sigma * rs.normals(key, p.noise_lanes, x.dtype)
    q = sensor.resolution
    quantised = q > 0
    step = jnp.where(quantised, q, jnp.ones_like(q))  # no 0/0 in the branch not taken
    y = jnp.where(quantised, step * jnp.round(y / step), y)
    if y_prev is None:  # sample 0: always delivered
        return y
    lost = (rs.first_uniforms(key, p.sensor_lanes, y.dtype) < sensor.dropout) & (k > 0)
    return jnp.where(lost[:, None, None], y_prev, y)


def _select_delayed(d, now, past):
    """Per receiver i and sender j: now[j] if d[i, j] == 0, else past[d[i, j] - 1, j].
    d: (N, S) int, now: (S, ...), past: (D, S, ...) -> (N, S, ...). A chain of selects (the
    fast path has no gather)."""
    extra = now.ndim - 1
    dd = d[(...,) + (None,) * extra]
    out = jnp.broadcast_to(now[None], d.shape + now.shape[1:])
    for m in range(1, past.shape[0] + 1):
        out = jnp.where(dd == m, past[m - 1][None], out)
    return out


def _delayed_inbox(team: Team, buffer: DelayBuffer, own, w_prev, x0, r):
    """The received views of an Inbox under link delay (docs/semantics.md)."""
    if isinstance(team.topology, SwarmGraph):
        return _delayed_inbox_slots(team, buffer, own, w_prev, x0, r)
    d = team.delay.samples
    n = own.shape[0]
    xi_from = _select_delayed(d[:, :n], own, buffer.xi)
    w_from = _select_delayed(d[:, :n], w_prev, buffer.w)
    x0_at = _select_delayed(d[:, n:], x0[None], buffer.x0[:, None])[:, 0]
    r_at = _select_delayed(d[:, n:], r[None], buffer.r[:, None])[:, 0]
    return dict(xi_from=xi_from, w_from=w_from, x0_at=x0_at, r_at=r_at)


def _delayed_inbox_slots(team: Team, buffer: DelayBuffer, own, w_prev, x0, r):
    """The same for the swarm layout: one gather per received value from the history (now,
    then the buffer) at each link's delay (SwarmDelay), instead of a select chain."""
    g, d = team.topology, team.delay
    history = lambda now, past: jnp.concatenate([now[None], past], axis=0)
    xi_h, w_h = history(own, buffer.xi), history(w_prev, buffer.w)
    me = g.self_index[:, None]

    def leader_at(now, past):  # the leader's history, as each follower receives it
        h = history(now, past)
        h = jnp.broadcast_to(h[:, None], (h.shape[0], own.shape[0]) + now.shape)
        return history_take(h, d.pin[:, None], me)[:, 0]

    mine = history_take(xi_h, d.own[:, None], me)[:, 0]
    received_xi = Received(
        slots=history_take(xi_h, d.edges, g.neighbours),
        overflow=edge_take(xi_h, d.overflow, g.overflow_source), mine=mine,
        overflow_mine=edge_take(mine[None], jnp.zeros_like(d.overflow), g.overflow_receiver))
    received_w = Received(slots=history_take(w_h, d.edges, g.neighbours),
                          overflow=edge_take(w_h, d.overflow, g.overflow_source))
    return dict(xi_from=received_xi, w_from=received_w, x0_at=leader_at(x0, buffer.x0),
                r_at=leader_at(r, buffer.r))


def _shift(buffer_slots, newest):
    """Ring buffer shifted by one sample: newest in slot 0, the oldest dropped."""
    return jnp.concatenate([newest[None], buffer_slots[:-1]], axis=0)


def _delivered_input(team: Team, carry_u_stuck, u, active, plant_limit: bool = True):
    """What the wheels deliver: the plant's own limit, then the faults (docs/semantics.md,
    "Actuators"). Returns (delivered, new last-healthy input)."""
    u_a = u
    if plant_limit:
        limit = team.plant.u_max
        limit = limit[(...,) + (None,) * (u.ndim - limit.ndim)]
        u_a = jnp.clip(u, -limit, limit)
    faults = team.actuator
    if faults is None:
        return u_a, carry_u_stuck
    on = active[:, None]
    gain = jnp.where(on, faults.effectiveness, jnp.ones_like(faults.effectiveness))
    if not faults.sticks:  # no stuck wheel possible: no last-input carry
        return gain * u_a, carry_u_stuck
    delivered = jnp.where(on & (faults.stuck > 0.5), carry_u_stuck, gain * u_a)
    return delivered, jnp.where(on, carry_u_stuck, u_a)


def _fault_active(faults, k, Ts, dtype):
    """(N,) bool: t_k >= time, decided on the sample index, k >= time / Ts less a few ulps.
    In float32, k * Ts falls just below a fault time on a sample instant for many k (Ts = 0.01,
    time = 0.1: 10 * 0.01 < 0.1 in float32), which made such a fault start one sample late."""
    time = faults.time.astype(dtype)
    return k.astype(dtype) >= time / jnp.asarray(Ts, dtype) * (1 - 4 * jnp.finfo(dtype).eps)


def _sample_graph(p: Prepared, key):
    """The graph of this sample: each link kept iff its uniform draw is >= the dropout
    probability (16-bit uniforms, the first of each lane's four)."""
    topology = p.team.topology
    if not topology.drops:
        return topology
    if isinstance(topology, SwarmGraph):  # lanes: (slots then pin (N, K + 1), overflow (E,))
        slots, overflow = (rs.first_uniforms(key, lanes, topology.dropout.dtype) >=
                           topology.dropout for lanes in p.link_lanes)
        return topology.masked(slots[:, :-1], slots[:, -1], overflow)
    u = rs.first_uniforms(key, p.link_lanes, topology.dropout.dtype)  # (N, N + 1)
    keep = u >= topology.dropout
    return topology.masked(keep[:, :-1], keep[:, -1])


def _fields(module) -> dict:
    return {f.name: getattr(module, f.name) for f in dataclasses.fields(module)}


def _feed(cfg: SimConfig, x, y, xhat):
    return {"true": x, "measurement": y, "observer": xhat}[cfg.feed]


def init_carry(p: Prepared, cfg: SimConfig) -> Carry:
    team = p.team
    x = team.x0
    dtype = x.dtype
    key0 = rs.step_key(team.seeds, 0)
    y0 = _measure(p, x, key0)
    obs = team.observer.init_state(y0)
    lead = team.leader.derivatives(0.0, x.shape[1])
    xi = _feed(cfg, x, y0, team.observer.estimate(obs))
    w0 = jnp.zeros(x.shape[:1] + x.shape[2:], dtype)  # nothing broadcast before sample 0
    inbox = Inbox(xi=xi, w_prev=w0, x0=lead[:-1], r=lead[-1], graph=team.topology,
                  surface=team.surface, offset=team.offset)
    m = team.nominal.n_inputs
    init_colored = rs.normals(rs.step_key(team.seeds, 0xFFFFFFFF), p.dist_lanes, dtype)
    delayed = None
    if team.delay is not None:  # nothing broadcast before sample 0: its values stand in
        slots = team.delay.max_delay
        tile = lambda v: jnp.broadcast_to(v[None], (slots,) + v.shape)
        delayed = DelayBuffer(xi=tile(inbox.own_broadcast()), w=tile(w0), x0=tile(lead[:-1]),
                              r=tile(lead[-1]))
    return Carry(
        x=x, obs=obs, ctrl=team.controller.initial_state(inbox), w_prev=w0,
        colored=team.disturbance.colored_sigma * init_colored,
        lead_phasor=(jnp.sin(team.leader.phase), jnp.cos(team.leader.phase)),
        dist_phasor=(jnp.sin(team.disturbance.phase), jnp.cos(team.disturbance.phase)),
        metrics=init_metrics(p.settings, jnp.zeros((x.shape[0], m), dtype), x),
        bad=jnp.array(False), big=jnp.array(False), delayed=delayed,
        y_prev=y0 if team.sensor is not None else None,
        u_stuck=jnp.zeros((x.shape[0], m), dtype)
        if team.actuator is not None and team.actuator.sticks else None)


def sample_step(p: Prepared, cfg: SimConfig, carry: Carry, k: Array, integrate=integrate_held,
                plant_limit: bool = True):
    """Advance one team by one sampling period; returns (carry, observables of sample k).

    ``integrate`` is the plant integrator (diffrax ``solver.step``, or the same tableau
    unrolled for the fast path; see solvers.py). ``plant_limit`` (static): apply the plant's
    own input limit (False only for batches whose plant limits are all +inf, where the clip
    is the identity)."""
    team, Ts = p.team, cfg.Ts
    x, dtype = carry.x, carry.x.dtype
    rho = x.shape[1]
    t = k.astype(dtype) * Ts
    key = rs.step_key(team.seeds, k)

    # 1. leader, disturbance, measurement
    lead = team.leader.derivatives(t, rho, sin_cos=carry.lead_phasor)
    x0, r = lead[:-1], lead[-1]
    d = team.disturbance.deterministic(t, sin_terms=carry.dist_phasor[0])
    if team.disturbance.colored:
        d = d + carry.colored
    y = _measure(p, x, key, carry.y_prev, k)  # y_prev: None without a sensor model
    xhat = team.observer.estimate(carry.obs)
    # 2. feed; what the followers receive over this sample's graph (less its lost links),
    # offsets subtracted and links delayed where the team has them
    xi = _feed(cfg, x, y, xhat)
    inbox = Inbox(xi=xi, w_prev=carry.w_prev, x0=x0, r=r, graph=_sample_graph(p, key),
                  surface=team.surface, offset=team.offset)
    if team.delay is not None:
        inbox = Inbox(**{**_fields(inbox), **_delayed_inbox(
            team, carry.delayed, inbox.own_broadcast(), carry.w_prev, x0, r)})
    # 3-7. the control protocol: input, broadcast rate, sliding variable (controllers/)
    out, ctrl = team.controller.step(carry.ctrl, inbox, team.nominal, Ts, k)
    u, w, z = out.u, out.w, out.z
    # 8. observer
    obs = team.observer.update(carry.obs, y, u, d, team.nominal, Ts)
    # 9. plant over [t_k, t_k + Ts], what the wheels deliver and d held
    active = _fault_active(team.actuator, k, Ts, dtype) if team.actuator is not None else None
    u_plant, u_stuck = _delivered_input(team, carry.u_stuck, u, active, plant_limit)
    vf = lambda _t, xs, args: jax.vmap(lambda m, *a: m.rhs(*a))(team.plant, xs, *args)
    x_next = integrate(cfg.solver, vf, x, (u_plant, d), t, Ts, cfg.substeps)

    # disturbance colouring: exact OU discretisation
    if team.disturbance.colored:
        colored = p.ou_decay * carry.colored + p.ou_gain * rs.normals(key, p.dist_lanes, dtype)
    else:
        colored = carry.colored

    # metrics on the true states (less offsets), with the team's whole graph and no delay
    x_rel = _less_offset(team, x)
    if cfg.feed == "true" and not team.topology.drops and team.delay is None:
        z_true = z
    else:
        z_true, _ = sliding_variable(team.topology.neighbourhood_error(x_rel, x0), team.surface)
    delta = x_rel - x0[None]
    agents = p.agents  # reductions over the followers (fold order: other axes first)
    metrics = update_metrics(carry.metrics, p.settings, k, delta=delta, z_true=z_true,
                             u=u, obs_err=xhat - x, agents=agents)
    finite = _all_finite(agents, x_next, u, team.observer.estimate(obs))
    big = (carry.big | agents.any(lead_any(jnp.abs(x_next) > cfg.divergence_bound, (1, 2)))
           | (compared_max_magnitude(delta, (1, 2), agents) > p.error_limit))
    delayed = None
    if team.delay is not None:
        buf = carry.delayed
        delayed = DelayBuffer(xi=_shift(buf.xi, inbox.own_broadcast()),
                              w=_shift(buf.w, carry.w_prev), x0=_shift(buf.x0, x0),
                              r=_shift(buf.r, r))
    new = Carry(x=x_next, obs=obs, ctrl=ctrl, w_prev=w, colored=colored,
                lead_phasor=_advance(carry.lead_phasor, p.lead_rotation),
                dist_phasor=_advance(carry.dist_phasor, p.dist_rotation),
                metrics=metrics, bad=carry.bad | ~finite, big=big, delayed=delayed,
                y_prev=y if team.sensor is not None else None, u_stuck=u_stuck)
    # the carry keeps its dtypes: a user's model that makes a float64 constant under x64
    # (jnp.ones(3), jnp.array([0.0, 1.0])) would otherwise turn a float32 run's carry into
    # float64 (the fast layouts cast every row back to its dtype: the same conversion; the
    # vmapped loop's scan stopped with a TypeError)
    new = jax.tree.map(lambda n, c: n if n.dtype == c.dtype else n.astype(c.dtype), new, carry)
    observed = dict(t=t, x=x, x0=x0, xhat=xhat, u=u, z=z, d=d)
    return new, observed
