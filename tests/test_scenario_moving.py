"""Scenario files of a moving world: moving obstacles, tracked ones, several robots, input
limits; each bad input is one message naming the file and the field."""

import copy
import dataclasses

import numpy as np
import pytest

from lqgobs_drake import ScenarioError, load_scenario
from lqgobs_drake.core.geometry.shapes import Box, Disc
from lqgobs_drake.core.moving.moving import MovingObstacle
from lqgobs_drake.robots.quadrotor import QuadrotorParams
from lqgobs_drake.scenario import (
    DEFAULT_ACCELERATION_NOISE,
    DEFAULT_TRACKING_RATE,
    SINGLE_ROBOT_NAME,
    MovingObstacleSpec,
    RobotEntry,
    TrackedOptions,
    scenario_from_dict,
)

WALL = {"type": "box", "center": [3.0, -1.0], "size": [6.0, 0.2]}

#: One robot, a static wall and three moving obstacles (velocity, waypoints, tracked).
MOVING = {
    "name": "moving",
    "robot": {"type": "planar", "radius": 0.1},
    "start": [0.0, 0.0],
    "path": [[0.0, 0.0], [6.0, 0.0]],
    "obstacles": [
        {"type": "disc", "center": [3.0, -3.0], "radius": 0.25, "velocity": [0.0, 1.4]},
        WALL,
        {"type": "box", "size": [0.4, 0.4], "waypoints": [[0, 5, 2], [2, 5, 0], [4, 5, -2]]},
        {
            "type": "disc",
            "center": [1.0, 3.0],
            "radius": 0.3,
            "velocity": [0.5, 0.0],
            "tracked": {"position_std": 0.05, "velocity_std": 0.5},
        },
    ],
}

#: Two planar robots, one with a path (default limits), one with a goal and its own limits.
TWO = {
    "name": "two",
    "robots": [
        {"name": "a", "type": "planar", "radius": 0.2, "start": [0, 0], "path": [[0, 0], [6, 6]]},
        {
            "name": "b",
            "type": "planar",
            "radius": 0.2,
            "start": [6, 6],
            "goal": [0, 0],
            "limits": {"acceleration": 2.0},
        },
    ],
    "obstacles": [],
    "p": 0.05,
    "duration": 12.0,
}


def _with(base, *path_and_value):
    """A deep copy of ``base`` with ``data[k1][k2]... = value`` (value None: deleted)."""
    data = copy.deepcopy(base)
    *keys, value = path_and_value
    node = data
    for k in keys[:-1]:
        node = node[k]
    if value is None:
        del node[keys[-1]]
    else:
        node[keys[-1]] = value
    return data


# -- parsing ---------------------------------------------------------------------------------
def test_moving_obstacles_are_parsed_apart_from_the_static_ones():
    s = scenario_from_dict(MOVING, "m.yaml")
    assert len(s.obstacles) == 1 and isinstance(s.obstacles[0], Box)  # the static world only
    np.testing.assert_array_equal(s.obstacles[0].center, [3.0, -1.0])
    walker, box, tracked = s.moving
    assert all(isinstance(m, MovingObstacleSpec) for m in s.moving)
    assert [m.index for m in s.moving] == [0, 2, 3] and walker.name == "obstacles[0]"
    # velocity: exact values; oracle: constant velocity, position = centre + v t
    assert isinstance(walker.shape, Disc) and walker.shape.radius == 0.25 and walker.known
    np.testing.assert_array_equal(walker.velocity, [0.0, 1.4])
    assert walker.waypoints is None and walker.tracked is None
    np.testing.assert_allclose(walker.position(2.0), [3.0, -0.2], rtol=0, atol=1e-12)
    assert walker.position(np.array([0.0, 1.0])).shape == (2, 2)
    # waypoints without a centre: the centre is their position at t = 0
    np.testing.assert_array_equal(box.waypoints, [[0, 5, 2], [2, 5, 0], [4, 5, -2]])
    np.testing.assert_array_equal(box.shape.center, [5.0, 2.0])
    np.testing.assert_allclose(box.position(3.0), [5.0, -1.0], rtol=0, atol=1e-12)
    np.testing.assert_allclose(box.position(9.0), [5.0, -2.0], rtol=0, atol=1e-12)  # held
    np.testing.assert_array_equal(box.shape_at(2.0).center, [5.0, 0.0])
    np.testing.assert_array_equal(box.shape_at(2.0).size, [0.4, 0.4])
    # tracked: the given stds, the documented defaults
    assert not tracked.known
    assert tracked.tracked == TrackedOptions(
        position_std=0.05,
        velocity_std=0.5,
        rate=DEFAULT_TRACKING_RATE,
        acceleration_noise=DEFAULT_ACCELERATION_NOISE,
    )
    assert tracked.tracked.period == pytest.approx(0.1, rel=1e-15)
    belief = tracked.tracked.first_belief(tracked.position(0.0))
    np.testing.assert_array_equal(belief.mean, [1.0, 3.0, 0.0, 0.0])
    np.testing.assert_allclose(np.diag(belief.covariance), [0.0025, 0.0025, 0.25, 0.25])
    # the core's obstacle: the true motion, known
    obs = tracked.to_moving_obstacle()
    assert isinstance(obs, MovingObstacle) and not obs.uncertain
    np.testing.assert_array_equal(obs.velocity, [0.5, 0.0])


