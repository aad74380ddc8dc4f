"""``mowr-jax list``, ``run``, ``summarize``, ``plot`` and ``notebook``: the Monte Carlo
studies."""

from __future__ import annotations

import os
import shutil

import numpy as np

from . import requested_devices
from .arguments import (
    Command,
    add_device_options,
    path_arg,
    positive_int,
    probability,
    seed_int,
    team_count,
)


def add_run_arguments(p) -> None:
    """The options of `run`, with the multi-process group."""
    p.add_argument("study", help="study name (see `mowr-jax list`) or path to a .py file")
    p.add_argument("--teams", type=team_count, default=None,
                   help="teams per grid cell (overrides the study's)")
    p.add_argument("--seed", type=seed_int, default=None,
                   help="root seed in [0, 2^64 - 1] (overrides the study's)")
    p.add_argument("--out", type=path_arg, default=None,
                   help="result directory (default results/<study>/<seed>-<teams>)")
    p.add_argument("--chunk-size", type=positive_int, default=2048,
                   help="runs per chunk and part file (default 2048)")
    p.add_argument("--resume", action="store_true",
                   help="continue an interrupted run in --out, skipping finished chunks")
    p.add_argument("--quiet", action="store_true", help="no progress output")
    p.add_argument("--kernel", choices=("auto", "native", "xla"), default="auto",
                   help="CPU time loop (SimConfig.kernel): auto (default: the native kernel "
                        "when a C++ compiler is found), native, or xla (XLA's loop, e.g. to "
                        "reproduce a table made before the native kernel)")
    p.add_argument("--gains", type=path_arg, default=None, metavar="FILE",
                   help="tuned_gains.json of `mowr-jax tune`: use these gains in the cells of "
                        "its controller (part of the study definition and its hash)")
    dist = p.add_argument_group(
        "multi-process (jax.distributed)",
        "Each process runs its share of the chunks (chunk g on process g mod N) into the shared "
        "--out and the last one to finish writes table.parquet. Either --distributed alone (the "
        "cluster is detected from SLURM / Open MPI / ... environment variables) or all three of "
        "--coordinator, --num-processes and --process-id.")
    dist.add_argument("--distributed", action="store_true",
                      help="initialise jax.distributed, detecting the cluster environment")
    dist.add_argument("--coordinator", default=None, metavar="HOST:PORT",
                      help="address of process 0's coordination service")
    dist.add_argument("--num-processes", type=positive_int, default=None, metavar="N",
                      help="number of processes in the run")
    dist.add_argument("--process-id", type=int, default=None, metavar="P",
                      help="this process's index, 0..N-1")
    add_device_options(p)


def add_result_argument(p) -> None:
    p.add_argument("result", help="result directory or table.parquet")


def add_summarize_arguments(p) -> None:
    add_result_argument(p)
    p.add_argument("--format", choices=("md", "csv"), default="md",
                   help="output format (default md)")
    p.add_argument("--eps", type=probability, default=None,
                   help="with --delta: the target P(fail) <= EPS with confidence 1 - DELTA to "
                        "give each cell's verdict for (default: the study's target, if any)")
    p.add_argument("--delta", type=probability, default=None,
                   help="with --eps: 1 - the confidence of the target")


def add_plot_arguments(p) -> None:
    add_result_argument(p)
    p.add_argument("--out", type=path_arg, default=None, help="figure directory (default RESULT/figures)")


def add_notebook_arguments(p) -> None:
    p.add_argument("--copy", type=path_arg, default=None, metavar="DEST",
                   help="copy the notebook to DEST (a directory or a file name) and print "
                        "the copy's path")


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
                     quiet=args.quiet, process_index=process_index, process_count=process_count,
                     kernel=args.kernel)
    if path is None:
        print(f"process {process_index} of {process_count} finished its chunks of study "
              f"{study.name} in {out}; the last process to finish writes table.parquet")
        return 0
    table, meta = read_table(path)
    print(f"{len(table)} runs of study {study.name} -> {path}")
    print(run_summary(table, meta).to_string(float_format=lambda v: f"{v:.4g}"))
    print(time_loops_line(table))
    return 0


def time_loops_line(table) -> str:
    """'time loop: <layout and loop>' of a table's runs (its ``time_loop`` column), with the
    runs of each where they differ (a fallback to the vmapped path shows here)."""
    if "time_loop" not in table.columns:
        return "time loop: not recorded (a table of an earlier version)"
    counts = table["time_loop"].astype(str).value_counts(sort=False)
    if len(counts) == 1:
        return f"time loop: {counts.index[0]}"
    return "time loops: " + "; ".join(f"{name} ({n} runs)" for name, n in counts.items())


