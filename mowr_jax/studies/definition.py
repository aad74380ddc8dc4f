"""Study definitions: a team builder, grid factors, random factors, teams per cell.

A study file defines ``STUDY = Study(...)`` and runs nothing at import. The study's ``builder``
(:mod:`.builder`) turns the values of one grid cell into the cell's base team; by default it is
the paper's examples (:class:`mowr_jax.paper.examples.PaperExample`), so a study that only
names the paper's factors reads as before. Grid factors (:class:`~.factors.GridFactor`, or
``name: values`` in the ``grid`` dict) are crossed; ``base`` holds values shared by every cell.
Random factors (:mod:`.builtin_factors` by name, or factor objects such as
:class:`~.factors.RandomFactor`) are drawn for every run from the run's key (see
:mod:`.factors` for the key schedule). Everything that can be checked without building a team
is checked when the Study is built; :meth:`Study.check` builds every cell's base team (cheap,
nothing is compiled) and checks that every factor applies to it.
"""

from __future__ import annotations

import dataclasses
import hashlib
import itertools
import json
import math

from .builder import CONFIG_KEYS, build_cell, check_cell, identity, parameters, sources
from .builtin_factors import BUILTIN_GRID, Seeds, factors_from_spec, prepare_team
from .factors import GridFactor, key_id, qualified_name, value_identity

TS_RANGE = (1e-6, 1.0)
"""Valid sampling periods [s] of a study or a cell."""
MIN_STEPS = 5
"""Fewest samples of a horizon: the final window of final_error_rms (samples k >= ceil(0.8 K))
is empty below 5."""


def default_builder():
    from ..paper.builder import PaperExample

    return PaperExample()


def _grid_factors(grid) -> tuple[GridFactor, ...]:
    if not isinstance(grid, (dict, list, tuple)):
        raise ValueError(f"grid must be a dict name -> values or a list of GridFactor, got "
                         f"{type(grid).__name__}")
    items = grid if isinstance(grid, (list, tuple)) else [
        v if isinstance(v, GridFactor) else (k, v) for k, v in dict(grid).items()]
    out = []
    for item in items:
        if isinstance(item, GridFactor):
            out.append(item)
        elif isinstance(item, tuple) and len(item) == 2:
            name, values = item
            out.append(BUILTIN_GRID[name](values) if name in BUILTIN_GRID else
                       GridFactor(name, values))
        else:
            raise ValueError(f"grid entries must be name: values or GridFactor objects, got "
                             f"{item!r}")
    names = [g.name for g in out]
    if len(set(names)) != len(names):
        raise ValueError(f"grid factor names repeat: {names}")
    for g in out:  # two equal values would be two identical cells
        seen = [json.dumps(value_identity(v), sort_keys=True, default=str) for v in g.values]
        repeated = [v for v in seen if seen.count(v) > 1]
        if repeated:
            raise ValueError(f"grid factor {g.name!r} repeats the value {repeated[0]} (two cells "
                             f"alike); give each value once")
    return tuple(out)


