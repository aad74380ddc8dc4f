"""Randomisation layer of Monte Carlo studies: scalar distributions and random graphs.

Every sampler is a pure function of (key, static shape) and works under ``jax.vmap`` over keys;
a study gives run r the key ``jax.random.fold_in(root_key, r)``, so results do not depend on
batch size, chunking or order.
"""

from .distributions import REGISTRY as REGISTRY
from .distributions import AbstractDistribution as AbstractDistribution
from .distributions import Bernoulli as Bernoulli
from .distributions import Choice as Choice
from .distributions import Fixed as Fixed
from .distributions import LogUniform as LogUniform
from .distributions import Normal as Normal
from .distributions import RelativeError as RelativeError
from .distributions import TruncatedNormal as TruncatedNormal
from .distributions import Uniform as Uniform
from .distributions import from_dict as from_dict
from .distributions import parse as parse
from .graphs import dropout as dropout
from .graphs import graph_summary as graph_summary
from .graphs import random_topology as random_topology
from .graphs import reachable as reachable
