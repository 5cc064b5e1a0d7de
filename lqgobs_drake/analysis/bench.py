"""``lqgobs bench``: time the selector against the paper's brute-force procedure, any robot.

A seeded run of the scenario goes through its Drake diagram with the selector's policy
wrapped to record its inputs (x̂, held target, world, covariance) at every control cycle.
Those cycles are replayed in the same process through:

* **selector**: a fresh robot model and policy, warmed along the guiding path as the diagram
  warms them, so that a relinearising robot meets its cache misses where the run left the
  warmed cells. Every cycle is timed as the median of ``repeats`` passes over the run's
  cycles in their order, except a cycle whose first pass built a loop cell (a cache miss),
  timed by that pass (a second would find the cell built);
* **baseline**: the paper's brute force on Drake's collision checker
  (``baseline.BruteForceObstacle``) on ``baseline_cycles`` evenly spread cycles, over the same
  offered candidates: every candidate tested (``baseline_ms_median``), and stopped at the
  first free one from the end (``baseline_early_exit_ms_median``). Building the brute force's
  scene is not timed. It gets a pass after each of the selector's, and each of its cycles is
  timed as the median of its passes too, so that a stretch of load on this shared machine
  weighs on both sides alike.

The speedup is the ratio of the medians on the common cycles. A scenario without obstacles
has nothing to compare: the brute force's cost is then only its fixed overhead, and the
speedup is reported as None. The wall time of 30 simulated seconds through the diagram is
measured too.
"""

from __future__ import annotations

import dataclasses
import hashlib
import os
import platform
import time

import numpy as np

from ..core.geometry.broadphase import BroadPhase, primitive_bounds
from ..core.model.limits import Limits
from ..core.obstacle.obstacle import LQGObstacle
from ..core.selection.policy import SelectionPolicy, World
from ..core.selection.selection import GuidingPath
from ..scenario import Scenario, load_scenario
from ..simulate import run_scenario
from .baseline import MIN_SEMI_AXIS, BruteForceObstacle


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


def record_cycles(scenario: Scenario, *, seed: int = 0, limits=None) -> list[tuple]:
    """The selector's inputs at every cycle of one seeded run (stopped at the goal).
    ``limits`` (a ``core.model.limits.Limits``): the run's selector certifies them (its policy is
    rebuilt with them; the plant is left as the scenario builds it)."""
    recorders = []

    def wrap(policy):
        if limits is not None:
            policy = with_limits(policy, limits)
        recorders.append(PolicyRecorder(policy))
        return recorders[-1]

    run_scenario(scenario, seed=seed, wrap_policy=wrap)
    return recorders[0].calls


def _time_selector(policy, calls, repeats: int, after_pass=None):
    """Per-cycle selector times (ms), choices and cache misses over ``repeats`` passes of
    ``calls`` in their order (each pass replays the run's sequence, so the search-order hints
    a cycle inherits are the run's). A cycle's time is the median of its passes, except where
    the first pass built a loop cell (a cache miss): that cycle's time is its first pass's,
    since later passes find the cell built. ``after_pass()``, if given, runs after each pass
    (the baseline's pass, so that both are timed in the same stretches of the machine's
    load)."""
    robot = policy.robot
    misses = getattr(getattr(robot, "cells", None), "misses", None)
    times = np.empty((len(calls), max(1, int(repeats))))
    picks, missed = [], []
    for rep in range(times.shape[1]):
        for c, (x_hat, last, world, cov) in enumerate(calls):
            before = robot.cells.misses if misses is not None else 0
            start = time.perf_counter()
            sel = policy(x_hat, last, world, cov)
            times[c, rep] = (time.perf_counter() - start) * 1e3
            if rep == 0:
                picks.append(sel.index)
                missed.append(misses is not None and robot.cells.misses > before)
        if after_pass is not None:
            after_pass()
    missed = np.array(missed, dtype=bool)
    per_cycle = np.where(missed, times[:, 0], np.median(times, axis=1))
    return per_cycle, np.array(picks), missed


def reachable_primitives(obstacle: LQGObstacle, x_lin, targets) -> np.ndarray:
    """Indices (ascending) of ``obstacle``'s grown primitives that a 1 − p ellipsoid of the
    brute force (``baseline.BruteForceObstacle``) can touch for some target of ``targets``
    (k, d) from ``x_lin``: those whose bounding box comes within the largest semi-axis over
    the tabulated times of the box around that target's means. The others cannot change the
    brute force's answer."""
    means = obstacle.means(x_lin, targets)  # (J, k, d)
    w_max = max(float(np.linalg.eigvalsh(S)[-1]) for S in obstacle.tables.Sigma_q)
    reach = max(obstacle.radius * np.sqrt(max(w_max, 0.0)), MIN_SEMI_AXIS) * (1 + 1e-9) + 1e-9
    found = [np.zeros(0, dtype=np.intp)]
    if len(obstacle.obstacles):
        index = obstacle.broadphase
        found += [index.query(m.min(axis=0), m.max(axis=0), reach) for m in means.swapaxes(0, 1)]
    return np.unique(np.concatenate(found))


