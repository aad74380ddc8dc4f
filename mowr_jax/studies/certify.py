"""Certified failure bounds from Monte Carlo runs (numpy and scipy only).

The randomized-algorithms view of robust control (Tempo, Calafiore & Dabbene): a study's runs
are N independent draws of the uncertainty, each a failure or not, so the number of failures is
Binomial(N, p) with p the unknown failure probability, and exact binomial tail probabilities
give statements that hold for every p, whatever the distribution of the metrics.

- :func:`runs_needed`: the fewest runs N such that seeing at most k failures certifies
  "P(fail) <= eps with confidence 1 - delta": the smallest N with
  ``binom.cdf(k, N, eps) <= delta`` (k = 0: N >= ln(1/delta) / ln(1/(1 - eps))).
- :func:`verdict`: "certified" if the one-sided Clopper-Pearson upper bound at confidence
  1 - delta is <= eps, "refuted" if the one-sided lower bound at 1 - delta is > eps,
  "undecided" otherwise (:func:`failure_bounds` gives the two bounds).
- :func:`worst_case_level`: 1 - (1 - eps)^N, the confidence that the largest value of a
  metric over N runs bounds its (1 - eps) quantile (the probabilistic worst case).

The decisions use the binomial tails themselves (``binom.cdf`` / ``binom.sf``), which are
equivalent to comparing the beta-quantile bounds with eps but are not subject to the rounding
of an inverted quantile, so that ``verdict(0, runs_needed(eps, delta), eps, delta)`` is
"certified" by construction.
"""

from __future__ import annotations

import math
import numbers

import numpy as np
from scipy import stats

VERDICTS = ("certified", "refuted", "undecided")


def check_probability(value, name: str) -> float:
    """`value` as a float in the open interval (0, 1); a ValueError naming `name` otherwise."""
    if isinstance(value, bool) or not isinstance(value, numbers.Real) or \
            not math.isfinite(value) or not 0 < value < 1:
        raise ValueError(f"{name} must be a number in (0, 1), got {value!r}")
    return float(value)


def check_target(target) -> tuple[float, float] | None:
    """A target as (eps, delta), both in (0, 1), or None; a ValueError naming the problem."""
    if target is None:
        return None
    if isinstance(target, dict):
        target = (target.get("eps"), target.get("delta"))
    if not isinstance(target, (tuple, list)) or len(target) != 2:
        raise ValueError(f"target must be (eps, delta): P(fail) <= eps with confidence "
                         f"1 - delta, got {target!r}")
    return (check_probability(target[0], "target eps"),
            check_probability(target[1], "target delta"))


def _check_count(value, name: str, low: int = 0) -> int:
    if isinstance(value, bool) or not isinstance(value, numbers.Integral) or value < low:
        raise ValueError(f"{name} must be a whole number >= {low}, got {value!r}")
    return int(value)


def _certifies(k: int, n: int, eps: float, delta: float) -> bool:
    """k failures or fewer in n runs certify P(fail) <= eps at 1 - delta: P(X <= k | eps) <=
    delta, X ~ Binomial(n, eps)."""
    return n > k and float(stats.binom.cdf(k, n, eps)) <= delta


def runs_needed(eps, delta, failures_allowed=0) -> int:
    """The smallest N such that observing at most `failures_allowed` failures in N runs
    certifies P(fail) <= eps with confidence 1 - delta (the smallest N with
    ``binom.cdf(k, N, eps) <= delta``; for k = 0 the closed form
    ``ceil(ln(1/delta) / ln(1/(1 - eps)))``)."""
    eps = check_probability(eps, "eps")
    delta = check_probability(delta, "delta")
    k = _check_count(failures_allowed, "failures_allowed")
    # bracket the answer (the cdf decreases with N; N <= k never certifies), then bisect;
    # the closed form for k = 0 is the first upper end tried
    lo, hi = k, max(k + 1, math.ceil(math.log(delta) / math.log1p(-eps)))
    while not _certifies(k, hi, eps, delta):
        lo, hi = hi, 2 * hi
    while hi - lo > 1:
        mid = (lo + hi) // 2
        lo, hi = (lo, mid) if _certifies(k, mid, eps, delta) else (mid, hi)
    return hi


def failure_bounds(failures, runs, delta) -> tuple[float, float]:
    """(lower, upper): the one-sided Clopper-Pearson bounds of P(fail) at confidence 1 - delta
    each (lower = 0 for no failure, upper = 1 when every run failed)."""
    runs = _check_count(runs, "runs", 1)
    failures = _check_count(failures, "failures")
    if failures > runs:
        raise ValueError(f"failures ({failures}) cannot exceed runs ({runs})")
    delta = check_probability(delta, "delta")
    lower = 0.0 if failures == 0 else float(stats.beta.ppf(delta, failures, runs - failures + 1))
    upper = 1.0 if failures == runs else float(stats.beta.ppf(1 - delta, failures + 1,
                                                               runs - failures))
    return lower, upper


def verdict(failures, runs, eps, delta) -> str:
    """"certified" (the one-sided Clopper-Pearson upper bound of P(fail) at confidence
    1 - delta is <= eps), "refuted" (the one-sided lower bound at 1 - delta is > eps) or
    "undecided"."""
    failure_bounds(failures, runs, delta)  # checks the arguments
    eps = check_probability(eps, "eps")
    failures, runs = int(failures), int(runs)
    if _certifies(failures, runs, eps, delta):
        return "certified"
    # lower bound > eps  <=>  P(X >= failures | eps) < delta
    if failures > 0 and float(stats.binom.sf(failures - 1, runs, eps)) < delta:
        return "refuted"
    return "undecided"


def worst_case_level(n_runs, eps) -> float:
    """1 - (1 - eps)^N: the confidence that the empirical maximum of a metric over N
    independent runs is at least its (1 - eps) quantile (0 for N = 0)."""
    n = _check_count(n_runs, "n_runs")
    eps = check_probability(eps, "eps")
    return float(-np.expm1(n * np.log1p(-eps)))
