"""The statistics of a summary and the certification of failure bounds, on known answers.

- Clopper-Pearson intervals against their closed forms (k = 0, k = n), scipy's binomtest and
  an exact coverage computation over a grid of true probabilities;
- order-statistic intervals of quantiles against hand-computed ranks (n = 20, 100) and a
  brute-force coverage check on simulated samples (2000 repetitions each, continuous values,
  ties and +inf);
- runs_needed against the closed form (k = 0) and a brute-force scan of the binomial cdf
  (k = 1..3); verdicts on hand cases; the probabilistic worst case against its formula and a
  simulation;
- ``mowr-jax plan`` (output and argument errors) and a tiny study with a target through
  run_study, summarize and ``mowr-jax summarize``.

Everything but the last test is numpy/scipy only (well under a second each); the study test
compiles one small program.
"""

from __future__ import annotations

import contextlib
import io
import math

import numpy as np
import pandas as pd
import pytest
from scipy import stats

from mowr_jax.studies import certify
from mowr_jax.studies.summary import (
    LEVEL,
    METHODS,
    STATISTICS,
    clopper_pearson,
    order_statistic_ranks,
    quantile_interval,
    summarize,
)

ALPHA = 1 - LEVEL


def _binom_cdf(j: int, n: int, p: float) -> float:
    """P(B <= j), B ~ Binomial(n, p), by the sum of its terms (no scipy)."""
    return sum(math.comb(n, i) * p**i * (1 - p) ** (n - i) for i in range(j + 1))


# ------------------------------------------------------------------ Clopper-Pearson
@pytest.mark.parametrize("n", [1, 2, 5, 20, 100, 1000, 30000])
def test_clopper_pearson_closed_forms_at_the_ends(n):
    """k = 0: [0, 1 - (alpha/2)^(1/n)]; k = n: [(alpha/2)^(1/n), 1]."""
    lo, hi = clopper_pearson(0, n)
    assert lo == 0.0 and hi == pytest.approx(1 - (ALPHA / 2) ** (1 / n), rel=1e-10)
    lo, hi = clopper_pearson(n, n)
    assert hi == 1.0 and lo == pytest.approx((ALPHA / 2) ** (1 / n), rel=1e-10)


@pytest.mark.parametrize("k, n", [(0, 10), (3, 10), (10, 10), (1, 1000), (500, 1000),
                                  (999, 1000), (1000, 1000), (17, 23)])
def test_clopper_pearson_is_scipys_exact_interval(k, n):
    ci = stats.binomtest(k, n).proportion_ci(LEVEL, method="exact")
    assert clopper_pearson(k, n) == pytest.approx((ci.low, ci.high), rel=1e-9, abs=1e-12)


def test_clopper_pearson_coverage_is_at_least_95_percent_for_every_p():
    """Exact coverage sum_k P(k) [lo_k <= p <= hi_k] over a grid of p (n = 30)."""
    n = 30
    bounds = np.array([clopper_pearson(k, n) for k in range(n + 1)])
    for p in np.linspace(0.001, 0.999, 400):
        inside = (bounds[:, 0] <= p) & (p <= bounds[:, 1])
        assert stats.binom.pmf(np.arange(n + 1), n, p)[inside].sum() >= LEVEL - 1e-12, p


def test_clopper_pearson_refuses_impossible_counts():
    for k, n in [(-1, 5), (6, 5), (0, 0)]:
        with pytest.raises(ValueError, match="clopper_pearson"):
            clopper_pearson(k, n)