@dataclasses.dataclass(frozen=True)
class Study:
    """A Monte Carlo study.

    builder: how a cell's base team is built (default: the paper's examples). grid: name ->
    values (crossed), or a list of GridFactor. random: name -> distribution / factor, or a list
    of factors. base: values shared by every cell (builder arguments or cell settings such as
    Ts). teams_per_cell, horizon [s], Ts [s] (default sampling period), eps_consensus, seed.
    gains: optional gain overrides, controller name -> {gain: value}, "observer" -> {...}, and
    optionally "example" -> 1 or 2 to apply them to that example's cells only (tuned gains
    belong to one cell; `run --gains FILE` sets it); passed to builders that take ``gains``.
    target: optional (eps, delta), the claim the study is to certify per cell, "P(fail) <= eps
    with confidence 1 - delta" (0 < eps, delta < 1; stored in the table's metadata, where
    ``summarize`` reads it to give each cell's verdict; ``mowr-jax plan`` gives the runs
    needed; part of the digest only when set).
    """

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
    builder: object = None
    target: tuple | None = None

    def __post_init__(self):
        owner = f"Study {self.name}"
        if not isinstance(self.name, str) or not self.name or \
                not all(c.isalnum() or c in "_-" for c in self.name):
            raise ValueError(f"Study.name must be letters, digits, '_' or '-', got {self.name!r}")
        if not isinstance(self.description, str):
            raise ValueError(f"{owner}: description must be a string, got "
                             f"{type(self.description).__name__}")
        if self.builder is None:
            object.__setattr__(self, "builder", default_builder())
        if not callable(self.builder):
            raise ValueError(f"{owner}: builder must be a function or object that builds a Team "
                             f"from a cell's values, got {self.builder!r}")
        try:
            grid = _grid_factors(self.grid)
            factors = factors_from_spec(self.random)
        except ValueError as err:
            raise ValueError(f"{owner}: {err}") from None
        object.__setattr__(self, "grid", {g.name: g.values for g in grid})
        object.__setattr__(self, "_grid", grid)
        object.__setattr__(self, "random", {f.name: f for f in factors})
        self._check_keys(owner)
        self._check_numbers(owner)
        if not isinstance(self.base, dict):
            raise ValueError(f"{owner}: base must be a dict of cell values, got {self.base!r}")
        self._check_gains(owner)
        self._check_target(owner)
        for cell in self.cells():
            self._check_cell(cell, owner)
        # identity now: the source files of user objects are hashed as they are when the
        # study is defined (a later edit of the file must not change this study's digest)
        object.__setattr__(self, "_resolved", self._resolve())

    # -- validation
    def _check_keys(self, owner):
        ids = {}
        for name in ["seeds", *self.random, *self._grid_random_names()]:
            other = ids.setdefault(key_id(name), name)
            if other != name:
                raise ValueError(f"{owner}: random factors {other!r} and {name!r} hash to the "
                                 f"same key id; rename one")
        clash = set(self.grid) & set(self.base)
        if clash:
            raise ValueError(f"{owner}: {sorted(clash)} are both grid factors and base values")
        self._check_factor_clashes(owner)

    def _check_factor_clashes(self, owner):
        """Refuse factors of which one would silently void the other: a grid factor that sets a
        random factor the study also draws (cell_random replaces the study's by the grid's: a
        user's sensor_bias was dropped under sensor_bias_size), and wheel_fault with
        fault_location (wheel_fault replaces the faults that fault_location moves, or is
        moved after recording where it put the fault)."""
        for g in self._grid:
            if g.random is None:
                continue
            drawn = sorted(set().union(*(g.random(v) for v in g.values)) & set(self.random))
            if drawn:
                raise ValueError(f"{owner}: grid factor {g.name!r} sets the random factor "
                                 f"{drawn[0]!r} of its cells, which the study's random factors "
                                 f"also draw: the grid's would silently replace the study's; "
                                 f"drop one of them")
        if {"wheel_fault", "fault_location"} <= set(self.random):
            raise ValueError(f"{owner}: random factors 'wheel_fault' and 'fault_location' both "
                             f"place the wheel fault (wheel_fault replaces the faults "
                             f"fault_location moves); use wheel_fault alone (it draws the "
                             f"follower and wheel) or the grid factors with fault_location")

    def _grid_random_names(self):
        names = set()
        for g in self._grid:
            if g.random is not None:
                for v in g.values:
                    names |= set(g.random(v))
        return sorted(names - set(self.random))

    def _check_numbers(self, owner):
        if isinstance(self.teams_per_cell, bool) or not isinstance(self.teams_per_cell, int) \
                or self.teams_per_cell < 1:
            raise ValueError(f"{owner}: teams_per_cell must be an integer >= 1, got "
                             f"{self.teams_per_cell!r}")
        for field in ("horizon", "Ts", "eps_consensus"):
            v = getattr(self, field)
            if isinstance(v, bool) or not (isinstance(v, (int, float)) and math.isfinite(v)
                                           and v > 0):
                raise ValueError(f"{owner}: {field} must be a number > 0, got {v!r}")
        from ..random_streams import check_seed

        check_seed(self.seed, f"{owner}: seed")

    def _check_gains(self, owner):
        from ..controllers import CONTROLLERS

        for who, values in self.gains.items():
            if who == "example":
                if values not in (1, 2):
                    raise ValueError(f"{owner}: gains['example'] must be 1 or 2, got {values!r}")
                continue
            if who not in (*CONTROLLERS, "observer") or not isinstance(values, dict):
                raise ValueError(f"{owner}: gains[{who!r}]: keys must be controller names "
                                 f"{sorted(CONTROLLERS)} or 'observer', each mapping gain names "
                                 f"to numbers")
            for g, v in values.items():
                if isinstance(v, bool) or not isinstance(v, (int, float)) or \
                        not math.isfinite(v) or v < 0:
                    raise ValueError(f"{owner}: gains[{who!r}][{g!r}] must be a finite number "
                                     f">= 0, got {v!r}")

    def _check_target(self, owner):
        if self.target is None:
            return
        from .certify import check_target

        try:
            object.__setattr__(self, "target", check_target(self.target))
        except ValueError as err:
            raise ValueError(f"{owner}: {err}") from None

    def _check_cell(self, cell, owner):
        Ts = cell.get("Ts", self.Ts)
        source = "grid value" if "Ts" in self.grid else ("base value" if "Ts" in self.base
                                                           else "Ts")
        if isinstance(Ts, bool) or not isinstance(Ts, (int, float)) or \
                not TS_RANGE[0] <= Ts <= TS_RANGE[1]:
            raise ValueError(f"{owner}: {source} Ts = {Ts!r} is invalid; valid: numbers in "
                             f"[{TS_RANGE[0]}, {TS_RANGE[1]}] [s]")
        steps = self.horizon / Ts
        if abs(steps - round(steps)) > 1e-9 * max(1.0, steps):
            raise ValueError(f"{owner}: {source} Ts = {Ts} does not divide the horizon "
                             f"({self.horizon}); {self.horizon}/{Ts} = {steps:g} (Ts must divide "
                             f"the horizon)")
        if round(steps) < MIN_STEPS:
            raise ValueError(f"{owner}: the horizon ({self.horizon} s) is {round(steps)} samples "
                             f"of Ts = {Ts}; at least {MIN_STEPS} are needed for every metric to "
                             f"be defined (final_error_rms averages the last 20 %)")
        check_cell(self.builder, self._builder_cell(cell), f"{owner}, cell {_show(cell)}")

    def check(self) -> None:
        """Build every cell's base team and check that every factor applies to it (raises a
        ValueError naming the cell, the factor and the model). Nothing is compiled."""
        for cell in self.cells():
            owner = f"Study {self.name}, cell {_show(cell)}"
            team = self.base_team(cell).team
            for factor in self.cell_random(cell).values():
                try:
                    factor.check(team)
                except ValueError as err:
                    raise ValueError(f"{owner}: {err}") from None

    # -- cells
    @property
    def n_steps(self) -> int:
        return int(round(self.horizon / self.Ts))

    def cells(self) -> list[dict]:
        """Every combination of the grid factors' values (in definition order), with the base
        values (gain overrides added for builders that take ``gains``)."""
        names = [g.name for g in self._grid]
        out = []
        for combo in itertools.product(*(g.values for g in self._grid)):
            cell = dict(self.base)
            cell.update(dict(zip(names, combo)))
            out.append(self._with_gains(cell))
        return out

    def _with_gains(self, cell):
        if not self.gains:
            return cell
        names, defaults = parameters(self.builder)
        if names is not None and "gains" not in names:
            return cell
        controller = cell.get("controller", defaults.get("controller"))
        example = cell.get("example", defaults.get("example") or 2)
        if self.gains.get("example", example) != example:
            return cell
        if isinstance(controller, str) and controller in self.gains:
            cell["gains"] = dict(self.gains[controller])
        if "observer" in self.gains:
            cell["observer_gains"] = dict(self.gains["observer"])
        return cell

    def _builder_cell(self, cell):
        """The cell without the grid factors that act on the built team (apply=...) or on its
        random factors, which are not builder arguments."""
        skip = {g.name for g in self._grid if g.apply is not None or g.random is not None}
        return {k: v for k, v in cell.items() if k not in skip}

    def base_team(self, cell):
        """The BuiltCell (base team, config settings) of a cell, grid ``apply`` factors done."""
        owner = f"Study {self.name}, cell {_show(cell)}"
        built = build_cell(self.builder, self._builder_cell(cell), owner)
        team = built.team
        for g in self._grid:
            if g.apply is not None and g.name in cell:
                team = g.apply(team, cell[g.name])
        # the optional fields the cell's random factors draw: on, at their neutral values
        team = prepare_team(team, self.cell_random(cell).values())
        return dataclasses.replace(built, team=team)

    def cell_random(self, cell) -> dict:
        """The random factors of a cell (the study's, plus those its grid values set)."""
        random = dict(self.random)
        for g in self._grid:
            if g.random is not None and g.name in cell:
                random.update(g.random(cell[g.name]))
        return random

    def cell_factors(self, cell) -> tuple:
        """The cell's random factors in application order, the seeds first."""
        return (Seeds(), *self.cell_random(cell).values())

    def cell_config(self, cell, built, **overrides):
        """The SimConfig of a cell: the study's horizon and eps_consensus, the cell's settings."""
        from ..engine.config import SimConfig

        settings = {**built.config, **{k: cell[k] for k in CONFIG_KEYS if k in cell}}
        Ts = settings.pop("Ts", self.Ts)
        horizon = overrides.pop("horizon", self.horizon)
        return SimConfig(Ts=Ts, n_steps=int(round(horizon / Ts)), eps_consensus=self.eps_consensus,
                         **{**settings, **overrides})

    def grid_factor(self, name) -> GridFactor:
        return next(g for g in self._grid if g.name == name)

    # -- identity
    def with_overrides(self, *, teams: int | None = None, seed: int | None = None,
                       gains: dict | None = None) -> Study:
        changes = {"gains": {**self.gains, **(gains or {})}}
        if teams is not None:
            changes["teams_per_cell"] = teams
        if seed is not None:
            changes["seed"] = seed
        return dataclasses.replace(self, grid=list(self._grid), random=dict(self.random),
                                   base=dict(self.base), **changes)

    def resolved(self) -> dict:
        """The full definition as JSON-able data (hashed for resume, stored in the table)."""
        return json.loads(json.dumps(self._resolved, default=str))

    def _resolve(self) -> dict:
        user_objects = [self.builder]
        for g in self._grid:
            user_objects += [f for f in (g.apply, g.random) if f is not None]
            user_objects += [v for v in g.values if not isinstance(v, (int, float, str, bool))]
        for f in self.random.values():
            user_objects += [f] + [getattr(f, a) for a in ("apply", "record", "shape")
                                   if callable(getattr(f, a, None))]
        return {
            "name": self.name, "description": self.description,
            "builder": identity(self.builder),
            "grid": {g.name: value_identity(list(g.values)) for g in self._grid},
            "grid_factors": {g.name: {"apply": g.apply is not None, "labels": g.labels,
                                      "random": g.random is not None,
                                      **_bound_values("apply", g.apply),
                                      **_bound_values("random", g.random)}
                             for g in self._grid if g.apply or g.labels or g.random},
            "random": {k: v.describe() for k, v in self.random.items()},
            "teams_per_cell": self.teams_per_cell, "horizon": self.horizon, "Ts": self.Ts,
            "eps_consensus": self.eps_consensus, "seed": self.seed,
            "base": value_identity(self.base), "sources": sources(user_objects),
            **({"gains": self.gains} if self.gains else {}),
            **({"target": {"eps": self.target[0], "delta": self.target[1]}}
               if self.target is not None else {}),
        }

    def digest(self) -> str:
        blob = json.dumps(self.resolved(), sort_keys=True, default=str).encode()
        return hashlib.sha256(blob).hexdigest()[:16]


