"""LQG-Obstacles side by side with its MPC peers (cc-mpc, mpc), on the same seeds.

``compare`` runs ``simulate.run_scenario`` once per seed and method, every method in the same
Drake diagram (``diagram.build_diagram(method=...)``: only the controller slot differs, so the
noise of a seed is the same for every method), through the sweep's seed-parallel map
(``parallel.map_seeds``: serial, a pool of processes or Dask), and condenses each method's rows
with the sweep's statistics (``sweep.sweep_statistics``: exact Clopper–Pearson bounds).
``benchmark_methods`` times the methods' control cycles in one process. ``lqgobs compare``
wraps both. The peers and what they are given: ``docs/method.md``, "The peers".
"""

from __future__ import annotations

import dataclasses
import math
import os
import time
from collections.abc import Iterable, Sequence

import numpy as np

from ..core.selection.policy import PolicyMemo
from ..errors import LQGObsError
from ..peers.factory import METHODS, MPC_METHODS, MpcOptions, check_method
from ..scenario import Scenario
from ..systems.mpc_controller import MPC_STATUS_FIELDS
from .bench import machine_description
from .checkpoint import RowsFile, compare_signature, read_rows
from .parallel import check_seeds, map_seeds, stop_if_orphaned
from .statistics import bootstrap_interval, mcnemar_exact, outward, paired_bootstrap
from .sweep import (
    TIMING_COLUMNS,
    chunk_seeds,
    normalised_row,
    preload_workers,
    sweep_statistics,
)

#: Keys of each method's entry in ``compare``'s ``"methods"`` (the table's columns).
COMPARE_KEYS = (
    "runs",
    "collisions",
    "collision_rate_upper95",
    "goal_rate",
    "time_to_goal_median_s",
    "min_clearance_p5_m",
    "cycle_ms_median",
    "cycle_ms_p95",
    "infeasible_cycles",
    "softened_cycles",
)
#: Keys of a method's entry that measure wall-clock time (they differ between two runs).
COMPARE_TIMING_KEYS = (
    "cycle_ms_median",
    "cycle_ms_p95",
    "wall_s_per_run_median",
    "build_ms_median",
    "build_ms_p95",
    "qp_ms_median",
    "qp_ms_p95",
)
#: An MPC peer's row columns splitting its cycle times: building the program, solving it (ms
#: per cycle, lists; ``systems.mpc_controller.MPC_STATUS_FIELDS``).
MPC_PART_COLUMNS = ("build_ms", "qp_ms")
#: Row columns that measure wall-clock time: the sweep's, the run's wall time, the cycle times.
ROW_TIMING_COLUMNS = TIMING_COLUMNS + ("wall_s", "cycle_ms") + MPC_PART_COLUMNS


def check_one_robot(scenario: Scenario) -> Scenario:
    """Refuse, before any run, a scenario of several robots: the MPC peers control one robot
    (``peers.factory``), and the comparison's runs share one robot's selector memo."""
    if not isinstance(scenario, Scenario):
        raise LQGObsError(f"compare needs a Scenario, got {type(scenario).__name__}")
    if len(scenario.robots) > 1:
        names = ", ".join(scenario.robot_names)
        raise LQGObsError(
            f"{scenario.source}: compare runs one robot, this scenario has "
            f"{len(scenario.robots)} ({names}); the MPC peers and the runs' shared selector "
            "memo are for one robot (use `lqgobs sweep` for a team)"
        )
    return scenario


def check_methods(methods: Iterable[str]) -> tuple[str, ...]:
    """The methods as a tuple: each one of ``METHODS``, at least one, none repeated."""
    out = tuple(methods)
    if not out:
        raise LQGObsError(f"give at least one method of {', '.join(METHODS)}")
    for m in out:
        check_method(m)
    if len(set(out)) != len(out):
        raise LQGObsError(f"methods must be distinct, got {', '.join(out)}")
    return out


