"""The linear consensus protocol (``linear_consensus``) against the theory of the consensus
literature: the exponential rate k min Re lambda(L + B) on single integrators, per-channel gains,
every feed, higher relative degree, and link dropout (a follower that hears no one stops)."""

from __future__ import annotations

import equinox as eqx
import numpy as np
import pytest

from mowr_jax import graph
from mowr_jax.controllers import LinearConsensus, make_controller
from mowr_jax.engine import SimConfig, broadcast_team, make_team, simulate
from mowr_jax.engine.step import LINK_STREAM
from mowr_jax.leader import LeaderReference
from mowr_jax.models import IntegratorChain
from mowr_jax.observers import make_observer
from mowr_jax.reference.numpy_random import lane_keys, link_uniforms

# Undirected path 0 - 1 - 2, the leader pins follower 0: L + B = [[2, -1, 0], [-1, 2, -1],
# [0, -1, 1]], symmetric, eigenvalues 2 - 2 cos((2j - 1) pi / 7) = 0.198, 1.555, 3.247.
PATH = graph.from_edges(3, [(-1, 0), (0, 1), (1, 0), (1, 2), (2, 1)])
X_INIT = [[[0.3, -1.0]], [[-0.5, 2.0]], [[1.2, 0.4]]]  # (N, rho = 1, C = 2)


def _integrators(controller, *, rho=1, topology=PATH, x0=X_INIT, observer="paper", noise=0.0):
    return make_team(nominal=IntegratorChain(rho, 2), topology=topology, x0=x0,
                     controller=controller, observer=make_observer(**observer)
                     if isinstance(observer, dict) else make_observer(observer),
                     leader=LeaderReference.constant([1.0, -2.0]), noise_sigma=noise)


def test_decay_rate_is_k_times_the_smallest_eigenvalue():
    """Single integrators, true state, no noise or disturbance, constant leader: delta = x - x_0
    obeys delta_{k+1} = (I - Ts k (L + B)) delta_k exactly (Euler is exact for dx/dt = u held),
    so ||delta|| decays at -ln(1 - Ts k lambda_1) / Ts = k lambda_1 (1 + Ts k lambda_1 / 2 + ...)
    once the faster modes have died out.

    Window [10 s, 20 s]. The faster modes' share of ln ||delta|| is <= R^2 exp(-2 k (lambda_2 -
    lambda_1) t) / 2 (R the initial ratio of their amplitude to the slowest mode's, computed
    below), which bounds the fitted rate's error; the continuous rate then also differs by the
    discretisation term Ts k lambda_1 / 2 (<= 2e-4 relative here). Per-channel gains
    k = (2, 1) / s: each channel decays at its own k_c lambda_1."""
    k, Ts, t1, t2 = np.array([2.0, 1.0]), 1e-3, 10.0, 20.0
    every = 100
    team = _integrators(LinearConsensus(k))
    cfg = SimConfig(Ts=Ts, n_steps=int(round(t2 / Ts)) + every, feed="true", dtype="float64",
                    record_every=every, record_teams=(0,))
    trace = simulate(broadcast_team(team, 1), cfg).trace
    delta = trace["x"][0, :, :, 0, :] - trace["x0"][0, :, None, 0, :]  # (samples, N, C)
    t = trace["t"][0]
    i1, i2 = np.searchsorted(t, t1 - 1e-9), np.searchsorted(t, t2 - 1e-9)
    lam, vec = np.linalg.eigh(np.asarray(PATH.pinned_laplacian()))
    assert lam[0] > 0 and np.all(np.diff(lam) > 1.0)  # a simple slowest mode, a clear gap
    for c in range(2):
        norm = np.linalg.norm(delta[:, :, c], axis=1)
        measured = (np.log(norm[i1]) - np.log(norm[i2])) / (t[i2] - t[i1])
        modes = vec.T @ delta[0, :, c]  # initial amplitudes along the eigenvectors
        ratio = np.linalg.norm(modes[1:]) / abs(modes[0])
        bound = ratio**2 * np.exp(-2 * k[c] * (lam[1] - lam[0]) * t1) / (t[i2] - t[i1])
        exact = -np.log(1 - Ts * k[c] * lam[0]) / Ts
        np.testing.assert_allclose(measured, exact, rtol=0, atol=bound + 1e-9)
        continuous = k[c] * lam[0]
        np.testing.assert_allclose(measured, continuous, rtol=Ts * k[c] * lam[0], atol=bound)
        assert norm[i2] < 1e-1 * norm[0]  # really decayed (not a flat trace)


