"""The elements layout's native kernels generated without a trace are the traced ones.

native_codegen.SymbolicStep runs the scalarized step on Symbols and emits each operation as
it is applied, instead of tracing the step with ``jax.make_jaxpr`` and walking the jaxpr
(engine/native.py, ``build(symbolic=True)``). The kernel must not change by a byte: every
check here generates the kernel both ways (``native.SYMBOLIC`` True and False) and compares
the C++ sources and the operation counts. No kernel is compiled (``load_kernel`` records the
source instead): what the kernels compute is tests/test_native.py's business, and it holds
for one source as for the other once they are equal.

The cases: every primitive of the fast path in every dtype it takes (the table of
tests/test_scalarize.py), the conversions ``jnp.asarray(x, dtype)`` adds (a weakly typed value,
a constant, a value of another dtype), the engine's configurations (both examples, every
controller, observers, solvers, feeds, float32 and float64, recording, every effect), and the
command line's JAX mode (64-bit types off: numpy constants canonicalized to float32) in a
process of its own.
"""

import json
import os
import subprocess
import sys
import zlib

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax import core
from test_scalarize import CASES, _case_id, _cast, _input

from mowr_jax.commands.bench_cmd import with_neutral_effects
from mowr_jax.commands.simulate_cmd import example_batch
from mowr_jax.engine import native, native_build, simulate_chunk
from mowr_jax.engine.native_codegen import SymbolicStep, kernel_source
from mowr_jax.engine.scalarize import flatten_elements, scalarize, to_row
from mowr_jax.engine.simulate import has_plant_limits
from mowr_jax.paper.examples import default_config

B = 7


@pytest.fixture
def kernels(monkeypatch):
    """generate(fn, symbolic) -> [(source, operation count)] of the kernels native.build
    generated while fn ran, none compiled."""
    built = []

    def record(source, symbol, background=False):
        built.append(source)
        return 1

    monkeypatch.setattr(native_build, "load_kernel", record)

    def generate(fn, symbolic: bool):
        monkeypatch.setattr(native, "SYMBOLIC", symbolic)
        built.clear()
        jax.clear_caches()
        fn()
        assert built, "no kernel was generated"
        return [(src, native.last_kernel["operations"]) for src in built]

    return generate


def both_ways(generate, fn):
    """The kernels of fn, generated without and with a trace: they must be equal."""
    symbolic, traced = generate(fn, True), generate(fn, False)
    assert len(symbolic) == len(traced)
    for (s_src, s_ops), (t_src, t_ops) in zip(symbolic, traced):
        assert s_src == t_src
        assert s_ops == t_ops
    return symbolic


def _step_of(fn, args):
    """fn as the engine runs a step in the native loop: scalarized, flat (lanes,) elements in,
    the outputs (rows made by to_row, as the elements layout makes them) as the new carry."""
    first = [a[..., 0] for a in args]
    run = scalarize(fn, *first)
    out_leaves = jax.tree_util.tree_leaves(jax.eval_shape(fn, *first))
    p_flat, p_rebuild = flatten_elements(list(args))
    c_flat = flatten_elements([jnp.zeros(s.shape + (B,), s.dtype) for s in out_leaves])[0]

    def step(p, c, k):
        outs = run(*p_rebuild(p))
        leaves = jax.tree_util.tree_leaves(outs, is_leaf=lambda v: isinstance(v, np.ndarray))
        return [to_row(e, s.dtype, c[0]) for leaf, s in zip(leaves, out_leaves)
                for e in leaf.reshape(-1)], []

    return step, p_flat, c_flat


def _params():
    for case in CASES:
        for dtype in ((jnp.float32, jnp.float64) if case.floating else (None,)):
            yield pytest.param(case, dtype, id=_case_id(case) + (
                f"-{jnp.dtype(dtype).name}" if dtype else ""))


@pytest.mark.parametrize("case, dtype", list(_params()))
def test_every_primitive_gives_the_traced_kernel(kernels, case, dtype):
    rng = np.random.default_rng(zlib.crc32(_case_id(case).encode()))
    args = [_cast(k, _input(k, rng, jnp.float64), dtype) for k in case.kinds]
    step, p, c = _step_of(case.fn, args)
    both_ways(kernels, lambda: native.build(step, p, c, 1, 0, symbolic=True))


def _mixed(x, y):
    """Constants, team-invariant scalars and passed-through inputs among the outputs."""
    return {"const": jnp.full((2,), 3.0, x.dtype),  # constant rows
            "folded": jnp.asarray([1.0, 2.0], x.dtype) * 2.0 + 0.0,  # folded at trace time
            "same": y,  # an input passed through: the kernel copies it
            "identity": x * 1.0 - 0.0,  # simplified away
            "int": (x > 0).astype(jnp.int32),  # another dtype than the float inputs
            "select": jnp.where(x > y, x, 0.5)}


@pytest.mark.parametrize("dtype", [jnp.float32, jnp.float64])
def test_constants_and_passed_through_values_give_the_traced_kernel(kernels, dtype):
    rng = np.random.default_rng(3)
    args = [jnp.asarray(rng.normal(size=(2, B)), dtype) for _ in range(2)]
    step, p, c = _step_of(_mixed, args)
    both_ways(kernels, lambda: native.build(step, p, c, 1, 0, symbolic=True))


