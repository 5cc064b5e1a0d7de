"""Seeded Monte Carlo sweeps of a scenario: one simulated run per seed, serial or in parallel.

``sweep`` runs ``simulate.run_scenario`` once per seed (in this process, in a pool of local
processes or on a Dask cluster, through ``parallel.map_seeds``) and returns one row per run
(the run summary's fields as columns), in seed order. Given ``out`` it writes each row to a CSV
as it finishes (``parallel.RowWriter``: a plain CSV, its provenance, the scenario and the run
settings, in the sidecar ``meta_path(out)``) and, at the end, rewrites the file in seed order;
``resume=True`` skips the seeds a killed sweep already wrote. Rows do not depend on the engine
or the number of workers, except the wall-clock columns ``TIMING_COLUMNS``.
``sweep_statistics`` condenses the rows, with exact binomial (Clopper–Pearson) bounds on the
collision and goal rates, and ``benchmark_sweep`` times the engines. ``lqgobs sweep SCENARIO
--seeds N --out FILE.csv`` wraps them.
"""

from __future__ import annotations

import csv
import dataclasses
import io
import json
import math
import multiprocessing
import os
import time
from collections.abc import Iterable, Sequence
from pathlib import Path

import numpy as np

from ..core.selection.policy import PolicyMemo
from ..errors import LQGObsError
from ..files import naming_file, refuse_special_file, to_strict_json, write_text_atomically
from ..scenario import Scenario
from .parallel import (
    SIGNATURE_PREFIX,
    RowWriter,
    check_seeds,
    csv_header,
    format_cell,
    make_signature,
    map_seeds,
    parse_cell,
    read_completed_groups,
    start_method,
    stop_if_orphaned,
)
from .statistics import clopper_pearson, upper_bound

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
    "first_arrival_s",
    "left_goal_count",
    "cycles",
    "blocked_cycles",
    "selector_ms_median",
    "selector_ms_p95",
)

#: Columns that measure wall-clock time, so differ between two runs of one seed (machine load):
#: the selector's timings and the count of cycles whose computation overran the period (the
#: simulated loop does not wait for it, ``systems.selector``). Every other column is exact.
TIMING_COLUMNS = ("selector_ms_median", "selector_ms_p95", "overrun_cycles")

#: The ``format`` of a sweep's provenance file (``meta_path``).
META_FORMAT = "lqgobs-sweep-meta/1"

#: Confidence of the intervals in ``sweep_statistics``.
CONFIDENCE = 0.95


def _plain(value, where: str):
    """``value`` as JSON-ready plain data: dataclasses as dicts (with their type), arrays as
    lists. Used to sign a sweep's CSV with everything that decides its rows."""
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        out = {"type": type(value).__name__}
        for f in dataclasses.fields(value):
            if f.compare:
                out[f.name] = _plain(getattr(value, f.name), f"{where}.{f.name}")
        return out
    if isinstance(value, np.ndarray):
        return _plain(value.tolist(), where)
    if isinstance(value, (list, tuple)):
        return [_plain(v, where) for v in value]
    if isinstance(value, dict):
        return {str(k): _plain(v, f"{where}.{k}") for k, v in value.items()}
    if isinstance(value, np.generic):
        return value.item()
    if value is None or isinstance(value, (bool, int, float, str)):
        return value
    raise LQGObsError(f"{where} must be plain data for a sweep, got {type(value).__name__}")


def sweep_signature(scenario: Scenario, run_kwargs: dict | None = None) -> dict:
    """The signature of a sweep's CSV (``parallel.make_signature``): the scenario's name and a
    hash of its every field (robot, obstacles, path, p, bound, noise, duration, ...) and of the
    run options. Not the seeds, engine or workers, which do not change a row."""
    settings = {
        "scenario": _plain(scenario, "scenario"),
        "run": _plain(dict(run_kwargs or {}), "run option"),
    }
    return make_signature(scenario.name, settings)


