"""Fig. 5 at reduced size: noise-free (maximum-likelihood) traces for p = 0.01 and
p = 1 and two noisy runs at p = 0.01 through the L-corridor."""

from __future__ import annotations

import json

import pytest

from lqgobs_drake.experiments.traces import TRACE_FIELDS, traces_experiment


@pytest.fixture(scope="module")
def result(tmp_path_factory):
    out = tmp_path_factory.mktemp("traces")
    js, png = traces_experiment(
        out, seed=0, probabilities=(0.01, 1.0), noisy_runs=2, progress=False
    )
    return out, js, png, json.loads(js.read_text())


def test_files_are_written(result):
    out, js, png, data = result
    assert js == out / "traces.json" and png == out / "traces.png"
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert not list(out.glob(".*.tmp"))
    assert data["scenario"] == "l-corridor"
    assert [(t["panel"], t["p"], t["seed"]) for t in data["traces"]] == [
        ("maximum_likelihood", 0.01, 0),
        ("maximum_likelihood", 1.0, 0),
        ("noisy", 0.01, 0),
        ("noisy", 0.01, 1),
    ]
    for trace in data["traces"]:
        assert set(TRACE_FIELDS) <= set(trace)


def test_noise_free_traces_reach_the_goal_safely(result):
    ml = [t for t in result[3]["traces"] if t["panel"] == "maximum_likelihood"]
    for trace in ml:
        assert trace["reached_goal"], trace
        assert not trace["collided"], trace
        assert trace["min_clearance_m"] > 0


def test_smaller_p_keeps_more_clearance(result):
    """Without noise x̂ = x, and each cycle's target must keep the prediction at t = 0,
    N(C x̂, C P Cᵀ) whatever the target, at Mahalanobis distance ≥ r_p from the grown walls:
    an unblocked run keeps clearance ≥ r_p σ_min(C P Cᵀ) (0.40 m at p = 0.01), whereas p = 1
    only keeps the mean outside the walls (clearance ≥ 0). The prediction is certified at the
    tabulated times (1/30 s apart), so allow 1 cm between them."""
    ml = {t["p"]: t for t in result[3]["traces"] if t["panel"] == "maximum_likelihood"}
    safe, bold = ml[0.01], ml[1.0]
    assert safe["min_clearance_m"] > bold["min_clearance_m"]
    assert safe["blocked_cycles"] == 0
    assert safe["min_clearance_m"] >= safe["clearance_floor_m"] - 0.01
    assert safe["clearance_floor_m"] > 0.35
