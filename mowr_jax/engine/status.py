"""Per-team status codes: failures are data, never exceptions inside a batch."""

from enum import IntEnum

import jax
import jax.numpy as jnp


class Status(IntEnum):
    OK = 0
    NONFINITE = 1      # a state, estimate or control became NaN or inf
    DIVERGED = 2       # |x| or the consensus error grew beyond its bound (SimConfig)
    INVALID_GRAPH = 3  # some follower is not reachable from the leader (random graphs)
    INVALID_PARAMETERS = 4  # a drawn number outside its admissible range (e.g. a radius <= 0)


STATUS_NAMES = {s.value: s.name.lower() for s in Status}

ADMISSIBLE = {
    "positive": lambda v: jnp.isfinite(v) & (v > 0),
    "nonnegative": lambda v: jnp.isfinite(v) & (v >= 0),
    "real": jnp.isfinite,
}
"""Traced form of ``models.base.PARAMETER_RANGES``: the same ranges, as elementwise booleans,
for numbers that are only known inside the batch (a user's random factor draws them)."""


def _all_per_team(ok, n: int):
    return jnp.reshape(ok, (n, -1)).all(axis=1) if jnp.size(ok) else jnp.ones((n,), bool)


def _model_checks(where: str, model) -> dict:
    """{field: (elementwise ok, value, what is valid)} for every declared parameter (and
    geometry) of a batch of models."""
    ranges = {**type(model).parameters, **getattr(type(model), "geometry", {})}
    valid = {"positive": "finite and > 0", "nonnegative": "finite and >= 0", "real": "finite"}
    out = {}
    for field, kind in ranges.items():
        value = jnp.asarray(getattr(model, field))
        out[f"{where}.{field}"] = (ADMISSIBLE[kind](value), value, valid[kind])
    return out


def draw_checks(teams) -> dict:
    """{Team field: (elementwise ok, value, what is valid)} of a batch: the plant's and the
    nominal model's declared physical parameters are in their ranges (``parameters`` of the
    model class), the measurement-noise standard deviations are finite and >= 0, the
    link-dropout probability is in [0, 1], the initial states and the graph's edge and pinning
    weights are finite, the plant's input
    limits > 0 (inf allowed), and, where the team has them, formation offsets finite, link
    delays in [0, max_delay], sensor biases finite, resolutions >= 0, sensor dropout in [0, 1],
    fault effectiveness in [0, 1], stuck flags 0 or 1 and fault times not NaN."""
    def check(value, ok, valid):
        return ok(value), value, valid

    checks = {**_model_checks("plant", teams.plant), **_model_checks("nominal", teams.nominal)}
    checks["noise_sigma"] = check(teams.noise_sigma, ADMISSIBLE["nonnegative"], "finite and >= 0")
    checks["topology.dropout"] = check(teams.topology.dropout,
                                       lambda p: jnp.isfinite(p) & (p >= 0) & (p <= 1),
                                       "in [0, 1]")
    checks["x0"] = check(teams.x0, jnp.isfinite, "finite")
    # a user's factor can draw a non-finite weight (a hand-built Topology refuses one); NaN
    # would otherwise read as a missing edge and inf as a run that became non-finite
    checks["topology.adjacency"] = check(teams.topology.adjacency, jnp.isfinite, "finite")
    checks["topology.pinning"] = check(teams.topology.pinning, jnp.isfinite, "finite")
    checks["plant.u_max"] = check(teams.plant.u_max, lambda u: ~jnp.isnan(u) & (u > 0),
                                  "> 0 (inf: no limit)")
    if teams.offset is not None:
        checks["offset"] = check(teams.offset, jnp.isfinite, "finite")
    if teams.delay is not None:
        top = teams.delay.max_delay
        checks["delay.samples"] = check(teams.delay.samples, lambda d: (d >= 0) & (d <= top),
                                        f"integers in [0, max_delay = {top}]")
    if teams.sensor is not None:
        s = teams.sensor
        checks["sensor.bias"] = check(s.bias, jnp.isfinite, "finite")
        checks["sensor.resolution"] = check(s.resolution, ADMISSIBLE["nonnegative"],
                                            "finite and >= 0")
        checks["sensor.dropout"] = check(s.dropout, lambda p: jnp.isfinite(p) & (p >= 0)
                                         & (p <= 1), "in [0, 1]")
    if teams.actuator is not None:
        f = teams.actuator
        checks["actuator.time"] = check(f.time, lambda t: ~jnp.isnan(t),
                                        "a time in s or inf (never)")
        checks["actuator.effectiveness"] = check(
            f.effectiveness, lambda e: jnp.isfinite(e) & (e >= 0) & (e <= 1), "in [0, 1]")
        checks["actuator.stuck"] = check(f.stuck, lambda v: (v == 0) | (v == 1), "0 or 1")
    return checks


def admissible_draws(teams) -> jax.Array:
    """(B,) bool per team of a batch: every check of :func:`draw_checks` holds.

    Built-in factors cannot draw outside these ranges (refused when the study is defined); a
    user's factor can, and the run then has status ``invalid_parameters`` instead of results
    that look like a robot's (docs/semantics.md, "Status")."""
    n = teams.seeds.shape[0]
    ok = jnp.ones((n,), bool)
    for good, _, _ in draw_checks(teams).values():
        ok &= _all_per_team(good, n)
    return ok


@jax.jit
def _goods(teams) -> dict:
    """{field: elementwise ok} of :func:`draw_checks`, as one compiled call (evaluated op by op,
    the checks cost a dozen small compiles per batch shape)."""
    return {field: good for field, (good, _, _) in draw_checks(teams).items()}


def refuse_invalid_draws(teams) -> None:
    """Raise ValueError naming the first field (and its teams) that fails :func:`draw_checks`
    in a concrete batch: ``simulate(..., invalid="raise")``, the default for a batch built by
    hand, where such a number is a mistake rather than a draw."""
    import numpy as np

    n = teams.seeds.shape[0]
    if all(bool(np.all(good)) for good in _goods(teams).values()):
        return
    for field, (good, value, valid) in draw_checks(teams).items():
        good = np.broadcast_to(np.asarray(good), np.shape(value))
        if not good.all():
            teams_bad = np.flatnonzero(~good.reshape(n, -1).all(axis=1)).tolist()
            values = np.unique(np.asarray(value)[~good]).tolist()[:4]
            raise ValueError(f"Team.{field} must be {valid}, got {values} in teams "
                             f"{teams_bad[:8]}{' ...' if len(teams_bad) > 8 else ''} (a study "
                             f"marks such runs invalid_parameters instead: "
                             f"simulate(..., invalid='status'))")
