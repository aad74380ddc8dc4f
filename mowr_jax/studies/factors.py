"""Study factors: what varies between the cells or the runs of a study, and how it changes a team.

* A **grid factor** (:class:`GridFactor`) is a tuple of values crossed with the other grid
  factors. A value is either passed to the study's team builder as the keyword argument of the
  factor's name (the default), or applied to the built team by the factor's ``apply(team,
  value) -> team``. It may also set random factors of its cells (``random(value) -> {name:
  factor}``: e.g. the size of the parameter error).
* A **random factor** (:class:`AbstractRandomFactor`) is drawn for every run: ``sample(key,
  team) -> (team, columns)`` draws from the factor's own key and returns the changed team and the
  values to record in the result table. :class:`RandomFactor` is the general one: a distribution,
  a draw shape and an ``apply(team, value) -> team`` (e.g. with ``eqx.tree_at``); the built-in
  ones (noise, disturbance, parameter errors, graphs, dropout, leader, initial offsets, gains)
  are in :mod:`.builtin_factors`.

Keys. A run's key is ``fold_in(PRNGKey(seed), run_index)``; factor ``f`` draws from
``fold_in(run_key, key_id(f.name))``. The id is derived from the name, not from the factor's
position, so adding, removing or reordering factors never changes the other factors' draws. The
built-in factors keep the small ids they always had (0-10, :data:`BUILTIN_KEY_IDS`), so the
shipped studies' tables are bit-for-bit those of earlier versions; every other name gets a 32-bit
hash >= 1024 of its name (two names that collide are refused when the study is defined).
"""

from __future__ import annotations

import abc
import dataclasses
import hashlib
from collections.abc import Callable
from typing import Any, ClassVar

import equinox as eqx
import jax.numpy as jnp
import numpy as np

from ..randomize.distributions import AbstractDistribution, parse

BUILTIN_KEY_IDS = {"seeds": 0, "noise_scale": 1, "disturbance_amp_scale": 2,
                   "disturbance_omega": 3, "disturbance_phase": 4, "param_error": 5,
                   "x0_offset": 6, "graph": 7, "link_dropout": 8, "leader_offset": 9,
                   "leader_amp_scale": 10}
"""Key ids of the built-in factors (historical; other names are hashed, :func:`key_id`)."""
_HASHED_FLOOR = 1024


def key_id(name: str) -> int:
    """The factor's id in the key schedule: its historical id, or a 32-bit hash of its name."""
    if name in BUILTIN_KEY_IDS:
        return BUILTIN_KEY_IDS[name]
    h = int.from_bytes(hashlib.sha256(name.encode()).digest()[:4], "little")
    return _HASHED_FLOOR + h % (2**32 - _HASHED_FLOOR)


def check_name(owner: str, name) -> str:
    if not isinstance(name, str) or not name.isidentifier():
        raise ValueError(f"{owner}: a factor name must be a Python identifier (it names a table "
                         f"column and a key), got {name!r}")
    return name


def as_distribution(owner: str, dist) -> AbstractDistribution:
    """A distribution, or a number / JSON spec parsed into one (randomize.distributions.parse)."""
    if isinstance(dist, AbstractDistribution):
        return dist
    try:
        return parse(dist)
    except ValueError as err:
        raise ValueError(f"{owner}: {err}") from None


class AbstractRandomFactor(eqx.Module):
    """A quantity drawn per run. Subclasses set ``name`` and implement ``sample``."""

    name: eqx.AbstractVar[str]

    uses_controller: ClassVar[bool] = True
    """Whether ``sample`` or ``record_final`` reads or changes ``team.controller``. A factor
    that sets it False never sees the controller: when no factor of a cell uses it, the batch's
    draws compile as one program for every controller (a cold study of five controllers
    compiles its draws once per model instead of five times). The factor then sees a
    placeholder: reading an attribute of it raises an error naming this flag, replacing it a
    RuntimeError (a test of its type or identity cannot be caught, so say True if the factor
    looks at the controller at all); the default (True) is always safe."""

    @abc.abstractmethod
    def sample(self, key, team) -> tuple[Any, dict]:
        """(changed team, {column: scalar}) for one run; `team` is unbatched, `key` this factor's
        own key. Called under ``vmap`` over runs: shapes must be static."""

    def check(self, team) -> None:
        """Raise ValueError (naming the factor and the model) if the factor cannot apply to
        `team`, the cell's base team. Called for every cell before anything is compiled."""

    def record_final(self, team) -> dict:
        """{column: scalar} computed from the run's final team, after every factor has drawn
        (for a summary that depends on what a later factor changes, e.g. the mean link delay
        over the links of a graph drawn after the delays). Default: none."""
        return {}

    def prepare(self, team):
        """The cell's base team with what this factor draws switched on at its neutral value
        (e.g. a sensor model with zero bias), so that every run of a batch has the base team's
        structure; called once per cell, before ``check``. Default: the team unchanged."""
        return team

    def describe(self) -> dict:
        """JSON identity (hashed into the study digest, stored in the table metadata)."""
        return {"factor": type(self).__name__, **describe_fields(self)}


def describe_fields(obj) -> dict:
    """The fields of a factor as JSON-able data: distributions as their dicts, callables by
    qualified name (their source is hashed separately, see builder.identity)."""
    out = {}
    for f in dataclasses.fields(obj):
        v = getattr(obj, f.name)
        if isinstance(v, AbstractDistribution):
            out[f.name] = v.to_dict()
        elif callable(v):
            out[f.name] = qualified_name(v)
        elif isinstance(v, tuple):
            out[f.name] = [x.to_dict() if isinstance(x, AbstractDistribution) else x for x in v]
        else:
            out[f.name] = v
    return out


