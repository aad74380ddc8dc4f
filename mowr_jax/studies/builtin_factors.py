"""The built-in random and grid factors, in one place.

Each is a :class:`~.factors.AbstractRandomFactor`: it draws from its own key and changes the team
the way the study-file name says. Study files may use them by name in ``Study(random={...})``
(the table below) or build them directly, e.g. ``ParameterError(RelativeError(0.2),
parameters=("r",), name="wheel_radius_error")``.

=========================  ==================================================================
``noise_scale``            multiplies the measurement-noise sigma
``disturbance_amp_scale``  multiplies the disturbance amplitude (sinusoid, step and
                           band-limited parts alike)
``disturbance_omega``      disturbance frequency [rad/s] (replaces the cell's)
``disturbance_phase``      phase of every follower's and channel's sinusoid [rad]
``param_error``            relative error factor of every uncertain physical parameter of
                           every follower's true plant (controller and observer keep the
                           nominal values); ``ParameterError(..., parameters=(...))`` for some
``x0_offset``              added to every follower's initial state (state units)
``graph_density``          random follower graph (mowr_jax.randomize.graphs): probability of
                           each extra edge, on top of a random spanning tree
``graph_in_degree``        random follower graph with this mean number of in-edges per
                           follower (density (d - 1) / (N - 1), at most 1), so one value means
                           the same sparsity at every team size; instead of graph_density
``graph_extra_pin``        probability that a follower is pinned besides the tree's root
``link_dropout``           probability that a link loses its packet, per link and sample
``leader_offset``          added to the leader's reference p0, per channel (state units)
``leader_amp_scale``       multiplies the amplitude of the leader's sinusoidal reference
``gain_scale``             ``GainScale(dist, gains=("k1",))`` multiplies controller gains
``link_delays``            communication delay of each link in samples (integers), per link;
                           ``LinkDelays(max_delay)`` uniform on 0..max_delay
``plant_input_limit``      the plant's own input limit (u_max of each follower's plant),
                           per follower; ``plant_input_limit_scale``: as a multiple of the
                           nominal limit the controller knows
``sensor_bias``            constant measurement bias, per follower, state and channel
``sensor_dropout``         probability that a follower's sensor delivers nothing in a sample
``formation_offset``       formation offset c_i of each follower (level 0, every channel or
                           ``FormationOffset(dist, channels=(0, 1))`` some), added to the base
``wheel_fault``            ``WheelFault(time, severity, mode)``: one wheel of one follower, both
                           drawn uniformly, loses effectiveness / dies / sticks from a drawn time
``fault_location``         ``FaultLocation()``: moves the cell's wheel fault (the grid factors
                           put it on follower 0, wheel 0) to a uniformly drawn follower and wheel
=========================  ==================================================================

Grid factors that are not builder arguments (:data:`BUILTIN_GRID`, ``name: values`` in a
study's grid, or the constructors below for their options): ``param_error_size``,
``link_delay`` (uniform delay of every link in samples, one static maximum for all cells),
``link_dropout_p`` (link-dropout probability), ``sensor_resolution``, ``sensor_bias_size``,
``fault_severity``, ``fault_time``, ``fault_mode`` (``"loss"`` / ``"stuck"``),
``plant_u_max``, ``plant_u_max_scale``, ``formation_radius``.

Networked and hardware factors change the optional team fields ``delay``, ``sensor``,
``actuator`` and ``offset`` (docs/semantics.md, "Networked and hardware effects"). Each run of
a cell must have the team structure of the cell's base team, so a random factor of these
switches its field on in the base team at its neutral value (its ``prepare``, called by
``Study.base_team``: nothing changes bit for bit); a grid factor may set it instead (e.g.
``link_delay((0,), max_delay=10)`` for the static maximum), and :func:`prepare_team` does the
same for a team built by hand.
"""

from __future__ import annotations

import math
from typing import ClassVar

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ..actuators import ActuatorFaults
from ..graph import Topology
from ..network import LinkDelay
from ..random_streams import seeds_from_key
from ..randomize.distributions import AbstractDistribution, Fixed, RelativeError, Uniform
from ..randomize.graphs import random_topology
from ..sensors import Sensor
from .factors import AbstractRandomFactor, GridFactor, as_distribution, check_name

_LEGACY_PARAMETERS = {
    "Omni3Params": ("M", "In", "b", "Bv", "Bvn", "Bw", "Cv", "Cvn", "Cw", "Ra", "r", "l", "Kt"),
    "Mecanum4": ("a", "b", "r"),
}


def model_parameters(model) -> tuple[str, ...]:
    """The uncertain physical parameters of a model class, in their key order (the model's
    ``parameters`` ClassVar)."""
    declared = getattr(type(model), "parameters", None)
    if isinstance(declared, dict):
        return tuple(declared)
    return _LEGACY_PARAMETERS.get(type(model).__name__, ())


class _ScalarFactor(AbstractRandomFactor):
    """One scalar draw per run; subclasses say what it changes (`_apply`)."""

    uses_controller: ClassVar[bool] = False  # draws and records never read it

    distribution: AbstractDistribution = eqx.field(static=True)

    def __init__(self, distribution):
        self.distribution = as_distribution(type(self).name, distribution)

    def sample(self, key, team):
        value = self.distribution.sample(key, (), team.x0.dtype)
        return self._apply(team, value), {self.name: value}

    def _apply(self, team, value):
        raise NotImplementedError


class NoiseScale(_ScalarFactor):
    name = "noise_scale"

    def _apply(self, team, s):
        return eqx.tree_at(lambda t: t.noise_sigma, team, team.noise_sigma * s)


class DisturbanceAmpScale(_ScalarFactor):
    name = "disturbance_amp_scale"

    def _apply(self, team, s):
        d = team.disturbance
        return eqx.tree_at(lambda t: (t.disturbance.amp, t.disturbance.step_amp,
                                      t.disturbance.colored_sigma), team,
                           (d.amp * s, d.step_amp * s, d.colored_sigma * s))


class DisturbanceOmega(_ScalarFactor):
    name = "disturbance_omega"

    def check(self, team):
        _needs_sinusoid(self.name, team)

    def sample(self, key, team):  # the frequency is recorded from the team (table.py)
        value = self.distribution.sample(key, (), team.x0.dtype)
        omega = team.disturbance.omega
        return eqx.tree_at(lambda t: t.disturbance.omega, team,
                           jnp.broadcast_to(value, omega.shape)), {}


