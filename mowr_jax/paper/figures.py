"""Figures of the reproduction (matplotlib, Agg backend, PNG).

Equivalents of the paper's Figs 6-8 / 16-18 (every state of every agent, one figure per
scenario, leader drawn distinctly), Figs 9-10 (control inputs of HOSM and PID under noise, and
under noise plus disturbance), Figs 11-13 (HOSM against PID), and one chattering figure per
example (each controller's control signal in a steady-state window, in the controller's colour).
The matplotlib setup is the shared one of ``mowr_jax.reports.plotting``.
"""

from __future__ import annotations

import os

import numpy as np

from ..controllers import CONTROLLERS
from ..reports.plotting import controller_colours, pyplot, save_figure

STATE_LABELS = {
    "1": ["$v$ [m/s]", "$v_n$ [m/s]", r"$\omega$ [rad/s]"],
    "2": ["$x$ [m]", "$y$ [m]", r"$\theta$ [rad]"],
}
INPUT_LABELS = {"1": "motor voltage $u_{%d}$ [V]", "2": r"wheel speed $u_{%d}$ [rad/s]"}
EXAMPLE_NAMES = {"1": "3-wheel omni robots", "2": "4-wheel Mecanum robots"}


def _tag(spec) -> str:
    return f"ex{spec.example}" + ("" if spec.example == 2 else f"-{spec.model}")


def _title(spec, what: str) -> str:
    model = "" if spec.example == 2 else f", model {spec.model}"
    return (f"Example {spec.example} ({EXAMPLE_NAMES[str(spec.example)]}{model}): {what}, "
            f"scenario {spec.scenario.replace('_', ' + ')}")


def _save(fig, out_dir, name) -> str:
    return save_figure(fig, os.path.join(out_dir, name), dpi=110)


def states_figure(out_dir, spec, trace, name, compare=None) -> str:
    """Every state of every agent over time; `compare` (spec, trace) overlays a second run
    dashed (HOSM vs PID)."""
    plt = pyplot()
    t = trace["t"]
    x, x0 = trace["x"][:, :, 0, :], trace["x0"][:, 0, :]
    n = x.shape[1]
    fig, axes = plt.subplots(3, 1, figsize=(8, 8), sharex=True)
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for c, ax in enumerate(axes):
        ax.plot(t, x0[:, c], color="black", lw=2.5, ls="--", label="leader")
        for i in range(n):
            ax.plot(t, x[:, i, c], color=colors[i % len(colors)], lw=1.2,
                    label=f"follower {i + 1} ({spec.controller})")
            if compare is not None:
                ax.plot(t, compare[1]["x"][:, i, 0, c], color=colors[i % len(colors)], lw=1.0,
                        ls=":", label=f"follower {i + 1} ({compare[0].controller})")
        ax.set_ylabel(STATE_LABELS[str(spec.example)][c])
        ax.grid(alpha=0.3)
    axes[-1].set_xlabel("time [s]")
    axes[0].legend(loc="upper right", fontsize=7, ncol=2)
    what = f"states under {spec.controller}" + (f" vs {compare[0].controller}" if compare else "")
    fig.suptitle(_title(spec, what), fontsize=10)
    fig.tight_layout()
    return _save(fig, out_dir, name)


def controls_figure(out_dir, specs_traces, name) -> str:
    """Control inputs of several runs side by side (columns), every follower and input."""
    plt = pyplot()
    fig, axes = plt.subplots(1, len(specs_traces), figsize=(5 * len(specs_traces), 4),
                             squeeze=False)
    for ax, (spec, trace) in zip(axes[0], specs_traces):
        u = trace["u"]
        for i in range(u.shape[1]):
            for m in range(u.shape[2]):
                ax.plot(trace["t"], u[:, i, m], lw=0.6, label=f"F{i + 1} u{m + 1}")
        ax.set_title(f"{spec.controller}", fontsize=9)
        ax.set_xlabel("time [s]")
        ax.set_ylabel(INPUT_LABELS[str(spec.example)].replace("_{%d}", ""))
        ax.grid(alpha=0.3)
    axes[0][0].legend(fontsize=6, ncol=3)
    spec = specs_traces[0][0]
    fig.suptitle(_title(spec, "control inputs"), fontsize=10)
    fig.tight_layout()
    return _save(fig, out_dir, name)


def chattering_figure(out_dir, specs_traces, Ts, name, window=0.1) -> str:
    """Each controller's first input of follower 1 over the last `window` seconds."""
    plt = pyplot()
    fig, axes = plt.subplots(len(specs_traces), 1, figsize=(8, 1.8 * len(specs_traces)),
                             sharex=True)
    colours = controller_colours(spec.controller for spec, _ in specs_traces)
    for ax, (spec, trace) in zip(np.atleast_1d(axes), specs_traces):
        t, u = trace["t"], trace["u"][:, 0, 0]
        keep = t >= t[-1] - window
        ax.step(t[keep], u[keep], where="post", lw=0.9, color=colours[spec.controller])
        ax.set_ylabel(f"{spec.controller}\n" + INPUT_LABELS[str(spec.example)] % 1, fontsize=7)
        ax.grid(alpha=0.3)
    np.atleast_1d(axes)[-1].set_xlabel(f"time [s] (last {window:g} s, T_s = {Ts * 1e3:g} ms)")
    spec = specs_traces[0][0]
    fig.suptitle(_title(spec, "chattering: control signal in steady state"), fontsize=10)
    fig.tight_layout()
    return _save(fig, out_dir, name)


def reproduction_figures(out_dir, runs, traces, Ts) -> dict:
    """All figures of the reproduction; returns {file name: path}."""
    index = {(s.example, s.model, s.scenario, s.controller, s.observer): i
             for i, s in enumerate(runs)}
    written = {}
    models = sorted({(s.example, s.model) for s in runs})
    scenarios = [sc for sc in ("clean", "noise", "noise_disturbance")
                 if any(s.scenario == sc for s in runs)]

    def get(example, model, scenario, controller, observer="sto"):
        i = index.get((example, model, scenario, controller, observer))
        return None if i is None else (runs[i], traces[i])

    for example, model in models:
        for scenario in scenarios:
            hosm = get(example, model, scenario, "paper_hosm")
            if hosm is None:
                continue
            tag = _tag(hosm[0])
            name = f"{tag}_states_{scenario}_paper_hosm.png"
            written[name] = states_figure(out_dir, *hosm, name)
            pid = get(example, model, scenario, "pid")
            if pid is not None:
                name = f"{tag}_hosm_vs_pid_{scenario}.png"
                written[name] = states_figure(out_dir, *hosm, name, compare=pid)
                if scenario != "clean":
                    name = f"{tag}_controls_{scenario}_hosm_pid.png"
                    written[name] = controls_figure(out_dir, [hosm, pid], name)
        pairs = [get(example, model, "noise_disturbance", c) for c in CONTROLLERS]
        pairs = [p for p in pairs if p is not None]
        if pairs:
            name = f"{_tag(pairs[0][0])}_chattering.png"
            written[name] = chattering_figure(out_dir, pairs, Ts, name)
    return written
