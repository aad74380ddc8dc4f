"""The native CPU time loop (engine/native.py, native_codegen.py, native_build.py).

- Primitive by primitive (the table of tests/test_scalarize.py, every primitive the fast path
  emits): the per-team function scalarized as the engine does it, run as a one-sample native
  kernel on 7 lanes (padded to whole blocks) whose inputs include NaN, +-inf and +-0, against
  ``jax.vmap`` of the same function. Bit for bit: the kernel computes each IEEE operation
  (correctly rounded, NaN propagation as XLA's), except tanh and pow, which are libm's and not
  XLA's approximations: those within a few units in the last place.
- The engine: the default config runs the native loop on the CPU (so the oracle tests of
  test_engine_vs_oracle.py and others check it); native and XLA loops agree on the bench
  workload in float64 to rounding-driven tolerances; results do not depend on the chunk size;
  recorded trajectories agree; gradients are the XLA loop's, bit for bit.
- Refusals and fallbacks: an unsupported primitive, no compiler, a kernel id that is not
  registered (an error of the call, not a crash), a bad ``SimConfig.kernel``.
- The library cache: a second build reuses the compiled library.
"""

from __future__ import annotations

import os
import subprocess
import sys
import threading
import time
import zlib
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.special
from jax import lax
from test_scalarize import CASES, INDEXING_CASES, _case_id, _cast, _input, _primitives, _vmapped, assert_same

from mowr_jax.commands.simulate_cmd import example_batch
from mowr_jax.engine import SimConfig, native, native_build, simulate, simulate_chunk
from mowr_jax.engine.native_codegen import SUPPORTED as NATIVE_SUPPORTED
from mowr_jax.engine.scalarize import SUPPORTED, flatten_elements, scalarize


def _in_float64(fn):
    """fn computed in float64 (numpy's, within 1 ulp of the true value there), for a float32
    reference rounded once from it."""
    return lambda *xs: fn(*[np.asarray(x, np.float64) for x in xs])


LIBM = {"tanh": np.tanh, "pow": np.power,
        **{name: _in_float64(getattr(np, numpy_name)) for name, numpy_name in (
            ("sin", "sin"), ("cos", "cos"), ("tan", "tan"), ("asin", "arcsin"),
            ("acos", "arccos"), ("atan", "arctan"), ("atan2", "arctan2"), ("sinh", "sinh"),
            ("cosh", "cosh"), ("asinh", "arcsinh"), ("acosh", "arccosh"),
            ("atanh", "arctanh"), ("exp", "exp"), ("exp2", "exp2"), ("expm1", "expm1"),
            ("log", "log"), ("log1p", "log1p"), ("cbrt", "cbrt"))},
        "erf": _in_float64(scipy.special.erf), "erfc": _in_float64(lambda x: _erfc(x)),
        "logistic": _in_float64(scipy.special.expit),
        "rsqrt": _in_float64(lambda x: 1.0 / np.sqrt(x))}
"""tanh, pow and the other transcendental functions (sin, exp, erf, ...) are libm's in the
kernel (logistic is 1 / (1 + exp(-x)), rsqrt 1 / sqrt(x)), and XLA's own approximations in the
XLA loop (XLA's float64 tanh was measured 7 ulp from libm's): the kernel is checked against
numpy's and scipy's (within 1 ulp of the true value like libm's; for float32 computed in
float64 and rounded once), to 2 ulp (3 for logistic and rsqrt, two and three roundings after
libm's), and for NaN, inf and sign against XLA. Values that are subnormal in the reference are
zeros in both loops (they flush subnormals; see the subnormal test below)."""
LIBM_ULPS = {"logistic": 3, "rsqrt": 3}
LIBM_ULPS_FLOAT64 = {"erfc": 8, "erf": 3}
"""The float64 references' own errors, measured against mpmath at 200 bits on 22 000 points of
[-5, 27] (2026-12-25): scipy's erf 2 ulp, the erfc below 6 ulp (scipy's own erfc, cephes, was
496 ulp off in the tail, so it is not the reference); glibc's erf and erfc 1 and 2 ulp (its
manual: 1 and 5). The bound is the sum. Rounded from float64, the float32 references are within
0.5 float32 ulp, so float32 keeps 2."""


def _erfc(x):
    """erfc in float64 within 6 ulp: scipy's erfc below 0.5, else erfcx(x) exp(-x^2) with x^2
    split exactly into hi + lo (Dekker), exp(-x^2) = exp(-hi) (1 - lo)."""
    x = np.asarray(x, np.float64)
    hi = x * x
    c = 134217729.0 * x
    xh = c - (c - x)
    xl = x - xh
    lo = ((xh * xh - hi) + 2 * xh * xl) + xl * xl
    with np.errstate(all="ignore"):
        tail = scipy.special.erfcx(x) * np.exp(-hi) * (1 - lo)
    # below 0.5, and where erfc is 0 or subnormal (flushed: see LIBM), scipy's
    return np.where((x < 0.5) | ~(x < 27.0), scipy.special.erfc(x), tail)

B = 7


def _native_fn(fn, args):
    """fn run as the engine runs its step in the native loop: scalarized, flat (lanes,)
    elements in, one sample of the kernel, the outputs as the new carry."""
    first = [a[..., 0] for a in args]
    run = scalarize(fn, *first)
    out_shapes = jax.eval_shape(fn, *first)
    out_leaves, out_def = jax.tree_util.tree_flatten(out_shapes)
    p_flat, p_rebuild = flatten_elements(list(args))
    c0 = [jnp.zeros(s.shape + (B,), s.dtype) for s in out_leaves]
    c_flat, c_rebuild = flatten_elements(c0)

    def step(p, c, k):
        outs = run(*p_rebuild(p))
        leaves = jax.tree_util.tree_leaves(outs, is_leaf=lambda v: isinstance(v, np.ndarray))
        lanes = c[0].shape[0]
        return [jnp.broadcast_to(jnp.asarray(e, s.dtype), (lanes,))
                for leaf, s in zip(leaves, out_leaves) for e in leaf.reshape(-1)], []

    call = native.build(step, p_flat, c_flat, 1, 0)

    def fast(*xs):
        new, _ = call(flatten_elements(list(xs))[0], c_flat)
        tree = c_rebuild(new)
        return jax.tree_util.tree_unflatten(out_def, [jnp.stack(list(e.reshape(-1))).reshape(
            s.shape + (B,)) for e, s in zip(tree, out_leaves)])
    return fast