class DisturbancePhase(_ScalarFactor):
    name = "disturbance_phase"

    def check(self, team):
        _needs_sinusoid(self.name, team)

    def sample(self, key, team):
        phase = team.disturbance.phase
        value = self.distribution.sample(key, phase.shape, team.x0.dtype)
        return eqx.tree_at(lambda t: t.disturbance.phase, team, value), {}


def _needs_sinusoid(name, team):
    if team.disturbance.amp.shape[-1] == 0:
        raise ValueError(f"random factor {name!r} changes the disturbance's sinusoids, but this "
                         f"team's disturbance has none")


class ParameterError(AbstractRandomFactor):
    """Relative error factors of physical parameters of every follower's true plant.

    distribution: the factor's distribution (e.g. RelativeError(0.1): U(0.9, 1.1)); its support
    must be > 0 (a physical parameter must not become zero or negative). parameters: the names
    to perturb (default: every uncertain parameter of the model, its ``parameters`` order). Each
    parameter draws from ``fold_in(key, i)``, i its index in the model's order, so one
    parameter's draws are the same whether it is perturbed alone or with the others.
    Recorded: ``<name>_max``, the largest |factor - 1| of the run."""

    uses_controller: ClassVar[bool] = False  # draws and records never read it

    distribution: AbstractDistribution = eqx.field(static=True)
    parameters: tuple | None = eqx.field(static=True)
    name: str = eqx.field(static=True)

    def __init__(self, distribution, parameters=None, name: str = "param_error"):
        self.name = check_name("ParameterError", name)
        self.distribution = as_distribution(f"ParameterError {name!r}", distribution)
        lo, _ = self.distribution.support()
        if not lo > 0:
            raise ValueError(f"random factor {name!r} multiplies physical parameters by draws of "
                             f"{self.distribution.to_dict()}, whose support reaches {lo:g}: a "
                             f"parameter could become zero or negative; valid: a distribution "
                             f"with support > 0, e.g. RelativeError(size) with size < 1")
        if parameters is not None:
            parameters = (parameters,) if isinstance(parameters, str) else tuple(parameters)
            if not parameters or not all(isinstance(p, str) for p in parameters):
                raise ValueError(f"ParameterError {name!r}: parameters must be parameter names, "
                                 f"got {parameters!r}")
        self.parameters = parameters

    def _names(self, plant):
        every = model_parameters(plant)
        wanted = every if self.parameters is None else self.parameters
        return [(every.index(p), p) for p in wanted if p in every]

    def check(self, team):
        model = type(team.plant).__name__
        every = model_parameters(team.plant)
        if not every:
            raise ValueError(f"random factor {self.name!r} perturbs physical parameters, but "
                             f"model {model} declares none")
        unknown = [p for p in (self.parameters or ()) if p not in every]
        if unknown:
            raise ValueError(f"random factor {self.name!r} perturbs {unknown}, which model "
                             f"{model} does not have; its parameters: {list(every)}")

    def sample(self, key, team):
        plant = team.plant
        worst = jnp.zeros(())
        for i, name in self._names(plant):
            value = getattr(plant, name)
            factor = self.distribution.sample(jax.random.fold_in(key, i), value.shape,
                                              value.dtype)
            worst = jnp.maximum(worst, jnp.max(jnp.abs(factor - 1)))
            plant = eqx.tree_at(lambda p, n=name: getattr(p, n), plant, value * factor)
        return eqx.tree_at(lambda t: t.plant, team, plant), {f"{self.name}_max": worst}


class InitialOffset(_ScalarFactor):
    """Added to every follower's initial state; recorded as ``x0_offset_rms``."""

    name = "x0_offset"

    def sample(self, key, team):
        off = self.distribution.sample(key, team.x0.shape, team.x0.dtype)
        return (eqx.tree_at(lambda t: t.x0, team, team.x0 + off),
                {"x0_offset_rms": jnp.sqrt(jnp.mean(off**2))})


class LeaderOffset(_ScalarFactor):
    name = "leader_offset"

    def sample(self, key, team):
        off = self.distribution.sample(key, team.leader.p0.shape, team.x0.dtype)
        return (eqx.tree_at(lambda t: t.leader.p0, team, team.leader.p0 + off),
                {"leader_offset_rms": jnp.sqrt(jnp.mean(off**2))})


class LeaderAmpScale(_ScalarFactor):
    name = "leader_amp_scale"

    def _apply(self, team, s):
        return eqx.tree_at(lambda t: t.leader.amp, team, team.leader.amp * s)


def _probability(owner, dist, top_open: bool):
    lo, hi = dist.support()
    if not (lo >= 0 and (hi < 1 if top_open else hi <= 1)):
        valid = "[0, 1)" if top_open else "[0, 1]"
        raise ValueError(f"random factor {owner!r} draws probabilities; {dist.to_dict()} can "
                         f"draw values in [{lo}, {hi}], valid: {valid}")
    return dist


class LinkDropout(_ScalarFactor):
    name = "link_dropout"

    def __init__(self, distribution):
        super().__init__(distribution)
        _probability(self.name, self.distribution, top_open=True)

    def prepare(self, team):  # the dropout code on at p = 0 (bit-identical to none)
        topo = team.topology
        if topo.drops:
            return team
        on = eqx.tree_at(lambda g: (g.adjacency, g.pinning, g.dropout),  # the same leaves
                         Topology(topo.adjacency, topo.pinning, topo.dropout, drops=True),
                         (topo.adjacency, topo.pinning, topo.dropout))
        return eqx.tree_at(lambda t: t.topology, team, on)

    def _apply(self, team, p):
        topo = team.topology
        if topo.drops:  # the base team is prepared: only the probability changes
            return eqx.tree_at(lambda t: t.topology.dropout, team,
                               jnp.asarray(p, topo.dropout.dtype))
        return eqx.tree_at(lambda t: t.topology, team,
                           Topology(topo.adjacency, topo.pinning, p, drops=True))


