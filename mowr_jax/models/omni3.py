"""Example 1: the three-wheel omnidirectional robot (paper eqs 38-42, Table 1).

State x = [[v, v_n, w]] (body-frame velocities: m/s, m/s, rad/s), input u = three motor
voltages [V]. The model, from the Porto group's robots (Oliveira et al. 2008; Conceicao et al.
2006), with armature inductance neglected and K_v = K_t, wheels at +-delta and radius b:

    dx/dt = A x + B u + K sgn(x)
    c = l K_t / (R_a r),  e = l^2 K_t^2 / (R_a r^2)
    A = -diag(1.5 e / M + B_v / M,  1.5 e / M + B_vn / M,  3 b^2 e / I_n + B_w / I_n)
    B = c [[-cos d / M, 0, cos d / M], [sin d / M, -1 / M, sin d / M], [b / I_n, b / I_n, b / I_n]]
    K = -diag(C_v / M, C_vn / M, C_w / I_n)

This agrees with the paper's Gamma_1, Gamma_2, A_1..A_3 of eq 40; the paper's Gamma_3 is
dimensionally inconsistent and is replaced by (3 b^2 l^2 K_t^2 + R_a r^2 B_w) / (R_a r^2 I_n).
The printed matrices of eq 42 are not derivable from Table 1; they are kept as the preset
``paper_eq42`` with B32 = 5.56 (printed 0.51: row 3 must be uniform for identical wheels).
"""

from __future__ import annotations

from typing import ClassVar

import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, ArrayLike, Float

from .._checks import check_finite, check_limit
from .base import PARAMETER_RANGES, AbstractAgentModel, matvec

TABLE1 = dict(
    M=1.5, In=0.025, b=0.1, delta=np.pi / 6, Bv=2.0, Bvn=1.5, Bw=0.024, Cv=1.2, Cvn=0.8,
    Cw=0.0035, Ra=1.66, r=0.035, l=19.0, Kt=0.0059,
)
"""Table 1 of the paper (SI units; l is the gear reduction 19:1, delta = 30 deg)."""


class Omni3(AbstractAgentModel):
    """Three-wheel omni robot in matrix form: dx/dt = A x + B u + K sgn(x).

    Leaves: ``A`` (3,) and ``K`` (3,) diagonals, ``B`` (3, 3), ``B_inv`` (3, 3), ``u_max`` ().
    ``B_inv`` is derived from ``B`` at construction (not a parameter): a ``B`` perturbed with
    ``eqx.tree_at`` keeps the old ``B_inv``, which ``make_team``'s actuation check then reports.
    """

    name = "omni3"
    parameters = {"A": "real", "B": "real", "K": "real"}  # B must also stay invertible

    A: Float[Array, 3]
    B: Float[Array, "3 3"]
    K: Float[Array, 3]
    B_inv: Float[Array, "3 3"]
    u_max: Array

    def __init__(self, A: ArrayLike, B: ArrayLike, K: ArrayLike, u_max: ArrayLike = jnp.inf,
                 B_inv: ArrayLike | None = None):
        self.A = jnp.asarray(A)
        self.B = jnp.asarray(B)
        self.K = jnp.asarray(K)
        self.B_inv = inverse3(self.B) if B_inv is None else jnp.asarray(B_inv)
        self.u_max = jnp.asarray(u_max)

    def __check_init__(self):
        self.check_parameters()
        check_finite("Omni3.B_inv (B must be invertible)", self.B_inv)
        check_limit("Omni3.u_max", self.u_max)

    @classmethod
    def paper_eq42(cls, u_max: ArrayLike = jnp.inf) -> Omni3:
        """The matrices printed in eq 42, with B32 corrected from 0.51 to 5.56."""
        return cls(
            A=[-3.63, -3.51, -5.69],
            B=[[-0.47, 0.0, 0.47], [0.25, -0.51, 0.25], [5.56, 5.56, 5.56]],
            K=[-0.98, -1.05, -6.06],
            u_max=u_max,
        )

    @property
    def order(self) -> int:
        return 1

    @property
    def n_channels(self) -> int:
        return 3

    @property
    def n_inputs(self) -> int:
        return 3

    def drift(self, x):
        return self.A * x[0] + self.K * jnp.sign(x[0])

    def apply_input(self, x, u):
        return matvec(self.B, u)

    def right_inverse(self, x, w):
        return matvec(self.B_inv, w)


