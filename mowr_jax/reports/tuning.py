"""Files of ``mowr-jax tune``: the convergence figure and the validation markdown."""

from __future__ import annotations

from .plotting import pyplot, save_figure


def convergence_figure(log, path: str, title: str) -> str:
    """Loss (with the annealed eps on a second axis: the smooth objective itself changes as
    eps shrinks) and gains against the iteration. `log`: one row per iteration with columns
    iteration, loss, eps and gain_<name>."""
    plt = pyplot()
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(9, 3.3))
    ax1.plot(log.iteration, log.loss, lw=1, label="loss")
    ax1.set_xlabel("iteration")
    ax1.set_ylabel("smooth objective (training batch)")
    eps_ax = ax1.twinx()
    eps_ax.plot(log.iteration, log.eps, ls="--", lw=1, color="gray")
    eps_ax.set_yscale("log")
    eps_ax.set_ylabel("eps of tanh(s/eps) (dashed)")
    for col in [c for c in log.columns if c.startswith("gain_")]:
        ax2.plot(log.iteration, log[col], label=col[5:])
    ax2.set_yscale("log")
    ax2.set_xlabel("iteration")
    ax2.set_ylabel("gain")
    ax2.legend(fontsize=7)
    fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    return save_figure(fig, path, dpi=110)


def validation_markdown(table, prob, tuned, improved, extra) -> str:
    """validation.md: the gains before and after with their sufficient conditions, the verdict,
    and every metric's held-out mean with 95 % intervals. `table`: one row per metric (the
    validation of mowr_jax.tuning); `prob`: the tuning problem (settings, space, initial gains,
    ``conditions(gains)``, ``describe()``)."""
    s = prob.settings
    cond0 = prob.conditions(prob.initial)
    cond1 = prob.conditions(tuned)
    lines = [f"# Tuning {s.controller} ({prob.describe()})", "",
             f"Training: {s.steps} iterations x {s.teams} teams x {s.horizon:g} s, "
             f"{extra['grad_mode']}-mode gradients, eps {s.eps0:g} -> {s.eps_end:g}, "
             f"{extra['tune_seconds']:.0f} s. Validation: {s.validate_teams} held-out teams, exact "
             "switching, the same teams for both gain sets. 95 % intervals: normal (CLT) for the means "
             "of metrics; exact Clopper-Pearson for the proportions (converged, status ok), and "
             "for their paired change the difference of the discordant shares' 97.5 % "
             "Clopper-Pearson intervals.", "",
             "| gains | " + " | ".join(prob.space.all_names) + " | sufficient conditions |",
             "|---|" + "---:|" * len(prob.space.all_names) + "---|",
             "| initial | " + " | ".join(f"{prob.initial_all()[k]:.4g}"
                                         for k in prob.space.all_names)
             + f" | {conditions_text(cond0)} |",
             "| tuned | " + " | ".join(f"{tuned[k]:.4g}" for k in prob.space.all_names)
             + f" | {conditions_text(cond1)} |", "",
             f"**{'Improvement' if improved else 'No improvement'}** on the held-out exact "
             "objective (the paired difference's 95 % interval is "
             f"{'below' if improved else 'not below'} 0).", "",
             "| metric | initial | 95 % CI | tuned | 95 % CI | tuned - initial | 95 % CI |",
             "|---|---:|---|---:|---|---:|---|"]
    for r in table.itertuples():
        lines.append(f"| {r.metric} | {r.initial:.4g} | [{r.initial_lo:.4g}, {r.initial_hi:.4g}]"
                     f" | {r.tuned:.4g} | [{r.tuned_lo:.4g}, {r.tuned_hi:.4g}] | {r.diff:.4g} | "
                     f"[{r.diff_lo:.4g}, {r.diff_hi:.4g}] |")
    return "\n".join(lines) + "\n"


def conditions_text(cond: dict) -> str:
    """'name: met; other: not met' for {condition: bool}, or 'none known'."""
    return "; ".join(f"{k}: {'met' if v else 'not met'}" for k, v in cond.items()) or "none known"
