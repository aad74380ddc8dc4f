"""Open studies: team builders, factor objects, the key schedule, and mistakes that must be
refused (issue 10, sections 1, 2 and 4)."""

from __future__ import annotations

import dataclasses
import json
import math
import os
import textwrap

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import mowr_jax as mj
from mowr_jax import graph
from mowr_jax.controllers import make_controller
from mowr_jax.disturbance import Disturbance
from mowr_jax.leader import LeaderReference
from mowr_jax.models import Mecanum4
from mowr_jax.observers import make_observer
from mowr_jax.paper.builder import EXAMPLE1, EXAMPLE2
from mowr_jax.randomize.distributions import Normal, RelativeError, Uniform
from mowr_jax.studies import (
    GridFactor,
    InitialOffset,
    NoiseScale,
    ParameterError,
    RandomFactor,
    Study,
    load_study,
    read_table,
    run_study,
)
from mowr_jax.studies.factors import BUILTIN_KEY_IDS, key_id
from mowr_jax.studies.sampling import perturb_batch


def ring_team(controller="super_twisting", n=4, a=0.25):
    gains = {"super_twisting": {"k1": 1.5, "k2": 1.1}, "smc1": {"k1": 1.1}}[controller]
    return mj.make_team(
        nominal=Mecanum4(a=a, b=0.2, r=0.04), topology=graph.ring(n),
        x0=[[i - 1.0, 0.5 * i, 0.1 * i] for i in range(n)],
        controller=make_controller(controller, **gains),
        observer=make_observer("sto", l1=4.74, l2=10.0),
        leader=LeaderReference(p0=[1.0, 1.0, 0.0]), noise_sigma=0.002,
        disturbance=Disturbance(n, 3, amp=0.05, omega=2.0))


def _study(**kw):
    args = dict(name="ring", description="d", builder=ring_team, grid={"n": (3,)},
                teams_per_cell=4, horizon=0.05)
    args.update(kw)
    return Study(**args)


def _draws(study, runs=6):
    """The perturbed teams of the first cell's first `runs` runs (no simulation)."""
    cell = study.cells()[0]
    base = study.base_team(cell).team
    keys = jax.vmap(lambda i: jax.random.fold_in(jax.random.PRNGKey(study.seed), i))(
        jnp.arange(runs))
    return perturb_batch(base, keys, study.cell_factors(cell))


def test_a_user_builder_runs_as_a_study_with_its_own_columns(tmp_path):
    study = _study(grid={"controller": ("super_twisting", "smc1"), "n": (3, 5)},
                   random=[ParameterError(RelativeError(0.2), parameters="r",
                                          name="radius_error")])
    table, meta = read_table(run_study(study, str(tmp_path), quiet=True, chunk_size=4))
    assert len(table) == 16 and (table.status == "ok").all()
    assert sorted(table.n.unique()) == [3, 5] and set(table.controller) == {"super_twisting",
                                                                             "smc1"}
    assert table.radius_error_max.between(0.0, 0.2).all() and table.radius_error_max.nunique() > 8
    assert meta["cell_columns"] == ["controller", "n"]
    assert meta["study"]["builder"]["builder"].endswith("ring_team")


def test_factor_keys_come_from_names_not_positions():
    """Adding a factor, or listing the factors in another order, leaves every other factor's
    draws bit for bit unchanged."""
    one = _study(random=[InitialOffset(Normal(0.0, 0.1))])
    two = _study(random=[NoiseScale(Uniform(0.5, 1.5)), ParameterError(RelativeError(0.1)),
                         InitialOffset(Normal(0.0, 0.1))])
    t1, s1 = _draws(one)
    t2, s2 = _draws(two)
    np.testing.assert_array_equal(np.asarray(t1.x0), np.asarray(t2.x0))
    np.testing.assert_array_equal(np.asarray(t1.seeds), np.asarray(t2.seeds))
    assert not np.array_equal(np.asarray(t2.plant.r), np.asarray(t1.plant.r))  # perturbed
    assert key_id("x0_offset") == BUILTIN_KEY_IDS["x0_offset"]
    assert key_id("radius_error") >= 1024 and key_id("radius_error") != key_id("radius_errors")


