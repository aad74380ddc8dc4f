"""Given-data global sensitivity indices with bootstrap replicates (numpy only).

Every index here is computed from one sample of (factor, metric) pairs, with no new runs, and
depends on the values only through their ranks (a strictly increasing transform of a factor or a
metric changes nothing). So a metric value of +inf (a run that never reached consensus) is just
the largest value, ties and atoms (a discrete factor, a binary failure indicator, many +inf) are
kept together, and no density of a metric is ever estimated.

* **Slices of a factor** (:func:`groups`): the n values are split into ``k`` groups of about
  equal size (equal-probability slices, ties never split); a factor with at most ``k`` distinct
  values gets one slice per value. Slices with fewer than :data:`MIN_SLICE` runs are left out.
* **PAWN** (Pianosi & Wagener 2015, 2018, the given-data version): per slice, the
  Kolmogorov-Smirnov distance ``KS_s = max_y |F(y) - F_s(y)|`` between the empirical CDF of the
  metric over all runs and over the runs of slice ``s``; the index is the median (``pawn_median``)
  or the maximum (``pawn_max``) over the slices. The CDFs are evaluated at every distinct value
  of the metric (exact, no grid).
* **Borgonovo's delta** (Borgonovo 2007; the given-data estimator of Plischke, Borgonovo & Smith
  2013): ``delta = 1/2 E_X[ int |f_Y - f_Y|X| ]`` = E over slices of the total-variation distance
  between the unconditional and the conditional distribution of the metric. Estimated as the
  slice-size-weighted mean of ``1/2 sum_j |p_j - p_j|s|`` over ``k`` equal-probability bins
  ``j`` of the metric (a histogram in rank space; ties and +inf kept in one bin). For a binary
  metric (failure) the bins are its two values and delta equals the PAWN ``KS_s`` average.
* **Spearman**: the Pearson correlation of mid-ranks (ties averaged; +inf ranks last).

Bias. PAWN and delta are distances between an empirical distribution of a slice and that of
all runs, so they are > 0 even for a factor the metric does not depend on (about 0.11 for delta
and 0.075 for pawn_median with 10 slices of 100 runs). The reference is the index of a dummy:
an independent uniform column, drawn afresh for every replicate (only its ranks matter, so a
draw is a random permutation of equal slices), whose index distribution is the exact
permutation null distribution of the estimator for this metric sample (:mod:`.sensitivity`).

Intervals (:func:`basic_interval`): the basic bootstrap. In 40 simulated samples of 1000 runs
of y = 2 x1 + x2 (Gaussian), the 95 % basic interval contained the population value of delta
(quadrature) in 88 % (x1) and 80 % (x2) of them, of pawn_median in 78-80 %, of pawn_max in
80-88 %; the percentile interval in 0 % (x2, delta) to 83 %.

Each index is computed for the original sample (replicate 0) and for every bootstrap replicate
(rows drawn with replacement) at once, with the slice and bin boundaries of the original sample
kept fixed, by counting: the cost is O(replicates x slices x distinct values) per factor.
"""

from __future__ import annotations

import numpy as np

MIN_SLICE = 10
"""Slices of a factor with fewer runs than this are left out of PAWN and delta."""
MAX_SLICES = 10
CDF_POINTS = 200
"""The metric's CDFs of PAWN are evaluated at (at most) this many points: the upper ends of
equal-probability groups of its distinct values (all of them for up to 200 distinct values), so
a KS distance is exact to within the largest group's share of runs (1/200 of the unconditional
CDF)."""