def _native_params():
    for case in CASES:
        if case.prim not in NATIVE_SUPPORTED:  # structural: scalarize removes them
            continue
        for dtype in ((jnp.float32, jnp.float64) if case.floating else (None,)):
            yield pytest.param(case, dtype, id=_case_id(case) + (
                f"-{jnp.dtype(dtype).name}" if dtype else ""))


def _ulps(a, b):
    a, b = np.asarray(a), np.asarray(b)
    bits = {4: np.int32, 8: np.int64}[a.dtype.itemsize]
    ia, ib = a.view(bits).astype(np.int64), b.view(bits).astype(np.int64)
    return np.abs(ia - ib)


@pytest.mark.parametrize("case, dtype", list(_native_params()))
def test_native_primitive_matches_vmap(case, dtype):
    rng = np.random.default_rng(zlib.crc32(_case_id(case).encode()))
    args = [_cast(k, _input(k, rng, jnp.float64), dtype) for k in case.kinds]
    assert case.prim in _primitives(jax.make_jaxpr(case.fn)(*[a[..., 0] for a in args]).jaxpr)
    fast, slow = jax.jit(_native_fn(case.fn, args)), jax.jit(_vmapped(case.fn))
    got, want = fast(*args), slow(*args)
    names = case.outputs or (case.prim,)
    if not any(name in LIBM for name in names):
        assert_same(got, want, "values")
        return
    for name, g, w in zip(names, jax.tree_util.tree_leaves(got), jax.tree_util.tree_leaves(want)):
        _check_libm(name, np.asarray(g), np.asarray(w), args)


@pytest.mark.parametrize("dtype", [jnp.float32, jnp.float64])
def test_indexing_and_branches_run_in_the_native_kernel_bit_for_bit(dtype):
    """The gathers, scatters, dynamic slices and conds of test_scalarize.py's INDEXING_CASES,
    and stop_gradient, as one kernel: scalarize turns them into moved references, selects and
    elementwise operations, which the kernel computes as XLA does."""
    rng = np.random.default_rng(11)
    args = [_cast("f", _input("f", rng, jnp.float64), dtype) for _ in range(2)]

    def fn(x, y):
        return (lax.stop_gradient(x) * y,
                *[case.fn(*(x, y)[:len(case.kinds)]) for case in INDEXING_CASES])

    got = jax.jit(_native_fn(fn, args))(*args)
    # the references one program a case: XLA CPU aborts on the vmapped drop- and clip-mode
    # scatters in one program under the multi-output fusion the suite sets (a check failure in
    # its symbolic_map.cc, jax 0.10.2; each alone compiles)
    want = [jax.jit(_vmapped(lambda x, y: lax.stop_gradient(x) * y))(*args)] + [
        jax.jit(_vmapped(case.fn))(*args[:len(case.kinds)]) for case in INDEXING_CASES]
    assert_same(got, tuple(want), "values")


def _check_libm(name, got, want, args):
    """The kernel's libm value ``got`` of primitive ``name`` against XLA's ``want`` (NaN, inf,
    sign) and numpy's or scipy's (LIBM_ULPS)."""
    np.testing.assert_array_equal(np.isnan(got), np.isnan(want), err_msg=name)
    finite = np.isfinite(want)
    np.testing.assert_array_equal(got[~finite & ~np.isnan(want)], want[~finite & ~np.isnan(want)],
                                  err_msg=name)
    assert np.all((np.sign(got[finite]) == np.sign(want[finite])) | (got[finite] == 0)), name
    with np.errstate(all="ignore"):
        ref = np.asarray(LIBM[name](*[np.asarray(a) for a in args]), got.dtype)
    ref = np.where(np.abs(ref) < np.finfo(ref.dtype).tiny, np.zeros_like(ref), ref)
    ulps = _ulps(np.abs(got[finite]), np.abs(ref[finite]))
    bound = LIBM_ULPS_FLOAT64.get(name) if got.dtype == np.float64 else None
    assert np.max(ulps, initial=0) <= (bound or LIBM_ULPS.get(name, 2)), name


def _saturating_floats(dtype, target) -> np.ndarray:
    """(n,) values of ``dtype`` at and around the ends of ``target``'s range, where a
    conversion saturates: each end as C's (double) of it, its neighbours in ``dtype`` and the
    next integers, with NaN, +-inf, +-0, fractions of either sign, huge values and random ones."""
    info, f = np.iinfo(target), np.finfo(dtype)
    ends = [np.asarray(float(np.float64(b)), dtype) for b in (info.min, info.max)]
    near = [np.nextafter(e, np.asarray(d * np.inf, dtype)) for e in ends for d in (-1, 1)]
    steps = [np.asarray(float(b) + d, dtype) for b in (info.min, info.max) for d in (-1.0, 1.0)]
    special = [np.nan, np.inf, -np.inf, 0.0, -0.0, 0.5, -0.5, 0.999, -0.999, 1.0, -1.0,
               f.max, -f.max, 1e30, -1e30, 2.0**31, 2.0**32, 2.0**63, 2.0**64]
    rng = np.random.default_rng(7)
    scale = rng.choice([1.0, 1e3, 1e9, 1e19], size=60)
    return np.concatenate([np.asarray(ends + near + steps + special, dtype),
                           np.asarray(rng.normal(size=60) * scale, dtype)])


