"""The swarm layout's time loop as one native CPU kernel (``SimConfig(kernel=...)``).

The swarm layout (swarm.py) evaluates one follower's step with every per-follower scalar an
(N, B) array; its agent-axis primitives (``history_take``, ``edge_take``, ``edge_add``,
``agent_reduce``) become gathers, scatters and reductions of XLA. For the native kernel the same
evaluation is traced on one block of LANES teams with those primitives written as the markers
below instead, whose only use is to be read by the generator (native_swarm_codegen.py): no
lowering, no value. The kernel is then built, called and differentiated exactly as the
elements layout's (native.py: the derivatives are the XLA loop's).
"""

from __future__ import annotations

import functools

import jax
import jax.extend as jex
import jax.numpy as jnp
import numpy as np

from . import native
from .native_swarm_codegen import swarm_kernel_source
from .swarm import _agent_array, _team_array

EDGE_LOOP = True
"""The kernel loops over a layout's overflow edges (one copy of their code, whatever E) instead
of repeating their terms E times (the same operations in the same order: the same bits,
tests/test_native_swarm.py)."""

take_p = jex.core.Primitive("mowr_native_take")
"""``take(*tables, lag, index, depth=H)``: H (N, L) tables (newest first), lag and index (N, L),
(N, 1) or () int32 -> (N, L): ``out[a, l] = tables[lag[a, l]][index[a, l], l]``."""

edge_take_p = jex.core.Primitive("mowr_native_edge_take")
"""``edge_take(*tables, lag, index, depth=H)``: lag and index (L,) -> (L,), one edge's value;
or, traced for the edge loop, (E, 1, L) -> (E, 1, L), every edge's."""

reduce_p = jex.core.Primitive("mowr_native_reduce")
"""``reduce(x, op)``: (N, L) -> (L,) over the followers (sum, max, all, any)."""

edge_add_p = jex.core.Primitive("mowr_native_edge_add")
"""``edge_add(*values, *index, n=N)``: E (L,) values and E (L,) receivers -> (N, L), each
follower's sum of the values of its edges, in edge order; or, traced for the edge loop, one
(E, 1, L) value and one (E, 1, L) receiver array -> (N, L)."""

take_p.def_abstract_eval(lambda *ops, depth: jax.core.ShapedArray(ops[0].shape, ops[0].dtype))
edge_take_p.def_abstract_eval(
    lambda *ops, depth: jax.core.ShapedArray(ops[-1].shape, ops[0].dtype))
reduce_p.def_abstract_eval(lambda x, *, op: jax.core.ShapedArray(x.shape[1:], x.dtype))
edge_add_p.def_abstract_eval(
    lambda *ops, n: jax.core.ShapedArray((n,) + ops[0].shape[-1:], ops[0].dtype))


def _index(e):
    return jnp.asarray(e).astype(jnp.int32)


def _take(prim, params, ops, *, n, lanes):
    history, lag, index = ops
    depth, slots = history.shape[0], index.shape[1]
    out = np.empty((1, slots) + history.shape[2:], dtype=object)
    for k in range(slots):
        lag_k = _index(lag[0, k]) if depth > 1 else jnp.int32(0)
        for idx in np.ndindex(history.shape[2:]):
            tables = [_agent_array(history[(h, 0) + idx], n, lanes) for h in range(depth)]
            out[(0, k) + idx] = take_p.bind(*tables, lag_k, _index(index[0, k]), depth=depth)
    return [out]


def _edge_value(e, lanes: int, edges: int | None):
    """An element of an edge-axis operand: (L,) for the unrolled trace (``edges`` None), every
    edge's (E, 1, L) for the edge loop's."""
    if edges is None:
        return _team_array(e, lanes)
    a = jnp.asarray(e)
    return a if a.ndim == 3 else jnp.broadcast_to(_team_array(a, lanes), (edges, 1, lanes))


