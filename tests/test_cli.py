"""The ``mowr-jax`` command line, in-process through ``mowr_jax.cli.main`` and once as a real
``python -m mowr_jax.cli`` subprocess (an argument error: exit status through ``sys.exit``).

Each ``simulate``/``bench`` invocation compiles a JAX program (9-12 s on the 2-core CI machine),
so the three that compile run once each in module-scoped fixtures and several tests read their
output; they are the whole cost of this file. (Running ``bench`` as a concurrent subprocess was
tried: on that machine it made the file slower, 41 s against 33 s.) Argument errors and
``--help`` exit through argparse's ``SystemExit``; ``_run`` turns that into the exit code.
"""

from __future__ import annotations

import contextlib
import io
import json
import math
import re
import subprocess
import sys

import jax
import numpy as np
import pytest

from mowr_jax import cli
from mowr_jax.engine.native_codegen import lanes_for
from mowr_jax.metrics import METRIC_NAMES

SIMULATE_FLAGS = ("--example", "--scenario", "--controller", "--teams", "--steps", "--seed",
                  "--json", "--kernel", "--devices", "--float64", "--no-compile-cache")
BENCH_FLAGS = ("--teams", "--steps", "--numpy-teams", "--numpy-steps", "--chunk-size",
               "--followers", "--in-degree", "--graphs", "--layout", "--kernel", "--peer",
               "--effects", "--compile-each", "--min-time", "--json", "--devices", "--float64",
               "--no-compile-cache")


ALWAYS_DEFINED = [m for m in METRIC_NAMES if m not in ("consensus_time", "reaching_time")]


def _run(argv):
    """(exit code, stdout, stderr) of cli.main(argv), in this process."""
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            code = cli.main(argv)
        except SystemExit as exc:  # argparse: --help, argument errors
            code = exc.code if isinstance(exc.code, int) else 1
    return code, out.getvalue(), err.getvalue()


def _error_lines(stderr: str):
    return [line for line in stderr.splitlines() if "error:" in line]


# ------------------------------------------------------------------ simulate --json
@pytest.fixture(scope="module")
def sim_json():
    code, out, err = _run(["simulate", "--teams", "2", "--steps", "200", "--json"])
    assert code == 0, err
    return out


def test_simulate_json_is_one_object_with_finite_medians(sim_json):
    lines = sim_json.strip().splitlines()
    assert len(lines) == 1, sim_json
    s = json.loads(lines[0])
    assert isinstance(s, dict)
    assert s["teams"] == 2 and s["status_ok"] == 2
    assert (s["example"], s["scenario"], s["controller"]) == (2, "noise_disturbance", "paper_hosm")
    assert s["steps"] == 200 and s["Ts"] == pytest.approx(1e-3, rel=1e-12)
    assert s["kernel"] == "auto"
    assert set(METRIC_NAMES) <= set(s)
    for name in ALWAYS_DEFINED:  # defined for every team whatever the dynamics
        m = s[name]
        assert m["n_finite"] == 2, (name, m)
        assert isinstance(m["median"], float) and math.isfinite(m["median"]), (name, m)
        assert m["min"] <= m["median"] <= m["max"], (name, m)
    # 0.2 s is far too short for Example 2 (initial errors up to 4 m, reaching rates ~2 m/s):
    # nobody converges, so consensus_time is NaN for both teams (docs/semantics.md) ...
    assert s["converged"]["median"] == 0.0 and s["converged"]["max"] == 0.0
    assert s["consensus_time"]["n_finite"] == 0
    # ... and the tracking error and the effort are clearly nonzero
    assert s["final_error_rms"]["median"] > 0.5
    assert s["peak_control"]["median"] > 1.0
    assert 0 < s["observer_error_rms"]["median"] < 0.1  # noise sigma 2 mm, sto observer
    # the two teams differ only in their noise seeds: different chattering, same order
    assert s["peak_control"]["min"] < s["peak_control"]["max"]