# ------------------------------------------------------------------ order statistics
@pytest.mark.parametrize("n, p, l, u", [
    (20, 0.5, 6, 15),    # the classic table: [X_(6), X_(15)], coverage 95.86 %
    (100, 0.5, 40, 61),  # [X_(40), X_(61)], 96.48 %
    (100, 0.9, 84, 96),
])
def test_order_statistic_ranks_hand_computed(n, p, l, u):
    """The ranks of the equal-tailed interval: the largest l with P(B <= l - 1) <= 2.5 %, the
    smallest u with P(B >= u) <= 2.5 % (checked with the binomial terms summed by hand), and
    the coverage P(l <= B <= u - 1)."""
    assert _binom_cdf(l - 1, n, p) <= ALPHA / 2 < _binom_cdf(l, n, p)
    assert 1 - _binom_cdf(u - 1, n, p) <= ALPHA / 2 < 1 - _binom_cdf(u - 2, n, p)
    got_l, got_u, coverage = order_statistic_ranks(n, p)
    assert (got_l, got_u) == (l, u)
    assert coverage == pytest.approx(_binom_cdf(u - 1, n, p) - _binom_cdf(l - 1, n, p), rel=1e-9)
    assert coverage >= LEVEL
    if (n, p) == (20, 0.5):
        assert coverage == pytest.approx(0.9586, abs=1e-4)
    if (n, p) == (100, 0.5):
        assert coverage == pytest.approx(0.9648, abs=1e-4)


@pytest.mark.parametrize("n, p, l, u", [
    (3, 0.5, 1, 3),    # (1/2)^3 = 0.125 > 2.5 % on both sides: [min, max], coverage 0.75
    (5, 0.5, 1, 5),    # 1/32 = 3.1 % > 2.5 %: still too few for the median
    (20, 0.9, 15, 20),  # 0.9^20 = 12 %: no upper rank, the maximum
    (1, 0.5, 1, 1),
])
def test_too_few_values_give_the_widest_interval_with_its_coverage(n, p, l, u):
    got_l, got_u, coverage = order_statistic_ranks(n, p)
    assert (got_l, got_u) == (l, u)
    assert coverage < LEVEL
    want = _binom_cdf(u - 1, n, p) - _binom_cdf(l - 1, n, p) if u > l else 0.0
    assert coverage == pytest.approx(want, abs=1e-12)
    assert order_statistic_ranks(6, 0.5)[2] >= LEVEL  # 6 values suffice for the median


def _coverage(sample, true_q, p, reps=2000, n=None):
    """Share of `reps` simulated samples whose interval holds the true quantile, and the mean
    stated coverage."""
    hits, stated = 0, []
    for x in sample:
        lo, hi, cov = quantile_interval(x, p)
        hits += lo <= true_q <= hi
        stated.append(cov)
    return hits / len(sample), float(np.mean(stated))


@pytest.mark.parametrize("case", ["exponential", "ties_and_inf", "small_n"])
@pytest.mark.parametrize("p", [0.5, 0.9])
def test_order_statistic_intervals_cover_the_true_quantile(case, p):
    """Brute force: 2000 samples; the share of intervals holding the true quantile is at least
    the stated coverage (>= 95 % where n allows it), within 3 binomial standard errors, and
    for continuous values equals it within that noise."""
    reps = 2000
    rng = np.random.default_rng(["exponential", "ties_and_inf", "small_n"].index(case)
                                + int(10 * p))
    if case == "exponential":  # continuous: the coverage is exact
        n = 60
        sample = rng.exponential(size=(reps, n))
        true_q = -math.log(1 - p)
    elif case == "ties_and_inf":  # rounded values (ties) and 20 % never converged (+inf)
        n = 40
        sample = np.round(rng.uniform(1, 2, (reps, n)), 1)
        sample[rng.uniform(size=(reps, n)) < 0.2] = np.inf
        # P(X <= g) = 0.8 P(round(U, 1) <= g) = 0.8 min(1, g - 0.95) on the grid 1.0..2.0;
        # the p quantile: the first g with P(X <= g) >= p (+inf if none: the p90)
        grid = np.round(np.arange(1.0, 2.01, 0.1), 1)
        cdf = 0.8 * np.minimum(1.0, grid - 0.95)
        true_q = grid[np.argmax(cdf >= p)] if (cdf >= p).any() else np.inf
        assert true_q == (1.6 if p == 0.5 else np.inf)
    else:  # too few for a 95 % interval (median 0.9375, p90 0.40): the stated coverage holds
        n = 5
        sample = rng.normal(size=(reps, n))
        true_q = stats.norm.ppf(p)
    hit, stated = _coverage(sample, true_q, p)
    noise = 3 * math.sqrt(stated * (1 - stated) / reps)
    assert hit >= stated - noise, (hit, stated)
    if case != "small_n":
        assert stated >= LEVEL
    if case == "exponential" or case == "small_n":  # continuous: coverage = stated
        assert abs(hit - stated) <= noise, (hit, stated)