def test_tracked_options_and_a_consistent_centre():
    tracked = {"position_std": 0.1, "velocity_std": 0.0, "rate": 30, "acceleration_noise": 0.2}
    data = _with(MOVING, "obstacles", 3, "tracked", tracked)
    data = _with(data, "obstacles", 2, "center", [5.0, 2.0])  # agrees with the waypoints
    s = scenario_from_dict(data, "m.yaml")
    assert s.moving[2].tracked == TrackedOptions(0.1, 0.0, 30.0, 0.2)
    np.testing.assert_array_equal(s.moving[1].shape.center, [5.0, 2.0])


def test_a_single_robot_file_is_a_one_element_robots():
    limits = {"acceleration": 1.5}
    s = scenario_from_dict(_with(MOVING, "robot", "limits", limits), "m.yaml")
    (entry,) = s.robots
    assert isinstance(entry, RobotEntry) and entry.name == SINGLE_ROBOT_NAME == "robot"
    assert s.robot_names == ("robot",) and entry.spec is s.robot
    assert entry.spec.options == {"limits": limits}
    assert entry.start is s.start and entry.path is s.path and entry.planning is None
    np.testing.assert_array_equal(s.robot_model().limits.input_upper, [1.5, 1.5])
    # overriding the top-level fields keeps the entry in step (and its limits)
    moved = s.with_overrides(start=np.array([0.5, 0.0]))
    np.testing.assert_array_equal(moved.robots[0].start, [0.5, 0.0])
    np.testing.assert_array_equal(moved.robot_model().limits.input_upper, [1.5, 1.5])
    # without the field, the type's defaults (on by default)
    default = scenario_from_dict(MOVING, "m.yaml").robot_model().limits
    np.testing.assert_array_equal(default.input_upper, [3.0, 3.0])


def test_builtin_single_robot_scenarios_are_unchanged():
    # today's values, from the files; the new fields are the one robot and no moving world
    corridor = load_scenario("l-corridor")
    assert corridor.robot.type == "planar" and corridor.robot.radius == 0.1
    np.testing.assert_array_equal(corridor.path, [[0, 0], [8, 0], [8, 8]])
    assert len(corridor.obstacles) == 6 and corridor.moving == ()
    assert (corridor.p, corridor.duration, corridor.goal_tolerance) == (0.01, 30.0, 0.2)
    window = load_scenario("3-window")
    assert window.robot.type == "quadrotor" and len(window.obstacles) == 18
    np.testing.assert_array_equal(window.start, [9.2, 2.5, 1.5])
    assert (window.p, window.candidate_spacing) == (0.03, 0.2)
    for s in (corridor, window, load_scenario("disc")):
        assert s.robot_names == ("robot",) and s.robot.options == {} and s.moving == ()
        assert s.robots[0].spec is s.robot and s.robots[0].path is s.path


def test_several_robots():
    s = scenario_from_dict(TWO, "two.yaml")
    a, b = s.robots
    assert s.robot_names == ("a", "b") and s.dim == 2
    assert (a.spec.type, a.spec.radius, a.spec.options, a.planning) == ("planar", 0.2, {}, None)
    np.testing.assert_array_equal(a.path, [[0, 0], [6, 6]])
    # a goal robot without static obstacles: the straight line, not planned
    assert b.planned is None and b.spec.options == {"limits": {"acceleration": 2.0}}
    np.testing.assert_array_equal(b.planning.goal, [0, 0])
    np.testing.assert_array_equal(b.path, [[6, 6], [0, 0]])
    np.testing.assert_array_equal(b.start_velocity, [0, 0])
    # the top-level fields are the first robot's (documented)
    assert s.robot is a.spec and s.start is a.start and s.path is a.path


