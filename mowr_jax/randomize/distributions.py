"""Scalar distributions for Monte Carlo studies: small frozen modules with static parameters.

Every distribution is an ``eqx.Module`` whose numeric parameters are static Python floats,
checked when it is built (a ValueError names the class, the field, the value and what is valid),
so an invalid study file fails before anything is compiled. ``sample(key, shape, dtype)`` is a
pure function of the key and the static shape: the same key gives the same numbers under ``jit``
and ``vmap`` over keys, whatever the batch. With each run's key ``fold_in(root_key, run)``, a
run's draws therefore depend on nothing but the run index.

Study definitions are JSON: :func:`parse` turns a number into :class:`Fixed` and a one-key dict
into the named distribution (positional list or keyword dict of parameters)::

    parse(0.3)                                   # Fixed(0.3)
    parse({"uniform": [0, 1]})                   # Uniform(0, 1)
    parse({"normal": {"mean": 0, "sigma": 1}})   # Normal(0, 1)
    parse({"choice": [1, 2, 3]})                 # Choice((1, 2, 3)), equal probabilities
    parse(d.to_dict()) == d                      # round trip (from_dict is the same for dicts)
"""

from __future__ import annotations

import abc
import difflib
import inspect
import math
from collections.abc import Mapping, Sequence
from typing import ClassVar

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jax.scipy.special import ndtri
from jaxtyping import Array, PRNGKeyArray

_PROB_SUM_TOL = 1e-9  # tolerance on sum(probs) == 1 (exact decimal inputs sum within ~1e-15)
_MIN_TRUNC_MASS = 1e-20  # TruncatedNormal intervals with less mass cannot be sampled in float32


def _show(v) -> str:
    s = repr(v)
    return s[:-2] if isinstance(v, float) and s.endswith(".0") else s


def _real(owner: str, field: str, value, *, allow_inf: bool = False) -> float:
    """`value` as a Python float; ValueError naming owner, field and value if it is not one."""
    try:
        arr = np.asarray(value)
    except Exception:  # a tracer: parameters are static and must be concrete
        raise ValueError(f"{owner}: {field} must be a concrete number (parameters are static), "
                         f"got {type(value).__name__}") from None
    if arr.ndim != 0 or arr.dtype.kind not in "iuf":
        raise ValueError(f"{owner}: {field} ({value!r}) must be a real number")
    v = float(arr)
    if math.isnan(v) or (math.isinf(v) and not allow_inf):
        raise ValueError(f"{owner}: {field} ({_show(v)}) must be finite")
    return v


def _probability(owner: str, field: str, value) -> float:
    v = _real(owner, field, value)
    if not 0.0 <= v <= 1.0:
        raise ValueError(f"{owner}: {field} ({_show(v)}) must be a probability in [0, 1]")
    return v


def _float_dtype(owner: str, dtype):
    if not jnp.issubdtype(dtype, jnp.floating):
        raise ValueError(f"{owner}.sample: dtype must be a floating dtype, got {jnp.dtype(dtype)}")
    return dtype


def _open_uniform(key, shape, dtype) -> Array:
    """U(0, 1) without its endpoints: jax's uniform grid k eps shifted by half a step."""
    return jax.random.uniform(key, shape, dtype) + jnp.finfo(dtype).eps / 2


class AbstractDistribution(eqx.Module):
    """A scalar distribution with static parameters. `name` is its key in study files."""

    name: ClassVar[str]
    list_field: ClassVar[str | None] = None  # a JSON list is this one field, not positional

    @abc.abstractmethod
    def sample(self, key: PRNGKeyArray, shape: tuple[int, ...] = (), dtype=jnp.float32) -> Array:
        """`shape` draws (static shape) as a pure function of `key`."""

    @abc.abstractmethod
    def support(self) -> tuple[float, float]:
        """(lowest, highest) value a draw can take; +-inf where unbounded."""

    def to_dict(self) -> dict:
        """{name: {parameter: value}}, parameters at their default (None, +-inf) left out so the
        dict is plain JSON; :func:`from_dict` inverts it."""
        params = {}
        for field, default in _parameters(type(self)).items():
            v = getattr(self, field)
            if default is _REQUIRED or v != default:
                params[field] = list(v) if isinstance(v, tuple) else v
        return {self.name: params}


