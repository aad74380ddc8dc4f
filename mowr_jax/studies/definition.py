"""Study definitions: a base scenario, grid factors, random factors, teams per cell.

A study file ``studies/<name>.py`` defines ``STUDY = Study(...)`` and runs nothing at import.
Grid factors change the compiled program or array shapes (example, model, controller, observer,
scenario, feed, disturbance_family, and the numeric ones below) and are crossed; random factors
are distributions drawn independently for every
run from the run's key ``fold_in(PRNGKey(seed), run_index)``. Everything is validated when the
Study is built (before anything is compiled), with messages naming the field and the value.

Random factors (all optional):

=========================  ==================================================================
``noise_scale``            multiplies the scenario's measurement-noise sigma
``disturbance_amp_scale``  multiplies the scenario's disturbance amplitude (sinusoid, step
                           and band-limited parts alike)
``disturbance_omega``      disturbance frequency [rad/s] (replaces the example's)
``disturbance_phase``      phase of every follower's and channel's sinusoid [rad]
``param_error``            relative error of every physical parameter of every follower's
                           true plant (controller and observer keep the nominal values)
``x0_offset``              added to every follower's initial state (state units)
``graph_density``          random follower graph (see mowr_jax.randomize.graphs): probability
                           of each extra edge, on top of a random spanning tree
``graph_extra_pin``        probability that a follower is pinned besides the tree's root
``link_dropout``           probability that a link loses its packet, per link and sample
``leader_offset``          added to the leader's reference p0, per channel (state units)
``leader_amp_scale``       multiplies the amplitude of the leader's sinusoidal reference
=========================  ==================================================================
"""

from __future__ import annotations

import dataclasses
import hashlib
import importlib.util
import itertools
import json
import math
import os

from ..paper.examples import CONTROLLER_NAMES, DISTURBANCE_FAMILIES, SCENARIOS
from ..randomize.distributions import AbstractDistribution, parse

GRID_FACTORS = {
    "example": (1, 2),
    "model": ("table1", "paper_eq42", "mecanum4", "mecanum4_paper_jacobian"),
    "controller": CONTROLLER_NAMES,
    "observer": ("paper", "smo", "sto"),
    "scenario": SCENARIOS,
    "feed": ("true", "measurement", "observer"),
    "disturbance_family": DISTURBANCE_FAMILIES,
}
NUMERIC_GRID_FACTORS = {
    # name: (lowest, highest, integer?) ; all values are validated against the range
    "noise_sigma": (0.0, math.inf, False),       # measurement-noise sigma (state units)
    "disturbance_amp": (0.0, math.inf, False),   # disturbance amplitude (rate units)
    "param_error_size": (0.0, 0.999, False),     # size of the relative parameter error
    "k1_scale": (1e-9, math.inf, False),         # multiplies the default k1 (or kp)
    "k2_scale": (1e-9, math.inf, False),         # multiplies the default k2 (or ki)
    "Ts": (1e-6, 1.0, False),                    # sampling period [s]
    "n_followers": (1, 1000, True),              # team size (random graphs advised)
}
RANDOM_FACTORS = ("noise_scale", "disturbance_amp_scale", "disturbance_omega",
                  "disturbance_phase", "param_error", "x0_offset", "graph_density",
                  "graph_extra_pin", "link_dropout", "leader_offset", "leader_amp_scale")
PROBABILITY_FACTORS = ("graph_density", "graph_extra_pin", "link_dropout")
"""Random factors whose draws are probabilities: their support must lie in [0, 1) (dropout) or
[0, 1] (graph), checked when the study is defined."""
DEFAULT_MODEL = {1: "table1", 2: "mecanum4"}
STUDIES_DIR = os.path.join(os.path.dirname(os.path.dirname(os.path.dirname(__file__))), "studies")


