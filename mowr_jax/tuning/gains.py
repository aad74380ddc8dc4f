"""Admissible parametrisation of the tunable gains of a controller (and optionally its observer).

The optimiser works on unconstrained reals ``theta``; the gains are smooth functions of them that
stay inside the admissible set whatever ``theta`` is:

=================  =====================================  ====================================
controller         gains                                  map from theta
=================  =====================================  ====================================
paper_hosm         k1, k2 > 0                             k = exp(theta)
twisting           k1 > k2 > 0 (the law's structure)      k2 = exp(theta_2), k1 = k2 + exp(theta_1)
super_twisting     k1, k2 > 0                             k = exp(theta)
smc1               k1 > 0                                 k = exp(theta)
pid                kp, ki, kd > 0                         k = exp(theta)
observer (sto)     l1, l2 > 0                             l = exp(theta)
=================  =====================================  ====================================

Known sufficient conditions for a disturbance-rate bound C (notes §2) are *reported*, not
enforced (they are conservative; the tuning may legitimately leave them): twisting
``k1 - k2 > C, k2 > C``; super-twisting Levant's ``k2 > C, k1^2 >= 4 C (k2 + C) / (k2 - C)``;
smc1 / paper_hosm ``k1 > |p|`` / ``k1 - k2 > |p|`` with the first-order bound of the example.
"""

from __future__ import annotations

import dataclasses

import jax.numpy as jnp
import numpy as np

from ..paper.examples import CONTROLLER_NAMES, default_gains, design_c

FIRST_ORDER_BOUND = {1: 2.0, 2: 0.4}
"""|p| bound of the first-order laws per example (examples.default_gains)."""


@dataclasses.dataclass(frozen=True)
class GainSpace:
    """The tunable gains: controller gain names (in order), observer gain names (may be empty)."""

    controller: str
    names: tuple[str, ...]
    observer_names: tuple[str, ...] = ()

    @staticmethod
    def of(controller: str, example: int, tune_observer: bool = False,
           observer: str = "sto") -> GainSpace:
        if controller not in CONTROLLER_NAMES:
            raise ValueError(f"unknown controller {controller!r}; valid: {list(CONTROLLER_NAMES)}")
        obs = ()
        if tune_observer:
            if observer == "paper":
                raise ValueError("observer 'paper' has no gains to tune")
            obs = ("l1", "l2") if observer == "sto" else ("l1",)
        return GainSpace(controller, tuple(default_gains(example, controller)), obs)

    @property
    def all_names(self) -> tuple[str, ...]:
        return self.names + tuple(f"observer_{n}" for n in self.observer_names)

    def to_theta(self, gains: dict, observer_gains: dict | None = None) -> np.ndarray:
        """Unconstrained parameters of (admissible) gains; raises if they are not admissible."""
        values = [float(gains[n]) for n in self.names]
        values += [float((observer_gains or {})[n]) for n in self.observer_names]
        if not all(np.isfinite(v) and v > 0 for v in values):
            raise ValueError(f"initial gains {dict(zip(self.all_names, values))} must all be > 0")
        theta = np.log(values)
        if self.controller == "twisting":
            k1, k2 = values[0], values[1]
            if not k1 > k2:
                raise ValueError(f"twisting needs k1 > k2, got k1 = {k1}, k2 = {k2}")
            theta[0] = np.log(k1 - k2)
        return theta

    def from_theta(self, theta) -> dict:
        """name -> gain (JAX scalars, differentiable in theta); observer gains prefixed."""
        k = jnp.exp(theta)
        out = dict(zip(self.all_names, [k[i] for i in range(len(self.all_names))]))
        if self.controller == "twisting":
            out["k1"] = out["k2"] + k[0]
        return out

    def conditions(self, gains: dict, example: int) -> dict:
        """Which known sufficient conditions the gains meet (name -> bool), for the example's
        design bound C (examples.design_c) and first-order bound |p|."""
        c, p = design_c(example), FIRST_ORDER_BOUND[example]
        g = {k: float(v) for k, v in gains.items()}
        if self.controller == "twisting":
            return {f"twisting k1-k2>C, k2>C (C={c})": g["k1"] - g["k2"] > c and g["k2"] > c}
        if self.controller == "super_twisting":
            ok = g["k2"] > c and g["k1"] ** 2 >= 4 * c * (g["k2"] + c) / (g["k2"] - c)
            return {f"Levant k2>C, k1^2>=4C(k2+C)/(k2-C) (C={c})": bool(ok)}
        if self.controller == "smc1":
            return {f"k1>|p| (|p|={p})": g["k1"] > p}
        if self.controller == "paper_hosm":
            return {f"k1-k2>|p| (|p|={p})": g["k1"] - g["k2"] > p}
        return {}  # pid: no sliding-mode condition


def initial_gains(controller: str, example: int, scale: float = 1.0) -> dict:
    """The example's default gains times `scale` (scale < 1 gives deliberately weak gains)."""
    return {k: v * scale for k, v in default_gains(example, controller).items()}