def test_robot_scenario_is_one_robots_view_of_the_shared_world():
    data = _with(TWO, "obstacles", [{"type": "disc", "center": [3, -2], "radius": 0.3}])
    data["obstacles"].append({"type": "disc", "center": [0, 4], "radius": 0.2, "velocity": [1, 0]})
    s = scenario_from_dict(data, "two.yaml")
    b = s.robot_scenario("b")
    assert b.robot_names == ("b",) and b.robot is s.robots[1].spec
    np.testing.assert_array_equal(b.robot_model().limits.input_upper, [2.0, 2.0])
    np.testing.assert_array_equal(b.start, [6, 6])
    np.testing.assert_array_equal(b.goal, [0, 0])
    # with a static obstacle the goal robot's path is planned, as in the single-robot form
    assert b.planned is s.robots[1].planned and b.planned is not None
    np.testing.assert_array_equal(b.path, b.planned.points)
    assert b.obstacles == s.obstacles and b.moving == s.moving and len(b.moving) == 1
    assert (b.p, b.duration, b.noise_scale, b.bound) == (0.05, 12.0, 1.0, "ellipsoid")
    a = s.robot_scenario("a")
    assert a.planned is None and a.robot.options == {}
    np.testing.assert_array_equal(a.path, [[0, 0], [6, 6]])
    with pytest.raises(ScenarioError, match=r"^two.yaml: no robot named 'c'"):
        s.robot_scenario("c")
    # a shared run setting overridden on the world reaches every view
    assert s.with_overrides(p=0.02).robot_scenario("b").p == 0.02


def test_a_multi_robot_scenario_refuses_per_robot_overrides():
    s = scenario_from_dict(TWO, "two.yaml")
    with pytest.raises(ScenarioError, match=r"\['start'\] of a multi-robot scenario"):
        s.with_overrides(start=np.zeros(2))
    with pytest.raises(ScenarioError, match="are its first robot's"):
        dataclasses.replace(s, start=np.ones(2))


def test_mixed_three_d_robots_share_one_space():
    data = {
        "name": "mixed",
        "robots": [
            {"name": "q", "type": "quadrotor", "radius": 0.3, "start": [1, 1, 1],
             "path": [[1, 1, 1], [4, 1, 1]], "limits": {"body_rate": 3.0}},
            {"name": "p-3", "type": "point3d", "radius": 0.2, "start": [4, 3, 1],
             "path": [[4, 3, 1], [1, 3, 1]], "motion_noise": np.eye(6).tolist()},
        ],
        "obstacles": [{"type": "sphere", "center": [2.5, 2, 1], "radius": 0.3}],
    }  # fmt: skip
    s = scenario_from_dict(data, "mixed.yaml")
    assert s.dim == 3 and s.robot_names == ("q", "p-3")
    assert s.robot_scenario("q").robot_model().limits.input_upper[0] == 3.0
    assert set(s.robots[1].spec.options) == {"motion_noise"}


# -- bad input: one message naming the file and the field ----------------------------------
def _entry(**changes):
    entry = dict(TWO["robots"][1])
    entry.update(changes)
    return entry


QUAD = {
    "name": "q",
    "robot": {"type": "quadrotor", "radius": 0.3},
    "start": [1, 1, 1],
    "path": [[1, 1, 1], [3, 1, 1]],
    "obstacles": [],
}
HOVER = QuadrotorParams().m * QuadrotorParams().g  # N: the quadrotor's hover thrust


