"""State observers: the paper's eq 14 and two sliding-mode observers with output injection."""

from .base import AbstractObserver as AbstractObserver
from .paper import PaperObserver as PaperObserver
from .smo import SlidingModeObserver as SlidingModeObserver
from .sto import SuperTwistingObserver as SuperTwistingObserver

OBSERVERS: dict[str, type[AbstractObserver]] = {
    c.name: c for c in (PaperObserver, SlidingModeObserver, SuperTwistingObserver)}
"""Observer names (CLI, study files) -> classes; each class's ``name`` is its key."""


def make_observer(name: str, **gains) -> AbstractObserver:
    """Build an observer by name; unknown names and gains raise a clear ValueError."""
    if name not in OBSERVERS:
        raise ValueError(f"unknown observer {name!r}; valid: {sorted(OBSERVERS)}")
    try:
        return OBSERVERS[name](**gains)
    except TypeError as err:
        raise ValueError(f"observer {name!r}: {err}") from None
