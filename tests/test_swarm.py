"""The swarm layout (``SimConfig(path='swarm')``, engine/swarm.py) against the independent numpy
oracle, against the 'elements' layout, and on what only it has (slot and overflow edge lists,
shared-graph row gathers, edges that do not fit).

Tolerances: the oracle comparisons use those of tests/test_engine_vs_oracle.py (float64, both
sides implement the same text up to reassociation, so they agree to rounding, which the
switched dynamics amplify over a few hundred samples to well below 1e-8; a semantic difference
shows as 1e-3 or more). The swarm layout adds a different summation order of the neighbour
terms (slots, then overflow edges) and different fused multiply-adds, both rounding.
"""

from __future__ import annotations

import dataclasses
import importlib

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from test_engine_vs_oracle import CASES as ENGINE_CASES
from test_engine_vs_oracle import _config as engine_config
from test_engine_vs_oracle import _team as engine_team
from test_graph import _reaches_all_numpy  # Warshall's closure, independent of the engine
from test_networked_engine_vs_oracle import CASES as NET_CASES
from test_networked_engine_vs_oracle import TRACE, _batch, _delay
from test_networked_engine_vs_oracle import _config as net_config

import mowr_jax as mj
from mowr_jax.controllers import protocol as mowr_jax_protocol
from mowr_jax.controllers.equivalent import control_input, desired_rate, sliding_variable
from mowr_jax.engine.simulate import simulate_chunk, swarm_layout
from mowr_jax.engine.status import Status
from mowr_jax.engine.swarm_graph import (
    graph_layout,
    in_degrees,
    overflow_edges,
    rounded_overflow,
    swarm_graph,
)
from mowr_jax.engine.team import broadcast_team, stack_teams
from mowr_jax.engine.team import take_teams as take
from mowr_jax.graph import Topology
from mowr_jax.network import LinkDelay
from mowr_jax.paper.examples import default_config
from mowr_jax.paper.swarm import swarm_team
from mowr_jax.randomize.graphs import random_topology
from mowr_jax.reference import simulate_numpy
from mowr_jax.reference.adapter import oracle_kwargs
from mowr_jax.switching import Tanh

SIM_MODULE = importlib.import_module("mowr_jax.engine.simulate")


def _assert_matches_oracle(result, ref, trace=True):
    np.testing.assert_array_equal(result.status, ref["status"])
    assert np.all(ref["status"] == 0), ref["status"]
    if trace:
        for key in TRACE:
            np.testing.assert_allclose(result.trace[key], ref[key], rtol=1e-8, atol=1e-10,
                                       err_msg=f"trajectory {key}")
    for metric, value in result.metrics.items():
        np.testing.assert_allclose(value, ref[metric], rtol=1e-8, atol=1e-12, err_msg=metric)


# Every controller, observer, model, feed and several solvers, in six cases.
SWARM_ENGINE_CASES = [c for c in ENGINE_CASES if (c.model, c.controller, c.solver) in {
    ("mecanum4", "paper_hosm", "euler"), ("mecanum4", "smc1", "euler"),
    ("mecanum4", "pid", "euler"), ("mecanum4_paper", "super_twisting", "rk4"),
    ("omni3", "twisting", "heun"), ("chain2", "linear_consensus", "heun")}]


def test_the_engine_cases_cover_every_component():
    cases = SWARM_ENGINE_CASES
    assert {c.controller for c in cases} == {c.controller for c in ENGINE_CASES}
    assert {c.observer for c in cases} == {c.observer for c in ENGINE_CASES}
    assert {c.model for c in cases} == {c.model for c in ENGINE_CASES}
    assert {c.feed for c in cases} == {c.feed for c in ENGINE_CASES}


@pytest.mark.parametrize("case", SWARM_ENGINE_CASES,
                         ids=lambda c: "-".join(str(v) for v in dataclasses.astuple(c)))
def test_swarm_matches_oracle(case):
    teams = stack_teams([engine_team(case, i) for i in range(3)])
    cfg = engine_config(case).replace(path="swarm")
    _assert_matches_oracle(mj.simulate(teams, cfg), simulate_numpy(**oracle_kwargs(teams, cfg)))


@pytest.mark.parametrize("name", ["combined-ex2", "combined-chain", "delay-ex2-linear",
                                  "faults-omni3", "sensor-ex1"])
def test_swarm_matches_oracle_with_networked_effects(name):
    kind, effects, limit, drops, steps = NET_CASES[name]
    teams = _batch(kind, effects, limit, drops)
    cfg = net_config(kind, steps).replace(path="swarm")
    _assert_matches_oracle(mj.simulate(teams, cfg), simulate_numpy(**oracle_kwargs(teams, cfg)))


