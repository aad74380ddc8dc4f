"""The paper's claims (notes §7) at scale: five controllers x three scenarios x both examples,
1000 random teams per cell: random graphs (a random spanning tree plus extra edges), 10 %
model-parameter errors of every follower's plant, random disturbance phases and strengths,
noise level and initial conditions."""

import math

from mowr_jax.randomize.distributions import Normal, RelativeError, Uniform
from mowr_jax.studies import Study

STUDY = Study(
    name="paper_claims",
    description="the paper's claims at scale: 5 controllers x 3 scenarios x 2 examples",
    grid={
        "example": (1, 2),
        "scenario": ("clean", "noise", "noise_disturbance"),
        "controller": ("paper_hosm", "twisting", "super_twisting", "smc1", "pid"),
    },
    random={
        "noise_scale": Uniform(0.5, 1.5),
        "disturbance_amp_scale": Uniform(0.5, 1.0),
        "disturbance_phase": Uniform(0.0, 2 * math.pi),
        "param_error": RelativeError(0.1),
        "x0_offset": Normal(0.0, 0.1),
        "graph_density": Uniform(0.0, 0.5),
        "graph_extra_pin": Uniform(0.0, 0.3),
    },
    teams_per_cell=1000,
    horizon=10.0,
    Ts=1e-3,
    seed=0,
)