class RandomGraph(AbstractRandomFactor):
    """A random follower graph with a spanning tree rooted at the leader (randomize.graphs):
    `density` the probability of each extra edge, or `in_degree` the mean number of follower
    in-edges per follower (density (d - 1) / (N - 1), clipped to [0, 1]: the tree gives each
    follower but the root one in-edge, the extra edges the rest), `extra_pin` the probability
    of each extra pin (each a distribution drawn per run, or None). Recorded:
    ``graph_density`` (and ``graph_in_degree`` when drawn)."""

    uses_controller: ClassVar[bool] = False  # draws and records never read it

    density: AbstractDistribution | None = eqx.field(static=True)
    extra_pin: AbstractDistribution | None = eqx.field(static=True)
    in_degree: AbstractDistribution | None = eqx.field(static=True)
    name: str = eqx.field(static=True, default="graph")

    def __init__(self, density=None, extra_pin=None, in_degree=None):
        self.name = "graph"
        if density is not None and in_degree is not None:
            raise ValueError("graph_density and graph_in_degree both set the graph's sparsity; "
                             "give one")
        self.density = None if density is None else _probability(
            "graph_density", as_distribution("graph_density", density), top_open=False)
        self.extra_pin = None if extra_pin is None else _probability(
            "graph_extra_pin", as_distribution("graph_extra_pin", extra_pin), top_open=False)
        self.in_degree = None
        if in_degree is not None:
            dist = as_distribution("graph_in_degree", in_degree)
            lo, _ = dist.support()
            if not lo >= 1:
                raise ValueError(f"random factor 'graph_in_degree' draws mean in-degrees; "
                                 f"{dist.to_dict()} can draw values below 1 (from {lo}), valid: "
                                 f">= 1 (every follower but the tree's root has its tree edge)")
            self.in_degree = dist

    def sample(self, key, team):
        n = team.n_followers
        dtype = team.x0.dtype
        recorded = {}
        if self.in_degree is not None:
            degree = self.in_degree.sample(jax.random.fold_in(key, 3))
            density = jnp.clip((degree - 1.0) / max(n - 1, 1), 0.0, 1.0)
            recorded["graph_in_degree"] = jnp.asarray(degree, dtype)
        else:
            density = self.density.sample(jax.random.fold_in(key, 1)) if self.density else 0.0
        extra = self.extra_pin.sample(jax.random.fold_in(key, 2)) if self.extra_pin else 0.0
        adjacency, pinning = random_topology(jax.random.fold_in(key, 0), n, density, extra)
        topo = eqx.tree_at(lambda g: (g.adjacency, g.pinning), team.topology,
                           (adjacency.astype(dtype), pinning.astype(dtype)))
        recorded["graph_density"] = jnp.asarray(density, dtype)
        return eqx.tree_at(lambda t: t.topology, team, topo), recorded


class GainScale(AbstractRandomFactor):
    """Multiplies the named controller gains (fields of ``team.controller``) by one draw per run.
    Recorded: the factor's name."""

    distribution: AbstractDistribution = eqx.field(static=True)
    gains: tuple = eqx.field(static=True)
    name: str = eqx.field(static=True)

    def __init__(self, distribution, gains, name: str = "gain_scale"):
        self.name = check_name("GainScale", name)
        self.distribution = as_distribution(f"GainScale {name!r}", distribution)
        self.gains = (gains,) if isinstance(gains, str) else tuple(gains)
        if not self.distribution.support()[0] >= 0:
            raise ValueError(f"random factor {name!r}: gains are >= 0; "
                             f"{self.distribution.to_dict()} can draw negative scales")

    def check(self, team):
        missing = [g for g in self.gains if not hasattr(team.controller, g)]
        if missing:
            raise ValueError(f"random factor {self.name!r} scales gains {missing}, which "
                             f"controller {type(team.controller).__name__} does not have")

    def sample(self, key, team):
        s = self.distribution.sample(key, (), team.x0.dtype)
        ctrl = team.controller
        for g in self.gains:
            ctrl = eqx.tree_at(lambda c, g=g: getattr(c, g), ctrl, getattr(ctrl, g) * s)
        return eqx.tree_at(lambda t: t.controller, team, ctrl), {self.name: s}


# -- networked and hardware effects (docs/semantics.md, "Networked and hardware effects") -----

def _set_field(team, field: str, value):
    """`team` with its (possibly None) field `field` set to `value`."""
    return eqx.tree_at(lambda t: getattr(t, field), team, value, is_leaf=lambda x: x is None)


def _sensor_of(team) -> Sensor:
    return team.sensor if team.sensor is not None else Sensor(tuple(team.x0.shape))


def _actuator_of(team, time=math.inf) -> ActuatorFaults:
    if team.actuator is not None:
        return team.actuator
    return ActuatorFaults(team.n_followers, team.nominal.n_inputs, time=time)


def _offset_of(team):
    return team.offset if team.offset is not None else jnp.zeros_like(team.x0)


def _support_within(owner: str, what: str, dist, lo: float, hi: float, valid: str):
    a, b = dist.support()
    if not (a >= lo and b <= hi):
        raise ValueError(f"random factor {owner!r} draws {what}; {dist.to_dict()} can draw "
                         f"values in [{a:g}, {b:g}], valid: {valid}")
    return dist


def _index(owner: str, what: str, value, n: int, model: str) -> None:
    if value is not None and not 0 <= value < n:
        raise ValueError(f"{owner}: {what} {value} does not exist in this team ({model}: "
                         f"{what}s 0..{n - 1})")


def _opt_index(owner: str, what: str, value):
    if value is None:
        return None
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 0:
        raise ValueError(f"{owner}: {what} must be an index >= 0 or None (drawn uniformly), got "
                         f"{value!r}")
    return int(value)


def _randint(key, n: int):
    return jax.random.randint(key, (), 0, n, dtype=jnp.int32)