def test_quantile_interval_of_no_values_is_nan():
    assert all(math.isnan(v) for v in quantile_interval([], 0.5))


# ------------------------------------------------------------------ summarize
def _frame(n, p_conv, rng, controller="a"):
    conv = rng.uniform(size=n) < p_conv
    return pd.DataFrame({
        "controller": [controller] * n, "status": ["ok"] * n, "converged": conv,
        "consensus_time": np.where(conv, rng.uniform(1, 2, n), np.nan),
        "chatter_tv_rate": rng.uniform(0, 10, n), "chatter_hf_fraction": rng.uniform(0, 1, n),
        "final_error_rms": rng.uniform(0, 1, n)})


def test_summarize_uses_the_exact_and_order_statistic_intervals():
    from mowr_jax.reports.study_summary import summary_markdown

    rng = np.random.default_rng(1)
    frame = pd.concat([_frame(300, 0.8, rng), _frame(4, 1.0, rng, "b")], ignore_index=True)
    frame.loc[5, "status"] = "diverged"  # out of the chattering medians, a failure
    summary = summarize(frame)
    s = summary.set_index("controller").loc["a"]
    ok = frame.iloc[:300][frame.status.iloc[:300] == "ok"]
    k = int((frame.converged.iloc[:300] & (frame.status.iloc[:300] == "ok")).sum())
    assert s.success == k / 300
    assert (s.success_lo, s.success_hi) == pytest.approx(clopper_pearson(k, 300))
    conv = frame.converged.iloc[:300].to_numpy() & (frame.status.iloc[:300] == "ok").to_numpy()
    ct = np.where(conv, frame.consensus_time.iloc[:300], np.inf)
    for name, p in (("consensus_time_median", 0.5), ("consensus_time_p90", 0.9)):
        assert s[name] == np.quantile(ct, p, method="inverted_cdf")
        assert (s[f"{name}_lo"], s[f"{name}_hi"], s[f"{name}_coverage"]) == \
            quantile_interval(ct, p)
    lo, hi, cov = quantile_interval(ok.chatter_tv_rate, 0.5)
    assert s.chatter_tv_rate_median == np.median(ok.chatter_tv_rate)  # the usual median
    assert (s.chatter_tv_rate_median_lo, s.chatter_tv_rate_median_hi) == (lo, hi)
    assert s.final_error_rms_max == ok.final_error_rms.max()
    for stat in STATISTICS:  # the layout every caller reads
        assert {stat, f"{stat}_lo", f"{stat}_hi"} <= set(summary.columns)
    assert summary.attrs["methods"] == METHODS and "verdict" not in summary.columns
    assert set(METHODS.values()) == {"exact Clopper-Pearson",
                                     "distribution-free order statistics"}
    text = summary_markdown(summary)
    assert text.splitlines()[0].startswith("| controller | runs | success |")
    methods = next(line for line in text.splitlines() if line.startswith("95 % intervals: "))
    assert "Clopper-Pearson for `success`" in methods and "order statistics for" in methods
    assert all(f"`{stat}`" in methods for stat in STATISTICS) and "bootstrap" not in text
    row_b = next(line for line in text.splitlines() if line.startswith("| b |"))
    assert "(87 %)" in row_b  # 4 runs: the median's widest interval, coverage 87.5 %
    assert "Target" not in text


# ------------------------------------------------------------------ certification
@pytest.mark.parametrize("eps, delta", [(0.003, 0.025), (0.003, 0.01), (0.01, 0.05),
                                        (0.1, 0.1), (1e-4, 1e-6), (0.5, 0.5)])
