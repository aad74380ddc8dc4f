"""Gradient-based tuning of a controller's gains over the scenario distribution of a study.

``tune(study, settings, out_dir)``:

1. Picks the study's grid cell for the controller (``where`` / ``example`` / ``scenario``
   select among several; any team builder) and builds its base team with the initial gains.
2. Each iteration i draws a fresh training batch of ``teams`` randomised teams from the
   study's random factors (run keys ``fold_in(fold_in(PRNGKey(seed), 1), i)`` then the team
   index: a fixed key schedule, so a tuning run is reproducible), smooths the switching
   functions to ``tanh(s / eps_i)`` (eps annealed geometrically, objective.anneal), and takes an
   optax Adam step on the unconstrained gain parameters (gains.GainSpace) along the gradient of
   the smooth objective (objective.py) through the whole sampled-data simulation.
3. Gradient mode: ``reverse`` (``jax.value_and_grad`` with the time loop checkpointed in blocks
   of ~sqrt K samples: memory O(sqrt K)), ``forward`` (one ``jax.jvp`` per parameter, vmapped:
   memory O(1) in K, cost ~ parameters x forward) or ``auto``: both are compiled and timed on the
   first batch and the faster is used; the log records both timings and the choice.
4. Validation: the initial and the tuned gains are simulated with the exact (sign) switching on a
   held-out batch (keys from ``fold_in(PRNGKey(seed), 2)``, ``validate_teams`` teams, the same
   teams for both), and every metric is reported before/after with 95 % confidence intervals;
   the run counts as an improvement only if the paired difference of the exact objective has a
   95 % interval below 0.

Outputs in ``out_dir``: ``log.parquet`` (one row per iteration: loss and terms, gains, whether
they meet the controller's known sufficient conditions, eps, gradient norm, mode, seconds),
``convergence.png``,
``validation.md`` / ``validation.csv``, ``tuned_gains.json`` (usable by ``mowr-jax run --gains``
and ``mowr-jax reproduce --gains``).
"""

from __future__ import annotations

import time

import numpy as np

from .objective import TERMS, anneal
from .outputs import load_gains as load_gains
from .outputs import write_outputs
from .problem import Problem
from .settings import TuneResult, TuneSettings
from .validation import validate

_Problem = Problem  # the name earlier versions used


def _timed(fn, *args, **kwargs):
    import jax

    t0 = time.perf_counter()
    out = jax.block_until_ready(fn(*args, **kwargs))
    return out, time.perf_counter() - t0


def tune(study, settings: TuneSettings, out_dir: str, *, quiet: bool = False) -> TuneResult:
    """Tune, validate and write the outputs (module docstring). Returns a TuneResult. The
    directories it creates for `out_dir` are removed again if it fails (bad cell, bad gains,
    Ctrl-C) before writing anything into them."""
    from ..studies.outdir import check_output_dir, remove_created

    if not isinstance(settings, TuneSettings):
        raise ValueError(f"settings must be a mowr_jax.tuning.TuneSettings, got "
                         f"{type(settings).__name__}")
    created = check_output_dir(out_dir)
    try:
        return _tune(study, settings, out_dir, quiet)
    except BaseException:  # a run that fails leaves no directory it created (nor empty ones)
        remove_created(created)
        raise


def _tune(study, settings: TuneSettings, out_dir: str, quiet: bool) -> TuneResult:
    import sys

    import jax
    import jax.numpy as jnp
    import optax
    import pandas as pd

    s = settings
    prob = Problem(study, s)
    say = (lambda msg: None) if quiet else (lambda msg: print(msg, file=sys.stderr, flush=True))
    theta = jnp.asarray(prob.space.to_theta(prob.initial, prob.initial_observer), prob.dtype)
    eps = anneal(s.eps0, s.eps_end, s.steps)

    # normalisers: the raw terms at the initial gains on the first training batch
    first = prob.batch(prob.train_root, 0, s.teams)
    layout = prob.layout(first)  # swarm layout only: grown when a batch needs more room
    unit = {k: 1.0 for k in ("itae", "chatter_tv_rate", "control_energy")}
    raw_terms = jax.jit(lambda th, e, t: prob.make_loss(prob.cfg, unit, layout)(th, e, t)[1])
    raw = {k: float(v) for k, v in raw_terms(theta, prob.dtype.type(eps[0]), first).items()}
    norms = {k: (v if np.isfinite(v) and v > 0 else 1.0) for k, v in raw.items()}
    fns = prob.gradient_fns(norms)

    timings = {}
    modes = ["forward", "reverse"] if s.grad_mode == "auto" else [s.grad_mode]
    for mode in modes:
        t0 = time.perf_counter()
        jax.block_until_ready(fns[mode](theta, prob.dtype.type(eps[0]), first,
                                        layout=layout))  # compile + run
        compile_s = time.perf_counter() - t0
        _, run_s = _timed(fns[mode], theta, prob.dtype.type(eps[0]), first, layout=layout)
        timings[mode] = {"compile_s": compile_s, "gradient_s": run_s}
        say(f"tune: {mode}-mode gradient: compile {compile_s:.1f} s, {run_s:.2f} s per gradient")
    mode = min(modes, key=lambda m: timings[m]["gradient_s"])
    grad_fn = fns[mode]
    say(f"tune: using {mode} mode")

    opt = optax.adam(s.lr)
    opt_state = opt.init(theta)
    rows = []
    t_start = time.perf_counter()
    for i in range(s.steps):
        teams = first if i == 0 else prob.batch(prob.train_root, i, s.teams)
        layout = prob.layout(teams, layout)
        (value, terms, grad), secs = _timed(grad_fn, theta, prob.dtype.type(eps[i]), teams,
                                            layout=layout)
        gains = {k: float(v) for k, v in prob.space.from_theta(theta).items()}
        conds = prob.conditions(gains)
        ok = bool(np.all(np.isfinite(np.asarray(grad))) and np.isfinite(float(value)))
        row = {"iteration": i, "loss": float(value),
               **{f"term_{k}": float(terms[k]) for k in TERMS},
               **{f"gain_{k}": v for k, v in gains.items()},
               "conditions_met": bool(conds) and all(conds.values()),
               "eps": float(eps[i]), "grad_norm": float(jnp.linalg.norm(grad)),
               "grad_mode": mode, "seconds": secs, "skipped": not ok}
        rows.append(row)
        if ok:  # a batch with a non-finite run gives no usable gradient: skip the update
            updates, opt_state = opt.update(grad, opt_state, theta)
            theta = optax.apply_updates(theta, updates)
        if not quiet and (i % max(1, s.steps // 10) == 0 or i == s.steps - 1):
            say(f"tune: iteration {i + 1}/{s.steps}: loss {float(value):.4g}, "
                + ", ".join(f"{k} {v:.4g}" for k, v in gains.items()) + f", eps {eps[i]:.3g}"
                + ("" if ok else " (non-finite gradient: step skipped)"))
    tune_s = time.perf_counter() - t_start
    tuned = {k: float(v) for k, v in prob.space.from_theta(theta).items()}
    log = pd.DataFrame(rows)
    log["grad_mode"] = log["grad_mode"].astype("category")

    say(f"tune: validating on {s.validate_teams} held-out teams with the exact switching")
    validation, improved = validate(prob, prob.initial_all(), tuned)
    paths = write_outputs(out_dir, prob, log, validation, tuned, improved,
                           {"timings": timings, "grad_mode": mode, "tune_seconds": tune_s,
                            "norms": norms})
    return TuneResult(initial=prob.initial_all(), tuned=tuned, improved=improved,
                      grad_mode=mode, log=log, validation=validation, paths=paths)
