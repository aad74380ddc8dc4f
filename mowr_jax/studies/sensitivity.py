"""Which random factor matters: global sensitivity of every metric of a result table, and of
failure, to every random factor of the study, from the finished table (no new runs; numpy,
scipy and pandas only).

Per **grid cell** (the cells of :func:`mowr_jax.studies.summary.cell_columns_of`): the grid
factors fix the cell, and the indices measure the random factors' influence within it. Pooling
the cells would mix the grid factors' (designed, large) effects into the random ones and depend
on which cells a study has, so there is no pooled index.

Outcomes (the runs of :mod:`.summary`): ``failure`` (1 unless status ok and converged, over
every run); ``consensus_time`` and ``reaching_time`` over every run, +inf for a run that did
not get there (or did not finish ok); every other metric over the runs with status ok (a NaN
value left out). ``converged`` is left out (``failure`` is its complement on ok runs).

Factors: the table's per-run columns that are not cell, bookkeeping or metric columns and vary
within the cell, each named with the study's random factor it records (``graph`` for
``graph_density`` and the graph columns derived from a run's graph: edges, pinned followers,
algebraic connectivity). ``noise_sigma`` and ``disturbance_amp`` are left out next to
``noise_scale`` / ``disturbance_amp_scale`` (within a cell they are the same draw times a
constant, and every index here is rank-based). A factor drawn per follower recorded as columns
``<stem>_f<i>`` (i = 0, 1, ...) enters as ``<stem>_max_abs``, the largest |value| over the
followers, and, for several stems of one factor (e.g. ``param_error_r_f0``,
``param_error_a_f0``: one stem per parameter), also ``<factor>_max_abs`` over all of them. The
built-in ``ParameterError`` records one summary itself, ``<name>_max`` = max over followers and
parameters of |factor - 1|. A random factor of the study that records no column (e.g.
``disturbance_phase``) cannot be assessed; ``attrs["unrecorded"]`` lists them.

Indices (:mod:`.sensitivity_indices`): ``delta`` (Borgonovo), ``pawn_median`` and ``pawn_max``
(PAWN), ``spearman``; each with the basic bootstrap interval at `level` from `bootstrap`
resamples of the cell's runs (seeded numpy Generator ``default_rng([seed, cell, outcome])``,
the cell's number and the outcome's in :func:`outcome_names`, so a metric's numbers do not
depend on the others asked),
``value_bc`` = 2 value - mean of the replicates (the bias-reduced estimate, as SALib's delta),
and the dummy reference: ``dummy_mean`` and ``dummy_hi``, the mean and the `level` quantile of
the index of an independent uniform column over `bootstrap` fresh draws (for Spearman: of
|rho|). ``matters`` = value > dummy_hi (|value| for Spearman): a permutation test of
independence at 1 - level, one per (cell, outcome, factor, index), not corrected for their
number (on paper_claims, factors with no effect at all, noise_scale where the noise is 0 and
disturbance_amp_scale where the disturbance is 0, got ``matters`` in 2-6 % of 347 tests);
``clear`` = the whole interval above dummy_hi (for Spearman: outside +-dummy_hi), the
conservative criterion the reports use (0 of those 347). ``p_value`` = (1 + #dummy draws >=
value) / (1 + draws).
"""

from __future__ import annotations

import re

import numpy as np
import pandas as pd

from ..metrics import METRIC_NAMES
from . import sensitivity_indices as si
from .summary import cell_columns_of

FAILURE = "failure"
TIME_METRICS = ("consensus_time", "reaching_time")
INDICES = ("delta", "pawn_median", "pawn_max", "spearman")
DEFAULT_BOOTSTRAP = 200
LEVEL = 0.95
BOOKKEEPING = ("study", "run_index", "seed", "status")
DERIVED = {"noise_sigma": "noise_scale", "disturbance_amp": "disturbance_amp_scale"}
"""A column left out when the column it is a within-cell multiple of is present."""
GRAPH_DERIVED = ("graph_edges", "graph_pinned", "graph_algebraic_connectivity")
AGENT_COLUMN = re.compile(r"^(?P<stem>[A-Za-z_]\w*?)_f(?P<agent>\d+)$")
_BOUNDS = {"spearman": (-1.0, 1.0)}


def outcome_names(table: pd.DataFrame) -> list[str]:
    """The outcomes of a table: its metrics (METRIC_NAMES order, not ``converged``), then
    ``failure``."""
    return [m for m in METRIC_NAMES if m in table.columns and m != "converged"] + [FAILURE]


