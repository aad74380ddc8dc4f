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
(B,) JAX arrays, one per element. Structural primitives (broadcast, slice, squeeze, stack,
concatenate, transpose) then only rearrange references, at no run-time cost; elementwise
primitives are bound once per element on (B,) arrays. The emitted program is ordinary JAX, so
``jit``, ``grad`` and ``shard_map`` apply to it as usual, and every value, NaN and inf included,
is what ``jax.vmap`` of the same function gives, but for the sums and products of a reduction or
a dot, which XLA may associate otherwise (rounding; tests/test_scalarize.py checks each
primitive, its gradients, and non-finite inputs).

Supported primitives: exactly :data:`SUPPORTED`: the ones the engine's configurations use
(recorded over every model, controller, observer, switching function, solver, feed, dtype,
disturbance family and dropout setting) and those ordinary JAX code of a user's own model
writes:
- the transcendental functions, ``x ** k``, ``clamp``, ``stop_gradient``;
- reshapes, flips, pads, tiles and splits, which rearrange references;
- ``dot_general`` and the reductions, evaluated as chains of elementwise operations in index
  order (:func:`_dot_general`, :func:`_reduce`);
- gathers, scatters (``x.at[i].set / add / ...``) and dynamic slices whose indices are known
  when the step is traced (:func:`_indexing`, engine/scalarize_indexing.py);
- ``lax.cond`` / ``switch`` (a select per element when the index depends on the state,
  :func:`_cond`) and ``lax.scan`` / ``fori_loop``, unrolled (:func:`_scan`).
Any other primitive whose operands are all constants (a model's matrix and its ``pinv``,
``inv`` or factorisation) is evaluated when the step is traced, as the vmapped program would
compute it on those constants (:func:`_folded`). Anything else, applied to values computed from
the state or the parameters (an index computed from the state included), is refused with an
:class:`UnsupportedPrimitive` naming the primitive, when the step is evaluated (at trace time:
nothing has been compiled or run). ``SimConfig(path='auto')`` then runs the step on the plain
vmapped path with a warning (engine/simulate.py). Adding a primitive means adding it to the
table of tests/test_scalarize.py too.

Custom derivatives on values computed from the state are refused (on constants they are
evaluated at trace time, and a constant has no derivative). A ``jax.custom_jvp`` /
``custom_vjp`` call would be evaluated by
inlining its body, and the emitted program would then be differentiated by autodiff of the body,
not by the rule (``mowr-jax tune`` differentiates through this program): wrong gradients with no
error. Keeping the rule would mean wrapping the scalarized body in a new custom_jvp whose rule is
the scalarized version of the original rule, reached through JAX-internal parameters of the call
primitives (``jvp_jaxpr_fun``, ``fwd``/``bwd`` thunks) whose form changes between JAX versions;
no engine configuration uses a custom derivative, so that fragile code would guard nothing. The
vmapped path keeps the rule.