def test_simulate_on_xla_s_loop_agrees_with_the_native_kernel(sim_json):
    """--kernel xla: the same teams on XLA's loop; the two loops differ at rounding level only
    (float32, 0.2 s: float32 last-bit differences grown over 200 samples; measured: two of the
    three medians identical, the third 6e-7 relative; allowed 1e-5)."""
    code, out, err = _run(["simulate", "--teams", "2", "--steps", "200", "--json",
                           "--kernel", "xla"])
    assert code == 0, err
    native, xla = json.loads(sim_json), json.loads(out)
    assert xla["kernel"] == "xla" and xla["status_ok"] == 2
    for name in ("final_error_rms", "iae", "observer_error_rms"):
        assert xla[name]["median"] == pytest.approx(native[name]["median"], rel=1e-5), name


def test_simulate_json_is_strict_json(sim_json):
    def reject(token):
        raise ValueError(f"non-JSON constant {token}")

    json.loads(sim_json, parse_constant=reject)


# ------------------------------------------------------------------ simulate, table output
@pytest.fixture(scope="module")
def sim_table():
    return _run(["simulate", "--example", "1", "--controller", "super_twisting", "--scenario",
                 "clean", "--teams", "2", "--steps", "300"])


def test_simulate_table_lists_every_metric(sim_table):
    code, out, err = sim_table
    assert code == 0, err
    assert "Example 1, scenario clean, controller super_twisting" in out
    assert "status ok: 2/2" in out
    assert re.search(r"^metric\s+median\s+min\s+max\s*$", out, re.M)
    rows = {}
    for name in METRIC_NAMES:
        m = re.search(rf"^{name}\s+(\S+)\s+(\S+)\s+(\S+)", out, re.M)
        assert m, f"metric {name} missing from\n{out}"
        rows[name] = [float(v) for v in m.groups()]
    assert len(rows) == len(METRIC_NAMES) == 12
    # clean scenario: no noise, no disturbance, plant = nominal model, observer started at the
    # (noise-free) measurement and stepped like the Euler plant -> exact estimate
    assert rows["observer_error_rms"] == [0.0, 0.0, 0.0]
    # identical teams (no randomness is used in the clean scenario): min = median = max
    for name, (med, lo, hi) in rows.items():
        assert (math.isnan(med) and math.isnan(lo)) or lo == med == hi, (name, rows[name])
    assert 0.0 < rows["reaching_time"][0] < 0.3  # super-twisting reaches the surface in 0.3 s
    assert rows["peak_control"][0] > 0.0


# ------------------------------------------------------------------ argument errors
@pytest.mark.parametrize("argv, flag", [
    (["simulate", "--teams", "0"], "--teams"),
    (["simulate", "--controller", "nope"], "--controller"),
    (["simulate", "--example", "3"], "--example"),
    (["simulate", "--steps", "-5"], "--steps"),
    (["bench", "--chunk-size", "x"], "--chunk-size"),
])
def test_bad_arguments_exit_nonzero_with_one_error_line(argv, flag):
    code, out, err = _run(argv)
    assert code != 0
    assert out == ""
    errors = _error_lines(err)
    assert len(errors) == 1, err
    assert flag in errors[0], errors[0]
    assert errors[0].startswith("mowr-jax " + argv[0] + ": error:"), errors[0]


def test_post_parse_value_error_is_one_line_exit_2():
    """Errors found after parsing go through main()'s ValueError handler (returns 2)."""
    if len(jax.local_devices()) >= 3:
        pytest.skip("needs fewer than 3 local devices")
    code, out, err = _run(["bench", "--devices", "3", "--teams", "1", "--steps", "1"])
    assert code == 2 and out == ""
    assert err.strip().splitlines() == [err.strip()], err
    assert err.startswith("mowr-jax bench: error: --devices 3"), err

