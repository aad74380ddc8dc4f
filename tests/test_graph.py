"""Communication topology (mowr_jax.graph): matrices against hand-computed ones, the
neighbourhood error against the Kronecker form of eq 8, validation, and reachability.

Tolerances: the matrices are sums of a few exact binary fractions, compared exactly or to 1e-12
(float64 reassociation); eigenvalue-based checks use a band of 1e-12 around 0: the eigenvalues
that are exactly 0 for the invalid random graphs below come out within 6e-16 of 0 (LAPACK
rounding on entries <= 12), while the smallest eigenvalue of the valid ones (weights >= 0.1) is
>= 0.01.
"""

from __future__ import annotations

import re

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mowr_jax import graph
from mowr_jax.graph import Topology, algebraic_connectivity, leader_reaches_all

# ------------------------------------------------------------------ hand-computed examples
# 3 followers: leader -2-> 0, 0 -1-> 1, 1 -0.5-> 2, 0 -3-> 2
EX3_EDGES = [(-1, 0, 2.0), (0, 1, 1.0), (1, 2, 0.5), (0, 2, 3.0)]
EX3_A = np.array([[0, 0, 0], [1, 0, 0], [3, 0.5, 0]])
EX3_B = np.array([2.0, 0, 0])
EX3_L = np.array([[0, 0, 0], [-1, 1, 0], [-3, -0.5, 3.5]])
EX3_LB = np.array([[2, 0, 0], [-1, 1, 0], [-3, -0.5, 3.5]])
EX3_D = np.array([2.0, 1.0, 3.5])

# 4 followers, directed ring 0 -> 1 -> 2 -> 3 -> 0 with weight 2, leader pins 0 with 0.5
EX4_A = np.array([[0, 0, 0, 2], [2, 0, 0, 0], [0, 2, 0, 0], [0, 0, 2, 0]], dtype=float)
EX4_B = np.array([0.5, 0, 0, 0])
EX4_L = np.array([[2, 0, 0, -2], [-2, 2, 0, 0], [0, -2, 2, 0], [0, 0, -2, 2]], dtype=float)
EX4_LB = EX4_L + np.diag(EX4_B)
EX4_D = np.array([2.5, 2, 2, 2])


def test_three_follower_example_from_edges():
    t = graph.from_edges(3, EX3_EDGES)
    np.testing.assert_array_equal(np.asarray(t.adjacency), EX3_A)
    np.testing.assert_array_equal(np.asarray(t.pinning), EX3_B)
    np.testing.assert_array_equal(np.asarray(t.laplacian()), EX3_L)
    np.testing.assert_array_equal(np.asarray(t.pinned_laplacian()), EX3_LB)
    np.testing.assert_array_equal(np.asarray(t.degrees()), EX3_D)
    assert t.n_followers == 3
    # the same graph given as matrices
    t2 = Topology(EX3_A, EX3_B)
    np.testing.assert_array_equal(np.asarray(t2.pinned_laplacian()), EX3_LB)


def test_four_follower_ring():
    t = graph.ring(4, weight=2.0, pin=0.5)
    np.testing.assert_array_equal(np.asarray(t.adjacency), EX4_A)
    np.testing.assert_array_equal(np.asarray(t.pinning), EX4_B)
    np.testing.assert_array_equal(np.asarray(t.laplacian()), EX4_L)
    np.testing.assert_array_equal(np.asarray(t.pinned_laplacian()), EX4_LB)
    np.testing.assert_array_equal(np.asarray(t.degrees()), EX4_D)
    # Laplacian rows sum to zero
    np.testing.assert_array_equal(np.asarray(t.laplacian()).sum(1), np.zeros(4))