@pytest.mark.parametrize("feed", ["true", "measurement", "observer"])
def test_every_feed_reaches_consensus(feed):
    """With noise sigma = 1e-3 on a 2 s horizon (k = 4 / s, rate 0.8 / s), the error falls from
    O(1) to the noise-driven level; every feed runs with status ok."""
    team = _integrators(make_controller("linear_consensus", k=4.0), noise=1e-3,
                        observer={"name": "sto", "l1": 3.0, "l2": 5.0})
    cfg = SimConfig(Ts=1e-3, n_steps=6000, feed=feed, dtype="float64", eps_consensus=0.05)
    res = simulate(broadcast_team(team, 1), cfg)
    assert res.status[0] == 0
    assert res.metrics["final_error_rms"][0] < 0.05 and res.metrics["converged"][0]


def test_double_integrators_reach_consensus():
    """rho = 2 with the default surface cs = (1, 1): w_i = k (e_i[0] + e_i[1]); for the
    symmetric graph s^2 + k lambda s + k lambda is Hurwitz for every lambda > 0, the slowest
    rate k lambda_1 / 2 = 0.2 / s for k = 2 / s: after 40 s the error is below 1e-3 of its
    start."""
    x0 = np.concatenate([np.asarray(X_INIT), np.zeros((3, 1, 2))], axis=1)  # at rest
    team = _integrators(LinearConsensus(2.0), rho=2, x0=x0)
    cfg = SimConfig(Ts=1e-3, n_steps=40_000, feed="true", dtype="float64", eps_consensus=1e-3)
    res = simulate(broadcast_team(team, 1), cfg)
    assert res.status[0] == 0 and res.metrics["converged"][0]


def test_a_follower_that_hears_no_one_stops():
    """Link dropout (p = 0.5): in the samples where follower 0 lost its only link (the pin), its
    e = 0, so w = 0 and, for a drift-free integrator, u = 0: it holds its state."""
    topo = graph.Topology(np.zeros((1, 1)), np.ones(1), 0.5)
    team = make_team(nominal=IntegratorChain(1, 1), topology=topo, x0=[[[1.0]]],
                     controller=LinearConsensus(3.0), observer=make_observer("paper"),
                     leader=LeaderReference.constant([0.0]), seeds=(5, 9))
    K = 400
    cfg = SimConfig(Ts=1e-2, n_steps=K, feed="true", dtype="float64", record_every=1,
                    record_teams=(0,))
    res = simulate(broadcast_team(team, 1), cfg)
    u, x = res.trace["u"][0, :, 0, 0], res.trace["x"][0, :, 0, 0, 0]
    seeds = np.asarray(broadcast_team(team, 1).seeds, np.uint32)
    lanes = lane_keys(seeds, LINK_STREAM, 2)
    heard = np.array([link_uniforms(seeds, lanes, k).reshape(2)[1] >= 0.5 for k in range(K)])
    assert 0.3 < heard.mean() < 0.7  # both branches exercised
    np.testing.assert_array_equal(u[~heard], 0.0)
    np.testing.assert_array_equal(np.diff(x)[~heard[:-1]], 0.0)
    np.testing.assert_allclose(u[heard], -3.0 * x[heard], rtol=1e-15)  # w = k (x_0 - x)
    # and it moves by the factor 1 - Ts k in every sample it hears the leader
    np.testing.assert_allclose(x[-1], (1 - 1e-2 * 3.0) ** heard[:-1].sum(), rtol=1e-12)
    assert res.status[0] == 0


def test_linear_consensus_rejects_negative_and_unknown_gains():
    with pytest.raises(ValueError, match=r"linear_consensus.k must be finite and >= 0"):
        LinearConsensus(-1.0)
    with pytest.raises(ValueError, match="controller 'linear_consensus'"):
        make_controller("linear_consensus", k1=1.0)
    assert eqx.tree_equal(LinearConsensus(), LinearConsensus(1.0))