def test_swarm_own_state_latency_matches_oracle():
    """The diagonal of the delays (each follower's own-state latency) is read by its own
    gather in the swarm layout."""
    teams = _batch("chain", (lambda t, i: _delay(t, i, diagonal=True),))
    cfg = net_config("chain", 150).replace(path="swarm")
    assert np.any(np.diagonal(np.asarray(teams.delay.samples), axis1=1, axis2=2) > 0)
    _assert_matches_oracle(mj.simulate(teams, cfg),
                           simulate_numpy(**oracle_kwargs(teams, cfg, record=False)),
                           trace=False)


# ----------------------------------------------------------------- swarm-sized random graphs
N_SWARM = 12


def _random_graph_batch(n_teams, n=N_SWARM, density=0.25, delays=False, dropout=False):
    """Example 2's robots, n followers, every team its own random graph (and its own random
    delays on every link, own-state latency and pin included, and link dropout)."""
    base = swarm_team(n, in_degree=2.0)
    teams = []
    for i in range(n_teams):
        a, b = random_topology(jax.random.PRNGKey(100 + i), n, density, 0.2)
        topo = Topology(np.asarray(a, float), np.asarray(b, float),
                        [0.0, 0.2, 0.4][i % 3] if dropout else 0.0, drops=dropout)
        team = eqx.tree_at(lambda t: t.topology, base, topo)
        team = eqx.tree_at(lambda t: t.seeds, team, jnp.asarray([3 * i + 1, 7 * i + 2],
                                                                jnp.uint32))
        if delays:
            rng = np.random.default_rng(40 + i)
            team = eqx.tree_at(lambda t: t.delay, team,
                               LinkDelay(rng.integers(0, 4, (n, n + 1)), max_delay=3),
                               is_leaf=lambda v: v is None)
        teams.append(team)
    return stack_teams(teams)


def _swarm_config(n_steps=150, dtype="float64", **changes):
    cfg = default_config(2, n_steps=n_steps, dtype=dtype)
    return cfg.replace(path="swarm", **changes)


@pytest.mark.parametrize("layout", ["split", "overflow_only", "slots_only"])
def test_random_graphs_with_delays_and_dropout_match_oracle(layout):
    """12 followers, every team its own random graph, delays and dropout probability: every
    edge in a slot (the default layout), every edge in the overflow list, or a split."""
    teams = _random_graph_batch(3, delays=True, dropout=True)
    cfg = _swarm_config(record_every=1, record_teams=(0, 1, 2))
    adjacency = np.asarray(teams.topology.adjacency)
    k_max = int(in_degrees(adjacency).max())
    half = k_max // 2
    chosen = {"split": (half, overflow_edges(adjacency, half), False),
              "overflow_only": (0, int(in_degrees(adjacency).sum(-1).max()), False),
              "slots_only": (k_max, 0, False)}[layout]
    if layout == "split":
        assert 0 < chosen[0] < k_max and chosen[1] > 0, chosen  # both parts are exercised
    else:
        assert swarm_layout(teams) == (*graph_layout(adjacency), False) == (k_max, 0, False)
    metrics, status, trace = simulate_chunk(teams, cfg, True, layout=chosen)
    result = mj.SimResult(metrics={k: np.asarray(v) for k, v in metrics.items()},
                          status=np.asarray(status),
                          trace={k: np.asarray(v) for k, v in trace.items()})
    _assert_matches_oracle(result, simulate_numpy(**oracle_kwargs(teams, cfg)))


def test_swarm_equals_elements_on_random_graphs():
    """The two fast layouts on the same 6-follower batch (random graphs per team, no delay):
    agree to rounding; statuses equal."""
    teams = _random_graph_batch(4, n=6, density=0.4)
    cfg = _swarm_config()
    swarm = mj.simulate(teams, cfg)
    elements = mj.simulate(teams, cfg.replace(path="elements"))
    np.testing.assert_array_equal(swarm.status, elements.status)
    for name in swarm.metrics:
        np.testing.assert_allclose(swarm.metrics[name], elements.metrics[name], rtol=1e-8,
                                   atol=1e-12, err_msg=name)


def test_shared_graph_row_gathers_equal_per_team_gathers_bit_for_bit():
    """A batch whose teams share one graph reads neighbours by whole-row gathers; the same
    batch through the per-team gathers gives the same bits (a gather copies, it rounds
    nothing)."""
    teams = broadcast_team(swarm_team(N_SWARM, in_degree=3.0), 64)
    teams = eqx.tree_at(lambda t: t.seeds, teams, jnp.stack(
        [jnp.arange(64, dtype=jnp.uint32), jnp.arange(64, dtype=jnp.uint32) + 9], axis=1))
    cfg = _swarm_config(n_steps=100, dtype="float32")
    k, e, shared = swarm_layout(teams)
    assert shared and e == 0
    rows = simulate_chunk(teams, cfg, layout=(k, 0, True))
    flat = simulate_chunk(teams, cfg, layout=(k, 0, False))
    for name in rows[0]:
        np.testing.assert_array_equal(rows[0][name], flat[0][name], err_msg=name)
    np.testing.assert_array_equal(rows[1], flat[1])


