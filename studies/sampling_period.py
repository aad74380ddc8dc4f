"""Chattering metrics and steady-state accuracy against the sampling period T_s, per
controller (Example 1, table1), 100 random teams per cell. Second-order sliding modes keep
|z| = O(Ts^2), first-order ones O(Ts) (notes §2)."""

import math

from mowr_jax.randomize.distributions import Normal, Uniform
from mowr_jax.studies import Study

STUDY = Study(
    name="sampling_period",
    description="chattering and steady-state accuracy against T_s, per controller",
    grid={
        "example": (1,),
        "scenario": ("noise_disturbance",),
        "controller": ("paper_hosm", "twisting", "super_twisting", "smc1", "pid"),
        "Ts": (0.0005, 0.001, 0.002, 0.004),
    },
    random={"disturbance_phase": Uniform(0.0, 2 * math.pi), "x0_offset": Normal(0.0, 0.1)},
    teams_per_cell=100,
    horizon=10.0,
)
