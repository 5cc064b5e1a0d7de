"""Guiding paths planned with IRIS + GCS keep their margin, checked against Drake's own signed
distances (an oracle independent of the planner's numpy distances)."""

import json

import numpy as np
import pytest
from pydrake.geometry import Box as DrakeBox
from pydrake.geometry import (
    Cylinder,
    GeometryInstance,
    ProximityProperties,
    SceneGraph,
)
from pydrake.geometry import Sphere as DrakeSphere
from pydrake.math import RigidTransform, RollPitchYaw, RotationMatrix

from lqgobs_drake.core.geometry import Box, Disc, Sphere
from lqgobs_drake.errors import ScenarioError
from lqgobs_drake.planning import PlannedPath, plan_guiding_path, steady_state_margin

#: m, slack on Drake's signed distances: the planner grows its IRIS obstacles 1e-4 m beyond the
#: margin and Drake's point–box/sphere/cylinder distances are exact to round-off, so 1e-6 m
#: only absorbs floating-point error, never a real shortfall.
TOL = 1e-6


def drake_clearance(obstacles, points):
    """Least Drake signed distance (m) from points sampled every 1 cm along the polyline
    ``points`` to the obstacles as anchored SceneGraph geometry (2-D: extruded about z = 0)."""
    sg = SceneGraph()
    src = sg.RegisterSource("world")
    for i, obs in enumerate(obstacles):
        planar = obs.dim == 2
        center = np.append(obs.center, 0.0) if planar else obs.center
        if isinstance(obs, Box):
            rot = np.eye(3)
            rot[: obs.dim, : obs.dim] = obs.rotation
            shape = DrakeBox(*(np.append(obs.size, 4.0) if planar else obs.size))
            pose = RigidTransform(RotationMatrix(rot), center)
        else:
            shape = Cylinder(obs.radius, 4.0) if planar else DrakeSphere(obs.radius)
            pose = RigidTransform(center)
        gid = sg.RegisterAnchoredGeometry(src, GeometryInstance(pose, shape, f"obs{i}"))
        sg.AssignRole(src, gid, ProximityProperties())
    query = sg.get_query_output_port().Eval(sg.CreateDefaultContext())
    best = np.inf
    for a, b in zip(points[:-1], points[1:], strict=True):
        n = max(2, int(np.ceil(np.linalg.norm(b - a) / 0.01)) + 1)
        for t in np.linspace(0.0, 1.0, n):
            p = a + t * (b - a)
            p3 = np.append(p, 0.0) if p.size == 2 else p
            for res in query.ComputeSignedDistanceToPoint(p3, threshold=np.inf):
                best = min(best, res.distance)
    return best


def gap_wall(gap_half=0.5):
    """A wall along x = 0 from y = -5.5 to 5.5 with a gap |y| < ``gap_half``, a disc and a
    rotated box: obstacles[0] and [1] are the wall."""
    mid, length = (5.5 + gap_half) / 2, 5.5 - gap_half
    return [
        Box([0.0, -mid], [0.4, length]),
        Box([0.0, mid], [0.4, length]),
        Disc([-2.0, 1.5], 0.5),
        Box([2.0, -1.5], [1.0, 0.6], yaw=0.5),
    ]


def window_wall():
    """A wall x = 0 filling |y|, |z| < 3 but for a 1 m square window at the origin (boxes 0–3),
    two spheres and a rotated box."""
    rot = RotationMatrix(RollPitchYaw(0.3, 0.2, 0.5)).matrix()
    return [
        Box([0.0, -1.75, 0.0], [0.2, 2.5, 6.0]),
        Box([0.0, 1.75, 0.0], [0.2, 2.5, 6.0]),
        Box([0.0, 0.0, -1.75], [0.2, 1.0, 2.5]),
        Box([0.0, 0.0, 1.75], [0.2, 1.0, 2.5]),
        Sphere([-1.5, 0.8, 0.3], 0.4),
        Sphere([1.5, -0.6, -0.4], 0.5),
        Box([1.8, 1.2, 1.0], [0.6, 0.6, 0.6], rotation=rot),
    ]


def test_planar_path_keeps_margin_through_gap():
    obstacles = gap_wall()
    start, goal = np.array([-3.0, -1.0]), np.array([3.0, 1.0])
    path = plan_guiding_path(obstacles, start, goal, radius=0.1, margin=0.3)
    assert path.full_margin and path.margin == 0.3
    assert path.tight_point is None and path.tight_obstacle is None
    # Drake's distances to the extruded obstacles: >= radius + margin (TOL above).
    assert drake_clearance(obstacles, path.points) >= 0.1 + 0.3 - TOL
    assert path.clearance >= 0.3 - TOL
    # the path uses the gap (the way round the wall is twice as long)
    crossing = [
        a + (b - a) * (-a[0]) / (b[0] - a[0])
        for a, b in zip(path.points[:-1], path.points[1:], strict=True)
        if a[0] < 0 <= b[0]
    ]
    assert len(crossing) == 1 and abs(crossing[0][1]) < 0.1


def test_spatial_path_keeps_margin_through_window():
    obstacles = window_wall()
    start, goal = np.array([-2.5, 0.5, 0.5]), np.array([2.5, -0.5, 0.8])
    domain = (np.full(3, -3.0), np.full(3, 3.0))
    path = plan_guiding_path(obstacles, start, goal, radius=0.2, margin=0.2, domain=domain)
    assert path.full_margin and path.points.shape[1] == 3
    assert drake_clearance(obstacles, path.points) >= 0.2 + 0.2 - TOL
    # inside the free workspace box by radius + margin (1e-9 m: the regions' own tolerance)
    assert np.all(path.points >= -3.0 + 0.4 - 1e-9) and np.all(path.points <= 3.0 - 0.4 + 1e-9)


