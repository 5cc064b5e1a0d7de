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
        (_bad(duration=-1), "field 'duration' must be > 0"),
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
