"""Turn a batch of engine Teams into the plain-number arguments of the numpy reference.

Only data is extracted here (leaves -> numpy arrays); no engine function is called, so the
oracle (mowr_jax.reference) stays an independent implementation of docs/semantics.md.
"""

from __future__ import annotations

import numpy as np

from mowr_jax.controllers import PID, SMC1, PaperHOSM, SuperTwisting, Twisting
from mowr_jax.models import IntegratorChain, Mecanum4, Omni3, Omni3Params
from mowr_jax.observers import PaperObserver, SlidingModeObserver, SuperTwistingObserver
from mowr_jax.switching import Saturation, Sign, Tanh

_CONTROLLER_NAMES = {PaperHOSM: "paper_hosm", Twisting: "twisting", SuperTwisting: "super_twisting",
                     SMC1: "smc1", PID: "pid"}
_OBSERVER_NAMES = {PaperObserver: "paper", SlidingModeObserver: "smo",
                   SuperTwistingObserver: "sto"}
_PHYSICAL = ("M", "In", "b", "delta", "Bv", "Bvn", "Bw", "Cv", "Cvn", "Cw", "Ra", "r", "l", "Kt")


def _np(x):
    return np.asarray(x, dtype=np.float64)


def _model_dict(model, cs=None):
    if isinstance(model, Omni3Params):
        return "omni3", {k: _np(getattr(model, k)) for k in _PHYSICAL}
    if isinstance(model, Omni3):
        return "omni3", {"A": _np(model.A), "B": _np(model.B), "K": _np(model.K)}
    if isinstance(model, Mecanum4):
        return "mecanum4", {"a": _np(model.a), "b": _np(model.b), "r": _np(model.r),
                            "variant": model.variant}
    if isinstance(model, IntegratorChain):
        out = {"alpha": _np(model.alpha), "kappa": _np(model.kappa), "g": _np(model.g)}
        if cs is not None:
            out["cs"] = _np(cs)
        return "chain", out
    raise TypeError(type(model))


def _switching(sw):
    if isinstance(sw, Sign):
        return "sign", 0.0
    if isinstance(sw, Saturation):
        return "sat", float(np.asarray(sw.width).reshape(-1)[0])
    if isinstance(sw, Tanh):
        return "tanh", float(np.asarray(sw.width).reshape(-1)[0])
    raise TypeError(type(sw))


def oracle_kwargs(teams, cfg, record: bool = True) -> dict:
    """Keyword arguments of mowr_jax.reference.simulate_numpy for a Team batch and SimConfig."""
    model, plant = _model_dict(teams.plant)
    _, nominal = _model_dict(teams.nominal, cs=teams.surface)
    ctrl = teams.controller
    gains = {k: _np(getattr(ctrl, k)) for k in ("k1", "k2", "kp", "ki", "kd") if hasattr(ctrl, k)}
    obs = teams.observer
    obs_gains = {k: _np(getattr(obs, k)) for k in ("l1", "l2") if hasattr(obs, k)}
    switching, width = _switching(ctrl.switching)
    dist = teams.disturbance
    u_max = _np(teams.nominal.u_max)
    return dict(
        model=model, controller=_CONTROLLER_NAMES[type(ctrl)],
        observer=_OBSERVER_NAMES[type(obs)], feed=cfg.feed, switching=switching,
        switching_width=width, solver=cfg.solver, Ts=cfg.Ts, n_steps=cfg.n_steps,
        substeps=cfg.substeps, plant=plant, nominal=nominal,
        adjacency=_np(teams.topology.adjacency), pinning=_np(teams.topology.pinning),
        x0=_np(teams.x0),
        leader={k: _np(getattr(teams.leader, k)) for k in ("p0", "slope", "amp", "omega", "phase")},
        disturbance={k: _np(getattr(dist, k)) for k in ("bias", "step_amp", "step_time", "amp",
                                                         "omega", "phase", "colored_sigma",
                                                         "colored_omega")},
        noise_sigma=_np(teams.noise_sigma), gains=gains, observer_gains=obs_gains,
        seeds=np.asarray(teams.seeds, dtype=np.uint32),
        u_max=None if np.all(np.isinf(u_max)) else u_max,
        link_dropout=_np(teams.topology.dropout) if teams.topology.drops else None,
        eps_consensus=cfg.eps_consensus, eps_reach=cfg.eps_reach, f_cut=cfg.f_cut, record=record,
    )
