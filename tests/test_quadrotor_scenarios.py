"""The quadrotor's scenarios through ``simulate.run_scenario`` (the ``lqgobs run`` path):
S-Maze and 3-Window at the realistic noise, and the paper's noise experiment (Fig. 8b).

Ground truth is Drake's signed distance between the robot's sphere and every obstacle box
(``ClearanceMonitor``), logged at every integrator step.
"""

from __future__ import annotations

import numpy as np
import pytest

from lqgobs_drake.core.selection.policy import PolicyMemo
from lqgobs_drake.scenario import load_scenario
from lqgobs_drake.simulate import run_scenario

#: Seeds of the behaviour checks; the rates over 1,000 seeds come from the recorded sweeps
#: (tests/test_sweep_results.py).
SEEDS = range(3)


def _runs(scenario, seeds, **kwargs):
    """Summaries of ``scenario``'s runs for ``seeds``, sharing one robot model and selector
    memo as a sweep does (the loop cells along the path are built once; each run is bit for
    bit a fresh one: test_release.py)."""
    robot, memo = scenario.robot_model(), PolicyMemo()
    return [
        run_scenario(scenario, seed=seed, robot=robot, memo=memo, **kwargs).summary
        for seed in seeds
    ]


def _check_reached_without_collision(name):
    scenario = load_scenario(name)
    assert scenario.robot_type == "quadrotor" and scenario.p == 0.03
    for seed, s in zip(SEEDS, _runs(scenario, SEEDS), strict=True):
        assert s["reached_goal"], (name, seed, s)
        assert not s["collided"] and s["min_clearance_m"] > 0.0, (name, seed, s)
        # Reached in time, and the 1 s after it is spent at the goal.
        assert s["time_to_goal_s"] < 15.0 and s["final_distance_to_goal_m"] < 0.4
        assert s["blocked_cycles"] <= 5


def test_s_maze_realistic_noise_three_seeds_reach_the_goal_without_collision():
    _check_reached_without_collision("s-maze")


def test_3_window_realistic_noise_three_seeds_reach_the_goal_without_collision():
    _check_reached_without_collision("3-window")


@pytest.mark.slow
def test_s_maze_noise_experiment():
    """Paper Fig. 7/8b at high noise, the quadrotor's limits on (its default): designed for
    and run at 2 × the realistic noise, noisy runs (2 seeds) reach the goal without collision.
    At 5 × the maximum-likelihood run stops short without collision, its stall reason naming
    a limit: targets far enough to move it on would command body rates past their bounds
    too often. At 10 × the robot cannot even rest within its limits and the run is refused
    before it starts; with the limits off it hovers in the entrance room without collision
    (the paper's 10 ×). (The maximum-likelihood traces' growing distance from the walls is
    the noise-sweep experiment's test; 1 × is the three-seed test above.)"""
    from conftest import with_limits

    from lqgobs_drake.errors import LimitsUnmetError

    base = load_scenario("s-maze")
    scenario = base.with_overrides(noise_scale=2.0, duration=30.0)
    for seed, s in enumerate(_runs(scenario, range(2), stall_seconds=None)):
        assert s["reached_goal"] and not s["collided"], (2.0, seed)
    # The default stall detection on (it reports, it does not end the run): 6.7 s seen.
    r = run_scenario(base.with_overrides(noise_scale=5.0, duration=12.0), seed=0,
                     simulated_noise_scale=0.0)  # fmt: skip
    s = r.summary
    assert not s["collided"] and not s["reached_goal"] and s["final_distance_to_goal_m"] > 1.0
    reason = s["stall_reason"]
    assert s["stalled"] and reason.startswith("the LQG-Obstacle and the limits cover"), reason
    assert "the limit on body_rate" in reason, reason
    with pytest.raises(LimitsUnmetError, match="noise_scale 10 .*cannot rest within its limits"):
        run_scenario(base.with_overrides(noise_scale=10.0, duration=1.0), seed=0)
    # 12 s: at 1 x the robot is through the corridor's first bend by then (x < 6 m).
    off = with_limits("s-maze", "off").with_overrides(noise_scale=10.0, duration=12.0)
    r = run_scenario(off, seed=0, stall_seconds=None)
    s = r.summary
    assert not s["collided"] and s["min_clearance_m"] > 0.0, s
    assert not s["reached_goal"] and s["simulated_s"] == pytest.approx(12.0)
    # It stopped short, near the entrance (the east room, x > 6 m), and said so.
    assert np.all(r.positions[r.times > 5.0, 0] > 6.0)
    assert s["blocked_cycles"] > 0


def test_benchmark_runs_and_agrees_with_the_brute_force():
    from lqgobs_drake.analysis.bench import benchmark

    out = benchmark("s-maze", repeats=2, cycles=120, baseline_cycles=8, simulate_seconds=2.0)
    for key in ("selector_ms_median", "selector_ms_p95", "baseline_ms_median", "speedup"):
        assert np.isfinite(out[key]) and out[key] > 0, out
    assert out["agreement"] == 1.0  # the brute force chooses the same candidates
    # The cells of a tube around the path are built before the run: the replay meets none
    # unbuilt (a miss would be a relinearisation inside the control cycle).
    assert out["cycles"] > 60 and out["cache_misses"] == 0
    # Speed itself is measured by `lqgobs bench`, not asserted here: the machine is shared.
