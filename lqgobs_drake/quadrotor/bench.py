"""Benchmark of the quadrotor's control cycle against the paper's brute-force procedure.

``benchmark_quadrotor`` runs a scenario once (realistic noise, through the Drake diagram),
records the selector's inputs (x̂, last target) at every cycle, and replays them:

* **selector**: the full cycle as the diagram runs it — cell lookup or relinearisation, then
  the candidate search — on a fresh linearisation cache warmed along the guiding path as the
  diagram does, so cache misses occur where the run leaves the warmed cells;
* **baseline**: the paper's brute force on the same states with Drake's geometry queries
  (``baseline.BruteForceObstacle``): a separate ``SceneGraph`` holds the obstacles (grown by
  the robot radius, as the selector's) and one ``Ellipsoid`` per table time, shaped as the
  1 − p contour of Σ_q(t); for each candidate every ellipsoid is posed at μ(t, c) and
  ``HasCollisions()`` says whether any meets an obstacle. As in the paper, every offered
  candidate is tested and the furthest free one chosen (``baseline_ms_median``); the same
  search stopped at the first free candidate from the end is reported too
  (``baseline_early_exit_ms_median``). Building the ellipsoid scene for a new cell is not
  timed (its counterpart, relinearisation, is timed in the selector).
"""

from __future__ import annotations

import time

import numpy as np
from pydrake.common import RandomGenerator
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import EventStatus

from ..baseline import BruteForceObstacle
from ..scenario import load_scenario, obstacles_from_scene_graph
from .cache import LinearizationCache
from .diagram import build_quadrotor_diagram
from .linearization import to_linear_coordinates
from .systems import QuadrotorPolicy


class _Recorder:
    """Wraps a policy and keeps its inputs (the selector's calls are the cycle's inputs)."""

    def __init__(self, policy):
        self.policy = policy
        self.calls: list[tuple[np.ndarray, np.ndarray]] = []

    def __call__(self, x_hat, last_target):
        self.calls.append((np.array(x_hat, dtype=float), np.array(last_target, dtype=float)))
        return self.policy(x_hat, last_target)


def record_cycles(scenario, *, seed: int = 0):
    """Run ``scenario`` through its Drake diagram, as ``simulate.run_scenario`` does (until one
    second after reaching the goal), and return ``(calls, setup)``: the selector's (x̂, last
    target) inputs at every cycle."""
    diagram, setup = build_quadrotor_diagram(scenario)
    selector = diagram.GetSubsystemByName("selector")
    recorder = _Recorder(selector.policy)
    selector.policy = recorder
    simulator = Simulator(diagram)
    context = simulator.get_mutable_context()
    diagram.SetRandomContext(context, RandomGenerator(int(seed)))
    plant_context = diagram.GetSubsystemByName("plant").GetMyContextFromRoot(context)
    reached = [None]

    def monitor(root_context):
        x = plant_context.get_continuous_state_vector().CopyToVector()
        t = root_context.get_time()
        if reached[0] is None and np.linalg.norm(x[:3] - scenario.goal) <= scenario.goal_tolerance:
            reached[0] = t
        if reached[0] is not None and t >= reached[0] + 1.0:
            return EventStatus.ReachedTermination(diagram, "goal reached")
        return EventStatus.Succeeded()

    simulator.set_monitor(monitor)
    simulator.Initialize()
    simulator.AdvanceTo(scenario.duration)
    return recorder.calls, setup


