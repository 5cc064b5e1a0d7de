"""Robot limits: the defaults of every robot, the scenario's ``limits:`` field (overrides, off,
one-line errors naming the file and field through ``lqgobs check``), the start-state
refusal, the tilt octagon's bound on the true tilt, and the MPC peers' box."""

import re

import numpy as np
import pytest
from pydrake.common.eigen_geometry import AngleAxis
from pydrake.math import RotationMatrix

from lqgobs_drake.cli import main
from lqgobs_drake.core.model.limits import DEFAULT_LIMIT_SHARE
from lqgobs_drake.errors import LQGObsError
from lqgobs_drake.peers.factory import (
    MpcOptions,
    default_input_limit,
    mpc_input_limit,
    mpc_settings,
)
from lqgobs_drake.robots import PlanarRobot, Point3DRobot, QuadrotorRobot
from lqgobs_drake.robots.quadrotor.model import TILT_OCTAGON, quadrotor_limits, true_tilt
from lqgobs_drake.robots.quadrotor.params import QuadrotorParams
from lqgobs_drake.scenario import scenario_from_dict

HOVER = QuadrotorParams().hover_force()  # N, m g = 4.9

PLANAR = """name: lim
robot: {{type: planar, radius: 0.1{extra}}}
start: [0, 0]
{velocity}path: [[0, 0], [4, 0]]
obstacles: []
"""
QUAD = """name: limq
robot: {{type: quadrotor, radius: 0.3{extra}}}
start: [1, 1, 1]
path: [[1, 1, 1], [3, 1, 1]]
obstacles: []
"""
TEAM = """name: limt
robots:
  - {{name: a, type: planar, radius: 0.2, start: [0, 0], path: [[0, 0], [4, 0]]}}
  - {{name: b, type: planar, radius: 0.2, start: [0, 3], path: [[0, 3], [4, 3]]{extra}}}
obstacles: []
"""


def _planar(extra="", velocity=""):
    return PLANAR.format(extra=extra, velocity=velocity)


# -- defaults, one place per robot ------------------------------------------------------------
def test_double_integrator_defaults():
    for cls, d in ((PlanarRobot, 2), (Point3DRobot, 3)):
        lim = cls(limits="default").limits
        np.testing.assert_array_equal(lim.input_lower, -3.0 * np.ones(d))
        np.testing.assert_array_equal(lim.input_upper, 3.0 * np.ones(d))
        # state rows pick the velocity of x = (p, v)
        np.testing.assert_array_equal(lim.state_rows, np.hstack([np.zeros((d, d)), np.eye(d)]))
        np.testing.assert_array_equal(lim.state_upper, 2.0 * np.ones(d))
        np.testing.assert_array_equal(lim.state_lower, -2.0 * np.ones(d))
        assert lim.share == DEFAULT_LIMIT_SHARE and lim.input_names[0] == "acceleration_x"


def test_quadrotor_defaults():
    lim = QuadrotorRobot(limits="default").limits
    f_max = 2 * HOVER
    np.testing.assert_array_equal(lim.input_lower, [-4, -4, -4, 0])
    np.testing.assert_allclose(lim.input_upper, [4, 4, 4, f_max], rtol=0, atol=1e-15)
    x = np.zeros(13)
    x[6:9] = [0.3, -0.2, 0.7]  # rotation vector
    x[9:12] = [1.0, 2.0, 3.0]  # body rates
    x[12] = 4.0  # rotor force
    s = 1 / np.sqrt(2)
    expected = [0.3, -0.2, s * 0.1, s * 0.5, 1.0, 2.0, 3.0, 4.0]
    np.testing.assert_allclose(lim.state_rows @ x, expected, rtol=0, atol=1e-15)
    np.testing.assert_allclose(lim.state_upper, [0.5] * 4 + [4] * 3 + [f_max], atol=1e-15)
    np.testing.assert_allclose(lim.state_lower, [-0.5] * 4 + [-4] * 3 + [0], atol=1e-15)
    assert lim.num_state_rows == 8 and lim.input_names[3] == "thrust*"


