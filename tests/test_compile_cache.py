"""The command line's persistent compilation cache (mowr_jax/compile_cache.py) and
``bench --followers`` (mowr_jax/paper/swarm.py).

The cache tests run the CLI in subprocesses with the test run's own cache variables removed
(tests/conftest.py sets JAX_COMPILATION_CACHE_DIR for the suite), so that what is tested is the
CLI's default mechanism: a second call of the same configuration compiles nothing new and gives
the same numbers; the flag and the environment variable turn it off; an unusable directory
turns it off with a warning instead of failing the run.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from mowr_jax import compile_cache

# --min-time 0: each timed run once (test_cli's bench checks the default's repeats)
TINY_BENCH = ["bench", "--teams", "8", "--steps", "5", "--numpy-teams", "2", "--numpy-steps",
              "2", "--chunk-size", "8", "--devices", "1", "--min-time", "0", "--json"]
# Where the XLA loop that `bench` times beside the native kernel is not what a test checks:
# without it a tiny bench takes about 11 s instead of 18 s (AMD EPYC, 2 cores)
KERNEL_ONLY = ["--kernel", "native"]


def _env(**extra) -> dict:
    env = {k: v for k, v in os.environ.items()
           if not k.startswith(("JAX_COMPILATION_CACHE", "JAX_PERSISTENT_CACHE",
                                "MOWR_JAX_COMPILE_CACHE"))}
    env.update(extra)
    return env


def _cli(args, env, cwd=None):
    proc = subprocess.run([sys.executable, "-m", "mowr_jax.cli", *args], capture_output=True,
                          text=True, env=env, cwd=cwd, timeout=600)
    assert proc.returncode == 0, proc.stderr
    return proc


def _programs(directory: Path) -> set[str]:
    return {p.name for p in directory.iterdir() if p.name.endswith("-cache")}


def test_requested_directory_from_flag_environment_and_default(monkeypatch, tmp_path):
    monkeypatch.delenv(compile_cache.ENV, raising=False)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    assert compile_cache.requested_directory() == tmp_path / "mowr_jax" / "xla"
    assert compile_cache.requested_directory(disabled_by_flag=True) is None
    for off in ("off", "OFF", "0", "false", "no", "none", " off "):
        monkeypatch.setenv(compile_cache.ENV, off)
        assert compile_cache.requested_directory() is None, off
    monkeypatch.setenv(compile_cache.ENV, str(tmp_path / "elsewhere"))
    assert compile_cache.requested_directory() == tmp_path / "elsewhere"
    assert compile_cache.requested_directory(disabled_by_flag=True) is None  # the flag wins


def test_second_bench_compiles_nothing_new_and_gives_the_same_numbers(tmp_path):
    cache = tmp_path / "cache"
    env = _env(**{compile_cache.ENV: str(cache)})
    first = json.loads(_cli(TINY_BENCH, env).stdout)
    stored = _programs(cache)
    second = json.loads(_cli(TINY_BENCH, env).stdout)
    assert first["compile_cache"]["dir"] == str(cache)
    assert first["compile_cache"]["new_entries"] >= 1  # the benchmark program was stored
    assert second["compile_cache"]["new_entries"] == 0  # ... and came from the cache
    assert _programs(cache) == stored  # no program of the second call was compiled afresh
    assert second["status_ok"] == first["status_ok"] == 8
    # the native kernel's library too: compiled by the first call, found by the second
    assert first["kernel"]["loop"] == second["kernel"]["loop"] == "native"
    assert not first["kernel"]["kernel_from_cache"] and second["kernel"]["kernel_from_cache"]
    assert list((cache / "native").glob("*.so"))


def test_a_study_from_the_cache_gives_the_same_table_bit_for_bit(tmp_path):
    study = tmp_path / "tiny.py"
    study.write_text(
        "from mowr_jax.randomize.distributions import Normal\n"
        "from mowr_jax.studies import Study\n"
        "STUDY = Study(name='tiny', description='cache test', grid={'example': (2,),\n"
        "              'controller': ('super_twisting',)}, random={'x0_offset': Normal(0, 0.1)},\n"
        "              teams_per_cell=3, horizon=0.05)\n")
    cache = tmp_path / "cache"
    env = _env(**{compile_cache.ENV: str(cache)})
    _cli(["run", str(study), "--out", str(tmp_path / "a"), "--quiet"], env)
    stored = _programs(cache)
    _cli(["run", str(study), "--out", str(tmp_path / "b"), "--quiet"], env)
    assert stored and _programs(cache) == stored
    a, b = (pd.read_parquet(tmp_path / d / "table.parquet") for d in "ab")
    pd.testing.assert_frame_equal(a, b, check_exact=True)
    assert np.isfinite(a.final_error_rms).all()


@pytest.mark.parametrize("how", ["flag", "environment"])
def test_the_cache_can_be_turned_off(tmp_path, how):
    home = tmp_path / "home"
    env = _env(XDG_CACHE_HOME=str(home))
    args = TINY_BENCH + KERNEL_ONLY + (["--no-compile-cache"] if how == "flag" else [])
    if how == "environment":
        env[compile_cache.ENV] = "off"
    report = json.loads(_cli(args, env).stdout)
    assert report["compile_cache"]["dir"] is None
    assert not home.exists()  # nothing written


def test_the_default_cache_is_in_the_users_cache_directory(tmp_path):
    env = _env(XDG_CACHE_HOME=str(tmp_path / "xdg"))
    report = json.loads(_cli(TINY_BENCH + KERNEL_ONLY, env).stdout)
    assert report["compile_cache"]["dir"] == str(tmp_path / "xdg" / "mowr_jax" / "xla")
    assert _programs(tmp_path / "xdg" / "mowr_jax" / "xla")


def test_an_unusable_cache_directory_warns_and_the_run_goes_on(tmp_path):
    blocker = tmp_path / "a_file"
    blocker.write_text("not a directory")
    env = _env(**{compile_cache.ENV: str(blocker / "cache")})
    proc = _cli(TINY_BENCH + KERNEL_ONLY, env)
    assert "warning: compilation cache off" in proc.stderr and compile_cache.ENV in proc.stderr
    assert json.loads(proc.stdout)["compile_cache"]["dir"] is None


def test_bench_followers_reports_agent_steps_of_a_sparse_swarm(tmp_path):
    env = _env(**{compile_cache.ENV: "off"})
    report = json.loads(_cli(TINY_BENCH + KERNEL_ONLY + ["--followers", "6"], env).stdout)
    assert report["followers"] == 6 and "6 followers on a sparse random graph" in \
        report["workload"]
    assert report["agent_steps_per_s"] == pytest.approx(6 * report["team_steps_per_s"])
    assert report["status_ok"] == 8
    # TINY_BENCH's --min-time 0: each timed run once (the default repeats runs shorter than 1 s)
    assert report["min_time_s"] == 0 and report["repeats"] == 1
    # the ratio: the median of PEER_PAIRS alternated (swarm, reference) pairs, each pair's the
    # quotient of its agent-steps rates
    ref = report["reference_3_followers"]
    assert len(ref["pair_ratios"]) == 3 == len(ref["run_s_per_pair"])
    assert ref["pair_ratios"] == pytest.approx(
        [6 * r / (3 * s) for s, r in zip(ref["swarm_run_s_per_pair"], ref["run_s_per_pair"])])
    assert ref["agent_steps_ratio"] == sorted(ref["pair_ratios"])[1]
    assert ref["followers"] == 3 and ref["run_s"] == sorted(ref["run_s_per_pair"])[1]


@pytest.mark.parametrize("args, message", [
    (["--followers", "4", "--in-degree", "7"], "between 1 and N - 1 = 3"),
    (["--followers", "5", "--in-degree", "0.5"], "between 1 and N - 1 = 4"),
    (["--followers", "5", "--in-degree", "nan"], "--in-degree nan"),
    (["--in-degree", "2"], "give --followers too"),
])
def test_bench_swarm_options_are_checked(args, message, capsys):
    from mowr_jax import cli

    assert cli.main([*TINY_BENCH, "--no-compile-cache", *args]) == 2  # before anything runs
    assert message in capsys.readouterr().err


def test_bench_compile_each_compiles_a_fresh_program_per_controller():
    """`bench --compile-each`: one fresh program per named controller, one after another (what
    a study of several controllers compiles), each timed, none of them the bench's own."""
    env = _env(**{compile_cache.ENV: "off"})
    report = json.loads(_cli(TINY_BENCH + KERNEL_ONLY + ["--compile-each", "pid,twisting"], env).stdout)
    each = report["compile_each"]
    assert list(each) == ["pid", "twisting"]
    for name, entry in each.items():
        assert entry["compile_s"] > 0 and entry["kernel_from_cache"] is False, name