def benchmark_quadrotor(
    scenario_name: str, *, cycles: int = 300, seed: int = 0, baseline_cycles: int = 60
) -> dict:
    """Time the quadrotor's control cycle and the brute force on the states of a real run.

    ``cycles``: how many recorded cycles to replay (the run's first ones; a run that ends
    earlier gives fewer); ``baseline_cycles``: how many of them, evenly spread, the slow brute
    force replays. Returns a dict with ``selector_ms_median``, ``selector_ms_p95``,
    ``baseline_ms_median``, ``speedup`` (ratio of medians), plus ``cycles``,
    ``baseline_cycles``, ``cache_misses``, ``miss_ms_median``, ``selector_ms_p95_hits`` (the
    cycles without a cache miss), ``baseline_early_exit_ms_median``, ``speedup_early_exit``
    and ``agreement`` (fraction of the baseline's cycles where both chose the same candidate),
    ``simulate_30s_wall_s`` (wall time of 30 simulated seconds through the Drake diagram) and
    ``real_time_factor``.
    """
    scenario = load_scenario(scenario_name)
    calls, setup = record_cycles(scenario, seed=seed)
    calls = calls[: int(cycles)]
    obstacles = obstacles_from_scene_graph(setup.scene_graph, 3)
    cache = LinearizationCache(
        obstacles,
        radius=scenario.robot_radius,
        p=scenario.p,
        bound=scenario.bound,
        noise_scale=scenario.noise_scale,
        params=setup.params,
    )
    cache.warm_along(setup.path.points)
    policy = QuadrotorPolicy(cache, setup.path)
    sel_ms, miss_ms, hit_ms, chosen = [], [], [], []
    for x_hat, last in calls:
        misses = cache.misses
        start = time.perf_counter()
        selection, _ = policy(x_hat, last)
        elapsed = (time.perf_counter() - start) * 1e3
        sel_ms.append(elapsed)
        (miss_ms if cache.misses > misses else hit_ms).append(elapsed)
        chosen.append(selection.index)
    sel_ms = np.array(sel_ms)

    picks = np.unique(np.linspace(0, len(calls) - 1, min(baseline_cycles, len(calls))).astype(int))
    brute: dict = {}
    base_ms, early_ms, agree = [], [], 0
    for i in picks:
        x_hat, _ = calls[i]
        cell = cache.cell_at(x_hat[:3])
        if cell.key not in brute:
            brute[cell.key] = BruteForceObstacle(cell.obstacle)
        bf = brute[cell.key]
        x_lin = to_linear_coordinates(x_hat, setup.params)
        offered = policy.offered(x_hat[:3])
        cands = setup.path.candidates[offered]
        start = time.perf_counter()
        j = bf.furthest_free(x_lin, cands)
        base_ms.append((time.perf_counter() - start) * 1e3)
        start = time.perf_counter()
        bf.furthest_free(x_lin, cands, early_exit=True)
        early_ms.append((time.perf_counter() - start) * 1e3)
        agree += int((offered[j] if j >= 0 else -1) == chosen[i])
    base_ms = np.array(base_ms)
    median = float(np.median(sel_ms))
    # Wall time of 30 simulated seconds through the whole Drake diagram (the goal reached or
    # not, the run goes on: hovering at the goal costs as much as flying).
    from ..simulate import run_scenario

    start = time.perf_counter()
    run_scenario(scenario, seed=seed, duration=30.0, stop_at_goal=False)
    sim_wall = time.perf_counter() - start
    return {
        "simulate_30s_wall_s": sim_wall,
        "real_time_factor": 30.0 / sim_wall,
        "scenario": scenario_name,
        "cycles": int(sel_ms.size),
        "selector_ms_median": median,
        "selector_ms_p95": float(np.percentile(sel_ms, 95)),
        "cache_misses": len(miss_ms),
        "miss_ms_median": float(np.median(miss_ms)) if miss_ms else None,
        "selector_ms_p95_hits": float(np.percentile(hit_ms, 95)) if hit_ms else None,
        "baseline_cycles": int(base_ms.size),
        "baseline_ms_median": float(np.median(base_ms)),
        "speedup": float(np.median(base_ms) / median),
        "baseline_early_exit_ms_median": float(np.median(early_ms)),
        "speedup_early_exit": float(np.median(early_ms) / median),
        "agreement": agree / max(1, base_ms.size),
    }
