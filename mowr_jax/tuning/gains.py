"""Admissible parametrisation of the tunable gains of a controller (and optionally its observer).

The optimiser works on unconstrained reals ``theta``; the gains are smooth functions of them that
stay inside the admissible set whatever ``theta`` is: every gain ``k = exp(theta)`` (> 0), except
that a controller whose class declares ``gain_order = (("k1", "k2"),)`` (twisting: its
structure needs k1 > k2) gets ``k2 = exp(theta_2)``, ``k1 = k2 + exp(theta_1)``.

The tunable gains are the class's ``gain_names`` (registry ClassVar), or else its array fields
other than the switching function: this works for a user's controller class too. Known
sufficient conditions (the controller's ``sufficient_conditions(C=, p=)`` for the design bounds
of the cell's builder) are *reported*, not enforced: they are conservative, and the tuning may
legitimately leave them.
"""

from __future__ import annotations

import dataclasses

import jax.numpy as jnp
import numpy as np


def gain_names(component) -> tuple[str, ...]:
    """The tunable gains of a controller or observer object."""
    declared = getattr(type(component), "gain_names", None)
    if declared is not None:
        return tuple(declared)
    return tuple(f.name for f in dataclasses.fields(component)
                 if f.name != "switching" and not f.metadata.get("static", False)
                 and hasattr(getattr(component, f.name), "shape"))


def gain_values(component, names) -> dict:
    """name -> the gain as a Python float (a float32 gain as the shortest decimal that rounds to
    it, so 1.1 stays 1.1 in reports and gains files)."""
    out = {}
    for n in names:
        v = np.asarray(getattr(component, n)).reshape(-1)[0]
        out[n] = float(repr(v.item())) if v.dtype != np.float32 else float(str(v))
    return out


def _ordered(controller) -> tuple[str, str] | None:
    """The pair (a, b) of gains with a > b from the class's ``gain_order`` (pairs), if any."""
    order = tuple(getattr(type(controller), "gain_order", None) or ())
    if order and isinstance(order[0], str):
        order = (order,)
    if len(order) > 1:
        raise ValueError(f"{type(controller).__name__}.gain_order: tuning supports one ordered "
                         f"pair of gains, got {order}")
    return tuple(order[0]) if order else None


@dataclasses.dataclass(frozen=True)
class GainSpace:
    """The tunable gains: controller gain names (in order), observer gain names (may be
    empty), and the pair (a, b) of controller gains that must keep a > b, if any."""

    controller: str
    names: tuple[str, ...]
    observer_names: tuple[str, ...] = ()
    ordered: tuple[str, str] | None = None

    @staticmethod
    def of_team(team, label: str, tune_observer: bool = False) -> GainSpace:
        names = gain_names(team.controller)
        if not names:
            raise ValueError(f"controller {label!r} has no tunable gains")
        obs = ()
        if tune_observer:
            obs = gain_names(team.observer)
            if not obs:
                raise ValueError(f"observer {type(team.observer).__name__} has no gains to tune")
        return GainSpace(label, names, obs, _ordered(team.controller))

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
        if self.ordered:
            a, b = self.ordered
            ia, ib = self.names.index(a), self.names.index(b)
            if not values[ia] > values[ib]:
                raise ValueError(f"{self.controller} needs {a} > {b}, got {a} = {values[ia]}, "
                                 f"{b} = {values[ib]}")
            theta[ia] = np.log(values[ia] - values[ib])
        return theta

    def from_theta(self, theta) -> dict:
        """name -> gain (JAX scalars, differentiable in theta); observer gains prefixed."""
        k = jnp.exp(theta)
        out = dict(zip(self.all_names, [k[i] for i in range(len(self.all_names))]))
        if self.ordered:
            a, b = self.ordered
            out[a] = out[b] + k[self.names.index(a)]
        return out


def conditions(controller, gains: dict, bounds: dict | None) -> dict:
    """Which known sufficient conditions `gains` meet (label -> bool) for the design bounds
    {"C": perturbation-rate bound, "p": perturbation bound}; {} when none are known."""
    if not bounds:
        return {}
    fn = getattr(controller, "sufficient_conditions", None)
    if fn is None:
        return {}
    import equinox as eqx

    ctrl = controller
    for name, value in gains.items():
        ctrl = eqx.tree_at(lambda c, n=name: getattr(c, n), ctrl, jnp.asarray(float(value)))
    return {k: bool(v) for k, v in fn(C=bounds["C"], p=bounds["p"]).items()}