def _edge_take(prim, params, ops, *, n, lanes, edges=None):
    history, lag, index = ops
    depth, count = history.shape[0], index.shape[0]
    out = np.empty((count,) + history.shape[2:], dtype=object)
    for e in range(count):
        lag_e = _edge_value(_index(lag[e]), lanes, edges) if depth > 1 else jnp.int32(0)
        index_e = _edge_value(_index(index[e]), lanes, edges)
        for idx in np.ndindex(history.shape[2:]):
            tables = [_agent_array(history[(h, 0) + idx], n, lanes) for h in range(depth)]
            out[(e,) + idx] = edge_take_p.bind(*tables, lag_e, index_e, depth=depth)
    return [out]


def _edge_add(prim, params, ops, *, n, lanes, edges=None):
    values, index = ops
    count = index.shape[0]
    out = np.empty((1,) + values.shape[1:], dtype=object)
    receivers = [_edge_value(_index(index[e]), lanes, edges) for e in range(count)]
    for idx in np.ndindex(values.shape[1:]):
        if not count:
            out[(0,) + idx] = jnp.zeros((n, lanes), jnp.float32)
            continue
        dtype = jnp.result_type(*[jnp.asarray(values[(e,) + idx]).dtype for e in range(count)])
        vals = [_edge_value(values[(e,) + idx], lanes, edges).astype(dtype)
                for e in range(count)]
        out[(0,) + idx] = edge_add_p.bind(*vals, *receivers, n=n)
    return [out]


def _reduce(prim, params, ops, *, n, lanes):
    x = ops[0]
    out = np.empty(x.shape[1:], dtype=object)
    for idx in np.ndindex(out.shape):
        out[idx] = reduce_p.bind(_agent_array(x[(0,) + idx], n, lanes), op=params["op"])
    return [out]


def handlers(n: int, lanes: int, edges: int | None = None) -> dict:
    """The swarm evaluator's handlers of the agent-axis primitives, as markers for the
    generator (for a trace on (n, lanes) blocks). ``edges``: the trace is the edge loop's (see
    :func:`build`), on a team of one overflow edge whose edge-axis elements hold all ``edges``
    as (edges, 1, lanes) arrays."""
    edge = {"edges": edges}
    return {name: functools.partial(fn, n=n, lanes=lanes, **kw) for name, fn, kw in (
        ("mowr_agent_reduce", _reduce, {}), ("mowr_history_take", _take, {}),
        ("mowr_edge_take", _edge_take, edge), ("mowr_edge_add", _edge_add, edge))}


def _block_shape(x, lanes: int) -> tuple:
    """(n, 1) shared inputs as they are; (n, B), (E, 1, B) and (B,) ones as one block of
    lanes."""
    return x.shape if x.ndim == 2 and x.shape[1] == 1 else x.shape[:-1] + (lanes,)


def build(step, params: list, carry: list, n_steps: int, every: int, *, n: int, make_step,
          edge_params=None, background: bool = False):
    """native.build for the swarm layout: returns ``call(params, carry) -> (carry, obs rows)``
    on the real batch.

    ``params``, ``carry``: flat lists of (n, B) per-follower, (n, 1) shared per-follower
    (parameters only) and (B,) team-level arrays. ``make_step(lanes)`` gives the step of a
    block, ``(params, carry, k) -> (carry, obs)`` on lists of (n, lanes), (n, 1) and (lanes,)
    values, with the marker handlers; ``step`` (the XLA loop's) is not traced.

    ``edge_params`` (the edge loop): a function from ``params`` to the kernel's parameters, in
    which the E (B,) elements of each edge-axis value are one (E, 1, B) array, and
    ``make_step`` traces the step of a team of one overflow edge on those: the generated code
    then loops over the edges instead of repeating the step's edge terms E times
    (native_swarm_codegen.py)."""
    edge_params = edge_params or list
    call = native.build(step, edge_params(params), carry, n_steps, every, block_step=make_step,
                        block_shape=_block_shape, background=background,
                        generate=lambda closed, n_params, n_obs: swarm_kernel_source(
                            closed, n_params, n_obs, n, native.SYMBOL))
    return lambda p, c: call(edge_params(p), c)
