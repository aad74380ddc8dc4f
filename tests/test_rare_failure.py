"""Rare failures (issue 13, section 4): the cross-entropy importance-sampling estimator on
closed-form problems, the standard-normal space of a cell's draws against the distributions,
a small simulated cell against plain Monte Carlo, reproducibility, and the CLI.

The reference of the simulated cell (tests/data/rare_tiny.py, P(fail) about 7e-3) is plain Monte
Carlo with the engine: ``mowr-jax run tests/data/rare_tiny.py --teams 100000`` (seed 0) gave 693
failures in 100 000 runs.
"""

import contextlib
import importlib
import io
import json
import math
import os

import jax.numpy as jnp
import numpy as np
import pytest
from scipy import stats

from mowr_jax.randomize import distributions as D
from mowr_jax.studies import Study, load_study
from mowr_jax.studies import latent as L
from mowr_jax.studies.cross_entropy import Settings, cross_entropy, draw, log_weights
from mowr_jax.studies.rare_failure import Failure, estimate_cell, select
from mowr_jax.studies.summary import clopper_pearson

TINY = os.path.join(os.path.dirname(__file__), "data", "rare_tiny.py")
TINY_REFERENCE = (693, 100_000)


def _halfspace(w, a):
    w = np.asarray(w, np.float64)

    def evaluate(z, keys):
        s = np.asarray(z, np.float64) @ w
        return s, s > a

    return evaluate


# ------------------------------------------------------------------ closed-form problems
def test_halfspace_estimate_within_its_interval():
    """{w.z > a}, |w| = 1, in 6 dimensions: P = 1 - Phi(4.26) = 1.02e-5."""
    d, a = 6, 4.26
    p = stats.norm.sf(a)
    r = cross_entropy(_halfspace(np.ones(d) / math.sqrt(d), a), d,
                      Settings(runs_per_level=1000, seed=0))
    assert r.reached and r.final_failures > 100
    assert r.interval[0] <= p <= r.interval[1]
    assert r.log_interval[0] <= p <= r.log_interval[1]
    assert r.relative_error < 0.15
    assert r.runs == 1000 * (len(r.levels) + 1)
    assert r.plain_mc_runs() / r.runs > 1000  # (1 - p) / (p re^2) against the runs used
    np.testing.assert_allclose(r.mean / np.linalg.norm(r.mean), np.ones(d) / math.sqrt(d),
                               atol=0.1)  # the proposal moved along w


def test_interval_coverage_across_seeds():
    """40 independent estimates of P(z1 + z2 > 4 sqrt 2) = 1 - Phi(4) = 3.2e-5: the normal
    95 % interval covers the truth in roughly 95 % of them, and the estimates average to it."""
    d, a = 2, 4.0 * math.sqrt(2)
    p = stats.norm.sf(4.0)
    runs = [cross_entropy(_halfspace([1.0, 1.0], a), d, Settings(runs_per_level=400, seed=s))
            for s in range(40)]
    covered = sum(r.interval[0] <= p <= r.interval[1] for r in runs)
    assert 34 <= covered <= 40  # P(Binomial(40, 0.95) <= 33) = 0.8 %
    est = np.array([r.estimate for r in runs])
    assert abs(est.mean() - p) < 3 * est.std(ddof=1) / math.sqrt(len(est))


def test_orthant_product_of_tails():
    """{z1 > 2.5 and z2 > 2.5} with 3 nuisance coordinates: P = (1 - Phi(2.5))^2 = 3.9e-5."""
    p = stats.norm.sf(2.5) ** 2

    def evaluate(z, keys):
        z = np.asarray(z, np.float64)
        score = np.minimum(z[:, 0], z[:, 1])
        return score, score > 2.5

    r = cross_entropy(evaluate, 5, Settings(runs_per_level=1000, seed=1))
    assert r.interval[0] <= p <= r.interval[1]
    assert abs(r.mean[2:]).max() < 0.3 < min(r.mean[:2])  # only the two coordinates moved


