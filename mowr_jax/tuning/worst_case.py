"""Worst-case search: the disturbance and model error that make a controller look worst.

Searched quantities of one team (the box is :class:`Box`): the amplitude ``a`` of its sinusoidal
disturbance (every agent and channel; the per-agent phase pattern of the scenario is kept), its
frequency ``omega`` [rad/s], a common phase shift ``phi`` [rad], and, if the box has one, a
relative error factor on every physical parameter of every follower's true plant. They are
mapped to the unit cube ``u in [0, 1]^d`` (``value = low + u (high - low)``).

* **Projected gradient ascent** (:func:`search`): ``starts`` random points of the cube are
  simulated as one batch; each iteration takes the gradient of the objective (default
  ``final_error_rms``) of every start through the exact sampled-data simulation (reverse mode,
  checkpointed; the sign switching contributes its pathwise derivative 0, the plant, disturbance
  and the smooth parts of the loop the rest), an Adam step per start (step size cosine-decayed
  from ``lr`` to ``lr / 100``), then projects back onto the cube (clip; the phase wraps).
  The value of every iterate is the exact objective of that simulation; the result is the
  worst iterate seen.
* **Random sampling** with the same number of simulated team-runs: uniform points of the cube.

A team-run is one simulated team over the horizon; an ascent iteration of ``starts`` teams counts
as ``starts`` team-runs (its gradient costs ~3x a forward run more: the wall times are reported
too, so both accountings are available).
"""

from __future__ import annotations

import dataclasses
import functools
import math
import time

import numpy as np

from ..studies.builtin_factors import model_parameters
from ..xla_flags import reverse_mode_options
from .problem import checkpoint_block as _block


@dataclasses.dataclass(frozen=True)
class Box:
    """Search bounds: amp (low, high) of the disturbance amplitude, omega (low, high) [rad/s],
    phase (low, high) [rad], param (low, high) relative factor of the plant parameters or None."""

    amp: tuple[float, float]
    omega: tuple[float, float]
    phase: tuple[float, float] = (0.0, 2 * math.pi)
    param: tuple[float, float] | None = None

    def __post_init__(self):
        for name in ("amp", "omega", "phase", "param"):
            v = getattr(self, name)
            if v is None and name == "param":
                continue
            if len(v) != 2 or not all(math.isfinite(x) for x in v) or v[0] > v[1]:
                raise ValueError(f"Box.{name} must be (low, high) with low <= high, got {v!r}")
        if self.amp[0] < 0 or self.omega[0] <= 0:
            raise ValueError(f"Box: amplitudes must be >= 0 and frequencies > 0, got amp "
                             f"{self.amp}, omega {self.omega}")
        if self.param is not None and self.param[0] <= 0:
            raise ValueError(f"Box.param factors must be > 0, got {self.param}")


class _Space:
    """Unit cube <-> team quantities for one base team (unbatched)."""

    def __init__(self, base, box: Box, parameters: tuple | None = None):
        self.base, self.box = base, box
        every = model_parameters(base.plant)
        self.names = () if box.param is None else tuple(p for p in (parameters or every)
                                                         if p in every)
        self.n_followers = base.x0.shape[0]
        self.dim = 3 + len(self.names) * self.n_followers

    def values(self, u):
        """Physical values of cube points u (..., dim): dict of arrays."""
        b = self.box
        out = {"amp": b.amp[0] + u[..., 0] * (b.amp[1] - b.amp[0]),
               "omega": b.omega[0] + u[..., 1] * (b.omega[1] - b.omega[0]),
               "phase": b.phase[0] + u[..., 2] * (b.phase[1] - b.phase[0])}
        if self.names:
            lo, hi = b.param
            out["param"] = lo + u[..., 3:] * (hi - lo)
        return out

    def apply(self, teams, u):
        """A batch (R teams, identical to the base) with the quantities of u (R, dim)."""
        import equinox as eqx
        import jax.numpy as jnp

        v = self.values(u)
        d = teams.disturbance
        shape = d.amp.shape  # (R, N, C, J)
        extra = (None,) * (len(shape) - 1)
        dt = teams.x0.dtype
        amp = jnp.broadcast_to(v["amp"][(slice(None),) + extra], shape).astype(dt)
        omega = jnp.broadcast_to(v["omega"][(slice(None),) + extra], shape).astype(dt)
        phase = (d.phase + v["phase"][(slice(None),) + extra]).astype(dt)
        teams = eqx.tree_at(lambda t: (t.disturbance.amp, t.disturbance.omega,
                                       t.disturbance.phase), teams, (amp, omega, phase))
        if self.names:
            factors = v["param"].reshape(u.shape[0], len(self.names), self.n_followers)
            plant = teams.plant
            for i, name in enumerate(self.names):
                value = getattr(plant, name)  # (R, N, ...)
                f = factors[:, i].reshape(factors.shape[0], self.n_followers,
                                          *([1] * (value.ndim - 2)))
                plant = eqx.tree_at(lambda p, n=name: getattr(p, n), plant,
                                    (value * f).astype(value.dtype))
            teams = eqx.tree_at(lambda t: t.plant, teams, plant)
        return teams

    def describe(self, u) -> dict:
        v = self.values(np.asarray(u, np.float64))
        out = {"amp": float(v["amp"]), "omega": float(v["omega"]),
               "phase": float(v["phase"]) % (2 * math.pi)}
        if self.names:
            f = np.asarray(v["param"]).reshape(len(self.names), self.n_followers)
            out.update({f"{n}_factor_f{i}": float(f[j, i]) for j, n in enumerate(self.names)
                        for i in range(self.n_followers)})
        return out


