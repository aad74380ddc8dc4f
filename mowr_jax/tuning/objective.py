"""The tuning objective: smooth surrogate (for gradients) and exact (for held-out validation).

Per team, with the metrics of ``mowr_jax.metrics``::

    J = w_itae * itae / N_itae + w_chatter * chatter_tv_rate / N_tv
        + w_energy * control_energy / N_energy + w_nonconv * P

averaged over the teams of a batch. The normalisers N are the batch means of the same metrics at
the initial gains (so the weights are dimensionless and the initial J equals the sum of the
first three weights plus the penalty term).

Surrogates used during optimisation (the exact quantity has no useful gradient):

* non-convergence: the exact P is ``1 - converged`` (piecewise constant in the gains); the
  surrogate is the smooth hinge ``P~ = softplus(s (final_error_rms / eps_consensus - 1)) / s``
  with sharpness ``s = 10``: ~0 for a run that ends well inside the consensus band, growing
  linearly with the final error outside it. ``final_error_rms`` is differentiable.
* chattering: ``chatter_tv_rate`` (total variation of u per second) is used; the switch rate
  ``chatter_switch_rate`` is piecewise constant and is not part of the objective.
* the switching functions of the controller and observer are replaced by ``tanh(s / eps)``
  (eps annealed towards 0 over the run, :func:`anneal`); validation uses the exact ``sign``.
"""

from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np

SHARPNESS = 10.0
TERMS = ("itae", "chatter_tv_rate", "control_energy", "nonconv")


@dataclasses.dataclass(frozen=True)
class Weights:
    """Weights of the objective terms (each >= 0, not all 0)."""

    itae: float = 1.0
    chatter: float = 0.1
    energy: float = 0.01
    nonconv: float = 1.0

    def __post_init__(self):
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) \
                    or v < 0:
                raise ValueError(f"weight {f.name} must be a finite number >= 0, got {v!r}")
        if not any(getattr(self, f.name) > 0 for f in dataclasses.fields(self)):
            raise ValueError("at least one objective weight must be > 0")

    def vector(self) -> tuple[float, float, float, float]:
        return (self.itae, self.chatter, self.energy, self.nonconv)


def smooth_penalty(final_error_rms, eps_consensus):
    """P~ per team (see the module docstring)."""
    return jax.nn.softplus(SHARPNESS * (final_error_rms / eps_consensus - 1.0)) / SHARPNESS


def smooth_terms(metrics: dict, eps_consensus: float) -> dict:
    """Batch means of the four raw terms (differentiable)."""
    return {"itae": jnp.mean(metrics["itae"]),
            "chatter_tv_rate": jnp.mean(metrics["chatter_tv_rate"]),
            "control_energy": jnp.mean(metrics["control_energy"]),
            "nonconv": jnp.mean(smooth_penalty(metrics["final_error_rms"], eps_consensus))}


def combine(terms: dict, norms: dict, weights: Weights):
    """J from the raw term means and the normalisers (the penalty is not normalised)."""
    w = weights.vector()
    return (w[0] * terms["itae"] / norms["itae"]
            + w[1] * terms["chatter_tv_rate"] / norms["chatter_tv_rate"]
            + w[2] * terms["control_energy"] / norms["control_energy"]
            + w[3] * terms["nonconv"])


def exact_per_team(metrics: dict, norms: dict, weights: Weights) -> np.ndarray:
    """Exact J of each team (numpy): the exact penalty ``1 - converged``; a run that did not
    finish (non-finite metrics) counts as not converged with its finite terms at 10x the
    normaliser, so it can never look like an improvement."""
    w = weights.vector()
    parts = []
    for name, wi in zip(("itae", "chatter_tv_rate", "control_energy"), w[:3]):
        v = np.asarray(metrics[name], np.float64) / norms[name]
        parts.append(wi * np.where(np.isfinite(v), v, 10.0))
    conv = np.asarray(metrics["converged"], bool)
    return sum(parts) + w[3] * (1.0 - conv)


def anneal(eps0: float, eps_end: float, steps: int):
    """eps of iteration i = 0..steps-1: geometric from eps0 to eps_end."""
    if steps == 1:
        return np.array([eps0])
    return eps0 * (eps_end / eps0) ** (np.arange(steps) / (steps - 1))