def test_an_error_on_one_named_parameter_leaves_the_others_nominal():
    study = _study(random=[ParameterError(RelativeError(0.2), parameters=("r",))])
    teams, sampled = _draws(study)
    r, a, b = (np.asarray(getattr(teams.plant, p)) for p in ("r", "a", "b"))
    assert np.all(np.abs(r / 0.04 - 1) <= 0.2 + 1e-6) and np.unique(r).size == r.size
    np.testing.assert_array_equal(a, 0.25)
    np.testing.assert_array_equal(b, 0.2)
    # the same parameter draws the same factors whether perturbed alone or with the others
    every = _study(random=[ParameterError(RelativeError(0.2))])
    np.testing.assert_array_equal(np.asarray(_draws(every)[0].plant.r), r)
    np.testing.assert_allclose(np.asarray(sampled["param_error_max"]),
                               np.abs(r / 0.04 - 1).max(-1), rtol=1e-5)


def test_a_user_random_factor_changes_the_team_and_reaches_the_table(tmp_path):
    heading = RandomFactor("heading", Uniform(-math.pi, math.pi), shape=lambda t: (t.n_followers,),
                           apply=lambda t, v: eqx.tree_at(lambda t: t.x0, t,
                                                          t.x0.at[:, 0, 2].set(v)))
    study = _study(random=[heading])
    teams, sampled = _draws(study)
    theta = np.asarray(teams.x0)[:, :, 0, 2]
    assert np.all(np.abs(theta) <= math.pi) and np.unique(theta).size == theta.size
    np.testing.assert_allclose(np.asarray(sampled["heading_rms"]),
                               np.sqrt((theta**2).mean(-1)), rtol=1e-6)
    table, _ = read_table(run_study(study, str(tmp_path), quiet=True))
    assert "heading_rms" in table and (table.status == "ok").all()


def test_grid_factor_objects_apply_to_the_built_team(tmp_path):
    wide = GridFactor("track", (0.15, 0.3), apply=lambda t, b: eqx.tree_at(
        lambda t: (t.nominal.b, t.plant.b), t,
        (jnp.asarray(b), jnp.full_like(t.plant.b, b))))
    study = _study(grid=[wide])
    assert [float(study.base_team(c).team.nominal.b) for c in study.cells()] == [0.15, 0.3]
    table, meta = read_table(run_study(study, str(tmp_path), quiet=True))
    assert sorted(table.track.unique()) == [0.15, 0.3] and meta["cell_columns"] == ["track"]


def test_controller_objects_as_grid_values_get_labels():
    st = make_controller("super_twisting", k1=1.5, k2=1.1)
    strong = make_controller("super_twisting", k1=3.0, k2=2.2)
    study = Study(name="o", description="d", builder=EXAMPLE2,
                  grid={"controller": (st, strong, "smc1")}, teams_per_cell=2, horizon=0.01)
    g = study.grid_factor("controller")
    assert [g.label(v) for v in g.values] == ["super_twisting#0", "super_twisting#1", "smc1"]
    teams = [study.base_team(c).team for c in study.cells()]
    assert float(teams[1].controller.k1) == 3.0
    labelled = GridFactor("controller", (st, strong), labels=("st", "st_strong"))
    assert labelled.label(strong) == "st_strong"


@pytest.mark.parametrize("kw, match", [
    ({"base": {"colour": 1}}, "unknown cell key 'colour'"),
    ({"grid": {"n": (3,), "speed": (1, 2)}}, "unknown cell key 'speed'.*valid: builder "
                                              r"parameters \['a', 'controller', 'n'\]"),
    ({"random": {"param_error": Uniform(-1.0, 1.0)}}, "could become zero or negative"),
    ({"random": {"graph_density": Uniform(0.0, 2.0)}}, r"probabilities.*valid: \[0, 1\]"),
    ({"random": {"wind": Uniform(0, 1)}}, "unknown random factor 'wind'"),
    ({"base": {"Ts": 0.0007}, "horizon": 0.5}, "base value Ts = 0.0007 does not divide"),
    ({"grid": {"Ts": (0.0,)}}, r"Ts = 0.0 is invalid; valid: numbers in \[1e-06, 1.0\]"),
])
def test_mistakes_in_a_study_are_refused_when_it_is_defined(kw, match):
    with pytest.raises(ValueError, match=match):
        _study(**kw)


