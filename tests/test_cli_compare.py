"""``lqgobs compare``: bad input is one line on stderr, exit code 2 and nothing written; a
short comparison writes strict JSON (and a CSV) with every method's statistics."""

import csv
import json
import math
import subprocess
import sys

import pytest

import lqgobs_drake.peers.mpc as mpc_module
from lqgobs_drake.analysis.compare import COMPARE_KEYS
from lqgobs_drake.cli import main
from lqgobs_drake.peers import METHODS


def _no_constant(name):
    raise ValueError(f"not strict JSON: {name}")


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--seeds", "2", "--methods", "lqg-obstacles,rrt"], r"--methods: unknown method 'rrt'"),
        (["--seeds", "2", "--methods", "mpc,mpc"], "--methods must not repeat"),
        (["--seeds", "2", "--horizon", "0"], r"--horizon must be an integer >= 1 \(steps\), got 0"),
        (["--seeds", "2", "--horizon", "-3"], "--horizon must be an integer >= 1.*got -3"),
        (["--seeds", "2", "--v-ref", "0"], r"--v-ref must be a finite speed > 0 \(m/s\), got 0"),
        (["--seeds", "2", "--v-ref", "nan"], "--v-ref must be a finite speed > 0.*got nan"),
        (
            ["--seeds", "2", "--solver", "gurobi"],
            "--solver must be one of osqp, clarabel, got 'gurobi'",
        ),
        (["--seeds", "0"], "--seeds must be >= 1, got 0"),
        (["--seeds", "-4"], "--seeds must be >= 1, got -4"),
        ([], r"--seeds is required \(or --bench"),
        (["--seeds", "2", "--workers", "0"], "--workers must be >= 1, got 0"),
        (["--seeds", "2", "--duration", "0"], r"--duration must be in \(0, 3600\]"),
        (["--seeds", "2", "--first-seed", "-1"], r"--first-seed must be an integer in \[0, "),
        (["--seeds", "2", "--engine", "mpi"], "argument --engine: invalid choice: 'mpi'"),
        (["--seeds", "2", "--out", "rows.txt"], "--out must name a .csv file"),
        (["--seeds", "2", "--resume"], r"--resume needs --rows FILE.jsonl"),
        (["--seeds", "2", "--rows", "rows.json"], "--rows must name a .jsonl file"),
        (["--bench", "--rows", "rows.jsonl"], "--out and --rows write the comparison's rows"),
        (["--seeds", "2", "--input-limit", "0"], r"--input-limit must be a number > 0.*'0'"),
        (["--seeds", "2", "--input-limit", "1,x"], r"--input-limit must be.*'1,x'"),
        (["--seeds", "2", "--input-limit", "1,2,3"], r"--input-limit has 3 values, disc's"),
        (["--seeds", "2", "--slack-weight", "-1"], r"--slack-weight must be a finite.*'-1'"),
        (["--seeds", "2", "--slack-weight", "inf"], r"--slack-weight must be.*or hard"),
        (["--seeds", "2", "--stop-decel", "0"], r"--stop-decel must be a finite.*or none"),
        (["--seeds", "2", "--obstacle-radius", "-1"], r"--obstacle-radius must be .*-1.0"),
    ],
)
def test_bad_input_is_one_line_exit_2_nothing_written(argv, message, tmp_path, capsys):
    code = main(["compare", "disc", *argv, "--json", str(tmp_path / "c.json")])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1, err
    assert __import__("re").search(message, err[0]), err[0]
    assert list(tmp_path.iterdir()) == []