@pytest.mark.parametrize("src", ["float32", "float64"])
@pytest.mark.parametrize("dst", ["int32", "uint32", "int64", "uint64"])
def test_a_float_to_int_conversion_saturates_as_xlas(src, dst):
    """float -> int in the kernel (vector instructions: ``ftoi``) against XLA's conversion:
    NaN gives 0, values at or beyond either end of the range that end, the rest truncate;
    bit for bit, at and next to each end."""
    (x,) = _lanes_of(_saturating_floats(src, dst))  # (m, B)
    fast = jax.jit(_native_fn(lambda v: v.astype(dst), [x]))
    got, want = fast(x), jax.jit(lambda v: v.astype(dst))(x)
    assert got.dtype == want.dtype == np.dtype(dst)
    np.testing.assert_array_equal(np.asarray(got), np.asarray(want))


def _edge_floats(dtype) -> np.ndarray:
    """Values where max, min and sign have their corner cases: NaN, +-inf, +-0, +-1, the
    smallest normal number and the largest finite one, a fraction, each sign. (Subnormal
    numbers apart: XLA CPU flushes them to zero, the kernel does not; see below.)"""
    f = np.finfo(dtype)
    return np.asarray([np.nan, np.inf, -np.inf, 0.0, -0.0, 1.0, -1.0, 2.5, -2.5, f.tiny, -f.tiny,
                       f.max, -f.max], dtype)


def _lanes_of(*columns):
    """(n,) columns padded with zeros to whole blocks of B lanes: (m, B) arrays."""
    pad = -columns[0].size % B
    return [jnp.asarray(np.concatenate([c, np.zeros(pad, c.dtype)]).reshape(-1, B))
            for c in columns]


@pytest.mark.parametrize("dtype", ["float32", "float64"])
@pytest.mark.parametrize("name, fn", [("max", lax.max), ("min", lax.min)])
def test_max_and_min_are_xlas_bit_for_bit_on_every_pair_of_edge_values(dtype, name, fn):
    """The kernel's max / min (both operand orders of the machine's max, their AND or OR, then
    the NaNs put back) against XLA's on all ordered pairs of the edge values: the larger (or
    smaller) number, +0 from max(+0, -0) and -0 from min in either order, NaN from a NaN on
    either side; every bit of every other value."""
    v = _edge_floats(dtype)
    pairs = np.repeat(v, v.size), np.tile(v, v.size)
    a, b = _lanes_of(*pairs)
    got, want = jax.jit(_native_fn(fn, [a, b]))(a, b), jax.jit(fn)(a, b)
    assert_same(got, want, name)
    both_zero = (pairs[0] == 0) & (pairs[1] == 0)  # (+0, +0), (+0, -0), (-0, +0), (-0, -0)
    zeros = np.asarray(got).reshape(-1)[:pairs[0].size][both_zero]
    assert np.signbit(zeros).tolist() == ([False, False, False, True] if name == "max"
                                          else [False, True, True, True])


@pytest.mark.parametrize("dtype", ["float32", "float64"])
def test_sign_is_xlas_bit_for_bit_on_the_edge_values(dtype):
    """sign in the kernel (a's sign bit on 1.0 where |a| > 0, a itself elsewhere) against
    XLA's: -1 and 1 down to the smallest normal number and at inf, the zero of each sign, NaN."""
    (x,) = _lanes_of(_edge_floats(dtype))
    got, want = jax.jit(_native_fn(lax.sign, [x]))(x), jax.jit(lax.sign)(x)
    assert_same(got, want, "sign")
    got = np.asarray(got).reshape(-1)
    assert np.isnan(got[0]) and got[1:13].tolist() == [1, -1, 0, 0, 1, -1, 1, -1, 1, -1, 1, -1]
    assert np.signbit(got[3:5]).tolist() == [False, True]


@pytest.mark.parametrize("dtype", ["float32", "float64"])
def test_subnormal_numbers_are_zeros_in_both_loops_and_sign_passes_them_through(dtype):
    """XLA CPU computes with subnormal inputs and results flushed to zero (FTZ and DAZ), and the
    kernel runs on XLA's threads in the same mode: on +-the smallest subnormal number s, 4 s
    and +-0 the two agree bit for bit (arithmetic, compares, max, min; abs and neg move bits,
    so s stays s). One known difference, pinned here (docs/performance.md): sign(+-s), which
    XLA gives as +-0 and the kernel as +-s itself (s is not > 0 in that mode, so the kernel
    passes it through as it does a zero); the next operation reads it as a zero again."""
    s = np.finfo(dtype).smallest_subnormal
    v = np.asarray([s, -s, s, -s, 4 * s, 0.0], dtype)
    w = np.asarray([0.0, -0.0, s, s, 0.0, s], dtype)
    fns = {"max": lax.max, "min": lax.min, "add": lambda a, b: a + b,
           "mul": lambda a, b: a * np.asarray(1.5, dtype), "gt": lambda a, b: a > b,
           "eq": lambda a, b: a == b, "abs": lambda a, b: jnp.abs(a), "neg": lambda a, b: -a,
           "sign": lambda a, b: lax.sign(a)}
    a, b = _lanes_of(v, w)
    for name, fn in fns.items():
        got = np.asarray(jax.jit(_native_fn(fn, [a, b]))(a, b)).reshape(-1)[:v.size]
        want = np.asarray(jax.jit(fn)(a, b)).reshape(-1)[:v.size]
        if name == "sign":
            np.testing.assert_array_equal(want, np.zeros(v.size, dtype))
            assert np.signbit(want).tolist() == np.signbit(v).tolist()
            assert got.tobytes() == v.tobytes()  # the input, bit for bit
        else:
            assert got.tobytes() == want.tobytes(), name
    assert np.asarray(jax.jit(lambda x: x * 1.5)(jnp.asarray(v))).tolist()[:2] == [0.0, 0.0]


