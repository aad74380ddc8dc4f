"""Randomisation layer (mowr_jax.randomize): distributions against theory, validation and study-
file round trips, key-only dependence, and random graphs against their construction.

Tolerances. Statistical checks use n = 2e5 draws (M = 2000 graphs) and a band of 5 standard
errors, computed from the theory, not from the sample: the SE of a sample mean is sigma/sqrt(n);
of the sample variance sqrt((mu4 - sigma^4)/n) (its asymptotic variance; mu4 from scipy's
kurtosis); of a frequency sqrt(p(1 - p)/n). A correct sampler fails one such check with
probability ~6e-7 (two-sided normal tail at 5 sigma). The Kolmogorov-Smirnov checks use p-value
> 1e-6, the same false-alarm rate. Support checks are exact (clipping in the samplers). Draws are
float32 (the engine's default); float32 rounding moves a mean by ~1e-7 relative, far inside a band
of 5 sigma/sqrt(2e5) = 0.011 sigma. Key-dependence checks are exact between jitted runs (one
key alone, in any batch size or order: what the studies rely on); eager (op-by-op) against jitted
is compared to 1e-5 relative: XLA fuses and vectorises the jitted transcendental functions
(erfinv, log in the normal samplers), which moves the last bits (measured <= 8.3e-7 relative,
7 float32 ulp), while a draw from another key differs at O(1). Every jitted sampler here is
compiled once per static configuration (threefry compiles slowly on CPU), so the probabilities
are passed as traced arguments.
"""

from __future__ import annotations

import functools
import json
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy import stats

from mowr_jax import graph
from mowr_jax.graph import Topology, leader_reaches_all, unreachable_followers
from mowr_jax.randomize import (
    Bernoulli,
    Choice,
    Fixed,
    LogUniform,
    Normal,
    RelativeError,
    TruncatedNormal,
    Uniform,
    dropout,
    from_dict,
    graph_summary,
    parse,
    random_topology,
    reachable,
)

N_DRAWS = 200_000
Z = 5.0
KS_P = 1e-6
KEY = jax.random.key(20240611)

# distribution -> the same law in scipy (the independent oracle)
CONTINUOUS = [
    (Uniform(-1, 3), stats.uniform(loc=-1, scale=4)),
    (LogUniform(0.1, 10), stats.loguniform(0.1, 10)),
    (Normal(2, 0.5), stats.norm(2, 0.5)),
    (TruncatedNormal(1, 2, 0, 4), stats.truncnorm(-0.5, 1.5, loc=1, scale=2)),
    (TruncatedNormal(0, 1, 0, math.inf), stats.truncnorm(0, np.inf)),  # half-normal
    (TruncatedNormal(3, 1, -math.inf, 2), stats.truncnorm(-np.inf, -1, loc=3)),
    (TruncatedNormal(0, 1, 5, 7), stats.truncnorm(5, 7)),  # far tail: float32-accurate
    (TruncatedNormal(10, 2, -math.inf, -2), stats.truncnorm(-np.inf, -6, loc=10, scale=2)),
    (RelativeError(0.2), stats.uniform(loc=0.8, scale=0.4)),
]
DISCRETE = [
    (Choice([1, 2, 5], [0.2, 0.3, 0.5]), stats.rv_discrete(values=([1, 2, 5], [0.2, 0.3, 0.5]))),
    (Choice([0, 1, 2, 3]), stats.randint(0, 4)),
    (Choice([4, -1, 7], [0.5, 0.5, 0.0]), stats.rv_discrete(values=([-1, 4, 7], [0.5, 0.5, 0.0]))),
    (Bernoulli(0.3), stats.bernoulli(0.3)),
    (Bernoulli(0.0), stats.bernoulli(0.0)),
    (Bernoulli(1.0), stats.bernoulli(1.0)),
]
ALL = [d for d, _ in CONTINUOUS + DISCRETE] + [Fixed(1.5), Normal(0, 0), Uniform(2, 2)]
ONE_OF_EACH = [Fixed(1.5), Uniform(-1, 3), LogUniform(0.1, 10), Normal(2, 0.5),
               TruncatedNormal(10, 2, -math.inf, -2), RelativeError(0.2), Choice([1, 2, 5], [0.2, 0.3, 0.5]),
               Bernoulli(0.3)]