def search(base, cfg, box: Box, *, budget: int, starts: int = 16, seed: int = 0,
           lr: float = 0.05, metric: str = "final_error_rms",
           parameters: tuple | None = None) -> dict:
    """Projected gradient ascent vs random sampling with the same team-run budget.

    base: one Team (unbatched). cfg: SimConfig. Returns a dict with 'gradient' and 'random'
    (each: value, params, u, runs, seconds) and 'history' (per-iteration best values)."""
    import jax
    import jax.numpy as jnp
    import optax

    from ..engine import broadcast_team, simulate_chunk
    from ..metrics import METRIC_NAMES
    from ..random_streams import root_key

    if metric not in METRIC_NAMES or metric in ("converged",):
        raise ValueError(f"metric must be one of {[m for m in METRIC_NAMES if m != 'converged']}"
                         f", got {metric!r}")
    for name, v in (("budget", budget), ("starts", starts)):
        if isinstance(v, bool) or not isinstance(v, int) or v < 1:
            raise ValueError(f"{name} must be a whole number >= 1, got {v!r}")
    if isinstance(lr, bool) or not isinstance(lr, (int, float)) or not math.isfinite(lr) \
            or lr <= 0:
        raise ValueError(f"lr must be a finite number > 0, got {lr!r}")
    if budget < 2 * starts:
        raise ValueError(f"budget ({budget}) must be at least 2 x starts ({starts}): one "
                         f"evaluation of the starts plus at least one ascent step")
    space = _Space(base, box, parameters)
    iterations = budget // starts
    key = root_key(seed)
    k_start, k_random = jax.random.split(key)
    teams = broadcast_team(base, starts)
    grad_cfg = cfg.replace(checkpoint_every=_block(cfg.n_steps), chunk_size=max(starts, 64))

    from ..engine.simulate import in_swarm_layout, layout_for

    layout = layout_for(teams, cfg)  # the swarm layout's graph: the base team's, shared

    def values(u, c):
        return simulate_chunk(space.apply(teams, u), c, layout=layout)[0][metric]

    @functools.partial(jax.jit, compiler_options=reverse_mode_options(
        in_swarm_layout(teams, grad_cfg)))
    def value_and_grad(u):
        vals, vjp = jax.vjp(lambda x: values(x, grad_cfg), u)
        return vals, vjp(jnp.ones_like(vals))[0]

    u = jax.random.uniform(k_start, (starts, space.dim), jnp.float32)
    # Adam with a cosine-decayed step (lr -> lr / 100): big moves first, then precision
    opt = optax.adam(optax.cosine_decay_schedule(lr, max(iterations - 1, 1), alpha=0.01))
    state = opt.init(u)
    best_v = np.full(starts, -np.inf)
    best_u = np.asarray(u)
    history = []
    t0 = time.perf_counter()
    for i in range(iterations):
        vals, grad = value_and_grad(u)
        vals, grad = np.asarray(vals, np.float64), np.asarray(grad)
        vals = np.where(np.isfinite(vals), vals, np.inf)  # a diverging run is the worst case
        better = vals > best_v
        best_v = np.where(better, vals, best_v)
        best_u = np.where(better[:, None], np.asarray(u), best_u)
        history.append({"iteration": i, "runs": (i + 1) * starts, "best": float(best_v.max()),
                        "mean": float(np.mean(vals[np.isfinite(vals)])) if np.isfinite(
                            vals).any() else np.nan})
        if i == iterations - 1:
            break
        grad = jnp.where(jnp.isfinite(grad), grad, 0.0)
        updates, state = opt.update(-grad, state, u)  # ascent
        u = optax.apply_updates(u, updates)
        u = jnp.concatenate([jnp.clip(u[:, :2], 0, 1), jnp.mod(u[:, 2:3], 1.0),
                             jnp.clip(u[:, 3:], 0, 1)], axis=1)
    grad_s = time.perf_counter() - t0
    j = int(np.argmax(best_v))
    gradient = {"value": float(best_v[j]), "u": best_u[j], "params": space.describe(best_u[j]),
                "runs": iterations * starts, "seconds": grad_s}

    # random sampling, same number of team-runs, forward simulations only
    n_random = iterations * starts
    fwd_cfg = cfg.replace(chunk_size=max(starts, 64))
    fwd = jax.jit(lambda x: values(x, fwd_cfg))
    t0 = time.perf_counter()
    best_r, best_ru = -np.inf, None
    for c in range(iterations):
        ur = jax.random.uniform(jax.random.fold_in(k_random, c), (starts, space.dim),
                                jnp.float32)
        vals = np.asarray(fwd(ur), np.float64)
        vals = np.where(np.isfinite(vals), vals, np.inf)
        if vals.max() > best_r:
            best_r, best_ru = float(vals.max()), np.asarray(ur)[int(np.argmax(vals))]
    random_s = time.perf_counter() - t0
    rand = {"value": best_r, "u": best_ru, "params": space.describe(best_ru), "runs": n_random,
            "seconds": random_s}
    import pandas as pd

    return {"gradient": gradient, "random": rand, "history": pd.DataFrame(history),
            "metric": metric, "space": space}


