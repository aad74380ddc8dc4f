"""Sensitivity (issue 13, section 3) on known answers: a metric of one factor only, a linear
metric of two Gaussian factors (Spearman in closed form, delta and PAWN against a quadrature of
the estimator's population value), a failure indicator of one factor (delta in closed form),
+inf consensus times, per-follower features, the bootstrap interval's coverage, the command
(files and bad input), and the derivative at the nominal point against central differences."""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
import pytest
from scipy import stats

from mowr_jax.cli import main
from mowr_jax.studies import sensitivity_indices as si
from mowr_jax.studies.sensitivity import outcome_names, sensitivity


def result_frame(n, metric=None, seed=0, **factors):
    """A result table of one cell: the factor columns given, every metric a function of
    them (final_error_rms = metric, the others independent noise), all runs ok."""
    rng = np.random.default_rng(seed)
    frame = pd.DataFrame({"study": "synthetic", "run_index": np.arange(n), "controller": "c",
                          "status": "ok", "converged": True, **factors})
    for name in ("consensus_time", "reaching_time", "iae", "itae", "chatter_tv_rate",
                 "chatter_hf_fraction", "final_error_rms"):
        frame[name] = rng.uniform(size=n)
    if metric is not None:
        frame["final_error_rms"] = metric
    return frame


def rows(out, metric, index):
    part = out[(out["metric"] == metric) & (out["index"] == index)]
    return {r["feature"]: r for _, r in part.iterrows()}


def linear_gaussian_reference(a, b, k):
    """Population delta and pawn_median of x1 for y = a x1 + b x2, x1, x2 ~ N(0, 1)
    independent, with k equal-probability slices of x1 and k equal-probability bins of y (the
    functional the estimators converge to; Gauss-Legendre quadrature over each slice)."""
    s = math.hypot(a, b)
    edges = stats.norm.ppf(np.linspace(0, 1, k + 1))
    edges[0], edges[-1] = -9.0, 9.0
    ybins = s * stats.norm.ppf(np.linspace(0, 1, k + 1))
    ygrid = np.linspace(-5 * s, 5 * s, 4001)
    g, w = np.polynomial.legendre.leggauss(200)
    deltas, kss = [], []
    for lo, hi in zip(edges[:-1], edges[1:]):
        x = (hi - lo) / 2 * g + (hi + lo) / 2
        wx = w * (hi - lo) / 2 * stats.norm.pdf(x) * k  # density of x1 given its slice

        def cdf(y, x=x, wx=wx):
            return (wx[None] * stats.norm.cdf((y[:, None] - a * x[None]) / b)).sum(1)
        deltas.append(0.5 * np.abs(np.diff(cdf(ybins)) - 1 / k).sum())
        kss.append(np.abs(cdf(ygrid) - stats.norm.cdf(ygrid / s)).max())
    return float(np.mean(deltas)), float(np.median(kss))


def test_metric_of_one_factor_only():
    """y = exp(2 x1) + noise: x1 far above every draw of the dummy (and its whole interval
    above the dummy's hi); x2 and x3 within the dummy's draws (p-value > 1 %; `matters`, a 5 %
    test, flags a null factor in about 5 % of samples, as 40 simulated samples confirmed)."""
    rng = np.random.default_rng(1)
    x1, x2, x3 = rng.uniform(size=(3, 1000))
    y = np.exp(2 * x1) + 0.3 * rng.normal(size=1000)
    out = sensitivity(result_frame(1000, y, x1=x1, x2=x2, x3=x3), metrics=["final_error_rms"],
                      bootstrap=500)
    for index in ("delta", "pawn_median", "pawn_max", "spearman"):
        r = rows(out, "final_error_rms", index)
        assert r["x1"]["matters"] and r["x1"]["lo"] > r["x1"]["dummy_hi"], index
        assert r["x1"]["p_value"] == pytest.approx(1 / 501)
        for other in ("x2", "x3"):
            assert r[other]["p_value"] > 0.01, (index, other)
    d = rows(out, "final_error_rms", "delta")
    assert d["x1"]["value"] > 0.4 and d["x2"]["value"] < 0.15  # dummy mean ~0.11 at 10 x 100
    assert 0.09 < d["x2"]["dummy_mean"] < 0.13