def test_a_shared_layout_ranks_team_0s_in_edges_once_and_keeps_each_teams_weights():
    """A shared layout ranks the in-edges of team 0 alone (one top_k of one (N, N) score, not
    one per team: O(N^2) a team before), and each team keeps its own edge weights and pins:
    teams with team 0's in-edges but other weights give the bits of the per-team layout, where
    every team ranks its own."""
    n, batch = 12, 8
    teams = broadcast_team(swarm_team(n, in_degree=3.0), batch)
    scale = 0.5 + jnp.arange(batch, dtype=float)[:, None, None] / batch  # other weights a team
    teams = eqx.tree_at(
        lambda t: (t.topology.adjacency, t.topology.pinning, t.seeds), teams,
        (teams.topology.adjacency * scale, teams.topology.pinning * scale[:, 0],
         jnp.stack([jnp.arange(batch, dtype=jnp.uint32)] * 2, axis=1)))
    k = swarm_layout(teams)[0]
    cfg = _swarm_config(n_steps=60, dtype="float64")
    jaxpr = jax.make_jaxpr(lambda t: simulate_chunk(t, cfg, layout=(k, 0, True)))(teams)
    ranks = [e for e in _all_eqns(jaxpr.jaxpr) if e.primitive.name == "top_k"]
    assert [tuple(e.invars[0].aval.shape) for e in ranks] == [(n, n)]
    per_team = jax.make_jaxpr(lambda t: simulate_chunk(t, cfg, layout=(k, 0, False)))(teams)
    assert [tuple(e.invars[0].aval.shape) for e in _all_eqns(per_team.jaxpr)
            if e.primitive.name == "top_k"] == [(batch, n, n)]
    shared = simulate_chunk(teams, cfg, layout=(k, 0, True))
    own = simulate_chunk(teams, cfg, layout=(k, 0, False))
    np.testing.assert_array_equal(shared[1], [Status.OK] * batch)
    np.testing.assert_array_equal(shared[1], own[1])
    for name in own[0]:
        np.testing.assert_array_equal(shared[0][name], own[0][name], err_msg=name)
    assert np.ptp(np.asarray(own[0]["iae"])) > 0  # the weights changed the runs


def test_reachability_from_the_slot_lists_is_the_dense_tests():
    """The swarm layout tests reachability on its slot lists and overflow edges (O(N K + E) a
    round, not O(N^2)): the verdict of a Warshall closure of the dense graph, for graphs that
    reach every follower and graphs that do not, with zero, negative and NaN weights, long
    chains, and the edges split between slots and the overflow list in four ways (no slots,
    1, 3, room for every in-edge). One batch a team size and split (vmap)."""
    rng = np.random.default_rng(7)
    # the Topology built inside the trace: a NaN weight is a run's invalid draw, which the
    # constructor refuses only from concrete input
    reach = jax.jit(jax.vmap(lambda a, b, k, e: swarm_graph(Topology(a, b), k, e)[0]
                             .leader_reaches_all(), in_axes=(0, 0, None, None)),
                    static_argnums=(2, 3))
    verdicts = []
    for n in (6, 13):
        cases = []
        for _ in range(60):
            a = np.where(rng.random((n, n)) < rng.uniform(0.03, 0.4),
                         rng.choice([0.7, 1.3, -0.5, np.nan], (n, n), p=[0.5, 0.3, 0.1, 0.1]),
                         0.0)
            b = np.where(rng.random(n) < 0.25,
                         rng.choice([1.0, -1.0, np.nan], n, p=[0.8, 0.1, 0.1]), 0.0)
            cases.append((a, b))
        chain = np.diag(np.ones(n - 1), 1)  # leader -> n-1 -> ... -> 0: n - 1 rounds
        cut = chain.copy()
        cut[0, 1] = 0.0
        cases += [(chain, np.eye(n)[n - 1]), (cut, np.eye(n)[n - 1])]
        a, b = (np.stack(x) for x in zip(*cases))
        expected = [_reaches_all_numpy(*case) for case in cases]
        verdicts += expected
        for k in (0, 1, 3, n - 1):
            e = rounded_overflow(overflow_edges(a, k))
            got = np.asarray(reach(jnp.asarray(a), jnp.asarray(b), k, e))
            np.testing.assert_array_equal(got, expected, err_msg=f"N = {n}, K = {k}, E = {e}")
    assert 0.2 < np.mean(verdicts) < 0.8  # both answers are exercised


