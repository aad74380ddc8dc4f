"""Communication topology of a leader-follower team.

``adjacency[i, j] = a_ij >= 0`` is the weight with which follower i hears follower j (a directed
edge j -> i); ``pinning[i] = b_i >= 0`` the weight with which it hears the leader. With
L = diag(A 1) - A the follower Laplacian and B = diag(b), the paper's "L + lambda" (eqs 8-17) is
the pinned Laplacian L + B. Consensus with the leader is possible iff every follower is reachable
from the leader along directed edges (a spanning tree rooted at the leader), equivalently iff
L + B is a nonsingular M-matrix. Construction from concrete arrays checks this and names the
unreachable followers; inside ``jit`` use :func:`leader_reaches_all` to flag a run instead.

Follower indices are 0-based throughout; the leader is not counted in N.
"""

from __future__ import annotations

import functools
import operator
from collections.abc import Iterable

import equinox as eqx
import jax.numpy as jnp
import numpy as np
from jax import lax
from jaxtyping import Array, ArrayLike, Bool, Float

from ._checks import check_int_at_least, concrete
from ._lanes import lead_sum

LEADER = -1
"""Source index that stands for the leader in edge lists."""


class Topology(eqx.Module):
    """Weighted directed follower graph plus pinning gains, optionally with random link dropout.

    Leaves: adjacency (N, N), pinning (N,), dropout () — the probability that a link (follower
    edge or leader pin) loses its packet in a sample, independently per link and sample
    (docs/semantics.md, "Link dropout"). The static flag ``drops`` switches the dropout code into
    the time loop; it is set when ``dropout`` is given as a nonzero number, or explicitly (a
    study that draws the probability per run builds its base team with ``drops=True``)."""

    adjacency: Float[Array, "N N"]
    pinning: Float[Array, " N"]
    dropout: Float[Array, ""]
    drops: bool = eqx.field(static=True)

    def __init__(self, adjacency: ArrayLike, pinning: ArrayLike, dropout: ArrayLike = 0.0, *,
                 drops: bool | None = None):
        self.adjacency = jnp.asarray(adjacency, dtype=float)
        self.pinning = jnp.asarray(pinning, dtype=float)
        self.dropout = jnp.asarray(dropout, dtype=float)
        if drops is None:
            p = concrete(self.dropout)
            drops = p is None or bool(np.any(p != 0))
        self.drops = bool(drops)

    def __check_init__(self):
        p = concrete(self.dropout)
        if p is not None and not np.all((p >= 0) & (p < 1)):
            raise ValueError(f"Topology.dropout is a probability per link and sample in [0, 1), "
                             f"got {np.asarray(p).reshape(-1)[:4].tolist()}")
        a, b = concrete(self.adjacency), concrete(self.pinning)
        if a is None or b is None or a.ndim != 2 or b.ndim != 1:
            if a is not None and b is not None:  # concrete but batched: check each team
                _check_batched(a, b)
            return
        validate_topology(a, b)

    def masked(self, keep_edges: Array, keep_pins: Array) -> Topology:
        """The graph of one sample: edges (N, N) and pins (N,) kept where the masks are True."""
        # tree_at, not the constructor: a sample's graph may leave followers unreachable
        # (that is what dropout does), which must not raise
        return eqx.tree_at(lambda g: (g.adjacency, g.pinning), self,
                           (jnp.where(keep_edges, self.adjacency, 0.0),
                            jnp.where(keep_pins, self.pinning, 0.0)))

    @property
    def n_followers(self) -> int:
        return self.adjacency.shape[-1]

    def laplacian(self) -> Float[Array, "N N"]:
        """L = D - A with D = diag of row sums (in-degrees)."""
        a = self.adjacency
        return jnp.diag(a.sum(-1)) - a

    def pinned_laplacian(self) -> Float[Array, "N N"]:
        """L + B, the matrix of e = -((L + B) kron I)(x - 1 kron x0)."""
        return self.laplacian() + jnp.diag(self.pinning)

    def degrees(self) -> Float[Array, " N"]:
        """D_i = sum_j a_ij + b_i (> 0 for every follower of a valid graph)."""
        return lead_sum(self.adjacency, (1,)) + self.pinning

    def neighbourhood_error(self, x: Float[Array, "N ..."], x0: Float[Array, ...]):
        """e_i = sum_j a_ij (x_j - x_i) + b_i (x0 - x_i) for every follower (eq 8, per element).

        Written as multiply-and-add (no matmul, see performance notes); batch-last safe (x may
        carry a trailing team axis that the leaves also carry).
        The diagonal is skipped: a_ii (x_i - x_i) = 0 whatever a_ii (zero by validation), and
        the inner loop over j is unrolled (N is small and static), which saves a third of the
        operations of the engine's most frequent expression."""
        extra = x.ndim - self.pinning.ndim  # per-agent dims of x (e.g. rho, C)
        a = _expand(self.adjacency, 2, extra)
        b = _expand(self.pinning, 1, extra)
        n = x.shape[0]
        return jnp.stack([_sum([a[i, j] * (x[j] - x[i]) for j in range(n) if j != i], x[i])
                          + b[i] * (x0 - x[i]) for i in range(n)])

    def neighbourhood_error_received(self, own: Float[Array, "N ..."],
                                     received: Float[Array, "N N ..."], x0: Float[Array, "N ..."]):
        """e_i = sum_j a_ij (received[i, j] - received[i, i]) + b_i (x0[i] - received[i, i]):
        the neighbourhood error when each follower holds its own copy of the others, of itself
        (its own broadcast, possibly used late: the diagonal) and of the leader (delayed links).
        Same operations as :meth:`neighbourhood_error`, so with received[i, j] = own_j and
        x0[i] = x0 the result is bit-identical. ``own`` only fixes the shapes."""
        extra = own.ndim - self.pinning.ndim
        a = _expand(self.adjacency, 2, extra)
        b = _expand(self.pinning, 1, extra)
        n = own.shape[0]
        mine = [received[i, i] for i in range(n)]
        return jnp.stack([_sum([a[i, j] * (received[i, j] - mine[i]) for j in range(n) if j != i],
                               own[i]) + b[i] * (x0[i] - mine[i]) for i in range(n)])

    def neighbour_sum_received(self, received: Float[Array, "N N ..."]):
        """sum_{j != i} a_ij received[i, j] for every follower i (delayed links)."""
        a = _expand(self.adjacency, 2, received.ndim - 1 - self.pinning.ndim)
        n = received.shape[0]
        return jnp.stack([_sum([a[i, j] * received[i, j] for j in range(n) if j != i],
                               received[i, 0]) for i in range(n)])

    def neighbour_sum(self, w: Float[Array, "N ..."]):
        """sum_{j != i} a_ij w_j for every follower i (a_ii = 0 by validation)."""
        a = _expand(self.adjacency, 2, w.ndim - self.pinning.ndim)
        n = w.shape[0]
        return jnp.stack([_sum([a[i, j] * w[j] for j in range(n) if j != i], w[i])
                          for i in range(n)])


