"""``mowr-jax simulate``: a batch of teams of one example, metrics summarised."""

from __future__ import annotations

import json
import time

import numpy as np

from . import requested_devices
from .arguments import (
    Command,
    RegistryChoice,
    add_device_options,
    controller_names,
    positive_int,
    seed_int,
    team_count,
)


def add_arguments(p) -> None:
    """The options of `simulate` (its --controller choices: the controller registry)."""
    p.add_argument("--example", type=int, choices=(1, 2), default=2,
                   help="1: three-wheel robots (Table 1), 2: Mecanum robots (default 2)")
    p.add_argument("--scenario", choices=("clean", "noise", "noise_disturbance"),
                   default="noise_disturbance",
                   help="the paper's scenarios (default noise_disturbance)")
    p.add_argument("--controller", default="paper_hosm", action=RegistryChoice,
                   names=controller_names,
                   help="reaching law (default paper_hosm, the paper's eq 23)")
    p.add_argument("--teams", type=team_count, default=64, help="teams (default 64)")
    p.add_argument("--steps", type=positive_int, default=10_000,
                   help="samples of 1 ms (default 10000 = 10 s)")
    p.add_argument("--seed", type=seed_int, default=0,
                   help="root seed in [0, 2^64 - 1]; team i uses fold_in(root_key(seed), i) "
                        "(default 0)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--kernel", choices=("auto", "native", "xla"), default="auto",
                   help="CPU time loop (SimConfig.kernel): auto (default: the native kernel "
                        "when a C++ compiler is found), native, or xla (XLA's loop)")
    add_device_options(p)


def team_seeds(seed: int, n: int):
    """Per-team seed words from fold_in(root_key(seed), run index) (reproducible per run;
    ``random_streams.root_key``: PRNGKey(seed) below 2^32, its own key for every seed up to
    2^64 - 1)."""
    import jax

    from ..random_streams import root_key, seeds_from_key

    root = root_key(seed)
    return jax.vmap(lambda i: seeds_from_key(jax.random.fold_in(root, i)))(np.arange(n))


def example_batch(example: int, scenario: str, controller: str, n: int, seed: int):
    """n teams of an example; they differ in their random-stream seeds."""
    import equinox as eqx

    from ..engine import broadcast_team
    from ..paper.examples import build_team, example_spec

    spec = example_spec(example, scenario, controller)
    team = build_team(spec)
    check_memory(team, n)
    teams = broadcast_team(team, n)
    return spec, eqx.tree_at(lambda t: t.seeds, teams, team_seeds(seed, n))


def check_memory(team, n: int, flag: str = "--teams") -> None:
    """Refuse a batch whose teams alone (n copies of `team`'s arrays, a lower bound on what the
    run holds) would take more than half of this machine's memory: it would end in an
    out-of-memory kill, not an error."""
    import os

    import jax

    per_team = sum(getattr(x, "nbytes", 0) for x in jax.tree_util.tree_leaves(team))
    try:
        memory = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    except (ValueError, OSError, AttributeError):
        return
    if per_team * n > memory / 2:
        raise ValueError(f"{flag} {n}: the teams alone take {per_team * n / 1e9:.3g} GB, more "
                         f"than half of this machine's {memory / 1e9:.3g} GB of memory; give at "
                         f"most {int(memory / 2 // max(per_team, 1))} teams")


def summarise(metrics: dict, status) -> dict:
    out = {"teams": int(len(status)), "status_ok": int(np.sum(status == 0))}
    for name, values in metrics.items():
        v = np.asarray(values, dtype=float)
        finite = v[np.isfinite(v)]
        out[name] = {
            "median": float(np.median(finite)) if finite.size else float("nan"),
            "min": float(finite.min()) if finite.size else float("nan"),
            "max": float(finite.max()) if finite.size else float("nan"),
            "n_finite": int(finite.size),
        }
    return out


def run_simulate(args) -> int:
    if args.float64:
        import jax

        jax.config.update("jax_enable_x64", True)
    from ..engine import simulate
    from ..paper.examples import default_config

    spec, teams = example_batch(args.example, args.scenario, args.controller, args.teams,
                                args.seed)
    cfg = default_config(args.example, n_steps=args.steps,
                         dtype="float64" if args.float64 else "float32", kernel=args.kernel)
    t0 = time.perf_counter()
    result = simulate(teams, cfg, devices=requested_devices(args.devices))
    wall = time.perf_counter() - t0
    summary = summarise(result.metrics, result.status)
    summary.update(example=args.example, scenario=args.scenario, controller=args.controller,
                   steps=args.steps, Ts=cfg.Ts, wall_s=wall, kernel=args.kernel)
    if args.json:  # strict JSON: NaN (never reached) as null
        print(json.dumps(_nan_to_none(summary), allow_nan=False))
        return 0
    print(f"Example {args.example}, scenario {args.scenario}, controller {args.controller}: "
          f"{args.teams} teams x {args.steps} samples of {cfg.Ts * 1e3:g} ms "
          f"({wall:.1f} s incl. compile); status ok: {summary['status_ok']}/{args.teams}")
    print(f"{'metric':<22}{'median':>14}{'min':>14}{'max':>14}")
    for name in result.metrics:
        m = summary[name]
        print(f"{name:<22}{m['median']:>14.5g}{m['min']:>14.5g}{m['max']:>14.5g}"
              + ("" if m["n_finite"] == args.teams else f"   ({m['n_finite']} finite)"))
    return 0


def _nan_to_none(obj):
    if isinstance(obj, dict):
        return {k: _nan_to_none(v) for k, v in obj.items()}
    if isinstance(obj, float) and obj != obj:
        return None
    return obj


COMMANDS = (Command(
    "simulate", help="simulate a batch of teams of one of the paper's examples and print its "
                     "metrics",
    description="Simulate N teams of Example 1 or 2 (each team its own noise realisation) and "
                "print median and range of every metric.",
    add_arguments=add_arguments, run=run_simulate),)
