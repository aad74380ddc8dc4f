"""The swarm layout: the follower axis kept as an array axis, so the program does not grow with N.

Why. The fast 'elements' layout (scalarize.py) makes every scalar of every follower its own
(B,) array: each follower's step is a separate copy in the program, and the dense neighbour sums
add N x N products per channel. Compile time, memory and per-follower cost then grow about as
N^2 (docs/performance.md). Here the per-team step is traced for ONE representative follower
(a 1-follower team) and its jaxpr is evaluated with every per-follower scalar held as an
(N, B) array (followers x teams) and every team-level scalar (leader, seeds, metric sums) as a
(B,) array. Elementwise primitives broadcast the two. The graph is a :class:`SwarmGraph`
(padded in-edge lists of K slots), whose neighbour reads are the primitive
``history_take`` (a gather along the agent axis), and reductions over the followers
(metrics, status) are ``agent_reduce`` (a reduction along it): see :mod:`mowr_jax._agents`.
A time step then costs O(N + E) and its program is the size of one follower's.

What must hold for a protocol, observer or model to run here: it is local (follower i uses
only its own rows, its in-neighbours through the Inbox, and team-level values), which the
``link_aware`` protocols declare; and each leaf of the team is recognisably per follower (a
leading axis of length N) or team-level. :func:`agent_axes` decides that per leaf and refuses
the cases it cannot tell apart. tests/test_swarm.py checks the layout against the 'elements'
path for every registered controller, observer and model and every networked or hardware
effect.
"""

from __future__ import annotations

import functools
import math

import jax
import jax.numpy as jnp
import numpy as np

from .._agents import SwarmAgents
from .scalarize import from_elements, scalarize, to_elements, unflatten_elements
from .step import Prepared, _fields, init_carry, prepare, sample_step
from .swarm_graph import place_edges, swarm_delay, swarm_graph, swarm_link_lanes
from .team import Team

TEAM_LEVEL = -1
"""Agent-axis marker of a team-level leaf (no follower axis)."""

_LANES = ("noise_lanes", "dist_lanes", "link_lanes", "sensor_lanes")  # (2, N, ...): axis 1
_TEAM_FIELDS = ("team.nominal", "team.leader", "team.surface", "team.seeds", "settings",
                "lead_rotation", "error_limit", "team.topology.overflow_source",
                "team.topology.overflow_receiver", "team.topology.overflow_weight",
                "team.delay.overflow", "link_lanes.1")
_GAIN_FIELDS = ("team.controller", "team.observer")


# ------------------------------------------------------------------- the team in slot form


def swarm_prepared(p: Prepared, layout: tuple[int, int], placed=None) -> tuple[Prepared,
                                                                             jax.Array]:
    """One team's Prepared (dense graph) in the swarm form (SwarmGraph of ``layout`` = (K
    slots, E overflow edges), its link lanes and delays, reductions by :class:`SwarmAgents`),
    and the number of its in-edges that did not fit (0 for a layout from ``graph_layout``).
    ``placed``: an EdgePlacement to use instead of this team's own (see swarm_graph)."""
    graph, placed = swarm_graph(p.team.topology, *layout, placed=placed)
    team = p.team
    changes = {"topology": graph}
    if team.delay is not None:
        changes["delay"] = swarm_delay(team.delay, placed)
    team = Team(**{**_fields(team), **changes})
    lanes = None if p.link_lanes is None else swarm_link_lanes(p.link_lanes, placed)
    swarm = Prepared(**{**_fields(p), "team": team, "link_lanes": lanes,
                        "agents": SwarmAgents(int(p.team.x0.shape[0]))})
    return swarm, placed.lost


def _path_name(path) -> str:
    return ".".join(str(getattr(k, "name", getattr(k, "key", getattr(k, "idx", k))))
                    for k in path)


class AmbiguousAgentAxis(ValueError):
    """A leaf the swarm layout cannot place (per follower or per channel?): the elements
    layout, which evaluates the per-team step as written, runs it instead (``path='auto'``
    does so itself)."""