@pytest.mark.parametrize("dtype", ["float32", "float64"])
def test_the_steps_finiteness_test_is_all_isfinite_on_every_path(dtype):
    """The step's NaN / inf test (engine/step.py ``_all_finite``: the finiteness of one sum of
    v * 0) is ``all(isfinite(v))`` of its inputs, in the kernel and in XLA: a NaN, +inf or -inf
    in any one element of any input is seen, and none is seen among finite values however large
    (the largest finite number, whose sum would overflow), small (subnormal) or signed (-0)."""
    from mowr_jax._agents import UNROLLED
    from mowr_jax.engine.step import _all_finite

    f = np.finfo(dtype)
    shapes = [(3, 2, 3), (3, 3), (3, 2, 3)]  # x_next, u, estimate (N, rho, C), (N, C), ...
    size = sum(int(np.prod(sh)) for sh in shapes)
    rng = np.random.default_rng(3)
    base = rng.choice([f.max, -f.max, -0.0, 0.0, f.smallest_subnormal, 1.0, -2.5], size=size)
    columns = [base.copy()]  # all finite: the sum of the values themselves would overflow
    for pos in range(size):  # one special value at every position in turn
        for bad in (np.nan, np.inf, -np.inf):
            col = base.copy()
            col[pos] = bad
            columns.append(col)
    flat = np.stack(columns, axis=-1).astype(dtype)  # (size, teams)
    parts, start = [], 0
    for sh in shapes:
        n = int(np.prod(sh))
        parts.append(jnp.asarray(flat[start:start + n].reshape(sh + (flat.shape[1],))))
        start += n
    want = np.all(np.isfinite(flat), axis=0)
    assert want.sum() == 1 and not want[1:].any()

    def test(a, b, c):
        return _all_finite(UNROLLED, a, b, c)

    xla = jax.jit(jax.vmap(test, in_axes=-1))(*parts)
    np.testing.assert_array_equal(np.asarray(xla), want)
    teams = flat.shape[1]
    pad = [jnp.concatenate([x, jnp.repeat(x[..., -1:], -teams % B, axis=-1)], axis=-1)
           for x in parts]  # whole groups of the B teams _native_fn runs
    kernel = jax.jit(_native_fn(test, [x[..., :B] for x in pad]))
    got = np.concatenate([np.asarray(kernel(*[x[..., i:i + B] for x in pad])).reshape(-1)
                          for i in range(0, teams, B)])[:teams]
    np.testing.assert_array_equal(got, want)


@pytest.mark.parametrize("dtype", ["float32", "float64"])
def test_the_compared_max_magnitude_compares_as_the_float_max_on_every_path(dtype):
    """metrics.compared_max_magnitude (the integer max of the magnitudes' bits) against the
    float max it replaces, ``max(lead_max(|a|))``: every threshold test (<= and >, thresholds
    from 0 to inf) the same, in the kernel and in XLA, with NaN, +-inf, +-0, subnormal, normal
    and the largest values among the elements; NaN exactly where the float max is NaN, and the
    same value wherever no subnormal or NaN is involved."""
    from mowr_jax._agents import UNROLLED
    from mowr_jax._lanes import lead_max
    from mowr_jax.metrics import compared_max_magnitude

    f = np.finfo(dtype)
    pool = np.asarray([np.nan, -np.nan, np.inf, -np.inf, 0.0, -0.0, f.smallest_subnormal,
                       -f.smallest_subnormal, f.tiny, 1e-3, -1e-3, 0.5, -2.0, f.max, -f.max],
                      dtype)
    rng = np.random.default_rng(5)
    teams = 7 * 40
    rare = np.isnan(pool) | ((np.abs(pool) > 0) & (np.abs(pool) < f.tiny))
    weight = np.where(rare, 0.004, 1.0)
    x = rng.choice(pool, size=(3, 2, 3, teams), p=weight / weight.sum())
    x[..., :pool.size] = pool[None, None, None, :]  # each value alone in a team
    x[0, 0, 0, pool.size:2 * pool.size] = pool  # and among finite ones
    x[..., pool.size:2 * pool.size] = np.where(np.arange(18).reshape(3, 2, 3)[..., None] == 0,
                                                x[..., pool.size:2 * pool.size], 0.25)
    thresholds = np.asarray([0.0, f.tiny, 1e-3, 0.25, 1.0, f.max, np.inf], dtype)

    def tests(fn):
        def run(a):
            m = fn(a)
            return [m] + [m <= t for t in thresholds] + [m > t for t in thresholds]
        return run

    new = tests(lambda a: compared_max_magnitude(a, (1, 2), UNROLLED))
    old = tests(lambda a: UNROLLED.max(lead_max(jnp.abs(a), (1, 2))))
    xs = jnp.asarray(x)
    want = jax.jit(jax.vmap(old, in_axes=-1))(xs)
    got_xla = jax.jit(jax.vmap(new, in_axes=-1))(xs)
    kernel = jax.jit(_native_fn(new, [xs[..., :B]]))
    got_kernel = [np.concatenate(parts, axis=-1) for parts in zip(*[
        [np.asarray(o).reshape(-1) for o in kernel(xs[..., i:i + B])]
        for i in range(0, teams, B)])]
    for got in (got_xla, got_kernel):
        for g, w in zip(got[1:], want[1:]):
            np.testing.assert_array_equal(np.asarray(g).reshape(-1), np.asarray(w))
        g, w = np.asarray(got[0]).reshape(-1), np.asarray(want[0])
        np.testing.assert_array_equal(np.isnan(g), np.isnan(w))
        plain = ~np.isnan(w) & ~np.any((np.abs(x) > 0) & (np.abs(x) < f.tiny), axis=(0, 1, 2))
        np.testing.assert_array_equal(g[plain], w[plain])
        assert plain.sum() > teams // 2 and np.isnan(w).sum() >= 3


def test_the_generator_covers_every_elementwise_primitive_of_the_fast_path():
    """Every primitive scalarize emits into the step (its elementwise ones and the calls and
    copies) is one the generator supports; the structural ones never reach it."""
    structural = {"broadcast_in_dim", "squeeze", "slice", "stack", "concatenate", "transpose",
                  "reshape", "rev", "pad", "iota", "tile", "split", "gather", "scatter",
                  "dynamic_slice", "dynamic_update_slice"}
    composite = {"dot_general", "reduce_sum", "reduce_prod", "reduce_max", "reduce_min",
                 "reduce_and", "reduce_or", "reduce_xor",  # chains of elementwise operations
                 "scatter-add", "scatter-sub", "scatter-mul", "scatter-min", "scatter-max",
                 "cond", "scan"}
    assert (SUPPORTED - structural - composite) <= NATIVE_SUPPORTED


