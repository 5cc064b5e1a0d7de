"""The scenario layer's rules: typed numbers, the run settings' ranges shared with the command
line, and guiding paths planned on use, not on load."""

import copy
import pickle
import re
import textwrap

import numpy as np
import pytest
import yaml

from lqgobs_drake import ScenarioError, load_scenario
from lqgobs_drake import scenario as scenario_module
from lqgobs_drake.cli import main
from lqgobs_drake.scenario import DURATION_MAX, NOISE_SCALE_MAX, scenario_from_dict

PLANAR = {
    "name": "typed",
    "robot": {
        "type": "planar",
        "radius": 0.1,
        "limits": {"acceleration": 3.0},
        "motion_noise": (0.01 * np.eye(4)).tolist(),
    },
    "start": [0.0, 0.0],
    "start_velocity": [0.0, 0.0],
    "path": [[0.0, 0.0], [3.0, 0.0]],
    "obstacles": [
        {"type": "disc", "center": [1.5, 1.0], "radius": 0.3},
        {"type": "box", "center": [1.5, -1.0], "size": [1.0, 0.2], "yaw": 0.1},
        {
            "type": "disc",
            "center": [5.0, 5.0],
            "radius": 0.2,
            "velocity": [0.1, 0.0],
            "tracked": {"position_std": 0.05, "velocity_std": 0.5, "rate": 10.0},
        },
        {"type": "disc", "radius": 0.2, "waypoints": [[0.0, 6.0, 6.0], [1.0, 7.0, 6.0]]},
    ],
    "p": 0.01,
    "noise_scale": 1.0,
    "duration": 10.0,
    "goal_tolerance": 0.15,
    "candidate_spacing": 0.05,
}
GOAL = {
    "name": "goal",
    "robot": {"type": "planar", "radius": 0.1},
    "start": [0.0, 0.0],
    "goal": [3.0, 0.0],
    "planning": {"margin": 0.2},
    "obstacles": [{"type": "box", "center": [1.5, 0.0], "size": [0.4, 1.0]}],
}
TEAM = {
    "name": "team",
    "robots": [
        {"name": "a", "type": "planar", "radius": 0.2, "start": [0.0, 0.0], "goal": [4.0, 0.0]},
        {"name": "b", "type": "planar", "radius": 0.2, "start": [4.0, 2.0], "path": [[0, 2]]},
    ],
    "obstacles": [],
}
QUAD = {
    "name": "quad",
    "robot": {"type": "quadrotor", "radius": 0.3},
    "start": [0.0, 0.0, 1.0],
    "path": [[0.0, 0.0, 1.0], [3.0, 0.0, 1.0]],
    "obstacles": [{"type": "box", "center": [1.5, 2.0, 1.0], "size": [1, 1, 1], "rpy": [0, 0, 1]}],
}

# (base mapping, where the number is (keys and indices), the field the error names)
NUMERIC_FIELDS = [
    (PLANAR, ("p",), "p"),
    (PLANAR, ("noise_scale",), "noise_scale"),
    (PLANAR, ("duration",), "duration"),
    (PLANAR, ("goal_tolerance",), "goal_tolerance"),
    (PLANAR, ("candidate_spacing",), "candidate_spacing"),
    (PLANAR, ("robot", "radius"), "robot.radius"),
    (PLANAR, ("robot", "limits", "acceleration"), "robot.limits.acceleration"),
    (PLANAR, ("robot", "motion_noise", 0, 0), "robot.motion_noise"),
    (PLANAR, ("start", 0), "start"),
    (PLANAR, ("start_velocity", 1), "start_velocity"),
    (PLANAR, ("path", 1, 0), "path[1]"),
    (PLANAR, ("obstacles", 0, "center", 1), "obstacles[0].center"),
    (PLANAR, ("obstacles", 0, "radius"), "obstacles[0].radius"),
    (PLANAR, ("obstacles", 1, "size", 0), "obstacles[1].size"),
    (PLANAR, ("obstacles", 1, "yaw"), "obstacles[1].yaw"),
    (PLANAR, ("obstacles", 2, "velocity", 0), "obstacles[2].velocity"),
    (PLANAR, ("obstacles", 2, "tracked", "position_std"), "obstacles[2].tracked.position_std"),
    (PLANAR, ("obstacles", 2, "tracked", "velocity_std"), "obstacles[2].tracked.velocity_std"),
    (PLANAR, ("obstacles", 2, "tracked", "rate"), "obstacles[2].tracked.rate"),
    (PLANAR, ("obstacles", 3, "waypoints", 1, 0), "obstacles[3].waypoints[1]"),
    (GOAL, ("goal", 0), "goal"),
    (GOAL, ("planning", "margin"), "planning.margin"),
    (TEAM, ("robots", 1, "radius"), "robots[1].radius"),
    (TEAM, ("robots", 0, "start", 1), "robots[0].start"),
    (TEAM, ("robots", 0, "goal", 0), "robots[0].goal"),
    (QUAD, ("obstacles", 0, "rpy", 2), "obstacles[0].rpy"),
]


