"""Fig. 6: the exact closed-loop sampler, its agreement with the prediction tables and
with the full Drake diagram, and the experiment's claim (per-instant probability below p).

Statistical tolerances are 4 standard errors (two-sided 6e-5 per statistic); the seeds are
fixed, so each test is deterministic and the tolerance only guards against a real mismatch.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
from scipy.stats import ncx2

from lqgobs_drake.experiments.collision_probability import (
    collision_probability_experiment,
    compare_with_drake,
    disc_probability,
    disc_setting,
    path_point,
    predicted_configuration,
    sample_exact,
)

JSON_KEYS = {
    "p",
    "bound",
    "trials",
    "max_instant_probability",
    "cumulative_probability",
    "seconds",
    "target",
    "ratio_below_p",
}


@pytest.fixture(scope="module", params=["ellipsoid", "halfspace"])
def setting(request):
    return disc_setting(p=0.01, bound=request.param)


def test_target_is_on_the_boundary(setting):
    # Free, and 2·tol further along the guiding path it is inside (the bisection's bracket).
    obstacle, x0, c = setting.obstacle, setting.x_hat0, setting.target
    s = setting.target_arc_length
    assert np.allclose(path_point(setting.scenario.path, s), c)
    assert not obstacle.contains(x0, c)[0]
    assert obstacle.contains(x0, path_point(setting.scenario.path, s + 2e-4))[0]


def test_disc_probability_matches_noncentral_chi2(setting):
    # The planar robot's Σ_q(t) is isotropic, where the disc probability is a noncentral χ²₂
    # CDF: an independent check of the quadrature, to ~1e-12 relative.
    means, covs = predicted_configuration(setting.loop, setting.x_hat0, setting.target, 150, 1 / 30)
    assert np.allclose(covs[:, 0, 1], 0) and np.allclose(covs[:, 0, 0], covs[:, 1, 1])
    for radius in (setting.disc.radius, 1.0):
        got = disc_probability(means, covs, setting.disc.center, radius)
        var = covs[:, 0, 0]
        lam = np.sum((means - setting.disc.center) ** 2, axis=1) / var
        ref = ncx2.cdf(radius**2 / var, 2, lam)
        assert np.allclose(got, ref, rtol=1e-9, atol=1e-300)


def test_exact_sampler_matches_tables(setting):
    """The sampled position at t has mean μ(t, c) and covariance Σ_q(t) of the tables."""
    tables = setting.obstacle.tables
    steps = [0, 10, 30, 60, tables.num_times - 2]  # the last finite table time (4.27 s)
    trials = 20_000
    sample = sample_exact(
        setting.loop,
        setting.x_hat0,
        setting.target,
        setting.disc.center,
        [setting.disc.radius],
        trials=trials,
        num_steps=max(steps),
        time_step=tables.time_step,
        rng=np.random.default_rng(7),
        snapshot_steps=steps,
        progress=False,
    )
    mu = tables.means(setting.x_hat0, setting.target[None])[:, 0]
    for j in steps:
        pos = sample.snapshots[j]
        sigma = tables.Sigma_q[j]
        se_mean = np.sqrt(np.diag(sigma) / trials)
        assert np.all(np.abs(pos.mean(axis=0) - mu[j]) <= 4 * se_mean), j
        # Var of a Gaussian sample covariance entry: (Σ_aa Σ_bb + Σ_ab²) / n.
        se_cov = np.sqrt((np.outer(np.diag(sigma), np.diag(sigma)) + sigma**2) / trials)
        assert np.all(np.abs(np.cov(pos.T) - sigma) <= 4 * se_cov), j


@pytest.mark.parametrize("bound", ["ellipsoid", "halfspace"])
def test_experiment_stays_below_p(tmp_path, bound):
    js, png = collision_probability_experiment(
        tmp_path, trials=20_000, bound=bound, seed=0, progress=False
    )
    assert js == tmp_path / "collision-probability.json"
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    result = json.loads(js.read_text())
    assert JSON_KEYS <= set(result)
    assert result["trials"] == 20_000 and result["bound"] == bound
    p = result["p"]
    # The claim: the probability of being in collision at any instant stays below p, with
    # room to spare (> 4 standard errors), while the cumulative one keeps growing past it.
    assert result["max_instant_probability"] + 4 * result["max_instant_stderr"] < p
    assert result["ratio_below_p"] > 1
    assert result["cumulative_probability"] > result["max_instant_probability"]
    # The target is on the bound's boundary: the bound's own risk along the mean peaks at p.
    assert 0.99 * p < result["max_bound_risk"] <= p
    # The sampler agrees with the exact Gaussian probability at every instant.
    assert result["max_abs_z_vs_analytic"] < 4.5
    assert result["analytic_max_instant_probability"] < p
    assert not list(tmp_path.glob(".*.tmp"))  # atomic writes leave no temporaries


@pytest.mark.slow
def test_exact_sampler_agrees_with_drake_runs():
    """300 runs of the Drake closed loop (plant, noise, sensor, Kalman filter, controller)
    against 50,000 exact samples, over 3 s (past the per-instant maximum at ~2 s).

    Power at 300 runs and |z| ≤ 4: the signed distance's mean is checked to ~6 cm and its
    standard deviation (~0.25 m) to ~16 %; the larger discs' probabilities (peak 5 % and 25 %)
    to ~0.05 and ~0.1 absolute. Checked by mutating the Drake side: noise variances ×2 give
    max |z| = 6.6 and starting at x(0) = x̂(0) (no initial estimation error P) 27, both fail.
    ~30 s on an idle 2-core machine (0.09 s per 3 s run), ~60 s when the cores are shared.
    """
    report = compare_with_drake(
        runs=300, exact_trials=50_000, bound="ellipsoid", seed=3, duration=3.0, progress=False
    )
    stats = {row["statistic"] for row in report["rows"]}
    assert stats == {
        "instant_probability",
        "cumulative_probability",
        "signed_distance_mean",
        "signed_distance_std",
    }
    big = [r for r in report["rows"] if r["radius_m"] == max(report["radii_m"])]
    assert max(r["drake"] for r in big) > 0.1  # the larger disc is hit often enough
    assert report["passed"], max(report["rows"], key=lambda r: abs(r["z"]))
