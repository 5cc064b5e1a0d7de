"""``analysis.bench.compare_crowd``: the selector in plaza against the same world with only
its two nearest pedestrians, on the same recorded cycles (figures in docs/benchmarks.md).
The run lasts 6 s: both crossers reach the robot's line (t = 2 s and 5 s).

Oracle for the kept pedestrians: plaza's two crossers (entries 6 and 7), the only pedestrians
that come near the robot's line by construction (the others keep |y| >= 6.5 m or cross far
behind the start or beyond the goal). No timing is asserted: only what the report holds.
"""

import json

import pytest

from lqgobs_drake import load_scenario
from lqgobs_drake.analysis.bench import compare_crowd


@pytest.mark.slow
def test_compare_crowd_keeps_the_two_crossers_and_reports_strict_json():
    plaza = load_scenario("plaza").with_overrides(duration=6.0)
    report = compare_crowd(plaza, cycles=400, repeats=1)  # all of the 6 s
    assert report["kept"] == ["obstacles[6]", "obstacles[7]"]
    assert (report["moving"], report["tracked"]) == (20, 10)
    assert 150 < report["cycles"] < 200  # 6 s at 30 Hz, stopped at the end
    for key in ("crowd_ms_median", "crowd_ms_p95", "near_ms_median", "near_ms_p95"):
        assert report[key] > 0.0
    assert report["ratio_median"] == report["crowd_ms_median"] / report["near_ms_median"]
    assert 0.0 <= report["same_choice"] <= 1.0
    assert report["limits"] == "on"  # the planar robot's default limits, certified
    json.dumps(report, allow_nan=False)