def _ids(cases):
    return [repr(c[0] if isinstance(c, tuple) else c) for c in cases]


def _draw(dist, dtype=jnp.float32, n=N_DRAWS, key=KEY):
    return np.asarray(dist.sample(key, (n,), dtype), dtype=np.float64)


def _check_moments(x, rv):
    mean, var, kurt = (float(v) for v in rv.stats(moments="mvk"))
    n = x.size
    assert abs(x.mean() - mean) <= Z * math.sqrt(var / n) + 1e-12, (x.mean(), mean)
    # var_hat = mean((x - mu)^2) - (mean - mu)^2: the first term has SE sqrt((mu4 - sigma^4)/n),
    # the second is <= Z^2 sigma^2/n once the mean check passed (it dominates when mu4 = sigma^4,
    # e.g. a two-point law with p = 1/2)
    mu4 = (kurt + 3) * var**2 if var > 0 else 0.0
    tol = Z * math.sqrt(max(mu4 - var**2, 0) / n) + Z**2 * var / n + 1e-12
    assert abs(x.var() - var) <= tol, (x.var(), var)


# ------------------------------------------------------------------ distributions vs theory
@pytest.mark.parametrize("dist,rv", CONTINUOUS, ids=_ids(CONTINUOUS))
def test_continuous_distribution_matches_theory(dist, rv):
    x = _draw(dist)
    _check_moments(x, rv)
    low, high = dist.support()
    assert (low, high) == pytest.approx(tuple(float(v) for v in rv.support()), rel=1e-12)
    assert np.all(np.isfinite(x)) and x.min() >= np.float32(low) and x.max() <= np.float32(high)
    assert stats.kstest(x, rv.cdf).pvalue > KS_P
    # the draws fill the support: the 1e-4 quantiles at each end are reached (a correct sampler
    # misses one with probability (1 - 1e-4)^n = e^-20)
    assert x.min() <= rv.ppf(1e-4) and x.max() >= rv.ppf(1 - 1e-4)


@pytest.mark.parametrize("dist,rv", DISCRETE, ids=_ids(DISCRETE))
def test_discrete_distribution_matches_theory(dist, rv):
    x = _draw(dist)
    _check_moments(x, rv)
    values = np.unique(np.concatenate([rv.xk if hasattr(rv, "xk") else [], np.arange(-1, 8)]))
    for v in values:
        p = float(rv.pmf(v))
        freq = np.mean(x == v)
        assert abs(freq - p) <= Z * math.sqrt(p * (1 - p) / x.size), (v, freq, p)  # p = 0: never
    live = [v for v in values if rv.pmf(v) > 0]
    assert dist.support() == (min(live), max(live))


def test_degenerate_distributions_are_constant():
    for dist, value in [(Fixed(1.5), 1.5), (Normal(-2, 0), -2.0), (Uniform(3, 3), 3.0)]:
        x = _draw(dist, n=1000)
        np.testing.assert_array_equal(x, value)
        assert dist.support() == (value, value)


def test_dtypes():
    for dist in ONE_OF_EACH:  # shapes and dtypes by tracing only (no compile)
        for shape, dtype in (((2, 3), jnp.float64), ((), jnp.float32)):
            out = jax.eval_shape(lambda k, d=dist, s=shape, t=dtype: d.sample(k, s, t), KEY)
            assert (out.shape, out.dtype) == (shape, dtype), dist
    dist = TruncatedNormal(10, 2, -math.inf, -2)  # the float64 path computes values too
    x = np.asarray(dist.sample(KEY, (1000,), jnp.float64))
    assert x.dtype == np.float64 and np.all(x <= -2) and len(np.unique(x)) == 1000
    assert jax.eval_shape(lambda k: Choice([1, 2, 3]).sample(k, (5,), jnp.int32), KEY).dtype == jnp.int32
    assert jax.eval_shape(lambda k: Bernoulli(0.5).sample(k, (5,), bool), KEY).dtype == bool
    with pytest.raises(ValueError, match=r"Uniform\.sample: dtype must be a floating dtype, got int32"):
        Uniform(0, 1).sample(KEY, (2,), jnp.int32)
    with pytest.raises(ValueError, match=r"not all integers"):
        Choice([0.5, 1]).sample(KEY, (2,), jnp.int32)


