"""Robot models of `docs/semantics.md` ("Plant"), in plain numpy.

Every model acts on states ``x`` of shape ``(..., rho, C)`` and inputs ``u`` of shape
``(..., M)``; the leading axes are ``(B, N)`` for the true plant (one parameter set per follower)
and ``(B, 1)`` for the nominal model (one set per team, broadcast over followers).

- ``omni3``: rho = 1, C = 3, M = 3. x = [v, v_n, w] (m/s, m/s, rad/s), u = motor voltages [V].
  ``F(x) = A x + K sgn(x)``, ``G = B``, ``G^+ = inv(B)``.
- ``mecanum4``: rho = 1, C = 3, M = 4. x = [X, Y, theta] (m, m, rad), u = wheel speeds [rad/s]
  (FL, FR, RR, RL). ``F = 0``; ``G(theta) = r R(theta)^T Hp`` (standard) or
  ``-(r/sqrt 2) R(theta)^T Wp^+`` (paper_jacobian), ``G^+ = (1/r) H R`` or ``-(sqrt 2/r) Wp R``.
- ``chain``: any rho, C, M = C. ``F(x) = sum_l alpha[l] x[l] + kappa sgn(x[rho-1])``,
  ``G = diag(g)``, ``G^+ = 1/g``.
"""

from __future__ import annotations

import numpy as np

MODELS = ("omni3", "mecanum4", "chain")
MECANUM_VARIANTS = ("standard", "paper_jacobian")
_OMNI3_PHYSICAL = (
    "M",
    "In",
    "b",
    "delta",
    "Bv",
    "Bvn",
    "Bw",
    "Cv",
    "Cvn",
    "Cw",
    "Ra",
    "r",
    "l",
    "Kt",
)


# Admissible ranges of each model's physical parameters, written here from the models'
# definitions (not imported from the engine): a run whose plant or nominal parameters leave them
# gets status 4 (invalid parameters). Parameters not listed (matrix forms) need only be finite.
_POSITIVE = ("M", "In", "b", "delta", "Ra", "r", "l", "Kt", "a", "g")
_NONNEGATIVE = ("Bv", "Bvn", "Bw", "Cv", "Cvn", "Cw")


def parameters_admissible(params: dict, B: int) -> np.ndarray:
    """(B,) bool: every numeric parameter of a (B, ...) parameter dict is finite, the positive
    physical ones (masses, inertias, lengths, resistances, the chain's input gain g) are > 0
    and the friction coefficients >= 0."""
    ok = np.ones(B, dtype=bool)
    for key, val in params.items():
        if key in ("variant", "cs"):
            continue
        v = np.asarray(val, dtype=np.float64).reshape(B, -1)
        good = np.isfinite(v)
        if key in _POSITIVE:
            good &= v > 0
        elif key in _NONNEGATIVE:
            good &= v >= 0
        ok &= good.all(axis=1)
    return ok


def matvec(mat: np.ndarray, vec: np.ndarray) -> np.ndarray:
    """``mat @ vec`` over leading axes: mat (..., m, n), vec (..., n) -> (..., m)."""
    return np.einsum("...ij,...j->...i", mat, vec)


