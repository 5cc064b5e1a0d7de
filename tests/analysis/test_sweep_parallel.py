"""Parallel sweeps (processes, Dask), resuming a stopped sweep, and ``lqgobs sweep``'s checks.

Rows are compared with ``TIMING_COLUMNS`` (the selector's wall-clock timings and overrun count)
removed: those measure the machine, every other cell must be equal exactly.
"""

import json
import os
import pickle
import signal
import subprocess
import sys
import time

import pytest

from lqgobs_drake import LQGObsError, load_scenario
from lqgobs_drake.analysis.parallel import RowWriter, read_completed
from lqgobs_drake.analysis.sweep import (
    TIMING_COLUMNS,
    SweepChunks,
    SweepTask,
    benchmark_sweep,
    chunk_seeds,
    meta_path,
    read_meta_signature,
    read_sweep_csv,
    strip_timing,
    sweep,
    sweep_signature,
    write_meta,
)
from lqgobs_drake.cli import main

SEEDS = list(range(6))
DURATION = 2.0  # simulated s: each disc run takes ~0.2 s of wall time


@pytest.fixture(scope="module")
def short_disc():
    return load_scenario("disc").with_overrides(duration=DURATION)


@pytest.fixture(scope="module")
def serial(short_disc, tmp_path_factory):
    """The reference: a serial sweep of SEEDS, with its CSV."""
    out = tmp_path_factory.mktemp("serial") / "serial.csv"
    rows = sweep(short_disc, seeds=SEEDS, progress=False, out=out)
    return rows, out


def _body(path) -> tuple[dict, list[dict]]:
    """(signature in the provenance file, rows without the timing columns) of a sweep CSV."""
    return read_meta_signature(path), strip_timing(read_sweep_csv(path))


def test_serial_rows_are_the_seeds_in_order(serial):
    rows, out = serial
    assert [r["seed"] for r in rows] == SEEDS
    assert all(r["simulated_s"] == DURATION and r["cycles"] == 60 for r in rows)
    assert strip_timing(read_sweep_csv(out)) == strip_timing(rows)
    assert set(TIMING_COLUMNS) <= set(rows[0])


@pytest.mark.parametrize("engine", ["process", "dask"])
def test_parallel_rows_equal_serial(engine, short_disc, serial, tmp_path):
    out = tmp_path / f"{engine}.csv"
    rows = sweep(short_disc, seeds=SEEDS, progress=False, engine=engine, workers=2, out=out)
    assert strip_timing(rows) == strip_timing(serial[0])
    assert _body(out) == _body(serial[1])  # same signature, rows in seed order


def test_resume_after_a_kill_gives_the_uninterrupted_csv(serial, tmp_path):
    out = tmp_path / "killed.csv"
    argv = [sys.executable, "-m", "lqgobs_drake.cli", "sweep", "disc", "--seeds", "6"]
    argv += ["--duration", str(DURATION), "--workers", "2", "--no-progress", "--out", str(out)]
    proc = subprocess.Popen(argv, start_new_session=True, stdout=subprocess.DEVNULL)
    try:
        for _ in range(1200):  # up to 120 s on a loaded machine; normally ~3 s
            if out.exists() and len(out.read_text().splitlines()) >= 3:  # header, 2 rows
                break
            if proc.poll() is not None:
                break
            time.sleep(0.1)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)  # the sweep and its workers, mid-run
        proc.wait()
    signature = sweep_signature(load_scenario("disc").with_overrides(duration=DURATION))
    assert read_meta_signature(out) == signature  # written before the first row
    done = read_completed(out, None)
    assert 2 <= len(done) and set(done) <= set(SEEDS)
    code = main(
        ["sweep", "disc", "--seeds", "6", "--duration", str(DURATION), "--resume"]
        + ["--workers", "2", "--no-progress", "--out", str(out)]
    )
    assert code == 0
    assert _body(out) == _body(serial[1])
    seeds = [r["seed"] for r in read_sweep_csv(out)]
    assert seeds == SEEDS  # none lost, none twice
    # the rows kept from before the kill were not rerun: their timings are unchanged
    kept = {r["seed"]: r for r in read_sweep_csv(out)}
    for seed, row in done.items():
        assert kept[seed]["selector_ms_p95"] == row["selector_ms_p95"]