def test_the_swarm_programs_reachability_loop_holds_no_n_by_n_array():
    """The swarm program's while loops (the reachability rounds) work on (N, K) slot lists, no
    (N, N) array: with the dense test each round was O(N^2) a team (0.06 s of a 256-team call
    at 300 followers)."""
    n = 23
    teams = _random_graph_batch(2, n=n, density=0.1)
    cfg = _swarm_config(n_steps=5)
    layout = swarm_layout(teams)
    jaxpr = jax.make_jaxpr(lambda t: simulate_chunk(t, cfg, layout=layout))(teams)
    loops = [e for e in _all_eqns(jaxpr.jaxpr) if e.primitive.name == "while"]
    assert loops
    for loop in loops:
        shapes = {tuple(v.aval.shape) for e in _all_eqns(loop.params["body_jaxpr"].jaxpr)
                  for v in e.outvars if hasattr(v.aval, "shape")}
        assert not any(s[-2:] == (n, n) for s in shapes), shapes


def _all_eqns(jaxpr):
    """Every equation of a jaxpr, those of its sub-jaxprs included."""
    for eqn in jaxpr.eqns:
        yield eqn
        for sub in jax.extend.core.jaxprs_in_params(eqn.params):
            yield from _all_eqns(sub)


def test_swarm_results_do_not_depend_on_the_chunk_size(monkeypatch):
    """float32, random graphs per team, two slots and the rest of the edges in the overflow
    list: chunks of 64 and of 192 teams give bit-identical results."""
    n_teams = 192
    keys = jax.vmap(lambda i: jax.random.fold_in(jax.random.PRNGKey(5), i))(jnp.arange(n_teams))
    a, b = jax.vmap(lambda key: random_topology(key, 10, 0.3, 0.1))(keys)
    base = broadcast_team(swarm_team(10, in_degree=2.0), n_teams)
    teams = eqx.tree_at(lambda t: (t.topology.adjacency, t.topology.pinning, t.seeds), base,
                        (jnp.asarray(a, float), jnp.asarray(b, float), jnp.stack(
                            [jnp.arange(n_teams, dtype=jnp.uint32),
                             jnp.arange(n_teams, dtype=jnp.uint32) * 3 + 1], axis=1)))
    cfg = _swarm_config(n_steps=100, dtype="float32")
    k, e, shared = swarm_layout(teams)
    assert not shared
    degrees = in_degrees(np.asarray(teams.topology.adjacency))
    overflow = int(np.maximum(degrees - 2, 0).sum(-1).max())
    assert overflow > 0
    monkeypatch.setattr(SIM_MODULE, "swarm_layout", lambda _: (2, overflow, False))
    small = mj.simulate(teams, cfg.replace(chunk_size=64))
    large = mj.simulate(teams, cfg.replace(chunk_size=192))
    for name in small.metrics:
        np.testing.assert_array_equal(small.metrics[name], large.metrics[name], err_msg=name)
    np.testing.assert_array_equal(small.status, large.status)


def test_xla_s_swarm_loop_gives_the_same_bits_in_chunks_of_any_size():
    """XLA's loop of the swarm layout (gradients, accelerators, no C++ compiler): 512 teams of
    12 followers (one sub-batch of 512 lanes) against chunks of 256 and 16. Its sums and
    maxima over the followers were XLA reductions, ordered and fused by the array's shape:
    after 3 samples half of the teams had a metric 1 ulp apart between chunks of 512 and 256
    teams. Trees of
    elementwise operations (engine/swarm.py, _tree): the same bits."""
    n_teams = 512
    keys = jax.vmap(lambda i: jax.random.fold_in(jax.random.PRNGKey(5), i))(jnp.arange(n_teams))
    a, b = jax.vmap(lambda key: random_topology(key, 12, 2.0 / 11, 0.05))(keys)
    base = broadcast_team(swarm_team(12, in_degree=3.0), n_teams)
    teams = eqx.tree_at(lambda t: (t.topology.adjacency, t.topology.pinning, t.seeds), base,
                        (jnp.asarray(a, jnp.float32), jnp.asarray(b, jnp.float32), jnp.stack(
                            [jnp.arange(n_teams, dtype=jnp.uint32),
                             jnp.arange(n_teams, dtype=jnp.uint32) * 3 + 1], axis=1)))
    cfg = _swarm_config(n_steps=3, dtype="float32", kernel="xla")
    whole = mj.simulate(teams, cfg.replace(chunk_size=512))
    for size in (256, 16):
        part = mj.simulate(teams, cfg.replace(chunk_size=size))
        for name in whole.metrics:
            np.testing.assert_array_equal(part.metrics[name], whole.metrics[name],
                                          err_msg=f"{name}, chunks of {size}")
    assert np.ptp(whole.metrics["peak_control"]) > 0