def _sum(terms: list, like):
    """terms[0] + terms[1] + ... in order (zeros like `like` for no terms)."""
    return functools.reduce(operator.add, terms) if terms else jnp.zeros_like(like)


def _expand(v, at: int, count: int):
    """Insert `count` broadcast axes at position `at` (in front of any trailing team axis)."""
    return v[(slice(None),) * at + (None,) * count]


def _check_batched(a: np.ndarray, b: np.ndarray) -> None:
    if a.shape[:-2] != b.shape[:-1]:
        raise ValueError(f"Topology: batch shapes differ: adjacency {a.shape}, pinning {b.shape}")
    for idx in np.ndindex(a.shape[:-2]):
        try:
            validate_topology(a[idx], b[idx])
        except ValueError as err:
            raise ValueError(f"team {idx}: {err}") from None


def validate_topology(a: np.ndarray, b: np.ndarray) -> None:
    """Raise ValueError naming the problem: shape, diagonal, signs, unreachable followers."""
    if a.ndim != 2 or a.shape[0] != a.shape[1]:
        raise ValueError(f"Topology.adjacency must be a square (N, N) matrix, got shape {a.shape}")
    n = a.shape[0]
    if n < 1:
        raise ValueError("Topology needs at least 1 follower, got 0")
    if b.shape != (n,):
        raise ValueError(f"Topology.pinning must have shape ({n},), got {b.shape}")
    if not (np.all(np.isfinite(a)) and np.all(np.isfinite(b))):
        raise ValueError("Topology: adjacency and pinning must be finite")
    if np.any(np.diag(a) != 0):
        bad = np.flatnonzero(np.diag(a)).tolist()
        raise ValueError(f"Topology.adjacency must have a zero diagonal (no self-loops); "
                         f"nonzero at followers {bad}")
    if np.any(a < 0) or np.any(b < 0):
        raise ValueError("Topology: edge and pinning weights must be >= 0")
    unreachable = unreachable_followers(a, b)
    if unreachable:
        raise ValueError(
            f"Topology: followers {unreachable} (0-based) are not reachable from the leader; "
            f"every follower needs a directed path from the leader (a pinned follower, b_i > 0, "
            f"then edges j -> i with a_ij > 0)"
        )