def test_weights_are_the_exact_density_ratio():
    rng = np.random.default_rng(0)
    z, mean = rng.normal(size=(50, 3)), np.array([2.0, -1.0, 0.5])
    nominal = stats.multivariate_normal(np.zeros(3)).logpdf(z)
    shifted = stats.multivariate_normal(mean).logpdf(z)
    np.testing.assert_allclose(log_weights(z, mean, 0.0), nominal - shifted, rtol=1e-12)
    mix = np.logaddexp(math.log(0.2) + nominal, math.log(0.8) + shifted)
    np.testing.assert_allclose(log_weights(z, mean, 0.2), nominal - mix, rtol=1e-12)
    assert log_weights(z, mean, 0.2).max() <= math.log(1 / 0.2) + 1e-12


def test_draws_depend_on_the_point_index_only():
    mean = np.array([1.0, 2.0])
    z10, _, n10 = draw(7, 2, 10, mean, 0.3)
    z40, _, n40 = draw(7, 2, 40, mean, 0.3)
    np.testing.assert_array_equal(z10, z40[:10])
    np.testing.assert_array_equal(n10, n40[:10])
    assert not np.array_equal(z10, draw(7, 3, 10, mean, 0.3)[0])  # stages differ
    assert 0 < n40.sum() < 40  # both mixture components are drawn


def test_unreached_levels_still_give_a_valid_upper_bound():
    """One level stage cannot reach P = 1e-9; the final stage sees no failure, the estimate
    is 0 and the defensive upper bound still holds."""
    a = stats.norm.isf(1e-9)
    r = cross_entropy(_halfspace([1.0], a), 1, Settings(runs_per_level=200, max_levels=1))
    assert not r.reached
    assert r.upper_bound >= 1e-9
    assert r.estimate <= r.upper_bound


def test_a_two_sided_failure_region_is_flagged():
    """{|z1| > 4}: the elite lie on both sides, their mean stays near 0 and the levels never
    reach the failures; the result says so (a known limit of one mean shift)."""

    def evaluate(z, keys):
        s = np.abs(np.asarray(z, np.float64)[:, 0])
        return s, s > 4.0

    r = cross_entropy(evaluate, 2, Settings(runs_per_level=200, max_levels=4))
    assert not r.reached and len(r.levels) == 4


def test_settings_refused():
    for kwargs, fragment in (({"runs_per_level": 5}, "runs_per_level"), ({"rho": 0.6}, "rho"),
                             ({"alpha": 0.0}, "alpha"), ({"final_runs": 3}, "final_runs"),
                             ({"runs_per_level": 40}, "elite points"),
                             ({"max_levels": 0}, "max_levels")):
        with pytest.raises(ValueError, match=fragment):
            Settings(**kwargs)


# ------------------------------------------------------------------ the standard-normal space
CONTINUOUS = [
    (D.Normal(1.0, 2.0), stats.norm(1.0, 2.0)),
    (D.Uniform(-1.0, 3.0), stats.uniform(-1.0, 4.0)),
    (D.RelativeError(0.2), stats.uniform(0.8, 0.4)),
    (D.LogUniform(0.1, 10.0), stats.loguniform(0.1, 10.0)),
    (D.TruncatedNormal(1.0, 1.0, 0.0, math.inf), stats.truncnorm(-1.0, math.inf, 1.0, 1.0)),
    (D.TruncatedNormal(0.0, 1.0, 3.0, math.inf), stats.truncnorm(3.0, math.inf)),
    (D.TruncatedNormal(0.0, 2.0, -math.inf, -4.0), stats.truncnorm(-math.inf, -2.0, 0, 2.0)),
]


@pytest.mark.parametrize("dist, ref", CONTINUOUS, ids=lambda v: getattr(v, "name", ""))
def test_quantile_is_the_inverse_cdf(dist, ref):
    """x(z) = F^-1(Phi(z)) to float32 accuracy, far tails included, increasing in z."""
    z = np.linspace(-6.0, 6.0, 241)
    x = np.asarray(L.quantile_of(dist, z), np.float64)
    u_lo, u_hi = stats.norm.cdf(z), stats.norm.sf(z)
    expected = np.where(z <= 0, ref.ppf(u_lo), ref.isf(u_hi))
    np.testing.assert_allclose(x, expected, rtol=2e-4, atol=2e-5 * ref.std())
    assert np.all(np.diff(x) >= 0)


