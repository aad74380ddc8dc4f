"""Turn a batch of engine Teams into the plain-number arguments of the numpy reference.

Only data is extracted here (leaves -> numpy arrays, names from the classes' ``name`` and
``gain_names`` class variables); no engine function is called, so the oracle stays an
independent implementation of docs/semantics.md. This is the one module of
``mowr_jax.reference`` that imports mowr_jax (its model classes); the package's ``__init__``
does not import it, so the oracle itself still needs numpy and scipy only.
"""

from __future__ import annotations

import numpy as np

from mowr_jax.models import IntegratorChain, Mecanum4, Omni3, Omni3Params

_ORACLE_MODEL = {Omni3Params: "omni3", Omni3: "omni3", Mecanum4: "mecanum4",
                 IntegratorChain: "chain"}
"""Engine model class -> the oracle's model family (its own vocabulary: both omni forms are
"omni3", told apart by their parameter names)."""


def _np(x):
    return np.asarray(x, dtype=np.float64)


def _model_dict(model, cs=None):
    kind = _ORACLE_MODEL.get(type(model))
    if kind is None:
        raise TypeError(f"the numpy oracle has no model for {type(model).__name__}; it "
                        f"implements {sorted({c.__name__ for c in _ORACLE_MODEL})}")
    fields = (*type(model).parameters, *getattr(type(model), "geometry", ()))
    out = {k: _np(getattr(model, k)) for k in fields}
    if isinstance(model, Mecanum4):
        out["variant"] = model.variant
    if isinstance(model, IntegratorChain) and cs is not None:
        out["cs"] = _np(cs)
    return kind, out


def _switching(part):
    """(name, width) of the controller's switching function; a protocol without one is fed
    'sign' (unused)."""
    sw = getattr(part, "switching", None)
    if sw is None:
        return "sign", 0.0
    width = getattr(sw, "width", None)
    return sw.name, 0.0 if width is None else float(np.asarray(width).reshape(-1)[0])


def _networked(teams) -> dict:
    """The optional networked and hardware effects of a batch (docs/semantics.md, "Networked
    and hardware effects"): each None (off) where its Team field is None."""
    out = {}
    if teams.offset is not None:
        out["offset"] = _np(teams.offset)
    if teams.delay is not None:
        out["link_delay"] = np.asarray(teams.delay.samples, dtype=np.int64)
        out["max_delay"] = int(teams.delay.max_delay)
    if teams.sensor is not None:
        out["sensor_bias"] = _np(teams.sensor.bias)
        out["sensor_resolution"] = _np(teams.sensor.resolution)
        out["sensor_dropout"] = _np(teams.sensor.dropout)
    plant_u_max = _np(teams.plant.u_max)
    if not np.all(np.isinf(plant_u_max) & (plant_u_max > 0)):
        out["plant_u_max"] = plant_u_max
    if teams.actuator is not None:
        out["fault_time"] = _np(teams.actuator.time)
        out["fault_effectiveness"] = _np(teams.actuator.effectiveness)
        out["fault_stuck"] = _np(teams.actuator.stuck)
    return out


def oracle_kwargs(teams, cfg, record: bool = True) -> dict:
    """Keyword arguments of mowr_jax.reference.simulate_numpy for a Team batch and SimConfig."""
    model, plant = _model_dict(teams.plant)
    _, nominal = _model_dict(teams.nominal, cs=teams.surface)
    ctrl, obs = teams.controller, teams.observer
    switching, width = _switching(ctrl)
    dist = teams.disturbance
    u_max = _np(teams.nominal.u_max)
    return dict(
        model=model, controller=type(ctrl).name, observer=type(obs).name, feed=cfg.feed,
        switching=switching, switching_width=width, solver=cfg.solver, Ts=cfg.Ts,
        n_steps=cfg.n_steps, substeps=cfg.substeps, plant=plant, nominal=nominal,
        adjacency=_np(teams.topology.adjacency), pinning=_np(teams.topology.pinning),
        x0=_np(teams.x0),
        leader={k: _np(getattr(teams.leader, k)) for k in ("p0", "slope", "amp", "omega", "phase")},
        disturbance={k: _np(getattr(dist, k)) for k in ("bias", "step_amp", "step_time", "amp",
                                                         "omega", "phase", "colored_sigma",
                                                         "colored_omega")},
        noise_sigma=_np(teams.noise_sigma),
        gains={k: _np(getattr(ctrl, k)) for k in type(ctrl).gain_names},
        observer_gains={k: _np(getattr(obs, k)) for k in type(obs).gain_names},
        seeds=np.asarray(teams.seeds, dtype=np.uint32),
        u_max=None if np.all(np.isinf(u_max)) else u_max,
        link_dropout=_np(teams.topology.dropout) if teams.topology.drops else None,
        eps_consensus=cfg.eps_consensus, eps_reach=cfg.eps_reach, f_cut=cfg.f_cut, record=record,
        divergence_factor=cfg.divergence_factor, divergence_bound=cfg.divergence_bound,
        **_networked(teams),
    )
