"""Gain tuning and worst-case search: gradients against finite differences, forward vs reverse
mode, a tuning run that improves deliberately poor gains on held-out exact runs, admissible
gains, the closed-form worst case of a resonant linear loop, gains files, bad input."""

from __future__ import annotations

import json
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mowr_jax import graph
from mowr_jax.controllers import make_controller
from mowr_jax.disturbance import Disturbance
from mowr_jax.engine import SimConfig, make_team
from mowr_jax.leader import LeaderReference
from mowr_jax.models import IntegratorChain
from mowr_jax.observers import make_observer
from mowr_jax.paper.builder import EXAMPLE2
from mowr_jax.randomize.distributions import Normal, Uniform
from mowr_jax.studies import Study
from mowr_jax.tuning import GainSpace, TuneSettings, Weights, load_gains, tune
from mowr_jax.tuning.problem import Problem as _Problem
from mowr_jax.tuning.worst_case import Box, search

SMALL = Study(name="small", description="tuning test", grid={
    "example": (2,), "scenario": ("noise_disturbance",), "controller": ("super_twisting",)},
    random={"disturbance_phase": Uniform(0.0, 2 * math.pi), "x0_offset": Normal(0.0, 0.1)},
    teams_per_cell=8, horizon=1.0, Ts=1e-3)


def test_gradient_matches_central_differences_and_forward_equals_reverse():
    """float64, smooth (tanh) switching, 8 teams x 0.3 s: d J / d theta by reverse mode
    (checkpointed), by forward mode and by central differences (h = 1e-4 on log-gains: the
    truncation error h^2 |J'''| ~ 1e-8 relative) agree."""
    settings = TuneSettings(controller="super_twisting", teams=8, horizon=0.3, dtype="float64",
                            tune_observer=True)
    prob = _Problem(SMALL, settings)
    teams = prob.batch(prob.train_root, 0, 8)
    norms = {k: 1.0 for k in ("itae", "chatter_tv_rate", "control_energy")}
    fns = prob.gradient_fns(norms)
    theta = jnp.asarray(prob.space.to_theta(prob.initial, prob.initial_observer))
    eps = 0.05
    v_r, _, g_r = fns["reverse"](theta, eps, teams)
    v_f, _, g_f = fns["forward"](theta, eps, teams)
    loss = jax.jit(lambda th: prob.make_loss(prob.cfg, norms)(th, eps, teams)[0])
    h = 1e-4
    fd = np.array([(loss(theta.at[i].add(h)) - loss(theta.at[i].add(-h))) / (2 * h)
                   for i in range(theta.shape[0])])
    assert len(fd) == 4  # k1, k2, l1, l2
    np.testing.assert_allclose(float(v_r), float(v_f), rtol=1e-12)
    np.testing.assert_allclose(np.asarray(g_f), np.asarray(g_r), rtol=1e-8, atol=1e-12)
    np.testing.assert_allclose(np.asarray(g_r), fd, rtol=1e-5, atol=1e-9 * np.abs(fd).max())
    assert np.all(np.abs(fd) > 0)  # every gain matters


def test_reverse_mode_through_the_swarm_layout_compiles_and_equals_forward_mode():
    """10 followers (the swarm layout): the checkpointed reverse-mode program holds the
    scatter-adds that transpose the neighbour gathers, on which XLA CPU's fusion emitters
    aborted the whole process under the suite's (and the command line's) multi-output fusion
    (``mowr-jax tune swarm_scale --cell n_followers=10`` did, in its default mode). It is
    compiled with xla_flags.REVERSE_MODE_OPTIONS and gives forward mode's gradient (float64,
    tanh switching: the same derivative by two modes, to 1e-8 relative)."""
    study = Study(name="swarm", description="tuning a swarm", grid={
        "example": (2,), "scenario": ("noise_disturbance",), "controller": ("super_twisting",),
        "n_followers": (10,)}, teams_per_cell=4, horizon=0.05, Ts=1e-3)
    prob = _Problem(study, TuneSettings(controller="super_twisting", teams=4, horizon=0.05,
                                        dtype="float64"))
    teams = prob.batch(prob.train_root, 0, 4)
    assert teams.x0.shape[1] == 10
    fns = prob.gradient_fns({k: 1.0 for k in ("itae", "chatter_tv_rate", "control_energy")})
    theta = jnp.asarray(prob.space.to_theta(prob.initial, prob.initial_observer))
    v_r, _, g_r = fns["reverse"](theta, 0.05, teams)
    v_f, _, g_f = fns["forward"](theta, 0.05, teams)
    np.testing.assert_allclose(float(v_r), float(v_f), rtol=1e-12)
    assert np.all(np.asarray(g_r) != 0)
    np.testing.assert_allclose(np.asarray(g_r), np.asarray(g_f), rtol=1e-8)


