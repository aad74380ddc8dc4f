"""How per-team code reduces over, and gathers along, the agent (follower) axis.

The engine runs the same per-team code in two layouts (docs/performance.md):

- **unrolled** (the 'elements' and 'vmap' paths): the code sees the whole team, arrays with a
  leading follower axis N, and reduces over it with unrolled folds (:mod:`._lanes`);
- **swarm** (``engine/swarm.py``): the code is traced for *one representative follower*
  (N = 1) and evaluated with every per-follower scalar held as an (N, B) array (followers x
  teams), so the program does not grow with N. A reduction over the team's followers or a
  read of a neighbour's value cannot be written as ordinary code on a 1-follower trace, so it
  is written as one of the two primitives below, which only the swarm evaluator implements
  (by reducing or gathering along the agent axis of its (N, B) arrays).

:class:`UnrolledAgents` and :class:`SwarmAgents` are the two strategies, chosen by the engine
(``Prepared.agents``); code that reduces over followers calls ``agents.sum / max / all / any``
and ``agents.count`` instead of folding axis 0 itself.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.extend as jex
import jax.numpy as jnp

from ._lanes import lead_all, lead_any, lead_max, lead_sum

# ------------------------------------------------------------------------------- primitives

agent_reduce_p = jex.core.Primitive("mowr_agent_reduce")
"""``agent_reduce(a, op)``: a (A, *e) -> (*e), reduced over the agent axis with ``op`` in
sum, max, all, any. In a swarm trace A = 1 stands for all N followers."""

history_take_p = jex.core.Primitive("mowr_history_take")
"""``history_take(history, lag, index)``: history (H, A, *e) (H samples of every follower's
value, newest first), lag and index (A, K) int -> (A, K, *e) with
``out[i, k] = history[lag[i, k], index[i, k]]``: what follower i received over its slot k."""

edge_take_p = jex.core.Primitive("mowr_edge_take")
"""``edge_take(history, lag, index)``: history (H, A, *e), lag and index (E,) int -> (E, *e)
with ``out[e] = history[lag[e], index[e]]``: a team-level list of values, one per edge (the
swarm graph's overflow edges, :mod:`mowr_jax.engine.swarm_graph`)."""

edge_add_p = jex.core.Primitive("mowr_edge_add")
"""``edge_add(values, index, agents=A)``: values (E, *e), index (E,) int -> (A, *e), the sum of
the values of the edges into each follower (added in edge order)."""

def _reduce_abstract(a, *, op):
    return jax.core.ShapedArray(a.shape[1:], a.dtype)


def _reduce_impl(a, *, op):
    return {"sum": jnp.sum, "max": jnp.max, "all": jnp.all, "any": jnp.any}[op](a, axis=0)


def _take_abstract(history, lag, index):
    if lag.shape != index.shape or len(index.shape) != 2 or history.shape[1] != index.shape[0]:
        raise ValueError(f"history_take: history (H, A, ...) with lag and index (A, K), got "
                         f"{history.shape}, {lag.shape}, {index.shape}")
    return jax.core.ShapedArray(index.shape + history.shape[2:], history.dtype)


def _take_impl(history, lag, index):
    return history[lag, index]


def _edge_take_abstract(history, lag, index):
    if lag.shape != index.shape or len(index.shape) != 1:
        raise ValueError(f"edge_take: lag and index (E,), got {lag.shape}, {index.shape}")
    return jax.core.ShapedArray(index.shape + history.shape[2:], history.dtype)


def _edge_take_impl(history, lag, index):
    return history[lag, index]


def _edge_add_abstract(values, index, *, agents):
    return jax.core.ShapedArray((agents,) + values.shape[1:], values.dtype)


def _edge_add_impl(values, index, *, agents):
    return jnp.zeros((agents,) + values.shape[1:], values.dtype).at[index].add(values)


edge_take_p.def_abstract_eval(_edge_take_abstract)
edge_take_p.def_impl(_edge_take_impl)
edge_add_p.def_abstract_eval(_edge_add_abstract)
edge_add_p.def_impl(_edge_add_impl)
agent_reduce_p.def_abstract_eval(_reduce_abstract)
agent_reduce_p.def_impl(_reduce_impl)
history_take_p.def_abstract_eval(_take_abstract)
history_take_p.def_impl(_take_impl)


def history_take(history, lag, index):
    """See :data:`history_take_p`."""
    return history_take_p.bind(jnp.asarray(history), jnp.asarray(lag, jnp.int32),
                               jnp.asarray(index, jnp.int32))


def edge_take(history, lag, index):
    """See :data:`edge_take_p`."""
    return edge_take_p.bind(jnp.asarray(history), jnp.asarray(lag, jnp.int32),
                            jnp.asarray(index, jnp.int32))


def edge_add(values, index, agents: int):
    """See :data:`edge_add_p`."""
    return edge_add_p.bind(jnp.asarray(values), jnp.asarray(index, jnp.int32),
                           agents=int(agents))


# ------------------------------------------------------------------------------- strategies


@dataclasses.dataclass(frozen=True)
class UnrolledAgents:
    """The agent axis is axis 0 of the per-team arrays: reductions are unrolled folds (the
    order of :mod:`._lanes`, so a fold over (1, 2) then over 0 is the fold over (0, 1, 2))."""

    def sum(self, a):
        return lead_sum(a, (0,))

    def max(self, a):
        return lead_max(a, (0,))

    def all(self, a):
        return lead_all(a, (0,))

    def any(self, a):
        return lead_any(a, (0,))

    def count(self, a) -> int:
        """Number of followers (static)."""
        return a.shape[0]


@dataclasses.dataclass(frozen=True)
class SwarmAgents:
    """The code is traced for one follower standing for all ``n``: reductions are
    :data:`agent_reduce_p`, evaluated along the agent axis by the swarm evaluator."""

    n: int

    def sum(self, a):
        return agent_reduce_p.bind(a, op="sum")

    def max(self, a):
        return agent_reduce_p.bind(a, op="max")

    def all(self, a):
        return agent_reduce_p.bind(a, op="all")

    def any(self, a):
        return agent_reduce_p.bind(a, op="any")

    def count(self, a) -> int:
        return self.n


UNROLLED = UnrolledAgents()
