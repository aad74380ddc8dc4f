"""Switching functions, reaching laws (step 5), the linear consensus rate (steps 5-6) and
observers (step 8) of `docs/semantics.md`.

All arrays are batched: gains are ``(B,)`` and are broadcast against ``(B, N, C)`` sliding
variables or ``(B, N, rho, C)`` observer states. Each law is a small stateful object whose
``__call__`` advances it by one sample of period ``Ts`` [s].
"""

from __future__ import annotations

import numpy as np

from .numpy_models import chain_rhs

REACHING_LAWS = ("paper_hosm", "twisting", "super_twisting", "smc1", "pid")
CONTROLLERS = (*REACHING_LAWS, "linear_consensus")
OBSERVERS = ("paper", "smo", "sto")
SWITCHING = ("sign", "sat", "tanh")


def make_switching(kind: str, width: float):
    """``phi(s)``: sign(s), clip(s/width, -1, 1) or tanh(s/width) (width > 0 for sat/tanh)."""
    if kind == "sign":
        return np.sign
    if kind not in SWITCHING:
        raise ValueError(f"switching={kind!r}; valid: {SWITCHING}")
    if not width > 0:
        raise ValueError(f"switching={kind!r} needs switching_width > 0, got {width!r}")
    if kind == "sat":
        return lambda s: np.clip(s / width, -1.0, 1.0)
    return lambda s: np.tanh(s / width)


def _gain(gains: dict, key: str, who: str) -> np.ndarray:
    if key not in gains:
        raise ValueError(f"{who} needs gain {key!r}; got keys {sorted(gains)}")
    return np.asarray(gains[key], dtype=np.float64)[:, None, None]  # (B, 1, 1)


class ReachingLaw:
    """Step 5: ``v_k`` (B, N, C) from ``z_k`` and ``zdot_k`` (B, N, C).

    - paper_hosm: ``v = -k1 phi(z) - k2 phi(zdot)``
    - twisting: ``v_k = v_{k-1} + Ts (-k1 phi(z) - k2 phi(zdot))``, ``v_{-1} = 0``
    - super_twisting: ``v = -k1 |z|^(1/2) phi(z) + w_k``,
      ``w_{k+1} = w_k - Ts k2 phi(z_k)``, ``w_0 = 0``
    - smc1: ``v = -k1 phi(z)``
    - pid: ``v = -(kp z + ki I_k + kd zdot)``, ``I_k = I_{k-1} + Ts z_k``, ``I_{-1} = 0``
    """

    def __init__(self, kind: str, gains: dict, phi, Ts: float):
        if kind not in REACHING_LAWS:
            raise ValueError(f"reaching law {kind!r}; valid: {REACHING_LAWS}")
        self.kind, self.phi, self.Ts = kind, phi, Ts
        names = ("kp", "ki", "kd") if kind == "pid" else ("k1",) if kind == "smc1" else ("k1", "k2")
        self.g = {n: _gain(gains, n, kind) for n in names}
        self.state = 0.0  # v_{k-1} (twisting), w_k (super_twisting), I_{k-1} (pid)

    def __call__(self, z, zdot):
        g, phi, Ts = self.g, self.phi, self.Ts
        if self.kind == "paper_hosm":
            return -g["k1"] * phi(z) - g["k2"] * phi(zdot)
        if self.kind == "smc1":
            return -g["k1"] * phi(z)
        if self.kind == "twisting":
            self.state = self.state + Ts * (-g["k1"] * phi(z) - g["k2"] * phi(zdot))
            return self.state
        if self.kind == "super_twisting":
            v = -g["k1"] * np.sqrt(np.abs(z)) * phi(z) + self.state
            self.state = self.state - Ts * g["k2"] * phi(z)
            return v
        self.state = self.state + Ts * z  # pid: I_k
        return -(g["kp"] * z + g["ki"] * self.state + g["kd"] * zdot)


class LinearConsensusRate:
    """Steps 5-6 of ``linear_consensus``: the commanded rate ``w = k z`` (B, N, C), with ``z``
    the fed sliding variable of this sample's graph; no equivalent control, no state."""

    def __init__(self, gains: dict):
        self.k = _gain(gains, "k", "linear_consensus")

    def __call__(self, z):
        return self.k * z


class Observer:
    """Step 8, explicit Euler at ``Ts`` with ``eps = y_k - xhat_k`` (all (B, N, rho, C)).

    - paper: ``xhat+ = xhat + Ts rhs^(y, u, d)`` (no injection, true d)
    - smo: ``xhat+ = xhat + Ts (rhs^(xhat, u, 0) + l1 phi(eps))``
    - sto: ``xhat+ = xhat + Ts (rhs^(xhat, u, 0) + l1 |eps|^(1/2) phi(eps) + zeta)``,
      ``zeta+ = zeta + Ts l2 phi(eps)``, ``zeta_0 = 0``
    ``rhs^`` uses the nominal model.
    """

    def __init__(self, kind: str, gains: dict, phi, Ts: float, nominal_model):
        if kind not in OBSERVERS:
            raise ValueError(f"observer={kind!r}; valid: {OBSERVERS}")
        self.kind, self.phi, self.Ts, self.model = kind, phi, Ts, nominal_model
        names = {"paper": (), "smo": ("l1",), "sto": ("l1", "l2")}[kind]
        self.g = {n: _gain(gains, n, f"observer {kind}")[..., None] for n in names}  # (B,1,1,1)
        self.zeta = 0.0

    def __call__(self, xhat, y, u, d):
        """``xhat_{k+1}`` from xhat_k, y_k (B,N,rho,C), u_k (B,N,M), d_k (B,N,C)."""
        Ts, phi = self.Ts, self.phi
        if self.kind == "paper":
            return xhat + Ts * chain_rhs(self.model, y, u, d)
        eps = y - xhat
        drift = chain_rhs(self.model, xhat, u, np.zeros_like(d))
        if self.kind == "smo":
            return xhat + Ts * (drift + self.g["l1"] * phi(eps))
        out = xhat + Ts * (drift + self.g["l1"] * np.sqrt(np.abs(eps)) * phi(eps) + self.zeta)
        self.zeta = self.zeta + Ts * self.g["l2"] * phi(eps)
        return out