def _fixed_controller_team(n=3):
    """A user's builder that chooses its own controller (no ``controller`` argument)."""
    return make_team(nominal=IntegratorChain(rho=1, channels=2), topology=graph.ring(n),
                     x0=[[0.1 * i, -0.1 * i] for i in range(n)],
                     controller=make_controller("super_twisting", k1=1.5, k2=1.1),
                     observer=make_observer("sto", l1=4.74, l2=10.0),
                     leader=LeaderReference(p0=[1.0, 0.5]))


def test_a_builder_that_fixes_its_controller_has_cells_to_tune():
    """The cell's controller is the one its team is built with, as the table's controller
    column says (tune and worst-case refused such a study: 'has no cell with controller')."""
    from mowr_jax.tuning.cell import select_cell

    study = Study(name="fixed", description="d", builder=_fixed_controller_team,
                  grid={"n": (3, 4)}, teams_per_cell=2, horizon=0.05)
    assert select_cell(study, "super_twisting", {"n": 4}) == {"n": 4}
    with pytest.raises(ValueError, match="has 2 cells for controller 'super_twisting'"):
        select_cell(study, "super_twisting")
    with pytest.raises(ValueError, match="unknown controller 'nope'.*super_twisting"):
        select_cell(study, "nope")


@pytest.fixture(scope="module")
def poor_run(tmp_path_factory):
    """Super-twisting with gains at 0.1x the defaults: slow consensus (high ITAE)."""
    out = tmp_path_factory.mktemp("tune")
    settings = TuneSettings(controller="super_twisting", steps=12, teams=16, horizon=1.0,
                            lr=0.15, gain_scale=0.1, validate_teams=256, grad_mode="forward",
                            weights=Weights(itae=1.0, chatter=0.01, energy=0.0, nonconv=1.0))
    return tune(SMALL, settings, str(out), quiet=True), out


def test_tuning_improves_deliberately_poor_gains(poor_run):
    result, out = poor_run
    log = result.log
    assert len(log) == 12 and not log.skipped.any()
    # the log says whether the gains meet Levant's condition (C = 1): the weak start does not
    assert log.conditions_met.dtype == bool and not log.conditions_met.iloc[0]
    assert log.loss.iloc[-3:].mean() < 0.8 * log.loss.iloc[0]   # the objective went down
    assert result.improved                                     # held-out, exact sign switching
    table = result.validation.set_index("metric")
    assert table.loc["objective (exact, per team)", "diff_hi"] < 0
    assert table.loc["itae", "tuned"] < table.loc["itae", "initial"]
    assert table.loc["objective (exact, per team)", "initial_n"] == 256
    for k in ("k1", "k2"):
        assert result.tuned[k] > result.initial[k]  # the weak gains were raised
    doc = json.loads(open(result.paths["gains"]).read())
    assert doc["controller"] == "super_twisting" and doc["improved"] is True
    assert set(doc["gains"]) == {"k1", "k2"} and doc["grad_mode"] == "forward"
    for name in ("log", "plot", "md", "csv"):
        assert (out / result.paths[name].split("/")[-1]).stat().st_size > 0


def test_gains_stay_admissible(poor_run):
    result, _ = poor_run
    assert (result.log[["gain_k1", "gain_k2"]] > 0).all().all()
    rng = np.random.default_rng(0)
    space = GainSpace.of_team(EXAMPLE2(controller="twisting"), "twisting")
    assert space.names == ("k1", "k2") and space.ordered == ("k1", "k2")
    for theta in rng.normal(0, 8, (200, 2)):
        g = space.from_theta(jnp.asarray(theta))
        assert float(g["k1"]) > float(g["k2"]) > 0
    theta = space.to_theta({"k1": 3.0, "k2": 1.0})
    np.testing.assert_allclose([float(v) for v in space.from_theta(jnp.asarray(theta)).values()],
                               [3.0, 1.0], rtol=1e-6)
    with pytest.raises(ValueError, match="twisting needs k1 > k2"):
        space.to_theta({"k1": 1.0, "k2": 2.0})


def test_tuned_gains_file_drives_run_and_reproduce(poor_run, tmp_path):
    from mowr_jax.paper.reproduce import default_runs, with_gains

    result, _ = poor_run
    overrides, example = load_gains(result.paths["gains"])
    assert example == 2 and overrides["super_twisting"] == pytest.approx(
        {k: result.tuned[k] for k in ("k1", "k2")})
    study = SMALL.with_overrides(gains={**overrides, "example": example})
    spec = study.builder.spec(**study.cells()[0])
    assert spec.gains == pytest.approx(overrides["super_twisting"])
    assert study.digest() != SMALL.digest()  # the gains are part of the definition
    runs = with_gains(default_runs(), overrides, example)
    tuned = [s for s in runs if s.controller == "super_twisting"]
    assert all((s.gains == overrides["super_twisting"]) == (s.example == 2) for s in tuned)
    bad = tmp_path / "bad.json"
    bad.write_text('{"gains": 3}')
    with pytest.raises(ValueError, match="expected the tuned_gains.json"):
        load_gains(str(bad))