class SweepTask:
    """``task(seed) -> row``: one run of ``scenario`` (a summary dict, ``simulate.summarise``).

    Picklable as plain data (the Scenario and the run options; no Drake object), so a worker
    process builds its own diagram. The task holds one robot model (``Scenario.robot_model``)
    and, for one robot, one selector memo (``core.selection.policy.PolicyMemo``: the LQG-Obstacles
    of the robot's loop cells), and shares them, with their caches (gains, prediction tables,
    LQG-Obstacles), between the seeds it runs: shared ones give the same rows as fresh ones. A
    pickled task carries neither; the sweep sends seeds to workers in chunks (``SweepChunks``),
    so each unpickled task keeps them across the seeds of its chunk.
    """

    def __init__(self, scenario: Scenario, run_kwargs: dict | None = None):
        if not isinstance(scenario, Scenario):
            raise LQGObsError(f"sweep needs a Scenario, got {type(scenario).__name__}")
        self.scenario = scenario
        self.run_kwargs = dict(run_kwargs or {})
        if "robot" in self.run_kwargs:
            raise LQGObsError("a sweep builds its own robot model: do not pass robot=")
        self._robot = None
        self._memo = None

    def __call__(self, seed: int) -> dict:
        return self.rows(seed)[0]

    def rows(self, seed: int) -> list[dict]:
        """The rows of one run: its summary, or for several robots one row per robot
        (``team_rows``)."""
        from ..simulate import run_scenario

        if self._robot is None:
            self._robot = self.scenario.robot_model()
            self._memo = PolicyMemo() if len(self.scenario.robots) == 1 else None
        result = run_scenario(
            self.scenario, seed=seed, robot=self._robot, memo=self._memo, **self.run_kwargs
        )
        if "robots" in result.summary:
            return [normalised_row(row) for row in team_rows(result)]
        return [normalised_row(result.summary)]

    def __getstate__(self):
        return {
            "scenario": self.scenario,
            "run_kwargs": self.run_kwargs,
            "_robot": None,
            "_memo": None,
        }


#: Fields of a team run's summary repeated in each of its robots' rows (``team_rows``).
TEAM_COLUMNS = ("robot_robot_collisions", "min_robot_distance_m")


def team_rows(result) -> list[dict]:
    """One row per robot of a team run (``simulate.RunResult.members``): the robot's own
    one-robot summary with a ``robot`` column, ``collided`` counting its collisions with the
    other robots too, and the run's ``TEAM_COLUMNS``."""
    team = result.summary
    rows = []
    for member, entry in zip(result.members, team["robots"], strict=True):
        row = {k: v for k, v in member.summary.items() if k != "robot"}
        row["robot"] = entry["name"]
        row["collided"] = entry["collided"]
        row.update({k: team[k] for k in TEAM_COLUMNS})
        rows.append(row)
    return rows


class SweepChunks:
    """``chunks(i) -> {"seed": i, "rows": [...]}``: the rows of the seeds of chunk ``i``, run
    by one ``SweepTask`` (one robot model for the chunk). ``chunks`` is a list of seed lists."""

    def __init__(
        self, task: SweepTask, chunks: Sequence[Sequence[int]], *, parent: int | None = None
    ):
        self.task = task
        self.chunks = [list(c) for c in chunks]
        #: pid of the process that started a local pool (``parallel.stop_if_orphaned``).
        self.parent = parent

    def __call__(self, index: int) -> dict:
        rows = []
        for seed in self.chunks[index]:
            stop_if_orphaned(self.parent)
            rows.extend(self.task.rows(seed))
        return {"seed": int(index), "rows": rows}


#: Most seeds in one chunk: a chunk's rows reach the CSV when the whole chunk is done, so a
#: sweep stopped part way loses at most this many runs per worker (and a chunk still shares
#: one robot model among its runs).
MAX_CHUNK_SEEDS = 16


def chunk_seeds(seeds: Sequence[int], workers: int) -> list[list[int]]:
    """``seeds`` split into consecutive chunks, about four per worker and at most
    ``MAX_CHUNK_SEEDS`` seeds (at least one)."""
    size = max(1, math.ceil(len(seeds) / max(1, 4 * int(workers))))
    size = min(size, MAX_CHUNK_SEEDS)
    return [list(seeds[i : i + size]) for i in range(0, len(seeds), size)]


def normalised_row(row: dict) -> dict:
    """``row`` with every cell as it reads back from a CSV (``parse_cell(format_cell(v))``):
    Python ints, floats, bools, None and str, so fresh and resumed rows compare equal."""
    return {str(k): parse_cell(format_cell(v)) for k, v in row.items()}


