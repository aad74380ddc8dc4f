"""Random follower graphs with a spanning tree rooted at the leader, by construction.

Method (:func:`random_topology`, N followers, all draws from one key):

1. **Random spanning arborescence.** Draw a uniformly random order ``perm`` of the N followers
   (argsort of N random 32-bit words; a tie, probability < N^2 2^-33, keeps index order).
   ``perm[0]`` (the root) is pinned by the leader. Each later follower ``perm[k]``, k >= 1, gets
   exactly one tree in-edge: from the leader with probability ``p_pin_tree``, otherwise from a
   follower ``perm[m]`` with m = floor(k u), u uniform on [0, 1) with 23 bits, i.e. uniform on
   0..k-1 up to k 2^-23 (a random recursive tree). Every
   follower's tree parent comes earlier in the order, so by induction on k every follower has a
   directed path from the leader: the graph contains a spanning tree rooted at the leader.
2. **Extra edges.** Every other ordered pair j -> i (i != j, not already a tree edge) is added
   independently with probability ``density``, and every follower not already pinned is pinned
   with probability ``extra_pin``. Adding edges never removes a path, so step 1's guarantee holds.
3. **Weights.** Each present edge and pinning gain gets an independent draw from ``weight``
   (``pin_weight``, default the same); its support must be > 0, so no tree edge gets weight 0.

Counts that follow: the tree has exactly N in-edges counting pins (one per follower), of which
1 + Binomial(N - 1, p_pin_tree) are pins; with ``density = 0`` and ``extra_pin = 0`` the graph is
the tree (``p_pin_tree = 0``: N - 1 follower edges and 1 pin). The N(N-1) - (tree follower edges)
non-tree pairs are each an edge with probability ``density`` (with ``p_pin_tree = 0``:
follower edges = N - 1 + Binomial((N - 1)^2, density)); ``density = 1`` gives the complete
digraph, ``extra_pin = 1`` pins every follower. Uniforms are compared with the probabilities, so
for one key a larger ``density`` or ``extra_pin`` only adds edges (common random numbers).

Each structural coin is a float32 uniform with 23 random bits compared with the probability in
float32 (resolution 2^-23), so a draw is the same whatever the output dtype and
jax_enable_x64. Everything is a pure function of (key, static N): use ``jax.vmap`` over keys
``fold_in(root_key, run)``. The probabilities may be traced (vmapped over) too; they are checked
when concrete.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, ArrayLike, Float, PRNGKeyArray

from .._checks import check_int_at_least, concrete
from ..graph import leader_reaches_all as reachable
from .distributions import AbstractDistribution, Fixed, parse

__all__ = ["dropout", "graph_summary", "random_topology", "reachable"]


def _check_probability(field: str, value) -> None:
    v = concrete(value)
    if v is not None and not (v.ndim == 0 and np.isfinite(v) and 0 <= v <= 1):
        raise ValueError(f"{field} ({value!r}) must be a probability in [0, 1]")


def _uniforms(bits: Array) -> Array:
    """uint32 words -> float32 uniforms on [0, 1) with 23 random bits (jax.random.uniform's grid)."""
    return (bits >> 9).astype(jnp.float32) * jnp.float32(2.0**-23)


def _positive_weight(field: str, dist, dtype) -> AbstractDistribution:
    dist = parse(dist)
    low = dist.support()[0]
    if not float(np.asarray(low, dtype)) > 0:
        raise ValueError(f"random_topology: {field} {dist} can draw {low!r} (as {jnp.dtype(dtype)}); "
                         f"weights must be > 0 so that every tree edge is present (e.g. Uniform(0.5, 1.5))")
    return dist


def _arborescence(bits: Array, p_pin_tree) -> tuple[Array, Array]:
    """Boolean (tree_edge (N, N), tree_pin (N,)) of a random spanning arborescence (step 1) from
    uint32 words (3, N): order keys, parent choices, leader-parent coins."""
    n = bits.shape[1]
    perm = jnp.argsort(bits[0], stable=True)  # a tie (p < N^2 2^-33) keeps index order
    position = jnp.arange(n)
    parent = jnp.floor(_uniforms(bits[1]) * position.astype(jnp.float32)).astype(jnp.int32)
    parent_pos = jnp.minimum(parent, jnp.maximum(position - 1, 0))  # m uniform on 0..k-1
    from_leader = (_uniforms(bits[2]) < p_pin_tree) | (position == 0)
    edge = jnp.zeros((n, n), bool).at[perm, perm[parent_pos]].set(~from_leader)
    pin = jnp.zeros(n, bool).at[perm].set(from_leader)
    return edge, pin


UNIT_WEIGHT = Fixed(1.0)
"""The default edge and pinning weight (the paper's Definition 9 uses unit weights)."""


def random_topology(
    key: PRNGKeyArray,
    n: int,
    density: float,
    extra_pin: float,
    weight: AbstractDistribution = UNIT_WEIGHT,
    *,
    p_pin_tree: float = 0.0,
    pin_weight: AbstractDistribution | None = None,
    dtype=jnp.float32,
) -> tuple[Float[Array, "N N"], Float[Array, " N"]]:
    """(adjacency (N, N), pinning (N,)) of a random graph in which the leader reaches every
    follower (method in the module docstring). `n` is static; `density`, `extra_pin` and
    `p_pin_tree` are probabilities in [0, 1]; `weight` / `pin_weight` are distributions (or
    :func:`parse` specs) with positive support. Unit weights by default (the paper's Definition 9).

    Example::

        keys = jax.vmap(lambda i: jax.random.fold_in(root, i))(jnp.arange(256))
        a, b = jax.vmap(lambda k: random_topology(k, 4, 0.3, 0.1))(keys)   # (256, 4, 4), (256, 4)
    """
    check_int_at_least("random_topology: n (number of followers)", n, 1)
    for field, value in (("density", density), ("extra_pin", extra_pin), ("p_pin_tree", p_pin_tree)):
        _check_probability(f"random_topology: {field}", value)
    weight = _positive_weight("weight", weight, dtype)
    pin_weight = weight if pin_weight is None else _positive_weight("pin_weight", pin_weight, dtype)

    k_structure, k_edge_w, k_pin_w = jax.random.split(key, 3)
    # one uint32 word per structural choice: rows 0..N-1 edge coins, N extra-pin coins,
    # N+1..N+3 the tree (order keys, parents, leader coins); one threefry call, as each one
    # dominates the compile time on CPU
    bits = jax.random.bits(k_structure, (n + 4, n), jnp.uint32)
    u = _uniforms(bits[: n + 1])
    density, extra_pin, p_pin_tree = (jnp.asarray(p, jnp.float32) for p in (density, extra_pin, p_pin_tree))
    tree_edge, tree_pin = _arborescence(bits[n + 1 :], p_pin_tree)
    edge = tree_edge | ((u[:n] < density) & ~jnp.eye(n, dtype=bool))
    pin = tree_pin | (u[n] < extra_pin)
    adjacency = jnp.where(edge, weight.sample(k_edge_w, (n, n), dtype), 0)
    pinning = jnp.where(pin, pin_weight.sample(k_pin_w, (n,), dtype), 0)
    return adjacency.astype(dtype), pinning.astype(dtype)


def dropout(
    key: PRNGKeyArray,
    adjacency: Float[ArrayLike, "N N"],
    pinning: Float[ArrayLike, " N"],
    p: float,
    *,
    pin_p: float | None = None,
) -> tuple[Float[Array, "N N"], Float[Array, " N"]]:
    """Per-sample link dropout: each follower edge is removed independently with probability
    `p`, each leader link (pinning gain) with probability `pin_p` (default `p`; 0 keeps the
    pinning). Returns the masked (adjacency, pinning); the result may leave followers
    unreachable, which is the point: flag such runs with :func:`reachable` (status
    ``invalid_graph``) rather than raising."""
    _check_probability("dropout: p", p)
    pin_p = p if pin_p is None else pin_p
    _check_probability("dropout: pin_p", pin_p)
    adjacency, pinning = jnp.asarray(adjacency), jnp.asarray(pinning)
    n = pinning.shape[-1] if pinning.ndim else 0
    if pinning.shape != (n,) or adjacency.shape != (n, n):
        raise ValueError(f"dropout: needs one graph, adjacency (N, N) and pinning (N,), got "
                         f"{adjacency.shape} and {pinning.shape}; for a batch use jax.vmap over keys")
    u = _uniforms(jax.random.bits(key, (n + 1, n), jnp.uint32))  # rows 0..N-1 edges, N pins
    keep_edge = u[:n] >= jnp.asarray(p, jnp.float32)
    keep_pin = u[n] >= jnp.asarray(pin_p, jnp.float32)
    return jnp.where(keep_edge, adjacency, 0), jnp.where(keep_pin, pinning, 0)


def graph_summary(adjacency: Float[ArrayLike, "N N"], pinning: Float[ArrayLike, " N"]) -> dict:
    """numpy summary of one graph, for result tables: edges (follower edges a_ij > 0), pinned
    (followers with b_i > 0) and algebraic_connectivity = min Re eig(L + B) with
    L = diag(A 1) - A (> 0 iff the leader reaches every follower, ~0 otherwise)."""
    a, b = np.asarray(adjacency, dtype=np.float64), np.asarray(pinning, dtype=np.float64)
    if a.ndim != 2 or a.shape[0] != a.shape[1] or b.shape != a.shape[:1]:
        raise ValueError(f"graph_summary: needs adjacency (N, N) and pinning (N,), got {a.shape}, {b.shape}")
    m = np.diag(a.sum(1)) - a + np.diag(b)
    return dict(
        edges=int(np.count_nonzero(a > 0)),
        pinned=int(np.count_nonzero(b > 0)),
        algebraic_connectivity=float(np.min(np.linalg.eigvals(m).real)),
    )
