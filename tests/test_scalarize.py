"""engine/scalarize.py, the fast path's evaluator, primitive by primitive.

Every supported primitive is run through ``scalarize`` the way the engine runs the per-team step
(``engine/simulate.py::_run_elements``: traced on one team, evaluated on object arrays of (B,)
arrays) and compared with ``jax.vmap`` of the same per-team function, both jit-compiled, on a
batch of 7 lanes whose inputs include NaN, +-inf and +-0: values bit for bit (NaN where NaN),
and, for the differentiable ones, reverse-mode (vjp, the general form of jax.grad) and
forward-mode (jvp) derivatives bit for bit too. Exact equality is the right bar: both sides bind
the same primitive, with the same parameters, on the same numbers, and the derivative rules are
JAX's own on both sides; nothing is reassociated (no tolerance was needed). One exception, in
the layout conversion rather than the evaluator: a reverse-mode cotangent of -0 comes back as
+0, because the transpose of splitting an array into per-element slices (``to_elements``, as
the engine does) adds each slice's cotangent into zeros of the others (-0 + +0 = +0); so vjp
zeros are compared without their sign (NaN and every nonzero value still bit for bit).

Then: x * 0 and the other constant identities keep NaN and inf, unsupported primitives and
custom derivatives are refused with the primitive's name, and the table covers exactly
``scalarize.SUPPORTED``.
"""

from __future__ import annotations

import dataclasses
import zlib

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.special
from jax import lax

from mowr_jax._lanes import const_matvec
from mowr_jax.engine.scalarize import SUPPORTED, from_elements, scalarize, to_elements

B = 7  # lanes
SHAPE = (2, 3)  # per-team shape of every input
SPECIALS = (np.nan, np.inf, -np.inf, 0.0, -0.0)


def _floats(rng, dtype, *, specials=True, lanes=B):
    """(2, 3, lanes) values: about one entry in three a special value (NaN, +-inf, +-0)."""
    x = rng.normal(size=SHAPE + (lanes,)) * rng.choice([1e-3, 1.0, 30.0], size=SHAPE + (lanes,))
    if specials:
        pick = rng.random(SHAPE + (lanes,)) < 0.35
        x[pick] = rng.choice(SPECIALS, size=int(pick.sum()))
    return jnp.asarray(x, dtype)


def _input(kind, rng, dtype, lanes=B):
    if kind == "f":
        return _floats(rng, dtype, lanes=lanes)
    if kind == "fpos":  # finite, away from 0 (for pow's base in the derivative checks)
        return jnp.asarray(rng.uniform(0.5, 2.0, SHAPE + (lanes,)), dtype)
    if kind == "u32":
        return jnp.asarray(rng.integers(0, 2**32, SHAPE + (lanes,), dtype=np.uint64), jnp.uint32)
    if kind == "shift":  # shift amounts, 32 and above included (XLA: result 0)
        return jnp.asarray(rng.integers(0, 36, SHAPE + (lanes,)), jnp.uint32)
    if kind == "i32":
        return jnp.asarray(rng.integers(-1000, 1000, SHAPE + (lanes,)), jnp.int32)
    if kind == "idx":  # select_n's integer case index
        return jnp.asarray(rng.integers(0, 3, SHAPE + (lanes,)), jnp.int32)
    if kind == "bool":
        return jnp.asarray(rng.random(SHAPE + (lanes,)) < 0.5)
    raise ValueError(kind)


@dataclasses.dataclass(frozen=True)
class Case:
    prim: str                      # the primitive under test (must occur in fn's jaxpr)
    fn: object                     # per-team function of SHAPE arrays
    kinds: tuple = ("f",)          # input kinds (see _input)
    grad: bool = True              # differentiable: check vjp and jvp
    floating: bool = True          # parametrise over float32 / float64
    label: str = ""
    lanes: int = B                 # teams of the batch (VECTOR_LANES: see VECTORISED)
    derivative_ulps: int = 0       # derivatives to this many ulp, not bit for bit (atan2)
    derivative_eps: int = 0        # derivatives to this many eps x the largest tangent or
                                   # cotangent, not bit for bit (scatter-min / -max)
    outputs: tuple = ()            # the primitive of each output, for a case of several


VECTORISED = ("sin", "cos", "tan", "asin", "acos", "atan", "sinh", "cosh", "asinh", "acosh",
              "atanh", "exp", "exp2", "expm1", "log", "log1p", "logistic", "erf", "erfc",
              "rsqrt", "cbrt")
"""XLA CPU computes these with its own vectorised approximations in a loop's vector body and
with other code in a remainder shorter than a vector, so their last bit depends on a value's
position in an array whose length is not a multiple of the vector width (measured: exp in
float32, 1 ulp on 2 of 42 values at 7 lanes). The engine's chunks are multiples of
LANE_MULTIPLE = 64 teams (engine/simulate.py), so every team is computed in the vector body;
these cases run on VECTOR_LANES lanes, a multiple of every vector width."""
VECTOR_LANES = 16

