"""The README is part of the product: its commands and examples must stay true."""

import json
import math
import re
import shlex
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
README = (ROOT / "README.md").read_text()


def _bash_blocks():
    return re.findall(r"```bash\n(.*?)```", README, re.S)


def test_ci_runs_the_readme_test_command():
    test_command = _bash_blocks()[1].strip()
    assert "pytest" in test_command
    ci = (ROOT / ".ci" / "run").read_text()
    assert test_command in ci.splitlines()


def _setup_run_argv(tmp_path, duration: float) -> tuple[list[str], dict]:
    """The ``lqgobs run ...`` part of the README's first set-up command as an argv for
    ``cli.main``, with its output paths moved into ``tmp_path`` and ``--duration`` added;
    also the options as given in the README."""
    section = README.split("## Set-up: two commands", 1)[1]
    command = re.search(r"```bash\n(.*?)```", section, re.S).group(1).strip()
    (run_part,) = [p.strip() for p in command.split("&&") if "lqgobs run" in p]
    words = shlex.split(run_part)
    assert words[0].endswith("lqgobs") and words[1] == "run", words
    argv, options = words[1:], {}
    for flag in ("--record", "--summary", "--seed"):
        assert flag in argv, f"the README's set-up command has no {flag}: {run_part}"
        i = argv.index(flag) + 1
        options[flag] = argv[i]
        if flag != "--seed":
            argv[i] = str(tmp_path / Path(argv[i]).name)
    return [*argv, "--duration", str(duration)], options


def _strict_loads(text: str):
    def refuse(token):
        raise AssertionError(f"non-standard JSON token {token}")

    return json.loads(text, parse_constant=refuse)


def test_setup_command_runs_a_scenario_and_writes_its_recording(tmp_path, capsys):
    from lqgobs_drake import load_scenario
    from lqgobs_drake.cli import main
    from lqgobs_drake.visualization.meshcat import (
        PLANAR_DRAWING_HEIGHT,
        animation_seconds,
        recording_commands,
    )

    duration = 1.5  # short, and before the goal: the run lasts exactly this long
    argv, options = _setup_run_argv(tmp_path, duration)
    name = argv[1]
    assert main(argv) == 0
    assert "reached the goal" not in capsys.readouterr().out
    summary = _strict_loads((tmp_path / Path(options["--summary"]).name).read_text())
    assert summary["scenario"] == name and summary["seed"] == int(options["--seed"])
    assert summary["simulated_s"] == pytest.approx(duration, abs=1e-9)
    assert not summary["reached_goal"] and summary["time_to_goal_s"] is None
    clearance = summary["min_clearance_m"]
    assert isinstance(clearance, float) and math.isfinite(clearance) and clearance > 0
    assert not summary["collided"]
    # One cycle every 1/30 s from t = 0; ±1 for the cycle at the last instant.
    assert abs(summary["cycles"] - 30 * duration) <= 1, summary["cycles"]
    assert 0 <= summary["blocked_cycles"] <= summary["cycles"]
    assert 0 < summary["selector_ms_median"] <= summary["selector_ms_p95"]

    # The recording replays a Meshcat scene of this scenario.
    scenario = load_scenario(name)
    commands = recording_commands((tmp_path / Path(options["--record"]).name).read_text())
    objects = {c["path"]: c["object"] for c in commands if c["type"] == "set_object"}
    k = len(scenario.obstacles)
    assert k > 0
    obstacles = sorted(p for p in objects if re.fullmatch(r"/drake/visualizer/obstacle_\d+", p))
    assert obstacles == sorted(f"/drake/visualizer/obstacle_{i}" for i in range(k))
    for path in ("guiding_path", "trajectory", "target"):
        assert f"/drawing/{path}" in objects, path
    vertices = objects["/drawing/guiding_path"]["geometries"][0]["data"]["attributes"]
    drawn = vertices["position"]["array"].reshape(-1, 3)
    lifted = np.hstack([scenario.path, np.full((len(scenario.path), 1), PLANAR_DRAWING_HEIGHT)])
    np.testing.assert_allclose(drawn, lifted, atol=1e-6)  # float32 vertices: 1e-6 m
    trajectory = objects["/drawing/trajectory"]["geometries"][0]["data"]["attributes"]
    flown = trajectory["position"]["array"].reshape(-1, 3)
    assert flown.shape[0] > 10 and np.linalg.norm(flown[0, :2] - scenario.start) < 0.1
    # The animation covers the run: its last key frame at the duration (one 1/30 s frame).
    assert animation_seconds(commands) == pytest.approx(duration, abs=1 / 30 + 1e-9)


def test_python_examples_run():
    blocks = re.findall(r"```python\n(.*?)```", README, re.S)
    assert len(blocks) >= 2
    namespaces = []
    for block in blocks:
        namespace: dict = {}
        exec(compile(block, "README.md", "exec"), namespace)  # noqa: S102
        namespaces.append(namespace)
    assert namespaces[0]["inside"].tolist() == [True, False]
    # "Your own robot": Drake's quadrotor has left the start for the guiding path's first
    # corner (the take-off runs at most 1 m ahead) and the selector ran every 1/30 s.
    (own,) = [ns for ns in namespaces if "add_lqg_obstacle_controller" in ns]
    start, corner = own["scenario"].start, own["scenario"].path[1]
    assert np.linalg.norm(own["position"] - corner) < np.linalg.norm(start - corner) - 0.5
    assert own["status"][3] >= 59 and own["status"][0] == 0.0  # cycles, not blocked


def test_readme_lists_the_builtin_scenarios():
    from lqgobs_drake import builtin_scenarios

    for name in builtin_scenarios():
        assert name in README
