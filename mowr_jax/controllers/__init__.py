"""Reaching laws and the distributed equivalent control."""

from .base import AbstractReachingLaw as AbstractReachingLaw
from .equivalent import control_input as control_input
from .equivalent import desired_rate as desired_rate
from .equivalent import sliding_variable as sliding_variable
from .paper_hosm import PaperHOSM as PaperHOSM
from .pid import PID as PID
from .smc1 import SMC1 as SMC1
from .super_twisting import SuperTwisting as SuperTwisting
from .twisting import Twisting as Twisting

CONTROLLERS = {
    "paper_hosm": PaperHOSM,
    "twisting": Twisting,
    "super_twisting": SuperTwisting,
    "smc1": SMC1,
    "pid": PID,
}
"""Controller names (CLI, study files) -> reaching-law classes."""


def make_controller(name: str, **gains) -> AbstractReachingLaw:
    """Build a reaching law by name; unknown names and gains raise a clear ValueError."""
    if name not in CONTROLLERS:
        raise ValueError(f"unknown controller {name!r}; valid: {sorted(CONTROLLERS)}")
    try:
        return CONTROLLERS[name](**gains)
    except TypeError as err:
        raise ValueError(f"controller {name!r}: {err}") from None
