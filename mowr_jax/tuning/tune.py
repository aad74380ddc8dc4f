"""Gradient-based tuning of a controller's gains over the scenario distribution of a study.

``tune(study, settings, out_dir)``:

1. Picks the study's grid cell for the controller (``example`` / ``scenario`` select among
   several) and builds its base team with the initial gains.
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

import dataclasses
import json
import math
import os
import time

import numpy as np

from .gains import GainSpace, initial_gains
from .objective import TERMS, Weights, anneal, combine, exact_per_team, smooth_terms

GRAD_MODES = ("auto", "forward", "reverse")


@dataclasses.dataclass(frozen=True)
class TuneSettings:
    """Options of a tuning run (validated on construction).

    controller: the controller whose gains are tuned. steps: optimiser iterations. teams:
    training teams per iteration. seed: root of the key schedule. horizon: simulated seconds
    per run [s] (training and validation). lr: Adam learning rate on the log-gains.
    eps0, eps_end: tanh width at the first / last iteration (units of the switched signal).
    weights: objective weights. validate_teams: held-out teams (>= 1; 4096 for a report).
    grad_mode: auto | forward | reverse. tune_observer: also tune the observer gains.
    gain_scale: initial gains = the example's defaults times this. example, scenario: select
    the study cell when the study has several for the controller. dtype: float32 (default)
    or float64 (needs jax_enable_x64; for finite-difference checks).
    """

    controller: str = "super_twisting"
    steps: int = 100
    teams: int = 256
    seed: int = 0
    horizon: float = 5.0
    lr: float = 0.05
    eps0: float = 0.05
    eps_end: float = 0.002
    weights: Weights = Weights()
    validate_teams: int = 4096
    grad_mode: str = "auto"
    tune_observer: bool = False
    gain_scale: float = 1.0
    example: int | None = None
    scenario: str | None = None
    dtype: str = "float32"

    def __post_init__(self):
        from ..paper.examples import CONTROLLER_NAMES

        if self.controller not in CONTROLLER_NAMES:
            raise ValueError(f"unknown controller {self.controller!r}; valid: "
                             f"{list(CONTROLLER_NAMES)}")
        for name in ("steps", "teams", "validate_teams"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise ValueError(f"{name} must be a whole number >= 1, got {v!r}")
        for name in ("horizon", "lr", "eps0", "eps_end", "gain_scale"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) \
                    or v <= 0:
                raise ValueError(f"{name} must be a finite number > 0, got {v!r}")
        if self.eps_end > self.eps0:
            raise ValueError(f"eps_end ({self.eps_end}) must be <= eps0 ({self.eps0}): the "
                             f"switching is annealed towards sign")
        if self.grad_mode not in GRAD_MODES:
            raise ValueError(f"grad_mode must be one of {list(GRAD_MODES)}, got "
                             f"{self.grad_mode!r}")
        if self.dtype not in ("float32", "float64"):
            raise ValueError(f"dtype must be float32 or float64, got {self.dtype!r}")
        if not isinstance(self.weights, Weights):
            raise ValueError("weights must be a mowr_jax.tuning.Weights")


@dataclasses.dataclass
class TuneResult:
    initial: dict
    tuned: dict
    improved: bool
    grad_mode: str
    log: object          # pandas DataFrame, one row per iteration
    validation: object   # pandas DataFrame, one row per metric
    paths: dict


def select_cell(study, controller: str, example=None, scenario=None) -> dict:
    """The study's grid cell to tune on, with `controller` set; gain-scale factors dropped."""
    cells = []
    for cell in study.cells():
        if example is not None and cell["example"] != example:
            continue
        if scenario is not None and cell.get("scenario", "noise_disturbance") != scenario:
            continue
        cell = {k: v for k, v in cell.items() if k not in ("k1_scale", "k2_scale", "gains")}
        cell["controller"] = controller
        if cell not in cells:
            cells.append(cell)
    if not cells:
        raise ValueError(f"study {study.name!r} has no cell with example={example!r}, "
                         f"scenario={scenario!r}")
    if len(cells) > 1:
        shown = "; ".join(", ".join(f"{k}={v}" for k, v in c.items() if k != "controller")
                          for c in cells[:6])
        raise ValueError(f"study {study.name!r} has {len(cells)} cells for controller "
                         f"{controller!r}; choose one with --example / --scenario (cells: "
                         f"{shown}{' ...' if len(cells) > 6 else ''})")
    return cells[0]


