"""Files of ``mowr-jax worst-case``: the two worst cases (md, csv), the ascent history (csv) and
a trajectory plot of the worst case found."""

from __future__ import annotations

import os

import numpy as np
import pandas as pd


def write_report(out_dir, found, base, cfg, box, cell, controller) -> dict:
    from ..engine import broadcast_team, simulate
    from ..studies.figures import _plt

    g, r = found["gradient"], found["random"]
    paths = {"md": os.path.join(out_dir, "worst_case.md"),
             "csv": os.path.join(out_dir, "worst_case.csv"),
             "history": os.path.join(out_dir, "ascent_history.csv"),
             "plot": os.path.join(out_dir, "worst_case_trajectory.png")}
    rows = []
    for method, res in (("gradient ascent", g), ("random sampling", r)):
        rows.append({"method": method, found["metric"]: res["value"], "team_runs": res["runs"],
                     "seconds": res["seconds"], **res["params"]})
    table = pd.DataFrame(rows)
    table.to_csv(paths["csv"], index=False)
    found["history"].to_csv(paths["history"], index=False)
    box_text = (f"amplitude [{box.amp[0]:g}, {box.amp[1]:g}], omega [{box.omega[0]:g}, "
                f"{box.omega[1]:g}] rad/s, phase shift [0, 2 pi)"
                + (f", plant parameter factors [{box.param[0]:g}, {box.param[1]:g}]"
                   if box.param else ""))
    lines = [f"# Worst case of {controller} (example {cell['example']}, scenario "
             f"{cell.get('scenario', 'noise_disturbance')})", "",
             f"Objective: maximise `{found['metric']}` over {box_text}; horizon "
             f"{cfg.n_steps * cfg.Ts:g} s at Ts = {cfg.Ts:g} s.", "",
             "| method | worst " + found["metric"] + " | team-runs | seconds | amplitude | omega "
             "[rad/s] | phase shift [rad] |", "|---|---:|---:|---:|---:|---:|---:|"]
    for row in rows:
        lines.append(f"| {row['method']} | {row[found['metric']]:.5g} | {row['team_runs']} | "
                     f"{row['seconds']:.1f} | {row['amp']:.4g} | {row['omega']:.4g} | "
                     f"{row['phase']:.3f} |")
    worse = "gradient ascent" if g["value"] >= r["value"] else "random sampling"
    lines += ["", f"The worse case was found by **{worse}**. Parameter factors of the worst "
              "cases are in worst_case.csv.", ""]
    with open(paths["md"], "w") as f:
        f.write("\n".join(lines))

    # trajectory of the worst case found (exact simulation, recorded)
    best = g if g["value"] >= r["value"] else r
    import jax.numpy as jnp

    teams = found["space"].apply(broadcast_team(base, 1), jnp.asarray(best["u"])[None])
    every = max(1, cfg.n_steps // 1000)
    while cfg.n_steps % every:
        every -= 1
    res = simulate(teams, cfg.replace(record_every=every, record_teams=(0,), chunk_size=64))
    tr = res.trace
    t = np.arange(tr["x"].shape[1]) * every * cfg.Ts
    err = tr["x"][0, :, :, 0, :] - tr["x0"][0, :, None, 0, :]  # (K, N, C) position error
    plt = _plt()
    fig, (ax1, ax2) = plt.subplots(2, 1, figsize=(7, 4.5), sharex=True)
    for i in range(err.shape[1]):
        for c in range(err.shape[2]):
            ax1.plot(t, err[:, i, c], lw=0.8, label=f"follower {i + 1}, channel {c + 1}")
    ax1.set_ylabel("error to leader")
    ax1.legend(fontsize=6, ncol=3)
    ax2.plot(t, tr["d"][0].reshape(len(t), -1), lw=0.6)
    ax2.set_ylabel("disturbance d")
    ax2.set_xlabel("t [s]")
    fig.suptitle(f"worst case found ({found['metric']} = {best['value']:.4g})", fontsize=9)
    fig.tight_layout()
    fig.savefig(paths["plot"], dpi=110)
    plt.close(fig)
    return paths
