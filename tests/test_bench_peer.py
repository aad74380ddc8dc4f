"""``mowr-jax bench --peer numba``: the vendored peer is the independent file unchanged, and
the option is refused with a clear message where it cannot run. (Running the peer needs numba,
an optional extra that CI does not install; the README gives the measured side-by-side run.)"""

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
