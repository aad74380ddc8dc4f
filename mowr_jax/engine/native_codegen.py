"""C++ source for a time loop, generated from the jaxpr of one scalarized time step.

Why. The elements layout (scalarize.py) turns a whole time step into elementwise operations on
(B,) arrays. XLA's CPU backend runs those as ~140 separate loops per sample, each streaming its
operands through memory, plus a dispatch per loop: about a quarter of the arithmetic bound
(docs/performance.md). The same operations, written as one straight-line function on blocks of
LANES teams (GCC vector types: one vector register per value, :func:`lanes_for`), keep a
block's whole step in registers and L1 and dispatch nothing per operation, the way the
hand-written numba peer does.

How. :func:`kernel_source` walks the jaxpr of ``step(params, carry, k) -> (carry, obs)`` traced
on (LANES,) arrays (:func:`lanes_for`; every value has shape () or (LANES,), scalars are splat
into vectors) and emits one C++ statement per equation, in the jaxpr's order:

    for each block of LANES teams: load params and carry; hoisted: what depends on the params
    only; for k in [0, n_steps): (carry, obs) = step(params, carry, k), obs stored every
    ``every`` samples; store carry

Identical expressions are emitted once (exact common-subexpression elimination). Semantics are
IEEE's and XLA's: no fast-math; NaN and inf propagate as in XLA (max/min give NaN if an operand
is NaN, max(+0, -0) = +0; float-to-int conversion saturates and maps NaN to 0; logical shifts
by the width or more give 0; signed integers wrap).

Supported primitives: exactly :data:`SUPPORTED` (what scalarize.py emits, plus the calls and
copies JAX adds). Anything else raises NotImplementedError naming the primitive, and the engine
runs the XLA loop instead (engine/native.py).

Rounding. Each operation is the one XLA computes, in the same precision; results can differ
from the XLA loop in the last bit where the C++ compiler and XLA contract different multiplies
and adds into FMAs (both contract; engine/native_build.py), and in tanh and pow (libm's, not
XLA's approximations). A sliding-mode loop amplifies last-bit differences along a trajectory,
so the two loops agree per run to rounding-driven tolerances, not bit for bit
(tests/test_native.py); each is bit-identical across chunk sizes and device counts on its own.
"""

from __future__ import annotations

import collections
import math

import jax
import jax.extend as jex
import jax.numpy as jnp
import numpy as np
from jax import core, lax

from .scalarize import Symbol