class CompareChunks:
    """``task(i) -> {"seed": i, "rows": [...]}``: every method's run of each seed of chunk ``i``
    (``chunks``: a list of seed lists), one row per (seed, method): the run summary
    (``simulate.summarise``, with ``method``), ``wall_s`` (s) and ``cycle_ms`` (the per-cycle
    times, ms, a list). Picklable as plain data; one robot model (and its caches) serves every
    seed and method of the chunk in a worker, and one selector memo
    (``core.selection.policy.PolicyMemo``) every LQG-Obstacles run of the chunk."""

    def __init__(
        self,
        scenario: Scenario,
        methods: Sequence[str],
        chunks: Sequence[Sequence[int]],
        *,
        mpc: MpcOptions | None = None,
        run_kwargs: dict | None = None,
        parent: int | None = None,
    ):
        self.parent = parent  # pid of a local pool's parent (parallel.stop_if_orphaned)
        self.scenario = scenario
        self.methods = tuple(methods)
        self.chunks = [list(c) for c in chunks]
        self.mpc = mpc
        self.run_kwargs = dict(run_kwargs or {})
        self._robot = None
        self._memo = None

    def run(self, seed: int, method: str) -> dict:
        """One run's row (see the class doc)."""
        from ..simulate import run_scenario

        if self._robot is None:
            self._robot = self.scenario.robot_model()
            self._memo = PolicyMemo()
        mpc = self.mpc if method in MPC_METHODS else None
        memo = None if method in MPC_METHODS else self._memo
        start = time.perf_counter()
        result = run_scenario(
            self.scenario, seed=seed, robot=self._robot, method=method, mpc=mpc, memo=memo,
            **self.run_kwargs,
        )  # fmt: skip
        row = normalised_row(result.summary)
        row["wall_s"] = time.perf_counter() - start
        row["cycle_ms"] = [float(v) for v in result.cycle_ms]
        if method in MPC_METHODS:
            for key in MPC_PART_COLUMNS:
                column = (
                    result.status[:, MPC_STATUS_FIELDS.index(key)] if result.status.size else ()
                )
                row[key] = [float(v) for v in column]
        return row

    def __call__(self, index: int) -> dict:
        rows = []
        for seed in self.chunks[index]:
            stop_if_orphaned(self.parent)
            rows.extend(self.run(seed, m) for m in self.methods)
        return {"seed": int(index), "rows": rows}

    def __getstate__(self):
        state = dict(self.__dict__)
        state["_robot"] = None
        state["_memo"] = None
        return state


def compare_rows(
    scenario: Scenario,
    *,
    seeds: int | Iterable[int],
    methods: Sequence[str] = METHODS,
    mpc: MpcOptions | None = None,
    engine: str = "serial",
    workers: int | None = None,
    scheduler: str | None = None,
    progress: bool = False,
    rows_file: str | os.PathLike | None = None,
    resume: bool = False,
    **run_kwargs,
) -> list[dict]:
    """Every method's run of every seed: rows (``CompareChunks``) in seed order, the methods in
    ``methods`` order within a seed. ``engine``, ``workers``, ``scheduler``: as for
    ``parallel.map_seeds``; ``run_kwargs`` go to ``simulate.run_scenario`` (plain data).
    ``rows_file``: each finished chunk's rows are appended there (``checkpoint.RowsFile``);
    ``resume``: the seeds it already holds for every method are read back, not run again (its
    signature, ``checkpoint.compare_signature``, must match)."""
    from tqdm import tqdm

    check_one_robot(scenario)
    seed_list = check_seeds(seeds)
    methods = check_methods(methods)
    if mpc is not None and not isinstance(mpc, MpcOptions):
        raise LQGObsError(f"mpc must be MpcOptions, got {type(mpc).__name__}")
    if resume and rows_file is None:
        raise LQGObsError("resume needs a rows file (rows_file=) to resume from")
    signature = None
    if rows_file is not None:
        signature = compare_signature(scenario, methods, mpc, run_kwargs)
    done = read_rows(rows_file, signature, methods) if resume else {}
    todo = [s for s in seed_list if s not in done]
    count = 1 if engine == "serial" else (workers or os.cpu_count() or 1)
    chunks = chunk_seeds(todo, count)
    parent = os.getpid() if engine == "process" else None
    task = CompareChunks(scenario, methods, chunks, mpc=mpc, run_kwargs=run_kwargs, parent=parent)
    if engine == "process":
        preload_workers()
    writer = None if rows_file is None else RowsFile(rows_file, signature, append=resume)
    bar = tqdm(
        total=len(seed_list) * len(methods),
        initial=(len(seed_list) - len(todo)) * len(methods),
        desc=f"compare {scenario.name}",
        unit="run",
        leave=False,
        disable=(not progress) or None,
    )

    def on_chunk(chunk: dict) -> None:
        if writer is not None:
            writer.write(chunk["rows"])
        bar.update(len(chunk["rows"]))

    try:
        fresh = map_seeds(
            task,
            range(len(chunks)),
            workers=workers,
            engine=engine,
            scheduler=scheduler,
            on_row=on_chunk,
        ) if chunks else []  # fmt: skip
    finally:
        bar.close()
        if writer is not None:
            writer.close()
    every = dict(done)
    for row in (row for chunk in fresh for row in chunk["rows"]):
        every.setdefault(int(row["seed"]), []).append(row)
    return [row for s in seed_list for row in every[s]]