def unreachable_followers(a: np.ndarray, b: np.ndarray) -> list[int]:
    """Followers with no directed path from the leader (breadth-first search, numpy)."""
    reached = np.asarray(b) > 0
    frontier = reached.copy()
    while frontier.any():
        new = (np.asarray(a)[:, frontier] > 0).any(axis=1) & ~reached
        reached |= new
        frontier = new
    return np.flatnonzero(~reached).tolist()


def leader_reaches_all(adjacency: Float[Array, "N N"], pinning: Float[Array, " N"]) -> Bool[Array, ""]:
    """JAX (jit/vmap-able) reachability test, for flagging random graphs per run.

    Breadth-first from the pinned followers, one round per hop, until a round reaches no one
    new: as many rounds as the longest shortest path from the leader (plus one), at most N,
    each O(N^2). Until 2026-12-25 it ran all N rounds, unrolled: O(N^3) per team on every
    call (3.9 s of a 256-team chunk at 300 followers, more than its 650 samples) and a program
    that grew with N. Under ``vmap`` the loop runs until no team of the batch changes; a team
    already settled repeats its last round, which changes nothing."""
    edge = adjacency > 0
    reached = pinning > 0

    def one_hop(state):
        reached, _ = state
        grown = reached | jnp.any(edge & reached[None, :], axis=1)
        return grown, jnp.any(grown != reached)

    reached, _ = lax.while_loop(lambda state: state[1], one_hop, (reached, jnp.array(True)))
    return jnp.all(reached)


# ---------------------------------------------------------------------------------- builders
def _build(n: int, edges: Iterable[tuple[int, int, float]]) -> Topology:
    check_int_at_least("number of followers", n, 1)
    a, b = np.zeros((n, n)), np.zeros(n)
    for src, dst, weight in edges:
        if not (0 <= dst < n) or not (src == LEADER or 0 <= src < n):
            raise ValueError(f"edge ({src} -> {dst}) is out of range for {n} followers "
                             f"(sources 0..{n - 1} or {LEADER} for the leader, targets 0..{n - 1})")
        if src == LEADER:
            b[dst] = weight
        else:
            a[dst, src] = weight
    return Topology(a, b)


def from_edges(n: int, edges: Iterable[tuple[int, int] | tuple[int, int, float]]) -> Topology:
    """Edges (source, target[, weight]): target hears source; source -1 is the leader."""
    return _build(n, [(e[0], e[1], e[2] if len(e) > 2 else 1.0) for e in edges])


def chain(n: int, weight: float = 1.0, pin: float = 1.0) -> Topology:
    """leader -> 0 -> 1 -> ... -> n-1 (directed path)."""
    return _build(n, [(LEADER, 0, pin)] + [(i, i + 1, weight) for i in range(n - 1)])


def ring(n: int, weight: float = 1.0, pin: float = 1.0) -> Topology:
    """Directed ring 0 -> 1 -> ... -> n-1 -> 0, leader pins follower 0."""
    edges = [(LEADER, 0, pin)] + [(i, (i + 1) % n, weight) for i in range(n) if n > 1]
    return _build(n, edges)


def star(n: int, weight: float = 1.0, pin: float = 1.0) -> Topology:
    """Follower 0 is the hub, linked both ways with every other follower; leader pins the hub."""
    edges = [(LEADER, 0, pin)]
    for i in range(1, n):
        edges += [(0, i, weight), (i, 0, weight)]
    return _build(n, edges)


def complete(n: int, weight: float = 1.0, pin: float = 1.0) -> Topology:
    """Every follower hears every other; leader pins follower 0."""
    edges = [(LEADER, 0, pin)] + [(j, i, weight) for i in range(n) for j in range(n) if i != j]
    return _build(n, edges)


def algebraic_connectivity(topology: Topology) -> float:
    """min Re(eig(L + B)): > 0 for a valid graph, 0 up to rounding (|value| < 1e-12) for one
    with an unreachable follower; numpy, for result tables."""
    m = np.asarray(topology.pinned_laplacian())
    return float(np.min(np.linalg.eigvals(m).real))