def agent_axes(prepared: Prepared, n: int):
    """Per leaf of one team's swarm Prepared: the position of its follower axis, or
    TEAM_LEVEL. Lanes carry it at axis 1; the nominal model, leader, surface, seeds and
    settings have none; controller and observer gains are per follower only as (N, ...) arrays
    of two or more axes ((C,) and scalars broadcast over followers); every other field of a
    team is per follower when its leading axis has length N (docs: engine/team.py)."""
    rho, c = prepared.team.x0.shape[1:]
    m = prepared.team.nominal.n_inputs
    leaves, treedef = jax.tree_util.tree_flatten_with_path(prepared)
    axes = []
    for path, leaf in leaves:
        name, shape = _path_name(path), tuple(jnp.shape(leaf))
        if any(name == f or name.startswith(f + ".") for f in _TEAM_FIELDS):
            axes.append(TEAM_LEVEL)
        elif name.split(".")[0] in _LANES:
            axes.append(1)
        elif any(name.startswith(f + ".") for f in _GAIN_FIELDS):
            if n > 1 and n in (rho, c, m) and n in shape:
                raise AmbiguousAgentAxis(
                    f"swarm layout: cannot tell whether the gain {name} of shape {shape} is per "
                    f"follower or per channel/state/input when the number of followers N = {n} "
                    f"equals rho, C or M ({rho}, {c}, {m}); use SimConfig(path='elements')")
            axes.append(0 if len(shape) >= 2 and shape[0] == n else TEAM_LEVEL)
        else:
            axes.append(0 if len(shape) >= 1 and shape[0] == n else TEAM_LEVEL)
    return jax.tree_util.tree_unflatten(treedef, axes)


def leaf_names(tree):
    """The pytree of each leaf's dotted field path (e.g. 'team.topology.neighbours')."""
    leaves, treedef = jax.tree_util.tree_flatten_with_path(tree)
    return jax.tree_util.tree_unflatten(treedef, [_path_name(p) for p, _ in leaves])


SHARED_ALWAYS = ("team.topology.self_index",)
"""Leaves that are the same for every team by construction (0..N-1)."""

SHARED_GRAPH = ("team.topology.neighbours", "team.delay.edges", "team.delay.own",
                "team.delay.pin")
"""Leaves that are the same for every team when the batch shares one graph and one set of
delays."""


def _differs_from_first(batch, names, fields):
    """(B,) int: 1 for each team whose leaves named in ``fields`` differ from team 0's."""
    differs = jnp.zeros(batch.team.seeds.shape[:1], jnp.int32)
    for leaf, name in zip(jax.tree_util.tree_leaves(batch), jax.tree_util.tree_leaves(names)):
        if name in fields:
            other = jnp.any((leaf != leaf[:1]).reshape(leaf.shape[0], -1), axis=1)
            differs = differs + other.astype(jnp.int32)
    return differs


def _other_in_edges(adjacency) -> jax.Array:
    """(B,) int: 1 for each team whose in-edges (nonzero off-diagonal entries of the (B, N, N)
    adjacency) are not team 0's."""
    other = (adjacency != 0) != (adjacency[:1] != 0)
    # the diagonal (a self-loop is no in-edge) taken out by count, not by an (N, N) mask: XLA
    # constant-folded the mask's broadcast for more than a second at 300 followers
    count = jnp.sum(other, axis=(1, 2)) - jnp.sum(jnp.diagonal(other, axis1=1, axis2=2), axis=1)
    return (count > 0).astype(jnp.int32)


def _take_agents(tree, axes, m: int):
    """The first m followers of every per-follower leaf (repeated if there are fewer)."""
    def take(leaf, ax):
        if ax == TEAM_LEVEL:
            return leaf
        return jnp.take(leaf, np.arange(m) % leaf.shape[ax], axis=ax)
    return jax.tree_util.tree_map(take, tree, axes)


def _axes_between(one, two):
    """Agent axis of each leaf from its shapes with 1 and with 2 followers."""
    def axis(a, b):
        diff = [i for i, (p, q) in enumerate(zip(a.shape, b.shape)) if p != q]
        return diff[0] if diff else TEAM_LEVEL
    return jax.tree_util.tree_map(axis, one, two)