INDEXING_CASES = [
    # indices known at trace time (engine/scalarize_indexing.py): jnp's index forms, repeated
    # and negative indices, every out-of-bounds mode
    Case("gather", lambda x: x[jnp.array([1, 0, 1])], label="rows"),
    Case("gather", lambda x: jnp.take(x, jnp.array([2, 0, -1]), axis=1), label="take"),
    Case("gather", lambda x: x.at[:, jnp.array([0, 5])].get(mode="fill"), label="fill_nan"),
    Case("gather", lambda x: x.at[jnp.array([3, 1])].get(mode="fill", fill_value=7.0),
         label="fill_value"),
    Case("gather", lambda x: jnp.take(x, jnp.array([0, 5]), axis=1, mode="clip"), label="clip"),
    Case("scatter", lambda x, y: x.at[0, 1].set(y[1, 2]), ("f", "f"), label="set"),
    Case("scatter", lambda x, y: x.at[jnp.array([0, 7])].set(y[::-1], mode="drop"), ("f", "f"),
         label="drop"),
    Case("scatter", lambda x, y: x.at[jnp.array([0, 7])].set(y[::-1], mode="clip"), ("f", "f"),
         label="clip"),
    Case("scatter", lambda x: jnp.zeros(4, x.dtype).at[1].set(x[0, 0]).at[3].set(x[1, 2]),
         label="into_zeros"),
    Case("scatter-add", lambda x, y: x.at[jnp.array([1, 1, 0]), 0].add(y[0]), ("f", "f"),
         label="repeated"),
    Case("scatter-sub", lambda x, y: x.at[0].subtract(y[1]), ("f", "f")),
    # a finite operand: JAX's derivative rule of a scatter-mul multiplies the whole operand
    # by the scattered tangents, so an element it does not touch gets inf x 0 = NaN; the
    # elementwise form gives that element's derivative, 0
    Case("scatter-mul", lambda x, y: x.at[:, 1].mul(y[:, 0]), ("fpos", "f")),
    # JAX's derivative rule of a scatter-min / -max adds the winner's tangent as a difference
    # from the operand's (g_x + (g_y - g_x): measured 1.6e-15 off g_y for |g_x| = 55, float64);
    # the elementwise min / max selects it, exactly. Their values are bit for bit.
    Case("scatter-min", lambda x, y: x.at[1].min(y[0]), ("f", "f"), derivative_eps=4),
    Case("scatter-max", lambda x, y: x.at[1, jnp.array([0, 2])].max(y[0, :2]), ("f", "f"),
         derivative_eps=4),
    Case("dynamic_slice", lambda x: lax.dynamic_slice(x, (1, 5), (1, 2)), label="clamped"),
    Case("dynamic_update_slice", lambda x, y: lax.dynamic_update_slice(x, y[:1, :2], (1, 2)),
         ("f", "f"), label="clamped"),
    # a branch on the state: every branch and a select per element, as vmap of a cond; the
    # branch not taken has NaN derivatives (sqrt of negative numbers) that must not leak
    Case("cond", lambda x, y: lax.cond(x[0, 0] > 0, lambda: x * 2.0, lambda: -jnp.sqrt(y)),
         ("f", "f"), label="on_the_state"),
    Case("cond", lambda x: lax.cond(jnp.ones(()) > 0, lambda: x * 2.0, lambda: -x),
         label="constant"),
]
"""The indexing and branching cases, all of floating inputs (test_native.py runs them as one
kernel)."""

_rne = lambda x: lax.round(x, lax.RoundingMethod.TO_NEAREST_EVEN)  # noqa: E731
_jitted = jax.jit(lambda a, b: a * 2.0 - b)

