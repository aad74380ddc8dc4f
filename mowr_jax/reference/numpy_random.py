"""Counter-based random streams of `docs/semantics.md` ("Random streams"), in plain numpy.

A draw is a pure function of (seed words, sample index k, stream q, lane c): nothing here keeps
state. All integer arithmetic is numpy uint32 with wrap-around (numpy arrays wrap silently; the
``errstate`` guards only silence the warnings numpy raises for 0-d operands).

Shapes: ``seeds`` is ``(B, 2)`` uint32 ``(s0, s1)``; lanes are a 1-D range ``0..n_lanes-1``.
"""

from __future__ import annotations

import numpy as np

_U32 = np.uint32
_GOLDEN = _U32(0x9E3779B9)
_M1 = _U32(0x7FEB352D)
_M2 = _U32(0x846CA68B)
#: Sample index used for the stationary start of the coloured disturbance (``n_{-1}``).
STATIONARY_STEP = 0xFFFFFFFF
#: Stream ids.
STREAM_MEASUREMENT = 0
STREAM_COLORED = 1
STREAM_LINK = 2  # link dropout, lane i * (N + 1) + j (pin: j = N)
STREAM_SENSOR = 3  # measurement dropout, lane i


def mix(x: np.ndarray) -> np.ndarray:
    """lowbias32 integer hash (C. Wellons), elementwise on a uint32 array (any shape)."""
    x = np.asarray(x, dtype=_U32)
    with np.errstate(over="ignore"):
        x = x ^ (x >> _U32(16))
        x = x * _M1
        x = x ^ (x >> _U32(15))
        x = x * _M2
        x = x ^ (x >> _U32(16))
    return x


def lane_keys(seeds: np.ndarray, stream: int, n_lanes: int) -> np.ndarray:
    """Lane keys ``lane(q, c, j) = mix(s0 + 0x9E3779B9 * ((q << 24) | (c << 1) | j))``.

    Args:
        seeds: ``(B, 2)`` uint32 seed words.
        stream: the stream id ``q`` (0 measurement noise, 1 coloured disturbance).
        n_lanes: number of lanes ``c = 0..n_lanes-1`` (must be < 2**23).

    Returns:
        ``(B, n_lanes, 2)`` uint32, last axis ``j in {0, 1}``.
    """
    if not 0 <= n_lanes < 2**23:
        raise ValueError(f"n_lanes={n_lanes} does not fit the 23-bit lane field")
    s0 = np.asarray(seeds, dtype=_U32)[:, 0]
    c = np.arange(n_lanes, dtype=_U32)[:, None]
    j = np.arange(2, dtype=_U32)[None, :]
    counter = (_U32(stream) << _U32(24)) | (c << _U32(1)) | j  # (n_lanes, 2)
    with np.errstate(over="ignore"):
        return mix(s0[:, None, None] + _GOLDEN * counter[None])


def step_key(seeds: np.ndarray, k: int) -> np.ndarray:
    """Step key ``step(k) = mix(k + s1)``; ``k`` is taken modulo 2**32. Returns ``(B,)`` uint32."""
    s1 = np.asarray(seeds, dtype=_U32)[:, 1]
    with np.errstate(over="ignore"):
        return mix(_U32(k % 2**32) + s1)


def normals_from_keys(seeds: np.ndarray, lanes: np.ndarray, k: int) -> np.ndarray:
    """Approximate standard normals for sample ``k`` from precomputed lane keys.

    ``h = mix(step(k) ^ lane)``; two 16-bit uniforms per word; Irwin-Hall sum of the four
    uniforms of words j = 0, 1: ``n = sqrt(3) * (u_lo0 + u_hi0 + u_lo1 + u_hi1 - 2)``.

    Args:
        seeds: ``(B, 2)`` uint32.
        lanes: ``(B, n_lanes, 2)`` from :func:`lane_keys`.
        k: sample index (``STATIONARY_STEP`` for ``n_{-1}``).

    Returns:
        ``(B, n_lanes)`` float64, mean 0, variance 1, support ``+-2 sqrt(3)``.
    """
    h = mix(step_key(seeds, k)[:, None, None] ^ lanes)
    u_lo = ((h & _U32(0xFFFF)).astype(np.float64) + 0.5) / 65536.0
    u_hi = ((h >> _U32(16)).astype(np.float64) + 0.5) / 65536.0
    total = u_lo[..., 0] + u_hi[..., 0] + u_lo[..., 1] + u_hi[..., 1]
    return np.sqrt(3.0) * (total - 2.0)


def normals(seeds: np.ndarray, stream: int, k: int, n_lanes: int) -> np.ndarray:
    """Convenience: ``(B, n_lanes)`` normals of stream ``stream`` at sample ``k``."""
    return normals_from_keys(seeds, lane_keys(seeds, stream, n_lanes), k)


def link_uniforms(seeds: np.ndarray, lanes: np.ndarray, k: int) -> np.ndarray:
    """Uniforms ``u_lo(k, q, c, j = 0)`` in (0, 1) of the lanes' stream at sample ``k`` (link
    dropout, stream 2; measurement dropout, stream 3): the low 16 bits of word 0,
    ``u = ((mix(step(k) ^ lane0) & 0xFFFF) + 0.5) / 65536``. Returns ``(B, n_lanes)``."""
    h = mix(step_key(seeds, k)[:, None] ^ lanes[..., 0])
    return ((h & _U32(0xFFFF)).astype(np.float64) + 0.5) / 65536.0
