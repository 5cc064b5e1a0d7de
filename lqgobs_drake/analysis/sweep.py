"""Seeded Monte Carlo sweeps of a scenario: one simulated run per seed.

``sweep`` runs ``simulate.run_scenario`` once per seed and returns one row per run (the run
summary's fields as columns); ``write_sweep_csv`` writes the rows atomically and
``sweep_statistics`` condenses them (collision count, goal rate, blocked cycles, clearance
distribution). ``lqgobs sweep SCENARIO --seeds N [--noise-scale S] --out FILE.csv`` wraps them.
"""

from __future__ import annotations

import csv
import io
import math
import os
from collections.abc import Iterable, Sequence

import numpy as np

from ..errors import LQGObsError
from ..files import write_text_atomically
from ..scenario import Scenario

#: Columns of a sweep row, in CSV order: the run summary's fields (``simulate.summarise``).
#: Extra summary fields (for example fault counts) are appended after these, sorted.
SUMMARY_COLUMNS = (
    "scenario",
    "seed",
    "p",
    "bound",
    "noise_scale",
    "reached_goal",
    "collided",
    "min_clearance_m",
    "mean_clearance_m",
    "time_to_goal_s",
    "simulated_s",
    "final_distance_to_goal_m",
    "cycles",
    "blocked_cycles",
    "selector_ms_median",
    "selector_ms_p95",
)


def _seed_list(seeds) -> list[int]:
    if isinstance(seeds, bool):
        raise LQGObsError(f"seeds must be a count or a list of integers, got {seeds!r}")
    if isinstance(seeds, (int, np.integer)):
        if seeds < 1:
            raise LQGObsError(f"the number of seeds must be >= 1, got {seeds}")
        return list(range(int(seeds)))
    try:
        out = [s for s in seeds]
    except TypeError as exc:
        raise LQGObsError(f"seeds must be a count or a list of integers, got {seeds!r}") from exc
    if not out:
        raise LQGObsError("seeds is empty: give at least one seed")
    for s in out:
        if isinstance(s, bool) or not isinstance(s, (int, np.integer)) or s < 0:
            raise LQGObsError(f"seeds must be non-negative integers, got {s!r}")
    return [int(s) for s in out]


def sweep(
    scenario: Scenario,
    *,
    seeds: int | Iterable[int],
    noise_scale: float | None = None,
    progress: bool = True,
    **run_kwargs,
) -> list[dict]:
    """Simulate ``scenario`` once per seed; returns one summary dict per run, in seed order.

    ``seeds``: a count N (seeds 0..N−1) or explicit non-negative integers. ``noise_scale``
    overrides the scenario's (design and simulation alike). ``progress`` shows a tqdm bar
    (one step per run) on stderr. ``run_kwargs`` go to ``simulate.run_scenario``.
    """
    from tqdm import tqdm

    from ..simulate import run_scenario

    seed_list = _seed_list(seeds)
    if not isinstance(scenario, Scenario):
        raise LQGObsError(f"sweep needs a Scenario, got {type(scenario).__name__}")
    scenario = scenario.with_overrides(noise_scale=noise_scale)
    rows = []
    with tqdm(
        total=len(seed_list),
        desc=f"sweep {scenario.name}",
        unit="run",
        leave=False,
        disable=(not progress) or None,
    ) as bar:
        for seed in seed_list:
            rows.append(dict(run_scenario(scenario, seed=seed, **run_kwargs).summary))
            bar.update(1)
            collisions = sum(bool(r["collided"]) for r in rows)
            bar.set_postfix(collisions=collisions, refresh=False)
    return rows


def _columns(rows: Sequence[dict]) -> list[str]:
    present = set().union(*(r.keys() for r in rows)) if rows else set()
    head = [c for c in SUMMARY_COLUMNS if c in present or not rows]
    return head + sorted(present - set(SUMMARY_COLUMNS))


def _cell(value) -> str:
    if value is None:
        return ""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return repr(value) if math.isfinite(value) else str(value)
    return str(value)