def _with(base: dict, where: tuple, value) -> dict:
    data = copy.deepcopy(base)
    node = data
    for key in where[:-1]:
        node = node[key]
    node[where[-1]] = value
    return data


def _get(base: dict, where: tuple):
    node = base
    for key in where:
        node = node[key]
    return node


@pytest.mark.parametrize(
    "base, where, field", NUMERIC_FIELDS, ids=[f for _, _, f in NUMERIC_FIELDS]
)
def test_a_number_written_as_a_string_is_refused_naming_the_field(base, where, field):
    scenario_from_dict(copy.deepcopy(base), "m.yaml")  # the base itself is valid
    text = str(_get(base, where))  # the same number, quoted
    with pytest.raises(ScenarioError) as caught:
        scenario_from_dict(_with(base, where, text), "m.yaml")
    message = str(caught.value)
    assert message.startswith(f"m.yaml: field '{field}'"), message
    assert repr(text) in message, message


def test_a_quoted_number_in_a_file_is_refused_by_the_loader_and_by_lqgobs(tmp_path, capsys):
    path = tmp_path / "quoted.yaml"
    path.write_text(
        textwrap.dedent("""
        name: quoted
        robot: {type: planar, radius: "0.3"}
        start: [0.0, 0.0]
        path: [[0.0, 0.0], [3.0, 0.0]]
        obstacles: []
    """)
    )
    with pytest.raises(ScenarioError, match=r"field 'robot\.radius' must be a number, got '0\.3'"):
        load_scenario(path)
    assert main(["check", str(path)]) == 2
    err = capsys.readouterr().err
    assert "field 'robot.radius' must be a number, got '0.3'" in err, err


def test_yaml_exponent_numbers_are_numbers(tmp_path):
    """``1e1`` is a number in YAML 1.2 (PyYAML alone reads it as a string)."""
    path = tmp_path / "exp.yaml"
    path.write_text(
        "name: exp\nrobot: {type: planar, radius: 1e-1}\nstart: [0, 0]\npath: [[0, 0], [3, 0]]\n"
        "obstacles: []\nduration: 1e1\np: 5E-2\n"
    )
    s = load_scenario(path)
    assert (s.duration, s.p, s.robot_radius) == (10.0, 0.05, 0.1)