def test_chain_star_complete_builders():
    np.testing.assert_array_equal(
        np.asarray(graph.chain(4, weight=1.5, pin=3.0).adjacency),
        [[0, 0, 0, 0], [1.5, 0, 0, 0], [0, 1.5, 0, 0], [0, 0, 1.5, 0]])
    np.testing.assert_array_equal(np.asarray(graph.chain(4, pin=3.0).pinning), [3, 0, 0, 0])
    star = graph.star(4, weight=0.5)
    np.testing.assert_array_equal(
        np.asarray(star.adjacency),
        [[0, 0.5, 0.5, 0.5], [0.5, 0, 0, 0], [0.5, 0, 0, 0], [0.5, 0, 0, 0]])
    np.testing.assert_array_equal(np.asarray(star.pinning), [1, 0, 0, 0])
    np.testing.assert_array_equal(np.asarray(star.degrees()), [2.5, 0.5, 0.5, 0.5])
    comp = graph.complete(3, weight=2.0, pin=0.25)
    np.testing.assert_array_equal(np.asarray(comp.adjacency), 2.0 * (np.ones((3, 3)) - np.eye(3)))
    np.testing.assert_array_equal(np.asarray(comp.pinned_laplacian()),
                                  [[4.25, -2, -2], [-2, 4, -2], [-2, -2, 4]])
    one = graph.ring(1)
    np.testing.assert_array_equal(np.asarray(one.adjacency), [[0.0]])
    np.testing.assert_array_equal(np.asarray(one.pinning), [1.0])


@pytest.mark.parametrize("topo, lb", [(graph.from_edges(3, EX3_EDGES), EX3_LB),
                                      (graph.ring(4, weight=2.0, pin=0.5), EX4_LB)],
                         ids=["ex3", "ring4"])
def test_neighbourhood_error_is_kronecker_form(topo, lb):
    n = lb.shape[0]
    rng = np.random.default_rng(42)
    for _ in range(3):
        x = rng.normal(size=(n, 1, 3))
        x0 = rng.normal(size=(1, 3))
        e = np.asarray(topo.neighbourhood_error(jnp.asarray(x), jnp.asarray(x0)))
        assert e.shape == (n, 1, 3)
        # e = -((L + B) kron I)(x - 1 kron x0), with each agent's state flattened to 3 entries
        expected = -np.kron(lb, np.eye(3)) @ (x.reshape(-1) - np.tile(x0.reshape(-1), n))
        np.testing.assert_allclose(e.reshape(-1), expected, rtol=1e-12, atol=1e-12)
        # and the per-element definition of eq 8
        a, b = np.asarray(topo.adjacency), np.asarray(topo.pinning)
        direct = np.stack([sum(a[i, j] * (x[j] - x[i]) for j in range(n)) + b[i] * (x0 - x[i])
                           for i in range(n)])
        np.testing.assert_allclose(e, direct, rtol=1e-12, atol=1e-12)


def test_neighbourhood_error_zero_at_consensus():
    t = graph.from_edges(3, EX3_EDGES)
    x0 = jnp.asarray([[0.3, -1.0, 2.0]])
    e = t.neighbourhood_error(jnp.broadcast_to(x0, (3, 1, 3)), x0)
    np.testing.assert_array_equal(np.asarray(e), np.zeros((3, 1, 3)))


def test_neighbourhood_error_batch_last_matches_vmap():
    """Leaves and x with a trailing team axis give, per team, the unbatched result."""
    rng = np.random.default_rng(3)
    T = 4
    adj = np.stack([EX3_A * (1 + k) for k in range(T)], axis=-1)  # (N, N, T)
    pin = np.stack([EX3_B * (1 + k) for k in range(T)], axis=-1)  # (N, T)
    x = rng.normal(size=(3, 2, 3, T))
    x0 = rng.normal(size=(2, 3, T))
    batched = eqx.tree_at(lambda t: (t.adjacency, t.pinning), graph.from_edges(3, EX3_EDGES),
                          (jnp.asarray(adj), jnp.asarray(pin)))
    e = np.asarray(batched.neighbourhood_error(jnp.asarray(x), jnp.asarray(x0)))
    for k in range(T):
        one = Topology(adj[..., k], pin[..., k])
        np.testing.assert_allclose(
            e[..., k], np.asarray(one.neighbourhood_error(jnp.asarray(x[..., k]),
                                                         jnp.asarray(x0[..., k]))),
            rtol=1e-12, atol=1e-12)


