"""Per-cell summaries of a result table, with exact or distribution-free 95 % intervals.

Statistics per grid cell (the grid-factor columns present in the table):
- ``success``: share of runs with status ok and ``converged`` (failure = 1 - success);
- ``consensus_time_median`` / ``_p90``: empirical (inverted-CDF) quantiles of the consensus
  time over all runs, a run that never converged counting as +inf (so the median is "the time
  by which half the teams reached consensus"; inf if fewer than half did);
- medians of ``chatter_tv_rate``, ``chatter_hf_fraction`` and ``final_error_rms`` over the
  runs with status ok.

Intervals (:data:`METHODS` says which statistic uses which; the summary's ``attrs["methods"]``
too), none of them resampled, so a summary is a function of the table alone:
- the success probability: the exact Clopper-Pearson interval (:func:`clopper_pearson`),
  coverage >= 95 % for every true probability;
- quantiles and medians: the distribution-free interval [X_(l), X_(u)] between two order
  statistics of the cell's values (:func:`order_statistic_ranks`): the largest l and the
  smallest u with P(B <= l - 1) <= 2.5 % and P(B >= u) <= 2.5 %, B ~ Binomial(n, p), so that
  P(X_(l) <= q_p <= X_(u)) >= P(l <= B < u) >= 95 % for every distribution (ties and the +inf
  of never-converged runs included). ``<stat>_coverage`` is that achieved coverage
  P(l <= B < u); where n is too small for a 95 % interval (e.g. the median of fewer than 6
  runs) the widest one, [min, max] on the side that lacks runs, is given, and its coverage
  (< 0.95) marks it.

With a target (eps, delta) (a study's ``target``, stored in its table's metadata), every cell
also gets ``failures``, the one-sided Clopper-Pearson bounds ``fail_lower`` / ``fail_upper``
of P(fail) at confidence 1 - delta, its ``verdict`` (:func:`mowr_jax.studies.certify.verdict`)
and ``worst_case_confidence``, the confidence that ``final_error_rms_max`` (the largest final
error of the cell's ok runs, always given) bounds the (1 - eps) quantile of the final error of
the ok runs. Its markdown layout: ``mowr_jax.reports.study_summary``.
"""

from __future__ import annotations

import numpy as np
import pandas as pd
from scipy import stats

from . import certify

CELL_COLUMNS = ("example", "model", "observer", "feed", "scenario", "disturbance_family",
                "n_followers", "Ts",
                "param_error_size", "k1_scale", "k2_scale", "noise_sigma_level",
                "disturbance_amp_level",
                "controller")
LEVEL = 0.95
"""The confidence level of every two-sided interval of a summary."""

CLOPPER_PEARSON = "exact Clopper-Pearson"
ORDER_STATISTICS = "distribution-free order statistics"


def _stats(frame: pd.DataFrame) -> dict[str, np.ndarray]:
    ok = (frame["status"].astype(str) == "ok").to_numpy()
    conv = frame["converged"].to_numpy(bool) & ok
    ct = np.where(conv, frame["consensus_time"].to_numpy(float), np.inf)
    # chattering and accuracy: over the runs that finished ok (a diverged run has no value)
    ok_only = lambda col: frame[col].to_numpy(float)[ok]
    return {"success": conv, "consensus_time": ct,
            "chatter_tv_rate": ok_only("chatter_tv_rate"),
            "chatter_hf_fraction": ok_only("chatter_hf_fraction"),
            "final_error_rms": ok_only("final_error_rms")}


# statistic -> (values of _stats, quantile level; None: a proportion)
_STATISTICS = {
    "success": ("success", None),
    "consensus_time_median": ("consensus_time", 0.5),
    "consensus_time_p90": ("consensus_time", 0.9),
    "chatter_tv_rate_median": ("chatter_tv_rate", 0.5),
    "chatter_hf_fraction_median": ("chatter_hf_fraction", 0.5),
    "final_error_rms_median": ("final_error_rms", 0.5),
}
_INVERTED_CDF = ("consensus_time",)
"""Values whose estimate is the inverted-CDF quantile (an observed value, so the +inf of a run
that never converged is not interpolated to NaN); the others' medians are the usual ones (the
middle pair's mean for an even count)."""
STATISTICS = tuple(_STATISTICS)
"""The statistics of every summary row, in column order (each with ``_lo`` and ``_hi``; the
quantiles and medians also with ``_coverage``)."""

