"""The ``mowr-jax`` command line.

XLA flags must be set before jax is imported, so this module builds the parser and parses the
arguments first, and only then lets a command import jax. Each command module in
``mowr_jax.commands`` owns its options (its ``COMMANDS``: ``Command`` records with
``add_arguments`` and ``run``) and imports jax only inside ``run``. Library modules never set
flags. Options whose valid values come from a registry that imports jax (``simulate
--controller``: the controller registry) are checked right after the flags are set, and so is
``--seed`` (``random_streams.check_seed``: that module imports jax).

User errors never end in a traceback: a ``ValueError`` (bad input found after parsing) and an
``OSError`` (a file that cannot be read or written) are one line ``mowr-jax COMMAND: error:
...`` with exit status 2 and 1; argparse's own errors exit with 2; Ctrl-C is one line, 130, and
SIGTERM one line, 143 (cleanup handlers run first: no temporary file is left).
"""

from __future__ import annotations

import contextlib
import importlib
import os
import signal
import sys
import threading

from . import compile_cache
from .commands.arguments import Command, Parser, check_registry_choices, max_devices
from .xla_flags import cores, flags_for

COMMAND_MODULES = ("simulate_cmd", "reproduce_cmd", "study_cmd", "plan_cmd", "sensitivity_cmd",
                   "rare_cmd", "tune_cmd", "bench_cmd")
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
        p.add_argument("--no-compile-cache", action="store_true",
                       help="compile everything afresh and keep nothing on disk (default: "
                            "compiled programs are kept in ~/.cache/mowr_jax/xla; the "
                            f"environment variable {compile_cache.ENV}=off|DIR does the same)")
        parser.command_parsers[command.name] = p
    return parser


_DEVICES_FLAG = "--xla_force_host_platform_device_count="


def _set_xla_flags(devices: int | None) -> None:
    """Set XLA_FLAGS (see xla_flags.py) unless jax is already imported (embedded use, e.g. the
    tests calling main(): the caller's flags stand). A host device count the user put in
    XLA_FLAGS is bounded like --devices (XLA would hang creating an absurd count)."""
    if "jax" in sys.modules:
        return
    existing = os.environ.get("XLA_FLAGS", "")
    for token in existing.split():
        if token.startswith(_DEVICES_FLAG):
            value = token[len(_DEVICES_FLAG):]
            if not (value.isdigit() and 1 <= int(value) <= max_devices()):
                raise ValueError(f"XLA_FLAGS sets {token}: the host device count must be a whole "
                                 f"number in 1..{max_devices()}")
    os.environ["XLA_FLAGS"] = flags_for(devices or cores(), existing)


def _check_seed(args) -> None:
    """--seed in [0, 2^64 - 1] (a ValueError naming the flag and the range)."""
    if getattr(args, "seed", None) is not None:
        from .random_streams import check_seed

        check_seed(args.seed, "--seed")


class Terminated(BaseException):
    """SIGTERM, raised in the main thread so that every cleanup handler runs (temporary files
    removed, finished chunks kept) before the one-line exit."""


def _raise_terminated(signum, frame):
    raise Terminated()


@contextlib.contextmanager
def _sigterm_raises():
    """SIGTERM raises Terminated while a command runs (the previous handler is restored)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = signal.signal(signal.SIGTERM, _raise_terminated)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


def main(argv: list[str] | None = None) -> int:
    table = commands()
    parser = build_parser(table)
    args = parser.parse_args(argv)
    with _sigterm_raises():
        return _run(table, parser, args)


def _run(table, parser, args) -> int:
    try:
        _set_xla_flags(getattr(args, "devices", None))
        compile_cache.enable(compile_cache.requested_directory(args.no_compile_cache))
        check_registry_choices(parser.command_parsers[args.command], args)
        _check_seed(args)
        return table[args.command].run(args)
    except ValueError as err:  # bad input found after parsing: one clear line, exit 2
        print(f"mowr-jax {args.command}: error: {_one_line(err)}", file=sys.stderr)
        return 2
    except OSError as err:  # a file that cannot be read or written: one line, exit 1
        print(f"mowr-jax {args.command}: error: {_os_error(err)}", file=sys.stderr)
        return 1
    except (KeyboardInterrupt, Terminated) as err:  # Ctrl-C, SIGTERM: one line, the shell's
        # status for the signal (128 + its number)
        hint = " (finished chunks are kept: rerun with --resume to continue)" \
            if args.command == "run" else ""
        what = "terminated" if isinstance(err, Terminated) else "interrupted"
        print(f"mowr-jax {args.command}: {what}{hint}", file=sys.stderr)
        return 143 if isinstance(err, Terminated) else 130


def _one_line(err: Exception) -> str:
    return " ".join(str(err).split())


def _os_error(err: OSError) -> str:
    from .studies.outdir import os_problem

    where = f"{err.filename}: " if err.filename else ""
    return f"{where}{os_problem(err)}"


if __name__ == "__main__":
    sys.exit(main())
