"""Validation cell of the rare-failure estimator (issue 13, section 4); not a shipped study.

Example 1 (two 3-wheel followers), paper_hosm, a 2 s horizon. The disturbance amplitude is
uncertain: its scale is TruncatedNormal(1, 1) on [0, inf); the controller rejects up to about
4.4-6x the nominal amplitude, depending on the phases, so a team fails (misses the consensus
band at the end) with a probability near 6e-5 (plain Monte Carlo, `mowr-jax run` at the
study's 1e6 runs, seed 0: 61 failures); the phases and initial offsets are nuisance factors (13
scalar draws per run in all). `mowr-jax rare-failure tests/data/rare_validation.py` estimates
it from 12 000 runs.
"""

import math

from mowr_jax.randomize.distributions import Normal, TruncatedNormal, Uniform
from mowr_jax.studies import Study

STUDY = Study(
    name="rare_validation",
    description="rare failures: disturbance-amplitude tail of paper_hosm (Example 1, 2 s)",
    grid={"example": (1,), "scenario": ("noise_disturbance",), "controller": ("paper_hosm",)},
    random={"disturbance_amp_scale": TruncatedNormal(1.0, 1.0, 0.0, math.inf),
            "disturbance_phase": Uniform(0.0, 2 * math.pi), "x0_offset": Normal(0.0, 0.1)},
    teams_per_cell=1_000_000,
    horizon=2.0,
    seed=0,
)