def test_subprocess_bad_example_exits_2():
    """The real entry point: argparse's error reaches the shell as exit status 2."""
    proc = subprocess.run([sys.executable, "-m", "mowr_jax.cli", "simulate", "--example", "3"],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2, proc
    assert proc.stdout == ""
    errors = _error_lines(proc.stderr)
    assert len(errors) == 1, proc.stderr
    assert errors[0].startswith("mowr-jax simulate: error: argument --example"), errors[0]
    assert "choose from 1, 2" in errors[0]


# ------------------------------------------------------------------ help
def _subparser(name):
    parser = cli.build_parser()
    sub = next(a for a in parser._actions if a.__class__.__name__ == "_SubParsersAction")
    return sub.choices[name]


def test_top_level_help():
    code, out, err = _run(["--help"])
    assert code == 0 and err == ""
    assert out.startswith("usage: mowr-jax")
    for word in ("simulate", "bench", "-h, --help"):
        assert word in out


@pytest.mark.parametrize("command, flags", [("simulate", SIMULATE_FLAGS), ("bench", BENCH_FLAGS)])
def test_subcommand_help_lists_every_flag(command, flags):
    code, out, err = _run([command, "--help"])
    assert code == 0 and err == ""
    for flag in flags:
        assert re.search(rf"^\s+{re.escape(flag)}\b", out, re.M), f"{flag} not in help:\n{out}"
    # every option the parser knows is in the list above (a new flag needs a test entry)
    known = {s for a in _subparser(command)._actions for s in a.option_strings} - {"-h", "--help"}
    assert known == set(flags)
    if command == "simulate":
        for choice in ("paper_hosm", "twisting", "super_twisting", "smc1", "pid", "clean",
                       "noise_disturbance"):
            assert choice in out


def test_simulate_controller_choices_are_the_registry():
    """simulate --controller: the names of mowr_jax.controllers.CONTROLLERS, in help and in the
    error for an unknown name (checked after the XLA flags are set: one line, exit 2)."""
    from mowr_jax.controllers import CONTROLLERS

    code, out, _ = _run(["simulate", "--help"])
    assert code == 0 and "--controller {" + ",".join(CONTROLLERS) + "}" in out
    code, out, err = _run(["simulate", "--controller", "nope"])
    assert (code, out) == (2, "")
    assert err.strip() == ("mowr-jax simulate: error: argument --controller: invalid choice: "
                           f"'nope' (choose from {', '.join(map(repr, CONTROLLERS))})")


def test_parsing_imports_no_jax():
    """The parser of every command is built and arguments are parsed without importing jax
    (XLA flags are set after parsing, before jax)."""
    code = ("import sys\n"
            "from mowr_jax import cli\n"
            "parser = cli.build_parser()\n"
            "parser.parse_args(['simulate', '--controller', 'nope', '--teams', '2'])\n"
            "parser.parse_args(['run', 'paper_claims', '--devices', '2'])\n"
            "assert 'jax' not in sys.modules, sorted(m for m in sys.modules if 'jax' in m)\n")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          timeout=120)
    assert proc.returncode == 0, proc.stderr


def test_notebook_prints_and_copies_the_shipped_notebook(tmp_path):
    from mowr_jax.studies import notebook_path

    code, out, err = _run(["notebook"])
    assert (code, err) == (0, "") and out == notebook_path() + "\n"
    code, out, err = _run(["notebook", "--copy", str(tmp_path)])
    assert (code, err) == (0, "") and out == str(tmp_path / "analysis.ipynb") + "\n"
    with open(notebook_path(), "rb") as original:
        assert (tmp_path / "analysis.ipynb").read_bytes() == original.read()
    code, out, err = _run(["notebook", "--copy", str(tmp_path / "no" / "such" / "dir.ipynb")])
    assert code == 2 and out == "" and len(err.strip().splitlines()) == 1


def test_every_option_has_a_help_text():
    missing = [(cmd, a.option_strings[-1]) for cmd in ("simulate", "bench")
               for a in _subparser(cmd)._actions if a.option_strings and not a.help]
    assert missing == []


