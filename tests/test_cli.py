"""The command line: outputs, summary fields, and one-line errors with exit code 2."""

import json
import math
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from lqgobs_drake import LQGObsError
from lqgobs_drake.cli import SEED_MAX, build_parser, main
from lqgobs_drake.files import (
    check_output_dir,
    check_output_path,
    to_strict_json,
    write_json_atomically,
    write_text_atomically,
)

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
    assert data["reached_goal"] and not data["collided"] and data["limits"] is True
    out = capsys.readouterr().out
    assert "reached the goal" in out and "no collision" in out
    # the line and the file agree on the counts
    assert f"{data['cycles']} cycles, {data['blocked_cycles']} blocked" in out
    html = record.read_text()
    assert html.startswith("<!DOCTYPE html>") or "<html" in html[:500]
    assert "<script src=" not in html  # self-contained
    assert "THREE.WebGLRenderer" in html  # the three.js/meshcat bundle is inline
    # The scene: every obstacle of the scenario, the drawings, and an animation of the run.
    from lqgobs_drake import load_scenario
    from lqgobs_drake.visualization.meshcat import animation_seconds, recording_commands

    scenario = load_scenario("l-corridor")
    commands = recording_commands(html)
    objects = {c["path"] for c in commands if c["type"] == "set_object"}
    k = len(scenario.obstacles)
    assert {f"/drake/visualizer/obstacle_{i}" for i in range(k)} <= objects
    assert f"/drake/visualizer/obstacle_{k}" not in objects
    assert {"/drawing/guiding_path", "/drawing/trajectory", "/drawing/target"} <= objects
    assert any(p.startswith("/drawing/predicted/t_00_00s/ellipsoid_") for p in objects)
    # The animation's last frame is the run's end (to one 1/30 s frame).
    assert animation_seconds(commands) == pytest.approx(data["simulated_s"], abs=1 / 30 + 1e-9)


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
        (["run", "disc", "--noise-scale", "-1"], r"--noise-scale must be in \[0, 100\]"),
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
    assert main(["bench", "l-corridor", "--baseline-cycles", "20", "--json", str(out)]) == 0
    row = json.loads(out.read_text())["l-corridor"]
    assert row["baseline_cycles"] == 20
    for key in ("selector_ms_median", "selector_ms_p95", "baseline_ms_median", "speedup"):
        assert row[key] > 0
    # Same states, same answers: the vectorised selector agrees with the brute force.
    assert row["agreement"] == 1.0


# -- one line naming the flag, exit 2, nothing written -----------------------------------------
LQGOBS = Path(sys.executable).with_name("lqgobs")

#: A scenario file in the format of lqgobs_drake/scenarios/disc.yaml, without obstacles.
EMPTY_SCENARIO = """\
name: empty
description: "Planar robot in free space"
robot: {type: planar, radius: 0.0}
start: [0.0, 0.0]
start_velocity: [1.0, 0.0]
path: [[0.0, 0.0], [2.0, -1.3], [4.5, 0.0]]
obstacles: []
p: 0.01
bound: ellipsoid
duration: 1.0
goal_tolerance: 0.15
candidate_spacing: 0.05
"""


def _refused(argv, capsys, tmp_path, pattern) -> str:
    """Run ``main(argv)`` in tmp_path; assert exit 2, one stderr line matching ``pattern``,
    nothing on stdout (no work done) and nothing new in tmp_path. Returns the line."""
    before = sorted(tmp_path.rglob("*"))
    assert main(argv) == 2
    captured = capsys.readouterr()
    lines = captured.err.strip().splitlines()
    assert len(lines) == 1, captured.err
    assert lines[0].startswith("lqgobs: error: "), lines[0]
    assert re.search(pattern, lines[0]), lines[0]
    assert captured.out == ""
    assert sorted(tmp_path.rglob("*")) == before  # nothing half-written
    return lines[0]