class Fixed(AbstractDistribution):
    """Always `value`."""

    name: ClassVar[str] = "fixed"
    value: float = eqx.field(static=True)

    def __init__(self, value):
        self.value = _real("Fixed", "value", value)

    def sample(self, key, shape=(), dtype=jnp.float32):
        return jnp.full(shape, self.value, dtype)

    def support(self):
        return (self.value, self.value)


class Uniform(AbstractDistribution):
    """U(low, high); low == high gives `low`."""

    name: ClassVar[str] = "uniform"
    low: float = eqx.field(static=True)
    high: float = eqx.field(static=True)

    def __init__(self, low, high):
        self.low, self.high = _real("Uniform", "low", low), _real("Uniform", "high", high)
        if self.low > self.high:
            raise ValueError(f"Uniform: low ({_show(self.low)}) must be <= high ({_show(self.high)})")

    def sample(self, key, shape=(), dtype=jnp.float32):
        _float_dtype("Uniform", dtype)
        return jax.random.uniform(key, shape, dtype, self.low, self.high)

    def support(self):
        return (self.low, self.high)


class LogUniform(AbstractDistribution):
    """exp(U(log low, log high)), 0 < low <= high: uniform over orders of magnitude."""

    name: ClassVar[str] = "log_uniform"
    low: float = eqx.field(static=True)
    high: float = eqx.field(static=True)

    def __init__(self, low, high):
        self.low, self.high = _real("LogUniform", "low", low), _real("LogUniform", "high", high)
        if self.low <= 0:
            raise ValueError(f"LogUniform: low ({_show(self.low)}) must be > 0")
        if self.low > self.high:
            raise ValueError(f"LogUniform: low ({_show(self.low)}) must be <= high ({_show(self.high)})")

    def sample(self, key, shape=(), dtype=jnp.float32):
        _float_dtype("LogUniform", dtype)
        u = jax.random.uniform(key, shape, dtype, math.log(self.low), math.log(self.high))
        return jnp.clip(jnp.exp(u), jnp.asarray(self.low, dtype), jnp.asarray(self.high, dtype))

    def support(self):
        return (self.low, self.high)


class Normal(AbstractDistribution):
    """N(mean, sigma^2), sigma >= 0 (sigma = 0 gives `mean`)."""

    name: ClassVar[str] = "normal"
    mean: float = eqx.field(static=True)
    sigma: float = eqx.field(static=True)

    def __init__(self, mean, sigma):
        self.mean, self.sigma = _real("Normal", "mean", mean), _real("Normal", "sigma", sigma)
        if self.sigma < 0:
            raise ValueError(f"Normal: sigma ({_show(self.sigma)}) must be >= 0")

    def sample(self, key, shape=(), dtype=jnp.float32):
        _float_dtype("Normal", dtype)
        return self.mean + self.sigma * jax.random.normal(key, shape, dtype)

    def support(self):
        return (self.mean, self.mean) if self.sigma == 0 else (-math.inf, math.inf)


def _phi_cdf(z: float) -> float:
    return 0.5 * math.erfc(-z / math.sqrt(2.0))