def test_runs_needed_without_failures_is_the_closed_form(eps, delta):
    closed = math.ceil(math.log(1 / delta) / math.log(1 / (1 - eps)))
    assert certify.runs_needed(eps, delta) == closed
    if (eps, delta) == (0.003, 0.025):
        assert closed == 1228


@pytest.mark.parametrize("eps, delta", [(0.003, 0.01), (0.05, 0.05), (0.2, 0.001)])
@pytest.mark.parametrize("k", [1, 2, 3])
def test_runs_needed_with_failures_is_the_first_n_that_certifies(eps, delta, k):
    """Brute force: binom.cdf(k, N, eps) for every N from k + 1 on; the first <= delta."""
    n = np.arange(k + 1, 20000)
    first = int(n[np.argmax(stats.binom.cdf(k, n, eps) <= delta)])
    assert certify.runs_needed(eps, delta, k) == first
    assert certify.verdict(k, first, eps, delta) == "certified"
    assert certify.verdict(k, first - 1, eps, delta) != "certified"


def test_runs_needed_refuses_bad_arguments():
    for args, flag in [((0.0, 0.1), "eps"), ((0.1, 1.0), "delta"), ((0.1, 0.1, -1),
                                                                      "failures_allowed"),
                       ((float("nan"), 0.1), "eps"), ((0.1, 0.1, 1.5), "failures_allowed")]:
        with pytest.raises(ValueError, match=flag):
            certify.runs_needed(*args)


@pytest.mark.parametrize("failures, runs, eps, delta, want", [
    (0, 1228, 0.003, 0.025, "certified"),   # = runs_needed
    (0, 1227, 0.003, 0.025, "undecided"),   # one run short
    (0, 1000, 0.003, 0.025, "undecided"),   # upper bound 1 - 0.025^(1/1000) = 0.37 %
    (10, 1000, 0.003, 0.01, "refuted"),     # lower bound 0.42 % > 0.3 %
    (3, 1000, 0.003, 0.01, "undecided"),    # 0.3 % observed: neither
    (0, 10, 0.5, 0.01, "certified"),        # 0.5^10 = 0.00098 <= 0.01
    (10, 10, 0.5, 0.01, "refuted"),
    (1, 2210, 0.003, 0.01, "certified"),
])
def test_verdict_hand_cases(failures, runs, eps, delta, want):
    assert certify.verdict(failures, runs, eps, delta) == want


