"""The swarm layout's native kernel (engine/native_swarm.py, native_swarm_codegen.py).

The oracle comparisons of tests/test_swarm.py run on it (it is the default on the CPU); here it
is checked against the swarm layout's own XLA loop, on what only it has (levels, whole-row and
per-lane gathers, edge sums, a second carry), and on its fallbacks.

Tolerance of the loop comparisons (float64): the two loops compute the same operations; they
differ in FMA contractions and in the order of the sums over followers (XLA's reduction tree
against a sum in follower order), roundings of ~1e-16 that the sliding-mode loop amplifies over
150 samples to ~1e-13 on these metrics (measured: at most 3e-15 relative); a wrong neighbour,
delay or edge shows as 1e-3 or more.
"""

from __future__ import annotations

import warnings

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from test_swarm import N_SWARM, _random_graph_batch, _swarm_config

import mowr_jax as mj
from mowr_jax.commands.bench_cmd import with_neutral_effects
from mowr_jax.engine import native, native_build, native_swarm, native_swarm_codegen, simulate_chunk
from mowr_jax.engine.simulate import swarm_layout
from mowr_jax.engine.swarm_graph import in_degrees, overflow_edges, rounded_overflow
from mowr_jax.engine.team import broadcast_team
from mowr_jax.paper.swarm import swarm_team

RTOL, ATOL = 1e-9, 1e-12


def _agree(a, b, trace=False):
    np.testing.assert_array_equal(np.asarray(a[1]), np.asarray(b[1]))
    for name in a[0]:
        np.testing.assert_allclose(np.asarray(a[0][name], float), np.asarray(b[0][name], float),
                                   rtol=RTOL, atol=ATOL, err_msg=name)
    if trace:
        for name in a[2]:
            np.testing.assert_allclose(np.asarray(a[2][name], float),
                                       np.asarray(b[2][name], float), rtol=RTOL, atol=1e-10,
                                       err_msg=name)


def _both(teams, cfg, **kw):
    return (simulate_chunk(teams, cfg.replace(kernel="native"), **kw),
            simulate_chunk(teams, cfg.replace(kernel="xla"), **kw))


def _shared_batch(n_teams, n=N_SWARM, in_degree=3.0):
    teams = broadcast_team(swarm_team(n, in_degree=in_degree), n_teams)
    seeds = jnp.arange(n_teams, dtype=jnp.uint32)
    return eqx.tree_at(lambda t: t.seeds, teams, jnp.stack([seeds, seeds * 5 + 3], axis=1))


def test_the_swarm_layout_runs_the_native_kernel_by_default(monkeypatch):
    built = []
    real = native_swarm.build
    monkeypatch.setattr(native_swarm, "build", lambda *a, **k: built.append(1) or real(*a, **k))
    teams = _shared_batch(16, n=4)
    cfg = _swarm_config(n_steps=20)
    assert cfg.kernel == "auto"
    jax.block_until_ready(simulate_chunk(teams, cfg, layout=swarm_layout(teams)))
    assert built, "the native swarm kernel was not built"


@pytest.mark.parametrize("layout", ["split", "overflow_only", "slots_only"])
def test_native_and_xla_swarm_loops_agree_with_delays_and_dropout(layout):
    """Per-team random graphs, random delays on every link (gathers from a history of 4
    samples), dropout: in-edge slots, overflow edges (edge gathers and edge sums) or both;
    recorded trajectories included."""
    teams = _random_graph_batch(5, delays=True, dropout=True)
    adjacency = np.asarray(teams.topology.adjacency)
    half = int(in_degrees(adjacency).max()) // 2
    chosen = {"split": (half, rounded_overflow(overflow_edges(adjacency, half)), False),
              "overflow_only": (0, int(in_degrees(adjacency).sum(-1).max()), False),
              "slots_only": (int(in_degrees(adjacency).max()), 0, False)}[layout]
    cfg = _swarm_config(record_every=5)
    native_run, xla_run = _both(teams, cfg, record=True, layout=chosen)
    _agree(native_run, xla_run, trace=True)


