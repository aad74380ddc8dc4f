"""Tests for mowr_jax.random_streams: bit-exactness against an independent numpy version of the
spec (docs/semantics.md, "Random streams"), statistical quality, independence, reproducibility."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy import stats

from mowr_jax import random_streams as rs

# ---------------------------------------------------------------------------------------------
# Independent numpy implementation of the spec (uint32 arrays wrap around silently).
# ---------------------------------------------------------------------------------------------
U32 = np.uint32


def np_mix(x):
    x = np.array(x, dtype=U32, ndmin=1)
    x ^= x >> U32(16)
    x *= U32(0x7FEB352D)
    x ^= x >> U32(15)
    x *= U32(0x846CA68B)
    x ^= x >> U32(16)
    return x


def np_unmix(y):
    """Inverse of lowbias32 (to build words with chosen bits)."""
    y = np.array(y, dtype=U32, ndmin=1)
    y ^= y >> U32(16)
    y *= U32(pow(0x846CA68B, -1, 2**32))
    y ^= (y >> U32(15)) ^ (y >> U32(30))
    y *= U32(pow(0x7FEB352D, -1, 2**32))
    y ^= y >> U32(16)
    return y


def _u32(*args):
    return (np.array(a, dtype=U32, ndmin=1) for a in args)


def np_lane(s0, q, c, j):
    s0, q, c, j = _u32(s0, q, c, j)
    return np_mix(s0 + U32(0x9E3779B9) * ((q << U32(24)) | (c << U32(1)) | j))


def np_step(s1, k):
    s1, k = _u32(s1, k)
    return np_mix(k + s1)


def np_words(s0, s1, k, q, c, j):
    """h(k, q, c, j) per the spec; all arguments broadcast."""
    return np_mix(np_step(s1, k) ^ np_lane(s0, q, c, j))


def np_uniforms(s0, s1, k, q, c, dtype):
    """(..., 4): u_lo(j0), u_hi(j0), u_lo(j1), u_hi(j1), literal spec formula in `dtype`."""
    t = np.dtype(dtype).type
    out = []
    for j in (0, 1):
        h = np_words(s0, s1, k, q, c, j)
        for half in (h & U32(0xFFFF), h >> U32(16)):
            out.append((half.astype(dtype) + t(0.5)) / t(65536))
    return np.stack(out, axis=-1)


def np_normals(s0, s1, k, q, c, dtype):
    t = np.dtype(dtype).type
    u = np_uniforms(s0, s1, k, q, c, dtype)
    total = ((u[..., 0] + u[..., 1]) + u[..., 2]) + u[..., 3]
    return np.sqrt(t(3)) * (total - t(2))


# ---------------------------------------------------------------------------------------------
# Helpers
# ---------------------------------------------------------------------------------------------
SEEDS = [(0, 0), (0xFFFFFFFF, 0xFFFFFFFF), (0x12345678, 0x9ABCDEF0), (1, 0xFFFFFFFE)]
STEPS = [0, 1, 2, 12345, 2**31 - 1, 2**31, 0xFFFFFFFE, 0xFFFFFFFF]


def team_seeds(i, root=0):
    return rs.seeds_from_key(jax.random.fold_in(jax.random.key(root), i))


@jax.jit
def _stack_draws(seeds, ks, lanes):
    return jax.vmap(lambda k: rs.normals(rs.step_key(seeds, k), lanes))(ks)


def normal_table(seeds, n_steps, n_lanes, stream=0, k0=0):
    """(n_steps, n_lanes) float64 numpy array of normals for steps k0..k0+n_steps-1."""
    ks = jnp.arange(k0, k0 + n_steps, dtype=jnp.uint32)
    lanes = rs.lane_keys(seeds, stream, n_lanes)
    return np.asarray(_stack_draws(seeds, ks, lanes), dtype=np.float64)


def uniform_table(seeds, n_steps, n_lanes, stream=0):
    """(n_steps, n_lanes, 4) float64 numpy array of uniforms."""
    lanes = rs.lane_keys(seeds, stream, n_lanes)
    ks = jnp.arange(n_steps, dtype=jnp.uint32)
    f = jax.jit(jax.vmap(lambda k: rs.uniforms(rs.step_key(seeds, k), lanes)))
    return np.asarray(f(ks), dtype=np.float64)


def corr(a, b):
    a = np.ravel(a) - np.mean(a)
    b = np.ravel(b) - np.mean(b)
    return float(np.dot(a, b) / math.sqrt(np.dot(a, a) * np.dot(b, b))), a.size


def assert_uncorrelated(a, b, what):
    rho, n = corr(a, b)
    assert abs(rho) < 5 / math.sqrt(n), f"{what}: rho = {rho:.3g} over n = {n}"


# ---------------------------------------------------------------------------------------------
# Bit-exactness
# ---------------------------------------------------------------------------------------------
def test_mix32_matches_numpy_and_inverse():
    rng = np.random.default_rng(1)
    x = np.concatenate(
        [
            [0, 1, 0xFFFF, 0x10000, 0x7FFFFFFF, 0x80000000, 0xFFFFFFFF],
            rng.integers(0, 2**32, 10_000),
        ]
    ).astype(U32)
    got = np.asarray(rs.mix32(jnp.asarray(x)))
    np.testing.assert_array_equal(got, np_mix(x))
    np.testing.assert_array_equal(np_unmix(got), x)  # the numpy mixer is a bijection
    assert got[0] == 0  # lowbias32 fixes 0
    with pytest.raises(TypeError):
        rs.mix32(jnp.arange(3, dtype=jnp.int32))


@pytest.mark.parametrize("s0,s1", SEEDS)
@pytest.mark.parametrize("stream", [0, 1, 255])
def test_keys_and_draws_bit_exact(s0, s1, stream):
    n_lanes = 37
    seeds = jnp.asarray([s0, s1], dtype=jnp.uint32)
    lanes = rs.lane_keys(seeds, stream, n_lanes)
    c = np.arange(n_lanes)
    assert lanes.shape == (2, n_lanes) and lanes.dtype == jnp.uint32
    ref_lane = np_lane(s0, stream, c[None, :], np.arange(2)[:, None])
    np.testing.assert_array_equal(np.asarray(lanes), ref_lane)
    for k in STEPS:
        sk = rs.step_key(seeds, k)
        assert sk.shape == () and sk.dtype == jnp.uint32
        assert int(sk) == int(np_step(s1, k)[0])
        for dtype in (np.float32, np.float64):
            u = rs.uniforms(sk, lanes, dtype)
            n = rs.normals(sk, lanes, dtype)
            assert u.shape == (n_lanes, 4) and u.dtype == dtype
            assert n.shape == (n_lanes,) and n.dtype == dtype
            np.testing.assert_array_equal(np.asarray(u), np_uniforms(s0, s1, k, stream, c, dtype))
            np.testing.assert_array_equal(np.asarray(n), np_normals(s0, s1, k, stream, c, dtype))


def test_step_index_types_agree():
    seeds = team_seeds(3)
    s1 = int(seeds[1])
    for k in STEPS:
        want = int(np_step(s1, k)[0])
        as_i32 = jnp.asarray(np.array(k, dtype=np.uint32).view(np.int32))  # wraps to negative
        for kk in (k, np.uint32(k), jnp.uint32(k), as_i32, jnp.int64(k)):
            assert int(rs.step_key(seeds, kk)) == want
            assert int(jax.jit(rs.step_key)(seeds, kk)) == want
    with pytest.raises(ValueError):
        rs.step_key(seeds, 2**32)
    with pytest.raises(ValueError):
        rs.step_key(seeds, -1)
    with pytest.raises(TypeError):
        rs.step_key(seeds, jnp.float32(1.0))


def test_highest_stream_and_lane_bit_exact():
    s0 = 0xDEADBEEF
    seeds = jnp.asarray([s0, 7], dtype=jnp.uint32)
    lanes = np.asarray(rs.lane_keys(seeds, 255, 2**23)[:, -3:])
    c = np.arange(2**23 - 3, 2**23)
    ref = np_lane(s0, 255, c[None, :], np.arange(2)[:, None])
    np.testing.assert_array_equal(lanes, ref)
    for bad in [
        dict(stream=256, n_lanes=4),
        dict(stream=-1, n_lanes=4),
        dict(stream=0, n_lanes=2**23 + 1),
    ]:
        with pytest.raises(ValueError):
            rs.lane_keys(seeds, **bad)
    with pytest.raises(ValueError):
        rs.normals(rs.step_key(seeds, 0), rs.lane_keys(seeds, 0, 2), jnp.float16)


def test_extreme_words_give_extreme_values():
    """Words 0 and 0xFFFFFFFF give the smallest / largest normal and uniform, inside the bounds."""
    lanes = jnp.asarray(np.stack([np_unmix([0, 0]), np_unmix([0xFFFFFFFF] * 2)]).T)  # (2, 2)
    for dtype in (np.float32, np.float64):
        n = np.asarray(rs.normals(jnp.uint32(0), lanes, dtype))
        u = np.asarray(rs.uniforms(jnp.uint32(0), lanes, dtype))
        edge = dtype(np.sqrt(dtype(3))) * dtype(131070 / 65536)
        np.testing.assert_array_equal(n, [-edge, edge])
        assert np.all(np.abs(n) <= 2 * math.sqrt(3))
        np.testing.assert_array_equal(u[0], 0.5 / 65536)
        np.testing.assert_array_equal(u[1], 65535.5 / 65536)


# ---------------------------------------------------------------------------------------------
# Marginal distributions
# ---------------------------------------------------------------------------------------------
def test_uniforms_marginal():
    u = uniform_table(team_seeds(11), 2**16, 4).ravel()  # 2**20 draws
    n = u.size
    assert np.all((u > 0) & (u < 1))
    assert stats.kstest(u, "uniform").pvalue > 1e-3
    assert abs(u.mean() - 0.5) < 5 * math.sqrt(1 / 12 / n)
    assert abs(u.var() - 1 / 12) < 5 * math.sqrt(1 / 180 / n)


def test_normals_moments_kurtosis_support():
    x = normal_table(team_seeds(12), 2**17, 8).ravel()  # 2**20 draws
    n = x.size
    m2 = np.mean(x**2)
    m4 = np.mean(x**4)
    assert abs(x.mean()) < 5 / math.sqrt(n)
    assert abs(x.var() - 1) < 5 * math.sqrt((2.7 - 1) / n)
    # Sample kurtosis m4 / m2**2, standard error by the delta method on (x**4, x**2).
    grad = np.array([1 / m2**2, -2 * m4 / m2**3])
    se = math.sqrt(grad @ np.cov(np.stack([x**4, x**2])) @ grad / n)
    kurt = m4 / m2**2
    assert abs(kurt - 2.7) < 5 * se, (kurt, se)
    assert abs(kurt - 3.0) > 5 * se  # and it is measurably not Gaussian, as documented
    assert np.max(np.abs(x)) <= 2 * math.sqrt(3)
    assert np.max(np.abs(x)) > 3.0  # the tails do reach out towards the bound


# ---------------------------------------------------------------------------------------------
# Independence
# ---------------------------------------------------------------------------------------------
def test_autocorrelation_across_steps():
    x = normal_table(team_seeds(21), 2**17, 8)
    for lag in (1, 7):
        assert_uncorrelated(x[:-lag], x[lag:], f"lag {lag}")


def test_correlation_between_lanes_and_within_sample():
    x = normal_table(team_seeds(22), 2**16, 16)
    assert_uncorrelated(x[:, :-1], x[:, 1:], "neighbouring lanes")
    u = uniform_table(team_seeds(22), 2**16, 16)
    for a in range(4):
        for b in range(a + 1, 4):
            assert_uncorrelated(u[..., a], u[..., b], f"uniform columns {a}, {b}")


def test_correlation_between_streams():
    seeds = team_seeds(23)
    assert_uncorrelated(
        normal_table(seeds, 2**16, 16, stream=0),
        normal_table(seeds, 2**16, 16, stream=1),
        "streams 0 and 1",
    )


def test_correlation_between_neighbouring_teams():
    tables = [normal_table(team_seeds(i, root=5), 2**14, 16) for i in range(5)]
    a = np.concatenate(tables[:-1])
    b = np.concatenate(tables[1:])
    assert_uncorrelated(a, b, "teams fold_in(key, i) and fold_in(key, i + 1)")


def test_chi_square_consecutive_step_pairs():
    u = uniform_table(team_seeds(24), 2**17, 8)  # (steps, lanes, 4)
    first, second = u[0::2], u[1::2]  # disjoint pairs (u_k, u_{k+1}), k even
    bins = 16
    i = np.floor(first * bins).astype(np.int64).ravel()
    j = np.floor(second * bins).astype(np.int64).ravel()
    counts = np.bincount(i * bins + j, minlength=bins * bins)
    assert counts.size == bins * bins
    assert stats.chisquare(counts).pvalue > 1e-3


# ---------------------------------------------------------------------------------------------
# Reproducibility
# ---------------------------------------------------------------------------------------------
def _team_trajectory(seeds, n_steps=64, n_lanes=12, stream=0):
    """The hot-loop form: lane keys once per team, one step key per sample inside a scan."""
    lanes = rs.lane_keys(seeds, stream, n_lanes)

    def body(k, _):
        return k + 1, rs.normals(rs.step_key(seeds, k), lanes)

    _, out = jax.lax.scan(body, jnp.int32(0), None, length=n_steps)
    return out  # (n_steps, n_lanes)


def test_reproducible_under_jit_vmap_and_batch_position():
    keys = jax.vmap(lambda i: jax.random.fold_in(jax.random.key(9), i))(jnp.arange(16))
    seeds = jax.vmap(rs.seeds_from_key)(keys)
    assert seeds.shape == (16, 2) and seeds.dtype == jnp.uint32
    np.testing.assert_array_equal(np.asarray(seeds[7]), np.asarray(team_seeds(7, root=9)))
    raw = jax.random.fold_in(jax.random.PRNGKey(9), 7)  # legacy raw uint32 key, same bits
    np.testing.assert_array_equal(np.asarray(rs.seeds_from_key(raw)), np.asarray(seeds[7]))

    batch = jax.jit(jax.vmap(_team_trajectory))(seeds)
    alone_eager = _team_trajectory(seeds[7])
    alone_jit = jax.jit(_team_trajectory)(seeds[7])
    np.testing.assert_array_equal(np.asarray(alone_eager), np.asarray(batch[7]))
    np.testing.assert_array_equal(np.asarray(alone_jit), np.asarray(batch[7]))

    perm = np.roll(np.arange(16), 5)  # team 7 now sits at position 12
    shuffled = jax.jit(jax.vmap(_team_trajectory))(seeds[perm])
    np.testing.assert_array_equal(np.asarray(shuffled), np.asarray(batch[perm]))
    chunks = [jax.jit(jax.vmap(_team_trajectory))(seeds[a : a + 4]) for a in range(0, 16, 4)]
    np.testing.assert_array_equal(
        np.concatenate([np.asarray(c) for c in chunks]), np.asarray(batch)
    )

    s0, s1 = (int(v) for v in seeds[7])
    ref = np_normals(s0, s1, np.arange(64)[:, None], 0, np.arange(12)[None, :], np.float32)
    np.testing.assert_array_equal(np.asarray(batch[7]), ref)


def test_lane_shapes_and_batch_last_layout():
    """(2, *lane_shape) lane keys and a trailing team axis give the same draws as the flat form."""
    seeds = jax.vmap(team_seeds)(jnp.arange(5))  # (B, 2)
    flat = jax.vmap(lambda s: rs.lane_keys(s, 0, 24))(seeds)  # (B, 2, 24)
    keys = jax.vmap(lambda s: rs.step_key(s, 17))(seeds)  # (B,)
    want_n = jax.vmap(rs.normals)(keys, flat)  # (B, 24)
    want_u = jax.vmap(rs.uniforms)(keys, flat)  # (B, 24, 4)

    shaped = flat.reshape(5, 2, 2, 3, 4)
    np.testing.assert_array_equal(jax.vmap(rs.normals)(keys, shaped), want_n.reshape(5, 2, 3, 4))
    np.testing.assert_array_equal(
        jax.vmap(rs.uniforms)(keys, shaped), want_u.reshape(5, 2, 3, 4, 4)
    )

    seeds_last = seeds.T  # (2, B)
    keys_last = rs.step_key(seeds_last, 17)  # (B,)
    np.testing.assert_array_equal(keys_last, keys)
    lanes_last = jnp.moveaxis(flat, 0, -1)  # (2, 24, B)
    np.testing.assert_array_equal(rs.normals(keys_last, lanes_last), want_n.T)
    with pytest.raises(TypeError):
        rs.normals(keys, jnp.moveaxis(flat, 1, -1))  # (B, 24, 2): wrong layout