def test_edges_that_do_not_fit_the_layout_mark_the_team_invalid():
    """A layout too small for a team's in-edges, or a shared layout for teams with different
    graphs (a direct simulate_chunk call with a wrong layout), must not simulate another graph
    as if it were the team's: status invalid_graph. Teams whose graph fits run normally."""
    chain = np.diag(np.ones(4), -1)  # in-degree 1
    dense = chain.copy()
    dense[3, 0] = dense[3, 1] = 1.0  # follower 3: in-degree 3
    base = swarm_team(5, in_degree=1.0)
    pins = np.array([1.0, 0, 0, 0, 0])
    teams = stack_teams([eqx.tree_at(lambda t: t.topology, base, Topology(a, pins))
                         for a in (chain, dense)])
    cfg = _swarm_config(n_steps=50)
    status = np.asarray(simulate_chunk(teams, cfg, layout=(1, 1, False))[1])
    assert status[0] == Status.OK and status[1] == Status.INVALID_GRAPH
    status = np.asarray(simulate_chunk(teams, cfg, layout=(1, 2, False))[1])
    np.testing.assert_array_equal(status, [Status.OK, Status.OK])
    # a shared layout on teams with different graphs: team 0's lists would be wrong for team 1
    status = np.asarray(simulate_chunk(teams, cfg, layout=(3, 0, True))[1])
    np.testing.assert_array_equal(status, [Status.OK, Status.INVALID_GRAPH])
    same = stack_teams([take(teams, 1)] * 2)
    np.testing.assert_array_equal(np.asarray(simulate_chunk(same, cfg, layout=(3, 0, True))[1]),
                                  [Status.OK, Status.OK])


def test_swarm_flags_unreachable_graphs_and_invalid_draws():
    teams = _random_graph_batch(3)
    pinning = teams.topology.pinning.at[1].set(0.0)  # team 1: nobody hears the leader
    x0 = teams.x0.at[2, 0, 0, 0].set(jnp.nan)  # team 2: a NaN initial state
    bad = eqx.tree_at(lambda t: (t.topology.pinning, t.x0), teams, (pinning, x0))
    cfg = _swarm_config(n_steps=50)
    swarm = mj.simulate(bad, cfg, invalid="status")
    np.testing.assert_array_equal(swarm.status, [Status.OK, Status.INVALID_GRAPH,
                                                 Status.INVALID_PARAMETERS])
    assert np.isfinite(swarm.metrics["iae"][0])


def test_swarm_gradient_matches_central_differences():
    """jax.grad through the swarm layout (gathers, scatter-adds and agent reductions
    differentiate as ordinary JAX), against central differences of the same forward program
    with tanh switching (float64, h = 1e-6 relative: truncation O(h^2) ~ 1e-12, round-off
    ~1e-16 / h ~ 1e-10; 1e-6 relative leaves room for the conditioning of a 40-sample run)."""
    teams = _random_graph_batch(2, n=6, density=0.3)
    teams = eqx.tree_at(lambda t: t.controller.switching, teams,
                        broadcast_team(Tanh(0.05), 2))
    cfg = _swarm_config(n_steps=40)
    layout = swarm_layout(teams)

    @jax.jit
    def loss(k1):
        t = eqx.tree_at(lambda t: t.controller.k1, teams, jnp.broadcast_to(k1, (2,)))
        m = simulate_chunk(t, cfg, False, "swarm", layout=layout)[0]
        return jnp.mean(m["iae"]) + 1e-4 * jnp.mean(m["control_energy"])

    k1, h = 2.0, 2e-6
    grad = float(jax.grad(loss)(jnp.asarray(k1)))
    central = (float(loss(jnp.asarray(k1 + h))) - float(loss(jnp.asarray(k1 - h)))) / (2 * h)
    assert np.isfinite(grad) and grad != 0
    np.testing.assert_allclose(grad, central, rtol=1e-6)


def test_swarm_refuses_gains_it_cannot_place():
    """With N = C = 3 a gain of shape (3,) could be per follower or per channel: the swarm
    layout says so and names the way out instead of guessing."""
    team = swarm_team(3, in_degree=2.0)  # Mecanum robots: C = 3
    team = eqx.tree_at(lambda t: t.controller.k1, team, jnp.asarray([1.0, 2.0, 3.0]))
    with pytest.raises(ValueError, match=r"controller\.k1.*path='elements'"):
        mj.simulate(broadcast_team(team, 2), _swarm_config(n_steps=10))