def test_two_factors_with_known_shares():
    """y = 2 x1 + x2 (variance shares 0.8 and 0.2), Gaussian: Spearman equals its closed form
    (6 / pi) asin(rho / 2), rho = 2 / sqrt 5 and 1 / sqrt 5, within 3 standard errors
    ((1 - rho^2) / sqrt n < 0.005); delta and pawn_median equal the quadrature of their
    population value within the dummy's mean (the estimator's upward bias under independence,
    which bounds its bias for a dependent factor) plus 3 bootstrap standard errors."""
    n = 20_000
    rng = np.random.default_rng(2)
    x1, x2 = rng.normal(size=(2, n))
    out = sensitivity(result_frame(n, 2 * x1 + x2, x1=x1, x2=x2), metrics=["final_error_rms"],
                      bootstrap=40)
    rho = {"x1": 2 / math.sqrt(5), "x2": 1 / math.sqrt(5)}
    sp = rows(out, "final_error_rms", "spearman")
    for f, r in rho.items():
        assert sp[f]["value"] == pytest.approx(6 / math.pi * math.asin(r / 2), abs=0.015)
    ref = {"x1": linear_gaussian_reference(2, 1, 10), "x2": linear_gaussian_reference(1, 2, 10)}
    for i, index in enumerate(("delta", "pawn_median")):
        r = rows(out, "final_error_rms", index)
        for f in ("x1", "x2"):
            se = (r[f]["hi"] - r[f]["lo"]) / 3.92
            assert abs(r[f]["value"] - ref[f][i]) <= r[f]["dummy_mean"] + 3 * se, (index, f)
        assert r["x1"]["value"] > r["x2"]["value"] > r["x2"]["dummy_hi"]
    assert ref["x1"][0] == pytest.approx(0.486, abs=1e-3)  # the quadrature itself


def test_failure_of_one_factor_and_infinite_times():
    """Runs with x1 > 0.8 never converge: failure's delta is sum_s w_s |p_s - p| = 0.32 (8
    slices with p_s = 0, 2 with 1, p = 0.2), pawn_median 0.2, pawn_max 0.8; consensus_time is
    +inf there, ranks last, every run counts, and the indices are those of the same table with
    the +inf replaced by any larger finite time."""
    rng = np.random.default_rng(3)
    n = 1000
    x1 = (rng.permutation(n) + 0.5) / n  # exactly 200 runs above 0.8
    x2 = rng.uniform(size=n)
    frame = result_frame(n, x1=x1, x2=x2)
    frame["converged"] = x1 <= 0.8
    frame["consensus_time"] = np.where(frame["converged"], x2, np.nan)  # as the engine
    out = sensitivity(frame, metrics=["failure", "consensus_time"])
    f = {i: rows(out, "failure", i) for i in ("delta", "pawn_median", "pawn_max")}
    assert f["delta"]["x1"]["value"] == pytest.approx(0.32, abs=1e-12)
    assert f["pawn_median"]["x1"]["value"] == pytest.approx(0.2, abs=1e-12)
    assert f["pawn_max"]["x1"]["value"] == pytest.approx(0.8, abs=1e-12)
    assert not f["delta"]["x2"]["matters"]
    ct = rows(out, "consensus_time", "delta")
    assert ct["x1"]["runs"] == n and ct["x1"]["matters"] and ct["x2"]["matters"]
    assert rows(out, "consensus_time", "spearman")["x1"]["value"] > 0.4  # +inf ranks last
    finite = frame.copy()
    finite["consensus_time"] = np.where(frame["converged"], x2, 1e9)
    finite["converged"] = True
    again = sensitivity(finite, metrics=["consensus_time"])
    cols = ["value", "lo", "hi", "dummy_hi"]
    np.testing.assert_array_equal(out[out["metric"] == "consensus_time"][cols].to_numpy(),
                                  again[cols].to_numpy())


