"""mowr_jax/opcount.py: the per-team operation count of a compiled time loop (bench prints it)
on programs whose count is known, and the arithmetic bound's formula."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mowr_jax import opcount


def _compiled_text(body, n_steps=10, batch=64):
    def run(x, a, b):
        return jax.lax.scan(lambda c, _: (body(c, a, b), None), x, None, length=n_steps)[0]

    args = [jnp.asarray(np.linspace(0.1, 1.0, batch), jnp.float32)] * 3
    return jax.jit(run).lower(*args).compile().as_text()


def test_a_multiply_add_loop_counts_two_operations_per_team_step():
    ops = opcount.loop_operations(_compiled_text(lambda x, a, b: x * a + b), batch=64)
    assert ops["per_iteration"] == 2 and ops["by_opcode"] == {"multiply": 1, "add": 1}
    assert ops["trip_count"] == 10


def test_shared_subexpressions_count_once_and_other_shapes_not_at_all():
    def body(x, a, b):
        s = jnp.sin(x)  # libm-free in XLA: expands to polynomial arithmetic, counted as such
        t = x * a
        return t + t * b + jnp.sum(x) * 0.0 + s * 0.0

    ops = opcount.loop_operations(_compiled_text(body), batch=64)
    plain = opcount.loop_operations(_compiled_text(lambda x, a, b: x * a + x * a * b), batch=64)
    assert plain["by_opcode"] == {"multiply": 2, "add": 1}  # x * a computed once
    assert ops["per_iteration"] > plain["per_iteration"]  # the extra terms are counted ...
    assert opcount.loop_operations(_compiled_text(body), batch=63)["per_iteration"] == 0  # ... per team


def test_no_loop_counts_nothing():
    text = jax.jit(lambda x: x * 2 + 1).lower(jnp.ones(64)).compile().as_text()
    assert opcount.loop_operations(text, 64) == {"per_iteration": 0, "by_opcode": {},
                                                 "trip_count": None}


def test_arithmetic_bound_is_cores_clock_ports_lanes_over_operations(monkeypatch):
    monkeypatch.setattr(opcount, "_cpu_info", lambda: (2.5, 512))
    b = opcount.arithmetic_bound(1000, cores=2)
    assert b["lane_ops_per_s"] == pytest.approx(2 * 2.5e9 * 2 * 16)
    assert b["team_steps_per_s"] == pytest.approx(1.6e8)
    monkeypatch.setattr(opcount, "_cpu_info", lambda: (3.0, 256))
    assert opcount.arithmetic_bound(500, cores=1)["team_steps_per_s"] == pytest.approx(9.6e7)
    # float64: half the lanes of the same registers, half the bound
    b64 = opcount.arithmetic_bound(500, cores=1, element_bits=64)
    assert (b64["lanes"], b64["team_steps_per_s"]) == (4, pytest.approx(4.8e7))
    with pytest.raises(ValueError, match="element_bits=16"):
        opcount.arithmetic_bound(500, cores=1, element_bits=16)
    monkeypatch.setattr(opcount, "_cpu_info", lambda: (None, 512))
    assert opcount.arithmetic_bound(500, cores=1) is None
    assert opcount.arithmetic_bound(0, cores=1) is None


def test_swarm_arrays_count_one_operation_per_follower():
    """With ``agents`` (the swarm layout's [agents, batch] per-follower arrays) an instruction
    on such an array counts ``agents`` operations per team; without it, none."""
    def run(x, a):
        return jax.lax.scan(lambda c, _: (c * a + 1.0, None), x, None, length=5)[0]

    x = jnp.asarray(np.linspace(0.1, 1.0, 4 * 64).reshape(4, 64), jnp.float32)
    text = jax.jit(run).lower(x, x).compile().as_text()
    assert opcount.loop_operations(text, batch=64, agents=4)["per_iteration"] == 8
    assert opcount.loop_operations(text, batch=64)["per_iteration"] == 0


@pytest.mark.parametrize("share, note", [(0.73, False), (1.0, False), (1.09, True)])
def test_bench_explains_a_run_above_the_arithmetic_bound(share, note):
    """The bound counts a multiply-add as two operations and assumes 2 vector ports: a run of
    FMAs on a CPU with more FP pipes (AMD Zen 3 measured 104-114 %) can beat it, and the line
    then says why instead of printing a share above 100 % as if it were a measuring error."""
    from mowr_jax.commands.bench_cmd import _ops_line

    bound = {"cores": 2, "ghz": 2.45, "ports": 2, "vector_bits": 256, "element_bits": 32,
             "lanes": 8, "team_steps_per_s": 4.31e7}
    line = _ops_line({"per_iteration": 1817, "by_opcode": {"mul": 606, "add": 389},
                      "counted_in": "native kernel", "arithmetic_bound": bound,
                      "share_of_bound": share})
    assert f"this run {100 * share:.0f} % of it" in line
    assert "2 ports x 8 float32 lanes" in line
    assert ("an FMA does two counted operations" in line) is note
