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

take_p = jex.core.Primitive("mowr_native_take")
"""``take(*tables, lag, index, depth=H)``: H (N, L) tables (newest first), lag and index (N, L),
(N, 1) or () int32 -> (N, L): ``out[a, l] = tables[lag[a, l]][index[a, l], l]``."""

edge_take_p = jex.core.Primitive("mowr_native_edge_take")
"""``edge_take(*tables, lag, index, depth=H)``: lag and index (L,) -> (L,), one edge's value."""

reduce_p = jex.core.Primitive("mowr_native_reduce")
"""``reduce(x, op)``: (N, L) -> (L,) over the followers (sum, max, all, any)."""

edge_add_p = jex.core.Primitive("mowr_native_edge_add")
"""``edge_add(*values, *index, n=N)``: E (L,) values and E (L,) receivers -> (N, L), each
follower's sum of the values of its edges, in edge order."""

take_p.def_abstract_eval(lambda *ops, depth: jax.core.ShapedArray(ops[0].shape, ops[0].dtype))
edge_take_p.def_abstract_eval(
    lambda *ops, depth: jax.core.ShapedArray(ops[0].shape[1:], ops[0].dtype))
reduce_p.def_abstract_eval(lambda x, *, op: jax.core.ShapedArray(x.shape[1:], x.dtype))
edge_add_p.def_abstract_eval(
    lambda *ops, n: jax.core.ShapedArray((n,) + ops[0].shape, ops[0].dtype))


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


def _edge_take(prim, params, ops, *, n, lanes):
    history, lag, index = ops
    depth, edges = history.shape[0], index.shape[0]
    out = np.empty((edges,) + history.shape[2:], dtype=object)
    for e in range(edges):
        lag_e = _team_array(_index(lag[e]), lanes) if depth > 1 else jnp.int32(0)
        index_e = _team_array(_index(index[e]), lanes)
        for idx in np.ndindex(history.shape[2:]):
            tables = [_agent_array(history[(h, 0) + idx], n, lanes) for h in range(depth)]
            out[(e,) + idx] = edge_take_p.bind(*tables, lag_e, index_e, depth=depth)
    return [out]


def _edge_add(prim, params, ops, *, n, lanes):
    values, index = ops
    edges = index.shape[0]
    out = np.empty((1,) + values.shape[1:], dtype=object)
    receivers = [_team_array(_index(index[e]), lanes) for e in range(edges)]
    for idx in np.ndindex(values.shape[1:]):
        if not edges:
            out[(0,) + idx] = jnp.zeros((n, lanes), jnp.float32)
            continue
        dtype = jnp.result_type(*[jnp.asarray(values[(e,) + idx]).dtype for e in range(edges)])
        vals = [_team_array(values[(e,) + idx], lanes).astype(dtype) for e in range(edges)]
        out[(0,) + idx] = edge_add_p.bind(*vals, *receivers, n=n)
    return [out]


def _reduce(prim, params, ops, *, n, lanes):
    x = ops[0]
    out = np.empty(x.shape[1:], dtype=object)
    for idx in np.ndindex(out.shape):
        out[idx] = reduce_p.bind(_agent_array(x[(0,) + idx], n, lanes), op=params["op"])
    return [out]


def handlers(n: int, lanes: int) -> dict:
    """The swarm evaluator's handlers of the agent-axis primitives, as markers for the
    generator (for a trace on (n, lanes) blocks)."""
    return {name: functools.partial(fn, n=n, lanes=lanes) for name, fn in (
        ("mowr_agent_reduce", _reduce), ("mowr_history_take", _take),
        ("mowr_edge_take", _edge_take), ("mowr_edge_add", _edge_add))}


def _block_shape(x, lanes: int) -> tuple:
    """(n, 1) shared inputs as they are; (n, B) and (B,) ones as one block of lanes."""
    return x.shape if x.ndim == 2 and x.shape[1] == 1 else x.shape[:-1] + (lanes,)


def build(step, params: list, carry: list, n_steps: int, every: int, *, n: int, make_step,
          background: bool = False):
    """native.build for the swarm layout: returns ``call(params, carry) -> (carry, obs rows)``
    on the real batch.

    ``params``, ``carry``: flat lists of (n, B) per-follower, (n, 1) shared per-follower
    (parameters only) and (B,) team-level arrays. ``make_step(lanes)`` gives the step of a
    block, ``(params, carry, k) -> (carry, obs)`` on lists of (n, lanes), (n, 1) and (lanes,)
    values, with the marker handlers; ``step`` (the XLA loop's) is not traced."""
    return native.build(step, params, carry, n_steps, every, block_step=make_step,
                        block_shape=_block_shape, background=background,
                        generate=lambda closed, n_params, n_obs: swarm_kernel_source(
                            closed, n_params, n_obs, n, native.SYMBOL))