# ------------------------------------------------------------------ arrays <-> elements


def to_agent_elements(leaf, ax: int, shared: bool = False):
    """A batch-last per-team leaf (*shape, B) -> object array over the 1-follower shape of
    (N, B) elements (follower axis ``ax``) or (B,) elements (team-level). ``shared``: the leaf
    is the same for every team of the batch (a shared graph's neighbour lists): its elements
    are (N, 1), which makes a gather by it a gather of whole rows (docs/performance.md)."""
    if shared:
        leaf = leaf[..., :1]
    if ax == TEAM_LEVEL:
        return to_elements(leaf)
    moved = jnp.moveaxis(leaf, ax, -2)  # (*rest, N, B)
    shape = list(leaf.shape[:-1])
    shape[ax] = 1
    out = np.empty(shape, dtype=object)
    for idx in np.ndindex(moved.shape[:-2]):
        out[idx[:ax] + (0,) + idx[ax:]] = moved[idx]
    return out


def from_agent_elements(elems, ax: int, n: int, batch: int, dtype):
    """Inverse of :func:`to_agent_elements`: (*shape, B) with N at ``ax``."""
    if ax == TEAM_LEVEL:
        return from_elements(elems, batch, dtype)
    rest = np.squeeze(elems, axis=ax)
    flat = [jnp.broadcast_to(jnp.asarray(e, dtype), (n, batch)) for e in rest.reshape(-1)]
    if not flat:
        return jnp.zeros(rest.shape[:ax] + (n,) + rest.shape[ax:] + (batch,), dtype)
    stacked = jnp.stack(flat).reshape(rest.shape + (n, batch))
    return jnp.moveaxis(stacked, -2, ax)


class _Layout:
    """Flat scan-carry list <-> element trees, for one pytree of known agent axes."""

    def __init__(self, shapes, axes, n: int, batch: int):
        self.leaves, self.treedef = jax.tree_util.tree_flatten(shapes)
        self.axes = jax.tree_util.tree_leaves(axes)
        self.n, self.batch = n, batch

    def _shape(self, ax):
        return (self.batch,) if ax == TEAM_LEVEL else (self.n, self.batch)

    def to_flat(self, elem_tree):
        leaves = jax.tree_util.tree_leaves(elem_tree, is_leaf=_is_elems)
        flat = []
        for elems, like, ax in zip(leaves, self.leaves, self.axes):
            for e in np.asarray(elems, dtype=object).reshape(-1):
                flat.append(jnp.broadcast_to(jnp.asarray(e, like.dtype), self._shape(ax)))
        return flat

    def from_flat(self, flat):
        return unflatten_elements(flat, [like.shape for like in self.leaves], self.treedef)

    def rows_to_arrays(self, rows):
        """Recorded rows, one (R, N, B) or (R, B) array per element of the flat form, -> the
        pytree of (R, *shape, B) arrays (N at the follower axis)."""
        out, pos = [], 0
        for like, ax in zip(self.leaves, self.axes):
            size = int(np.prod(like.shape, dtype=int))
            part = [r.astype(like.dtype) for r in rows[pos:pos + size]]
            pos += size
            depth = rows[0].shape[0] if rows else 0
            if ax == TEAM_LEVEL:
                full = (depth,) + tuple(like.shape) + (self.batch,)
                out.append(jnp.stack(part, 1).reshape(full) if part else
                           jnp.zeros(full, like.dtype))
                continue
            rest = tuple(s for i, s in enumerate(like.shape) if i != ax)
            shape = list(like.shape)
            shape[ax] = self.n
            if not part:
                out.append(jnp.zeros((depth, *shape, self.batch), like.dtype))
                continue
            stacked = jnp.stack(part, 1).reshape((depth,) + rest + (self.n, self.batch))
            out.append(jnp.moveaxis(stacked, -2, 1 + ax))
        return jax.tree_util.tree_unflatten(self.treedef, out)

    def to_arrays(self, elem_tree):
        """Element tree -> batch-last arrays with the full follower axis."""
        leaves = jax.tree_util.tree_leaves(elem_tree, is_leaf=_is_elems)
        arrays = [from_agent_elements(np.asarray(e, dtype=object), ax, self.n, self.batch,
                                      like.dtype)
                  for e, like, ax in zip(leaves, self.leaves, self.axes)]
        return jax.tree_util.tree_unflatten(self.treedef, arrays)


