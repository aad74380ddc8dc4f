"""Static simulation settings: everything that changes array shapes, step counts or code paths.

A ``SimConfig`` is hashable and is a static argument of the jitted simulation: two calls with the
same config and teams of the same shapes compile once. Everything numeric that may vary between
teams (gains, parameters, graph weights, noise, initial conditions) lives in
:class:`mowr_jax.engine.team.Team` instead.
"""

from __future__ import annotations

import dataclasses
import math

from .._checks import check_choice, check_int_at_least
from .solvers import SOLVERS

FEEDS = ("true", "measurement", "observer")
DTYPES = ("float32", "float64")
PATHS = ("auto", "elements", "swarm", "vmap")
KERNELS = ("auto", "native", "xla")

SWARM_FROM_FOLLOWERS = 10
"""``path='auto'`` runs teams of this many followers or more in the swarm layout when the time
loop is XLA's. Measured (docs/performance.md, 1024 teams, Example 2's robots): on XLA's loop
the elements layout is faster per sample below about 20 followers, but its compile time grows
with N (6.5 s at 5 followers, 18 s at 12, 25 s at 20) while the swarm layout's stays at
2.5-4 s; from 10 followers the swarm layout finishes a single-chunk study first."""

SWARM_FROM_FOLLOWERS_NATIVE = 5
"""The same on the native CPU kernels (engine/native.py, native_swarm.py): measured (one
device, 1024 teams x 2000 samples, caches off, docs/performance.md) the swarm kernel is 0.93x
the elements kernel per agent-step at 3 followers, 0.95x at 4, 1.10x at 5 (compile 4.3 s
against 5.4 s) and 1.63x at 8 (4.7 s against 8.8 s)."""


def resolve_path(path: str, n_followers: int, protocol=None, kernel: str = "xla") -> str:
    """The layout a config's ``path`` runs for a team of ``n_followers`` with control protocol
    ``protocol`` (an instance or class) and time loop ``kernel`` (SimConfig.kernel): 'auto' ->
    'swarm' from SWARM_FROM_FOLLOWERS followers (SWARM_FROM_FOLLOWERS_NATIVE when the native
    kernel can run: ``kernel`` is not 'xla' on a CPU with a compiler) if the protocol is
    ``link_aware`` (it reads neighbours only through the Inbox, which the swarm layout
    implements by gathers), else 'elements'; any other path as given, except that 'swarm'
    refuses a protocol that is not link_aware (ValueError naming it)."""
    local = protocol is None or getattr(protocol, "link_aware", False)
    if path == "swarm" and not local:
        name = getattr(protocol, "name", type(protocol).__name__)
        raise ValueError(f"SimConfig.path='swarm' needs a link_aware control protocol (one that "
                         f"reads its neighbours only through Inbox.neighbourhood_error and "
                         f"Inbox.rate_feedforward); {name!r} is not: use path='elements' or "
                         f"'auto', or declare link_aware = True (mowr_jax.controllers.protocol)")
    if path != "auto":
        return path
    threshold = SWARM_FROM_FOLLOWERS
    if kernel != "xla":
        from . import native

        threshold = SWARM_FROM_FOLLOWERS_NATIVE if native.available() is None else threshold
    return "swarm" if n_followers >= threshold and local else "elements"