def test_limits_are_on_by_default():
    """Every robot model has its type's limits unless told otherwise, in code and in a file."""
    for robot in (PlanarRobot(), Point3DRobot(), QuadrotorRobot()):
        expected = type(robot)(limits="default").limits
        np.testing.assert_array_equal(robot.limits.input_upper, expected.input_upper)
        np.testing.assert_array_equal(robot.limits.state_upper, expected.state_upper)


def test_limits_can_be_turned_off_and_given_in_code():
    assert PlanarRobot(limits=None).limits is None
    assert QuadrotorRobot(limits=None).limits is None
    mine = quadrotor_limits(body_rate=2.0, tilt=None)
    assert QuadrotorRobot(limits=mine).limits is mine
    assert np.all(np.isinf(mine.state_upper[:4]))


# -- overrides ---------------------------------------------------------------------------------
def _model(text, tmp_path, name="s.yaml"):
    path = tmp_path / name
    path.write_text(text)
    import yaml

    return scenario_from_dict(yaml.safe_load(text), str(path))


def test_planar_overrides(tmp_path):
    s = _model(_planar(", limits: {acceleration: [1.0, 2.0], speed: null, share: 0.2}"), tmp_path)
    lim = s.robot_model().limits
    np.testing.assert_array_equal(lim.input_upper, [1.0, 2.0])
    np.testing.assert_array_equal(lim.input_lower, [-1.0, -2.0])
    assert np.all(np.isinf(lim.state_upper)) and lim.share == 0.2
    # one field given: the other keeps its default
    lim = _model(_planar(", limits: {speed: 1.5}"), tmp_path).robot_model().limits
    np.testing.assert_array_equal(lim.input_upper, [3.0, 3.0])
    np.testing.assert_array_equal(lim.state_upper, [1.5, 1.5])
    for off in ("off", "false", "'off'"):
        assert _model(_planar(f", limits: {off}"), tmp_path).robot_model().limits is None


def test_quadrotor_overrides(tmp_path):
    text = QUAD.format(extra=", limits: {thrust: [1.0, 8.0], body_rate: [2, 2, 1], tilt: 0.3}")
    lim = _model(text, tmp_path).robot_model().limits
    np.testing.assert_array_equal(lim.input_lower, [-2, -2, -1, 1.0])
    np.testing.assert_array_equal(lim.input_upper, [2, 2, 1, 8.0])
    np.testing.assert_array_equal(lim.state_upper, [0.3] * 4 + [2, 2, 1, 8.0])
    np.testing.assert_array_equal(lim.state_lower, [-0.3] * 4 + [-2, -2, -1, 1.0])
    assert _model(QUAD.format(extra=", limits: off"), tmp_path).robot_model().limits is None


def test_team_entry_overrides(tmp_path):
    s = _model(TEAM.format(extra=", limits: {acceleration: 1.0}"), tmp_path)
    a, b = (s.robot_scenario(n).robot_model().limits for n in ("a", "b"))
    # an entry without ``limits`` has the type's defaults; the other overrides one field
    np.testing.assert_array_equal(a.input_upper, [3.0, 3.0])
    np.testing.assert_array_equal(a.state_upper, [2.0, 2.0])
    np.testing.assert_array_equal(b.input_upper, [1.0, 1.0])
    np.testing.assert_array_equal(b.state_upper, [2.0, 2.0])