#: Seed of the bootstraps of ``method_statistics`` and ``paired_statistics`` (reproducible).
BOOTSTRAP_SEED = 0


def motion_seconds(row: dict) -> float:
    """The seconds a run's robot was on its way: to its final arrival at the goal when it
    reached it (``simulate.summarise``), else the whole simulated run (s)."""
    t = row.get("time_to_goal_s")
    return float(row["simulated_s"]) if t is None else float(t)


def method_statistics(rows: Sequence[dict]) -> dict:
    """One method's rows condensed: ``COMPARE_KEYS`` (collision count and its exact one-sided
    95 % upper bound, goal rate, median time to goal over the runs that reached it (s, None if
    none), 5th percentile of the runs' minimum clearances (m), median and 95th percentile of
    the cycle times pooled over every cycle of every run (ms), infeasible cycles and cycles
    whose soft constraints gave way, in total), and
    ``collision_rate_interval95``, ``goal_rate_interval95``, ``blocked_cycles`` (total),
    ``stalled_runs`` (runs stalled at their end), ``wall_s_per_run_median`` (s);
    ``collisions_per_run`` and ``collisions_per_minute`` (per minute of motion,
    ``motion_seconds``), ``motion_minutes``;
    ``time_to_goal_median_interval95`` (s) and ``min_clearance_p5_interval95`` (m): seeded
    percentile-bootstrap intervals (``statistics.bootstrap_interval``; None without values);
    for an MPC peer, ``build_ms_median``, ``build_ms_p95``, ``qp_ms_median``, ``qp_ms_p95``:
    its cycles' program-building and solving times pooled over every cycle (ms)."""
    stats = sweep_statistics(rows)
    times = [float(r["time_to_goal_s"]) for r in rows if r.get("time_to_goal_s") is not None]
    clear = [float(r["min_clearance_m"]) for r in rows if math.isfinite(r["min_clearance_m"])]
    minutes = sum(motion_seconds(r) for r in rows) / 60.0
    cycles = np.concatenate([np.asarray(r["cycle_ms"], dtype=float) for r in rows])
    parts = {}
    if all(key in r for r in rows for key in MPC_PART_COLUMNS):
        parts = _part_times({k: [v for r in rows for v in r[k]] for k in MPC_PART_COLUMNS})
    return parts | {
        "runs": stats["runs"],
        "collisions": stats["collisions"],
        "collision_rate_upper95": stats["collision_rate_upper95"],
        "goal_rate": stats["goal_rate"],
        "time_to_goal_median_s": stats["time_to_goal_s"],
        "min_clearance_p5_m": stats["min_clearance_m"]["p5"],
        "cycle_ms_median": float(np.median(cycles)) if cycles.size else None,
        "cycle_ms_p95": float(np.percentile(cycles, 95)) if cycles.size else None,
        "infeasible_cycles": int(sum(int(r["infeasible_cycles"]) for r in rows)),
        "softened_cycles": int(sum(int(r.get("softened_cycles") or 0) for r in rows)),
        "collision_rate_interval95": stats["collision_rate_interval95"],
        "goal_rate_interval95": stats["goal_rate_interval95"],
        "blocked_cycles": stats["blocked_cycles"]["total"],
        "stalled_runs": int(sum(bool(r.get("stalled")) for r in rows)),
        "wall_s_per_run_median": float(np.median([float(r["wall_s"]) for r in rows])),
        "collisions_per_run": stats["collisions"] / stats["runs"],
        "motion_minutes": minutes,
        "collisions_per_minute": stats["collisions"] / minutes if minutes > 0 else None,
        "time_to_goal_median_interval95": bootstrap_interval(times, 0.5, seed=BOOTSTRAP_SEED)[
            "interval"
        ],
        "min_clearance_p5_interval95": bootstrap_interval(clear, 0.05, seed=BOOTSTRAP_SEED)[
            "interval"
        ],
    }