def test_the_traced_step_does_not_grow_with_the_team(monkeypatch):
    """The point of the layout: the traced step of 100 followers has as many equations as that
    of 10 (it is the step of one representative follower)."""
    from mowr_jax.engine import swarm as swarm_module

    real = swarm_module.scalarize
    count = {}

    def counting(fun, *args, handlers=None):
        count[len(args)] = len(jax.make_jaxpr(fun)(*args).jaxpr.eqns)
        return real(fun, *args, handlers=handlers)

    monkeypatch.setattr(swarm_module, "scalarize", counting)
    cfg = _swarm_config(n_steps=10, dtype="float32")
    layout = (3, 16, False)  # the same graph layout for both sizes
    sizes = []
    for n in (10, 100):
        teams = broadcast_team(swarm_team(n, in_degree=3.0), 2)
        jax.eval_shape(lambda t: simulate_chunk.__wrapped__(t, cfg, layout=layout), teams)
        sizes.append(count[3])  # the step (prepared, carry, k)
    assert sizes[0] == sizes[1], sizes


# ------------------------------------------------------------ the swarm_scale study's graphs
@pytest.mark.parametrize("n", [10, 100])
def test_graph_in_degree_gives_that_mean_in_degree_at_every_team_size(n):
    """RandomGraph(in_degree=d): the tree gives N - 1 edges and each of the (N - 1)^2 other
    ordered pairs is an edge with probability (d - 1) / (N - 1), so the expected mean
    in-degree is d (N - 1) / N exactly; the mean over 200 graphs lies within 5 standard errors
    of it (binomial count of the extra edges)."""
    from mowr_jax.randomize.distributions import Fixed
    from mowr_jax.studies.builtin_factors import RandomGraph

    d, graphs = 3.0, 200
    team = swarm_team(n, in_degree=2.0)
    factor = RandomGraph(in_degree=Fixed(d))
    keys = jax.vmap(lambda i: jax.random.fold_in(jax.random.PRNGKey(9), i))(jnp.arange(graphs))
    drawn, recorded = jax.vmap(lambda k: factor.sample(k, team))(keys)
    means = in_degrees(np.asarray(drawn.topology.adjacency)).mean(-1)
    p = (d - 1) / (n - 1)
    sigma = np.sqrt((n - 1) ** 2 * p * (1 - p)) / n / np.sqrt(graphs)
    assert abs(means.mean() - d * (n - 1) / n) < 5 * sigma, (means.mean(), sigma)
    np.testing.assert_allclose(np.asarray(recorded["graph_in_degree"]), d)
    np.testing.assert_allclose(np.asarray(recorded["graph_density"]), p, rtol=1e-6)


def test_graph_in_degree_is_refused_below_one_and_next_to_graph_density():
    from mowr_jax.randomize.distributions import Uniform
    from mowr_jax.studies.builtin_factors import factors_from_spec

    with pytest.raises(ValueError, match=r"graph_in_degree.*below 1"):
        factors_from_spec({"graph_in_degree": Uniform(0.5, 3.0)})
    with pytest.raises(ValueError, match="give one"):
        factors_from_spec({"graph_in_degree": Uniform(1.0, 3.0),
                           "graph_density": Uniform(0.0, 0.5)})


def test_swarm_scale_study_runs_its_large_cells_in_the_swarm_layout(tmp_path, monkeypatch):
    """The shipped study, shrunk (2 runs per cell, 3 and 30 followers, 20 samples): the
    30-follower cells take the swarm layout (path='auto'), every run has its own graph of the
    drawn mean in-degree, and every run is ok."""
    from mowr_jax.studies import load_study
    from mowr_jax.studies.runner import run_study
    from mowr_jax.studies.table import read_table

    paths = []
    real = SIM_MODULE._run_swarm

    def spy(teams, *args, **kwargs):
        paths.append(int(teams.x0.shape[1]))
        return real(teams, *args, **kwargs)

    monkeypatch.setattr(SIM_MODULE, "_run_swarm", spy)
    study = dataclasses.replace(load_study("swarm_scale"), teams_per_cell=2, horizon=0.02,
                                grid={"example": (2,), "scenario": ("noise_disturbance",),
                                      "controller": ("paper_hosm",), "n_followers": (3, 30)})
    table, _ = read_table(run_study(study, str(tmp_path), quiet=True))
    assert set(paths) == {30}
    assert (table.status == "ok").all() and len(table) == 4
    assert table.graph_in_degree.between(2.0, 4.0).all()
    big = table[table.n_followers == 30]
    assert big.graph_edges.nunique() == 2 or big.graph_density.nunique() == 2


def test_sub_batches_are_cache_sized_on_cpu_and_whole_chunks_on_accelerators():
    from mowr_jax.engine.simulate import LANE_MULTIPLE, swarm_sub_batch

    assert swarm_sub_batch(100, 1024, "cpu") == 64
    assert swarm_sub_batch(30, 1024, "cpu") == 256
    assert swarm_sub_batch(100, 64, "cpu") == 64  # a chunk that is one sub-batch
    assert swarm_sub_batch(30, 320, "cpu") % LANE_MULTIPLE == 0
    assert 320 % swarm_sub_batch(30, 320, "cpu") == 0
    for platform in ("gpu", "cuda", "tpu"):
        assert swarm_sub_batch(100, 1024, platform) == 1024