METHODS = {name: CLOPPER_PEARSON if p is None else ORDER_STATISTICS
           for name, (_, p) in _STATISTICS.items()}
"""Statistic -> the method of its interval (no statistic of a summary uses the bootstrap: each
has an exact or distribution-free interval)."""


def clopper_pearson(successes: int, n: int, level: float = LEVEL) -> tuple[float, float]:
    """The exact (Clopper-Pearson) two-sided interval of a binomial proportion: the beta
    quantiles Beta(a/2; k, n - k + 1) and Beta(1 - a/2; k + 1, n - k), a = 1 - level, with 0
    for k = 0 and 1 for k = n (so k = 0 gives upper 1 - (a/2)^(1/n))."""
    k, n, a = int(successes), int(n), 1.0 - level
    if not 0 <= k <= n or n < 1:
        raise ValueError(f"clopper_pearson needs 0 <= successes <= n and n >= 1, got {k} of {n}")
    lo = 0.0 if k == 0 else float(stats.beta.ppf(a / 2, k, n - k + 1))
    hi = 1.0 if k == n else float(stats.beta.ppf(1 - a / 2, k + 1, n - k))
    return lo, hi


def order_statistic_ranks(n: int, p: float, level: float = LEVEL) -> tuple[int, int, float]:
    """(l, u, coverage): the 1-based ranks of the distribution-free interval [X_(l), X_(u)] of
    the p quantile from n values, and its coverage P(l <= B <= u - 1), B ~ Binomial(n, p) (a
    lower bound of P(X_(l) <= q_p <= X_(u)) for every distribution, equal for continuous ones).

    l is the largest rank with P(B <= l - 1) <= (1 - level) / 2, u the smallest with
    P(B >= u) <= (1 - level) / 2 (equal tails). Where no rank qualifies on a side (n too small:
    (1 - p)^n or p^n above (1 - level) / 2) it is the extreme rank, 1 or n, and the coverage
    is below `level`."""
    n = int(n)
    if n < 1:
        raise ValueError(f"order_statistic_ranks needs n >= 1, got {n}")
    tail = (1.0 - level) / 2
    cdf = stats.binom.cdf(np.arange(n), n, p)  # cdf[j] = P(B <= j), j = 0..n-1
    lower = np.flatnonzero(cdf <= tail)  # candidates l - 1
    upper = np.flatnonzero(1.0 - cdf <= tail)  # candidates u - 1
    l = int(lower[-1]) + 1 if lower.size else 1
    u = int(upper[0]) + 1 if upper.size else n
    return l, u, float(cdf[u - 1] - cdf[l - 1]) if u > l else 0.0


def quantile_interval(values, p: float, level: float = LEVEL) -> tuple[float, float, float]:
    """(lo, hi, coverage) of the distribution-free interval of the p quantile of `values` (NaN
    for no values): [X_(l), X_(u)] of :func:`order_statistic_ranks`."""
    x = np.sort(np.asarray(values, float))
    if x.size == 0:
        return np.nan, np.nan, np.nan
    l, u, coverage = order_statistic_ranks(x.size, p, level)
    return float(x[l - 1]), float(x[u - 1]), coverage


def _estimate(values: np.ndarray, p: float, inverted_cdf: bool) -> float:
    if values.size == 0:
        return np.nan
    if inverted_cdf:
        return float(np.quantile(values, p, method="inverted_cdf"))
    return float(np.median(values) if p == 0.5 else np.quantile(values, p))


NOT_CELLS = ("study", "status", "time_loop")