Constant folding. Operations whose operands are all trace-time constants are evaluated at trace
time (same primitive, same values). With one constant operand, only identities that are exact for
every input, NaN and inf included, are applied: x * 1, x / 1, x - (+0) -> x, and x + 0 -> x,
which is XLA's own algebraic simplification (it differs from IEEE only in giving -0 for
-0 + (+0)), so the vmapped path folds it the same way. x * 0 is *not* folded: it is NaN for a
non-finite x. (Folding it to 0, as this module once did, made a NaN or inf in a state that meets
a structural zero of a model's matrix vanish from some results. Computing it costs one multiply
and one add per structural zero, and where the product sits inside a sum of products it changes
which products XLA contracts into FMAs: results of the `mecanum4` paper-Jacobian variant moved
by rounding (float64 metrics by ~2e-15 relative), every other configuration stayed
bit-identical.)
"""

from __future__ import annotations

import jax
import jax.extend as jex
import jax.numpy as jnp
import numpy as np
from jax import lax

from . import scalarize_indexing as indexing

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
    leaves = jax.tree_util.tree_leaves(tree)
    flat = [leaf[idx] for leaf in leaves for idx in np.ndindex(leaf.shape[:-1])]
    return flat, element_rebuild(tree)


def pack_leaves(tree):
    """A batch-last pytree -> ((rows, B) buffers, one per non-empty leaf, unpack): a leaf of
    shape (*shape, B) is its own buffer reshaped (no copy), its rows in row-major order, so
    :func:`buffer_rows` of the buffers is flatten_elements' list. ``unpack(buffers)`` gives the
    batch-last pytree back (empty leaves as zeros)."""
    leaves, treedef = jax.tree_util.tree_flatten(tree)
    buffers = [leaf.reshape(-1, leaf.shape[-1]) for leaf in leaves if leaf.size]

    def unpack(bufs):
        it, out = iter(bufs), []
        for leaf in leaves:
            if leaf.size:
                b = next(it)
                out.append(b.reshape(leaf.shape[:-1] + b.shape[-1:]))
            else:
                out.append(jnp.zeros(leaf.shape, leaf.dtype))
        return jax.tree_util.tree_unflatten(treedef, out)

    return buffers, unpack


def buffer_rows(buffers) -> list:
    """(rows, B) buffers -> the flat list of their (B,) rows, buffer by buffer."""
    return [b[r] for b in buffers for r in range(b.shape[0])]


def rows_to_buffers(rows, like) -> list:
    """The inverse of :func:`buffer_rows`: a flat list of (B,) rows stacked into buffers of the
    row counts of ``like``."""
    out, pos = [], 0
    for b in like:
        out.append(jnp.stack(rows[pos:pos + b.shape[0]]))
        pos += b.shape[0]
    return out


def element_rebuild(tree):
    """The rebuild function of :func:`flatten_elements` for ``tree`` (without its slices)."""
    leaves, treedef = jax.tree_util.tree_flatten(tree)
    shapes = [leaf.shape[:-1] for leaf in leaves]
    return lambda flat_list: unflatten_elements(flat_list, shapes, treedef)


def unflatten_elements(flat_list, shapes, treedef):
    """A flat list of elements -> the pytree ``treedef`` of object arrays of ``shapes``, taking
    the elements in order (the inverse of a row-major flattening)."""
    out, pos = [], 0
    for shape in shapes:
        n = int(np.prod(shape, dtype=int))
        elems = np.empty(n, dtype=object)
        for i in range(n):
            elems[i] = flat_list[pos + i]
        out.append(elems.reshape(shape))
        pos += n
    return jax.tree_util.tree_unflatten(treedef, out)


def element_tree_to_flat(tree, like, dtypes):
    """Pytree of object arrays -> flat list of rows (the scan carry form): every element as
    :func:`to_row` of its leaf's dtype, rows like ``like``."""
    flat = []
    for elems, dtype in zip(jax.tree_util.tree_leaves(tree, is_leaf=_is_elems), dtypes):
        for e in np.asarray(elems, dtype=object).reshape(-1):
            flat.append(to_row(e, dtype, like))
    return flat


class Symbol:
    """An element that stands for a value of generated code instead of a (B,) JAX array.

    A code generator (native_codegen.SymbolicStep) evaluates the per-team jaxpr on
    Symbols: every operation with a Symbol operand goes to ``builder.bind(primitive, params,
    elements)``, which emits the operation and gives its Symbol, and :func:`to_row` to
    ``builder.row(element, dtype)``. Nothing is traced by JAX, so the generator sees the same
    operations, in the same order, as a trace of the evaluation on (B,) arrays would record,
    for a fraction of the Python. ``name``: the generated code's expression of the value;
    ``aval``: its shape and dtype (a jax ShapedArray, weak type included)."""

    __slots__ = ("builder", "name", "aval")

    def __init__(self, builder, name: str, aval):
        self.builder, self.name, self.aval = builder, name, aval

    @property
    def shape(self) -> tuple:
        return self.aval.shape

    @property
    def dtype(self):
        return self.aval.dtype

    def __repr__(self) -> str:
        return f"Symbol({self.name}: {self.aval.str_short()})"


def to_row(e, dtype, like):
    """Element ``e`` (a (B,) array, a team-invariant scalar or constant, or a :class:`Symbol`)
    as a row of ``dtype`` shaped like ``like`` (an input row of the step):
    ``jnp.broadcast_to(jnp.asarray(e, dtype), like.shape)``, or its Symbol when ``like`` is
    one."""
    if isinstance(like, Symbol):
        return like.builder.row(e, dtype)
    return jnp.broadcast_to(jnp.asarray(e, dtype), like.shape)