SWARM_STUDY = '''
from mowr_jax.randomize.distributions import Uniform
from mowr_jax.studies import Study

STUDY = Study(name="my_swarm", description="a user's 24-follower study",
              grid={"example": (2,), "controller": ("super_twisting",), "n_followers": (24,)},
              random={"graph_in_degree": Uniform(2.0, 4.0), "noise_scale": Uniform(0.5, 1.5)},
              teams_per_cell=3, horizon=0.03)
'''


def test_a_user_swarm_study_gives_the_same_table_on_one_and_two_devices(tmp_path):
    """A study file of the user's own, 24 followers (swarm layout), from the command line in a
    fresh process: one device and two devices give bit-identical tables (each run's result
    depends only on its own numbers and key)."""
    import os
    import subprocess
    import sys

    from mowr_jax.studies.table import read_table

    path = tmp_path / "my_swarm.py"
    path.write_text(SWARM_STUDY)
    tables = []
    for devices in (1, 2):
        out = tmp_path / f"out{devices}"
        done = subprocess.run([sys.executable, "-m", "mowr_jax.cli", "run", str(path), "--out",
                               str(out), "--quiet", "--devices", str(devices)],
                              capture_output=True, text=True, timeout=600,
                              env={**os.environ, "XLA_FLAGS": ""}, cwd=tmp_path)
        assert done.returncode == 0, done.stderr[-2000:]
        tables.append(read_table(str(out))[0])
    a, b = tables
    assert len(a) == 3 and (a.status == "ok").all()
    for column in a.columns:
        np.testing.assert_array_equal(a[column].to_numpy(), b[column].to_numpy(), err_msg=column)


class _ReadsRows(mowr_jax_protocol.AbstractProtocol):
    """A protocol of a user's that reads the graph itself (not link aware)."""

    name = "reads_rows"
    gain_names = ()
    colour = "k"

    def initial_state(self, inbox):
        return ()

    def step(self, state, inbox, nominal, Ts, k):
        z, _ = sliding_variable(inbox.graph.neighbourhood_error(inbox.xi, inbox.x0),
                                inbox.surface)
        w = desired_rate(inbox.graph, inbox.w_prev, inbox.r, jnp.zeros_like(z), 5.0 * z)
        return mowr_jax_protocol.Outbox(u=control_input(nominal, inbox.xi, w), w=w, z=z), state


def test_a_protocol_that_is_not_link_aware_stays_in_the_elements_layout():
    """auto keeps a 12-follower team of a non-link-aware protocol in the elements layout (the
    swarm layout's graph is read through the Inbox only); path='swarm' refuses it by name
    before compiling."""
    from mowr_jax.engine.config import SWARM_FROM_FOLLOWERS, resolve_path

    teams = _random_graph_batch(2)
    teams = eqx.tree_at(lambda t: t.controller, teams, _ReadsRows())
    n = teams.x0.shape[1]
    assert n >= SWARM_FROM_FOLLOWERS
    assert resolve_path("auto", n, teams.controller) == "elements"  # what simulate() runs
    assert resolve_path("auto", n, swarm_team(n).controller) == "swarm"
    with pytest.raises(ValueError, match="'reads_rows' is not"):
        mj.simulate(teams, _swarm_config(n_steps=20))


def test_layout_for_grows_only_when_a_batch_needs_more_room():
    """The static layout that tuning, worst-case search and gradients pass to simulate_chunk:
    None outside the swarm layout; a batch that fits the previous layout keeps it (no
    recompile); one that does not gets as many slots as its largest in-degree (every edge in
    a slot, no overflow edge)."""
    from mowr_jax.engine.simulate import layout_fits, layout_for

    cfg = _swarm_config(n_steps=10).replace(path="auto")
    assert layout_for(broadcast_team(swarm_team(3, in_degree=2.0), 2), cfg) is None
    first = _random_graph_batch(3, density=0.1)
    layout = layout_for(first, cfg)
    assert layout == swarm_layout(first) and layout_fits(layout, first)
    assert layout_for(first, cfg, layout) is layout
    denser = _random_graph_batch(3, density=0.6)
    assert not layout_fits(layout, denser)
    grown = layout_for(denser, cfg, layout)
    assert grown[0] == int(in_degrees(np.asarray(denser.topology.adjacency)).max()) > \
        layout[0] and grown[1] == layout[1] == 0 and not grown[2]
    assert layout_fits(grown, denser) and layout_fits(grown, first)
    shared = broadcast_team(swarm_team(12, in_degree=3.0), 2)
    assert layout_for(shared, cfg)[2] and not layout_fits((12, 0, True), first)