# -- the run settings: one rule for the file and the flags ---------------------------------
@pytest.mark.parametrize(
    "field, value, flag, pattern",
    [
        ("noise_scale", 1e3, "--noise-scale", rf"must be in \[0, {NOISE_SCALE_MAX:g}\], got 1000$"),
        ("noise_scale", -0.5, "--noise-scale", r"must be in \[0, 100\], got -0\.5$"),
        ("duration", 1e5, "--duration", rf"must be in \(0, {DURATION_MAX:g}\] simulated .*100000$"),
        ("duration", 0.0, "--duration", r"must be in \(0, 3600\] simulated seconds, got 0$"),
        ("p", 1.5, "--p", r"must be in \(0, 1\], got 1\.5$"),
        ("p", 0.0, "--p", r"must be in \(0, 1\], got 0$"),
    ],
)
def test_a_setting_lqgobs_refuses_is_refused_by_the_loader_naming_the_same_field(
    field, value, flag, pattern, tmp_path, capsys
):
    path = tmp_path / "bad.yaml"
    path.write_text(
        "name: bad\nrobot: {type: planar, radius: 0.1}\nstart: [0, 0]\npath: [[0, 0], [3, 0]]\n"
        f"obstacles: []\n{field}: {value!r}\n"
    )
    with pytest.raises(ScenarioError) as caught:
        load_scenario(path)
    loader = str(caught.value)
    assert loader.startswith(f"{path}: field '{field}' ") and re.search(pattern, loader), loader
    assert main(["run", str(path)]) == 2
    err = capsys.readouterr().err.strip()
    assert err == f"lqgobs: error: {loader}", err  # the CLI says what the loader says
    # the flag with the same value is refused by the same rule, naming the flag
    assert main(["run", "disc", flag, repr(value)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith(f"lqgobs: error: {flag} must be in") and re.search(pattern, err), err
    with pytest.raises(ScenarioError, match=f"field '{field}' " + pattern):
        load_scenario("disc").with_overrides(**{field: value})


def test_the_flag_and_the_field_share_one_message():
    from lqgobs_drake.cli.common import check_noise_scale
    from lqgobs_drake.scenario import check_setting

    with pytest.raises(ScenarioError) as flag:
        check_noise_scale(101.0)
    with pytest.raises(ScenarioError) as field:
        check_setting("noise_scale", 101.0, "x.yaml: field 'noise_scale'")
    assert str(flag.value) == "--noise-scale must be in [0, 100], got 101"
    assert str(field.value) == "x.yaml: field 'noise_scale' must be in [0, 100], got 101"


# -- planning on use ---------------------------------------------------------------------
def _refuse_planning(*args, **kwargs):
    raise AssertionError("planned while loading")


def test_a_goal_file_loads_without_planning_and_plans_on_use(tmp_path, monkeypatch):
    path = tmp_path / "goal.yaml"
    path.write_text(
        "name: goal\nrobot: {type: planar, radius: 0.1}\nstart: [0, 0]\ngoal: [3, 0]\n"
        "planning: {margin: 0.2}\nobstacles:\n  - {type: box, center: [1.5, 0], size: [0.4, 1]}\n"
    )
    monkeypatch.setattr(scenario_module, "plan_guiding_path", _refuse_planning)
    s = load_scenario(path)
    assert s.planning_pending and s.robot_names == ("robot",)
    np.testing.assert_array_equal(s.goal, [3.0, 0.0])  # known without planning
    quieter = s.with_overrides(noise_scale=0.5, duration=3.0)  # neither plans
    assert quieter.planning_pending
    monkeypatch.undo()

    calls = []
    real = scenario_module.plan_guiding_path

    def counted(*args, **kwargs):
        calls.append(1)
        return real(*args, **kwargs)

    monkeypatch.setattr(scenario_module, "plan_guiding_path", counted)
    path_points = s.path  # the first reading plans
    assert len(calls) == 1 and not s.planning_pending
    assert s.planned is not None and s.planned.full_margin
    np.testing.assert_array_equal(path_points, s.planned.points)
    # the planned path goes round the box, keeping the radius and margin (an exact oracle:
    # the box's signed distance along each segment, ``planning.segment_clearance``)
    from lqgobs_drake.planning import segment_clearance

    clearance, _ = segment_clearance(s.obstacles, s.path, 0.1)
    assert clearance >= 0.2 - 1e-6, clearance
    assert s.robots[0].planned is s.planned and s.plan() is s
    assert len(calls) == 1  # cached: read again, planned once


def test_an_unreachable_goal_loads_and_is_refused_on_use_and_by_lqgobs_check(tmp_path, capsys):
    # the goal [3, 0] is walled in on every side by four boxes (no path exists at margin 0)
    walls = [
        {"type": "box", "center": c, "size": z}
        for c, z in (([2, 0], [0.2, 2.2]), ([4, 0], [0.2, 2.2]), ([3, 1], [2.2, 0.2]))
        + (([3, -1], [2.2, 0.2]),)
    ]
    data = _with(GOAL, ("obstacles",), walls)
    scenario = scenario_from_dict(copy.deepcopy(data), "wall.yaml")  # nothing planned yet
    assert scenario.planning_pending
    with pytest.raises(ScenarioError, match=r"^wall\.yaml: field 'goal' \[3, 0\] is unreachable"):
        scenario.plan()
    with pytest.raises(ScenarioError, match="is unreachable"):
        scenario.path  # noqa: B018 -- reading the path plans, and fails the same way
    path = tmp_path / "wall.yaml"
    path.write_text(yaml.safe_dump(data))
    assert main(["check", str(path)]) == 2
    assert "field 'goal' [3, 0] is unreachable" in capsys.readouterr().err


def test_a_copy_for_a_worker_and_a_change_of_the_world_plan_in_this_world(monkeypatch):
    calls = []
    real = scenario_module.plan_guiding_path

    def counted(obstacles, *args, **kwargs):
        calls.append(len(obstacles))
        return real(obstacles, *args, **kwargs)

    monkeypatch.setattr(scenario_module, "plan_guiding_path", counted)
    s = scenario_from_dict(copy.deepcopy(GOAL), "goal.yaml")
    copied = pickle.loads(pickle.dumps(s))  # a worker's copy: planned once, before pickling
    assert calls == [1] and not copied.planning_pending
    np.testing.assert_array_equal(copied.path, s.path)
    assert calls == [1]  # neither the copy nor the original plans again
    # a new world keeps the path planned among the original obstacle (one box, not none)
    fresh = scenario_from_dict(copy.deepcopy(GOAL), "goal.yaml")
    empty = fresh.with_overrides(obstacles=())
    assert calls == [1, 1] and not empty.planning_pending and empty.obstacles == ()
    assert len(empty.path) > 2  # the detour round the box, not the line start -> goal
