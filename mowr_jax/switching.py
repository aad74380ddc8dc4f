"""The switching function phi(s) of every sliding-mode law and observer, in one place.

Every controller and observer calls ``phi(s)`` where the paper writes ``sgn(s)``, so that the
exact discontinuous law and its smooth replacements (used for gradient-based tuning, or as a
boundary layer against chattering) are swapped by configuration, not by editing the laws.

=========================  ===========================  ==================================
class                      phi(s)                        use
=========================  ===========================  ==================================
``Sign()``                 sign(s), sign(0) = 0          the exact law (default)
``Saturation(width)``      clip(s / width, -1, 1)        boundary layer of half-width `width`
``Tanh(width)``            tanh(s / width)               smooth, for ``jax.grad`` (tuning)
=========================  ===========================  ==================================

`width` is in the units of the switched signal and is an array leaf, so it can be annealed
towards 0 during tuning without recompiling.
"""

from __future__ import annotations

import abc
import dataclasses
from typing import ClassVar

import equinox as eqx
import jax.numpy as jnp
from jaxtyping import Array, ArrayLike

from ._checks import check_positive


class AbstractSwitching(eqx.Module):
    """phi: R -> [-1, 1], odd, applied elementwise. ``name`` is the key in :data:`SWITCHINGS`."""

    name: ClassVar[str]

    @abc.abstractmethod
    def __call__(self, s: Array) -> Array:
        raise NotImplementedError


class Sign(AbstractSwitching):
    """The exact sign function (sign(0) = 0)."""

    name = "sign"

    def __call__(self, s: Array) -> Array:
        return jnp.sign(s)


class Saturation(AbstractSwitching):
    """Linear inside the boundary layer |s| < width, sign(s) outside."""

    name = "sat"
    width: Array

    def __init__(self, width: ArrayLike):
        self.width = jnp.asarray(width)

    def __check_init__(self):
        check_positive("Saturation.width", self.width)

    def __call__(self, s: Array) -> Array:
        return jnp.clip(s / self.width, -1.0, 1.0)


class Tanh(AbstractSwitching):
    """Smooth approximation tanh(s / width) of sign(s)."""

    name = "tanh"
    width: Array

    def __init__(self, width: ArrayLike):
        self.width = jnp.asarray(width)

    def __check_init__(self):
        check_positive("Tanh.width", self.width)

    def __call__(self, s: Array) -> Array:
        return jnp.tanh(s / self.width)


SWITCHINGS: dict[str, type[AbstractSwitching]] = {c.name: c for c in (Sign, Saturation, Tanh)}
"""Switching names (CLI, study files) -> classes; each class's ``name`` is its key."""

_ALIASES = {"saturation": "sat"}


def make_switching(name: str, width: float | None = None) -> AbstractSwitching:
    """Build a switching function from its registry name (:data:`SWITCHINGS`; 'saturation' is
    accepted for 'sat'); the boundary-layer kinds need a width > 0 (units of the switched
    signal)."""
    cls = SWITCHINGS.get(_ALIASES.get(name, name))
    if cls is None:
        valid = ", ".join(repr(n) for n in SWITCHINGS)
        raise ValueError(f"unknown switching '{name}'; valid: {valid}")
    if "width" not in {f.name for f in dataclasses.fields(cls)}:
        return cls()
    if width is None or not width > 0:
        raise ValueError(f"switching '{name}' needs a width > 0, got {width!r}")
    return cls(width)