CASES = [
    Case("add", lambda x, y: x + y, ("f", "f")),
    Case("sub", lambda x, y: x - y, ("f", "f")),
    Case("mul", lambda x, y: x * y, ("f", "f")),
    Case("div", lambda x, y: x / y, ("f", "f")),
    Case("max", lax.max, ("f", "f")),
    Case("min", lax.min, ("f", "f")),
    Case("pow", lax.pow, ("f", "f"), label="special"),
    Case("pow", lax.pow, ("fpos", "f"), label="positive_base"),
    Case("neg", lax.neg),
    Case("sign", lax.sign),
    Case("abs", lax.abs),
    Case("sqrt", lax.sqrt),
    Case("tanh", lax.tanh),
    Case("round", _rne, label="nearest_even"),
    Case("round", lambda x: lax.round(x, lax.RoundingMethod.AWAY_FROM_ZERO), label="away"),
    Case("is_finite", lax.is_finite, grad=False),
    Case("not", lax.bitwise_not, ("bool",), grad=False, floating=False, label="bool"),
    Case("not", lax.bitwise_not, ("u32",), grad=False, floating=False, label="u32"),
    Case("and", lax.bitwise_and, ("bool", "bool"), grad=False, floating=False, label="bool"),
    Case("and", lax.bitwise_and, ("u32", "u32"), grad=False, floating=False, label="u32"),
    Case("or", lax.bitwise_or, ("bool", "bool"), grad=False, floating=False, label="bool"),
    Case("or", lax.bitwise_or, ("u32", "u32"), grad=False, floating=False, label="u32"),
    Case("xor", lax.bitwise_xor, ("bool", "bool"), grad=False, floating=False, label="bool"),
    Case("xor", lax.bitwise_xor, ("u32", "u32"), grad=False, floating=False, label="u32"),
    Case("shift_right_logical", lax.shift_right_logical, ("u32", "shift"), grad=False,
         floating=False),
    Case("eq", lax.eq, ("f", "f"), grad=False),
    Case("lt", lax.lt, ("f", "f"), grad=False),
    Case("le", lax.le, ("f", "f"), grad=False),
    Case("gt", lax.gt, ("f", "f"), grad=False),
    Case("ge", lax.ge, ("f", "f"), grad=False),
    Case("select_n", lambda p, x, y: lax.select_n(p, x, y), ("bool", "f", "f"), label="bool"),
    Case("select_n", lambda i, x, y, z: lax.select_n(i, x, y, z), ("idx", "f", "f", "f"),
         label="int"),
    Case("convert_element_type", lambda x: x.astype(
        jnp.float32 if x.dtype == jnp.float64 else jnp.float64), label="to_other_float"),
    Case("convert_element_type", lambda x: x.astype(jnp.int32), ("fpos",), grad=False,
         label="to_i32"),
    Case("convert_element_type", lambda i: i.astype(jnp.float32), ("i32",), grad=False,
         floating=False, label="i32_to_f32"),
    Case("convert_element_type", lambda u: u.astype(jnp.float64), ("u32",), grad=False,
         floating=False, label="u32_to_f64"),
    Case("convert_element_type", lambda b: b.astype(jnp.float32), ("bool",), grad=False,
         floating=False, label="bool_to_f32"),
    Case("bitcast_convert_type", lambda x: lax.bitcast_convert_type(
        x, jnp.int32 if x.dtype == jnp.float32 else jnp.int64), grad=False, label="float_to_int"),
    Case("bitcast_convert_type", lambda u: lax.bitcast_convert_type(u, jnp.float32), ("u32",),
         grad=False, floating=False, label="u32_to_f32"),
    Case("broadcast_in_dim", lambda x: lax.broadcast_in_dim(x[:, 1], (3, 2, 4), (1,))),
    Case("squeeze", lambda x: lax.squeeze(x[1:2], (0,))),
    Case("slice", lambda x: lax.slice(x, (0, 1), (2, 3)), label="contiguous"),
    Case("slice", lambda x: lax.slice(x, (0, 0), (2, 3), (1, 2)), label="strided"),
    Case("stack", lambda x, y: jnp.stack([x, y, x], axis=1), ("f", "f")),
    Case("concatenate", lambda x, y: jnp.concatenate([y, x], axis=1), ("f", "f")),
    Case("transpose", lambda x: jnp.transpose(jnp.stack([x, -x]), (2, 0, 1))),
    Case("ne", lax.ne, ("f", "f"), grad=False),
    Case("cond", lambda i, x: lax.switch(i[0, 0], [lambda: x, lambda: -x, lambda: x * 3.0]),
         ("idx", "f"), label="switch"),
    # a user's own model or law (a heading's rotation, exponential gains, x ** 2, ...)
    # one case for all of them (one program a side, not 21): each output checked on its own
    Case("sin", lambda x: tuple(getattr(lax, name)(x) for name in VECTORISED),
         lanes=VECTOR_LANES, label="transcendental", outputs=VECTORISED),
    # atan2's derivative rules are sums of products (x dy - y dx) / (x^2 + y^2), which XLA
    # contracts into FMAs by the loops it fuses, and the two sides fuse different loops
    # (measured: 2 ulp on 1 of 96 jvp values in float32); its values are bit for bit
    Case("atan2", lax.atan2, ("f", "f"), lanes=VECTOR_LANES, derivative_ulps=4),
    Case("floor", lax.floor),
    Case("ceil", lax.ceil),
    Case("rem", lax.rem, ("f", "f")),
    Case("nextafter", lax.nextafter, ("f", "f"), grad=False),
    Case("square", lax.square),
    Case("integer_pow", lambda x: tuple(lax.integer_pow(x, y) for y in (2, 3, 5, -1, -2, 0)),
         label="y2_3_5_m1_m2_0"),
    Case("clamp", lambda lo, x: lax.clamp(lo, x, lo + 1.5), ("f", "f"), label="arrays"),
    Case("clamp", lambda x: lax.clamp(jnp.asarray(-0.5, x.dtype), x, jnp.asarray(0.5, x.dtype)),
         label="scalars"),
    Case("reshape", lambda x: lax.reshape(x, (3, 2))),
    Case("rev", lambda x: lax.rev(x, (0, 1))),
    Case("pad", lambda x, v: lax.pad(x, v[0, 0], [(1, -1, 1), (0, 2, 0)]), ("f", "f")),
    Case("iota", lambda x: x * lax.iota(x.dtype, 3)),
    Case("copy", lambda x: jnp.copy(x) * 2.0),
    Case("jit", lambda x, y: _jitted(x, y) * y, ("f", "f")),
    Case("optimization_barrier", lambda x, y: lax.optimization_barrier((x, y * 2.0)), ("f", "f")),
    Case("stop_gradient", lambda x: lax.stop_gradient(x) * x),
    Case("tile", lambda x: jnp.tile(x, (2, 1))),
    Case("split", lambda x: tuple(jnp.split(x, [1, 2], axis=1))),
    *INDEXING_CASES,
]