def _bench_batch(n, steps=300, dtype="float64", **cfg):
    _, teams = example_batch(2, "noise_disturbance", "paper_hosm", n, 0)
    return teams, SimConfig(n_steps=steps, dtype=dtype, **cfg)


def test_the_default_config_runs_the_native_loop_on_the_cpu(monkeypatch):
    """So every engine test that uses the default (the oracle comparisons included) checks the
    native kernel, not only the XLA loop."""
    assert native.available() is None, "CI runs on a CPU with a C++ compiler"
    built = []
    real = native.build
    monkeypatch.setattr(native, "build", lambda *a, **kw: built.append(1) or real(*a, **kw))
    teams, cfg = _bench_batch(3, steps=41)
    assert cfg.kernel == "auto"
    simulate(teams, cfg)
    assert built, "the native kernel was not built"


def test_native_and_xla_loops_agree_on_the_bench_workload():
    """float64, 300 samples, noise and disturbance on. Tolerance: the two differ only in FMA
    contractions (one rounding of ~1e-16 where XLA's fusion contracts differently); the
    sliding-mode loop turns that into state differences of the order of the switching step,
    which stay below 1e-9 relative on these metrics over 0.3 s (measured: 4e-13)."""
    teams, cfg = _bench_batch(20)
    a = simulate_chunk(teams, cfg.replace(kernel="native"))
    b = simulate_chunk(teams, cfg.replace(kernel="xla"))
    np.testing.assert_array_equal(np.asarray(a[1]), np.asarray(b[1]))
    for name in a[0]:
        np.testing.assert_allclose(np.asarray(a[0][name], float), np.asarray(b[0][name], float),
                                   rtol=1e-9, atol=1e-12, err_msg=name)


def test_native_results_do_not_depend_on_the_chunk_size():
    teams, cfg = _bench_batch(90, steps=120, dtype="float32")
    small = simulate(teams, cfg.replace(chunk_size=16))
    large = simulate(teams, cfg.replace(chunk_size=90))
    np.testing.assert_array_equal(small.status, large.status)
    for name in small.metrics:
        np.testing.assert_array_equal(small.metrics[name], large.metrics[name], err_msg=name)


@pytest.mark.parametrize("dtype", ["float32", "float64"])
def test_native_results_do_not_depend_on_the_block_width(monkeypatch, dtype):
    """A block is one vector register per value, so its width follows the CPU (16 float32 lanes
    with AVX-512, 8 with AVX2, 4 with SSE2). The lanes are independent teams and every
    operation is elementwise: a kernel built for 16-byte registers (4 float32 or 2 float64
    lanes; 22 teams pad to other whole blocks) gives this CPU's kernel's results bit for bit.
    Both without FMA contraction: GCC's choice of which multiply-adds to fuse can depend on
    the vector width (its znver tunings avoid chains of 128-bit FMAs; measured here: 1 ulp on
    one team's final_error_rms, and on 7 teams' observer_error_rms)."""
    monkeypatch.setenv(native_build.FLAGS_ENV, "-ffp-contract=off")
    teams, cfg = _bench_batch(22, steps=80, dtype=dtype)
    native_width = simulate_chunk(teams, cfg.replace(kernel="native"))
    lanes = native.last_kernel["lanes"]
    monkeypatch.setattr(native_build, "vector_bytes", lambda: 16)
    jax.clear_caches()  # the width is baked into the compiled call
    narrow = simulate_chunk(teams, cfg.replace(kernel="native"))
    assert native.last_kernel["lanes"] == (4 if dtype == "float32" else 2) < lanes
    np.testing.assert_array_equal(np.asarray(narrow[1]), np.asarray(native_width[1]))
    for name in narrow[0]:
        np.testing.assert_array_equal(np.asarray(narrow[0][name]), np.asarray(native_width[0][name]),
                                      err_msg=name)


def test_kernel_threads_split_whole_blocks_and_change_nothing(monkeypatch):
    """A chaotic map (so that a lane computed in another block's place, or twice, would show)
    on 80 lanes (5 blocks of 16 with AVX-512, 10 of 8 with AVX2), on 1, 2 and 3 threads (uneven
    splits): bit-identical."""
    step = lambda p, c, k: ([3.9 * c[0] * (1.0 - c[0]) * 0.999 + p[0]], [])  # noqa: E731
    p, c = [jnp.linspace(0.0, 1e-3, 80, dtype=jnp.float32)], [jnp.full(80, 0.3, jnp.float32)]
    call = native.build(step, p, c, 200, 0)
    outs = []
    for count in (1, 2, 3):
        monkeypatch.setattr(native, "threads", lambda n=count: n)
        outs.append(np.asarray(jax.jit(lambda a, b: call(a, b)[0][0])(p, c)))  # traced anew
    assert len(np.unique(outs[0])) > 70  # the lanes went apart
    for out in outs[1:]:
        assert_same(out, outs[0], "threads")


def test_a_bool_loaded_into_the_kernel_is_a_full_mask():
    """A bool carry enters the kernel as int32 0/1 and must become what a vector comparison
    gives (all bits set): `not` of it, a select on that, and a bool stored back, as XLA
    computes them. (Loaded as 1 once, `not` gave -2, which a select took for true.)"""
    def step(p, c, k):
        flipped = jnp.logical_not(c[0])
        return [flipped, jnp.where(flipped, p[0], -p[0])], []

    lanes = 32
    b0 = jnp.asarray(np.arange(lanes) % 3 == 0)
    p, c = [jnp.linspace(1.0, 2.0, lanes, dtype=jnp.float32)], [b0, jnp.zeros(lanes, jnp.float32)]
    for n_steps in (1, 2, 3):
        (b, x), _ = jax.jit(native.build(step, p, c, n_steps, 0))(p, c)
        want = b0 if n_steps % 2 == 0 else ~b0
        np.testing.assert_array_equal(np.asarray(b), np.asarray(want))
        np.testing.assert_array_equal(np.asarray(x), np.where(want, p[0], -p[0]))