# ------------------------------------------------------------------------------ validation
@pytest.mark.parametrize(
    "make,message",
    [
        (lambda: Uniform(low=2, high=1), "Uniform: low (2) must be <= high (1)"),
        (lambda: Uniform(math.nan, 1), "Uniform: low (nan) must be finite"),
        (lambda: Uniform("a", 1), "Uniform: low ('a') must be a real number"),
        (lambda: Fixed(math.inf), "Fixed: value (inf) must be finite"),
        (lambda: Fixed(True), "Fixed: value (True) must be a real number"),
        (lambda: LogUniform(0, 1), "LogUniform: low (0) must be > 0"),
        (lambda: LogUniform(3, 2), "LogUniform: low (3) must be <= high (2)"),
        (lambda: Normal(0, -0.5), "Normal: sigma (-0.5) must be >= 0"),
        (lambda: Normal(math.inf, 1), "Normal: mean (inf) must be finite"),
        (lambda: TruncatedNormal(0, 0, -1, 1), "TruncatedNormal: sigma (0) must be > 0"),
        (lambda: TruncatedNormal(0, 1, 2, 1), "TruncatedNormal: low (2) must be < high (1)"),
        (lambda: TruncatedNormal(0, 1, math.nan, 1), "TruncatedNormal: low (nan) must be finite"),
        (lambda: TruncatedNormal(0, 1, 40, 41), "TruncatedNormal: [low, high] = [40, 41] has probability"),
        (lambda: RelativeError(1), "RelativeError: size (1) must be in [0, 1)"),
        (lambda: RelativeError(-0.1), "RelativeError: size (-0.1) must be in [0, 1)"),
        (lambda: Choice([1, 2], [0.5, 0.6]), "Choice: probs ([0.5, 0.6]) must sum to 1"),
        (lambda: Choice([1, 2], [1.5, -0.5]), "Choice: probs[0] (1.5) must be a probability in [0, 1]"),
        (lambda: Choice([1, 2], [1.0]), "Choice: probs has 1 entries but values has 2"),
        (lambda: Choice([1, math.nan]), "Choice: values[1] (nan) must be finite"),
        (lambda: Choice([]), "Choice: values must not be empty"),
        (lambda: Choice("ab"), "Choice: values ('ab') must be a list of numbers"),
        (lambda: Bernoulli(1.5), "Bernoulli: p (1.5) must be a probability in [0, 1]"),
        (lambda: Bernoulli(-0.25), "Bernoulli: p (-0.25) must be a probability in [0, 1]"),
    ],
)
def test_invalid_parameters_name_field_and_value(make, message):
    with pytest.raises(ValueError) as err:
        make()
    assert message in str(err.value)


def test_boundary_parameters_are_accepted():
    Uniform(1, 1), LogUniform(2, 2), Normal(0, 0), RelativeError(0), Bernoulli(0), Bernoulli(1)
    Choice([1, 2], [0.0, 1.0]), Choice([1, 2, 3], [0.1, 0.2, 0.7])  # 0.1 + 0.2 + 0.7 != 1 exactly


# ----------------------------------------------------------------------- study-file round trip
@pytest.mark.parametrize("dist", ALL, ids=_ids(ALL))
def test_to_dict_from_dict_round_trip_through_strict_json(dist):
    d = dist.to_dict()
    assert from_dict(d) == dist
    assert parse(json.loads(json.dumps(d, allow_nan=False))) == dist  # plain JSON, no Infinity


def test_parse_forms():
    assert parse(0.3) == Fixed(0.3) and parse(2) == Fixed(2.0) and parse(np.float32(0.5)) == Fixed(0.5)
    assert parse({"uniform": [0, 1]}) == Uniform(0, 1)
    assert parse({"uniform": {"high": 1, "low": 0}}) == Uniform(0, 1)
    assert parse({"normal": {"mean": 0, "sigma": 1}}) == Normal(0, 1)
    assert parse({"truncated_normal": [0, 1, 0]}) == TruncatedNormal(0, 1, 0, math.inf)
    assert parse({"choice": [1, 2, 3]}) == Choice([1, 2, 3])
    assert parse({"choice": {"values": [1, 2], "probs": [0.25, 0.75]}}) == Choice([1, 2], [0.25, 0.75])
    assert parse({"bernoulli": 0.2}) == Bernoulli(0.2)
    assert parse({"relative_error": 0.1}) == RelativeError(0.1)
    u = Uniform(0, 1)
    assert parse(u) is u