def _is_elems(x) -> bool:
    return isinstance(x, np.ndarray) and x.dtype == object


def _flat_elements(tree):
    """A pytree of object arrays -> (flat list of its elements, rebuild function)."""
    leaves, treedef = jax.tree_util.tree_flatten(tree, is_leaf=_is_elems)
    shapes = [leaf.shape for leaf in leaves]
    flat = [e for leaf in leaves for e in leaf.reshape(-1)]
    return flat, lambda flat_list: unflatten_elements(flat_list, shapes, treedef)


# ------------------------------------------------------------- the agent-axis primitives


def _agent_array(e, n: int, batch: int):
    a = jnp.asarray(e)
    return a if a.shape == (n, batch) else jnp.broadcast_to(a, (n, batch))


def _fold(op, xla_reduce=None):
    """A reduction of an (n, B) array over its rows in an order fixed by n alone, from
    elementwise ``op``: the rows in groups of g ~ sqrt(n), the groups' j-th rows combined
    for j = 0..g-1 ((q, B) arrays), then the q partial results in order, then the rows left
    over. XLA's own reduce chose its order by the array's shape, and fused the values it
    reduced (recomputed there with other multiply-add contractions), so a team's sums and
    maxima over its followers changed in the last bit with the chunk size. About 3 sqrt(n)
    operations per reduction (measured at 100 followers against XLA's reduce:
    docs/performance.md); one chain of the n rows fused as well but added 7 s of compile, and a
    tree of halves ran at 0.7x, its levels materialised.

    ``xla_reduce``: the derivative is that of XLA's reduce (a custom JVP), whose order does not
    matter to a gradient."""
    def chain(a):
        n = a.shape[0]
        g = max(math.isqrt(n), 1)
        q = n // g
        if q < 2:
            return functools.reduce(op, [a[i] for i in range(n)])
        groups = a[: q * g].reshape((q, g) + a.shape[1:])
        partial = functools.reduce(op, [groups[:, j] for j in range(g)])  # (q, B)
        return functools.reduce(op, [partial[i] for i in range(q)]
                                + [a[i] for i in range(q * g, n)])

    if xla_reduce is None:
        return chain
    folded = jax.custom_jvp(chain)

    @folded.defjvp
    def _jvp(primals, tangents):
        (a,), (t,) = primals, tangents
        return chain(a), jax.jvp(lambda x: xla_reduce(x, axis=0), (a,), (t,))[1]

    return folded


_REDUCTIONS = {"sum": _fold(jnp.add, jnp.sum), "max": _fold(jnp.maximum, jnp.max),
               "all": _fold(jnp.logical_and), "any": _fold(jnp.logical_or)}


def _reduce(prim, params, ops, *, n, batch):
    x = ops[0]  # (1, *e): the follower axis stands for all n
    fn = _REDUCTIONS[params["op"]]
    out = np.empty(x.shape[1:], dtype=object)
    for idx in np.ndindex(out.shape):
        a = _agent_array(x[(0,) + idx], n, batch)
        out[idx] = fn(a).astype(a.dtype)
    return [out]


