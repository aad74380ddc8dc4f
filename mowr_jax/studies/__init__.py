"""Monte Carlo studies: definitions, per-run sampling, the chunked, resumable runner and the
result table."""

from .definition import Study as Study
from .definition import available_studies as available_studies
from .definition import load_study as load_study
from .runner import run_study as run_study
from .table import read_table as read_table