def sweep_csv(rows: Sequence[dict]) -> str:
    """The rows as CSV text: a header of the summary's fields, one line per run.

    None (a goal never reached) is an empty cell, booleans are ``true``/``false``.
    """
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    cols = _columns(rows)
    writer.writerow(cols)
    for row in rows:
        writer.writerow([_cell(row.get(c)) for c in cols])
    return buf.getvalue()


def write_sweep_csv(rows: Sequence[dict], path: str | os.PathLike) -> None:
    """Write ``rows`` as CSV to ``path`` atomically (a temporary file, then a rename)."""
    if not rows:
        raise LQGObsError("no sweep rows to write")
    write_text_atomically(path, sweep_csv(rows))


def read_sweep_csv(path: str | os.PathLike) -> list[dict]:
    """Read a sweep CSV back into rows (numbers as float/int, ``true``/``false``, "" → None)."""

    def parse(text: str):
        if text == "":
            return None
        if text in ("true", "false"):
            return text == "true"
        for kind in (int, float):
            try:
                return kind(text)
            except ValueError:
                pass
        return text

    with open(path, newline="") as handle:
        return [{k: parse(v) for k, v in row.items()} for row in csv.DictReader(handle)]


def sweep_statistics(rows: Sequence[dict]) -> dict:
    """Condense sweep rows into one dict.

    Keys: ``runs``; ``collisions`` (count) and ``collision_seeds``; ``goal_rate`` (fraction
    reached); ``time_to_goal_s`` (median over reached runs, None if none); ``blocked_cycles``
    (``total``, ``mean``, ``max``) and ``runs_with_blocked_cycles``; ``min_clearance_m``: the
    distribution of each run's minimum clearance (``min``, ``p5``, ``median``, ``p95``,
    ``max``, m); ``selector_ms_p95_max``. Fault counts (columns ending ``_samples``,
    ``_cycles`` or ``_frames``, other than the above) are totalled under ``faults``.
    """
    if not rows:
        raise LQGObsError("no sweep rows: run at least one seed")
    clear = np.array([float(r["min_clearance_m"]) for r in rows])
    blocked = np.array([int(r["blocked_cycles"]) for r in rows])
    reached = [r for r in rows if r["reached_goal"]]
    times = [float(r["time_to_goal_s"]) for r in reached if r.get("time_to_goal_s") is not None]
    p95 = [float(r["selector_ms_p95"]) for r in rows if r.get("selector_ms_p95") is not None]
    stats = {
        "runs": len(rows),
        "collisions": int(sum(bool(r["collided"]) for r in rows)),
        "collision_seeds": [int(r["seed"]) for r in rows if r["collided"]],
        "goal_rate": len(reached) / len(rows),
        "time_to_goal_s": float(np.median(times)) if times else None,
        "blocked_cycles": {
            "total": int(blocked.sum()),
            "mean": float(blocked.mean()),
            "max": int(blocked.max()),
        },
        "runs_with_blocked_cycles": int(np.count_nonzero(blocked)),
        "min_clearance_m": {
            "min": float(clear.min()),
            "p5": float(np.percentile(clear, 5)),
            "median": float(np.median(clear)),
            "p95": float(np.percentile(clear, 95)),
            "max": float(clear.max()),
        },
        "selector_ms_p95_max": max(p95) if p95 else None,
    }
    fault_cols = sorted(
        c
        for c in set().union(*(r.keys() for r in rows))
        if c not in SUMMARY_COLUMNS and c.endswith(("_samples", "_cycles", "_frames"))
    )
    if fault_cols:
        stats["faults"] = {c: int(sum(int(r.get(c) or 0) for r in rows)) for c in fault_cols}
    return stats


def format_statistics(stats: dict) -> str:
    """A one-paragraph human summary of ``sweep_statistics`` (printed by ``lqgobs sweep``)."""
    c = stats["min_clearance_m"]
    b = stats["blocked_cycles"]
    return (
        f"{stats['runs']} runs: {stats['collisions']} collided, goal reached in "
        f"{100 * stats['goal_rate']:.0f} %; blocked cycles {b['total']} in total "
        f"({stats['runs_with_blocked_cycles']} runs, max {b['max']}); min clearance (m) "
        f"min {c['min']:.3f}, p5 {c['p5']:.3f}, median {c['median']:.3f}, max {c['max']:.3f}"
    )
