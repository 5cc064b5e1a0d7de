"""Scenario files: loading, validation messages that name the field and the file."""

import textwrap

import numpy as np
import pytest

from lqgobs_drake import ScenarioError, builtin_scenarios, load_scenario
from lqgobs_drake.scenario import scenario_from_dict

VALID = {
    "name": "mine",
    "robot": {"type": "planar", "radius": 0.1},
    "start": [0.0, 0.0],
    "path": [[0.0, 0.0], [3.0, 0.0]],
    "obstacles": [
        {"type": "disc", "center": [1.5, 1.0], "radius": 0.3},
        {"type": "box", "center": [1.5, -1.0], "size": [1.0, 0.2], "yaw": 0.1},
    ],
}


def test_builtin_scenarios_load():
    names = builtin_scenarios()
    assert {"disc", "l-corridor"} <= set(names)
    for name in names:
        scenario = load_scenario(name)
        assert scenario.name == name and scenario.path.shape[1] == scenario.dim


def test_user_file_loads(tmp_path):
    path = tmp_path / "mine.yaml"
    path.write_text(
        textwrap.dedent("""
        name: mine
        robot: {type: planar, radius: 0.1}
        start: [0.0, 0.0]
        path: [[0.0, 0.0], [3.0, 0.0]]
        obstacles:
          - {type: disc, center: [1.5, 1.0], radius: 0.3}
        p: 0.05
    """)
    )
    scenario = load_scenario(path)
    assert scenario.p == 0.05 and scenario.source == str(path)
    np.testing.assert_allclose(scenario.goal, [3.0, 0.0])


def _bad(**changes):
    data = {k: v for k, v in VALID.items()}
    for key, value in changes.items():
        if value is None:
            data.pop(key)
        else:
            data[key] = value
    return data


@pytest.mark.parametrize(
    "data, message",
    [
        (_bad(path=None), "field 'path' is missing"),
        (_bad(path=[]), "field 'path' must be a non-empty list"),
        (_bad(start=[0.0]), "field 'start' must be a list of 2 numbers"),
        (_bad(p=0.0), r"field 'p'.*\(0, 1\]"),
        (_bad(speed=3), r"unknown field\(s\) \['speed'\]"),
        (_bad(robot={"type": "car"}), "robot.type"),
        (
            _bad(obstacles=[{"type": "disc", "center": [0, 0]}]),
            r"obstacles\[0\].radius' is missing",
        ),
        (
            _bad(obstacles=[{"type": "box", "center": [0, 0], "size": [1, -1]}]),
            r"obstacles\[0\].size' must be positive",
        ),
        (
            _bad(obstacles=[{"type": "sphere", "center": [0, 0, 0], "radius": 1}]),
            "does not fit a 2-D robot",
        ),
        (_bad(bound="tight"), "field 'bound'"),
        (_bad(duration=-1), r"field 'duration' must be in \(0, 3600\] simulated seconds, got -1"),
        (_bad(noise_scale="lots"), "field 'noise_scale' must be a number"),
    ],
)
def test_bad_scenarios_name_field_and_file(data, message):
    with pytest.raises(ScenarioError, match=message) as info:
        scenario_from_dict(data, "my.yaml")
    assert str(info.value).startswith("my.yaml: ")


def test_unknown_and_unreadable(tmp_path):
    with pytest.raises(ScenarioError, match="unknown scenario 'nowhere'"):
        load_scenario("nowhere")
    with pytest.raises(ScenarioError, match="does not exist"):
        load_scenario(tmp_path / "missing.yaml")
    bad = tmp_path / "bad.yaml"
    bad.write_text("name: [unclosed\n")
    with pytest.raises(ScenarioError, match="bad.yaml: not valid YAML"):
        load_scenario(bad)
    not_mapping = tmp_path / "list.yaml"
    not_mapping.write_text("- 1\n- 2\n")
    with pytest.raises(ScenarioError, match="must be a mapping"):
        load_scenario(not_mapping)


def test_overrides_are_validated():
    scenario = load_scenario("disc")
    assert scenario.with_overrides(p=0.05, noise_scale=None).p == 0.05
    with pytest.raises(Exception, match=r"\(0, 1\]"):
        scenario.with_overrides(p=3)


# -- a goal instead of a path: the guiding path is planned at load time ----------------------