def element_dtype(e):
    """The dtype of an element as a JAX array (a numpy constant's canonicalized)."""
    return e.dtype if isinstance(e, Symbol) else jnp.asarray(e).dtype


def _is_elems(x) -> bool:
    return isinstance(x, np.ndarray) and x.dtype == object


# ---------------------------------------------------------------------------- the evaluator

_ELEMENTWISE = frozenset({
    "add", "sub", "mul", "div", "max", "min", "neg", "sign", "abs", "sqrt", "pow", "tanh",
    "round", "is_finite", "not", "and", "or", "xor", "shift_right_logical", "eq", "ne", "lt",
    "le", "gt", "ge", "select_n", "convert_element_type", "bitcast_convert_type",
    # what a user's own model, controller or observer writes besides (a heading's rotation, an
    # exponential gain, x ** 2, ...): bound per element like the rest, so the same values as vmap
    "sin", "cos", "tan", "asin", "acos", "atan", "atan2", "sinh", "cosh", "asinh", "acosh",
    "atanh", "exp", "exp2", "expm1", "log", "log1p", "logistic", "erf", "erfc", "rsqrt", "cbrt",
    "floor", "ceil", "rem", "nextafter", "integer_pow", "square", "clamp",
    # the identity with a zero derivative, bound per element (the native kernels: the identity)
    "stop_gradient",
})
_STRUCTURAL = frozenset({"broadcast_in_dim", "squeeze", "slice", "stack", "concatenate",
                         "transpose", "reshape", "rev", "pad", "tile"})
_SPLITS = frozenset({"split"})
_INDEXING = frozenset({"gather", "scatter", "scatter-add", "scatter-sub", "scatter-mul",
                       "scatter-min", "scatter-max", "dynamic_slice", "dynamic_update_slice"})
"""Indexing by indices known at trace time (engine/scalarize_indexing.py)."""
_SCATTER_COMBINE = {"scatter": None, "scatter-add": "add", "scatter-sub": "sub",
                    "scatter-mul": "mul", "scatter-min": "min", "scatter-max": "max"}
_CONTROL = frozenset({"cond", "scan"})
"""``lax.cond`` / ``switch`` (the branch of a constant index, or every branch and a select per
element, as ``jax.vmap`` of a cond does) and ``lax.scan`` / ``fori_loop`` (unrolled)."""
_REDUCTIONS = {"reduce_sum": "add", "reduce_prod": "mul", "reduce_max": "max",
               "reduce_min": "min", "reduce_and": "and", "reduce_or": "or", "reduce_xor": "xor"}
"""Reductions over an axis of a team's small arrays, and the elementwise primitive that
:func:`_reduce` chains over the reduced elements in index order."""
_CONTRACTIONS = frozenset({"dot_general"})
_CONSTANTS = frozenset({"iota"})
_IDENTITY = frozenset({"optimization_barrier", "copy"})
_CALLS = frozenset({"jit"})
SUPPORTED = (_ELEMENTWISE | _STRUCTURAL | _SPLITS | _INDEXING | _CONTROL | frozenset(_REDUCTIONS)
             | _CONTRACTIONS | _CONSTANTS | _IDENTITY | _CALLS)
"""Every primitive the evaluator supports."""


class UnsupportedPrimitive(NotImplementedError):
    """A primitive the evaluator cannot run (named in the message): the step must run on the
    plain vmapped path instead (``SimConfig(path='vmap')``; ``path='auto'`` does so itself)."""


def _bind(prim, params, elems):
    """Bind an elementwise primitive on per-element operands ((B,) arrays or scalars), or
    hand it to the builder of a :class:`Symbol` operand."""
    for e in elems:
        if isinstance(e, Symbol):
            return e.builder.bind(prim, params, elems)
    arrays = [jnp.asarray(e) for e in elems]
    sizes = {a.shape for a in arrays}
    if len(sizes) > 1:  # scalar (team-invariant) operands next to (B,) operands
        shape = max(sizes, key=len)
        # lax's broadcast, not jnp.broadcast_to: the same equation with less Python (the
        # traces of 42 configurations 11-13 % shorter; docs/performance.md)
        arrays = [a if a.shape == shape else jax.lax.broadcast_in_dim(
            a, shape, tuple(range(len(shape) - a.ndim, len(shape)))) for a in arrays]
    return prim.bind(*arrays, **params)


