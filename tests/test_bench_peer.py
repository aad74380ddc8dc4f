"""``mowr-jax bench --peer numba``: the vendored peer is the independent file unchanged, the
option is refused with a clear message where it cannot run, and the peer's runs alternate with
the engine's, the ratio the median of the pairs' (with a stand-in peer that speaks the protocol
of mowr_jax/peers/numba_alternate.py). Running the real peer needs numba, an optional extra that
CI does not install; the README gives the measured side-by-side run."""

from __future__ import annotations

import hashlib
import importlib.util
from pathlib import Path

import pytest

from mowr_jax import cli
from mowr_jax.peers import PEER_SHA256

TINY = ["bench", "--teams", "8", "--steps", "5", "--numpy-teams", "2", "--numpy-steps", "2",
        "--devices", "1", "--no-compile-cache", "--min-time", "0"]


def test_the_vendored_peer_is_the_independent_file_unchanged():
    path = Path(importlib.util.find_spec("mowr_jax.peers").origin).parent / "numba_bench.py"
    assert hashlib.sha256(path.read_bytes()).hexdigest() == PEER_SHA256


def test_peer_without_numba_is_refused_before_anything_runs(monkeypatch, capsys):
    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec",
                        lambda name, *a: None if name == "numba" else real(name, *a))
    assert cli.main([*TINY, "--peer", "numba"]) == 2
    err = capsys.readouterr().err
    assert "--peer numba needs the numba package" in err and "mowr_jax[numba]" in err


@pytest.mark.parametrize("extra", [["--followers", "5"], ["--effects", "offset"], ["--float64"]])
def test_peer_runs_the_reference_workload_only(monkeypatch, capsys, extra):
    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec",  # as if numba were installed
                        lambda name, *a: object() if name == "numba" else real(name, *a))
    assert cli.main([*TINY, "--peer", "numba", *extra]) == 2
    assert "runs the reference workload only" in capsys.readouterr().err


def test_a_failing_peer_is_one_line_and_exit_1(monkeypatch, capsys):
    from mowr_jax.commands import bench_cmd

    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec",
                        lambda name, *a: object() if name == "numba" else real(name, *a))

    def broken(*_):
        raise RuntimeError("the numba peer failed (exit 1): ModuleNotFoundError numba")

    monkeypatch.setattr(bench_cmd, "run_peer", broken)
    assert cli.main([*TINY, "--peer", "numba"]) == 1
    err = capsys.readouterr().err
    assert "team-steps/s; error: the numba peer failed" in err and err.count("\n") == 1



FAKE_PEER = r"""
import json, sys
runs, log = sys.argv[1].split(","), sys.argv[2]
BROKEN = {"garbled": '{"run_s": 1.0,', "no-run_s": '{"status_ok": 8}',
          "zero": '{"run_s": 0, "status_ok": 8, "metrics_median": {}}',
          "nan": '{"run_s": NaN, "status_ok": 8, "metrics_median": {}}',
          "text": '{"run_s": "1.0", "status_ok": 8, "metrics_median": {}}',
          "no-metrics": '{"run_s": 1.0, "status_ok": 8}'}
print("numba: a line that is not an answer", flush=True)
print(json.dumps({"ready": True, "compile_s": 1.5, "threads": 2, "teams": 8, "steps": 5,
                  "machine": {"numba": "fake"}}), flush=True)
for i, line in enumerate(sys.stdin):
    if line.strip() == "quit":
        break
    if i >= len(runs):
        print("the peer broke down", file=sys.stderr, flush=True)
        sys.exit(3)
    with open(log, "a") as fh:
        fh.write("p")
    if runs[i] in BROKEN:
        print(BROKEN[runs[i]], flush=True)
        continue
    print(json.dumps({"run_s": float(runs[i]), "status_ok": 8,
                      "metrics_median": {"t": float(i)}}), flush=True)
"""
"""A stand-in for mowr_jax/peers/numba_alternate.py: the same protocol; each run "takes" the
next of the seconds given on its command line (it answers them, it does not sleep) and writes
"p" to a log file, beside the engine stand-in's "e": the file is the order of the runs."""


def _alternate(tmp_path, engine_times, peer_times, min_time):
    import sys

    from mowr_jax.commands import bench_cmd

    log, engine = tmp_path / "order.txt", iter(engine_times)
    log.write_text("")

    def engine_run():
        with open(log, "a") as fh:
            fh.write("e")
        return next(engine)

    command = [sys.executable, "-c", FAKE_PEER, ",".join(map(str, peer_times)), str(log)]
    report = bench_cmd.run_peer(8, 5, 2, engine_run, min_time, command=command)
    return report, log.read_text()


def test_the_peer_runs_alternate_with_the_engines_and_the_ratio_is_the_pairs_median(tmp_path):
    """engine, peer, peer, engine, engine, peer (a steady drift cancels over two pairs):
    PEER_PAIRS pairs, each pair's ratio its two times' quotient (the same teams and steps), the
    figure their median; the peer's report is kept (compile time, machine) with its first run's
    metrics."""
    from mowr_jax.commands import bench_cmd

    peer = [1.5, 3.0, 2.5]
    report, order = _alternate(tmp_path, [1.0, 2.0, 1.0], peer, 0.0)
    assert bench_cmd.PEER_PAIRS == 3 and order == "eppeep"
    assert report["pair_ratios"] == [1.5, 1.5, 2.5] and report["ratio_jax_vs_peer"] == 1.5
    assert report["median_team_steps_per_s"] == 40 / 2.5
    assert report["engine_team_steps_per_s"] == 40 / 1.0
    assert report["compile_s"] == 1.5 and report["metrics_median"] == {"t": 0.0}
    assert report["run_s"] == peer and report["status_ok"] == 8 and "ready" not in report


