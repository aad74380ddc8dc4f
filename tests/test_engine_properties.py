"""Engine properties: no recompilation, batch and chunk independence, jit vs eager, float32 vs
float64, per-team failure status, and gradients against finite differences."""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mowr_jax.engine import SimConfig, Status, broadcast_team, simulate, simulate_chunk, stack_teams
from mowr_jax.paper.examples import build_team, default_config, example_spec
from mowr_jax.switching import Tanh


def _batch(n=3, controller="super_twisting", scenario="noise_disturbance", example=2):
    team = build_team(example_spec(example, scenario, controller))
    teams = broadcast_team(team, n)
    seeds = jnp.stack([jnp.arange(n, dtype=jnp.uint32) + 5, jnp.arange(n, dtype=jnp.uint32) * 3])
    x0 = teams.x0 * (1.0 + 0.1 * jnp.arange(n))[:, None, None, None]
    return eqx.tree_at(lambda t: (t.seeds, t.x0), teams, (seeds.T, x0))


def _cfg(**kw):
    return default_config(2, n_steps=300, dtype="float64").replace(**kw)


def test_second_call_with_other_numbers_does_not_recompile():
    teams, cfg = _batch(), _cfg()
    simulate(teams, cfg)
    before = simulate_chunk._cache_size()
    other = eqx.tree_at(lambda t: (t.controller.k1, t.x0, t.topology.adjacency),
                        teams, (teams.controller.k1 * 1.7, teams.x0 + 0.3,
                                teams.topology.adjacency * 0.9))
    m1 = simulate(teams, cfg).metrics
    m2 = simulate(other, cfg).metrics
    assert simulate_chunk._cache_size() == before
    assert not np.allclose(m1["iae"], m2["iae"])  # the numbers really changed the result


def test_settings_that_only_split_the_batch_do_not_recompile():
    """chunk_size and record_teams only steer how simulate splits a batch on the host, and a
    run that records nothing never reads record_every (simulate.program_config): changing them
    reuses the compiled programs, with the same bits. Only a new recording period compiles,
    and only the recording program."""
    teams, cfg = _batch(), _cfg()
    first = simulate(teams, cfg).metrics
    programs = simulate_chunk._cache_size()
    runs = [(cfg.replace(chunk_size=7), 0),  # the same padded chunk of 64 teams
            (cfg.replace(record_every=10, record_teams=(1,)), 1),  # + the recording program
            (cfg.replace(record_every=10, record_teams=(0, 2), chunk_size=5), 1)]
    for other, new_programs in runs:
        result = simulate(teams, other)
        assert simulate_chunk._cache_size() == programs + new_programs, other
        for name in first:
            np.testing.assert_array_equal(result.metrics[name], first[name], err_msg=name)
    assert result.trace["x"].shape[:2] == (2, 30)  # teams 0 and 2, every 10th of 300 samples
    # the recorded teams are those of record_teams (chosen on the host, not by the program):
    # their first recorded state is their own initial state (team 1's differs)
    np.testing.assert_array_equal(result.trace["x"][:, 0], np.asarray(teams.x0)[[0, 2]])


def test_batch_and_chunk_size_do_not_change_a_team():
    """A team's metrics are bit-identical alone, inside a batch, and for other chunk sizes."""
    teams, cfg = _batch(70), _cfg()
    whole = simulate(teams, cfg.replace(chunk_size=128)).metrics  # one padded chunk
    chunked = simulate(teams, cfg.replace(chunk_size=30)).metrics  # chunks of 30, 30, 10
    alone = simulate(jax.tree_util.tree_map(lambda v: v[2:3], teams), cfg).metrics
    for name in whole:
        np.testing.assert_array_equal(whole[name], chunked[name], err_msg=name)
        np.testing.assert_array_equal(whole[name][2:3], alone[name], err_msg=name)


def test_vmap_over_teams_equals_a_python_loop():
    teams, cfg = _batch(3), _cfg(n_steps=100)
    batched = simulate_chunk(teams, cfg, False, "vmap")[0]
    for i in range(3):
        single = simulate_chunk(jax.tree_util.tree_map(lambda v, i=i: v[i:i + 1], teams), cfg,
                                False, "vmap")[0]
        for name in batched:
            np.testing.assert_allclose(batched[name][i], single[name][0], rtol=1e-12,
                                       err_msg=name)


def test_jit_matches_eager():
    teams, cfg = _batch(2), _cfg(n_steps=4)
    jitted = simulate_chunk(teams, cfg, False, "vmap")[0]
    with jax.disable_jit():
        eager = simulate_chunk(teams, cfg, False, "vmap")[0]
    for name in jitted:
        np.testing.assert_allclose(jitted[name], eager[name], rtol=1e-10, atol=1e-14,
                                   err_msg=name)


