"""Exact binomial bounds (analysis.statistics) against known values and scipy."""

import json
import math

import pytest
from scipy.stats import binomtest

from lqgobs_drake.analysis.statistics import clopper_pearson, rate_summary, upper_bound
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
