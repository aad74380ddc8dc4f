"""``mowr-jax plan``: the number of runs needed to certify a failure probability (the work is
in ``mowr_jax.studies.certify``; numpy and scipy only, no jax)."""

from __future__ import annotations

import argparse

from .arguments import Command, probability

MAX_FAILURES = 1000
"""The largest --failures (one table row per allowed failure count)."""


def failure_count(text: str) -> int:
    """argparse type of --failures: a whole number in 0..MAX_FAILURES."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a whole number in 0..{MAX_FAILURES}, got "
                                         f"{text!r}") from None
    if not 0 <= value <= MAX_FAILURES:
        raise argparse.ArgumentTypeError(f"expected a whole number in 0..{MAX_FAILURES}, got "
                                         f"{value}")
    return value


def add_arguments(p) -> None:
    p.add_argument("--eps", type=probability, required=True,
                   help="failure probability to certify, in (0, 1): P(fail) <= EPS")
    p.add_argument("--delta", type=probability, required=True,
                   help="1 - confidence, in (0, 1): the claim holds with confidence 1 - DELTA")
    p.add_argument("--failures", type=failure_count, default=0, metavar="K",
                   help=f"also give the runs needed when up to K failures are observed, for "
                        f"0..K (default 0; at most {MAX_FAILURES})")


def plan_lines(eps: float, delta: float, failures: int) -> list[str]:
    """The lines `plan` prints."""
    from ..studies.certify import runs_needed, worst_case_level

    rows = [(k, runs_needed(eps, delta, k)) for k in range(failures + 1)]
    n0 = rows[0][1]
    lines = [f"Runs needed to certify P(fail) <= {eps:g} with confidence {1 - delta:g} "
             f"(exact binomial: the smallest N with P(X <= k | N, eps) <= delta, i.e. the "
             f"one-sided Clopper-Pearson upper bound <= eps):",
             f"{'failures seen (k)':>18}  {'runs needed (N)':>15}"]
    lines += [f"{k:>18}  {n:>15}" for k, n in rows]
    lines.append(f"k = 0: N = ceil(ln(1/delta) / ln(1/(1 - eps))) = {n0}; with N = {n0} runs the "
                 f"largest value of a metric bounds its {1 - eps:g} quantile with confidence "
                 f"1 - (1 - eps)^N = {worst_case_level(n0, eps):.4g}.")
    return lines


def run_plan(args) -> int:
    print("\n".join(plan_lines(args.eps, args.delta, args.failures)))
    return 0


COMMANDS = (Command(
    "plan", help="runs needed to certify P(fail) <= eps with confidence 1 - delta",
    description="The number of Monte Carlo runs per cell needed to certify 'P(fail) <= EPS with "
                "confidence 1 - DELTA' when at most k = 0..K failures are observed (exact "
                "binomial bounds; a study's target=(eps, delta) gets its verdicts from "
                "`summarize`).",
    add_arguments=add_arguments, run=run_plan),)
