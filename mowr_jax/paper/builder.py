"""The paper's examples as team builders for studies (mowr_jax.studies.builder).

``PaperExample(1)`` builds Example 1 (3-wheel robots), ``PaperExample(2)`` Example 2 (Mecanum
robots), each with the defaults of :func:`.examples.example_spec`; ``PaperExample()`` takes the
example from the cell (``example``, default 2) and is the default builder of a Study. Cell
values, all optional:

=====================  ========================================================================
``example``            1 or 2 (only when the builder does not fix it)
``scenario``           clean, noise, noise_disturbance (default)
``controller``         a registered name (mowr_jax.controllers.CONTROLLERS) or a controller
                       object (used as it is)
``observer``           a registered name or an observer object
``model``              a preset name (``MODEL_PRESETS``) of the example, or a model object
``noise_sigma``        measurement-noise sigma (state units), >= 0
``disturbance_amp``    disturbance amplitude (rate units), >= 0
``disturbance_omega``  disturbance frequency [rad/s], > 0
``disturbance_family`` sinusoid, step, colored, sinusoid+colored
``n_followers``        team size (a chain graph unless ``edges`` are given)
``edges``, ``x0``      the graph (source, target[, weight]; -1 the leader) and initial states
``k1_scale``           multiplies the default k1 (kp for pid); ``k2_scale`` k2 (ki)
``gains``              {gain: value} overrides of the controller's defaults
``observer_gains``     {gain: value} overrides of the observer's defaults
=====================  ========================================================================
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from .examples import (
    DISTURBANCE_FAMILIES,
    FIRST_ORDER_BOUND,
    SCENARIOS,
    build_team,
    design_c,
    example_spec,
)

MODEL_PRESETS = {1: ("table1", "paper_eq42"), 2: ("mecanum4", "mecanum4_paper_jacobian")}
DEFAULT_MODEL = {1: "table1", 2: "mecanum4"}
_NUMBERS = {  # name: (lowest, highest, integer?)
    "noise_sigma": (0.0, math.inf, False), "disturbance_amp": (0.0, math.inf, False),
    "disturbance_omega": (1e-9, math.inf, False), "k1_scale": (1e-9, math.inf, False),
    "k2_scale": (1e-9, math.inf, False), "n_followers": (1, 1000, True)}


@dataclasses.dataclass(frozen=True)
class PaperExample:
    """Team builder of the paper's Example 1 or 2 (``example=None``: the cell's, default 2)."""

    example: int | None = None
    parameters = ("example", "scenario", "controller", "observer", "model", "noise_sigma",
                  "disturbance_amp", "disturbance_omega", "disturbance_family", "n_followers",
                  "edges", "x0", "leader", "k1_scale", "k2_scale", "gains", "observer_gains")
    defaults = {"scenario": "noise_disturbance", "controller": "paper_hosm"}

    def __post_init__(self):
        if self.example not in (None, 1, 2):
            raise ValueError(f"PaperExample.example must be 1, 2 or None, got {self.example!r}")

    @property
    def label(self) -> str:
        return "paper_examples" if self.example is None else f"paper_example{self.example}"

    def _example(self, example):
        if self.example is not None:
            if example is not None and example != self.example:
                raise ValueError(f"grid factor 'example' has invalid value {example!r}: this "
                                 f"builder is Example {self.example}")
            return self.example
        return 2 if example is None else example

    def check(self, *, example=None, scenario="noise_disturbance", controller="paper_hosm",
              observer=None, model=None, disturbance_family=None, gains=None,
              observer_gains=None, edges=None, x0=None, leader=None, **numbers) -> None:
        """Validate the cell's values without building (messages name the factor)."""
        from ..controllers import CONTROLLERS
        from ..observers import OBSERVERS

        example = self._example(example)
        _choice("example", example, (1, 2))
        _choice("scenario", scenario, SCENARIOS)
        if isinstance(controller, str):
            _choice("controller", controller, tuple(CONTROLLERS))
        if isinstance(observer, str):
            _choice("observer", observer, tuple(OBSERVERS))
        if disturbance_family is not None:
            _choice("disturbance_family", disturbance_family, DISTURBANCE_FAMILIES)
        if isinstance(model, str) and model not in MODEL_PRESETS[example]:
            every = MODEL_PRESETS[1] + MODEL_PRESETS[2]
            raise ValueError(f"model {model!r} does not belong to example {example} (its "
                             f"presets: {list(MODEL_PRESETS[example])})" if model in every else
                             f"grid factor 'model' has invalid value {model!r}; valid: "
                             f"{list(every)}")
        for name, value in numbers.items():
            if name not in _NUMBERS:
                raise ValueError(f"unknown value {name!r} of the paper's examples")
            lo, hi, integer = _NUMBERS[name]
            ok = isinstance(value, int) if integer else isinstance(value, (int, float))
            if isinstance(value, bool) or not ok or not lo <= value <= hi or \
                    (not integer and not math.isfinite(value)):
                raise ValueError(f"grid factor {name!r} has invalid value {value!r}; valid: "
                                 f"{'integers' if integer else 'numbers'} in [{lo}, {hi}]")

    def spec(self, *, example=None, scenario="noise_disturbance", controller="paper_hosm",
             observer=None, model=None, gains=None, observer_gains=None, k1_scale=None,
             k2_scale=None, **overrides):
        """The ExampleSpec of a cell (the numeric and categorical values applied)."""
        example = self._example(example)
        self.check(example=example, scenario=scenario, controller=controller, observer=observer,
                   model=model, **{k: v for k, v in overrides.items() if k in _NUMBERS},
                   disturbance_family=overrides.get("disturbance_family"))
        over = {"model": DEFAULT_MODEL[example] if model is None else model,
                **{k: v for k, v in overrides.items() if v is not None}}
        if observer is not None:
            over["observer"] = observer
            over["observer_gains"] = {} if observer == "paper" or not isinstance(observer, str) \
                else example_spec(example).observer_gains
        spec = example_spec(example, scenario, controller, **over)
        merged = dict(spec.gains)
        unknown = set(gains or {}) - set(merged)
        if unknown and isinstance(controller, str):
            raise ValueError(f"gains {sorted(unknown)} do not belong to controller "
                             f"{controller!r} (its gains: {sorted(merged)})")
        merged.update(gains or {})
        if observer_gains and isinstance(spec.observer, str) and spec.observer != "paper":
            bad = set(observer_gains) - set(spec.observer_gains)
            if bad:
                raise ValueError(f"observer gains {sorted(bad)} unknown; valid: "
                                 f"{sorted(spec.observer_gains)}")
            spec = dataclasses.replace(spec, observer_gains={**spec.observer_gains,
                                                             **observer_gains})
        for scale, names in ((k1_scale, ("k1", "kp")), (k2_scale, ("k2", "ki"))):
            if scale is not None:
                for g in names:
                    if g in merged:
                        merged[g] = merged[g] * scale
        return dataclasses.replace(spec, gains=merged)

    def __call__(self, **cell):
        return build_team(self.spec(**cell))

    def columns(self, cell: dict) -> dict:
        """The table's label columns of a cell, with the defaults filled in."""
        example = self._example(cell.get("example"))
        return {"example": np.int8(example),
                "model": cell.get("model", DEFAULT_MODEL[example]),
                "controller": cell.get("controller", "paper_hosm"),
                "observer": cell.get("observer", "sto"),
                "scenario": cell.get("scenario", "noise_disturbance"),
                "feed": cell.get("feed", "observer"),
                "disturbance_family": cell.get("disturbance_family", "sinusoid")}

    def design_bounds(self, cell: dict) -> dict:
        """The perturbation-rate bound C and first-order bound |p| the default gains meet."""
        example = self._example(cell.get("example"))
        return {"C": design_c(example), "p": FIRST_ORDER_BOUND[example]}


def _choice(name, value, valid):
    if value not in valid:
        raise ValueError(f"grid factor {name!r} has invalid value {value!r}; valid: "
                         f"{list(valid)}")


EXAMPLE1 = PaperExample(1)
"""Example 1: a leader and two 3-wheel omnidirectional robots (Table 1)."""
EXAMPLE2 = PaperExample(2)
"""Example 2: a leader and three 4-wheel Mecanum robots."""
PAPER_EXAMPLES = PaperExample()
"""Either example, chosen by the cell's ``example`` (default 2); the default Study builder."""