class LinkDelays(AbstractRandomFactor):
    """Communication delay of every link in samples, drawn per run and per link (the edges j -> i
    and the leader's pins of ``Team.delay.samples``; the diagonal, a follower's own processing
    latency, stays 0; entries of links the graph does not have are drawn too and do nothing, so
    the draws do not depend on the graph).

    spec: the largest delay (an integer d: uniform on 0..d), or a distribution of delays (e.g.
    ``Choice((0, 2, 5))``), drawn and rounded to the nearest integer; its support must lie in
    [0, max_delay]. max_delay: the static maximum (the engine's ring buffer; default the spec's
    largest value, at least 1). The base team's LinkDelay must allow it (grid factor
    ``link_delay`` with the same ``max_delay``). Recorded: ``link_delay_mean`` (mean over the
    links of the run's graph) and ``link_delay_max``."""

    uses_controller: ClassVar[bool] = False  # draws and records never read it

    distribution: AbstractDistribution | None = eqx.field(static=True)
    max_delay: int = eqx.field(static=True)
    name: str = eqx.field(static=True, default="link_delays")

    def __init__(self, spec, max_delay: int | None = None):
        self.name = "link_delays"
        if isinstance(spec, bool):
            raise ValueError(f"random factor 'link_delays': spec must be the largest delay (an "
                             f"integer >= 0) or a distribution, got {spec!r}")
        if isinstance(spec, (int, np.integer)):
            if spec < 0:
                raise ValueError(f"random factor 'link_delays' has invalid largest delay "
                                 f"{spec}; valid: integers >= 0 (samples)")
            self.distribution, top = None, int(spec)
        else:
            self.distribution = as_distribution("random factor 'link_delays'", spec)
            top = self.distribution.support()[1]
        if max_delay is None:
            if not math.isfinite(top):
                raise ValueError(f"random factor 'link_delays': {self.distribution.to_dict()} "
                                 f"is unbounded; give max_delay (the static maximum)")
            max_delay = max(int(math.floor(top + 0.5)), 1)
        if isinstance(max_delay, bool) or not isinstance(max_delay, (int, np.integer)) or \
                max_delay < 1:
            raise ValueError(f"random factor 'link_delays' has invalid max_delay "
                             f"{max_delay!r}; valid: integers >= 1 (samples)")
        self.max_delay = int(max_delay)
        if self.distribution is None:
            if top > self.max_delay:
                raise ValueError(f"random factor 'link_delays' draws delays up to {top} samples,"
                                 f" above max_delay = {self.max_delay}; valid: 0..max_delay")
        else:
            _support_within("link_delays", "delays in samples", self.distribution, -0.5,
                            self.max_delay + 0.5, f"delays in [0, max_delay = {self.max_delay}] "
                            f"samples")

    def prepare(self, team):
        if team.delay is not None:
            return team
        return _set_field(team, "delay", LinkDelay.uniform(team.n_followers, 0,
                                                           max_delay=self.max_delay))

    def check(self, team):
        if team.delay.max_delay < self.max_delay:
            raise ValueError(f"random factor {self.name!r} draws delays up to {self.max_delay} "
                             f"samples, but the base team's static max_delay is "
                             f"{team.delay.max_delay}; give the grid factor link_delay "
                             f"max_delay={self.max_delay}")

    def sample(self, key, team):
        n = team.n_followers
        shape = (n, n + 1)
        if self.distribution is None:
            d = jax.random.randint(key, shape, 0, self.max_delay + 1, dtype=jnp.int32)
        else:
            d = jnp.round(self.distribution.sample(key, shape, team.x0.dtype)).astype(jnp.int32)
        d = jnp.clip(d, 0, self.max_delay)  # rounding of the support's ends only
        d = jnp.where(jnp.eye(n, n + 1, dtype=bool), 0, d)
        return eqx.tree_at(lambda t: t.delay.samples, team,
                           d.astype(team.delay.samples.dtype)), {}

    def record_final(self, team):
        """The mean and largest delay over the links of the run's final graph (a random graph
        listed after this factor included: recorded in sample(), they were over the base
        graph's links)."""
        n, d = team.n_followers, team.delay.samples
        links = jnp.concatenate([(team.topology.adjacency > 0) & ~jnp.eye(n, dtype=bool),
                                 (team.topology.pinning > 0)[:, None]], axis=1)
        count = jnp.maximum(jnp.sum(links), 1)
        mean = jnp.sum(jnp.where(links, d, 0)).astype(team.x0.dtype) / count
        return {"link_delay_mean": mean,
                "link_delay_max": jnp.max(jnp.where(links, d, 0)).astype(team.x0.dtype)}


class PlantInputLimit(AbstractRandomFactor):
    """The true plant's own input limit ``u_max`` of each follower (the plant clips what it
    receives; the controller still clips to the nominal model's limit), one draw per follower
    and run. relative=False: the limit itself (input units: V for Example 1, rad/s for
    Example 2), name ``plant_input_limit``; relative=True: a multiple of the nominal model's
    (finite) limit, name ``plant_input_limit_scale``. The support must be > 0. Recorded:
    ``plant_u_max_min``, the smallest limit of the run's followers."""

    uses_controller: ClassVar[bool] = False  # draws and records never read it

    distribution: AbstractDistribution = eqx.field(static=True)
    relative: bool = eqx.field(static=True)
    name: str = eqx.field(static=True)

    def __init__(self, distribution, relative: bool = False):
        self.relative = bool(relative)
        self.name = "plant_input_limit_scale" if self.relative else "plant_input_limit"
        self.distribution = as_distribution(f"random factor {self.name!r}", distribution)
        lo, _ = self.distribution.support()
        if not lo > 0:
            raise ValueError(f"random factor {self.name!r} draws input limits; "
                             f"{self.distribution.to_dict()} can draw {lo:g}, valid: a "
                             f"distribution with support > 0 (inf: no limit)")

    def check(self, team):
        shape = tuple(jnp.shape(team.plant.u_max))
        if shape[:1] != (team.n_followers,):
            raise ValueError(f"random factor {self.name!r}: the plant's u_max has shape {shape},"
                             f" expected one limit per follower ({team.n_followers},)")
        if self.relative:
            nominal = np.asarray(team.nominal.u_max)
            if not np.all(np.isfinite(nominal)):
                raise ValueError(f"random factor {self.name!r} scales the nominal input limit, "
                                 f"but model {type(team.nominal).__name__} has none (u_max = "
                                 f"inf); use plant_input_limit (absolute limits)")
            try:
                np.broadcast_shapes((team.n_followers,) + nominal.shape, shape)
            except ValueError:
                raise ValueError(f"random factor {self.name!r}: the nominal limit (shape "
                                 f"{nominal.shape}) does not fit the plant's (shape {shape})"
                                 ) from None

    def sample(self, key, team):
        limit = team.plant.u_max
        n = team.n_followers
        v = self.distribution.sample(key, (n,), limit.dtype)
        v = v.reshape((n,) + (1,) * (limit.ndim - 1))
        if self.relative:
            v = v * team.nominal.u_max.astype(limit.dtype)
        new = jnp.broadcast_to(v, limit.shape).astype(limit.dtype)
        return (eqx.tree_at(lambda t: t.plant.u_max, team, new),
                {"plant_u_max_min": jnp.min(new).astype(team.x0.dtype)})


FAULT_MODES = ("loss", "dead", "stuck")