def brute_force_cycles(policy, calls) -> list[tuple]:
    """Per cycle of ``calls`` (the recorded inputs), ``(brute, grid, x_lin, offered,
    candidates)``: the candidates the policy offers, the vectorised test on the tabulated grid
    (``between_samples=False``) over the cycle's world, and the brute force over that world's
    primitives its ellipsoids can reach on the cycles of its linearisation cell
    (``reachable_primitives``). One brute force per cell: Drake's collision filter keeps a
    record per pair of its geometries, so it holds only the reachable primitives."""
    robot = policy.robot
    grids: dict = {}
    near: dict = {}
    rows = []
    for x_hat, _, world, _ in calls:
        cell = robot.cell_at(x_hat)
        if cell.key not in grids:
            grids[cell.key] = LQGObstacle(
                cell, world.primitives, p=policy.p, bound=policy.bound, tables=cell.tables,
                between_samples=False,
            )  # fmt: skip
            near[cell.key] = []
        offered = policy.offered(robot.configuration(x_hat))
        cands = policy.path.candidates[offered]
        x_lin = robot.linear_coordinates(x_hat)
        near[cell.key].append(reachable_primitives(grids[cell.key], x_lin, cands))
        rows.append((cell.key, x_lin, offered, cands))
    brute = {}
    for key, grid in grids.items():
        keep = np.unique(np.concatenate(near[key])).tolist()
        culled = LQGObstacle(
            grid.robot, [grid.workspace_obstacles[i] for i in keep], p=grid.p, bound=grid.bound,
            tables=grid.tables, between_samples=False,
        )  # fmt: skip
        brute[key] = BruteForceObstacle(culled)
    return [(brute[key], grids[key], x_lin, off, c) for key, x_lin, off, c in rows]


class _Baseline:
    """The brute force on the cycles ``subset`` of ``calls``: ``timed_pass()`` times every
    cycle once, full and with early exit (``times()``: per-cycle medians (ms) over the
    passes); ``choices()`` gives its picks (from its first pass) and those of the vectorised
    test on the same tabulated grid (``between_samples=False``: the brute force tests the grid
    only). Building the brute force's scene is not timed."""

    def __init__(self, policy, calls, subset):
        self.cycles = brute_force_cycles(policy, [calls[k] for k in subset])
        self.full: list[list[float]] = []
        self.early: list[list[float]] = []
        self.picks: list[int] = []  # the full search's answers, from the first pass

    def timed_pass(self) -> None:
        full, early, picks = [], [], []
        for bf, _, x_lin, _, cands in self.cycles:
            start = time.perf_counter()
            picks.append(bf.furthest_free(x_lin, cands))
            full.append((time.perf_counter() - start) * 1e3)
            start = time.perf_counter()
            bf.furthest_free(x_lin, cands, early_exit=True)
            early.append((time.perf_counter() - start) * 1e3)
        self.full.append(full)
        self.early.append(early)
        if not self.picks:
            self.picks = picks

    def times(self) -> tuple[np.ndarray, np.ndarray]:
        return np.median(self.full, axis=0), np.median(self.early, axis=0)

    def choices(self) -> tuple[np.ndarray, np.ndarray]:
        chosen, grid_chosen = [], []
        for (_, grid, x_lin, offered, cands), j in zip(self.cycles, self.picks, strict=True):
            chosen.append(int(offered[j]) if j >= 0 else -1)
            g = grid.furthest_free(x_lin, cands)
            grid_chosen.append(int(offered[g]) if g >= 0 else -1)
        return np.array(chosen), np.array(grid_chosen)


def with_limits(policy: SelectionPolicy, limits) -> SelectionPolicy:
    """A new policy of ``policy``'s robot, path and settings that certifies ``limits``
    (a ``Limits``, or None for none)."""
    return SelectionPolicy(
        policy.robot, policy.path, p=policy.p, bound=policy.bound, lookahead=policy.lookahead,
        between_samples=policy.between_samples, limits=limits, lateral=policy.lateral,
    )  # fmt: skip