def test_a_weakly_typed_value_gets_the_conversion_jnp_asarray_adds():
    """jnp.asarray(x, dtype) of a weakly typed x of that dtype binds convert_element_type (the
    kernel copies the value); of a value of another dtype, the conversion itself; of a value
    of that dtype, nothing."""
    lanes = 4
    avals = [core.ShapedArray((lanes,), jnp.float32, weak_type=True),
             core.ShapedArray((lanes,), jnp.float32), core.ShapedArray((lanes,), jnp.float64),
             core.ShapedArray((), jnp.int32)]

    def traced(p0, c0, c1, k):
        row = lambda x, dtype: jnp.broadcast_to(jnp.asarray(x, dtype), (lanes,))  # noqa: E731
        return [row(p0, jnp.float32), row(jax.lax.add(c0, p0), jnp.float64), row(c0, jnp.float32)]

    structs = [jax.ShapeDtypeStruct(a.shape, a.dtype, weak_type=a.weak_type) for a in avals]
    closed = jax.make_jaxpr(traced)(*structs)
    converts = [e for e in closed.jaxpr.eqns if e.primitive.name == "convert_element_type"]
    assert len(converts) == 2
    want = kernel_source(closed, 1, 1, "f")

    sym = SymbolicStep(avals, 1)
    p0, c0, _, _ = sym.inputs
    outs = [sym.row(p0, jnp.float32), sym.row(sym.bind(jax.lax.add_p, {}, [c0, p0]), jnp.float64),
            sym.row(c0, jnp.float32)]
    assert [o.aval.weak_type for o in outs] == [False] * 3
    assert outs[2].name == "c0" and outs[0].name != "p0"
    assert sym.kernel_source(outs, 1, "f") == want


def _engine_cases():
    effects = (("offset", None), ("delay", 3), ("sensor", None), ("actuator", None))
    yield "ex1-paper_hosm-f32", 1, "paper_hosm", {"dtype": "float32"}, (), False
    yield "ex2-paper_hosm-f64-record", 2, "paper_hosm", {"dtype": "float64"}, (), True
    yield "ex1-pid-f64", 1, "pid", {"dtype": "float64"}, (), False
    yield "ex2-super_twisting-f32", 2, "super_twisting", {"dtype": "float32"}, (), False
    yield "ex2-twisting-f64-rk4", 2, "twisting", {"dtype": "float64", "solver": "rk4",
                                                  "substeps": 2}, (), False
    yield "ex1-smc1-f32-measurement", 1, "smc1", {"dtype": "float32", "feed": "measurement"}, \
        (), False
    yield "ex2-paper_hosm-f32-effects", 2, "paper_hosm", {"dtype": "float32"}, effects, True
    yield "ex1-twisting-f64-effects-heun", 1, "twisting", {"dtype": "float64", "solver": "heun",
                                                           "substeps": 3}, effects, False


@pytest.mark.parametrize("example, controller, cfg, effects, record",
                         [pytest.param(*c[1:], id=c[0]) for c in _engine_cases()])
def test_engine_configurations_give_the_traced_kernel(kernels, example, controller, cfg, effects,
                                                      record):
    teams = jax.device_get(example_batch(example, "noise_disturbance", controller, 8, 0)[1])
    teams = with_neutral_effects(teams, effects)
    config = default_config(example, n_steps=20, chunk_size=8, kernel="native", record_every=5,
                            **cfg)
    both_ways(kernels, lambda: simulate_chunk.trace(teams, config, record=record,
                                                    plant_limit=has_plant_limits(teams)))


_CLI_MODE = r"""
import hashlib, json, sys
from mowr_jax.xla_flags import flags_for
import os
os.environ["XLA_FLAGS"] = flags_for(1, "")
import jax
assert not jax.config.jax_enable_x64
from mowr_jax.engine import native, native_build, simulate_chunk
from mowr_jax.commands.simulate_cmd import example_batch
from mowr_jax.engine.simulate import has_plant_limits
from mowr_jax.paper.examples import default_config
built = []
native_build.load_kernel = lambda source, symbol, background=False: built.append(source) or 1
teams = jax.device_get(example_batch(2, "noise_disturbance", "paper_hosm", 8, 0)[1])
cfg = default_config(2, n_steps=20, chunk_size=8, kernel="native")
out = {}
for symbolic in (True, False):
    native.SYMBOLIC = symbolic
    built.clear()
    jax.clear_caches()
    simulate_chunk.trace(teams, cfg, plant_limit=has_plant_limits(teams))
    out[str(symbolic)] = [hashlib.sha256(s.encode()).hexdigest() for s in built]
print(json.dumps(out))
"""


def test_the_command_lines_jax_mode_gives_the_traced_kernel():
    """The command line runs without 64-bit types: float64 numpy constants of the models are
    float32 literals in the trace, and must be in the symbolic kernel too."""
    env = {k: v for k, v in os.environ.items() if k not in ("JAX_ENABLE_X64", "XLA_FLAGS")}
    env["MOWR_JAX_NATIVE_CACHE"] = "off"
    done = subprocess.run([sys.executable, "-c", _CLI_MODE], capture_output=True, text=True,
                          env=env, timeout=300)
    assert done.returncode == 0, done.stderr[-3000:]
    out = json.loads(done.stdout.strip().splitlines()[-1])
    assert out["True"] and out["True"] == out["False"]
