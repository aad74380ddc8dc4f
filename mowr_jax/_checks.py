"""Input validation shared by all user-facing constructors.

Checks run on concrete values only: inside ``jit``/``vmap`` the leaves are tracers and the
check is skipped (they were checked when the user built the object). Every message names the
field, the value and what would be valid.
"""

from __future__ import annotations

import numpy as np


def concrete(value) -> np.ndarray | None:
    """`value` as a numpy array, or None if it is a JAX tracer (not checkable at trace time)."""
    try:
        return np.asarray(value)
    except Exception:
        return None


def _fmt(v: np.ndarray) -> str:
    return repr(v.item()) if v.size == 1 else np.array2string(v, precision=4, threshold=12)


def check_positive(field: str, value) -> None:
    v = concrete(value)
    if v is not None and not (np.all(np.isfinite(v)) and np.all(v > 0)):
        raise ValueError(f"{field} must be finite and > 0, got {_fmt(v)}")


def check_nonnegative(field: str, value) -> None:
    v = concrete(value)
    if v is not None and not (np.all(np.isfinite(v)) and np.all(v >= 0)):
        raise ValueError(f"{field} must be finite and >= 0, got {_fmt(v)}")


def check_finite(field: str, value) -> None:
    v = concrete(value)
    if v is not None and not np.all(np.isfinite(v)):
        raise ValueError(f"{field} must be finite, got {_fmt(v)}")


def check_choice(field: str, value: str, valid) -> None:
    if value not in valid:
        raise ValueError(f"{field} must be one of {sorted(valid)}, got {value!r}")


def check_int_at_least(field: str, value, lowest: int) -> None:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < lowest:
        raise ValueError(f"{field} must be an integer >= {lowest}, got {value!r}")


def check_limit(field: str, value) -> None:
    """A limit: > 0, +inf allowed (no limit), NaN not."""
    v = concrete(value)
    if v is not None and not (np.all(~np.isnan(v)) and np.all(v > 0)):
        raise ValueError(f"{field} must be > 0 (or inf for no limit), got {_fmt(v)}")