def test_native_recorded_trajectories_match_the_xla_loop():
    teams, cfg = _bench_batch(3, steps=200, record_every=10, record_teams=(0, 2))
    a = simulate(teams, cfg.replace(kernel="native"))
    b = simulate(teams, cfg.replace(kernel="xla"))
    assert set(a.trace) == set(b.trace)
    for key in a.trace:
        assert a.trace[key].shape == b.trace[key].shape == (2, 20) + a.trace[key].shape[2:]
        np.testing.assert_allclose(a.trace[key], b.trace[key], rtol=1e-9, atol=1e-12,
                                   err_msg=key)


def test_gradients_are_the_xla_loops_bit_for_bit():
    """jax.grad and jax.jvp through the default (native) program differentiate the XLA loop."""
    import equinox as eqx

    teams, cfg = _bench_batch(2, steps=40)

    def loss(scale, kernel):
        scaled = eqx.tree_at(lambda t: t.x0, teams, teams.x0 * scale)
        return jnp.sum(simulate_chunk(scaled, cfg.replace(kernel=kernel))[0]["iae"])

    g_auto = jax.grad(loss)(1.0, "auto")
    g_xla = jax.grad(loss)(1.0, "xla")
    assert np.isfinite(g_auto) and g_auto != 0
    assert_same(g_auto, g_xla, "gradient")
    # forward mode too (for a scalar parameter the tangent is the gradient, to rounding: forward
    # and reverse accumulate in different orders); zero tangents must stay symbolic (instantiated
    # zeros made the derivative of a square root at 0 NaN)
    t_auto = jax.jvp(lambda s: loss(s, "auto"), (1.0,), (1.0,))[1]
    np.testing.assert_allclose(t_auto, g_xla, rtol=1e-12)


def _lgamma_step(p, c, k):
    return [c[0] + lax.lgamma(p[0])], []


def test_an_unsupported_primitive_falls_back_with_a_warning_or_is_refused():
    p, c = [jnp.linspace(0.5, 1.5, 16)], [jnp.zeros(16)]
    xla = lambda p_, c_: ([c_[0] + 3 * lax.lgamma(p_[0])], None)  # three samples
    with pytest.warns(RuntimeWarning, match="'lgamma'"), native.recording() as taken:
        out, _ = native.time_loop("auto", _lgamma_step, p, c, 3, 0, xla)
    assert taken == ["xla"]  # what a study's time_loop column records (test_user_models.py)
    np.testing.assert_allclose(out[0], 3 * np.asarray(lax.lgamma(jnp.linspace(0.5, 1.5, 16))),
                               rtol=1e-6)
    with pytest.raises(RuntimeError, match="kernel='native'.*'lgamma'"):
        native.time_loop("native", _lgamma_step, p, c, 3, 0, xla)


def test_without_a_compiler_auto_runs_the_xla_loop_and_native_refuses(monkeypatch):
    monkeypatch.setenv("CXX", "/nonexistent/c++")
    monkeypatch.setattr(native, "_refused", set())
    assert "compiler" in native.available()
    teams, cfg = _bench_batch(3, steps=37)  # a config no other test compiles
    with pytest.warns(RuntimeWarning, match="XLA time loop runs instead.*no C\\+\\+ compiler"):
        auto = simulate_chunk(teams, cfg)
    xla = simulate_chunk(teams, cfg.replace(kernel="xla"))
    for name in auto[0]:
        assert_same(auto[0][name], xla[0][name], name)
    with pytest.raises(RuntimeError, match="no C\\+\\+ compiler"):
        simulate_chunk(teams, cfg.replace(kernel="native", n_steps=38))


def test_an_unusable_kernel_cache_falls_back_with_a_warning(tmp_path, monkeypatch):
    blocker = tmp_path / "a_file"
    blocker.write_text("not a directory")
    monkeypatch.setenv(native_build.ENV, str(blocker / "native"))
    monkeypatch.setattr(native, "_refused", set())
    p, c = [jnp.linspace(0.0, 1.0, 16)], [jnp.zeros(16)]
    step = lambda p_, c_, k: ([c_[0] + p_[0] * 0.75], [])  # noqa: E731
    xla = lambda p_, c_: ([c_[0] + 2 * (p_[0] * 0.75)], None)  # noqa: E731
    with pytest.warns(RuntimeWarning, match="XLA time loop runs instead"):
        out, _ = native.time_loop("auto", step, p, c, 2, 0, xla)
    np.testing.assert_allclose(out[0], 1.5 * np.linspace(0.0, 1.0, 16), rtol=1e-6)
    with pytest.raises(RuntimeError, match="kernel='native'"):
        native.time_loop("native", step, p, c, 2, 0, xla)


def test_the_fast_compile_flags_are_used_where_accepted_and_change_no_result(tmp_path, monkeypatch):
    """native_build.FAST_COMPILE_FLAGS (fewer GCC passes after the operations are chosen) are
    added where the compiler takes them, and the kernel built without them gives the same bits;
    a compiler that refuses them still builds the kernel."""
    real = native_build.compiler()
    fast = set(native_build.FAST_COMPILE_FLAGS)
    assert fast <= set(native_build._flags()), "CI's g++ takes them"
    refusing = tmp_path / "c++"
    refusing.write_text("#!/bin/sh\nfor a in \"$@\"; do [ \"$a\" = -fira-region=one ] && "
                        f"{{ echo 'unknown option' >&2; exit 1; }}; done\nexec {real} \"$@\"\n")
    refusing.chmod(0o755)
    teams, cfg = _bench_batch(16, steps=53, dtype="float32")  # a config no other test compiles
    with_flags = simulate_chunk(teams, cfg)
    first = native.last_kernel["id"]
    monkeypatch.setenv("CXX", str(refusing))
    assert not fast & set(native_build._flags())
    jax.clear_caches()  # traced again: the kernel is rebuilt, by the refusing compiler
    without = simulate_chunk(teams, cfg)
    assert native.last_kernel["id"] != first
    for name in with_flags[0]:
        assert_same(with_flags[0][name], without[0][name], name)
    np.testing.assert_array_equal(with_flags[1], without[1])


