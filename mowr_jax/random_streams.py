"""Counter-based random streams: a cheap, reproducible replacement for ``jax.random.normal``.

What it is
----------
This module implements the section "Random streams (counter-based, reproducible)" of
``docs/semantics.md``. Each team carries two seed words ``s = (s0, s1)`` (uint32). A draw is a
pure function of (seed, sample index ``k``, stream ``q``, lane ``c``), computed with uint32
wrap-around arithmetic::

    mix(x)        = lowbias32(x)  (C. Wellons: x ^= x>>16; x *= 0x7feb352d; x ^= x>>15;
                                              x *= 0x846ca68b; x ^= x>>16)
    lane(q, c, j) = mix(s0 + 0x9E3779B9 * ((q << 24) | (c << 1) | j)),   j in {0, 1}
    step(k)       = mix(k + s1)
    h(k, q, c, j) = mix(step(k) ^ lane(q, c, j))
    u_lo = ((h & 0xFFFF) + 0.5) / 65536,   u_hi = ((h >> 16) + 0.5) / 65536
    n    = sqrt(3) * (u_lo(j=0) + u_hi(j=0) + u_lo(j=1) + u_hi(j=1) - 2)

Lane keys depend only on (s0, q, c, j) and are precomputed once per team (:func:`lane_keys`);
the step key is one ``mix`` per team and sample (:func:`step_key`); each normal then costs two
``mix`` calls plus a handful of integer adds, one int->float conversion and one multiply, all
elementwise, so XLA vectorises it fully. Because a draw depends on nothing but its coordinates,
results do not depend on batch size, chunking, device count or run order.

Why
---
Measured in ``shared/notes/performance.md`` (one CPU core, 4096 teams x 12 channels x 2000
steps in a ``lax.scan``): ``jax.random.normal`` with a threefry key and ``fold_in`` per step
gives ~0.15 G samples/s, which alone caps the closed loop at ~1e7 team-steps/s per core, far
below the rest of its cost; a 32-bit integer hash summed into an approximate normal gives
~1.85 G samples/s (~1.5e8 team-steps/s). This implementation, same workload on a shared 2-core
CI-type machine: 1.3-1.9 G samples/s against 0.036-0.038 G for ``jax.random.normal``.
Keep the ``(2, n_lanes)`` lane-key layout (see :func:`lane_keys`): it is what makes the loop
vectorise.

Bit-exactness
-------------
The integer words ``h`` are bit-exact to the spec. The floats are too, in float32 and float64:
each ``u`` has 17 significant bits, the sum of four of them and the subtraction of 2 are exact
in float32, so the only rounding anywhere is the final product with ``sqrt(3)`` rounded to the
output dtype. This module computes the same value as ``(S - 131070) * (fl(sqrt 3) * 2**-16)``
with ``S`` the integer sum of the four 16-bit halves (scaling by a power of two is exact), so
it equals the literal formula evaluated in that dtype.

Statistical properties and limits
---------------------------------
- Uniforms: 16-bit resolution, values on the grid ``(m + 0.5) / 65536``, ``m = 0..65535``;
  never exactly 0 or 1. Mean exactly 1/2, variance ``(1 - 2**-32) / 12``.
- Normals: Irwin-Hall with 4 terms, standardised. Mean exactly 0, variance ``1 - 2**-32``
  (1 for all practical purposes). Kurtosis 2.7 instead of 3 (excess -0.3): the tails are
  lighter than Gaussian, and the support is bounded, ``|n| <= 2 sqrt 3 ~ 3.46`` sigma
  (P(|N(0,1)| > 3.46) ~ 5e-4 has no counterpart here). Values lie on a grid of spacing
  ``sqrt(3) / 65536 ~ 2.6e-5``. Fine for sensor noise and disturbances; not for tail
  statistics, rare-event estimates or anything that needs exact Gaussianity.
- Independence: verified empirically (``tests/test_random_streams.py``) across consecutive
  steps, neighbouring lanes, the two streams and neighbouring teams (correlations below
  5 / sqrt(n) at n ~ 1e6, a 16x16 chi-square on consecutive-step pairs). lowbias32 is a good
  but not cryptographic 32-bit mixer; the whole state of one draw is 32 bits.
- Ranges: ``k`` wraps modulo 2**32 (``k = 0xFFFFFFFF`` is reserved by the spec for the
  stationary start of the colored disturbance); streams ``0 <= q < 256``; lanes
  ``0 <= c < 2**23`` (larger values would overlap the stream bits).
- Two teams with equal ``s0`` share lane keys and two with equal ``s1`` share step keys; their
  draws still differ, but seeds should come from independent keys (``fold_in(root, run)``).

All functions here work on one team (unbatched) and are meant to be ``vmap``-ed over teams and
called inside ``lax.scan``; none draws Python-side randomness or has import-time side effects.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax

__all__ = ["seeds_from_key", "mix32", "lane_keys", "step_key", "normals", "uniforms"]

_M1 = np.uint32(0x7FEB352D)
_M2 = np.uint32(0x846CA68B)
_GOLDEN = np.uint32(0x9E3779B9)
_LO_MASK = np.uint32(0xFFFF)
_MAX_STREAMS = 256
_MAX_LANES = 1 << 23
# sum of four (m + 0.5) / 65536 minus 2 == (S - 131070) / 65536, S the integer sum of the m's.
_SUM_OFFSET = 2 * 65536 - 2
_FLOAT_DTYPES = (np.dtype(np.float32), np.dtype(np.float64))


def seeds_from_key(key: jax.Array) -> jax.Array:
    """Two uint32 seed words ``(s0, s1)`` from a JAX PRNG key.

    Args:
        key: a typed key (``jax.random.key``) or a raw uint32 key (``jax.random.PRNGKey``),
            one team's key, e.g. ``fold_in(root_key, run_index)``. Works under ``vmap``.

    Returns:
        ``(2,)`` uint32, ``jax.random.bits(key, (2,), uint32)``.
    """
    return jax.random.bits(key, (2,), jnp.uint32)


def mix32(x: jax.Array) -> jax.Array:
    """The lowbias32 integer mixer (C. Wellons), elementwise, uint32 -> uint32 (any shape)."""
    x = jnp.asarray(x)
    if x.dtype != jnp.uint32:
        raise TypeError(f"mix32 expects uint32, got {x.dtype}")
    x = x ^ (x >> 16)
    x = x * _M1
    x = x ^ (x >> 15)
    x = x * _M2
    return x ^ (x >> 16)


def _check_seeds(seeds: jax.Array) -> jax.Array:
    seeds = jnp.asarray(seeds)
    if seeds.shape != (2,) or seeds.dtype != jnp.uint32:
        raise TypeError(f"seeds must be a (2,) uint32 array, got {seeds.shape} {seeds.dtype}")
    return seeds


def lane_keys(seeds: jax.Array, stream: int, n_lanes: int) -> jax.Array:
    """Per-team lane keys ``lane(q, c, j)`` for lanes ``c = 0..n_lanes-1``; compute once per team.

    Args:
        seeds: ``(2,)`` uint32 team seed words (only ``s0`` is used).
        stream: Python int ``q``, ``0 <= q < 256`` (0: measurement noise, 1: colored disturbance).
        n_lanes: Python int, ``0 <= n_lanes <= 2**23``.

    Returns:
        ``(2, n_lanes)`` uint32; ``[j, c]`` holds ``lane(q, c, j)``. The ``j``-major layout is
        deliberate: with ``(n_lanes, 2)`` the words of one normal are interleaved and XLA CPU
        vectorised it 3-4x worse in a ``vmap``-ed scan (4096 teams x 12 lanes, measured).
    """
    seeds = _check_seeds(seeds)
    if not isinstance(stream, (int, np.integer)) or not 0 <= stream < _MAX_STREAMS:
        raise ValueError(f"stream must be an int in [0, {_MAX_STREAMS}), got {stream!r}")
    if not isinstance(n_lanes, (int, np.integer)) or not 0 <= n_lanes <= _MAX_LANES:
        raise ValueError(f"n_lanes must be an int in [0, {_MAX_LANES}], got {n_lanes!r}")
    j = np.arange(2, dtype=np.uint32)[:, None]
    c = np.arange(n_lanes, dtype=np.uint32)[None, :]
    index = (np.uint32(stream) << np.uint32(24)) | (c << np.uint32(1)) | j
    offsets = jnp.asarray(index * _GOLDEN)  # uint32 wrap-around, a compile-time constant
    return mix32(seeds[0] + offsets)


def _as_uint32_index(k) -> jax.Array:
    if isinstance(k, (bool, np.bool_)):
        raise TypeError("k must be an integer sample index, got a bool")
    if isinstance(k, (int, np.integer)):
        if not 0 <= int(k) <= 0xFFFFFFFF:
            raise ValueError(f"k must be in [0, 2**32), got {k}")
        return jnp.asarray(np.uint32(k))
    k = jnp.asarray(k)
    if not jnp.issubdtype(k.dtype, jnp.integer):
        raise TypeError(f"k must have an integer dtype, got {k.dtype}")
    # Integer -> uint32 conversion is modular (two's complement), e.g. int32(-1) -> 0xFFFFFFFF.
    return lax.convert_element_type(k, jnp.uint32)


def step_key(seeds: jax.Array, k) -> jax.Array:
    """Step key ``step(k) = mix(k + s1)`` for sample index ``k``.

    Args:
        seeds: ``(2,)`` uint32 team seed words (only ``s1`` is used); a batch-last ``(2, B)``
            also works, with ``k`` broadcasting against ``(B,)``.
        k: sample index, a Python int in ``[0, 2**32)`` or an integer array (traced int32 /
            uint32 scalar in a scan; any integer dtype, taken modulo 2**32). Usually ``()``;
            any shape works elementwise.

    Returns:
        uint32 of ``k``'s shape (``()`` for a scalar ``k``).
    """
    seeds = jnp.asarray(seeds)
    if seeds.shape[:1] != (2,) or seeds.dtype != jnp.uint32:  # (2,) or batch-last (2, B)
        raise TypeError(f"seeds must be a (2, ...) uint32 array, got {seeds.shape} {seeds.dtype}")
    return mix32(_as_uint32_index(k) + seeds[1])


def _words(step_key: jax.Array, lane_keys: jax.Array) -> tuple[jax.Array, jax.Array]:
    """The two words ``h(k, q, c, j=0)``, ``h(k, q, c, j=1)``, each of shape lane_keys.shape[1:]."""
    step_key = jnp.asarray(step_key)
    lane_keys = jnp.asarray(lane_keys)
    # Shapes: step_key () and lane_keys (2, ...); a trailing team axis on both (batch-last
    # layout of the engine's loop) broadcasts elementwise.
    if step_key.dtype != jnp.uint32 or lane_keys.dtype != jnp.uint32 or lane_keys.shape[0] != 2:
        raise TypeError(
            f"step_key must be uint32 and lane_keys (2, ...) uint32, got "
            f"{step_key.shape} {step_key.dtype}, {lane_keys.shape} {lane_keys.dtype}"
        )
    # Explicit broadcast (trailing axes), so it also holds under jax_numpy_rank_promotion="raise".
    step_key = jnp.broadcast_to(step_key, lane_keys.shape[1:])
    # One mix per j-plane (slicing before the mix): it fuses into a single vectorised loop.
    return mix32(step_key ^ lane_keys[0]), mix32(step_key ^ lane_keys[1])


def _check_dtype(dtype) -> np.dtype:
    dtype = np.dtype(dtype)
    if dtype not in _FLOAT_DTYPES:
        raise ValueError(f"dtype must be float32 or float64, got {dtype}")
    return dtype


def normals(step_key: jax.Array, lane_keys: jax.Array, dtype=jnp.float32) -> jax.Array:
    """Approximate standard normals (Irwin-Hall 4, standardised), one per lane.

    Args:
        step_key: ``()`` uint32 from :func:`step_key`.
        lane_keys: ``(2, n_lanes)`` uint32 from :func:`lane_keys`, or any ``(2, *lane_shape)``
            reshape of it (e.g. ``(2, N, rho, C)``); a ``step_key`` of shape ``(B,)`` with a
            trailing ``B`` axis on ``lane_keys`` (batch-last layout) broadcasts elementwise.
        dtype: float32 or float64.

    Returns:
        ``(n_lanes,)`` (``lane_shape``) of ``dtype``, in ``[-2 sqrt 3, 2 sqrt 3]``, bit-exact
        to the spec.
    """
    dtype = _check_dtype(dtype)
    h0, h1 = _words(step_key, lane_keys)
    # S, the integer sum of the four 16-bit halves: < 2**18, no overflow.
    total = ((h0 & _LO_MASK) + (h0 >> 16)) + ((h1 & _LO_MASK) + (h1 >> 16))
    centered = lax.convert_element_type(total, jnp.int32) - np.int32(_SUM_OFFSET)
    scale = np.asarray(math.sqrt(3.0), dtype) * dtype.type(2.0**-16)  # exact: power-of-two scaling
    return lax.convert_element_type(centered, dtype) * scale


def uniforms(step_key: jax.Array, lane_keys: jax.Array, dtype=jnp.float32) -> jax.Array:
    """The four 16-bit uniforms behind each lane's normal.

    Args:
        step_key: ``()`` uint32 from :func:`step_key`.
        lane_keys: ``(2, n_lanes)`` uint32 from :func:`lane_keys`.
        dtype: float32 or float64.

    Returns:
        ``(n_lanes, 4)`` (``(*lane_shape, 4)``) of ``dtype`` in ``(0, 1)``, columns
        ``u_lo(j=0), u_hi(j=0), u_lo(j=1), u_hi(j=1)``; exact values ``(m + 0.5) / 65536``.
    """
    dtype = _check_dtype(dtype)
    h0, h1 = _words(step_key, lane_keys)
    halves = jnp.stack([h0 & _LO_MASK, h0 >> 16, h1 & _LO_MASK, h1 >> 16], axis=-1)
    grid = lax.convert_element_type(halves, dtype)
    return (grid + dtype.type(0.5)) * dtype.type(2.0**-16)


def first_uniforms(step_key: jax.Array, lane_keys: jax.Array, dtype=jnp.float32) -> jax.Array:
    """One uniform per lane: the first column of :func:`uniforms` (low 16 bits of word 0),
    ``(m + 0.5) / 65536``, at the cost of one hash. Shape ``lane_keys.shape[1:]``. Used for the
    per-sample link dropout draws."""
    dtype = _check_dtype(dtype)
    h0 = mix32(step_key ^ lane_keys[0])
    grid = lax.convert_element_type(h0 & _LO_MASK, dtype)
    return (grid + dtype.type(0.5)) * dtype.type(2.0**-16)


SEED_RANGE = (0, 2**64 - 1)
"""Valid study / run seeds: every integer in [0, 2^64 - 1], each its own stream."""


def check_seed(seed, field: str = "seed") -> int:
    """`seed` as a Python int, or a ValueError naming the field, the value and the range."""
    lo, hi = SEED_RANGE
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or \
            not lo <= int(seed) <= hi:
        raise ValueError(f"{field} must be an integer in [0, 2^64 - 1], got {seed!r}")
    return int(seed)


def root_key(seed) -> jax.Array:
    """The raw threefry key of a seed in [0, 2^64 - 1]: words (seed >> 32, seed & 0xFFFFFFFF).

    For seeds below 2^32 this is exactly ``jax.random.PRNGKey(seed)`` (so earlier results keep
    their streams); above, ``PRNGKey`` without x64 would keep only the low 32 bits, so seeds
    2^32 apart would alias. Here every seed of the range has its own key."""
    seed = check_seed(seed)
    return jnp.asarray(np.array([seed >> 32, seed & 0xFFFFFFFF], dtype=np.uint32))
