"""The files of ``mowr-jax sensitivity``: sensitivity.md (tables), sensitivity.csv (the long
table) and one bar chart per metric (PNG, Agg), each written atomically."""

from __future__ import annotations

import numpy as np

from .plotting import pyplot, save_figure


def _cells(frame):
    cols = [c for c in frame.attrs.get("cell_columns", []) if c in frame.columns
            and frame[c].nunique() > 1]
    return cols


def _label(row, cols) -> str:
    return ", ".join(f"{row[c]}" for c in cols) or "all runs"


def _fmt(r) -> str:
    if not np.isfinite(r["value"]):
        return "-"
    star = "**" if r["clear"] else ""
    return f"{star}{r['value']:.3f}{star} [{r['lo']:.2f}, {r['hi']:.2f}]"


def _table(part, cols, index) -> list[str]:
    feats = list(dict.fromkeys(part["feature"]))
    head = "| cell | " + " | ".join(feats) + " | dummy mean / hi |"
    lines = [head, "|" + "---|" * (len(feats) + 2)]
    sub = part[part["index"] == index]
    for _, cell in sub.groupby(cols or (lambda _: 0), observed=True, sort=False):
        first = cell.iloc[0]
        cells = {r["feature"]: _fmt(r) for _, r in cell.iterrows()}
        dummy = cell[np.isfinite(cell["value"])]
        ref = (f"{dummy['dummy_mean'].iloc[0]:.3f} / {dummy['dummy_hi'].iloc[0]:.3f}"
               if len(dummy) else (first["note"] or "-"))
        lines.append(f"| {_label(first, cols)} | " + " | ".join(cells.get(f, "-") for f in feats)
                     + f" | {ref} |")
    return lines


def _overview(frame, cols, metrics) -> list[str]:
    """Per cell and metric: the factor with the largest delta among the clear ones."""
    d = frame[frame["index"] == "delta"]
    lines = ["| cell | " + " | ".join(metrics) + " |", "|" + "---|" * (len(metrics) + 1)]
    for _, cell in d.groupby(cols or (lambda _: 0), observed=True, sort=False):
        out = []
        for m in metrics:
            part = cell[(cell["metric"] == m) & cell["clear"].fillna(False).astype(bool)]
            out.append("-" if part.empty else
                       f"{part.loc[part['value'].idxmax(), 'feature']} "
                       f"{part['value'].max():.2f}")
        lines.append(f"| {_label(cell.iloc[0], cols)} | " + " | ".join(out) + " |")
    return lines


def sensitivity_markdown(frame, title: str, gradient=None) -> str:
    a = frame.attrs
    cols = _cells(frame)
    metrics = list(dict.fromkeys(frame["metric"]))
    lines = [f"# Sensitivity: {title}", "",
             f"Per grid cell, the influence of each random factor on each metric and on failure, "
             f"from the finished runs. Indices: Borgonovo's delta (given-data, histogram in rank "
             f"space), PAWN (median / max KS over slices; in the CSV) and Spearman's rho. "
             f"Intervals: {a['level']:.0%} basic bootstrap, {a['bootstrap']} resamples of the runs "
             f"(seed {a['seed']}), centred on the bias-reduced estimate 2 value - mean of the "
             f"resamples, so an interval may lie below the (upward-biased) value. Dummy: the "
             f"index of an independent uniform column over "
             f"{a['bootstrap']} draws (mean = the estimator's bias, hi = its {a['level']:.0%} "
             f"quantile); **bold** = clear: the whole interval above the dummy's hi (the CSV's "
             f"`matters`, value above it, is a permutation test at {1 - a['level']:.0%}, "
             f"uncorrected for the number of tests). +inf times (never converged) rank "
             f"last.", ""]
    if a.get("unrecorded"):
        lines += [f"Not assessable (the table records no column for them): "
                  f"{', '.join(a['unrecorded'])}.", ""]
    lines += ["## Overview: the factor with the largest clear delta (- : none)", ""]
    lines += _overview(frame, cols, metrics)
    for m in metrics:
        part = frame[frame["metric"] == m]
        lines += ["", f"## {m}", "", "delta [interval]:", ""] + _table(part, cols, "delta")
        lines += ["", "Spearman rho [interval] (dummy: |rho|):", ""] + _table(part, cols,
                                                                              "spearman")
    if gradient is not None and len(gradient):
        g = gradient.attrs
        lines += ["", "## Local derivatives at the nominal point", "",
                  f"d metric / d factor by jax.jvp through the simulation, mean over "
                  f"{g['teams']} runs of {g['horizon']:g} s, {g['switching']} switching"
                  + (f" (width {g['width']:g})" if g["switching"] == "tanh" else "") +
                  "; relative = derivative / metric. Not differentiable (refused): " +
                  (", ".join(f"{k} ({v})" for k, v in g["refused"].items()) or "none") + ".", ""]
        gcols = [c for c in cols if c in gradient.columns]
        metrics_g = list(dict.fromkeys(gradient["metric"]))
        lines += ["Relative derivative (d metric / d factor) / metric, per unit of the factor "
                  "(scales: per 1 = +100 %; relative errors: per 1 = +100 % error); the CSV "
                  "sensitivity_gradient.csv has the derivatives themselves.", "",
                  "| cell | direction | " + " | ".join(metrics_g) + " |",
                  "|" + "---|" * (len(metrics_g) + 2)]
        for _, grp in gradient.groupby([*gcols, "direction"], observed=True, sort=False):
            r0 = grp.iloc[0]
            rel = dict(zip(grp["metric"], grp["relative"]))
            lines.append(f"| {_label(r0, gcols)} | {r0['direction']} | "
                         + " | ".join(f"{rel[m]:.3g}" for m in metrics_g) + " |")
    return "\n".join(lines) + "\n"


def bar_chart(frame, metric: str, path: str) -> str:
    """One panel per cell: delta of every factor with its interval, the dummy's hi dashed."""
    plt = pyplot()
    cols = _cells(frame)
    part = frame[(frame["metric"] == metric) & (frame["index"] == "delta")]
    cells = list(part.groupby(cols or (lambda _: 0), observed=True, sort=False))
    ncol = min(5, len(cells))
    nrow = -(-len(cells) // ncol)
    fig, axes = plt.subplots(nrow, ncol, figsize=(3.2 * ncol, 0.4 + 2.4 * nrow), sharex=True,
                             squeeze=False)
    for ax in axes.ravel()[len(cells):]:
        ax.set_visible(False)
    for ax, (_, cell) in zip(axes.ravel(), cells):
        y = np.arange(len(cell))
        v = cell["value"].to_numpy(float)
        colours = ["tab:red" if m else "tab:grey" for m in cell["clear"].fillna(False)]
        ax.barh(y, np.nan_to_num(v), color=colours)
        ax.hlines(y, cell["lo"].to_numpy(float), cell["hi"].to_numpy(float), color="k", lw=1.5)
        finite = cell[np.isfinite(cell["value"])]
        if len(finite):
            ax.axvline(finite["dummy_hi"].iloc[0], ls="--", color="k", lw=1)
        else:  # e.g. no failure in the cell
            ax.text(0.5, 0.5, cell["note"].iloc[0], transform=ax.transAxes, ha="center",
                    fontsize=7, color="grey")
        ax.set_yticks(y, cell["feature"].tolist(), fontsize=7)
        ax.set_title(_label(cell.iloc[0], cols), fontsize=7)
    fig.suptitle(f"delta of {metric} (bar: estimate, red if its interval (line) clears the "
                 f"dummy's hi, dashed)", fontsize=9)
    fig.tight_layout()
    return save_figure(fig, path)
