"""The graph of a team as in-edge slots plus an overflow edge list: the swarm layout's Topology.

Layout (sizes static; :func:`graph_layout` puts every edge in a slot):

- **slots**: follower i has K slots; slot k holds an in-neighbour j (``neighbours[i, k]``)
  and its weight a_ij (``weights[i, k]``). A follower with fewer than K in-edges fills the
  rest with itself at weight 0. One gather per slot and per value: O(N K).
- **overflow**: the in-edges of a follower beyond its first K, as a team-level list of E edges
  (source, receiver, weight; unused entries are 0 -> 0 at weight 0). Each costs two gathers
  and a scatter-add (O(E)). Only an explicit layout uses them: the default puts every edge in
  a slot, so that a team's bits do not depend on its batch (:func:`graph_layout`).

The neighbours of follower i are listed in increasing j, slots first, the order in which the
dense ``Topology`` adds them; the overflow terms are added after the slot terms. Results agree
with the dense form to rounding (the order of the last terms and the products that XLA
contracts into fused multiply-adds differ).

Every method has the signature and meaning of its ``Topology`` counterpart, written for the
swarm layout's 1-follower trace: a neighbour's value is read only through the primitives of
:mod:`mowr_jax._agents`, never by indexing the agent axis.
"""

from __future__ import annotations

import equinox as eqx
import jax.numpy as jnp
import numpy as np
from jax import lax
from jaxtyping import Array, Float, Int

from .._agents import edge_add, edge_take, history_take
from .._lanes import lead_sum
from ..graph import Topology, _expand, _sum
from ..network import LinkDelay


class Received(eqx.Module):
    """What each follower holds of its in-neighbours (and of itself): per slot (N, K, ...),
    per overflow edge (E, ...); ``mine`` (N, ...) and ``overflow_mine`` (E, ...): the
    receiver's own value, as it uses it (only for neighbourhood errors)."""

    slots: Array
    overflow: Array
    mine: Array | None = None
    overflow_mine: Array | None = None


class SwarmGraph(eqx.Module):
    neighbours: Int[Array, "N K"]
    """In-neighbour j of slot k of follower i (i itself in an unused slot)."""
    weights: Float[Array, "N K"]
    """a_ij of the slot (0 in an unused slot, or for a link lost in this sample)."""
    pinning: Float[Array, " N"]
    """b_i."""
    self_index: Int[Array, " N"]
    """i: where follower i's own value is in a gather (its delayed own broadcast, the leader
    as it receives it)."""
    overflow_source: Int[Array, " E"]
    """j of each overflow edge j -> i (team-level)."""
    overflow_receiver: Int[Array, " E"]
    """i of each overflow edge."""
    overflow_weight: Float[Array, " E"]
    """a_ij of each overflow edge (0 in an unused entry)."""
    dropout: Float[Array, ""]
    drops: bool = eqx.field(static=True)

    @property
    def slots(self) -> int:
        return self.neighbours.shape[1]

    @property
    def n_overflow(self) -> int:
        return self.overflow_source.shape[0]

    @property
    def agents(self) -> int:
        return self.neighbours.shape[0]

    def masked(self, keep_slots: Array, keep_pins: Array, keep_overflow: Array) -> SwarmGraph:
        """The graph of one sample: slots (N, K), pins (N,) and overflow edges (E,) kept where
        the masks are True."""
        return eqx.tree_at(lambda g: (g.weights, g.pinning, g.overflow_weight), self,
                           (jnp.where(keep_slots, self.weights, 0.0),
                            jnp.where(keep_pins, self.pinning, 0.0),
                            jnp.where(keep_overflow, self.overflow_weight, 0.0)))

    def _overflow_sum(self, values):
        """(E, ...) -> (N, ...): the overflow edges' values added into their receivers."""
        return edge_add(values, self.overflow_receiver, self.agents)

    def degrees(self) -> Float[Array, " N"]:
        """D_i = sum_j a_ij + b_i."""
        d = lead_sum(self.weights, (1,)) if self.slots else jnp.zeros_like(self.pinning)
        if self.n_overflow:
            d = d + self._overflow_sum(self.overflow_weight)
        return d + self.pinning

    def leader_reaches_all(self) -> Array:
        """graph.leader_reaches_all of this team's graph (an edge: a weight > 0), from its
        slots and overflow edges: O(N K + E) a round instead of O(N^2). A team whose in-edges
        did not all fit the layout is invalid whatever this says."""
        edge, extra = self.weights > 0, self.overflow_weight > 0

        def one_hop(state):
            reached, _ = state
            grown = reached | jnp.any(edge & reached[self.neighbours], axis=1)
            if self.n_overflow:
                grown = grown.at[self.overflow_receiver].max(extra & reached[self.overflow_source])
            return grown, jnp.any(grown != reached)

        reached, _ = lax.while_loop(lambda state: state[1], one_hop,
                                    (self.pinning > 0, jnp.array(True)))
        return jnp.all(reached)

    def received_now(self, x) -> Received:
        """What every follower receives of x (N, ...) over undelayed links."""
        now = x[None]
        return Received(
            slots=history_take(now, jnp.zeros_like(self.neighbours), self.neighbours),
            overflow=edge_take(now, jnp.zeros_like(self.overflow_source), self.overflow_source),
            mine=x,
            overflow_mine=edge_take(now, jnp.zeros_like(self.overflow_receiver),
                                    self.overflow_receiver))

    def neighbourhood_error(self, x: Float[Array, "N ..."], x0: Float[Array, ...]):
        """e_i = sum_j a_ij (x_j - x_i) + b_i (x0 - x_i)."""
        return self.neighbourhood_error_received(x, self.received_now(x), None, x0=x0)

    def neighbourhood_error_received(self, own, received: Received, x0_at, *, x0=None):
        """As Topology's, with ``received`` (:class:`Received`) what follower i holds of its
        neighbours and of itself; ``x0_at`` (N, ...) the leader as each follower receives it
        (None: ``x0``, the undelayed leader state)."""
        extra = own.ndim - self.pinning.ndim
        a = _expand(self.weights, 2, extra)
        b = _expand(self.pinning, 1, extra)
        mine = received.mine
        e = _sum([a[:, k] * (received.slots[:, k] - mine) for k in range(self.slots)], own)
        if self.n_overflow:
            w = _expand(self.overflow_weight, 1, extra)
            e = e + self._overflow_sum(w * (received.overflow - received.overflow_mine))
        leader = x0 if x0_at is None else x0_at
        return e + b * (leader - mine)

    def neighbour_sum(self, w: Float[Array, "N ..."]):
        """sum_{j != i} a_ij w_j."""
        return self.neighbour_sum_received(self.received_now(w))

    def neighbour_sum_received(self, received: Received):
        """sum over the in-edges of a_ij times what was received over them."""
        like = received.slots[:, 0] if self.slots else self._overflow_sum(received.overflow)
        extra = like.ndim - self.pinning.ndim
        a = _expand(self.weights, 2, extra)
        total = _sum([a[:, k] * received.slots[:, k] for k in range(self.slots)], like)
        if self.n_overflow:
            w = _expand(self.overflow_weight, 1, extra)
            total = total + self._overflow_sum(w * received.overflow)
        return total