class WheelFault(AbstractRandomFactor):
    """One faulty wheel per run: the follower and the wheel drawn uniformly (or fixed by
    ``follower``, ``wheel``), the fault time from ``time`` [s], and, for mode ``loss``, the
    severity (the fraction of its command the wheel loses, effectiveness 1 - severity) from
    ``severity`` in [0, 1]. Mode ``dead``: the wheel delivers nothing; ``stuck``: it keeps the
    input it delivered at the last sample before the fault. Replaces the base team's faults.
    Recorded: ``wheel_fault_follower``, ``wheel_fault_wheel``, ``wheel_fault_time`` and (loss
    and dead) ``wheel_fault_severity``.

    A dead or stuck wheel of a robot whose every wheel is needed (as many inputs as channels,
    e.g. the 3-wheel omni robot) leaves it under-actuated from the fault on; that is not
    refused: it is a fault that happens to real robots, and what it does to consensus is what
    a fault study measures (the Mecanum robot keeps full authority with three wheels)."""

    uses_controller: ClassVar[bool] = False  # draws and records never read it

    time: AbstractDistribution = eqx.field(static=True)
    severity: AbstractDistribution | None = eqx.field(static=True)
    mode: str = eqx.field(static=True)
    follower: int | None = eqx.field(static=True)
    wheel: int | None = eqx.field(static=True)
    name: str = eqx.field(static=True, default="wheel_fault")

    def __init__(self, time, severity=None, mode: str = "loss", follower: int | None = None,
                 wheel: int | None = None):
        self.name = "wheel_fault"
        if mode not in FAULT_MODES:
            raise ValueError(f"random factor 'wheel_fault' has invalid mode {mode!r}; valid: "
                             f"{list(FAULT_MODES)}")
        self.mode = mode
        self.time = _support_within("wheel_fault", "fault times [s]",
                                    as_distribution("random factor 'wheel_fault' time", time),
                                    0.0, math.inf, "times >= 0 s")
        if mode == "loss":
            if severity is None:
                raise ValueError("random factor 'wheel_fault' (mode 'loss') needs a severity "
                                 "distribution in [0, 1] (the fraction of the command lost)")
            self.severity = _support_within(
                "wheel_fault", "severities (fraction of the command lost)",
                as_distribution("random factor 'wheel_fault' severity", severity), 0.0, 1.0,
                "[0, 1]")
        else:
            if severity is not None:
                raise ValueError(f"random factor 'wheel_fault': mode {mode!r} has no severity "
                                 f"(give severity=None, or mode 'loss')")
            self.severity = None
        self.follower = _opt_index("random factor 'wheel_fault'", "follower", follower)
        self.wheel = _opt_index("random factor 'wheel_fault'", "wheel", wheel)

    def prepare(self, team):
        faults = _actuator_of(team)
        if self.mode == "stuck" and not faults.sticks:  # the stuck-wheel code on, none stuck
            faults = eqx.tree_at(lambda f: (f.time, f.effectiveness, f.stuck),
                                 ActuatorFaults(team.n_followers, team.nominal.n_inputs,
                                                sticks=True),
                                 (faults.time, faults.effectiveness, faults.stuck))
        return _set_field(team, "actuator", faults)

    def check(self, team):
        model = type(team.plant).__name__
        f = team.actuator
        if np.any(np.isfinite(np.asarray(f.time))):  # sample() replaces the cell's faults
            raise ValueError(f"random factor {self.name!r} replaces the cell's wheel faults, "
                             f"but its base team already has one (fault times "
                             f"{np.unique(np.asarray(f.time)).tolist()[:4]} s, from the grid "
                             f"factors fault_severity / fault_time or the builder), which it "
                             f"would silently drop; use fault_location to move a grid fault, or "
                             f"drop one of them")
        _index(f"random factor {self.name!r}", "follower", self.follower, team.n_followers,
               model)
        _index(f"random factor {self.name!r}", "wheel", self.wheel, team.nominal.n_inputs,
               model)

    def sample(self, key, team):
        f = team.actuator
        n, m = f.effectiveness.shape
        dtype = f.effectiveness.dtype
        i = _randint(jax.random.fold_in(key, 0), n) if self.follower is None else \
            jnp.int32(self.follower)
        w = _randint(jax.random.fold_in(key, 1), m) if self.wheel is None else \
            jnp.int32(self.wheel)
        t = self.time.sample(jax.random.fold_in(key, 2), (), f.time.dtype)
        rows = jnp.arange(n) == i
        hit = rows[:, None] & (jnp.arange(m) == w)[None, :]
        if self.mode == "loss":
            s = self.severity.sample(jax.random.fold_in(key, 3), (), dtype)
        else:
            s = jnp.asarray(1.0 if self.mode == "dead" else 0.0, dtype)
        eff = jnp.where(hit, (1 - s).astype(dtype), jnp.ones((), dtype)) \
            if self.mode != "stuck" else jnp.ones_like(f.effectiveness)
        stuck = jnp.where(hit, jnp.ones((), f.stuck.dtype), jnp.zeros((), f.stuck.dtype)) \
            if self.mode == "stuck" else jnp.zeros_like(f.stuck)
        time = jnp.where(rows, t, jnp.asarray(jnp.inf, f.time.dtype))
        new = eqx.tree_at(lambda t_: (t_.actuator.time, t_.actuator.effectiveness,
                                      t_.actuator.stuck), team, (time, eff, stuck))
        fdtype = team.x0.dtype
        record = {"wheel_fault_follower": i.astype(fdtype), "wheel_fault_wheel": w.astype(fdtype),
                  "wheel_fault_time": t.astype(fdtype)}
        if self.mode != "stuck":
            record["wheel_fault_severity"] = s.astype(fdtype)
        return new, record


class FaultLocation(AbstractRandomFactor):
    """Moves the cell's wheel faults (``Team.actuator``) by a cyclic shift of the followers and
    of the wheels drawn uniformly per run: a single fault at follower 0, wheel 0 (where the
    grid factors ``fault_severity`` / ``fault_time`` put it) lands on follower i, wheel m, both
    uniform. Recorded: ``fault_follower``, ``fault_wheel`` (the shifts)."""

    uses_controller: ClassVar[bool] = False  # draws and records never read it

    name: str = eqx.field(static=True, default="fault_location")

    def __init__(self):
        self.name = "fault_location"

    def prepare(self, team):
        return team if team.actuator is not None else _set_field(team, "actuator",
                                                                 _actuator_of(team))


    def sample(self, key, team):
        f = team.actuator
        n, m = f.effectiveness.shape
        i = _randint(jax.random.fold_in(key, 0), n)
        w = _randint(jax.random.fold_in(key, 1), m)
        rows = (jnp.arange(n) - i) % n
        cols = (jnp.arange(m) - w) % m
        new = eqx.tree_at(lambda t: (t.actuator.time, t.actuator.effectiveness, t.actuator.stuck),
                          team, (f.time[rows], f.effectiveness[rows][:, cols],
                                 f.stuck[rows][:, cols]))
        return new, {"fault_follower": i.astype(team.x0.dtype),
                     "fault_wheel": w.astype(team.x0.dtype)}


