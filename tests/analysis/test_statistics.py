"""Exact binomial bounds (analysis.statistics) against known values and scipy."""

import json
import math

import numpy as np
import pytest
from scipy.stats import binomtest, norm

from lqgobs_drake.analysis.statistics import (
    bootstrap_interval,
    clopper_pearson,
    mcnemar_exact,
    outward,
    paired_bootstrap,
    rate_summary,
    upper_bound,
)
from lqgobs_drake.errors import LQGObsError


def test_upper_bound_with_no_events_matches_known_values():
    assert upper_bound(0, 100) == pytest.approx(0.0295, abs=5e-5)
    # 0.0030 to 4 decimals; the exact value is 0.0029912 (below the rule of three's 3/n)
    assert upper_bound(0, 1000) == pytest.approx(0.0030, abs=5e-5)
    assert upper_bound(0, 1000) == pytest.approx(0.0029912, abs=5e-7)
    for n in (1, 7, 100, 1000, 10**6):
        assert upper_bound(0, n) == pytest.approx(1 - 0.05 ** (1 / n), rel=1e-12)
    assert upper_bound(0, 100, confidence=0.99) == pytest.approx(1 - 0.01 ** (1 / 100), rel=1e-12)


def test_two_sided_interval_matches_textbook_value():
    lo, hi = clopper_pearson(5, 20)
    assert lo == pytest.approx(0.0866, abs=5e-5)
    assert hi == pytest.approx(0.4910, abs=5e-5)


@pytest.mark.parametrize("confidence", [0.8, 0.95, 0.99])
@pytest.mark.parametrize("k,n", [(0, 1), (1, 1), (0, 10), (3, 10), (10, 10), (17, 250), (1, 1000)])
def test_interval_and_bound_match_scipy_binomtest(k, n, confidence):
    ci = binomtest(k, n).proportion_ci(confidence_level=confidence, method="exact")
    lo, hi = clopper_pearson(k, n, confidence)
    assert lo == pytest.approx(ci.low, rel=1e-9, abs=1e-12)
    assert hi == pytest.approx(ci.high, rel=1e-9, abs=1e-12)
    one = binomtest(k, n, alternative="less").proportion_ci(confidence, method="exact")
    assert upper_bound(k, n, confidence) == pytest.approx(one.high, rel=1e-9, abs=1e-12)
    # the one-sided bound at c is the upper end of the two-sided interval at 2c - 1
    assert upper_bound(k, n, confidence) == pytest.approx(
        clopper_pearson(k, n, 2 * confidence - 1)[1], rel=1e-9
    )


def test_interval_edges():
    assert clopper_pearson(0, 50)[0] == 0.0
    assert clopper_pearson(50, 50)[1] == 1.0
    assert upper_bound(50, 50) == 1.0
    lo, hi = clopper_pearson(50, 50)
    assert lo == pytest.approx(0.025 ** (1 / 50), rel=1e-12)
    assert all(type(v) is float for v in (lo, hi, upper_bound(3, 9)))


def test_rate_summary_is_strict_json():
    s = rate_summary(3, 120)
    assert s["rate"] == pytest.approx(0.025)
    assert s["interval"] == list(clopper_pearson(3, 120))
    assert s["upper_bound"] == upper_bound(3, 120)
    assert s["interval"][0] < s["rate"] < s["upper_bound"] < s["interval"][1]
    assert json.loads(json.dumps(s, allow_nan=False)) == s
    empty = rate_summary(0, 0)
    assert empty["rate"] is None and empty["interval"] is None and empty["upper_bound"] is None
    assert json.loads(json.dumps(empty, allow_nan=False)) == empty


@pytest.mark.parametrize(
    "args,match",
    [
        ((5, 4), "successes must be in 0..trials"),
        ((-1, 4), "successes must be in 0..trials"),
        ((0, -3), "trials must be >= 0"),
        ((1.0, 4), "successes must be an integer"),
        ((1, 4.0), "trials must be an integer"),
        ((True, 4), "successes must be an integer"),
        ((1, 4, 1.0), "confidence must be in"),
        ((1, 4, 0.0), "confidence must be in"),
        ((1, 4, math.nan), "confidence must be in"),
        ((1, 4, "0.95"), "confidence must be a number"),
    ],
)
def test_bad_inputs_raise(args, match):
    for fn in (clopper_pearson, upper_bound, rate_summary):
        with pytest.raises(LQGObsError, match=match):
            fn(*args)


def test_no_trials_has_no_bound():
    for fn in (clopper_pearson, upper_bound):
        with pytest.raises(LQGObsError, match="no trials"):
            fn(0, 0)


# -- paired tests, bootstraps, outward rounding -------------------------------------------


def _pairs(b: int, c: int, both: int = 0, neither: int = 0):
    first = [True] * b + [False] * c + [True] * both + [False] * neither
    second = [False] * b + [True] * c + [True] * both + [False] * neither
    return first, second


