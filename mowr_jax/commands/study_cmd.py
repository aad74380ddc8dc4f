"""``mowr-jax list`` and ``mowr-jax run``."""

from __future__ import annotations

import os

import numpy as np


def run_list(args) -> int:
    from ..studies import available_studies, load_study

    for name in available_studies():
        study = load_study(name)
        print(f"{name:<24} {study.description}  ({len(study.cells())} cells x "
              f"{study.teams_per_cell} teams)")
    return 0


def run_run(args) -> int:
    if args.float64:
        raise ValueError("--float64 is not supported by `run` yet (studies run in float32)")
    from ..studies import load_study, read_table, run_study

    study = load_study(args.study).with_overrides(teams=args.teams, seed=args.seed)
    out = args.out or os.path.join("results", study.name, f"seed{study.seed}-"
                                   f"{study.teams_per_cell}")
    path = run_study(study, out, chunk_size=args.chunk_size, devices=args.devices,
                     resume=args.resume, quiet=args.quiet)
    table, _ = read_table(path)
    print(f"{len(table)} runs of study {study.name} -> {path}")
    cells = [c for c in ("example", "model", "scenario", "controller") if c in table]
    summary = table.groupby(cells, observed=True).agg(
        runs=("run_index", "size"), ok=("status", lambda s: float(np.mean(s == "ok"))),
        converged=("converged", "mean"),
        consensus_time_median_of_converged=("consensus_time", "median"),
        chatter_tv_rate_median=("chatter_tv_rate", "median"))
    print(summary.to_string(float_format=lambda v: f"{v:.4g}"))
    return 0


def run_summarize(args) -> int:
    from ..studies import read_table
    from ..studies.summary import summarize, to_markdown

    table, _ = read_table(args.result)
    summary = summarize(table)
    print(to_markdown(summary) if args.format == "md" else summary.to_csv(index=False), end="")
    return 0


def run_plot(args) -> int:
    from ..studies import read_table
    from ..studies.figures import study_figures

    table, _ = read_table(args.result)
    base = args.result if os.path.isdir(args.result) else os.path.dirname(args.result)
    for path in study_figures(table, args.out or os.path.join(base, "figures")):
        print(path)
    return 0