@dataclasses.dataclass(frozen=True)
class Study:
    """A Monte Carlo study. ``grid`` maps factor -> tuple of values (crossed); ``random`` maps
    factor -> distribution (or a number / dict spec, see randomize.distributions.parse)."""

    name: str
    description: str
    grid: dict
    random: dict = dataclasses.field(default_factory=dict)
    teams_per_cell: int = 1000
    horizon: float = 10.0
    Ts: float = 1e-3
    eps_consensus: float = 0.05
    seed: int = 0
    base: dict = dataclasses.field(default_factory=dict)
    gains: dict = dataclasses.field(default_factory=dict)
    """Optional gain overrides: controller name -> {gain: value}, "observer" -> {l1, l2}, and
    optionally "example" -> 1 or 2 to apply them to that example's cells only (tuned gains
    belong to one example; `run --gains FILE` sets it from the file); applied to the cells
    with that controller before any k1/k2 scale factor."""

    def __post_init__(self):
        if not self.name or not all(c.isalnum() or c in "_-" for c in self.name):
            raise ValueError(f"Study.name must be letters, digits, '_' or '-', got {self.name!r}")
        for factor, values in self.grid.items():
            if factor not in GRID_FACTORS and factor not in NUMERIC_GRID_FACTORS:
                raise ValueError(f"Study {self.name}: unknown grid factor {factor!r}; valid: "
                                 f"{sorted(GRID_FACTORS) + sorted(NUMERIC_GRID_FACTORS)}")
            values = tuple(values) if isinstance(values, (list, tuple)) else (values,)
            if not values:
                raise ValueError(f"Study {self.name}: grid factor {factor!r} has no values")
            for v in values:
                if factor in GRID_FACTORS and v not in GRID_FACTORS[factor]:
                    raise ValueError(f"Study {self.name}: grid factor {factor!r} has invalid "
                                     f"value {v!r}; valid: {list(GRID_FACTORS[factor])}")
                if factor in NUMERIC_GRID_FACTORS:
                    lo, hi, integer = NUMERIC_GRID_FACTORS[factor]
                    ok = isinstance(v, int) and not isinstance(v, bool) if integer else \
                        isinstance(v, (int, float)) and not isinstance(v, bool)
                    if not ok or not (lo <= v <= hi) or (not integer and not math.isfinite(v)):
                        raise ValueError(f"Study {self.name}: grid factor {factor!r} has "
                                         f"invalid value {v!r}; valid: "
                                         f"{'integers' if integer else 'numbers'} in "
                                         f"[{lo}, {hi}]")
                if factor == "Ts":
                    steps = self.horizon / v
                    if abs(steps - round(steps)) > 1e-9 * max(1.0, steps):
                        raise ValueError(f"Study {self.name}: grid value Ts = {v} does not "
                                         f"divide the horizon ({self.horizon})")
            self.grid[factor] = values
        for factor in list(self.random):
            if factor not in RANDOM_FACTORS:
                raise ValueError(f"Study {self.name}: unknown random factor {factor!r}; valid: "
                                 f"{list(RANDOM_FACTORS)}")
            dist = self.random[factor]
            if not isinstance(dist, AbstractDistribution):
                try:
                    self.random[factor] = parse(dist)
                except ValueError as err:
                    raise ValueError(f"Study {self.name}: random factor {factor!r}: {err}") from None
            if factor in PROBABILITY_FACTORS:
                lo, hi = self.random[factor].support()
                top_ok = hi < 1 if factor == "link_dropout" else hi <= 1
                if not (lo >= 0 and top_ok):
                    valid = "[0, 1)" if factor == "link_dropout" else "[0, 1]"
                    raise ValueError(f"Study {self.name}: random factor {factor!r} draws "
                                     f"probabilities; {self.random[factor].to_dict()} can draw "
                                     f"values in [{lo}, {hi}], valid: {valid}")
        for who, values in self.gains.items():
            if who == "example":
                if values not in (1, 2):
                    raise ValueError(f"Study {self.name}: gains['example'] must be 1 or 2, got "
                                     f"{values!r}")
                continue
            if who not in (*GRID_FACTORS["controller"], "observer") or not isinstance(values, dict):
                raise ValueError(f"Study {self.name}: gains[{who!r}]: keys must be controller "
                                 f"names {list(GRID_FACTORS['controller'])} or 'observer', each "
                                 f"mapping gain names to numbers")
            for g, v in values.items():
                if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) \
                        or v < 0:
                    raise ValueError(f"Study {self.name}: gains[{who!r}][{g!r}] must be a finite "
                                     f"number >= 0, got {v!r}")
        if isinstance(self.teams_per_cell, bool) or not isinstance(self.teams_per_cell, int) \
                or self.teams_per_cell < 1:
            raise ValueError(f"Study {self.name}: teams_per_cell must be an integer >= 1, got "
                             f"{self.teams_per_cell!r}")
        for field in ("horizon", "Ts", "eps_consensus"):
            v = getattr(self, field)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ValueError(f"Study {self.name}: {field} must be a number > 0, got {v!r}")
        steps = self.horizon / self.Ts
        if abs(steps - round(steps)) > 1e-9 * max(1.0, steps):
            raise ValueError(f"Study {self.name}: Ts ({self.Ts}) must divide the horizon "
                             f"({self.horizon}); {self.horizon}/{self.Ts} = {steps:g}")

    @property
    def n_steps(self) -> int:
        return int(round(self.horizon / self.Ts))

    def cells(self) -> list[dict]:
        """Every combination of the grid factors, in definition order, with the base."""
        names = list(self.grid)
        cells = []
        for combo in itertools.product(*(self.grid[n] for n in names)):
            cell = dict(self.base)
            cell.update(dict(zip(names, combo)))
            cell.setdefault("example", 2)
            controller = cell.get("controller", "paper_hosm")
            if self.gains.get("example", cell["example"]) == cell["example"]:
                if controller in self.gains:
                    cell["gains"] = dict(self.gains[controller])
                if "observer" in self.gains:
                    cell["observer_gains"] = dict(self.gains["observer"])
            cell.setdefault("model", DEFAULT_MODEL[cell["example"]])
            if cell["model"].startswith("mecanum") != (cell["example"] == 2):
                raise ValueError(f"Study {self.name}: model {cell['model']!r} does not belong "
                                 f"to example {cell['example']}")
            cells.append(cell)
        return cells

    def with_overrides(self, *, teams: int | None = None, seed: int | None = None,
                       gains: dict | None = None) -> Study:
        changes = {}
        if gains is not None:
            changes["gains"] = {**self.gains, **gains}
        if teams is not None:
            changes["teams_per_cell"] = teams
        if seed is not None:
            changes["seed"] = seed
        changes.setdefault("gains", dict(self.gains))
        return dataclasses.replace(self, grid=dict(self.grid), random=dict(self.random),
                                   base=dict(self.base), **changes)

    def resolved(self) -> dict:
        """The full definition as JSON-able data (hashed for resume, stored in the table)."""
        return {
            "name": self.name, "description": self.description,
            "grid": {k: list(v) for k, v in self.grid.items()},
            "random": {k: v.to_dict() for k, v in self.random.items()},
            "teams_per_cell": self.teams_per_cell, "horizon": self.horizon, "Ts": self.Ts,
            "eps_consensus": self.eps_consensus, "seed": self.seed, "base": self.base,
            **({"gains": self.gains} if self.gains else {}),  # (old hashes stay valid)
        }

    def digest(self) -> str:
        blob = json.dumps(self.resolved(), sort_keys=True, default=str).encode()
        return hashlib.sha256(blob).hexdigest()[:16]


def available_studies() -> dict[str, str]:
    """name -> path of the study files shipped in studies/."""
    if not os.path.isdir(STUDIES_DIR):
        return {}
    return {f[:-3]: os.path.join(STUDIES_DIR, f) for f in sorted(os.listdir(STUDIES_DIR))
            if f.endswith(".py") and not f.startswith("_")}


def load_study(name_or_path: str) -> Study:
    """A study by name (studies/<name>.py) or by file path."""
    path = name_or_path if name_or_path.endswith(".py") else available_studies().get(name_or_path)
    if path is None or not os.path.isfile(path):
        raise ValueError(f"unknown study {name_or_path!r}; available: "
                         f"{sorted(available_studies())} (or give a path to a .py file)")
    spec = importlib.util.spec_from_file_location(f"mowr_study_{os.path.basename(path)[:-3]}",
                                                  path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    study = getattr(module, "STUDY", None)
    if not isinstance(study, Study):
        raise ValueError(f"study file {path!r} must define STUDY = Study(...)")
    return study
