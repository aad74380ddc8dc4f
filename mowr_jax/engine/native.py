"""The elements layout's time loop as one native CPU kernel (``SimConfig(kernel=...)``).

``time_loop(kernel, step, params, carry, n_steps, every, xla_loop)`` runs ``(carry, obs) =
step(params, carry, k)`` for k = 0 .. n_steps - 1 on (B,) arrays, recording obs every ``every``
samples: generated C++ (engine/native_codegen.py), compiled and cached
(engine/native_build.py), called from the jitted program through XLA's FFI. Only the forward
values come from the kernel. Derivatives are those of ``xla_loop`` (the same loop as a
``lax.scan``): a ``custom_jvp`` whose rule is ``jax.jvp`` of the XLA loop, so ``jax.grad`` and
``jax.jvp`` (tuning, worst-case search, gradient sensitivity) differentiate the very program
they did before, and their primal values are the XLA loop's.

When. ``kernel='auto'`` (the default) takes the native loop on the CPU backend when a C++
compiler is found and the step uses only what the generator supports, and the XLA loop
otherwise (with a one-line warning on the CPU, once per reason and process); ``'native'``
insists (an error says why it cannot); ``'xla'`` never uses it. A kernel that is not in the
cache compiles in the background while XLA compiles the program around it (its first call
waits for it); if that compile fails, the calls fail with the compiler's message, and the next
trace of the same step takes the XLA loop (``'auto'``) or raises (``'native'``).
"""

from __future__ import annotations

import contextlib
import warnings

import jax
import jax.numpy as jnp
import numpy as np
from jax import core
from jax.custom_derivatives import SymbolicZero

from . import native_build
from .native_codegen import SymbolicStep, kernel_source, lanes_for
from .scalarize import UnsupportedPrimitive

SYMBOL = "mowr_time_loop"

SYMBOLIC = True
"""Generate the kernels of steps that allow it (:func:`build`'s ``symbolic``: the elements
layout's) without tracing them (native_codegen.SymbolicStep); False: every kernel from the
jaxpr of ``jax.make_jaxpr``, the reference tests/test_native_symbolic.py compares with, byte
for byte."""

_refused: set = set()  # reasons already warned about (once per process)
_records: list = []  # the open lists of recording(), innermost last


@contextlib.contextmanager
def recording():
    """Collect, in a list, the time loop each :func:`time_loop` call of the block takes:
    ``'native'`` (the kernel) or ``'xla'`` (XLA's loop: asked for, or the kernel could not
    run). simulate_chunk records it for the results' ``time_loop``."""
    taken: list = []
    _records.append(taken)
    try:
        yield taken
    finally:
        _records.remove(taken)


def _took(loop: str) -> None:
    if _records:
        _records[-1].append(loop)
last_kernel: dict = {}
"""The kernel built last in this process: {"id", "lanes", "operations"} (see
native_codegen.kernel_source); ``bench`` reports its operation count."""
kernels: dict = {}
"""Every kernel built in this process, by id (the ``kernel`` attribute of its call in the
compiled program), as ``last_kernel``: a program JAX reuses without tracing again builds
nothing, and ``bench`` finds its kernel here."""


def available() -> str | None:
    """None if the native kernel can run here, else the reason it cannot."""
    if jax.default_backend() != "cpu":
        return f"the default backend is {jax.default_backend()!r}, not the CPU"
    if native_build.compiler() is None:
        return "no C++ compiler was found (set CXX, or install g++)"
    return None


