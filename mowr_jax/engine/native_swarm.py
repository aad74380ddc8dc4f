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

from . import native, native_build
from .native_codegen import lanes_for
from .native_swarm_codegen import swarm_kernel_source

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


def _agent(e, n: int, lanes: int):
    a = jnp.asarray(e)
    return a if a.shape == (n, lanes) else jnp.broadcast_to(a, (n, lanes))


def _team(e, lanes: int):
    a = jnp.asarray(e)
    if a.ndim == 2:
        raise ValueError("swarm layout: a per-follower value where an edge list's team-level "
                         "value was expected (engine/swarm_graph.py)")
    return jnp.broadcast_to(a, (lanes,))


def _index(e):
    return jnp.asarray(e).astype(jnp.int32)


def _take(prim, params, ops, *, n, lanes):
    history, lag, index = ops
    depth, slots = history.shape[0], index.shape[1]
    out = np.empty((1, slots) + history.shape[2:], dtype=object)
    for k in range(slots):
        lag_k = _index(lag[0, k]) if depth > 1 else jnp.int32(0)
        for idx in np.ndindex(history.shape[2:]):
            tables = [_agent(history[(h, 0) + idx], n, lanes) for h in range(depth)]
            out[(0, k) + idx] = take_p.bind(*tables, lag_k, _index(index[0, k]), depth=depth)
    return [out]


def _edge_take(prim, params, ops, *, n, lanes):
    history, lag, index = ops
    depth, edges = history.shape[0], index.shape[0]
    out = np.empty((edges,) + history.shape[2:], dtype=object)
    for e in range(edges):
        lag_e = _team(_index(lag[e]), lanes) if depth > 1 else jnp.int32(0)
        index_e = _team(_index(index[e]), lanes)
        for idx in np.ndindex(history.shape[2:]):
            tables = [_agent(history[(h, 0) + idx], n, lanes) for h in range(depth)]
            out[(e,) + idx] = edge_take_p.bind(*tables, lag_e, index_e, depth=depth)
    return [out]


def _edge_add(prim, params, ops, *, n, lanes):
    values, index = ops
    edges = index.shape[0]
    out = np.empty((1,) + values.shape[1:], dtype=object)
    receivers = [_team(_index(index[e]), lanes) for e in range(edges)]
    for idx in np.ndindex(values.shape[1:]):
        if not edges:
            out[(0,) + idx] = jnp.zeros((n, lanes), jnp.float32)
            continue
        dtype = jnp.result_type(*[jnp.asarray(values[(e,) + idx]).dtype for e in range(edges)])
        vals = [_team(values[(e,) + idx], lanes).astype(dtype) for e in range(edges)]
        out[(0,) + idx] = edge_add_p.bind(*vals, *receivers, n=n)
    return [out]


def _reduce(prim, params, ops, *, n, lanes):
    x = ops[0]
    out = np.empty(x.shape[1:], dtype=object)
    for idx in np.ndindex(out.shape):
        out[idx] = reduce_p.bind(_agent(x[(0,) + idx], n, lanes), op=params["op"])
    return [out]


def handlers(n: int, lanes: int) -> dict:
    """The swarm evaluator's handlers of the agent-axis primitives, as markers for the
    generator (for a trace on (n, lanes) blocks)."""
    return {name: functools.partial(fn, n=n, lanes=lanes) for name, fn in (
        ("mowr_agent_reduce", _reduce), ("mowr_history_take", _take),
        ("mowr_edge_take", _edge_take), ("mowr_edge_add", _edge_add))}


def build(step, params: list, carry: list, n_steps: int, every: int, *, n: int,
          make_step):
    """Trace the swarm step on one block, generate, compile and register its kernel; returns
    ``call(params, carry) -> (carry, obs rows)`` on the real batch.

    ``params``, ``carry``: flat lists of (n, B) per-follower, (n, 1) shared per-follower
    (parameters only) and (B,) team-level arrays. ``make_step(lanes)`` gives the step of a
    block, ``(params, carry, k) -> (carry, obs)`` on lists of (n, lanes), (n, 1) and (lanes,)
    values, with the marker handlers; ``step`` (the XLA loop's) is not traced here."""
    del step
    n_params = len(params)
    lanes = lanes_for([x.dtype for x in list(params) + list(carry)])

    def block_shape(x):
        return x.shape if x.ndim == 2 and x.shape[1] == 1 else x.shape[:-1] + (lanes,)

    avals = [jax.ShapeDtypeStruct(block_shape(x), x.dtype) for x in list(params) + list(carry)]
    block_step = make_step(lanes)
    n_obs, obs_shapes = [], []

    def flat(*a):
        new, obs = block_step(list(a[:n_params]), list(a[n_params:-1]), a[-1])
        n_obs.append(len(obs))
        obs_shapes[:] = [o.shape for o in obs]
        return list(new) + list(obs)

    closed = jax.make_jaxpr(flat)(*avals, jax.ShapeDtypeStruct((), jnp.int32))
    obs_dtypes = [v.aval.dtype for v in closed.jaxpr.outvars[len(carry):]]
    source, ops = swarm_kernel_source(closed, n_params, n_obs[0], n, native.SYMBOL)
    kernel_id = native_build.load_kernel(source, native.SYMBOL)
    native.last_kernel.clear()
    native.last_kernel.update(id=kernel_id, lanes=lanes, operations=ops)
    shared = [x.ndim == 2 and x.shape[1] == 1 for x in params] + [False] * len(carry)

    def call(p, c):
        real = c[0].shape[-1]
        batch = -(-real // lanes) * lanes  # whole blocks: pad by repeating the last team
        pad_width = lambda x: [(0, 0)] * (x.ndim - 1) + [(0, batch - real)]
        ins = [x if s or batch == real else jnp.pad(x, pad_width(x), mode="edge")
               for x, s in zip(list(p) + list(c), shared)]
        out_types = [jax.ShapeDtypeStruct(x.shape[:-1] + (batch,), native._as_kernel_dtype(x).dtype)
                     for x in c]
        if every:
            out_types += [jax.ShapeDtypeStruct((n_steps // every,) + tuple(s[:-1]) + (batch,),
                                               jnp.int32 if d == jnp.bool_ else d)
                          for s, d in zip(obs_shapes, obs_dtypes)]
        outs = jax.ffi.ffi_call(native_build.TARGET, out_types)(
            *[native._as_kernel_dtype(x) for x in ins],
            kernel=np.int64(kernel_id), batch=np.int64(batch), n_steps=np.int64(n_steps),
            every=np.int64(every),
            lanes=np.int64(lanes), threads=np.int64(native.threads()))
        types = [x.dtype for x in c] + (obs_dtypes if every else [])
        outs = [(o != 0 if d == jnp.bool_ else o)[..., :real] for o, d in zip(outs, types)]
        return outs[:len(c)], (outs[len(c):] if every else None)

    return call
