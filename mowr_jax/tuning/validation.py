"""Held-out validation of tuned gains with the exact (sign) switching, paired with the initial
gains on the same teams.

Intervals (95 %): a mean of a metric gets the normal (CLT) interval (thousands of held-out
runs, finite variance); a proportion (``converged``, ``status ok``) gets the exact
Clopper-Pearson interval, and its paired change tuned - initial = P(only tuned succeeds) -
P(only initial succeeds) the difference of the two discordant shares' Clopper-Pearson intervals
at 97.5 % each (Bonferroni: coverage >= 95 %, also when no run changed, where a normal interval
collapses to [0, 0])."""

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
        row = _proportion_row if name in PROPORTIONS else _row
        rows.append(row(name, results["initial"][name], results["tuned"][name],
                        paired=name != "consensus_time"))
    rows.append(_proportion_row("status ok", results["initial"]["ok"], results["tuned"]["ok"]))
    table = pd.DataFrame(rows)
    improved = bool(table.loc[0, "diff_hi"] < 0)
    return table, improved


PROPORTIONS = ("converged",)
"""Metrics that are 0/1 per run: their rows are proportions with exact intervals."""


def _proportion_row(name, before, after, paired: bool = True) -> dict:
    """A 0/1 outcome of the same runs before and after (NaN counts as 0: a run that did not
    finish did not succeed): exact intervals (module docstring)."""
    from ..studies.summary import clopper_pearson

    b = np.nan_to_num(np.asarray(before, np.float64), nan=0.0) > 0.5
    a = np.nan_to_num(np.asarray(after, np.float64), nan=0.0) > 0.5
    n = len(b)
    row = {"metric": name}
    for label, x in (("initial", b), ("tuned", a)):
        lo, hi = clopper_pearson(int(x.sum()), n)
        row.update({label: x.mean(), f"{label}_lo": lo, f"{label}_hi": hi, f"{label}_n": n})
    gained, lost = int(np.sum(a & ~b)), int(np.sum(b & ~a))
    g_lo, g_hi = clopper_pearson(gained, n, level=0.975)
    l_lo, l_hi = clopper_pearson(lost, n, level=0.975)
    row.update(diff=(gained - lost) / n, diff_lo=g_lo - l_hi, diff_hi=g_hi - l_lo)
    return row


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
