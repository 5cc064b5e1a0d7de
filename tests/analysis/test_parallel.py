"""Seed-parallel map (analysis.parallel.map_seeds) and the resumable row-by-row CSV.

Tasks are top-level so that worker processes can unpickle them (they import this module).
"""

import math
import os
import sys
import threading
from pathlib import Path

import numpy as np
import pytest

from lqgobs_drake.analysis import parallel
from lqgobs_drake.analysis.parallel import (
    RowWriter,
    format_cell,
    make_signature,
    map_seeds,
    parse_cell,
    read_completed,
)
from lqgobs_drake.errors import LQGObsError

SEEDS = [3, 0, 7, 1, 12, 5]
SIG = make_signature("disc", {"noise_scale": 1.0, "p": 0.01})


def toy_task(seed: int) -> dict:
    """A cheap deterministic row: statistics of 1000 seeded normal draws."""
    x = np.random.default_rng(seed).standard_normal(1000)
    return {
        "seed": seed,
        "mean": float(x.mean()),
        "max": float(x.max()),
        "positive": bool(x[0] > 0),
        "nothing": None,
    }


def pid_task(seed: int) -> dict:
    """The worker process that ran the seed."""
    return {"seed": seed, "pid": os.getpid()}


def test_workers_are_replaced_after_their_quota_of_tasks(monkeypatch):
    """A pool runs at most ``TASKS_PER_WORKER`` tasks per worker, then a fresh pool takes the
    next ones, so whatever its runs leak (pydrake keeps every diagram with Python systems) dies
    with its processes. With a quota of 1 each seed has its own process; with 2 and 9 seeds on
    one worker, five processes run 2, 2, 2, 2 and 1 (the executor's own ``max_tasks_per_child``
    hangs there on Python 3.11: CPython bug gh-115634)."""
    assert parallel.TASKS_PER_WORKER == 8
    monkeypatch.setattr(parallel, "TASKS_PER_WORKER", 1)
    rows = map_seeds(pid_task, [4, 9, 2], workers=1)
    pids = [r["pid"] for r in rows]
    assert len(set(pids)) == 3 and os.getpid() not in pids
    monkeypatch.setattr(parallel, "TASKS_PER_WORKER", 2)
    out = {}
    run = threading.Thread(
        target=lambda: out.update(rows=map_seeds(pid_task, list(range(9)), workers=1)),
        daemon=True,
    )
    run.start()
    run.join(timeout=120)  # nine trivial tasks take seconds; a hung pool never returns
    assert not run.is_alive(), "the process pool hung"
    rows = out["rows"]
    assert [r["seed"] for r in rows] == list(range(9))
    pids = [r["pid"] for r in rows]
    assert [pids.count(p) for p in dict.fromkeys(pids)] == [2, 2, 2, 2, 1]


class CrashOnce:
    """Kills its own worker process (os._exit) the first time it sees a seed in ``crash_seeds``."""

    def __init__(self, marker_dir: str, *crash_seeds: int):
        self.marker_dir = marker_dir
        self.crash_seeds = crash_seeds

    def __call__(self, seed: int) -> dict:
        marker = Path(self.marker_dir) / f"crashed-{seed}"
        if seed in self.crash_seeds and not marker.exists():
            marker.touch()
            os._exit(1)
        return toy_task(seed)


class AlwaysCrash:
    """Kills its worker on every attempt at ``crash_seed``, counting attempts in marker files."""

    def __init__(self, marker_dir: str, crash_seed: int):
        self.marker_dir = marker_dir
        self.crash_seed = crash_seed

    def __call__(self, seed: int) -> dict:
        if seed == self.crash_seed:
            n = len(list(Path(self.marker_dir).glob("attempt-*")))
            (Path(self.marker_dir) / f"attempt-{n}").touch()
            os._exit(1)
        return toy_task(seed)


def failing_task(seed: int) -> dict:
    if seed == 7:
        raise ArithmeticError("seed 7 is unlucky")
    return toy_task(seed)


def drake_task(seed: int) -> dict:
    """Builds and evaluates a tiny Drake diagram in the worker; returns plain data."""
    from pydrake.systems.framework import DiagramBuilder
    from pydrake.systems.primitives import ConstantVectorSource

    builder = DiagramBuilder()
    source = builder.AddSystem(ConstantVectorSource([float(seed), 2.0 * seed]))
    builder.ExportOutput(source.get_output_port(0), "y")
    diagram = builder.Build()
    y = diagram.GetOutputPort("y").Eval(diagram.CreateDefaultContext())
    return {"seed": seed, "y0": float(y[0]), "y1": float(y[1]), "pid": os.getpid()}


# ---------------------------------------------------------------------------------- map_seeds


def test_serial_rows_are_in_seed_order():
    seen = []
    rows = map_seeds(toy_task, SEEDS, engine="serial", on_row=seen.append)
    assert rows == [toy_task(s) for s in SEEDS]
    assert [r["seed"] for r in seen] == SEEDS
    assert map_seeds(toy_task, 3, engine="serial") == [toy_task(s) for s in range(3)]