@pytest.mark.parametrize(
    "data, message",
    [
        # a moving obstacle on a robot's start at t = 0
        (
            _with(MOVING, "obstacles", 0, "center", [0.2, 0.0]),
            r"field 'obstacles\[0\]' \(moving\) at t = 0 s overlaps the robot at 'start'",
        ),
        (
            _with(
                TWO,
                "obstacles",
                [
                    {
                        "type": "disc",
                        "center": [6, 5.5],
                        "radius": 0.4,
                        "waypoints": [[0, 6, 5.5], [3, 6, 0]],
                    }
                ],
            ),
            r"field 'obstacles\[0\]' \(moving\) .* robot 'b' at 'robots\[1\].start'",
        ),
        # two robots starting in contact (0.4 m apart, radii adding to 0.4 m)
        (
            _with(TWO, "robots", 1, "start", [0.4, 0.0]),
            r"field 'robots\[1\].start' puts robot 'b' in contact with robot 'a'",
        ),
        # waypoints out of time order, before t = 0, a centre that disagrees
        (
            _with(MOVING, "obstacles", 2, "waypoints", [[0, 5, 2], [2, 5, 0], [1, 5, -2]]),
            r"field 'obstacles\[2\].waypoints\[2\]' has time 1 s, not after 2 s",
        ),
        (
            _with(MOVING, "obstacles", 2, "waypoints", [[-1, 5, 2], [2, 5, 0]]),
            r"field 'obstacles\[2\].waypoints\[0\]' has time -1 s",
        ),
        (
            _with(MOVING, "obstacles", 2, "center", [5.0, 1.0]),
            r"field 'obstacles\[2\].center' \[5.0, 1.0\] is not the waypoints' position",
        ),
        # limits (the full table is in tests/test_scenario_limits.py)
        (
            _with(TWO, "robots", 1, "limits", "acceleration", 0),
            r"field 'robots\[1\].limits.acceleration' must be > 0",
        ),
        (
            _with(TWO, "robots", 1, "input_limit", 2.0),
            r"field 'robots\[1\].input_limit' is not supported: give the input bounds as "
            r"'robots\[1\].limits'",
        ),
        (
            _with(QUAD, "robot", "limits", {"thrust": [0, HOVER]}),
            r"field 'robot.limits.thrust' \[0, 4.9\] N cannot hover",
        ),
        # unknown keys
        (
            _with(TWO, "robots", 1, _entry(speed=1.0)),
            r"field 'robots\[1\]' has unknown keys \['speed'\]",
        ),
        (
            _with(MOVING, "obstacles", 3, "tracked", "rate", 0),
            r"field 'obstacles\[3\].tracked.rate' must be > 0",
        ),
        (
            _with(MOVING, "obstacles", 3, "tracked", "noise", 1.0),
            r"field 'obstacles\[3\].tracked' has unknown keys \['noise'\]",
        ),
        (
            _with(MOVING, "obstacles", 3, "tracked", "position_std", None),
            r"field 'obstacles\[3\].tracked.position_std' is missing",
        ),
        # both forms
        (
            TWO | {"robot": {"type": "planar"}},
            r"fields 'robots' and \['robot'\] are both given",
        ),
        # a velocity of the wrong dimension, or NaN
        (
            _with(MOVING, "obstacles", 0, "velocity", [1.0, 0.0, 0.0]),
            r"field 'obstacles\[0\].velocity' must be a list of 2 numbers",
        ),
        (
            _with(MOVING, "obstacles", 0, "velocity", [float("nan"), 0.0]),
            r"field 'obstacles\[0\].velocity' must be finite",
        ),
        (
            _with(MOVING, "obstacles", 0, "waypoints", [[0, 3, -3]]),
            r"field 'obstacles\[0\]' moves: give exactly one of 'velocity'",
        ),
        # robots: names, dimensions, the type's own options and the paths
        (_with(TWO, "robots", 1, "name", "a"), r"'robots\[1\].name' 'a' is taken by robots\[0\]"),
        (_with(TWO, "robots", 1, "name", "b c"), r"'robots\[1\].name' must be a non-empty"),
        (_with(TWO, "robots", 1, "name", ""), r"'robots\[1\].name' must be a non-empty"),
        (_with(TWO, "robots", 0, "name", None), r"field 'robots\[0\].name' is missing"),
        (
            _with(TWO, "robots", 1, _entry(type="point3d", start=[6, 6, 0], goal=[0, 0, 0])),
            r"field 'robots\[1\].type' 'point3d' is 3-D but robots\[0\] is 2-D",
        ),
        (
            _with(TWO, "robots", 1, "measurement_noise", [[1, 2], [2, 1]]),
            r"field 'robots\[1\].measurement_noise' is not positive semidefinite",
        ),
        (_with(TWO, "robots", 1, "path", [[6, 6], [1, 1]]), r"fields 'robots\[1\].path' and "),
        (_with(TWO, "robots", 0, "path", None), r"field 'robots\[0\].path' is missing"),
        (_with(TWO, "robots", 0, "start", [0]), r"'robots\[0\].start' must be a list of 2"),
        (_with(TWO, "robots", []), r"field 'robots' must be a non-empty list"),
        (
            _with(TWO, "robots", 1, "goal", [6.3, 6.1]),  # 0.32 m from a's goal
            r"field 'robots\[1\].goal' puts robot 'b' in contact with robot 'a'",
        ),
        (
            _with(
                _with(TWO, "robots", 0, "path", [[0, 0], [3, 0]]),
                "obstacles",
                [{"type": "disc", "center": [6.5, 6], "radius": 0.4}],
            ),
            r"robots\[1\].start \[6.0, 6.0\] puts robot 'b' \(radius 0.2 m\) inside obstacles\[0\]",
        ),
    ],
)
def test_bad_moving_worlds_name_field_and_file(data, message):
    with pytest.raises(ScenarioError, match=message) as info:
        scenario_from_dict(data, "my.yaml")
    text = str(info.value)
    assert text.startswith("my.yaml: ") and text.count("my.yaml") == 1 and "\n" not in text