def _case_id(case):
    return case.prim + (f"-{case.label}" if case.label else "")


def _params():
    for case in CASES:
        for dtype in ((jnp.float32, jnp.float64) if case.floating else (None,)):
            yield pytest.param(case, dtype, id=_case_id(case) + (
                f"-{jnp.dtype(dtype).name}" if dtype else ""))


def _primitives(jaxpr) -> set:
    names = set()
    for eqn in jaxpr.eqns:
        names.add(eqn.primitive.name)
        if eqn.primitive.name == "jit":
            names |= _primitives(eqn.params["jaxpr"].jaxpr)
    return names


def _scalarized(fn, args):
    """fn run as the engine runs its step: batch-last arrays in and out, (B,) arrays inside."""
    first = [a[..., 0] for a in args]
    run = scalarize(fn, *first)
    out_shapes = jax.eval_shape(fn, *first)

    def fast(*xs):
        outs = run(*[to_elements(x) for x in xs])
        lanes = xs[0].shape[-1]
        return jax.tree_util.tree_map(lambda e, s: from_elements(e, lanes, s.dtype), outs,
                                      out_shapes, is_leaf=lambda v: isinstance(v, np.ndarray))
    return fast


def _vmapped(fn):
    return jax.vmap(fn, in_axes=-1, out_axes=-1)


def assert_same(actual, expected, what="", signed_zeros=True):
    """Bit for bit: same dtype and shape, NaN where NaN, every other value's bits (+0 / -0 too,
    unless not `signed_zeros`)."""
    for a, e in zip(jax.tree_util.tree_leaves(actual), jax.tree_util.tree_leaves(expected)):
        a, e = np.asarray(a), np.asarray(e)
        assert a.dtype == e.dtype and a.shape == e.shape, (what, a.dtype, e.dtype, a.shape)
        if np.issubdtype(a.dtype, np.floating):
            np.testing.assert_array_equal(np.isnan(a), np.isnan(e), err_msg=f"{what}: NaN")
            a, e = np.where(np.isnan(a), 0, a), np.where(np.isnan(e), 0, e)
            if not signed_zeros:
                a, e = np.where(a == 0, 0, a).astype(a.dtype), np.where(e == 0, 0, e).astype(e.dtype)
            bits = {4: np.uint32, 8: np.uint64}[a.dtype.itemsize]
            a, e = a.view(bits), e.view(bits)
        np.testing.assert_array_equal(a, e, err_msg=what)


def _cast(kind, x, dtype):
    return x.astype(dtype) if dtype is not None and kind in ("f", "fpos") else x


