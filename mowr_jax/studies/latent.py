"""A cell's random draws as a point of a standard-normal space, for importance sampling.

Every scalar that a cell's random factors draw from a distribution of
:mod:`mowr_jax.randomize.distributions` is written as ``x = F^-1(Phi(z))``, ``z ~ N(0, 1)``
(``Normal``: ``mean + sigma z`` directly; ``Uniform``, ``RelativeError``, ``LogUniform``,
``TruncatedNormal``, ``Choice``, ``Bernoulli``: through their quantile functions, computed on
the nearer tail so that float32 keeps the far tails; a user distribution with a ``quantile(u,
dtype)`` method too). So ``z ~ N(0, I)`` gives the cell's nominal draws exactly, and a
proposal density on ``z`` has an exact likelihood ratio. ``x`` increases with ``z``.

What stays nominal: draws that do not go through such a distribution (the noise streams'
seeds, random graph structures, integer link delays, fault locations, user factors calling
``jax.random`` themselves) still come from the factor's own key, ``fold_in(run_key,
key_id(name))``, as in a plain run. Importance sampling over ``z`` alone stays unbiased; these
draws only add to its variance. :class:`Latent` lists them (``nominal``).

How: :func:`discover` traces the cell's factors once (``jax.eval_shape``, nothing runs) with
probe distributions that record the shape of every draw; :meth:`Latent.perturb` calls the
factors with driven copies whose distributions hand out, in the same order, slices of the run's
``z`` (the only mutable thing, a cursor, lives inside one trace).
"""

from __future__ import annotations

import copy
import dataclasses
import math

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jax.scipy.special import ndtr, ndtri

from ..randomize import distributions as D
from .factors import key_id


def _phi64(z: float) -> float:
    return 0.5 * math.erfc(-z / math.sqrt(2.0))


def _uniform_of(z, low: float, high: float, dtype):
    """low + (high - low) Phi(z), from the nearer end (the far tails keep their digits)."""
    w = high - low
    x = jnp.where(z <= 0, low + w * ndtr(z), high - w * ndtr(-z))
    return jnp.clip(x, low, high).astype(dtype)


def _truncated_of(dist: D.TruncatedNormal, z, dtype):
    a, b = dist._standard_bounds()  # mirrored so that a <= 0
    mirrored = (dist.low - dist.mean) / dist.sigma > 0
    z = -z if mirrored else z
    pa, qb = _phi64(a), _phi64(-b)  # P(Z < a), P(Z > b)
    mass = 1.0 - pa - qb
    lower = ndtri(jnp.clip(pa + mass * ndtr(z), 1e-38, 1.0))
    upper = -ndtri(jnp.clip(qb + mass * ndtr(-z), 1e-38, 1.0))
    s = jnp.clip(jnp.where(z <= 0, lower, upper), a, b)
    x = dist.mean + dist.sigma * (-s if mirrored else s)
    return jnp.clip(x, dist.low, dist.high).astype(dtype)


def _discrete_of(values, probs, z, dtype):
    cdf = np.cumsum(probs) / np.sum(probs)
    cdf[np.flatnonzero(np.asarray(probs) > 0)[-1]:] = 1.0
    idx = jnp.searchsorted(jnp.asarray(cdf[:-1], jnp.float32), ndtr(z), side="right")
    return jnp.asarray(values, dtype)[idx]


def quantile_of(dist, z, dtype=jnp.float32):
    """F^-1(Phi(z)) of `dist` (elementwise on `z`); None if `dist` has no known quantile."""
    z = jnp.asarray(z, jnp.float32)
    if isinstance(dist, D.Normal):
        return (dist.mean + dist.sigma * z).astype(dtype)
    if isinstance(dist, D.Uniform):
        return _uniform_of(z, dist.low, dist.high, dtype)
    if isinstance(dist, D.RelativeError):
        return _uniform_of(z, 1.0 - dist.size, 1.0 + dist.size, dtype)
    if isinstance(dist, D.LogUniform):
        lo, hi = math.log(dist.low), math.log(dist.high)
        return jnp.clip(jnp.exp(_uniform_of(z, lo, hi, jnp.float32)), dist.low,
                        dist.high).astype(dtype)
    if isinstance(dist, D.TruncatedNormal):
        return _truncated_of(dist, z, dtype)
    if isinstance(dist, D.Choice):
        return _discrete_of(dist.values, dist._probs(), z, dtype)
    if isinstance(dist, D.Bernoulli):
        return (z > ndtri(1.0 - dist.p) if 0 < dist.p < 1 else
                jnp.full(z.shape, dist.p == 1)).astype(dtype)
    if callable(getattr(dist, "quantile", None)):
        return jnp.asarray(dist.quantile(ndtr(z), dtype)).astype(dtype)
    return None


