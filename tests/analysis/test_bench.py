"""``analysis.bench``: the benchmark's report, its agreement with the brute force, and the
large-world comparison (the far primitives change no answer)."""

from __future__ import annotations

import numpy as np
import pytest

from lqgobs_drake.analysis.bench import (
    LIMITS_COLUMNS,
    bench_limits,
    benchmark,
    benchmark_large_world,
    compare_limits,
    limits_table,
    near_path_obstacles,
)
from lqgobs_drake.core.geometry.shapes import Box
from lqgobs_drake.scenario import load_scenario

KEYS = {
    "scenario", "robot", "selector_ms_median", "selector_ms_p95", "baseline_ms_median",
    "baseline_early_exit_ms_median", "speedup", "speedup_early_exit", "agreement",
    "between_samples_agreement", "cycles",
    "baseline_cycles", "cache_misses", "miss_ms_median", "selector_ms_p95_hits", "candidates",
    "time_steps", "primitives", "simulate_30s_wall_s", "real_time_factor", "machine",
}  # fmt: skip


def far_boxes(count: int, seed: int = 0) -> tuple:
    """``count`` small boxes (0.1-0.3 m) 20-60 m east of the disc scenario's path."""
    rng = np.random.default_rng(seed)
    centers = rng.uniform([20.0, -20.0], [60.0, 20.0], size=(count, 2))
    sizes = rng.uniform(0.1, 0.3, size=(count, 2))
    return tuple(Box(c, s) for c, s in zip(centers, sizes, strict=True))


def test_benchmark_keys_and_agreement_with_the_brute_force():
    report = benchmark("disc", repeats=1, cycles=60, baseline_cycles=6, simulate_seconds=1.0)
    assert set(report) == KEYS
    # The oracle: the brute force on Drake's collision checker, over the same candidates.
    assert report["agreement"] == 1.0
    assert report["cycles"] == 60 and report["baseline_cycles"] == 6
    assert report["selector_ms_p95"] >= report["selector_ms_median"] > 0


def test_large_world_answers_equal_the_nearby_only_world():
    base = load_scenario("disc")
    world = base.with_overrides(obstacles=tuple(base.obstacles) + far_boxes(2000))
    assert near_path_obstacles(world, 3.0) == list(range(len(base.obstacles)))
    report = benchmark_large_world(world, radius_near=3.0, repeats=1, cycles=60)
    assert report["primitives"] == len(base.obstacles) + 2000
    assert report["primitives_near"] == len(base.obstacles)
    # Same chosen candidate in every cycle with and without the far primitives (exact: the
    # broad phase culls them without changing any answer, docs/method.md §4).
    assert report["agreement"] == 1.0 and report["cycles"] == 60
    assert report["ratio_median"] > 0 and report["ratio_p95"] > 0
    assert report["selector_ms_median_full"] > 0


def test_near_path_obstacles_against_a_hand_count():
    base = load_scenario("disc")
    boxes = (Box(np.array([0.0, 2.5]), np.array([0.2, 0.2])),) + far_boxes(3)
    world = base.with_overrides(obstacles=boxes)
    # The path starts at (0, 0); the box's bounding box is 2.4 m from there, and farther from
    # the rest of the path (which runs south-east); the far boxes are > 15 m away.
    assert near_path_obstacles(world, 2.45) == [0]
    assert near_path_obstacles(world, 2.35) == []
    assert near_path_obstacles(world, 100.0) == [0, 1, 2, 3]


class _Clock:
    """A deterministic stand-in for ``time.perf_counter``: the fake policy advances it."""

    def __init__(self):
        self.now = 0.0

    def __call__(self):
        return self.now


