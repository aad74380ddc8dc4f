"""Agent models: the generic integrator chain and the two robots of the paper."""

from .actuation import actuation_residual as actuation_residual
from .base import AbstractAgentModel as AbstractAgentModel
from .chain import IntegratorChain as IntegratorChain
from .mecanum4 import Mecanum4 as Mecanum4
from .omni3 import TABLE1 as TABLE1
from .omni3 import Omni3 as Omni3
from .omni3 import Omni3Params as Omni3Params

MODELS: dict[str, type[AbstractAgentModel]] = {
    c.name: c for c in (IntegratorChain, Omni3, Omni3Params, Mecanum4)}
"""Model class names -> classes; each class's ``name`` is its key and its ``parameters`` the
ordered uncertain parameters with their admissible ranges."""
