"""Run a per-team function on a batch as "one array per scalar": the fast CPU layout.

Why. The models, controllers and observers are written for one team with natural small arrays
((N, rho, C) states, 3x3 matrices). Batched with ``vmap`` (or with a trailing team axis), XLA's
CPU backend turns the stacks, slices, small reductions and broadcasts of such code into dozens of
separate, partly scalar loops per time step, recomputing shared terms inside broadcasts; the
measured result was ~1e6 team-steps/s, ~100x below what the arithmetic needs. The fast form is the
one the performance notes describe: every per-team scalar its own (B,) array, every operation
elementwise on those arrays, so XLA fuses a whole time step into a few vectorised loops.

How. :func:`scalarize` traces the per-team function to a jaxpr once (shapes without the team
axis) and evaluates that jaxpr with each per-team array represented as a numpy *object* array of
(B,) JAX arrays, one per element. Structural primitives (broadcast, reshape, slice, concatenate,
transpose, squeeze) then only rearrange references, at no run-time cost; elementwise primitives
are bound once per element on (B,) arrays; reductions and small dot products are unrolled into
elementwise adds. The emitted program is ordinary JAX, so ``jit``, ``grad`` and ``shard_map``
apply to it as usual. Only the primitives that the engine's step uses are supported; anything
else raises ``NotImplementedError`` naming the primitive.
"""

from __future__ import annotations

import functools
import operator

import jax
import jax.extend as jex
import jax.numpy as jnp
import numpy as np
from jax import lax

# ---------------------------------------------------------------- per-team <-> object arrays


def to_elements(leaf) -> np.ndarray:
    """(*shape, B) batch-last array -> object array (*shape) of (B,) arrays."""
    out = np.empty(leaf.shape[:-1], dtype=object)
    for idx in np.ndindex(out.shape):
        out[idx] = leaf[idx]
    return out


def from_elements(elems: np.ndarray, batch: int, dtype) -> jax.Array:
    """Object array (*shape) of (B,) or () arrays -> (*shape, B) array."""
    flat = [jnp.broadcast_to(jnp.asarray(e, dtype), (batch,)) for e in elems.reshape(-1)]
    if not flat:
        return jnp.zeros(elems.shape + (batch,), dtype)
    return jnp.stack(flat, axis=0).reshape(elems.shape + (batch,))


def flatten_elements(tree):
    """A batch-last pytree -> (flat list of (B,) arrays, rebuild function)."""
    leaves, treedef = jax.tree_util.tree_flatten(tree)
    shapes = [leaf.shape[:-1] for leaf in leaves]
    flat = [leaf[idx] for leaf in leaves for idx in np.ndindex(leaf.shape[:-1])]

    def rebuild(flat_list):
        out, pos = [], 0
        for shape in shapes:
            n = int(np.prod(shape, dtype=int))
            elems = np.empty(n, dtype=object)
            for i in range(n):
                elems[i] = flat_list[pos + i]
            out.append(elems.reshape(shape))
            pos += n
        return jax.tree_util.tree_unflatten(treedef, out)

    return flat, rebuild


def element_tree_to_flat(tree, batch: int, dtypes):
    """Pytree of object arrays -> flat list of (B,) arrays (the scan carry form)."""
    flat = []
    for elems, dtype in zip(jax.tree_util.tree_leaves(tree, is_leaf=_is_elems), dtypes):
        for e in np.asarray(elems, dtype=object).reshape(-1):
            flat.append(jnp.broadcast_to(jnp.asarray(e, dtype), (batch,)))
    return flat


def _is_elems(x) -> bool:
    return isinstance(x, np.ndarray) and x.dtype == object


# ---------------------------------------------------------------------------- the evaluator

_ELEMENTWISE = {
    "add", "sub", "mul", "div", "rem", "pow", "max", "min", "neg", "sign", "abs", "sqrt", "rsqrt",
    "exp", "exp2", "log", "log1p", "expm1", "sin", "cos", "tan", "tanh", "logistic", "atan2",
    "floor", "ceil", "round", "is_finite", "not", "and", "or", "xor", "eq", "ne", "lt", "le",
    "gt", "ge", "select_n", "convert_element_type", "integer_pow", "shift_right_logical",
    "shift_left", "shift_right_arithmetic", "clamp", "square", "erf", "nextafter", "cbrt",
    "copy", "copy_p", "stop_gradient", "reduce_precision",
}
_REDUCE = {"reduce_sum": operator.add, "reduce_max": "max", "reduce_min": "min",
           "reduce_and": "and", "reduce_or": "or"}
