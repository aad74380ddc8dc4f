"""The markdown of a study summary (``mowr-jax summarize --format md``).

The statistics and their intervals are computed by ``mowr_jax.studies.summary`` (and the
certification by ``mowr_jax.studies.certify``); this module only lays them out: the table of
statistics, a line after it saying which method each statistic's interval uses, and with a
target a second table with each cell's verdict.
"""

from __future__ import annotations

import math


def methods_line(methods: dict, level: float) -> str:
    """One line: each interval method and the statistics that use it."""
    from ..studies.summary import CLOPPER_PEARSON, ORDER_STATISTICS

    by_method = {}
    for stat, method in methods.items():
        by_method.setdefault(method, []).append(f"`{stat}`")
    notes = {CLOPPER_PEARSON: " (failure = 1 - success: the same interval, reversed)",
             ORDER_STATISTICS: ": [X_(l), X_(u)] with ranks from the binomial distribution, "
                               "valid for every distribution (a run that never converged "
                               "counts as +inf; the chattering and error medians are over the "
                               "ok runs); `value [lo, hi] (NN %)`: too few runs for a "
                               f"{100 * level:g} % interval, the widest one ([min, max] on the "
                               "side that lacks runs) with its coverage"}
    parts = [f"{method} for {', '.join(stats)}{notes.get(method, '')}"
             for method, stats in by_method.items()]
    return f"{100 * level:g} % intervals: " + "; ".join(parts) + "."


def _interval(r, name: str, level: float) -> str:
    text = f"{r[name]:.3g} [{r[name + '_lo']:.3g}, {r[name + '_hi']:.3g}]"
    coverage = r.get(name + "_coverage", math.nan)
    if coverage == coverage and coverage < level:  # too few runs: the widest interval, marked
        text += f" ({math.floor(100 * coverage + 1e-9)} %)"  # never rounded up to 95
    return text


def summary_markdown(summary) -> str:
    """One row per cell of ``studies.summary.summarize``: the cell's grid factors, the run count
    and every statistic as ``value [lo, hi]`` (its 95 % interval), then a line naming each
    statistic's interval method; with a target, the certification table after it."""
    from ..studies.summary import LEVEL, METHODS, STATISTICS

    level = summary.attrs.get("level", LEVEL)
    # every column summarize put before the run count identifies the cell (the paper's
    # columns and a study's own grid factors alike)
    cells = list(summary.columns[:list(summary.columns).index("runs")])
    head = cells + ["runs", *STATISTICS]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for _, r in summary.iterrows():
        vals = [str(r[c]) for c in cells] + [str(r["runs"])]
        vals += [_interval(r, n, level) for n in STATISTICS]
        lines.append("| " + " | ".join(vals) + " |")
    lines += ["", methods_line(summary.attrs.get("methods", METHODS), level)]
    if "verdict" in summary.columns:
        lines += ["", *certification_markdown(summary, cells)]
    return "\n".join(lines) + "\n"


def certification_markdown(summary, cells) -> list[str]:
    """The lines of the certification table: per cell the failures, the one-sided
    Clopper-Pearson bounds, the verdict and the probabilistic worst case of the final error."""
    target = summary.attrs.get("target")
    if target:
        eps, delta = target["eps"], target["delta"]
        lines = [f"Target: P(fail) <= {eps:g} with confidence {1 - delta:g} (failure: a run not "
                 f"ok or not converged). certified: the one-sided Clopper-Pearson upper bound of "
                 f"P(fail) at confidence {1 - delta:g} is <= {eps:g}; refuted: the one-sided "
                 f"lower bound at {1 - delta:g} is > {eps:g}; otherwise undecided. Worst case: "
                 f"the largest final_error_rms of the N ok runs bounds its {1 - eps:g} quantile "
                 f"with confidence 1 - (1 - {eps:g})^N.", ""]
    else:  # attrs lost by the caller's operations
        lines = ["Target: the study's (eps, delta).", ""]
    head = cells + ["runs", "failures", "one-sided P(fail) bounds", "verdict", "final_error_rms_max",
                    "worst-case confidence"]
    lines += ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for _, r in summary.iterrows():
        vals = [str(r[c]) for c in cells] + [str(r["runs"]), str(r["failures"]),
                                             f"[{r.fail_lower:.3g}, {r.fail_upper:.3g}]",
                                             f"**{r.verdict}**", f"{r.final_error_rms_max:.3g}",
                                             f"{r.worst_case_confidence:.3g}"]
        lines.append("| " + " | ".join(vals) + " |")
    return lines