def test_a_study_of_random_graphs_gives_the_same_table_in_chunks_of_any_size(tmp_path):
    """12 followers, every run its own random graph, in chunks of 16 and of 5 (the last one a
    single run, a batch with one graph: the shared layout). The layout was chosen per chunk
    (the split into slots and overflow edges that minimised the chunk's cost), so a run's
    neighbour sums were rounded differently in another chunk (metrics up to 1e-3 apart, in
    a user's study). Every edge in a slot: the same table."""
    import pandas as pd

    from mowr_jax.randomize.distributions import Uniform
    from mowr_jax.studies import RandomGraph, Study, read_table, run_study

    study = Study(name="graphs", description="d",
                  grid={"example": (2,), "controller": ("super_twisting",),
                        "n_followers": (12,)},
                  random=[RandomGraph(in_degree=Uniform(2.0, 4.0))], teams_per_cell=16,
                  horizon=0.3)
    tables = [read_table(run_study(study, str(tmp_path / f"c{size}"), chunk_size=size,
                                   quiet=True))[0] for size in (16, 5)]
    degrees = tables[0].graph_in_degree
    assert degrees.min() < 3.0 < degrees.max() and (tables[0].status == "ok").all()
    pd.testing.assert_frame_equal(tables[0], tables[1])


def _ranking_oracle(adjacency: np.ndarray, count: int):
    """Follower i's in-neighbours j != i with a_ij != 0 in increasing j, then its other
    followers in increasing j; the first count of them, and which are in-edges (numpy)."""
    n = adjacency.shape[0]
    order, used = [], []
    for i in range(n):
        real = [j for j in range(n) if j != i and adjacency[i, j] != 0]
        rest = [j for j in range(n) if j not in real]
        row = (real + rest)[:count]
        order.append(row)
        used.append([k < len(real) for k in range(len(row))])
    return np.array(order, dtype=int).reshape(n, -1), np.array(used, bool).reshape(n, -1)


@pytest.mark.parametrize("n, density", [(1, 0.0), (6, 0.5), (40, 0.1), (40, 0.0)])
def test_edge_placement_puts_each_followers_in_edges_in_index_order(n, density):
    """The slots of the default layout (every edge in a slot) and of an explicit one with
    overflow edges, against a numpy ranking: a follower's in-edges in increasing source index
    (the order in which the dense Topology adds them), then itself at weight 0; the edges that
    do not fit counted as lost. A self-loop is not an edge. No sort in the default layout's
    program (a top-k: XLA's CPU sort of the (B, N, N) rows was 1.65 s of a 256-team chunk at
    300 followers)."""
    from mowr_jax.engine.swarm_graph import place_edges, swarm_graph

    rng = np.random.default_rng(n)
    a = np.where(rng.random((n, n)) < density, rng.uniform(0.5, 2.0, (n, n)), 0.0)
    a[0, 0] = 1.0  # a self-loop, ignored
    degree = (a != 0).sum(1) - (np.diag(a) != 0)
    k_max = int(degree.max())
    for slots in sorted({0, 1, k_max, n}):
        order, used = _ranking_oracle(a, slots)
        placed = jax.jit(place_edges, static_argnums=(1, 2))(jnp.asarray(a), slots, 0)
        np.testing.assert_array_equal(np.asarray(placed.order), order)
        np.testing.assert_array_equal(np.asarray(placed.slot_used), used)
        assert int(placed.lost) == int(np.maximum(degree - slots, 0).sum())
        topo = Topology(a * (1 - np.eye(n)) if n > 1 else np.zeros((1, 1)), np.ones(n))
        graph, _ = swarm_graph(topo, slots, 0)
        own = np.arange(n)[:, None]
        np.testing.assert_array_equal(np.asarray(graph.neighbours), np.where(used, order, own))
        np.testing.assert_array_equal(np.asarray(graph.weights),
                                      np.where(used, np.take_along_axis(a, order, 1), 0.0))
    jaxpr = str(jax.make_jaxpr(lambda x: place_edges(x, k_max, 0))(jnp.asarray(a)))
    assert " sort" not in jaxpr and "top_k" in jaxpr or k_max == 0
    if n > 2 and k_max > 1:  # overflow edges: those beyond the slots, row by row
        slots, overflow = 1, int(np.maximum(degree - 1, 0).sum())
        placed = place_edges(jnp.asarray(a), slots, overflow)
        order, used = _ranking_oracle(a, n)
        expected = [(i, order[i, k]) for i in range(n) for k in range(slots, n) if used[i, k]]
        got = list(zip(np.asarray(placed.overflow_receiver).tolist(),
                       np.asarray(placed.overflow_source).tolist()))
        assert got == expected and int(placed.lost) == 0