_IDENTITY = {"optimization_barrier", "nonbatchable", "stop_gradient"}
_CALLS = {"pjit", "jit", "closed_call", "core_call", "remat", "checkpoint", "custom_jvp_call",
          "custom_vjp_call", "custom_vjp_call_jaxpr"}


def _bind(prim, params, elems):
    """Bind an elementwise primitive on per-element operands ((B,) arrays or scalars)."""
    arrays = [jnp.asarray(e) for e in elems]
    sizes = {a.shape for a in arrays}
    if len(sizes) > 1:  # scalar (team-invariant) operands next to (B,) operands
        shape = max(sizes, key=len)
        arrays = [jnp.broadcast_to(a, shape) for a in arrays]
    out = prim.bind(*arrays, **params)
    return out


def _is_const(e) -> bool:
    return isinstance(e, (np.ndarray, np.generic))


def _simplify(name, elems):
    """Algebraic identities with constant operands (x*1, x*0, x+0, x-0, x/1), or None.

    The constant matrices of the models (rotations, wheel Jacobians) are mostly zeros and ones;
    folding them here removes about a third of the emitted operations. x*0 is folded to 0 for
    finite-valued kinematics constants, which drops NaN propagation through a structural zero
    only (a non-finite state is still caught by the engine's status checks on the state)."""
    if len(elems) != 2:
        return None
    a, b = elems
    ca, cb = _is_const(a), _is_const(b)
    if name == "mul":
        for x, c, is_c in ((a, b, cb), (b, a, ca)):
            if is_c and np.all(c == 1):
                return x
            if is_c and np.all(c == 0):
                return np.zeros((), dtype=np.asarray(c).dtype)
    if name == "add":
        for x, c, is_c in ((a, b, cb), (b, a, ca)):
            if is_c and np.all(c == 0):
                return x
    if name == "sub" and cb and np.all(b == 0):
        return a
    if name == "div" and cb and np.all(b == 1):
        return a
    return None


def _elementwise(prim, params, operands):
    operands = np.broadcast_arrays(*[np.asarray(o, dtype=object) for o in operands])
    shape = operands[0].shape
    out = np.empty(shape, dtype=object)
    for idx in np.ndindex(shape):
        elems = [o[idx] for o in operands]
        if all(_is_const(e) for e in elems):  # constant folding, in numpy, at trace time
            with jax.ensure_compile_time_eval():
                out[idx] = np.asarray(prim.bind(*[jnp.asarray(e) for e in elems], **params))
            continue
        simple = _simplify(prim.name, elems)
        out[idx] = _bind(prim, params, elems) if simple is None else simple
    return out


def _binary(name):
    return {"max": lax.max, "min": lax.min, "and": lax.bitwise_and,
            "or": lax.bitwise_or}[name] if isinstance(name, str) else name


def _reduce(op, operand: np.ndarray, axes) -> np.ndarray:
    f = _binary(op)

    def combine(a, b):
        a, b = jnp.asarray(a), jnp.asarray(b)
        if a.shape != b.shape:
            shape = max((a.shape, b.shape), key=len)
            a, b = jnp.broadcast_to(a, shape), jnp.broadcast_to(b, shape)
        return f(a, b)

    out = operand
    for axis in sorted(axes, reverse=True):
        moved = np.moveaxis(out, axis, 0)
        res = np.empty(moved.shape[1:], dtype=object)
        for idx in np.ndindex(res.shape):
            res[idx] = functools.reduce(combine, [moved[(i,) + idx] for i in range(moved.shape[0])])
        out = res
    return out


def _literal(value) -> np.ndarray:
    arr = np.asarray(value)
    out = np.empty(arr.shape, dtype=object)
    for idx in np.ndindex(arr.shape):
        out[idx] = np.asarray(arr[idx], dtype=arr.dtype)
    return out


def _const(value) -> np.ndarray:
    """A closed-over constant of the jaxpr: numpy elements (folded by XLA)."""
    return _literal(np.asarray(value))