def test_a_killed_process_leaves_no_kernel_directory_behind(tmp_path):
    """With the kernel cache off each process compiles into a temporary directory, removed at
    its exit. A process that is killed cannot remove it: the next process that makes one removes
    the directories of processes that no longer run and that have not changed for
    STALE_AFTER_S, and leaves alone those of live processes, recent ones and names without a
    process id."""
    env = {**os.environ, native_build.ENV: "off", "TMPDIR": str(tmp_path)}
    make = ("import os, sys; from mowr_jax.engine import native_build as nb; "
            "d = nb.cache_directory(); (d / 'kernel.so').write_text('x'); print(d); ")
    killed = subprocess.run([sys.executable, "-c", make + "sys.stdout.flush(); os._exit(0)"],
                            env=env, capture_output=True, text=True, check=True)
    left = Path(killed.stdout.strip())
    assert left.parent == tmp_path and (left / "kernel.so").exists()  # no atexit ran
    recent = subprocess.run([sys.executable, "-c", make + "sys.stdout.flush(); os._exit(0)"],
                            env=env, capture_output=True, text=True, check=True)
    recent = Path(recent.stdout.strip())
    old = time.time() - native_build.STALE_AFTER_S - 60
    os.utime(left, (old, old))  # dead for a while; `recent` just died
    alive = tmp_path / f"{native_build.TMP_PREFIX}{os.getpid()}_mine"
    foreign = tmp_path / f"{native_build.TMP_PREFIX}notapid_x"
    for path in (alive, foreign):
        path.mkdir()
        os.utime(path, (old, old))
    clean = subprocess.run([sys.executable, "-c", make], env=env, capture_output=True, text=True,
                           check=True)
    own = Path(clean.stdout.strip())
    assert not left.exists() and not own.exists()  # the stale one, and its own at exit
    assert recent.exists() and alive.exists() and foreign.exists()


def test_a_kernel_that_is_not_registered_is_an_error_of_the_call():
    native.build(lambda p, c, k: ([c[0] + p[0]], []), [jnp.ones(16)], [jnp.zeros(16)], 1, 0)
    call = jax.ffi.ffi_call(native_build.TARGET, [jax.ShapeDtypeStruct((16,), jnp.float32)])
    with pytest.raises(Exception, match="not registered"):
        jax.block_until_ready(call(jnp.ones(16), jnp.zeros(16), kernel=np.int64(12345),
                                   batch=np.int64(16),
                                   n_steps=np.int64(1), every=np.int64(0), lanes=np.int64(16),
                                   threads=np.int64(1)))


def test_packed_buffers_in_and_out_of_the_kernel():
    """native.build(packed=True): (rows, B) buffers in and out, observed groups as (blocks,
    rows, B) arrays (none at all too), each row where the flat step put it."""
    x = jnp.arange(3 * 20, dtype=jnp.float32).reshape(3, 20)  # 20 teams: padded to 32
    c = [jnp.zeros((2, 20), jnp.float32), jnp.ones((1, 20), jnp.float32)]

    def step(p, c_, k):  # rows: p 3, carry 2 + 1
        new = [c_[0] + p[0], c_[1] + p[2], c_[2] * 2]
        return new, [[new[0], new[1]], [new[2]]]

    (a, b), groups = native.build(step, [x], c, 4, 2, packed=True)([x], c)
    np.testing.assert_array_equal(a, 4 * np.stack([x[0], x[2]]))
    np.testing.assert_array_equal(b, np.full((1, 20), 16.0))
    assert [g.shape for g in groups] == [(2, 2, 20), (2, 1, 20)]
    np.testing.assert_array_equal(groups[0][1], 3 * np.stack([x[0], x[2]]))  # sample 2
    np.testing.assert_array_equal(groups[1][0], np.full((1, 20), 2.0))  # sample 0
    # no observed values at all: a carry of one 2-row buffer, nothing recorded
    none = native.build(lambda p, c_, k: ([c_[0] + p[1], c_[1]], []), [x], c[:1], 3, 0,
                        packed=True)
    (only,), rows = none([x], c[:1])
    assert rows is None
    np.testing.assert_array_equal(only, np.stack([3 * x[1], np.zeros(20)]))


@pytest.mark.parametrize("change, message", [
    ({"batch": np.int64(12)}, "an output is not in whole batches"),
    ({"lanes": np.int64(5)}, "batch not in whole blocks"),
    # an attribute of another type, with a value no other call uses (JAX's lowering cache would
    # take an int32 equal to an earlier int64 for it)
    ({"lanes": np.int32(3)}, "wrong attributes"),
    ({"extra": np.int64(1)}, "wrong attributes"),
    ({"empty": True}, "an empty input"),
])
def test_the_ffi_handler_refuses_a_malformed_call(change, message):
    """The handler (on XLA's C API) checks its attributes and buffers: an error of the call,
    never a crash or a kernel run on wrong sizes."""
    one, zero = jnp.ones(16, jnp.float32), jnp.zeros(16, jnp.float32)  # 1-8 blocks of float32
    native.build(lambda p, c, k: ([c[0] + p[0]], []), [one], [zero], 1, 0)
    kernel, lanes = native.last_kernel["id"], native.last_kernel["lanes"]
    assert 16 % lanes == 0
    attrs = dict(kernel=np.int64(kernel), batch=np.int64(16), n_steps=np.int64(1),
                 every=np.int64(0), lanes=np.int64(lanes), threads=np.int64(1))
    empty = change.pop("empty", False)
    attrs.update(change)
    call = jax.ffi.ffi_call(native_build.TARGET, [jax.ShapeDtypeStruct((16,), jnp.float32)])
    ins = (one[:0], zero) if empty else (one, zero)
    with pytest.raises(Exception, match=message):
        jax.block_until_ready(call(*ins, **attrs))
    # and the well-formed call runs
    out = call(one, zero, kernel=np.int64(kernel), batch=np.int64(16),
               n_steps=np.int64(1), every=np.int64(0), lanes=np.int64(lanes), threads=np.int64(1))
    np.testing.assert_array_equal(out[0], np.ones(16))