def preload_workers() -> None:
    """Let the forkserver import the simulation once, so pool workers start in ~0.02 s
    (``parallel`` module docstring); no effect once the forkserver runs."""
    if start_method() == "forkserver":
        multiprocessing.set_forkserver_preload(["lqgobs_drake.simulate", __name__])


def sweep(
    scenario: Scenario,
    *,
    seeds: int | Iterable[int],
    noise_scale: float | None = None,
    progress: bool = True,
    engine: str = "serial",
    workers: int | None = None,
    scheduler: str | None = None,
    out: str | os.PathLike | None = None,
    resume: bool = False,
    **run_kwargs,
) -> list[dict]:
    """Simulate ``scenario`` once per seed; returns one summary dict per run, in seed order.

    ``seeds``: a count N (seeds 0..N−1) or distinct non-negative integers. ``noise_scale``
    overrides the scenario's (design and simulation alike). ``progress`` shows a tqdm bar
    (one step per run) on stderr. ``engine``, ``workers``, ``scheduler``: as for
    ``parallel.map_seeds`` ("serial", "process": a local pool of ``workers`` processes, default
    all cores; "dask": an embedded LocalCluster or the cluster at ``scheduler``). ``out``: a CSV
    written row by row as runs finish (signed by ``sweep_signature``), then rewritten in seed
    order with every row it holds. The CSV is plain (a header and one line per row); its
    provenance, the signature, is in the sidecar ``meta_path(out)`` (strict JSON). ``resume``:
    keep the rows already in ``out`` (its signature must match) and run only the missing seeds
    (a run of several robots is kept only with every robot's row, ``_resumed_rows``); without
    it an existing ``out`` is overwritten (``lqgobs sweep`` refuses that unless ``--force``).
    An ``out`` or sidecar that is a symbolic link or a special file is refused.
    ``run_kwargs`` go to ``simulate.run_scenario`` (plain data: they are sent to the workers).

    Its length is its keywords and their description: the steps are the helpers it calls.
    """
    from tqdm import tqdm

    seed_list = check_seeds(seeds)
    if not isinstance(scenario, Scenario):
        raise LQGObsError(f"sweep needs a Scenario, got {type(scenario).__name__}")
    if resume and out is None:
        raise LQGObsError("resume needs an output CSV (out=) to resume from")
    if out is not None:
        refuse_special_file(out)
        refuse_special_file(meta_path(out))
    scenario = scenario.with_overrides(noise_scale=noise_scale)
    task = SweepTask(scenario, run_kwargs)
    signature = sweep_signature(scenario, run_kwargs) if out is not None else None
    done = _resumed_rows(scenario, out, signature) if resume else {}
    todo = [s for s in seed_list if s not in done]
    if engine == "process":
        preload_workers()
    fresh: dict[int, list[dict]] = {}
    writer: list[RowWriter] = []  # opened at the first row: a sweep that fails to start
    bar = tqdm(  # leaves an existing file alone
        total=len(seed_list),
        initial=len(seed_list) - len(todo),
        desc=f"sweep {scenario.name}",
        unit="run",
        leave=False,
        disable=(not progress) or None,
    )

    def on_row(row: dict) -> None:
        fresh.setdefault(int(row["seed"]), []).append(row)
        if out is not None:
            if not writer:
                # Continuing a file: its header decides the column order.
                columns = None if resume and os.path.exists(out) else _columns([row])
                write_meta(out, signature)
                writer.append(RowWriter(out, columns=columns, append=resume))
            try:
                writer[0].write(row)
            except OSError as exc:  # a full disk: name the file
                raise naming_file(exc, out) from exc
        if len(fresh[int(row["seed"])]) == 1:
            bar.update(1)
        collisions = sum(any(r["collided"] for r in rs) for rs in fresh.values())
        bar.set_postfix(collisions=collisions, refresh=False)

    try:
        if todo:
            count = workers or os.cpu_count() or 1
            chunks = chunk_seeds(todo, 1 if engine == "serial" else count)
            map_seeds(
                SweepChunks(task, chunks, parent=os.getpid() if engine == "process" else None),
                range(len(chunks)),
                workers=workers,
                engine=engine,
                scheduler=scheduler,
                on_row=lambda chunk: [on_row(row) for row in chunk["rows"]],
            )
    finally:
        bar.close()
        for w in writer:
            w.close()
    every = {**done, **fresh}
    if out is not None:
        _write_with_meta(out, signature, [row for s in sorted(every) for row in every[s]])
    return [row for s in seed_list for row in every[s]]