def study_problem(study, controller: str, *, where: dict | None = None, example=None,
                  scenario=None, horizon=5.0, gains: dict | None = None):
    """(base team, cfg, box, cell, parameters) of a study cell, for any team builder: the
    amplitude bound is the cell's largest sinusoid amplitude times the upper end of the cell's
    ``disturbance_amp_scale`` (1 if absent), the frequency box the support of
    ``disturbance_omega`` (else 0.2x to 5x the cell's frequency), the parameter box the support
    of the ``param_error`` factor (none if absent), over its parameters."""
    import equinox as eqx
    import jax.numpy as jnp

    from ..engine.simulate import cast_floats
    from ..studies.builder import parameters as builder_parameters
    from .cell import cell_problem, select_cell

    filters = {**(where or {}), **{k: v for k, v in (("example", example),
                                                    ("scenario", scenario)) if v is not None}}
    cell = select_cell(study, controller, filters)
    names, _ = builder_parameters(study.builder)
    if gains and (names is None or "gains" in names):  # the builder applies them
        cell["gains"] = dict(gains)
        gains = None
    cp = cell_problem(study, cell, horizon=horizon)
    team = cp.team
    for name, value in (gains or {}).items():  # builders without a gains argument
        if not hasattr(team.controller, name):
            raise ValueError(f"--gains: controller {controller!r} has no gain {name!r}")
        team = eqx.tree_at(lambda t, n=name: getattr(t.controller, n), team,
                           jnp.asarray(float(value)))
    amp = float(np.max(np.abs(np.asarray(team.disturbance.amp)), initial=0.0))
    if amp <= 0:
        raise ValueError(f"the study cell ({cp.describe()}) has no sinusoidal disturbance to "
                         f"search over; pick a cell with one (e.g. scenario noise_disturbance)")
    base = cast_floats(team, jnp.float32)
    rnd = study.cell_random(cell)
    scale = rnd.get("disturbance_amp_scale")
    amp_hi = amp * (scale.distribution.support()[1] if scale is not None else 1.0)
    cell_omega = float(np.mean(np.asarray(team.disturbance.omega)))
    omega = rnd["disturbance_omega"].distribution.support() if "disturbance_omega" in rnd else \
        (0.2 * cell_omega, 5.0 * cell_omega)
    perr = rnd.get("param_error")
    param = perr.distribution.support() if perr is not None else None
    box = Box(amp=(0.0, float(amp_hi)), omega=tuple(float(w) for w in omega),
              param=None if param is None else tuple(float(p) for p in param))
    return base, cp.config, box, cell, getattr(perr, "parameters", None)
