"""Rare failures of one study cell: P(fail) by importance sampling (issue 13, section 4).

Failure is what :mod:`.summary` calls it: a run that does not finish with status ok and
converged; or, with ``metric`` and ``threshold``, a run whose status is not ok or whose metric
is above the threshold (NaN counts as above). The estimator is the cross-entropy method of
:mod:`.cross_entropy` on the cell's standard-normal space (:mod:`.latent`): every scalar the
cell's factors draw from a distribution is a coordinate; the noise streams and the draws that
do not go through a distribution stay nominal (unbiased; they add variance only). A cell with
no such draw at all is refused.

The levels are steered by a continuous score, higher nearer to failure: by default
``final_error_rms`` (the consensus error over the last 20 % of the horizon, which grows
continuously towards the failures of the consensus band); with a threshold, the thresholded
metric; ``score`` picks another metric. Every failed run scores +inf. The score only changes
the efficiency, never the expectation of the estimate.

Runs are simulated as the study's runner does (float32, the cell's config at the study's
horizon, ``invalid='status'``); each stage is padded to whole chunks of ``chunk_size x
devices`` teams (padding teams are copies, not counted), so one compiled simulation serves
every stage. Results depend on the seed alone, not on ``chunk_size`` or ``devices``.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from .cross_entropy import Estimate, Settings, cross_entropy

DEFAULT_SCORE = "final_error_rms"


@dataclasses.dataclass(frozen=True)
class Failure:
    """What counts as a failure and which metric steers the levels (module docstring)."""

    metric: str | None = None
    threshold: float | None = None
    score: str | None = None

    def __post_init__(self):
        from ..metrics import METRIC_NAMES

        numeric = [m for m in METRIC_NAMES if m != "converged"]
        for field in ("metric", "score"):
            v = getattr(self, field)
            if v is not None and v not in numeric:
                raise ValueError(f"{field} {v!r} is not a metric; valid: {numeric}")
        if (self.metric is None) != (self.threshold is None):
            raise ValueError("metric and threshold go together (a run fails when its metric "
                             "is above the threshold); give both or neither")
        t = self.threshold
        if t is not None and (isinstance(t, bool) or not isinstance(t, (int, float))
                              or not np.isfinite(t)):
            raise ValueError(f"threshold must be a finite number, got {t!r}")

    @property
    def score_metric(self) -> str:
        return self.score or self.metric or DEFAULT_SCORE

    def describe(self) -> str:
        if self.metric is None:
            return "status not ok, or not converged (the consensus band missed at the end)"
        return f"status not ok, or {self.metric} > {self.threshold:g} (NaN counts as above)"

    def __call__(self, metrics: dict, status) -> tuple[np.ndarray, np.ndarray]:
        """(score, fail) of simulated runs."""
        ok = np.asarray(status) == 0
        if self.metric is None:
            fail = ~(ok & np.asarray(metrics["converged"], bool))
        else:
            value = np.asarray(metrics[self.metric], np.float64)
            fail = ~ok | ~(value <= self.threshold)
        return np.asarray(metrics[self.score_metric], np.float64), fail


@dataclasses.dataclass
class CellEstimate:
    """The estimate of one cell with its latent space and cell description."""

    estimate: Estimate
    latent: object
    cell: dict
    columns: dict
    failure: Failure
    study: str

    def summary(self) -> dict:
        from .factors import value_label

        out = self.estimate.summary()
        names = self.latent.names
        out["mean"] = dict(zip(names, out["mean"]))
        out.update(study=self.study, cell={k: value_label(v) for k, v in self.columns.items()},
                   failure=self.failure.describe(), score=self.failure.score_metric,
                   coordinates=names, nominal_factors=list(self.latent.nominal),
                   method="cross-entropy importance sampling (mean-shifted standard normal "
                          "per scalar draw, defensive mixture in the final stage)")
        return out


def select(study, where: dict) -> dict:
    """The one cell of `study` whose table columns (or cell values) match `where`."""
    from .factors import value_label
    from .table import cell_columns

    cells = study.cells()
    if len(cells) > 1 or where:
        for key in where:
            if not any(key in cell_columns(study, c) or key in c for c in cells):
                known = sorted({k for c in cells for k in cell_columns(study, c)})
                raise ValueError(f"--cell {key}=...: study {study.name!r} has no column "
                                 f"{key!r}; its columns: {known}")
    found = [c for c in cells if all(
        str(value_label(cell_columns(study, c).get(k, c.get(k)))) == str(v)
        for k, v in where.items())]
    if len(found) == 1:
        return found[0]
    columns = [cell_columns(study, c) for c in cells]
    differ = [k for k in columns[0] if len({str(col.get(k)) for col in columns}) > 1]
    shown = lambda c: ", ".join(f"{k}={value_label(v)}" for k, v in
                                cell_columns(study, c).items() if k in differ) or "the one cell"
    if not found:
        raise ValueError(f"study {study.name!r} has no cell with {where}; its cells: "
                         + "; ".join(shown(c) for c in cells[:8])
                         + (" ..." if len(cells) > 8 else ""))
    varying = sorted({k for c in found for k, v in cell_columns(study, c).items()
                      if any(cell_columns(study, o).get(k) != v for o in found)})
    raise ValueError(f"study {study.name!r} has {len(found)} cells matching {where}; choose "
                     f"one with --cell KEY=VALUE for {varying}")


def _start(start, names, what: str = "start (the 'mean' of an estimate.json)") -> tuple:
    bad = [f"{k}={v!r}" for k, v in (start.items() if isinstance(start, dict) else ())
           if isinstance(v, bool) or not isinstance(v, (int, float)) or not np.isfinite(v)]
    if not isinstance(start, dict) or bad:
        raise ValueError(f"{what} must map coordinate names to finite numbers, got "
                         f"{bad[:3] if bad else type(start).__name__}")
    unknown = sorted(set(start) - set(names))
    if unknown:
        raise ValueError(f"{what} names coordinates {unknown[:5]} that this cell does not "
                         f"have; its coordinates: {names}")
    return tuple(float(start.get(n, 0.0)) for n in names)


def _start_at(values: dict, latent) -> dict:
    from .latent import latent_of

    _start(values, latent.names, "start_at (drawn values)")  # names and numbers
    return {name: latent_of(latent.coordinate(latent.names.index(name))[0], float(v),
                            f"start_at {name}={v}") for name, v in values.items()}


def _evaluator(study, cell, failure: Failure, chunk_size: int, devices: int):
    """(latent space, evaluate(z, keys) -> (score, fail)) of a cell."""
    import equinox as eqx
    import jax
    import jax.numpy as jnp

    from ..engine import simulate_async
    from ..engine.simulate import cast_floats
    from .latent import discover

    built = study.base_team(cell)
    base = cast_floats(built.team, jnp.float32)
    cfg = study.cell_config(cell, built, chunk_size=chunk_size)
    latent = discover(base, study.cell_factors(cell))
    if latent.dim == 0:
        raise ValueError(f"study {study.name!r}: no random factor of this cell draws from a "
                         f"distribution with a quantile function (factors: "
                         f"{list(latent.nominal)}); nothing to importance-sample")

    @eqx.filter_jit
    def perturb(keys, z):
        return jax.vmap(lambda k, x: latent.perturb(base, k, x)[0])(keys, z)

    block = chunk_size * devices

    def evaluate(z, keys):
        n = len(z)
        pad = -n % block
        idx = np.concatenate([np.arange(n), np.full(pad, n - 1)])
        zp, kp = jnp.asarray(z[idx]), keys[jnp.asarray(idx)]
        parts = [perturb(kp[i:i + chunk_size], zp[i:i + chunk_size])
                 for i in range(0, n + pad, chunk_size)]
        teams = jax.tree_util.tree_map(lambda *a: jnp.concatenate(a), *parts)
        result = simulate_async(teams, cfg, devices=devices, invalid="status")()
        metrics = {k: np.asarray(v)[:n] for k, v in result.metrics.items()}
        return failure(metrics, np.asarray(result.status)[:n])

    return latent, evaluate


def estimate_cell(study, cell: dict, settings: Settings | None = None, *,
                  failure: Failure | None = None, chunk_size: int = 512, devices: int = 1,
                  start: dict | None = None, start_at: dict | None = None,
                  say=lambda msg: None) -> CellEstimate:
    """P(fail) of one cell of `study` (a cell of ``study.cells()``, e.g. from :func:`select`)
    by cross-entropy importance sampling; see the module docstring. start: the first stage's
    mean shift by coordinate name (e.g. the ``mean`` of an earlier estimate.json; missing
    coordinates 0), instead of ``settings.mean0``; start_at: drawn values by coordinate name
    (e.g. a worst case found by search, ``{"disturbance_amp_scale": 5.0}``), placed in the
    standard-normal space through each draw's CDF (they override ``start``)."""
    from .table import cell_columns

    settings = Settings() if settings is None else settings
    failure = Failure() if failure is None else failure
    for name, v in (("chunk_size", chunk_size), ("devices", devices)):
        if isinstance(v, bool) or not isinstance(v, int) or v < 1:
            raise ValueError(f"{name} must be a whole number >= 1, got {v!r}")
    study.check()
    latent, evaluate = _evaluator(study, cell, failure, chunk_size, devices)
    if start is not None or start_at is not None:
        mean = dict(zip(latent.names, _start(start or {}, latent.names)))
        mean.update(_start_at(start_at or {}, latent))
        settings = dataclasses.replace(settings, mean0=tuple(mean.values()))
    say(f"{latent.dim} coordinates ({', '.join(latent.names[:6])}"
        f"{' ...' if latent.dim > 6 else ''}); nominal: {list(latent.nominal)}")
    est = cross_entropy(evaluate, latent.dim, settings, say=say)
    return CellEstimate(estimate=est, latent=latent, cell=cell,
                        columns=cell_columns(study, cell), failure=failure, study=study.name)
