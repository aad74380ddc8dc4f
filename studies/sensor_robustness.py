"""Sensor bias x quantisation: every follower's measurement of each state and channel carries
a constant bias drawn from U(-b, b) per run, and is rounded to multiples of the resolution q
(state units: m and rad for Example 2's poses, m/s and rad/s for Example 1's velocities), on
top of the scenario's white noise; per controller, both examples, 100 random teams per cell;
6 compiled simulations (3 controllers x 2 examples)."""

import math

from mowr_jax.randomize.distributions import Normal, Uniform
from mowr_jax.studies import Study

STUDY = Study(
    name="sensor_robustness",
    description="constant measurement bias x quantisation, per controller, both examples",
    grid={
        "example": (1, 2),
        "scenario": ("noise_disturbance",),
        "controller": ("paper_hosm", "super_twisting", "smc1"),
        "sensor_bias_size": (0.0, 0.01, 0.02, 0.05),
        "sensor_resolution": (0.0, 0.001, 0.005, 0.01, 0.02),
    },
    random={"disturbance_phase": Uniform(0.0, 2 * math.pi), "x0_offset": Normal(0.0, 0.1)},
    teams_per_cell=100,
    horizon=10.0,
)
