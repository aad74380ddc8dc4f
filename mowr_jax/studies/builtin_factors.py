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
``graph_extra_pin``        probability that a follower is pinned besides the tree's root
``link_dropout``           probability that a link loses its packet, per link and sample
``leader_offset``          added to the leader's reference p0, per channel (state units)
``leader_amp_scale``       multiplies the amplitude of the leader's sinusoidal reference
``gain_scale``             ``GainScale(dist, gains=("k1",))`` multiplies controller gains
=========================  ==================================================================
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp

from ..graph import Topology
from ..random_streams import seeds_from_key
from ..randomize.distributions import AbstractDistribution, Fixed, RelativeError
from ..randomize.graphs import random_topology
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

    def _apply(self, team, p):
        topo = team.topology
        return eqx.tree_at(lambda t: t.topology, team,
                           Topology(topo.adjacency, topo.pinning, p, drops=True))


class RandomGraph(AbstractRandomFactor):
    """A random follower graph with a spanning tree rooted at the leader (randomize.graphs):
    `density` the probability of each extra edge, `extra_pin` of each extra pin (each a
    distribution drawn per run, or None for 0). Recorded: ``graph_density``."""

    density: AbstractDistribution | None = eqx.field(static=True)
    extra_pin: AbstractDistribution | None = eqx.field(static=True)
    name: str = eqx.field(static=True, default="graph")

    def __init__(self, density=None, extra_pin=None):
        self.name = "graph"
        self.density = None if density is None else _probability(
            "graph_density", as_distribution("graph_density", density), top_open=False)
        self.extra_pin = None if extra_pin is None else _probability(
            "graph_extra_pin", as_distribution("graph_extra_pin", extra_pin), top_open=False)

    def sample(self, key, team):
        density = self.density.sample(jax.random.fold_in(key, 1)) if self.density else 0.0
        extra = self.extra_pin.sample(jax.random.fold_in(key, 2)) if self.extra_pin else 0.0
        adjacency, pinning = random_topology(jax.random.fold_in(key, 0), team.n_followers,
                                             density, extra)
        dtype = team.x0.dtype
        topo = eqx.tree_at(lambda g: (g.adjacency, g.pinning), team.topology,
                           (adjacency.astype(dtype), pinning.astype(dtype)))
        return (eqx.tree_at(lambda t: t.topology, team, topo),
                {"graph_density": jnp.asarray(density, dtype)})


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


class Seeds(AbstractRandomFactor):
    """The counter-based noise streams' seeds (always drawn, first)."""

    name: str = eqx.field(static=True, default="seeds")

    def sample(self, key, team):
        return eqx.tree_at(lambda t: t.seeds, team, seeds_from_key(key)), {}


BY_NAME = {"noise_scale": NoiseScale, "disturbance_amp_scale": DisturbanceAmpScale,
           "disturbance_omega": DisturbanceOmega, "disturbance_phase": DisturbancePhase,
           "param_error": ParameterError, "x0_offset": InitialOffset,
           "link_dropout": LinkDropout, "leader_offset": LeaderOffset,
           "leader_amp_scale": LeaderAmpScale}
"""Study-file names of the built-in one-distribution factors (plus graph_density and
graph_extra_pin, which together make one RandomGraph)."""
GRAPH_KEYS = ("graph_density", "graph_extra_pin")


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