def _block(n_steps: int) -> int:
    """The divisor of n_steps closest to sqrt(n_steps) (checkpoint block length)."""
    divisors = [d for d in range(1, n_steps + 1) if n_steps % d == 0]
    return min(divisors, key=lambda d: abs(d - math.sqrt(n_steps)))


class _Problem:
    """The compiled pieces of one tuning run (one cell, one config)."""

    def __init__(self, study, settings: TuneSettings):
        import jax
        import jax.numpy as jnp

        from ..engine.simulate import cast_floats
        from ..paper.examples import build_team, default_config
        from ..studies.runner import cell_spec
        from ..studies.sampling import perturb_batch

        self.settings = s = settings
        cell = select_cell(study, s.controller, s.example, s.scenario)
        self.example = cell["example"]
        self.space = GainSpace.of(s.controller, self.example, s.tune_observer,
                                  cell.get("observer", "sto"))
        self.initial = initial_gains(s.controller, self.example, s.gain_scale)
        cell["gains"] = dict(self.initial)
        spec = cell_spec(cell)
        self.initial_observer = dict(spec.observer_gains)
        self.cell = cell
        self.dtype = jnp.dtype(s.dtype)
        self.base = cast_floats(build_team(spec), self.dtype)
        Ts = cell.get("Ts", study.Ts)
        steps = int(round(s.horizon / Ts))
        if abs(steps * Ts - s.horizon) > 1e-9 * s.horizon:
            raise ValueError(f"horizon ({s.horizon}) must be a multiple of Ts ({Ts})")
        self.eps_consensus = study.eps_consensus
        self.cfg = default_config(self.example, n_steps=steps, Ts=Ts,
                                  eps_consensus=study.eps_consensus, chunk_size=max(s.teams, 64),
                                  feed=cell.get("feed", "observer"), dtype=s.dtype)
        self.random = dict(study.random)
        root = jax.random.PRNGKey(s.seed)
        self.train_root, self.valid_root = jax.random.fold_in(root, 1), jax.random.fold_in(root, 2)
        self._perturb = perturb_batch

    def initial_all(self) -> dict:
        """Initial gains under the GainSpace names (observer gains prefixed)."""
        out = dict(self.initial)
        for name in self.space.observer_names:
            out[f"observer_{name}"] = float(self.initial_observer[name])
        return out

    # -- batches
    def batch(self, root, i: int | None, n: int):
        import jax
        import jax.numpy as jnp

        key = root if i is None else jax.random.fold_in(root, i)
        keys = jax.vmap(lambda j: jax.random.fold_in(key, j))(jnp.arange(n))
        teams, _ = self._perturb(self.base, keys, self.random)
        return teams

    # -- gains into a batch
    def apply(self, teams, theta, eps):
        """Teams with the gains of theta (and tanh(s/eps) switching if eps is not None)."""
        import equinox as eqx
        import jax.numpy as jnp

        from ..switching import Tanh

        n = teams.seeds.shape[0]
        gains = self.space.from_theta(theta)
        for name in self.space.names:
            teams = eqx.tree_at(lambda t, m=name: getattr(t.controller, m), teams,
                                jnp.broadcast_to(gains[name], (n,)).astype(teams.x0.dtype))
        for name in self.space.observer_names:
            teams = eqx.tree_at(lambda t, m=name: getattr(t.observer, m), teams,
                                jnp.broadcast_to(gains[f"observer_{name}"], (n,))
                                .astype(teams.x0.dtype))
        if eps is not None:
            width = jnp.broadcast_to(jnp.asarray(eps, teams.x0.dtype), (n,))
            for part in ("controller", "observer"):
                if hasattr(getattr(teams, part), "switching"):
                    teams = eqx.tree_at(lambda t, p=part: getattr(t, p).switching, teams,
                                        Tanh(width))
        return teams

    def metrics(self, teams, cfg):
        from ..engine import simulate_chunk

        metrics, status, _ = simulate_chunk(teams, cfg)
        return metrics, status

    def make_loss(self, cfg, norms):
        weights = self.settings.weights

        def loss(theta, eps, teams):
            metrics, _ = self.metrics(self.apply(teams, theta, eps), cfg)
            terms = smooth_terms(metrics, self.eps_consensus)
            return combine(terms, norms, weights), terms

        return loss

    def gradient_fns(self, norms):
        """{'reverse': f, 'forward': f}, each jitted (theta, eps, teams) -> (J, terms, grad)."""
        import jax
        import jax.numpy as jnp

        rev_cfg = self.cfg.replace(checkpoint_every=_block(self.cfg.n_steps))
        rev_loss = self.make_loss(rev_cfg, norms)
        fwd_loss = self.make_loss(self.cfg, norms)

        @jax.jit
        def reverse(theta, eps, teams):
            (value, terms), grad = jax.value_and_grad(rev_loss, has_aux=True)(theta, eps, teams)
            return value, terms, grad

        @jax.jit
        def forward(theta, eps, teams):
            basis = jnp.eye(theta.shape[0], dtype=theta.dtype)
            f = lambda th: fwd_loss(th, eps, teams)
            (value, terms), (tangent, _) = jax.vmap(
                lambda v: jax.jvp(f, (theta,), (v,)), out_axes=((None, None), (0, 0)))(basis)
            return value, terms, tangent

        return {"reverse": reverse, "forward": forward}