@pytest.mark.parametrize("b,c", [(0, 0), (1, 0), (0, 5), (3, 3), (2, 9), (10, 1), (0, 30)])
def test_mcnemar_exact_matches_scipy_binomtest(b, c):
    first, second = _pairs(b, c, both=4, neither=7)
    out = mcnemar_exact(first, second)
    assert (out["first_only"], out["second_only"], out["both"], out["neither"]) == (b, c, 4, 7)
    assert out["pairs"] == b + c + 11
    expected = 1.0 if b + c == 0 else binomtest(b, b + c, 0.5).pvalue
    assert out["p_value"] == pytest.approx(expected, rel=1e-12)  # the same exact sum


def test_mcnemar_exact_closed_forms():
    # 0 against 5 discordant seeds: p = 2 · 2⁻⁵ = 1/16; 0 against 1: p = 2 · ½ = 1 (capped)
    assert mcnemar_exact(*_pairs(0, 5))["p_value"] == pytest.approx(1 / 16, rel=1e-12)
    assert mcnemar_exact(*_pairs(0, 1))["p_value"] == 1.0
    # 1 against 6: p = 2 (1 + 7)/2⁷ = 1/8
    assert mcnemar_exact(*_pairs(1, 6))["p_value"] == pytest.approx(1 / 8, rel=1e-12)
    # concordant seeds carry no information
    assert mcnemar_exact(*_pairs(1, 6, both=50, neither=50))["p_value"] == pytest.approx(1 / 8)
    with pytest.raises(LQGObsError, match="one length"):
        mcnemar_exact([True], [True, False])
    with pytest.raises(LQGObsError, match="first must be a 1-d sequence of booleans"):
        mcnemar_exact([1, 0], [True, False])


def test_bootstrap_interval_of_a_constant_and_of_two_values():
    out = bootstrap_interval([2.5] * 9, 0.5, seed=3)
    assert out["estimate"] == 2.5 and out["interval"] == [2.5, 2.5]
    # Two values 0 and 1, n = 2: a resample's median is 0, 0.5 or 1 with chances ¼, ½, ¼, so
    # the 95 % percentile interval is [0, 1] (each end has chance ¼ > 2.5 %).
    assert bootstrap_interval([0.0, 1.0], 0.5, seed=1)["interval"] == [0.0, 1.0]
    empty = bootstrap_interval([], 0.05)
    assert empty["estimate"] is None and empty["interval"] is None
    # seeded: the same seed gives the same interval, another seed (usually) another
    x = np.random.default_rng(0).normal(size=40)
    assert bootstrap_interval(x, seed=5) == bootstrap_interval(x, seed=5)
    with pytest.raises(LQGObsError, match="quantile must be in"):
        bootstrap_interval(x, 1.5)
    with pytest.raises(LQGObsError, match="resamples must be an integer >= 1, got 0"):
        bootstrap_interval(x, resamples=0)


@pytest.mark.parametrize("q,n", [(0.5, 60), (0.05, 200)])
def test_bootstrap_intervals_cover_the_true_quantile_at_their_level(q, n):
    # Monte Carlo oracle: 300 samples of n standard normals; the 95 % interval of the q
    # quantile (true value Φ⁻¹(q): 0 for the median, −1.645 for the 5th percentile) should
    # cover it in ≈ 95 % of samples. Standard error of a coverage of 0.95 over 300: 0.0126;
    # the percentile bootstrap of a quantile runs a little below nominal (it needs some ten
    # values beyond the quantile, hence n = 200 for the 5th percentile), so the band is
    # 0.95 − 0.07 … 0.95 + 0.04 (4 SE below after a bias of 0.02, 3 SE above).
    rng = np.random.default_rng(7)
    trials, hits = 300, 0
    for i in range(trials):
        x = rng.normal(size=n)
        lo, hi = bootstrap_interval(x, q, resamples=1000, seed=i)["interval"]
        hits += lo <= norm.ppf(q) <= hi
    assert 0.88 <= hits / trials <= 0.99, hits / trials


def test_paired_bootstrap_sees_a_shift_that_an_unpaired_view_would_drown():
    rng = np.random.default_rng(2)
    base = rng.uniform(5.0, 15.0, size=30)  # seed-to-seed spread ≫ the methods' difference
    first = base - 0.2 + rng.normal(0.0, 0.01, size=30)
    out = paired_bootstrap(first, base, seed=4)
    assert out["pairs"] == 30 and out["first_faster"] == 30
    # the differences are −0.2 ± 0.01: their median's interval lies within ±0.02 of −0.2
    lo, hi = out["interval"]
    assert -0.22 < lo <= out["median_difference"] <= hi < -0.18
    with pytest.raises(LQGObsError, match="one length"):
        paired_bootstrap([1.0], [1.0, 2.0])
    assert paired_bootstrap([], [])["interval"] is None


def test_outward_rounding_contains_the_interval_and_keeps_grid_values():
    assert outward([0.01234, 0.4911], 3) == [0.012, 0.492]
    assert outward([0.3, 0.7], 1) == [0.3, 0.7]  # on the grid already: unchanged
    assert outward([-1.005, -0.001], 2) == [-1.01, -0.0]
    assert outward(None, 2) is None
    rng = np.random.default_rng(0)
    for lo, hi in np.sort(rng.normal(size=(200, 2)), axis=1):
        shown = outward([lo, hi], 2)
        assert shown[0] <= lo and shown[1] >= hi and shown[1] - shown[0] < hi - lo + 0.02
