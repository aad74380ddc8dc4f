"""Per-team metrics of `docs/semantics.md` ("Metrics"), accumulated online sample by sample.

Call :meth:`Metrics.update` once per sample ``k = 0..K-1`` with the true follower states, the
leader state, the observer estimate, the applied control and the true sliding variable, then
:meth:`Metrics.result`. Every output is ``(B,)``.

Conventions (see the module-level notes in ``numpy_sim``):
- "mean" at one sample is over every element of the per-team array (followers x states for
  ``delta``; followers x inputs for ``u``).
- A NaN error counts as "outside the tolerance" for consensus / reaching times.
- ``ceil(0.8 K)`` is computed in exact integer arithmetic: ``(4 K + 4) // 5``.
"""

from __future__ import annotations

import numpy as np


def _last_exceed_time(last: np.ndarray, K: int, Ts: float) -> np.ndarray:
    """``(k* + 1) Ts``; 0 if no sample exceeded; NaN if ``k* = K-1``."""
    out = (last + 1).astype(np.float64) * Ts
    return np.where(last == K - 1, np.nan, out)


class Metrics:
    """Online accumulators. Shapes: x, xhat ``(B, N, rho, C)``; x0 ``(B, rho, C)``;
    u ``(B, N, M)``; z_true ``(B, N, C)``."""

    def __init__(
        self, B: int, K: int, Ts: float, eps_consensus: float, eps_reach: float, f_cut: float
    ):
        self.B, self.K, self.Ts = B, K, Ts
        self.eps_c, self.eps_r = eps_consensus, eps_reach
        tau = 1.0 / (2.0 * np.pi * f_cut)
        self.alpha_hp = tau / (tau + Ts)
        self.k_final = (4 * K + 4) // 5  # ceil(0.8 K), exactly
        z = lambda: np.zeros(B)  # noqa: E731
        self.last_c = np.full(B, -1)
        self.last_r = np.full(B, -1)
        self.final_sq, self.n_final = z(), 0
        self.iae, self.itae, self.energy, self.sum_u2 = z(), z(), z(), z()
        self.peak, self.tv, self.switches, self.sum_h2 = z(), z(), z(), z()
        self.obs_sq, self.n_obs = z(), 0
        self.u1 = self.u2 = self.h = None  # u_{k-1}, u_{k-2}, h_{k-1}
        self.NM = None

    def update(self, k: int, x, x0, xhat, u, z_true, offset=None):
        """``offset`` (B, N, rho, C) or None: the formation offsets c; the consensus error is then
        the formation error ``delta = x - c - x0`` (the observer error ``xhat - x`` is not)."""
        B, Ts = self.B, self.Ts
        t = k * Ts
        dev = x if offset is None else x - offset
        delta = (dev - x0[:, None]).reshape(B, -1)
        adelta = np.abs(delta)
        E = np.max(adelta, axis=1)
        self.last_c = np.where(~(E <= self.eps_c), k, self.last_c)
        Z = np.max(np.abs(z_true).reshape(B, -1), axis=1)
        self.last_r = np.where(~(Z <= self.eps_r), k, self.last_r)
        if k >= self.k_final:
            self.final_sq += np.sum(delta**2, axis=1)
            self.n_final += delta.shape[1]
        mean_ad = np.mean(adelta, axis=1)
        self.iae += Ts * mean_ad
        self.itae += Ts * t * mean_ad
        uf = u.reshape(B, -1)
        self.NM = uf.shape[1]
        u2 = np.mean(uf**2, axis=1)
        self.energy += Ts * u2
        self.sum_u2 += u2
        self.peak = np.maximum(self.peak, np.max(np.abs(uf), axis=1))
        if self.u1 is None:
            self.h = np.zeros_like(uf)
        else:
            du = uf - self.u1
            self.tv += np.mean(np.abs(du), axis=1)
            if self.u2 is not None:
                self.switches += np.sum(du * (self.u1 - self.u2) < 0, axis=1)
            self.h = self.alpha_hp * (self.h + du)
        self.sum_h2 += np.mean(self.h**2, axis=1)
        self.u2, self.u1 = self.u1, uf
        err = (xhat - x).reshape(B, -1)
        self.obs_sq += np.sum(err**2, axis=1)
        self.n_obs += err.shape[1]

    def result(self) -> dict:
        K, Ts = self.K, self.Ts
        ct = _last_exceed_time(self.last_c, K, Ts)
        with np.errstate(invalid="ignore", divide="ignore"):
            return {
                "consensus_time": ct,
                "converged": np.isfinite(ct),
                "reaching_time": _last_exceed_time(self.last_r, K, Ts),
                "final_error_rms": np.sqrt(self.final_sq / self.n_final)
                if self.n_final
                else np.full(self.B, np.nan),
                "iae": self.iae,
                "itae": self.itae,
                "control_energy": self.energy,
                "peak_control": self.peak,
                "chatter_tv_rate": self.tv / (K * Ts),
                "chatter_switch_rate": self.switches / (self.NM * K * Ts),
                "chatter_hf_fraction": self.sum_h2 / self.sum_u2,
                "observer_error_rms": np.sqrt(self.obs_sq / self.n_obs),
            }
