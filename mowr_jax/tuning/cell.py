"""The study cell that tuning and the worst-case search work on, for any team builder.

:func:`select_cell` picks one cell of a study by its controller and optional column values
(``where``: e.g. ``{"example": 2, "scenario": "noise_disturbance"}``, matched against the
cell's table columns). If no cell has the controller and the builder takes a ``controller``
argument, the controller is set on the matching cells (tune any registered controller on a
study's scenario distribution). :func:`cell_problem` builds what both need: the base team, the
config at the requested horizon and the cell's random factors.
"""

from __future__ import annotations

import dataclasses
import math

from ..studies.builder import parameters
from ..studies.definition import MIN_STEPS
from ..studies.factors import value_label
from ..studies.table import cell_columns, controller_label

SCALE_FACTORS = ("k1_scale", "k2_scale")
"""Grid values that scale gains: dropped from the selected cell (tuning sets the gains)."""


def select_cell(study, controller: str, where: dict | None = None) -> dict:
    """The one cell of `study` with `controller` and the `where` column values."""
    where = {k: v for k, v in (where or {}).items() if v is not None}
    from ..controllers import CONTROLLERS

    if "controller" in where and where["controller"] != controller:
        raise ValueError(f"the cell filter controller={where['controller']!r} is not the "
                         f"controller to tune or search, {controller!r}: name it as that "
                         f"controller (--controller {where['controller']}, or the settings' "
                         f"controller) and choose the cell by its other columns")

    names, _ = parameters(study.builder)
    takes_controller = (names is None or "controller" in names) and controller in CONTROLLERS
    found = []
    for cell in study.cells():
        cell = {k: v for k, v in cell.items() if k not in (*SCALE_FACTORS, "gains")}
        columns = cell_columns(study, cell)
        if any(columns.get(k, cell.get(k)) != v for k, v in where.items()):
            continue
        if controller_label(study, cell) != controller:
            if not takes_controller:
                continue
            cell["controller"] = controller
        if cell not in found:
            found.append(cell)
    if not found:
        labels = sorted({str(controller_label(study, c)) for c in study.cells()})
        if controller not in labels and controller not in CONTROLLERS:
            raise ValueError(f"unknown controller {controller!r}: not a controller of study "
                             f"{study.name!r} ({labels}) nor a registered one "
                             f"({sorted(CONTROLLERS)})")
        raise ValueError(f"study {study.name!r} has no cell with controller {controller!r}"
                         + (f" and {where}" if where else ""))
    if len(found) > 1:
        varying = sorted({k for c in found for k in c if any(c.get(k) != o.get(k) for o in found)})
        shown = "; ".join(", ".join(f"{k}={value_label(c.get(k))}" for k in varying)
                          for c in found[:6])
        raise ValueError(f"study {study.name!r} has {len(found)} cells for controller "
                         f"{controller!r}; choose one by {varying} (--cell KEY=VALUE, or "
                         f"--example / --scenario; cells: {shown}"
                         f"{' ...' if len(found) > 6 else ''})")
    return found[0]


@dataclasses.dataclass(frozen=True)
class CellProblem:
    """A study cell ready to simulate: base team (unbatched), config, random factors."""

    study: object
    cell: dict
    team: object
    config: object
    factors: tuple
    columns: dict

    @property
    def bounds(self) -> dict | None:
        """The builder's design bounds {"C", "p"} of this cell, or None."""
        fn = getattr(self.study.builder, "design_bounds", None)
        return fn(self.cell) if callable(fn) else None

    def describe(self) -> str:
        return ", ".join(f"{k} {value_label(v)}" for k, v in self.columns.items()
                         if k != "controller")


def cell_problem(study, cell: dict, *, horizon: float, **config) -> CellProblem:
    """Build the cell's base team and its config at `horizon` (a multiple of the cell's Ts)."""
    built = study.base_team(cell)
    Ts = built.config.get("Ts", cell.get("Ts", study.Ts))
    steps = round(horizon / Ts)
    if not (isinstance(horizon, (int, float)) and math.isfinite(horizon) and horizon > 0) \
            or steps < 1 or abs(steps * Ts - horizon) > 1e-9 * horizon:
        raise ValueError(f"horizon ({horizon}) must be a positive multiple of Ts ({Ts})")
    if steps < MIN_STEPS:
        raise ValueError(f"horizon ({horizon}) is {steps} samples of Ts = {Ts}; at least "
                         f"{MIN_STEPS} are needed for every metric to be defined "
                         f"(final_error_rms averages the last 20 %)")
    cfg = study.cell_config(cell, built, horizon=horizon, **config)
    for factor in study.cell_random(cell).values():
        factor.check(built.team)
    return CellProblem(study=study, cell=cell, team=built.team, config=cfg,
                       factors=study.cell_factors(cell), columns=cell_columns(study, cell))