def _is_const(e) -> bool:
    return isinstance(e, (np.ndarray, np.generic))


def _is_all(e, value) -> bool:
    return _is_const(e) and bool(np.all(e == value))


def _simplify(name, elems):
    """x * 1, 1 * x, x / 1, x - (+0), x + 0, 0 + x -> x for a constant operand, or None.

    The constant matrices of the models (rotations, wheel Jacobians) are mostly zeros and ones.
    Each identity is exact for every x, NaN and inf included (x + 0 -> x as XLA folds it; see
    the module docstring); x * 0 is not folded."""
    a, b = elems
    if name == "mul":
        if _is_all(b, 1):
            return a
        if _is_all(a, 1):
            return b
    elif name == "add":
        if _is_all(b, 0):
            return a
        if _is_all(a, 0):
            return b
    elif name == "sub":
        if _is_all(b, 0) and not np.any(np.signbit(b)):
            return a
    elif name == "div":
        if _is_all(b, 1):
            return a
    return None


def _elementwise(prim, params, operands):
    operands = np.broadcast_arrays(*[np.asarray(o, dtype=object) for o in operands])
    out = np.empty(operands[0].shape, dtype=object)
    for idx in np.ndindex(out.shape):
        elems = [o[idx] for o in operands]
        if all(_is_const(e) for e in elems):  # constant folding, in numpy, at trace time
            with jax.ensure_compile_time_eval():
                out[idx] = np.asarray(prim.bind(*[jnp.asarray(e) for e in elems], **params))
            continue
        simple = _simplify(prim.name, elems) if len(elems) == 2 else None
        out[idx] = _bind(prim, params, elems) if simple is None else simple
    return out


def _literal(value) -> np.ndarray:
    """A constant (a literal or a closed-over constant of the jaxpr): numpy elements."""
    arr = np.asarray(value)
    out = np.empty(arr.shape, dtype=object)
    for idx in np.ndindex(arr.shape):
        out[idx] = np.asarray(arr[idx], dtype=arr.dtype)
    return out


def _structural(name, params, ops):
    """The structural primitives: rearrange the references of the object arrays."""
    x = ops[0]
    if name == "broadcast_in_dim":
        shape, dims = params["shape"], params["broadcast_dimensions"]
        expanded = x.reshape([x.shape[dims.index(d)] if d in dims else 1 for d in range(len(shape))])
        return np.broadcast_to(expanded, shape)
    if name == "squeeze":
        return np.squeeze(x, axis=tuple(params["dimensions"]))
    if name == "slice":
        strides = params["strides"] or (1,) * x.ndim
        return x[tuple(slice(s, e, st) for s, e, st in zip(params["start_indices"],
                                                           params["limit_indices"], strides))]
    if name == "stack":
        return np.stack(ops, axis=params["axis"])
    if name == "concatenate":
        return np.concatenate(ops, axis=params["dimension"])
    if name == "reshape":
        if params.get("dimensions") is not None:
            raise UnsupportedPrimitive("scalarize: primitive 'reshape' with dimensions")
        return x.reshape(params["new_sizes"])  # row-major, as lax.reshape
    if name == "rev":
        return np.flip(x, axis=tuple(params["dimensions"])) if params["dimensions"] else x
    if name == "pad":
        return _pad(x, ops[1], params["padding_config"])
    if name == "tile":
        return np.tile(x, params["reps"])
    assert name == "transpose", name
    return np.transpose(x, params["permutation"])


def _pad(x, value, config):
    """lax.pad on an object array: ``value`` (a () object array) around and between the
    elements; a negative low or high padding crops."""
    grown = [(max(lo, 0), max(hi, 0), interior) for lo, hi, interior in config]
    shape = [lo + hi + (n + max(n - 1, 0) * interior) for n, (lo, hi, interior) in
             zip(x.shape, grown)]
    out = np.empty(shape, dtype=object)
    fill = value[()] if isinstance(value, np.ndarray) and value.dtype == object else value
    for idx in np.ndindex(out.shape):
        out[idx] = fill
    out[tuple(slice(lo, lo + n + max(n - 1, 0) * interior, interior + 1)
              for n, (lo, _, interior) in zip(x.shape, grown))] = x
    return out[tuple(slice(-min(lo, 0), out.shape[d] + min(hi, 0))
                     for d, (lo, hi, _) in enumerate(config))]


