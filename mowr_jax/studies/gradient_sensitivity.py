"""Local sensitivity at the nominal point: d(metric)/d(factor) by forward-mode ``jax.jvp``
through the simulation of one study cell, the complement of the global indices of
:mod:`.sensitivity`.

The nominal point is the cell's base team with every random factor at its neutral value
(scales 1, relative errors 0, the cell's own disturbance frequency); only the measurement-noise
and disturbance realisations (the run seeds) vary, over ``teams`` runs with the keys of runs
0..teams-1 of the study's seed, and the derivative is that of the mean metric over them.

Supported factors (:data:`DIRECTIONS`: a continuous scalar applied the way the study factor
applies its draw): ``noise_scale``, ``disturbance_amp_scale``, ``leader_amp_scale`` and a
``GainScale`` (d/ds at s = 1), ``disturbance_omega`` (d/d omega [per rad/s] at the cell's
omega), and a ``ParameterError`` (d/de of every parameter p -> p (1 + e) of every follower at
e = 0, and ``<name>[<parameter>]`` for each of its parameters alone). Refused, with the reason:
discrete or random-structure factors (graphs, dropout, delays, faults, fault locations), and
vector draws whose recorded column is an RMS or a maximum of many draws (initial and leader
offsets, phases, sensor bias, formation offsets: no derivative of a metric by an RMS at 0).

Supported metrics (:data:`METRICS`): the differentiable ones of :mod:`mowr_jax.metrics`
(``final_error_rms``, ``iae``, ``itae``, ``control_energy``, ``peak_control``,
``chatter_tv_rate``, ``chatter_hf_fraction``, ``observer_error_rms``) and ``nonconv_smooth``,
the tuning's smooth surrogate of failure (:func:`mowr_jax.tuning.objective.smooth_penalty`).
The times, ``converged`` and the switch rate are piecewise constant in every factor (derivative
0 wherever it exists) and are refused.

Switching: the sign function of the controller and observer has derivative 0, so with
``switching="sign"`` the derivative is the pathwise one of the exact sampled-data simulation
(not a derivative of its chattering, discontinuous dependence on a factor); the default,
``"tanh"``, replaces it by ``tanh(s / width)`` as gain tuning does, and the derivative is that
of this smoothed loop, which central finite differences reproduce.
"""

from __future__ import annotations

import math

import numpy as np
import pandas as pd

METRICS = ("final_error_rms", "iae", "itae", "control_energy", "peak_control",
           "chatter_tv_rate", "chatter_hf_fraction", "observer_error_rms", "nonconv_smooth")
SCALES = {"NoiseScale": "noise_scale", "DisturbanceAmpScale": "disturbance_amp_scale",
          "LeaderAmpScale": "leader_amp_scale"}
REFUSED = {"InitialOffset": "a vector of offsets per follower and state, recorded as an RMS",
           "LeaderOffset": "a vector of offsets per channel, recorded as an RMS",
           "DisturbancePhase": "a phase per follower, channel and sinusoid, not recorded",
           "RandomGraph": "a random graph (discrete)", "LinkDropout": "random packet losses",
           "LinkDelays": "integer delays (discrete)", "WheelFault": "a discrete fault event",
           "FaultLocation": "a discrete follower and wheel", "SensorBias": "a bias vector, "
           "recorded as an RMS", "SensorDropout": "random sensor losses",
           "FormationOffset": "an offset vector, recorded as an RMS",
           "PlantInputLimit": "per-follower limits, recorded as their minimum"}


def directions(random: dict, team) -> dict:
    """name -> (nominal value, apply(team, value) -> team) of the supported directions of a
    cell's random factors (:data:`DIRECTIONS` in the module docstring); refused ones skipped."""
    import equinox as eqx

    from .builtin_factors import model_parameters

    out = {}
    for name, factor in random.items():
        kind = type(factor).__name__
        if kind in SCALES:
            out[name] = (1.0, factor._apply)
        elif kind == "GainScale":
            def gain(t, s, gains=factor.gains):
                ctrl = t.controller
                for g in gains:
                    ctrl = eqx.tree_at(lambda c, g=g: getattr(c, g), ctrl, getattr(ctrl, g) * s)
                return eqx.tree_at(lambda t: t.controller, t, ctrl)
            out[name] = (1.0, gain)
        elif kind == "DisturbanceOmega":
            omega = float(np.mean(np.asarray(team.disturbance.omega)))
            out[name] = (omega, lambda t, w: eqx.tree_at(
                lambda t: t.disturbance.omega, t, t.disturbance.omega * 0 + w))
        elif kind == "ParameterError":
            names = [p for p in model_parameters(team.plant)
                     if factor.parameters is None or p in factor.parameters]
            out[name] = (0.0, _relative(names))
            for p in names:
                out[f"{name}[{p}]"] = (0.0, _relative([p]))
    return out


def _relative(names):
    import equinox as eqx

    def apply(team, e):
        plant = team.plant
        for p in names:
            plant = eqx.tree_at(lambda m, p=p: getattr(m, p), plant, getattr(plant, p) * (1 + e))
        return eqx.tree_at(lambda t: t.plant, team, plant)
    return apply


def refused(random: dict) -> dict[str, str]:
    """name -> why, for the cell's random factors that have no direction."""
    supported = {*SCALES, "GainScale", "DisturbanceOmega", "ParameterError"}
    return {n: REFUSED.get(type(f).__name__, "not a continuous scalar applied to the team")
            for n, f in random.items() if type(f).__name__ not in supported}


