"""The batched, jit-compiled sampled-data simulation.

``simulate(teams, config)`` runs every team of a batch for ``config.n_steps`` samples and returns
per-team metrics and status. The time loop is a fixed-length ``lax.scan`` (differentiable end to
end; no data-dependent trip counts); metrics are accumulated in the scan carry, so memory is
O(teams) whatever the number of steps. Teams are processed in chunks of ``config.chunk_size``
(one compiled function, reused: the last chunk is padded), and optionally a decimated trajectory
of a few chosen teams is recorded.
"""

from __future__ import annotations

import dataclasses
import functools
import warnings

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array

from ..graph import leader_reaches_all
from ..metrics import METRIC_NAMES, finalize_metrics
from . import native
from .config import PATHS, SimConfig, resolve_path
from .scalarize import (
    UnsupportedPrimitive,
    buffer_rows,
    element_dtype,
    element_rebuild,
    element_tree_to_flat,
    pack_leaves,
    rows_to_buffers,
    scalarize,
    to_row,
)
from .solvers import integrate_held_unrolled
from .status import Status, admissible_draws, refuse_invalid_draws
from .step import init_carry, prepare, sample_step
from .swarm import AmbiguousAgentAxis, run_swarm
from .swarm_graph import graph_layout, overflow_edges
from .team import Team, batch_size, take_teams
from .validate import validate_team


class SimResult(eqx.Module):
    """metrics: name -> (B,) arrays; status: (B,) int (see Status); trace: dict of recorded
    arrays with leading axes (teams recorded, samples recorded) or None."""

    metrics: dict
    status: Array
    trace: dict | None
    time_loop: str = eqx.field(static=True, default="")
    """The layout and time loop the batch ran on (:func:`time_loop_taken`)."""

    def to_frame(self, **columns):
        """A pandas table, one row per team, in the layout of a study's result table: the given
        label ``columns`` (a constant or one value per team, e.g. ``controller="smc1"``), a
        ``run_index``, ``status`` by name (ok, nonfinite, diverged, invalid_graph,
        invalid_parameters) and every
        metric; ready for ``mowr_jax.studies.summary.summarize``."""
        import pandas as pd

        from .status import STATUS_NAMES

        n = int(np.shape(self.status)[0])
        cols = {k: (v if np.ndim(v) else [v] * n) for k, v in columns.items()}
        cols["run_index"] = np.arange(n)
        cols["status"] = pd.Categorical([STATUS_NAMES[int(s)] for s in np.asarray(self.status)])
        if self.time_loop:
            cols["time_loop"] = pd.Categorical([self.time_loop] * n)
        for name in METRIC_NAMES:
            v = np.asarray(self.metrics[name])
            cols[name] = v.astype(bool) if name == "converged" else v.astype(np.float64)
        frame = pd.DataFrame(cols)
        for k in columns:
            if frame[k].dtype == object:
                frame[k] = frame[k].astype("category")
        return frame


def cast_floats(tree, dtype):
    """Every floating leaf of `tree` in `dtype` (integer seeds untouched)."""
    return jax.tree_util.tree_map(
        lambda v: v.astype(dtype) if jnp.issubdtype(jnp.asarray(v).dtype, jnp.floating) else v,
        tree)


def batch_last(tree):
    """Move the leading team axis of every leaf to the end."""
    return jax.tree_util.tree_map(lambda v: jnp.moveaxis(v, 0, -1), tree)


def _status(teams: Team, carry, graph_ok: Array | None = None) -> Array:
    """Per team: the first of invalid_graph (the leader does not reach every follower; or
    ``graph_ok`` False, the caller's own test), invalid_parameters, nonfinite, diverged, ok."""
    if graph_ok is None:
        graph_ok = jax.vmap(leader_reaches_all)(teams.topology.adjacency,
                                                teams.topology.pinning)
    status = jnp.where(~graph_ok, Status.INVALID_GRAPH,
                       jnp.where(~admissible_draws(teams), Status.INVALID_PARAMETERS,
                                 jnp.where(carry.bad, Status.NONFINITE,
                                           jnp.where(carry.big, Status.DIVERGED, Status.OK))))
    return status.astype(jnp.int32)