def _cell(e) -> np.ndarray:
    """A () object array holding the element ``e``."""
    out = np.empty((), dtype=object)
    out[()] = e
    return out


def _chain(op: str, elems: list):
    """((e0 op e1) op e2) ...: elementwise ``op`` over a list of elements, in order."""
    prim, params = _PRIMITIVES[op]
    acc = elems[0]
    for e in elems[1:]:
        acc = _elementwise(prim, params, [_cell(acc), _cell(e)])[()]
    return acc


def _reduce(name: str, params, x):
    """A reduction over ``params['axes']`` as a chain of its elementwise operation over the
    reduced elements in row-major order (XLA may associate a reduction differently: the sum and
    product agree with it to rounding, max / min / and / or exactly)."""
    axes = tuple(params["axes"])
    kept = [d for d in range(x.ndim) if d not in axes]
    moved = np.transpose(x, kept + list(axes))
    size = int(np.prod([x.shape[d] for d in axes], dtype=int))
    flat = moved.reshape(tuple(x.shape[d] for d in kept) + (size,))
    out = np.empty(flat.shape[:-1], dtype=object)
    if size == 0:
        raise UnsupportedPrimitive(f"scalarize: primitive {name!r} over an empty axis")
    for idx in np.ndindex(out.shape):
        out[idx] = _chain(_REDUCTIONS[name], list(flat[idx]))
    return out


def _dot_general(params, ops, dtype):
    """lax.dot_general as products and a chain of adds over the contracted index (row-major
    order): out[batch, lhs free, rhs free] = sum_k lhs[..k] * rhs[..k]. The same arithmetic as
    the engine's own ``matvec`` (models/base.py); XLA's dot may associate the sum differently
    (rounding only). A constant operand's zeros are multiplied, not skipped (0 * inf is NaN)."""
    (lc, rc), (lb, rb) = params["dimension_numbers"]
    lhs, rhs = ops

    def grouped(x, batch, contract):  # -> (batch, free, contract) and the free shape
        free = [d for d in range(x.ndim) if d not in batch and d not in contract]
        t = np.transpose(x, list(batch) + free + list(contract))
        sizes = lambda ds: int(np.prod([x.shape[d] for d in ds], dtype=int))  # noqa: E731
        return (t.reshape(sizes(batch), sizes(free), sizes(contract)),
                tuple(x.shape[d] for d in free))

    a, a_free = grouped(lhs, lb, lc)
    b, b_free = grouped(rhs, rb, rc)
    convert = lambda e: _elementwise(  # noqa: E731
        jax.lax.convert_element_type_p, dict(new_dtype=np.dtype(dtype), weak_type=False,
                                             sharding=None), [_cell(e)])[()]
    if a.shape[2] == 0:
        raise UnsupportedPrimitive("scalarize: primitive 'dot_general' contracting nothing")
    out = np.empty((a.shape[0], a.shape[1], b.shape[1]), dtype=object)
    for n, i, j in np.ndindex(out.shape):
        terms = []
        for k in range(a.shape[2]):
            x, y = a[n, i, k], b[n, j, k]
            if element_dtype(x) != dtype:
                x = convert(x)
            if element_dtype(y) != dtype:
                y = convert(y)
            terms.append(_chain("mul", [x, y]))
        out[n, i, j] = _chain("add", terms)
    batch_shape = tuple(lhs.shape[d] for d in lb)
    return out.reshape(batch_shape + a_free + b_free)


def _bound_as_traced(fn, *example) -> tuple:
    """(primitive, params) of the one equation ``fn`` traces to (the parameters JAX's own
    functions give it, which its rules expect: ``mul`` has an ``out_dtype``)."""
    (eqn,) = jax.make_jaxpr(fn)(*example).eqns
    return eqn.primitive, dict(eqn.params)


