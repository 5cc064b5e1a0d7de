"""``lqgobs bench``: time the selector against the paper's brute-force procedure, any robot.

A seeded run of the scenario goes through its Drake diagram with the selector's policy
wrapped to record its inputs (x̂, held target, world, covariance) at every control cycle.
Those cycles are replayed in the same process through:

* **selector**: a fresh robot model and policy, warmed along the guiding path as the diagram
  warms them, so that a relinearising robot meets its cache misses where the run left the
  warmed cells. A linear robot's cycles are timed as the median of ``repeats`` passes; a
  relinearising robot's on one pass (a second pass would find every cell built);
* **baseline**: the paper's brute force on Drake's collision checker
  (``baseline.BruteForceObstacle``) on ``baseline_cycles`` evenly spread cycles, over the same
  offered candidates: every candidate tested (``baseline_ms_median``), and stopped at the
  first free one from the end (``baseline_early_exit_ms_median``). Building the brute force's
  scene is not timed.

The speedup is the ratio of the medians on the common cycles. A scenario without obstacles
has nothing to compare: the brute force's cost is then only its fixed overhead, and the
speedup is reported as None. The wall time of 30 simulated seconds through the diagram is
measured too.
"""

from __future__ import annotations

import os
import platform
import time

import numpy as np

from ..core.policy import SelectionPolicy
from ..core.selection import GuidingPath
from ..scenario import Scenario, load_scenario
from ..simulate import run_scenario
from .baseline import BruteForceObstacle


class PolicyRecorder:
    """Wraps a selector policy and keeps each call's inputs (the cycle's inputs)."""

    def __init__(self, policy):
        self.policy = policy
        self.calls: list[tuple] = []

    def __call__(self, x_hat, last_target, world, covariance=None):
        cov = None if covariance is None else np.array(covariance, dtype=float)
        self.calls.append((np.array(x_hat, float), np.array(last_target, float), world, cov))
        return self.policy(x_hat, last_target, world, covariance)


def machine_description() -> str:
    """One line naming the machine the figures were measured on."""
    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as handle:
            for line in handle:
                if line.startswith("model name"):
                    cpu = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    return f"{cpu}, {os.cpu_count()} cores, Python {platform.python_version()}"


def record_cycles(scenario: Scenario, *, seed: int = 0) -> list[tuple]:
    """The selector's inputs at every cycle of one seeded run (stopped 1 s after the goal)."""
    recorders = []

    def wrap(policy):
        recorders.append(PolicyRecorder(policy))
        return recorders[-1]

    run_scenario(scenario, seed=seed, wrap_policy=wrap)
    return recorders[0].calls


def _time_selector(policy, calls, repeats: int):
    robot = policy.robot
    misses = getattr(getattr(robot, "cells", None), "misses", None)
    per_cycle, picks, missed = [], [], []
    for x_hat, last, world, cov in calls:
        before = robot.cells.misses if misses is not None else 0
        samples = []
        for _ in range(repeats):
            start = time.perf_counter()
            sel = policy(x_hat, last, world, cov)
            samples.append(time.perf_counter() - start)
        per_cycle.append(np.median(samples) * 1e3)
        picks.append(sel.index)
        missed.append(misses is not None and robot.cells.misses > before)
    return np.array(per_cycle), np.array(picks), np.array(missed, dtype=bool)


def _time_baseline(policy, calls, subset):
    robot = policy.robot
    brute: dict = {}
    base_ms, early_ms, chosen = [], [], []
    for k in subset:
        x_hat, _, world, _ = calls[k]
        cell = robot.cell_at(x_hat)
        if cell.key not in brute:
            brute[cell.key] = BruteForceObstacle(policy.obstacle(cell, world))
        bf = brute[cell.key]
        x_lin = robot.linear_coordinates(x_hat)
        offered = policy.offered(robot.configuration(x_hat))
        cands = policy.path.candidates[offered]
        start = time.perf_counter()
        j = bf.furthest_free(x_lin, cands)
        base_ms.append((time.perf_counter() - start) * 1e3)
        start = time.perf_counter()
        bf.furthest_free(x_lin, cands, early_exit=True)
        early_ms.append((time.perf_counter() - start) * 1e3)
        chosen.append(int(offered[j]) if j >= 0 else -1)
    return np.array(base_ms), np.array(early_ms), np.array(chosen)


def benchmark(
    scenario: Scenario | str,
    *,
    seed: int = 0,
    repeats: int = 5,
    cycles: int = 300,
    baseline_cycles: int = 12,
    simulate_seconds: float = 30.0,
) -> dict:
    """Selector vs brute force on the cycles of one seeded run of ``scenario`` (see the
    module doc). Returns a JSON-ready dict: ``selector_ms_median``, ``selector_ms_p95``,
    ``baseline_ms_median``, ``baseline_early_exit_ms_median``, ``speedup`` and
    ``speedup_early_exit`` (None without obstacles), ``agreement`` (fraction of baseline
    cycles where both chose the same candidate), ``cycles``, ``baseline_cycles``,
    ``cache_misses``, ``miss_ms_median``, ``selector_ms_p95_hits``, ``candidates``,
    ``time_steps``, ``primitives``, ``simulate_30s_wall_s``, ``real_time_factor``, ``machine``.
    """
    if not isinstance(scenario, Scenario):
        scenario = load_scenario(scenario)
    calls = record_cycles(scenario, seed=seed)[: int(cycles)]
    robot = scenario.robot_model()
    path = GuidingPath(scenario.path, scenario.candidate_spacing)
    robot.warm_along(path.points)
    policy = SelectionPolicy(robot, path, p=scenario.p, bound=scenario.bound)
    policy.warm(calls[0][2])
    relinearised = robot.linearization_size > 0
    per_cycle, picks, missed = _time_selector(policy, calls, 1 if relinearised else repeats)
    subset = np.unique(np.linspace(0, len(calls) - 1, min(baseline_cycles, len(calls))).astype(int))
    base_ms, early_ms, chosen = _time_baseline(policy, calls, subset)
    sel_subset = float(np.median(per_cycle[subset]))
    has_obstacles = len(scenario.obstacles) > 0
    start = time.perf_counter()
    run_scenario(scenario, seed=seed, duration=simulate_seconds, stop_at_goal=False, robot=robot)
    wall = time.perf_counter() - start
    hits = per_cycle[~missed]
    cell = robot.cell_at(calls[0][0])
    return {
        "scenario": scenario.name,
        "robot": scenario.robot_type,
        "selector_ms_median": float(np.median(per_cycle)),
        "selector_ms_p95": float(np.percentile(per_cycle, 95)),
        "baseline_ms_median": float(np.median(base_ms)),
        "baseline_early_exit_ms_median": float(np.median(early_ms)),
        "speedup": float(np.median(base_ms) / sel_subset) if has_obstacles else None,
        "speedup_early_exit": float(np.median(early_ms) / sel_subset) if has_obstacles else None,
        "agreement": float(np.mean(chosen == picks[subset])),
        "cycles": int(per_cycle.size),
        "baseline_cycles": int(subset.size),
        "cache_misses": int(missed.sum()),
        "miss_ms_median": float(np.median(per_cycle[missed])) if missed.any() else None,
        "selector_ms_p95_hits": float(np.percentile(hits, 95)) if hits.size else None,
        "candidates": int(path.candidates.shape[0]),
        "time_steps": int(cell.tables.num_times),
        "primitives": len(scenario.obstacles),
        "simulate_30s_wall_s": wall * 30.0 / simulate_seconds,
        "real_time_factor": simulate_seconds / wall,
        "machine": machine_description(),
    }
