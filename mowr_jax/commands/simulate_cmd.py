"""``mowr-jax simulate``: a batch of teams of one example, metrics summarised."""

from __future__ import annotations

import json
import time

import numpy as np

from . import requested_devices


def team_seeds(seed: int, n: int):
    """Per-team seed words from fold_in(PRNGKey(seed), run index) (reproducible per run)."""
    import jax

    from ..random_streams import seeds_from_key

    root = jax.random.PRNGKey(seed)
    return jax.vmap(lambda i: seeds_from_key(jax.random.fold_in(root, i)))(np.arange(n))


def example_batch(example: int, scenario: str, controller: str, n: int, seed: int):
    """n teams of an example; they differ in their random-stream seeds."""
    import equinox as eqx

    from ..engine import broadcast_team
    from ..paper.examples import build_team, example_spec

    spec = example_spec(example, scenario, controller)
    teams = broadcast_team(build_team(spec), n)
    return spec, eqx.tree_at(lambda t: t.seeds, teams, team_seeds(seed, n))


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
                         dtype="float64" if args.float64 else "float32")
    t0 = time.perf_counter()
    result = simulate(teams, cfg, devices=requested_devices(args.devices))
    wall = time.perf_counter() - t0
    summary = summarise(result.metrics, result.status)
    summary.update(example=args.example, scenario=args.scenario, controller=args.controller,
                   steps=args.steps, Ts=cfg.Ts, wall_s=wall)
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