class TruncatedNormal(AbstractDistribution):
    """N(mean, sigma^2) conditioned on [low, high]; sigma > 0, low < high, a bound may be +-inf.

    Sampled by inverting the normal CDF on the tail nearer the interval (the upper-tail interval
    is mirrored to the lower one), so intervals many sigma from the mean stay accurate in float32
    (jax.random.truncated_normal is not beyond ~4 sigma there). The interval must carry a
    probability of at least 1e-20 under N(mean, sigma^2)."""

    name: ClassVar[str] = "truncated_normal"
    mean: float = eqx.field(static=True)
    sigma: float = eqx.field(static=True)
    low: float = eqx.field(static=True)
    high: float = eqx.field(static=True)

    def __init__(self, mean, sigma, low=-math.inf, high=math.inf):
        own = "TruncatedNormal"
        self.mean, self.sigma = _real(own, "mean", mean), _real(own, "sigma", sigma)
        self.low = _real(own, "low", low, allow_inf=True)
        self.high = _real(own, "high", high, allow_inf=True)
        if self.sigma <= 0:
            raise ValueError(f"{own}: sigma ({_show(self.sigma)}) must be > 0")
        if self.low >= self.high:
            raise ValueError(f"{own}: low ({_show(self.low)}) must be < high ({_show(self.high)})")
        a, b = self._standard_bounds()
        mass = _phi_cdf(b) - _phi_cdf(a)
        if mass < _MIN_TRUNC_MASS:
            raise ValueError(f"{own}: [low, high] = [{_show(self.low)}, {_show(self.high)}] has "
                             f"probability {mass:.3g} under Normal({_show(self.mean)}, "
                             f"{_show(self.sigma)}); it must be >= {_MIN_TRUNC_MASS:g}")

    def _standard_bounds(self) -> tuple[float, float]:
        """Bounds in standard units, mirrored so that a <= 0 (the lower tail is the accurate one)."""
        a, b = (self.low - self.mean) / self.sigma, (self.high - self.mean) / self.sigma
        return (-b, -a) if a > 0 else (a, b)

    def sample(self, key, shape=(), dtype=jnp.float32):
        _float_dtype("TruncatedNormal", dtype)
        a, b = self._standard_bounds()
        pa, pb = _phi_cdf(a), _phi_cdf(b)
        u = pa + (pb - pa) * _open_uniform(key, shape, dtype)
        u = jnp.clip(u, jnp.finfo(dtype).tiny, 1 - jnp.finfo(dtype).epsneg)
        z = jnp.clip(ndtri(u), a, b)
        z = -z if (self.low - self.mean) / self.sigma > 0 else z
        x = self.mean + self.sigma * z
        return jnp.clip(x, jnp.asarray(self.low, dtype), jnp.asarray(self.high, dtype))

    def support(self):
        return (self.low, self.high)


class RelativeError(AbstractDistribution):
    """A multiplicative model error 1 + U(-size, size), 0 <= size < 1 (the factor stays > 0)."""

    name: ClassVar[str] = "relative_error"
    size: float = eqx.field(static=True)

    def __init__(self, size):
        self.size = _real("RelativeError", "size", size)
        if not 0 <= self.size < 1:
            raise ValueError(f"RelativeError: size ({_show(self.size)}) must be in [0, 1)")

    def sample(self, key, shape=(), dtype=jnp.float32):
        _float_dtype("RelativeError", dtype)
        return 1 + jax.random.uniform(key, shape, dtype, -self.size, self.size)

    def support(self):
        return (1 - self.size, 1 + self.size)


class Choice(AbstractDistribution):
    """One of `values` with probabilities `probs` (equal when None; they must sum to 1)."""

    name: ClassVar[str] = "choice"
    list_field: ClassVar[str | None] = "values"
    values: tuple[float, ...] = eqx.field(static=True)
    probs: tuple[float, ...] | None = eqx.field(static=True)

    def __init__(self, values, probs=None):
        self.values = _real_tuple("values", values)
        if probs is None:
            self.probs = None
            return
        p = tuple(_probability("Choice", f"probs[{i}]", v) for i, v in enumerate(_seq("probs", probs)))
        if len(p) != len(self.values):
            raise ValueError(f"Choice: probs has {len(p)} entries but values has {len(self.values)}")
        if abs(sum(p) - 1.0) > _PROB_SUM_TOL:
            raise ValueError(f"Choice: probs ({list(p)}) must sum to 1, they sum to {sum(p)!r}")
        self.probs = p

    def _probs(self) -> np.ndarray:
        n = len(self.values)
        return np.full(n, 1.0 / n) if self.probs is None else np.asarray(self.probs)

    def sample(self, key, shape=(), dtype=jnp.float32):
        values = np.asarray(self.values)
        if jnp.issubdtype(dtype, jnp.integer) and np.any(values != np.round(values)):
            raise ValueError(f"Choice.sample: values {list(self.values)} are not all integers, "
                             f"so they cannot be drawn as {jnp.dtype(dtype)}")
        p = self._probs()
        cdf = np.cumsum(p) / p.sum()
        cdf[np.flatnonzero(p > 0)[-1]:] = 1.0  # u < 1 never picks a trailing zero-probability value
        u = jax.random.uniform(key, shape, jnp.float64 if jnp.dtype(dtype) == np.float64 else jnp.float32)
        idx = jnp.searchsorted(jnp.asarray(cdf, u.dtype), u, side="right")
        return jnp.asarray(self.values, dtype)[idx]

    def support(self):
        live = [v for v, q in zip(self.values, self._probs()) if q > 0]
        return (min(live), max(live))


