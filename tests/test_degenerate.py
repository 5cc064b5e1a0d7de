"""Degenerate situations, each with its documented outcome."""

import numpy as np
import pytest

from lqgobs_drake import Disc, LQGObstacle, PlanarRobot, ScenarioError, load_scenario
from lqgobs_drake.core.selection.selection import GuidingPath, Selection, select_target
from lqgobs_drake.scenario import scenario_from_dict
from lqgobs_drake.simulate import run_scenario

WALL = {"type": "box", "center": [2.0, 0.0], "size": [0.2, 4.0]}


def scenario(**changes):
    data = {
        "name": "degenerate",
        "robot": {"type": "planar", "radius": 0.1},
        "start": [0.0, 0.0],
        "path": [[0.0, 0.0], [4.0, 0.0]],
        "obstacles": [],
        "duration": 8.0,
    }
    data.update(changes)
    return scenario_from_dict(data, "degenerate.yaml")


@pytest.mark.parametrize(
    "start, state",
    [([2.0, 0.0], "inside"), ([1.95, 1.0], "inside"), ([1.8, 0.0], "touching")],
)
def test_start_in_or_touching_an_obstacle_is_refused(start, state):
    # The wall's face is at x = 1.9; a robot of radius 0.1 at x = 1.8 touches it.
    with pytest.raises(ScenarioError, match=rf"degenerate.yaml: start .* {state} obstacles\[0\]"):
        scenario(start=start, obstacles=[WALL])


def test_start_just_clear_of_an_obstacle_is_accepted():
    assert scenario(start=[1.79, 0.0], path=[[0.0, 0.0]], obstacles=[WALL]).start[0] == 1.79


def test_start_touching_a_disc_is_refused():
    with pytest.raises(ScenarioError, match=r"touching obstacles\[1\] \(clearance"):
        scenario(
            robot={"type": "planar", "radius": 0.5},
            obstacles=[WALL, {"type": "disc", "center": [0.0, 1.0], "radius": 0.5}],
        )


def test_goal_inside_an_obstacle_is_refused():
    with pytest.raises(ScenarioError, match=r"goal \(the last point of 'path'\) \[2.0, 0.0\]"):
        scenario(path=[[0.0, 0.0], [2.0, 0.0]], obstacles=[WALL])


def test_builtin_scenarios_pass_the_checks():
    for name in ("disc", "l-corridor"):
        assert load_scenario(name).name == name


def test_path_through_a_wall_stops_short_without_collision():
    result = run_scenario(scenario(obstacles=[WALL]), seed=1)
    s = result.summary
    assert not s["collided"] and not s["reached_goal"]
    assert s["min_clearance_m"] > 0.3
    # It never passes the wall's face (x = 1.9 − radius 0.1) and settles in front of it.
    assert result.positions[:, 0].max() < 1.5
    assert 0.5 < result.positions[-1, 0] < 1.5
    assert s["final_distance_to_goal_m"] > 2.5
    # Candidates before the wall stay free: the robot stops short, it is not blocked.
    assert s["blocked_cycles"] == 0
    assert np.all(result.status[:, 1] < 20)  # candidate 20 (x = 2.0) is never chosen


def test_corridor_narrower_than_the_robot_stops_short():
    # A 0.3 m gap between two blocks (x from 2.0 to 3.0); the robot is 0.4 m wide.
    blocks = [
        {"type": "box", "center": [2.5, 0.85], "size": [1.0, 1.4]},
        {"type": "box", "center": [2.5, -0.85], "size": [1.0, 1.4]},
    ]
    result = run_scenario(
        scenario(robot={"type": "planar", "radius": 0.2}, path=[[0, 0], [5, 0]], obstacles=blocks),
        seed=2,
    )
    s = result.summary
    assert not s["collided"] and not s["reached_goal"] and s["min_clearance_m"] > 0.3
    assert result.positions[:, 0].max() < 1.6  # the gap starts at x = 2.0


def test_no_free_candidate_for_every_cycle_holds_safely():
    # The whole path lies behind a wall: every cycle is blocked; the robot holds its start.
    wall = {"type": "box", "center": [1.5, 0.0], "size": [0.2, 4.0]}
    result = run_scenario(
        scenario(path=[[2.5, 0.0], [4.0, 0.0]], obstacles=[wall]), seed=3, stall_seconds=None
    )
    s = result.summary
    assert s["cycles"] == 240 and s["blocked_cycles"] == 240
    assert not s["collided"] and not s["reached_goal"]
    assert np.all(result.status[:, 1] == -1)
    np.testing.assert_allclose(result.targets, 0.0)  # the held target is the start
    assert np.max(np.linalg.norm(result.positions, axis=1)) < 1.0  # noise about the start


class _Scripted:
    """An obstacle stand-in whose membership answers are scripted (to reach every fallback)."""

    def __init__(self, robot, inside_last, inside_here):
        self.robot, self.answers = robot, np.array([inside_last, inside_here])

    def furthest_free(self, x_hat, targets):
        return -1

    def contains(self, x_hat, targets):
        return self.answers

    def risk(self, x_hat, targets):  # (J, k): the last target (the goal) is the least risky
        return np.tile(np.arange(len(targets), 0, -1.0), (2, 1))


@pytest.mark.parametrize(
    "inside_last, inside_here, fallback, expected",
    [
        (False, False, "last_target", [3.0, 1.0]),
        (True, False, "stop", [0.5, -0.25]),
        (True, True, "least_risk", [1.0, 0.0]),
    ],
)
def test_blocked_fallbacks(inside_last, inside_here, fallback, expected):
    robot = PlanarRobot()
    x_hat = np.array([0.5, -0.25, 1.0, 0.0])
    sel = select_target(
        _Scripted(robot, inside_last, inside_here), GuidingPath([[0, 0], [1, 0]]), x_hat, [3, 1]
    )
    assert isinstance(sel, Selection) and sel.blocked and sel.index == -1
    assert sel.fallback == fallback
    np.testing.assert_allclose(sel.target, expected)


def test_stop_fallback_with_a_real_obstacle():
    # Heading at 2 m/s for a disc just ahead of the path: every candidate (the path lies
    # through the disc's shadow) and the held target are inside; stopping here is free.
    robot = PlanarRobot()
    obstacle = LQGObstacle(robot, [Disc((2.5, 0.0), 0.5)], p=0.01)
    path = GuidingPath([[3.5, 0.0], [5.0, 0.0]], 0.1)
    x_hat = np.array([0.0, 0.0, 0.5, 0.0])
    sel = select_target(obstacle, path, x_hat, [4.0, 0.0])
    assert sel.blocked and sel.fallback == "stop"
    np.testing.assert_allclose(sel.target, [0.0, 0.0])