def default_slices(n: int) -> int:
    """Slices (and metric bins of delta) for n runs: n // 40, within 2..MAX_SLICES (1000 runs:
    10 slices of 100; 200 runs: 5 of 40)."""
    return int(min(MAX_SLICES, max(2, n // 40)))


def dense_codes(values: np.ndarray) -> tuple[np.ndarray, int]:
    """(code of each value, number of distinct values): 0 for the smallest value, +inf last."""
    _, codes = np.unique(values, return_inverse=True)
    return codes.reshape(-1), int(codes.max()) + 1


def coarse_codes(values: np.ndarray, points: int = CDF_POINTS) -> tuple[np.ndarray, int]:
    """(code, number of codes): :func:`groups` of the values into at most `points` codes."""
    return groups(values, points)


def groups(values: np.ndarray, k: int) -> tuple[np.ndarray, int]:
    """(group of each value, number of groups): about equal-size groups of consecutive values,
    ties in one group; one group per value if there are at most k distinct values."""
    codes, u = dense_codes(values)
    if u <= k:
        return codes, u
    counts = np.bincount(codes, minlength=u)
    mid = np.cumsum(counts) - counts / 2.0  # the middle rank of each distinct value
    g = np.minimum((k * mid / values.size).astype(np.int64), k - 1)
    _, dense = np.unique(g, return_inverse=True)
    return dense[codes], int(dense.max()) + 1


def _counts(labels: np.ndarray, n_labels: int, codes: np.ndarray, n_codes: int) -> np.ndarray:
    """counts[r, s, u]: runs of replicate r in slice s with metric code u; labels and codes are
    (R, n) (or (n,), broadcast)."""
    labels, codes = np.broadcast_arrays(np.atleast_2d(labels), np.atleast_2d(codes))
    r = labels.shape[0]
    flat = (np.arange(r)[:, None] * n_labels + labels) * n_codes + codes
    return np.bincount(flat.ravel(), minlength=r * n_labels * n_codes).reshape(
        r, n_labels, n_codes)


def pawn_delta(labels, n_labels, codes, n_codes, bin_starts, keep) -> dict[str, np.ndarray]:
    """PAWN (median and max of KS over the slices) and delta of one factor, per replicate.

    labels: (R, n) slice of each run of each replicate; codes: (R, n) (or (n,)) its metric code
    (:func:`coarse_codes`); bin_starts: the first code of each metric bin of delta (increasing,
    from 0); keep: (n_labels,) bool, the slices used (at least MIN_SLICE runs in the original
    sample). Returns arrays of shape (R,)."""
    counts = _counts(labels, n_labels, codes, n_codes)
    n = counts.shape[1:] and int(counts[0].sum())
    counts = counts[:, keep]
    n_s = counts.sum(-1)  # (R, S)
    total = counts.sum(1)  # (R, U)
    with np.errstate(invalid="ignore", divide="ignore"):
        cdf = np.cumsum(total, -1) / n
        cdf_s = np.cumsum(counts, -1) / n_s[..., None]
        ks = np.abs(cdf_s - cdf[:, None]).max(-1)
        ks = np.where(n_s > 0, ks, np.nan)
        bins = np.add.reduceat(counts, bin_starts, axis=-1)  # (R, S, K)
        p = np.add.reduceat(total, bin_starts, axis=-1) / n
        tv = 0.5 * np.abs(bins / n_s[..., None] - p[:, None]).sum(-1)
        weight = n_s / n_s.sum(-1, keepdims=True)
        delta = np.nansum(weight * tv, -1)
    return {"delta": delta, "pawn_median": np.nanmedian(ks, -1), "pawn_max": np.nanmax(ks, -1)}


def replicate_ranks(codes: np.ndarray, n_codes: int, rows: np.ndarray) -> np.ndarray:
    """(R, n) mid-ranks (1-based, ties averaged) of the values within each replicate."""
    r = rows.shape[0]
    flat = np.arange(r)[:, None] * n_codes + codes[rows]
    cnt = np.bincount(flat.ravel(), minlength=r * n_codes).reshape(r, n_codes)
    rank_of_code = np.cumsum(cnt, -1) - cnt + (cnt + 1) / 2.0
    return np.take_along_axis(rank_of_code, codes[rows], -1)


def spearman(rx: np.ndarray, ry: np.ndarray) -> np.ndarray:
    """Row-wise Pearson correlation of two (R, n) rank arrays; NaN for a constant row."""
    dx = rx - rx.mean(-1, keepdims=True)
    dy = ry - ry.mean(-1, keepdims=True)
    with np.errstate(invalid="ignore", divide="ignore"):
        return (dx * dy).sum(-1) / np.sqrt((dx**2).sum(-1) * (dy**2).sum(-1))


def bin_starts(codes: np.ndarray, n_codes: int, k: int) -> np.ndarray:
    """The first metric code of each of the (about) equal-probability bins of delta."""
    counts = np.bincount(codes, minlength=n_codes)
    bin_of_code, _ = groups(np.repeat(np.arange(n_codes), counts), k)
    first = np.r_[0, np.flatnonzero(np.diff(bin_of_code[np.cumsum(counts) - 1])) + 1]
    return first.astype(np.intp)


def basic_interval(estimate: float, replicates: np.ndarray, level: float,
                   bounds: tuple[float, float]) -> tuple[float, float]:
    """The basic (reverse-percentile) bootstrap interval [2 t - q(1 - a/2), 2 t - q(a/2)],
    clipped to the index's range `bounds`; NaN if no replicate is finite.

    Not the percentile interval: replicates drawn with replacement hold duplicate runs, which
    inflate a KS or total-variation distance, so the percentile interval of PAWN and delta
    lies above the estimate (it missed the true index of a factor with a 17 % share in every
    one of 40 simulated samples of 1000 runs); the basic interval subtracts that shift."""
    finite = replicates[np.isfinite(replicates)]
    if finite.size == 0 or not np.isfinite(estimate):
        return np.nan, np.nan
    a = (1.0 - level) / 2
    q_lo, q_hi = np.quantile(finite, [a, 1 - a])
    lo, hi = bounds
    return float(np.clip(2 * estimate - q_hi, lo, hi)), float(np.clip(2 * estimate - q_lo, lo, hi))