@dataclasses.dataclass(frozen=True)
class SimConfig:
    """Sampled-data simulation settings.

    Ts: sampling period [s] of the controller and observer (zero-order hold).
    n_steps: number of samples K; the horizon is K * Ts.
    substeps: fixed solver steps per sampling period for the plant.
    solver: one of ``SOLVERS`` (euler, heun, midpoint, ralston, rk4, tsit5).
    feed: what the controller sees: 'true' state, raw 'measurement', or the 'observer' estimate.
    eps_consensus: tolerance band on max_i |x_i - x0| for consensus_time (state units).
    eps_reach: tolerance band on max_i |z_i| for reaching_time.
    f_cut: cutoff [Hz] of the high-pass filter of chatter_hf_fraction.
    divergence_bound: |x| above this marks a team DIVERGED (an absolute bound).
    divergence_factor: the consensus error max |x_i - x_0| above this many times the run's
        scale, max(initial error, eps_consensus, leader sinusoid amplitude), marks a team
        DIVERGED (docs/semantics.md, "Status").
    dtype: 'float32' (default, fast) or 'float64' (validation; needs jax_enable_x64).
    record_every: record a decimated trajectory every this many samples (0: none).
    record_teams: indices (within the batch) of the teams whose trajectories are recorded.
    chunk_size: teams per compiled call (keeps each core's working set in cache).
    checkpoint_every: 0, or a divisor of n_steps: the time loop runs in blocks of this many
        samples, each under ``jax.checkpoint``, so reverse-mode gradients store one carry per
        block plus one block's carries (O(sqrt K) memory for a block of ~sqrt K) and recompute
        the rest. Same values as without; only for ``jax.grad`` (gain tuning).
    path: 'auto' (default: 'elements' for teams of fewer than SWARM_FROM_FOLLOWERS followers,
        SWARM_FROM_FOLLOWERS_NATIVE on the native kernel, 'swarm' from there), 'elements' (the
        fast engine, one array per scalar, engine/scalarize.py), 'swarm' (the follower axis as
        an array axis and the graph as in-edge lists, engine/swarm.py: a program whose size
        does not grow with the team) or
        'vmap' (the plain vmapped per-team loop: same semantics, slower; a cross-check).
    kernel: the time loop of the elements and swarm layouts: 'auto' (default: the native CPU
        kernel when it can run, engine/native.py and engine/native_swarm.py, else XLA's loop),
        'native' (insist) or 'xla'. Gradients are always the XLA loop's. The vmap path and
        accelerators run XLA's loop.
    """

    Ts: float = 1e-3
    n_steps: int = 10_000
    substeps: int = 1
    solver: str = "euler"
    feed: str = "observer"
    eps_consensus: float = 0.05
    eps_reach: float = 0.05
    f_cut: float = 50.0
    divergence_bound: float = 1e6
    divergence_factor: float = 10.0
    dtype: str = "float32"
    record_every: int = 0
    record_teams: tuple[int, ...] = ()
    chunk_size: int = 2048
    checkpoint_every: int = 0
    path: str = "auto"
    kernel: str = "auto"

    def __post_init__(self):
        if not (isinstance(self.Ts, (int, float)) and math.isfinite(self.Ts) and self.Ts > 0):
            raise ValueError(f"SimConfig.Ts must be a finite number > 0 [s], got {self.Ts!r}")
        check_int_at_least("SimConfig.n_steps", self.n_steps, 1)
        check_int_at_least("SimConfig.substeps", self.substeps, 1)
        check_choice("SimConfig.solver", self.solver, SOLVERS)
        check_choice("SimConfig.feed", self.feed, FEEDS)
        check_choice("SimConfig.dtype", self.dtype, DTYPES)
        check_choice("SimConfig.path", self.path, PATHS)
        check_choice("SimConfig.kernel", self.kernel, KERNELS)
        for name in ("eps_consensus", "eps_reach", "f_cut", "divergence_bound",
                     "divergence_factor"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and value > 0 and math.isfinite(value)):
                raise ValueError(f"SimConfig.{name} must be a finite number > 0, got {value!r}")
        check_int_at_least("SimConfig.record_every", self.record_every, 0)
        check_int_at_least("SimConfig.chunk_size", self.chunk_size, 1)
        if self.record_every and self.n_steps % self.record_every:
            raise ValueError(f"SimConfig.record_every ({self.record_every}) must divide n_steps "
                             f"({self.n_steps})")
        check_int_at_least("SimConfig.checkpoint_every", self.checkpoint_every, 0)
        if self.checkpoint_every and self.n_steps % self.checkpoint_every:
            raise ValueError(f"SimConfig.checkpoint_every ({self.checkpoint_every}) must divide "
                             f"n_steps ({self.n_steps})")
        if self.checkpoint_every and self.record_every:
            raise ValueError("SimConfig: checkpoint_every and record_every cannot both be set "
                             "(checkpointing is for gradients, recording for plots)")
        if not isinstance(self.record_teams, tuple):
            raise ValueError(f"SimConfig.record_teams must be a tuple of ints, got "
                             f"{self.record_teams!r}")

    @property
    def horizon(self) -> float:
        return self.n_steps * self.Ts

    def replace(self, **changes) -> SimConfig:
        return dataclasses.replace(self, **changes)