def _pi_loop(kp, ki, A):
    """One integrator follower pinned to a constant leader at 0, PI reaching law, feed = true
    state, disturbance A sin(omega t + phi): z = -x, dz/dt = v - d, v = -(kp z + ki int z), so
    |X / D|(omega) = omega / sqrt((ki - omega^2)^2 + kp^2 omega^2), largest at omega = sqrt(ki)
    with value 1 / kp: the worst final_error_rms is A / (kp sqrt 2)."""
    return make_team(nominal=IntegratorChain(1, 1), topology=graph.chain(1), x0=[[0.0]],
                     controller=make_controller("pid", kp=kp, ki=ki, kd=0.0),
                     observer=make_observer("paper"), leader=LeaderReference.constant([0.0]),
                     disturbance=Disturbance(1, 1, amp=A, omega=1.0))


def test_worst_case_finds_the_closed_form_resonance():
    kp, ki, A = 4.0, 400.0, 1.0
    team = _pi_loop(kp, ki, A)
    cfg = SimConfig(Ts=2e-3, n_steps=4000, feed="true", dtype="float32")  # 8 s; last 1.6 s
    box = Box(amp=(0.0, A), omega=(5.0, 50.0))
    found = search(team, cfg, box, budget=8 * 25, starts=8, seed=0, lr=0.08)
    g, r = found["gradient"], found["random"]
    exact = A / (kp * math.sqrt(2))
    assert g["runs"] == r["runs"] == 200
    assert g["value"] >= r["value"]                       # ascent at least as bad as sampling
    assert abs(g["params"]["omega"] / math.sqrt(ki) - 1) < 0.02   # at the resonance
    assert g["params"]["amp"] == pytest.approx(A, rel=1e-6)       # on the amplitude bound
    # the sampled loop and the finite averaging window (~5 periods): within 3 % of closed form
    assert abs(g["value"] / exact - 1) < 0.03


@pytest.mark.parametrize("kw, match", [
    ({"controller": ""}, "controller must be a controller name"),
    ({"steps": 0}, "steps must be a whole number >= 1"),
    ({"teams": -2}, "teams must be a whole number >= 1"),
    ({"horizon": 0.0}, "horizon must be a finite number > 0"),
    ({"eps0": 0.01, "eps_end": 0.1}, "eps_end"),
    ({"grad_mode": "sideways"}, "grad_mode"),
])
def test_bad_tuning_settings(kw, match):
    with pytest.raises(ValueError, match=match):
        TuneSettings(**kw)


def test_bad_weights_and_search_input():
    with pytest.raises(ValueError, match="weight itae must be a finite number >= 0, got -1"):
        Weights(itae=-1.0)
    with pytest.raises(ValueError, match="at least one objective weight"):
        Weights(0.0, 0.0, 0.0, 0.0)
    with pytest.raises(ValueError, match="Box.omega"):
        Box(amp=(0.0, 1.0), omega=(5.0, 1.0))
    cfg = SimConfig(Ts=1e-3, n_steps=10, feed="true")
    with pytest.raises(ValueError, match="budget"):
        search(_pi_loop(1.0, 1.0, 1.0), cfg, Box(amp=(0, 1), omega=(1, 2)), budget=4, starts=4)
    with pytest.raises(ValueError, match="lr must be a finite number > 0, got -0.1"):
        search(_pi_loop(1.0, 1.0, 1.0), cfg, Box(amp=(0, 1), omega=(1, 2)), budget=8, starts=4,
               lr=-0.1)


@pytest.mark.parametrize("argv, needle", [
    (["tune", "paper_claims", "--controller", "nope", "--example", "2", "--scenario", "clean"],
     "unknown controller 'nope'"),
    (["tune", "paper_claims", "--steps", "0"], "--steps"),
    (["tune", "paper_claims", "--w-itae", "-1"], "weight itae must be"),
    (["tune", "paper_claims"], "choose one by ['example', 'scenario'] (--cell KEY=VALUE"),
    (["worst-case", "paper_claims", "--example", "2", "--scenario", "clean"],
     "no sinusoidal disturbance"),
    (["run", "paper_claims", "--gains", "/nonexistent.json"], "cannot read a gains JSON"),
])
def test_cli_bad_tuning_input(argv, needle, capsys):
    from mowr_jax.cli import main

    try:
        code = main(argv)
    except SystemExit as exit_:  # argparse errors
        code = exit_.code
    err = capsys.readouterr().err
    errors = [line for line in err.splitlines() if "error:" in line]
    assert code != 0 and len(errors) == 1 and needle in errors[0]  # one line names the problem
