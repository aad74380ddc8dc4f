"""``mowr-jax tune`` and ``mowr-jax worst-case``."""

from __future__ import annotations

import math
import os

from .arguments import Command, add_cell_options, cell_filter, path_arg, positive_int, seed_int, team_count


def add_tune_arguments(p) -> None:
    """The options of `tune`."""
    p.add_argument("study", help="study name or .py path (its random factors are the "
                                 "scenario distribution)")
    p.add_argument("--controller", default="super_twisting",
                   help="controller to tune (default super_twisting)")
    p.add_argument("--steps", type=positive_int, default=100,
                   help="optimiser iterations (default 100)")
    p.add_argument("--teams", type=team_count, default=256,
                   help="training teams per iteration (default 256)")
    p.add_argument("--seed", type=seed_int, default=0, help="key schedule root (default 0)")
    p.add_argument("--out", type=path_arg, default=None,
                   help="output directory (default results/tune/<study>-<controller>)")
    p.add_argument("--lr", type=float, default=0.05, help="Adam learning rate (default 0.05)")
    p.add_argument("--eps0", type=float, default=0.05,
                   help="tanh width at the first iteration (default 0.05)")
    p.add_argument("--eps-end", type=float, default=0.002,
                   help="tanh width at the last iteration (default 0.002)")
    for name, default in (("itae", 1.0), ("chatter", 0.1), ("energy", 0.01), ("nonconv", 1.0)):
        p.add_argument(f"--w-{name}", type=float, default=default,
                       help=f"objective weight of {name} (default {default})")
    p.add_argument("--validate-teams", type=team_count, default=4096,
                   help="held-out teams for the exact validation (default 4096)")
    p.add_argument("--grad-mode", choices=("auto", "forward", "reverse"), default="auto",
                   help="gradient mode; auto times both and keeps the faster (default)")
    p.add_argument("--tune-observer", action="store_true", help="also tune l1, l2")
    p.add_argument("--gain-scale", type=float, default=1.0,
                   help="initial gains = defaults x this (default 1)")
    p.add_argument("--quiet", action="store_true", help="no progress output")
    add_cell_options(p)


def add_worst_case_arguments(p) -> None:
    """The options of `worst-case`."""
    p.add_argument("study", help="study name or .py path")
    p.add_argument("--controller", default="super_twisting",
                   help="controller (default super_twisting)")
    p.add_argument("--budget", type=positive_int, default=1024,
                   help="simulated team-runs per method (default 1024)")
    p.add_argument("--starts", type=positive_int, default=64,
                   help="parallel ascent starts (default 64)")
    p.add_argument("--seed", type=seed_int, default=0, help="seed of starts and samples")
    p.add_argument("--lr", type=float, default=0.05,
                   help="Adam step size in the unit cube (default 0.05)")
    p.add_argument("--gains", type=path_arg, default=None, metavar="FILE",
                   help="tuned_gains.json to evaluate instead of the default gains")
    p.add_argument("--out", type=path_arg, default=None,
                   help="output directory (default results/worst_case/<study>-<controller>)")
    add_cell_options(p)


def run_tune(args) -> int:
    from ..studies import load_study
    from ..tuning import TuneSettings, Weights, tune

    study = load_study(args.study)
    weights = Weights(itae=args.w_itae, chatter=args.w_chatter, energy=args.w_energy,
                      nonconv=args.w_nonconv)
    settings = TuneSettings(
        controller=args.controller, steps=args.steps, teams=args.teams, seed=args.seed,
        horizon=args.horizon, lr=args.lr, eps0=args.eps0, eps_end=args.eps_end, weights=weights,
        validate_teams=args.validate_teams, grad_mode=args.grad_mode,
        tune_observer=args.tune_observer, gain_scale=args.gain_scale, where=cell_filter(args))
    out = args.out or os.path.join("results", "tune", f"{study.name}-{args.controller}")
    result = tune(study, settings, out, quiet=args.quiet)
    print(f"tuned {args.controller} ({result.grad_mode}-mode gradients): "
          + ", ".join(f"{k} {result.initial[k]:.4g} -> {v:.4g}" for k, v in result.tuned.items()))
    print(f"held-out exact objective: {'improved' if result.improved else 'NOT improved'} "
          f"(see {result.paths['md']})")
    for name, path in result.paths.items():
        print(f"  {name}: {path}")
    return 0


def run_worst_case(args) -> int:
    if not (math.isfinite(args.horizon) and args.horizon > 0):
        raise ValueError(f"--horizon must be a number > 0, got {args.horizon}")
    from ..reports.worst_case import write_report
    from ..studies import load_study
    from ..tuning.worst_case import study_problem

    study = load_study(args.study)
    gains = None
    if args.gains:
        from ..tuning import load_gains

        overrides, _ = load_gains(args.gains)
        if args.controller not in overrides:
            raise ValueError(f"--gains {args.gains!r} holds gains of "
                             f"{[k for k in overrides if k != 'observer']}, not of "
                             f"--controller {args.controller}")
        gains = overrides[args.controller]
    base, cfg, box, cell, parameters = study_problem(
        study, args.controller, where=cell_filter(args),
        horizon=args.horizon, gains=gains)
    out = args.out or os.path.join("results", "worst_case", f"{study.name}-{args.controller}")
    from ..studies.outdir import check_output_dir, remove_created
    from ..tuning.worst_case import search

    created = check_output_dir(out)
    try:
        found = search(base, cfg, box, budget=args.budget, starts=args.starts, seed=args.seed,
                       lr=args.lr, parameters=parameters)
        paths = write_report(out, found, base, cfg, box, cell, args.controller)
    except BaseException:  # a search that fails leaves no directory it created
        remove_created(created)
        raise
    g, r = found["gradient"], found["random"]
    print(f"worst {found['metric']} of {args.controller}: gradient ascent {g['value']:.4g} "
          f"({g['runs']} team-runs, {g['seconds']:.1f} s), random sampling {r['value']:.4g} "
          f"({r['runs']} team-runs, {r['seconds']:.1f} s)")
    for name, path in paths.items():
        print(f"  {name}: {path}")
    return 0


COMMANDS = (
    Command("tune", help="tune a controller's gains by gradient descent over a study's "
                         "scenario distribution",
            description="Gradient descent (optax Adam) on the gains of one controller through "
                        "the whole sampled-data simulation, switching smoothed to tanh(s/eps) "
                        "with eps annealed; then validation with the exact switching on "
                        "held-out teams. Writes log.parquet, convergence.png, "
                        "validation.md/.csv and tuned_gains.json.",
            add_arguments=add_tune_arguments, run=run_tune),
    Command("worst-case", help="search the disturbance and model error that maximise the final "
                               "consensus error",
            description="Projected gradient ascent from many random starts in parallel over "
                        "the disturbance amplitude (within the scenario's bound), frequency, "
                        "phase and the study's model-error box, against random sampling with "
                        "the same number of team-runs. Writes worst_case.md/.csv and a "
                        "trajectory plot of the worst case.",
            add_arguments=add_worst_case_arguments, run=run_worst_case),
)