def bench_limits(robot) -> Limits | None:
    """The limits ``compare_limits`` certifies for ``robot``: its own (``robot.limits``) when
    it has them, else its type's defaults (``default_limits()``, docs/method.md, "Limits and
    the trusted region"); None for a robot that has neither."""
    own = getattr(robot, "limits", None)
    if own is not None:
        return own
    defaults = getattr(robot, "default_limits", None)
    return None if defaults is None else defaults()[0]


def compare_limits(scenario: Scenario, *, seed: int = 0, cycles: int = 300, repeats: int = 3,
                   limits=None) -> dict:  # fmt: skip
    """Selector cycle times (ms) with the limits certified and without, on the same cycles of
    one seeded run whose selector certifies them (``record_cycles(limits=)``), in this
    process: for each a fresh robot model and policy, warmed along the guiding path (the
    region obstacles' part of the warm-up timed: ``warm_limits_s``), one untimed pass, then
    ``repeats`` passes in which the two alternate cycle by cycle. ``limits``: default
    ``bench_limits``. Returns ``off_ms_median``, ``off_ms_p95``, ``on_ms_median``,
    ``on_ms_p95``, ``ratio_median``, ``ratio_p95`` (on over off; wall-clock), the same on the
    selector thread's CPU time (``off_cpu_ms_median``, ``off_cpu_ms_p95``,
    ``on_cpu_ms_median``, ``on_cpu_ms_p95``, ``ratio_cpu_median``, ``ratio_cpu_p95``: what
    the cycle computes, without the time the thread waits for a core on a shared machine),
    ``same_choice`` (fraction of cycles where on and off pick the same candidate),
    ``on_choices_digest`` (a hash of the picks with the limits, for comparing two versions of
    the selector), ``blocked_on`` (fraction of cycles blocked with the limits), ``cells``,
    ``warm_limits_s`` and ``warm_limits_cpu_s``."""
    path = GuidingPath(scenario.path, scenario.candidate_spacing)
    probe = scenario.robot_model()
    limits = bench_limits(probe) if limits is None else limits
    calls = record_cycles(scenario, seed=seed, limits=limits)[: int(cycles)]
    policies, warm, warm_cpu = {}, {}, {}
    for name, lim in (("off", None), ("on", limits)):
        robot = scenario.robot_model()
        robot.warm_along(path.points)
        policy = SelectionPolicy(robot, path, p=scenario.p, bound=scenario.bound, limits=lim)
        start, start_cpu = time.perf_counter(), time.thread_time()
        policy.warm(calls[0][2])
        warm[name] = time.perf_counter() - start
        warm_cpu[name] = time.thread_time() - start_cpu
        for x_hat, last, world, cov in calls:  # untimed pass
            policy(x_hat, last, world, cov)
        policies[name] = policy
    names = ("off", "on")
    shape = (len(calls), int(repeats))
    times = {k: np.empty(shape) for k in names}
    cpu = {k: np.empty(shape) for k in names}
    picks = {k: np.empty(len(calls), dtype=int) for k in names}
    blocked = np.zeros(len(calls), dtype=bool)
    for rep in range(int(repeats)):
        for c, (x_hat, last, world, cov) in enumerate(calls):
            for k in names if (rep + c) % 2 == 0 else names[::-1]:
                start, start_cpu = time.perf_counter(), time.thread_time()
                sel = policies[k](x_hat, last, world, cov)
                times[k][c, rep] = (time.perf_counter() - start) * 1e3
                cpu[k][c, rep] = (time.thread_time() - start_cpu) * 1e3
                picks[k][c] = sel.index
                if k == "on":
                    blocked[c] = sel.blocked
    out = {"scenario": scenario.name, "cycles": len(calls), "repeats": int(repeats)}
    for tag, table in (("", times), ("cpu_", cpu)):
        per = {k: np.median(t, axis=1) for k, t in table.items()}
        for k in names:
            out[f"{k}_{tag}ms_median"] = float(np.median(per[k]))
            out[f"{k}_{tag}ms_p95"] = float(np.percentile(per[k], 95))
        for stat in ("median", "p95"):
            out[f"ratio_{tag}{stat}"] = out[f"on_{tag}ms_{stat}"] / out[f"off_{tag}ms_{stat}"]
    out["same_choice"] = float(np.mean(picks["on"] == picks["off"]))
    digest = hashlib.sha256(np.asarray(picks["on"], dtype=np.int64).tobytes()).hexdigest()
    out["on_choices_digest"] = digest[:16]
    out["blocked_on"] = float(np.mean(blocked))
    out["cells"] = len(policies["on"].robot.cached_keys())
    out["warm_limits_s"] = max(0.0, warm["on"] - warm["off"])
    out["warm_limits_cpu_s"] = max(0.0, warm_cpu["on"] - warm_cpu["off"])
    return out