def meta_path(out: str | os.PathLike) -> Path:
    """The provenance file of the sweep CSV ``out``: ``runs.csv`` → ``runs.meta.json``."""
    out = Path(out)
    return out.with_name(f"{out.stem}.meta.json")


def write_meta(out: str | os.PathLike, signature: dict) -> Path:
    """Write the provenance of the sweep CSV ``out`` (``meta_path``): strict JSON
    ``{"format": META_FORMAT, "csv": its file name, "signature": sweep_signature}``."""
    meta = {"format": META_FORMAT, "csv": Path(out).name, "signature": signature}
    return write_text_atomically(meta_path(out), to_strict_json(meta))


def read_meta_signature(out: str | os.PathLike) -> dict | None:
    """The signature in the provenance file of the sweep CSV ``out`` (None: no such file)."""
    meta = meta_path(out)
    if not meta.exists():
        return None
    try:
        data = json.loads(meta.read_text(encoding="utf-8"))
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise LQGObsError(f"{os.fspath(meta)}: not a sweep's provenance file ({exc})") from None
    if not isinstance(data, dict) or data.get("format") != META_FORMAT:
        raise LQGObsError(f"{os.fspath(meta)}: not a sweep's provenance file ({META_FORMAT})")
    return data.get("signature")


def _resumed_groups(out, signature: dict) -> dict[int, list[dict]]:
    """The rows of the sweep CSV ``out`` by seed, after checking its provenance against
    ``signature``. A CSV signed on its first line (``# lqgobs-sweep``, read for old files) is
    rewritten plain, with its provenance file."""
    if not os.path.exists(out):
        return {}
    found = read_meta_signature(out)
    if found is not None:
        if found != signature:
            raise LQGObsError(
                f"{os.fspath(out)} belongs to another scenario/settings: its signature "
                f"({meta_path(out).name}) is {json.dumps(found, sort_keys=True)}, this sweep's "
                f"is {json.dumps(signature, sort_keys=True)}; choose another --out file or "
                "delete it"
            )
        return read_completed_groups(out, None)
    with open(out, encoding="utf-8", errors="replace") as handle:
        signed = handle.readline().startswith(SIGNATURE_PREFIX)
    if not signed:
        if csv_header(out) is None:
            return {}  # empty: nothing to keep
        raise LQGObsError(
            f"{os.fspath(out)} has no provenance file {meta_path(out).name!r}: nothing tells "
            "which scenario and settings wrote it; choose another --out file or delete it"
        )
    groups = read_completed_groups(out, signature)
    rows = [row for seed in sorted(groups) for row in groups[seed]]
    _write_with_meta(out, signature, rows, columns=csv_header(out))
    return groups


def _resumed_rows(scenario: Scenario, out, signature: dict) -> dict[int, list[dict]]:
    """The finished runs of a sweep's CSV ``out``, by seed: their rows (one per robot).

    A run of several robots writes its rows one line at a time, so a kill can leave a seed with
    only some of its robots: such a seed counts as not run, and the file is rewritten without
    it (atomically, keeping its columns) before the sweep appends to it again.
    """
    groups = _resumed_groups(out, signature)
    if len(scenario.robots) == 1:
        for seed, rows in groups.items():
            if any(row != rows[0] for row in rows[1:]):
                raise LQGObsError(
                    f"{os.fspath(out)}: seed {seed} appears twice with different rows"
                )
        return {seed: rows[:1] for seed, rows in groups.items()}
    names = sorted(entry.name for entry in scenario.robots)
    for seed, rows in groups.items():
        found = sorted(str(row.get("robot")) for row in rows)
        if len(rows) > len(names) or len(set(found)) != len(found):
            raise LQGObsError(f"{os.fspath(out)}: seed {seed} has a robot's row twice: {found}")
        if not set(found) <= set(names):
            raise LQGObsError(
                f"{os.fspath(out)}: seed {seed} has rows of robots {found}, this scenario's "
                f"robots are {names}"
            )
    done = {seed: rows for seed, rows in groups.items() if len(rows) == len(names)}
    if len(done) < len(groups):
        kept = [row for seed in sorted(done) for row in done[seed]]
        _write_with_meta(out, signature, kept, columns=csv_header(out))
    return done