@pytest.mark.parametrize(
    "spec,message",
    [
        ({"gauss": [0, 1]}, "unknown distribution 'gauss'; valid names: fixed, uniform"),
        ({"unifrom": [0, 1]}, "unknown distribution 'unifrom' (did you mean 'uniform'?)"),
        ({"uniform": [1]}, "uniform: missing parameter(s) ['high']"),
        ({"uniform": [0, 1, 2]}, "uniform: 3 parameters given, it takes ['low', 'high']"),
        ({"uniform": {"lo": 0, "high": 1}}, "uniform: unknown parameter(s) ['lo']"),
        ({"uniform": 1}, "uniform: parameters must be a list or a dict of ['low', 'high'], got 1"),
        ({"uniform": [2, 1]}, "Uniform: low (2) must be <= high (1)"),
        ({"uniform": [0, 1], "normal": [0, 1]}, "a distribution is a number or a one-key dict"),
        ("0.5", "a distribution is a number or a one-key dict"),
        (True, "a distribution is a number or a one-key dict"),
    ],
)
def test_parse_errors(spec, message):
    with pytest.raises(ValueError) as err:
        parse(spec)
    assert message in str(err.value)
    with pytest.raises(ValueError, match="from_dict expects a dict"):
        from_dict(0.5)


# ----------------------------------------------------------------- samples depend only on the key
def test_samples_depend_only_on_the_key():
    keys = jax.vmap(lambda i: jax.random.fold_in(KEY, i))(jnp.arange(8))
    sample = lambda k: [d.sample(k, (64,)) for d in ONE_OF_EACH]
    stack = lambda rows: [np.stack([np.asarray(r[i]) for r in rows]) for i in range(len(ONE_OF_EACH))]
    batched = jax.jit(jax.vmap(sample))
    full = [np.asarray(x) for x in batched(keys)]
    for got, want in zip(batched(keys[::-1]), full):  # order does not matter
        np.testing.assert_array_equal(np.asarray(got), want[::-1])
    single = stack([jax.jit(sample)(k) for k in keys[:3]])  # one key alone (batch size 1), jitted
    eager = stack([sample(k) for k in keys[:2]])  # op by op (no jit)
    refold = [np.asarray(x) for x in jax.jit(sample)(jax.random.fold_in(KEY, 2))]
    for dist, f, s, e, r in zip(ONE_OF_EACH, full, single, eager, refold):
        np.testing.assert_array_equal(s, f[:3], err_msg=repr(dist))
        np.testing.assert_array_equal(r, f[2], err_msg=repr(dist))  # only the key's value matters
        np.testing.assert_allclose(e, f[:2], rtol=1e-5, atol=0, err_msg=repr(dist))
        if dist.support()[0] < dist.support()[1]:  # different keys -> different draws
            assert all(not np.array_equal(f[i], f[j]) for i in range(8) for j in range(i)), dist
        if isinstance(dist, Uniform | LogUniform | Normal | TruncatedNormal | RelativeError):
            assert len(np.unique(f)) == f.size, dist  # continuous: no repeats within or across keys


# ----------------------------------------------------------------------------- random graphs
M = 2000
NS = (1, 3, 10)


GRAPH_KEYS = jax.vmap(lambda i: jax.random.fold_in(KEY, i))(jnp.arange(M))


@functools.cache
def _sampler(n, weight, pin_weight):
    """jit(vmap) over keys of random_topology, the probabilities traced: one compile per (n, weights)."""
    kw = dict(pin_weight=pin_weight) | ({} if weight is None else dict(weight=weight))
    draw = lambda k, d, e, p: random_topology(k, n, d, e, p_pin_tree=p, **kw)
    return jax.jit(jax.vmap(draw, in_axes=(0, None, None, None)))


WEIGHT, PIN_WEIGHT = Uniform(0.5, 1.5), Fixed(2.0)


def _weights(n):
    """(weight, pin_weight) per N, so that each compiled sampler also covers one weight option:
    N = 1 the defaults (unit weights), N = 3 Uniform(0.5, 1.5) for edges and pins (pin_weight
    None), N = 10 Uniform(0.5, 1.5) edges and Fixed(2.0) pins."""
    return {1: (None, None), 3: (WEIGHT, None), 10: (WEIGHT, PIN_WEIGHT)}[n]