def check_metrics(metrics) -> tuple[str, ...]:
    metrics = tuple(METRICS if metrics is None else metrics)
    bad = [m for m in metrics if m not in METRICS]
    if bad:
        raise ValueError(f"no gradient for metric {bad[0]!r}: the times, converged, the switch "
                         f"rate and failure are piecewise constant in every factor; "
                         f"differentiable: {', '.join(METRICS)}")
    return metrics


class CellGradient:
    """The mean metrics of one cell's nominal batch as a jitted function of the vector of
    direction values, with their forward-mode derivatives (one compile per cell: every
    direction is applied in turn, each identity at its nominal value)."""

    def __init__(self, study, cell, *, teams=8, horizon=1.0, switching="tanh", width=0.01,
                 dtype="float64", only=None):
        import equinox as eqx
        import jax
        import jax.numpy as jnp

        from ..engine import simulate_chunk
        from ..engine.simulate import cast_floats
        from ..random_streams import root_key
        from ..switching import Tanh
        from ..tuning.cell import cell_problem
        from ..tuning.objective import smooth_penalty
        from .sampling import perturb_batch

        if switching not in ("tanh", "sign"):
            raise ValueError(f"switching must be 'tanh' or 'sign', got {switching!r}")
        if isinstance(width, bool) or not isinstance(width, (int, float)) or \
                not math.isfinite(width) or width <= 0:
            raise ValueError(f"width must be a finite number > 0, got {width!r}")
        cp = cell_problem(study, cell, horizon=horizon, chunk_size=max(64, teams), dtype=dtype)
        team = cp.team
        if switching == "tanh":
            for part in ("controller", "observer"):
                if hasattr(getattr(team, part), "switching"):
                    team = eqx.tree_at(lambda t, p=part: getattr(t, p).switching, team,
                                       Tanh(jnp.asarray(width)))
        team = cast_floats(team, jnp.dtype(dtype))
        random = study.cell_random(cell)
        found = directions(random, team)
        if only is not None:
            missing = [n for n in only if n not in found]
            if missing:
                raise ValueError(f"no direction {missing[0]!r} in this cell; supported: "
                                 f"{', '.join(found) or 'none'}")
            found = {n: found[n] for n in only}
        self.directions, self.refused, self.columns = found, refused(random), cp.columns
        self.names = tuple(found)
        self.nominal = np.array([v for v, _ in found.values()], jnp.dtype(dtype))
        applies = [a for _, a in found.values()]
        keys = jax.vmap(lambda i: jax.random.fold_in(root_key(study.seed), i))(jnp.arange(teams))
        batch, _ = perturb_batch(team, keys, (study.cell_factors(cell)[0],))  # seeds only
        eps = study.eps_consensus
        from ..engine.simulate import layout_for

        layout = layout_for(batch, cp.config)  # the directions do not change the graph

        def mean_metrics(v):
            def one(t):
                for i, apply in enumerate(applies):
                    t = apply(t, v[i])
                return t
            m, _, _ = simulate_chunk(jax.vmap(one)(batch), cp.config, layout=layout)
            m = dict(m, nonconv_smooth=smooth_penalty(m["final_error_rms"], eps))
            return {k: jnp.mean(m[k]) for k in METRICS}

        basis = jnp.eye(len(applies), dtype=jnp.dtype(dtype))
        self._jvp = jax.jit(lambda v: jax.vmap(lambda e: jax.jvp(mean_metrics, (v,), (e,)),
                                               out_axes=(None, 0))(basis))

    def at(self, v):
        """(metrics {name: float}, derivatives {name: (D,) array}) at direction values v."""
        values, tangents = self._jvp(np.asarray(v, self.nominal.dtype))
        return ({k: float(x) for k, x in values.items()},
                {k: np.asarray(x, float) for k, x in tangents.items()})

    def derivative(self):
        """(metrics, {metric: (D,) derivatives}) at the nominal point."""
        return self.at(self.nominal) if self.names else ({}, {})

    def finite_difference(self, h: float) -> dict:
        """{metric: (D,) central differences (f(v0 + h e_i) - f(v0 - h e_i)) / 2h}."""
        out = {m: np.zeros(len(self.names)) for m in METRICS}
        for i in range(len(self.names)):
            step = np.zeros(len(self.names))
            step[i] = h
            up, down = self.at(self.nominal + step)[0], self.at(self.nominal - step)[0]
            for m in METRICS:
                out[m][i] = (up[m] - down[m]) / (2 * h)
        return out


def gradient_table(study, cells=None, *, metrics=None, teams=8, horizon=1.0, switching="tanh",
                   width=0.01) -> pd.DataFrame:
    """One row per cell, direction and metric: nominal value of the direction, the metric's
    mean at the nominal point, d metric / d factor and its relative form (derivative / metric).
    `cells`: study cells (default all). Refused factors in ``attrs["refused"]``."""
    metrics = check_metrics(metrics)
    rows, why = [], {}
    for cell in (study.cells() if cells is None else cells):
        g = CellGradient(study, cell, teams=teams, horizon=horizon, switching=switching,
                         width=width)
        why.update(g.refused)
        values, tangents = g.derivative()
        for i, name in enumerate(g.names):
            for m in metrics:
                d = float(tangents[m][i])
                rows.append({**g.columns, "direction": name, "nominal": float(g.nominal[i]),
                             "metric": m, "metric_value": values[m], "derivative": d,
                             "relative": d / values[m] if values[m] else np.nan})
    out = pd.DataFrame(rows)
    out.attrs.update({"refused": why, "teams": teams, "horizon": horizon,
                      "switching": switching, "width": width})
    return out
