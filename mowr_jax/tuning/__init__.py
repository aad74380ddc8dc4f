"""Differentiable gain tuning (tune.py) and worst-case search (worst_case.py)."""

from .gains import GainSpace as GainSpace
from .objective import Weights as Weights
from .tune import TuneResult as TuneResult
from .tune import TuneSettings as TuneSettings
from .tune import load_gains as load_gains
from .tune import tune as tune
