"""``mowr-jax sensitivity``: which random factor matters, from a finished result table (the
work is in ``mowr_jax.studies.sensitivity``; numpy, scipy and pandas; jax only for
--gradient)."""

from __future__ import annotations

import argparse
import os

from .arguments import Command, cell_value, path_arg, positive_int

MAX_BOOTSTRAP = 100_000


def bootstrap_count(text: str) -> int:
    """argparse type of --bootstrap: a whole number in 20..MAX_BOOTSTRAP."""
    try:
        value = int(text)
    except ValueError:
        value = None
    if value is None or not 20 <= value <= MAX_BOOTSTRAP:
        raise argparse.ArgumentTypeError(f"expected a whole number in 20..{MAX_BOOTSTRAP} "
                                         f"(bootstrap resamples), got {text!r}")
    return value


def slice_count(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        value = None
    if value is None or not 2 <= value <= 100:
        raise argparse.ArgumentTypeError(f"expected a whole number in 2..100, got {text!r}")
    return value


def seconds(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        value = float("nan")
    if not 0 < value <= 1e4:
        raise argparse.ArgumentTypeError(f"expected a number of seconds in (0, 10000], got "
                                         f"{text!r}")
    return value


def add_arguments(p) -> None:
    p.add_argument("result", help="result directory or table.parquet")
    p.add_argument("--metric", action="append", default=None, metavar="M",
                   help="a metric (repeatable), or 'failure'; default every metric of the "
                        "table and failure")
    p.add_argument("--bootstrap", type=bootstrap_count, default=200, metavar="B",
                   help="bootstrap resamples (and dummy draws) per cell and metric, 20..100000 "
                        "(default 200)")
    p.add_argument("--seed", type=int, default=0, metavar="S",
                   help="seed of the bootstrap and the dummy, >= 0 (default 0)")
    p.add_argument("--slices", type=slice_count, default=None, metavar="K",
                   help="slices per factor and metric bins of delta, 2..100 (default n // 40 "
                        "within 2..10 for a cell of n runs)")
    p.add_argument("--out", type=path_arg, default=None, metavar="DIR",
                   help="output directory (default: the result directory)")
    p.add_argument("--no-plots", action="store_true", help="no bar charts")
    g = p.add_argument_group("local derivatives (jax)")
    g.add_argument("--gradient", action="store_true",
                   help="also d(metric)/d(factor) at the nominal point by jax.jvp through the "
                        "simulation (rebuilds the study: by name, or --study FILE)")
    g.add_argument("--study", type=path_arg, default=None, metavar="FILE",
                   help="with --gradient: the study file of the table (default: the shipped "
                        "study of the table's name)")
    g.add_argument("--cell", action="append", default=[], type=cell_value, metavar="KEY=VALUE",
                   help="with --gradient: only the cells with this column value (repeatable)")
    g.add_argument("--gradient-teams", type=positive_int, default=8, metavar="N",
                   help="runs (noise realisations) averaged per derivative (default 8)")
    g.add_argument("--gradient-horizon", type=seconds, default=1.0, metavar="SECONDS",
                   help="simulated seconds per derivative run (default 1)")


def _check(args):
    if args.seed < 0:
        raise ValueError(f"--seed must be a whole number >= 0, got {args.seed}")
    if not args.gradient:
        for flag, value in (("--study", args.study), ("--cell", args.cell)):
            if value:
                raise ValueError(f"{flag} is used only with --gradient")
    base = args.result if os.path.isdir(args.result) else os.path.dirname(args.result) or "."
    return args.out or base


def _gradient(args, meta, table):
    import jax

    jax.config.update("jax_enable_x64", True)
    from ..studies import load_study
    from ..studies.gradient_sensitivity import gradient_table
    from ..studies.table import cell_columns

    name = args.study or (meta.get("study") or {}).get("name")
    if not name:
        raise ValueError(f"{args.result!r}: the table's metadata names no study; give --study")
    study = load_study(name)
    study = study.with_overrides(seed=meta.get("seed", study.seed))
    if meta.get("study_hash") and study.digest() != meta["study_hash"]:
        raise ValueError(f"study {name!r} is not the study of {args.result!r} (its digest "
                         f"differs: changed since the run?); give its file with --study")
    where = dict(args.cell)
    cells = [c for c in study.cells()
             if all(cell_columns(study, c).get(k) == v for k, v in where.items())]
    if not cells:
        raise ValueError(f"--cell {where}: no cell of study {study.name!r} has these values")
    return gradient_table(study, cells, teams=args.gradient_teams,
                          horizon=args.gradient_horizon)


def run_sensitivity(args) -> int:
    import time

    from ..reports.sensitivity_report import bar_chart, sensitivity_markdown
    from ..studies import read_table
    from ..studies.outdir import atomic_write_text as write_text
    from ..studies.outdir import check_output_dir, remove_created
    from ..studies.sensitivity import outcome_names, sensitivity

    out = _check(args)
    if os.path.exists(out) and not os.path.isdir(out):
        raise ValueError(f"--out {out!r} is an existing file, not a directory")
    t0 = time.perf_counter()
    table, meta = read_table(args.result)
    names = outcome_names(table)
    for m in args.metric or ():
        if m not in names:
            raise ValueError(f"--metric {m!r} is not a metric of this table; valid: "
                             f"{', '.join(names)}")
    created = check_output_dir(out, flag="--out" if args.out else "the result directory")
    try:
        frame = sensitivity(table, meta=meta, metrics=args.metric, bootstrap=args.bootstrap,
                            seed=args.seed, slices=args.slices)
        gradient = _gradient(args, meta, table) if args.gradient else None
        title = (meta.get("study") or {}).get("name", os.path.basename(os.path.abspath(out)))
        text = sensitivity_markdown(frame, title, gradient)
        paths = [write_text(os.path.join(out, "sensitivity.md"), text),
                 write_text(os.path.join(out, "sensitivity.csv"), frame.to_csv(index=False))]
        if gradient is not None:
            paths.append(write_text(os.path.join(out, "sensitivity_gradient.csv"),
                                    gradient.to_csv(index=False)))
        if not args.no_plots:
            paths += [bar_chart(frame, m, os.path.join(out, f"sensitivity_{m}.png"))
                      for m in dict.fromkeys(frame["metric"])]
    except BaseException:
        remove_created(created)
        raise
    print(text, end="")
    for path in paths:
        print(path)
    print(f"sensitivity of {len(table)} runs in {time.perf_counter() - t0:.1f} s")
    return 0


COMMANDS = (Command(
    "sensitivity", help="which random factor matters: global sensitivity of a result",
    description="Per grid cell, Borgonovo's delta, PAWN and Spearman's rho of every metric and "
                "of failure against every random factor the table records, with basic "
                "bootstrap intervals and a dummy (independent uniform column) reference, from "
                "the finished runs; writes sensitivity.md, sensitivity.csv and one bar chart "
                "per metric into RESULT (or --out). --gradient adds d(metric)/d(factor) at the "
                "nominal point (jax).",
    add_arguments=add_arguments, run=run_sensitivity),)
