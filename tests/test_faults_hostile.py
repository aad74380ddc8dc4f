"""Fault injection, a second hostile pass (issue 11): cases the issue does not name, in its
classes, each of which failed before (a traceback, an unclear message, a stray directory or a
silent wrong result), and a few clean cases kept as regressions.

Classes: study files whose user code fails (a builder raising, random factors whose apply,
record or shape is wrong, repeated grid values, absurd team counts, paths that are no study
file); flags (empty paths, absurd counts, the file system root as --out); result directories
(a table copied from another run, directories where files belong, a run stopped before its
first part); `tune` / `worst-case` failing early; `reproduce --out` and `--config`; SIGTERM
mid-run; the Python API with arguments of the wrong type.

Every test asserts the exit code, that the one-line message names the problem and the file,
flag or field, and what the directory holds afterwards. Helpers and the tiny study (one cell,
6 teams, 0.05 s, chunks of 2) come from test_faults.py.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time

import pandas as pd
import pytest
import test_faults
from test_faults import CHUNK, TINY, assert_no_stray, cli, copy_run, one_error, snapshot

from mowr_jax.studies import load_study, read_table, run_study

files = test_faults.files  # the study file and its variant: test_faults' fixture

HEAD = TINY.split("STUDY = Study(")[0] + (
    "import equinox as eqx\nimport jax.numpy as jnp\n"
    "from mowr_jax.studies.factors import RandomFactor\n")


def study_text(random="{}", extra="", teams="6", grid=None, pre=""):
    grid = grid or ('{"example": (2,), "controller": ("super_twisting",), '
                    '"scenario": ("noise_disturbance",)}')
    return (HEAD + pre + f"STUDY = Study(name='tiny', description='d', grid={grid}, "
            f"random={random}, teams_per_cell={teams}, horizon=0.05, Ts=1e-3, seed=3{extra})\n")


def factor(apply="lambda t, v: t", shape="()", record="None"):
    return (f"[RandomFactor('hd', Uniform(-1.0, 1.0), shape={shape}, apply={apply}, "
            f"record={record})]")


@pytest.fixture(scope="module")
def runs(files, tmp_path_factory):
    root = tmp_path_factory.mktemp("runs")
    out = {name: run_study(load_study(files[name]), str(root / name), chunk_size=2,
                           quiet=True)[:-len("/table.parquet")] for name in ("tiny", "other")}
    out["table"] = read_table(out["tiny"])[0]
    return out


@pytest.fixture
def no_simulation(monkeypatch):
    import mowr_jax.engine

    def refuse(*args, **kwargs):
        raise AssertionError("a simulation was started")

    monkeypatch.setattr(mowr_jax.engine, "simulate_async", refuse)


# ------------------------------------------------------------------ study files: user code
STUDIES = {
    "builder_raises": (
        study_text(extra=", builder=b", pre="def b(example=2, controller='x', scenario='y'):\n"
                                            "    raise RuntimeError('boom')\n"),
        "building a cell's team failed: RuntimeError: boom ({file}, line"),
    "apply_raises": (study_text(factor("lambda t, v: 1 / 0")),
                     "random factor 'hd' fails on the cell's team: ZeroDivisionError"),
    "apply_returns_none": (study_text(factor("lambda t, v: None")),
                           "random factor 'hd': its apply must return the team it is given "
                           "with new values, got NoneType"),
    "apply_returns_the_value": (study_text(factor("lambda t, v: v")),
                                "its apply must return the team it is given with new values, "
                                "got an array of shape ()"),
    "apply_wrong_shape": (
        study_text(factor("lambda t, v: eqx.tree_at(lambda t: t.x0, t, jnp.zeros((7,)))")),
        "got team.x0 of shape (7,)"),
    "apply_wrong_dtype": (
        study_text(factor("lambda t, v: eqx.tree_at(lambda t: t.x0, t, t.x0.astype(jnp.int32))")),
        "got team.x0 of shape (3, 1, 3) int32"),
    "apply_python_branch": (study_text(factor("lambda t, v: t if v > 0 else t")),
                            "fails on the cell's team: TracerBoolConversionError"),
    "record_not_scalar": (study_text(factor(record="lambda v: {'hd': jnp.ones(3)}")),
                          "records 'hd' with shape (3,); a recorded value must be a scalar"),
    "record_not_dict": (study_text(factor(record="lambda v: 5")),
                        "its record must return a dict of column name -> scalar, got int"),
    "record_raises": (study_text(factor(record="lambda v: {}['x']")),
                      "fails on the cell's team: KeyError: 'x' ({file}, line"),
    "record_a_metric_column": (study_text(factor(record="lambda v: {'iae': v}")),
                               "records the column 'iae', a name the table already uses"),
    "record_the_seed_column": (study_text(factor(record="lambda v: {'seed': v}")),
                               "records the column 'seed', a name the table already uses"),
    "shape_negative": (study_text(factor(shape="(-1,)")),
                       "its shape must be a tuple of whole numbers >= 0, got (-1,)"),
    "shape_not_a_tuple": (study_text(factor(shape="lambda t: 'x'")),
                          "its shape must be a tuple of whole numbers >= 0, got 'x'"),
    "grid_value_repeated": (
        study_text(grid='{"example": (2, 2), "controller": ("super_twisting",)}'),
        "grid factor 'example' repeats the value 2 (two cells alike)"),
    "teams_beyond_2_32": (study_text(teams=str(10**30)),
                          "at most 4294967296 (2^32: a run's index is folded into its 32-bit "
                          "key)"),
    "study_a_list": (HEAD + "STUDY = [1, 2]\n", "defines STUDY as list; it must define STUDY"),
}


@pytest.mark.parametrize("kind", list(STUDIES))
def test_study_whose_user_code_fails_is_one_line_before_anything_is_written(
        kind, tmp_path, no_simulation):
    """Before: tracebacks from inside jit (apply / record / shape raising), the engine's own
    validation naming no factor, a record silently overwriting a table column, a repeated grid
    value giving two identical cells, and a run of 10^30 teams filling the memory; each left a
    manifest.json of a run that never started. After: one line naming the cell and the factor
    (and the study file's line for an exception), nothing written."""
    text, needle = STUDIES[kind]
    path = tmp_path / f"{kind}.py"
    path.write_text(text)
    out = tmp_path / "out"
    code, _, err = cli(["run", path, "--out", out, *CHUNK, "--quiet"])
    line = one_error(err)
    assert code == 2 and needle.format(file=path) in line, line
    assert not out.exists()


@pytest.mark.parametrize("kind", ["directory", "missing", "not_py"])
def test_study_path_that_is_no_study_file(kind, tmp_path, no_simulation):
    path = tmp_path / {"directory": "dir.py", "missing": "missing.py", "not_py": "s.txt"}[kind]
    if kind == "directory":
        path.mkdir()
    elif kind == "not_py":
        path.write_text(TINY)
    needle = {"directory": "is a directory; give a .py study file",
              "missing": "does not exist", "not_py": "is not a .py file"}[kind]
    code, _, err = cli(["run", path, "--out", tmp_path / "out", *CHUNK])
    line = one_error(err)
    assert code == 2 and f"{str(path)!r} {needle}" in line, line
    assert not (tmp_path / "out").exists()


# ------------------------------------------------------------------ flags
EMPTY_PATHS = [
    ("run", ["run", "STUDY", "--out", ""], "--out"),
    ("run_gains", ["run", "STUDY", "--gains", ""], "--gains"),
    ("plot", ["plot", "RESULT", "--out", ""], "--out"),
    ("tune", ["tune", "STUDY", "--out", ""], "--out"),
    ("worst_case", ["worst-case", "STUDY", "--out", ""], "--out"),
    ("worst_case_gains", ["worst-case", "STUDY", "--gains", " "], "--gains"),
    ("reproduce", ["reproduce", "--out", ""], "--out"),
    ("reproduce_config", ["reproduce", "--config", ""], "--config"),
    ("notebook", ["notebook", "--copy", ""], "--copy"),
]


@pytest.mark.parametrize("name,argv,flag", EMPTY_PATHS, ids=[e[0] for e in EMPTY_PATHS])
def test_empty_path_is_refused_not_replaced_by_the_default(name, argv, flag, files, runs,
                                                           tmp_path, monkeypatch):
    """Before: an empty --out / --gains / --copy was silently the default (a run into
    results/..., gains ignored). After: argparse's one line, exit 2, nothing written."""
    monkeypatch.chdir(tmp_path)
    argv = [files["tiny"] if a == "STUDY" else runs["tiny"] if a == "RESULT" else a
            for a in argv]
    before = snapshot(runs["tiny"])
    code, stdout, err = cli(argv)
    line = one_error(err)
    assert code == 2 and stdout == "" and f"argument {flag}: expected a path" in line, line
    assert os.listdir(tmp_path) == [] and snapshot(runs["tiny"]) == before


@pytest.mark.parametrize("command", ["run", "simulate", "bench", "tune"])
def test_team_count_beyond_2_32_is_refused_by_the_parser(command, files):
    argv = [command] + ([files["tiny"]] if command in ("run", "tune") else [])
    code, _, err = cli([*argv, "--teams", 2**32 + 1])
    line = one_error(err)
    assert code == 2 and "argument --teams" in line and "1..2^32" in line, line


def test_simulate_team_count_beyond_the_memory_is_refused(no_simulation):
    """Before: --teams 2^32 started allocating (an out-of-memory kill). After: one line."""
    code, stdout, err = cli(["simulate", "--teams", 2**32, "--steps", "1"])
    line = one_error(err)
    assert code == 2 and stdout == "" and "--teams 4294967296: the teams alone take" in line
    assert "of this machine's" in line, line


def test_more_part_files_than_a_run_can_plan_is_refused(files, tmp_path, no_simulation):
    """Before: 10^7 teams in chunks of 1 built a plan of 10^7 chunks first."""
    out = tmp_path / "out"
    code, _, err = cli(["run", files["tiny"], "--out", out, "--teams", 10**7, "--chunk-size",
                        1, "--devices", 1])
    line = one_error(err)
    assert code == 2 and "10000000 part files of chunk_size (--chunk-size) 1; at most" in line
    assert not out.exists()


def test_root_of_the_file_system_as_out_is_refused(files, no_simulation):
    """Before: `run --out /` (as root) wrote manifest.json, parts/ and table.parquet into /."""
    before = set(os.listdir("/"))
    code, _, err = cli(["run", files["tiny"], "--out", "/", *CHUNK])
    line = one_error(err)
    assert code == 2 and "--out '/' is the root of the file system" in line, line
    assert set(os.listdir("/")) == before


# ------------------------------------------------------------------ result directories
def test_table_copied_from_another_run_is_refused_then_rebuilt_by_resume(files, runs,
                                                                        tmp_path):
    """Before: `run` on the directory said 'complete' and `summarize` summarised the other
    study's rows. After: both refuse naming the table; --resume rebuilds the reference."""
    out = copy_run(runs["tiny"], tmp_path / "out", table=True)
    table = os.path.join(out, "table.parquet")
    shutil.copy(os.path.join(runs["other"], "table.parquet"), table)
    code, _, err = cli(["run", files["tiny"], "--out", out, *CHUNK, "--quiet"])
    line = one_error(err)
    assert code == 2 and f"{table} belongs to another run: its study_hash" in line, line
    assert "--resume" in line
    code, stdout, err = cli(["summarize", out])
    line = one_error(err)
    assert code == 2 and stdout == "" and f"{table} is not the table of the run in" in line
    code, _, err = cli(["run", files["tiny"], "--out", out, *CHUNK, "--quiet", "--resume"])
    assert code == 0, err
    pd.testing.assert_frame_equal(read_table(out)[0], runs["table"])
    assert_no_stray(out)


@pytest.mark.parametrize("where", ["table.parquet", "parts/part-0000-00001.parquet",
                                   "parts/part-0000-00001.parquet.sha256"])
@pytest.mark.parametrize("resume", [False, True])
def test_directory_where_the_run_writes_a_file_is_refused_before_simulating(
        where, resume, files, runs, tmp_path, no_simulation):
    """Before: a part or checksum that is a directory was taken as damaged, its chunk
    simulated, then the write failed; table.parquet as a directory gave 'no result table at
    .../table.parquet/table.parquet'. After: refused naming it, nothing changed."""
    out = copy_run(runs["tiny"], tmp_path / "out")
    path = os.path.join(out, where)
    if os.path.exists(path):
        os.remove(path)
    os.mkdir(path)
    before = snapshot(out)
    code, _, err = cli(["run", files["tiny"], "--out", out, *CHUNK, "--quiet"]
                       + (["--resume"] if resume else []))
    line = one_error(err)
    assert code == 2 and f"{path} is a directory, where the run writes a file" in line, line
    assert snapshot(out) == before and os.path.isdir(path)


def test_summarize_a_table_that_is_a_directory(runs, tmp_path):
    out = copy_run(runs["tiny"], tmp_path / "out")
    os.mkdir(os.path.join(out, "table.parquet"))
    code, stdout, err = cli(["summarize", out])
    line = one_error(err)
    assert code == 2 and stdout == "" and "table.parquet is a directory, not a result table" \
        in line, line


def test_run_stopped_before_its_first_part_leaves_nothing(files, tmp_path, monkeypatch):
    """Before: a run interrupted (or failing) before its first part left manifest.json and
    parts/ of a run that never started. After: the directories it created are gone."""
    import mowr_jax.engine

    def interrupted(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(mowr_jax.engine, "simulate_async", interrupted)
    out = tmp_path / "new" / "out"
    code, _, err = cli(["run", files["tiny"], "--out", out, *CHUNK, "--quiet"])
    assert code == 130 and "interrupted" in err and "Traceback" not in err, err
    assert not (tmp_path / "new").exists()


def _terminated_run(study_text: str, teams: int, where) -> tuple[subprocess.Popen, str]:
    """A run of the study with ``teams`` teams per cell in ``where``/out, sent SIGTERM once two
    of its parts are written: (process, its error output)."""
    study = where / "long.py"
    study.write_text(study_text.replace("teams_per_cell=6", f"teams_per_cell={teams}"))
    out = where / "out"
    argv = [sys.executable, "-m", "mowr_jax.cli", "run", str(study), "--out", str(out),
            *CHUNK]
    proc = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.time() + 120
    while time.time() < deadline and proc.poll() is None and \
            len([p for p in os.listdir(out / "parts") if p.endswith(".parquet")]
                if (out / "parts").is_dir() else []) < 2:
        time.sleep(0.02)
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=120)
    return proc, err


def test_sigterm_mid_run_is_one_line_and_resume_completes(files, runs, tmp_path):
    """Before: SIGTERM killed the run silently (status -15, temporaries possibly left). After:
    one line, 143, every finished part kept and verified; --resume completes the table.

    The signal goes out once two parts are on disk; a run whose other chunks all finish before
    it arrives (a loaded machine: CI once skipped the check with 40 teams) is run again, ten
    times longer, so that the check is never skipped."""
    for teams in (200, 2000):
        where = tmp_path / f"teams_{teams}"
        where.mkdir()
        proc, err = _terminated_run(open(files["tiny"]).read(), teams, where)
        if proc.returncode != 0:
            break
    else:
        pytest.fail("the runs of 200 and 2000 teams finished before SIGTERM arrived")
    study, out = where / "long.py", where / "out"
    line = [x for x in err.splitlines() if "terminated" in x]
    assert proc.returncode == 143 and "Traceback" not in err, err
    assert line == ["mowr-jax run: terminated (finished chunks are kept: rerun with --resume "
                    "to continue)"], err
    assert_no_stray(out)
    code, _, err = cli(["run", study, "--out", out, *CHUNK, "--quiet", "--resume"])
    assert code == 0, err
    table = read_table(str(out))[0]
    assert list(table.run_index) == list(range(teams))
    pd.testing.assert_frame_equal(table.iloc[:6].drop(columns="study"),
                                  runs["table"].drop(columns="study"), check_categorical=False)
    assert_no_stray(out)


# ------------------------------------------------------------------ tune / worst-case
TUNE = ["--steps", 1, "--teams", 2, "--validate-teams", 2, "--quiet"]
EARLY = [
    ("tune_bad_cell", ["tune", "STUDY", *TUNE, "--horizon", 0.05, "--cell", "n=5"],
     "has no cell with controller 'super_twisting' and {'n': 5}"),
    ("tune_example_not_in_study", ["tune", "STUDY", *TUNE, "--horizon", 0.05, "--example", 1],
     "has no cell with controller 'super_twisting' and {'example': 1}"),
    ("tune_horizon_not_a_multiple", ["tune", "STUDY", *TUNE, "--horizon", 0.0505],
     "horizon (0.0505) must be a positive multiple of Ts (0.001)"),
    ("tune_horizon_too_short", ["tune", "STUDY", *TUNE, "--horizon", 0.002],
     "at least 5 are needed"),
    ("worst_case_budget", ["worst-case", "STUDY", "--budget", 3, "--starts", 2, "--horizon",
                           0.05], "budget (3) must be at least 2 x starts (2)"),
]


@pytest.mark.parametrize("name,argv,needle", EARLY, ids=[e[0] for e in EARLY])
def test_tune_and_worst_case_failing_early_leave_no_directory(name, argv, needle, files,
                                                              tmp_path, no_simulation):
    """Before: the --out directories (all the missing parents too) were created before the
    cell and the settings were checked, and stayed behind."""
    out = tmp_path / "a" / "b"
    argv = [files["tiny"] if a == "STUDY" else a for a in argv]
    code, _, err = cli([*argv, "--out", out])
    line = one_error(err)
    assert code == 2 and needle in line, line
    assert os.listdir(tmp_path) == []


# ------------------------------------------------------------------ reproduce
@pytest.fixture
def no_reproduction(monkeypatch):
    import mowr_jax.paper.reproduce as reproduce

    def refuse(*args, **kwargs):
        raise AssertionError("a simulation was started")

    monkeypatch.setattr(reproduce, "simulate_runs", refuse)


@pytest.mark.parametrize("kind", ["existing_file", "under_a_file", "proc", "root"])
def test_reproduce_out_uses_the_study_runner_checks(kind, tmp_path, no_reproduction):
    """Before: raw OSErrors ('File exists', 'No such file or directory', exit 1) after the
    arguments; now the checks of mowr_jax.studies.outdir, exit 2."""
    blocker = tmp_path / "a_file"
    blocker.write_text("keep me")
    out, needle = {"existing_file": (str(blocker), "is an existing file, not a directory"),
                   "under_a_file": (str(blocker / "x"), "cannot be written (Not a directory)"),
                   "proc": ("/proc/mowr-x", "is on a kernel pseudo file system (proc)"),
                   "root": ("/", "is the root of the file system")}[kind]
    before = snapshot(tmp_path)
    code, _, err = cli(["reproduce", "--quick", "--out", out])
    line = one_error(err)
    assert code == 2 and f"--out {out!r} {needle}" in line, line
    assert snapshot(tmp_path) == before


def _config(**changes):
    from mowr_jax.paper.reproduce import default_runs, make_config, spec_to_json

    config = make_config(True)
    config["runs"] = [spec_to_json(s) for s in default_runs()[:2]]
    config.update(changes)
    return config


CONFIGS = {
    "a_list": ([1], "expected the config.json of `mowr-jax reproduce`"),
    "settings_a_number": (_config(settings=5), "'settings' must be an object"),
    "runs_not_a_list": (_config(runs=5), "'runs' must be a non-empty list"),
    "runs_empty": (_config(runs=[]), "'runs' must be a non-empty list"),
    "seeds_wrong": (_config(seeds=[1]), "'seeds' must be two integers in [0, 2^32), got [1]"),
    "settings_unknown_field": (None, "'settings': SimConfig.__init__() got an unexpected"),
    "run_field_wrong_type": (None, "runs[0]: config.json run has fields of the wrong type"),
    "run_not_an_object": (_config(runs=[3]), "runs[0]: config.json run must be an object"),
    "not_utf8": (b"\xff\xfe{", "cannot read a JSON config"),
}


@pytest.mark.parametrize("kind", list(CONFIGS))
def test_reproduce_config_of_the_wrong_shape_is_one_line(kind, tmp_path, no_reproduction):
    """Before: KeyError / TypeError tracebacks (some after creating --out)."""
    doc, needle = CONFIGS[kind]
    if kind == "settings_unknown_field":
        doc = _config()
        doc["settings"]["nope"] = 1
    elif kind == "run_field_wrong_type":
        doc = _config()
        doc["runs"][0]["leader"] = 5
    path = tmp_path / "config.json"
    path.write_bytes(doc if isinstance(doc, bytes) else json.dumps(doc).encode())
    out = tmp_path / "out"
    code, _, err = cli(["reproduce", "--config", path, "--out", out])
    line = one_error(err)
    assert code == 2 and f"--config {str(path)!r}" in line and needle in line, line
    assert not out.exists()


def test_reproduce_gain_its_controller_lacks_names_the_gains_file(tmp_path, no_reproduction):
    path = tmp_path / "tuned_gains.json"
    path.write_text(json.dumps({"controller": "super_twisting", "gains": {"zz": 1.0}}))
    out = tmp_path / "out"
    code, _, err = cli(["reproduce", "--quick", "--out", out, "--gains", path])
    line = one_error(err)
    assert code == 2 and f"--gains {str(path)!r}: run" in line and "'zz'" in line, line
    assert not out.exists()


# ------------------------------------------------------------------ Python API
def test_run_study_arguments_of_the_wrong_type(files, tmp_path):
    study = load_study(files["tiny"])
    for call, needle in ((lambda: run_study("tiny", str(tmp_path / "o")), "study must be a"),
                         (lambda: run_study(study, None), "out_dir (--out) must be a"),
                         (lambda: run_study(study, 5), "out_dir (--out) must be a"),
                         (lambda: run_study(study, str(tmp_path / "o"), process_index="0"),
                          "process_index must be an integer")):
        with pytest.raises(ValueError) as info:
            call()
        assert needle in str(info.value)
    assert os.listdir(tmp_path) == []


@pytest.mark.parametrize("value", [3, None])
def test_load_study_and_read_table_of_the_wrong_type(value):
    with pytest.raises(ValueError, match="a study is a name or a .py file path"):
        load_study(value)
    with pytest.raises(ValueError, match="a result is a directory or table.parquet path"):
        read_table(value)


@pytest.mark.parametrize("kind", ["empty_frame", "no_rows", "other_frame", "a_list"])
def test_summarize_what_is_not_a_result_table(kind, runs):
    """Before: KeyError 'status', IndexError, AttributeError."""
    from mowr_jax.studies.summary import summarize

    table, needle = {"empty_frame": (pd.DataFrame(), "no column 'status'"),
                     "no_rows": (runs["table"].iloc[:0], "a result table with rows"),
                     "other_frame": (pd.DataFrame({"a": [1]}), "no column 'status'"),
                     "a_list": ([1, 2], "got list")}[kind]
    with pytest.raises(ValueError, match="summarize needs") as info:
        summarize(table)
    assert needle in str(info.value)


# ------------------------------------------------------------------ clean cases (regressions)
def test_out_with_spaces_and_unicode_gives_the_reference_table(files, runs, tmp_path):
    out = tmp_path / "ré sult ☃" / "x y"
    code, _, err = cli(["run", files["tiny"], "--out", out, *CHUNK, "--quiet"])
    assert code == 0, err
    pd.testing.assert_frame_equal(read_table(str(out))[0], runs["table"])
    code, stdout, err = cli(["summarize", out])
    assert code == 0 and "| super_twisting |" in stdout, err


def test_valid_random_factor_and_chunk_larger_than_the_study(tmp_path):
    """A RandomFactor that does apply passes the checks; the rows do not depend on the chunk
    size, even one far beyond the team count."""
    path = tmp_path / "heading.py"
    path.write_text(study_text(factor("lambda t, v: eqx.tree_at(lambda t: t.x0, t, t.x0 + v)")))
    tables = []
    for chunk in (2, 10**6):
        out = tmp_path / f"c{chunk}"
        code, _, err = cli(["run", path, "--out", out, "--chunk-size", chunk, "--devices", 1,
                            "--quiet"])
        assert code == 0, err
        tables.append(read_table(str(out))[0])
    assert tables[0].hd.notna().all() and tables[0].hd.nunique() == 6
    pd.testing.assert_frame_equal(tables[0], tables[1])


def test_complete_run_is_recognised_and_left_alone(files, runs, tmp_path, no_simulation):
    out = copy_run(runs["tiny"], tmp_path / "out", table=True)
    before = snapshot(out)
    code, stdout, err = cli(["run", files["tiny"], "--out", out, *CHUNK])
    assert code == 0 and "this run is already complete" in err, err
    assert "6 runs of study tiny" in stdout and snapshot(out) == before


def test_study_file_given_as_a_relative_path(files, tmp_path, monkeypatch, no_simulation):
    """A relative .py path and a study name still load (the path checks are for paths)."""
    monkeypatch.chdir(os.path.dirname(files["tiny"]))
    assert load_study("tiny.py").name == "tiny"
    assert load_study("paper_claims").name == "paper_claims"