#: A 8 m x 6 m room (walls 0.2 m) split by a wall at x = 0 with an opening |y| < GAP_HALF.
GAP_HALF = 1.6


def _room(gap_half=GAP_HALF, **changes):
    wall = [
        {"type": "box", "center": [0.0, -(3.0 + gap_half) / 2], "size": [0.2, 3.0 - gap_half]},
        {"type": "box", "center": [0.0, (3.0 + gap_half) / 2], "size": [0.2, 3.0 - gap_half]},
    ]
    data = {
        "name": "room",
        "robot": {"type": "planar", "radius": 0.1},
        "start": [-2.0, 0.5],
        "goal": [2.0, -0.5],
        "obstacles": [
            {"type": "box", "center": [0.0, -3.1], "size": [8.4, 0.2]},
            {"type": "box", "center": [0.0, 3.1], "size": [8.4, 0.2]},
            {"type": "box", "center": [-4.1, 0.0], "size": [0.2, 6.0]},
            {"type": "box", "center": [4.1, 0.0], "size": [0.2, 6.0]},
            *(wall if gap_half > 0 else [{"type": "box", "center": [0, 0], "size": [0.2, 6.0]}]),
        ],
    }
    data.update(changes)
    return data


def test_goal_plans_the_path_with_the_slack_margin():
    from lqgobs_drake.scenario import PLANNING_SLACK, planning_margin

    scenario = scenario_from_dict(_room(), "room.yaml")
    plan = scenario.planned
    assert plan is not None and plan.full_margin and not scenario.planning_warnings()
    np.testing.assert_array_equal(scenario.path, plan.points)
    np.testing.assert_array_equal(scenario.path[0], [-2.0, 0.5])  # exact ends
    np.testing.assert_array_equal(scenario.goal, [2.0, -0.5])
    m_ss, m = planning_margin(scenario)
    # oracle: the planar robot's Σ_q(∞) is 0.07 I m² (docs/method.md §4, "Culling"), and
    # r_p = 3.035 for d = 2, p = 0.01; 1e-3 relative covers the rounding of those constants
    assert m_ss == pytest.approx(3.0349 * np.sqrt(0.07), rel=1e-3)
    assert m == pytest.approx(PLANNING_SLACK * m_ss, rel=1e-12) and PLANNING_SLACK > 1
    assert plan.margin == pytest.approx(m, rel=1e-12) and plan.clearance >= m
    # the plan is no part of equality; a file giving the planned points loads without one
    import dataclasses

    from lqgobs_drake.scenario import Scenario

    fields = {f.name: f.compare for f in dataclasses.fields(Scenario)}
    assert fields["planned"] is False and fields["planning"] is False and fields["path"]
    given = scenario_from_dict(
        {k: v for k, v in _room().items() if k != "goal"} | {"path": plan.points.tolist()}
    )
    np.testing.assert_array_equal(given.path, scenario.path)
    assert given.planned is None and given.planning is None


def test_planning_options_and_overrides_replan():
    scenario = scenario_from_dict(_room(planning={"margin": 0.3, "seed": 4}), "room.yaml")
    assert scenario.planned.margin == pytest.approx(0.3, rel=1e-12)
    assert scenario.planned.full_margin
    # an explicit margin stays; the default one follows p and the noise scale
    assert scenario.with_overrides(p=0.05).planned.margin == pytest.approx(0.3, rel=1e-12)
    default = scenario_from_dict(_room(), "room.yaml")
    quieter = default.with_overrides(noise_scale=0.5)
    # oracle: the margin scales with the noise standard deviation (a linear-Gaussian loop's
    # covariance scales with the square of the noise scale); 1e-9 is round-off
    assert quieter.planned.margin == pytest.approx(0.5 * default.planned.margin, rel=1e-9)
    assert default.with_overrides(duration=3.0).planned is default.planned  # not replanned


