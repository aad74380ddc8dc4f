"""The ``mowr-jax`` command line.

XLA flags must be set before jax is imported, so this module builds the parser and parses the
arguments first, and only then lets a command import jax. Each command module in
``mowr_jax.commands`` owns its options (its ``COMMANDS``: ``Command`` records with
``add_arguments`` and ``run``) and imports jax only inside ``run``. Library modules never set
flags. Options whose valid values come from a registry that imports jax (``simulate
--controller``: the controller registry) are checked right after the flags are set.
"""

from __future__ import annotations

import importlib
import os
import sys

from .commands.arguments import Command, Parser, check_registry_choices
from .xla_flags import cores, flags_for

COMMAND_MODULES = ("simulate_cmd", "reproduce_cmd", "study_cmd", "tune_cmd", "bench_cmd")
"""The modules of mowr_jax.commands, in the order of their commands in ``mowr-jax --help``."""


def commands() -> dict[str, Command]:
    """Command name -> Command, from every module of COMMAND_MODULES (none imports jax)."""
    table = {}
    for module in COMMAND_MODULES:
        for command in importlib.import_module(f".commands.{module}", __package__).COMMANDS:
            table[command.name] = command
    return table


def build_parser(table: dict[str, Command] | None = None) -> Parser:
    """The parser of every command; ``parser.command_parsers[name]`` is each command's."""
    parser = Parser(prog="mowr-jax",
                    description="Batch simulator of distributed sliding-mode consensus control "
                                "of omnidirectional robot teams (JAX).")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    parser.command_parsers = {}
    for command in (table or commands()).values():
        p = sub.add_parser(command.name, help=command.help, description=command.description)
        command.add_arguments(p)
        parser.command_parsers[command.name] = p
    return parser


def _set_xla_flags(devices: int | None) -> None:
    """Set XLA_FLAGS (see xla_flags.py) unless jax is already imported (embedded use, e.g. the
    tests calling main(): the caller's flags stand)."""
    if "jax" in sys.modules:
        return
    os.environ["XLA_FLAGS"] = flags_for(devices or cores(), os.environ.get("XLA_FLAGS", ""))


def main(argv: list[str] | None = None) -> int:
    table = commands()
    parser = build_parser(table)
    args = parser.parse_args(argv)
    _set_xla_flags(getattr(args, "devices", None))
    try:
        check_registry_choices(parser.command_parsers[args.command], args)
        return table[args.command].run(args)
    except ValueError as err:  # bad input found after parsing: one clear line, exit 2
        print(f"mowr-jax {args.command}: error: {err}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
