"""Per-cell summaries of a result table, with 95 % bootstrap confidence intervals.

Statistics per grid cell (the grid-factor columns present in the table):
- ``success``: share of runs with status ok and ``converged``;
- ``consensus_time_median`` / ``_p90``: empirical (inverted-CDF) quantiles of the consensus
  time over all runs, a run
  that never converged counting as +inf (so the median is "the time by which half the teams
  reached consensus"; inf if fewer than half did);
- medians of ``chatter_tv_rate``, ``chatter_hf_fraction`` and ``final_error_rms`` over the
  runs with status ok.
Confidence intervals: percentile bootstrap over the runs of the cell (2000 resamples, fixed
seed, so a summary is reproducible). Its markdown layout: ``mowr_jax.reports.study_summary``.
"""

from __future__ import annotations

import warnings

import numpy as np
import pandas as pd

CELL_COLUMNS = ("example", "model", "observer", "feed", "scenario", "disturbance_family",
                "n_followers", "Ts",
                "param_error_size", "k1_scale", "k2_scale", "noise_sigma_level",
                "disturbance_amp_level",
                "controller")
N_BOOT = 2000


def _stats(frame: pd.DataFrame) -> dict[str, np.ndarray]:
    ok = (frame["status"].astype(str) == "ok").to_numpy()
    conv = frame["converged"].to_numpy(bool) & ok
    ct = np.where(conv, frame["consensus_time"].to_numpy(float), np.inf)
    # chattering and accuracy: over the runs that finished ok (a diverged run has no value)
    ok_only = lambda col: np.where(ok, frame[col].to_numpy(float), np.nan)
    return {"success": conv.astype(float), "consensus_time": ct,
            "chatter_tv_rate": ok_only("chatter_tv_rate"),
            "chatter_hf_fraction": ok_only("chatter_hf_fraction"),
            "final_error_rms": ok_only("final_error_rms")}


def _quantile(a, q, axis):
    # inverted-CDF: an observed value, so +inf (never converged) is not interpolated to NaN
    return np.quantile(a, q, axis=axis, method="inverted_cdf")


_ESTIMATORS = {
    "success": ("success", lambda a, ax: np.mean(a, axis=ax)),
    "consensus_time_median": ("consensus_time", lambda a, ax: _quantile(a, 0.5, ax)),
    "consensus_time_p90": ("consensus_time", lambda a, ax: _quantile(a, 0.9, ax)),
    "chatter_tv_rate_median": ("chatter_tv_rate", lambda a, ax: np.nanmedian(a, axis=ax)),
    "chatter_hf_fraction_median": ("chatter_hf_fraction",
                                   lambda a, ax: np.nanmedian(a, axis=ax)),
    "final_error_rms_median": ("final_error_rms", lambda a, ax: np.nanmedian(a, axis=ax)),
}
STATISTICS = tuple(_ESTIMATORS)
"""The statistics of every summary row, in column order (each with ``_lo`` and ``_hi``)."""


NOT_CELLS = ("study", "status")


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


def summarize(table: pd.DataFrame, seed: int = 0, cell_columns=None) -> pd.DataFrame:
    """One row per cell: runs, every statistic, and its 95 % CI (``_lo``, ``_hi``).

    cell_columns: the table's metadata ``cell_columns`` (read_table), or None to infer them
    (:func:`cell_columns_of`). A cell with no ok run gets NaN statistics, silently."""
    _check_table(table)
    cells = [c for c in cell_columns_of(table, cell_columns) if table[c].nunique() > 0]
    rng = np.random.default_rng(seed)
    rows = []
    groups = table.groupby(cells, observed=True, sort=True) if cells else [((), table)]
    for key, group in groups:
        key = key if isinstance(key, tuple) else (key,)
        row = dict(zip(cells, key))
        row["runs"] = len(group)
        data = _stats(group)
        idx = rng.integers(0, len(group), size=(N_BOOT, len(group)))
        with warnings.catch_warnings():  # all-NaN cells (no ok run): NaN, without warnings
            warnings.simplefilter("ignore", RuntimeWarning)
            for name, (col, est) in _ESTIMATORS.items():
                values = data[col]
                row[name] = float(est(values, None))
                boot = est(values[idx], 1)
                lo, hi = (np.nan, np.nan) if np.all(np.isnan(boot)) else \
                    _quantile(boot, [0.025, 0.975], None)
                row[f"{name}_lo"], row[f"{name}_hi"] = float(lo), float(hi)
        rows.append(row)
    return pd.DataFrame(rows)