@pytest.mark.parametrize("engine", ["process", "dask"])
def test_parallel_engines_give_the_serial_rows_and_csv(engine, tmp_path):
    serial_csv, parallel_csv = tmp_path / "serial.csv", tmp_path / f"{engine}.csv"
    with RowWriter(serial_csv, signature=SIG) as w:
        serial = map_seeds(toy_task, SEEDS, engine="serial", on_row=w.write)
    seen = []
    with RowWriter(parallel_csv, signature=SIG) as w:
        rows = map_seeds(
            toy_task, SEEDS, engine=engine, workers=2, on_row=lambda r: (seen.append(r), w.write(r))
        )
    assert rows == serial
    assert rows[0]["mean"] == toy_task(3)["mean"]  # bit-identical floats
    assert sorted(r["seed"] for r in seen) == sorted(SEEDS)  # on_row once per seed
    # the CSV lines arrive in completion order; in seed order the files are byte-identical
    assert read_completed(parallel_csv, SIG) == read_completed(serial_csv, SIG)
    ordered = []
    for path in (serial_csv, parallel_csv):
        by_seed = read_completed(path, SIG)
        out = tmp_path / f"ordered-{path.name}"
        with RowWriter(out, signature=SIG) as w:
            for seed in SEEDS:
                w.write(by_seed[seed])
        ordered.append(out.read_bytes())
    assert ordered[0] == ordered[1]
    assert ordered[0] == serial_csv.read_bytes()


@pytest.mark.parametrize("engine", ["process", "dask"])
def test_seed_whose_worker_died_is_rerun(engine, tmp_path):
    seen = []
    task = CrashOnce(str(tmp_path), 7)
    rows = map_seeds(task, SEEDS, engine=engine, workers=2, on_row=seen.append)
    assert (tmp_path / "crashed-7").exists()  # it did die once
    assert rows == [toy_task(s) for s in SEEDS]
    assert sorted(r["seed"] for r in seen) == sorted(SEEDS)  # no seed reported twice


@pytest.mark.parametrize("engine", ["process", "dask"])
def test_worker_that_always_dies_gives_up_after_max_retries(engine, tmp_path):
    task = AlwaysCrash(str(tmp_path), crash_seed=1)
    with pytest.raises(
        LQGObsError, match=r"seed\(s\) \[1\] on each of 2 attempt\(s\) \(max_retries=1\)"
    ):
        map_seeds(task, [0, 1, 2], engine=engine, workers=1, max_retries=1)
    assert len(list(tmp_path.glob("attempt-*"))) == 2


def test_only_seeds_that_had_started_are_charged(tmp_path):
    # One worker: when seed 1 kills it, seed 2 is queued but has not started, so it is rerun
    # free; its own death later is its first, within max_retries=1.
    task = CrashOnce(str(tmp_path), 1, 2)
    rows = map_seeds(task, [0, 1, 2, 3], engine="process", workers=1, max_retries=1)
    assert rows == [toy_task(s) for s in [0, 1, 2, 3]]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["crashed-1", "crashed-2"]


def test_task_exception_is_reraised_not_retried():
    for engine in ("serial", "process", "dask"):
        with pytest.raises(ArithmeticError, match="unlucky"):
            map_seeds(failing_task, SEEDS, engine=engine, workers=2)


def test_bad_arguments_fail_at_the_boundary():
    with pytest.raises(LQGObsError, match="--workers must be >= 1, got 0"):
        map_seeds(toy_task, 3, workers=0)
    with pytest.raises(LQGObsError, match="--workers must be an integer"):
        map_seeds(toy_task, 3, workers=1.5)
    with pytest.raises(LQGObsError, match="unknown engine 'threads'"):
        map_seeds(toy_task, 3, engine="threads")
    with pytest.raises(LQGObsError, match="seeds must be distinct"):
        map_seeds(toy_task, [1, 2, 1], engine="serial")
    with pytest.raises(LQGObsError, match="non-negative integers"):
        map_seeds(toy_task, [1, -2], engine="serial")
    with pytest.raises(LQGObsError, match="needs engine 'dask'"):
        map_seeds(toy_task, 3, engine="process", scheduler="tcp://127.0.0.1:8786")
    with pytest.raises(LQGObsError, match="must pickle"):
        map_seeds(lambda s: {"seed": s}, 3, engine="process")
    with pytest.raises(LQGObsError, match="must return a dict"):
        map_seeds(float, 2, engine="serial")


def test_unreachable_scheduler_fails_fast(monkeypatch):
    monkeypatch.setattr(parallel, "DASK_CONNECT_TIMEOUT_S", 1.0)
    with pytest.raises(LQGObsError, match=r"Dask scheduler at tcp://127\.0\.0\.1:1 within 1 s"):
        map_seeds(toy_task, 3, engine="dask", scheduler="tcp://127.0.0.1:1")