def _scipy_of(dist):
    from scipy import stats

    if isinstance(dist, D.Normal):
        return stats.norm(dist.mean, dist.sigma)
    if isinstance(dist, D.Uniform):
        return stats.uniform(dist.low, dist.high - dist.low)
    if isinstance(dist, D.RelativeError):
        return stats.uniform(1 - dist.size, 2 * dist.size)
    if isinstance(dist, D.LogUniform):
        return stats.loguniform(dist.low, dist.high)
    if isinstance(dist, D.TruncatedNormal):
        return stats.truncnorm((dist.low - dist.mean) / dist.sigma,
                               (dist.high - dist.mean) / dist.sigma, dist.mean, dist.sigma)
    return None


def latent_of(dist, x: float, what: str = "value") -> float:
    """The z with F^-1(Phi(z)) = x, Phi^-1(F(x)) from the nearer tail (float64): where a
    drawn value sits in the standard-normal space. ValueError for a value outside the support
    or a distribution without a continuous CDF here (discrete ones)."""
    from scipy.special import ndtri as ndtri64

    ref = _scipy_of(dist)
    if ref is None:
        raise ValueError(f"{what}: {dist.to_dict()} has no continuous CDF here (only normal, "
                         f"uniform, relative_error, log_uniform and truncated_normal draws can "
                         f"be placed at a value)")
    lo, hi = dist.support()
    if isinstance(x, bool) or not isinstance(x, (int, float)) or not lo < x < hi:
        raise ValueError(f"{what}: {x!r} is not inside the support ({lo:g}, {hi:g}) of "
                         f"{dist.to_dict()}")
    F, S = float(ref.cdf(x)), float(ref.sf(x))
    return float(ndtri64(F) if F < 0.5 else -ndtri64(S))


def drivable(dist) -> bool:
    """A distribution whose draws can be written as F^-1(Phi(z)) and that is not constant."""
    if not isinstance(dist, D.AbstractDistribution) or isinstance(dist, D.Fixed):
        return False
    lo, hi = dist.support()
    return lo < hi and quantile_of(dist, jnp.zeros(())) is not None


class _Tape:
    """An opaque list (not a pytree: equinox must not see the arrays it holds as static)."""

    def __init__(self, items=None):
        self.items = [] if items is None else items


class _Probe(D.AbstractDistribution):
    """Records the shape of every draw (discovery), then draws as the wrapped distribution."""

    name = "probe"
    base: D.AbstractDistribution = eqx.field(static=True)
    tape: _Tape = eqx.field(static=True)

    def sample(self, key, shape=(), dtype=jnp.float32):
        self.tape.items.append(tuple(int(n) for n in shape))
        return self.base.sample(key, shape, dtype)

    def support(self):
        return self.base.support()


class _Driven(D.AbstractDistribution):
    """Hands out the next slice of the run's z, through the wrapped distribution's quantile."""

    name = "driven"
    base: D.AbstractDistribution = eqx.field(static=True)
    tape: _Tape = eqx.field(static=True)  # [(shape, z)], consumed in order

    def sample(self, key, shape=(), dtype=jnp.float32):
        if not self.tape.items:
            raise ValueError("a factor drew more often than discovery saw: its draws must not "
                             "depend on its values")
        expected, z = self.tape.items.pop(0)
        if tuple(shape) != expected:
            raise ValueError(f"a driven draw of shape {tuple(shape)} where discovery saw "
                             f"{expected}: the factor's draws must not depend on its values")
        return quantile_of(self.base, z.reshape(shape), dtype)

    def support(self):
        return self.base.support()


def _fields(factor):
    """The names of the factor's fields holding a drivable distribution."""
    return [f.name for f in dataclasses.fields(factor) if drivable(getattr(factor, f.name))]