def test_native_and_xla_swarm_loops_agree_on_a_shared_graph():
    """One graph for every team: whole-row gathers."""
    teams = _shared_batch(24)
    layout = swarm_layout(teams)
    assert layout[2]
    _agree(*_both(teams, _swarm_config(), layout=layout))


@pytest.mark.parametrize("dtype", ["float32", "float64"])
def test_native_swarm_results_do_not_depend_on_the_block_width(monkeypatch, dtype):
    """Per-team graphs with slots and overflow edges, delays and dropout: this CPU's kernel
    (its gather instructions: AVX-512's or AVX2's) and one built for 16-byte registers (the
    portable lane loops for every gather and edge sum, narrower blocks, other padding) give the
    same bits (both without FMA contraction, whose choices can depend on the vector width:
    test_native.py's test of the block width)."""
    monkeypatch.setenv(native_build.FLAGS_ENV, "-ffp-contract=off")
    teams = _random_graph_batch(11, delays=True, dropout=True)
    adjacency = np.asarray(teams.topology.adjacency)
    layout = (2, int(in_degrees(adjacency).sum(-1).max()), False)  # slots and overflow edges
    cfg = _swarm_config(n_steps=60, dtype=dtype, kernel="native")
    native_width = simulate_chunk(teams, cfg, layout=layout)
    lanes = native.last_kernel["lanes"]
    monkeypatch.setattr(native_build, "vector_bytes", lambda: 16)
    jax.clear_caches()  # the width is baked into the compiled call
    narrow = simulate_chunk(teams, cfg, layout=layout)
    assert native.last_kernel["lanes"] == (4 if dtype == "float32" else 2) < lanes
    np.testing.assert_array_equal(np.asarray(narrow[1]), np.asarray(native_width[1]))
    for name in narrow[0]:
        np.testing.assert_array_equal(np.asarray(narrow[0][name]), np.asarray(native_width[0][name]),
                                      err_msg=name)


def test_native_swarm_results_do_not_depend_on_the_threads(monkeypatch):
    """80 teams (5 blocks of 16 with AVX-512, 10 of 8 with AVX2) on 1, 2 and 3 threads (uneven
    splits): bit-identical."""
    teams = _random_graph_batch(80, n=6, density=0.4)
    cfg = _swarm_config(n_steps=60, dtype="float32")
    layout = swarm_layout(teams)
    outs = []
    for count in (1, 2, 3):
        monkeypatch.setattr(native, "threads", lambda n=count: n)
        jax.clear_caches()  # the thread count is an attribute of the compiled call
        outs.append(simulate_chunk(teams, cfg.replace(kernel="native"), layout=layout))
    for other in outs[1:]:
        np.testing.assert_array_equal(np.asarray(other[1]), np.asarray(outs[0][1]))
        for name in other[0]:
            np.testing.assert_array_equal(np.asarray(other[0][name]),
                                          np.asarray(outs[0][0][name]), err_msg=name)


def test_native_swarm_gradients_are_the_xla_loops():
    """Derivatives come from the XLA loop (the custom_jvp of engine/native.py): the gradient of
    a metric through the native kernel is the XLA loop's, bit for bit."""
    teams = _random_graph_batch(3, n=5, density=0.5)
    cfg = _swarm_config(n_steps=40)
    layout = swarm_layout(teams)

    def loss(scale, kernel):
        scaled = eqx.tree_at(lambda t: t.x0, teams, teams.x0 * scale)
        metrics = simulate_chunk(scaled, cfg.replace(kernel=kernel), layout=layout)[0]
        return jnp.sum(metrics["iae"])

    a = jax.grad(loss)(1.1, "native")
    b = jax.grad(loss)(1.1, "xla")
    assert np.isfinite(a) and a != 0
    np.testing.assert_array_equal(a, b)


