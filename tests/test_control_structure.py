"""The structure of the control law: distributed information, the equivalent control realising
the commanded rate, the paper's observer against observers with output injection, and the
printed HOSM law behaving as a sampled relay."""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np
import pytest

from mowr_jax import graph
from mowr_jax.controllers import CONTROLLERS, Inbox, desired_rate, make_controller, sliding_variable
from mowr_jax.disturbance import Disturbance
from mowr_jax.engine import SimConfig, broadcast_team, make_team, simulate
from mowr_jax.leader import LeaderReference
from mowr_jax.models import IntegratorChain, Mecanum4
from mowr_jax.observers import make_observer
from mowr_jax.paper.examples import build_team, default_config, example_spec


def test_control_uses_only_in_neighbours_and_pinned_leader():
    """Follower i's sliding variable and desired rate depend only on its in-neighbours' states
    and broadcast rates, and on the leader only if it is pinned."""
    topo = graph.from_edges(4, [(-1, 0), (0, 1), (1, 2), (0, 3)])  # 3 hears only 0
    rng = np.random.default_rng(0)
    x = jnp.asarray(rng.normal(size=(4, 1, 3)))
    x0 = jnp.asarray(rng.normal(size=(1, 3)))
    w_prev, r, v = (jnp.asarray(rng.normal(size=s)) for s in ((4, 3), (3,), (4, 3)))

    def outputs(x, x0, w_prev, r):
        z, s = sliding_variable(topo.neighbourhood_error(x, x0), jnp.ones(1))
        return z, desired_rate(topo, w_prev, r, s, v)

    z, w = outputs(x, x0, w_prev, r)
    # perturb follower 2 (not an in-neighbour of 3) and the leader (3 is not pinned)
    z2, w2 = outputs(x.at[2].add(1.0), x0 + 1.0, w_prev.at[2].add(1.0), r + 1.0)
    np.testing.assert_array_equal(z[3], z2[3])
    np.testing.assert_array_equal(w[3], w2[3])
    assert not np.allclose(z[0], z2[0])  # follower 0 is pinned: it does see the leader
    # perturbing its in-neighbour 0 changes follower 3
    z3, _ = outputs(x.at[0].add(1.0), x0, w_prev, r)
    assert not np.allclose(z[3], z3[3])


@pytest.mark.parametrize("name", CONTROLLERS)
def test_every_protocol_uses_only_in_neighbours_and_pinned_leader(name):
    """The same for the whole protocol of every registered controller (input and broadcast
    rate, through its state), in a sample k > 0 (zdot in use) on the Mecanum robot (G depends
    on the follower's own heading)."""
    topo = graph.from_edges(4, [(-1, 0), (0, 1), (1, 2), (0, 3)])  # 3 hears only 0
    rng = np.random.default_rng(1)
    cls = CONTROLLERS[name]
    protocol = cls(**cls.design_gains(C=1.0, p=0.4))
    nominal = Mecanum4()
    base = Inbox(xi=jnp.asarray(rng.normal(size=(4, 1, 3))),
                 w_prev=jnp.asarray(rng.normal(size=(4, 3))), x0=jnp.asarray(rng.normal(size=(1, 3))),
                 r=jnp.asarray(rng.normal(size=3)), graph=topo, surface=jnp.ones(1))

    def outputs(inbox):
        state = protocol.initial_state(inbox)
        out, _ = protocol.step(state, inbox, nominal, 1e-3, jnp.int32(3))
        return out

    ref = outputs(base)
    far = Inbox(xi=base.xi.at[2].add(1.0), w_prev=base.w_prev.at[2].add(1.0), x0=base.x0 + 1.0,
                r=base.r + 1.0, graph=topo, surface=base.surface)
    moved = outputs(far)
    for field in ("u", "w", "z"):
        np.testing.assert_array_equal(getattr(ref, field)[3], getattr(moved, field)[3], field)
    assert not np.allclose(ref.u[0], moved.u[0])  # follower 0 is pinned: it sees the leader
    near = Inbox(xi=base.xi.at[0].add(1.0), w_prev=base.w_prev, x0=base.x0, r=base.r,
                 graph=topo, surface=base.surface)
    assert not np.allclose(ref.u[3], outputs(near).u[3])  # its in-neighbour 0 does reach it