_PRIMITIVES = {
    **{op: _bound_as_traced(getattr(jax.lax, op), 1.0, 1.0)
       for op in ("add", "sub", "mul", "max", "min", "eq")},
    **{op: _bound_as_traced(getattr(jax.lax, f"bitwise_{op}"), True, True)
       for op in ("and", "or", "xor")},
    "select_n": _bound_as_traced(jax.lax.select_n, True, 1.0, 1.0),
    "stop_gradient": _bound_as_traced(jax.lax.stop_gradient, 1.0)}
"""The elementwise operations of :func:`_chain`, :func:`_indexing` and :func:`_cond`."""


def _apply(op: str, *operands):
    """Elementwise ``op`` (a key of :data:`_PRIMITIVES`) on object-array operands."""
    prim, params = _PRIMITIVES[op]
    return _elementwise(prim, params, list(operands))


# ---------------------------------------------- indexing by indices known when the step is traced

def _as_constant(elems, dtype=None) -> np.ndarray | None:
    """An object array whose elements are all constants as one numpy array (of ``dtype``, or
    its elements' own), or None if any element is computed from the inputs."""
    flat = list(np.asarray(elems, dtype=object).reshape(-1))
    if not all(_is_const(e) for e in flat):
        return None
    if not flat:
        return np.zeros(np.shape(elems), dtype or np.int32)
    return np.array([np.asarray(e) for e in flat], dtype=dtype).reshape(np.shape(elems))


def _constant_values(name: str, elems) -> np.ndarray:
    """The numbers of an index operand (an object array of constants), or a refusal: an index
    computed from the state has no position at trace time."""
    values = _as_constant(elems)
    if values is None:
        raise UnsupportedPrimitive(
            f"scalarize: primitive {name!r} with indices computed from the state is not "
            f"supported (indices known when the step is traced are)")
    return values


def _refuse_undefined(name: str, what: str) -> None:
    """Refuse an indexing JAX leaves undefined (an index out of bounds under
    ``mode='promise_in_bounds'``, jnp's default for a gather, where its values and derivatives
    disagree: a gather clamps, its transpose drops; two values set into one element): only the
    vmapped path can give what JAX gives there."""
    raise UnsupportedPrimitive(f"scalarize: primitive {name!r} with {what} is not supported "
                               f"(JAX leaves it undefined)")


_PROMISED = lax.GatherScatterMode.PROMISE_IN_BOUNDS
_OUT_OF_BOUNDS = "an index out of bounds under mode='promise_in_bounds'"


def _indexing(name: str, params, ops, out_aval):
    """Gather, scatter and dynamic slices with constant indices: the elements moved where
    engine/scalarize_indexing.py's positions say, combined elementwise for a scatter-add (in
    update order, as XLA's CPU scatter loops over the updates)."""
    x = ops[0]
    if name == "dynamic_slice":
        starts = [_constant_values(name, s)[()] for s in ops[1:]]
        return x[indexing.dynamic_window(x.shape, starts, params["slice_sizes"])]
    if name == "dynamic_update_slice":
        update = ops[1]
        starts = [_constant_values(name, s)[()] for s in ops[2:]]
        out = x.copy()
        out[indexing.dynamic_window(x.shape, starts, update.shape)] = update
        return out
    flat = x.reshape(-1)
    indices = _constant_values(name, ops[1])
    if name == "gather":
        positions = indexing.gather_positions(params, x.shape, indices)
        if params["mode"] == _PROMISED and np.any(indexing.gather_positions(
                dict(params, mode=lax.GatherScatterMode.FILL_OR_DROP), x.shape, indices)
                == indexing.FILL):
            _refuse_undefined(name, _OUT_OF_BOUNDS)
        out = np.empty(positions.shape, dtype=object)
        fill = None
        for idx in np.ndindex(out.shape):
            if positions[idx] == indexing.FILL:
                if fill is None:
                    fill = _literal(indexing.gather_fill(params, x.shape, out_aval.dtype, indices))
                out[idx] = fill[idx]
            else:
                out[idx] = flat[positions[idx]]
        return out
    combine = _SCATTER_COMBINE[name]
    if combine is None and params.get("update_jaxpr") is not None:
        raise UnsupportedPrimitive("scalarize: primitive 'scatter' with an update function")
    updates = ops[2]
    targets = indexing.scatter_targets(params, x.shape, indices, updates.shape)
    if params["mode"] == _PROMISED and np.any(targets == indexing.FILL):
        _refuse_undefined(name, _OUT_OF_BOUNDS)
    kept = targets[targets != indexing.FILL]
    if combine is None and len(np.unique(kept)) < len(kept):
        _refuse_undefined(name, "two values set into one element")
    out = flat.copy()
    for idx in np.ndindex(updates.shape):
        t = targets[idx]
        if t == indexing.FILL:
            continue
        out[t] = updates[idx] if combine is None else _apply(combine, _cell(out[t]),
                                                             _cell(updates[idx]))[()]
    return out.reshape(x.shape)