def test_drake_seed_range_is_uint32():
    from pydrake.common import RandomGenerator

    assert SEED_MAX == 2**32 - 1
    RandomGenerator(SEED_MAX)  # the largest seed works
    with pytest.raises(TypeError):
        RandomGenerator(-1)
    # Drake truncates larger seeds to 32 bits: 2**32 would silently repeat seed 0.
    first = RandomGenerator(0)()
    assert RandomGenerator(2**32)() == first


@pytest.mark.parametrize(
    "argv, flag",
    [
        (["run", "disc", "--seed", "-1"], "--seed"),
        (["run", "disc", "--seed", "99999999999999999999"], "--seed"),
        (["run", "disc", "--seed", str(2**32)], "--seed"),
        (["bench", "disc", "--seed", "-1"], "--seed"),
        (["experiment", "collision-probability", "--seed", "-3", "--trials", "10"], "--seed"),
        (["experiment", "traces", "--seed", str(2**32 - 2)], "--seed"),
        (["sweep", "disc", "--seeds", "2", "--first-seed", "-1", "--out", "x.csv"], "--first-seed"),
        (
            ["sweep", "disc", "--seeds", "2", "--first-seed", str(2**32 - 1), "--out", "x.csv"],
            "--first-seed",
        ),
    ],
)
def test_bad_seed_names_the_flag(argv, flag, capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    line = _refused(argv, capsys, tmp_path, re.escape(flag))
    assert str(SEED_MAX) in line


def test_largest_seed_runs(tmp_path):
    summary = tmp_path / "s.json"
    argv = ["run", "disc", "--seed", str(SEED_MAX), "--duration", "0.5", "--summary", str(summary)]
    assert main(argv) == 0
    assert json.loads(summary.read_text())["seed"] == SEED_MAX


@pytest.mark.parametrize(
    "argv, message",
    [
        (["run", "disc", "--p", "nan"], r"^lqgobs: error: --p must be in \(0, 1\], got nan$"),
        (["run", "disc", "--p", "2"], r"^lqgobs: error: --p must be in \(0, 1\], got 2$"),
        (["run", "disc", "--noise-scale", "-1"], r"--noise-scale must be in \[0, 100\], got -1"),
        (["run", "disc", "--noise-scale", "nan"], r"--noise-scale must be in \[0, 100\], got nan"),
        (["run", "disc", "--noise-scale", "1e5"], r"--noise-scale must be in \[0, 100\]"),
        (["run", "disc", "--duration", "0"], r"--duration must be in \(0, 3600\].*got 0$"),
        (["run", "disc", "--duration", "nan"], r"--duration must be in \(0, 3600\].*got nan$"),
        (["run", "disc", "--duration", "1e9"], r"--duration must be in \(0, 3600\]"),
        (["sweep", "disc", "--seeds", "1", "--p", "nan", "--out", "x.csv"], r"--p must be in"),
        (["sweep", "disc", "--seeds", "1", "--noise-scale", "inf", "--out", "x.csv"], "--noise"),
        (["plot-obstacle", "disc", "--p", "0.01", "nan", "--out", "o.png"], r"--p must be in"),
        (["plot-obstacle", "disc", "--xlim", "1", "0", "--out", "o.png"], r"--xlim MIN must be"),
        (["plot-obstacle", "disc", "--ylim", "nan", "1", "--out", "o.png"], r"--ylim must be two"),
        (["run", "disc", "--seed", "abc"], r"^lqgobs: error: run: argument --seed: invalid int"),
    ],
)
def test_bad_flag_is_named_not_the_file(argv, message, capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    line = _refused(argv, capsys, tmp_path, message)
    assert "disc.yaml" not in line


def test_scenario_file_settings_beyond_the_bounds_name_the_field(tmp_path, capsys):
    for field, value in (("noise_scale", "1e5"), ("duration", "1e7")):
        bad = tmp_path / f"{field}.yaml"
        bad.write_text(EMPTY_SCENARIO.replace("duration: 1.0", f"{field}: {value}"))
        line = _refused(["run", str(bad)], capsys, tmp_path, f"field '{field}' must be in")
        assert str(bad) in line


def test_the_cli_page_states_the_ranges_the_scenario_layer_applies():
    from lqgobs_drake.scenario import DURATION_MAX, NOISE_SCALE_MAX

    page = (Path(__file__).resolve().parents[1] / "docs" / "cli.md").read_text()
    assert f"`--noise-scale` in [0, {NOISE_SCALE_MAX:g}]" in page
    assert f"`--duration` in (0, {DURATION_MAX:g}]" in page


def test_help_documents_the_bounds(capsys):
    assert main(["run", "--help"]) == 0
    text = " ".join(capsys.readouterr().out.split())
    assert "2**32" in text and "[0, 100]" in text and "(0, 3600]" in text
    assert "missing directories are not created" in text
    help_text = " ".join(build_parser().format_help().split())
    assert "missing directories are not created" in help_text


# -- output paths, checked before any work --------------------------------------------------
@pytest.mark.parametrize(
    "argv, pattern",
    [
        (
            ["run", "disc", "--summary", "/proc/s.json"],
            r"--summary '/proc/s.json'.*not a regular directory",
        ),
        (
            ["run", "disc", "--record", "/proc/r.html"],
            r"--record '/proc/r.html'.*not a regular directory",
        ),
        (
            ["run", "disc", "--summary", "some_file.txt/s.json"],
            r"--summary 'some_file.txt/s.json': 'some_file.txt' is not a directory",
        ),
        (
            ["run", "disc", "--summary", "some_file.txt/a/s.json"],
            r"'some_file.txt' is not a directory",
        ),
        (["run", "disc", "--summary", "adir.json"], r"--summary 'adir.json' is a directory"),
        (["run", "disc", "--summary", "s.txt"], r"--summary must name a .json file, got 's.txt'"),
        (
            ["run", "disc", "--summary", "nodir/s.json"],
            r"--summary 'nodir/s.json': directory 'nodir' does not exist",
        ),
        (
            ["plot-obstacle", "disc", "--out", "/proc/o.png"],
            r"--out '/proc/o.png'.*not a regular directory",
        ),
        (["plot-obstacle", "disc", "--out", "o.svg"], r"--out must name a .png file"),
        (["bench", "disc", "--json", "nodir/b.json"], r"--json 'nodir/b.json': directory"),
        (
            ["bench", "disc", "--json", "/proc/b.json"],
            r"--json '/proc/b.json'.*not a regular directory",
        ),
        (["sweep", "disc", "--seeds", "1", "--out", "/proc/x.csv"], r"--out '/proc/x.csv'"),
        (["sweep", "disc", "--seeds", "1", "--out", "adir.json"], r"--out must name a .csv"),
        (
            ["experiment", "timing", "--out", "/proc/res"],
            r"--out '/proc/res'.*not a regular directory",
        ),
        (["experiment", "traces", "--out", "some_file.txt"], r"exists and is not a directory"),
        (["experiment", "traces", "--out", "no/res"], r"directory 'no' does not exist"),
    ],
)
def test_output_path_is_checked_before_any_work(argv, pattern, capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "some_file.txt").write_text("x")
    (tmp_path / "adir.json").mkdir()
    _refused(argv, capsys, tmp_path, pattern)


def test_check_output_helpers(tmp_path):
    assert check_output_path(tmp_path / "a.JSON", suffix=".json", flag="--x") == tmp_path / "a.JSON"
    assert check_output_dir(tmp_path / "new", flag="--out") == tmp_path / "new"
    assert check_output_dir(tmp_path, flag="--out") == tmp_path
    assert list(tmp_path.iterdir()) == []  # the probe leaves nothing behind, nothing created


# -- strict JSON ------------------------------------------------------------------------------
def _strict_loads(text: str):
    def refuse(token):
        raise AssertionError(f"non-standard JSON token {token}")

    return json.loads(text, parse_constant=refuse)


def test_to_strict_json_converts_numpy_and_non_finite():
    data = {
        "inf": math.inf,
        "nan": float("nan"),
        "np_nan": np.float64("nan"),
        "np_inf32": np.float32("-inf"),
        "array": np.array([1.0, np.inf, 2.5]),
        "ints": np.arange(3, dtype=np.int64),
        "int": np.int32(7),
        "bool": np.bool_(True),
        "nested": [(np.float64(0.5), {"k": np.nan})],
        1: "key",
    }
    out = _strict_loads(to_strict_json(data))
    assert out == {
        "inf": None,
        "nan": None,
        "np_nan": None,
        "np_inf32": None,
        "array": [1.0, None, 2.5],
        "ints": [0, 1, 2],
        "int": 7,
        "bool": True,
        "nested": [[0.5, {"k": None}]],
        "1": "key",
    }
    with pytest.raises(TypeError):
        to_strict_json({"x": object()})


def test_write_json_atomically_is_strict(tmp_path):
    path = write_json_atomically(tmp_path / "x.json", {"a": np.inf})
    assert _strict_loads(path.read_text()) == {"a": None}
    assert [p.name for p in tmp_path.iterdir()] == ["x.json"]


def test_run_without_obstacles_is_strict_and_prints_no_inf(tmp_path, capsys):
    scenario = tmp_path / "empty.yaml"
    scenario.write_text(EMPTY_SCENARIO)
    summary = tmp_path / "s.json"
    assert main(["run", str(scenario), "--duration", "0.5", "--summary", str(summary)]) == 0
    out = capsys.readouterr().out
    assert "min clearance n/a" in out and not re.search(r"\binf\b", out)
    text = summary.read_text()
    assert "Infinity" not in text and "NaN" not in text
    data = _strict_loads(text)
    assert data["min_clearance_m"] is None and data["scenario"] == "empty"


def test_bench_without_obstacles_has_nothing_to_compare(tmp_path, capsys, monkeypatch):
    import lqgobs_drake.analysis.bench as bench

    def fake_benchmark(source, *, seed=0, **_):  # the figures of a scenario without obstacles
        assert seed == 0
        row = {"selector_ms_median": 0.01, "selector_ms_p95": 0.02, "baseline_ms_median": 11.4,
               "baseline_early_exit_ms_median": 11.0}  # fmt: skip
        return {**row, "speedup": 1142.0, "scenario": "empty", "machine": "test"}

    # The benchmark itself is another module's (and slow): the command's reporting is tested.
    monkeypatch.setattr(bench, "benchmark", fake_benchmark, raising=False)
    monkeypatch.setattr(bench, "machine_description", lambda: "test machine", raising=False)
    scenario = tmp_path / "empty.yaml"
    scenario.write_text(EMPTY_SCENARIO)
    out = tmp_path / "b.json"
    assert main(["bench", str(scenario), "--json", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "no obstacles: nothing to compare" in printed and "speedup" not in printed
    row = _strict_loads(out.read_text())["empty"]
    assert row["speedup"] is None and row["baseline_ms_median"] > 0


def test_bench_sweep_throughput_is_reported(tmp_path, capsys, monkeypatch):
    import lqgobs_drake.analysis.bench as bench
    import lqgobs_drake.analysis.sweep as sweep

    def fake_benchmark(source, *, seed=0, **_):
        return {"selector_ms_median": 0.01, "selector_ms_p95": 0.02, "baseline_ms_median": 11.4,
                "baseline_early_exit_ms_median": 11.0}  # fmt: skip

    calls = []

    def fake_benchmark_sweep(scenario, *, seeds, workers_list, engines):
        calls.append((seeds, tuple(workers_list), tuple(engines)))
        rows = [
            {"engine": e, "workers": w, "wall_s": 10.0 / w, "runs_per_s": 0.4 * w, "speedup": w}
            for e in engines
            for w in workers_list
        ]
        return {
            "runs": seeds,
            "cpu_count": 2,
            "load_average": [0.1, 1.9],
            "results": rows,
            "rows_identical": True,
        }

    # Both benchmarks are other modules' (and slow; they have their own tests): the command's
    # reporting and its flag are tested here.
    monkeypatch.setattr(bench, "benchmark", fake_benchmark, raising=False)
    monkeypatch.setattr(bench, "machine_description", lambda: "test machine", raising=False)
    monkeypatch.setattr(sweep, "benchmark_sweep", fake_benchmark_sweep)
    scenario = tmp_path / "empty.yaml"
    scenario.write_text(EMPTY_SCENARIO)
    out = tmp_path / "b.json"
    assert main(["bench", str(scenario), "--sweep-seeds", "6", "--json", str(out)]) == 0
    printed = capsys.readouterr().out
    assert calls and calls[0][:2] == (6, (1, 2)) and "process" in calls[0][2]
    assert "sweep of 6 seeds, process x2: 5.0 s wall, 0.80 runs/s (2.00x its 1 worker)" in printed
    assert "rows identical across engines: True" in printed
    row = _strict_loads(out.read_text())["empty"]
    assert row["sweep_throughput"]["results"][1]["speedup"] == 2


def test_bench_negative_sweep_seeds_is_refused(tmp_path, capsys):
    _refused(
        ["bench", "disc", "--sweep-seeds", "-1"], capsys, tmp_path, "--sweep-seeds must be >= 0"
    )


def test_bench_without_baseline_cycles_is_refused(tmp_path, capsys):
    _refused(
        ["bench", "disc", "--baseline-cycles", "0"],
        capsys,
        tmp_path,
        "--baseline-cycles must be >= 1",
    )


# -- scenario arguments that are not scenario files --------------------------------------------
def test_scenario_directory_or_binary_file_is_named(tmp_path, capsys):
    (tmp_path / "d.yaml").mkdir()
    binary = tmp_path / "bin.yaml"
    binary.write_bytes(b"\xff\xfe\x00n\x00a\x00m\x00e")
    _refused(["run", str(tmp_path)], capsys, tmp_path, "is a directory, not a scenario file")
    _refused(["run", str(tmp_path / "d.yaml")], capsys, tmp_path, r"d\.yaml' is a directory")
    line = _refused(["run", str(binary)], capsys, tmp_path, "is not UTF-8 text")
    assert str(binary) in line and "0xff" in line
    for argv in (
        ["bench", str(binary)],
        ["sweep", str(binary), "--seeds", "1", "--out", str(tmp_path / "x.csv")],
        ["plot-obstacle", str(binary), "--out", str(tmp_path / "x.png")],
        ["experiment", "timing", "--scenario", str(binary), "--out", str(tmp_path / "r")],
    ):
        _refused(argv, capsys, tmp_path, "is not UTF-8 text")


def test_directory_scenario_via_console_script_has_no_traceback(tmp_path):
    proc = subprocess.run(
        [str(LQGOBS), "run", str(tmp_path)], capture_output=True, text=True, timeout=120
    )
    assert proc.returncode == 2 and "Traceback" not in proc.stderr
    assert proc.stderr.strip() == (
        f"lqgobs: error: scenario {str(tmp_path)!r} is a directory, not a scenario file"
    )


# -- experiments that do not apply --------------------------------------------------------------
FAR_DISC = EMPTY_SCENARIO.replace(
    "obstacles: []", "obstacles:\n  - {type: disc, center: [2.0, 5.0], radius: 0.5}"
)


@pytest.mark.parametrize(
    "name, scenario, pattern",
    [
        ("window-altitude", "disc", "window-altitude does not apply to disc.yaml.*quadrotor"),
        ("noise-sweep", "l-corridor", "noise-sweep does not apply to l-corridor.yaml.*quadrotor"),
        ("traces", "s-maze", "traces does not apply to s-maze.yaml.*planar"),
        ("collision-probability", "l-corridor", "exactly one disc obstacle.*box"),
        ("collision-probability", "far.yaml", "never enters the LQG-Obstacle"),
        ("collision-probability", "empty.yaml", "exactly one disc obstacle, the scenario has none"),
        ("window-altitude", "diagonal.yaml", "crossed square-on"),
        ("window-altitude", "eastward.yaml", "east to west"),
    ],
)
def test_experiment_that_does_not_apply_is_refused_before_it_runs(
    name, scenario, pattern, capsys, tmp_path, monkeypatch
):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "far.yaml").write_text(FAR_DISC)
    (tmp_path / "empty.yaml").write_text(EMPTY_SCENARIO)
    for file, end in (("diagonal", "[3.0, 2.0, 1.5]"), ("eastward", "[3.0, 1.0, 1.0]")):
        (tmp_path / f"{file}.yaml").write_text(
            f"name: {file}\nrobot: {{type: quadrotor, radius: 0.3}}\nstart: [1.0, 1.0, 1.0]\n"
            f"path: [[1.0, 1.0, 1.0], {end}]\nobstacles: []\n"
        )
    argv = ["experiment", name, "--scenario", scenario, "--out", "res", "--no-progress"]
    _refused(argv, capsys, tmp_path, pattern)
    assert not (tmp_path / "res").exists()


def test_bench_team_writes_its_figures(tmp_path, capsys, monkeypatch):
    """``lqgobs bench --team --json`` prints and writes the team figures (the team benchmark
    itself is slow and another module's; its reporting and the flag are tested here), and a
    --json in a missing directory is refused before any work."""
    import lqgobs_drake.analysis.bench as bench

    def row(count, median, p95):
        return {
            "robots": count, "radius_m": 4.0, "cycles": 30 * count, "median_ms": median,
            "p95_ms": p95, "blocked_fraction": 0.25, "wall_s": 3.0, "wall_per_simulated_s": 3.0,
            "load": [1.0, 1.5],
        }  # fmt: skip

    rows = [row(2, 2.5, 4.0), row(16, 2.0, 3.0), row(64, 3.0, 6.0)]
    monkeypatch.setattr(bench, "selector_bench", lambda: rows)
    monkeypatch.setattr(bench, "swap_wall_time", lambda: 31.7)
    monkeypatch.setattr(bench, "machine_description", lambda: "test machine")
    out = tmp_path / "team.json"
    assert main(["bench", "--team", "--json", str(out)]) == 0
    printed = capsys.readouterr().out
    assert (
        " 2 robots: selector 2.50 ms median, 4.00 ms p95 per robot (60 cycles, 25 % blocked); "
        "3.0 s wall per simulated s"
    ) in printed
    assert "per-robot median, 64 robots over 16: 1.50x" in printed
    assert "swap-8, 10 simulated s: 31.7 s wall" in printed
    report = _strict_loads(out.read_text())
    assert report == {
        "selector": rows, "ratio_64_16_median": 1.5, "swap_8_10s_wall_s": 31.7,
        "machine": "test machine",
    }  # fmt: skip
    bad = tmp_path / "missing" / "team.json"
    assert main(["bench", "--team", "--json", str(bad)]) == 2
    assert "--json" in capsys.readouterr().err and not bad.parent.exists()


def test_check_without_obstacles_prints_na_and_writes_null(tmp_path, capsys):
    import yaml

    data = {
        "name": "open",
        "robot": {"type": "planar", "radius": 0.2},
        "start": [0.0, 0.0],
        "path": [[0.0, 0.0], [3.0, 0.0]],
        "obstacles": [],
    }
    path, out = tmp_path / "open.yaml", tmp_path / "report.json"
    path.write_text(yaml.safe_dump(data))
    assert main(["check", str(path), "--json", str(out)]) == 0
    text = capsys.readouterr().out
    assert "start clearance n/a" in text and "goal clearance n/a" in text and "inf" not in text
    report = json.loads(out.read_text())
    assert report["start_obstacle"] is None and report["start_clearance_m"] is None
    assert report["goal_obstacle"] is None and report["segments"][0]["obstacle"] is None


# -- messages that show the value given, and outputs that must not be replaced -----------------
@pytest.mark.parametrize(
    ("argv", "pattern"),
    [
        (["run", "disc", "--p", "1.0000001"], r"--p must be in \(0, 1\], got 1\.0000001$"),
        (["run", "disc", "--p", "0"], r"--p must be in \(0, 1\], got 0$"),
        (["run", "disc", "--noise-scale", "100.00000001"], r"got 100\.00000001$"),
        (["run", "disc", "--duration", "3600.0000001"], r"got 3600\.0000001$"),
    ],
)
def test_a_value_just_outside_its_range_is_shown_with_its_digits(argv, pattern, capsys, tmp_path):
    _refused(argv, capsys, tmp_path, pattern)


def test_run_usage_lists_every_bound(capsys):
    with pytest.raises(SystemExit):
        build_parser().parse_args(["run", "--help"])
    usage = capsys.readouterr().out.split("\n\n")[0]
    assert "{ellipsoid,halfspace,exact}" in " ".join(usage.split())
    cli_page = (Path(__file__).parents[1] / "docs" / "cli.md").read_text()
    line = next(t for t in cli_page.splitlines() if t.startswith("`lqgobs run SCENARIO"))
    assert "--bound ellipsoid|halfspace|exact" in line


@pytest.mark.parametrize("kind", ["symlink", "fifo"])
@pytest.mark.parametrize(
    ("argv", "flag"),
    [
        (["run", "disc", "--summary"], "--summary"),
        (["sweep", "disc", "--seeds", "1", "--out"], "--out"),
        (["run", "disc", "--record"], "--record"),
    ],
)
def test_an_output_that_is_a_link_or_a_fifo_is_refused(argv, flag, kind, capsys, tmp_path):
    import os

    suffix = {"--summary": ".json", "--out": ".csv", "--record": ".html"}[flag]
    path = tmp_path / f"out{suffix}"
    if kind == "symlink":
        (tmp_path / "target").write_text("kept")
        path.symlink_to(tmp_path / "target")
        expected = "is a symbolic link"
    else:
        os.mkfifo(path)
        expected = "is a FIFO"
    _refused([*argv, str(path)], capsys, tmp_path, rf"{flag} '{re.escape(str(path))}' {expected}")
    assert path.is_symlink() if kind == "symlink" else not path.is_file()
    with pytest.raises(LQGObsError, match=expected):
        write_text_atomically(path, "x")  # the writer refuses it too


class _FullDisk:
    """A file whose every write fails as on a full disk (ENOSPC)."""

    def __init__(self, handle):
        self.handle = handle

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.handle.close()

    def write(self, data):
        import errno

        raise OSError(errno.ENOSPC, "No space left on device")


def test_a_full_disk_names_the_file(tmp_path, monkeypatch, capsys):
    """ENOSPC simulated in the atomic writer's write: the error and the CLI's one line name
    the output file, and neither it nor its temporary file is left behind."""
    import errno
    import os

    real = os.fdopen
    target = tmp_path / "s.json"

    def full_disk():
        monkeypatch.setattr(os, "fdopen", lambda fd, mode: _FullDisk(real(fd, mode)))

    full_disk()
    with pytest.raises(OSError) as caught:
        write_json_atomically(target, {"a": 1})
    monkeypatch.undo()
    assert caught.value.errno == errno.ENOSPC and caught.value.filename == str(target)
    assert list(tmp_path.iterdir()) == []

    def write_summary(args):
        full_disk()
        write_json_atomically(target, {})
        return 0

    monkeypatch.setattr("lqgobs_drake.cli.scenarios.cmd_scenarios", write_summary)
    code = main(["scenarios"])
    monkeypatch.undo()
    err = capsys.readouterr().err
    assert code == 2 and err == f"lqgobs: error: No space left on device: {target}\n", err
    assert list(tmp_path.iterdir()) == []


def test_the_directory_of_an_output_that_takes_no_files_is_named(capsys, tmp_path):
    line = _refused(["run", "disc", "--record", "/proc/x.html"], capsys, tmp_path, "/proc")
    assert "'/proc' is not a regular directory" in line and "No such file" not in line
    line = _refused(["run", "disc", "--record", "/nonexist/x.html"], capsys, tmp_path, "/nonex")
    assert "directory '/nonexist' does not exist" in line


class _SlowClock:
    """A clock for the selector's module that advances 50 ms at each reading: every cycle
    then takes 50 ms, longer than the 33.3 ms period (an overrun), whatever the machine."""

    def __init__(self):
        self.now = 0.0

    def perf_counter(self):
        self.now += 0.05
        return self.now

    def sleep(self, seconds):
        self.now += seconds


def test_a_team_run_reports_its_overruns_overall_and_per_robot(monkeypatch, capsys, tmp_path):
    import lqgobs_drake.systems.selector as selector_module

    monkeypatch.setattr(selector_module, "time", _SlowClock())
    summary_path = tmp_path / "team.json"
    code = main(["run", "swap-4", "--duration", "0.5", "--summary", str(summary_path)])
    monkeypatch.undo()
    out = capsys.readouterr().out
    assert code == 0
    s = json.loads(summary_path.read_text())
    robots = s["robots"]
    # Every cycle overran (50 ms > 33.3 ms): each robot's count is its cycles; the team's the sum.
    cycles = s["cycles"]
    assert [r["overrun_cycles"] for r in robots] == [cycles // 4] * 4 and cycles > 0
    assert s["overrun_cycles"] == cycles
    per = ", ".join(f"{r['name']} {r['overrun_cycles']}" for r in robots)
    assert (
        f"WARNING: {cycles} overrun cycles (computation longer than the control period: {per})"
        in out
    )


def test_stop_on_stall_ends_a_stalled_run_and_is_checked(tmp_path, capsys):
    """A path through a wall: the run ends at the stall with --stop-on-stall (the summary's
    simulated time is the stall's), and goes on to its duration without it."""
    wall = tmp_path / "wall.yaml"
    wall.write_text(
        "name: wall\nrobot: {type: planar, radius: 0.1}\nstart: [0.0, 0.0]\n"
        "path: [[0.0, 0.0], [4.0, 0.0]]\n"
        "obstacles:\n  - {type: box, center: [2.0, 0.0], size: [0.2, 4.0]}\nduration: 8.0\n"
    )
    summary = tmp_path / "s.json"
    argv = ["run", str(wall), "--seed", "1", "--summary", str(summary)]
    assert main([*argv, "--stop-on-stall", "3"]) == 0
    s = json.loads(summary.read_text())
    assert s["stalled"] and s["simulated_s"] == pytest.approx(s["stall_time_s"], abs=0.05)
    line = capsys.readouterr().out.splitlines()[0]
    assert f"STALLED at [{s['stall_position'][0]:.2f}, " in line
    assert (
        "(1 stall, " in line
        and "s without progress in all): the LQG-Obstacle of obstacles[0]" in line
    )
    assert main(argv) == 0
    assert json.loads(summary.read_text())["simulated_s"] == pytest.approx(8.0)
    capsys.readouterr()
    _refused(
        ["run", "disc", "--stop-on-stall", "2.5"],
        capsys,
        tmp_path,
        r"--stop-on-stall must be >= 3 s.*got 2\.5$",
    )