def _write_with_meta(out, signature: dict, rows: Sequence[dict], columns=None) -> None:
    """Write ``rows`` to the sweep CSV ``out`` atomically, a plain CSV, and its provenance
    file (``write_meta``; ``columns``: the header to keep, default ``sweep_csv``'s)."""
    write_meta(out, signature)
    write_text_atomically(out, sweep_csv(rows, columns=columns))


def _columns(rows: Sequence[dict]) -> list[str]:
    present = set().union(*(r.keys() for r in rows)) if rows else set()
    head = [c for c in SUMMARY_COLUMNS if c in present or not rows]
    if "robot" in present:  # a team's rows: the robot after the seed
        head.insert(head.index("seed") + 1, "robot")
    return head + sorted(present - set(head))


def sweep_csv(rows: Sequence[dict], *, columns: Sequence[str] | None = None) -> str:
    """The rows as CSV text: a header of the summary's fields (or ``columns``), one line per
    run.

    None (a goal never reached) is an empty cell, booleans are ``true``/``false``, floats by
    ``repr`` (``parallel.format_cell``).
    """
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    cols = _columns(rows) if columns is None else list(columns)
    writer.writerow(cols)
    for row in rows:
        writer.writerow([format_cell(row.get(c)) for c in cols])
    return buf.getvalue()


def write_sweep_csv(rows: Sequence[dict], path: str | os.PathLike) -> None:
    """Write ``rows`` as CSV to ``path`` atomically (a temporary file, then a rename)."""
    if not rows:
        raise LQGObsError("no sweep rows to write")
    write_text_atomically(path, sweep_csv(rows))


def read_sweep_csv(path: str | os.PathLike) -> list[dict]:
    """Read a sweep CSV back into rows (cells by ``parallel.parse_cell``: numbers, ``true``/
    ``false``, "" → None); a first ``# lqgobs-sweep`` signature line (of an old file) is
    skipped."""
    with open(path, newline="", encoding="utf-8") as handle:
        text = handle.read()
    if text.startswith(SIGNATURE_PREFIX):
        text = text.split("\n", 1)[1] if "\n" in text else ""
    return [{k: parse_cell(v) for k, v in row.items()} for row in csv.DictReader(io.StringIO(text))]


def strip_timing(rows: Iterable[dict]) -> list[dict]:
    """The rows without ``TIMING_COLUMNS`` (the columns two runs of one seed may differ in)."""
    return [{k: v for k, v in r.items() if k not in TIMING_COLUMNS} for r in rows]


def sweep_statistics(rows: Sequence[dict], confidence: float = CONFIDENCE) -> dict:
    """Condense sweep rows into one dict (strict-JSON ready).

    Keys: ``runs``; ``collisions`` (count), ``collision_seeds``, ``collision_rate`` (k/n),
    ``collision_rate_upper95`` (one-sided exact Clopper–Pearson upper bound at
    ``confidence``: with 0 of n it is 1 − 0.05^(1/n) ≈ 3/n) and ``collision_rate_interval95``
    (two-sided exact, [lo, hi]); ``goal_rate`` (fraction of runs that reached the goal: at it
    at their end, ``simulate.summarise``) and ``goal_rate_interval95``; ``time_to_goal_s``
    (median over reached runs of the final arrival, None if none); ``blocked_cycles``
    (``total``, ``mean``, ``max``) and ``runs_with_blocked_cycles``; ``min_clearance_m``: the
    distribution of each run's minimum clearance (``min``, ``p5``, ``median``, ``p95``,
    ``max``, m); ``selector_ms_p95_max``; ``infeasible_cycles`` (total), when the rows have
    it (``simulate.infeasible_cycles``: not a fault). Fault counts (columns ending ``_samples``,
    ``_cycles`` or ``_frames``, other than the above) are totalled under ``faults``.
    The runs are taken as independent Bernoulli trials of the scenario (one seed each).

    A team's rows (one per robot, with a ``robot`` column) are first merged into one run per
    seed (``team_runs``): its robots are not independent trials of anything, so a run
    collided when any robot did (with an obstacle or another robot) and reached its goal when
    every robot did; ``robot_runs`` counts the rows and ``min_robot_distance_m`` gives the
    distribution of each run's closest robots. A clearance that is +∞ (a world without
    obstacles) is left out of the clearance distribution (all None when every one is).
    ``limit_extremes`` (one robot's rows that report them): ``limit_extremes(rows)``.
    ``limits`` (rows that report it): ``"on"`` when every run's robot had limits, ``"off"``
    when none had, ``"mixed"`` otherwise.
    """
    if not rows:
        raise LQGObsError("no sweep rows: run at least one seed")
    team = any(r.get("robot") not in (None, "") for r in rows)
    robot_runs = len(rows)
    if team:
        rows = team_runs(rows)
    stats = _run_statistics(rows, confidence)
    flag = limits_flag(rows)
    if flag is not None:
        stats["limits"] = flag
    if team:
        stats["robot_runs"] = robot_runs
        stats["min_robot_distance_m"] = _distribution(
            [float(r["min_robot_distance_m"]) for r in rows]
        )
    else:
        extremes = limit_extremes(rows)
        if extremes:
            stats["limit_extremes"] = extremes
    return stats