def _draws(n, density, extra_pin, m=M, p_pin_tree=0.0):
    a, b = _sampler(n, *_weights(n))(GRAPH_KEYS, density, extra_pin, p_pin_tree)
    return np.asarray(a)[:m], np.asarray(b)[:m]


@pytest.mark.parametrize("n", NS)
@pytest.mark.parametrize("density,extra_pin,p_pin_tree", [(0.0, 0.0, 0.0), (0.15, 0.1, 0.3)])
def test_every_random_topology_is_reachable_and_valid(n, density, extra_pin, p_pin_tree):
    a, b = _draws(n, density, extra_pin, p_pin_tree=p_pin_tree)
    assert a.shape == (M, n, n) and b.shape == (M, n) and a.dtype == np.float32
    assert bool(jnp.all(jax.vmap(leader_reaches_all)(a, b)))
    assert all(unreachable_followers(a[i], b[i]) == [] for i in range(M))
    assert np.all(np.diagonal(a, axis1=1, axis2=2) == 0)
    weight, pin_weight = _weights(n)
    if weight is None:  # the default: unit weights (the paper's Definition 9)
        assert np.all((a == 0) | (a == 1)) and np.all((b == 0) | (b == 1))
    else:  # 0 (absent) or a Uniform(0.5, 1.5) draw; pins the same or Fixed(2.0)
        assert np.all((a == 0) | ((a >= 0.5) & (a <= 1.5)))
        assert np.all((b == 0) | ((b >= 0.5) & (b <= 1.5)) if pin_weight is None else (b == 0) | (b == 2))
    Topology(a, b)  # validates every team of the batch; raises naming the team otherwise


@pytest.mark.parametrize("n", NS)
def test_density_zero_is_a_spanning_arborescence(n):
    """p_pin_tree = 0: exactly N - 1 follower edges + 1 pin, every follower one in-link; the
    root's out-degree has mean H_{N-1} (follower k of the order attaches to the root with
    probability 1/k, independently), which an always-the-previous-follower chain (1) would fail."""
    a, b = _draws(n, 0.0, 0.0)
    in_links = (a > 0).sum(2) + (b > 0)
    assert np.all((a > 0).sum((1, 2)) == n - 1) and np.all((b > 0).sum(1) == 1)
    assert np.all(in_links == 1)
    root = b.argmax(1)
    for i in range(n):  # the root is uniform over the followers
        assert abs(np.mean(root == i) - 1 / n) <= Z * math.sqrt((1 / n) * (1 - 1 / n) / M)
    out_degree = (a[np.arange(M), :, root] > 0).sum(1)
    mean = sum(1 / k for k in range(1, n))
    var = sum((1 / k) * (1 - 1 / k) for k in range(1, n))
    assert abs(out_degree.mean() - mean) <= Z * math.sqrt(var / M) + 1e-12


@pytest.mark.parametrize("n", (3, 10))
def test_tree_pins_from_the_leader_with_p_pin_tree(n):
    """density = extra_pin = 0: still exactly N in-links counting pins (one per follower); the
    pins are 1 + Binomial(N - 1, p_pin_tree)."""
    p = 0.4
    a, b = _draws(n, 0.0, 0.0, p_pin_tree=p)
    assert np.all((a > 0).sum((1, 2)) + (b > 0).sum(1) == n)
    assert np.all((a > 0).sum(2) + (b > 0) == 1)
    pins = (b > 0).sum(1)
    assert abs(pins.mean() - (1 + (n - 1) * p)) <= Z * math.sqrt((n - 1) * p * (1 - p) / M)


@pytest.mark.parametrize("n", NS)
def test_density_one_is_the_complete_graph(n):
    a, b = _draws(n, 1.0, 1.0, m=50)
    np.testing.assert_array_equal(a > 0, np.broadcast_to(~np.eye(n, dtype=bool), a.shape))
    assert np.all(b > 0)