def test_pairs_are_added_until_each_side_has_min_time_timed(tmp_path):
    report, order = _alternate(tmp_path, [1.0] * 8, [0.5] * 8, 3.5)
    assert order == "eppeeppeeppeep"  # 7 pairs: the peer's 0.5 s runs reach 3.5 s
    assert report["engine_run_s"] == [1.0] * 7 and report["pair_ratios"] == [0.5] * 7


def _sides(first_runs, second_runs):
    """Two stand-in sides for alternated_pairs: each call logs its letter and returns its next
    turn's runs."""
    log, first, second = [], iter(first_runs), iter(second_runs)

    def side(letter, turns):
        def run():
            log.append(letter)
            return next(turns)
        return run

    return side("a", first), side("b", second), log


def test_alternated_pairs_take_turns_abba_and_give_each_turns_seconds_per_run():
    """a, b, b, a, a, b: each pair's entries the mean of the runs of that side's turn (a short
    run repeated within a turn counts as one run's time), so a pair's ratio is their quotient."""
    from mowr_jax.commands import bench_cmd

    a, b, log = _sides([[2.0], [4.0], [3.0]], [[0.1, 0.3], [0.2] * 4, [0.5]])
    first_s, second_s = bench_cmd.alternated_pairs(a, b, 0.0)
    assert "".join(log) == "abbaab"
    assert first_s == [2.0, 4.0, 3.0] and second_s == pytest.approx([0.2, 0.2, 0.5])


def test_alternated_pairs_go_on_until_each_side_has_min_time_timed():
    """The side with the least time decides: 4 pairs here, where the first side's turns of 0.5 s
    reach 2 s only at the fourth (the other's 1 s turns had reached it at the second)."""
    from mowr_jax.commands import bench_cmd

    a, b, log = _sides([[0.5]] * 9, [[0.25] * 4] * 9)
    first_s, second_s = bench_cmd.alternated_pairs(a, b, 2.0)
    assert "".join(log) == "abbaabba" and len(first_s) == len(second_s) == 4
    assert second_s == [0.25] * 4


def test_repeated_runs_repeat_a_run_until_the_turn_is_timed():
    from mowr_jax.commands import bench_cmd

    times = iter([0.3, 0.3, 0.3, 0.3])
    assert bench_cmd.repeated_runs(lambda: next(times), 0.7) == [0.3, 0.3, 0.3]
    assert bench_cmd.repeated_runs(lambda: 5.0, 0.7) == [5.0]
    assert bench_cmd.repeated_runs(lambda: 5.0, 0.0) == [5.0]  # --min-time 0: one run


def test_a_peer_that_dies_mid_way_is_a_runtime_error_with_its_message(tmp_path):
    with pytest.raises(RuntimeError, match=r"the numba peer failed \(exit 3\): the peer broke"):
        _alternate(tmp_path, [1.0] * 3, [1.0], 0.0)


@pytest.mark.parametrize("answer, says", [
    ("garbled", "an answer that is not JSON"),
    ("no-run_s", "an answer without 'run_s'"), ("zero", "run_s = 0, not a positive"),
    ("nan", "run_s = nan, not a positive"), ("text", "run_s = '1.0', not a positive"),
    ("no-metrics", "an answer without 'metrics_median'")])
def test_an_answer_outside_the_protocol_is_a_runtime_error_saying_what(tmp_path, answer, says):
    """A run's answer that the ratio cannot use (a broken line, a missing or non-positive time)
    stops the bench with the peer's one-line error, never a JSON or key error, nor a ratio made
    of it."""
    with pytest.raises(RuntimeError, match=r"the numba peer failed \(exit -?\d+\): ") as err:
        _alternate(tmp_path, [1.0] * 3, [1.0, answer, 1.0], 0.0)
    assert says in str(err.value)


def test_bench_prints_the_alternated_pairs_and_their_median(monkeypatch, capsys, tmp_path):
    """The command line with the stand-in peer: the peer's line says how many runs were
    alternated with the engine's, the ratio line gives the median and each pair's ratio, and
    --json carries the pairs."""
    import functools
    import json
    import sys

    from mowr_jax.commands import bench_cmd

    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec",
                        lambda name, *a: object() if name == "numba" else real(name, *a))
    log = tmp_path / "order.txt"
    command = [sys.executable, "-c", FAKE_PEER, "0.5,0.5,0.5", str(log)]
    monkeypatch.setattr(bench_cmd, "run_peer", functools.partial(bench_cmd.run_peer,
                                                                  command=command))
    assert cli.main([*TINY, "--peer", "numba"]) == 0
    out = capsys.readouterr().out
    peer_line = next(line for line in out.splitlines() if "numba peer" in line)
    assert "compile 1.5 s" in peer_line and "median of 3 runs, alternated with 3 more" in peer_line
    ratio_line = next(line for line in out.splitlines() if "ratio JAX / numba peer" in line)
    assert "(median of the 3 alternated pairs: " in ratio_line and log.read_text() == "ppp"
    assert cli.main([*TINY, "--peer", "numba", "--json"]) == 0
    report = json.loads(capsys.readouterr().out)["peer"]
    assert len(report["pair_ratios"]) == 3 and len(report["engine_run_s"]) == 3
    assert report["ratio_jax_vs_peer"] == sorted(report["pair_ratios"])[1]