class SensorBias(AbstractRandomFactor):
    """A constant measurement bias per follower, state and channel (state units), added to the
    base team's bias. Recorded: ``sensor_bias_rms``."""

    uses_controller: ClassVar[bool] = False  # draws and records never read it

    distribution: AbstractDistribution = eqx.field(static=True)
    name: str = eqx.field(static=True, default="sensor_bias")

    def __init__(self, distribution):
        self.name = "sensor_bias"
        self.distribution = as_distribution("random factor 'sensor_bias'", distribution)

    def prepare(self, team):
        return team if team.sensor is not None else _set_field(team, "sensor", _sensor_of(team))


    def sample(self, key, team):
        bias = team.sensor.bias
        b = self.distribution.sample(key, bias.shape, bias.dtype)
        return (eqx.tree_at(lambda t: t.sensor.bias, team, bias + b),
                {"sensor_bias_rms": jnp.sqrt(jnp.mean(b**2)).astype(team.x0.dtype)})


class SensorDropout(_ScalarFactor):
    """Probability in [0, 1] that a follower's sensor delivers nothing in a sample (it holds
    its last measurement), one draw per run. Recorded: ``sensor_dropout``."""

    name = "sensor_dropout"

    def __init__(self, distribution):
        super().__init__(distribution)
        _probability(self.name, self.distribution, top_open=False)

    def prepare(self, team):
        return team if team.sensor is not None else _set_field(team, "sensor", _sensor_of(team))


    def _apply(self, team, p):
        return eqx.tree_at(lambda t: t.sensor.dropout, team,
                           p.astype(team.sensor.dropout.dtype))


class FormationOffset(AbstractRandomFactor):
    """Formation offset c_i of each follower (it tracks the leader plus c_i), drawn per follower
    and channel at level 0 (the tracked quantity itself; higher derivatives stay 0, a constant
    formation) and added to the base team's offsets. channels: the channels drawn (default
    every one; e.g. (0, 1) for the Mecanum robot's X, Y). Recorded: ``formation_offset_rms``."""

    uses_controller: ClassVar[bool] = False  # draws and records never read it

    distribution: AbstractDistribution = eqx.field(static=True)
    channels: tuple | None = eqx.field(static=True)
    name: str = eqx.field(static=True, default="formation_offset")

    def __init__(self, distribution, channels=None):
        self.name = "formation_offset"
        self.distribution = as_distribution("random factor 'formation_offset'", distribution)
        self.channels = _channels("random factor 'formation_offset'", channels)

    def prepare(self, team):
        return team if team.offset is not None else _set_field(team, "offset", _offset_of(team))

    def check(self, team):
        _check_channels(f"random factor {self.name!r}", self.channels, team)

    def sample(self, key, team):
        offset = team.offset
        ch = tuple(range(offset.shape[-1])) if self.channels is None else self.channels
        c = self.distribution.sample(key, (offset.shape[0], len(ch)), offset.dtype)
        new = offset.at[:, 0, jnp.asarray(ch)].add(c)
        return (eqx.tree_at(lambda t: t.offset, team, new),
                {"formation_offset_rms": jnp.sqrt(jnp.mean(c**2)).astype(team.x0.dtype)})


def _channels(owner: str, channels):
    if channels is None:
        return None
    channels = (channels,) if isinstance(channels, int) else tuple(channels)
    if not channels or len(set(channels)) != len(channels) or not all(
            isinstance(c, (int, np.integer)) and not isinstance(c, bool) and c >= 0
            for c in channels):
        raise ValueError(f"{owner}: channels must be distinct channel indices >= 0, got "
                         f"{channels!r}")
    return tuple(int(c) for c in channels)


def _check_channels(owner: str, channels, team) -> None:
    C = team.x0.shape[-1]
    bad = [c for c in channels or () if c >= C]
    if bad:
        raise ValueError(f"{owner}: channels {bad} do not exist; model "
                         f"{type(team.nominal).__name__} has channels 0..{C - 1}")


def prepare_team(team, factors):
    """`team` with the optional fields that `factors` change set at their neutral values
    (each factor's ``prepare``), so that every run keeps the team's structure."""
    for f in factors:
        team = f.prepare(team)
    return team


class Seeds(AbstractRandomFactor):
    """The counter-based noise streams' seeds (always drawn, first)."""

    uses_controller: ClassVar[bool] = False  # draws and records never read it

    name: str = eqx.field(static=True, default="seeds")

    def sample(self, key, team):
        return eqx.tree_at(lambda t: t.seeds, team, seeds_from_key(key)), {}


BY_NAME = {"noise_scale": NoiseScale, "disturbance_amp_scale": DisturbanceAmpScale,
           "disturbance_omega": DisturbanceOmega, "disturbance_phase": DisturbancePhase,
           "param_error": ParameterError, "x0_offset": InitialOffset,
           "link_dropout": LinkDropout, "leader_offset": LeaderOffset,
           "leader_amp_scale": LeaderAmpScale, "link_delays": LinkDelays,
           "plant_input_limit": PlantInputLimit,
           "plant_input_limit_scale": lambda d: PlantInputLimit(d, relative=True),
           "sensor_bias": SensorBias, "sensor_dropout": SensorDropout,
           "formation_offset": FormationOffset}
"""Study-file names of the built-in one-distribution factors (plus graph_density,
graph_in_degree and graph_extra_pin, which together make one RandomGraph)."""
GRAPH_KEYS = ("graph_density", "graph_in_degree", "graph_extra_pin")