def _timed(fn, *args):
    import jax

    t0 = time.perf_counter()
    out = jax.block_until_ready(fn(*args))
    return out, time.perf_counter() - t0


def tune(study, settings: TuneSettings, out_dir: str, *, quiet: bool = False) -> TuneResult:
    """Tune, validate and write the outputs (module docstring). Returns a TuneResult."""
    import sys

    import jax
    import jax.numpy as jnp
    import optax
    import pandas as pd

    from ..studies.runner import check_output_dir

    check_output_dir(out_dir)
    s = settings
    prob = _Problem(study, s)
    say = (lambda msg: None) if quiet else (lambda msg: print(msg, file=sys.stderr, flush=True))
    theta = jnp.asarray(prob.space.to_theta(prob.initial, prob.initial_observer), prob.dtype)
    eps = anneal(s.eps0, s.eps_end, s.steps)

    # normalisers: the raw terms at the initial gains on the first training batch
    first = prob.batch(prob.train_root, 0, s.teams)
    unit = {k: 1.0 for k in ("itae", "chatter_tv_rate", "control_energy")}
    raw_terms = jax.jit(lambda th, e, t: prob.make_loss(prob.cfg, unit)(th, e, t)[1])
    raw = {k: float(v) for k, v in raw_terms(theta, prob.dtype.type(eps[0]), first).items()}
    norms = {k: (v if np.isfinite(v) and v > 0 else 1.0) for k, v in raw.items()}
    fns = prob.gradient_fns(norms)

    timings = {}
    modes = ["forward", "reverse"] if s.grad_mode == "auto" else [s.grad_mode]
    for mode in modes:
        t0 = time.perf_counter()
        jax.block_until_ready(fns[mode](theta, prob.dtype.type(eps[0]), first))  # compile + run
        compile_s = time.perf_counter() - t0
        _, run_s = _timed(fns[mode], theta, prob.dtype.type(eps[0]), first)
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
        (value, terms, grad), secs = _timed(grad_fn, theta, prob.dtype.type(eps[i]), teams)
        gains = {k: float(v) for k, v in prob.space.from_theta(theta).items()}
        ok = bool(np.all(np.isfinite(np.asarray(grad))) and np.isfinite(float(value)))
        row = {"iteration": i, "loss": float(value),
               **{f"term_{k}": float(terms[k]) for k in TERMS},
               **{f"gain_{k}": v for k, v in gains.items()},
               "conditions_met": all(prob.space.conditions(
                   {k: gains[k] for k in prob.space.names}, prob.example).values()),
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
    paths = _write_outputs(out_dir, prob, log, validation, tuned, improved,
                           {"timings": timings, "grad_mode": mode, "tune_seconds": tune_s,
                            "norms": norms})
    return TuneResult(initial=prob.initial_all(), tuned=tuned, improved=improved,
                      grad_mode=mode, log=log, validation=validation, paths=paths)


def validate(prob: _Problem, initial: dict, tuned: dict):
    """(table, improved): every metric before/after on the held-out batch, exact switching."""
    import jax.numpy as jnp
    import pandas as pd

    from ..engine import simulate
    from ..metrics import METRIC_NAMES

    s = prob.settings
    teams = prob.batch(prob.valid_root, None, s.validate_teams)
    cfg = prob.cfg.replace(chunk_size=2048)
    results = {}
    for label, gains in (("initial", initial), ("tuned", tuned)):
        theta = jnp.asarray(prob.space.to_theta(
            {k: gains[k] for k in prob.space.names},
            {n: gains[f"observer_{n}"] for n in prob.space.observer_names}), prob.dtype)
        batch = prob.apply(teams, theta, None)  # exact switching: the cell's own (sign)
        res = simulate(batch, cfg)
        results[label] = {**{k: np.asarray(v) for k, v in res.metrics.items()},
                          "ok": np.asarray(res.status) == 0}
    norms = {k: float(np.nanmean(np.where(np.isfinite(results["initial"][k]),
                                          results["initial"][k], np.nan)))
             for k in ("itae", "chatter_tv_rate", "control_energy")}
    norms = {k: (v if np.isfinite(v) and v > 0 else 1.0) for k, v in norms.items()}
    j0 = exact_per_team(results["initial"], norms, s.weights)
    j1 = exact_per_team(results["tuned"], norms, s.weights)
    rows = [_row("objective (exact, per team)", j0, j1, paired=True)]
    for name in METRIC_NAMES:
        rows.append(_row(name, results["initial"][name], results["tuned"][name],
                         paired=name != "consensus_time"))
    rows.append(_row("status ok", results["initial"]["ok"], results["tuned"]["ok"], paired=True))
    table = pd.DataFrame(rows)
    improved = bool(table.loc[0, "diff_hi"] < 0)
    return table, improved


def _mean_ci(x):
    x = np.asarray(x, np.float64)
    x = x[np.isfinite(x)]
    if len(x) == 0:
        return np.nan, np.nan, np.nan, 0
    half = 1.96 * x.std(ddof=1) / math.sqrt(len(x)) if len(x) > 1 else np.nan
    return x.mean(), x.mean() - half, x.mean() + half, len(x)


def _row(name, before, after, paired: bool) -> dict:
    """Means with 95 % normal intervals (over finite values; consensus_time over converged
    runs), and the mean paired difference after - before with its interval."""
    b, a = np.asarray(before, np.float64), np.asarray(after, np.float64)
    mb, lb, hb, nb = _mean_ci(b)
    ma, la, ha, na = _mean_ci(a)
    row = {"metric": name, "initial": mb, "initial_lo": lb, "initial_hi": hb, "initial_n": nb,
           "tuned": ma, "tuned_lo": la, "tuned_hi": ha, "tuned_n": na}
    if paired:
        md, ld, hd, _ = _mean_ci(a - b)
    else:
        md = ma - mb
        ld = hd = np.nan
    row.update(diff=md, diff_lo=ld, diff_hi=hd)
    return row


def _write_outputs(out_dir, prob, log, validation, tuned, improved, extra) -> dict:
    s = prob.settings
    paths = {k: os.path.join(out_dir, f) for k, f in (
        ("log", "log.parquet"), ("plot", "convergence.png"), ("md", "validation.md"),
        ("csv", "validation.csv"), ("gains", "tuned_gains.json"))}
    tmp = paths["log"] + ".tmp"
    log.to_parquet(tmp, index=False)
    os.replace(tmp, paths["log"])
    validation.to_csv(paths["csv"], index=False)
    with open(paths["md"], "w") as f:
        f.write(validation_markdown(validation, prob, tuned, improved, extra))
    convergence_figure(log, paths["plot"], f"tuning {s.controller}: {s.teams} teams x "
                       f"{s.horizon:g} s, {extra['grad_mode']} mode")
    controller_gains = {k: tuned[k] for k in prob.space.names}
    observer_gains = {n: tuned[f"observer_{n}"] for n in prob.space.observer_names}
    doc = {"controller": s.controller, "gains": controller_gains,
           **({"observer_gains": observer_gains} if observer_gains else {}),
           "initial": prob.initial_all(), "improved": improved,
           "conditions": prob.space.conditions(controller_gains, prob.example),
           "study_cell": {k: v for k, v in prob.cell.items() if k != "gains"},
           "settings": {k: (dataclasses.asdict(v) if dataclasses.is_dataclass(v) else v)
                        for k, v in dataclasses.asdict(s).items()},
           "grad_mode": extra["grad_mode"], "gradient_timings": extra["timings"]}
    with open(paths["gains"], "w") as f:
        json.dump(doc, f, indent=1, default=float)
    return paths


def convergence_figure(log, path: str, title: str) -> str:
    """Loss (with the annealed eps on a second axis: the smooth objective itself changes as
    eps shrinks) and gains against the iteration."""
    from ..studies.figures import _plt

    plt = _plt()
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(9, 3.3))
    ax1.plot(log.iteration, log.loss, lw=1, label="loss")
    ax1.set_xlabel("iteration")
    ax1.set_ylabel("smooth objective (training batch)")
    eps_ax = ax1.twinx()
    eps_ax.plot(log.iteration, log.eps, ls="--", lw=1, color="gray")
    eps_ax.set_yscale("log")
    eps_ax.set_ylabel("eps of tanh(s/eps) (dashed)")
    for col in [c for c in log.columns if c.startswith("gain_")]:
        ax2.plot(log.iteration, log[col], label=col[5:])
    ax2.set_yscale("log")
    ax2.set_xlabel("iteration")
    ax2.set_ylabel("gain")
    ax2.legend(fontsize=7)
    fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def validation_markdown(table, prob, tuned, improved, extra) -> str:
    s = prob.settings
    cond0 = prob.space.conditions({k: prob.initial[k] for k in prob.space.names}, prob.example)
    cond1 = prob.space.conditions({k: tuned[k] for k in prob.space.names}, prob.example)
    lines = [f"# Tuning {s.controller} (example {prob.example}, scenario "
             f"{prob.cell.get('scenario', 'noise_disturbance')})", "",
             f"Training: {s.steps} iterations x {s.teams} teams x {s.horizon:g} s, "
             f"{extra['grad_mode']}-mode gradients, eps {s.eps0:g} -> {s.eps_end:g}, "
             f"{extra['tune_seconds']:.0f} s. Validation: {s.validate_teams} held-out teams, exact "
             "switching, the same teams for both gain sets; 95 % normal intervals.", "",
             "| gains | " + " | ".join(prob.space.all_names) + " | sufficient conditions |",
             "|---|" + "---:|" * len(prob.space.all_names) + "---|",
             "| initial | " + " | ".join(f"{prob.initial_all()[k]:.4g}"
                                         for k in prob.space.all_names)
             + f" | {_cond_text(cond0)} |",
             "| tuned | " + " | ".join(f"{tuned[k]:.4g}" for k in prob.space.all_names)
             + f" | {_cond_text(cond1)} |", "",
             f"**{'Improvement' if improved else 'No improvement'}** on the held-out exact "
             "objective (the paired difference's 95 % interval is "
             f"{'below' if improved else 'not below'} 0).", "",
             "| metric | initial | 95 % CI | tuned | 95 % CI | tuned - initial | 95 % CI |",
             "|---|---:|---|---:|---|---:|---|"]
    for r in table.itertuples():
        lines.append(f"| {r.metric} | {r.initial:.4g} | [{r.initial_lo:.4g}, {r.initial_hi:.4g}]"
                     f" | {r.tuned:.4g} | [{r.tuned_lo:.4g}, {r.tuned_hi:.4g}] | {r.diff:.4g} | "
                     f"[{r.diff_lo:.4g}, {r.diff_hi:.4g}] |")
    return "\n".join(lines) + "\n"


def _cond_text(cond: dict) -> str:
    return "; ".join(f"{k}: {'met' if v else 'not met'}" for k, v in cond.items()) or "none known"


def load_gains(path: str) -> tuple[dict, int | None]:
    """(Study.gains overrides {controller: {...}, 'observer': {...}}, example the gains were
    tuned for or None) of a tuned_gains.json; a clear error for a file that is not one."""
    try:
        with open(path) as f:
            doc = json.load(f)
    except (OSError, ValueError) as err:
        raise ValueError(f"--gains {path!r}: cannot read a gains JSON ({err})") from None
    if not isinstance(doc, dict) or "controller" not in doc or not isinstance(doc.get("gains"),
                                                                              dict):
        raise ValueError(f"--gains {path!r}: expected the tuned_gains.json of `mowr-jax tune` "
                         f"(keys 'controller' and 'gains')")
    try:
        out = {doc["controller"]: {k: float(v) for k, v in doc["gains"].items()}}
        if doc.get("observer_gains"):
            out["observer"] = {k: float(v) for k, v in doc["observer_gains"].items()}
    except (TypeError, ValueError):
        raise ValueError(f"--gains {path!r}: gains must be numbers") from None
    return out, (doc.get("study_cell") or {}).get("example")