def _kernel_source(monkeypatch, teams, cfg, layout):
    """The generated source and operation count of a swarm config, traced only (the library is
    not compiled, the program not run)."""
    sources = []
    monkeypatch.setattr(native_build, "load_kernel",
                        lambda source, symbol, **kw: sources.append(source) or 0)
    simulate_chunk.lower(teams, cfg.replace(kernel="native"), layout=layout)
    return sources[-1], dict(native.last_kernel["operations"])


def test_the_swarm_kernel_does_not_grow_with_the_team(monkeypatch):
    """The same slots at 8 and at 40 followers: the same source but for N itself, and a count
    of operations per team-step that grows by the same amount per follower."""
    counts, sources = {}, {}
    for n in (8, 24, 40):
        teams = _shared_batch(16, n=n, in_degree=2.0)
        layout = (int(in_degrees(np.asarray(teams.topology.adjacency)).max()), 0, True)
        layout = (6, 0, True) if layout[0] <= 6 else pytest.fail(f"in-degree {layout[0]}")
        sources[n], ops = _kernel_source(monkeypatch, teams, _swarm_config(n_steps=10), layout)
        counts[n] = ops["per_sample"]
    assert len(sources[8].splitlines()) == len(sources[40].splitlines())
    assert counts[40] - counts[24] == counts[24] - counts[8] > 0


def test_the_swarm_kernel_does_not_grow_with_the_overflow_edges(monkeypatch):
    """The edge loop: 12 and 36 overflow edges give the same source but for E itself, and an
    operation count that grows by the same amount per edge; unrolled (EDGE_LOOP off), the
    source grows with E."""
    teams = _random_graph_batch(4, delays=True, dropout=True)
    cfg = _swarm_config(n_steps=10)
    sources, counts = {}, {}
    for loop in (True, False):
        monkeypatch.setattr(native_swarm, "EDGE_LOOP", loop)
        jax.clear_caches()  # the same static arguments: trace again
        for edges in (12, 24, 36):
            sources[loop, edges], ops = _kernel_source(monkeypatch, teams, cfg,
                                                       (6, edges, False))
            counts[loop, edges] = ops["per_sample"]
    loop_lines = {e: len(sources[True, e].splitlines()) for e in (12, 24, 36)}
    assert loop_lines[12] == loop_lines[36], loop_lines
    assert sources[True, 12].count("for (int e = 0; e < 12; ++e)") >= 2
    assert len(sources[False, 36]) > 2 * len(sources[True, 36])
    assert counts[True, 36] - counts[True, 24] == counts[True, 24] - counts[True, 12] > 0
    assert all(counts[True, e] == counts[False, e] for e in (12, 24, 36)), counts


@pytest.mark.parametrize("dtype", ["float32", "float64"])
def test_the_edge_loop_gives_the_bits_of_the_unrolled_edges(monkeypatch, dtype):
    """Per-team graphs in 2 slots plus overflow edges (unused entries included), delays (edge
    gathers from the history) and dropout (a random draw per edge and sample), trajectories
    recorded: the kernel that loops over the edges and the one that repeats their code per
    edge compute the same operations in the same order, so every bit agrees (both without FMA
    contraction, whose choices GCC may make differently in a loop body and in straight-line
    code). Six followers and 8 overflow edges: the unrolled kernel's C++ grows with the edges
    (12 followers, 44 edges: 26 s to compile)."""
    monkeypatch.setenv(native_build.FLAGS_ENV, "-ffp-contract=off")
    teams = _random_graph_batch(11, n=6, density=0.4, delays=True, dropout=True)
    adjacency = np.asarray(teams.topology.adjacency)
    layout = (2, rounded_overflow(overflow_edges(adjacency, 2)), False)
    assert 0 < overflow_edges(adjacency, 2) < layout[1], layout  # used and unused entries
    cfg = _swarm_config(n_steps=60, dtype=dtype, kernel="native", record_every=5)
    runs, kernels = {}, {}
    for loop in (True, False):
        monkeypatch.setattr(native_swarm, "EDGE_LOOP", loop)
        jax.clear_caches()
        runs[loop] = simulate_chunk(teams, cfg, record=True, layout=layout)
        kernels[loop] = native.last_kernel["id"]
    assert kernels[True] != kernels[False]  # two different kernels ran
    looped, unrolled = runs[True], runs[False]
    np.testing.assert_array_equal(np.asarray(looped[1]), np.asarray(unrolled[1]))
    for part in (0, 2):
        for name in looped[part]:
            np.testing.assert_array_equal(np.asarray(looped[part][name]),
                                          np.asarray(unrolled[part][name]), err_msg=name)


