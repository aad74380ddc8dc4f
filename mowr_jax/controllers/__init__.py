"""Distributed control protocols: the paper's reaching laws through the distributed equivalent
control, and the linear consensus baseline."""

from .base import AbstractReachingLaw as AbstractReachingLaw
from .equivalent import control_input as control_input
from .equivalent import desired_rate as desired_rate
from .equivalent import sliding_variable as sliding_variable
from .linear_consensus import LinearConsensus as LinearConsensus
from .paper_hosm import PaperHOSM as PaperHOSM
from .pid import PID as PID
from .protocol import AbstractProtocol as AbstractProtocol
from .protocol import Inbox as Inbox
from .protocol import Outbox as Outbox
from .smc1 import SMC1 as SMC1
from .super_twisting import SuperTwisting as SuperTwisting
from .twisting import Twisting as Twisting

CONTROLLERS: dict[str, type[AbstractProtocol]] = {
    c.name: c for c in (PaperHOSM, Twisting, SuperTwisting, SMC1, PID, LinearConsensus)}
"""Controller names (CLI, study files) -> protocol classes; each class's ``name`` is its key."""


def make_controller(name: str, **gains) -> AbstractProtocol:
    """Build a controller by name; unknown names and gains raise a clear ValueError."""
    if name not in CONTROLLERS:
        raise ValueError(f"unknown controller {name!r}; valid: {sorted(CONTROLLERS)}")
    try:
        return CONTROLLERS[name](**gains)
    except TypeError as err:
        raise ValueError(f"controller {name!r}: {err}") from None