def cell_columns_of(table: pd.DataFrame, declared=None) -> list[str]:
    """The columns that identify a cell, in summary order: the paper's (CELL_COLUMNS) first,
    then the table's declared ones (metadata ``cell_columns``; without metadata, e.g. a
    :meth:`SimResult.to_frame` table, every categorical or string column), the controller
    last."""
    if declared is None:
        declared = [c for c in table.columns if c not in NOT_CELLS and (
            isinstance(table[c].dtype, pd.CategoricalDtype) or table[c].dtype == object)]
    known = [c for c in CELL_COLUMNS if c in table.columns and c != "controller"]
    extra = [c for c in declared if c in table.columns and c not in CELL_COLUMNS]
    return known + extra + (["controller"] if "controller" in table.columns else [])


NEEDED = ("status", "converged", "consensus_time", "chatter_tv_rate", "chatter_hf_fraction",
          "final_error_rms")
"""The columns the statistics read."""


def _check_table(table) -> None:
    """A ValueError unless `table` is a result table (read_table's) with rows."""
    if not isinstance(table, pd.DataFrame):
        raise ValueError(f"summarize needs a result table (a pandas DataFrame from read_table), "
                         f"got {type(table).__name__}")
    missing = [c for c in NEEDED if c not in table.columns]
    if missing:
        raise ValueError(f"summarize needs a mowr_jax result table: no column "
                         f"{', '.join(map(repr, missing))}")
    if len(table) == 0:
        raise ValueError("summarize needs a result table with rows, got one without rows")


def _cell_row(group: pd.DataFrame, target) -> dict:
    data = _stats(group)
    row = {"runs": len(group)}
    for name, (col, p) in _STATISTICS.items():
        values = data[col]
        if p is None:  # a proportion
            k = int(values.sum())
            row[name] = k / values.size
            row[f"{name}_lo"], row[f"{name}_hi"] = clopper_pearson(k, values.size)
        else:
            row[name] = _estimate(values, p, col in _INVERTED_CDF)
            (row[f"{name}_lo"], row[f"{name}_hi"],
             row[f"{name}_coverage"]) = quantile_interval(values, p)
    errors = data["final_error_rms"]
    row["final_error_rms_max"] = float(errors.max()) if errors.size else np.nan
    if target is not None:
        eps, delta = target
        runs, failures = len(group), len(group) - int(data["success"].sum())
        row["failures"] = failures
        row["fail_lower"], row["fail_upper"] = certify.failure_bounds(failures, runs, delta)
        row["verdict"] = certify.verdict(failures, runs, eps, delta)
        row["worst_case_confidence"] = certify.worst_case_level(errors.size, eps)
    return row


def summarize(table: pd.DataFrame, *, cell_columns=None, target=None) -> pd.DataFrame:
    """One row per cell: runs, every statistic and its 95 % interval (``_lo``, ``_hi``; the
    quantiles and medians also their achieved ``_coverage``), ``final_error_rms_max``, and
    with a target (eps, delta) the certification columns (module docstring).

    cell_columns: the table's metadata ``cell_columns`` (read_table), or None to infer them
    (:func:`cell_columns_of`). target: the metadata's ``target`` ({"eps", "delta"} or a pair),
    or None. A cell with no ok run gets NaN statistics of the ok runs, silently. The result's
    ``attrs["methods"]`` is :data:`METHODS`, ``attrs["target"]`` the target or None."""
    _check_table(table)
    target = certify.check_target(target)
    cells = [c for c in cell_columns_of(table, cell_columns) if table[c].nunique() > 0]
    rows = []
    groups = table.groupby(cells, observed=True, sort=True) if cells else [((), table)]
    for key, group in groups:
        key = key if isinstance(key, tuple) else (key,)
        rows.append({**dict(zip(cells, key)), **_cell_row(group, target)})
    summary = pd.DataFrame(rows)
    summary.attrs["methods"] = dict(METHODS)
    summary.attrs["level"] = LEVEL
    summary.attrs["target"] = None if target is None else {"eps": target[0], "delta": target[1]}
    return summary