def outcome(frame: pd.DataFrame, name: str) -> tuple[np.ndarray, np.ndarray]:
    """(values, mask of the runs that count) of one outcome in a cell (module docstring)."""
    ok = (frame["status"].astype(str) == "ok").to_numpy()
    every = np.ones(len(frame), bool)
    if name == FAILURE:
        return (~(ok & frame["converged"].to_numpy(bool))).astype(float), every
    v = frame[name].to_numpy(float)
    if name in TIME_METRICS:
        reached = ok & np.isfinite(v)
        if name == "consensus_time":
            reached &= frame["converged"].to_numpy(bool)
        return np.where(reached, v, np.inf), every
    return v, ok & ~np.isnan(v)


def _factor_of(column: str, random_names) -> str:
    for name in sorted(random_names, key=len, reverse=True):
        if column == name or column.startswith(name + "_"):
            return name
    return column


def candidate_columns(table: pd.DataFrame, cells) -> list[str]:
    """The per-run numeric columns that may record a random factor (module docstring)."""
    skip = set(cells) | set(BOOKKEEPING) | set(METRIC_NAMES)
    cols = [c for c in table.columns if c not in skip and not c.endswith("_level")
            and pd.api.types.is_numeric_dtype(table[c])
            and not pd.api.types.is_bool_dtype(table[c])]
    return [c for c in cols if not (c in DERIVED and DERIVED[c] in table.columns)]


def features(frame: pd.DataFrame, columns, random_names) -> dict[str, tuple[str, np.ndarray]]:
    """feature name -> (random factor, values): the columns as they are, per-follower groups
    ``<stem>_f<i>`` replaced by their max-abs features (module docstring)."""
    stems: dict[str, list[str]] = {}
    for c in columns:
        m = AGENT_COLUMN.match(c)
        if m:
            stems.setdefault(m["stem"], []).append(c)
    stems = {s: cs for s, cs in stems.items() if len(cs) >= 2}
    grouped = {c for cs in stems.values() for c in cs}
    out = {c: (_factor_of(c, random_names), frame[c].to_numpy(float)) for c in columns
           if c not in grouped}
    by_factor: dict[str, list[str]] = {}
    for stem, cs in stems.items():
        factor = _factor_of(stem, random_names)
        out[f"{stem}_max_abs"] = (factor, np.abs(frame[cs].to_numpy(float)).max(1))
        by_factor.setdefault(factor, []).append(stem)
    for factor, ss in by_factor.items():
        if len(ss) >= 2 and f"{factor}_max_abs" not in out:
            cs = [c for s in ss for c in stems[s]]
            out[f"{factor}_max_abs"] = (factor, np.abs(frame[cs].to_numpy(float)).max(1))
    return out


def unrecorded(meta: dict, columns) -> list[str]:
    """The study's random factors (metadata) that no candidate column records."""
    names = list((meta.get("study") or {}).get("random") or {})
    return [n for n in names if not any(_factor_of(c, [n]) == n for c in columns)]


def _row_base(cell: dict, name: str, feature: str, factor: str, n: int, k: int) -> dict:
    return {**cell, "metric": name, "feature": feature, "factor": factor, "runs": n,
            "slices": k}


def _empty(base: dict, note: str) -> list[dict]:
    return [{**base, "index": i, "value": np.nan, "note": note} for i in INDICES]


def _summarise(base, index, reps, null, level) -> dict:
    value = float(reps[0])
    lo, hi = si.basic_interval(value, reps[1:], level, _BOUNDS.get(index, (0.0, 1.0)))
    ref, v = (np.abs(null), abs(value)) if index == "spearman" else (null, value)
    dummy_hi = float(np.quantile(ref, level))
    return {**base, "index": index, "value": value,
            "value_bc": float(2 * value - np.nanmean(reps[1:])), "lo": lo, "hi": hi,
            "dummy_mean": float(np.mean(ref)), "dummy_hi": dummy_hi,
            "p_value": float((1 + np.sum(ref >= v)) / (1 + ref.size)),
            "matters": bool(v > dummy_hi),
            "clear": bool(lo > dummy_hi or (index == "spearman" and hi < -dummy_hi)),
            "note": ""}