def _time_loop(cfg: SimConfig, record: bool, step_fn, carry):
    """Nested scan: blocks of ``record_every`` samples, recording the first of each block."""
    every = cfg.record_every if record else (cfg.checkpoint_every or cfg.n_steps)

    def block(carry, b):
        ks = b * every + jnp.arange(every, dtype=jnp.int32)
        carry, first_obs = step_fn(carry, ks[0])
        carry, _ = jax.lax.scan(lambda c, k: (step_fn(c, k)[0], None), carry, ks[1:])
        return carry, (first_obs if record else None)

    if cfg.checkpoint_every and not record:  # reverse mode stores block boundaries only
        block = jax.checkpoint(block)
    return jax.lax.scan(block, carry, jnp.arange(cfg.n_steps // every, dtype=jnp.int32))


def _run_vmapped(teams: Team, cfg: SimConfig, record: bool, plant_limit: bool = True):
    """Reference path: the per-team time loop, vmapped over teams (simple, slow on CPU)."""
    def one(team):
        p = prepare(team, cfg)
        carry, trace = _time_loop(cfg, record, lambda c, k: sample_step(
            p, cfg, c, k, plant_limit=plant_limit),
                                  init_carry(p, cfg))
        return finalize_metrics(carry.metrics, p.settings), carry, trace

    metrics, carry, trace = jax.vmap(one)(teams)
    return metrics, _status(teams, carry), trace


def _run_elements(teams: Team, cfg: SimConfig, record: bool, plant_limit: bool = True):
    """Fast path: the per-team step evaluated with one (B,) array per scalar (scalarize.py).

    The native kernel takes and gives the parameters, the carry and the observed values as one
    (rows, B) buffer per pytree leaf (scalarize.pack_leaves), so the calling program holds no
    slice or stack per scalar; the XLA loop splits them into rows itself."""
    prepared = jax.vmap(lambda t: prepare(t, cfg))(teams)
    carry0 = jax.vmap(lambda p: init_carry(p, cfg))(prepared)
    first = lambda tree: jax.tree_util.tree_map(lambda v: v[0], tree)
    step = lambda p, c, k: sample_step(p, cfg, c, k, integrate=integrate_held_unrolled,
                                       plant_limit=plant_limit)
    run = scalarize(step, first(prepared), first(carry0), jnp.int32(0))
    p_bufs, _ = pack_leaves(batch_last(prepared))
    c_bufs, c_unpack = pack_leaves(batch_last(carry0))
    p_rebuild, rebuild = element_rebuild(batch_last(prepared)), element_rebuild(batch_last(carry0))
    dtypes = [leaf.dtype for leaf in jax.tree_util.tree_leaves(carry0)]

    obs_spec = []  # (treedef, [(shape, dtype)]) of the observed values, set by the trace

    def flat_step(p_list, flat, k):
        """(new carry, observed values): a flat list of (lanes,) arrays, and a list of them per
        non-empty observed leaf. It computes through scalarize's evaluator and to_row only, so
        it also runs on Symbols (the native kernel generated without a trace)."""
        k_elem = np.empty((), dtype=object)
        k_elem[()] = k
        new, obs = run(p_rebuild(p_list), rebuild(flat), k_elem)
        leaves, treedef = jax.tree_util.tree_flatten(obs, is_leaf=lambda x: isinstance(x, np.ndarray))
        obs_spec[:] = [(treedef, [(leaf.shape, _obs_dtype(leaf)) for leaf in leaves])]
        obs_groups = [[to_row(e, _obs_dtype(leaf), flat[0]) for e in leaf.reshape(-1)]
                      for leaf in leaves if leaf.size]
        return element_tree_to_flat(new, flat[0], dtypes), obs_groups

    every = cfg.record_every if record else 0

    def xla_loop(p, c):
        """The same loop as a lax.scan on the rows of the buffers."""
        p_rows = buffer_rows(p)
        if not record:
            c_rows = _time_loop(cfg, False, lambda c_, k: (flat_step(p_rows, c_, k)[0], None),
                                buffer_rows(c))[0]
            return rows_to_buffers(c_rows, c), None

        def stacked(c_, k):
            new, groups = flat_step(p_rows, c_, k)
            return new, [jnp.stack(g) for g in groups]

        c_rows, groups = _time_loop(cfg, True, stacked, buffer_rows(c))
        return rows_to_buffers(c_rows, c), list(groups)

    bufs, groups = native.time_loop(cfg.kernel, flat_step, p_bufs, c_bufs, cfg.n_steps, every,
                                    xla_loop, packed=True, symbolic=True)
    trace = _groups_to_trace(groups, *obs_spec[0]) if record else None
    carry = jax.tree_util.tree_map(lambda v: jnp.moveaxis(v, -1, 0), c_unpack(bufs))
    metrics = jax.vmap(finalize_metrics)(carry.metrics, prepared.settings)
    return metrics, _status(teams, carry), trace


def _groups_to_trace(groups, treedef, spec):
    """Observed groups (one (blocks, size, B) array per non-empty observed leaf) -> the trace
    pytree, leaves of shape (B, blocks, *shape)."""
    blocks, _, batch = groups[0].shape if groups else (0, 0, 0)
    leaves, it = [], iter(groups)
    for shape, dtype in spec:
        if int(np.prod(shape, dtype=int)) == 0:
            leaves.append(jnp.zeros((batch, blocks) + tuple(shape), dtype))
            continue
        g = next(it)
        leaves.append(jnp.moveaxis(g, -1, 0).reshape((batch, blocks) + tuple(shape)))
    return jax.tree_util.tree_unflatten(treedef, leaves)


SWARM_LANES = 8192
"""The swarm layout runs a chunk in sub-batches of about this many follower-lanes (followers x
teams, a multiple of LANE_MULTIPLE teams): one step's (N, B) arrays then stay in the core's L2
cache. Measured at 100 followers, 2 devices (docs/performance.md): 64 teams per sub-batch run at
3.8e7 agent-steps/s, 512 at 2.8e7."""


def swarm_sub_batch(n_followers: int, batch: int, platform: str | None = None) -> int:
    """Teams per sub-batch of the swarm layout for a chunk of ``batch`` teams: on CPU a
    multiple of LANE_MULTIPLE near SWARM_LANES / N that divides the chunk (the chunk itself if
    none); on an accelerator the whole chunk (its kernels need the lanes, not a cache-sized
    working set). ``platform``: the backend (default ``jax.default_backend()``)."""
    if (platform or jax.default_backend()) != "cpu":
        return batch
    size = max(LANE_MULTIPLE, SWARM_LANES // max(n_followers, 1) // LANE_MULTIPLE * LANE_MULTIPLE)
    while size > LANE_MULTIPLE and batch % size:
        size -= LANE_MULTIPLE
    return size if size < batch and batch % size == 0 else batch


def _run_swarm(teams: Team, cfg: SimConfig, record: bool, plant_limit: bool = True,
               layout: tuple[int, int, bool] | None = None):
    """Swarm layout: the follower axis as an array axis, the graph as in-edge slots plus an
    overflow edge list (engine/swarm.py). ``layout`` (K slots, E overflow edges, shared graph):
    from :func:`swarm_layout` of the batch (default: N - 1 slots, room for every edge, graphs
    not shared). A team whose in-edges do not all fit gets the status invalid_graph (never a
    silently thinner graph). The chunk runs as a loop over sub-batches of
    :func:`swarm_sub_batch` teams (each team's result is the same whatever the sub-batch: its
    lanes are a multiple of LANE_MULTIPLE)."""
    layout = (max(teams.x0.shape[1] - 1, 0), 0, False) if layout is None else layout
    batch = batch_size(teams)
    sub = swarm_sub_batch(int(teams.x0.shape[1]), batch)
    if cfg.kernel != "xla" and native.available() is None:
        sub = batch  # the native kernel works block by block: no cache-sized sub-batches

    def run(part):
        prepared, carry, trace, lost = run_swarm(part, cfg, record, plant_limit, layout,
                                                 _time_loop, integrate_held_unrolled)
        metrics = jax.vmap(finalize_metrics)(carry.metrics, prepared.settings)
        if record:  # (blocks, ..., teams) -> (teams, blocks, ...)
            trace = {k: jnp.moveaxis(v, -1, 0) for k, v in trace.items()}
        # reachability from the slot lists: O(N K + E) a round, the dense test's O(N^2)
        reach = jax.vmap(lambda graph: graph.leader_reaches_all())(prepared.team.topology)
        status = jnp.where(lost > 0, Status.INVALID_GRAPH, _status(part, carry, reach))
        return metrics, status.astype(jnp.int32), trace

    if sub == batch:
        return run(teams)
    split = jax.tree_util.tree_map(lambda v: v.reshape((batch // sub, sub) + v.shape[1:]), teams)
    out = jax.lax.map(run, split)
    return jax.tree_util.tree_map(lambda v: v.reshape((batch,) + v.shape[2:]), out)


def layout_fits(layout: tuple[int, int, bool], teams: Team) -> bool:
    """Whether every in-edge of every team of a concrete batch fits ``layout`` (and, for a
    shared layout, whether the batch shares one graph)."""
    slots, overflow, shared = layout
    adjacency = np.asarray(jax.device_get(teams.topology.adjacency))
    if overflow_edges(adjacency, slots) > overflow:
        return False
    return not shared or swarm_layout(teams)[2]


def in_swarm_layout(teams: Team, cfg: SimConfig) -> bool:
    """Whether ``cfg`` runs a batch of these teams in the swarm layout (``path='auto'``'s choice
    by team size, or asked for)."""
    return resolve_path(cfg.path, int(teams.x0.shape[-3]), teams.controller,
                        cfg.kernel) == "swarm"


def layout_for(teams: Team, cfg: SimConfig, at_least: tuple[int, int, bool] | None = None):
    """The ``layout`` argument of :func:`simulate_chunk` for a concrete batch under ``cfg``:
    None unless the config runs it in the swarm layout; else :func:`swarm_layout`, or
    ``at_least`` (a previous batch's) if the batch fits it, or that layout with as many slots
    as this batch's largest in-degree (its overflow list kept). For callers that trace ``simulate_chunk``
    themselves (tuning, worst-case search, gradients): passing the result as a static argument
    compiles a program sized to the graphs instead of N - 1 slots per follower, and a sequence
    of batches recompiles only when its layout must grow."""
    if not in_swarm_layout(teams, cfg):
        return None
    if at_least is not None and layout_fits(at_least, teams):
        return at_least
    fresh = swarm_layout(teams)
    if at_least is None:
        return fresh
    return max(at_least[0], fresh[0]), at_least[1], at_least[2] and fresh[2]


def swarm_layout(teams: Team) -> tuple[int, int, bool]:
    """(K slots, E overflow edges, shared) of the swarm graph for a concrete batch: room for
    every in-edge of every team. When every team has the same adjacency (and link delays), the
    graph is shared: neighbour reads are gathers of whole rows. Either way every edge goes in
    a slot (K = the largest in-degree, E = 0: :func:`graph_layout` says why), and a team gets
    the same bits shared or not, whatever its batch."""
    adjacency = np.asarray(jax.device_get(teams.topology.adjacency))
    same = bool(np.all(adjacency == adjacency[:1]))
    if teams.delay is not None:
        d = np.asarray(jax.device_get(teams.delay.samples))
        same = same and bool(np.all(d == d[:1]))
    return (*graph_layout(adjacency), same)


def _obs_dtype(elems):
    return jnp.result_type(*[element_dtype(e) for e in elems.reshape(-1)])


@functools.partial(jax.jit, static_argnames=("cfg", "record", "path", "plant_limit", "layout"))
def simulate_chunk(teams: Team, cfg: SimConfig, record: bool = False, path: str | None = None,
                   plant_limit: bool = True, layout: tuple[int, int, bool] | None = None):
    """One compiled call on a batch of teams (leading axis): (metrics, status, trace).

    ``path`` (default ``cfg.path``) overrides the config's: ``'elements'`` is the fast engine,
    ``'swarm'`` the layout for large teams, ``'vmap'`` the plain vmapped reference path (same
    semantics; a cross-check), ``'auto'`` one of the first two by team size
    (:func:`~.config.resolve_path`).
    ``plant_limit=False`` leaves out the plant's own input clip, for a batch whose plant
    limits are all +inf (:func:`has_plant_limits`), where it changes nothing but costs two
    operations per input and sample (about 9 % of the reference workload).
    ``layout`` (swarm layout only): (K in-edge slots, E overflow edges, shared graph) of the
    batch's graphs (:func:`swarm_layout`; default N - 1 slots, room for every possible edge).
    Shared = True says that every team has the same adjacency and delays (it makes neighbour
    reads gathers of whole rows, by team 0's lists); a team for which that is not so gets the
    status invalid_graph, like a team whose in-edges do not fit."""
    requested = cfg.path if path is None else path
    if requested not in PATHS:
        raise ValueError(f"simulate_chunk: path must be one of {list(PATHS)}, got {requested!r}")
    key = _program_key(teams, cfg, record, requested, plant_limit, layout)
    with native.recording() as loops:
        out, taken = _run_path(teams, cfg, record, requested, plant_limit, layout)
    loop = "native kernel" if loops and set(loops) == {"native"} else "XLA loop"
    _TIME_LOOPS[key] = f"{'vmapped path' if taken == 'vmap' else taken + ' layout'}, {loop}"
    return out


_TIME_LOOPS: dict = {}
"""The program key of every simulate_chunk traced in this process -> the layout and time loop
it took (:func:`time_loop_taken`)."""


def _program_key(teams: Team, cfg: SimConfig, record: bool, path: str, plant_limit: bool,
                 layout) -> tuple:
    """What tells simulate_chunk's programs apart (its static arguments and the batch's
    structure, shapes and dtypes), the same for a concrete batch and for its trace."""
    leaves, tree = jax.tree_util.tree_flatten(teams)
    return (cfg, record, path, plant_limit, layout, tree,
            tuple((tuple(np.shape(x)), jnp.result_type(x).name) for x in leaves))


def time_loop_taken(teams: Team, cfg: SimConfig, record: bool = False, path: str | None = None,
                    plant_limit: bool = True, layout=None) -> str:
    """The layout and time loop that ``simulate_chunk(teams, cfg, record, path, plant_limit,
    layout)`` ran on, e.g. ``'elements layout, native kernel'`` or, after a fallback,
    ``'vmapped path, XLA loop'``: recorded when its program was traced, in this process, so
    call it after the chunk. What a run's table records in its ``time_loop`` column: the
    results' last bits depend on it."""
    key = _program_key(teams, cfg, record, cfg.path if path is None else path, plant_limit, layout)
    if key not in _TIME_LOOPS:
        raise KeyError("time_loop_taken: this chunk's program was not traced in this process")
    return _TIME_LOOPS[key]


def _run_path(teams: Team, cfg: SimConfig, record: bool, requested: str, plant_limit: bool,
              layout) -> tuple:
    """simulate_chunk's outputs on the path ``requested`` resolves to, or on the one
    ``path='auto'`` falls back to, and the name of the path that ran."""
    path = resolve_path(requested, int(teams.x0.shape[-3]), teams.controller, cfg.kernel)
    teams = cast_floats(teams, jnp.dtype(cfg.dtype))
    try:
        if path == "swarm":
            try:
                return _run_swarm(teams, cfg, record, plant_limit, layout), path
            except AmbiguousAgentAxis as err:
                if requested != "auto":
                    raise
                _warn_fallback(str(err).split("; use SimConfig")[0], "elements",
                               "the same semantics, slower for large teams")
                path = "elements"
        if path == "elements":
            return _run_elements(teams, cfg, record, plant_limit), path
    except UnsupportedPrimitive as err:
        if requested != "auto":
            raise
        _warn_fallback(f"the fast layouts ({path}) cannot run this step: "
                       + str(err).split(" (engine/scalarize.py")[0], "vmap",
                       "the plain vmapped loop: the same semantics, much slower on a CPU")
    return _run_vmapped(teams, cfg, record, plant_limit), "vmap"


_fallback_reasons: set = set()


def _warn_fallback(reason: str, instead: str, note: str) -> None:
    """Say once per reason that ``path='auto'`` runs a chunk on another layout than the one it
    chose: a step the fast layouts cannot evaluate (a primitive outside scalarize.SUPPORTED, a
    custom derivative) on the vmapped path, a team the swarm layout cannot place (a gain whose
    axis could be the followers' or the channels') in the elements layout. ``instead``: the
    path it runs on."""
    if reason in _fallback_reasons:
        return
    _fallback_reasons.add(reason)
    warnings.warn(f"mowr_jax: {reason}; it runs on SimConfig(path={instead!r}) instead "
                  f"({note})", RuntimeWarning, stacklevel=3)


def has_plant_limits(teams: Team) -> bool:
    """True if some follower's plant of a concrete batch has a finite input limit (or one that
    is not a number): only then can the plant's clip change a run."""
    limits = np.asarray(jax.device_get(teams.plant.u_max))
    return bool(np.any(~(np.isposinf(limits))))


LANE_MULTIPLE = 64
"""Chunks are padded to a multiple of this many teams, so that every team is computed in the
same vector lanes of the same compiled loop, whatever the chunk size or batch size: its
results are then bit-identical (a batch of 1 would otherwise take a scalar code path whose
floating-point contractions differ in the last bit)."""


def padded_chunk(size: int) -> int:
    return -(-size // LANE_MULTIPLE) * LANE_MULTIPLE


INVALID = ("raise", "status")

_HOST_ONLY = {f.name: f.default for f in dataclasses.fields(SimConfig)
              if f.name in ("chunk_size", "record_teams")}
"""SimConfig fields that only steer how :func:`simulate` splits a batch on the host (which
teams go in a chunk, which are recorded): no compiled program reads them."""


def program_config(config: SimConfig, record: bool) -> SimConfig:
    """``config`` as :func:`simulate` passes it to :func:`simulate_chunk`: chunk_size and
    record_teams at their defaults, and record_every at 0 in a call that records nothing
    (``record=False`` never reads it). Configs that differ only in these fields then compile
    one program (the same bits: the same program): a second run that records other teams,
    records at another period or takes another chunk size of the same padded width reuses the
    first one's compiled metrics program."""
    return config.replace(**_HOST_ONLY, **({} if record else {"record_every": 0}))


def simulate(teams: Team, config: SimConfig, *, devices: int | None = None,
             invalid: str = "raise") -> SimResult:
    """Simulate a batch of teams (every leaf with a leading team axis B).

    Validates the batch against the config (shapes, dimensions, dtypes) before compiling. A
    number outside its admissible range (docs/semantics.md, "Status": a wheel radius <= 0, a
    noise sigma < 0, a NaN initial state, ...) raises a ValueError naming the field, the value
    and the teams with ``invalid='raise'`` (the default: a batch built by hand), or gives those
    teams the status ``invalid_parameters`` with ``invalid='status'`` (what a study does: its
    random factors draw the numbers). Runs
    it in chunks of ``config.chunk_size`` teams, dispatched round-robin to ``devices`` local
    devices (default 1; asynchronous dispatch runs them concurrently) on ``config.path`` (the
    fast 'elements' engine, or the plain 'vmap' path); returns numpy per-team metrics and
    status, and the recorded trajectories of ``config.record_teams`` if ``record_every > 0``.
    Every team's result depends only on its own numbers and seeds, not on the chunk size or the
    device count.
    """
    return simulate_async(teams, config, devices=devices, invalid=invalid)()


def simulate_async(teams: Team, config: SimConfig, *, devices: int | None = None,
                   invalid: str = "raise"):
    """:func:`simulate` split in two: validates and dispatches the batch now, and returns a
    function that waits for it and returns the SimResult. The caller can prepare the next batch
    (or write the previous one) while the devices compute."""
    validate_team(teams, config)
    if invalid not in INVALID:
        raise ValueError(f"simulate: invalid must be one of {list(INVALID)}, got {invalid!r}")
    if invalid == "raise":
        refuse_invalid_draws(teams)
    n = batch_size(teams)
    if config.record_every and config.record_teams:
        sel = np.asarray(config.record_teams)
        if np.any(sel < 0) or np.any(sel >= n):
            raise ValueError(f"SimConfig.record_teams {config.record_teams} out of range for "
                             f"{n} teams (valid: 0..{n - 1})")
    available = jax.local_devices()
    n_dev = 1 if devices is None else devices
    if not 1 <= n_dev <= len(available):
        raise ValueError(f"devices must be between 1 and the {len(available)} local devices, got "
                         f"{n_dev} (CPU: the CLI's --devices sets "
                         f"--xla_force_host_platform_device_count before jax starts)")
    size = min(config.chunk_size, -(-n // n_dev))  # at least one chunk per device
    padded = padded_chunk(size)
    # slice the chunks on the host: slicing a device array queues behind the simulation
    # already dispatched to that device, which would serialise the devices
    host_teams = jax.device_get(teams)
    plant_limit = has_plant_limits(host_teams)
    swarm = resolve_path(config.path, int(host_teams.x0.shape[-3]),
                         host_teams.controller, config.kernel) == "swarm"
    layout = swarm_layout(host_teams) if swarm else None
    pending, loops = [], set()
    for c, start in enumerate(range(0, n, size)):
        idx = np.minimum(np.arange(start, start + padded), n - 1)  # pad by repeating a team
        idx[size:] = idx[min(size, n - start) - 1]
        chunk = jax.device_put(take_teams(host_teams, idx), available[c % n_dev])
        args = (chunk, program_config(config, False), False)
        pending.append((min(size, n - start), simulate_chunk(*args, plant_limit=plant_limit,
                                                             layout=layout)))
        loops.add(time_loop_taken(*args, plant_limit=plant_limit, layout=layout))
    recorded = None
    if config.record_every and config.record_teams:
        sel = np.asarray(config.record_teams)
        idx = np.concatenate([sel, np.full(padded_chunk(len(sel)) - len(sel), sel[-1])])
        recorded = (len(sel), simulate_chunk(take_teams(host_teams, idx),
                                             program_config(config, True), True,
                                             plant_limit=plant_limit, layout=layout)[2])

    def collect() -> SimResult:
        metrics_parts, status_parts = [], []
        for keep, (m, s, _) in pending:
            metrics_parts.append({k: np.asarray(v)[:keep] for k, v in m.items()})
            status_parts.append(np.asarray(s)[:keep])
        metrics = {k: np.concatenate([p[k] for p in metrics_parts]) for k in METRIC_NAMES}
        trace = None if recorded is None else \
            {k: np.asarray(v)[: recorded[0]] for k, v in recorded[1].items()}
        return SimResult(metrics=metrics, status=np.concatenate(status_parts), trace=trace,
                         time_loop="; ".join(sorted(loops)))

    return collect