def _take(prim, params, ops, *, n, batch):
    """history (H, 1, *e), lag and index (1, K) -> (1, K, *e). Each gather is one flat
    gather of the (H N B) table at (lag N + index) B + team: measured faster on XLA CPU than
    ``take_along_axis`` (which gathers with 2-d indices), and the index arithmetic depends on
    the graph only, so XLA hoists it out of the time loop."""
    history, lag, index = ops
    depth, slots = history.shape[0], index.shape[1]
    team = jnp.arange(batch, dtype=jnp.int32)[None, :]
    out = np.empty((1, slots) + history.shape[2:], dtype=object)
    for k in range(slots):
        rows = _shared_rows(index[0, k], None if depth == 1 else lag[0, k], n)
        if rows is None:
            where = _agent_array(index[0, k], n, batch)
            if depth > 1:
                where = _agent_array(lag[0, k], n, batch) * n + where
            flat = where * batch + team  # (N, B) positions in the flattened (H N B) table
        for idx in np.ndindex(history.shape[2:]):
            table = [_agent_array(history[(h, 0) + idx], n, batch) for h in range(depth)]
            table = table[0] if depth == 1 else jnp.concatenate(table, axis=0)
            if rows is not None:  # one index per follower, the same for every team
                out[(0, k) + idx] = table.at[rows].get(mode="promise_in_bounds")
            else:
                out[(0, k) + idx] = table.reshape(-1).at[flat].get(mode="promise_in_bounds")
    return [out]


def _shared_rows(index, lag, n: int):
    """(N,) rows of the (H N, B) table if the index (and the lag) are the same for every team
    ((N, 1) elements, or constants), else None."""
    def shared(e):
        a = jnp.asarray(e)
        return a.ndim == 0 or (a.ndim == 2 and a.shape[1] == 1)

    if not shared(index) or (lag is not None and not shared(lag)):
        return None
    rows = jnp.broadcast_to(jnp.asarray(index), (n, 1))[:, 0]
    if lag is not None:
        rows = jnp.broadcast_to(jnp.asarray(lag), (n, 1))[:, 0] * n + rows
    return rows


def _team_array(e, batch: int):
    a = jnp.asarray(e)
    if a.ndim == 2:
        raise ValueError("swarm layout: a per-follower value where an edge list's team-level "
                         "value was expected (engine/swarm_graph.py)")
    return jnp.broadcast_to(a, (batch,))


def _edge_take(prim, params, ops, *, n, batch):
    """history (H, 1, *e), lag and index (E,) -> (E, *e) team-level: one flat gather of all E
    edges per value."""
    history, lag, index = ops
    depth, edges = history.shape[0], index.shape[0]
    out = np.empty((edges,) + history.shape[2:], dtype=object)
    if edges == 0:
        return [out]
    where = jnp.stack([_team_array(index[e], batch) for e in range(edges)])  # (E, B)
    if depth > 1:
        where = jnp.stack([_team_array(lag[e], batch) for e in range(edges)]) * n + where
    flat = where * batch + jnp.arange(batch, dtype=jnp.int32)[None, :]
    for idx in np.ndindex(history.shape[2:]):
        table = [_agent_array(history[(h, 0) + idx], n, batch) for h in range(depth)]
        table = table[0] if depth == 1 else jnp.concatenate(table, axis=0)
        got = table.reshape(-1).at[flat].get(mode="promise_in_bounds")
        for e in range(edges):
            out[(e,) + idx] = got[e]
    return [out]


def _edge_add(prim, params, ops, *, n, batch):
    """values (E, *e) team-level, index (E,) -> (1, *e): one scatter-add per value of every
    edge's value into its receiver's row (updates applied in edge order)."""
    values, index = ops
    edges = index.shape[0]
    out = np.empty((1,) + values.shape[1:], dtype=object)
    flat = None
    if edges:
        where = jnp.stack([_team_array(index[e], batch) for e in range(edges)])
        flat = (where * batch + jnp.arange(batch, dtype=jnp.int32)[None, :]).reshape(-1)
    for idx in np.ndindex(values.shape[1:]):
        dtype = jnp.result_type(*[jnp.asarray(values[(e,) + idx]).dtype for e in range(edges)]) \
            if edges else jnp.float32
        total = jnp.zeros((n * batch,), dtype)
        if edges:
            vals = jnp.stack([_team_array(values[(e,) + idx], batch) for e in range(edges)])
            total = total.at[flat].add(vals.reshape(-1).astype(dtype), mode="promise_in_bounds")
        out[(0,) + idx] = total.reshape(n, batch)
    return [out]