def test_neighbour_sum():
    t = graph.from_edges(3, EX3_EDGES)
    w = np.array([[1.0, -2.0, 0.5], [3.0, 0.25, -1.0], [7.0, 8.0, 9.0]])
    got = np.asarray(t.neighbour_sum(jnp.asarray(w)))
    np.testing.assert_allclose(got, EX3_A @ w, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(got[2], 3 * w[0] + 0.5 * w[1], rtol=1e-12)


# ------------------------------------------------------------------ validation
def _unreachable_named(msg: str) -> list[int]:
    m = re.search(r"followers \[([0-9, ]*)\]", msg)
    assert m, msg
    return [int(v) for v in m.group(1).split(",") if v.strip()]


@pytest.mark.parametrize("n, edges, unreachable", [
    (4, [(-1, 0), (0, 1), (2, 3)], [2, 3]),
    (4, [(-1, 0), (0, 1), (1, 2), (3, 2)], [3]),
    (3, [(0, 1), (1, 2), (2, 0)], [0, 1, 2]),           # nobody pinned
    (5, [(-1, 2), (2, 4), (0, 1), (1, 0)], [0, 1, 3]),  # a closed cycle and an isolated node
    (2, [(-1, 0), (1, 0)], [1]),                        # edge the wrong way round
])
def test_unreachable_followers_are_named_exactly(n, edges, unreachable):
    with pytest.raises(ValueError, match="not reachable") as err:
        graph.from_edges(n, edges)
    assert _unreachable_named(str(err.value)) == unreachable


def test_zero_weight_edge_does_not_connect():
    with pytest.raises(ValueError) as err:
        graph.from_edges(3, [(-1, 0), (0, 1), (1, 2, 0.0)])
    assert _unreachable_named(str(err.value)) == [2]


@pytest.mark.parametrize("adj, pin, pattern", [
    (np.array([[0.0, 0], [1, 1]]), [1.0, 0], r"self-loops.*\[1\]"),
    (np.array([[0.0, 0], [-1, 0]]), [1.0, 0], r">= 0"),
    (np.array([[0.0, 0], [1, 0]]), [-1.0, 1], r">= 0"),
    (np.zeros((2, 3)), [1.0, 1.0], r"square"),
    (np.array([[0.0, 0], [1, 0]]), [1.0, 0, 0], r"pinning must have shape \(2,\)"),
    (np.array([[0.0, 0], [1, 0]]), [[1.0, 0]], r"shape"),
    (np.array([[0.0, 0], [np.nan, 0]]), [1.0, 0], r"finite"),
])
def test_invalid_topologies_raise(adj, pin, pattern):
    with pytest.raises(ValueError, match=pattern):
        Topology(adj, pin)


def test_builders_reject_bad_edges():
    with pytest.raises(ValueError, match="self-loops"):
        graph.from_edges(2, [(-1, 0), (0, 1), (1, 1)])
    with pytest.raises(ValueError, match=">= 0"):
        graph.from_edges(2, [(-1, 0), (0, 1, -0.5)])
    with pytest.raises(ValueError, match="out of range"):
        graph.from_edges(2, [(-1, 0), (0, 2)])
    with pytest.raises(ValueError, match="out of range"):
        graph.from_edges(2, [(-2, 0)])
    with pytest.raises(ValueError, match="number of followers"):
        graph.chain(0)


# ------------------------------------------------------------------ reachability, random graphs
def _reaches_all_numpy(a: np.ndarray, b: np.ndarray) -> bool:
    """Independent check: transitive closure of 'j influences i' (Warshall), then from the
    pinned followers."""
    n = a.shape[0]
    reach = (a > 0) | np.eye(n, dtype=bool)  # reach[i, j]: j -> ... -> i
    for k in range(n):
        reach = reach | (reach[:, [k]] & reach[[k], :])
    return bool(np.all(reach[:, b > 0].any(axis=1)))


def _random_graphs(count=200, seed=1234):
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(count):
        n = int(rng.integers(1, 7))
        density = rng.uniform(0.1, 0.7)
        a = np.where(rng.random((n, n)) < density, rng.uniform(0.1, 2.0, (n, n)), 0.0)
        np.fill_diagonal(a, 0.0)
        b = np.where(rng.random(n) < 0.35, rng.uniform(0.1, 2.0, n), 0.0)
        out.append((a, b))
    return out


GRAPHS = _random_graphs()


def test_random_graphs_cover_both_outcomes():
    verdicts = [_reaches_all_numpy(a, b) for a, b in GRAPHS]
    # the sample must exercise both answers (otherwise the comparisons below prove little)
    assert 40 <= sum(verdicts) <= 160, sum(verdicts)


def test_leader_reaches_all_agrees_with_numpy_jit_and_vmap():
    jitted = jax.jit(leader_reaches_all)
    by_size: dict[int, list] = {}
    for a, b in GRAPHS:
        expected = _reaches_all_numpy(a, b)
        assert bool(jitted(jnp.asarray(a), jnp.asarray(b))) == expected, (a, b)
        assert (graph.unreachable_followers(a, b) == []) == expected
        by_size.setdefault(a.shape[0], []).append((a, b, expected))
    vm = jax.jit(jax.vmap(leader_reaches_all))
    for items in by_size.values():
        a = jnp.asarray(np.stack([i[0] for i in items]))
        b = jnp.asarray(np.stack([i[1] for i in items]))
        np.testing.assert_array_equal(np.asarray(vm(a, b)), [i[2] for i in items])


def test_long_chain_needs_all_rounds():
    """A reversed-index chain of 8 (leader -> 7 -> 6 -> ... -> 0) is reachable only through 7
    propagation rounds; cutting the last edge makes follower 0 unreachable."""
    n = 8
    a = np.zeros((n, n))
    for i in range(n - 1):
        a[i, i + 1] = 1.0
    b = np.zeros(n)
    b[n - 1] = 1.0
    assert bool(jax.jit(leader_reaches_all)(jnp.asarray(a), jnp.asarray(b)))
    a[0, 1] = 0.0
    assert not bool(jax.jit(leader_reaches_all)(jnp.asarray(a), jnp.asarray(b)))


def test_algebraic_connectivity_positive_iff_valid():
    template = graph.chain(1)
    for a, b in GRAPHS:
        valid = _reaches_all_numpy(a, b)
        if valid:
            lam = algebraic_connectivity(Topology(a, b))
        else:  # construction would reject it: bypass the check to evaluate the eigenvalues
            lam = algebraic_connectivity(eqx.tree_at(lambda t: (t.adjacency, t.pinning), template,
                                                     (jnp.asarray(a), jnp.asarray(b))))
        # 1e-12: see the module docstring
        assert (lam > 1e-12) == valid, (lam, a, b)
        if not valid:
            assert abs(lam) < 1e-12
    # a hand-checked value: lower-triangular L + B of the 3-follower example, eigenvalues = diag
    assert algebraic_connectivity(graph.from_edges(3, EX3_EDGES)) == pytest.approx(1.0, abs=1e-12)


def _deep_and_shallow_graphs(n: int):
    """(adjacency (4, n, n), pinning (4, n), expected): a directed chain from the leader (the
    deepest graph: n hops), the same chain with its middle link cut, a star (one hop) and the
    chain with the leader pinning only its last follower (nobody else hears anyone who hears
    the leader)."""
    chain = np.diag(np.ones(n - 1), -1)  # j -> j + 1
    cut = chain.copy()
    cut[n // 2, n // 2 - 1] = 0.0
    first, last = np.eye(n)[0], np.eye(n)[n - 1]
    a = np.stack([chain, cut, np.zeros((n, n)), chain])
    b = np.stack([first, first, np.ones(n), last])
    return a, b, [True, False, True, False]


@pytest.mark.parametrize("n", [2, 17, 64])
def test_leader_reaches_all_follows_a_chain_to_its_end_in_a_batch_with_shallow_graphs(n):
    """The test stops when a round reaches nobody new. Under vmap the batch's rounds go on
    until its deepest graph (a chain: n hops) is done, and the shallow ones stay settled; a
    cut in the middle of the chain is seen."""
    a, b, expected = _deep_and_shallow_graphs(n)
    for i in range(4):
        assert _reaches_all_numpy(a[i], b[i]) == expected[i]
        assert bool(jax.jit(leader_reaches_all)(jnp.asarray(a[i]), jnp.asarray(b[i]))) \
            == expected[i]
    np.testing.assert_array_equal(
        np.asarray(jax.jit(jax.vmap(leader_reaches_all))(jnp.asarray(a), jnp.asarray(b))),
        expected)


def test_the_reachability_test_does_not_grow_with_the_team():
    """Until 2026-12-25 the test ran N rounds unrolled (O(N^3) per team on every call: 3.9 s
    of a 256-team chunk at 300 followers). Its program is now one loop whatever N."""
    def size(n):
        a, b = jnp.zeros((n, n)), jnp.zeros(n)
        return len(jax.make_jaxpr(leader_reaches_all)(a, b).jaxpr.eqns)

    assert size(4) == size(64)
