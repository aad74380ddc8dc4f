"""Files of ``mowr-jax worst-case``: the two worst cases (md, csv), the ascent history (csv) and
a trajectory plot of the worst case found (simulated again, recorded)."""

from __future__ import annotations

import os

import numpy as np

from .plotting import pyplot, save_figure


def _rows(found) -> list[dict]:
    return [{"method": method, found["metric"]: res["value"], "team_runs": res["runs"],
             "seconds": res["seconds"], **res["params"]}
            for method, res in (("gradient ascent", found["gradient"]),
                                ("random sampling", found["random"]))]


def worst_case_markdown(found, cfg, box, cell, controller) -> str:
    """worst_case.md: the search box, both methods' worst case and which found the worse."""
    metric = found["metric"]
    box_text = (f"amplitude [{box.amp[0]:g}, {box.amp[1]:g}], omega [{box.omega[0]:g}, "
                f"{box.omega[1]:g}] rad/s, phase shift [0, 2 pi)"
                + (f", plant parameter factors [{box.param[0]:g}, {box.param[1]:g}]"
                   if box.param else ""))
    where = ", ".join(f"{k} {v}" for k, v in cell.items() if k not in ("controller", "gains"))
    lines = [f"# Worst case of {controller}" + (f" ({where})" if where else ""), "",
             f"Objective: maximise `{metric}` over {box_text}; horizon "
             f"{cfg.n_steps * cfg.Ts:g} s at Ts = {cfg.Ts:g} s.", "",
             "| method | worst " + metric + " | team-runs | seconds | amplitude | omega "
             "[rad/s] | phase shift [rad] |", "|---|---:|---:|---:|---:|---:|---:|"]
    for row in _rows(found):
        lines.append(f"| {row['method']} | {row[metric]:.5g} | {row['team_runs']} | "
                     f"{row['seconds']:.1f} | {row['amp']:.4g} | {row['omega']:.4g} | "
                     f"{row['phase']:.3f} |")
    worse = "gradient ascent" if found["gradient"]["value"] >= found["random"]["value"] \
        else "random sampling"
    lines += ["", f"The worse case was found by **{worse}**. Parameter factors of the worst "
              "cases are in worst_case.csv.", ""]
    return "\n".join(lines)


def _worst(found) -> dict:
    g, r = found["gradient"], found["random"]
    return g if g["value"] >= r["value"] else r


def worst_trajectory(found, base, cfg):
    """(t (K,), position error to the leader (K, N, C), disturbance (K, ...)) of the worst case
    found, simulated exactly with about 1000 recorded samples."""
    import jax.numpy as jnp

    from ..engine import broadcast_team, simulate

    teams = found["space"].apply(broadcast_team(base, 1), jnp.asarray(_worst(found)["u"])[None])
    every = max(1, cfg.n_steps // 1000)
    while cfg.n_steps % every:
        every -= 1
    res = simulate(teams, cfg.replace(record_every=every, record_teams=(0,), chunk_size=64))
    tr = res.trace
    t = np.arange(tr["x"].shape[1]) * every * cfg.Ts
    err = tr["x"][0, :, :, 0, :] - tr["x0"][0, :, None, 0, :]
    return t, err, tr["d"][0]


def trajectory_figure(t, err, d, title: str, path: str) -> str:
    """Error to the leader of every follower and channel (top) and the disturbance (bottom)."""
    plt = pyplot()
    fig, (ax1, ax2) = plt.subplots(2, 1, figsize=(7, 4.5), sharex=True)
    for i in range(err.shape[1]):
        for c in range(err.shape[2]):
            ax1.plot(t, err[:, i, c], lw=0.8, label=f"follower {i + 1}, channel {c + 1}")
    ax1.set_ylabel("error to leader")
    ax1.legend(fontsize=6, ncol=3)
    ax2.plot(t, d.reshape(len(t), -1), lw=0.6)
    ax2.set_ylabel("disturbance d")
    ax2.set_xlabel("t [s]")
    fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    return save_figure(fig, path, dpi=110)


def write_report(out_dir, found, base, cfg, box, cell, controller) -> dict:
    """Write every file of the worst-case search into out_dir; returns {kind: path}."""
    import pandas as pd

    paths = {"md": os.path.join(out_dir, "worst_case.md"),
             "csv": os.path.join(out_dir, "worst_case.csv"),
             "history": os.path.join(out_dir, "ascent_history.csv"),
             "plot": os.path.join(out_dir, "worst_case_trajectory.png")}
    pd.DataFrame(_rows(found)).to_csv(paths["csv"], index=False)
    found["history"].to_csv(paths["history"], index=False)
    with open(paths["md"], "w") as f:
        f.write(worst_case_markdown(found, cfg, box, cell, controller))
    t, err, d = worst_trajectory(found, base, cfg)
    trajectory_figure(t, err, d, f"worst case found ({found['metric']} = "
                      f"{_worst(found)['value']:.4g})", paths["plot"])
    return paths