def test_unavailable_solver_is_refused(tmp_path, capsys, monkeypatch):
    class Unavailable:
        def available(self):
            return False

    monkeypatch.setattr(mpc_module, "ClarabelSolver", Unavailable)
    argv = ["compare", "disc", "--seeds", "2", "--solver", "clarabel", "--json"]
    assert main([*argv, str(tmp_path / "c.json")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == ["lqgobs: error: --solver clarabel is not available in this Drake build"]
    assert list(tmp_path.iterdir()) == []


def test_console_script_bad_method_has_no_traceback(tmp_path):
    proc = subprocess.run(
        [sys.executable, "-m", "lqgobs_drake.cli", "compare", "disc", "--seeds", "1",
         "--methods", "cc_mpc", "--json", str(tmp_path / "c.json")],
        capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert proc.returncode == 2 and "Traceback" not in proc.stderr
    assert proc.stderr.strip() == (
        "lqgobs: error: --methods: unknown method 'cc_mpc' (choose from lqg-obstacles, cc-mpc, mpc)"
    )
    assert list(tmp_path.iterdir()) == []


def test_compare_writes_strict_json_and_csv(tmp_path, capsys):
    out, rows = tmp_path / "c.json", tmp_path / "c.csv"
    argv = ["compare", "disc", "--seeds", "1", "--first-seed", "3", "--duration", "1.5",
            "--engine", "serial", "--horizon", "15", "--v-ref", "1.5", "--json", str(out),
            "--input-limit", "2.5", "--slack-weight", "500", "--stop-decel", "0.8",
            "--out", str(rows), "--no-progress"]  # fmt: skip
    assert main(argv) == 0
    text = capsys.readouterr().out
    assert all(m in text for m in METHODS) and "statistics written to" in text
    result = json.loads(out.read_text(), parse_constant=_no_constant)
    assert result["seeds"] == [3] and result["first_seed"] == 3 and result["workers"] == 1
    assert result["mpc"]["horizon"] == 15 and result["duration_s"] == 1.5
    assert result["mpc"]["v_ref"] == 1.5
    assert (result["mpc"]["input_limit"], result["mpc"]["slack_weight"]) == (2.5, 500.0)
    assert result["mpc"]["stop_deceleration"] == 0.8
    for m in METHODS:
        stats = result["methods"][m]
        assert set(COMPARE_KEYS) <= set(stats)
        assert stats["runs"] == 1 and stats["collisions"] == 0
        assert stats["collision_rate_upper95"] == pytest.approx(0.95, abs=1e-12)  # 0 of 1
        assert stats["goal_rate"] == 0.0 and stats["time_to_goal_median_s"] is None
        assert math.isfinite(stats["min_clearance_p5_m"]) and stats["cycle_ms_median"] > 0
    # the per-run rows stay in the JSON (without the per-cycle lists), as do the paired tests
    assert [(r["seed"], r["method"]) for r in result["rows"]] == [(3, m) for m in METHODS]
    assert all("cycle_ms" not in r and r["cycles"] == 45 for r in result["rows"])
    assert set(result["paired"]) == {f"lqg-obstacles vs {m}" for m in METHODS[1:]}
    assert "McNemar exact p" in text and "rounded" not in text
    with open(rows) as handle:
        table = list(csv.DictReader(handle))
    assert [(r["seed"], r["method"]) for r in table] == [("3", m) for m in METHODS]
    assert all(r["cycles"] == "45" for r in table)  # 1.5 s at 30 Hz


def test_resume_on_rows_of_another_scenario_is_one_line(tmp_path, capsys):
    """``--resume`` with a rows file of another comparison: one line naming the file, exit 2,
    before any run (the file is left as it was)."""
    rows = tmp_path / "rows.jsonl"
    argv = ["compare", "disc", "--seeds", "1", "--duration", "0.5", "--methods", "mpc",
            "--engine", "serial", "--json", str(tmp_path / "c.json"), "--rows", str(rows),
            "--no-progress"]  # fmt: skip
    assert main(argv) == 0
    before = rows.read_bytes()
    capsys.readouterr()
    argv[1] = "l-corridor"
    assert main([*argv, "--resume"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "rows.jsonl: rows of another comparison" in err[0], err
    assert rows.read_bytes() == before


def test_bench_writes_each_methods_cycle_times(tmp_path, capsys):
    out = tmp_path / "b.json"
    argv = ["compare", "disc", "--bench", "--duration", "1", "--methods", "cc-mpc,mpc"]
    assert main([*argv, "--json", str(out)]) == 0
    assert "cc-mpc" in capsys.readouterr().out
    bench = json.loads(out.read_text(), parse_constant=_no_constant)
    per = bench["scenarios"]["disc"]
    assert list(per) == ["cc-mpc", "mpc"]
    assert all(
        r["cycles"] == 30 and r["cycle_ms_p95"] >= r["cycle_ms_median"] > 0 for r in per.values()
    )
    assert main(["compare", "disc", "--bench", "--out", str(tmp_path / "x.csv"),
                 "--json", str(tmp_path / "x.json")]) == 2  # fmt: skip


@pytest.mark.parametrize("argv", [["--seeds", "2"], ["--bench"]])
def test_a_team_scenario_is_refused_before_any_run(argv, tmp_path, capsys, monkeypatch):
    """compare runs one robot (its MPC peers and shared selector memo are one robot's): a team
    scenario gets one line naming its robots, and no run starts."""
    import lqgobs_drake.simulate as simulate

    def no_run(*args, **kwargs):
        raise AssertionError("a run started")

    monkeypatch.setattr(simulate, "run_scenario", no_run)
    code = main(["compare", "swap-4", *argv, "--json", str(tmp_path / "c.json")])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1, err
    assert "compare runs one robot, this scenario has 4 (" in err[0], err[0]
    assert list(tmp_path.iterdir()) == []
