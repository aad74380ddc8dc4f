"""The files a tuning run writes, and reading its tuned_gains.json back."""

from __future__ import annotations

import dataclasses
import json
import os


def write_outputs(out_dir, prob, log, validation, tuned, improved, extra) -> dict:
    """log.parquet, validation.csv/.md, convergence.png and tuned_gains.json; their paths."""
    from ..reports.tuning import convergence_figure, validation_markdown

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
           "study_cell": {k: v for k, v in prob.cell_problem.columns.items()},
           "settings": {k: (dataclasses.asdict(v) if dataclasses.is_dataclass(v) else v)
                        for k, v in dataclasses.asdict(s).items()},
           "grad_mode": extra["grad_mode"], "gradient_timings": extra["timings"]}
    with open(paths["gains"], "w") as f:
        json.dump(doc, f, indent=1, default=float)
    return paths


def load_gains(path: str) -> tuple[dict, int | None]:
    """(Study.gains overrides {controller: {...}, 'observer': {...}}, example the gains were
    tuned for or None) of a tuned_gains.json; a clear error for a file that is not one."""
    try:
        with open(path) as f:
            doc = json.load(f)
    except (OSError, ValueError) as err:
        raise ValueError(f"--gains {path!r}: cannot read a gains JSON ({err})") from None
    if not isinstance(doc, dict) or "controller" not in doc or not isinstance(doc.get("gains"),
                                                                              dict):
        raise ValueError(f"--gains {path!r}: expected the tuned_gains.json of `mowr-jax tune` "
                         f"(keys 'controller' and 'gains')")
    try:
        out = {doc["controller"]: {k: float(v) for k, v in doc["gains"].items()}}
        if doc.get("observer_gains"):
            out["observer"] = {k: float(v) for k, v in doc["observer_gains"].items()}
    except (TypeError, ValueError):
        raise ValueError(f"--gains {path!r}: gains must be numbers") from None
    return out, (doc.get("study_cell") or {}).get("example")