def test_per_follower_columns_become_named_max_abs_features():
    """param_error_<p>_f<i> columns (3 followers, 2 parameters): features
    param_error_mass_max_abs, param_error_radius_max_abs and param_error_max_abs replace them;
    a metric of the largest mass error finds mass (and the overall max), not radius."""
    rng = np.random.default_rng(4)
    n = 1000
    cols = {f"param_error_{p}_f{i}": rng.uniform(-0.2, 0.2, n) for p in ("mass", "radius")
            for i in range(3)}
    mass = np.abs(np.stack([cols[f"param_error_mass_f{i}"] for i in range(3)])).max(0)
    meta = {"study": {"random": {"param_error": {}, "disturbance_phase": {}}}}
    out = sensitivity(result_frame(n, mass + 0.01 * rng.normal(size=n), **cols), meta=meta,
                      metrics=["final_error_rms"])
    d = rows(out, "final_error_rms", "delta")
    assert set(d) == {"param_error_mass_max_abs", "param_error_radius_max_abs",
                      "param_error_max_abs"}
    assert {r["factor"] for r in d.values()} == {"param_error"}
    assert d["param_error_mass_max_abs"]["value"] > 0.5
    assert d["param_error_max_abs"]["matters"] and not d["param_error_radius_max_abs"]["matters"]
    assert out.attrs["unrecorded"] == ["disturbance_phase"]


def test_basic_bootstrap_interval_covers_the_population_index():
    """30 samples of 500 runs of y = x1 + x2: the 95 % basic interval of delta contains the
    population value (quadrature) in at least 70 % of them (about 85 % in longer simulations:
    the estimator's upward bias is only partly mimicked by the resamples); the percentile
    interval, shifted up by the duplicates of a resample, would miss it almost always."""
    ref = linear_gaussian_reference(1, 1, si.default_slices(500))[0]
    rng = np.random.default_rng(5)
    hit, widths = [], []
    for rep in range(30):
        x1, x2 = rng.normal(size=(2, 500))
        out = sensitivity(result_frame(500, x1 + x2, x1=x1, x2=x2), seed=rep,
                          metrics=["final_error_rms"])
        r = rows(out, "final_error_rms", "delta")["x1"]
        hit.append(r["lo"] <= ref <= r["hi"])
        widths.append(r["hi"] - r["lo"])
    assert np.mean(hit) >= 0.7
    assert 0.03 < np.median(widths) < 0.2


def test_outcomes_and_deterministic_seed():
    frame = result_frame(200, x1=np.linspace(0, 1, 200))
    assert outcome_names(frame)[-1] == "failure" and "converged" not in outcome_names(frame)
    a = sensitivity(frame, seed=7, bootstrap=50)
    b = sensitivity(frame, seed=7, bootstrap=50)
    pd.testing.assert_frame_equal(a, b)
    assert (a[a["metric"] == "failure"]["note"] == "metric constant in cell").all()
    with pytest.raises(ValueError, match="unknown metric 'nope'"):
        sensitivity(frame, metrics=["nope"])
    with pytest.raises(ValueError, match="bootstrap must be a whole number in 20..100000"):
        sensitivity(frame, bootstrap=5)


@pytest.fixture(scope="module")
def result_dir(tmp_path_factory):
    path = tmp_path_factory.mktemp("sens")
    rng = np.random.default_rng(6)
    x1, x2 = rng.uniform(size=(2, 400))
    result_frame(400, x1 + 0.1 * x2, x1=x1, x2=x2).to_parquet(path / "table.parquet")
    return path