def limits_flag(rows) -> str | None:
    """Whether the robots of ``rows`` had their limits: ``"on"`` when every row that reports
    ``limits`` says so, ``"off"`` when none, ``"mixed"`` otherwise; None when no row reports
    it."""
    flags = {_flag(r["limits"]) for r in rows if r.get("limits") not in (None, "")}
    if not flags:
        return None
    return flags.pop() if len(flags) == 1 else "mixed"


def _flag(value) -> str:
    """A row's ``limits`` (a bool, or the CSV's ``true``/``false``) as ``"on"`` or ``"off"``."""
    on = value is True or (isinstance(value, str) and value.lower() == "true")
    return "on" if on else "off"


#: The rows' input and state extremes that ``limit_extremes`` condenses, each with how: the
#: least or the largest over the runs.
LIMIT_EXTREMES = (
    ("min_commanded_thrust", min),
    ("min_applied_thrust", min),
    ("min_rotor_force", min),
    ("max_commanded_thrust", max),
    ("max_tilt_rad", max),
    ("max_body_rate", max),
    ("max_applied_acceleration", max),
    ("max_speed_mps", max),
)


def limit_extremes(rows: Sequence[dict]) -> dict:
    """The least or largest over ``rows`` (one run each) of every ``LIMIT_EXTREMES`` column
    the rows report (forces in N, tilt in rad, body rates in rad/s, accelerations in m/s²,
    speeds in m/s);
    empty when none does."""
    out = {}
    for key, pick in LIMIT_EXTREMES:
        values = [float(r[key]) for r in rows if r.get(key) not in (None, "")]
        if values:
            out[key] = pick(values)
    return out


def team_runs(rows: Sequence[dict]) -> list[dict]:
    """One row per seed from a team's rows (one per robot): ``collided`` when a robot
    collided or ``robot_robot_collisions`` > 0; ``reached_goal`` when every robot reached its
    goal, then ``time_to_goal_s`` the last robot's; ``min_clearance_m`` and
    ``min_robot_distance_m`` the least; ``blocked_cycles`` and the fault counts summed;
    ``selector_ms_p95`` the largest. In the order of the seeds' first rows."""
    by_seed: dict = {}
    for r in rows:
        by_seed.setdefault(int(r["seed"]), []).append(r)
    out = []
    for seed, group in by_seed.items():
        reached = all(bool(r["reached_goal"]) for r in group)
        times = [r.get("time_to_goal_s") for r in group]
        p95 = [float(r["selector_ms_p95"]) for r in group if r.get("selector_ms_p95") is not None]
        run = {
            "seed": seed,
            "collided": any(bool(r["collided"]) for r in group)
            or any(int(r.get("robot_robot_collisions") or 0) > 0 for r in group),
            "reached_goal": reached,
            "time_to_goal_s": max(float(t) for t in times)
            if reached and None not in times
            else None,
            "min_clearance_m": min(float(r["min_clearance_m"]) for r in group),
            "min_robot_distance_m": min(float(r["min_robot_distance_m"]) for r in group),
            "blocked_cycles": sum(int(r["blocked_cycles"]) for r in group),
            "selector_ms_p95": max(p95) if p95 else None,
        }
        for c in set().union(*(r.keys() for r in group)):
            if (
                c not in run
                and c not in SUMMARY_COLUMNS
                and c.endswith(("_samples", "_cycles", "_frames"))
            ):
                run[c] = sum(int(r.get(c) or 0) for r in group)
        out.append(run)
    return out