def test_ends_are_exact_and_seeded_run_repeats():
    obstacles = gap_wall()
    start, goal = np.array([-3.0, -1.0]), np.array([3.0, 1.0])
    one = plan_guiding_path(obstacles, start, goal, radius=0.1, margin=0.3, seed=3)
    two = plan_guiding_path(obstacles, start, goal, radius=0.1, margin=0.3, seed=3)
    assert np.array_equal(one.points[0], start) and np.array_equal(one.points[-1], goal)
    np.testing.assert_array_equal(one.points, two.points)  # seeded: bit for bit
    summary = json.loads(json.dumps(one.to_dict()))
    assert summary["full_margin"] is True and summary["tight_point"] is None
    assert len(summary["points"]) == len(one.points)


def test_margin_no_path_can_keep_is_reduced_at_the_gap():
    # The wall spans the whole domain, so the 1 m gap is the only way: a robot of radius 0.1
    # keeps at most 0.5 - 0.1 = 0.4 m there, less than the 0.6 m asked for.
    obstacles = gap_wall()
    domain = (np.array([-4.0, -5.5]), np.array([4.0, 5.5]))
    start, goal = np.array([-3.0, -1.0]), np.array([3.0, 1.0])
    path = plan_guiding_path(obstacles, start, goal, radius=0.1, margin=0.6, domain=domain)
    assert not path.full_margin and path.requested_margin == 0.6
    # 0.01 m: the bisection's resolution (6 halvings of at most 0.25 m) plus the 0.2 mm pad
    assert 0.4 - 0.01 <= path.margin < 0.4
    assert path.margin - TOL <= path.clearance <= 0.4 + TOL
    assert path.tight_obstacle in (0, 1)  # the gap's wall
    # in the gap: |y| < 0.5, and x within the wall grown by radius + margin
    assert abs(path.tight_point[0]) <= 0.2 + 0.5 and abs(path.tight_point[1]) < 0.5
    assert drake_clearance(obstacles, path.points) >= 0.1 + path.margin - TOL


def test_unreachable_goal_raises():
    # a closed ring of four boxes around the goal
    ring = [
        Box([2.0, 1.0], [2.4, 0.2]),
        Box([2.0, -1.0], [2.4, 0.2]),
        Box([1.0, 0.0], [0.2, 2.4]),
        Box([3.0, 0.0], [0.2, 2.4]),
    ]
    with pytest.raises(ScenarioError, match=r"no collision-free guiding path from \[-2, 0\]"):
        plan_guiding_path(ring, [-2.0, 0.0], [2.0, 0.0], radius=0.2, margin=0.5)


def test_goal_inside_obstacle_names_it():
    obstacles = gap_wall()
    with pytest.raises(ScenarioError, match=r"goal \[-2, 1.2\] is inside obstacles\[2\]"):
        plan_guiding_path(obstacles, [-3.0, -1.0], [-2.0, 1.2], radius=0.1, margin=0.3)


def test_steady_state_margin_closed_form():
    # r_p = sqrt(chi2.ppf(0.99, 2)) = sqrt(-2 ln 0.01) = 3.03485; sqrt(λ_max) = 0.2
    m = steady_state_margin(np.diag([0.04, 0.01]), 0.01)
    assert m == pytest.approx(np.sqrt(-2.0 * np.log(0.01)) * 0.2, rel=1e-12)
    assert m == pytest.approx(3.0349 * 0.2, abs=1e-4)  # 3.0349: rounded to 5 digits
    assert steady_state_margin(np.diag([0.04, 0.01]), 1.0) == 0.0


def test_planned_path_is_frozen():
    path = PlannedPath(np.zeros((2, 2)), 0.1, 0.1, True, 0.2, None, None, 1)
    with pytest.raises(AttributeError):
        path.margin = 0.3


# -- the pieces that keep planning cheap in a user's cluttered world --------------------------
def test_near_shortest_keeps_the_shortest_route_and_drops_detours():
    from lqgobs_drake.planning import _near_shortest

    # Seeds 0-1-2-3 on a straight line from the start (x = 0) to the goal (x = 3); region 4
    # overlaps 1 and 2 but lies 3 m aside (a 6 m detour); 5 hangs off 3 beyond the goal.
    seeds = np.array([[0, 0], [1, 0], [2, 0], [3, 0], [1.5, 3], [4, 0]], dtype=float)
    edges = [(0, 1), (1, 2), (2, 3), (1, 4), (2, 4), (3, 5)]
    keep = _near_shortest(seeds, edges, np.zeros(2), np.array([3.0, 0.0]), [0], [3])
    assert keep == [0, 1, 2, 3]
    # Several regions at the start: the route enters at the nearest useful one.
    keep = _near_shortest(seeds, edges, np.array([0.9, 0.0]), np.array([3.0, 0.0]), [0, 1], [3])
    assert {1, 2, 3} <= set(keep) and 4 not in keep and 5 not in keep


def test_lift_finds_the_centre_of_a_window():
    from lqgobs_drake.planning import _LIFT_ROUNDS, _lift

    centre = np.array([0.3127, -0.2071])

    def clearance(points):  # a square window: the distance to the nearest of its four sides
        return 0.5 - np.max(np.abs(np.atleast_2d(points) - centre), axis=1)

    step = np.array([0.1, 0.1])
    lifted = _lift(clearance, np.array([0.2, -0.1]), step)
    # Half the last lattice's spacing (the first lattice's is 0.5 step, each next a quarter).
    spacing = 0.25 * step / 4 ** (_LIFT_ROUNDS - 1)
    assert np.all(np.abs(lifted - centre) <= spacing + 1e-12)
    assert clearance(lifted)[0] >= clearance(np.array([0.2, -0.1]))[0]
