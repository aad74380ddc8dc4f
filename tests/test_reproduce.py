"""`mowr-jax reproduce`: outputs, table shape, config round trip, and the noise-free consensus of
Example 2 under every second-order law."""

from __future__ import annotations

import json
import os

import numpy as np
import pandas as pd
import pytest

from mowr_jax.cli import main
from mowr_jax.engine import broadcast_team, simulate
from mowr_jax.paper.examples import CONTROLLER_NAMES, SCENARIOS, build_team, default_config, example_spec
from mowr_jax.paper.reproduce import (
    default_runs,
    load_config,
    simulate_runs,
    spec_from_json,
    spec_to_json,
)


@pytest.fixture(scope="module")
def quick_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("paper")
    assert main(["reproduce", "--quick", "--out", str(out)]) == 0
    return out


def test_reproduce_writes_every_output(quick_run):
    files = set(os.listdir(quick_run))
    assert {"metrics.csv", "metrics.md", "config.json"} <= files
    pngs = [f for f in files if f.endswith(".png")]
    for tag in ("ex1-table1", "ex1-paper_eq42", "ex2"):
        for scenario in SCENARIOS:
            assert f"{tag}_states_{scenario}_paper_hosm.png" in pngs  # Figs 6-8, 16-18
            assert f"{tag}_hosm_vs_pid_{scenario}.png" in pngs  # Figs 11-13
        assert f"{tag}_controls_noise_hosm_pid.png" in pngs  # Fig 9
        assert f"{tag}_controls_noise_disturbance_hosm_pid.png" in pngs  # Fig 10
        assert f"{tag}_chattering.png" in pngs
    for f in pngs:
        with open(quick_run / f, "rb") as fh:
            head = fh.read(8)
        assert head == b"\x89PNG\r\n\x1a\n" and os.path.getsize(quick_run / f) > 10_000, f


def test_metrics_table_has_one_row_per_run(quick_run):
    frame = pd.read_csv(quick_run / "metrics.csv")
    sto = frame[frame.observer == "sto"]
    # one row per example (x model preset) x scenario x controller
    assert len(sto) == 3 * len(SCENARIOS) * len(CONTROLLER_NAMES)
    assert not sto.duplicated(["example", "model", "scenario", "controller"]).any()
    assert len(frame[frame.observer == "paper"]) == 3 * len(SCENARIOS)
    assert (frame.status == 0).all()
    converged = frame[frame.converged]
    metric_cols = [c for c in frame.columns if c not in ("example", "model", "scenario",
                                                         "controller", "observer")]
    assert not converged[metric_cols].isna().any().any()
    md = (quick_run / "metrics.md").read_text()
    assert md.count("\n| ") >= len(frame) and "claims" in md


def test_config_round_trip_reproduces_metrics(quick_run):
    data, runs = load_config(str(quick_run / "config.json"))
    assert runs == default_runs()  # every parameter survived the JSON round trip
    assert all(spec_from_json(spec_to_json(s)) == s for s in runs)
    frame = pd.read_csv(quick_run / "metrics.csv")
    subset = [0, len(runs) - 1]  # the first and last run, rerun from the config
    rows, _ = simulate_runs(data, [runs[i] for i in subset])
    for row, i in zip(rows, subset):
        for name in ("iae", "final_error_rms", "chatter_tv_rate", "observer_error_rms"):
            assert row[name] == pytest.approx(frame.iloc[i][name], rel=1e-6), name


def test_bad_config_is_a_clear_error(tmp_path):
    bad = tmp_path / "config.json"
    bad.write_text(json.dumps({"settings": {}, "runs": []}))
    with pytest.raises(ValueError, match="seeds"):
        load_config(str(bad))


@pytest.mark.parametrize("controller", ["paper_hosm", "twisting", "super_twisting"])
def test_example2_noise_free_reaches_consensus(controller):
    """Noise-free Example 2 with the default gains: consensus (within eps = 0.05) well inside
    the 10 s horizon. Measured 2.9 s (paper_hosm, super_twisting), 6.8 s (twisting, the slowest:
    its control derivative is bounded by k1 + k2); the bound 9 s leaves margin."""
    team = build_team(example_spec(2, "clean", controller))
    result = simulate(broadcast_team(team, 1), default_config(2))
    assert result.status[0] == 0
    assert result.metrics["converged"][0]
    assert result.metrics["consensus_time"][0] < 9.0
    assert np.isfinite(result.metrics["final_error_rms"][0])
