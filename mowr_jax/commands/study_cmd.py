"""``mowr-jax list`` and ``mowr-jax run``."""

from __future__ import annotations

import os

import numpy as np

from . import requested_devices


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

    gains = None
    study = load_study(args.study)
    if args.gains:
        from ..tuning import load_gains

        gains, example = load_gains(args.gains)
        check_gains_example(study, gains, example)
        if example is not None:
            gains["example"] = example
    study = study.with_overrides(teams=args.teams, seed=args.seed, gains=gains)
    out = args.out or os.path.join("results", study.name, f"seed{study.seed}-"
                                   f"{study.teams_per_cell}")
    process_index, process_count = start_distributed(args)
    path = run_study(study, out, chunk_size=args.chunk_size,
                     devices=requested_devices(args.devices), resume=args.resume,
                     quiet=args.quiet, process_index=process_index, process_count=process_count)
    if path is None:
        print(f"process {process_index} of {process_count} finished its chunks of study "
              f"{study.name} in {out}; the last process to finish writes table.parquet")
        return 0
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


def check_gains_example(study, gains: dict, example) -> None:
    """Tuned gains belong to one example: refuse a study without a cell of that controller and
    example (the gains apply to those cells only)."""
    controller = next(k for k in gains if k not in ("observer", "example"))
    cells = [c for c in study.cells() if c.get("controller", "paper_hosm") == controller
             and example in (None, c["example"])]
    if not cells:
        raise ValueError(f"--gains: study {study.name!r} has no cell with controller "
                         f"{controller!r}" + (f" in example {example}" if example else ""))


def start_distributed(args) -> tuple[int, int]:
    """(process index, process count): (0, 1) unless the flags ask for jax.distributed."""
    explicit = {"--coordinator": args.coordinator, "--num-processes": args.num_processes,
                "--process-id": args.process_id}
    given = [k for k, v in explicit.items() if v is not None]
    if not args.distributed and not given:
        return 0, 1
    if not args.distributed and len(given) < 3:
        missing = [k for k in explicit if k not in given]
        raise ValueError(f"{', '.join(given)} given without {', '.join(missing)}: give all "
                         f"three, or --distributed alone to detect the cluster environment")
    if args.num_processes is not None and args.process_id is not None and \
            not 0 <= args.process_id < args.num_processes:
        raise ValueError(f"--process-id must be in 0..{args.num_processes - 1}, got "
                         f"{args.process_id}")
    if args.coordinator is not None and ":" not in args.coordinator:
        raise ValueError(f"--coordinator must be HOST:PORT, got {args.coordinator!r}")
    import jax

    jax.distributed.initialize(coordinator_address=args.coordinator,
                               num_processes=args.num_processes, process_id=args.process_id)
    return jax.process_index(), jax.process_count()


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