def test_missing_dask_names_the_extra(monkeypatch):
    monkeypatch.setitem(sys.modules, "distributed", None)  # import distributed → ImportError
    with pytest.raises(LQGObsError, match=r'pip install "lqgobs_drake\[dask\]"'):
        map_seeds(toy_task, 3, engine="dask", workers=1)


def test_process_engine_with_pydrake_in_the_parent():
    import pydrake.systems.framework  # noqa: F401  (the parent has pydrake loaded)

    assert parallel.start_method() in ("forkserver", "spawn")
    rows = map_seeds(drake_task, [0, 1, 2, 3], engine="process", workers=2)
    assert [(r["seed"], r["y0"], r["y1"]) for r in rows] == [(s, s, 2.0 * s) for s in range(4)]
    assert os.getpid() not in {r["pid"] for r in rows}


# ------------------------------------------------------------------------ RowWriter / resume


def _rows(seeds):
    return [toy_task(s) | {"label": f"run {s}", "big": 1e-300 * s, "n": np.int64(s)} for s in seeds]


def test_cells_round_trip_exactly():
    values = [None, True, False, np.bool_(True), 0.1, 1e-05, -0.0, 1 / 3, math.inf, -math.inf]
    values += [math.nan, np.float64(0.5), np.int64(7), 42, "disc", "007", "1_000", "True"]
    for v in values:
        text = format_cell(v)
        assert format_cell(parse_cell(text)) == text
    assert format_cell(np.float64(0.5)) == "0.5"  # not "np.float64(0.5)"
    assert parse_cell("007") == "007" and parse_cell("1_000") == "1_000"
    assert parse_cell("0.1") == 0.1 and parse_cell("3") == 3 and parse_cell("") is None


def test_killed_writer_loses_only_the_partial_line(tmp_path):
    path = tmp_path / "sweep.csv"
    rows = _rows([4, 0, 9])
    with RowWriter(path, signature=SIG) as w:
        for r in rows:
            w.write(r)
    text = path.read_text()
    assert text.splitlines()[0].startswith("# lqgobs-sweep {")
    assert text.splitlines()[1] == "seed,mean,max,positive,nothing,label,big,n"
    with open(path, "a") as f:  # a kill in the middle of the fourth row
        f.write("5,0.0123,2.5,tr")
    done = read_completed(path, SIG)
    assert sorted(done) == [0, 4, 9]
    for r in rows:
        expected = {k: parse_cell(format_cell(v)) for k, v in r.items()}
        assert done[r["seed"]] == expected
        assert done[r["seed"]]["mean"] == r["mean"]  # floats survive exactly


def test_appending_after_a_kill_gives_the_uninterrupted_file(tmp_path):
    whole, resumed = tmp_path / "whole.csv", tmp_path / "resumed.csv"
    rows = _rows([0, 1, 2, 3, 4])
    with RowWriter(whole, signature=SIG) as w:
        for r in rows:
            w.write(r)
    with RowWriter(resumed, signature=SIG) as w:
        for r in rows[:3]:
            w.write(r)
    with open(resumed, "a") as f:
        f.write("3,0.5")  # cut off
    assert sorted(read_completed(resumed, SIG)) == [0, 1, 2]
    with RowWriter(resumed, signature=SIG, append=True) as w:
        assert w.columns == list(rows[0])
        for r in rows[3:]:
            w.write(r)
    assert resumed.read_bytes() == whole.read_bytes()


def test_signature_mismatch_is_refused(tmp_path):
    path = tmp_path / "sweep.csv"
    with RowWriter(path, signature=SIG) as w:
        w.write(toy_task(0))
    other = make_signature("disc", {"noise_scale": 2.0, "p": 0.01})
    assert other != SIG and make_signature("disc", {"p": 0.01, "noise_scale": 1.0}) == SIG
    with pytest.raises(LQGObsError, match="belongs to another scenario/settings"):
        read_completed(path, other)
    with pytest.raises(LQGObsError, match="belongs to another scenario/settings"):
        read_completed(path, None)
    with pytest.raises(LQGObsError, match="belongs to another scenario/settings"):
        RowWriter(path, signature=other, append=True)
    assert read_completed(tmp_path / "absent.csv", SIG) == {}


def test_row_writer_rejects_bad_rows(tmp_path):
    with RowWriter(tmp_path / "a.csv", columns=["seed", "x"]) as w:
        w.write({"seed": 0})  # a missing key is an empty cell
        with pytest.raises(LQGObsError, match=r"columns \['y'\] not in the CSV header"):
            w.write({"seed": 1, "y": 2})
    assert (tmp_path / "a.csv").read_text() == "seed,x\n0,\n"
    with pytest.raises(LQGObsError, match="JSON-serialisable"):
        RowWriter(tmp_path / "b.csv", signature={"x": object()})