def factors_from_spec(random) -> list[AbstractRandomFactor]:
    """A study's ``random`` (a dict name -> distribution / factor, or a list of factors) as a
    list of factors, in definition order (the two graph keys make one RandomGraph)."""
    if isinstance(random, (list, tuple)):
        items = [(getattr(f, "name", None), f) for f in random]
    elif isinstance(random, dict):
        items = list(random.items())
    else:
        raise ValueError(f"random must be a dict of name -> distribution or factor, or a list "
                         f"of factors, got {type(random).__name__}")
    out, graph = [], {}
    for name, value in items:
        if isinstance(value, AbstractRandomFactor):
            if name != value.name:
                raise ValueError(f"random factor under key {name!r} is named {value.name!r}")
            out.append(value)
        elif name in GRAPH_KEYS:
            if not graph:
                out.append(None)  # the RandomGraph's place
            graph[name[len("graph_"):]] = value
        elif name in BY_NAME:
            try:
                out.append(BY_NAME[name](value))
            except ValueError as err:
                raise ValueError(f"random factor {name!r}: {err}") from None
        else:
            raise ValueError(f"unknown random factor {name!r}; valid names: "
                             f"{sorted(BY_NAME) + list(GRAPH_KEYS)}, or a RandomFactor / "
                             f"factor object (mowr_jax.studies.factors)")
    if graph:
        try:
            out[out.index(None)] = RandomGraph(**graph)
        except ValueError as err:
            raise ValueError(f"random graph factors {sorted(graph)}: {err}") from None
    return out


def param_error_size(values) -> GridFactor:
    """Grid factor: the size s of a RelativeError(s) ``param_error`` of its cells (0: none)."""
    for v in (tuple(values) if isinstance(values, (list, tuple)) else (values,)):
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not 0 <= v <= 0.999:
            raise ValueError(f"grid factor 'param_error_size' has invalid value {v!r}; valid: "
                             f"numbers in [0.0, 0.999]")
    return GridFactor("param_error_size", values, random=_param_error_of_size)


def _param_error_of_size(size):
    return {"param_error": ParameterError(RelativeError(size) if size > 0 else Fixed(1.0))}


BUILTIN_GRID = {"param_error_size": param_error_size}
"""Grid factors that are not builder arguments: name -> constructor from the values."""


# -- grid factors of the networked and hardware effects -----------------------------------------

def _grid_values(name: str, values, ok, valid: str, integer: bool = False) -> tuple:
    """The values of a grid factor, each refused (naming the factor, the value and what is
    valid) unless a number (an integer if `integer`) with ok(value)."""
    values = tuple(values) if isinstance(values, (list, tuple)) else (values,)
    for v in values:
        kinds = (int, np.integer) if integer else (int, float, np.integer, np.floating)
        if isinstance(v, bool) or not isinstance(v, kinds) or math.isnan(v) or not ok(v):
            raise ValueError(f"grid factor {name!r} has invalid value {v!r}; valid: {valid}")
    return values


def _model_name(team) -> str:
    return type(team.nominal).__name__


def link_delay(values, max_delay: int | None = None, self_delay: bool = False) -> GridFactor:
    """Grid factor: every link (edges and pins) delivers ``d`` samples late (LinkDelay.uniform;
    ``self_delay``: each follower's own state too, the Olfati-Saber & Murray protocol). The
    static maximum is ``max_delay`` (default the largest value, at least 1) in every cell, so
    the cells of different delays share one compiled simulation. 0 is no delay (bit for bit)."""
    if max_delay is not None and (isinstance(max_delay, bool) or
                                  not isinstance(max_delay, (int, np.integer)) or max_delay < 1):
        raise ValueError(f"grid factor 'link_delay' has invalid max_delay {max_delay!r}; valid: "
                         f"integers >= 1 (samples)")
    values = _grid_values("link_delay", values, lambda v: v >= 0,
                          "integers >= 0 (samples)", integer=True)
    top = max(int(max(values)), 1) if max_delay is None else int(max_delay)
    _grid_values("link_delay", values, lambda v: v <= top,
                 f"integers in [0, max_delay = {top}] (samples)", integer=True)

    def apply(team, d):
        return _set_field(team, "delay", LinkDelay.uniform(team.n_followers, int(d),
                                                           max_delay=top,
                                                           self_delay=self_delay))

    return GridFactor("link_delay", values, apply=apply)


def link_dropout_p(values) -> GridFactor:
    """Grid factor: the probability that a link loses its packet, per link and sample, in
    [0, 1). Every cell has the dropout code (``drops=True``; 0 drops nothing, bit for bit),
    so the cells share one compiled simulation."""
    values = _grid_values("link_dropout_p", values, lambda v: 0 <= v < 1, "numbers in [0, 1)")

    def apply(team, p):
        topo = team.topology
        return eqx.tree_at(lambda t: t.topology, team,
                           Topology(topo.adjacency, topo.pinning, float(p), drops=True))

    return GridFactor("link_dropout_p", values, apply=apply)


def sensor_resolution(values) -> GridFactor:
    """Grid factor: the quantisation step q of every measured element (state units; q = 0:
    not quantised, bit for bit). Sets ``Team.sensor`` (other sensor settings kept)."""
    values = _grid_values("sensor_resolution", values, lambda v: 0 <= v < math.inf,
                          "finite numbers >= 0 (state units; 0 = not quantised)")

    def apply(team, q):
        s = _sensor_of(team)
        return _set_field(team, "sensor", eqx.tree_at(lambda s_: s_.resolution, s,
                                                      jnp.full_like(s.resolution, q)))

    return GridFactor("sensor_resolution", values, apply=apply)


def sensor_bias_size(values) -> GridFactor:
    """Grid factor: the size b of the random ``sensor_bias`` of its cells, U(-b, b) per
    follower, state and channel (0: none, bit for bit). Sets ``Team.sensor`` if absent."""
    values = _grid_values("sensor_bias_size", values, lambda v: 0 <= v < math.inf,
                          "finite numbers >= 0 (state units)")
    return GridFactor("sensor_bias_size", values,
                      apply=lambda team, b: _set_field(team, "sensor", _sensor_of(team)),
                      random=_sensor_bias_of_size)


def _sensor_bias_of_size(size):
    return {"sensor_bias": SensorBias(Uniform(-size, size) if size > 0 else Fixed(0.0))}