def test_extra_edge_and_pin_frequencies_match_the_probabilities():
    """p_pin_tree = 0: follower edges = N - 1 + Binomial((N - 1)^2, density), pins = 1 +
    Binomial(N - 1, extra_pin), exactly, so the extra counts are binomial."""
    n, density, extra_pin = 10, 0.3, 0.2
    a, b = _draws(n, density, extra_pin)
    extra_edges = (a > 0).sum((1, 2)) - (n - 1)
    trials = M * (n - 1) ** 2
    assert abs(extra_edges.sum() / trials - density) <= Z * math.sqrt(density * (1 - density) / trials)
    extra_pins = (b > 0).sum(1) - 1
    trials = M * (n - 1)
    assert abs(extra_pins.sum() / trials - extra_pin) <= Z * math.sqrt(extra_pin * (1 - extra_pin) / trials)


def test_weights_follow_the_weight_distributions():
    a, b = _draws(10, 0.5, 0.5)
    w = a[a > 0]
    assert abs(w.mean() - 1.0) <= Z * math.sqrt(1 / 12 / w.size)
    assert stats.kstest(w, stats.uniform(0.5, 1.0).cdf).pvalue > KS_P
    assert set(np.unique(b)) == {0.0, 2.0}  # pin_weight Fixed(2.0)
    _, b3 = _draws(3, 0.5, 0.5)  # pin_weight None: pins are Uniform(0.5, 1.5) like the edges
    w = b3[b3 > 0]
    assert abs(w.mean() - 1.0) <= Z * math.sqrt(1 / 12 / w.size)
    assert stats.kstest(w, stats.uniform(0.5, 1.0).cdf).pvalue > KS_P
    a1, b1 = _draws(1, 1.0, 1.0)  # the default weight: unit (N = 1: only the pin)
    assert np.all(a1 == 0) and np.all(b1 == 1)


def test_random_topology_depends_only_on_the_key():
    sampler = _sampler(10, WEIGHT, PIN_WEIGHT)
    a, b = (np.asarray(x) for x in sampler(GRAPH_KEYS, 0.3, 0.2, 0.2))
    a2, b2 = sampler(GRAPH_KEYS[::-1], 0.3, 0.2, 0.2)  # another order
    np.testing.assert_array_equal(np.asarray(a2), a[::-1])
    np.testing.assert_array_equal(np.asarray(b2), b[::-1])
    single = jax.jit(
        lambda k: random_topology(k, 10, 0.3, 0.2, WEIGHT, p_pin_tree=0.2, pin_weight=PIN_WEIGHT)
    )
    for i in (0, 1, 1999):  # one key alone (no batch), probabilities static: the same graph
        a1, b1 = single(GRAPH_KEYS[i])
        np.testing.assert_array_equal(np.asarray(a1), a[i])
        np.testing.assert_array_equal(np.asarray(b1), b[i])
    assert len({x.tobytes() for x in a}) == M  # different keys, different graphs
    # common random numbers: for one key a larger density / extra_pin only adds edges / pins
    lo_a, lo_b = (np.asarray(x) for x in sampler(GRAPH_KEYS, 0.1, 0.05, 0.2))
    hi_a, hi_b = (np.asarray(x) for x in sampler(GRAPH_KEYS, 0.6, 0.5, 0.2))
    assert np.all((lo_a > 0) <= (a > 0)) and np.all((a > 0) <= (hi_a > 0))
    assert np.all((lo_b > 0) <= (b > 0)) and np.all((b > 0) <= (hi_b > 0))
    assert np.any(lo_a != a) and np.any(a != hi_a)


def test_random_topology_rejects_bad_arguments():
    with pytest.raises(ValueError, match=r"n \(number of followers\) must be an integer >= 1, got 0"):
        random_topology(KEY, 0, 0.1, 0.1)
    with pytest.raises(ValueError, match=r"random_topology: density \(1.5\) must be a probability"):
        random_topology(KEY, 3, 1.5, 0.1)
    with pytest.raises(ValueError, match=r"random_topology: extra_pin \(-0.1\) must be a probability"):
        random_topology(KEY, 3, 0.1, -0.1)
    for bad in (Normal(1, 0.1), Uniform(0, 1), Fixed(0.0)):  # could draw a zero or negative weight
        with pytest.raises(ValueError, match=r"random_topology: weight .* weights must be > 0"):
            random_topology(KEY, 3, 0.1, 0.1, bad)
    out = jax.eval_shape(lambda k: random_topology(k, 4, 0.5, 0.0, {"log_uniform": [0.1, 10]}), KEY)
    assert out[0].shape == (4, 4)  # a study-file spec is accepted as the weight