@pytest.mark.parametrize("case, dtype", list(_params()))
def test_primitive_matches_vmap(case, dtype):
    rng = np.random.default_rng(zlib.crc32(_case_id(case).encode()))
    args = [_cast(k, _input(k, rng, jnp.float64, case.lanes), dtype) for k in case.kinds]
    assert case.prim in _primitives(jax.make_jaxpr(case.fn)(*[a[..., 0] for a in args]).jaxpr)
    fast, slow = jax.jit(_scalarized(case.fn, args)), jax.jit(_vmapped(case.fn))
    assert_same(fast(*args), slow(*args), "values")
    assert_same(_scalarized(case.fn, args)(*args), _vmapped(case.fn)(*args), "eager")
    if not case.grad:
        return
    diff = [i for i, k in enumerate(case.kinds) if k in ("f", "fpos")]

    def on_diff(f):  # f as a function of the floating inputs only
        def g(*d):
            full = list(args)
            for i, v in zip(diff, d):
                full[i] = v
            return f(*full)
        return g

    primals = [args[i] for i in diff]
    tangents = [_floats(rng, p.dtype, specials=False, lanes=case.lanes) for p in primals]
    cotangent = jax.tree_util.tree_map(
        lambda o: jnp.asarray(rng.normal(size=o.shape), o.dtype), slow(*args))
    derivatives = []
    for f in (_scalarized(case.fn, args), _vmapped(case.fn)):
        g = on_diff(f)
        vjp = jax.jit(lambda p, c, g=g: jax.vjp(g, *p)[1](c))(primals, cotangent)
        jvp = jax.jit(lambda p, t, g=g: jax.jvp(g, p, t)[1])(primals, tangents)
        derivatives.append((vjp, jvp))
    (fast_vjp, fast_jvp), (slow_vjp, slow_jvp) = derivatives
    if case.derivative_eps:
        scale = max(float(jnp.max(jnp.abs(v))) for v in jax.tree_util.tree_leaves(
            (tangents, cotangent)))
        for got, want in zip(jax.tree_util.tree_leaves((fast_vjp, fast_jvp)),
                             jax.tree_util.tree_leaves((slow_vjp, slow_jvp))):
            got, want = np.asarray(got), np.asarray(want)
            np.testing.assert_array_equal(np.isnan(got), np.isnan(want))
            eps = float(np.finfo(got.dtype).eps)
            np.testing.assert_allclose(got, want, rtol=0, atol=case.derivative_eps * eps * scale)
        return
    if case.derivative_ulps:
        for got, want in zip(jax.tree_util.tree_leaves((fast_vjp, fast_jvp)),
                             jax.tree_util.tree_leaves((slow_vjp, slow_jvp))):
            got, want = np.asarray(got), np.asarray(want)
            np.testing.assert_array_equal(np.isnan(got), np.isnan(want))
            both = ~np.isnan(want) & (got != 0) & (want != 0)
            assert np.all(np.sign(got[both]) == np.sign(want[both]))
            bits = {4: np.int32, 8: np.int64}[got.dtype.itemsize]
            ulps = np.abs(np.abs(got[both]).view(bits).astype(np.int64)
                          - np.abs(want[both]).view(bits).astype(np.int64))
            assert np.max(ulps, initial=0) <= case.derivative_ulps
        return
    assert_same(fast_vjp, slow_vjp, "vjp", signed_zeros=False)
    assert_same(fast_jvp, slow_jvp, "jvp")


# ------------------------------------------- reductions and contractions: chains, in index order

def _joined(tree):
    """The leaves of ``tree``, flattened and concatenated: one array."""
    return jnp.concatenate([v.reshape(-1) for v in jax.tree_util.tree_leaves(tree)])


SUM_CASES = [
    Case("reduce_sum", lambda x: jnp.sum(x, axis=1), label="axis1"),
    Case("reduce_sum", jnp.sum, label="all"),
    Case("reduce_prod", lambda x: jnp.prod(x, axis=0)),
    Case("dot_general", lambda x, y: x @ y.T, ("f", "f"), label="matmul"),
    Case("dot_general", lambda x, y: jnp.einsum("ij,ij->j", x, y), ("f", "f"), label="batched"),
    # nonnegative, so that the bound's sum of magnitudes is this function of |x|
    Case("dot_general", lambda x: jnp.asarray([[1.0, 0.0], [2.0, 0.5], [0.0, 0.0]],
                                              x.dtype) @ x, label="constant_matrix"),
    # a scan is unrolled: XLA may contract a product of one iteration into the next one's sum
    # (an FMA), which the vmapped loop cannot (measured: 1 ulp on 5 of 42 values); nonnegative
    # constants, as above
    Case("scan", lambda x: lax.fori_loop(0, 3, lambda i, c: c * 0.5 + x, x), label="fori_loop"),
    Case("scan", lambda x: _joined(lax.scan(
        lambda c, a: (c * 0.5 + a * jnp.asarray([1.0, 2.0, 0.25], x.dtype), c + a), x[0], x,
        reverse=True)), label="reverse_with_outputs"),
]
"""Their sums and products are chains in row-major index order, as the engine's own
``matvec`` (models/base.py); XLA may associate a reduction or a dot differently, so these agree
with vmap to rounding: within the error bound of recursive summation, gamma_n * sum |terms|
with gamma_n = n u / (1 - n u) (Higham, Accuracy and Stability, eq. 4.4), n the number of terms
plus one for a product's rounding and u the unit roundoff (checked with n doubled, since the
two sides each carry such an error), and exactly where the values are not finite."""

EXACT_REDUCTIONS = [
    Case("reduce_max", lambda x: jnp.max(x, axis=1)),
    Case("reduce_min", lambda x: jnp.min(x, axis=0)),
    Case("reduce_and", lambda b: jnp.all(b, axis=1), ("bool",), grad=False, floating=False),
    Case("reduce_or", lambda b: jnp.any(b, axis=0), ("bool",), grad=False, floating=False),
    Case("reduce_xor", lambda u: jnp.bitwise_xor.reduce(u, axis=1),
         ("u32",), grad=False, floating=False),
]
"""Max, min, and, or and xor do not round: bit for bit, NaN included."""


