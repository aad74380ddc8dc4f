"""Consensus success probability over a grid of measurement-noise sigma x disturbance
amplitude, per controller (Example 2, Mecanum robots), 100 random teams per cell."""

import math

from mowr_jax.randomize.distributions import Normal, RelativeError, Uniform
from mowr_jax.studies import Study

STUDY = Study(
    name="noise_disturbance_map",
    description="success probability over noise sigma x disturbance amplitude, per controller",
    grid={
        "example": (2,),
        "scenario": ("noise_disturbance",),
        "controller": ("paper_hosm", "twisting", "super_twisting", "smc1", "pid"),
        "noise_sigma": (0.0, 0.002, 0.005, 0.01, 0.02),
        "disturbance_amp": (0.0, 0.05, 0.1, 0.2, 0.4),
    },
    random={"disturbance_phase": Uniform(0.0, 2 * math.pi), "param_error": RelativeError(0.05),
            "x0_offset": Normal(0.0, 0.1)},
    teams_per_cell=100,
    horizon=10.0,
)