def _distribution(values) -> dict:
    """``min``, ``p5``, ``median``, ``p95``, ``max`` of the finite ``values`` (None each when
    there are none: a clearance of +∞ is a world without obstacles)."""
    v = np.array([x for x in values if np.isfinite(x)], dtype=float)
    if v.size == 0:
        return dict.fromkeys(("min", "p5", "median", "p95", "max"))
    return {
        "min": float(v.min()),
        "p5": float(np.percentile(v, 5)),
        "median": float(np.median(v)),
        "p95": float(np.percentile(v, 95)),
        "max": float(v.max()),
    }


def _run_statistics(rows: Sequence[dict], confidence: float) -> dict:
    """``sweep_statistics`` of rows that are each one run."""
    n = len(rows)
    blocked = np.array([int(r["blocked_cycles"]) for r in rows])
    reached = [r for r in rows if r["reached_goal"]]
    times = [float(r["time_to_goal_s"]) for r in reached if r.get("time_to_goal_s") is not None]
    p95 = [float(r["selector_ms_p95"]) for r in rows if r.get("selector_ms_p95") is not None]
    collisions = int(sum(bool(r["collided"]) for r in rows))
    stats = {
        "runs": n,
        "collisions": collisions,
        "collision_seeds": [int(r["seed"]) for r in rows if r["collided"]],
        "collision_rate": collisions / n,
        "collision_rate_upper95": upper_bound(collisions, n, confidence),
        "collision_rate_interval95": list(clopper_pearson(collisions, n, confidence)),
        "goal_rate": len(reached) / n,
        "goal_rate_interval95": list(clopper_pearson(len(reached), n, confidence)),
        "confidence": float(confidence),
        "time_to_goal_s": float(np.median(times)) if times else None,
        "blocked_cycles": {
            "total": int(blocked.sum()),
            "mean": float(blocked.mean()),
            "max": int(blocked.max()),
        },
        "runs_with_blocked_cycles": int(np.count_nonzero(blocked)),
        "min_clearance_m": _distribution(float(r["min_clearance_m"]) for r in rows),
        "selector_ms_p95_max": max(p95) if p95 else None,
    }
    columns = set().union(*(r.keys() for r in rows))
    if "infeasible_cycles" in columns:  # an MPC peer's fallback cycles (analysis.compare)
        stats["infeasible_cycles"] = int(sum(int(r.get("infeasible_cycles") or 0) for r in rows))
    fault_cols = sorted(
        c
        for c in columns - {"infeasible_cycles", "softened_cycles"}  # the MPC's, not faults
        if c not in SUMMARY_COLUMNS and c.endswith(("_samples", "_cycles", "_frames"))
    )
    if fault_cols:
        stats["faults"] = {c: int(sum(int(r.get(c) or 0) for r in rows)) for c in fault_cols}
    return stats


def _percent(fraction: float, rounding=round) -> str:
    """``fraction`` in per cent to one decimal (``rounding``: ``math.floor`` for a lower
    bound, ``math.ceil`` for an upper one, so that the printed interval contains the exact
    one), without a trailing ``.0``: 0.99632 → ``99.6`` (floor), 1.0 → ``100``."""
    tenths = rounding(round(1000.0 * float(fraction), 9))
    return f"{tenths / 10:.1f}".removesuffix(".0")


def _format_distribution(label: str, c: dict) -> str:
    """``label (m) min …, p5 …, median …, max …``, or ``label: none`` (no finite value)."""
    if c["min"] is None:
        return f"{label}: none (no obstacle)"
    return (
        f"{label} (m) min {c['min']:.3f}, p5 {c['p5']:.3f}, median {c['median']:.3f}, "
        f"max {c['max']:.3f}"
    )


