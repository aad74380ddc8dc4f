"""The shared matplotlib setup of every report: the Agg backend (PNG files, no display), atomic
figure writes, and one colour per controller.

A controller's colour is its class's ``colour`` class variable when it has one (the classes of
the registry ``mowr_jax.controllers.CONTROLLERS``, looked up by name, or any class or instance a
user plots); controllers without one take matplotlib's colour cycle in turn, skipping the colours
already used by class colours in the same figure.
"""

from __future__ import annotations

import itertools
import os
from collections.abc import Hashable, Iterable


def pyplot():
    """``matplotlib.pyplot`` on the non-interactive Agg backend."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def save_figure(fig, path: str, dpi: int = 100) -> str:
    """Write `fig` as PNG to `path` (through a temporary file: never a half-written PNG), close
    it, and return `path`."""
    tmp = path + ".tmp.png"
    try:
        fig.savefig(tmp, dpi=dpi, format="png")
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.remove(tmp)
        raise
    finally:
        pyplot().close(fig)
    return path


def _registry() -> dict:
    try:
        from ..controllers import CONTROLLERS
    except ImportError:  # a broken or partial install: colours from the cycle only
        return {}
    return CONTROLLERS


def class_colour(controller) -> str | None:
    """The ``colour`` class variable of a controller given by registry name, class or instance;
    None if it has none (or the name is not in the registry)."""
    if isinstance(controller, str):
        cls = _registry().get(controller)
    else:
        cls = controller if isinstance(controller, type) else type(controller)
    colour = getattr(cls, "colour", None) if cls is not None else None
    return colour if isinstance(colour, str) and colour else None


def controller_colours(controllers: Iterable[Hashable]) -> dict:
    """{controller: colour} for the controllers of one figure, in plotting order (see the
    module docstring)."""
    from matplotlib.colors import to_hex

    def hex_or_none(c):
        try:
            return to_hex(c)
        except ValueError:
            return None

    controllers = list(dict.fromkeys(controllers))
    own = {c: class_colour(c) for c in controllers}
    taken = {hex_or_none(c) for c in own.values() if c}
    cycle = pyplot().rcParams["axes.prop_cycle"].by_key()["color"]
    free = itertools.cycle([c for c in cycle if hex_or_none(c) not in taken] or cycle)
    return {c: own[c] or next(free) for c in controllers}