def test_a_factor_that_does_not_apply_to_the_model_names_both():
    study = _study(random=[ParameterError(RelativeError(0.1), parameters=("M",))])
    with pytest.raises(ValueError, match=r"perturbs \['M'\], which model Mecanum4 does not have; "
                                         r"its parameters: \['a', 'b', 'r'\]"):
        study.check()
    paper = Study(name="p", description="d", grid={"example": (1,), "model": ("paper_eq42",)},
                  random=[ParameterError(RelativeError(0.1), parameters=("M", "Kt"))],
                  teams_per_cell=2, horizon=0.01)
    with pytest.raises(ValueError, match=r"perturbs \['M', 'Kt'\], which model Omni3 does not "
                                         r"have; its parameters: \['A', 'B', 'K'\]"):
        paper.check()


def test_team_size_that_does_not_match_the_edges_is_refused():
    bad = Study(name="e", description="d", builder=EXAMPLE2,
                base={"n_followers": 5, "edges": ((-1, 0), (0, 1))}, grid={},
                teams_per_cell=2, horizon=0.01)
    with pytest.raises(ValueError, match="the edges name followers 0..1 .2 followers. but "
                                         "n_followers is 5"):
        bad.check()
    ring5 = tuple((i, (i + 1) % 5) for i in range(5)) + ((-1, 0),)
    with pytest.raises(ValueError, match="n_followers is 3 .the example's.; give n_followers=5"):
        dataclasses.replace(bad, base={"edges": ring5}).check()
    ok = dataclasses.replace(bad, base={"edges": ring5, "n_followers": 5})
    ok.check()
    assert ok.base_team(ok.cells()[0]).team.n_followers == 5


def test_builder_identity_is_part_of_the_digest(tmp_path):
    assert _study().digest() != _study(builder=lambda **kw: ring_team(**kw)).digest()
    from functools import partial

    assert _study(builder=partial(ring_team, a=0.3)).digest() != \
        _study(builder=partial(ring_team, a=0.2)).digest()
    assert EXAMPLE1 != EXAMPLE2 and _study(builder=EXAMPLE1, grid={}).digest() != \
        _study(builder=EXAMPLE2, grid={}).digest()
    # a builder defined in a study file: its source is hashed, so an edit refuses --resume
    src = textwrap.dedent('''
        from mowr_jax.paper.builder import EXAMPLE2
        from mowr_jax.studies import Study
        def build(controller="super_twisting"):
            return EXAMPLE2(controller=controller, noise_sigma=0.001)
        STUDY = Study(name="f", description="d", builder=build, grid={}, teams_per_cell=2,
                      horizon=0.01)
    ''')
    path = tmp_path / "f.py"
    path.write_text(src)
    first = load_study(str(path))
    out = str(tmp_path / "out")
    run_study(first, out, quiet=True)
    path.write_text(src.replace("0.001", "0.002"))
    second = load_study(str(path))
    assert second.digest() != first.digest()
    with pytest.raises(ValueError, match="study definition changed"):
        run_study(second, out, quiet=True, resume=True)
    assert json.load(open(os.path.join(out, "manifest.json")))["study_hash"] == first.digest()


