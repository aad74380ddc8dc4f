"""The cross-entropy method for a small failure probability, on a standard-normal space.

``P(fail) = E[1_F(Z)]``, ``Z ~ N(0, I_d)``. Proposals are mean shifts ``N(mu, I_d)``
(exponential tilting): their likelihood ratio ``exp(-mu.z + |mu|^2 / 2)`` is exact and has
finite variance for every ``mu``. A mean shift alone adapts only d numbers, so a level's
weighted mean is estimated well from a few hundred elite samples even for d in the tens (a
scale or covariance update would need many more and is what makes the weights degenerate in
high dimension).

Adaptive multilevel stages (:func:`cross_entropy`): stage t draws ``n`` points from
``N(mu_t, I)`` and evaluates (score, fail) for each. If at least ``rho n`` fail, the levels are
done; else the level ``gamma_t`` is the (1 - rho) quantile of the scores, the elite the points
scoring >= gamma_t, and ``mu_{t+1}`` the elite's mean weighted by the likelihood ratio to the
nominal density (the cross-entropy minimiser over mean shifts for the level set). The final
mean is the weighted mean of the failures of the last stage.

Final stage: ``final_runs`` fresh points from the defensive mixture ``q = alpha N(0, I) + (1 -
alpha) N(mu*, I)`` (Hesterberg 1995), weights ``w = phi(z) / q(z) <= 1 / alpha``. Estimate
``p = mean(1_F w)``; its standard error from the sample variance; the two-sided 95 % interval
is the normal (CLT) one, ``p +- 1.96 se`` (cut at 0), and ``log_interval`` the delta-method
interval of log p, ``p exp(+- 1.96 se / p)``. Because ``w <= 1 / alpha``, ``p <= q(F) /
alpha``, so the exact one-sided Clopper-Pearson 97.5 % bound of ``q(F)`` from the final
stage's failure count, divided by alpha, is a distribution-free upper bound of p
(``upper_bound``; loose, but valid even when the levels missed part of the failure region).
The score only steers the levels; the estimate is unbiased for any score.

Every draw comes from ``fold_in(fold_in(fold_in(root_key(seed), TAG), stage), i)``, i the
point's index in its stage, so results do not depend on how a stage is split into chunks.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable

import numpy as np

TAG = 0x7E_5A_11
"""Folded into the root key before the stages: IS draws never reuse a plain run's key."""
Z_ID, MIX_ID = 1000, 1001
"""Sub-keys of a point's key for its normal draw and its mixture component (factor key ids
are 0-10 or >= 1024, so a simulated run's factors never share them)."""
Z95 = 1.959963984540054


@dataclasses.dataclass(frozen=True)
class Settings:
    """runs_per_level: points per level stage; final_runs: points of the final stage
    (default runs_per_level); rho: elite fraction; alpha: defensive share of the nominal
    density in the final stage; max_levels: most level stages; mean0: the first stage's mean
    (default 0, the nominal density), e.g. a worst case found by search."""

    runs_per_level: int = 2000
    final_runs: int | None = None
    rho: float = 0.1
    alpha: float = 0.1
    max_levels: int = 12
    seed: int = 0
    mean0: tuple | None = None

    def __post_init__(self):
        for name, low in (("runs_per_level", 10), ("max_levels", 1)):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < low:
                raise ValueError(f"{name} must be a whole number >= {low}, got {v!r}")
        f = self.final_runs
        if f is not None and (isinstance(f, bool) or not isinstance(f, int) or f < 10):
            raise ValueError(f"final_runs must be a whole number >= 10, got {f!r}")
        for name, lo, hi in (("rho", 0.01, 0.5), ("alpha", 0.0, 1.0)):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not lo <= v < hi or \
                    (name == "alpha" and v <= 0):
                raise ValueError(f"{name} must be a number in {'(' if name == 'alpha' else '['}"
                                 f"{lo}, {hi}), got {v!r}")
        if self.rho * self.runs_per_level < 5:
            raise ValueError(f"rho x runs_per_level = {self.rho * self.runs_per_level:g} elite "
                             f"points per level; at least 5 are needed (raise runs_per_level)")

    @property
    def n_final(self) -> int:
        return self.runs_per_level if self.final_runs is None else self.final_runs


