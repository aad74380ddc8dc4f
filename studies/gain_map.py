"""The gain trade-off front: super-twisting k1 x k2 scaled around the defaults against
consensus time and chattering (Example 2), 100 random teams per cell."""

import math

from mowr_jax.randomize.distributions import Normal, Uniform
from mowr_jax.studies import Study

STUDY = Study(
    name="gain_map",
    description="super-twisting k1 x k2 grid: consensus time vs chattering",
    grid={
        "example": (2,),
        "scenario": ("noise_disturbance",),
        "controller": ("super_twisting",),
        "k1_scale": (0.25, 0.5, 1.0, 2.0, 4.0),
        "k2_scale": (0.25, 0.5, 1.0, 2.0, 4.0),
    },
    random={"disturbance_phase": Uniform(0.0, 2 * math.pi), "x0_offset": Normal(0.0, 0.1)},
    teams_per_cell=100,
    horizon=10.0,
)