@pytest.mark.parametrize("formation", [False, True])
def test_a_delayed_read_is_one_gather_with_the_bits_of_the_select_chain(monkeypatch, formation):
    """Per-team graphs with a random delay on every link (each lane its own lag): every read of
    the history is one gather at the element of its lane's own table, where the select chain
    gathered from all H tables and kept one (100 followers, delays of up to 5 samples: 1.9x
    the speed). The same element, so the same bits, recorded trajectories included. With a
    formation offset the newest table is a value of the step (x_i - c_i, in the held values'
    arena) and the older ones are the carry's: the tables span two arenas, addressed from the
    block's start."""
    teams = _random_graph_batch(11, delays=True, dropout=True)
    if formation:
        teams = with_neutral_effects(teams, (("offset", None),))
    adjacency = np.asarray(teams.topology.adjacency)
    layout = (2, rounded_overflow(overflow_edges(adjacency, 2)), False)  # slots and edges
    cfg = _swarm_config(n_steps=60, kernel="native", record_every=5)
    real = native_build.load_kernel
    built = []
    monkeypatch.setattr(native_build, "load_kernel", lambda source, symbol, **kw: (
        built.append(source) or real(source, symbol, **kw)))
    runs, sources = {}, {}
    for one in (True, False):
        monkeypatch.setattr(native_swarm_codegen, "DELAYED_READ_ONE_GATHER", one)
        jax.clear_caches()
        runs[one] = simulate_chunk(teams, cfg, record=True, layout=layout)
        sources[one] = built[-1]
    one, chain = sources[True], sources[False]
    reads = one.count("vi32 o = ")
    assert reads > 0 and "vi32 o = " not in chain
    # the chain's gathers of every table are gone: H = 4 tables (delays 0-3) per read
    assert chain.count("gather_(") - one.count("gather_(") == 3 * reads
    assert ("- AP) / 8)" in one) == formation  # float64: two arenas, from the block's start
    np.testing.assert_array_equal(np.asarray(runs[True][1]), np.asarray(runs[False][1]))
    for part in (0, 2):
        for name in runs[True][part]:
            np.testing.assert_array_equal(np.asarray(runs[True][part][name]),
                                          np.asarray(runs[False][part][name]), err_msg=name)


def test_an_unsupported_swarm_step_falls_back_with_a_warning_or_is_refused(monkeypatch):
    teams = _shared_batch(16, n=4)
    cfg = _swarm_config(n_steps=20)
    layout = swarm_layout(teams)
    xla = simulate_chunk(teams, cfg.replace(kernel="xla"), layout=layout)

    def refuse(*a, **k):
        raise NotImplementedError("native swarm kernel: primitive 'cumsum' is not supported")

    monkeypatch.setattr(native_swarm, "swarm_kernel_source", refuse)
    jax.clear_caches()
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        got = simulate_chunk(teams, cfg.replace(n_steps=20, kernel="auto"), layout=layout)
    assert any("cumsum" in str(w.message) for w in caught), [str(w.message) for w in caught]
    for name in xla[0]:
        np.testing.assert_array_equal(np.asarray(got[0][name]), np.asarray(xla[0][name]))
    with pytest.raises(RuntimeError, match="cumsum"):
        simulate_chunk(teams, cfg.replace(kernel="native"), layout=layout)


