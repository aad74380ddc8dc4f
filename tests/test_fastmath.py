"""fastmath.sincos (vectorisable sin/cos) against numpy, and the CLI's XLA flag handling."""

import jax
import jax.extend
import jax.numpy as jnp
import numpy as np
import pytest

from mowr_jax.fastmath import sincos
from mowr_jax.xla_flags import flags_for

# Tolerances, in absolute error on values of magnitude <= 1 (|x| <= 1e3):
# float32: the result's own rounding (<= 2^-24 ~ 6e-8) plus the polynomial's error (Cephes:
# ~3e-8) plus the reduced argument's rounding (<= 1 ulp of |r| <= pi/4, ~6e-8): 1.5e-7, i.e.
# 1.3 ulp of 1. float64: the same budget in 2^-53 units, 4 ulp of 1 = 4.4e-16.
TOL = {np.float32: 1.5e-7, np.float64: 4.5e-16}


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_sincos_matches_numpy(dtype):
    rng = np.random.default_rng(0)
    x = np.concatenate([
        rng.uniform(-1e3, 1e3, 100_000), rng.uniform(-4, 4, 100_000),
        np.arange(-64, 65) * np.pi / 4, [0.0, -0.0, 1e-30, -1e-30, np.pi / 4 * (1 + 1e-7)],
    ]).astype(dtype)
    s, c = jax.jit(sincos)(x)
    assert s.dtype == dtype and c.dtype == dtype
    exact = x.astype(np.float64)
    err_s = np.abs(np.asarray(s, np.float64) - np.sin(exact)).max()
    err_c = np.abs(np.asarray(c, np.float64) - np.cos(exact)).max()
    assert err_s <= TOL[dtype] and err_c <= TOL[dtype], (err_s, err_c)


def test_sincos_non_finite_gives_nan_and_gradient_is_cos():
    s, c = sincos(jnp.array([np.nan, np.inf, -np.inf], jnp.float32))
    assert np.all(np.isnan(s)) and np.all(np.isnan(c))
    x = jnp.linspace(-20.0, 20.0, 401, dtype=jnp.float64)
    ds = jax.vmap(jax.grad(lambda v: sincos(v)[0]))(x)
    dc = jax.vmap(jax.grad(lambda v: sincos(v)[1]))(x)
    # derivative of the polynomial on |r| <= pi/4: within a few ulp of cos / -sin
    assert np.abs(ds - np.cos(x)).max() < 1e-14 and np.abs(dc + np.sin(x)).max() < 1e-14


def test_xla_flags_add_and_merge_without_overriding():
    assert flags_for(1) == "--xla_backend_extra_options=xla_cpu_use_multi_output_fusion=true"
    two = flags_for(2, "--xla_dump_to=/tmp/d")
    assert two.split() == ["--xla_dump_to=/tmp/d", "--xla_force_host_platform_device_count=2",
                           "--xla_backend_extra_options=xla_cpu_use_multi_output_fusion=true"]
    # the user's device count and backend options stand; ours are merged in
    kept = flags_for(2, "--xla_force_host_platform_device_count=4 "
                        "--xla_backend_extra_options=xla_cpu_use_multi_output_fusion=false,a=1")
    assert kept.split() == ["--xla_force_host_platform_device_count=4",
                            "--xla_backend_extra_options=xla_cpu_use_multi_output_fusion=false,a=1"]
    merged = flags_for(1, "--xla_backend_extra_options=a=1")
    assert merged == "--xla_backend_extra_options=a=1,xla_cpu_use_multi_output_fusion=true"
    assert flags_for(1, merged) == merged  # idempotent


def test_mecanum_rotation_has_no_transcendental_primitives():
    """The Mecanum model's rotation must stay arithmetic: a jnp.sin/cos there becomes a scalar
    libm call per element on XLA CPU (20 % of the benchmark's time before fastmath)."""
    from mowr_jax.models import Mecanum4

    def primitives(fn):
        def walk(jaxpr):
            for eqn in jaxpr.eqns:
                yield eqn.primitive.name
                for sub in jax.extend.core.jaxprs_in_params(eqn.params):
                    yield from walk(sub)
        return set(walk(jax.make_jaxpr(fn)().jaxpr))

    model = Mecanum4()
    x, u = jnp.zeros((1, 3)), jnp.ones(4)
    assert "sin" in primitives(lambda: jax.jit(jnp.sin)(x))  # the check sees nested programs
    for fn in (lambda: model.apply_input(x, u), lambda: model.right_inverse(x, u[:3])):
        assert not primitives(fn) & {"sin", "cos", "tan"}