@pytest.mark.parametrize("dist, ref", CONTINUOUS, ids=lambda v: getattr(v, "name", ""))
def test_latent_of_inverts_the_quantile(dist, ref):
    for z in (-5.0, -1.0, 0.3, 4.5):
        x = float(ref.ppf(stats.norm.cdf(z))) if z < 0 else float(ref.isf(stats.norm.sf(z)))
        assert L.latent_of(dist, x) == pytest.approx(z, abs=1e-6)
    with pytest.raises(ValueError, match="support"):
        L.latent_of(dist, float(dist.support()[1]))
    with pytest.raises(ValueError, match="no continuous CDF"):
        L.latent_of(D.Choice((1.0, 2.0)), 1.0)


def test_discrete_quantiles():
    z = np.asarray(stats.norm.ppf(np.linspace(0.001, 0.999, 999)), np.float32)
    choice = np.asarray(L.quantile_of(D.Choice((1.0, 2.0, 5.0), (0.2, 0.3, 0.5)), z))
    assert [np.mean(choice == v) for v in (1, 2, 5)] == pytest.approx([0.2, 0.3, 0.5], abs=0.01)
    bern = np.asarray(L.quantile_of(D.Bernoulli(0.3), z))
    assert bern.mean() == pytest.approx(0.3, abs=0.01) and np.all(np.diff(bern) >= 0)
    assert not L.drivable(D.Fixed(2.0)) and not L.drivable(D.Uniform(1.0, 1.0))


def _tiny():
    study = load_study(TINY)
    return study, select(study, {})


def test_cell_space_draws_the_cell_distribution():
    """The tiny cell's 13 coordinates; z ~ N(0, I) gives the factor's own distribution (KS),
    the seeds stay nominal."""
    import jax

    from mowr_jax.engine.simulate import cast_floats

    study, cell = _tiny()
    team = cast_floats(study.base_team(cell).team, jnp.float32)
    lat = L.discover(team, study.cell_factors(cell))
    assert lat.dim == 13 and lat.nominal == ("seeds",)
    assert lat.names[:2] == ["disturbance_amp_scale", "disturbance_phase[0]"]
    n = 2000
    keys = jax.vmap(lambda i: jax.random.fold_in(jax.random.PRNGKey(0), i))(jnp.arange(n))
    z = jax.random.normal(jax.random.PRNGKey(1), (n, lat.dim), jnp.float32)
    teams, rec = jax.jit(jax.vmap(lambda k, x: lat.perturb(team, k, x)))(keys, z)
    dist = study.cell_random(cell)["disturbance_amp_scale"].distribution
    own = np.asarray(dist.sample(jax.random.PRNGKey(2), (n,)))
    assert stats.ks_2samp(np.asarray(rec["disturbance_amp_scale"]), own).pvalue > 1e-3
    np.testing.assert_allclose(np.asarray(rec["disturbance_amp_scale"]),
                               lat.physical(0, z[:, 0]), rtol=1e-5, atol=1e-6)
    assert len(np.unique(np.asarray(teams.seeds)[:, 0])) == n  # fresh noise streams per run


def test_parameter_errors_are_coordinates_per_parameter_and_follower():
    from mowr_jax.engine.simulate import cast_floats
    from mowr_jax.studies.builtin_factors import model_parameters

    study = load_study("parameter_error")
    cell = select(study, {"controller": "smc1", "param_error_size": 0.2})
    team = cast_floats(study.base_team(cell).team, jnp.float32)
    lat = L.discover(team, study.cell_factors(cell))
    names = [n for n in lat.names if n.startswith("param_error.")]
    expected = [f"param_error.{p}[{i}]" for p in model_parameters(team.plant) for i in range(2)]
    assert names == expected
    j = lat.names.index("param_error.r[0]")
    assert lat.physical(j, 8.0) == pytest.approx(1.2, abs=1e-6)  # the top of U(0.8, 1.2)


