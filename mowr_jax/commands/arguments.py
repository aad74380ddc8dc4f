"""What the command modules share: the ``Command`` record, argument types and option groups,
and choices read from a registry after the XLA flags are set.

Nothing here imports jax: ``mowr_jax.cli`` builds the whole parser and parses before any
command module imports jax. A registry whose module imports jax (the controllers) is therefore
not read while parsing: ``RegistryChoice`` stores the value as given, ``check_registry_choices``
(called by the CLI once the flags are set) rejects an unknown name in one line naming the valid
ones, and ``Parser`` reads the registry only to format a usage or help text (the CLI exits
right after), so ``--help`` lists the names as ``choices`` would.
"""

from __future__ import annotations

import argparse
import dataclasses
from collections.abc import Callable


@dataclasses.dataclass(frozen=True)
class Command:
    """One subcommand: its name, its one-line ``help`` in ``mowr-jax --help``, its
    ``description`` in ``mowr-jax NAME --help``, the function adding its arguments to its
    parser, and the function running it on the parsed arguments (returns the exit status)."""

    name: str
    help: str
    description: str
    add_arguments: Callable[[argparse.ArgumentParser], None]
    run: Callable[[argparse.Namespace], int]


def positive_int(text: str) -> int:
    """argparse type: a whole number >= 1."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a whole number >= 1, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected a whole number >= 1, got {value}")
    return value


def path_arg(text: str) -> str:
    """argparse type of a file or directory option: a non-empty path (an empty --out used to
    fall back silently on the default)."""
    if not text.strip():
        raise argparse.ArgumentTypeError(f"expected a path, got {text!r}")
    return text


def probability(text: str) -> float:
    """argparse type: a number in the open interval (0, 1) (--eps, --delta)."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number in (0, 1), got {text!r}") from None
    if not 0 < value < 1:  # NaN fails too
        raise argparse.ArgumentTypeError(f"expected a number in (0, 1), got {text}")
    return value


def seconds(text: str) -> float:
    """argparse type: a finite number of seconds >= 0 (bench --min-time)."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number of seconds >= 0, got {text!r}") \
            from None
    if not 0 <= value < float("inf"):  # NaN fails too
        raise argparse.ArgumentTypeError(f"expected a finite number of seconds >= 0, got {text}")
    return value


MAX_TEAMS = 2**32
"""The most teams of one command: team i's key is fold_in(root, i), i a 32-bit word."""


def team_count(text: str) -> int:
    """argparse type of --teams: a whole number in 1..2^32."""
    value = positive_int(text)
    if value > MAX_TEAMS:
        raise argparse.ArgumentTypeError(f"expected a whole number in 1..2^32 (a team's index "
                                         f"is folded into its 32-bit key), got {value}")
    return value


def max_devices() -> int:
    """The largest --devices accepted: max(64, 4 x cores). On CPU, --devices becomes XLA's host
    device count (set before jax starts), and XLA spends minutes or hangs creating absurd counts;
    beyond the local devices jax has, the engine refuses the count once jax runs."""
    from ..xla_flags import cores

    return max(64, 4 * cores())


def device_count(text: str) -> int:
    """argparse type of --devices: a whole number in 1..max_devices()."""
    from ..xla_flags import cores

    value = positive_int(text)
    if value > max_devices():
        raise argparse.ArgumentTypeError(
            f"expected a whole number in 1..{max_devices()} (at most max(64, 4 x {cores()} "
            f"cores) host devices), got {value}")
    return value


def seed_int(text: str) -> int:
    """argparse type of --seed: a whole number (its range, 0..2^64 - 1, is checked with
    ``random_streams.check_seed`` once jax may be imported)."""
    try:
        return int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a whole number in [0, 2^64 - 1], got "
                                         f"{text!r}") from None


def add_device_options(p: argparse.ArgumentParser) -> None:
    """--devices and --float64 (simulate, run, bench)."""
    from ..xla_flags import cores

    p.add_argument("--devices", type=device_count, default=None, metavar="N",
                   help="number of local devices to split the teams over (CPU: host devices, "
                        f"one per core; default one per core, {cores()} here; at most "
                        f"{max_devices()})")
    p.add_argument("--float64", action="store_true", help="simulate in float64 (slower)")


def add_cell_options(p: argparse.ArgumentParser) -> None:
    """The study cell and horizon of `tune` and `worst-case`."""
    p.add_argument("--example", type=int, choices=(1, 2), default=None,
                   help="study cell's example, if the study has several")
    p.add_argument("--scenario", choices=("clean", "noise", "noise_disturbance"),
                   default=None, help="study cell's scenario, if the study has several")
    p.add_argument("--cell", action="append", default=[], type=cell_value, metavar="KEY=VALUE",
                   help="select the study cell by a column value (repeatable), e.g. "
                        "--cell n=5 --cell controller=smc1; numbers are read as numbers")
    p.add_argument("--horizon", type=float, default=5.0,
                   help="simulated seconds per run (default 5)")


def cell_value(text: str) -> tuple[str, object]:
    """KEY=VALUE of --cell, the value as an int, a float or a string."""
    key, sep, value = text.partition("=")
    if not sep or not key.strip():
        raise argparse.ArgumentTypeError(f"expected KEY=VALUE, got {text!r}")
    for cast in (int, float):
        try:
            return key.strip(), cast(value)
        except ValueError:
            pass
    return key.strip(), value


def cell_filter(args) -> dict:
    """The column values of --cell (and --example / --scenario) as one dict."""
    where = dict(args.cell)
    for name in ("example", "scenario"):
        if getattr(args, name, None) is not None:
            where[name] = getattr(args, name)
    return where


def controller_names() -> tuple[str, ...]:
    """The names of the controller registry ``mowr_jax.controllers.CONTROLLERS`` (imports
    jax: call it only after the XLA flags are set, or when about to exit)."""
    from ..controllers import CONTROLLERS

    return tuple(CONTROLLERS)


class RegistryChoice(argparse.Action):
    """An option whose valid values are the names of a registry, read on use (see the module
    docstring). ``names``: a function returning the valid names."""

    def __init__(self, option_strings, dest, names: Callable[[], tuple[str, ...]], **kwargs):
        super().__init__(option_strings, dest, **kwargs)
        self.names = names

    def __call__(self, parser, namespace, values, option_string=None):
        setattr(namespace, self.dest, values)

    def check(self, value) -> None:
        """ValueError in argparse's own words if `value` is not a registry name."""
        names = self.names()
        if value not in names:
            raise ValueError(f"argument {'/'.join(self.option_strings)}: invalid choice: "
                             f"{value!r} (choose from {', '.join(map(repr, names))})")


class Parser(argparse.ArgumentParser):
    """An ArgumentParser that fills the choices of its ``RegistryChoice`` options from their
    registries before formatting a usage or help text (and only then)."""

    def _fill_registry_choices(self) -> None:
        for action in self._actions:
            if isinstance(action, RegistryChoice) and action.choices is None:
                action.choices = action.names()

    def format_usage(self) -> str:
        self._fill_registry_choices()
        return super().format_usage()

    def format_help(self) -> str:
        self._fill_registry_choices()
        return super().format_help()


def check_registry_choices(parser: argparse.ArgumentParser, args: argparse.Namespace) -> None:
    """Check every ``RegistryChoice`` option of `parser` (a command's parser) against its
    registry; a ValueError for the first unknown name."""
    for action in parser._actions:
        if isinstance(action, RegistryChoice):
            action.check(getattr(args, action.dest))
