"""Actuator faults of each follower's wheels (docs/semantics.md, "Actuators").

From the fault time of follower i on (samples with t_k >= time[i]), input m delivers
``effectiveness[i, m]`` times what the plant receives (loss of effectiveness; 0 = a dead wheel)
or, where ``stuck[i, m] = 1``, stays at what it delivered in the last sample before the fault.
The controller and the observer do not know the fault. The plant's own input limit is the
``u_max`` of each follower's plant model (always applied by the plant).
"""

from __future__ import annotations

import equinox as eqx
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, ArrayLike, Float

from ._checks import concrete


class ActuatorFaults(eqx.Module):
    time: Float[Array, " N"]
    """Fault time of each follower [s]; +inf = never."""
    effectiveness: Float[Array, "N M"]
    """Fraction of its input each wheel delivers once faulty, in [0, 1] (1 = healthy)."""
    stuck: Float[Array, "N M"]
    """1 where the wheel sticks at its last healthy input once faulty, else 0."""
    sticks: bool = eqx.field(static=True)
    """Static: the stuck-wheel code is in the loop (it carries each wheel's last healthy input).
    Set when ``stuck`` is given as nonzero numbers, or explicitly (a study that draws stuck
    wheels per run builds its base team with ``sticks=True``), like ``Topology.drops``."""

    def __init__(self, n_followers: int, n_inputs: int, *, time: ArrayLike = jnp.inf,
                 effectiveness: ArrayLike = 1.0, stuck: ArrayLike = 0.0,
                 sticks: bool | None = None):
        self.time = jnp.broadcast_to(jnp.asarray(time, dtype=float), (n_followers,))
        self.effectiveness = jnp.broadcast_to(jnp.asarray(effectiveness, dtype=float),
                                              (n_followers, n_inputs))
        self.stuck = jnp.broadcast_to(jnp.asarray(stuck, dtype=float), (n_followers, n_inputs))
        if sticks is None:
            s = concrete(self.stuck)
            sticks = s is None or bool(np.any(s != 0))
        self.sticks = bool(sticks)

    def __check_init__(self):
        t, e, s = (concrete(v) for v in (self.time, self.effectiveness, self.stuck))
        if t is not None and np.any(np.isnan(t)):
            raise ValueError(f"ActuatorFaults.time must be a time in s or inf (never), got {t}")
        if e is not None and not np.all((e >= 0) & (e <= 1)):
            raise ValueError(f"ActuatorFaults.effectiveness must be in [0, 1], got "
                             f"{np.unique(e).tolist()[:6]}")
        if s is not None and not np.all((s == 0) | (s == 1)):
            raise ValueError(f"ActuatorFaults.stuck must be 0 or 1, got {np.unique(s).tolist()[:6]}")
        if s is not None and np.any(s != 0) and not self.sticks:
            raise ValueError("ActuatorFaults.stuck is nonzero but the static flag sticks is "
                             "False (build it with sticks=True)")

    @classmethod
    def single(cls, n_followers: int, n_inputs: int, *, follower: int, wheel: int, time: float,
               effectiveness: float = 0.0, stuck: bool = False) -> ActuatorFaults:
        """One faulty wheel of one follower from ``time`` on (dead by default)."""
        eff = np.ones((n_followers, n_inputs))
        stk = np.zeros((n_followers, n_inputs))
        eff[follower, wheel] = effectiveness
        stk[follower, wheel] = float(stuck)
        t = np.full(n_followers, np.inf)
        t[follower] = time
        return cls(n_followers, n_inputs, time=t, effectiveness=eff, stuck=stk)
