"""Property-based tests (hypothesis): bad input anywhere gives an ``LQGObsError`` with a
message, never a crash inside numpy or Drake."""

import math

import numpy as np
import pytest
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

from lqgobs_drake import (
    Box,
    Disc,
    LQGObsError,
    LQGObstacle,
    PlanarRobot,
    Scenario,
    ScenarioError,
    Sphere,
)
from lqgobs_drake.core.selection.selection import GuidingPath
from lqgobs_drake.scenario import scenario_from_dict

SETTINGS = settings(
    max_examples=150,
    deadline=None,
    derandomize=True,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much],
)

# -- strategies --------------------------------------------------------------------------
finite = st.floats(min_value=-20, max_value=20, allow_nan=False, allow_infinity=False)
weird_number = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True),
    st.integers(min_value=-(10**400), max_value=10**400),
    st.just(True),
    st.text(max_size=4),
    st.none(),
    st.complex_numbers(max_magnitude=10),
)
scalar = st.one_of(finite, weird_number)
garbage = st.recursive(
    st.one_of(scalar, st.binary(max_size=3)),
    lambda inner: st.one_of(
        st.lists(inner, max_size=4),
        st.dictionaries(st.one_of(st.text(max_size=6), st.integers()), inner, max_size=3),
        st.tuples(inner, inner),
    ),
    max_leaves=8,
)


def point(dim):
    return st.one_of(
        st.lists(finite, min_size=dim, max_size=dim),
        st.lists(scalar, min_size=0, max_size=dim + 1),
        garbage,
    )


def obstacle_entry(dim):
    disc = st.fixed_dictionaries(
        {"type": st.sampled_from(["disc", "sphere"]), "center": point(dim), "radius": scalar}
    )
    box = st.fixed_dictionaries(
        {"type": st.just("box"), "center": point(dim), "size": point(dim)},
        optional={"yaw": scalar, "rpy": point(3)},
    )
    return st.one_of(disc, box, garbage, st.fixed_dictionaries({"type": garbage}))


@st.composite
def scenario_dicts(draw):
    robot_type = draw(st.sampled_from(["planar", "quadrotor"]))
    dim = 2 if robot_type == "planar" else 3
    data = {
        "name": draw(st.one_of(st.just("fuzz"), garbage)),
        "robot": draw(
            st.one_of(
                st.fixed_dictionaries({"type": st.just(robot_type)}, optional={"radius": scalar}),
                garbage,
            )
        ),
        "start": draw(point(dim)),
        "path": draw(st.one_of(st.lists(point(dim), max_size=4), garbage)),
        "obstacles": draw(st.one_of(st.lists(obstacle_entry(dim), max_size=3), garbage)),
    }
    for key in (
        "p",
        "bound",
        "noise_scale",
        "duration",
        "goal_tolerance",
        "candidate_spacing",
        "start_velocity",
        "description",
    ):
        if draw(st.booleans()):
            data[key] = draw(st.one_of(scalar, garbage, st.sampled_from(["ellipsoid", "x"])))
    drop = draw(st.lists(st.sampled_from(sorted(data)), max_size=2))
    for key in drop:
        data.pop(key, None)
    if draw(st.booleans()):
        data[draw(st.one_of(st.text(max_size=5), st.integers()))] = draw(scalar)
    return data


def expect_clean(fn, *args, error=LQGObsError, **kwargs):
    """Call ``fn``: it must succeed or raise ``error`` with a non-empty message."""
    try:
        return fn(*args, **kwargs)
    except error as exc:
        assert str(exc).strip(), f"{type(exc).__name__} without a message"
        return exc


# -- the scenario loader -------------------------------------------------------------------
_BASE = {"name": "b", "robot": {"type": "planar"}, "start": [0, 0], "path": [[1, 1]]}


@SETTINGS
@given(scenario_dicts())
@example({**_BASE, "obstacles": [], "p": 10**400})  # crashed: OverflowError
@example({**_BASE, "obstacles": [], "start": [10**400, 0]})  # crashed: OverflowError
@example({**_BASE, "obstacles": [{"type": ["box"]}]})  # crashed: unhashable type
@example({**_BASE, "obstacles": [], 1: 2, "zz": 3})  # crashed: sorting int and str keys
@example({**_BASE, "obstacles": [], "candidate_spacing": 1e-300, "path": [[0, 0], [1, 1]]})
@example({**_BASE, "obstacles": [{"type": "disc", "center": [1e308, -1e308], "radius": 1e308}]})
def test_scenario_loader_never_crashes(data):
    out = expect_clean(scenario_from_dict, data, "fuzz.yaml", error=ScenarioError)
    if isinstance(out, Scenario):
        assert out.path.ndim == 2 and out.path.shape[1] == out.dim
        assert np.all(np.isfinite(out.path)) and np.all(np.isfinite(out.start))
        assert 0 < out.p <= 1 and out.duration > 0 and out.candidate_spacing > 0
    else:
        assert "fuzz.yaml" in str(out)