def _with(factor, values: dict):
    new = copy.copy(factor)
    for name, value in values.items():
        object.__setattr__(new, name, value)
    return new


@dataclasses.dataclass(frozen=True)
class Slot:
    """One distribution field of one factor: its draws (one shape per call, in order)."""

    factor: str
    field: str
    shapes: tuple
    dist: D.AbstractDistribution
    labels: tuple | None = None  # one per call (ParameterError: the parameter names)

    @property
    def size(self) -> int:
        return sum(int(np.prod(s)) for s in self.shapes)

    def names(self) -> list[str]:
        base = self.factor if self.field == "distribution" else f"{self.factor}.{self.field}"
        out = []
        for c, shape in enumerate(self.shapes):
            tag = base if len(self.shapes) == 1 else \
                f"{base}.{self.labels[c]}" if self.labels else f"{base}#{c}"
            n = int(np.prod(shape))
            out += [tag] if shape == () else [f"{tag}[{i}]" for i in range(n)]
        return out


@dataclasses.dataclass(frozen=True)
class Latent:
    """The standard-normal space of a cell: ``slots`` (dim = their total size), ``names`` of
    its coordinates, the factors kept ``nominal`` (no drivable draw) and the cell's factors."""

    factors: tuple
    slots: tuple
    nominal: tuple

    @property
    def dim(self) -> int:
        return sum(s.size for s in self.slots)

    @property
    def names(self) -> list[str]:
        return [n for s in self.slots for n in s.names()]

    def coordinate(self, j: int):
        """(distribution, name) of coordinate j."""
        for s in self.slots:
            if j < s.size:
                return s.dist, s.names()[j]
            j -= s.size
        raise IndexError(j)

    def physical(self, j: int, z) -> np.ndarray:
        """The drawn value of coordinate j at latent values z (numpy)."""
        return np.asarray(quantile_of(self.coordinate(j)[0], jnp.asarray(z, jnp.float32)))

    def perturb(self, team, run_key, z):
        """(team, recorded columns) of one run: drivable draws from z (dim,), the rest from the
        factors' own keys (as :func:`.sampling.perturb`)."""
        tapes, at = {}, 0
        for s in self.slots:
            tape = []
            for shape in s.shapes:
                n = int(np.prod(shape))
                tape.append((shape, z[at:at + n]))
                at += n
            tapes[(s.factor, s.field)] = tape
        recorded = {}
        for factor in self.factors:
            fields = {f: _Driven(getattr(factor, f), _Tape(tapes[(factor.name, f)]))
                      for f in _fields(factor) if (factor.name, f) in tapes}
            team, cols = _with(factor, fields).sample(
                jax.random.fold_in(run_key, key_id(factor.name)), team)
            recorded.update(cols)
        return team, recorded


def _call_labels(factor, team, calls: int) -> tuple | None:
    """Names of a factor's successive draws where known: a ParameterError draws once per
    parameter (in the model's order)."""
    from .builtin_factors import ParameterError

    if isinstance(factor, ParameterError):
        labels = tuple(name for _, name in factor._names(team.plant))
        return labels if len(labels) == calls else None
    return None


def discover(team, factors: tuple) -> Latent:
    """The latent space of `factors` (a cell's, the seeds first) on its base `team`."""
    tapes = {}

    def run(team, key):
        for factor in factors:
            fields = {}
            for f in _fields(factor):
                tapes[(factor.name, f)] = _Tape()
                fields[f] = _Probe(getattr(factor, f), tapes[(factor.name, f)])
            team, _ = _with(factor, fields).sample(jax.random.fold_in(key, key_id(factor.name)),
                                                   team)
        return team

    jax.eval_shape(run, team, jax.random.PRNGKey(0))
    by_name = {f.name: f for f in factors}
    slots = tuple(Slot(name, field, tuple(tape.items), getattr(by_name[name], field),
                       _call_labels(by_name[name], team, len(tape.items)))
                  for (name, field), tape in tapes.items() if tape.items)
    driven = {s.factor for s in slots}
    nominal = tuple(f.name for f in factors if f.name not in driven)
    return Latent(factors=tuple(factors), slots=slots, nominal=nominal)
