"""``mowr-jax reproduce``: the paper's two examples, three scenarios, five controllers.

For Example 1 (3-wheel robots, presets ``table1`` and ``paper_eq42``; a leader and two followers,
as in the paper's figures, which show three agents) and Example 2 (Mecanum robots, a leader and
three followers with the paper's initial conditions), every scenario (clean, noise,
noise + disturbance) and every controller (paper_hosm, twisting, super_twisting, smc1, pid), with
the super-twisting observer feeding the controller; plus the paper's own observer (eq 14) under
the paper's HOSM law, to test claim 2. Writes figures, metrics.csv/.md and config.json (every
parameter; ``--config`` reruns it exactly). The command line's options are in
``mowr_jax.commands.reproduce_cmd``.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import time

import numpy as np

from ..studies.outdir import replace_atomically
from .examples import CONTROLLER_NAMES, SCENARIOS, ExampleSpec, build_team, default_config, example_spec

EXAMPLE_MODELS = (("1", "table1"), ("1", "paper_eq42"), ("2", "mecanum4"))
QUICK_STEPS = 1_500


def default_runs() -> list[ExampleSpec]:
    """Every run of the reproduction, in table order."""
    runs = []
    for example, model in EXAMPLE_MODELS:
        for scenario in SCENARIOS:
            for controller in CONTROLLER_NAMES:
                runs.append(example_spec(int(example), scenario, controller, model=model))
            runs.append(example_spec(int(example), scenario, "paper_hosm", model=model,
                                     observer="paper", observer_gains={}))
    return runs


def make_config(quick: bool) -> dict:
    """Simulation settings shared by all runs (written to config.json)."""
    cfg = default_config(2)
    settings = {f.name: getattr(cfg, f.name) for f in dataclasses.fields(cfg)}
    settings.update(n_steps=QUICK_STEPS if quick else cfg.n_steps, record_every=1)
    settings.pop("record_teams")
    return {"settings": settings, "seeds": [7, 11], "quick": quick}


def spec_to_json(spec: ExampleSpec) -> dict:
    d = dataclasses.asdict(spec)
    d["gains"] = {k: float(v) for k, v in spec.gains.items()}
    d["observer_gains"] = {k: float(v) for k, v in spec.observer_gains.items()}
    return d


def spec_from_json(d: dict) -> ExampleSpec:
    if not isinstance(d, dict):
        raise ValueError(f"config.json run must be an object, got {type(d).__name__}")
    d = dict(d)
    unknown = set(d) - {f.name for f in dataclasses.fields(ExampleSpec)}
    if unknown:
        raise ValueError(f"config.json run has unknown fields {sorted(unknown)}")
    try:
        for key in ("edges", "x0"):
            if key in d:
                d[key] = tuple(tuple(row) for row in d[key])
        if "leader" in d:
            d["leader"] = {k: tuple(v) for k, v in d["leader"].items()}
        return ExampleSpec(**d)
    except (TypeError, AttributeError) as err:
        raise ValueError(f"config.json run has fields of the wrong type or is missing some "
                         f"({' '.join(str(err).split())})") from None


def load_config(path: str) -> tuple[dict, list[ExampleSpec]]:
    """(config, runs) of a config.json written by `mowr-jax reproduce`; a one-line ValueError
    naming --config, the file and the field for anything else."""
    from ..engine import SimConfig

    try:
        with open(path, "rb") as f:
            data = json.loads(f.read().decode())
    except (OSError, ValueError) as err:  # UnicodeDecodeError and JSONDecodeError included
        reason = getattr(err, "strerror", None) or " ".join(str(err).split())
        raise ValueError(f"--config {path!r}: cannot read a JSON config ({reason})") from None
    if not isinstance(data, dict):
        raise ValueError(f"--config {path!r}: expected the config.json of `mowr-jax reproduce` "
                         f"(an object with keys 'settings', 'runs', 'seeds'), got a JSON "
                         f"{type(data).__name__}")
    for key in ("settings", "runs", "seeds"):
        if key not in data:
            raise ValueError(f"--config {path!r}: missing key {key!r}")
    seeds = data["seeds"]
    if not isinstance(data["settings"], dict):
        raise ValueError(f"--config {path!r}: 'settings' must be an object of SimConfig fields")
    if not isinstance(data["runs"], list) or not data["runs"]:
        raise ValueError(f"--config {path!r}: 'runs' must be a non-empty list of runs")
    if not (isinstance(seeds, list) and len(seeds) == 2 and all(
            isinstance(x, int) and not isinstance(x, bool) and 0 <= x < 2**32 for x in seeds)):
        raise ValueError(f"--config {path!r}: 'seeds' must be two integers in [0, 2^32), got "
                         f"{seeds!r}")
    try:
        SimConfig(**data["settings"], record_teams=(0,))
    except (TypeError, ValueError) as err:
        raise ValueError(f"--config {path!r}: 'settings': {' '.join(str(err).split())}") from None
    runs = []
    for i, run in enumerate(data["runs"]):
        try:
            runs.append(spec_from_json(run))
        except ValueError as err:
            raise ValueError(f"--config {path!r}: runs[{i}]: {err}") from None
    return data, runs


def _group(runs):
    """Runs that share a compiled program: same example, model, controller and observer."""
    groups = {}
    for i, spec in enumerate(runs):
        key = (spec.example, spec.model, spec.controller, spec.observer)
        groups.setdefault(key, []).append(i)
    return groups


def simulate_runs(config: dict, runs: list[ExampleSpec]):
    """Metrics rows and recorded trajectories of every run (one compiled call per group)."""
    from ..engine import SimConfig, simulate_chunk, stack_teams

    settings = dict(config["settings"])
    rows, traces = [None] * len(runs), [None] * len(runs)
    for _, idx in _group(runs).items():
        teams = stack_teams([build_team(runs[i], seeds=config["seeds"]) for i in idx])
        cfg = SimConfig(**settings, record_teams=tuple(range(len(idx))))
        metrics, status, trace = simulate_chunk(teams, cfg, True, "vmap")
        for j, i in enumerate(idx):
            spec = runs[i]
            row = {"example": spec.example, "model": spec.model, "scenario": spec.scenario,
                   "controller": spec.controller, "observer": spec.observer,
                   "status": int(status[j])}
            row.update({k: float(np.asarray(v)[j]) for k, v in metrics.items()})
            rows[i] = row
            traces[i] = {k: np.asarray(v)[j] for k, v in trace.items()}
    return rows, traces


def with_gains(runs: list[ExampleSpec], overrides: dict, example: int | None):
    """The runs with tuned gains applied to those of the tuned controller (and example)."""
    out = []
    for spec in runs:
        if spec.controller in overrides and example in (None, spec.example):
            spec = dataclasses.replace(spec, gains={**spec.gains, **overrides[spec.controller]})
            if "observer" in overrides and spec.observer != "paper":
                spec = dataclasses.replace(spec, observer_gains={**spec.observer_gains,
                                                                 **overrides["observer"]})
        out.append(spec)
    return out


def run_reproduce(out_dir: str, quick: bool = False, config_path: str | None = None,
                  log=print, gains_path: str | None = None) -> dict:
    """Run everything, write every output into out_dir; returns {name: path}. `gains_path`:
    a tuned_gains.json of `mowr-jax tune`, applied to the runs of its controller and example."""
    from . import figures as plots

    if config_path:
        config, runs = load_config(config_path)
    else:
        config, runs = make_config(quick), default_runs()
    from ..studies.outdir import check_output_dir, remove_created

    if gains_path:
        from ..tuning import load_gains

        runs = with_gains(runs, *load_gains(gains_path))
    _check_runs(runs, config, gains_path)  # every team builds: before anything is written
    created = check_output_dir(out_dir)  # the study runner's checks (outdir.py)
    try:
        t0 = time.perf_counter()
        rows, traces = simulate_runs(config, runs)
        log(f"simulated {len(runs)} runs in {time.perf_counter() - t0:.1f} s")
        written = {}
        config_out = dict(config, runs=[spec_to_json(s) for s in runs])
        written["config.json"] = _write_json(os.path.join(out_dir, "config.json"), config_out)
        written.update(write_tables(out_dir, rows))
        written.update(plots.reproduction_figures(out_dir, runs, traces,
                                                  config["settings"]["Ts"]))
    except BaseException:
        remove_created(created)  # the directories it created, if still empty
        raise
    log(f"wrote {len(written)} files to {out_dir} ({time.perf_counter() - t0:.1f} s)")
    return written


def _check_runs(runs, config, gains_path) -> None:
    """Build every run's team once (cheap, nothing compiled): a bad run of --config or a gain
    of --gains that its controller does not have is refused naming the flag."""
    for i, spec in enumerate(runs):
        try:
            build_team(spec, seeds=config["seeds"])
        except (ValueError, TypeError) as err:
            flag = f"--gains {gains_path!r}" if gains_path else "--config" if \
                config.get("runs") else "the run"
            raise ValueError(f"{flag}: run {i} ({spec.example}/{spec.model}/{spec.scenario}/"
                             f"{spec.controller}): {' '.join(str(err).split())}") from None


def _write_json(path, data):
    def write(tmp):
        with open(tmp, "w") as f:
            json.dump(data, f, indent=1, default=float)

    return replace_atomically(path, write)


# ------------------------------------------------------------------------------------ tables
METRIC_COLUMNS = ("consensus_time", "converged", "reaching_time", "final_error_rms", "iae",
                  "itae", "control_energy", "peak_control", "chatter_tv_rate",
                  "chatter_switch_rate", "chatter_hf_fraction", "observer_error_rms")


def write_tables(out_dir: str, rows: list[dict]) -> dict:
    import pandas as pd

    frame = pd.DataFrame(rows)
    frame["converged"] = frame["converged"].astype(bool)
    csv_path = os.path.join(out_dir, "metrics.csv")
    replace_atomically(csv_path, lambda tmp: frame.to_csv(tmp, index=False))
    written = {"metrics.csv": csv_path}
    for name, text in (("metrics.md", metrics_markdown(frame)),
                       ("summary.md", summary_markdown(frame))):
        path = os.path.join(out_dir, name)

        def write(tmp, text=text):
            with open(tmp, "w") as f:
                f.write(text)

        written[name] = replace_atomically(path, write)
    return written


SUMMARY_COLUMNS = ("consensus_time", "final_error_rms", "iae", "peak_control",
                   "chatter_tv_rate", "chatter_hf_fraction", "observer_error_rms")


def summary_markdown(frame) -> str:
    """The README's table: noise + disturbance scenario, every controller, `sto` observer."""
    nd = frame[(frame.scenario == "noise_disturbance") & (frame.observer == "sto")]
    cols = ["example", "model", "controller", *SUMMARY_COLUMNS]
    lines = ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    for _, r in nd.iterrows():
        lines.append("| " + " | ".join(_fmt(r[c]) for c in cols) + " |")
    return "\n".join(lines) + "\n"


