"""The ``mowr-jax`` command line.

XLA flags must be set before jax is imported, so this module parses the arguments first and
imports jax (through the subcommand modules) only afterwards. Library modules never set flags.
"""

from __future__ import annotations

import argparse
import os
import sys


def _positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a whole number >= 1, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected a whole number >= 1, got {value}")
    return value


def _add_common(p: argparse.ArgumentParser) -> None:
    p.add_argument("--devices", type=_positive_int, default=1,
                   help="number of local devices to split the teams over (CPU: host devices, "
                        "one per core; default 1)")
    p.add_argument("--float64", action="store_true", help="simulate in float64 (slower)")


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
    bench.add_argument("--chunk-size", type=_positive_int, default=2048,
                       help="teams per compiled call and device (default 2048)")
    bench.add_argument("--json", action="store_true", help="print one JSON object")
    _add_common(bench)
    return parser


def _set_xla_flags(devices: int) -> None:
    if "jax" in sys.modules:
        return  # too late to change (embedded use); the caller's flags stand
    flags = os.environ.get("XLA_FLAGS", "")
    if devices > 1 and "xla_force_host_platform_device_count" not in flags:
        flags += f" --xla_force_host_platform_device_count={devices}"
    os.environ["XLA_FLAGS"] = flags.strip()


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    _set_xla_flags(getattr(args, "devices", 1))
    try:
        if args.command == "simulate":
            from .commands.simulate_cmd import run_simulate
            return run_simulate(args)
        if args.command == "reproduce":
            from .reproduce import run_reproduce
            run_reproduce(args.out, quick=args.quick, config_path=args.config)
            return 0
        if args.command == "list":
            from .commands.study_cmd import run_list
            return run_list(args)
        if args.command == "run":
            from .commands.study_cmd import run_run
            return run_run(args)
        if args.command == "summarize":
            from .commands.study_cmd import run_summarize
            return run_summarize(args)
        if args.command == "plot":
            from .commands.study_cmd import run_plot
            return run_plot(args)
        if args.command == "bench":
            from .commands.bench_cmd import run_bench
            return run_bench(args)
    except ValueError as err:  # bad input found after parsing: one clear line, exit 2
        print(f"mowr-jax {args.command}: error: {err}", file=sys.stderr)
        return 2
    parser.error(f"unknown command {args.command!r}")
    return 2


if __name__ == "__main__":
    sys.exit(main())