def _bound_values(role: str, fn) -> dict:
    """The values a grid factor's function carries with it (a closure's variables, a partial's
    arguments), for the digest: two grid factors that differ only in such an option (e.g. the
    static maximum delay) must not share a digest. {} when there are none (so the digests of
    studies without them do not change)."""
    if fn is None:
        return {}
    bound = {}
    if hasattr(fn, "func") and hasattr(fn, "keywords"):  # functools.partial
        bound = {"args": list(fn.args), **dict(fn.keywords)}
        fn = fn.func
    code, cells = getattr(fn, "__code__", None), getattr(fn, "__closure__", None)
    if code is not None and cells:
        for name, cell in zip(code.co_freevars, cells):
            try:
                value = cell.cell_contents
            except ValueError:  # an empty cell
                continue
            if not callable(value) or isinstance(value, type):
                bound[name] = value
            else:  # a function it calls: its own bound values (and its name)
                bound[name] = {"function": qualified_name(value),
                               **_bound_values("inner", value).get("inner_bound", {})}
    return {f"{role}_bound": value_identity(bound)} if bound else {}


def _show(cell: dict) -> str:
    return "{" + ", ".join(f"{k}={v!r}" for k, v in cell.items()
                           if k not in ("gains", "observer_gains")) + "}"