def threads() -> int:
    """Threads of one kernel call: the cores this process may use over its CPU devices (a
    notebook's single device gets every core; the command line's one device per core, one
    thread each)."""
    from ..xla_flags import cores

    return max(1, cores() // max(1, len(jax.local_devices(backend="cpu"))))


def describe() -> str:
    """The CPU time loop ``kernel='auto'`` takes here: ``'native: <compiler version line>'`` or
    ``'xla: <why not native>'`` (recorded with a study's versions)."""
    reason = available()
    if reason is not None:
        return f"xla: {reason}"
    return f"native: {native_build.compiler_version()}"


def _as_kernel_dtype(x):
    return x.astype(jnp.int32) if x.dtype == jnp.bool_ else x


def build(step, params: list, carry: list, n_steps: int, every: int, *, packed: bool = False,
          block_step=None, block_shape=None, generate=None, background: bool = False,
          symbolic: bool = False):
    """Trace ``step`` on one block of lanes (or run it on Symbols: ``symbolic``), generate,
    compile and register its kernel; returns
    ``call(params, carry) -> (carry, obs rows)``. Raises NotImplementedError (unsupported
    primitive, dtype or shape) or RuntimeError (no compiler, compile error).

    The defaults are the elements layout's: every input a (B,) array traced as (lanes,), the
    source from native_codegen.kernel_source. ``packed=True``: every input is a (rows, B)
    buffer of one dtype (a pytree leaf), ``step`` takes and gives flat lists of its rows
    (buffer by buffer) and gives its observed values as a list of groups (lists of rows); the
    call then takes and gives the carry as such buffers and gives one (n_steps / every, rows,
    B) array per observed group: no slice or stack per scalar in the calling program.
    Another layout (native_swarm.py) gives
    ``block_step(lanes)``, the step of one block to trace instead of ``step``;
    ``block_shape(x, lanes)``, the traced shape of input x (an input whose traced shape does
    not end in lanes is passed whole, not padded: a shared (n, 1) one); and
    ``generate(closed_jaxpr, n_params, n_obs) -> (source, ops)``. Inputs and outputs carry the
    teams on their last axis. ``background=True``: a kernel not in the cache is compiled while
    the caller goes on (native_build.load_kernel), and its first call waits for it.
    ``symbolic=True`` (the elements layout): ``step`` computes through scalarize's evaluator
    only (its elements, ``scalarize.to_row`` for its outputs), so it can run on Symbols and
    the source is generated without tracing it (native_codegen.SymbolicStep; the same source
    as the trace's); any other step is traced with ``jax.make_jaxpr``."""
    rows = (lambda xs: [int(x.shape[0]) for x in xs]) if packed else (lambda xs: [1] * len(xs))
    p_rows, c_rows = rows(params), rows(carry)
    if packed and any(x.ndim != 2 or x.shape[0] < 1 for x in list(params) + list(carry)):
        raise ValueError("native.build(packed=True): every input must be a (rows >= 1, B) buffer")
    n_params = sum(p_rows)
    lanes = lanes_for([x.dtype for x in list(params) + list(carry)])
    shape_of = block_shape or (lambda x, n_lanes: (n_lanes,))
    shapes = [tuple(shape_of(x, lanes)) for x in list(params) + list(carry)]
    avals = [jax.ShapeDtypeStruct(s, x.dtype)
             for s, x, r in zip(shapes, list(params) + list(carry), p_rows + c_rows)
             for _ in range(r)]
    traced = step if block_step is None else block_step(lanes)
    n_obs, obs_shapes, obs_rows = [], [], []

    def flat(*a):
        new, obs = traced(list(a[:n_params]), list(a[n_params:-1]), a[-1])
        if packed:
            obs_rows[:] = [len(group) for group in obs]
            obs = [o for group in obs for o in group]
        n_obs.append(len(obs))
        obs_shapes[:] = [jnp.shape(o) for o in obs]
        return list(new) + list(obs)

    k_aval = jax.ShapeDtypeStruct((), jnp.int32)
    rows_of = lambda: (dict(param_rows=p_rows, carry_rows=c_rows,  # noqa: E731
                            obs_rows=obs_rows) if packed else {})
    if generate is None and symbolic and SYMBOLIC:  # no trace: its operations emitted as it runs
        emitter = SymbolicStep([core.ShapedArray(a.shape, a.dtype) for a in avals + [k_aval]],
                               n_params)
        outs = flat(*emitter.inputs)
        obs_dtypes = [o.dtype for o in outs[sum(c_rows):]]
        source, ops = emitter.kernel_source(outs, n_obs[0], SYMBOL, **rows_of())
    else:
        closed = jax.make_jaxpr(flat)(*avals, k_aval)
        obs_dtypes = [v.aval.dtype for v in closed.jaxpr.outvars[sum(c_rows):]]
        source, ops = (kernel_source(closed, n_params, n_obs[0], SYMBOL, **rows_of())
                       if generate is None else generate(closed, n_params, n_obs[0]))
    if packed:  # one shape and dtype per observed buffer
        starts = np.cumsum([0] + obs_rows)[:-1].astype(int)  # first row of each group
        obs_shapes = [(r,) + tuple(obs_shapes[i]) for i, r in zip(starts, obs_rows)]
        obs_dtypes = [obs_dtypes[i] for i in starts]
    kernel_id = native_build.load_kernel(source, SYMBOL, background=background)
    last_kernel.clear()
    last_kernel.update(id=kernel_id, lanes=lanes, operations=ops)
    kernels[kernel_id] = dict(last_kernel)
    whole = [s[-1:] != (lanes,) for s in shapes]  # passed as they are (shared inputs)

    def call(p, c):
        real = c[0].shape[-1]
        batch = -(-real // lanes) * lanes  # whole blocks: pad by repeating the last team
        pad_width = lambda x: [(0, 0)] * (x.ndim - 1) + [(0, batch - real)]  # noqa: E731
        ins = [x if keep or batch == real else jnp.pad(x, pad_width(x), mode="edge")
               for x, keep in zip(list(p) + list(c), whole)]
        out_types = [jax.ShapeDtypeStruct(x.shape[:-1] + (batch,), _as_kernel_dtype(x).dtype)
                     for x in c]
        if every:
            out_types += [jax.ShapeDtypeStruct((n_steps // every,) + tuple(s[:-1]) + (batch,),
                                               jnp.int32 if d == jnp.bool_ else d)
                          for s, d in zip(obs_shapes, obs_dtypes)]
        outs = jax.ffi.ffi_call(native_build.TARGET, out_types)(
            *[_as_kernel_dtype(x) for x in ins],
            kernel=np.int64(kernel_id), batch=np.int64(batch), n_steps=np.int64(n_steps),
            every=np.int64(every), lanes=np.int64(lanes), threads=np.int64(threads()))
        types = [x.dtype for x in c] + (obs_dtypes if every else [])
        outs = [(o != 0 if d == jnp.bool_ else o)[..., :real] for o, d in zip(outs, types)]
        return outs[:len(c)], (outs[len(c):] if every else None)

    return call


def time_loop(kernel: str, step, params: list, carry: list, n_steps: int, every: int,
              xla_loop, builder=None, packed: bool = False, symbolic: bool = False):
    """(final carry, observed rows) of n_steps samples, from the native kernel if ``kernel``
    allows it (see the module docstring), else from ``xla_loop(params, carry)``.

    ``step(params, carry, k) -> (carry, obs)`` takes and gives lists of (B,) arrays; ``every``:
    record obs every this many samples (0: none; the rows are then None), as (n_steps / every,
    B) arrays, one per observed value. ``xla_loop`` gives the same outputs. ``builder``: the
    kernel builder (default :func:`build`; the swarm layout's: native_swarm.build).
    ``packed=True``: params and carry are (rows, B) buffers and the observed values come as
    (n_steps / every, rows, B) groups (:func:`build`'s ``packed``), from ``xla_loop`` too.
    ``symbolic``: :func:`build`'s (the default builder's only)."""
    if kernel == "xla":
        _took("xla")
        return xla_loop(params, carry)
    reason = available()
    call = None
    if reason is None:
        try:
            # background: the C++ compile runs while XLA compiles the calling program
            call = (builder or build)(step, params, carry, n_steps, every, background=True,
                                      **({"packed": True} if packed else {}),
                                      **({"symbolic": True} if symbolic else {}))
        except UnsupportedPrimitive:  # the step itself: no layout of scalarize runs it
            raise
        except (NotImplementedError, RuntimeError, OSError) as err:  # OSError: the cache
            reason = str(err)
    if call is None:
        if kernel == "native":
            raise RuntimeError(f"SimConfig(kernel='native'): the native time loop cannot run: "
                               f"{reason}; use kernel='auto' or 'xla'")
        if reason not in _refused and jax.default_backend() == "cpu":  # once per reason
            _refused.add(reason)
            warnings.warn(f"mowr_jax: the XLA time loop runs instead of the native kernel "
                          f"({reason})", RuntimeWarning, stacklevel=2)
        _took("xla")
        return xla_loop(params, carry)
    _took("native")

    @jax.custom_jvp
    def loop(p, c):
        return call(p, c)

    def _loop_jvp(primals, tangents):
        # Zero tangents stay symbolic: only the inputs with a tangent are jvp's arguments, the
        # rest are constants, as in jax.jvp of the XLA loop itself. (Instantiated zeros would
        # give 0 * inf = NaN in derivative rules such as sqrt's at 0.)
        flat, tree = jax.tree_util.tree_flatten(primals)
        t_flat = jax.tree_util.tree_leaves(tangents, is_leaf=lambda t: isinstance(t, SymbolicZero))
        live = [j for j, t in enumerate(t_flat) if not isinstance(t, SymbolicZero)]

        def of_live(*xs):
            full = list(flat)
            for j, x in zip(live, xs):
                full[j] = x
            return xla_loop(*jax.tree_util.tree_unflatten(tree, full))

        return jax.jvp(of_live, [flat[j] for j in live], [t_flat[j] for j in live])

    loop.defjvp(_loop_jvp, symbolic_zeros=True)
    return loop(list(params), list(carry))