def test_cycle_times_are_pass_medians_except_a_cache_miss(monkeypatch):
    """Each cycle's time is the median of its passes (replayed in the run's order), but a
    cycle whose first pass built a cell keeps that pass's time: a deterministic clock that the
    fake policy advances by a known amount per (cycle, pass)."""
    from types import SimpleNamespace

    from lqgobs_drake.analysis import bench

    clock = _Clock()
    monkeypatch.setattr(bench.time, "perf_counter", clock)
    cost = np.array([[5.0, 1.0, 2.0], [1.0, 3.0, 2.0], [4.0, 4.0, 1.0]])  # ms, (cycle, pass)
    robot = SimpleNamespace(cells=SimpleNamespace(misses=0))
    order = []

    def policy(x_hat, last, world, cov):
        c, rep = int(x_hat[0]), sum(1 for o in order if o == int(x_hat[0]))
        order.append(c)
        if c == 0 and rep == 0:
            robot.cells.misses += 1  # cycle 0 builds its cell on the first pass
        clock.now += cost[c, rep] * 1e-3
        return SimpleNamespace(index=10 + c)

    policy.robot = robot
    calls = [(np.array([float(c)]), None, None, None) for c in range(3)]
    per_cycle, picks, missed = bench._time_selector(policy, calls, 3)
    assert order == [0, 1, 2] * 3  # whole passes, in the run's order
    np.testing.assert_allclose(per_cycle, [5.0, 2.0, 4.0], rtol=1e-12)
    assert picks.tolist() == [10, 11, 12]
    assert missed.tolist() == [True, False, False]


def test_bench_limits_are_the_robots_own_else_its_types_defaults():
    from lqgobs_drake.robots import PlanarRobot, QuadrotorRobot

    mine = PlanarRobot(limits="default").limits
    assert bench_limits(PlanarRobot(limits=mine)) is mine
    for cls in (PlanarRobot, QuadrotorRobot):
        got, expected = bench_limits(cls(limits=None)), cls(limits="default").limits
        np.testing.assert_array_equal(got.input_upper, expected.input_upper)
        np.testing.assert_array_equal(got.state_rows, expected.state_rows)
        np.testing.assert_array_equal(got.state_upper, expected.state_upper)


def test_limits_comparison_reports_both_sides():
    scenario = load_scenario("disc")
    limits = bench_limits(scenario.robot_model())
    assert limits.num_inputs == 2 and limits.num_state_rows == 2
    report = compare_limits(scenario, cycles=30, repeats=1)
    assert report["cycles"] == 30 and report["cells"] == 1
    for side in ("on", "off"):
        assert report[f"{side}_ms_p95"] >= report[f"{side}_ms_median"] > 0
    assert report["ratio_median"] == report["on_ms_median"] / report["off_ms_median"]
    assert 0.0 <= report["same_choice"] <= 1.0 and 0.0 <= report["blocked_on"] <= 1.0
    assert report["warm_limits_s"] >= 0.0 and report["warm_limits_cpu_s"] >= 0.0
    for side in ("on", "off"):
        assert report[f"{side}_cpu_ms_p95"] >= report[f"{side}_cpu_ms_median"] > 0
    assert report["ratio_cpu_median"] == report["on_cpu_ms_median"] / report["off_cpu_ms_median"]
    assert len(report["on_choices_digest"]) == 16


def test_limits_table_rows_and_teams_left_out():
    """One row per scenario of one robot with every column, a team named with the reason it
    is left out; the same run decides alike (same digest) when measured twice."""
    disc = load_scenario("disc")
    table = limits_table([disc, load_scenario("swap-4")], cycles=20, repeats=1)
    assert [row["scenario"] for row in table["rows"]] == ["disc"]
    assert set(LIMITS_COLUMNS) <= set(table["rows"][0])
    assert list(table["not_measured"]) == ["swap-4"]
    assert table["cycles"] == 20 and table["repeats"] == 1
    again = compare_limits(disc, cycles=20, repeats=1)
    assert again["on_choices_digest"] == table["rows"][0]["on_choices_digest"]


def test_the_team_bench_circle_keeps_its_density_and_reports_each_team():
    from lqgobs_drake.analysis.bench import TEAM_SPACING, selector_bench, team_circle_radius

    # 4 m up to the team whose circle that spacing fills, then the circumference per robot.
    assert team_circle_radius(8) == 4.0
    for count in (16, 32, 64):
        radius = team_circle_radius(count)
        assert 2 * np.pi * radius / count == pytest.approx(TEAM_SPACING)
    (row,) = selector_bench(counts=(3,), seconds=0.2)
    # Three selectors at 30 Hz over 0.2 s, robot k from k/90 s: 6 cycles each, and a 7th for
    # robot 0 if its update at 6/30 s rounds to no later than the run's end.
    assert row["robots"] == 3 and row["radius_m"] == 4.0 and 3 * 6 <= row["cycles"] <= 3 * 6 + 1
    assert 0 < row["median_ms"] <= row["p95_ms"] and 0.0 <= row["blocked_fraction"] <= 1.0
    assert row["wall_per_simulated_s"] == pytest.approx(row["wall_s"] / 0.2)