def _sum_bound(case, args, dtype):
    """Per output, gamma_{2n} * (the value computed on |terms|, in float64)."""
    u = float(np.finfo(dtype).eps) / 2
    magnitudes = [jnp.abs(a).astype(jnp.float64) for a in args]
    first = [a[..., 0] for a in args]
    n = max(int(np.prod(a.shape)) for a in first) + 1
    gamma = 2 * n * u / (1 - 2 * n * u)
    return gamma * np.asarray(_vmapped(case.fn)(*magnitudes)), n


@pytest.mark.parametrize("dtype", [jnp.float32, jnp.float64])
@pytest.mark.parametrize("case", SUM_CASES, ids=_case_id)
def test_sums_and_contractions_match_vmap_to_rounding(case, dtype):
    rng = np.random.default_rng(zlib.crc32(_case_id(case).encode()))
    args = [_cast(k, _input(k, rng, jnp.float64), dtype) for k in case.kinds]
    assert case.prim in _primitives(jax.make_jaxpr(case.fn)(*[a[..., 0] for a in args]).jaxpr)
    fast = np.asarray(jax.jit(_scalarized(case.fn, args))(*args))
    slow = np.asarray(jax.jit(_vmapped(case.fn))(*args))
    assert fast.dtype == slow.dtype == dtype and fast.shape == slow.shape
    finite = np.isfinite(slow)  # specials: NaN where NaN, the same infinities
    np.testing.assert_array_equal(np.isnan(fast), np.isnan(slow))
    np.testing.assert_array_equal(fast[~finite & ~np.isnan(slow)], slow[~finite & ~np.isnan(slow)])
    # rounding, on finite inputs (a special value spreads over a whole sum)
    finite_args = [_cast(k, _floats(rng, jnp.float64, specials=False), dtype) for k in case.kinds]
    fast = np.asarray(jax.jit(_scalarized(case.fn, finite_args))(*finite_args))
    slow = np.asarray(jax.jit(_vmapped(case.fn))(*finite_args))
    bound, _ = _sum_bound(case, finite_args, dtype)
    assert np.all(np.isfinite(slow))
    assert np.all(np.abs(fast.astype(np.float64) - slow) <= bound)
    # derivatives: each side is JAX's own rules on its own operations
    cot = jnp.asarray(rng.normal(size=slow.shape), dtype)
    derivatives = [jax.jit(lambda *a, f=f: jax.vjp(f, *a)[1](cot))(*finite_args)
                   for f in (_scalarized(case.fn, finite_args), _vmapped(case.fn))]
    scale = max(float(np.max(np.abs(np.asarray(a)))) for a in finite_args) * float(jnp.max(jnp.abs(cot)))
    n = max(int(np.prod(a.shape[:-1])) for a in finite_args) + 1
    for got, want in zip(*derivatives):
        np.testing.assert_allclose(np.asarray(got), np.asarray(want), rtol=0,
                                   atol=4 * n * float(np.finfo(dtype).eps) * scale)


@pytest.mark.parametrize("case", EXACT_REDUCTIONS, ids=_case_id)
def test_max_min_and_logical_reductions_match_vmap_bit_for_bit(case):
    rng = np.random.default_rng(zlib.crc32(_case_id(case).encode()))
    for dtype in ((jnp.float32, jnp.float64) if case.floating else (None,)):
        args = [_cast(k, _input(k, rng, jnp.float64), dtype) for k in case.kinds]
        assert case.prim in _primitives(jax.make_jaxpr(case.fn)(*[a[..., 0] for a in args]).jaxpr)
        assert_same(jax.jit(_scalarized(case.fn, args))(*args), jax.jit(_vmapped(case.fn))(*args),
                    "values", signed_zeros=False)


def test_the_table_covers_exactly_the_supported_primitives():
    seen = set()
    rng = np.random.default_rng(0)
    for case in CASES + SUM_CASES + EXACT_REDUCTIONS:
        args = [_input(k, rng, jnp.float32)[..., 0] for k in case.kinds]
        seen |= _primitives(jax.make_jaxpr(case.fn)(*args).jaxpr)
    assert seen == SUPPORTED, (sorted(seen - SUPPORTED), sorted(SUPPORTED - seen))


# ------------------------------------------------------------------ NaN and inf through constants

CONSTANT_CASES = {
    "x*0": lambda x: x * 0.0,
    "0*x": lambda x: 0.0 * x,
    "x*zeros": lambda x: x * jnp.zeros(SHAPE),
    "x*[0,1,2]": lambda x: x * jnp.array([0.0, 1.0, 2.0]),
    "x*1": lambda x: x * 1.0,
    "1*x": lambda x: 1.0 * x,
    "x/1": lambda x: x / 1.0,
    "x+0": lambda x: x + 0.0,
    "0+x": lambda x: 0.0 + x,
    "x-0": lambda x: x - 0.0,
    "0-x": lambda x: 0.0 - x,
    "x*0+y": lambda x: x * 0.0 + jnp.stack([x[1], x[0]]),
    "const_matvec": lambda x: const_matvec(np.array([[1.0, 0.0], [0.0, 2.0], [0.0, 0.0]]), x),
}


