"""Team size 3 to 100: Example 2's Mecanum robots on random sparse graphs (a random spanning
tree rooted at the leader plus extra edges, 2 to 4 follower in-edges per follower on average,
every run its own graph), the main controllers, noise and disturbance. Teams of 10 followers or
more run in the swarm layout (SimConfig(path='auto'), engine/swarm.py); the README reports the
wall time, memory, and how consensus time and success scale with N."""

import math

from mowr_jax.randomize.distributions import Normal, Uniform
from mowr_jax.studies import Study

STUDY = Study(
    name="swarm_scale",
    description="team sizes 3-100 on random sparse graphs (mean in-degree 2-4), main controllers",
    grid={
        "example": (2,),
        "scenario": ("noise_disturbance",),
        "controller": ("paper_hosm", "super_twisting", "smc1"),
        "n_followers": (3, 10, 30, 100),
    },
    random={"graph_in_degree": Uniform(2.0, 4.0), "graph_extra_pin": Uniform(0.0, 0.05),
            "disturbance_phase": Uniform(0.0, 2 * math.pi), "x0_offset": Normal(0.0, 0.1)},
    teams_per_cell=500,
    horizon=10.0,
)
