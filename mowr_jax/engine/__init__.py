"""The batched sampled-data engine."""

from .config import SimConfig as SimConfig
from .simulate import SimResult as SimResult
from .simulate import simulate as simulate
from .simulate import simulate_async as simulate_async
from .simulate import simulate_chunk as simulate_chunk
from .solvers import SOLVERS as SOLVERS
from .status import Status as Status
from .team import Team as Team
from .team import broadcast_team as broadcast_team
from .team import make_team as make_team
from .team import stack_teams as stack_teams
from .team import take_teams as take_teams