def run_summary(table, meta: dict):
    """What `run` prints of a finished table, per cell: runs, how many of them have status ok
    and how many converged (counts, not shares: a share of 1 read as one run), the median
    consensus time of the converged runs and the median chattering."""
    from ..studies.summary import cell_columns_of

    cells = [c for c in cell_columns_of(table, meta.get("cell_columns"))
             if table[c].nunique() > 1 or c in ("example", "scenario", "controller")]
    return table.groupby(cells, observed=True).agg(
        runs=("run_index", "size"), ok=("status", lambda s: int(np.sum(s == "ok"))),
        converged=("converged", "sum"),
        consensus_time_median_of_converged=("consensus_time", "median"),
        chatter_tv_rate_median=("chatter_tv_rate", "median"))


def check_gains_example(study, gains: dict, example) -> None:
    """Tuned gains belong to one example: refuse a study without a cell of that controller and
    example (the gains apply to those cells only)."""
    from ..studies.table import cell_columns, controller_label

    controller = next(k for k in gains if k not in ("observer", "example"))
    cells = [c for c in study.cells() if controller_label(study, c) == controller
             and example in (None, cell_columns(study, c).get("example"))]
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
    from ..reports.study_summary import summary_markdown
    from ..studies import read_table
    from ..studies.summary import summarize

    if (args.eps is None) != (args.delta is None):
        given, missing = ("--eps", "--delta") if args.delta is None else ("--delta", "--eps")
        raise ValueError(f"{given} given without {missing}: a target needs both (P(fail) <= "
                         f"eps with confidence 1 - delta)")
    table, meta = read_table(args.result)
    target = (args.eps, args.delta) if args.eps is not None else meta.get("target")
    summary = summarize(table, cell_columns=meta.get("cell_columns"), target=target)
    print(summary_markdown(summary) if args.format == "md" else summary.to_csv(index=False),
          end="")
    return 0


def run_plot(args) -> int:
    """Figures of a verified result table into --out (default RESULT/figures): an existing
    file as --out, or a table without a controller column, is refused before anything is
    written."""
    from ..reports.study_figures import study_figures
    from ..studies import read_table
    from ..studies.outdir import check_output_dir, remove_created

    base = args.result if os.path.isdir(args.result) else os.path.dirname(args.result)
    out = args.out or os.path.join(base, "figures")
    flag = "--out" if args.out else "the figure directory"
    if os.path.exists(out) and not os.path.isdir(out):
        raise ValueError(f"{flag} {out!r} is an existing file, not a directory")
    table, _ = read_table(args.result)
    if "controller" not in table.columns:
        raise ValueError(f"{args.result!r}: the table has no 'controller' column (the figures "
                         f"are drawn per controller)")
    created = check_output_dir(out, flag=flag)
    try:
        paths = study_figures(table, out)
    except BaseException:
        remove_created(created)
        raise
    for path in paths:
        print(path)
    return 0


def run_notebook(args) -> int:
    """Print the shipped analysis notebook's path (or copy it and print the copy's)."""
    from ..studies.catalog import notebook_path

    path = notebook_path()
    if args.copy:
        try:
            path = shutil.copy(path, args.copy)
        except OSError as err:
            raise ValueError(f"--copy {args.copy!r}: {err.strerror or err}") from None
    print(path)
    return 0


COMMANDS = (
    Command("list", help="list the shipped studies with a one-line description",
            description="The studies in studies/, loadable by name with `run`.",
            add_arguments=lambda p: None, run=run_list),
    Command("run", help="run a Monte Carlo study into a parquet table",
            description="Run a study (by name or .py path) in chunks; one parquet part per "
                        "finished chunk, then table.parquet. Progress on stderr.",
            add_arguments=add_run_arguments, run=run_run),
    Command("summarize", help="per-cell summary of a result with exact / distribution-free "
                              "95 %% intervals",
            description="Success rate (exact Clopper-Pearson interval), median and 90th "
                        "percentile of consensus time and median chattering and accuracy "
                        "metrics (distribution-free order-statistic intervals) per grid cell; "
                        "with a target (the study's, or --eps and --delta) each cell's verdict: "
                        "certified, refuted or undecided.",
            add_arguments=add_summarize_arguments, run=run_summarize),
    Command("plot", help="figures of a result: ECDFs, heat map, trade-off",
            description="ECDFs of consensus time per controller, a success heat map over two "
                        "grid factors, chattering against consensus time; PNG.",
            add_arguments=add_plot_arguments, run=run_plot),
    Command("notebook", help="print the path of the shipped analysis notebook",
            description="The analysis notebook (studies/analysis.ipynb) installed with the "
                        "package: loads a result table and draws the main plots. Set "
                        "MOWR_RESULT to the result directory it should read.",
            add_arguments=add_notebook_arguments, run=run_notebook),
)