# ------------------------------------------------------------------------------ control flow

def _cond(branches, ops, handlers):
    """``cond``: the branch a constant index names (XLA runs the last one for an index out of
    range); for an index computed from the state every branch and a select per element, as
    ``jax.vmap`` of a cond does, with each branch's inputs guarded the same way (a branch not
    taken sees them through ``stop_gradient``, so its derivative cannot poison the gradient
    with 0 x inf; in the forward values the guard is the identity)."""
    index, args = ops[0], ops[1:]
    if _is_const(index[()]):
        i = int(index[()])
        branch = branches[i if 0 <= i < len(branches) else len(branches) - 1]
        return eval_jaxpr(branch.jaxpr, branch.consts, args, handlers)
    outs = []
    for i, branch in enumerate(branches):
        taken = _apply("eq", index, _literal(np.asarray(i, element_dtype(index[()]))))
        guarded = [_apply("select_n", taken, _apply("stop_gradient", a), a) for a in args]
        outs.append(eval_jaxpr(branch.jaxpr, branch.consts, guarded, handlers))
    prim, params = _PRIMITIVES["select_n"]
    return [_elementwise(prim, params, [index, *cases]) for cases in zip(*outs)]


def _scan(params, ops, out_avals, handlers):
    """``scan`` (and ``fori_loop``, which traces to one) unrolled: the body evaluated once per
    iteration, in order (reversed for ``reverse``); the stacked outputs rearranged."""
    body, n_consts, n_carry = params["jaxpr"], params["num_consts"], params["num_carry"]
    length = params["length"]
    consts, carry, xs = ops[:n_consts], ops[n_consts:n_consts + n_carry], ops[n_consts + n_carry:]
    ys = [None] * length
    for t in (range(length - 1, -1, -1) if params["reverse"] else range(length)):
        outs = eval_jaxpr(body.jaxpr, body.consts, [*consts, *carry, *[x[t, ...] for x in xs]],
                          handlers)
        carry, ys[t] = outs[:n_carry], outs[n_carry:]
    stacked = [np.stack([np.asarray(ys[t][k], dtype=object) for t in range(length)]) if length
               else np.empty(aval.shape, dtype=object)
               for k, aval in enumerate(out_avals[n_carry:])]
    return [*carry, *stacked]


def eval_jaxpr(jaxpr, consts, args, handlers=None):
    """Evaluate a jaxpr on object-array operands; returns a list of object arrays (raises
    :class:`UnsupportedPrimitive` at the first equation it cannot evaluate). ``handlers``:
    primitive name -> ``f(primitive, params, operands) -> list of outputs`` for primitives
    beyond :data:`SUPPORTED` (the swarm layout's agent-axis primitives)."""
    env = {}
    handlers = handlers or {}

    def read(v):
        return _literal(v.val) if isinstance(v, jex.core.Literal) else env[v]

    for v, c in zip(jaxpr.constvars, consts):
        env[v] = c if _is_elems(c) else _literal(c)
    for v, a in zip(jaxpr.invars, args):
        env[v] = a
    for eqn in jaxpr.eqns:
        name = eqn.primitive.name
        ops = [read(v) for v in eqn.invars]
        if name in handlers:
            outs = handlers[name](eqn.primitive, eqn.params, ops)
        elif name in _ELEMENTWISE:
            outs = [_elementwise(eqn.primitive, eqn.params, ops)]
        elif name in _STRUCTURAL:
            outs = [_structural(name, eqn.params, ops)]
        elif name in _SPLITS:
            x, params = ops[0], eqn.params
            outs = np.split(x, np.cumsum(params["sizes"])[:-1].tolist(), axis=params["axis"])
        elif name in _INDEXING:
            outs = [_indexing(name, eqn.params, ops, eqn.outvars[0].aval)]
        elif name == "cond":
            outs = _cond(eqn.params["branches"], ops, handlers)
        elif name == "scan":
            outs = _scan(eqn.params, ops, [v.aval for v in eqn.outvars], handlers)
        elif name in _CALLS:
            sub = eqn.params["jaxpr"]
            outs = eval_jaxpr(sub.jaxpr, sub.consts, ops, handlers)
        elif name in _IDENTITY:
            outs = ops
        elif name in _REDUCTIONS:
            outs = [_reduce(name, eqn.params, ops[0])]
        elif name in _CONTRACTIONS:
            outs = [_dot_general(eqn.params, ops, eqn.outvars[0].aval.dtype)]
        elif name in _CONSTANTS:  # no operands: its value, at trace time
            with jax.ensure_compile_time_eval():
                outs = [_literal(np.asarray(eqn.primitive.bind(**eqn.params)))]
        else:
            outs = _folded(eqn, ops)
        for v, o in zip(eqn.outvars, outs):
            env[v] = o
    return [read(v) for v in jaxpr.outvars]