def test_equivalent_control_realises_the_commanded_rate():
    """On the nominal model with the true state fed back (no disturbance, Euler at Ts), the
    distributed equivalent control makes the sampled dz/dt equal the reaching law's v exactly:
    (z_{k+1} - z_k) / Ts = v_k = -k1 sgn(z_k) for smc1, with a moving (ramp) leader."""
    k1, Ts = 0.7, 1e-3
    team = make_team(nominal=IntegratorChain(1, 2, alpha=[[-0.5, 0.3]], g=[2.0, 0.5]),
                     topology=graph.from_edges(2, [(-1, 0, 1.5), (0, 1, 0.8)]),
                     x0=[[1.0, -1.0], [0.5, 2.0]],
                     controller=make_controller("smc1", k1=k1),
                     observer=make_observer("paper"),
                     leader=LeaderReference.ramp([0.2, 0.1], [0.3, -0.2]))
    cfg = SimConfig(Ts=Ts, n_steps=400, feed="true", dtype="float64", record_every=1,
                    record_teams=(0,))
    z = simulate(broadcast_team(team, 1), cfg).trace["z"][0]  # (K, N, C)
    # Follower 0 (pinned only): exact. Follower 1 hears follower 0, whose rate it knows one
    # sample late (the broadcast w), so its equality holds once follower 0 is sliding at a
    # constant rate; check follower 0 exactly over the whole run.
    rate = np.diff(z[:, 0], axis=0) / Ts
    np.testing.assert_allclose(rate, -k1 * np.sign(z[:-1, 0]), atol=1e-9)


def test_paper_observer_drifts_while_injection_observers_track():
    """Eq 14 has no output injection: its error integrates noise and mismatch (grows), while
    the sliding-mode observers with injection hold the error at the noise level."""
    errors = {}
    for observer, gains in (("paper", {}), ("smo", {"l1": 0.5}),
                            ("sto", {"l1": 4.7, "l2": 10.0})):
        spec = example_spec(2, "noise", "super_twisting", observer=observer,
                            observer_gains=gains)
        result = simulate(broadcast_team(build_team(spec), 1), default_config(2, n_steps=4000))
        errors[observer] = result.metrics["observer_error_rms"][0]
    sigma = example_spec(2, "noise").noise_sigma
    assert errors["sto"] < sigma and errors["smo"] < 2 * sigma
    assert errors["paper"] > 2 * errors["sto"]


def test_printed_hosm_law_is_a_sampled_relay():
    """notes §2: eq 23 on a relative-degree-1 variable chatters at the sampling rate like the
    first-order law, unlike the continuous second-order laws."""
    tv = {}
    for controller in ("paper_hosm", "smc1", "super_twisting", "twisting"):
        team = make_team(
            nominal=IntegratorChain(1, 1), topology=graph.chain(1), x0=[[1.0]],
            controller=make_controller(controller, **{
                "paper_hosm": {"k1": 1.5, "k2": 0.5}, "smc1": {"k1": 1.5},
                "super_twisting": {"k1": 2.1, "k2": 2.2}, "twisting": {"k1": 5.0, "k2": 2.4},
            }[controller]),
            observer=make_observer("paper"), leader=LeaderReference.constant([0.0]),
            disturbance=Disturbance(1, 1, amp=1.0, omega=2.0))
        cfg = SimConfig(Ts=1e-3, n_steps=6000, feed="true")
        tv[controller] = simulate(broadcast_team(team, 1), cfg).metrics["chatter_tv_rate"][0]
    assert tv["paper_hosm"] > 0.5 * tv["smc1"]
    assert tv["paper_hosm"] > 20 * max(tv["super_twisting"], tv["twisting"])