def paired_statistics(rows: Sequence[dict], first: str, second: str) -> dict:
    """Method ``first`` against ``second`` on the seeds both ran: ``collisions``, the exact
    McNemar test on the runs' collided flags (``statistics.mcnemar_exact``, ``first_only``:
    seeds where only ``first`` collided), and ``time_to_goal_s``, the paired bootstrap of
    ``first``'s time to goal minus ``second``'s on the seeds where both reached the goal
    (``statistics.paired_bootstrap``, s; negative: ``first`` is faster)."""
    by = {m: {int(r["seed"]): r for r in rows if r["method"] == m} for m in (first, second)}
    seeds = sorted(set(by[first]) & set(by[second]))
    if not seeds:
        raise LQGObsError(f"no seed has runs of both {first!r} and {second!r}")
    a = [by[first][s] for s in seeds]
    b = [by[second][s] for s in seeds]
    collided = mcnemar_exact([bool(r["collided"]) for r in a], [bool(r["collided"]) for r in b])
    both = [(x, y) for x, y in zip(a, b, strict=True) if x["reached_goal"] and y["reached_goal"]]
    times = paired_bootstrap(
        [float(x["time_to_goal_s"]) for x, _ in both],
        [float(y["time_to_goal_s"]) for _, y in both],
        seed=BOOTSTRAP_SEED,
    )
    return {"first": first, "second": second, "collisions": collided, "time_to_goal_s": times}


def compare_pairs(rows: Sequence[dict], methods: Sequence[str]) -> dict:
    """``{"<first> vs <second>": paired_statistics}`` of the first method against each other
    one (none with one method)."""
    return {f"{methods[0]} vs {m}": paired_statistics(rows, methods[0], m) for m in methods[1:]}


def compare_statistics(rows: Sequence[dict], methods: Sequence[str]) -> dict:
    """``{method: method_statistics(its rows)}`` in ``methods`` order."""
    out = {}
    for m in methods:
        mine = [r for r in rows if r["method"] == m]
        if not mine:
            raise LQGObsError(f"no rows of method {m!r} to condense")
        out[m] = method_statistics(mine)
    return out


def compare(
    scenario: Scenario,
    *,
    seeds: int | Iterable[int],
    methods: Sequence[str] = METHODS,
    mpc: MpcOptions | None = None,
    engine: str = "serial",
    workers: int | None = None,
    scheduler: str | None = None,
    progress: bool = False,
    rows_file: str | os.PathLike | None = None,
    resume: bool = False,
    **run_kwargs,
) -> dict:
    """Run and condense a comparison (``compare_rows``, ``compare_statistics``; ``rows_file``
    and ``resume`` as there).

    Returns ``{scenario, seeds (list), p, noise_scale, duration_s, mpc (the options as a
    dict), engine, wall_time_s, methods: {method: statistics}, paired: compare_pairs, rows}``;
    every value but ``rows`` is strict-JSON ready (``rows`` hold per-cycle lists and an
    infinite clearance in an empty world: ``rows_for_json``).
    """
    check_one_robot(scenario)
    seed_list = check_seeds(seeds)
    methods = check_methods(methods)
    start = time.perf_counter()
    rows = compare_rows(
        scenario, seeds=seed_list, methods=methods, mpc=mpc, engine=engine, workers=workers,
        scheduler=scheduler, progress=progress, rows_file=rows_file, resume=resume,
        **run_kwargs,
    )  # fmt: skip
    return {
        "scenario": scenario.name,
        "seeds": seed_list,
        "p": scenario.p,
        "noise_scale": scenario.noise_scale,
        "duration_s": scenario.duration,
        "mpc": dataclasses.asdict(mpc or MpcOptions()),
        "engine": engine,
        "wall_time_s": time.perf_counter() - start,
        "methods": compare_statistics(rows, methods),
        "paired": compare_pairs(rows, methods),
        "rows": rows,
    }