# ----------------------------------------------------------------------------------------------
# omni3
# ----------------------------------------------------------------------------------------------
def omni3_matrices(p: dict) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(A_diag (...,3), B (...,3,3), K_diag (...,3))`` from physical parameters (each ``(...)``).

    ``c = l Kt / (Ra r)``, ``e = l^2 Kt^2 / (Ra r^2)``;
    ``A = -diag(1.5e/M + Bv/M, 1.5e/M + Bvn/M, 3 b^2 e/In + Bw/In)``,
    ``B = c [[-cos d/M, 0, cos d/M], [sin d/M, -1/M, sin d/M], [b/In, b/In, b/In]]``,
    ``K = -diag(Cv/M, Cvn/M, Cw/In)``.
    """
    missing = [k for k in _OMNI3_PHYSICAL if k not in p]
    if missing:
        raise ValueError(
            f"omni3 physical parameters missing {missing}; need {list(_OMNI3_PHYSICAL)}"
        )
    M, In, b, dl = p["M"], p["In"], p["b"], p["delta"]
    c = p["l"] * p["Kt"] / (p["Ra"] * p["r"])
    e = p["l"] ** 2 * p["Kt"] ** 2 / (p["Ra"] * p["r"] ** 2)
    A = -np.stack(
        [1.5 * e / M + p["Bv"] / M, 1.5 * e / M + p["Bvn"] / M, 3.0 * b**2 * e / In + p["Bw"] / In],
        axis=-1,
    )
    zero = np.zeros_like(c * M)
    cd, sd = np.cos(dl) / M, np.sin(dl) / M
    rows = [[-cd, zero, cd], [sd, -1.0 / M + zero, sd], [b / In + zero] * 3]
    B = c[..., None, None] * np.stack([np.stack(row, axis=-1) for row in rows], axis=-2)
    K = -np.stack([p["Cv"] / M, p["Cvn"] / M, p["Cw"] / In], axis=-1)
    return A, B, K


class Omni3:
    """Three-wheel omnidirectional robot, velocity model ``dx = A x + B u + K sgn(x) + d``."""

    rho, n_channels, n_inputs = 1, 3, 3

    def __init__(self, p: dict):
        if "A" in p:  # matrix form: A (...,3) diagonal, B (...,3,3), K (...,3) diagonal
            self.A, self.B, self.K = (np.asarray(p[k], dtype=np.float64) for k in ("A", "B", "K"))
        else:
            self.A, self.B, self.K = omni3_matrices(p)
        self._Binv = None

    def drift(self, x):
        """``F(x) = A x + K sgn(x)``: x (..., 1, 3) -> (..., 3)."""
        v = x[..., 0, :]
        return self.A * v + self.K * np.sign(v)

    def input_map(self, x, u):
        """``B u``: u (..., 3) -> (..., 3)."""
        return matvec(self.B, u)

    def right_inverse(self, x, w):
        """``inv(B) w``: w (..., 3) -> u (..., 3)."""
        if self._Binv is None:
            self._Binv = np.linalg.inv(self.B)
        return matvec(self._Binv, w)


# ----------------------------------------------------------------------------------------------
# mecanum4
# ----------------------------------------------------------------------------------------------
def mecanum_H(a, b) -> np.ndarray:
    """Inverse kinematics ``r phidot = H [vx, vy, wz]``: ``(..., 4, 3)``, wheels FL, FR, RR, RL."""
    s = np.asarray(a, dtype=np.float64) + np.asarray(b, dtype=np.float64)
    one = np.ones_like(s)
    rows = [[one, -one, -s], [one, one, s], [one, -one, s], [one, one, -s]]
    return np.stack([np.stack(row, axis=-1) for row in rows], axis=-2)


def mecanum_Hp(a, b) -> np.ndarray:
    """Pseudo-inverse ``Hp = 1/4 [[1,1,1,1], [-1,1,-1,1], [-1,1,1,-1]/(a+b)]``: ``(..., 3, 4)``."""
    s = np.asarray(a, dtype=np.float64) + np.asarray(b, dtype=np.float64)
    one = np.ones_like(s)
    rows = [[one, one, one, one], [-one, one, -one, one], [-1 / s, 1 / s, 1 / s, -1 / s]]
    return 0.25 * np.stack([np.stack(row, axis=-1) for row in rows], axis=-2)


def paper_Wp(a, b) -> np.ndarray:
    """Paper roller Jacobian ``Wp = [[s,s,q],[s,-s,q],[-s,-s,q],[-s,s,q]]``: ``(..., 4, 3)``.

    ``s = sqrt(2)/2``, ``q = (a - b)/sqrt(2)``.
    """
    q = (np.asarray(a, dtype=np.float64) - np.asarray(b, dtype=np.float64)) / np.sqrt(2.0)
    s = np.full_like(q, np.sqrt(2.0) / 2.0)
    rows = [[s, s, q], [s, -s, q], [-s, -s, q], [-s, s, q]]
    return np.stack([np.stack(row, axis=-1) for row in rows], axis=-2)


def paper_Wp_pinv(a, b) -> np.ndarray:
    """``Wp^+ = diag(1/2, 1/2, 1/(4 q^2)) Wp^T``: ``(..., 3, 4)``."""
    Wp = paper_Wp(a, b)
    q = Wp[..., 0, 2]
    scale = np.stack([np.full_like(q, 0.5), np.full_like(q, 0.5), 1.0 / (4.0 * q**2)], axis=-1)
    return scale[..., :, None] * np.swapaxes(Wp, -1, -2)


def rotation(theta) -> np.ndarray:
    """World-to-body rotation ``R(theta) = [[c, s, 0], [-s, c, 0], [0, 0, 1]]``: ``(..., 3, 3)``."""
    c, s = np.cos(theta), np.sin(theta)
    zero, one = np.zeros_like(c), np.ones_like(c)
    rows = [[c, s, zero], [-s, c, zero], [zero, zero, one]]
    return np.stack([np.stack(row, axis=-1) for row in rows], axis=-2)


class Mecanum4:
    """Four-wheel Mecanum robot, kinematic model ``d[X, Y, theta] = G(theta) u + d``."""

    rho, n_channels, n_inputs = 1, 3, 4

    def __init__(self, p: dict, where: str):
        self.variant = p.get("variant", "standard")
        if self.variant not in MECANUM_VARIANTS:
            raise ValueError(f"mecanum4 variant={self.variant!r}; valid: {MECANUM_VARIANTS}")
        self.a, self.b, self.r = (np.asarray(p[k], dtype=np.float64) for k in ("a", "b", "r"))
        if self.variant == "standard":
            self.Hp = mecanum_Hp(self.a, self.b)  # body twist = Hp u ; G = r R^T Hp
            self.H = mecanum_H(self.a, self.b)
            self.gain_fwd, self.gain_inv = self.r, 1.0 / self.r
        else:
            a, b = np.broadcast_arrays(self.a, self.b)
            equal = np.argwhere(a == b)
            if equal.size:
                idx = tuple(int(i) for i in equal[0])
                raise ValueError(
                    f"mecanum4 variant 'paper_jacobian' requires a != b in the {where} parameters "
                    f"(with a == b the paper's roller Jacobian Wp has rank 2); got a={a[idx]}, "
                    f"b={b[idx]} at index {idx} ({len(equal)} entries with a == b)"
                )
            self.Hp = paper_Wp_pinv(self.a, self.b)  # G = -(r/sqrt2) R^T Wp^+
            self.H = paper_Wp(self.a, self.b)  # G^+ = -(sqrt2/r) Wp R
            self.gain_fwd, self.gain_inv = -self.r / np.sqrt(2.0), -np.sqrt(2.0) / self.r

    def drift(self, x):
        """``F = 0``: (..., 3)."""
        return np.zeros_like(x[..., 0, :])

    def input_map(self, x, u):
        """``G(theta) u``: body twist ``Hp u`` rotated to the world frame, times the gain."""
        tw = matvec(self.Hp, u)
        th = x[..., 0, 2]
        c, s = np.cos(th), np.sin(th)
        g = self.gain_fwd
        return np.stack(
            [
                g * (c * tw[..., 0] - s * tw[..., 1]),
                g * (s * tw[..., 0] + c * tw[..., 1]),
                g * tw[..., 2],
            ],
            axis=-1,
        )

    def right_inverse(self, x, w):
        """``G^+(theta) w``: world rate rotated to the body frame, mapped to wheel speeds."""
        th = x[..., 0, 2]
        c, s = np.cos(th), np.sin(th)
        body = np.stack(
            [c * w[..., 0] + s * w[..., 1], -s * w[..., 0] + c * w[..., 1], w[..., 2]], axis=-1
        )
        gi = np.asarray(self.gain_inv)[..., None]
        return gi * matvec(self.H, body)


# ----------------------------------------------------------------------------------------------
# chain
# ----------------------------------------------------------------------------------------------
class Chain:
    """Integrator chain, top row ``sum_l alpha[l] x[l] + kappa sgn(x[rho-1]) + g u + d``."""

    def __init__(self, p: dict):
        self.alpha = np.asarray(p["alpha"], dtype=np.float64)  # (..., rho, C)
        self.kappa = np.asarray(p["kappa"], dtype=np.float64)  # (..., C)
        self.g = np.asarray(p["g"], dtype=np.float64)  # (..., C)
        self.rho, self.n_channels = self.alpha.shape[-2:]
        self.n_inputs = self.n_channels

    def drift(self, x):
        return np.sum(self.alpha * x, axis=-2) + self.kappa * np.sign(x[..., -1, :])

    def input_map(self, x, u):
        return self.g * u

    def right_inverse(self, x, w):
        return w / self.g


# ----------------------------------------------------------------------------------------------
def make_model(name: str, params: dict, *, team_axis_only: bool, where: str):
    """Build a model from a parameter dict.

    Args:
        name: "omni3" | "mecanum4" | "chain".
        params: arrays shaped ``(B, N, ...)`` (plant) or ``(B, ...)`` (nominal); the mecanum
            ``variant`` is a plain str; a nominal ``cs`` entry is ignored here.
        team_axis_only: True for the nominal set: a follower axis of length 1 is inserted after B.
        where: "plant" or "nominal" (for error messages).
    """
    p = {}
    for key, val in params.items():
        if key in ("variant", "cs"):
            continue
        arr = np.asarray(val, dtype=np.float64)
        p[key] = arr[:, None] if team_axis_only else arr
    if name == "omni3":
        return Omni3(p)
    if name == "mecanum4":
        p["variant"] = params.get("variant", "standard")
        return Mecanum4(p, where)
    if name == "chain":
        return Chain(p)
    raise ValueError(f"model={name!r}; valid: {MODELS}")


def chain_rhs(model, x, u, d):
    """Right-hand side of the integrator chain: ``(..., rho, C)``.

    ``dx[l] = x[l+1]`` (l < rho-1), ``dx[rho-1] = F(x) + G(x) u + d``.
    """
    top = model.drift(x) + model.input_map(x, u) + d
    return np.concatenate([x[..., 1:, :], top[..., None, :]], axis=-2)
