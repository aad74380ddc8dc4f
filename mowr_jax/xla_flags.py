"""The XLA flags the command line sets before JAX starts (library modules never set flags).

Two settings, both measured with ``mowr-jax bench`` on the 2-core CI machine (jax 0.10.2):

- ``--xla_force_host_platform_device_count=D``: D CPU devices, one per core, over which the
  runner and the benchmark split the teams (XLA CPU gives one device per process otherwise).
- ``xla_cpu_use_multi_output_fusion=true`` (an XLA CPU backend option): the per-step program
  is one long chain of small elementwise operations with many outputs (the scan carry). By
  default XLA fuses it into ~130 single-output loops, duplicates every shared subexpression
  into each loop that needs it (3 710 fused instructions per step for ~1 930 distinct ones) and
  splits large loops over the cores' threads. With multi-output fusion nothing is duplicated
  and nothing is split. Measured gains: compile time (bench 2.9-3.2 s instead of 4.8-5.5 s, the
  test suite 6 min instead of 11) and, with one device per core, chunks larger than the default
  1024 teams (2048: 1.7e7-1.8e7 instead of 1.4e7 team-steps/s); at 1024 the two are equal.

Floating-point results depend on the fusion (contractions into FMA differ in the last bit, and a
sliding-mode closed loop amplifies such differences along a trajectory), so every command uses
the same flags whatever the device count, and the test suite sets them too (tests/conftest.py):
results are bit-identical across chunk sizes, device counts and process counts under these
flags. A library user who wants the command line's numbers bit for bit sets the same XLA_FLAGS
(``mowr_jax.xla_flags.flags_for(devices)``) before importing jax.
"""

from __future__ import annotations

import os

CPU_BACKEND_OPTIONS = {"xla_cpu_use_multi_output_fusion": "true"}
_EXTRA = "--xla_backend_extra_options="
_DEVICES = "--xla_force_host_platform_device_count="


def cores() -> int:
    """Cores this process may run on (its CPU affinity), at least 1."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not Linux
        return max(1, os.cpu_count() or 1)


def flags_for(devices: int, existing: str = "") -> str:
    """``existing`` XLA_FLAGS plus the host device count (if > 1) and the backend options above.

    What the user already set wins: an existing device count is kept, and backend options are
    merged into an existing ``--xla_backend_extra_options`` without overriding its keys."""
    tokens = existing.split()
    if devices > 1 and not any(t.startswith(_DEVICES) for t in tokens):
        tokens.append(f"{_DEVICES}{devices}")
    extra = [t for t in tokens if t.startswith(_EXTRA)]
    if extra:
        value = extra[-1][len(_EXTRA):]
        keys = {item.split("=", 1)[0] for item in value.split(",") if item}
        added = [f"{k}={v}" for k, v in CPU_BACKEND_OPTIONS.items() if k not in keys]
        merged = ",".join(([value] if value else []) + added)
        tokens[tokens.index(extra[-1])] = f"{_EXTRA}{merged}"
    else:
        tokens.append(_EXTRA + ",".join(f"{k}={v}" for k, v in CPU_BACKEND_OPTIONS.items()))
    return " ".join(tokens)


REVERSE_MODE_OPTIONS = {"xla_cpu_use_fusion_emitters": False}
"""Compile options of the reverse-mode gradient programs (tune's reverse gradient, worst-case's
vjp) of a team in the swarm layout, on a CPU: XLA's CPU fusion emitters abort the process (a
check failure in its ``symbolic_map.cc``, jax 0.10.2) on the scatter-adds that transpose the
swarm layout's neighbour gathers, under the multi-output fusion above; its older loop emitter
compiles them. Measured: ``mowr-jax tune swarm_scale --cell n_followers=10`` (reverse or auto
mode) aborted. Not for the other layouts, which compile and whose reverse gradient the older
emitter makes about 5x slower (tune of Example 2's 3 followers: 0.63 s against 0.12 s per
gradient); every simulation keeps the flags above."""


def reverse_mode_options(swarm: bool) -> dict:
    """``jax.jit``'s ``compiler_options`` for a reverse-mode program: :data:`REVERSE_MODE_OPTIONS`
    for a team in the swarm layout (``swarm``) on the CPU backend, none otherwise."""
    import jax

    return dict(REVERSE_MODE_OPTIONS) if swarm and jax.default_backend() == "cpu" else {}