def _fmt(v) -> str:
    if isinstance(v, (bool, np.bool_)):
        return "yes" if v else "no"
    if isinstance(v, str):
        return v
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return "-"
    return f"{v:.3g}"


def metrics_markdown(frame) -> str:
    lines = ["# Reproduction of the paper's examples: metrics", "",
             "One row per example x scenario x controller (observer `sto` unless stated), "
             "generated by `mowr-jax reproduce`. Times in s; `-`: never reached.", ""]
    cols = ["example", "model", "scenario", "controller", "observer", *METRIC_COLUMNS]
    lines.append("| " + " | ".join(cols) + " |")
    lines.append("|" + "---|" * len(cols))
    for _, r in frame.iterrows():
        lines.append("| " + " | ".join(_fmt(r[c]) for c in cols) + " |")
    lines += ["", "## The paper's claims (notes §7), checked", ""]
    lines += claims(frame)
    return "\n".join(lines) + "\n"


def claims(frame) -> list[str]:
    """One paragraph per claim of notes §7, with the numbers, whatever they say."""
    out = []
    sto = frame[frame.observer == "sto"]
    # 1. finite-time consensus in every scenario
    hosm = sto[sto.controller == "paper_hosm"]
    ok = hosm.groupby(["example", "model"])["converged"].all()
    per = ", ".join(f"Example {e} ({m}): {'all 3 scenarios' if v else 'NOT all scenarios'}"
                    for (e, m), v in ok.items())
    times = ", ".join(f"{r.example}/{r.model}/{r.scenario}: {_fmt(r.consensus_time)} s"
                      for r in hosm.itertuples())
    out.append(f"1. **Finite-time consensus (paper_hosm, all scenarios).** "
               f"{'Supported' if ok.all() else 'Not supported everywhere'}: {per}. "
               f"Consensus times: {times}.")
    # 2. observer error converges
    parts = []
    for (e, m), g in frame[frame.controller == "paper_hosm"].groupby(["example", "model"]):
        for obs in ("sto", "paper"):
            gg = g[g.observer == obs].set_index("scenario")["observer_error_rms"]
            parts.append(f"Example {e} ({m}) `{obs}`: " + ", ".join(
                f"{s} {_fmt(v)}" for s, v in gg.items()))
    out.append("2. **Observer error converges.** Observer error RMS (state units) under "
               "paper_hosm: " + "; ".join(parts) + ". With output injection (`sto`) the "
               "error stays at the noise level; the paper's eq 14 has no injection, so its "
               "error is the integrated model mismatch and noise (compare the two).")
    # 3. HOSM chatters less than first-order SMC
    parts, verdict = [], []
    for (e, m, s), g in sto.groupby(["example", "model", "scenario"]):
        tv = g.set_index("controller")["chatter_tv_rate"]
        parts.append(f"{e}/{m}/{s}: paper_hosm {_fmt(tv['paper_hosm'])}, smc1 {_fmt(tv['smc1'])},"
                     f" twisting {_fmt(tv['twisting'])}, super_twisting "
                     f"{_fmt(tv['super_twisting'])}")
        verdict.append(tv["paper_hosm"] < tv["smc1"])
    out.append("3. **HOSM reduces chattering versus first-order SMC.** Total variation of u "
               f"per second: {'; '.join(parts)}. paper_hosm chatters less than smc1 in "
               f"{sum(verdict)} of {len(verdict)} cases; "
               "the continuous laws (twisting on the control derivative, super-twisting) "
               "chatter orders of magnitude less than both (notes §2: the printed law is a "
               "sampled relay).")
    # 4. HOSM beats PID under noise and disturbance
    parts, wins = [], []
    nd = sto[sto.scenario == "noise_disturbance"]
    for (e, m), g in nd.groupby(["example", "model"]):
        r = g.set_index("controller")
        parts.append(f"{e}/{m}: final error RMS paper_hosm {_fmt(r.final_error_rms['paper_hosm'])}"
                     f" vs pid {_fmt(r.final_error_rms['pid'])}, IAE "
                     f"{_fmt(r.iae['paper_hosm'])} vs {_fmt(r.iae['pid'])}")
        wins.append(r.final_error_rms["paper_hosm"] < r.final_error_rms["pid"])
    out.append(f"4. **HOSM outperforms PID under noise and disturbance.** "
               f"{'Supported' if all(wins) else 'Not supported everywhere'} on tracking "
               f"accuracy: {'; '.join(parts)}; the price is chattering (claim 3).")
    return out