def lanes_for(dtypes) -> int:
    """Teams per block: one vector register (:func:`native_build.vector_bytes`) of the widest
    element type. With AVX-512 16 float32 values or 8 float64 ones; with AVX2 8 and 4; with SSE2
    or NEON 4 and 2. Wider GCC vectors, two registers or more each, cost GCC 10x the compile
    time or more."""
    from .native_build import vector_bytes

    widest = 64 if any(_BITS.get(str(d), 32) == 64 for d in dtypes) else 32
    return max(vector_bytes() * 8 // widest, 2)

C_TYPES = {"float32": "float", "float64": "double", "int32": "int32_t", "uint32": "uint32_t",
           "int64": "int64_t", "uint64": "uint64_t", "bool": "int32_t"}
"""Element type of each supported dtype. A bool is held as an int32 mask (all bits set for
True), the form vector comparisons give; it is loaded and stored as int32 0/1."""

VEC = {"float32": "vf32", "float64": "vf64", "int32": "vi32", "uint32": "vu32",
       "int64": "vi64", "uint64": "vu64", "bool": "vb"}
"""Vector type of each dtype (see PRELUDE)."""

_BITS = {"float32": 32, "float64": 64, "int32": 32, "uint32": 32, "int64": 64, "uint64": 64,
         "bool": 32}
_MASK = {32: "vi32", 64: "vi64"}  # the mask type a comparison of elements of this width gives
_UNSIGNED = {32: "vu32", 64: "vu64"}

_BINARY = {"add": "+", "sub": "-", "mul": "*", "div": "/", "and": "&", "or": "|", "xor": "^"}
_COMPARE = {"eq": "==", "ne": "!=", "lt": "<", "le": "<=", "gt": ">", "ge": ">="}
_LIBM = ("sin", "cos", "tan", "asin", "acos", "atan", "atan2", "sinh", "cosh", "asinh", "acosh",
         "atanh", "exp", "exp2", "expm1", "log", "log1p", "erf", "erfc", "cbrt", "floor", "ceil",
         "nextafter")
"""Lanewise libm functions of a user's own step (C's, not XLA's approximations: the loops then
agree to rounding, as tanh and pow do; floor, ceil and rem are exact both ways)."""
_LANEWISE = {"sqrt": "sqrt_", "tanh": "tanh_", "pow": "pow_", "rem": "fmod_",
             "logistic": "logistic_", "rsqrt": "rsqrt_", **{f: f + "_" for f in _LIBM}}


def _libm_wrappers() -> str:
    """The C of the _LIBM functions (and fmod, logistic, rsqrt) for float and double lanes."""
    binary = {"atan2", "nextafter", "fmod"}
    out = []
    for f in (*_LIBM, "fmod"):
        for t, suffix in (("float", "f"), ("double", "")):
            args, call = ((f"{t} x, {t} y", "x, y") if f in binary else (f"{t} x", "x"))
            out.append(f"static inline {t} {f}_({args}) {{ return __builtin_{f}{suffix}({call}); }}")
    for t, one, suffix in (("float", "1.0f", "f"), ("double", "1.0", "")):
        out.append(f"static inline {t} logistic_({t} x) {{ return {one} / ({one} + "
                   f"__builtin_exp{suffix}(-x)); }}")
        out.append(f"static inline {t} rsqrt_({t} x) {{ return {one} / __builtin_sqrt{suffix}(x); }}")
    return "\n".join(out)
_IDENTITY = {"optimization_barrier", "copy", "stop_gradient"}  # forward values only
_CALLS = {"jit", "pjit", "closed_call", "core_call"}
SUPPORTED = frozenset(set(_BINARY) | set(_COMPARE) | set(_LANEWISE) | _IDENTITY | _CALLS | {
    "max", "min", "neg", "sign", "abs", "round", "is_finite", "not", "shift_right_logical",
    "select_n", "convert_element_type", "bitcast_convert_type", "broadcast_in_dim", "reshape",
    "squeeze", "square", "integer_pow", "clamp"})
"""Primitives the generator emits."""

PRELUDE = r"""
/* no headers: the compiler's builtins only (headers cost a fifth of the compile time) */
typedef __INT32_TYPE__ int32_t;
typedef __UINT32_TYPE__ uint32_t;
typedef __INT64_TYPE__ int64_t;
typedef __UINT64_TYPE__ uint64_t;
#define LANES %(lanes)d
typedef float vf32 __attribute__((vector_size(LANES * 4)));
typedef double vf64 __attribute__((vector_size(LANES * 8)));
typedef int32_t vi32 __attribute__((vector_size(LANES * 4)));
typedef uint32_t vu32 __attribute__((vector_size(LANES * 4)));
typedef int64_t vi64 __attribute__((vector_size(LANES * 8)));
typedef uint64_t vu64 __attribute__((vector_size(LANES * 8)));
typedef vi32 vb;  /* bool: all bits set for true */
static inline float sqrt_(float x) { return __builtin_sqrtf(x); }
static inline double sqrt_(double x) { return __builtin_sqrt(x); }
static inline float tanh_(float x) { return __builtin_tanhf(x); }
static inline double tanh_(double x) { return __builtin_tanh(x); }
static inline float pow_(float x, float y) { return __builtin_powf(x, y); }
static inline double pow_(double x, double y) { return __builtin_pow(x, y); }
%(libm)s
static inline float round_(float x) { return __builtin_roundf(x); }
static inline double round_(double x) { return __builtin_round(x); }
static inline float rint_(float x) { return __builtin_nearbyintf(x); }
static inline double rint_(double x) { return __builtin_nearbyint(x); }
/* max / min as XLA: NaN if either is NaN (b if both are); max(+0, -0) = +0, min(+0, -0) = -0.
   Of two numbers, both operand orders of the machine's max (x > y ? x : y, vmaxps) give the
   larger, and of two equal values each order gives one: their AND (OR for min) is the same
   value, or the zero of that sign. Two compares and blends then put the NaNs back: 7 vector
   instructions instead of the 9 of compares and blends alone, the same bits. */
template <class V, class I> static inline V vmaxf(V a, V b) {
  V r = (V)((I)(a > b ? a : b) & (I)(b > a ? b : a)); r = (a != a) ? a : r;
  return (b != b) ? b : r; }
template <class V, class I> static inline V vminf(V a, V b) {
  V r = (V)((I)(a < b ? a : b) | (I)(b < a ? b : a)); r = (a != a) ? a : r;
  return (b != b) ? b : r; }
static inline vf32 vmax(vf32 a, vf32 b) { return vmaxf<vf32, vi32>(a, b); }
static inline vf64 vmax(vf64 a, vf64 b) { return vmaxf<vf64, vi64>(a, b); }
static inline vf32 vmin(vf32 a, vf32 b) { return vminf<vf32, vi32>(a, b); }
static inline vf64 vmin(vf64 a, vf64 b) { return vminf<vf64, vi64>(a, b); }
template <class V> static inline V vmax(V a, V b) { return a > b ? a : b; }
template <class V> static inline V vmin(V a, V b) { return a < b ? a : b; }
static inline vf32 vabs(vf32 a) { return (vf32)((vi32)a & 0x7fffffff); }
static inline vf64 vabs(vf64 a) { return (vf64)((vi64)a & 0x7fffffffffffffffLL); }
template <class V> static inline V vabs(V a) { return a < 0 ? -a : a; }
/* sign as XLA: -1 or 1 where |a| > 0 (a's sign bit on the bits of 1.0), a itself where it is
   a zero (signed) or NaN: 5 vector instructions instead of 7 */
static inline vf32 vsign(vf32 a) {
  return vabs(a) > 0 ? (vf32)(((vi32)a & ~0x7fffffff) | 0x3f800000) : a; }
static inline vf64 vsign(vf64 a) {
  return vabs(a) > 0 ? (vf64)(((vi64)a & ~0x7fffffffffffffffLL) | 0x3ff0000000000000LL) : a; }
template <class V> static inline V vsign(V a) {  /* integers: -1, 0, 1 */
  return a > 0 ? (V){} + 1 : (a < 0 ? (V){} - 1 : a); }
static inline vb vfinite(vf32 a) { return ((vi32)a & 0x7f800000) != 0x7f800000; }
static inline vb vfinite(vf64 a) {
  return __builtin_convertvector(((vi64)a & 0x7ff0000000000000LL) != 0x7ff0000000000000LL, vi32); }
template <class V, class S> static inline V splat(S s) {
  typedef __typeof__(((V){})[0]) E; E e = (E)s; return V{%(splat)s}; }
template <class V, class T> static inline V load(const void* src, int64_t off) {
  V v; __builtin_memcpy(&v, (const T*)src + off, sizeof(V)); return v; }
template <class V, class T> static inline void store(void* dst, int64_t off, V v) {
  __builtin_memcpy((T*)dst + off, &v, sizeof(V)); }
template <class To, class T, class From, class E> static inline To ftoi(From a, E below, E above,
                                                                        T lo, T hi) {
  /* float -> int, saturating at [lo, hi], NaN -> 0 (XLA's conversion), in vector instructions:
     a <= below gives lo, a >= above gives hi (below and above: lo and hi rounded outwards to
     a's type, so the comparisons are those of a lane loop's x <= (double)lo, x >= (double)hi);
     the lanes between convert by truncation, NaN and the saturated ones from a zero */
  typedef __typeof__((To){} < (To){}) M;
  __typeof__(a < a) low = a <= below, high = a >= above;
  To r = __builtin_convertvector((a != a) | low | high ? (From){} : a, To);
  r = __builtin_convertvector(high, M) ? (To){} + hi : r;
  return __builtin_convertvector(low, M) ? (To){} + lo : r; }
"""


class _Emitter:
    """Statements in jaxpr order, split into the loop-invariant ones (operands that depend on
    the parameters and constants only: computed once per block, before the sample loop) and
    the loop body."""

    def __init__(self, variant: set, lanes: int):
        self.lanes = lanes
        self.hoisted: list[str] = []
        self.lines: list[str] = []
        self.variant = set(variant)  # names whose value changes from sample to sample
        self.ops: list[str] = []  # the operands of the equation being emitted
        self.op = ""  # its primitive
        self.count = 0
        self.known: dict = {}  # (dtype, expression, lanewise call) -> name: exact CSE
        self.loop_ops: collections.Counter = collections.Counter()  # per sample, by primitive
        self.extra: dict = {}  # primitive name -> emit(em, eqn, ops) -> outputs (other layouts)

    def check_shape(self, aval):
        _check_shape(aval, self.lanes)

    def fresh(self, dtype: str, expr: str, lanewise: str | None = None, copy: bool = False,
              counted: bool = True) -> str:
        """A new variable of ``expr`` (then, with ``lanewise``, ``out[i] = lanewise(out[i])``
        for every lane), or the variable of an identical earlier expression (the same
        operation on the same operands: common-subexpression elimination, exact).
        ``counted=False``: not an operation of the loop's count (a bitcast, no instruction)."""
        key = (dtype, expr, lanewise)
        if key in self.known and not copy:
            return self.known[key]
        name = f"v{self.count}"
        self.count += 1
        if any(o in self.variant for o in self.ops):
            self.variant.add(name)
            target = self.lines
            if not copy and counted:
                self.loop_ops[self.op] += 1
        else:
            target = self.hoisted
        target.append(f"    {VEC[dtype]} {name} = {expr};")
        if lanewise:
            target.append(f"    for (int i = 0; i < LANES; ++i) {name}[i] = {lanewise}({name}[i]);")
        self.known[key] = name
        return name

    def literal(self, value, dtype: str) -> str:
        """A splat of a trace-time constant, written exactly (hexadecimal floats)."""
        value = np.asarray(value)
        if value.size != 1 and not np.all(value == value.reshape(-1)[0]):
            raise NotImplementedError("native kernel: a constant that differs between lanes")
        x = value.reshape(-1)[0]
        ctype = C_TYPES[dtype]
        if dtype.startswith("float"):
            f = float(x)
            suffix = "f" if dtype == "float32" else ""
            if math.isnan(f):
                text = "__builtin_nanf(\"\")" if dtype == "float32" else "__builtin_nan(\"\")"
            elif math.isinf(f):
                text = ("" if f > 0 else "-") + ("__builtin_inff()" if dtype == "float32"
                                                 else "__builtin_inf()")
            else:
                text = f"{f.hex()}{suffix}"
        elif dtype == "bool":
            text = "-1" if bool(x) else "0"
        else:
            text = f"({ctype}){int(x)}{'ULL' if dtype.startswith('u') else 'LL'}"
        return f"splat<{VEC[dtype]}>({text})"


def _dtype(aval) -> str:
    name = _DTYPE_NAMES.get(aval.dtype)
    if name is None:
        name = str(aval.dtype)
        if name not in C_TYPES:
            raise NotImplementedError(f"native kernel: dtype {name} is not supported")
        _DTYPE_NAMES[aval.dtype] = name
    return name


_DTYPE_NAMES: dict = {}  # numpy dtype -> its name, for the supported ones (str() is slow)


def _check_shape(aval, lanes: int):
    if aval.shape not in ((), (lanes,)):
        raise NotImplementedError(f"native kernel: a value of shape {aval.shape} (only () and "
                                  f"({lanes},) are supported)")


def _mask_to(mask: str, dtype: str) -> str:
    """A bool mask (vi32) as the mask type that selects elements of ``dtype``."""
    return mask if _BITS[dtype] == 32 else f"__builtin_convertvector({mask}, vi64)"


def _as_bool(expr: str, width: int) -> str:
    """A comparison result of elements of ``width`` bits as a bool mask (vi32)."""
    return expr if width == 32 else f"__builtin_convertvector({expr}, vi32)"


def _outward(bound: int, dtype: str, up: bool) -> float:
    """The integer ``bound`` as C's ``(double)bound`` (to nearest), then rounded outwards
    (``up``: to the nearest value of ``dtype`` at or above it, else at or below): for x of
    ``dtype``, ``x >= _outward(b, dtype, True)`` iff ``(double)x >= (double)b``, and likewise
    for ``<=`` downwards."""
    exact = float(np.float64(bound))
    value = np.asarray(exact, dtype)
    if up and float(value) < exact:
        value = np.nextafter(value, np.asarray(np.inf, dtype))
    elif not up and float(value) > exact:
        value = np.nextafter(value, np.asarray(-np.inf, dtype))
    return float(value)


def _convert(x: str, src: str, dst: str) -> str:
    if src == dst:
        return x
    if dst == "bool":
        zero = f"splat<{VEC[src]}>(0)"
        return _as_bool(f"({x} != {zero})", _BITS[src])
    if src == "bool":
        return f"__builtin_convertvector({x} & 1, {VEC[dst]})"
    if src.startswith("float") and not dst.startswith("float"):
        info = np.iinfo(dst)
        lo, hi = f"({C_TYPES[dst]}){info.min}LL", f"({C_TYPES[dst]}){info.max}ULL"
        if info.min == np.iinfo(np.int64).min:
            lo = "(int64_t)(-9223372036854775807LL - 1)"
        suffix = "f" if src == "float32" else ""
        below, above = (f"{_outward(v, src, up).hex()}{suffix}"
                        for v, up in ((info.min, False), (info.max, True)))
        return f"ftoi<{VEC[dst]}, {C_TYPES[dst]}>({x}, {below}, {above}, {lo}, {hi})"
    return f"__builtin_convertvector({x}, {VEC[dst]})"


def _integer_pow(em: _Emitter, dtype: str, x: str, y: int) -> str:
    """x ** y by the products JAX's lowering of integer_pow multiplies (binary exponentiation,
    then 1 / acc for y < 0), so the same bits as XLA's loop."""
    if y == 0:
        return em.fresh(dtype, f"splat<{VEC[dtype]}>(1)")
    acc, n = None, abs(y)
    while n > 0:
        if n & 1:
            acc = x if acc is None else em.fresh(dtype, f"{acc} * {x}")
        n >>= 1
        if n > 0:
            x = em.fresh(dtype, f"{x} * {x}")
    return em.fresh(dtype, f"splat<{VEC[dtype]}>(1) / {acc}") if y < 0 else acc


def _emit_eqn(em: _Emitter, eqn, ops: list[str]) -> list[str]:
    name = eqn.primitive.name
    out_avals = [v.aval for v in eqn.outvars]
    for aval in out_avals:
        em.check_shape(aval)
    dtype = _dtype(out_avals[0])
    in_dtypes = [_dtype(v.aval) for v in eqn.invars]
    if name in _IDENTITY or name in ("broadcast_in_dim", "reshape", "squeeze"):
        return list(ops)
    if name in _BINARY:
        if name == "div" and not dtype.startswith("float"):
            raise NotImplementedError("native kernel: integer division")
        return [em.fresh(dtype, f"{ops[0]} {_BINARY[name]} {ops[1]}")]
    if name in _COMPARE:
        return [em.fresh("bool", _as_bool(f"({ops[0]} {_COMPARE[name]} {ops[1]})",
                                          _BITS[in_dtypes[0]]))]
    if name in _LANEWISE:
        if not dtype.startswith("float"):
            raise NotImplementedError(f"native kernel: {name} of {dtype}")
        if len(ops) == 1:
            return [em.fresh(dtype, ops[0], lanewise=_LANEWISE[name])]
        # pow: out = x, then out[i] = pow(out[i], y[i]) (a lambda keeps the second operand)
        return [em.fresh(dtype, ops[0], lanewise=f"[&](auto x) {{ return {_LANEWISE[name]}"
                                                  f"(x, {ops[1]}[i]); }}")]
    if name in ("max", "min"):
        return [em.fresh(dtype, f"v{name}({ops[0]}, {ops[1]})")]
    if name == "clamp":  # XLA's clamp(lo, x, hi): min(max(x, lo), hi)
        return [em.fresh(dtype, f"vmin(vmax({ops[1]}, {ops[0]}), {ops[2]})")]
    if name == "square":  # x * x, as JAX lowers it
        return [em.fresh(dtype, f"{ops[0]} * {ops[0]}")]
    if name == "integer_pow":
        return [_integer_pow(em, dtype, ops[0], int(eqn.params["y"]))]
    if name == "neg":
        return [em.fresh(dtype, f"-{ops[0]}")]
    if name == "sign":
        return [em.fresh(dtype, f"vsign({ops[0]})")]
    if name == "abs":
        return [em.fresh(dtype, f"vabs({ops[0]})")]
    if name == "round":
        fn = "round_" if int(eqn.params["rounding_method"]) == 0 else "rint_"
        return [em.fresh(dtype, ops[0], lanewise=fn)]
    if name == "is_finite":
        return [em.fresh("bool", f"vfinite({ops[0]})")]
    if name == "not":
        return [em.fresh(dtype, f"~{ops[0]}")]
    if name == "shift_right_logical":
        bits = _BITS[dtype]
        u = _UNSIGNED[bits]
        x, s = f"(({u}){ops[0]})", f"(({u}){ops[1]})"
        wide = f"splat<{u}>({bits})"
        expr = f"({VEC[dtype]})(({s} < {wide}) ? ({x} >> ({s} & {bits - 1})) : splat<{u}>(0))"
        return [em.fresh(dtype, expr)]
    if name == "select_n":
        pred, cases = ops[0], ops[1:]
        if in_dtypes[0] == "bool":
            if len(cases) != 2:
                raise NotImplementedError("native kernel: select_n of a bool with "
                                          f"{len(cases)} cases")
            return [em.fresh(dtype, f"{_mask_to(pred, dtype)} ? {cases[1]} : {cases[0]}")]
        expr = cases[-1]
        for i in range(len(cases) - 2, -1, -1):
            cond = _mask_to(f"({pred} == splat<{VEC[in_dtypes[0]]}>({i}))", dtype)
            expr = f"({cond} ? {cases[i]} : {expr})"
        return [em.fresh(dtype, expr)]
    if name == "convert_element_type":
        return [em.fresh(dtype, _convert(ops[0], in_dtypes[0], dtype))]
    if name == "bitcast_convert_type":  # the same bits read as another type of their width
        if dtype == "bool" or in_dtypes[0] == "bool" or _BITS[dtype] != _BITS[in_dtypes[0]]:
            raise NotImplementedError(f"native kernel: bitcast of {in_dtypes[0]} to {dtype}")
        return [em.fresh(dtype, f"({VEC[dtype]}){ops[0]}", counted=False)]
    raise NotImplementedError(f"native kernel: primitive {name!r} is not supported")


def _emit_jaxpr(em: _Emitter, jaxpr, consts, args: list[str]) -> list[str]:
    env = {}

    def read(v):
        if isinstance(v, jex.core.Literal):
            return em.literal(v.val, _dtype(v.aval))
        return env[v]

    for v, c in zip(jaxpr.constvars, consts):
        em.check_shape(v.aval)
        em.ops = []
        env[v] = em.fresh(_dtype(v.aval), em.literal(c, _dtype(v.aval)))
    for v, a in zip(jaxpr.invars, args):
        env[v] = a
    for eqn in jaxpr.eqns:
        name = eqn.primitive.name
        if name not in SUPPORTED and name not in em.extra:
            raise NotImplementedError(f"native kernel: primitive {name!r} is not supported")
        ops = [read(v) for v in eqn.invars]
        em.ops, em.op = ops, name
        if name in em.extra:
            outs = em.extra[name](em, eqn, ops)
        elif name in _CALLS:
            sub = eqn.params.get("jaxpr") or eqn.params.get("call_jaxpr")
            inner = sub.jaxpr if hasattr(sub, "jaxpr") else sub
            outs = _emit_jaxpr(em, inner, getattr(sub, "consts", ()), ops)
        else:
            outs = _emit_eqn(em, eqn, ops)
        for v, o in zip(eqn.outvars, outs):
            env[v] = o
    return [read(v) for v in jaxpr.outvars]


def _rows_map(rows, n: int, what: str) -> list[tuple[int, int]]:
    """(buffer, row) of each of ``n`` flat values packed into buffers of ``rows`` rows (None:
    one buffer per value)."""
    rows = [1] * n if rows is None else [int(r) for r in rows]
    if any(r < 1 for r in rows) or sum(rows) != n:
        raise ValueError(f"native kernel: {what} rows {rows} do not pack {n} values")
    return [(g, r) for g, count in enumerate(rows) for r in range(count)]


def kernel_source(closed_jaxpr, n_params: int, n_obs: int, symbol: str, *, param_rows=None,
                  carry_rows=None, obs_rows=None) -> tuple[str, dict]:
    """C++ source of ``extern "C" void symbol(batch, first, last, n_steps, every, ins, outs)``
    (the teams first .. last - 1 of a batch of ``batch``) for the jaxpr
    of ``step(*params, *carry, k) -> (*carry, *obs)`` traced on (lanes,) operands (``n_params``
    parameter inputs, then the carry, then the int32 sample index k; the carry, then ``n_obs``
    observed values).

    Calling convention: ``ins[j]`` points at input j's (batch,) array (parameters, then the
    initial carry, each in its own dtype, bools as int32 0/1), ``outs[j]`` at the final carry's
    j-th (batch,) array, then at the observed values' (n_steps / every, batch) arrays: row r
    holds the value of sample r * every (every = 0: nothing is observed and those outputs are
    absent). batch is a multiple of the lanes (the caller pads).

    Packed buffers: with ``param_rows`` (``carry_rows``, ``obs_rows``) the parameters (the carry,
    the observed values) are packed, in order, into buffers of that many rows each: ``ins[g]``
    is then parameter buffer g's (rows, batch) array, the carry buffers follow the parameter
    buffers in ``ins`` and lead ``outs``, and an observed buffer is a (n_steps / every, rows,
    batch) array. One buffer per leaf of a pytree saves the caller a slice (and XLA a fusion)
    per scalar.

    Also returns the operation count of one sample, after hoisting and common-subexpression
    elimination: {"per_sample": int, "by_primitive": {name: count}, "hoisted": int}.
    Raises NotImplementedError for a primitive, dtype or shape outside what the generator
    supports."""
    jaxpr = closed_jaxpr.jaxpr
    in_avals = [v.aval for v in jaxpr.invars]
    em, names = _start(in_avals, n_params)
    outs = _emit_jaxpr(em, jaxpr, closed_jaxpr.consts, names)
    return _assemble(em, names, in_avals, [v.aval for v in jaxpr.outvars], outs, n_params, n_obs,
                     symbol, param_rows, carry_rows, obs_rows)


def _start(in_avals, n_params: int):
    """Check the step's inputs (params, carry, k); (emitter, the inputs' C++ names)."""
    n_carry = len(in_avals) - n_params - 1
    if n_carry < 0:
        raise ValueError("native kernel: the step must map (params, carry, k) to (carry, obs)")
    lanes = in_avals[0].shape[0] if in_avals[0].shape else 1
    for aval in in_avals:
        _check_shape(aval, lanes)
        _dtype(aval)
    if str(in_avals[-1].dtype) != "int32" or in_avals[-1].shape != ():
        raise ValueError("native kernel: the step's last input must be the int32 sample index")
    carry = [f"c{j}" for j in range(n_carry)]
    em = _Emitter(variant=set(carry) | {"kv"}, lanes=lanes)
    return em, [f"p{j}" for j in range(n_params)] + carry + ["kv"]


def _assemble(em: _Emitter, names: list[str], in_avals, out_avals, outs: list[str],
              n_params: int, n_obs: int, symbol: str, param_rows, carry_rows,
              obs_rows) -> tuple[str, dict]:
    """The kernel's source from the emitted statements, the inputs' names (:func:`_start`'s)
    and the outputs' names (:func:`kernel_source`'s result)."""
    n_carry = len(in_avals) - n_params - 1
    if n_carry + n_obs != len(out_avals):
        raise ValueError("native kernel: the step must map (params, carry, k) to (carry, obs)")
    for aval in out_avals:
        _check_shape(aval, em.lanes)
    p_types = [_dtype(a) for a in in_avals[:n_params]]
    c_types = [_dtype(a) for a in in_avals[n_params:-1]]
    out_types = [_dtype(a) for a in out_avals]
    if out_types[:n_carry] != c_types:
        raise ValueError("native kernel: the step's carry changes dtype")
    params, carry = names[:n_params], names[n_params:-1]
    # every new value is computed before any carry variable is overwritten (an output that is
    # itself a carry or parameter variable is copied first)
    em.ops = ["kv"]
    copies = [em.fresh(t, o, copy=True) if o in carry or o in params else o
              for o, t in zip(outs[:n_carry], c_types)]

    p_at = _rows_map(param_rows, n_params, "parameter")
    c_at = _rows_map(carry_rows, n_carry, "carry")
    o_at = _rows_map(obs_rows, n_obs, "observed")
    n_pbuf, n_cbuf = p_at[-1][0] + 1 if p_at else 0, c_at[-1][0] + 1 if c_at else 0
    o_count = collections.Counter(g for g, _ in o_at)
    for at, types, what in ((p_at, p_types, "parameter"), (c_at, c_types, "carry"),
                            (o_at, out_types[n_carry:], "observed")):
        by_buffer = {}
        for (g, _), t in zip(at, types):
            if by_buffer.setdefault(g, t) != t:
                raise ValueError(f"native kernel: {what} buffer {g} mixes {by_buffer[g]} and {t}")

    def row(r):
        return "off" if r == 0 else f"{r} * batch + off"

    def load(name, dtype, at):
        vec, ctype = VEC[dtype], C_TYPES[dtype]
        text = f"  {vec} {name} = load<{vec}, {ctype}>(ins[{at[0]}], {row(at[1])});"
        if dtype == "bool":
            text += f" {name} = ({name} != 0);"  # a vector comparison: all bits set
        return text

    def store(j, value, dtype, offset, indent):
        value = f"({value} & 1)" if dtype == "bool" else value
        return f"{indent}store<{VEC[dtype]}, {C_TYPES[dtype]}>(outs[{j}], {offset}, {value});"

    body = [f'extern "C" void {symbol}(int64_t batch, int64_t first, int64_t last, '
            f"int64_t n_steps, int64_t every, const void* const* ins, void* const* outs) {{",
            "for (int64_t off = first; off + LANES <= last; off += LANES) {"]
    body += [load(p, t, at) for p, t, at in zip(params, p_types, p_at)]
    body += [load(c, t, (n_pbuf + g, r)) for c, t, (g, r) in zip(carry, c_types, c_at)]
    body += [line[2:] for line in em.hoisted]
    body += ["  for (int32_t k = 0; k < n_steps; ++k) {", "    vi32 kv = splat<vi32>(k);"]
    body += em.lines
    if n_obs:
        body.append("    if (every > 0 && k % every == 0) {")
        body += [store(n_cbuf + g, o, t, "(k / every) * batch + off" if o_count[g] == 1 else
                       f"((k / every) * {o_count[g]} + {r}) * batch + off", "      ")
                 for o, t, (g, r) in zip(outs[n_carry:], out_types[n_carry:], o_at)]
        body.append("    }")
    body += [f"    {c} = {o};" for c, o in zip(carry, copies)]
    body += ["  }"]
    body += [store(g, c, t, row(r), "  ") for c, t, (g, r) in zip(carry, c_types, c_at)]
    body += ["}", "}"]
    prelude = PRELUDE % {"lanes": em.lanes, "splat": ", ".join(["e"] * em.lanes),
                         "libm": _libm_wrappers()}
    source = prelude + "\n".join(body) + "\n"
    ops = {"per_sample": sum(em.loop_ops.values()),
           "by_primitive": dict(em.loop_ops.most_common()), "hoisted": len(em.hoisted)}
    return source, ops


class _Var:
    """What :func:`_emit_eqn` reads of a jaxpr variable: its aval."""

    __slots__ = ("aval",)

    def __init__(self, aval):
        self.aval = aval


class _Eqn:
    """What :func:`_emit_eqn` reads of a jaxpr equation."""

    __slots__ = ("primitive", "params", "invars", "outvars")

    def __init__(self, primitive, params, in_avals, out_aval):
        self.primitive, self.params = primitive, params
        self.invars, self.outvars = [_Var(a) for a in in_avals], [_Var(out_aval)]


class SymbolicStep:
    """The kernel of a step generated without tracing it: the step runs on
    :class:`scalarize.Symbol` inputs, and every operation it applies (through
    ``scalarize``'s evaluator: :meth:`bind`, :meth:`row`) is emitted at once.

    Why. :func:`kernel_source` needs the jaxpr of the step on (lanes,) arrays, and tracing the
    scalarized step with ``jax.make_jaxpr`` binds thousands of primitives through JAX (about a
    quarter of a native program's trace). Here each operation is emitted as the trace would
    have recorded it: the same primitives, in the same order, with JAX's own shape and dtype
    rules (``primitive.abstract_eval``), constants as JAX would hold them, and the conversions
    ``jnp.asarray(x, dtype)`` would add (a weakly typed value gets a ``convert_element_type``).
    The source is then :func:`kernel_source`'s for the traced jaxpr, byte for byte
    (tests/test_native_symbolic.py checks it over the engine's configurations).

    ``in_avals``: the shapes and dtypes of the params, the carry and k (``kernel_source``'s
    inputs, in order); ``inputs``: their Symbols, to call the step on; then
    :meth:`kernel_source` of the step's outputs."""

    def __init__(self, in_avals, n_params: int):
        self.in_avals, self.n_params = list(in_avals), n_params
        self.em, self.names = _start(self.in_avals, n_params)
        self.inputs = [Symbol(self, name, aval) for name, aval in zip(self.names, self.in_avals)]
        self._out_avals: dict = {}  # (primitive, params, operand avals) -> output aval

    def _operand(self, e):
        """(C++ expression, aval) of an operand: a Symbol, or a numpy constant as
        ``jnp.asarray`` holds it (canonical dtype, not weakly typed) and a jaxpr literal is
        written."""
        if isinstance(e, Symbol):
            return e.name, e.aval
        value = np.asarray(e)
        value = value.astype(jax.dtypes.canonicalize_dtype(value.dtype), copy=False)
        aval = core.ShapedArray(value.shape, value.dtype)
        _check_shape(aval, self.em.lanes)
        return self.em.literal(value, _dtype(aval)), aval

    def _emit(self, prim, params, names: list[str], avals: list) -> object:
        name = prim.name
        if name not in SUPPORTED:
            raise NotImplementedError(f"native kernel: primitive {name!r} is not supported")
        try:  # a step has few distinct signatures: JAX's rule once for each
            key = (prim, tuple(params.items()), tuple(avals))
            out_aval = self._out_avals.get(key)
        except TypeError:  # an unhashable parameter
            key = out_aval = None
        if out_aval is None:
            out_aval, _ = prim.abstract_eval(*avals, **params)
            if key is not None:
                self._out_avals[key] = out_aval
        self.em.ops, self.em.op = names, name
        (out,) = _emit_eqn(self.em, _Eqn(prim, params, avals, out_aval), names)
        return Symbol(self, out, out_aval)

    def bind(self, prim, params, elems):
        """The Symbol of ``prim`` on the elements (scalarize's ``_bind``: team-invariant
        operands broadcast to the others' shape first, which the kernel does by splatting)."""
        names, avals = zip(*[self._operand(e) for e in elems])
        shapes = {a.shape for a in avals}
        if len(shapes) > 1:
            shape = max(shapes, key=len)
            avals = [a if a.shape == shape else a.update(shape=shape) for a in avals]
        return self._emit(prim, params, list(names), list(avals))

    def row(self, e, dtype):
        """The Symbol of ``jnp.broadcast_to(jnp.asarray(e, dtype), (lanes,))``."""
        dtype = np.dtype(dtype)
        if isinstance(e, Symbol):
            if e.aval.dtype != dtype or e.aval.weak_type:
                e = self._emit(lax.convert_element_type_p,
                               dict(new_dtype=dtype, weak_type=False, sharding=None),
                               [e.name], [e.aval])
            name, aval = e.name, e.aval
        else:
            name, aval = self._operand(np.asarray(jnp.asarray(e, dtype)))
        return Symbol(self, name, aval.update(shape=(self.em.lanes,)))

    def kernel_source(self, outputs, n_obs: int, symbol: str, *, param_rows=None,
                      carry_rows=None, obs_rows=None) -> tuple[str, dict]:
        """:func:`kernel_source` for the step's outputs (the carry's Symbols, then ``n_obs``
        observed ones)."""
        if not all(isinstance(o, Symbol) for o in outputs):
            raise ValueError("native kernel: the step's outputs must be rows (scalarize.to_row)")
        return _assemble(self.em, self.names, self.in_avals, [o.aval for o in outputs],
                         [o.name for o in outputs], self.n_params, n_obs, symbol, param_rows,
                         carry_rows, obs_rows)
