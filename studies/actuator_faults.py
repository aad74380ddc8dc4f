"""Wheel faults: fault severity (the fraction of its command one wheel loses; 1 = a dead wheel)
x fault time, per controller, both examples. The faulty wheel and its follower are drawn
uniformly per run (fault_location). Example 2's Mecanum robot keeps full authority with three
of its four wheels; Example 1's 3-wheel omni robot needs every wheel, so its dead-wheel cells
show what an under-actuated follower does to consensus. Neither the controller nor the
observer knows the fault. 100 random teams per cell; 8 compiled simulations (4 controllers x
2 examples)."""

import math

from mowr_jax.randomize.distributions import Normal, Uniform
from mowr_jax.studies import FaultLocation, Study

STUDY = Study(
    name="actuator_faults",
    description="one faulty wheel: severity x fault time, per controller, both examples",
    grid={
        "example": (1, 2),
        "scenario": ("noise_disturbance",),
        "controller": ("paper_hosm", "twisting", "super_twisting", "smc1"),
        "fault_severity": (0.0, 0.25, 0.5, 0.75, 1.0),
        "fault_time": (0.0, 2.0, 5.0),
    },
    random={"fault_location": FaultLocation(),
            "disturbance_phase": Uniform(0.0, 2 * math.pi), "x0_offset": Normal(0.0, 0.1)},
    teams_per_cell=100,
    horizon=10.0,
)
