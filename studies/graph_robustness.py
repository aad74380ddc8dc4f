"""Random communication graphs of 3 to 10 followers, sparse to dense (a random spanning tree
rooted at the leader plus each other edge with probability U(0, 0.8)), pinning to one or many
followers (extra pins with probability U(0, 0.5)); Example 2, 100 random teams per cell."""

import math

from mowr_jax.randomize.distributions import Normal, Uniform
from mowr_jax.studies import Study

STUDY = Study(
    name="graph_robustness",
    description="random graphs of 3-10 followers, sparse to dense, pinning one to many",
    grid={
        "example": (2,),
        "scenario": ("noise_disturbance",),
        "controller": ("paper_hosm", "super_twisting", "smc1"),
        "n_followers": (3, 4, 6, 8, 10),
    },
    random={"graph_density": Uniform(0.0, 0.8), "graph_extra_pin": Uniform(0.0, 0.5),
            "disturbance_phase": Uniform(0.0, 2 * math.pi), "x0_offset": Normal(0.0, 0.1)},
    teams_per_cell=100,
    horizon=10.0,
)
