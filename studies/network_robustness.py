"""Communication delay x link dropout, per protocol and reaching law: every link (edges and
the leader's pin) delivers its packet d samples late (d = 0..40 ms at Ts = 1 ms) and loses it
with probability p in each sample (the receiver then does without that neighbour); Example 2
(three Mecanum robots) with the leader moving on a circle of radius 0.5 m at 0.5 rad/s (a
static leader would hide what a delay does to tracking), 100 random teams per cell. One static
maximum delay (40) in every cell, so the cells of one controller share one compiled simulation
(five in all)."""

import math

from mowr_jax.randomize.distributions import Normal, Uniform
from mowr_jax.studies import Study, link_delay

STUDY = Study(
    name="network_robustness",
    description="uniform link delay x link dropout, per protocol (Example 2, mecanum4, "
                "circling leader)",
    grid={
        "example": (2,),
        "scenario": ("noise_disturbance",),
        "controller": ("paper_hosm", "twisting", "super_twisting", "smc1", "linear_consensus"),
        "link_delay": link_delay((0, 2, 5, 10, 20, 40), max_delay=40),
        "link_dropout_p": (0.0, 0.1, 0.3),
    },
    base={"leader": {"p0": (2.0, 2.0, 2.0), "amp": (0.5, 0.5, 0.0), "omega": (0.5, 0.5, 0.0),
                     "phase": (0.0, math.pi / 2, 0.0)}},
    random={"disturbance_phase": Uniform(0.0, 2 * math.pi), "x0_offset": Normal(0.0, 0.1)},
    teams_per_cell=100,
    horizon=10.0,
)
