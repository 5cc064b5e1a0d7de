"""The command line: outputs, summary fields, and one-line errors with exit code 2."""

import json
import subprocess
import sys

import pytest

from lqgobs_drake.cli import main

SUMMARY_FIELDS = {
    "scenario",
    "seed",
    "reached_goal",
    "collided",
    "min_clearance_m",
    "time_to_goal_s",
    "cycles",
    "blocked_cycles",
    "selector_ms_median",
    "selector_ms_p95",
}


def test_run_writes_summary_and_recording(tmp_path, capsys):
    summary, record = tmp_path / "s.json", tmp_path / "r.html"
    rc = main(
        ["run", "l-corridor", "--seed", "3", "--summary", str(summary), "--record", str(record)]
    )
    assert rc == 0
    data = json.loads(summary.read_text())
    assert SUMMARY_FIELDS <= set(data)
    assert data["scenario"] == "l-corridor" and data["seed"] == 3
    assert data["reached_goal"] and not data["collided"] and data["blocked_cycles"] == 0
    out = capsys.readouterr().out
    assert "reached the goal" in out and "no collision" in out
    html = record.read_text()
    assert html.startswith("<!DOCTYPE html>") or "<html" in html[:500]
    assert "<script src=" not in html  # self-contained
    assert len(html) > 1_000_000


def test_run_options_override_scenario(tmp_path):
    summary = tmp_path / "s.json"
    assert (
        main(
            [
                "run",
                "disc",
                "--p",
                "0.05",
                "--noise-scale",
                "0.5",
                "--duration",
                "3",
                "--summary",
                str(summary),
            ]
        )
        == 0
    )
    data = json.loads(summary.read_text())
    assert data["p"] == 0.05 and data["noise_scale"] == 0.5 and data["simulated_s"] <= 3.0 + 1e-9


@pytest.mark.parametrize(
    "argv, message",
    [
        (["run", "nowhere"], "unknown scenario 'nowhere'"),
        (["run", "disc", "--p", "0"], r"p must be in \(0, 1\]"),
        (["run", "disc", "--noise-scale", "-1"], "noise_scale"),
        (["run", "disc", "--record", "x.txt"], "--record must name a .html file"),
        (["run", "disc", "--seed", "abc"], "invalid int value"),
        (["plot-obstacle", "disc", "--p", "2", "--out", "o.png"], r"\(0, 1\]"),
        (["bench", "nowhere"], "unknown scenario 'nowhere'"),
    ],
)
def test_bad_input_is_one_line_exit_2_no_file(argv, message, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    proc = subprocess.run(
        [sys.executable, "-m", "lqgobs_drake.cli", *argv],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 2
    err = proc.stderr.strip().splitlines()
    assert len(err) == 1 and "Traceback" not in proc.stderr
    assert __import__("re").search(message, err[0]), err[0]
    assert list(tmp_path.iterdir()) == []  # nothing half-written


def test_bad_scenario_file_names_field_and_file(tmp_path, capsys):
    bad = tmp_path / "bad.yaml"
    bad.write_text("name: x\nrobot: {type: planar}\nstart: [0, 0]\npath: []\nobstacles: []\n")
    assert main(["run", str(bad)]) == 2
    err = capsys.readouterr().err
    assert str(bad) in err and "field 'path'" in err


def test_bad_noise_matrix_in_scenario_is_refused(tmp_path, capsys):
    bad = tmp_path / "noisy.yaml"
    bad.write_text(
        "name: noisy\nrobot: {type: planar, motion_noise: [[0.01, 0.5, 0, 0], [0.5, 0.01, 0, 0],"
        " [0, 0, 0.01, 0], [0, 0, 0, 0.01]]}\nstart: [0, 0]\npath: [[1, 0]]\nobstacles: []\n"
    )
    assert main(["run", str(bad), "--summary", str(tmp_path / "s.json")]) == 2
    err = capsys.readouterr().err
    assert "robot.motion_noise' is not positive semidefinite" in err and str(bad) in err
    assert not (tmp_path / "s.json").exists()


def test_plot_obstacle_writes_png(tmp_path):
    out = tmp_path / "fig4.png"
    assert main(["plot-obstacle", "disc", "--p", "0.01", "1", "--out", str(out)]) == 0
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_scenarios_lists_builtins(capsys):
    assert main(["scenarios"]) == 0
    out = capsys.readouterr().out
    assert "l-corridor" in out and "disc" in out


def test_bench_json(tmp_path):
    out = tmp_path / "bench.json"
    assert main(["bench", "l-corridor", "--json", str(out)]) == 0
    row = json.loads(out.read_text())["l-corridor"]
    for key in ("selector_ms_median", "selector_ms_p95", "baseline_ms_median", "speedup"):
        assert row[key] > 0
    # Same states, same answers: the vectorised selector agrees with the brute force.
    assert row["baseline_agreement"] == 1.0