class Omni3Params(AbstractAgentModel):
    """Three-wheel omni robot by its physical parameters (Table 1 names, SI units).

    ``prepare()`` derives A, B, K inside JAX, so a perturbed mass or friction coefficient
    perturbs the matrices of that robot only. Fields: M [kg], In [kg m^2], b [m] (wheel lever
    arm), delta [rad], Bv, Bvn [N s/m], Bw [N m s/rad], Cv, Cvn [N], Cw [N m], Ra [Ohm], r [m],
    l [-] (gear ratio), Kt [N m/A], u_max [V].

    ``parameters`` are the uncertain physical parameters, in the order a study keys its random
    draws (friction may be zero); ``geometry`` the fixed design quantities (the wheel angle).
    Together they are the fields of TABLE1, the constructor's required keywords.
    """

    name = "omni3_params"
    parameters = {
        "M": "positive", "In": "positive", "b": "positive", "Bv": "nonnegative",
        "Bvn": "nonnegative", "Bw": "nonnegative", "Cv": "nonnegative", "Cvn": "nonnegative",
        "Cw": "nonnegative", "Ra": "positive", "r": "positive", "l": "positive", "Kt": "positive",
    }
    geometry: ClassVar[dict[str, str]] = {"delta": "positive"}

    M: Array
    In: Array
    b: Array
    delta: Array
    Bv: Array
    Bvn: Array
    Bw: Array
    Cv: Array
    Cvn: Array
    Cw: Array
    Ra: Array
    r: Array
    l: Array
    Kt: Array
    u_max: Array

    def __init__(self, u_max: ArrayLike = jnp.inf, **params: ArrayLike):
        fields = self.physical_fields()
        missing = set(fields) - set(params)
        unknown = set(params) - set(fields)
        if missing or unknown:
            raise ValueError(
                f"Omni3Params: missing {sorted(missing)}, unknown {sorted(unknown)}; "
                f"valid fields: {list(fields)}"
            )
        for field in fields:
            setattr(self, field, jnp.asarray(params[field]))
        self.u_max = jnp.asarray(u_max)

    def __check_init__(self):
        self.check_parameters()
        for field, admissible in self.geometry.items():
            PARAMETER_RANGES[admissible](f"Omni3Params.{field}", getattr(self, field))
        check_limit("Omni3Params.u_max", self.u_max)

    @classmethod
    def physical_fields(cls) -> tuple[str, ...]:
        """Every physical field: the parameters in order, then the geometry."""
        return (*cls.parameters, *cls.geometry)

    @classmethod
    def table1(cls, u_max: ArrayLike = jnp.inf) -> Omni3Params:
        """Table 1 of the paper."""
        return cls(u_max=u_max, **TABLE1)

    def matrices(self):
        """(A diagonal (3,), B (3, 3), K diagonal (3,)) of the corrected model."""
        c = self.l * self.Kt / (self.Ra * self.r)
        e = self.l**2 * self.Kt**2 / (self.Ra * self.r**2)
        A = -jnp.stack([
            1.5 * e / self.M + self.Bv / self.M,
            1.5 * e / self.M + self.Bvn / self.M,
            3.0 * self.b**2 * e / self.In + self.Bw / self.In,
        ])
        cd, sd = jnp.cos(self.delta), jnp.sin(self.delta)
        zero = jnp.zeros_like(cd)
        B = c * jnp.stack([
            jnp.stack([-cd / self.M, zero, cd / self.M]),
            jnp.stack([sd / self.M, -1.0 / self.M + zero, sd / self.M]),
            jnp.stack([self.b / self.In, self.b / self.In, self.b / self.In]),
        ])
        K = -jnp.stack([self.Cv / self.M, self.Cvn / self.M, self.Cw / self.In])
        return A, B, K

    def prepare(self) -> Omni3:
        A, B, K = self.matrices()
        return Omni3(A=A, B=B, K=K, u_max=self.u_max)

    @property
    def order(self) -> int:
        return 1

    @property
    def n_channels(self) -> int:
        return 3

    @property
    def n_inputs(self) -> int:
        return 3

    # Direct evaluation (slow path, for checks); the engine always calls prepare() first.
    def drift(self, x):
        return self.prepare().drift(x)

    def apply_input(self, x, u):
        return self.prepare().apply_input(x, u)

    def right_inverse(self, x, w):
        return self.prepare().right_inverse(x, w)


def inverse3(m: Float[Array, "3 3"]) -> Float[Array, "3 3"]:
    """Inverse of a 3x3 matrix by cofactors, elementwise (batch-last safe, differentiable)."""
    c00 = m[1, 1] * m[2, 2] - m[1, 2] * m[2, 1]
    c01 = m[1, 2] * m[2, 0] - m[1, 0] * m[2, 2]
    c02 = m[1, 0] * m[2, 1] - m[1, 1] * m[2, 0]
    det = m[0, 0] * c00 + m[0, 1] * c01 + m[0, 2] * c02
    adj = jnp.stack([
        jnp.stack([c00, m[0, 2] * m[2, 1] - m[0, 1] * m[2, 2], m[0, 1] * m[1, 2] - m[0, 2] * m[1, 1]]),
        jnp.stack([c01, m[0, 0] * m[2, 2] - m[0, 2] * m[2, 0], m[0, 2] * m[1, 0] - m[0, 0] * m[1, 2]]),
        jnp.stack([c02, m[0, 1] * m[2, 0] - m[0, 0] * m[2, 1], m[0, 0] * m[1, 1] - m[0, 1] * m[1, 0]]),
    ])
    return adj / det
