"""Agent models: the generic integrator chain and the two robots of the paper."""

from .base import AbstractAgentModel as AbstractAgentModel
from .chain import IntegratorChain as IntegratorChain
from .mecanum4 import Mecanum4 as Mecanum4
from .omni3 import TABLE1 as TABLE1
from .omni3 import Omni3 as Omni3
from .omni3 import Omni3Params as Omni3Params