def draw(seed: int, stage: int, n: int, mean: np.ndarray, alpha: float):
    """(z (n, d) float32, point keys (n,), from_nominal (n,) bool) of one stage: N(mean, I),
    or with alpha > 0 the mixture alpha N(0, I) + (1 - alpha) N(mean, I)."""
    import jax
    import jax.numpy as jnp

    from ..random_streams import root_key

    root = jax.random.fold_in(jax.random.fold_in(root_key(seed), TAG), stage)
    keys = jax.vmap(lambda i: jax.random.fold_in(root, i))(jnp.arange(n, dtype=jnp.uint32))
    d = len(mean)
    # float32 whatever the x64 setting: the draws must not depend on it
    z = jax.vmap(lambda k: jax.random.normal(jax.random.fold_in(k, Z_ID), (d,),
                                             jnp.float32))(keys)
    u = jax.vmap(lambda k: jax.random.uniform(jax.random.fold_in(k, MIX_ID), (),
                                              jnp.float32))(keys)
    nominal = u < alpha
    z = np.asarray(z, np.float64) + np.where(np.asarray(nominal)[:, None], 0.0, mean[None, :])
    return z.astype(np.float32), keys, np.asarray(nominal)


def log_weights(z, mean, alpha: float) -> np.ndarray:
    """log phi(z) / q(z): q = N(mean, I) (alpha = 0) or the defensive mixture."""
    z, mean = np.asarray(z, np.float64), np.asarray(mean, np.float64)
    t = z @ mean - 0.5 * mean @ mean  # log N(mean, I)(z) - log phi(z)
    if alpha <= 0:
        return -t
    return -np.logaddexp(math.log(alpha), math.log1p(-alpha) + t)


def _weighted_mean(z, logw, mask) -> np.ndarray:
    lw = logw[mask]
    w = np.exp(lw - lw.max())
    return (w[:, None] * np.asarray(z, np.float64)[mask]).sum(0) / w.sum()


@dataclasses.dataclass
class Estimate:
    """The result; ``final`` holds the final stage's z, fail, log-weights and scores."""

    estimate: float
    std_error: float
    interval: tuple
    log_interval: tuple
    upper_bound: float
    relative_error: float
    ess: float
    equivalent_mc_runs: float
    runs: int
    final_failures: int
    levels: list
    mean: np.ndarray
    reached: bool
    seconds: float
    settings: Settings
    final: dict = dataclasses.field(repr=False, default_factory=dict)

    def summary(self) -> dict:
        """JSON-able numbers (no samples)."""
        out = {k: getattr(self, k) for k in (
            "estimate", "std_error", "relative_error", "ess", "equivalent_mc_runs", "runs",
            "final_failures", "reached", "seconds", "upper_bound")}
        out.update(interval=list(self.interval), log_interval=list(self.log_interval),
                   interval_method="normal (CLT) interval of the IS mean, 95 %, cut at 0",
                   log_interval_method="delta-method interval of log p, 95 %",
                   upper_bound_method="Clopper-Pearson 97.5 % bound of q(F) / alpha "
                                      "(weights <= 1/alpha), distribution-free",
                   levels=self.levels, mean=[float(m) for m in self.mean],
                   settings=dataclasses.asdict(self.settings))
        mc = self.plain_mc_runs()
        out["plain_mc_runs_same_re"] = mc
        out["speedup"] = mc / self.runs if math.isfinite(mc) else math.nan
        return {k: _plain(v) for k, v in out.items()}

    def plain_mc_runs(self) -> float:
        """(1 - p) / (p re^2): plain Monte Carlo runs for this relative error."""
        p, re = self.estimate, self.relative_error
        return (1 - p) / (p * re**2) if p > 0 and re > 0 and math.isfinite(re) else math.nan