@pytest.mark.parametrize("dtype", [jnp.float32, jnp.float64])
@pytest.mark.parametrize("name", list(CONSTANT_CASES))
def test_constant_operands_keep_nan_and_inf(name, dtype):
    """Constant folding (x * 1, x + 0, ...) is exact for every input; x * 0 is computed, so
    0 * inf and NaN * 0 are NaN as in the vmapped function."""
    fn = CONSTANT_CASES[name]
    x = jnp.asarray(np.array([np.nan, np.inf, -np.inf, 0.0, -0.0, 1.5, -2.0]), dtype)
    x = jnp.broadcast_to(x, SHAPE + (B,)) * jnp.asarray([[1.0], [-1.0]], dtype)[..., None]
    fast = jax.jit(_scalarized(fn, [x]))(x)
    assert_same(fast, jax.jit(_vmapped(fn))(x), name)
    if name in ("x*0", "0*x", "x*zeros", "x*0+y"):
        assert np.all(np.isnan(np.asarray(fast)[..., :3]))  # NaN * 0, inf * 0, -inf * 0
    if name == "const_matvec":  # every row has a 0 times a non-finite x[0] or x[1]
        assert np.all(np.isnan(np.asarray(fast)[..., :3]))


# ------------------------------------------------------------------------------- refusals


@pytest.mark.parametrize("fn, name", [
    (lax.lgamma, "lgamma"),
    (lambda x: jax.jit(jnp.cumsum)(x) + 1.0, "cumsum"),  # inside a jit call
    (lambda x: jnp.sort(x, axis=0), "sort"),
    (lambda x: jnp.argmax(x, axis=0), "argmax"),
    (lambda x: lax.while_loop(lambda c: c[0, 0] < 10.0, lambda c: c * 2.0, x), "while"),
])
def test_unsupported_primitives_are_refused_by_name(fn, name):
    """When the step is evaluated on values computed from its inputs (at trace time: nothing
    is compiled or run)."""
    run = scalarize(fn, jnp.ones(SHAPE))
    with pytest.raises(NotImplementedError, match=f"primitive '{name}' is not supported"):
        run(to_elements(jnp.ones(SHAPE + (B,))))


def test_a_primitive_with_effects_is_refused_even_on_constants():
    """A print or callback must run every sample: folding it into a constant at trace time
    would run it once."""
    run = scalarize(lambda x: (jax.debug.print("{}", 1.0), x * 2.0)[1], jnp.ones(SHAPE))
    with pytest.raises(NotImplementedError, match="'debug_print' has effects"):
        run(to_elements(jnp.ones(SHAPE + (B,))))


_A = np.array([[2.0, 0.5, 0.0], [0.1, 1.5, 0.3], [0.0, 0.2, 1.0]])
_THRUSTERS = np.array([[1.0, 0.0, -1.0, 0.0], [0.0, 1.0, 0.0, -1.0], [0.2, 0.2, 0.2, 0.2]])
FOLDED = {
    # a matrix's inverse or pseudo-inverse (LU, SVD, ...), then a product with the state
    "inv": (lambda x: jnp.linalg.inv(jnp.asarray(_A, x.dtype)) @ x.T, np.linalg.inv(_A)),
    "pinv": (lambda x: jnp.linalg.pinv(jnp.asarray(_THRUSTERS, x.dtype)) @ x.T,
             np.linalg.pinv(_THRUSTERS)),
    # elementwise: a sort, a custom derivative, lgamma of constants
    "sort": (lambda x: x * jnp.sort(jnp.asarray([3.0, -1.0, 2.0], x.dtype)), None),
    "relu": (lambda x: x * jax.nn.relu(jnp.asarray([-1.0, 0.0, 2.0], x.dtype)), None),
    "lgamma": (lambda x: x * lax.lgamma(jnp.asarray([0.5, 1.5, 7.25], x.dtype)), None),
}
FOLDED_TRUTH = {"lgamma": (scipy.special.gammaln(np.array([0.5, 1.5, 7.25])), 32)}
"""lgamma of a constant inside the vmapped program is not the eager lgamma of the fold: XLA
folds the program's constants with its own evaluator (measured: lgamma(0.5) 5 eps above the
true value there, 2 eps below it eagerly, as in a compiled kernel). So both sides are checked
against the true constants (scipy) within this many eps; lgamma(1.5), near a root, is 24 eps
off on both."""