def test_default_margin_no_path_keeps_is_a_warning():
    # a 0.8 m opening: less than 2 (0.1 + 1.0) m, so the slack margin cannot be kept
    scenario = scenario_from_dict(_room(gap_half=0.4), "room.yaml")
    plan = scenario.planned
    assert not plan.full_margin and 0.0 < plan.margin < plan.requested_margin
    # oracle: the opening's half width minus the robot's radius bounds any path's margin;
    # the planner bisects to within 1/64 of the requested margin below the true one
    assert plan.margin <= 0.4 - 0.1 + 1e-9 and plan.margin >= 0.3 - plan.requested_margin / 32
    (line,) = scenario.planning_warnings()
    assert line.startswith("room.yaml: field 'goal': no guiding path keeps the margin")
    assert f"obstacles[{plan.tight_obstacle}]" in line and plan.tight_obstacle in (4, 5)


@pytest.mark.parametrize(
    "data, message",
    [
        (_room() | {"path": [[0.0, 0.0], [1.0, 0.0]]}, "fields 'path' and 'goal' are both given"),
        (_room(goal=[0.0, -2.0]), r"goal \[0.0, -2.0\] puts the robot.*inside obstacles\[4\]"),
        (_room(gap_half=0.0), r"field 'goal' \[2, -0.5\] is unreachable"),
        (_room(planning={"margin": 1.8}), r"field 'planning.margin' 1.8 m: no guiding path"),
        (_room(planning={"seed": -1}), r"field 'planning.seed' must be an integer"),
        (_room(planning={"slack": 2}), r"field 'planning' has unknown keys \['slack'\]"),
        ({k: v for k, v in VALID.items()} | {"planning": {}}, "field 'planning' needs a 'goal'"),
    ],
)
def test_bad_goal_scenarios_name_field_and_file(data, message):
    with pytest.raises(ScenarioError, match=message) as info:
        scenario_from_dict(data, "room.yaml").plan()  # planning's errors come on use
    assert str(info.value).startswith("room.yaml: ") and "\n" not in str(info.value)


def test_builtin_planned_scenarios():
    for name in ("slalom", "forest"):
        scenario = load_scenario(name)
        assert scenario.planned is not None and scenario.planned.full_margin, name
        assert not scenario.planning_warnings()


@pytest.mark.parametrize(
    ("changes", "message"),
    [
        ({"robot": "planar"}, r"field 'robot' must be a mapping such as \{type: planar"),
        ({"p": "high"}, r"^m\.yaml: field 'p' must be a number, got 'high'$"),
        ({"robot": {"type": "walker"}}, r"'robot\.type' must be one of .*'point3d'.*'walker'"),
        (
            {"robot": {"type": "planar", "measurement_noise": [[1, 2], [2, 1]]}},
            r"field 'robot\.measurement_noise' is not positive semidefinite",
        ),
    ],
)
def test_messages_name_the_field_once(changes, message):
    data = {"name": "m", "robot": {"type": "planar"}, "start": [0, 0], "path": [[0, 0], [2, 0]]}
    data["obstacles"] = []
    data.update(changes)
    with pytest.raises(ScenarioError, match=message) as info:
        scenario_from_dict(data, "m.yaml")
    assert str(info.value).count("m.yaml") == 1


def test_a_box_with_both_yaw_and_rpy_is_refused():
    data = {
        "name": "m",
        "robot": {"type": "point3d"},
        "start": [0, 0, 0],
        "path": [[0, 0, 0], [2, 0, 0]],
        "obstacles": [{"type": "box", "center": [1, 1, 1], "size": [1, 1, 1], "yaw": 0.1,
                       "rpy": [0, 0, 0.1]}],
    }  # fmt: skip
    with pytest.raises(ScenarioError, match=r"obstacles\[0\]' gives both 'yaw' and 'rpy'"):
        scenario_from_dict(data, "m.yaml")


def test_a_singular_measurement_noise_is_accepted_and_runs():
    # The README says positive semidefinite: a perfect sensor loads, the model floors it.
    from lqgobs_drake.robots.planar import MEASUREMENT_NOISE_FLOOR

    data = {
        "name": "m",
        "robot": {"type": "planar", "measurement_noise": [[0, 0], [0, 0]]},
        "start": [0, 0],
        "path": [[0, 0], [2, 0]],
        "obstacles": [],
    }
    model = scenario_from_dict(data, "m.yaml").robot_model()
    np.testing.assert_allclose(model.model.measurement_noise, MEASUREMENT_NOISE_FLOOR * np.eye(2))
    np.testing.assert_array_equal(model.measurement_noise, np.zeros((2, 2)))  # simulated as given
    assert np.isfinite(model.closed_loop.K).all()
