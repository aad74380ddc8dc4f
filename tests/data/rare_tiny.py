"""A small rare-failure cell for the tests (not a shipped study): rare_validation's cell with a
1 s horizon and a wider amplitude distribution, so that P(fail) is about 1e-2."""

import math

from mowr_jax.randomize.distributions import Normal, TruncatedNormal, Uniform
from mowr_jax.studies import Study

STUDY = Study(
    name="rare_tiny",
    description="rare failures, test cell: disturbance-amplitude tail of paper_hosm",
    grid={"example": (1,), "scenario": ("noise_disturbance",), "controller": ("paper_hosm",)},
    random={"disturbance_amp_scale": TruncatedNormal(1.0, 1.6, 0.0, math.inf),
            "disturbance_phase": Uniform(0.0, 2 * math.pi), "x0_offset": Normal(0.0, 0.1)},
    teams_per_cell=8192,
    horizon=1.0,
    seed=0,
)