def _outcome_rows(cell, name, y, feats, k, bootstrap, rng, level) -> list[dict]:
    n = y.size
    codes, u = si.coarse_codes(y)
    if u < 2:
        return [r for f, (fac, _) in feats.items()
                for r in _empty(_row_base(cell, name, f, fac, n, k), "metric constant in cell")]
    starts = si.bin_starts(codes, u, k)
    rows = np.vstack([np.arange(n), rng.integers(0, n, (bootstrap, n))])
    exact, ue = si.dense_codes(y)
    ry = si.replicate_ranks(exact, ue, rows)
    perms = np.argsort(rng.random((bootstrap, n)), axis=1)  # the dummy: fresh uniform draws
    dummy, nd = si.groups(np.arange(n, dtype=float), k)
    null = si.pawn_delta(dummy[perms], nd, codes, u, starts,
                         np.bincount(dummy, minlength=nd) >= si.MIN_SLICE)
    null["spearman"] = si.spearman(perms + 1.0, ry[:1])
    out = []
    for feature, (factor, x) in feats.items():
        base = _row_base(cell, name, feature, factor, n, k)
        labels, nl = si.groups(x, k)
        keep = np.bincount(labels, minlength=nl) >= si.MIN_SLICE
        if nl < 2:
            out += _empty(base, "factor constant in cell")
            continue
        if keep.sum() < 2:
            out += _empty(base, f"fewer than 2 slices of >= {si.MIN_SLICE} runs")
            continue
        reps = si.pawn_delta(labels[rows], nl, codes[rows], u, starts, keep)
        xc, ux = si.dense_codes(x)
        reps["spearman"] = si.spearman(si.replicate_ranks(xc, ux, rows), ry)
        out += [_summarise(base, i, reps[i], null[i], level) for i in INDICES]
    return out


def check_bootstrap(value, flag: str = "bootstrap") -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or \
            not 20 <= value <= 100_000:
        raise ValueError(f"{flag} must be a whole number in 20..100000 (resamples of the runs), "
                         f"got {value!r}")
    return int(value)


def sensitivity(table: pd.DataFrame, *, meta: dict | None = None, metrics=None,
                bootstrap: int = DEFAULT_BOOTSTRAP, seed: int = 0, slices: int | None = None,
                level: float = LEVEL) -> pd.DataFrame:
    """The long table of indices: one row per cell, outcome, feature and index (module
    docstring for every column). `meta`: the table's metadata (read_table), for the cell
    columns and the study's random factors. `metrics`: outcome names (default all,
    :func:`outcome_names`). `slices`: slices per factor (default
    :func:`~.sensitivity_indices.default_slices` of the cell's runs)."""
    meta = meta or {}
    bootstrap = check_bootstrap(bootstrap)
    names = outcome_names(table)
    metrics = list(names if metrics is None else metrics)
    bad = [m for m in metrics if m not in names]
    if bad:
        raise ValueError(f"unknown metric {bad[0]!r}; this table's: {', '.join(names)}")
    if slices is not None and (isinstance(slices, bool) or not isinstance(slices, int)
                               or slices < 2):
        raise ValueError(f"slices must be a whole number >= 2, got {slices!r}")
    cells = cell_columns_of(table, meta.get("cell_columns"))
    random_names = list((meta.get("study") or {}).get("random") or {})
    columns = candidate_columns(table, cells)
    groups = table.groupby(cells, observed=True, sort=True) if cells else [((), table)]
    rows = []
    for ci, (key, frame) in enumerate(groups):
        cell = dict(zip(cells, key if isinstance(key, tuple) else (key,)))
        varying = [c for c in columns if frame[c].nunique() > 1]
        cell_features = features(frame, varying, random_names)
        for name in metrics:
            y, mask = outcome(frame, name)
            feats = {f: (fac, x[mask]) for f, (fac, x) in cell_features.items()}
            n = int(mask.sum())
            k = slices or si.default_slices(n)
            if n < 2 * si.MIN_SLICE:
                rows += [r for f, (fac, _) in feats.items() for r in _empty(
                    _row_base(cell, name, f, fac, n, k), f"fewer than {2 * si.MIN_SLICE} runs")]
                continue
            rng = np.random.default_rng([seed, ci, names.index(name)])  # not --metric's order
            rows += _outcome_rows(cell, name, y[mask], feats, k, bootstrap, rng, level)
    out = pd.DataFrame(rows)
    out.attrs.update({"bootstrap": bootstrap, "seed": seed, "level": level,
                      "cell_columns": cells, "unrecorded": unrecorded(meta, columns),
                      "interval": "basic bootstrap", "indices": list(INDICES)})
    return out
