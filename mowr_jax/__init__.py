"""mowr_jax: batched, differentiable simulation of observer-based distributed sliding-mode
consensus control of omnidirectional robot teams (JAX).

Typical use::

    import mowr_jax as mj
    spec = mj.examples.example_spec(2, "noise_disturbance", "super_twisting")
    teams = mj.broadcast_team(mj.examples.build_team(spec), 256)
    result = mj.simulate(teams, mj.examples.default_config(2))
    result.metrics["consensus_time"]  # (256,) seconds

No module sets XLA flags or global JAX options on import.
"""

from . import controllers as controllers
from . import examples as examples
from . import graph as graph
from . import models as models
from . import observers as observers
from . import random_streams as random_streams
from . import switching as switching
from .disturbance import Disturbance as Disturbance
from .engine import SimConfig as SimConfig
from .engine import SimResult as SimResult
from .engine import Status as Status
from .engine import Team as Team
from .engine import broadcast_team as broadcast_team
from .engine import make_team as make_team
from .engine import simulate as simulate
from .engine import stack_teams as stack_teams
from .graph import Topology as Topology
from .leader import LeaderReference as LeaderReference
from .metrics import METRIC_NAMES as METRIC_NAMES

__version__ = "0.1.0"