def rows_for_csv(rows: Iterable[dict]) -> list[dict]:
    """The rows without their per-cycle time lists (one CSV cell each otherwise)."""
    lists = ("cycle_ms",) + MPC_PART_COLUMNS
    return [{k: v for k, v in r.items() if k not in lists} for r in rows]


def rows_for_json(rows: Iterable[dict]) -> list[dict]:
    """The rows without their per-cycle time lists, a non-finite number as None (strict
    JSON): the per-run rows a comparison's JSON keeps, so that its statistics can be
    recomputed from it."""

    def finite(v):
        return None if isinstance(v, float) and not math.isfinite(v) else v

    return [{k: finite(v) for k, v in r.items()} for r in rows_for_csv(rows)]


def strip_compare_timing(result: dict) -> dict:
    """``compare``'s result without what measures wall-clock time (``COMPARE_TIMING_KEYS``,
    ``wall_time_s`` and the rows' ``ROW_TIMING_COLUMNS``): equal for two runs of one seed."""
    methods = {
        m: {k: v for k, v in s.items() if k not in COMPARE_TIMING_KEYS}
        for m, s in result["methods"].items()
    }
    rows = [{k: v for k, v in r.items() if k not in ROW_TIMING_COLUMNS} for r in result["rows"]]
    rest = {k: v for k, v in result.items() if k not in ("wall_time_s", "methods", "rows")}
    return {**rest, "methods": methods, "rows": rows}


def _cell(value, fmt: str) -> str:
    return "n/a" if value is None else format(value, fmt)


def format_comparison(methods: dict) -> str:
    """The comparison as a text table, one line per method (``compare``'s ``"methods"``)."""
    head = (
        f"{'method':14s} {'runs':>5s} {'coll.':>5s} {'upper95':>8s} {'goal':>6s} "
        f"{'t_goal s':>8s} {'clear p5 m':>10s} {'cycle ms':>9s} {'p95 ms':>7s} {'infeas.':>7s} "
        f"{'soft.':>6s}"
    )
    lines = [head]
    for m, s in methods.items():
        lines.append(
            f"{m:14s} {s['runs']:5d} {s['collisions']:5d} {s['collision_rate_upper95']:8.4f} "
            f"{100 * s['goal_rate']:5.0f}% {_cell(s['time_to_goal_median_s'], '8.2f')} "
            f"{s['min_clearance_p5_m']:10.3f} {_cell(s['cycle_ms_median'], '9.3f')} "
            f"{_cell(s['cycle_ms_p95'], '7.3f')} {s['infeasible_cycles']:7d} "
            f"{s['softened_cycles']:6d}"
        )
    return "\n".join(lines)


def _shown(interval, digits: int) -> str:
    """An interval rounded outwards (``statistics.outward``) as ``[lo, hi]``, n/a if None."""
    shown = outward(interval, digits)
    return "n/a" if shown is None else f"[{shown[0]:.{digits}f}, {shown[1]:.{digits}f}]"


def format_intervals(methods: dict) -> str:
    """Each method's rates and 95 % intervals (``compare``'s ``"methods"``), every interval
    rounded outwards: collision rate (exact), collisions per run and per minute of motion,
    median time to goal and 5th-percentile clearance (bootstrap)."""
    lines = [
        f"{'method':14s} {'coll. rate 95%':>16s} {'per run':>8s} {'per min':>8s} "
        f"{'t_goal median 95% s':>20s} {'clear p5 95% m':>18s}"
    ]
    for m, s in methods.items():
        lines.append(
            f"{m:14s} {_shown(s['collision_rate_interval95'], 4):>16s} "
            f"{s['collisions_per_run']:8.4f} {_cell(s['collisions_per_minute'], '8.4f')} "
            f"{_shown(s['time_to_goal_median_interval95'], 2):>20s} "
            f"{_shown(s['min_clearance_p5_interval95'], 3):>18s}"
        )
    return "\n".join(lines)