def qualified_name(obj) -> str:
    target = obj if hasattr(obj, "__qualname__") else type(obj)
    return f"{getattr(target, '__module__', '?')}.{getattr(target, '__qualname__', repr(obj))}"


def _default_record(name: str, value) -> dict:
    """A scalar draw is recorded as the column `name`; an array as its RMS, `name`_rms."""
    value = jnp.asarray(value)
    if value.ndim == 0:
        return {name: value}
    return {f"{name}_rms": jnp.sqrt(jnp.mean(value.astype(jnp.float32) ** 2))}


class RandomFactor(AbstractRandomFactor):
    """A user-defined random factor.

    name: column and key name. distribution: drawn with `shape` (a tuple, or a function of the
    unbatched team returning one, e.g. ``lambda team: (team.n_followers,)``) in the team's float
    dtype. apply: ``apply(team, value) -> team``. record: ``record(value) -> {column: scalar}``
    (default: the value if scalar, else its RMS as ``name_rms``).

    Example, a random initial heading of every follower (Mecanum pose x = [X, Y, theta])::

        RandomFactor("heading", Uniform(-math.pi, math.pi), shape=lambda t: (t.n_followers,),
                     apply=lambda t, v: eqx.tree_at(lambda t: t.x0, t, t.x0.at[:, 0, 2].set(v)))
    """

    name: str = eqx.field(static=True)
    distribution: AbstractDistribution = eqx.field(static=True)
    apply: Callable = eqx.field(static=True)
    shape: Any = eqx.field(static=True, default=())
    record: Callable | None = eqx.field(static=True, default=None)

    def __check_init__(self):
        check_name("RandomFactor", self.name)
        if not isinstance(self.distribution, AbstractDistribution):
            raise ValueError(f"RandomFactor {self.name!r}: distribution must be a "
                             f"mowr_jax.randomize distribution, got {self.distribution!r}")
        if not callable(self.apply):
            raise ValueError(f"RandomFactor {self.name!r}: apply must be a function "
                             f"(team, value) -> team")

    def sample(self, key, team):
        shape = self.shape(team) if callable(self.shape) else tuple(self.shape)
        value = self.distribution.sample(key, shape, team.x0.dtype)
        new = self.apply(team, value)
        record = self.record(value) if self.record is not None else \
            _default_record(self.name, value)
        return new, record


@dataclasses.dataclass(frozen=True)
class GridFactor:
    """A grid factor: `values` crossed with the other grid factors.

    apply: None (the value is the builder's keyword argument `name`), or ``apply(team, value) ->
    team`` on the built team. labels: the table labels of the values (default: numbers and
    strings as they are, objects by their ``name`` / class name). random: None, or ``random(value)
    -> {name: random factor}``, random factors this value sets for its cells.
    """

    name: str
    values: tuple
    apply: Callable | None = None
    labels: tuple | None = None
    random: Callable | None = None

    def __post_init__(self):
        check_name("GridFactor", self.name)
        values = tuple(self.values) if isinstance(self.values, (list, tuple)) else (self.values,)
        if not values:
            raise ValueError(f"grid factor {self.name!r} has no values")
        object.__setattr__(self, "values", values)
        if self.labels is not None:
            labels = tuple(self.labels)
            if len(labels) != len(values) or len(set(labels)) != len(labels):
                raise ValueError(f"grid factor {self.name!r}: labels must be {len(values)} "
                                 f"distinct labels, one per value, got {labels!r}")
            object.__setattr__(self, "labels", labels)
        for fn in ("apply", "random"):
            if getattr(self, fn) is not None and not callable(getattr(self, fn)):
                raise ValueError(f"grid factor {self.name!r}: {fn} must be a function")

    def _index(self, value) -> int | None:
        """The position of ``value`` among the values (the same object, or equal and of one
        type), or None."""
        return next((i for i, v in enumerate(self.values) if v is value or _same(v, value)),
                    None)

    def has(self, value) -> bool:
        """Whether ``value`` is one of the values."""
        return self._index(value) is not None

    def label(self, value):
        """The table label of one of the values."""
        i = self._index(value)
        if i is None:
            raise ValueError(f"grid factor {self.name!r}: {value!r} is not one of its values "
                             f"{self.values!r}")
        if self.labels is not None:
            return self.labels[i]
        auto = [value_label(v) for v in self.values]
        if auto.count(auto[i]) > 1:  # two objects of one class: number them
            return f"{auto[i]}#{i}"
        return auto[i]


def _same(a, b) -> bool:
    try:
        return bool(a == b) and type(a) is type(b)
    except Exception:
        return False


def value_label(v):
    """Numbers, strings and bools as they are; an object by its `label` / `name` attribute or
    its class name (a controller instance of a user's class, say)."""
    if v is None or isinstance(v, (bool, int, float, str)):
        return v
    if isinstance(v, np.generic):
        return v.item()
    for attr in ("label", "name"):
        got = getattr(v, attr, None)
        if isinstance(got, str):
            return got
    return type(v).__name__ if not isinstance(v, type) else v.__name__


def value_identity(v):
    """JSON identity of a grid or base value, for the study digest: plain data as it is,
    objects by qualified name and pretty-printed fields (eqx modules print their arrays)."""
    if v is None or isinstance(v, (bool, int, float, str)):
        return v
    if isinstance(v, np.generic):
        return v.item()
    if isinstance(v, (list, tuple)):
        return [value_identity(x) for x in v]
    if isinstance(v, dict):
        return {str(k): value_identity(x) for k, x in v.items()}
    if isinstance(v, AbstractDistribution):
        return v.to_dict()
    text = eqx.tree_pformat(v, short_arrays=False) if isinstance(v, eqx.Module) else repr(v)
    return {"object": qualified_name(v), "value": text}
