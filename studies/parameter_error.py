"""Degradation against the size of the model error: every physical parameter of every
follower's true 3-wheel robot off by up to +-size (relative), the controller and observer using
the nominal Table 1 values; 200 random teams per cell."""

import math

from mowr_jax.randomize.distributions import Normal, Uniform
from mowr_jax.studies import Study

STUDY = Study(
    name="parameter_error",
    description="degradation against the relative model-parameter error (Example 1, table1)",
    grid={
        "example": (1,),
        "scenario": ("noise_disturbance",),
        "controller": ("paper_hosm", "twisting", "super_twisting", "smc1", "pid"),
        "param_error_size": (0.0, 0.05, 0.1, 0.2, 0.3, 0.5),
    },
    random={"disturbance_phase": Uniform(0.0, 2 * math.pi), "x0_offset": Normal(0.0, 0.1)},
    teams_per_cell=200,
    horizon=10.0,
)