# -- one line naming the file and the field, exit code 2 -------------------------------------
BAD = [
    # NaN, negative, zero, unknown keys, wrong size, bad share
    (_planar(", limits: {acceleration: .nan}"), r"'robot.limits.acceleration' must be finite"),
    (_planar(", limits: {acceleration: -1.0}"), r"'robot.limits.acceleration' must be > 0"),
    (_planar(", limits: {acceleration: 0}"), r"'robot.limits.acceleration' must be > 0"),
    (_planar(", limits: {speed: 0.0}"), r"'robot.limits.speed' must be > 0"),
    (_planar(", limits: {speed: [1, .inf]}"), r"'robot.limits.speed' must be finite"),
    (_planar(", limits: {speed: [1, 2, 3]}"), r"'robot.limits.speed' must be a number or 2"),
    (_planar(", limits: {speed: fast}"), r"'robot.limits.speed' must be a number, got 'fast'"),
    (_planar(", limits: {accel: 1}"), r"'robot.limits' has unknown keys \['accel'\]"),
    (_planar(", limits: {share: 1.0}"), r"'robot.limits.share' must be < 1"),
    (_planar(", limits: {share: 0}"), r"'robot.limits.share' must be > 0"),
    (_planar(", limits: sometimes"), r"'robot.limits' must be a mapping"),
    (_planar(", input_limit: 3.0"), r"'robot.input_limit' is not supported: .*'robot.limits'"),
    # the quadrotor: a range that cannot hover, a negative floor, lower above upper
    (QUAD.format(extra=", limits: {thrust: [0, 4.9]}"), r"'robot.limits.thrust' .* cannot hover"),
    (QUAD.format(extra=", limits: {thrust: [5.0, 9.0]}"), r"'robot.limits.thrust' .* cannot hov"),
    (QUAD.format(extra=", limits: {thrust: [-1, 9.8]}"), r"'robot.limits.thrust\[0\]' must be >="),
    (QUAD.format(extra=", limits: {thrust: [9.8, 1]}"), r"'robot.limits.thrust': the lower bound"),
    (QUAD.format(extra=", limits: {thrust: 9.8}"), r"'robot.limits.thrust' must be \[LO, HI\]"),
    (QUAD.format(extra=", limits: {thrust: [0, .nan]}"), r"'robot.limits.thrust\[1\]' must be fi"),
    (QUAD.format(extra=", limits: {body_rate: 0}"), r"'robot.limits.body_rate' must be > 0"),
    (QUAD.format(extra=", limits: {tilt: -0.1}"), r"'robot.limits.tilt' must be > 0"),
    (QUAD.format(extra=", limits: {tilt: 1.6}"), r"'robot.limits.tilt' must be < π/2"),
    (QUAD.format(extra=", limits: {speed: 1}"), r"'robot.limits' has unknown keys \['speed'\]"),
    (QUAD.format(extra=", input_limit: 8"), r"'robot.input_limit' is not supported.*thrust"),
    # a robots: entry is named by its index
    (TEAM.format(extra=", limits: {acceleration: 0}"), r"'robots\[1\].limits.acceleration' must"),
    (TEAM.format(extra=", input_limit: 2"), r"'robots\[1\].input_limit' is not supported"),
    # a start beyond the limits
    (_planar(velocity="start_velocity: [100000.0, 0]\n"), r"'start_velocity' \[1e\+05, 0\]"),
    (_planar(velocity="start_velocity: [0, 2.5]\n"), r"'start_velocity' .*velocity_y = 2.5"),
]


@pytest.mark.parametrize(("text", "pattern"), BAD)
def test_bad_limits_are_one_line_exit_2(text, pattern, tmp_path, capsys):
    path = tmp_path / "bad.yaml"
    path.write_text(text)
    assert main(["check", str(path)]) == 2
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("lqgobs: error: "), lines
    assert str(path) in lines[0]
    assert re.search(pattern, lines[0]), lines[0]


def test_a_start_within_the_limits_is_accepted(tmp_path):
    # 1.9 m/s per axis is inside the 2 m/s bound; a speed bound given as null bounds nothing;
    # with the limits off the start is still held to the type's default (physical) limits
    _model(_planar(velocity="start_velocity: [1.9, -1.9]\n"), tmp_path)
    text = _planar(", limits: {speed: null}", velocity="start_velocity: [100000.0, 0]\n")
    _model(text, tmp_path)
    _model(_planar(", limits: off", velocity="start_velocity: [1.9, 0]\n"), tmp_path)
    with pytest.raises(Exception, match="start_velocity"):
        _model(_planar(", limits: off", velocity="start_velocity: [100000.0, 0]\n"), tmp_path)


# -- the tilt octagon bounds the true tilt ----------------------------------------------------
def _drake_tilt(r) -> float:
    """arccos(R_zz) of R = exp([r]), by Drake's AngleAxis (an oracle independent of
    ``true_tilt``'s closed form)."""
    theta = float(np.linalg.norm(r))
    if theta == 0.0:
        return 0.0
    R = RotationMatrix(AngleAxis(theta, np.asarray(r) / theta)).matrix()
    return float(np.arccos(np.clip(R[2, 2], -1.0, 1.0)))