@pytest.mark.parametrize("value, message", [
    ("foo", "unknown controller 'foo'; valid: all, or some of paper_hosm"),
    ("pid,pid", "a controller is named twice"),
    (",", "unknown controller ','"),
])
def test_bench_compile_each_names_are_checked(value, message, capsys):
    from mowr_jax import cli

    with pytest.raises(SystemExit) as stop:
        cli.main([*TINY_BENCH, "--compile-each", value])
    assert stop.value.code == 2 and message in capsys.readouterr().err


def test_bench_compile_each_is_the_example_2_workload(capsys):
    from mowr_jax import cli

    assert cli.main([*TINY_BENCH, "--no-compile-cache", "--compile-each", "all",
                     "--followers", "4"]) == 2
    assert "--compile-each compiles the Example 2 workload" in capsys.readouterr().err


@pytest.mark.parametrize("value", ["-1", "nan", "inf", "1s"])
def test_bench_min_time_must_be_finite_seconds(value, capsys):
    from mowr_jax import cli

    with pytest.raises(SystemExit) as stop:
        cli.main([*TINY_BENCH, "--min-time", value])
    err = capsys.readouterr().err
    assert stop.value.code == 2 and "--min-time" in err and "seconds >= 0" in err and value in err


def test_bench_followers_must_be_a_whole_number(capsys):
    from mowr_jax import cli

    with pytest.raises(SystemExit) as stop:
        cli.main([*TINY_BENCH, "--followers", "0"])
    assert stop.value.code == 2 and "expected a whole number >= 1" in capsys.readouterr().err