def test_a_user_swarm_run_through_simulate_uses_and_matches_the_kernel():
    """mj.simulate (chunks, padding to whole blocks) on a 10-follower batch of 70 teams (not a
    multiple of the 16-team blocks): the native and XLA loops agree."""
    teams = _random_graph_batch(70, n=10, density=0.3)
    cfg = _swarm_config(n_steps=80, chunk_size=64)
    a = mj.simulate(teams, cfg.replace(kernel="native"))
    b = mj.simulate(teams, cfg.replace(kernel="xla"))
    np.testing.assert_array_equal(a.status, b.status)
    for name in a.metrics:
        np.testing.assert_allclose(np.asarray(a.metrics[name], float),
                                   np.asarray(b.metrics[name], float), rtol=RTOL, atol=ATOL,
                                   err_msg=name)


def test_auto_takes_the_swarm_layout_from_5_followers_on_the_native_kernel():
    """SWARM_FROM_FOLLOWERS_NATIVE (measured, docs/performance.md); on XLA's loop the switch
    stays at SWARM_FROM_FOLLOWERS."""
    from mowr_jax.engine.config import SWARM_FROM_FOLLOWERS, SWARM_FROM_FOLLOWERS_NATIVE, resolve_path

    protocol = swarm_team(6).controller
    assert SWARM_FROM_FOLLOWERS_NATIVE == 5 < SWARM_FROM_FOLLOWERS
    assert resolve_path("auto", 4, protocol, "auto") == "elements"
    assert resolve_path("auto", 5, protocol, "auto") == "swarm"
    assert resolve_path("auto", 5, protocol, "native") == "swarm"
    assert resolve_path("auto", 9, protocol, "xla") == "elements"
    assert resolve_path("auto", 10, protocol, "xla") == "swarm"


def test_without_a_compiler_auto_keeps_the_xla_loops_switch(monkeypatch):
    from mowr_jax.engine.config import resolve_path

    monkeypatch.setattr(native_build, "compiler", lambda: None)
    assert resolve_path("auto", 6, swarm_team(6).controller, "auto") == "elements"


@pytest.mark.parametrize("lanes", [2, 4, 8, 16])
def test_arena_rows_are_packed_and_every_value_aligned(lanes):
    """A follower's row holds each value in one vector of its own size (lanes x 4 or 8 bytes),
    at an offset that is a multiple of that size (GCC's vector types are aligned to their
    size: a misaligned one is a crash), without overlap or padding beyond that alignment; the
    row stride keeps every row aligned, and every arena starts on a cache line."""
    from types import SimpleNamespace

    from mowr_jax.engine.native_swarm_codegen import ALIGN, _Arenas

    dtypes = ["float32", "int32", "float64", "uint32", "bool", "float64", "int64", "float32"]
    nodes = {f"x{i}": SimpleNamespace(dtype=d) for i, d in enumerate(dtypes)}
    arenas = _Arenas(nodes, lanes)
    for name in nodes:
        arenas.add(name, "cur")
    arenas.add("x0", "AP")  # the AP arena: one 32-bit value
    spans = sorted((arenas.place[x][1], arenas.place[x][1] + arenas.size(x), x) for x in nodes)
    for (start, end, x), (next_start, _, _) in zip(spans, spans[1:] + [(None, None, None)]):
        wide = nodes[x].dtype in ("float64", "int64")
        assert end - start == lanes * (8 if wide else 4), x
        assert start % (end - start) == 0, x
        assert next_start is None or end <= next_start, x
    used = sum(arenas.size(x) for x in nodes)
    assert used <= spans[-1][1] <= used + 4 * lanes  # one 32-bit gap at most: x1 before x2
    stride = arenas.stride("cur")
    assert stride == arenas.stride("nxt") and stride % (8 * lanes) == 0  # rows stay aligned
    assert spans[-1][1] <= stride < spans[-1][1] + 8 * lanes
    assert arenas.stride("AP") == 4 * lanes  # packed, not a 64-byte slot
    align = max(ALIGN, 8 * lanes)  # 16 lanes of 8 bytes: 128-byte vectors
    assert arenas.align() == align
    assert arenas.bytes("AP", 3) % align == 0 and arenas.bytes("AP", 3) >= 3 * 4 * lanes