def _structural(name, params, ops):
    x = ops[0]
    if name == "broadcast_in_dim":
        shape, dims = params["shape"], params["broadcast_dimensions"]
        expanded = x.reshape([x.shape[dims.index(d)] if d in dims else 1 for d in range(len(shape))])
        return np.broadcast_to(expanded, shape)
    if name == "reshape":
        return x.reshape(params["new_sizes"])
    if name == "squeeze":
        return np.squeeze(x, axis=tuple(params["dimensions"]))
    if name == "expand_dims":
        return np.expand_dims(x, axis=tuple(params["dimensions"]))
    if name == "slice":
        strides = params["strides"] or (1,) * x.ndim
        idx = tuple(slice(s, e, st) for s, e, st in zip(params["start_indices"],
                                                        params["limit_indices"], strides))
        return x[idx]
    if name in ("dynamic_slice", "dynamic_update_slice"):
        n_idx = x.ndim
        idx_ops = ops[1:] if name == "dynamic_slice" else ops[2:]
        starts = []
        for o in idx_ops[:n_idx]:
            v = o.reshape(-1)[0]
            if not _is_const(v):
                raise NotImplementedError(f"scalarize: {name} with a data-dependent index")
            starts.append(int(v))
        if name == "dynamic_slice":
            sizes = params["slice_sizes"]
            starts = [min(max(st, 0), dim - sz) for st, dim, sz in zip(starts, x.shape, sizes)]
            return x[tuple(slice(st, st + sz) for st, sz in zip(starts, sizes))]
        update = ops[1]
        starts = [min(max(st, 0), dim - sz) for st, dim, sz in zip(starts, x.shape, update.shape)]
        out = x.copy()
        out[tuple(slice(st, st + sz) for st, sz in zip(starts, update.shape))] = update
        return out
    if name == "concatenate":
        return np.concatenate(ops, axis=params["dimension"])
    if name == "stack":
        return np.stack(ops, axis=params["axis"])
    if name == "transpose":
        return np.transpose(x, params["permutation"])
    if name == "rev":
        return np.flip(x, axis=tuple(params["dimensions"]))
    if name == "split":
        sizes, axis = params["sizes"], params["axis"]
        return list(np.split(x, np.cumsum(sizes)[:-1], axis=axis))
    return None


def _dot_general(params, lhs, rhs):
    (lc, rc), (lb, rb) = params["dimension_numbers"]
    if lb or rb:
        raise NotImplementedError("scalarize: batched dot_general")
    lhs_free = [d for d in range(lhs.ndim) if d not in lc]
    rhs_free = [d for d in range(rhs.ndim) if d not in rc]
    lt = np.transpose(lhs, lhs_free + list(lc))
    rt = np.transpose(rhs, list(rc) + rhs_free)
    k = int(np.prod([lhs.shape[d] for d in lc], dtype=int))
    lt = lt.reshape(lt.shape[: len(lhs_free)] + (k,))
    rt = rt.reshape((k,) + rt.shape[len(rc):])
    out = np.empty(lt.shape[:-1] + rt.shape[1:], dtype=object)
    for i in np.ndindex(lt.shape[:-1]):
        for j in np.ndindex(rt.shape[1:]):
            terms = [jnp.asarray(lt[i + (m,)]) * jnp.asarray(rt[(m,) + j]) for m in range(k)]
            out[i + j] = functools.reduce(operator.add, terms)
    return out


