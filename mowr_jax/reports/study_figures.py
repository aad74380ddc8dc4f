"""Figures of a study result (PNG): ECDFs of consensus time per controller, a success heat map
over two grid factors, and chattering against consensus time (the trade-off front)."""

from __future__ import annotations

import os

import numpy as np

from .plotting import controller_colours, pyplot, save_figure


def _cell_columns(table):
    from ..studies.summary import cell_columns_of

    return cell_columns_of(table, table.attrs.get("cell_columns"))


def _panels(table):
    others = [c for c in _cell_columns(table) if c != "controller" and table[c].nunique() > 1]
    if not others:
        return [("all runs", table)]
    return [(", ".join(f"{c}={v}" for c, v in zip(others, key if isinstance(key, tuple)
                                                  else (key,))), g)
            for key, g in table.groupby(others, observed=True)]


def _colours(frame) -> dict:
    return controller_colours(str(c) for c, _ in frame.groupby("controller", observed=True))


def ecdf_figure(table, path: str) -> str:
    """One panel per combination of the varying grid factors other than the controller; in
    each, the empirical CDF of the consensus time of every controller (never converged: the
    curve ends below 1)."""
    plt = pyplot()
    panels = _panels(table)
    colours = _colours(table)
    cols = min(3, len(panels))
    rows = -(-len(panels) // cols)
    fig, axes = plt.subplots(rows, cols, figsize=(4.5 * cols, 3.2 * rows), squeeze=False)
    horizon = np.nanmax(table["consensus_time"].to_numpy(float)) if table["converged"].any() \
        else 1.0
    for ax, (title, g) in zip(axes.ravel(), panels):
        for ctrl, gc in g.groupby("controller", observed=True):
            t = np.sort(np.where(gc.converged, gc.consensus_time, np.inf))
            y = np.arange(1, len(t) + 1) / len(t)
            ax.step(t[np.isfinite(t)], y[np.isfinite(t)], where="post", label=str(ctrl),
                    color=colours[str(ctrl)])
        ax.set_xlim(0, horizon * 1.05)
        ax.set_ylim(0, 1.02)
        ax.set_title(title, fontsize=8)
        ax.set_xlabel("consensus time [s]")
        ax.set_ylabel("share of teams")
        ax.grid(alpha=0.3)
    for ax in axes.ravel()[len(panels):]:
        ax.axis("off")
    axes[0][0].legend(fontsize=7)
    fig.suptitle("ECDF of consensus time per controller (never converged: not reached)",
                 fontsize=10)
    fig.tight_layout()
    return save_figure(fig, path, dpi=100)


def tradeoff_figure(summary, path: str) -> str:
    """Median chattering against median consensus time, one point per cell (summary rows)."""
    plt = pyplot()
    colours = _colours(summary)
    fig, ax = plt.subplots(figsize=(6, 4.5))
    for ctrl, g in summary.groupby("controller", observed=True):
        t = g["consensus_time_median"].replace(np.inf, np.nan)
        ax.scatter(t, g["chatter_tv_rate_median"], label=str(ctrl), s=25,
                   color=colours[str(ctrl)])
    ax.set_yscale("log")
    ax.set_xlabel("median consensus time per cell [s]")
    ax.set_ylabel("median chatter_tv_rate [u/s]")
    ax.set_title("Chattering against consensus time (one point per cell)", fontsize=10)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    fig.tight_layout()
    return save_figure(fig, path, dpi=100)


def _heatmap_layout(summary):
    """(row factor, column factor, panels [(name, rows)], averaged factors), or None if fewer
    than two grid factors vary."""
    cells = list(summary.columns[: summary.columns.get_loc("runs")])  # summarize's layout
    factors = [c for c in cells if summary[c].nunique() > 1]
    others = [c for c in factors if c != "controller"]
    if len(factors) < 2:
        return None
    if len(others) >= 2:
        fy, fx = others[-2], others[-1]
        panels = list(summary.groupby("controller", observed=True)) \
            if "controller" in factors else [("all controllers", summary)]
    else:
        fy, fx = others[0], "controller"
        panels = [("", summary)]
    return fy, fx, panels, [c for c in factors if c not in (fy, fx, "controller")]


def heatmap_figure(summary, path: str) -> str | None:
    """Success probability over two grid factors: the last two factors other than the
    controller, one panel per controller (or a factor against the controller if there is only
    one other); cells of further factors are averaged (said in the title). None (no file) if
    fewer than two grid factors vary."""
    layout = _heatmap_layout(summary)
    if layout is None:
        return None
    fy, fx, panels, averaged = layout
    plt = pyplot()
    pivots = [(str(name), g.pivot_table(index=fy, columns=fx, values="success",
                                        aggfunc="mean", observed=True)) for name, g in panels]
    ny, nx = pivots[0][1].shape
    cols = min(3, len(pivots))
    rows = -(-len(pivots) // cols)
    fig, axes = plt.subplots(rows, cols, figsize=(cols * (0.7 * nx + 2.0) + 1.2,
                                                  rows * (0.45 * ny + 1.6) + 0.6), squeeze=False,
                             layout="constrained")
    for ax, (name, pivot) in zip(axes.ravel(), pivots):
        im = ax.imshow(pivot.to_numpy(float), vmin=0, vmax=1, cmap="viridis", aspect="auto")
        ax.set_xticks(range(pivot.shape[1]), [str(c) for c in pivot.columns], rotation=30,
                      fontsize=7)
        ax.set_yticks(range(pivot.shape[0]), [str(i) for i in pivot.index], fontsize=7)
        ax.set_xlabel(fx, fontsize=8)
        ax.set_ylabel(fy, fontsize=8)
        ax.set_title(name, fontsize=8)
        for (i, j), v in np.ndenumerate(pivot.to_numpy(float)):
            ax.text(j, i, f"{v:.2f}", ha="center", va="center", fontsize=6,
                    color="w" if v < 0.6 else "k")
    for ax in axes.ravel()[len(pivots):]:
        ax.axis("off")
    fig.colorbar(im, ax=axes.ravel().tolist(), label="consensus success probability")
    fig.suptitle(f"Success probability over {fy} x {fx}"
                 + (f" (mean over {', '.join(averaged)})" if averaged else ""), fontsize=9)
    return save_figure(fig, path, dpi=100)


def study_figures(table, out_dir: str) -> list[str]:
    """Every figure of a result table into out_dir; returns the paths written."""
    from ..studies.summary import summarize

    os.makedirs(out_dir, exist_ok=True)
    summary = summarize(table, cell_columns=table.attrs.get("cell_columns"))
    paths = [ecdf_figure(table, os.path.join(out_dir, "ecdf_consensus_time.png")),
             tradeoff_figure(summary, os.path.join(out_dir, "tradeoff.png"))]
    heat = heatmap_figure(summary, os.path.join(out_dir, "success_heatmap.png"))
    return paths + ([heat] if heat else [])