@pytest.mark.parametrize("n, k", [(1, 1), (2, 1), (10, 3), (100, 3), (100, 6)])
def test_sparse_swarm_graph_reaches_every_follower_with_the_asked_in_degree(n, k):
    from mowr_jax.graph import unreachable_followers
    from mowr_jax.paper.swarm import sparse_graph, swarm_team

    g = sparse_graph(n, k, seed=3)
    a, b = np.asarray(g.adjacency), np.asarray(g.pinning)
    assert unreachable_followers(a, b) == [] and b.sum() == 1 and np.all(np.diag(a) == 0)
    # tree: n - 1 edges; extras: Binomial((n - 1)^2, (k - 1) / (n - 1)), mean (k - 1)(n - 1)
    extras = a.sum() - (n - 1)
    mean = (k - 1) * (n - 1)
    sd = np.sqrt(mean * (1 - (k - 1) / max(n - 1, 1))) if n > 1 else 0.0
    assert abs(extras - mean) <= 4 * sd + 1e-9  # 4 sigma: fails by chance with p < 1e-4
    team = swarm_team(n, in_degree=k, graph_seed=3)
    assert team.x0.shape[0] == n and np.array_equal(np.asarray(team.topology.adjacency), a)


def test_bench_twice_in_one_process_reports_its_kernel_both_times(capsys):
    """A second ``bench`` in the same process (a notebook) reuses the traced program, so no
    kernel is built: the report still finds the program's kernel (by the id in its call) and
    gives its lanes and operation count, the same as the first time."""
    from mowr_jax import cli

    reports = []
    for _ in range(2):
        assert cli.main([*TINY_BENCH, *KERNEL_ONLY, "--no-compile-cache"]) == 0
        reports.append(json.loads(capsys.readouterr().out))
    first, second = (r["kernel"] | {"operations": r["operations"]} for r in reports)
    assert first["loop"] == second["loop"] == "native"
    assert second["id"] == first["id"] and second["lanes"] == first["lanes"]
    assert second["operations"]["per_iteration"] == first["operations"]["per_iteration"] > 0