def agent_handlers(n: int, batch: int) -> dict:
    """The agent-axis primitives' handlers of scalarize's evaluator (every other primitive,
    the initial state's sin and cos included, is scalarize's own)."""
    return {"mowr_agent_reduce": functools.partial(_reduce, n=n, batch=batch),
            "mowr_history_take": functools.partial(_take, n=n, batch=batch),
            "mowr_edge_take": functools.partial(_edge_take, n=n, batch=batch),
            "mowr_edge_add": functools.partial(_edge_add, n=n, batch=batch)}


# ------------------------------------------------------------- the native kernel's edge loop


def _edge_axes(teams: Team, cfg, layout):
    """Per leaf of one team's swarm Prepared: the position of its overflow-edge axis, or
    TEAM_LEVEL (the leaves whose shape changes with E)."""
    slots, overflow = layout[:2]
    one_team = jax.tree_util.tree_map(lambda v: v[0], teams)
    shape = lambda e: jax.eval_shape(lambda t: swarm_prepared(prepare(t, cfg), (slots, e))[0],
                                     one_team)
    return _axes_between(shape(overflow), shape(overflow + 1))


def _one_edge(tree, e_axes):
    """The first overflow edge of every edge-axis leaf (an example team of one edge)."""
    return jax.tree_util.tree_map(
        lambda leaf, ax: leaf if ax == TEAM_LEVEL else jnp.take(leaf, np.arange(1), axis=ax),
        tree, e_axes)


def _edges_stacked(elems_tree, e_axes):
    """The element tree of a batch, each edge-axis leaf's E elements (B,) along that axis
    stacked into one (E, 1, B) element: the native edge loop's parameters."""
    def stack(elems, ax):
        if ax == TEAM_LEVEL:
            return elems
        moved = np.moveaxis(elems, ax, 0)
        out = np.empty((1,) + moved.shape[1:], dtype=object)
        for idx in np.ndindex(moved.shape[1:]):
            out[(0,) + idx] = jnp.stack([jnp.asarray(e) for e in moved[(slice(None),) + idx]])[
                :, None, :]
        return np.moveaxis(out, 0, ax)
    return jax.tree_util.tree_map(stack, elems_tree, e_axes, is_leaf=_is_elems)


# ------------------------------------------------------------------------------ the runner