#: The columns of the limits table (``limits_table``), from ``compare_limits``.
LIMITS_COLUMNS = (
    "off_ms_median", "off_ms_p95", "on_ms_median", "on_ms_p95", "ratio_median", "ratio_p95",
    "off_cpu_ms_median", "off_cpu_ms_p95", "on_cpu_ms_median", "on_cpu_ms_p95",
    "ratio_cpu_median", "ratio_cpu_p95", "warm_limits_s", "warm_limits_cpu_s", "cells",
    "cycles", "same_choice", "blocked_on", "on_choices_digest",
)  # fmt: skip


def limits_table(scenarios, *, seed: int = 0, cycles: int = 300, repeats: int = 3) -> dict:
    """``compare_limits`` of each of ``scenarios`` (``Scenario``s) as one JSON-ready table:
    ``rows`` (one per scenario of one robot, the ``LIMITS_COLUMNS`` and its ``scenario``),
    ``not_measured`` (scenario name → why: ``compare_limits`` replays the cycles of one
    robot's selector, so a team is left out), ``seed``, ``cycles``, ``repeats``, ``machine``.
    """
    rows, skipped = [], {}
    for scenario in scenarios:
        if len(scenario.robots) > 1:
            skipped[scenario.name] = (
                "several robots: the recorded run replays one robot's selector only"
            )
            continue
        found = compare_limits(scenario, seed=seed, cycles=cycles, repeats=repeats)
        rows.append({"scenario": scenario.name} | {k: found[k] for k in LIMITS_COLUMNS})
    return {
        "seed": int(seed), "cycles": int(cycles), "repeats": int(repeats),
        "machine": machine_description(), "rows": rows, "not_measured": skipped,
    }  # fmt: skip


#: The bounds compared by ``compare_bounds``: the half-space test and its exact tightening.
COMPARED_BOUNDS = ("halfspace", "exact")


def compare_bounds(
    scenario: Scenario, calls, *, repeats: int = 3, between_samples: bool = True
) -> dict:
    """Selector cycle times (ms) of ``bound="halfspace"`` and ``"exact"`` on the same replayed
    ``calls``, in this process: for each bound a fresh robot model and policy, warmed along the
    guiding path, then one untimed pass (it builds a relinearising robot's cells), then
    ``repeats`` passes in which the two bounds alternate cycle by cycle (so load drifts hit
    both alike); a cycle's time is the median of its passes. ``between_samples=False`` tests
    the tabulated grid only, where the exact bound decides each time (``core.obstacle.obstacle``).
    Returns ``{bound}_ms_median``, ``{bound}_ms_p95``, ``ratio_median`` and ``ratio_p95``
    (exact over half-space), ``ratio_cycle_median`` (median of the per-cycle ratios) and
    ``same_choice`` (fraction of cycles choosing the same candidate)."""
    path = GuidingPath(scenario.path, scenario.candidate_spacing)
    policies = {}
    for bound in COMPARED_BOUNDS:
        robot = scenario.robot_model()
        robot.warm_along(path.points)
        policy = SelectionPolicy(
            robot, path, p=scenario.p, bound=bound, between_samples=between_samples
        )
        policy.warm(calls[0][2])
        for x_hat, last, world, cov in calls:  # untimed pass
            policy(x_hat, last, world, cov)
        policies[bound] = policy
    times = {bound: np.empty((len(calls), repeats)) for bound in COMPARED_BOUNDS}
    picks = {bound: np.empty(len(calls), dtype=int) for bound in COMPARED_BOUNDS}
    for rep in range(int(repeats)):
        for c, (x_hat, last, world, cov) in enumerate(calls):
            for bound in COMPARED_BOUNDS if rep % 2 == 0 else COMPARED_BOUNDS[::-1]:
                start = time.perf_counter()
                sel = policies[bound](x_hat, last, world, cov)
                times[bound][c, rep] = (time.perf_counter() - start) * 1e3
                picks[bound][c] = sel.index
    per_cycle = {bound: np.median(t, axis=1) for bound, t in times.items()}
    out = {"between_samples": bool(between_samples), "repeats": int(repeats)}
    for bound, t in per_cycle.items():
        out[f"{bound}_ms_median"] = float(np.median(t))
        out[f"{bound}_ms_p95"] = float(np.percentile(t, 95))
    hs, ex = per_cycle["halfspace"], per_cycle["exact"]
    out["ratio_median"] = out["exact_ms_median"] / out["halfspace_ms_median"]
    out["ratio_p95"] = out["exact_ms_p95"] / out["halfspace_ms_p95"]
    out["ratio_cycle_median"] = float(np.median(ex / hs))
    out["same_choice"] = float(np.mean(picks["halfspace"] == picks["exact"]))
    return out


