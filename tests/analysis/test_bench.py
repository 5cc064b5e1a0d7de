"""``analysis.bench``: the benchmark's report, its agreement with the brute force, and the
large-world comparison (the far primitives change no answer)."""

from __future__ import annotations

import numpy as np

from lqgobs_drake.analysis.bench import benchmark, benchmark_large_world, near_path_obstacles
from lqgobs_drake.core.geometry import Box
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
