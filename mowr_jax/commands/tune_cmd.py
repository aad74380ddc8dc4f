"""``mowr-jax tune`` and ``mowr-jax worst-case``."""

from __future__ import annotations

import math
import os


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
        tune_observer=args.tune_observer, gain_scale=args.gain_scale, example=args.example,
        scenario=args.scenario)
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
    from ..studies import load_study
    from ..tuning.worst_case import study_problem
    from ..tuning.worst_case_report import write_report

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
    base, cfg, box, cell = study_problem(study, args.controller, example=args.example,
                                         scenario=args.scenario, horizon=args.horizon,
                                         gains=gains)
    out = args.out or os.path.join("results", "worst_case", f"{study.name}-{args.controller}")
    from ..studies.runner import check_output_dir
    from ..tuning.worst_case import search

    check_output_dir(out)
    found = search(base, cfg, box, budget=args.budget, starts=args.starts, seed=args.seed,
                   lr=args.lr)
    paths = write_report(out, found, base, cfg, box, cell, args.controller)
    g, r = found["gradient"], found["random"]
    print(f"worst {found['metric']} of {args.controller}: gradient ascent {g['value']:.4g} "
          f"({g['runs']} team-runs, {g['seconds']:.1f} s), random sampling {r['value']:.4g} "
          f"({r['runs']} team-runs, {r['seconds']:.1f} s)")
    for name, path in paths.items():
        print(f"  {name}: {path}")
    return 0
