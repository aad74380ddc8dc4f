"""Indexing by indices known when the step is traced, for scalarize: which element goes where.

A gather (``x[jnp.array([2, 0])]``, ``jnp.take``), a scatter (``x.at[0].set(v)``, ``.add``,
``.mul``, ``.min``, ``.max``) and a dynamic slice or update with constant start indices only move
elements. In the "one array per scalar" layout of engine/scalarize.py they rearrange references
(and, for a scatter that combines, add elementwise operations) at no other run-time cost.

The positions come from the primitive itself rather than from a re-implementation of XLA's
dimension numbers: the gather runs at trace time, with the equation's own parameters, on an array
that holds each operand element's flat position (``arange(size)``), so every index form, batching
dimension and out-of-bounds mode is JAX's. A scatter's targets are the positions that the gather
with the scatter's dimension numbers reads (the pair JAX's own transpose rules use).

Out of bounds, as JAX documents ``GatherScatterMode``:
- a gather clamps its windows (``CLIP``, ``PROMISE_IN_BOUNDS``) or fills a whole window that is
  partly outside with the fill value (``FILL_OR_DROP``: :data:`FILL` here);
- a scatter clamps (``CLIP``) or drops a whole window that is partly outside (``FILL_OR_DROP``,
  and ``PROMISE_IN_BOUNDS``, whose XLA implementation discards it);
- a dynamic slice or update clamps its start so the window fits, as XLA does.

An index computed from the state (a data-dependent gather) has no trace-time position: the caller
refuses it (scalarize.UnsupportedPrimitive), and ``path='auto'`` runs such a step on the vmapped
path.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax

FILL = -1
"""The position of an output element that a gather fills, or of an update a scatter drops."""


def _positions(shape) -> jax.Array:
    return jnp.arange(int(np.prod(shape, dtype=int)), dtype=jnp.int32).reshape(shape)


def gather_positions(params: dict, operand_shape: tuple, indices: np.ndarray) -> np.ndarray:
    """For each element of ``lax.gather(operand, indices, **params)``, the flat (row-major)
    position of the operand element it reads, or :data:`FILL` where the gather fills it."""
    fills = params["mode"] == lax.GatherScatterMode.FILL_OR_DROP
    with jax.ensure_compile_time_eval():
        out = jax.extend.core.primitives.gather_p.bind(
            _positions(operand_shape), jnp.asarray(indices),
            **dict(params, fill_value=FILL if fills else None))
    return np.asarray(out)


def gather_fill(params: dict, operand_shape: tuple, dtype, indices: np.ndarray) -> np.ndarray:
    """The values the gather gives where :func:`gather_positions` says :data:`FILL`: the
    equation's own gather on zeros of the operand's dtype (its fill value, or JAX's default: NaN
    for floats, the most negative integer, ...)."""
    with jax.ensure_compile_time_eval():
        out = jax.extend.core.primitives.gather_p.bind(
            jnp.zeros(operand_shape, dtype), jnp.asarray(indices), **params)
    return np.asarray(out)


def scatter_targets(params: dict, operand_shape: tuple, indices: np.ndarray,
                    updates_shape: tuple) -> np.ndarray:
    """For each element of a scatter's updates, the flat position of the operand element it
    goes to, or :data:`FILL` where the update is dropped (its window is partly out of bounds)."""
    dn = params["dimension_numbers"]
    window = iter(updates_shape[d] for d in dn.update_window_dims)
    skipped = set(dn.inserted_window_dims) | set(dn.operand_batching_dims)
    slice_sizes = tuple(1 if d in skipped else next(window) for d in range(len(operand_shape)))
    gather = lax.GatherDimensionNumbers(
        offset_dims=tuple(dn.update_window_dims),
        collapsed_slice_dims=tuple(dn.inserted_window_dims),
        start_index_map=tuple(dn.scatter_dims_to_operand_dims),
        operand_batching_dims=tuple(dn.operand_batching_dims),
        start_indices_batching_dims=tuple(dn.scatter_indices_batching_dims))
    clip = params["mode"] == lax.GatherScatterMode.CLIP
    mode = lax.GatherScatterMode.CLIP if clip else lax.GatherScatterMode.FILL_OR_DROP
    targets = gather_positions(dict(dimension_numbers=gather, slice_sizes=slice_sizes, mode=mode,
                                    fill_value=None, indices_are_sorted=False,
                                    unique_indices=False), operand_shape, indices)
    if targets.shape != tuple(updates_shape):  # dimension numbers this module misread
        raise ValueError(f"scatter: targets {targets.shape} for updates {tuple(updates_shape)}")
    return targets


def dynamic_window(operand_shape: tuple, starts: list[int], sizes: tuple) -> tuple:
    """The slices of a dynamic slice or update of ``sizes`` at ``starts``, each start clamped
    into [0, dim - size] as XLA clamps it."""
    return tuple(slice(s, s + n) for s, n in
                 ((min(max(int(s), 0), d - n), n) for s, d, n in zip(starts, operand_shape, sizes)))