def _plain(v):
    if isinstance(v, (np.floating, np.integer, np.bool_)):
        return v.item()
    if isinstance(v, float) and not math.isfinite(v):
        return None if math.isnan(v) else ("inf" if v > 0 else "-inf")
    if isinstance(v, (list, tuple)):
        return [_plain(x) for x in v]
    if isinstance(v, dict):
        return {k: _plain(x) for k, x in v.items()}
    return v


Evaluate = Callable[[np.ndarray, object], tuple]
"""evaluate(z (n, d) float32, keys (n,)) -> (score (n,), fail (n,) bool): higher scores are
nearer to failure; a failed point's score is taken as +inf."""


def _scores(evaluate, z, keys):
    score, fail = evaluate(z, keys)
    fail = np.asarray(fail, bool)
    score = np.asarray(score, np.float64)
    score = np.where(fail, np.inf, np.where(np.isnan(score), -np.inf, score))
    return score, fail


def _levels(evaluate, dim: int, s: Settings, say):
    mean = np.zeros(dim) if s.mean0 is None else np.asarray(s.mean0, np.float64)
    levels, runs = [], 0
    for stage in range(s.max_levels):
        n = s.runs_per_level
        z, keys, _ = draw(s.seed, stage, n, mean, 0.0)
        score, fail = _scores(evaluate, z, keys)
        runs += n
        logw = log_weights(z, mean, 0.0)
        done = fail.sum() >= s.rho * n
        gamma = math.inf if done else float(np.quantile(score, 1 - s.rho))
        elite = fail if done else score >= gamma
        levels.append({"stage": stage, "runs": n, "failures": int(fail.sum()),
                       "level": gamma, "mean_norm": float(np.linalg.norm(mean))})
        say(f"level {stage}: {int(fail.sum())} of {n} failed, level {gamma:.4g}, "
            f"|mean| {np.linalg.norm(mean):.3f}")
        if elite.sum() == 0:  # every score -inf: nothing to move towards
            return mean, levels, runs, False
        mean = _weighted_mean(z, logw, elite)
        if done:
            return mean, levels, runs, True
    return mean, levels, runs, False


def cross_entropy(evaluate: Evaluate, dim: int, settings: Settings | None = None, *,
                  say=lambda msg: None) -> Estimate:
    """P(fail) by the cross-entropy method with a defensive final stage (module docstring)."""
    from .summary import clopper_pearson

    settings = Settings() if settings is None else settings
    if isinstance(dim, bool) or not isinstance(dim, int) or dim < 1:
        raise ValueError(f"dim must be a whole number >= 1, got {dim!r}")
    if settings.mean0 is not None and len(settings.mean0) != dim:
        raise ValueError(f"mean0 has {len(settings.mean0)} entries, the space {dim}")
    t0 = time.perf_counter()
    mean, levels, runs, reached = _levels(evaluate, dim, settings, say)
    n, a = settings.n_final, settings.alpha
    z, keys, _ = draw(settings.seed, len(levels), n, mean, a)
    score, fail = _scores(evaluate, z, keys)
    logw = log_weights(z, mean, a)
    y = np.where(fail, np.exp(logw), 0.0)
    p = float(y.mean())
    se = float(y.std(ddof=1) / math.sqrt(n))
    k = int(fail.sum())
    wf = y[fail]
    ess = float(wf.sum() ** 2 / (wf**2).sum()) if k else 0.0
    re = se / p if p > 0 else math.inf
    upper = min(1.0, clopper_pearson(k, n)[1] / a)
    say(f"final stage: {k} of {n} failed; P(fail) = {p:.4g} +- {Z95 * se:.2g}")
    return Estimate(
        estimate=p, std_error=se, interval=(max(0.0, p - Z95 * se), p + Z95 * se),
        log_interval=(p * math.exp(-Z95 * re), p * math.exp(Z95 * re)) if k else (0.0, math.nan),
        upper_bound=upper, relative_error=re, ess=ess,
        equivalent_mc_runs=p * (1 - p) / se**2 if se > 0 else math.nan, runs=runs + n,
        final_failures=k, levels=levels, mean=mean, reached=reached,
        seconds=time.perf_counter() - t0, settings=settings,
        final={"z": z, "fail": fail, "log_weights": logw, "score": score})
