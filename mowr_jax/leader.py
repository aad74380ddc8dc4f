"""The leader (eqs 4, 6): a reference generator known in closed form.

Per channel, ``x0[0](t) = p0 + slope t + amp sin(omega t + phase)`` and ``x0[l]`` is its l-th
time derivative, so one parametrisation covers the constant (slope = amp = 0), ramp (amp = 0)
and sinusoid profiles, and mixtures, with every number a per-team leaf. The leader's input of
eq 4 is ``r(t) = d/dt x0[rho-1](t)``. Units are those of the state channel (e.g. m/s for the
3-wheel robot's velocities, m or rad for the Mecanum pose).
"""

from __future__ import annotations

import equinox as eqx
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, ArrayLike, Float

from ._checks import check_finite, check_nonnegative
from ._lanes import const_rows


class LeaderReference(eqx.Module):
    """Leaves p0, slope, amp, omega [rad/s], phase [rad], each of shape (C,)."""

    p0: Array
    slope: Array
    amp: Array
    omega: Array
    phase: Array

    def __init__(self, p0: ArrayLike, slope: ArrayLike = 0.0, amp: ArrayLike = 0.0,
                 omega: ArrayLike = 0.0, phase: ArrayLike = 0.0):
        p0 = jnp.asarray(p0, dtype=float)
        like = lambda v: jnp.broadcast_to(jnp.asarray(v, dtype=p0.dtype), p0.shape)
        self.p0, self.slope, self.amp = p0, like(slope), like(amp)
        self.omega, self.phase = like(omega), like(phase)

    def __check_init__(self):
        for name in ("p0", "slope", "amp", "phase"):
            check_finite(f"LeaderReference.{name}", getattr(self, name))
        check_nonnegative("LeaderReference.omega", self.omega)

    @classmethod
    def constant(cls, p0: ArrayLike) -> LeaderReference:
        return cls(p0)

    @classmethod
    def ramp(cls, p0: ArrayLike, slope: ArrayLike) -> LeaderReference:
        return cls(p0, slope=slope)

    @classmethod
    def sinusoid(cls, p0: ArrayLike, amp: ArrayLike, omega: ArrayLike,
                 phase: ArrayLike = 0.0) -> LeaderReference:
        return cls(p0, amp=amp, omega=omega, phase=phase)

    def derivatives(self, t, rho: int, sin_cos=None) -> Float[Array, "rho+1 C"]:
        """[x0, x0', ..., x0^(rho)] at time t, shape (rho + 1, C).

        ``sin_cos`` = (sin, cos) of (omega t + phase) if the caller tracks them (the engine
        advances them by a rotation recurrence instead of calling sin every sample)."""
        s, c = (jnp.sin(self.omega * t + self.phase), jnp.cos(self.omega * t + self.phase)) \
            if sin_cos is None else sin_cos
        # Row l: p0 [l=0] + slope (t [l=0] + [l=1]) + amp omega^l cycle_l(s, c), where
        # d^l/dt^l sin(th) cycles through sin, cos, -sin, -cos. Built by broadcasting constant
        # row vectors (no stack of computed rows: slow in XLA CPU loops).
        L = np.arange(rho + 1)
        row = lambda values: const_rows(values, self.p0[None])
        power = self.omega[None] ** row(L.astype(float))
        cycle = row(np.array([1.0, 0, -1, 0])[L % 4]) * s[None] \
            + row(np.array([0.0, 1, 0, -1])[L % 4]) * c[None]
        first, second = row(L == 0), row(L == 1)
        return (self.p0[None] * first + self.slope[None] * (t * first + second)
                + self.amp[None] * power * cycle)