def test_resume_drops_a_cut_off_line_and_reruns_only_missing_seeds(short_disc, serial, tmp_path):
    out = tmp_path / "partial.csv"
    rows = serial[0]
    write_meta(out, sweep_signature(short_disc))
    with RowWriter(out, columns=list(rows[0])) as w:
        for row in (rows[4], rows[1]):
            w.write(row)
    with open(out, "a", encoding="utf-8") as handle:
        handle.write("disc,2,0.01,ellip")  # a line cut off by a kill
    again = sweep(short_disc, seeds=SEEDS, progress=False, engine="serial", out=out, resume=True)
    assert strip_timing(again) == strip_timing(rows)
    assert again[4] == rows[4] and again[1] == rows[1]  # kept as written, timings included
    assert _body(out) == _body(serial[1])


def test_resume_keeps_rows_of_other_seeds(short_disc, serial, tmp_path):
    out = tmp_path / "more.csv"
    sweep(short_disc, seeds=[0, 5], progress=False, out=out)
    rows = sweep(short_disc, seeds=[1, 2], progress=False, out=out, resume=True)
    assert [r["seed"] for r in rows] == [1, 2]
    assert [r["seed"] for r in read_sweep_csv(out)] == [0, 1, 2, 5]


def test_a_chunk_keeps_one_model_and_a_pickled_task_carries_none(short_disc):
    task = SweepTask(short_disc)
    chunks = SweepChunks(task, chunk_seeds([0, 1, 2], workers=1))
    assert chunks.chunks == [[0], [1], [2]]
    copy = pickle.loads(pickle.dumps(SweepChunks(task, [[0, 1]])))
    out = copy(0)
    assert [r["seed"] for r in out["rows"]] == [0, 1] and out["seed"] == 0
    model = copy.task._robot
    assert model is not None
    copy.task(2)
    assert copy.task._robot is model  # the model is kept across the chunk's seeds
    assert pickle.loads(pickle.dumps(copy.task))._robot is None  # and never pickled
    assert chunk_seeds(list(range(10)), workers=2) == [[0, 1], [2, 3], [4, 5], [6, 7], [8, 9]]
    # A long sweep's rows reach the CSV every MAX_CHUNK_SEEDS runs, not a quarter at a time.
    from lqgobs_drake.analysis.sweep import MAX_CHUNK_SEEDS

    long = chunk_seeds(list(range(1000)), workers=1)
    assert max(map(len, long)) == MAX_CHUNK_SEEDS and sum(long, []) == list(range(1000))
    with pytest.raises(LQGObsError, match="robot"):
        SweepTask(short_disc, {"robot": model})


def test_benchmark_reports_each_configuration(short_disc):
    bench = benchmark_sweep(
        short_disc, seeds=[0, 1], workers_list=(2,), engines=("serial", "process"), repeats=1
    )
    assert [(r["engine"], r["workers"]) for r in bench["results"]] == [
        ("serial", 1),
        ("process", 2),
    ]
    assert bench["runs"] == 2 and bench["repeats"] == 1 and bench["rows_identical"] is True
    for r in bench["results"]:
        assert r["wall_s"] == r["wall_s_all"][0] > 0 and r["speedup"] == 1.0
        assert r["runs_per_s"] == pytest.approx(2 / r["wall_s"], rel=1e-12)
    with pytest.raises(LQGObsError, match="repeats"):
        benchmark_sweep(short_disc, seeds=1, repeats=0)


def test_json_statistics_are_strict(tmp_path, capsys):
    out, js = tmp_path / "s.csv", tmp_path / "s.json"
    argv = ["sweep", "disc", "--seeds", "2", "--duration", "1", "--engine", "serial"]
    assert main(argv + ["--no-progress", "--out", str(out), "--json", str(js)]) == 0
    stats = json.loads(js.read_text(), parse_constant=lambda c: pytest.fail(c))
    assert stats["runs"] == 2 and stats["workers"] == 1 and stats["engine"] == "serial"
    k = stats["collisions"]
    assert stats["collision_rate"] == k / 2 and stats["wall_time_s"] > 0
    assert stats["collision_rate_upper95"] == pytest.approx(1 - 0.05**0.5 if k == 0 else 1)
    assert "<= " in capsys.readouterr().out


@pytest.mark.parametrize(
    "extra, message",
    [
        (["--workers", "0"], "--workers must be >= 1, got 0"),
        (["--scheduler", "tcp://127.0.0.1:1"], "--scheduler needs --engine dask"),
        (["--engine", "dask", "--scheduler", " "], "--scheduler must be an address"),
        (["--duration", "0"], "--duration must be in"),
    ],
)
def test_bad_flags_fail_before_any_work(extra, message, tmp_path, capsys):
    out = tmp_path / "bad.csv"
    assert main(["sweep", "disc", "--seeds", "2", "--out", str(out), *extra]) == 2
    err = capsys.readouterr().err
    assert message in err and err.count("\n") == 1
    assert not out.exists()