def eval_jaxpr(jaxpr, consts, args):
    """Evaluate a jaxpr on object-array operands; returns a list of object arrays."""
    env = {}

    def read(v):
        if isinstance(v, jex.core.Literal):
            return _literal(v.val)
        return env[v]

    for v, c in zip(jaxpr.constvars, consts):
        env[v] = c if _is_elems(c) else _const(c)
    for v, a in zip(jaxpr.invars, args):
        env[v] = a
    for eqn in jaxpr.eqns:
        name = eqn.primitive.name
        ops = [read(v) for v in eqn.invars]
        if name in _ELEMENTWISE:
            outs = [_elementwise(eqn.primitive, eqn.params, ops)]
        elif name in _REDUCE:
            outs = [_reduce(_REDUCE[name], ops[0], eqn.params["axes"])]
        elif name in _CALLS:
            sub = (eqn.params.get("jaxpr") or eqn.params.get("call_jaxpr")
                   or eqn.params.get("fun_jaxpr"))
            sub_consts = getattr(sub, "consts", [])
            sub_jaxpr = getattr(sub, "jaxpr", sub)
            outs = eval_jaxpr(sub_jaxpr, sub_consts, ops)
        elif name in _IDENTITY:
            outs = ops
        elif name == "iota":
            shape, dim, dtype = eqn.params["shape"], eqn.params["dimension"], eqn.params["dtype"]
            grid = np.indices(shape)[dim].astype(np.dtype(dtype))
            outs = [_literal(grid)]
        elif name == "dot_general":
            outs = [_dot_general(eqn.params, *ops)]
        elif name in ("unvmap_any", "unvmap_all", "unvmap_max"):  # equinox loop internals
            op = {"unvmap_any": "or", "unvmap_all": "and", "unvmap_max": "max"}[name]
            x = ops[0]
            outs = [_reduce(op, x, tuple(range(x.ndim))) if x.ndim else x]
        elif name == "while":
            outs = _while(eqn.params, ops)
        elif name == "scan":
            outs = _scan(eqn.params, ops)
        else:
            res = _structural(name, eqn.params, ops)
            if res is None:
                raise NotImplementedError(f"scalarize: primitive {name!r} is not supported")
            outs = res if isinstance(res, list) else [res]
        if not eqn.primitive.multiple_results and name not in _CALLS and name not in (
                "split", "while", "scan", *_IDENTITY):
            outs = outs[:1]
        for v, o in zip(eqn.outvars, outs):
            env[v] = o
    return [read(v) for v in jaxpr.outvars]


def _while(params, ops):
    """Unroll a while loop whose condition folds to a constant (e.g. diffrax's loop over the
    stages of a Runge-Kutta step: a counter started and advanced by constants)."""
    nc, nb = params["cond_nconsts"], params["body_nconsts"]
    cond, body = params["cond_jaxpr"], params["body_jaxpr"]
    cconsts, bconsts, carry = ops[:nc], ops[nc:nc + nb], ops[nc + nb:]
    for _ in range(10_000):
        (pred,) = eval_jaxpr(cond.jaxpr, cond.consts, list(cconsts) + list(carry))
        value = pred.reshape(-1)[0] if pred.size == 1 else None
        if not _is_const(value):
            raise NotImplementedError("scalarize: while loop with a data-dependent condition")
        if not bool(value):
            return carry
        carry = eval_jaxpr(body.jaxpr, body.consts, list(bconsts) + list(carry))
    raise NotImplementedError("scalarize: while loop did not terminate in 10000 iterations")


def _scan(params, ops):
    """Unroll a scan of static length."""
    jaxpr, length = params["jaxpr"], params["length"]
    n_consts, n_carry = params["num_consts"], params["num_carry"]
    consts, carry, xs = ops[:n_consts], ops[n_consts:n_consts + n_carry], ops[n_consts + n_carry:]
    order = range(length - 1, -1, -1) if params["reverse"] else range(length)
    ys = {}
    for i in order:
        outs = eval_jaxpr(jaxpr.jaxpr, jaxpr.consts, list(consts) + list(carry) + [x[i] for x in xs])
        carry, ys[i] = outs[:n_carry], outs[n_carry:]
    stacked = [np.stack([ys[i][j] for i in range(length)]) for j in range(len(ys[0]))] \
        if length else []
    return list(carry) + stacked


def scalarize(fun, *example_args):
    """Trace `fun` on the per-team `example_args` (shapes without the team axis) and return
    ``run(*element_args) -> element outputs``, where every argument and output is a pytree of
    object arrays of (B,) arrays (see :func:`to_elements`)."""
    closed = jax.make_jaxpr(fun)(*example_args)
    out_tree = jax.tree_util.tree_structure(jax.eval_shape(fun, *example_args))

    def run(*element_args):
        flat = jax.tree_util.tree_leaves(element_args, is_leaf=_is_elems)
        outs = eval_jaxpr(closed.jaxpr, closed.consts, flat)
        return jax.tree_util.tree_unflatten(out_tree, outs)

    return run
