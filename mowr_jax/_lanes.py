"""Reductions over small leading axes, written as unrolled elementwise operations.

The engine's time loop keeps the team axis last (the vectorised axis). XLA's CPU backend emits
slow code for ``reduce`` over leading (major) axes of such arrays, and for 3x3 dots; the same
arithmetic unrolled into slices and elementwise adds fuses into the surrounding loop and runs
vectorised over teams. Use these instead of ``jnp.sum/max/mean(axis=...)`` over per-team axes
inside the loop body. Axes are counted from the front; the sizes are static and small.
"""

from __future__ import annotations

import functools
import operator

import jax.numpy as jnp
import numpy as np


def _fold(a, axes, op):
    for axis in sorted(axes, reverse=True):
        lead = (slice(None),) * axis
        a = functools.reduce(op, [a[lead + (i,)] for i in range(a.shape[axis])])
    return a


def lead_sum(a, axes):
    return _fold(a, axes, operator.add)


def lead_mean(a, axes):
    count = functools.reduce(operator.mul, [a.shape[axis] for axis in axes], 1)
    return lead_sum(a, axes) / count


def lead_max(a, axes):
    return _fold(a, axes, jnp.maximum)


def lead_all(a, axes):
    return _fold(a, axes, operator.and_)


def lead_any(a, axes):
    return _fold(a, axes, operator.or_)


def const_matvec(mat, v):
    """mat @ v for a constant numpy matrix (m, n) and v of shape (n, *batch) -> (m, *batch).

    Built by broadcasting the constant, not by stacking computed rows: XLA CPU emits a
    concatenate of computed rows as a slow scalar loop that recomputes shared terms per row."""
    mat = np.asarray(mat)
    c = jnp.asarray(mat.reshape(mat.shape + (1,) * (v.ndim - 1)), dtype=v.dtype)
    return lead_sum(c * v[None], (1,))


def const_rows(values, like):
    """A constant vector (m,) broadcastable against arrays shaped like `like` (m, *batch)."""
    values = np.asarray(values)
    return jnp.asarray(values.reshape(values.shape + (1,) * (like.ndim - 1)), dtype=like.dtype)