class SwarmDelay(eqx.Module):
    """A LinkDelay in swarm form: delays of the slots (N, K), of each follower's own broadcast
    (the diagonal) and pin (N,), and of the overflow edges (E,)."""

    edges: Int[Array, "N K"]
    own: Int[Array, " N"]
    pin: Int[Array, " N"]
    overflow: Int[Array, " E"]
    max_delay: int = eqx.field(static=True)


# --------------------------------------------------------------- from the dense form


OVERFLOW_MULTIPLE = 8
"""An overflow list is rounded up to a multiple of this (fewer distinct programs)."""


def in_degrees(adjacency) -> np.ndarray:
    """(..., N): off-diagonal in-edges (any nonzero weight, NaN included) of a concrete
    adjacency (..., N, N)."""
    a = np.asarray(adjacency)
    n = a.shape[-1]
    return ((a != 0) & ~np.eye(n, dtype=bool)).sum(-1)


def overflow_edges(adjacency, slots: int) -> int:
    """The largest number of in-edges beyond the first ``slots`` of each follower, summed over
    a team's followers, of any team of a concrete adjacency (..., N, N)."""
    degrees = in_degrees(adjacency).reshape(-1, np.shape(adjacency)[-1])
    return int(np.maximum(degrees - slots, 0).sum(axis=1).max(initial=0))


