"""Monte Carlo studies: definitions, per-run sampling, the chunked, resumable runner and the
result table."""

from .builtin_factors import DisturbanceAmpScale as DisturbanceAmpScale
from .builtin_factors import DisturbanceOmega as DisturbanceOmega
from .builtin_factors import DisturbancePhase as DisturbancePhase
from .builtin_factors import GainScale as GainScale
from .builtin_factors import InitialOffset as InitialOffset
from .builtin_factors import LeaderAmpScale as LeaderAmpScale
from .builtin_factors import LeaderOffset as LeaderOffset
from .builtin_factors import LinkDropout as LinkDropout
from .builtin_factors import NoiseScale as NoiseScale
from .builtin_factors import ParameterError as ParameterError
from .builtin_factors import RandomGraph as RandomGraph
from .catalog import available_studies as available_studies
from .catalog import load_study as load_study
from .catalog import notebook_path as notebook_path
from .definition import Study as Study
from .factors import AbstractRandomFactor as AbstractRandomFactor
from .factors import GridFactor as GridFactor
from .factors import RandomFactor as RandomFactor
from .runner import run_study as run_study
from .table import read_table as read_table