def test_static_obstacles_are_named_by_their_index_in_the_file():
    # obstacles[0] moves: the wall is obstacles[1] of the file (obstacles[0] of the scenario)
    data = _with(MOVING, "start", [3.0, -1.0])
    with pytest.raises(ScenarioError, match=r"start \[3.0, -1.0\] .* inside obstacles\[1\]"):
        scenario_from_dict(data, "m.yaml")


def test_a_quadrotor_thrust_limit_just_above_hover_is_accepted():
    data = _with(QUAD, "robot", "limits", {"thrust": [0.0, 1.01 * HOVER]})
    s = scenario_from_dict(data, "q.yaml")
    limits = s.robot_model().limits
    assert limits.input_upper[3] == pytest.approx(1.01 * HOVER, rel=1e-15)
    assert limits.input_lower[3] == 0.0


# -- the built-in moving worlds ----------------------------------------------------------------
def test_builtin_crossing():
    s = load_scenario("crossing")
    (walker,) = s.moving
    assert walker.known and walker.shape.radius == 0.25
    np.testing.assert_array_equal(walker.velocity, [0.0, 1.4])
    assert s.duration == 30.0 and len(s.obstacles) == 8 and s.robot_names == ("robot",)
    # oracle: the disc (grown by its radius) is inside the corridor |y| < 1.2 m from
    # (4.1 - 1.45)/1.4 = 1.89 s to (4.1 + 1.45)/1.4 = 3.96 s, at x = 4 m in the doorways
    assert walker.position(1.85)[1] < -1.45 < walker.position(1.95)[1]
    assert walker.position(3.9)[1] < 1.45 < walker.position(4.0)[1]
    for t in np.linspace(0.0, 7.0, 71):
        dist = min(float(o.signed_distance(walker.position(t))) for o in s.obstacles)
        assert dist > walker.shape.radius, t  # it walks through the doorways, not the walls
    corridor = load_scenario("l-corridor")
    np.testing.assert_array_equal(s.path, corridor.path)
    np.testing.assert_array_equal(s.start, corridor.start)


def test_builtin_swaps():
    four = load_scenario("swap-4")
    assert four.robot_names == ("a", "b", "c", "d") and four.obstacles == ()
    for r in four.robots:
        assert r.spec.radius == 0.2
        np.testing.assert_allclose(r.goal, [6.0, 6.0] - r.start, rtol=0, atol=1e-12)
        np.testing.assert_allclose((r.start + r.goal) / 2, [3.0, 3.0], rtol=0, atol=1e-12)
    eight = load_scenario("swap-8")
    assert len(eight.robots) == 8 and len(set(eight.robot_names)) == 8
    for r in eight.robots:
        assert np.linalg.norm(r.start) == pytest.approx(4.0, rel=1e-9)
        np.testing.assert_allclose(r.goal, -r.start, rtol=0, atol=1e-12)
        assert r.planning is not None and r.planned is None and len(r.path) == 2


def test_builtin_quad_swap():
    s = load_scenario("quad-swap")
    assert s.robot_names == ("east", "west") and s.dim == 3
    east, west = s.robots
    assert east.spec.type == west.spec.type == "quadrotor" and east.spec.radius == 0.3
    np.testing.assert_array_equal(east.start, west.goal)
    np.testing.assert_array_equal(west.start, east.goal)
    # both paths cross the wall x = 5 m at the window's centre, square-on
    for r in s.robots:
        inside = [p for p in r.path if 4.0 < p[0] < 6.0]
        np.testing.assert_allclose(np.array(inside)[:, 1:], [[2.5, 1.75]] * 2, rtol=0, atol=0)
    # oracle: a 1.6 m window leaves 0.5 m beside a 0.3 m sphere at its centre
    clear = min(float(o.signed_distance(np.array([5.0, 2.5, 1.75]))) for o in s.obstacles)
    assert clear == pytest.approx(0.8, rel=1e-12)
    assert s.robot_scenario("west").robot_names == ("west",)
