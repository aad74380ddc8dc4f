"""Example 2's Mecanum robots in a team of N followers on a sparse random graph (swarm sizes).

The paper's teams have 2-3 followers; consensus robustness is studied on 10-100. ``swarm_team``
keeps everything of Example 2 (model, gains, observer, noise, disturbance, leader) and changes
the team: N followers with initial states spread like the paper's (examples.example_spec), on a
random graph in which the leader reaches every follower (randomize.graphs.random_topology: a
random spanning tree, plus each other ordered pair j -> i with probability
(in_degree - 1) / (N - 1), so a follower hears about ``in_degree`` others on average; the
tree's root is the one pinned follower). ``mowr-jax bench --followers N`` uses it.
"""

from __future__ import annotations

import equinox as eqx
import jax
import numpy as np

from ..graph import Topology
from ..randomize.graphs import random_topology
from .examples import build_team, example_spec


def sparse_graph(n: int, in_degree: float = 3.0, seed: int = 0) -> Topology:
    """A random graph of n followers, leader-rooted spanning tree plus extra edges, with about
    ``in_degree`` follower in-edges per follower (exactly n - 1 tree edges and one pin)."""
    if not (isinstance(n, int) and n >= 1):
        raise ValueError(f"swarm: the number of followers must be an integer >= 1, got {n!r}")
    if not 1 <= in_degree <= max(n - 1, 1):
        raise ValueError(f"swarm: in_degree must be in [1, N - 1] = [1, {max(n - 1, 1)}] for "
                         f"N = {n} followers, got {in_degree}")
    density = 0.0 if n == 1 else (in_degree - 1.0) / (n - 1.0)
    a, b = random_topology(jax.random.PRNGKey(seed), n, density, 0.0)
    return Topology(np.asarray(a, dtype=float), np.asarray(b, dtype=float))


def swarm_team(n: int, *, in_degree: float = 3.0, graph_seed: int = 0,
               scenario: str = "noise_disturbance", controller: str = "paper_hosm"):
    """Example 2 (Mecanum robots, ``scenario``, ``controller``) with n followers on
    :func:`sparse_graph` (n, in_degree, graph_seed)."""
    team = build_team(example_spec(2, scenario, controller, n_followers=n))
    return eqx.tree_at(lambda t: t.topology, team, sparse_graph(n, in_degree, graph_seed))
