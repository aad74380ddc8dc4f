"""The markdown table of a study summary (``mowr-jax summarize --format md``).

The statistics and their confidence intervals are computed by ``mowr_jax.studies.summary``;
this module only lays them out.
"""

from __future__ import annotations


def summary_markdown(summary) -> str:
    """One row per cell of ``studies.summary.summarize``: the cell's grid factors, the run count
    and every statistic as ``value [lo, hi]`` (95 % bootstrap interval)."""
    from ..studies.summary import STATISTICS

    # every column summarize put before the run count identifies the cell (the paper's
    # columns and a study's own grid factors alike)
    cells = list(summary.columns[:list(summary.columns).index("runs")])
    head = cells + ["runs", *STATISTICS]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for _, r in summary.iterrows():
        vals = [str(r[c]) for c in cells] + [str(r["runs"])]
        vals += [f"{r[n]:.3g} [{r[n + '_lo']:.3g}, {r[n + '_hi']:.3g}]" for n in STATISTICS]
        lines.append("| " + " | ".join(vals) + " |")
    return "\n".join(lines) + "\n"