# ----------------------------------------------------------------------------------- dropout
_dropout = jax.jit(jax.vmap(lambda k, a, b, p, q: dropout(k, a, b, p, pin_p=q), (0, 0, 0, None, None)))


def test_dropout_identity_all_and_frequency():
    a, b = _draws(10, 1.0, 1.0)  # complete graphs, every follower pinned
    keys = jax.vmap(lambda i: jax.random.fold_in(jax.random.key(5), i))(jnp.arange(M))
    drop = lambda k, a, b, p: _dropout(k, a, b, p, p)
    a0, b0 = drop(keys, a, b, 0.0)
    np.testing.assert_array_equal(np.asarray(a0), a)
    np.testing.assert_array_equal(np.asarray(b0), b)
    a1, b1 = drop(keys, a, b, 1.0)
    assert not np.any(np.asarray(a1)) and not np.any(np.asarray(b1))
    p = 0.3
    ap, bp = (np.asarray(x) for x in drop(keys, a, b, p))
    for before, after in ((a, ap), (b, bp)):
        present = before > 0
        removed = np.mean(after[present] == 0)
        assert abs(removed - p) <= Z * math.sqrt(p * (1 - p) / present.sum())
        assert np.all((after == 0) | (after == before))  # kept edges keep their weight
    ak, bk = _dropout(keys, a, b, 0.5, 0.0)
    np.testing.assert_array_equal(np.asarray(bk), b)
    assert np.any(np.asarray(ak) != a)
    with pytest.raises(ValueError, match=r"dropout: p \(1.5\) must be a probability"):
        dropout(KEY, a[0], b[0], 1.5)
    with pytest.raises(ValueError, match=r"dropout: needs one graph.*use jax.vmap over keys"):
        dropout(KEY, a[:2], b[:2], 0.5)  # a batch would share one mask: refused


def test_reachable_after_dropout_agrees_with_numpy_bfs():
    """Dropout breaks some graphs: the JAX flag matches the numpy search on both outcomes."""
    a, b = _draws(10, 0.05, 0.05)
    keys = jax.vmap(lambda i: jax.random.fold_in(jax.random.key(9), i))(jnp.arange(M))
    ad, bd = _dropout(keys, a, b, 0.2, 0.2)
    flags = np.asarray(jax.vmap(reachable)(ad, bd))
    ad, bd = np.asarray(ad), np.asarray(bd)
    expected = np.array([unreachable_followers(ad[i], bd[i]) == [] for i in range(M)])
    np.testing.assert_array_equal(flags, expected)
    assert 0.05 < flags.mean() < 0.95  # both outcomes occur (not a vacuous comparison)


# ------------------------------------------------------------------------------ graph summary
def test_graph_summary_hand_computed_and_on_draws():
    t = graph.chain(3)  # L + B = [[1,0,0],[-1,1,0],[0,-1,1]]: eigenvalues 1
    s = graph_summary(t.adjacency, t.pinning)
    assert s == dict(edges=2, pinned=1, algebraic_connectivity=pytest.approx(1.0, abs=1e-12))
    t = graph.ring(4, weight=2.0, pin=0.5)  # against mowr_jax.graph's own L + B
    s = graph_summary(t.adjacency, t.pinning)
    assert (s["edges"], s["pinned"]) == (4, 1)
    assert s["algebraic_connectivity"] == pytest.approx(graph.algebraic_connectivity(t), rel=1e-12)
    broken = graph_summary(np.array([[0, 0], [1.0, 0]]), np.array([0.0, 0]))  # nobody pinned
    assert broken["pinned"] == 0 and abs(broken["algebraic_connectivity"]) < 1e-12
    a, b = _draws(10, 0.2, 0.1, m=200)
    for i in range(200):
        s = graph_summary(a[i], b[i])
        assert s["edges"] == np.count_nonzero(a[i]) and s["pinned"] == np.count_nonzero(b[i])
        assert s["algebraic_connectivity"] > 0  # reachable <=> L + B nonsingular M-matrix
    with pytest.raises(ValueError, match="graph_summary: needs adjacency"):
        graph_summary(np.zeros((2, 3)), np.zeros(2))