def test_float32_agrees_with_float64():
    """float32 follows float64 on the smooth-control case to float32 accuracy: the continuous
    super-twisting control keeps the trajectories close (tolerances: ~1e4 steps of 6e-8
    relative rounding, amplified by the closed loop; measured agreement ~1e-5)."""
    teams = _batch(2, scenario="clean")
    cfg64 = default_config(2, n_steps=3000, dtype="float64")
    m64 = simulate(teams, cfg64).metrics
    m32 = simulate(teams, cfg64.replace(dtype="float32")).metrics
    assert m32["iae"].dtype == np.float32
    for name in ("iae", "itae", "control_energy", "peak_control"):
        np.testing.assert_allclose(m32[name], m64[name], rtol=2e-3, err_msg=name)
    np.testing.assert_allclose(m32["consensus_time"], m64["consensus_time"], atol=0.01)


def test_a_diverging_team_is_flagged_and_does_not_disturb_the_batch():
    teams, cfg = _batch(3, controller="pid"), _cfg(n_steps=300)
    # team 1: a derivative gain far beyond the sampled stability limit (kd / Ts >> 1) diverges
    kd = teams.controller.kd.at[1].set(50.0)
    bad = eqx.tree_at(lambda t: t.controller.kd, teams, kd)
    result = simulate(bad, cfg)
    assert result.status[1] in (Status.NONFINITE, Status.DIVERGED)
    assert result.status[0] == Status.OK and result.status[2] == Status.OK
    good = simulate(teams, cfg)
    for name in result.metrics:
        np.testing.assert_array_equal(result.metrics[name][[0, 2]], good.metrics[name][[0, 2]])


def test_invalid_graph_in_a_batch_is_flagged():
    teams = _batch(2)
    pinning = teams.topology.pinning.at[1].set(0.0)  # team 1: nobody hears the leader
    # Bypass construction-time validation as a random-graph study would (values set in a batch)
    bad = eqx.tree_at(lambda t: t.topology.pinning, teams, pinning)
    result = simulate(bad, _cfg(n_steps=50))
    assert result.status[1] == Status.INVALID_GRAPH and result.status[0] == Status.OK


@pytest.mark.parametrize("path", ["elements", "vmap"])
def test_gradient_matches_finite_differences(path):
    """jax.grad of a smooth metric w.r.t. controller and observer gains, through the whole
    sampled-data simulation, with tanh switching; central differences with h = 1e-6 relative
    have truncation error O(h^2) ~ 1e-12 and round-off ~1e-16/h ~ 1e-10 (float64)."""
    team = build_team(example_spec(2, "noise_disturbance", "super_twisting"))
    team = eqx.tree_at(lambda t: t.controller.switching, team, Tanh(0.05),
                       is_leaf=lambda x: x is None)
    teams = broadcast_team(team, 2)
    teams = eqx.tree_at(lambda t: t.seeds, teams, jnp.array([[1, 2], [3, 4]], jnp.uint32))
    cfg = _cfg(n_steps=150)

    def loss(params):
        k1, l1 = params
        t = eqx.tree_at(lambda t: (t.controller.k1, t.observer.l1), teams,
                        (jnp.broadcast_to(k1, (2,)), jnp.broadcast_to(l1, (2,))))
        m = simulate_chunk(t, cfg, False, path)[0]
        return jnp.mean(m["iae"]) + 1e-4 * jnp.mean(m["control_energy"])

    params = jnp.array([2.0, 5.0])
    grad = jax.grad(loss)(params)
    for i in range(2):
        h = 1e-6 * params[i]
        e = jnp.zeros(2).at[i].set(h)
        fd = (loss(params + e) - loss(params - e)) / (2 * h)
        np.testing.assert_allclose(grad[i], fd, rtol=1e-5)
    # forward mode agrees with reverse mode
    _, tangent = jax.jvp(loss, (params,), (jnp.array([1.0, 0.0]),))
    np.testing.assert_allclose(tangent, grad[0], rtol=1e-10)


def test_batch_helpers():
    a = build_team(example_spec(2))
    b = eqx.tree_at(lambda t: t.x0, a, a.x0 + 1.0)
    batch = stack_teams([a, b])
    assert batch.x0.shape == (2, 3, 1, 3)
    np.testing.assert_array_equal(batch.x0[0], a.x0)
    np.testing.assert_array_equal(batch.x0[1], a.x0 + 1.0)
    np.testing.assert_array_equal(broadcast_team(a, 3).x0[2], a.x0)
    with pytest.raises(ValueError, match="seeds"):
        simulate(a, SimConfig(n_steps=10))  # an unbatched team is not a batch