def test_unreachable_scheduler_is_one_line(tmp_path, capsys):
    out = tmp_path / "none.csv"
    argv = ["sweep", "disc", "--seeds", "2", "--engine", "dask", "--scheduler"]
    assert main(argv + ["tcp://127.0.0.1:1", "--no-progress", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "cannot reach the Dask scheduler at tcp://127.0.0.1:1" in err
    assert err.count("\n") == 1 and not out.exists()


def test_resume_on_another_scenarios_csv_is_refused(serial, tmp_path, capsys):
    out = tmp_path / "other.csv"
    out.write_bytes(serial[1].read_bytes())  # a disc sweep of 2 s
    meta_path(out).write_bytes(meta_path(serial[1]).read_bytes())
    before = out.read_bytes()
    argv = ["sweep", "l-corridor", "--seeds", "6", "--resume", "--out", str(out)]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert "belongs to another scenario/settings" in err and err.count("\n") == 1
    # the same scenario with another setting is another sweep too
    assert main(["sweep", "disc", "--seeds", "6", "--resume", "--out", str(out)]) == 2
    assert "belongs to another" in capsys.readouterr().err
    assert out.read_bytes() == before
    with pytest.raises(LQGObsError, match="resume needs an output CSV"):
        sweep(load_scenario("disc"), seeds=2, resume=True, progress=False)


def test_the_csv_is_plain_and_its_provenance_is_a_strict_json_sidecar(serial):
    """pandas and csv.DictReader read the CSV as written: the first line is the header."""
    import csv

    rows, out = serial
    with open(out, newline="", encoding="utf-8") as handle:
        read = list(csv.DictReader(handle))
    assert [int(r["seed"]) for r in read] == SEEDS and read[0]["scenario"] == "disc"
    assert not out.read_text().startswith("#")
    meta = json.loads(meta_path(out).read_text(), parse_constant=lambda c: pytest.fail(c))
    assert meta_path(out).name == "serial.meta.json"
    assert meta["csv"] == "serial.csv"
    assert meta["signature"] == sweep_signature(load_scenario("disc").with_overrides(duration=2))


def test_an_existing_csv_is_kept_without_resume_or_force(serial, tmp_path, capsys):
    out = tmp_path / "kept.csv"
    out.write_text("precious\n")
    argv = ["sweep", "disc", "--seeds", "1", "--duration", "0.5", "--no-progress"]
    assert main([*argv, "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "exists: give --resume to continue that sweep or --force to overwrite it" in err
    assert err.count("\n") == 1 and out.read_text() == "precious\n"
    assert main([*argv, "--out", str(out), "--resume", "--force"]) == 2
    assert "give one" in capsys.readouterr().err
    assert main([*argv, "--out", str(out), "--force", "--engine", "serial"]) == 0
    assert [r["seed"] for r in read_sweep_csv(out)] == [0]


def test_an_old_signed_csv_resumes_and_is_rewritten_plain(short_disc, serial, tmp_path):
    """A CSV signed on its first line (``# lqgobs-sweep {...}``) resumes under that signature;
    the file is then plain, with its sidecar. A plain CSV with no sidecar cannot be resumed."""
    out = tmp_path / "old.csv"
    signature = sweep_signature(short_disc)
    with RowWriter(out, columns=list(serial[0][0]), signature=signature) as w:
        w.write(serial[0][2])
    assert out.read_text().startswith("# lqgobs-sweep ")
    again = sweep(short_disc, seeds=SEEDS, progress=False, engine="serial", out=out, resume=True)
    assert again[2] == serial[0][2]  # kept as written, timings included
    assert _body(out) == _body(serial[1])
    assert not out.read_text().startswith("#")
    meta_path(out).unlink()
    with pytest.raises(LQGObsError, match="has no provenance file 'old.meta.json'"):
        sweep(short_disc, seeds=SEEDS, progress=False, out=out, resume=True)


def test_a_full_disk_names_the_sweep_csv(short_disc, tmp_path, monkeypatch):
    """ENOSPC in the row-by-row writer (simulated): the error names the CSV."""
    import errno

    def full(self, row):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(RowWriter, "write", full)
    out = tmp_path / "full.csv"
    with pytest.raises(OSError, match="No space left on device") as caught:
        sweep(short_disc.with_overrides(duration=0.2), seeds=1, progress=False, out=out)
    assert caught.value.filename == str(out)