def test_a_cell_without_drivable_draws_is_refused():
    """A random graph of fixed density draws no scalar from a distribution: refused."""
    from mowr_jax.studies.builtin_factors import RandomGraph

    study = Study(name="graphs_only", description="", grid={"example": (1,)},
                  random=[RandomGraph()], teams_per_cell=10, horizon=0.1)
    with pytest.raises(ValueError, match="nothing to importance-sample"):
        estimate_cell(study, study.cells()[0], Settings(runs_per_level=50))


def test_a_distribution_without_quantile_stays_nominal():
    import equinox as eqx

    from mowr_jax.engine.simulate import cast_floats
    from mowr_jax.studies.builtin_factors import InitialOffset
    from mowr_jax.studies.factors import RandomFactor

    class Coin(D.AbstractDistribution):
        name = "coin"

        def sample(self, key, shape=(), dtype=jnp.float32):
            import jax

            return jax.random.bernoulli(key, 0.5, shape).astype(dtype) + 1

        def support(self):
            return (1.0, 2.0)

    factor = RandomFactor("noise_coin", Coin(), apply=lambda t, v: eqx.tree_at(
        lambda t: t.noise_sigma, t, t.noise_sigma * v))
    study = Study(name="coin", description="", grid={"example": (1,)},
                  random=[factor, InitialOffset(D.Normal(0.0, 0.1))],
                  teams_per_cell=10, horizon=0.1)
    cell = study.cells()[0]
    team = cast_floats(study.base_team(cell).team, jnp.float32)
    lat = L.discover(team, study.cell_factors(cell))
    assert lat.nominal == ("seeds", "noise_coin") and lat.names[0] == "x0_offset[0]"


# ------------------------------------------------------------------ a simulated cell
@pytest.fixture(scope="module")
def tiny_estimate():
    study, cell = _tiny()
    return estimate_cell(study, cell, Settings(runs_per_level=500, seed=0), chunk_size=256)


def test_tiny_cell_agrees_with_plain_monte_carlo(tiny_estimate):
    k, n = TINY_REFERENCE
    p_mc, (lo, hi) = k / n, clopper_pearson(k, n)
    e = tiny_estimate.estimate
    assert e.reached and e.runs == 500 * (len(e.levels) + 1)
    assert e.interval[0] <= hi and lo <= e.interval[1]  # the two 95 % intervals overlap
    se_mc = math.sqrt(p_mc * (1 - p_mc) / n)
    assert abs(e.estimate - p_mc) < 3 * math.hypot(e.std_error, se_mc)
    assert e.ess > 10 and 0 < e.relative_error < 0.3
    top = int(np.argmax(np.abs(e.mean)))
    assert tiny_estimate.latent.names[top] == "disturbance_amp_scale" and e.mean[top] > 1


def _small(chunk_size):
    study, cell = _tiny()
    return estimate_cell(study, cell, Settings(runs_per_level=100, max_levels=2, seed=3),
                         chunk_size=chunk_size)


def test_reproducible_and_independent_of_the_chunk_size():
    a, b = _small(256).estimate, _small(128).estimate
    assert a.estimate == b.estimate and a.levels == b.levels
    np.testing.assert_array_equal(a.final["z"], b.final["z"])
    np.testing.assert_array_equal(a.final["fail"], b.final["fail"])


def test_threshold_failure_definition():
    f = Failure(metric="final_error_rms", threshold=0.01)
    metrics = {"final_error_rms": np.array([0.005, 0.02, np.nan, 0.001]),
               "converged": np.array([True, True, True, False])}
    score, fail = f(metrics, np.array([0, 0, 0, 2]))
    assert fail.tolist() == [False, True, True, True]
    assert f.score_metric == "final_error_rms"
    with pytest.raises(ValueError, match="go together"):
        Failure(metric="iae")


# ------------------------------------------------------------------ the command line
def _cli(argv):
    from mowr_jax.cli import main

    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            code = main(argv)
        except SystemExit as exit_:
            code = exit_.code
    return code, out.getvalue(), err.getvalue()