def test_verdict_agrees_with_the_one_sided_bounds():
    """certified <=> upper <= eps, refuted <=> lower > eps; the closed forms at the ends."""
    eps, delta = 0.05, 0.05
    for runs in (1, 7, 30, 100, 400):
        for failures in range(0, runs + 1, max(1, runs // 25)):
            lower, upper = certify.failure_bounds(failures, runs, delta)
            v = certify.verdict(failures, runs, eps, delta)
            assert (v == "certified") == (upper <= eps) and (v == "refuted") == (lower > eps)
    assert certify.failure_bounds(0, 50, 0.01)[1] == pytest.approx(1 - 0.01 ** (1 / 50))
    assert certify.failure_bounds(50, 50, 0.01)[0] == pytest.approx(0.01 ** (1 / 50))
    with pytest.raises(ValueError, match="cannot exceed"):
        certify.verdict(5, 4, 0.1, 0.1)


def test_worst_case_level_formula_and_simulation():
    assert certify.worst_case_level(1000, 0.003) == pytest.approx(1 - 0.997**1000)
    assert certify.worst_case_level(0, 0.1) == 0.0
    # N = runs_needed(eps, delta) runs make the maximum a (1 - eps)-quantile bound at 1 - delta
    assert certify.worst_case_level(certify.runs_needed(0.01, 0.05), 0.01) >= 0.95
    rng = np.random.default_rng(2)  # max of 100 uniforms >= 0.99 quantile: 1 - 0.99^100
    hits = (rng.uniform(size=(4000, 100)).max(1) >= 0.99).mean()
    want = 1 - 0.99**100
    assert abs(hits - want) <= 3 * math.sqrt(want * (1 - want) / 4000)


# ------------------------------------------------------------------ mowr-jax plan
def _cli(argv):
    from mowr_jax.cli import main

    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            code = main(argv)
        except SystemExit as exit_:
            code = exit_.code
    return code, out.getvalue(), err.getvalue()


def test_plan_prints_the_runs_needed_for_each_failure_count():
    code, out, err = _cli(["plan", "--eps", "0.003", "--delta", "0.01", "--failures", "3"])
    assert (code, err) == (0, "")
    rows = [line.split() for line in out.splitlines() if line.strip()[:1].isdigit()]
    assert [(int(k), int(n)) for k, n in rows] == [(k, certify.runs_needed(0.003, 0.01, k))
                                                   for k in range(4)]
    assert rows[0][1] == "1533" and "P(fail) <= 0.003 with confidence 0.99" in out
    code, out, _ = _cli(["plan", "--eps", "0.003", "--delta", "0.025"])
    assert code == 0 and "= 1228" in out


@pytest.mark.parametrize("argv, needle", [
    (["--eps", "0", "--delta", "0.01"], "argument --eps: expected a number in (0, 1), got 0"),
    (["--eps", "1.5", "--delta", "0.01"], "argument --eps: expected a number in (0, 1)"),
    (["--eps", "x", "--delta", "0.01"], "argument --eps: expected a number in (0, 1), got 'x'"),
    (["--eps", "nan", "--delta", "0.01"], "argument --eps"),
    (["--eps", "0.1", "--delta", "1"], "argument --delta: expected a number in (0, 1)"),
    (["--eps", "0.1", "--delta", "0.1", "--failures", "-1"],
     "argument --failures: expected a whole number in 0..1000, got -1"),
    (["--eps", "0.1", "--delta", "0.1", "--failures", "1001"], "argument --failures"),
    (["--delta", "0.1"], "the following arguments are required: --eps"),
])
def test_plan_argument_errors_are_one_line(argv, needle):
    code, out, err = _cli(["plan", *argv])
    errors = [line for line in err.splitlines() if "error" in line]
    assert code == 2 and out == "" and len(errors) == 1, err
    assert errors[0].startswith("mowr-jax plan: error: ") and needle in errors[0], errors[0]


# ------------------------------------------------------------------ a study with a target
def _tiny(**kw):
    from mowr_jax.studies import Study

    return Study(name="target", description="d",
                 grid={"example": (2,), "controller": ("super_twisting",),
                       "scenario": ("clean",)}, teams_per_cell=4, horizon=0.05, **kw)


@pytest.mark.parametrize("target, match", [((0.0, 0.1), "target eps must be a number in"),
                                           ((0.1, 1.0), "target delta must be"),
                                           ((0.1,), "target must be \\(eps, delta\\)"),
                                           ("0.1", "target must be"),
                                           ((True, 0.1), "target eps")])
def test_study_target_is_validated(target, match):
    with pytest.raises(ValueError, match=match):
        _tiny(target=target)


def test_study_target_is_in_the_digest_only_when_set():
    plain, aimed = _tiny(), _tiny(target=(0.01, 0.05))
    assert "target" not in plain.resolved() and plain.digest() == _tiny(target=None).digest()
    assert aimed.resolved()["target"] == {"eps": 0.01, "delta": 0.05}
    assert aimed.digest() != plain.digest()
    assert aimed.digest() != _tiny(target=(0.01, 0.01)).digest()
    assert aimed.digest() == _tiny(target=[0.01, 0.05]).digest()
    assert aimed.with_overrides(teams=8).target == (0.01, 0.05)


def test_a_study_target_reaches_summarize_and_its_markdown(tmp_path):
    from mowr_jax.reports.study_summary import summary_markdown
    from mowr_jax.studies import read_table, run_study

    study = _tiny(target=(0.2, 0.1))
    path = run_study(study, str(tmp_path / "out"), quiet=True)
    table, meta = read_table(path)
    assert meta["target"] == {"eps": 0.2, "delta": 0.1} == meta["study"]["target"]
    summary = summarize(table, cell_columns=meta["cell_columns"], target=meta["target"])
    r = summary.iloc[0]
    ok = table.status.astype(str) == "ok"
    failures = int(len(table) - (table.converged & ok).sum())
    assert (r.runs, r.failures) == (4, failures)
    assert r.verdict == certify.verdict(failures, 4, 0.2, 0.1)
    assert (r.fail_lower, r.fail_upper) == certify.failure_bounds(failures, 4, 0.1)
    assert r.worst_case_confidence == certify.worst_case_level(int(ok.sum()), 0.2)
    assert r.final_error_rms_max == table.final_error_rms[ok].max()
    text = summary_markdown(summary)
    assert "Target: P(fail) <= 0.2 with confidence 0.9" in text
    assert f"| {failures} |" in text and f"**{r.verdict}**" in text

    code, out, err = _cli(["summarize", str(tmp_path / "out")])
    assert (code, err) == (0, "") and out == text
    # a target on the command line replaces the study's (4 runs, 0.5^4 = 6 %: 0 failures
    # would certify eps 0.5 at delta 0.1; 4 failures refute it)
    code, out, err = _cli(["summarize", str(tmp_path / "out"), "--format", "csv", "--eps", "0.5",
                           "--delta", "0.1"])
    assert code == 0
    assert pd.read_csv(io.StringIO(out)).verdict[0] == certify.verdict(failures, 4, 0.5, 0.1)
    code, out, err = _cli(["summarize", str(tmp_path / "out"), "--eps", "0.5"])
    assert code == 2 and err.strip() == ("mowr-jax summarize: error: --eps given without "
                                         "--delta: a target needs both (P(fail) <= eps with "
                                         "confidence 1 - delta)")


def test_tuning_validation_gives_proportions_exact_intervals():
    """tuning/validation.py: converged and status ok are proportions with Clopper-Pearson
    intervals; their paired change is bounded by the discordant shares' 97.5 % intervals, which
    stays a real interval when no run changed (a normal interval would be [0, 0])."""
    from scipy import stats

    from mowr_jax.tuning.validation import _proportion_row

    n = 100
    same = _proportion_row("status ok", np.ones(n), np.ones(n))
    assert same["initial"] == same["tuned"] == 1.0 and same["diff"] == 0.0
    assert same["initial_lo"] == pytest.approx(0.025 ** (1 / n), rel=1e-12)  # k = n closed form
    assert same["initial_hi"] == same["tuned_hi"] == 1.0
    half = 1 - 0.0125 ** (1 / n)  # upper CP 97.5 % bound of 0 of n, each side
    assert same["diff_lo"] == pytest.approx(-half, rel=1e-12)
    assert same["diff_hi"] == pytest.approx(half, rel=1e-12)
    before = np.r_[np.zeros(7), np.ones(n - 7)]
    after = np.r_[np.ones(5), np.zeros(2), np.zeros(1), np.ones(n - 8)]  # gained 5, lost 1
    row = _proportion_row("converged", before, after)
    assert row["initial"] == 0.93 and row["tuned"] == 0.97 and row["diff"] == pytest.approx(0.04)
    g_lo = stats.beta.ppf(0.0125, 5, n - 5 + 1)
    g_hi = stats.beta.ppf(0.9875, 6, n - 5)
    l_lo = stats.beta.ppf(0.0125, 1, n - 1 + 1)
    l_hi = stats.beta.ppf(0.9875, 2, n - 1)
    assert row["diff_lo"] == pytest.approx(g_lo - l_hi, rel=1e-10)
    assert row["diff_hi"] == pytest.approx(g_hi - l_lo, rel=1e-10)
    assert row["diff_lo"] < row["diff"] < row["diff_hi"]
    nan_is_failure = _proportion_row("converged", np.r_[np.nan, np.ones(9)], np.ones(10))
    assert nan_is_failure["initial"] == 0.9 and nan_is_failure["diff"] == pytest.approx(0.1)