def run_swarm(teams: Team, cfg, record: bool, plant_limit: bool, layout: tuple[int, int, bool],
              time_loop, integrate):
    """Run a batch (leading team axis) in the swarm layout with graph ``layout`` (K slots, E
    overflow edges, whether every team has the same graph and delays: the caller checks).
    Returns (prepared, carry, trace, lost): the swarm Prepared and the final carry
    batch-first, the recorded trace (blocks, ..., teams) or None, and per team a count that is
    nonzero if its graph does not fit the layout (in-edges without room, or, for a shared
    layout, neighbour lists or delays other than team 0's): such a team must not pass as valid.
    ``time_loop`` and ``integrate`` are simulate.py's."""
    batch = int(teams.seeds.shape[0])
    n = int(teams.x0.shape[1])
    slots, overflow, shared_graph = layout
    if shared_graph and not overflow:
        # One ranking of in-edges for the batch: team 0's. A team with other in-edges than
        # team 0's is marked here; one with the same ones has team 0's placement (the ranking
        # depends on the in-edges alone), so its graph is what its own ranking gives, bit for
        # bit. Ranking every team cost O(N^2) each: 0.12 s of a 256-team call at 300 followers.
        placed = place_edges(teams.topology.adjacency[0], slots, 0)
        prepared, lost = jax.vmap(
            lambda t: swarm_prepared(prepare(t, cfg), (slots, 0), placed))(teams)
        lost = lost + _other_in_edges(teams.topology.adjacency)
        # team 0's neighbour lists are every team's now: comparing them would be comparing a
        # broadcast with itself, which XLA constant-folds for over a second at 300 followers
        checked = tuple(f for f in SHARED_GRAPH if f != "team.topology.neighbours")
    else:
        prepared, lost = jax.vmap(
            lambda t: swarm_prepared(prepare(t, cfg), (slots, overflow)))(teams)
        checked = SHARED_GRAPH
    first = jax.tree_util.tree_map(lambda v: v[0], prepared)
    if shared_graph:  # the promise is checked: a team with other lists must not pass as valid
        lost = lost + _differs_from_first(prepared, leaf_names(first), checked)
    axes = agent_axes(first, n)
    one, two = _take_agents(first, axes, 1), _take_agents(first, axes, 2)
    k0 = jnp.int32(0)
    init = lambda p: init_carry(p, cfg)
    step = lambda p, c, k: sample_step(p, cfg, c, k, integrate=integrate,
                                       plant_limit=plant_limit)
    carry1, carry2 = jax.eval_shape(init, one), jax.eval_shape(init, two)
    obs1 = jax.eval_shape(step, one, carry1, k0)[1]
    obs2 = jax.eval_shape(step, two, carry2, k0)[1]
    carry_layout = _Layout(carry1, _axes_between(carry1, carry2), n, batch)
    obs_layout = _Layout(obs1, _axes_between(obs1, obs2), n, batch)
    handlers = agent_handlers(n, batch)
    run_init = scalarize(init, one, handlers=handlers)
    run_step = scalarize(step, one, carry1, k0, handlers=handlers)

    batch_last = jax.tree_util.tree_map(lambda v: jnp.moveaxis(v, 0, -1), prepared)
    shared = SHARED_ALWAYS + (SHARED_GRAPH if shared_graph else ())
    p_elems = jax.tree_util.tree_map(
        lambda leaf, ax, name: to_agent_elements(leaf, ax, name in shared), batch_last, axes,
        leaf_names(first))
    flat0 = carry_layout.to_flat(run_init(p_elems))
    p_flat, p_rebuild = _flat_elements(p_elems)
    c_axes, o_axes = _axes_between(carry1, carry2), _axes_between(obs1, obs2)

    def make_step(run, c_layout, o_layout, rebuild=p_rebuild):
        def step_fn(p_list, flat, k):
            k_elem = np.empty((), dtype=object)
            k_elem[()] = k
            new, obs = run(rebuild(p_list), c_layout.from_flat(flat), k_elem)
            return c_layout.to_flat(new), (o_layout.to_flat(obs) if record else [])
        return step_fn

    xla_step = make_step(run_step, carry_layout, obs_layout)

    def xla_loop(p, c):
        c, rows = time_loop(cfg, record, lambda c_, k: xla_step(p, c_, k), c)
        return c, (list(rows) if record else None)

    from . import native, native_swarm  # native_swarm uses this module's element helpers

    # The native kernel's trace: with overflow edges, that of a team of one edge, whose
    # edge-axis elements hold every edge as (E, 1, B) (the generated code loops over them).
    looped = (bool(overflow) and native_swarm.EDGE_LOOP and cfg.kernel != "xla"
              and native.available() is None)
    e_axes = _edge_axes(teams, cfg, layout) if looped else None
    one_k, rebuild_k = (_one_edge(one, e_axes), _flat_elements(_edges_stacked(p_elems, e_axes))[1]
                        ) if looped else (one, p_rebuild)

    def block_step(lanes):  # the step of one block of the native kernel, with its markers
        marks = native_swarm.handlers(n, lanes, overflow if looped else None)
        run = scalarize(step, one_k, carry1, k0, handlers=marks)
        return make_step(run, _Layout(carry1, c_axes, n, lanes), _Layout(obs1, o_axes, n, lanes),
                         rebuild_k)

    edge_params = (lambda p_list: _flat_elements(_edges_stacked(p_rebuild(p_list), e_axes))[0]
                   ) if looped else None
    builder = functools.partial(native_swarm.build, n=n, make_step=block_step,
                                edge_params=edge_params)
    every = cfg.record_every if record else 0
    flat, rows = native.time_loop(cfg.kernel, xla_step, p_flat, flat0, cfg.n_steps, every,
                                  xla_loop, builder=builder)
    trace = obs_layout.rows_to_arrays(rows) if record else None
    carry = jax.tree_util.tree_map(lambda v: jnp.moveaxis(v, -1, 0),
                                   carry_layout.to_arrays(carry_layout.from_flat(flat)))
    return prepared, carry, trace, lost
