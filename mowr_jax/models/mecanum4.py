"""Example 2: the four-wheel Mecanum robot (paper eqs 43-56), kinematic model.

State x = [[X, Y, theta]] (world-frame pose: m, m, rad), input u = four wheel speeds [rad/s],
order front-left, front-right, rear-right, rear-left. Standard Mecanum kinematics (Lynch & Park,
Modern Robotics, eq 13.10) with a = half wheelbase, b = half track, r = wheel radius:

    r u = H [v_x, v_y, w_z]^T,   H = [[1, -1, -(a+b)], [1, 1, a+b], [1, -1, a+b], [1, 1, -(a+b)]]
    [v_x, v_y, w_z] = r H^+ u,   H^+ = 1/4 [[1, 1, 1, 1], [-1, 1, -1, 1], [-1, 1, 1, -1] / (a+b)]
    d/dt [X, Y, theta] = R(theta)^T [v_x, v_y, w_z],   R = [[c, s, 0], [-s, c, 0], [0, 0, 1]]

The paper's rotation matrix (eqs 48, 55: [[c, s], [s, c]]) has det cos 2 theta and is singular at
45 deg; the correct rotation above is used in both variants. The paper's Jacobian (eqs 54-56)
with Table 2's angles has the rotation column (a - b)/sqrt 2 in every row, so with a = b its rank
is 2 and its pseudo-inverse does not exist: variant ``paper_jacobian`` is available only for
a != b, and is rejected otherwise.

Default geometry (the paper gives none): a = 0.20 m, b = 0.15 m, r = 0.05 m, a typical 40 cm x
30 cm research platform with 10 cm wheels (a != b, so both variants are defined).
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, ArrayLike

from .._checks import check_choice, check_limit, concrete
from .._lanes import const_matvec
from ..fastmath import sincos
from .base import AbstractAgentModel

DEFAULT_GEOMETRY = dict(a=0.20, b=0.15, r=0.05)
VARIANTS = ("standard", "paper_jacobian")
_SQRT2 = float(np.sqrt(2.0))


class Mecanum4(AbstractAgentModel):
    """Four-wheel Mecanum robot; leaves a, b, r [m] and u_max [rad/s]; static ``variant``."""

    name = "mecanum4"
    parameters = {"a": "positive", "b": "positive", "r": "positive"}
    a: Array
    b: Array
    r: Array
    u_max: Array
    variant: str = eqx.field(static=True)

    def __init__(self, a: ArrayLike = DEFAULT_GEOMETRY["a"], b: ArrayLike = DEFAULT_GEOMETRY["b"],
                 r: ArrayLike = DEFAULT_GEOMETRY["r"], u_max: ArrayLike = jnp.inf,
                 variant: str = "standard"):
        self.a, self.b, self.r = jnp.asarray(a), jnp.asarray(b), jnp.asarray(r)
        self.u_max = jnp.asarray(u_max)
        self.variant = variant

    def __check_init__(self):
        check_choice("Mecanum4.variant", self.variant, VARIANTS)
        self.check_parameters()
        check_limit("Mecanum4.u_max", self.u_max)
        if self.variant == "paper_jacobian":
            a, b = concrete(self.a), concrete(self.b)
            if a is not None and b is not None and np.any(np.isclose(a, b, rtol=1e-9, atol=0)):
                raise ValueError(
                    f"Mecanum4 variant 'paper_jacobian' needs a != b (its rotation column is "
                    f"(a - b)/sqrt 2, rank 2 at a = b), got a = {a}, b = {b}; use variant "
                    f"'standard' or different a, b"
                )

    @property
    def order(self) -> int:
        return 1

    @property
    def n_channels(self) -> int:
        return 3

    @property
    def n_inputs(self) -> int:
        return 4

    def drift(self, x):
        return jnp.zeros_like(x[0])

    def body_twist(self, u):
        """[v_x, v_y, w_z] in the body frame (m/s, m/s, rad/s) from the wheel speeds u (M,)."""
        if self.variant == "standard":  # r H^+ u, H^+ of the module docstring, written out
            # (shared partial sums; this runs for plant and observer model every sample)
            quarter_r = 0.25 * self.r
            fl_fr, rr_rl = u[0] + u[1], u[2] + u[3]
            fr_fl, rl_rr = u[1] - u[0], u[3] - u[2]
            return jnp.stack([quarter_r * (fl_fr + rr_rl), quarter_r * (fr_fl + rl_rr),
                              quarter_r / (self.a + self.b) * (fr_fl - rl_rr)])
        # paper: -(r / sqrt 2) diag(1/2, 1/2, 1/(4 q^2)) Wp^T u with Wp = WS + q WQ
        q = (self.a - self.b) / _SQRT2
        return (-self.r / _SQRT2) * (0.5 * const_matvec(_WS.T, u)
                                     + const_matvec(_WQ.T, u) / (4.0 * q))

    def wheel_speeds(self, twist):
        """Inverse kinematics: the wheel speeds u (rad/s) that produce the body twist (3,)."""
        if self.variant == "standard":  # H twist / r, H of the module docstring, written out
            minus, plus = twist[0] - twist[1], twist[0] + twist[1]
            turn = (self.a + self.b) * twist[2]
            inv_r = 1.0 / self.r
            return jnp.stack([(minus - turn) * inv_r, (plus + turn) * inv_r,
                              (minus + turn) * inv_r, (plus - turn) * inv_r])
        q = (self.a - self.b) / _SQRT2
        return (-_SQRT2 / self.r) * (const_matvec(_WS, twist) + q * const_matvec(_WQ, twist))

    def apply_input(self, x, u):
        """World-frame pose rates R(theta)^T (body twist)."""
        return _rotate(x[0, 2], self.body_twist(u), transpose=True)

    def right_inverse(self, x, w):
        """Wheel speeds for the world-frame pose rates w: body twist R(theta) w, then H / r."""
        return self.wheel_speeds(_rotate(x[0, 2], w, transpose=False))


def _rotate(theta, v, transpose: bool):
    """R(theta) v or R(theta)^T v, R = [[c, s, 0], [-s, c, 0], [0, 0, 1]], written out."""
    # sincos: vectorisable arithmetic (jnp.cos/sin are scalar libm calls on XLA CPU, see
    # fastmath.py). The barrier materialises cos/sin once: otherwise XLA fuses them into every
    # broadcast consumer below and recomputes them per output element (measured 5x slower).
    s, c = jax.lax.optimization_barrier(sincos(theta))
    if transpose:
        return jnp.stack([c * v[0] - s * v[1], s * v[0] + c * v[1], v[2]])
    return jnp.stack([c * v[0] + s * v[1], c * v[1] - s * v[0], v[2]])


# Constant pieces of the paper's Jacobian (eqs 54-56), split so that the per-team leaves a, b
# and r enter only as scalar factors. (The standard variant is written out above.)
_WS = (_SQRT2 / 2) * np.array([[1.0, 1, 0], [1, -1, 0], [-1, -1, 0], [-1, 1, 0]])
_WQ = np.array([[0.0, 0, 1], [0, 0, 1], [0, 0, 1], [0, 0, 1]])