def test_tune_and_worst_case_work_on_a_user_study(tmp_path):
    from mowr_jax.tuning import TuneSettings, Weights, tune
    from mowr_jax.tuning.worst_case import search, study_problem

    study = _study(grid={"controller": ("super_twisting", "smc1"), "n": (3, 4)},
                   random=[ParameterError(RelativeError(0.1), parameters="r")], horizon=0.2)
    settings = TuneSettings(controller="super_twisting", steps=2, teams=8, horizon=0.2,
                            validate_teams=16, grad_mode="forward", where={"n": 4},
                            weights=Weights(chatter=0.0, energy=0.0))
    result = tune(study, settings, str(tmp_path / "tune"), quiet=True)
    assert set(result.tuned) == {"k1", "k2"} and result.initial == {"k1": 1.5, "k2": 1.1}
    assert len(result.log) == 2 and np.isfinite(result.log.loss).all()
    doc = json.load(open(result.paths["gains"]))
    assert doc["study_cell"] == {"controller": "super_twisting", "n": 4}
    with pytest.raises(ValueError, match="2 cells for controller 'smc1'; choose one by \\['n'\\]"):
        tune(study, dataclasses.replace(settings, controller="smc1", where={}), str(tmp_path))
    base, cfg, box, cell, params = study_problem(study, "smc1", where={"n": 3}, horizon=0.2)
    assert box.amp == (0.0, pytest.approx(0.05)) and box.param == (0.9, 1.1) and params == ("r",)
    found = search(base, cfg, box, budget=8, starts=4, parameters=params)
    assert found["space"].names == ("r",) and np.isfinite(found["gradient"]["value"])
    with pytest.raises(ValueError, match="horizon .0.2005. must be a positive multiple of Ts"):
        study_problem(study, "smc1", where={"n": 3}, horizon=0.2005)


def test_a_registered_controller_outside_the_grid_is_tuned_in_its_cell_and_labelled():
    """A study whose controller grid is (smc1,) and the default controller to tune,
    super_twisting: the cell is smc1's with super_twisting in it, and its columns name
    super_twisting (the grid factor's label of a value it does not have was a StopIteration).
    A cell filter that names another controller than the one to tune is refused, before
    anything is built."""
    from mowr_jax.studies.table import cell_columns
    from mowr_jax.tuning.cell import cell_problem, select_cell

    study = _study(grid={"controller": ("smc1",), "n": (3, 4)}, horizon=0.2)
    cell = select_cell(study, "super_twisting", {"n": 4})
    assert cell == {"controller": "super_twisting", "n": 4}
    problem = cell_problem(study, cell, horizon=0.2)
    assert problem.columns == {"controller": "super_twisting", "n": 4}
    assert cell_columns(study, {"controller": "smc1", "n": 3}) == {"controller": "smc1", "n": 3}
    with pytest.raises(ValueError, match="'super_twisting' is not one of its values"):
        study.grid_factor("controller").label("super_twisting")
    with pytest.raises(ValueError, match="cell filter controller='smc1' is not the controller "
                                         "to tune or search, 'super_twisting'"):
        select_cell(study, "super_twisting", {"controller": "smc1", "n": 4})


def test_tables_from_the_python_api_summarise_and_empty_cells_are_quiet(recwarn):
    """SimResult.to_frame has the study table's layout (status by name); a cell with no ok run
    gets NaN statistics without a RuntimeWarning."""
    import pandas as pd

    from mowr_jax.studies.summary import summarize

    teams = mj.broadcast_team(ring_team(n=3), 4)
    frame = mj.simulate(teams, mj.SimConfig(n_steps=100)).to_frame(controller="super_twisting")
    assert list(frame.status.astype(str)) == ["ok"] * 4 and frame.run_index.tolist() == [0, 1, 2, 3]
    broken = frame.assign(controller="broken", status=pd.Categorical(["nonfinite"] * 4))
    summary = summarize(pd.concat([frame, broken], ignore_index=True)).set_index("controller")
    assert summary.loc["super_twisting", "runs"] == 4
    assert np.isfinite(summary.loc["super_twisting", "chatter_tv_rate_median"])
    for stat in ("chatter_tv_rate_median", "chatter_tv_rate_median_lo", "final_error_rms_median"):
        assert np.isnan(summary.loc["broken", stat])
    assert summary.loc["broken", "success"] == 0.0
    assert not [w for w in recwarn if issubclass(w.category, RuntimeWarning)]