def test_command_writes_tables_and_charts(result_dir, tmp_path, capsys):
    out = tmp_path / "out"
    code = main(["sensitivity", str(result_dir), "--bootstrap", "50", "--metric",
                 "final_error_rms", "--metric", "failure", "--out", str(out)])
    assert code == 0
    printed = capsys.readouterr().out
    assert "## final_error_rms" in printed and "dummy mean / hi" in printed
    files = sorted(p.name for p in out.iterdir())
    assert files == ["sensitivity.csv", "sensitivity.md", "sensitivity_failure.png",
                     "sensitivity_final_error_rms.png"]
    csv = pd.read_csv(out / "sensitivity.csv")
    assert set(csv["index"]) == {"delta", "pawn_median", "pawn_max", "spearman"}
    assert csv[(csv["metric"] == "final_error_rms") & (csv["feature"] == "x1")]["matters"].all()
    assert (out / "sensitivity_failure.png").read_bytes()[:4] == b"\x89PNG"


@pytest.mark.parametrize("argv, needle", [
    (["/no/such/result"], "no result table at '/no/such/result'"),
    (["RESULT", "--metric", "speed"], "--metric 'speed' is not a metric of this table; valid: "
                                      "consensus_time"),
    (["RESULT", "--bootstrap", "5"], "argument --bootstrap: expected a whole number in "
                                     "20..100000"),
    (["RESULT", "--slices", "1"], "argument --slices: expected a whole number in 2..100"),
    (["RESULT", "--seed", "-1"], "--seed"),
    (["RESULT", "--study", "x.py"], "--study is used only with --gradient"),
    (["RESULT", "--gradient"], "the table's metadata names no study; give --study"),
    (["RESULT", "--out", "FILE"], "is an existing file, not a directory"),
])
def test_command_bad_input(result_dir, tmp_path, argv, needle, capsys):
    (tmp_path / "file").write_text("x")
    argv = [str(result_dir) if a == "RESULT" else str(tmp_path / "file") if a == "FILE" else a
            for a in argv]
    try:
        code = main(["sensitivity", *argv])
    except SystemExit as exit_:  # argparse
        code = exit_.code
    assert code == 2
    assert needle in " ".join(capsys.readouterr().err.split())
    assert not any(p.name.startswith("sensitivity") for p in result_dir.iterdir())


def test_derivative_at_the_nominal_point_matches_central_differences():
    """float64, tanh switching, 4 teams x 0.2 s of Example 2: d metric / d factor by jax.jvp
    equals the central difference (h = 1e-5: truncation ~h^2, rounding ~1e-16 / h) of the same
    simulation for every metric and direction; factors and metrics without a derivative are
    refused by name."""
    from mowr_jax.randomize.distributions import Normal, RelativeError, Uniform
    from mowr_jax.studies import Study
    from mowr_jax.studies.gradient_sensitivity import METRICS, CellGradient, check_metrics

    study = Study(name="grad", description="gradient test", grid={
        "example": (2,), "scenario": ("noise_disturbance",), "controller": ("super_twisting",)},
        random={"noise_scale": Uniform(0.5, 1.5), "disturbance_amp_scale": Uniform(0.5, 1.0),
                "param_error": RelativeError(0.1), "x0_offset": Normal(0.0, 0.1)},
        teams_per_cell=4, horizon=1.0, Ts=1e-3)
    only = ("noise_scale", "disturbance_amp_scale", "param_error", "param_error[r]")
    g = CellGradient(study, study.cells()[0], teams=4, horizon=0.2, only=only)
    assert g.names == only and "x0_offset" in g.refused
    values, deriv = g.derivative()
    fd = g.finite_difference(1e-5)
    for m in METRICS:
        scale = np.abs(fd[m]).max() + 1e-12
        np.testing.assert_allclose(deriv[m], fd[m], rtol=1e-4, atol=1e-6 * scale, err_msg=m)
    assert np.all(np.abs(deriv["final_error_rms"]) > 0)  # every direction matters
    with pytest.raises(ValueError, match="no gradient for metric 'consensus_time'"):
        check_metrics(["consensus_time"])
    with pytest.raises(ValueError, match="no direction 'x0_offset' in this cell"):
        CellGradient(study, study.cells()[0], teams=4, horizon=0.2, only=("x0_offset",))