def _folded(eqn, ops) -> list:
    """Any other primitive, on operands that are all constants (a model's matrix, its inverse):
    evaluated at trace time, as the vmapped program would compute it on those constants (the
    same primitive and parameters); on anything computed from the state or the parameters,
    refused (:class:`UnsupportedPrimitive`, naming it)."""
    name = eqn.primitive.name
    if eqn.effects:  # a callback, a print: it must run every sample, not once at trace time
        raise UnsupportedPrimitive(f"scalarize: primitive {name!r} has effects (a callback or "
                                   f"print) and is not supported by the fast path")
    arrays = [_as_constant(op, v.aval.dtype) for op, v in zip(ops, eqn.invars)]
    if any(a is None for a in arrays):
        if name.startswith("custom_"):
            raise UnsupportedPrimitive(
                f"scalarize: primitive {name!r} (a jax.custom_jvp / custom_vjp function) on "
                f"values computed from the state is refused: the fast path would differentiate "
                f"its body instead of its rule (engine/scalarize.py); use SimConfig(path='vmap') "
                f"for this model")
        raise UnsupportedPrimitive(
            f"scalarize: primitive {name!r} is not supported by the fast path on values computed "
            f"from the state (engine/scalarize.py supports {', '.join(sorted(SUPPORTED))}, and "
            f"any primitive on constants); use SimConfig(path='vmap') or add it to "
            f"scalarize.py with a test")
    bound = eqn.primitive.get_bind_params(eqn.params)  # (subfuns, params) before jax 0.10
    subfuns, params = bound if isinstance(bound, tuple) else ([], bound)
    with jax.ensure_compile_time_eval():
        outs = eqn.primitive.bind(*subfuns, *[jnp.asarray(a) for a in arrays], **params)
    outs = outs if eqn.primitive.multiple_results else [outs]
    return [_literal(np.asarray(o)) for o in outs]


def scalarize(fun, *example_args, handlers=None):
    """Trace `fun` on the per-team `example_args` (shapes without the team axis) and return
    ``run(*element_args) -> element outputs``, where every argument and output is a pytree of
    object arrays of (B,) arrays (see :func:`to_elements`).

    ``run`` raises :class:`UnsupportedPrimitive` (a NotImplementedError), naming the
    primitive, where `fun` applies one outside :data:`SUPPORTED` and ``handlers`` (see
    :func:`eval_jaxpr`) to values computed from its arguments (custom-derivative calls
    included: see the module docstring); on constants alone any primitive is evaluated at
    trace time (:func:`_folded`)."""
    closed = jax.make_jaxpr(fun)(*example_args)
    out_tree = jax.tree_util.tree_structure(jax.eval_shape(fun, *example_args))

    def run(*element_args):
        flat = jax.tree_util.tree_leaves(element_args, is_leaf=_is_elems)
        outs = eval_jaxpr(closed.jaxpr, closed.consts, flat, handlers)
        return jax.tree_util.tree_unflatten(out_tree, outs)

    return run