@pytest.mark.parametrize("dtype", [jnp.float32, jnp.float64])
@pytest.mark.parametrize("name", list(FOLDED))
def test_any_primitive_on_constants_is_evaluated_when_traced(name, dtype):
    """A primitive outside SUPPORTED whose operands are all constants (a model's constant matrix
    and its inverse) is evaluated at trace time: the step then runs on the fast layouts.
    Elementwise uses are bit for bit with vmap (the same primitive on the same constants); a
    product with the state is a chain of products and adds (dot_general above), so to the
    bound of recursive summation on |M| |x|, with n the terms per output plus one."""
    fn, matrix = FOLDED[name]
    x = _floats(np.random.default_rng(zlib.crc32(name.encode())), dtype, specials=matrix is None,
                lanes=VECTOR_LANES)
    fast = np.asarray(jax.jit(_scalarized(fn, [x]))(x))
    slow = np.asarray(jax.jit(_vmapped(fn))(x))
    if matrix is None and name not in FOLDED_TRUTH:
        assert_same(fast, slow, name)
        return
    if matrix is None:
        truth, eps = FOLDED_TRUTH[name]
        want = np.asarray(x, np.float64) * truth[None, :, None]
        np.testing.assert_array_equal(np.isnan(fast), np.isnan(slow))
        for side in (fast, slow):
            np.testing.assert_allclose(side, want, rtol=eps * float(np.finfo(dtype).eps))
        return
    u = float(np.finfo(dtype).eps) / 2
    n = matrix.shape[1] + 1
    bound = 2 * n * u / (1 - 2 * n * u) * np.einsum(
        "ij,jkl->ikl", np.abs(matrix), np.abs(np.swapaxes(np.asarray(x, np.float64), 0, 1)))
    assert fast.shape == slow.shape == bound.shape
    assert np.all(np.abs(fast.astype(np.float64) - slow) <= bound)


@pytest.mark.parametrize("fn, message", [
    (lambda x: x[(x[0, 0] > 0).astype(jnp.int32)], "'dynamic_slice' with indices computed from"),
    (lambda x: jnp.take(x, (x[0] > 0).astype(jnp.int32), axis=1),
     "'gather' with indices computed from"),
    (lambda x: x.at[(x[0, 0] > 0).astype(jnp.int32)].add(1.0),
     "'scatter-add' with indices computed from"),
    (lambda x: x[jnp.array([0, 2])], "'gather' with an index out of bounds under "
                                     "mode='promise_in_bounds'"),
    (lambda x: x.at[jnp.array([0, 7])].add(1.0, mode="promise_in_bounds"),
     "'scatter-add' with an index out of bounds under mode='promise_in_bounds'"),
    (lambda x: x.at[jnp.array([0, 0]), 1].set(x[:, 0]), "'scatter' with two values set into one"),
])
def test_indices_unknown_at_trace_time_or_undefined_by_jax_are_refused(fn, message):
    """An index computed from the state has no position when the step is traced, and JAX leaves
    a promised-in-bounds index that is not, and two values set into one element, undefined:
    all refused (path='auto' then runs the step on the vmapped path), when the step is
    evaluated. (A scatter-add of repeated indices is defined: test_primitive_matches_vmap.)"""
    x = jnp.ones(SHAPE + (B,))
    run = scalarize(fn, x[..., 0])
    with pytest.raises(NotImplementedError, match=message):
        run(to_elements(x))


@jax.custom_jvp
def _cube_with_rule(x):
    return x ** 3


@_cube_with_rule.defjvp
def _cube_jvp(primals, tangents):
    (x,), (t,) = primals, tangents
    return x ** 3, 7.0 * t  # deliberately not 3 x^2 t


@jax.custom_vjp
def _twice_with_rule(x):
    return 2.0 * x


_twice_with_rule.defvjp(lambda x: (2.0 * x, None), lambda _, g: (5.0 * g,))


@pytest.mark.parametrize("fn, prim", [(_cube_with_rule, "custom_jvp_call"),
                                      (_twice_with_rule, "custom_vjp_call")])
def test_custom_derivatives_are_refused(fn, prim):
    """A custom rule would be lost (the body differentiated instead), so scalarize refuses it;
    the vmapped path keeps the rule."""
    x = jnp.full(SHAPE, 1.5)
    batch = to_elements(jnp.full(SHAPE + (B,), 1.5))
    with pytest.raises(NotImplementedError, match=f"'{prim}'.*path='vmap'"):
        scalarize(fn, x)(batch)
    with pytest.raises(NotImplementedError, match=prim):  # inside a jit call too
        scalarize(jax.jit(lambda v: fn(v) + 1.0), x)(batch)
    grad = jax.grad(lambda v: jnp.sum(_vmapped(fn)(v)))(jnp.full(SHAPE + (B,), 1.5))
    np.testing.assert_array_equal(grad, 7.0 if fn is _cube_with_rule else 5.0)
