"""``mowr-jax reproduce``: the paper's examples (the work is in ``mowr_jax.paper.reproduce``)."""

from __future__ import annotations

import os

from .arguments import Command, path_arg


def add_arguments(p) -> None:
    """The options of `reproduce`."""
    p.add_argument("--out", type=path_arg, default=os.path.join("results", "paper"),
                   help="output directory (default results/paper)")
    p.add_argument("--quick", action="store_true", help="short horizons (for tests)")
    p.add_argument("--config", type=path_arg, default=None,
                   help="rerun exactly from a config.json written by an earlier run")
    p.add_argument("--gains", type=path_arg, default=None, metavar="FILE",
                   help="tuned_gains.json of `mowr-jax tune`: use these gains for the runs of "
                        "its controller and example")


def run_reproduce(args) -> int:
    from ..paper.reproduce import run_reproduce

    run_reproduce(args.out, quick=args.quick, config_path=args.config, gains_path=args.gains)
    return 0


COMMANDS = (Command(
    "reproduce", help="reproduce the paper's examples: figures, metrics, config",
    description="Run Example 1 (presets table1, paper_eq42) and Example 2 in the paper's three "
                "scenarios with every controller, and write the figures (PNG), metrics.csv, "
                "metrics.md (with the paper's claims checked) and config.json.",
    add_arguments=add_arguments, run=run_reproduce),)