def format_pairs(paired: dict) -> str:
    """The paired tests (``compare``'s ``"paired"``), one line per pair: the discordant
    collision counts and McNemar's exact p, the median paired time difference and its
    bootstrap interval (rounded outwards)."""
    lines = []
    for name, pair in paired.items():
        c, t = pair["collisions"], pair["time_to_goal_s"]
        diff = _cell(t["median_difference"], "+.2f")
        lines.append(
            f"{name}: collided only {pair['first']} {c['first_only']}, only {pair['second']} "
            f"{c['second_only']} of {c['pairs']} seeds, McNemar exact p = {c['p_value']:.3g}; "
            f"time to goal difference {diff} s {_shown(t['interval'], 2)} over {t['pairs']} "
            "seeds both reached"
        )
    return "\n".join(lines)


def benchmark_methods(
    scenarios: Sequence[Scenario],
    *,
    seed: int = 0,
    methods: Sequence[str] = METHODS,
    mpc: MpcOptions | None = None,
    duration: float | None = None,
) -> dict:
    """Each method's control-cycle times on one seeded run of each scenario, in this one
    process (one robot model per scenario, shared by the methods, warmed as the diagram
    warms it; the methods run one after the other, so a change of machine load hits them
    alike). Returns ``{"scenarios": {name: {method: {cycle_ms_median, cycle_ms_p95,
    cycle_ms_max, cycles, infeasible_cycles, wall_s, simulated_s, real_time_factor}}},
    "machine"}``; times in ms, wall time in s. ``duration`` overrides the scenarios' (s); the
    run stops at the goal (``simulate.run_scenario``'s ``stop_at_goal``)."""
    methods = check_methods(methods)
    for scenario in scenarios:
        check_one_robot(scenario)
    out: dict = {}
    for scenario in scenarios:
        task = CompareChunks(scenario, methods, [[seed]], mpc=mpc, run_kwargs={})
        if duration is not None:
            task.scenario = scenario.with_overrides(duration=duration)
        per: dict = {}
        for m in methods:
            row = task.run(seed, m)
            ms = np.asarray(row["cycle_ms"], dtype=float)
            per[m] = {
                "cycle_ms_median": float(np.median(ms)) if ms.size else None,
                "cycle_ms_p95": float(np.percentile(ms, 95)) if ms.size else None,
                **_part_times(row),
                "cycle_ms_max": float(ms.max()) if ms.size else None,
                "cycles": int(ms.size),
                "infeasible_cycles": int(row["infeasible_cycles"]),
                "wall_s": float(row["wall_s"]),
                "simulated_s": float(row["simulated_s"]),
                "real_time_factor": float(row["simulated_s"]) / float(row["wall_s"]),
            }
        out[scenario.name] = per
    return {"scenarios": out, "machine": machine_description()}


def _part_times(row: dict) -> dict:
    """An MPC row's ``build_ms_median``, ``build_ms_p95``, ``qp_ms_median``, ``qp_ms_p95``
    (ms over its cycles); nothing for the selector's."""
    out = {}
    for key in MPC_PART_COLUMNS:
        if key in row:
            ms = np.asarray(row[key], dtype=float)
            out[f"{key}_median"] = float(np.median(ms)) if ms.size else None
            out[f"{key}_p95"] = float(np.percentile(ms, 95)) if ms.size else None
    return out


def format_benchmark(bench: dict) -> str:
    """``benchmark_methods``'s figures as text, one line per scenario and method."""
    lines = []
    for name, per in bench["scenarios"].items():
        for m, r in per.items():
            lines.append(
                f"{name:12s} {m:14s} cycle {_cell(r['cycle_ms_median'], '.3f')} ms median, "
                f"{_cell(r['cycle_ms_p95'], '.3f')} ms p95 over {r['cycles']} cycles; "
                f"{r['infeasible_cycles']} infeasible; {r['simulated_s']:.1f} s simulated in "
                f"{r['wall_s']:.2f} s wall"
            )
            if "build_ms_median" in r:
                lines.append(
                    f"{'':27s} of which building the program {_cell(r['build_ms_median'], '.3f')}"
                    f" ms median, {_cell(r['build_ms_p95'], '.3f')} ms p95; solving "
                    f"{_cell(r['qp_ms_median'], '.3f')} ms median, "
                    f"{_cell(r['qp_ms_p95'], '.3f')} ms p95"
                )
    lines.append(f"machine: {bench['machine']}")
    return "\n".join(lines)
