"""Held-out validation of tuned gains with the exact (sign) switching, paired with the initial
gains on the same teams; 95 % normal intervals."""

from __future__ import annotations

import math

import numpy as np

from .objective import exact_per_team


def validate(prob, initial: dict, tuned: dict):
    """(table, improved): every metric before/after on the held-out batch, exact switching."""
    import jax.numpy as jnp
    import pandas as pd

    from ..engine import simulate
    from ..metrics import METRIC_NAMES

    s = prob.settings
    teams = prob.batch(prob.valid_root, None, s.validate_teams)
    cfg = prob.cfg.replace(chunk_size=2048)
    results = {}
    for label, gains in (("initial", initial), ("tuned", tuned)):
        theta = jnp.asarray(prob.space.to_theta(
            {k: gains[k] for k in prob.space.names},
            {n: gains[f"observer_{n}"] for n in prob.space.observer_names}), prob.dtype)
        batch = prob.apply(teams, theta, None)  # exact switching: the cell's own (sign)
        res = simulate(batch, cfg, invalid="status")  # the study's draws
        results[label] = {**{k: np.asarray(v) for k, v in res.metrics.items()},
                          "ok": np.asarray(res.status) == 0}
    norms = {k: float(np.nanmean(np.where(np.isfinite(results["initial"][k]),
                                          results["initial"][k], np.nan)))
             for k in ("itae", "chatter_tv_rate", "control_energy")}
    norms = {k: (v if np.isfinite(v) and v > 0 else 1.0) for k, v in norms.items()}
    j0 = exact_per_team(results["initial"], norms, s.weights)
    j1 = exact_per_team(results["tuned"], norms, s.weights)
    rows = [_row("objective (exact, per team)", j0, j1, paired=True)]
    for name in METRIC_NAMES:
        rows.append(_row(name, results["initial"][name], results["tuned"][name],
                         paired=name != "consensus_time"))
    rows.append(_row("status ok", results["initial"]["ok"], results["tuned"]["ok"], paired=True))
    table = pd.DataFrame(rows)
    improved = bool(table.loc[0, "diff_hi"] < 0)
    return table, improved


def _mean_ci(x):
    x = np.asarray(x, np.float64)
    x = x[np.isfinite(x)]
    if len(x) == 0:
        return np.nan, np.nan, np.nan, 0
    half = 1.96 * x.std(ddof=1) / math.sqrt(len(x)) if len(x) > 1 else np.nan
    return x.mean(), x.mean() - half, x.mean() + half, len(x)


def _row(name, before, after, paired: bool) -> dict:
    """Means with 95 % normal intervals (over finite values; consensus_time over converged
    runs), and the mean paired difference after - before with its interval."""
    b, a = np.asarray(before, np.float64), np.asarray(after, np.float64)
    mb, lb, hb, nb = _mean_ci(b)
    ma, la, ha, na = _mean_ci(a)
    row = {"metric": name, "initial": mb, "initial_lo": lb, "initial_hi": hb, "initial_n": nb,
           "tuned": ma, "tuned_lo": la, "tuned_hi": ha, "tuned_n": na}
    if paired:
        md, ld, hd, _ = _mean_ci(a - b)
    else:
        md = ma - mb
        ld = hd = np.nan
    row.update(diff=md, diff_lo=ld, diff_hi=hd)
    return row