def format_statistics(stats: dict) -> str:
    """A one-paragraph human summary of ``sweep_statistics`` (printed by ``lqgobs sweep``);
    ``wall_time_s``, ``workers`` and ``engine``, when the caller added them, end it."""
    c = stats["min_clearance_m"]
    b = stats["blocked_cycles"]
    text = f"{stats['runs']} runs: {stats['collisions']} collided"
    if "collision_rate_upper95" in stats:
        text += (
            f" (rate {stats['collision_rate']:.3g}, <= {stats['collision_rate_upper95']:.3g} "
            "at 95 %)"
        )
    text += f", goal reached in {_percent(stats['goal_rate'])} %"
    if "goal_rate_interval95" in stats:
        lo, hi = stats["goal_rate_interval95"]
        text += f" (95 % interval {_percent(lo, math.floor)}-{_percent(hi, math.ceil)} %)"
    text += (
        f"; blocked cycles {b['total']} in total "
        f"({stats['runs_with_blocked_cycles']} runs, max {b['max']}); "
        + _format_distribution("min clearance", c)
    )
    if "min_robot_distance_m" in stats:
        text += f"; {stats['robot_runs']} robot runs, " + _format_distribution(
            "closest robots", stats["min_robot_distance_m"]
        )
    faults = {k: v for k, v in stats.get("faults", {}).items() if v}
    if faults:
        text += "; faults " + ", ".join(f"{k} {v}" for k, v in faults.items())
    if stats.get("wall_time_s") is not None:
        text += f"; {stats['wall_time_s']:.1f} s wall"
        if stats.get("workers") is not None:
            text += f" on {stats['workers']} worker(s)"
        if stats.get("engine"):
            text += f" ({stats['engine']})"
    return text


def benchmark_sweep(
    scenario: Scenario,
    *,
    seeds: int | Iterable[int] = 20,
    workers_list: Sequence[int] = (1, 2),
    engines: Sequence[str] = ("process", "dask"),
    repeats: int = 1,
    **run_kwargs,
) -> dict:
    """Sweep throughput of each engine with each worker count, in this one process.

    Returns ``{scenario, runs, repeats, cpu_count, load_average, results: [{engine, workers,
    wall_s, wall_s_all, runs_per_s, speedup}], rows_identical}``. ``wall_s`` is the median over
    ``repeats`` of the whole ``sweep`` call (pool or cluster start included; the repeats
    interleave the configurations, so a change of machine load hits them alike);
    ``speedup`` is ``runs_per_s`` over that of the same engine's first worker count (a
    "serial" engine runs with 1 worker only). ``load_average``: the 1-min load before and
    after (a loaded machine lowers every speedup). ``rows_identical``: every configuration
    gave the same rows, ``TIMING_COLUMNS`` aside.
    """
    seed_list = check_seeds(seeds)
    if isinstance(repeats, bool) or not isinstance(repeats, int) or repeats < 1:
        raise LQGObsError(f"repeats must be an integer >= 1, got {repeats!r}")
    configs = [
        (engine, workers)
        for engine in engines
        for workers in ([1] if engine == "serial" else list(workers_list))
    ]
    load_before = os.getloadavg()[0] if hasattr(os, "getloadavg") else None
    walls: dict[tuple[str, int], list[float]] = {c: [] for c in configs}
    reference_rows = None
    identical = True
    for _ in range(repeats):
        for engine, workers in configs:
            start = time.perf_counter()
            rows = sweep(
                scenario,
                seeds=seed_list,
                progress=False,
                engine=engine,
                workers=workers,
                **run_kwargs,
            )
            walls[(engine, workers)].append(time.perf_counter() - start)
            stripped = strip_timing(rows)
            if reference_rows is None:
                reference_rows = stripped
            identical = identical and stripped == reference_rows
    results = []
    base: dict[str, float] = {}
    for engine, workers in configs:
        wall = float(np.median(walls[(engine, workers)]))
        rate = len(seed_list) / wall
        base.setdefault(engine, rate)
        results.append(
            {
                "engine": engine,
                "workers": workers,
                "wall_s": wall,
                "wall_s_all": walls[(engine, workers)],
                "runs_per_s": rate,
                "speedup": rate / base[engine],
            }
        )
    return {
        "scenario": scenario.name,
        "runs": len(seed_list),
        "repeats": repeats,
        "cpu_count": os.cpu_count(),
        "load_average": [load_before, os.getloadavg()[0] if load_before is not None else None],
        "results": results,
        "rows_identical": identical,
    }