def test_tilt_octagon_bounds_the_true_tilt():
    theta_max = 0.5
    rng = np.random.default_rng(0)
    # the octagon's boundary: 8 vertices at radius θ_max / cos(π/8), and its edges
    angles = np.pi / 8 + np.arange(8) * np.pi / 4
    vertex = theta_max / np.cos(np.pi / 8)
    pts = [vertex * np.array([np.cos(a), np.sin(a)]) for a in angles]
    for k in range(8):  # points along each edge
        a, b = pts[k], pts[(k + 1) % 8]
        pts += [a + t * (b - a) for t in np.linspace(0, 1, 9)]
    # and random points inside (rejection sampling in the square)
    inside = rng.uniform(-vertex, vertex, size=(4000, 2))
    inside = inside[np.all(np.abs(inside @ TILT_OCTAGON.T) <= theta_max, axis=1)]
    xy = np.vstack([np.array(pts), inside])
    assert np.all(np.abs(xy @ TILT_OCTAGON.T) <= theta_max + 1e-12)  # all in the octagon
    worst = 0.0
    for yaw in (0.0, 0.05, -0.2, 0.5, 1.5, -3.0):
        for p in xy:
            r = np.array([p[0], p[1], yaw])
            tilt = _drake_tilt(r)
            x = np.zeros(13)
            x[6:9] = r
            # the closed form of true_tilt against Drake's rotation (1e-12 rad: rounding)
            assert abs(float(true_tilt(x)) - tilt) < 1e-12
            # the tilt never exceeds |(r_x, r_y)| (yaw only shrinks it; 1e-12: rounding)
            assert tilt <= np.linalg.norm(p) + 1e-12
            worst = max(worst, tilt)
    # the bound θ_max / cos(π/8) = 0.5412 rad is reached at the vertices without yaw
    assert worst == pytest.approx(vertex, abs=1e-12)
    assert vertex == pytest.approx(0.5412, abs=1e-4)
    assert _drake_tilt(np.array([theta_max, 0.0, 0.0])) == pytest.approx(theta_max, abs=1e-12)


# -- the MPC peers' box on u − ū ---------------------------------------------------------------
def test_mpc_box_comes_from_the_limits():
    assert default_input_limit("planar") == 3.0 and default_input_limit("point3d") == 3.0
    # body rates ±4 about 0 and the force [0, 2 m g] about m g: ±m g
    assert default_input_limit("quadrotor") == pytest.approx((4.0, 4.0, 4.0, HOVER), abs=1e-12)
    quad = QuadrotorRobot()
    asym = quadrotor_limits(thrust=(1.0, 2 * HOVER))
    # the largest box about ū inside [1, 9.8]: min(9.8 − 4.9, 4.9 − 1) = 3.9
    box = mpc_input_limit(asym, quad.controller_gains()[3])
    assert box == pytest.approx((4.0, 4.0, 4.0, HOVER - 1.0), abs=1e-12)
    assert mpc_input_limit(None, np.zeros(2)) is None
    s = mpc_settings("cc-mpc", robot_type="planar", p=0.01, period=1 / 30, limits=None)
    assert s.input_limit is None
    lim = PlanarRobot.limits_from_spec({"acceleration": [1.0, 2.0]}, "robot.limits", "x.yaml")
    s = mpc_settings("mpc", robot_type="planar", p=0.01, period=0.1, limits=lim, u_bar=[0, 0])
    assert s.input_limit == (1.0, 2.0)
    # the user's box replaces the robot's (and its type's defaults); the robot's is the default
    mine = MpcOptions(input_limit=0.5)
    s = mpc_settings("mpc", robot_type="planar", p=0.01, period=0.1, limits=lim, u_bar=[0, 0],
                     options=mine)  # fmt: skip
    assert s.input_limit == 0.5
    s = mpc_settings("mpc", robot_type="planar", p=0.01, period=0.1, options=mine)
    assert s.input_limit == 0.5
    with pytest.raises(LQGObsError, match="robot type must be one of"):
        default_input_limit("tank")