# ------------------------------------------------------------------ bench
@pytest.fixture(scope="module")
def bench_json():
    code, out, err = _run(["bench", "--teams", "64", "--steps", "50", "--numpy-teams", "16",
                           "--numpy-steps", "10", "--chunk-size", "64", "--json"])
    assert code == 0, err
    lines = out.strip().splitlines()
    assert len(lines) == 1, out
    return json.loads(lines[0])


def test_bench_names_the_runs_that_are_not_ok():
    """bench's status line counts the runs of each status that is not ok (a diverged run of a
    100-follower swarm was only missing from 'status ok 1023/1024')."""
    from mowr_jax.commands.bench_cmd import status_counts, status_text
    from mowr_jax.engine.status import Status

    status = np.array([Status.OK, Status.DIVERGED, Status.OK, Status.INVALID_GRAPH,
                       Status.DIVERGED], np.int32)
    counts = status_counts(status)
    assert counts == {"ok": 2, "diverged": 2, "invalid_graph": 1}
    assert status_text(counts, 5) == "status ok 2/5; diverged 2; invalid_graph 1"
    assert status_text(status_counts(np.zeros(3, np.int32)), 3) == "status ok 3/3"
    assert status_text(status_counts(np.full(2, Status.NONFINITE)), 2) == \
        "status ok 0/2; nonfinite 2"


def test_bench_json(bench_json):
    r = bench_json
    for key in ("team_steps_per_s", "numpy_team_steps_per_s", "ratio_vs_numpy", "compile_s",
                "peak_rss_mb"):
        v = r[key]
        assert isinstance(v, (int, float)) and math.isfinite(v) and v > 0, (key, v)
    assert (r["teams"], r["steps"], r["chunk_size"]) == (64, 50, 64)
    assert (r["numpy_teams"], r["numpy_steps"]) == (16, 10)
    assert r["status_ok"] == 64 and r["status"] == {"ok": 64}
    # a run of 3 200 team-steps takes milliseconds: the default --min-time of 1 s repeats it
    assert r["min_time_s"] == 1.0 and r["repeats"] > 1
    # the ratio is the quotient of the two reported rates (float64 division, rel 1e-12)
    assert r["ratio_vs_numpy"] == pytest.approx(
        r["team_steps_per_s"] / r["numpy_team_steps_per_s"], rel=1e-12)
    assert r["peak_rss_mb"] > 50  # a process that has imported jax and compiled is > 50 MB
    assert r["machine"]["jax"] == jax.__version__
    assert r["devices"] == 1 and len(r["machine"]["devices"]) >= 1
    # the native kernel ran, its operations were counted, and the XLA loop ran side by side
    assert r["kernel"]["loop"] == "native" and r["kernel"]["lanes"] == lanes_for(["float32"])
    assert r["operations"]["counted_in"] == "native kernel"
    assert r["operations"]["per_iteration"] == sum(r["operations"]["by_opcode"].values()) > 500
    bound = r["operations"]["arithmetic_bound"]
    if bound is not None:  # None only where /proc/cpuinfo has no clock
        # the bound's lanes are the run's: float32 elements in the kernel's registers
        assert (bound["element_bits"], bound["lanes"]) == (32, r["kernel"]["lanes"])
    x = r["xla_loop"]
    assert x["status_ok"] == 64
    assert x["ratio_native_vs_xla"] == pytest.approx(
        r["team_steps_per_s"] / x["team_steps_per_s"], rel=1e-12)


def test_progress_shows_a_slow_rate_in_significant_digits(monkeypatch, capsys):
    """A study slower than one run per second printed "0 runs/s"."""
    from mowr_jax.studies import runner

    clock = iter([100.0, 104.0, 108.0])
    monkeypatch.setattr(runner.time, "perf_counter", lambda: next(clock))
    progress = runner.Progress(total=4, quiet=False, every_s=0.0)
    progress.update(1)
    progress.update(1)
    lines = capsys.readouterr().err.splitlines()
    assert lines == ["1/4 runs, 0.25 runs/s, ETA 12 s", "2/4 runs, 0.25 runs/s, ETA 8 s"]