def _seq(field: str, value) -> tuple:
    if isinstance(value, (str, bytes)) or not isinstance(value, (Sequence, np.ndarray)):
        raise ValueError(f"Choice: {field} ({value!r}) must be a list of numbers")
    return tuple(value)


def _real_tuple(field: str, value) -> tuple[float, ...]:
    out = tuple(_real("Choice", f"{field}[{i}]", v) for i, v in enumerate(_seq(field, value)))
    if not out:
        raise ValueError(f"Choice: {field} must not be empty")
    return out


class Bernoulli(AbstractDistribution):
    """1 with probability p, else 0 (as `dtype`; bool works too)."""

    name: ClassVar[str] = "bernoulli"
    p: float = eqx.field(static=True)

    def __init__(self, p):
        self.p = _probability("Bernoulli", "p", p)

    def sample(self, key, shape=(), dtype=jnp.float32):
        # float32 uniforms whatever dtype and jax_enable_x64 (resolution of p: 2**-23)
        return (jax.random.uniform(key, shape, jnp.float32) < self.p).astype(dtype)

    def support(self):
        return (float(self.p == 1), float(self.p > 0))


REGISTRY: dict[str, type[AbstractDistribution]] = {
    c.name: c for c in (Fixed, Uniform, LogUniform, Normal, TruncatedNormal, RelativeError, Choice, Bernoulli)
}
"""Study-file name -> distribution class."""


def parse(spec) -> AbstractDistribution:
    """A distribution from a study-file entry: a number (-> Fixed), a distribution (returned as
    is) or a one-key dict {name: parameters}, the parameters a list (positional; for `choice`
    the list of values), a dict of keywords, or one number for one-parameter distributions."""
    if isinstance(spec, AbstractDistribution):
        return spec
    if isinstance(spec, (int, float, np.integer, np.floating)) and not isinstance(spec, bool):
        return Fixed(spec)
    if not isinstance(spec, Mapping) or len(spec) != 1:
        raise ValueError(f"a distribution is a number or a one-key dict such as {{'uniform': [0, 1]}} "
                         f"(names: {', '.join(REGISTRY)}), got {spec!r}")
    ((name, args),) = spec.items()
    if name not in REGISTRY:
        close = difflib.get_close_matches(str(name), REGISTRY, n=1)
        hint = f" (did you mean {close[0]!r}?)" if close else ""
        raise ValueError(f"unknown distribution {name!r}{hint}; valid names: {', '.join(REGISTRY)}")
    return REGISTRY[name](**_keywords(REGISTRY[name], args))


_REQUIRED = inspect.Parameter.empty


def _parameters(cls: type[AbstractDistribution]) -> dict:
    """Constructor parameters in order -> default (_REQUIRED when there is none)."""
    params = list(inspect.signature(cls.__init__).parameters.values())[1:]
    return {p.name: p.default for p in params}


def _keywords(cls: type[AbstractDistribution], args) -> dict:
    params = _parameters(cls)
    fields = list(params)
    required = [f for f, d in params.items() if d is _REQUIRED]
    if isinstance(args, Mapping):
        unknown = [k for k in args if k not in fields]
        if unknown:
            raise ValueError(f"{cls.name}: unknown parameter(s) {unknown}; parameters are {fields}")
        kwargs = dict(args)
    elif isinstance(args, (list, tuple)) and cls.list_field is not None:
        kwargs = {cls.list_field: list(args)}
    elif isinstance(args, (list, tuple)):
        if len(args) > len(fields):
            raise ValueError(f"{cls.name}: {len(args)} parameters given, it takes {fields}")
        kwargs = dict(zip(fields, args))
    elif len(fields) == 1:
        kwargs = {fields[0]: args}
    else:
        raise ValueError(f"{cls.name}: parameters must be a list or a dict of {fields}, got {args!r}")
    missing = [f for f in required if f not in kwargs]
    if missing:
        raise ValueError(f"{cls.name}: missing parameter(s) {missing}; parameters are {fields}")
    return kwargs


def from_dict(d: Mapping) -> AbstractDistribution:
    """Inverse of ``to_dict``: ``from_dict(dist.to_dict()) == dist``."""
    if not isinstance(d, Mapping):
        raise ValueError(f"from_dict expects a dict such as {{'uniform': {{'low': 0, 'high': 1}}}}, "
                         f"got {d!r}")
    return parse(d)