def benchmark(
    scenario: Scenario | str,
    *,
    seed: int = 0,
    repeats: int = 5,
    cycles: int = 300,
    baseline_cycles: int = 60,
    simulate_seconds: float = 30.0,
    bound_repeats: int = 0,
    limit_repeats: int = 0,
) -> dict:
    """Selector vs brute force on the cycles of one seeded run of ``scenario`` (see the
    module doc). Returns a JSON-ready dict: ``selector_ms_median``, ``selector_ms_p95``,
    ``baseline_ms_median``, ``baseline_early_exit_ms_median``, ``speedup`` and
    ``speedup_early_exit`` (None without obstacles), ``agreement`` (fraction of baseline
    cycles where the brute force and the vectorised test on the same tabulated grid choose the
    same candidate), ``between_samples_agreement`` (where the selector's test, which also
    covers the times between the tabulated ones, chooses as the grid-only test does; see
    ``docs/method.md`` §4), ``cycles``, ``baseline_cycles``,
    ``cache_misses``, ``miss_ms_median``, ``selector_ms_p95_hits``, ``candidates``,
    ``time_steps``, ``primitives``, ``simulate_30s_wall_s``, ``real_time_factor``, ``machine``;
    with ``bound_repeats`` > 0 also ``bounds`` and ``bounds_grid``: ``compare_bounds`` on the
    same cycles with and without the between-samples test; with ``limit_repeats`` > 0 also
    ``limits``: ``compare_limits`` (the selector with the robot's limits and without, on the
    cycles of a run that certifies them).
    """
    if not isinstance(scenario, Scenario):
        scenario = load_scenario(scenario)
    calls = record_cycles(scenario, seed=seed)[: int(cycles)]
    robot = scenario.robot_model()
    path = GuidingPath(scenario.path, scenario.candidate_spacing)
    robot.warm_along(path.points)
    policy = SelectionPolicy(robot, path, p=scenario.p, bound=scenario.bound)
    policy.warm(calls[0][2])
    subset = np.unique(np.linspace(0, len(calls) - 1, min(baseline_cycles, len(calls))).astype(int))
    baseline = _Baseline(policy, calls, subset)
    per_cycle, picks, missed = _time_selector(
        policy, calls, repeats, after_pass=baseline.timed_pass
    )
    base_ms, early_ms = baseline.times()
    chosen, grid_chosen = baseline.choices()
    sel_subset = float(np.median(per_cycle[subset]))
    has_obstacles = len(scenario.obstacles) > 0
    start = time.perf_counter()
    run_scenario(scenario, seed=seed, duration=simulate_seconds, stop_at_goal=False, robot=robot)
    wall = time.perf_counter() - start
    hits = per_cycle[~missed]
    cell = robot.cell_at(calls[0][0])
    extra = {}
    if bound_repeats > 0 and has_obstacles:
        for key, between in (("bounds", True), ("bounds_grid", False)):
            extra[key] = compare_bounds(
                scenario, calls, repeats=bound_repeats, between_samples=between
            )
    if limit_repeats > 0:
        extra["limits"] = compare_limits(scenario, seed=seed, cycles=cycles, repeats=limit_repeats)
    return extra | {
        "scenario": scenario.name,
        "robot": scenario.robot_type,
        "selector_ms_median": float(np.median(per_cycle)),
        "selector_ms_p95": float(np.percentile(per_cycle, 95)),
        "baseline_ms_median": float(np.median(base_ms)),
        "baseline_early_exit_ms_median": float(np.median(early_ms)),
        "speedup": float(np.median(base_ms) / sel_subset) if has_obstacles else None,
        "speedup_early_exit": float(np.median(early_ms) / sel_subset) if has_obstacles else None,
        "agreement": float(np.mean(chosen == grid_chosen)),
        "between_samples_agreement": float(np.mean(grid_chosen == picks[subset])),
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


#: Default distance (m) within which a primitive counts as near the guiding path for
#: ``benchmark_large_world``: the robot's look-ahead plus a margin for the means' excursions.
LARGE_WORLD_NEAR_RADIUS = 3.0


def near_path_obstacles(scenario: Scenario, radius: float) -> list[int]:
    """Indices of the scenario's primitives whose bounding box comes within ``radius`` (m) of
    its guiding path (sampled every 0.05 m)."""
    pts = np.asarray(scenario.path, dtype=float)
    samples = [pts[:1]]
    for a, b in zip(pts[:-1], pts[1:], strict=True):
        count = max(1, int(np.ceil(np.linalg.norm(b - a) / 0.05)))
        samples.append(a + np.linspace(0.0, 1.0, count + 1)[1:, None] * (b - a))
    samples = np.vstack(samples)
    if not scenario.obstacles:
        return []
    lo, hi = primitive_bounds(scenario.obstacles, scenario.dim)
    index = BroadPhase(lo, hi)
    near = set()
    for q in samples:
        near.update(int(i) for i in index.query(q, q, radius))
    return sorted(near)


def benchmark_large_world(
    scenario: Scenario | str,
    *,
    radius_near: float = LARGE_WORLD_NEAR_RADIUS,
    seed: int = 0,
    repeats: int = 3,
    cycles: int = 300,
) -> dict:
    """The selector in a large world against the same path among only its nearby obstacles.

    The "nearby-only" copy keeps the primitives within ``radius_near`` m of the guiding path
    (``near_path_obstacles``). One seeded run of that copy records the selector's inputs; they
    are replayed in this process through two fresh policies, warmed as the diagram warms them
    (warm-up not timed): one seeing the whole world, one the nearby primitives. Far primitives
    are culled by the broad phase (docs/method.md §4), so both must choose the same candidates
    (``agreement``, 1.0) and the whole world should cost little more (``ratio_median``,
    ``ratio_p95``: whole over nearby-only). Times in ms; each cycle's is the median
    of ``repeats`` passes (``_time_selector``).
    """
    if not isinstance(scenario, Scenario):
        scenario = load_scenario(scenario)
    near_idx = near_path_obstacles(scenario, float(radius_near))
    near = scenario.with_overrides(obstacles=tuple(scenario.obstacles[i] for i in near_idx))
    calls = record_cycles(near, seed=seed)[: int(cycles)]
    worlds = {
        "full": World(tuple(scenario.obstacles)),
        "near": World(tuple(near.obstacles)),
    }
    path = GuidingPath(scenario.path, scenario.candidate_spacing)
    out: dict = {"scenario": scenario.name, "robot": scenario.robot_type}
    picks = {}
    for label, world in worlds.items():
        robot = scenario.robot_model()
        start = time.perf_counter()
        robot.warm_along(path.points)
        policy = SelectionPolicy(robot, path, p=scenario.p, bound=scenario.bound)
        policy.warm(world)
        out[f"warm_s_{label}"] = time.perf_counter() - start
        replay = [(x, last, world, cov) for x, last, _, cov in calls]
        per_cycle, picks[label], _ = _time_selector(policy, replay, repeats)
        out[f"selector_ms_median_{label}"] = float(np.median(per_cycle))
        out[f"selector_ms_p95_{label}"] = float(np.percentile(per_cycle, 95))
    out.update(
        {
            "ratio_median": out["selector_ms_median_full"] / out["selector_ms_median_near"],
            "ratio_p95": out["selector_ms_p95_full"] / out["selector_ms_p95_near"],
            "agreement": float(np.mean(picks["full"] == picks["near"])),
            "cycles": len(calls),
            "primitives": len(scenario.obstacles),
            "primitives_near": len(near_idx),
            "radius_near_m": float(radius_near),
            "machine": machine_description(),
        }
    )
    return out


#: How many pedestrians the crowd comparison's small world keeps: the nearest to the robot.
CROWD_KEEP = 2


def nearest_moving(scenario: Scenario, calls, keep: int) -> list[str]:
    """The names of the ``keep`` moving obstacles of ``scenario`` whose true motion comes
    nearest to the robot over the recorded ``calls`` (the distance of the obstacle's reference
    point at each cycle's time to the robot's estimated configuration then)."""
    robot = scenario.robot_model()
    where = np.array([robot.configuration(x) for x, _, _, _ in calls])  # (C, d)
    times = np.array([world.time for _, _, world, _ in calls])
    closest = [
        float(np.min(np.linalg.norm(spec.position(times) - where, axis=1)))
        for spec in scenario.moving
    ]
    order = np.argsort(closest, kind="stable")[: int(keep)]
    return [scenario.moving[i].name for i in sorted(order)]


def _world_names(spec) -> tuple[str, str]:
    """The names a scenario's moving obstacle ``spec`` has in a selector's world: its entry's
    (known) or its track's (``diagram``'s ``track_obstacle_<i>``)."""
    return spec.name, f"track_obstacle_{spec.index}"


def compare_crowd(
    scenario: Scenario | str = "plaza",
    *,
    keep: int = CROWD_KEEP,
    seed: int = 0,
    cycles: int = 300,
    repeats: int = 3,
    limits="default",
) -> dict:
    """Selector cycle times (ms) in a crowded world against the same world with only its
    ``keep`` nearest moving obstacles (``nearest_moving``), on the same cycles of one seeded
    run of the crowded world, in this process: for each world a fresh robot model and
    policy, warmed along the guiding path, one untimed pass, then ``repeats`` passes in which
    the two alternate cycle by cycle (each cycle's time the median of its passes). The far
    moving obstacles are culled by reach (docs/method.md §9), so the crowd should cost little
    more. ``limits``: what every selector (the recorded run's and the two timed ones)
    certifies; ``"default"``: ``bench_limits`` of the robot (its own or its type's), None:
    none. Returns ``crowd_ms_median``, ``crowd_ms_p95``, ``near_ms_median``, ``near_ms_p95``,
    ``ratio_median``, ``ratio_p95`` (crowd over near), ``same_choice`` (fraction of cycles
    choosing the same candidate), ``moving``, ``kept`` (names), ``limits`` (``"on"`` or
    ``"off"``), ``cycles`` and ``machine``."""
    if not isinstance(scenario, Scenario):
        scenario = load_scenario(scenario)
    if isinstance(limits, str) and limits == "default":
        limits = bench_limits(scenario.robot_model())
    calls = record_cycles(scenario, seed=seed, limits=limits)[: int(cycles)]
    kept = nearest_moving(scenario, calls, keep)
    names = {n for spec in scenario.moving if spec.name in kept for n in _world_names(spec)}
    replays = {
        "crowd": calls,
        "near": [
            (x, last, dataclasses.replace(w, moving=_kept(w.moving, names)), cov)
            for x, last, w, cov in calls
        ],
    }
    path = GuidingPath(scenario.path, scenario.candidate_spacing)
    policies = {}
    for name, replay in replays.items():
        robot = scenario.robot_model()
        robot.warm_along(path.points)
        policy = SelectionPolicy(robot, path, p=scenario.p, bound=scenario.bound, limits=limits)
        policy.warm(replay[0][2])
        for x_hat, last, world, cov in replay:  # untimed pass
            policy(x_hat, last, world, cov)
        policies[name] = policy
    names = tuple(replays)
    times = {k: np.empty((len(calls), max(1, int(repeats)))) for k in names}
    picks = {k: np.empty(len(calls), dtype=int) for k in names}
    for rep in range(times["crowd"].shape[1]):
        for c in range(len(calls)):
            for k in names if (rep + c) % 2 == 0 else names[::-1]:
                x_hat, last, world, cov = replays[k][c]
                start = time.perf_counter()
                sel = policies[k](x_hat, last, world, cov)
                times[k][c, rep] = (time.perf_counter() - start) * 1e3
                picks[k][c] = sel.index
    out: dict = {"scenario": scenario.name, "seed": int(seed), "cycles": len(calls)}
    out["repeats"] = times["crowd"].shape[1]
    per = {k: np.median(t, axis=1) for k, t in times.items()}
    for k in names:
        out[f"{k}_ms_median"] = float(np.median(per[k]))
        out[f"{k}_ms_p95"] = float(np.percentile(per[k], 95))
    out["ratio_median"] = out["crowd_ms_median"] / out["near_ms_median"]
    out["ratio_p95"] = out["crowd_ms_p95"] / out["near_ms_p95"]
    out["same_choice"] = float(np.mean(picks["crowd"] == picks["near"]))
    out["moving"] = len(scenario.moving)
    out["tracked"] = sum(not spec.known for spec in scenario.moving)
    out["kept"] = kept
    out["limits"] = "off" if limits is None else "on"
    out["machine"] = machine_description()
    return out


def _kept(moving, names) -> tuple:
    """The obstacles of ``moving`` whose ``name`` is one of ``names``."""
    return tuple(m for m in moving if getattr(m, "name", None) in names)


def benchmark_planning(scenario: Scenario | str, *, repeats: int = 3) -> dict | None:
    """Wall time (s; median and max of ``repeats``) of planning the guiding path of a scenario
    that gives a ``goal`` (``planning.plan_guiding_path`` with the scenario's margin and seed);
    None for a scenario with a hand-written path."""
    from ..planning import plan_guiding_path

    if not isinstance(scenario, Scenario):
        scenario = load_scenario(scenario)
    plan = scenario.planned
    if plan is None or scenario.planning is None:
        return None
    seed = int(scenario.planning.seed)
    times = []
    for _ in range(int(repeats)):
        start = time.perf_counter()
        plan_guiding_path(
            scenario.obstacles,
            scenario.start,
            scenario.goal,
            radius=scenario.robot_radius,
            margin=plan.requested_margin,
            seed=seed,
        )
        times.append(time.perf_counter() - start)
    return {
        "planning_s_median": float(np.median(times)),
        "planning_s_max": float(np.max(times)),
        "planned_margin_m": float(plan.margin),
        "full_margin": bool(plan.full_margin),
    }


# -- several robots (team) ------------------------------------------------------------------
#: Robots on the circle of ``selector_bench`` (``lqgobs bench --team``).
TEAM_COUNTS = (2, 4, 8, 16, 32, 64)
#: m of circle per robot of ``selector_bench``'s larger teams: the circle grows with the team
#: (its radius at least 4 m), so that each robot has about as many near neighbours, and two
#: neighbours at rest keep clear of each other's LQG-Obstacle (``lqgobs check``: 2.0 m).
TEAM_SPACING = 2.2


def team_circle_radius(count: int, spacing: float = TEAM_SPACING) -> float:
    """The radius (m) of ``selector_bench``'s circle of ``count`` robots: 4 m, or ``count ·
    spacing / (2π)`` when larger."""
    return max(4.0, int(count) * float(spacing) / (2.0 * np.pi))


def selector_bench(counts=TEAM_COUNTS, *, seconds: float = 1.0, seed: int = 0) -> list[dict]:
    """The selector's cycle per robot with ``counts`` planar robots on a circle
    (``circle_team`` of radius ``team_circle_radius``), each to its antipode, from
    ``seconds`` of simulation each: rows ``{robots, radius_m, cycles, median_ms, p95_ms,
    blocked_fraction, wall_s, wall_per_simulated_s, load}`` (the selector's wall-clock cycle
    per robot; ``wall_s``: building and simulating the diagram; ``load``: the 1-minute load
    average before and after, None where the platform has none)."""
    from ..simulate import run_scenario
    from ..team import circle_team

    rows = []
    for count in counts:
        radius = team_circle_radius(count)
        before = _load_average()
        start = time.perf_counter()
        result = run_scenario(
            circle_team(int(count), radius=radius).with_overrides(duration=seconds),
            seed=seed, stall_seconds=None,
        )  # fmt: skip
        wall = time.perf_counter() - start
        ms = np.concatenate([m.cycle_ms for m in result.members])
        summary = result.summary
        rows.append({
            "robots": int(count), "radius_m": float(radius), "cycles": int(ms.size),
            "median_ms": float(np.median(ms)), "p95_ms": float(np.percentile(ms, 95)),
            "blocked_fraction": summary["blocked_cycles"] / max(1, summary["cycles"]),
            "wall_s": wall, "wall_per_simulated_s": wall / float(seconds),
            "load": [before, _load_average()],
        })  # fmt: skip
    return rows


def _load_average() -> float | None:
    """The 1-minute load average, or None where the platform has none."""
    try:
        return float(os.getloadavg()[0])
    except (AttributeError, OSError):
        return None


def swap_wall_time(name: str = "swap-8", *, seconds: float = 10.0, seed: int = 0) -> float:
    """Wall-clock time (s) to build and simulate ``seconds`` of the built-in ``name``."""
    import time

    from .. import load_scenario
    from ..simulate import run_scenario

    start = time.perf_counter()
    run_scenario(
        load_scenario(name).with_overrides(duration=seconds), seed=seed,
        stop_at_goal=False, stall_seconds=None,
    )  # fmt: skip
    return time.perf_counter() - start


# -- registering a large world --------------------------------------------------------------
def benchmark_registration(counts=(12500, 25000, 50000, 100000), *, seed: int = 0) -> list[dict]:
    """Time ``scene.register_obstacles`` (illustration only, as a world beyond
    ``scene.ROLE_LIMIT`` is registered) of ``counts`` random discs (radius 0.1 m, uniform in a
    600 m square) in a fresh ``SceneGraph`` each: rows ``{primitives, geometries, wall_s,
    cpu_s, cpu_us_per_primitive}`` (the process's CPU time, less sensitive to a loaded
    machine than the wall clock)."""
    from pydrake.geometry import SceneGraph

    from ..core.geometry.shapes import Disc
    from ..scene import register_obstacles

    rng = np.random.default_rng(seed)
    rows = []
    for count in counts:
        discs = [Disc(c, 0.1) for c in rng.uniform(-300.0, 300.0, size=(int(count), 2))]
        scene_graph = SceneGraph()
        wall, cpu = time.perf_counter(), time.process_time()
        register_obstacles(scene_graph, discs, 2, proximity=False)
        wall, cpu = time.perf_counter() - wall, time.process_time() - cpu
        rows.append({
            "primitives": int(count),
            "geometries": int(scene_graph.model_inspector().num_geometries()),
            "wall_s": wall, "cpu_s": cpu, "cpu_us_per_primitive": 1e6 * cpu / max(count, 1),
        })  # fmt: skip
    return rows
