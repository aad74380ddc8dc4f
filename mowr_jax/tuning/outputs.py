"""The files a tuning run writes, and reading its tuned_gains.json back."""

from __future__ import annotations

import dataclasses
import json
import math
import os


def write_outputs(out_dir, prob, log, validation, tuned, improved, extra) -> dict:
    """log.parquet, validation.csv/.md, convergence.png and tuned_gains.json; their paths."""
    from ..reports.tuning import convergence_figure, validation_markdown
    from ..studies.factors import value_label

    s = prob.settings
    paths = {k: os.path.join(out_dir, f) for k, f in (
        ("log", "log.parquet"), ("plot", "convergence.png"), ("md", "validation.md"),
        ("csv", "validation.csv"), ("gains", "tuned_gains.json"))}
    tmp = paths["log"] + ".tmp"
    log.to_parquet(tmp, index=False)
    os.replace(tmp, paths["log"])
    validation.to_csv(paths["csv"], index=False)
    with open(paths["md"], "w") as f:
        f.write(validation_markdown(validation, prob, tuned, improved, extra))
    convergence_figure(log, paths["plot"], f"tuning {s.controller}: {s.teams} teams x "
                       f"{s.horizon:g} s, {extra['grad_mode']} mode")
    controller_gains = {k: tuned[k] for k in prob.space.names}
    observer_gains = {n: tuned[f"observer_{n}"] for n in prob.space.observer_names}
    doc = {"controller": s.controller, "gains": controller_gains,
           **({"observer_gains": observer_gains} if observer_gains else {}),
           "initial": prob.initial_all(), "improved": improved,
           "conditions": prob.conditions(controller_gains),
           "study_cell": {k: value_label(v) for k, v in prob.cell_problem.columns.items()},
           "settings": {k: (dataclasses.asdict(v) if dataclasses.is_dataclass(v) else v)
                        for k, v in dataclasses.asdict(s).items()},
           "grad_mode": extra["grad_mode"], "gradient_timings": extra["timings"]}
    with open(paths["gains"], "w") as f:
        json.dump(doc, f, indent=1, default=float)
    return paths


def load_gains(path: str) -> tuple[dict, int | None]:
    """(Study.gains overrides {controller: {...}, 'observer': {...}}, example the gains were
    tuned for or None) of a tuned_gains.json; a one-line ValueError naming the file and the
    field for a file that is not one: unreadable, not JSON, not an object, a controller that is
    not a name, gains that are not finite numbers, a study_cell or example of the wrong type."""
    try:
        with open(path, "rb") as f:
            doc = json.loads(f.read().decode())
    except (OSError, ValueError) as err:  # UnicodeDecodeError and JSONDecodeError included
        reason = getattr(err, "strerror", None) or " ".join(str(err).split())
        raise ValueError(f"--gains {path!r}: cannot read a gains JSON ({reason})") from None
    if not isinstance(doc, dict) or "controller" not in doc or not isinstance(doc.get("gains"),
                                                                              dict):
        raise ValueError(f"--gains {path!r}: expected the tuned_gains.json of `mowr-jax tune` "
                         f"(keys 'controller' and 'gains')")
    bad = lambda field, value, want: ValueError(
        f"--gains {path!r}: {field} must be {want}, got {value!r}")
    controller = doc["controller"]
    if not isinstance(controller, str) or not controller:
        raise bad("'controller'", controller, "a controller name")
    out = {controller: _numbers(doc["gains"], "gains", bad)}
    observer = doc.get("observer_gains")
    if observer is not None and not isinstance(observer, dict):
        raise bad("'observer_gains'", observer, "an object of gain names and numbers")
    if observer:
        out["observer"] = _numbers(observer, "observer_gains", bad)
    cell = doc.get("study_cell")
    if cell is not None and not isinstance(cell, dict):
        raise bad("'study_cell'", cell, "an object")
    example = (cell or {}).get("example")
    if example is not None and (isinstance(example, bool) or not isinstance(example, int)
                                or example not in (1, 2)):
        raise bad("study_cell 'example'", example, "1 or 2")
    return out, example


def _numbers(gains: dict, field: str, bad) -> dict[str, float]:
    """{name: float} of a gains object whose values are finite numbers (not booleans)."""
    if not gains:
        raise bad(f"{field!r}", gains, "a non-empty object of gain names and numbers")
    out = {}
    for name, value in gains.items():
        if isinstance(value, bool) or not isinstance(value, (int, float)) or \
                not math.isfinite(value):
            raise bad(f"{field}[{name!r}]", value, "a finite number")
        out[name] = float(value)
    return out
