"""``mowr-jax rare-failure``: P(fail) of one study cell by cross-entropy importance sampling
(the work is in ``mowr_jax.studies.rare_failure``)."""

from __future__ import annotations

import argparse
import os

from .arguments import Command, cell_value, device_count, path_arg, positive_int, seed_int


def _fraction(text: str) -> float:
    try:
        return float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None


def add_arguments(p) -> None:
    p.add_argument("study", help="study name (see `mowr-jax list`) or path to a .py file")
    p.add_argument("--cell", action="append", default=[], type=cell_value, metavar="KEY=VALUE",
                   help="select the study cell by a column value (repeatable), e.g. --cell "
                        "controller=smc1 --cell param_error_size=0.2; numbers are read as "
                        "numbers")
    p.add_argument("--runs-per-level", type=positive_int, default=2000, metavar="N",
                   help="simulated runs per cross-entropy level (default 2000; >= 10)")
    p.add_argument("--final-runs", type=positive_int, default=None, metavar="N",
                   help="runs of the final importance-sampling stage (default --runs-per-level)")
    p.add_argument("--rho", type=_fraction, default=0.1,
                   help="elite fraction of a level, in [0.01, 0.5) (default 0.1)")
    p.add_argument("--alpha", type=_fraction, default=0.1,
                   help="share of the nominal density in the final (defensive) proposal, in "
                        "(0, 1) (default 0.1)")
    p.add_argument("--max-levels", type=positive_int, default=12, metavar="N",
                   help="most level stages before the final stage (default 12)")
    p.add_argument("--metric", default=None,
                   help="with --threshold: a run fails when this metric is above THRESHOLD "
                        "(or its status is not ok); default: the study's failure (not ok or "
                        "not converged)")
    p.add_argument("--threshold", type=_fraction, default=None, help="see --metric")
    p.add_argument("--score", default=None,
                   help="metric that steers the levels, higher = nearer to failure (default "
                        "--metric, else final_error_rms)")
    p.add_argument("--start", type=path_arg, default=None, metavar="FILE",
                   help="estimate.json of an earlier run: its final proposal mean is the first "
                        "level's (fewer levels; default: the nominal density)")
    p.add_argument("--start-at", action="append", default=[], type=cell_value,
                   metavar="NAME=VALUE",
                   help="start the first level at this drawn value of a coordinate (repeatable; "
                        "e.g. a worst case found by `worst-case`: --start-at "
                        "disturbance_amp_scale=5); overrides --start for that coordinate")
    p.add_argument("--seed", type=seed_int, default=0, help="root seed (default 0)")
    p.add_argument("--chunk-size", type=positive_int, default=512,
                   help="teams per compiled chunk (default 512; results do not depend on it)")
    p.add_argument("--devices", type=device_count, default=None, metavar="N",
                   help="local devices to split the teams over (default one per core)")
    p.add_argument("--out", type=path_arg, default=None,
                   help="output directory (default results/rare_failure/<study>)")
    p.add_argument("--quiet", action="store_true", help="no progress output")


def run_rare(args) -> int:
    import sys

    from ..studies import load_study
    from ..studies.cross_entropy import Settings
    from ..studies.outdir import check_output_dir, remove_created
    from ..studies.rare_failure import Failure, estimate_cell, select
    from . import requested_devices

    settings = _settings(args, Settings)
    failure = _failure(args, Failure)
    start = _read_start(args.start) if args.start else None
    study = load_study(args.study)
    cell = select(study, dict(args.cell))
    devices = requested_devices(args.devices)
    out = args.out or os.path.join("results", "rare_failure", study.name)
    created = check_output_dir(out)
    say = (lambda msg: None) if args.quiet else (lambda msg: print(msg, file=sys.stderr))
    try:
        result = estimate_cell(study, cell, settings, failure=failure,
                               chunk_size=args.chunk_size, devices=devices, start=start,
                               start_at=dict(args.start_at) or None, say=say)
        from ..reports.rare_failure import write_report

        paths = write_report(out, result)
    except BaseException:  # a run that fails leaves no directory it created
        remove_created(created)
        raise
    s = result.summary()
    print(f"P(fail) = {s['estimate']:.4g}, 95 % interval [{s['interval'][0]:.4g}, "
          f"{s['interval'][1]:.4g}], relative error {result.estimate.relative_error:.3g}, "
          f"{s['runs']} runs ({s['final_failures']} failures in the final stage), ESS "
          f"{result.estimate.ess:.1f}; plain MC would need "
          f"{result.estimate.plain_mc_runs():.3g} runs for the same relative error")
    if not result.estimate.reached:
        print(f"warning: the levels did not reach the failure region in "
              f"{len(result.estimate.levels)} stages (e.g. failures on opposite sides of the "
              f"nominal point, which one mean shift cannot follow): the estimate is unbiased "
              f"but its interval is not trustworthy", file=sys.stderr)
    for name, path in paths.items():
        print(f"  {name}: {path}")
    return 0


def _read_start(path: str) -> dict:
    import json

    with open(path) as f:
        try:
            data = json.load(f)
        except ValueError as err:
            raise ValueError(f"--start {path!r} is not JSON ({err})") from None
    mean = data.get("mean") if isinstance(data, dict) else None
    if not isinstance(mean, dict):
        raise ValueError(f"--start {path!r} has no 'mean' mapping: expected the estimate.json "
                         f"of an earlier rare-failure run")
    return mean


def _settings(args, Settings):
    flags = {"runs_per_level": "--runs-per-level", "final_runs": "--final-runs",
             "rho": "--rho", "alpha": "--alpha", "max_levels": "--max-levels"}
    try:
        return Settings(runs_per_level=args.runs_per_level, final_runs=args.final_runs,
                        rho=args.rho, alpha=args.alpha, max_levels=args.max_levels,
                        seed=args.seed)
    except ValueError as err:
        text = str(err)
        for field, flag in flags.items():
            text = text.replace(field, flag)
        raise ValueError(text) from None


def _failure(args, Failure):
    try:
        return Failure(metric=args.metric, threshold=args.threshold, score=args.score)
    except ValueError as err:
        text = str(err)
        if text.startswith("metric and threshold"):
            text = "--metric and --threshold" + text[len("metric and threshold"):]
        elif text.split(" ", 1)[0] in ("metric", "threshold", "score"):
            text = "--" + text
        raise ValueError(text) from None


COMMANDS = (Command(
    "rare-failure", help="estimate a small failure probability of one study cell by "
                         "importance sampling (cross-entropy method)",
    description="Cross-entropy importance sampling of P(fail) for one cell: every scalar draw "
                "of the cell's random factors as a standard-normal coordinate, mean-shifted "
                "proposals adapted over levels of a continuous score, then a defensive "
                "final stage with exact likelihood ratios. Writes estimate.json, "
                "rare_failure.md, final_stage.csv and failure_region.png into --out.",
    add_arguments=add_arguments, run=run_rare),)
