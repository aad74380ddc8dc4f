"""Studies: validation, reproducibility across chunk sizes and device counts, resume after
SIGKILL, the table and its metadata."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import textwrap
import time

import numpy as np
import pandas as pd
import pytest

from mowr_jax.randomize.distributions import Uniform
from mowr_jax.studies import Study, load_study, read_table, run_study

TINY = textwrap.dedent('''
    import math
    from mowr_jax.randomize.distributions import Normal, RelativeError, Uniform
    from mowr_jax.studies import Study
    STUDY = Study(
        name="tiny", description="test study",
        grid={"example": (2,), "controller": ("super_twisting",), "scenario": ("noise_disturbance",)},
        random={"noise_scale": Uniform(0.5, 1.5), "disturbance_phase": Uniform(0, 2 * math.pi),
                "param_error": RelativeError(0.1), "x0_offset": Normal(0.0, 0.1),
                "graph_density": Uniform(0.0, 0.5), "graph_extra_pin": Uniform(0.0, 0.3)},
        teams_per_cell=24, horizon=0.2, Ts=1e-3, seed=3)
''')


@pytest.fixture(scope="module")
def tiny_path(tmp_path_factory):
    path = tmp_path_factory.mktemp("study") / "tiny.py"
    path.write_text(TINY)
    return str(path)


@pytest.fixture(scope="module")
def reference(tiny_path, tmp_path_factory):
    out = tmp_path_factory.mktemp("ref")
    table, meta = read_table(run_study(load_study(tiny_path), str(out), chunk_size=8,
                                       quiet=True))
    return table, meta, out


def _base(**kw):
    args = dict(name="t", description="d", grid={"example": (2,)}, teams_per_cell=2,
                horizon=0.01, Ts=1e-3)
    args.update(kw)
    return args


@pytest.mark.parametrize("kw, match", [
    ({"grid": {"colour": (1,)}}, "unknown cell key 'colour'"),
    ({"grid": {"controller": ("nope",)}}, "invalid value 'nope'"),
    ({"random": {"wind": Uniform(0, 1)}}, "unknown random factor 'wind'"),
    ({"random": {"noise_scale": {"uniform": [2, 1]}}}, "noise_scale"),
    ({"teams_per_cell": 0}, "teams_per_cell"),
    ({"horizon": 0.0105}, "must divide the horizon"),
    ({"Ts": -1.0}, "Ts"),
    ({"grid": {"example": (1,), "model": ("mecanum4",)}}, "does not belong to example 1"),
])
def test_invalid_study_definitions(kw, match):
    with pytest.raises(ValueError, match=match):
        Study(**_base(**kw))


def test_unknown_study_name_lists_the_available_ones():
    with pytest.raises(ValueError, match="paper_claims"):
        load_study("no_such_study")


def test_table_columns_types_and_metadata(reference):
    table, meta, _ = reference
    assert len(table) == 24 and list(table.run_index) == list(range(24))
    assert (table.status == "ok").all()
    for col in ("study", "controller", "scenario", "status"):
        assert isinstance(table[col].dtype, pd.CategoricalDtype), col
    assert table.converged.dtype == bool and table.iae.dtype == float
    assert table.graph_algebraic_connectivity.min() > 0  # every random graph is valid
    assert table.noise_scale.between(0.5, 1.5).all()
    assert table.param_error_max.between(0.0, 0.1).all()
    assert meta["seed"] == 3 and meta["study"]["name"] == "tiny" and "versions" in meta


def test_the_summary_run_prints_counts_runs_that_are_ok_and_converged(reference):
    """`mowr-jax run` printed the shares of ok and converged runs, a 1 that read as one run of
    16; they are counts now, checked against the table with 3 runs marked diverged."""
    from mowr_jax.commands.study_cmd import run_summary

    table, meta, _ = reference
    table = table.copy()
    table["status"] = table.status.cat.add_categories(["diverged"])  # a category of its own
    table.loc[table.index[:3], "status"] = "diverged"
    table.loc[table.index[:3], "converged"] = False
    row = run_summary(table, meta).iloc[0]
    assert row.runs == 24 and row.ok == 21 == (table.status == "ok").sum()
    assert row.converged == table.converged.sum() <= 21


def test_rows_identical_for_another_chunk_size(tiny_path, reference, tmp_path):
    other, _ = read_table(run_study(load_study(tiny_path), str(tmp_path), chunk_size=5,
                                    quiet=True))
    pd.testing.assert_frame_equal(other, reference[0])


def test_resume_after_sigkill_and_two_devices(tiny_path, reference, tmp_path):
    """A run killed with SIGKILL after its first part, then resumed, gives exactly the table of
    an uninterrupted run; the interrupted run uses 2 CPU devices, the reference 1."""
    out = tmp_path / "killed"
    cmd = [sys.executable, "-m", "mowr_jax.cli", "run", tiny_path, "--out", str(out),
           "--chunk-size", "8", "--quiet", "--devices", "2"]
    # without the suite's compilation cache: its hits make the rest of the run finish within
    # the polling interval after the first part, so the kill would interrupt nothing
    env = {k: v for k, v in os.environ.items()
           if not k.startswith(("JAX_COMPILATION_CACHE", "JAX_PERSISTENT_CACHE"))}
    env["MOWR_JAX_COMPILE_CACHE"] = "off"
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, env=env)
    manifest = out / "manifest.json"
    deadline = time.time() + 240
    while time.time() < deadline and proc.poll() is None:
        try:
            if json.loads(manifest.read_text())["finished"]:
                break
        except (OSError, ValueError, KeyError):
            pass
        time.sleep(0.05)
    if proc.poll() is None:
        proc.send_signal(signal.SIGKILL)
    proc.wait()
    assert not (out / "table.parquet").exists() or proc.returncode == 0
    # resume in a subprocess with 2 devices too (device count must be set before jax starts)
    done = subprocess.run(cmd + ["--resume"], capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    resumed, _ = read_table(str(out))
    pd.testing.assert_frame_equal(resumed, reference[0])


def _free_port() -> int:
    import socket

    with socket.socket() as sock:
        sock.bind(("localhost", 0))
        return sock.getsockname()[1]


def test_two_jax_distributed_processes_give_the_single_process_table(tiny_path, reference,
                                                                     tmp_path):
    """Two local CPU processes under jax.distributed, each running its share of the chunks
    into one directory: the consolidated table equals the single-process one, row for row."""
    out = tmp_path / "multi"
    port = _free_port()
    cmds = [[sys.executable, "-m", "mowr_jax.cli", "run", tiny_path, "--out", str(out),
             "--chunk-size", "8", "--quiet", "--coordinator", f"localhost:{port}",
             "--num-processes", "2", "--process-id", str(p)] for p in (0, 1)]
    procs = [subprocess.Popen(c, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
             for c in cmds]
    results = [p.communicate(timeout=300) for p in procs]
    for proc, (_, stderr) in zip(procs, results):
        assert proc.returncode == 0, stderr
    parts = sorted(os.listdir(out / "parts"))  # each part with its sha256 (studies/parts.py)
    assert parts == sorted(f"part-0000-{k:05d}.parquet{s}" for k in range(3)
                           for s in ("", ".sha256"))
    table, _ = read_table(str(out))
    pd.testing.assert_frame_equal(table, reference[0])


def test_process_shares_split_the_chunks(tiny_path, reference, tmp_path):
    """The share logic without jax.distributed: process 1 of 2 first (no table yet), then
    process 0 finds every part and writes the table, equal to the single-process one."""
    study = load_study(tiny_path)
    assert run_study(study, str(tmp_path), chunk_size=8, quiet=True, process_index=1,
                     process_count=2) is None
    assert sorted(os.listdir(tmp_path / "parts")) == ["part-0000-00001.parquet",
                                                       "part-0000-00001.parquet.sha256"]
    path = run_study(study, str(tmp_path), chunk_size=8, quiet=True, process_index=0,
                     process_count=2)
    pd.testing.assert_frame_equal(read_table(path)[0], reference[0])
    with pytest.raises(ValueError, match="process_index must be in 0..1"):
        run_study(study, str(tmp_path / "x"), process_index=2, process_count=2)


def test_resume_refuses_a_changed_study(tiny_path, tmp_path):
    study = load_study(tiny_path)
    run_study(study, str(tmp_path), chunk_size=24, quiet=True)
    with pytest.raises(ValueError, match="seed changed"):
        run_study(study.with_overrides(seed=4), str(tmp_path), chunk_size=24, resume=True,
                  quiet=True)
    # the identical, complete run is not redone; another study into the same place is refused
    before = os.path.getmtime(tmp_path / "table.parquet")
    assert run_study(study, str(tmp_path), chunk_size=24, quiet=True).endswith("table.parquet")
    assert os.path.getmtime(tmp_path / "table.parquet") == before
    with pytest.raises(ValueError, match="already holds another run"):
        run_study(study.with_overrides(seed=5), str(tmp_path), chunk_size=24, quiet=True)


def test_resume_refuses_a_run_started_on_another_time_loop(tiny_path, tmp_path, monkeypatch):
    """The native kernel and XLA's loop differ in the last bit: a run started on one is never
    continued on the other (its versions record the time loop)."""
    from mowr_jax.engine import native

    study = load_study(tiny_path)
    run_study(study, str(tmp_path), chunk_size=24, quiet=True)
    assert native.describe().startswith("native: ")
    monkeypatch.setenv("CXX", "/nonexistent/c++")  # now auto would run XLA's loop
    assert native.describe() == "xla: no C++ compiler was found (set CXX, or install g++)"
    with pytest.raises(ValueError, match="time-loop version changed.*native: .*xla: no C"):
        run_study(study, str(tmp_path), chunk_size=24, resume=True, quiet=True)


def test_a_study_on_xla_s_loop_on_request(tiny_path, tmp_path):
    """run_study(kernel='xla') (`run --kernel xla`): XLA's loop, recorded as requested, and
    not continued on the native kernel; a bad kernel is refused before anything runs."""
    import json

    study = load_study(tiny_path)
    run_study(study, str(tmp_path / "x"), chunk_size=24, quiet=True, kernel="xla")
    manifest = json.loads((tmp_path / "x" / "manifest.json").read_text())
    assert manifest["versions"]["time_loop"] == "xla: requested (kernel='xla')"
    with pytest.raises(ValueError, match="time-loop version changed"):
        run_study(study, str(tmp_path / "x"), chunk_size=24, resume=True, quiet=True)
    with pytest.raises(ValueError, match=r"kernel \(--kernel\) must be one of"):
        run_study(study, str(tmp_path / "y"), quiet=True, kernel="fast")
    assert not (tmp_path / "y").exists()


def test_unwritable_output_is_a_clear_error(tiny_path, tmp_path):
    locked = tmp_path / "locked"
    locked.mkdir()
    os.chmod(locked, 0o500)
    try:
        if os.access(locked, os.W_OK):  # running as root: permissions are not enforced
            blocker = tmp_path / "file"
            blocker.write_text("x")
            target = str(blocker / "sub")  # a path under a regular file cannot be created
        else:
            target = str(locked / "out")
        with pytest.raises((ValueError, OSError)):
            run_study(load_study(tiny_path), target, quiet=True)
    finally:
        os.chmod(locked, 0o700)


def test_summarize_statistics_and_intervals():
    """Success rate and quantiles against direct computation; the CI contains the estimate and
    has the binomial width for the success rate (n = 400, p = 0.75: 1.96 sqrt(p(1-p)/n) = 0.042
    half-width; the exact Clopper-Pearson interval agrees within 25 %; its closed forms and the
    order-statistic intervals are tested in test_statistics.py)."""
    from mowr_jax.reports.study_summary import summary_markdown
    from mowr_jax.studies.summary import summarize

    rng = np.random.default_rng(0)
    n = 400
    converged = rng.uniform(size=n) < 0.75
    frame = pd.DataFrame({
        "controller": ["a"] * n, "status": ["ok"] * n, "converged": converged,
        "consensus_time": np.where(converged, rng.uniform(1, 2, n), np.nan),
        "chatter_tv_rate": rng.uniform(0, 10, n), "chatter_hf_fraction": rng.uniform(0, 1, n),
        "final_error_rms": rng.uniform(0, 1, n)})
    s = summarize(frame).iloc[0]
    assert s.runs == n and s.success == pytest.approx(converged.mean())
    half = (s.success_hi - s.success_lo) / 2
    assert half == pytest.approx(1.96 * np.sqrt(0.75 * 0.25 / n), rel=0.25)
    ct = np.where(converged, frame.consensus_time, np.inf)
    assert s.consensus_time_median == pytest.approx(np.quantile(ct, 0.5, method="inverted_cdf"))
    assert s.consensus_time_p90 == np.inf  # fewer than 90 % converged
    assert s.chatter_tv_rate_median_lo <= s.chatter_tv_rate_median <= s.chatter_tv_rate_median_hi
    assert "consensus_time_median" in summary_markdown(summarize(frame))


def test_cli_summarize_and_plot(reference, capsys):
    from mowr_jax.cli import main

    _, _, out = reference
    assert main(["summarize", str(out), "--format", "csv"]) == 0
    csv = capsys.readouterr().out
    assert csv.splitlines()[0].startswith("example,") and "success_lo" in csv
    assert main(["plot", str(out)]) == 0
    paths = capsys.readouterr().out.split()
    assert len(paths) >= 2
    for p in paths:
        assert open(p, "rb").read(4) == b"\x89PNG" and os.path.getsize(p) > 5000


def test_every_shipped_study_loads_and_validates():
    from mowr_jax.studies import available_studies

    names = available_studies()
    assert {"paper_claims", "noise_disturbance_map", "parameter_error", "graph_robustness",
            "gain_map", "sampling_period"} <= set(names)
    for name in names:
        study = load_study(name)
        assert study.cells() and study.teams_per_cell >= 100


def test_numeric_grid_factors_reach_the_runs(tmp_path):
    """Team size, sampling period, gain scale and error size set per cell as declared."""
    import dataclasses

    study = load_study("graph_robustness")
    study = dataclasses.replace(
        study, grid={"example": (2,), "controller": ("super_twisting",), "n_followers": (3, 5),
                     "Ts": (0.001, 0.002), "k1_scale": (2.0,), "param_error_size": (0.2,)},
        random=dict(study.random), teams_per_cell=3, horizon=0.02)
    table, _ = read_table(run_study(study, str(tmp_path), quiet=True))
    assert sorted(table.n_followers.unique()) == [3, 5] and sorted(table.Ts.unique()) == [0.001,
                                                                                         0.002]
    assert (table.graph_edges >= table.n_followers - 1).all()  # a spanning tree at least
    assert table.param_error_max.between(0.0, 0.2).all() and (table.param_error_max > 0).all()
    assert (table.status == "ok").all() and (table.k1_scale == 2.0).all()
    with pytest.raises(ValueError, match="does not divide"):
        dataclasses.replace(study, grid={"Ts": (0.003,)}, random={}, horizon=0.02)


@pytest.mark.parametrize("argv, needle", [
    (["run", "no_such_study"], "unknown study 'no_such_study'"),
    (["run", "paper_claims", "--teams", "0"], "--teams"),
    (["run", "paper_claims", "--chunk-size", "-3"], "--chunk-size"),
    (["summarize", "/nonexistent/result"], "no result table"),
    (["run", "paper_claims", "--coordinator", "localhost:1234"],
     "--coordinator given without --num-processes, --process-id"),
    (["run", "paper_claims", "--coordinator", "localhost:1", "--num-processes", "2",
      "--process-id", "2"], "--process-id must be in 0..1, got 2"),
    (["run", "paper_claims", "--coordinator", "nohost", "--num-processes", "2",
      "--process-id", "0"], "HOST:PORT"),
])
def test_cli_bad_input_is_one_line_and_nonzero(argv, needle, capsys):
    """Section 6: bad input gives a non-zero exit and a one-line error naming the problem,
    before anything is compiled (these return in well under a second)."""
    from mowr_jax.cli import main

    try:
        code = main(argv)
    except SystemExit as exit_:  # argparse errors
        code = exit_.code
    err = capsys.readouterr().err.strip().splitlines()
    assert code != 0 and any(needle in line for line in err), err
    assert len([line for line in err if "error" in line]) == 1


def test_invalid_study_file_is_a_clear_error(tmp_path):
    bad = tmp_path / "bad.py"
    bad.write_text("from mowr_jax.studies import Study\n"
                   "STUDY = Study(name='b', description='d', grid={'example': (2,)},\n"
                   "              random={'noise_scale': {'normal': {'mean': 1, 'sigma': -1}}})\n")
    with pytest.raises(ValueError, match="noise_scale"):
        load_study(str(bad))
    empty = tmp_path / "empty.py"
    empty.write_text("X = 1\n")
    with pytest.raises(ValueError, match="must define STUDY"):
        load_study(str(empty))


def test_disturbance_family_and_leader_factors(tmp_path):
    """The disturbance family grid factor builds the intended disturbance; the leader reference
    is randomised per run; both reach the table."""
    import dataclasses as dc

    from mowr_jax.paper.examples import build_team, example_spec

    spec = example_spec(2, "noise_disturbance", "super_twisting")
    step = build_team(dc.replace(spec, disturbance_family="step")).disturbance
    assert np.all(np.asarray(step.step_amp) == 0.1) and np.all(np.asarray(step.amp) == 0)
    col = build_team(dc.replace(spec, disturbance_family="colored")).disturbance
    assert col.colored and np.allclose(np.asarray(col.colored_sigma), 0.1 / np.sqrt(2))
    with pytest.raises(ValueError, match="disturbance_family must be one of"):
        build_team(dc.replace(spec, disturbance_family="gusts"))
    study = Study(name="fam", description="d", grid={
        "example": (2,), "controller": ("super_twisting",),
        "disturbance_family": ("sinusoid", "step", "colored")},
        random={"leader_offset": Uniform(-0.5, 0.5), "leader_amp_scale": Uniform(0.5, 2.0),
                "disturbance_amp_scale": Uniform(0.5, 1.5)},
        teams_per_cell=4, horizon=0.3, Ts=1e-3)
    table, _ = read_table(run_study(study, str(tmp_path), quiet=True))
    assert set(table.disturbance_family.cat.categories) == {"colored", "sinusoid", "step"}
    assert (table.status == "ok").all()
    assert table.leader_offset_rms.between(0.0, 0.5).all() and table.leader_offset_rms.nunique() == 12
    scaled = table.disturbance_amp / 0.1  # the used amplitude is the drawn scale times 0.1
    np.testing.assert_allclose(scaled, table.disturbance_amp_scale, rtol=1e-5)
    # the family changes the closed loop
    by_family = table.set_index(["disturbance_family", table.run_index % 4]).iae.unstack(0)
    assert (by_family["step"] != by_family["sinusoid"]).all()


def test_graph_columns_compute_each_distinct_graphs_eigenvalues_once(monkeypatch):
    """The table's algebraic connectivity min Re eig(L + B), against numpy's eigenvalues of
    each run's matrix on its own (the same values, bit for bit): computed once per distinct
    graph of the batch (O(N^3) a run on the host, 22 ms at 300 followers), for one fixed graph,
    for a few graphs interleaved, for one adjacency under other pinnings, and NaN, without an
    error, for a run whose graph has a non-finite weight (a user's factor can draw one)."""
    from mowr_jax.studies import table

    rng = np.random.default_rng(7)
    n = 30
    a = np.where(rng.random((n, n)) < 0.1, rng.uniform(0.5, 2.0, (n, n)), 0.0)
    np.fill_diagonal(a, 0.0)
    b = (rng.random(n) < 0.2).astype(float)

    eigvals, seen = np.linalg.eigvals, []

    def own(adjacency, pinning):  # independent: L + B written out, one run at a time
        lb = np.diag(adjacency.sum(1) + pinning) - adjacency
        return float(np.min(eigvals(lb).real))

    monkeypatch.setattr(np.linalg, "eigvals", lambda m: seen.append(len(m)) or eigvals(m))
    fixed = table.graph_columns(np.stack([a] * 6), np.stack([b] * 6))
    assert seen == [1]
    assert fixed["graph_algebraic_connectivity"].tolist() == [own(a, b)] * 6
    assert fixed["graph_edges"].tolist() == [int((a > 0).sum())] * 6
    other = a.copy()
    other[3, 4] = 0.0 if other[3, 4] else 1.0
    third = a * 1.5
    graphs = [a, other, a, third, other, a]
    mixed = table.graph_columns(np.stack(graphs), np.stack([b] * 6))
    assert seen == [1, 3]
    assert mixed["graph_algebraic_connectivity"].tolist() == [own(g, b) for g in graphs]
    pins = np.stack([b] * 5 + [1.0 - b])  # the same adjacency, another pinning
    pinned = table.graph_columns(np.stack([a] * 6), pins)
    assert seen == [1, 3, 2]
    assert pinned["graph_algebraic_connectivity"].tolist() == [own(a, p) for p in pins]
    bad = np.stack([a, a, a])
    bad[1, 3, 4], bad[2, 5, 6] = np.nan, np.inf
    broken = table.graph_columns(bad, np.stack([b] * 3))["graph_algebraic_connectivity"]
    assert seen == [1, 3, 2, 1]
    assert broken[0] == own(a, b) and np.isnan(broken[1:]).all()
    assert np.isnan(table.graph_columns(bad[1:], np.stack([b] * 2))[
        "graph_algebraic_connectivity"]).all()


def test_a_user_factor_drawing_non_finite_edge_weights_does_not_stop_the_study(tmp_path):
    """A user's RandomFactor scales every edge weight by a draw that is sometimes NaN or inf:
    the study completes; those runs are invalid and have no algebraic connectivity (numpy's
    eigenvalues refuse such a matrix: before, the whole chunk's table raised); the others
    have theirs."""
    import equinox as eqx
    import jax.numpy as jnp

    from mowr_jax.studies import RandomFactor

    def spoil_weights(team, v):  # v < 0.3: NaN, v > 0.8: inf, else a finite scale
        scale = jnp.where(v < 0.3, jnp.nan, jnp.where(v > 0.8, jnp.inf, 1.0 + v))
        return eqx.tree_at(lambda t: t.topology.adjacency, team, team.topology.adjacency * scale)

    factor = RandomFactor("weight_draw", Uniform(0.0, 1.0), apply=spoil_weights)
    study = Study(name="bad_weights", description="user factor drawing non-finite weights",
                  grid={"example": (2,), "controller": ("super_twisting",)},
                  random=[factor], teams_per_cell=12, horizon=0.02, seed=3)
    table, _ = read_table(run_study(study, str(tmp_path / "out"), chunk_size=8, quiet=True))
    v = table["weight_draw"].to_numpy()
    spoiled = (v < 0.3) | (v > 0.8)
    assert 0 < spoiled.sum() < len(table)  # both kinds occur in this seed
    lam = table["graph_algebraic_connectivity"].to_numpy()
    np.testing.assert_array_equal(np.isnan(lam), spoiled)
    assert (lam[~spoiled] > 0).all()
    # NaN on every edge cuts the graph (invalid_graph comes first), inf is an inadmissible draw
    assert set(table["status"].astype(str)[spoiled]) <= {"invalid_graph", "invalid_parameters"}
    assert (table["status"].astype(str)[~spoiled] == "ok").all()