@SETTINGS
@given(st.one_of(garbage, st.lists(garbage)))
def test_scenario_loader_rejects_non_mappings(data):
    if isinstance(data, dict):
        data = {"not a field": data}
    with pytest.raises(ScenarioError, match="fuzz.yaml"):
        scenario_from_dict(data, "fuzz.yaml")


@SETTINGS
@given(
    radius=st.floats(min_value=0.0, max_value=0.5),
    start=st.lists(st.floats(-3, 3), min_size=2, max_size=2),
    center=st.lists(st.floats(-3, 3), min_size=2, max_size=2),
    obstacle_radius=st.floats(min_value=0.05, max_value=2.0),
)
def test_start_in_collision_always_refused(radius, start, center, obstacle_radius):
    clearance = math.dist(start, center) - obstacle_radius - radius
    data = {
        "name": "s",
        "robot": {"type": "planar", "radius": radius},
        "start": start,
        "path": [[10.0, 10.0]],
        "obstacles": [{"type": "disc", "center": center, "radius": obstacle_radius}],
    }
    if clearance <= 1e-7:
        with pytest.raises(ScenarioError, match="start"):
            scenario_from_dict(data)
    elif clearance > 1e-7:
        assert scenario_from_dict(data).robot_radius == radius


# -- the public API ------------------------------------------------------------------------
@SETTINGS
@given(center=point(2), radius=scalar)
def test_disc_and_sphere(center, radius):
    for cls in (Disc, Sphere):
        out = expect_clean(cls, center, radius)
        if not isinstance(out, Exception):
            assert out.radius > 0 and np.all(np.isfinite(out.center))


@SETTINGS
@given(center=point(2), size=point(3), yaw=scalar, rotation=st.one_of(st.none(), garbage))
def test_box(center, size, yaw, rotation):
    out = expect_clean(Box, center, size, yaw=yaw, rotation=rotation)
    if not isinstance(out, Exception):
        assert np.all(out.size > 0) and out.rotation.shape == (out.dim, out.dim)


@SETTINGS
@given(
    radius=scalar,
    noise_scale=scalar,
    Q=st.one_of(st.none(), garbage, st.just(np.eye(3)), st.just(-np.eye(2))),
    motion_noise=st.one_of(st.none(), garbage, st.just(np.full((4, 4), np.nan))),
)
def test_planar_robot(radius, noise_scale, Q, motion_noise):
    def build():
        robot = PlanarRobot(radius=radius, noise_scale=noise_scale, Q=Q, motion_noise=motion_noise)
        return robot, robot.closed_loop  # the model is validated when the loop is built

    out = expect_clean(build)
    if not isinstance(out, Exception):
        robot, loop = out
        assert robot.radius >= 0 and np.all(np.isfinite(loop.L))


@pytest.fixture(scope="module")
def disc_obstacle():
    return LQGObstacle(PlanarRobot(radius=0.1), [Disc((2.0, 0.3), 0.5)], p=0.01)


@SETTINGS
@given(
    obstacles=st.one_of(garbage, st.lists(garbage, max_size=2), st.just([Sphere((0, 0, 0), 1)])),
    p=scalar,
    bound=st.one_of(garbage, st.sampled_from(["ellipsoid", "halfspace"])),
)
def test_lqg_obstacle_constructor(planar_robot, obstacles, p, bound):
    out = expect_clean(LQGObstacle, planar_robot, obstacles, p=p, bound=bound)
    assert isinstance(out, (LQGObstacle, LQGObsError))


@SETTINGS
@given(robot=st.one_of(garbage, st.just(object())))
def test_lqg_obstacle_needs_a_robot(robot):
    with pytest.raises(LQGObsError):
        LQGObstacle(robot, [Disc((2.0, 0.3), 0.5)])


x_hats = st.one_of(
    st.lists(finite, min_size=4, max_size=4),
    st.lists(scalar, max_size=5),
    garbage,
)
target_sets = st.one_of(
    st.lists(st.lists(finite, min_size=2, max_size=2), max_size=3),
    st.lists(st.lists(scalar, max_size=3), max_size=3),
    garbage,
)


@SETTINGS
@given(x_hat=x_hats, targets=target_sets)
def test_contains(disc_obstacle, x_hat, targets):
    out = expect_clean(disc_obstacle.contains, x_hat, targets)
    if not isinstance(out, Exception):
        assert out.dtype == bool and out.ndim == 1


@SETTINGS
@given(
    points=st.one_of(
        st.lists(st.lists(finite, min_size=2, max_size=2), max_size=4),
        st.lists(st.lists(scalar, max_size=4), max_size=3),
        garbage,
    ),
    spacing=st.one_of(scalar, st.just(1e-300)),
)
def test_guiding_path(points, spacing):
    out = expect_clean(GuidingPath, points, spacing)
    if not isinstance(out, Exception):
        assert out.candidates.shape[1] == out.points.shape[1]
        np.testing.assert_allclose(out.candidates[-1], out.goal)
        assert np.all(np.diff(out.arc_length) > 0)
