"""The files of ``mowr-jax rare-failure``: estimate.json, rare_failure.md, final_stage.csv and
failure_region.png, each written through a temporary file and a rename."""

from __future__ import annotations

import math
import os

import numpy as np

from ..studies.outdir import atomic_write_json, atomic_write_text, replace_atomically
from .plotting import pyplot, save_figure

FILES = {"json": "estimate.json", "md": "rare_failure.md", "csv": "final_stage.csv",
         "plot": "failure_region.png"}


def important(result, k: int = 2) -> list[int]:
    """The k coordinates the final proposal moved most (largest |mean|)."""
    return [int(j) for j in np.argsort(-np.abs(result.estimate.mean), kind="stable")[:k]]


def _g(v) -> str:
    return "n/a" if v is None or (isinstance(v, float) and not math.isfinite(v)) else f"{v:.4g}"


def markdown(result, summary: dict) -> str:
    s, e = summary, result.estimate
    cell = ", ".join(f"{k} {v}" for k, v in s["cell"].items())
    lines = [f"# Rare failure: study {s['study']}", "", f"Cell: {cell}.", "",
             f"Failure: {s['failure']}. Levels steered by `{s['score']}`.", "",
             "| quantity | value |", "| --- | --- |",
             f"| P(fail) estimate | {_g(s['estimate'])} |",
             f"| 95 % interval (normal, CLT) | [{_g(s['interval'][0])}, "
             f"{_g(s['interval'][1])}] |",
             f"| 95 % interval (delta method on log p) | [{_g(s['log_interval'][0])}, "
             f"{_g(s['log_interval'][1])}] |",
             f"| distribution-free upper bound (97.5 %) | {_g(s['upper_bound'])} |",
             f"| relative error (std. error / estimate) | {_g(s['relative_error'])} |",
             f"| simulated runs, all stages | {s['runs']} |",
             f"| final-stage failures | {s['final_failures']} of {e.settings.n_final} |",
             f"| effective sample size (Kish, failure weights) | {_g(s['ess'])} |",
             f"| plain MC runs for the same relative error | {_g(s['plain_mc_runs_same_re'])} |",
             f"| speed-up in runs | {_g(s['speedup'])} |",
             f"| wall time [s] | {_g(s['seconds'])} |", "",
             "## Levels", "", "| stage | runs | failures | level | mean norm |",
             "| --- | --- | --- | --- | --- |"]
    lines += [f"| {lv['stage']} | {lv['runs']} | {lv['failures']} | {_g(lv['level'])} | "
              f"{_g(lv['mean_norm'])} |" for lv in e.levels]
    if not e.reached:
        lines += ["", f"**The levels did not reach the failure region in {len(e.levels)} "
                      f"stages**: the estimate is unbiased but may be very noisy; raise "
                      f"--max-levels or --runs-per-level."]
    lines += ["", "## Final proposal (standard-normal units, largest shifts)", "",
              "| coordinate | mean shift | drawn value there |", "| --- | --- | --- |"]
    for j in important(result, 8):
        name = result.latent.names[j]
        m = float(e.mean[j])
        lines.append(f"| {name} | {m:+.3f} | {_g(float(result.latent.physical(j, m)))} |")
    lines += ["", f"Nominal (not importance-sampled) factors: "
                  f"{', '.join(s['nominal_factors']) or 'none'}.", "",
              f"Method: {s['method']}; {s['interval_method']}. Settings: "
              f"{s['settings']}.", ""]
    return "\n".join(lines)


def final_frame(result):
    import pandas as pd

    e, lat = result.estimate, result.latent
    z = e.final["z"]
    cols = {"fail": e.final["fail"], "log_weight": e.final["log_weights"],
            "score": e.final["score"]}
    for j, name in enumerate(lat.names):
        cols[f"z:{name}"] = z[:, j]
        cols[name] = lat.physical(j, z[:, j])
    return pd.DataFrame(cols)


def region_figure(result, path: str) -> str:
    """Final-stage samples in the two most shifted coordinates (drawn values), coloured by
    failure, with the proposal's mean."""
    plt = pyplot()
    e, lat = result.estimate, result.latent
    z, fail = e.final["z"], e.final["fail"]
    js = important(result, 2)
    fig, ax = plt.subplots(figsize=(6, 4.5))
    xs = [lat.physical(j, z[:, j]) for j in js]
    if len(js) == 1:  # one coordinate: against the score
        xs.append(np.where(np.isfinite(e.final["score"]), e.final["score"], np.nan))
    for mask, colour, label in ((~fail, "tab:blue", "ok"), (fail, "tab:red", "failed")):
        ax.scatter(xs[0][mask], xs[1][mask], s=6, alpha=0.5, c=colour,
                   label=f"{label} ({int(mask.sum())})")
    if len(js) == 2:
        ax.plot(lat.physical(js[0], e.mean[js[0]]), lat.physical(js[1], e.mean[js[1]]),
                "k*", ms=14, label="proposal mean")
    ax.set_xlabel(lat.names[js[0]])
    ax.set_ylabel(lat.names[js[1]] if len(js) == 2 else result.failure.score_metric)
    ax.set_title(f"final stage of {result.study}: P(fail) = {e.estimate:.3g}", fontsize=9)
    ax.legend(fontsize=7)
    fig.tight_layout()
    return save_figure(fig, path, dpi=110)


def write_report(out_dir: str, result) -> dict:
    """Every file into out_dir; returns {kind: path}."""
    paths = {k: os.path.join(out_dir, v) for k, v in FILES.items()}
    summary = result.summary()
    frame = final_frame(result)
    replace_atomically(paths["csv"], lambda tmp: frame.to_csv(tmp, index=False))
    region_figure(result, paths["plot"])
    atomic_write_text(paths["md"], markdown(result, summary))
    atomic_write_json(paths["json"], summary)  # last: its presence means a complete report
    return paths