def rounded_overflow(edges: int) -> int:
    """``edges`` rounded up to OVERFLOW_MULTIPLE."""
    return -(-edges // OVERFLOW_MULTIPLE) * OVERFLOW_MULTIPLE


def graph_layout(adjacency) -> tuple[int, int]:
    """(K slots, E overflow edges) for a concrete batch adjacency (B, N, N): every in-edge in
    a slot, K = the largest in-degree of any follower of any team, E = 0.

    Why no overflow edges by default: a team's results must not depend on the batch it is
    simulated in (the chunk size, the device count, the other runs of a study chunk). Where
    the split between slots and overflow edges falls changes how a follower's neighbour sum
    is rounded (an overflow term is a product added later; a slot term is fused into the
    running sum), so a split chosen per batch gave a run other bits in another chunk. Extra
    slots are exact: an unused slot adds 0 x (a finite value), so K itself may follow the
    batch. Measured at 100 followers (a graph per team, docs/performance.md): all slots run
    at 0.95x-1.07x the best split's speed on one device, 0.80x on both cores (the padded
    slots' gathers). A graph in which a few followers hear many others pays every follower
    the largest in-degree; ``simulate_chunk(layout=(K, E, False))`` still takes a split."""
    return int(in_degrees(adjacency).max(initial=0)), 0


def _ranked(adjacency: Float[Array, "N N"], count: int):
    """(order (N, count'), used (N, count'), edges ()), count' = min(count, N): the first count'
    of each follower's in-neighbours in increasing index, then of the others in increasing
    index; ``used`` marks the real in-edges among them, ``edges`` counts all of them.

    A top-k of distinct scores rather than a sort of each row (the same order): XLA's CPU sort
    of a chunk's (B, N, N) rows took 1.65 s for 256 teams of 300 followers, more than their
    650 samples of simulation, and lax.top_k 0.12 s."""
    n = adjacency.shape[0]
    j = jnp.arange(n)
    has = (adjacency != 0) & (j[None, :] != j[:, None])
    count = min(count, n)
    if count == 0:
        order = jnp.zeros((n, 0), jnp.int32)
    else:  # scores up to 2N: exact in float32 (lax.top_k's fast path on the CPU)
        score = jnp.where(has, 2 * n - j[None, :], n - j[None, :]).astype(jnp.float32)
        order = lax.top_k(score, count)[1]
    return order, jnp.take_along_axis(has, order, axis=1), jnp.sum(has)


class EdgePlacement(eqx.Module):
    """Where each in-edge of one team went: slot order (N, K) and the overflow edges
    (receiver, source) (E,); ``lost``: the number of in-edges that did not fit (0 when the
    layout came from :func:`graph_layout` of a batch holding this team)."""

    order: Array
    slot_used: Array
    overflow_receiver: Array
    overflow_source: Array
    overflow_used: Array
    lost: Array


def place_edges(adjacency: Float[Array, "N N"], slots: int, overflow: int) -> EdgePlacement:
    n = adjacency.shape[0]
    if not overflow:  # every in-edge in a slot (graph_layout): only the first K are ranked
        order, used, edges = _ranked(adjacency, slots)
        none = jnp.zeros((0,), jnp.int32)
        return EdgePlacement(order=order, slot_used=used, overflow_receiver=none,
                             overflow_source=none, overflow_used=jnp.zeros((0,), bool),
                             lost=edges - jnp.sum(used))
    order, used, _ = _ranked(adjacency, n)
    rest_used = used[:, slots:].reshape(-1)  # the in-edges beyond the slots, row-major
    rest_src = order[:, slots:].reshape(-1)
    rest_dst = jnp.repeat(jnp.arange(n), n - slots)
    pick = jnp.argsort(~rest_used, stable=True)[:overflow]  # the real ones first, in order
    ov_used = rest_used[pick]
    return EdgePlacement(order=order[:, :slots], slot_used=used[:, :slots],
                         overflow_receiver=jnp.where(ov_used, rest_dst[pick], 0),
                         overflow_source=jnp.where(ov_used, rest_src[pick], 0),
                         overflow_used=ov_used,
                         lost=jnp.sum(rest_used) - jnp.sum(ov_used))


def swarm_graph(topology: Topology, slots: int, overflow: int,
                placed: EdgePlacement | None = None) -> tuple[SwarmGraph, EdgePlacement]:
    """One team's Topology in swarm form, and where its edges went. ``placed``: a placement
    computed for another team with the same in-edges (a shared graph's team 0,
    swarm.run_swarm), used as it is; its ``lost`` is that team's."""
    a = topology.adjacency
    n = a.shape[0]
    if placed is None:
        placed = place_edges(a, slots, overflow)
    own = jnp.arange(n, dtype=jnp.int32)
    slot_used = placed.slot_used
    graph = SwarmGraph(
        neighbours=jnp.where(slot_used, placed.order, own[:, None]).astype(jnp.int32),
        weights=jnp.where(slot_used, jnp.take_along_axis(a, placed.order, axis=1), 0.0),
        pinning=topology.pinning, self_index=own,
        overflow_source=placed.overflow_source.astype(jnp.int32),
        overflow_receiver=placed.overflow_receiver.astype(jnp.int32),
        overflow_weight=jnp.where(placed.overflow_used,
                                  a[placed.overflow_receiver, placed.overflow_source], 0.0),
        dropout=topology.dropout, drops=topology.drops)
    return graph, placed


def swarm_link_lanes(lanes: Array, placed: EdgePlacement) -> tuple[Array, Array]:
    """Link random-stream lanes (2, N, N + 1) -> ((2, N, K + 1) slots then pin, (2, E)
    overflow edges): every link keeps its own draws."""
    n = placed.order.shape[0]
    order = jnp.broadcast_to(placed.order[None], (2,) + placed.order.shape)
    slots = jnp.take_along_axis(lanes[:, :, :n], order, axis=2)
    return (jnp.concatenate([slots, lanes[:, :, n:]], axis=2),
            lanes[:, placed.overflow_receiver, placed.overflow_source])


def swarm_delay(delay: LinkDelay, placed: EdgePlacement) -> SwarmDelay:
    d = delay.samples
    n = placed.order.shape[0]
    return SwarmDelay(edges=jnp.take_along_axis(d[:, :n], placed.order, axis=1),
                      own=jnp.diagonal(d[:, :n]), pin=d[:, n],
                      overflow=d[placed.overflow_receiver, placed.overflow_source],
                      max_delay=delay.max_delay)