def fault_severity(values, follower: int = 0, wheel: int = 0) -> GridFactor:
    """Grid factor: the fraction of its command that wheel ``wheel`` of follower ``follower``
    loses from the fault time on, in [0, 1] (1: a dead wheel; 0: healthy, bit for bit). The
    fault time is the grid factor ``fault_time``'s (0 without it); the random factor
    ``fault_location`` moves the fault to a random follower and wheel per run."""
    owner = "grid factor 'fault_severity'"
    follower, wheel = _opt_index(owner, "follower", follower), _opt_index(owner, "wheel", wheel)
    values = _grid_values("fault_severity", values, lambda v: 0 <= v <= 1,
                          "numbers in [0, 1] (fraction of the command lost; 1 = dead)")

    def apply(team, s):
        _index(owner, "follower", follower, team.n_followers, _model_name(team))
        _index(owner, "wheel", wheel, team.nominal.n_inputs, _model_name(team))
        f = _actuator_of(team, time=0.0)
        eff = jnp.asarray(f.effectiveness).at[follower, wheel].set(1.0 - s)
        return _set_field(team, "actuator", eqx.tree_at(lambda f_: f_.effectiveness, f, eff))

    return GridFactor("fault_severity", values, apply=apply)


def fault_time(values) -> GridFactor:
    """Grid factor: the time [s] from which every follower's wheel faults are active (>= 0;
    inf: never). Without ``fault_severity`` (or another fault) nothing fails: neutral."""
    values = _grid_values("fault_time", values, lambda v: v >= 0, "times >= 0 s (inf = never)")

    def apply(team, t):
        f = _actuator_of(team)
        return _set_field(team, "actuator",
                          eqx.tree_at(lambda f_: f_.time, f, jnp.full_like(f.time, t)))

    return GridFactor("fault_time", values, apply=apply)


def fault_mode(values, follower: int = 0, wheel: int = 0) -> GridFactor:
    """Grid factor: how wheel ``wheel`` of follower ``follower`` fails from the fault time on:
    ``"loss"`` as ``fault_severity`` says (without it: healthy, bit for bit: the stuck-wheel
    code is not compiled in), ``"stuck"`` it keeps the input it delivered at the last sample
    before the fault (0 if the fault is at t = 0), whatever its severity (a stuck wheel ignores
    its effectiveness, docs/semantics.md). The fault time is ``fault_time``'s (0 without it);
    ``fault_location`` moves the fault per run, as for ``fault_severity``."""
    owner = "grid factor 'fault_mode'"
    follower, wheel = _opt_index(owner, "follower", follower), _opt_index(owner, "wheel", wheel)
    values = tuple(values) if isinstance(values, (list, tuple)) else (values,)
    for v in values:
        if v not in ("loss", "stuck"):
            raise ValueError(f"grid factor 'fault_mode' has invalid value {v!r}; valid: 'loss' "
                             f"(fault_severity's loss of effectiveness; 1 = dead) or 'stuck'")

    def apply(team, mode):
        if mode == "loss":
            return team
        _index(owner, "follower", follower, team.n_followers, _model_name(team))
        _index(owner, "wheel", wheel, team.nominal.n_inputs, _model_name(team))
        f = _actuator_of(team, time=0.0)
        stuck = jnp.asarray(f.stuck).at[follower, wheel].set(1.0)
        on = eqx.tree_at(lambda f_: (f_.time, f_.effectiveness, f_.stuck),  # the stuck code on
                         ActuatorFaults(team.n_followers, team.nominal.n_inputs, sticks=True),
                         (f.time, f.effectiveness, stuck))
        return _set_field(team, "actuator", on)

    return GridFactor("fault_mode", values, apply=apply)


def plant_u_max(values) -> GridFactor:
    """Grid factor: the true plant's own input limit of every follower (> 0, input units; inf:
    none, bit for bit), separate from the nominal limit the controller clips to."""
    values = _grid_values("plant_u_max", values, lambda v: v > 0,
                          "numbers > 0 (input units; inf = no limit)")

    def apply(team, u):
        return eqx.tree_at(lambda t: t.plant.u_max, team, jnp.full_like(team.plant.u_max, u))

    return GridFactor("plant_u_max", values, apply=apply)


def plant_u_max_scale(values) -> GridFactor:
    """Grid factor: the true plant's input limit as a multiple (> 0) of the nominal model's
    (finite) limit."""
    values = _grid_values("plant_u_max_scale", values, lambda v: 0 < v < math.inf,
                          "finite numbers > 0")

    def apply(team, s):
        nominal = np.asarray(team.nominal.u_max)
        if not np.all(np.isfinite(nominal)):
            raise ValueError(f"grid factor 'plant_u_max_scale' scales the nominal input limit, "
                             f"but model {_model_name(team)} has none (u_max = inf); use "
                             f"plant_u_max (absolute limits)")
        limit = jnp.broadcast_to(s * jnp.asarray(nominal), jnp.shape(team.plant.u_max))
        return eqx.tree_at(lambda t: t.plant.u_max, team, limit.astype(team.plant.u_max.dtype))

    return GridFactor("plant_u_max_scale", values, apply=apply)


def formation_radius(values, channels=(0, 1)) -> GridFactor:
    """Grid factor: followers in a circle of radius R (state units) about the leader, follower i
    at angle 2 pi i / N in the two ``channels`` at level 0 (X, Y of the Mecanum robot); 0: no
    offsets, bit for bit. Sets ``Team.offset`` (what ``formation_offset`` adds to)."""
    channels = _channels("grid factor 'formation_radius'", channels)
    if channels is None or len(channels) != 2:
        raise ValueError(f"grid factor 'formation_radius': channels must be two channel "
                         f"indices, got {channels!r}")
    values = _grid_values("formation_radius", values, lambda v: 0 <= v < math.inf,
                          "finite numbers >= 0 (state units)")

    def apply(team, radius):
        _check_channels("grid factor 'formation_radius'", channels, team)
        n = team.n_followers
        angle = 2 * np.pi * np.arange(n) / n
        offset = np.array(_offset_of(team))
        offset[:, 0, channels[0]] = radius * np.cos(angle)
        offset[:, 0, channels[1]] = radius * np.sin(angle)
        return _set_field(team, "offset", jnp.asarray(offset))

    return GridFactor("formation_radius", values, apply=apply)


BUILTIN_GRID.update({"link_delay": link_delay, "link_dropout_p": link_dropout_p,
                     "sensor_resolution": sensor_resolution, "sensor_bias_size": sensor_bias_size,
                     "fault_severity": fault_severity, "fault_time": fault_time,
                     "fault_mode": fault_mode,
                     "plant_u_max": plant_u_max, "plant_u_max_scale": plant_u_max_scale,
                     "formation_radius": formation_radius})
