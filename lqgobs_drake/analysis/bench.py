"""``lqgobs bench``: time the selector against the paper's brute-force procedure.

Both are run in the same process on the same states: the estimates and last targets that a
seeded run of the scenario produced at each control cycle. The vectorised selector is timed
on every cycle (the median over ``repeats`` passes per cycle); the brute force (Drake's
collision checker, ``baseline.BruteForceObstacle``) on ``baseline_cycles`` evenly spaced ones.
The speedup is the ratio of the medians on those common cycles.
"""

from __future__ import annotations

import platform
import time

import numpy as np

from .baseline import BruteForceObstacle
from .diagram import build_diagram
from .scenario import load_scenario
from .core.selection import select_target
from .simulate import run_scenario


def cycle_states(result):
    """Estimates (K, n) and last targets (K, d) seen by the selector at each cycle."""
    idx = np.searchsorted(result.times, result.cycle_times - 1e-9)
    idx = np.clip(idx, 0, result.times.size - 1)
    return result.x_hat[idx], result.targets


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
    import os

    return f"{cpu}, {os.cpu_count()} cores, Python {platform.python_version()}"


def benchmark_planar(
    name: str = "l-corridor",
    *,
    seed: int = 0,
    repeats: int = 5,
    baseline_cycles: int = 12,
    progress=None,
) -> dict:
    """Selector vs brute force on the cycles of one seeded run of a planar scenario."""
    scenario = load_scenario(name)
    result = run_scenario(scenario, seed=seed)
    _, setup = build_diagram(scenario)
    obstacle, path = setup.obstacle, setup.path
    states, last_targets = cycle_states(result)
    per_cycle = np.empty(states.shape[0])
    picks = np.empty(states.shape[0], dtype=int)
    for k, (x_hat, last) in enumerate(zip(states, last_targets, strict=True)):
        samples = []
        for _ in range(repeats):
            start = time.perf_counter()
            sel = select_target(obstacle, path, x_hat, last)
            samples.append(time.perf_counter() - start)
        per_cycle[k] = np.median(samples) * 1e3
        picks[k] = sel.index
        if progress is not None:
            progress.update(1)
    brute = BruteForceObstacle(obstacle)
    subset = np.unique(np.linspace(0, states.shape[0] - 1, baseline_cycles).astype(int))
    base_ms, agree = [], 0
    for k in subset:
        start = time.perf_counter()
        index = brute.furthest_free(states[k], path.candidates)
        base_ms.append((time.perf_counter() - start) * 1e3)
        agree += int(index == picks[k])
    base_ms = np.array(base_ms)
    sel_subset = np.median(per_cycle[subset])
    return {
        "selector_ms_median": float(np.median(per_cycle)),
        "selector_ms_p95": float(np.percentile(per_cycle, 95)),
        "baseline_ms_median": float(np.median(base_ms)),
        "speedup": float(np.median(base_ms) / sel_subset),
        "cycles": int(states.shape[0]),
        "baseline_cycles": int(subset.size),
        "baseline_agreement": agree / subset.size,
        "candidates": int(path.candidates.shape[0]),
        "time_steps": int(obstacle.tables.num_times),
        "primitives": len(obstacle.obstacles),
        "machine": machine_description(),
    }
