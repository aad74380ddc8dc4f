"""Differentiable gain tuning (tune.py) and worst-case search (worst_case.py), for any study."""

from .gains import GainSpace as GainSpace
from .objective import Weights as Weights
from .outputs import load_gains as load_gains
from .settings import TuneResult as TuneResult
from .settings import TuneSettings as TuneSettings
from .tune import tune as tune
