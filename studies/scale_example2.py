"""The scale test of the runner: one million random teams of the benchmark workload (Example 2,
leader + 3 Mecanum followers, super-twisting observer, paper_hosm, noise + disturbance, 10 s at
1 kHz). Measures memory (bounded: metrics online, one chunk in flight, the table consolidated
part by part) and throughput against `mowr-jax bench`; see the README for the numbers."""

import math

from mowr_jax.randomize.distributions import Normal, Uniform
from mowr_jax.studies import Study

STUDY = Study(
    name="scale_example2",
    description="1 000 000 random teams of the bench workload (memory and throughput at scale)",
    grid={"example": (2,), "scenario": ("noise_disturbance",), "controller": ("paper_hosm",)},
    random={"noise_scale": Uniform(0.5, 1.5), "disturbance_phase": Uniform(0.0, 2 * math.pi),
            "x0_offset": Normal(0.0, 0.1)},
    teams_per_cell=1_000_000,
    horizon=10.0,
)