def test_a_bad_kernel_name_is_refused_naming_the_field():
    with pytest.raises(ValueError, match=r"SimConfig.kernel must be one of \['auto', 'native', "
                                         r"'xla'\], got 'fast'"):
        SimConfig(kernel="fast")


def test_a_second_build_reuses_the_compiled_library(tmp_path, monkeypatch):
    monkeypatch.setenv(native_build.ENV, str(tmp_path))
    step = lambda p, c, k: ([c[0] * p[0] + 1.25], [])  # noqa: E731
    args = ([jnp.ones(16)], [jnp.zeros(16)], 5, 0)
    native.build(step, *args)
    libs = sorted(tmp_path.glob("*.so"))
    stamps = [os.stat(x).st_mtime_ns for x in libs]
    native.build(step, *args)
    assert sorted(tmp_path.glob("*.so")) == libs
    assert [os.stat(x).st_mtime_ns for x in libs] == stamps
    native.build(lambda p, c, k: ([c[0] * p[0] + 2.5], []), *args)  # another kernel
    assert len(list(tmp_path.glob("*.so"))) == len(libs) + 1
    assert not list(tmp_path.glob("*.cc")), "sources are removed after compiling"


def _gated_compile(monkeypatch):
    """native_build._compile held back until the returned event is set."""
    gate, real = threading.Event(), native_build._compile

    def compile_later(*args):
        assert gate.wait(60), "the test never opened the gate"
        real(*args)
    monkeypatch.setattr(native_build, "_compile", compile_later)
    return gate


def test_a_kernel_compiled_in_the_background_is_waited_for_by_its_first_call(tmp_path,
                                                                             monkeypatch):
    """build(background=True) returns while the library is still being compiled (here: before
    its compile has begun); the program that calls the kernel runs meanwhile, waits in the FFI
    handler until the kernel is registered, and gives its values."""
    native_build._ensure_handler()
    monkeypatch.setenv(native_build.ENV, str(tmp_path))
    gate = _gated_compile(monkeypatch)
    x = (jnp.arange(16, dtype=jnp.float32) - 8) / 4  # dyadic: every product below is exact
    step = lambda p, c, k: ([c[0] * p[0] + 0.5], [])  # noqa: E731
    call = native.build(step, [x], [jnp.zeros(16, jnp.float32)], 3, 0, background=True)
    kernel = native.last_kernel["id"]
    assert kernel in native_build._pending and not list(tmp_path.glob("*.so"))
    threading.Timer(0.5, gate.set).start()  # opens while the call below waits for the kernel
    out = jax.jit(lambda p: call([p], [jnp.zeros(16, jnp.float32)])[0][0])(x)
    want = np.zeros(16, np.float32)
    for _ in range(3):
        want = want * np.asarray(x) + np.float32(0.5)
    np.testing.assert_array_equal(np.asarray(out), want)
    native_build.wait()
    assert kernel in native_build._loaded and native_build.last_build["background"] is True
    assert len(list(tmp_path.glob("*.so"))) == 1


def test_a_background_compile_that_fails_fails_its_calls_and_the_next_build(tmp_path,
                                                                            monkeypatch):
    """The compiler's error reaches the calls that waited for the kernel, and a later build of
    the same kernel raises it at once, so that kernel='auto' runs XLA's loop with a warning."""
    native_build._ensure_handler()  # the handler is compiled with the flags below otherwise
    monkeypatch.setenv(native_build.ENV, str(tmp_path))
    monkeypatch.setenv(native_build.FLAGS_ENV, "-fno-such-option-of-mowr-jax")
    monkeypatch.setattr(native, "_refused", set())
    x, c0 = jnp.linspace(0.0, 1.0, 16), jnp.zeros(16)
    step = lambda p_, c_, k: ([c_[0] + p_[0] * 0.75], [])  # noqa: E731
    call = native.build(step, [x], [c0], 2, 0, background=True)
    with pytest.raises(Exception, match="could not be built.*C\\+\\+ compiler failed"):
        jax.block_until_ready(jax.jit(lambda p: call([p], [c0])[0][0])(x))
    with pytest.raises(RuntimeError, match="could not be built"):
        native.build(step, [x], [c0], 2, 0, background=True)
    xla = lambda p_, c_: ([c_[0] + 2 * (p_[0] * 0.75)], None)  # noqa: E731
    with pytest.warns(RuntimeWarning, match="XLA time loop runs instead.*could not be built"):
        out, _ = native.time_loop("auto", step, [x], [c0], 2, 0, xla)
    np.testing.assert_allclose(out[0], 1.5 * np.linspace(0.0, 1.0, 16), rtol=1e-6)


def test_the_native_loop_runs_under_two_devices_like_one():
    """The CLI's devices: one kernel call per device, concurrently (a subprocess, since the
    test process has one device)."""
    import subprocess
    import sys

    code = (
        "import os;from mowr_jax.xla_flags import flags_for;"
        "os.environ['XLA_FLAGS']=flags_for(2);"
        "import numpy as np;from mowr_jax.commands.simulate_cmd import example_batch;"
        "from mowr_jax.engine import SimConfig, simulate;"
        "t=example_batch(2,'noise_disturbance','paper_hosm',70,0)[1];"
        "c=SimConfig(n_steps=50,chunk_size=32);"
        "a=simulate(t,c,devices=2);b=simulate(t,c,devices=1);"
        "assert all(np.array_equal(a.metrics[k],b.metrics[k],equal_nan=True) for k in a.metrics);"
        "print('same')")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          timeout=300)
    assert done.returncode == 0 and "same" in done.stdout, done.stderr[-3000:]