def test_cli_writes_the_estimate_and_the_plot(tmp_path):
    out = tmp_path / "rare"
    code, stdout, err = _cli(["rare-failure", TINY, "--runs-per-level", "100", "--max-levels",
                              "2", "--seed", "3", "--chunk-size", "256", "--devices", "1",
                              "--out", str(out), "--quiet"])
    assert code == 0, err
    assert sorted(os.listdir(out)) == ["estimate.json", "failure_region.png", "final_stage.csv",
                                       "rare_failure.md"]
    got = json.loads((out / "estimate.json").read_text())
    ref = _small(256)
    assert got["estimate"] == ref.estimate.estimate  # the library's, seed for seed
    assert got["runs"] == ref.estimate.runs and got["nominal_factors"] == ["seeds"]
    assert set(got) >= {"interval", "relative_error", "ess", "speedup", "mean", "levels"}
    assert (out / "failure_region.png").read_bytes()[:4] == b"\x89PNG"
    assert "P(fail) estimate" in (out / "rare_failure.md").read_text()
    assert "P(fail) = " in stdout
    # --start: an earlier run's final proposal is the first level's; --start-at places one
    # coordinate at a drawn value (here the amplitude scale at 6, z = Phi^-1(F(6)))
    again = tmp_path / "again"
    code, _, err = _cli(["rare-failure", TINY, "--runs-per-level", "100", "--max-levels", "1",
                         "--chunk-size", "256", "--devices", "1", "--start",
                         str(out / "estimate.json"), "--start-at", "disturbance_amp_scale=6",
                         "--out", str(again), "--quiet"])
    assert code == 0, err
    first = json.loads((again / "estimate.json").read_text())["levels"][0]
    mean = dict(got["mean"])
    mean["disturbance_amp_scale"] = stats.norm.isf(
        stats.truncnorm(-1 / 1.6, math.inf, 1.0, 1.6).sf(6.0))
    assert first["mean_norm"] == pytest.approx(np.linalg.norm(list(mean.values())))


SIM = importlib.import_module("mowr_jax.engine.simulate")


@pytest.mark.parametrize("extra, fragment", [
    (["--rho", "0.7"], "--rho"),
    (["--alpha", "0"], "--alpha"),
    (["--runs-per-level", "20"], "--runs-per-level"),
    (["--metric", "final_error_rms"], "--metric and --threshold"),
    (["--metric", "nope", "--threshold", "1"], "--metric 'nope'"),
    (["--score", "converged"], "--score"),
    (["--threshold", "nan", "--metric", "iae"], "--threshold"),
    (["--cell", "controller=smc1"], "no cell with"),
    (["--cell", "nosuch=1"], "no column 'nosuch'"),
    (["--seed", "-1"], "--seed"),
    (["--start-at", "disturbance_amp_scale=-2"], "not inside the support"),
    (["--start-at", "x0_offset[0]=abc"], "finite numbers"),
    (["--start-at", "nosuch=1"], "does not have"),
])
def test_cli_refuses_bad_input_before_compiling(tmp_path, monkeypatch, extra, fragment):
    def stub(*args, **kwargs):
        raise AssertionError("the engine was called")

    monkeypatch.setattr(SIM, "simulate_chunk", stub)
    out = tmp_path / "never"
    code, _, err = _cli(["rare-failure", TINY, "--out", str(out), *extra])
    assert code == 2 and fragment in err and len(err.strip().splitlines()) == 1, err
    assert not out.exists()


@pytest.mark.parametrize("content, fragment", [
    ("{not json", "is not JSON"), ('{"levels": []}', "no 'mean'"),
    ('{"mean": {"nosuch": 1.0}}', "does not have"),
    ('{"mean": {"disturbance_amp_scale": "high"}}', "finite numbers"),
])
def test_cli_refuses_a_bad_start_before_compiling(tmp_path, monkeypatch, content, fragment):
    def stub(*args, **kwargs):
        raise AssertionError("the engine was called")

    monkeypatch.setattr(SIM, "simulate_chunk", stub)
    start = tmp_path / "start.json"
    start.write_text(content)
    code, _, err = _cli(["rare-failure", TINY, "--start", str(start), "--out",
                         str(tmp_path / "never")])
    assert code == 2 and fragment in err and len(err.strip().splitlines()) == 1, err
    assert not (tmp_path / "never").exists()
