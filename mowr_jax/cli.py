"""The ``mowr-jax`` command line.

XLA flags must be set before jax is imported, so this module parses the arguments first and
imports jax (through the subcommand modules) only afterwards. Library modules never set flags.
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys

from .xla_flags import cores, flags_for


def _positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a whole number >= 1, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected a whole number >= 1, got {value}")
    return value


def _add_common(p: argparse.ArgumentParser) -> None:
    p.add_argument("--devices", type=_positive_int, default=None,
                   help="number of local devices to split the teams over (CPU: host devices, "
                        f"one per core; default one per core, {cores()} here)")
    p.add_argument("--float64", action="store_true", help="simulate in float64 (slower)")


def _add_cell(p: argparse.ArgumentParser) -> None:
    """The study cell and horizon of `tune` and `worst-case`."""
    p.add_argument("--example", type=int, choices=(1, 2), default=None,
                   help="study cell's example, if the study has several")
    p.add_argument("--scenario", choices=("clean", "noise", "noise_disturbance"),
                   default=None, help="study cell's scenario, if the study has several")
    p.add_argument("--horizon", type=float, default=5.0,
                   help="simulated seconds per run (default 5)")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="mowr-jax",
        description="Batch simulator of distributed sliding-mode consensus control of "
                    "omnidirectional robot teams (JAX).")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    sim = sub.add_parser("simulate", help="simulate a batch of teams of one of the paper's "
                                          "examples and print its metrics",
                         description="Simulate N teams of Example 1 or 2 (each team its own "
                                     "noise realisation) and print median and range of every "
                                     "metric.")
    sim.add_argument("--example", type=int, choices=(1, 2), default=2,
                     help="1: three-wheel robots (Table 1), 2: Mecanum robots (default 2)")
    sim.add_argument("--scenario", choices=("clean", "noise", "noise_disturbance"),
                     default="noise_disturbance",
                     help="the paper's scenarios (default noise_disturbance)")
    sim.add_argument("--controller", default="paper_hosm",
                     choices=("paper_hosm", "twisting", "super_twisting", "smc1", "pid"),
                     help="reaching law (default paper_hosm, the paper's eq 23)")
    sim.add_argument("--teams", type=_positive_int, default=64, help="teams (default 64)")
    sim.add_argument("--steps", type=_positive_int, default=10_000,
                     help="samples of 1 ms (default 10000 = 10 s)")
    sim.add_argument("--seed", type=int, default=0,
                     help="root seed; team i uses fold_in(PRNGKey(seed), i) (default 0)")
    sim.add_argument("--json", action="store_true", help="print one JSON object")
    _add_common(sim)

    rep = sub.add_parser("reproduce", help="reproduce the paper's examples: figures, metrics, "
                                           "config",
                         description="Run Example 1 (presets table1, paper_eq42) and Example 2 "
                                     "in the paper's three scenarios with every controller, and "
                                     "write the figures (PNG), metrics.csv, metrics.md (with "
                                     "the paper's claims checked) and config.json.")
    rep.add_argument("--out", default=os.path.join("results", "paper"),
                     help="output directory (default results/paper)")
    rep.add_argument("--quick", action="store_true", help="short horizons (for tests)")
    rep.add_argument("--config", default=None,
                     help="rerun exactly from a config.json written by an earlier run")
    rep.add_argument("--gains", default=None, metavar="FILE",
                     help="tuned_gains.json of `mowr-jax tune`: use these gains for the runs of "
                          "its controller and example")

    sub.add_parser("list", help="list the shipped studies with a one-line description",
                   description="The studies in studies/, loadable by name with `run`.")
    run = sub.add_parser("run", help="run a Monte Carlo study into a parquet table",
                         description="Run a study (by name or .py path) in chunks; one parquet "
                                     "part per finished chunk, then table.parquet. Progress on "
                                     "stderr.")
    run.add_argument("study", help="study name (see `mowr-jax list`) or path to a .py file")
    run.add_argument("--teams", type=_positive_int, default=None,
                     help="teams per grid cell (overrides the study's)")
    run.add_argument("--seed", type=int, default=None, help="root seed (overrides the study's)")
    run.add_argument("--out", default=None,
                     help="result directory (default results/<study>/<seed>-<teams>)")
    run.add_argument("--chunk-size", type=_positive_int, default=2048,
                     help="runs per chunk and part file (default 2048)")
    run.add_argument("--resume", action="store_true",
                     help="continue an interrupted run in --out, skipping finished chunks")
    run.add_argument("--quiet", action="store_true", help="no progress output")
    run.add_argument("--gains", default=None, metavar="FILE",
                     help="tuned_gains.json of `mowr-jax tune`: use these gains in the cells of "
                          "its controller (part of the study definition and its hash)")
    dist = run.add_argument_group(
        "multi-process (jax.distributed)",
        "Each process runs its share of the chunks (chunk g on process g mod N) into the shared "
        "--out and the last one to finish writes table.parquet. Either --distributed alone (the "
        "cluster is detected from SLURM / Open MPI / ... environment variables) or all three of "
        "--coordinator, --num-processes and --process-id.")
    dist.add_argument("--distributed", action="store_true",
                      help="initialise jax.distributed, detecting the cluster environment")
    dist.add_argument("--coordinator", default=None, metavar="HOST:PORT",
                      help="address of process 0's coordination service")
    dist.add_argument("--num-processes", type=_positive_int, default=None, metavar="N",
                      help="number of processes in the run")
    dist.add_argument("--process-id", type=int, default=None, metavar="P",
                      help="this process's index, 0..N-1")
    _add_common(run)

    summ = sub.add_parser("summarize", help="per-cell summary of a result with 95 %% "
                                            "bootstrap confidence intervals",
                          description="Success rate, median and 90th percentile of consensus "
                                      "time, median chattering metrics per grid cell.")
    summ.add_argument("result", help="result directory or table.parquet")
    summ.add_argument("--format", choices=("md", "csv"), default="md",
                      help="output format (default md)")

    plot = sub.add_parser("plot", help="figures of a result: ECDFs, heat map, trade-off",
                          description="ECDFs of consensus time per controller, a success heat "
                                      "map over two grid factors, chattering against consensus "
                                      "time; PNG.")
    plot.add_argument("result", help="result directory or table.parquet")
    plot.add_argument("--out", default=None, help="figure directory (default RESULT/figures)")

    tune = sub.add_parser("tune", help="tune a controller's gains by gradient descent over a "
                                       "study's scenario distribution",
                          description="Gradient descent (optax Adam) on the gains of one "
                                      "controller through the whole sampled-data simulation, "
                                      "switching smoothed to tanh(s/eps) with eps annealed; then "
                                      "validation with the exact switching on held-out teams. "
                                      "Writes log.parquet, convergence.png, validation.md/.csv "
                                      "and tuned_gains.json.")
    tune.add_argument("study", help="study name or .py path (its random factors are the "
                                    "scenario distribution)")
    tune.add_argument("--controller", default="super_twisting",
                      help="controller to tune (default super_twisting)")
    tune.add_argument("--steps", type=_positive_int, default=100,
                      help="optimiser iterations (default 100)")
    tune.add_argument("--teams", type=_positive_int, default=256,
                      help="training teams per iteration (default 256)")
    tune.add_argument("--seed", type=int, default=0, help="key schedule root (default 0)")
    tune.add_argument("--out", default=None,
                      help="output directory (default results/tune/<study>-<controller>)")
    tune.add_argument("--lr", type=float, default=0.05, help="Adam learning rate (default 0.05)")
    tune.add_argument("--eps0", type=float, default=0.05,
                      help="tanh width at the first iteration (default 0.05)")
    tune.add_argument("--eps-end", type=float, default=0.002,
                      help="tanh width at the last iteration (default 0.002)")
    for name, default in (("itae", 1.0), ("chatter", 0.1), ("energy", 0.01), ("nonconv", 1.0)):
        tune.add_argument(f"--w-{name}", type=float, default=default,
                          help=f"objective weight of {name} (default {default})")
    tune.add_argument("--validate-teams", type=_positive_int, default=4096,
                      help="held-out teams for the exact validation (default 4096)")
    tune.add_argument("--grad-mode", choices=("auto", "forward", "reverse"), default="auto",
                      help="gradient mode; auto times both and keeps the faster (default)")
    tune.add_argument("--tune-observer", action="store_true", help="also tune l1, l2")
    tune.add_argument("--gain-scale", type=float, default=1.0,
                      help="initial gains = defaults x this (default 1)")
    tune.add_argument("--quiet", action="store_true", help="no progress output")
    _add_cell(tune)

    worst = sub.add_parser("worst-case", help="search the disturbance and model error that "
                                              "maximise the final consensus error",
                           description="Projected gradient ascent from many random starts in "
                                       "parallel over the disturbance amplitude (within the "
                                       "scenario's bound), frequency, phase and the study's "
                                       "model-error box, against random sampling with the same "
                                       "number of team-runs. Writes worst_case.md/.csv and a "
                                       "trajectory plot of the worst case.")
    worst.add_argument("study", help="study name or .py path")
    worst.add_argument("--controller", default="super_twisting",
                       help="controller (default super_twisting)")
    worst.add_argument("--budget", type=_positive_int, default=1024,
                       help="simulated team-runs per method (default 1024)")
    worst.add_argument("--starts", type=_positive_int, default=64,
                       help="parallel ascent starts (default 64)")
    worst.add_argument("--seed", type=int, default=0, help="seed of starts and samples")
    worst.add_argument("--lr", type=float, default=0.05,
                       help="Adam step size in the unit cube (default 0.05)")
    worst.add_argument("--gains", default=None, metavar="FILE",
                       help="tuned_gains.json to evaluate instead of the default gains")
    worst.add_argument("--out", default=None,
                       help="output directory (default results/worst_case/<study>-<controller>)")
    _add_cell(worst)

    bench = sub.add_parser("bench", help="time the reference workload against numpy",
                           description="Example 2 (leader + 3 followers), super-twisting "
                                       "observer, paper_hosm controller, disturbance and noise "
                                       "on, all online metrics, float32, T_s = 1 ms. Prints "
                                       "compile time, run time, team-steps/s, peak memory, "
                                       "machine, versions and XLA flags, and the same workload "
                                       "in the plain numpy implementation with the ratio.")
    bench.add_argument("--teams", type=_positive_int, default=4096,
                       help="teams of the JAX run (default 4096)")
    bench.add_argument("--steps", type=_positive_int, default=10_000,
                       help="samples of 1 ms of the JAX run (default 10000)")
    bench.add_argument("--numpy-teams", type=_positive_int, default=4096,
                       help="teams of the numpy run (default 4096)")
    bench.add_argument("--numpy-steps", type=_positive_int, default=200,
                       help="samples for the (slow) numpy run; its rate is per team-step")
    bench.add_argument("--chunk-size", type=_positive_int, default=1024,
                       help="teams per compiled call (default 1024: fastest measured with "
                            "one device per core)")
    bench.add_argument("--json", action="store_true", help="print one JSON object")
    _add_common(bench)
    return parser


def _set_xla_flags(devices: int | None) -> None:
    """Set XLA_FLAGS (see xla_flags.py) unless jax is already imported (embedded use, e.g. the
    tests calling main(): the caller's flags stand)."""
    if "jax" in sys.modules:
        return
    os.environ["XLA_FLAGS"] = flags_for(devices or cores(), os.environ.get("XLA_FLAGS", ""))


COMMANDS = {  # command -> (module, function taking the parsed arguments); imported on use
    "simulate": (".commands.simulate_cmd", "run_simulate"),
    "reproduce": (".paper.reproduce", "run_reproduce_cli"),
    "list": (".commands.study_cmd", "run_list"),
    "run": (".commands.study_cmd", "run_run"),
    "summarize": (".commands.study_cmd", "run_summarize"),
    "plot": (".commands.study_cmd", "run_plot"),
    "tune": (".commands.tune_cmd", "run_tune"),
    "worst-case": (".commands.tune_cmd", "run_worst_case"),
    "bench": (".commands.bench_cmd", "run_bench"),
}


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    _set_xla_flags(getattr(args, "devices", None))
    try:
        module, function = COMMANDS[args.command]
        run = getattr(importlib.import_module(module, __package__), function)
        return run(args)
    except ValueError as err:  # bad input found after parsing: one clear line, exit 2
        print(f"mowr-jax {args.command}: error: {err}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
