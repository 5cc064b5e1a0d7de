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

from lqgobs_drake.core.geometry.shapes import Box, Disc, Sphere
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


# -- the start's and goal's own clearance never caps the corridor's margin ------------------
def floor_window_world():
    """A 6 m x 5 m x 3 m room (boxes 0-5: floor, ceiling, walls) split at x = 3 by a wall
    with one 1.1 m square window centred at (y, z) = (1.0, 1.2), 0.45 m from the side wall
    (boxes 6-9): a robot of radius 0.3 keeps at most 0.55 - 0.3 = 0.25 m in the window."""
    return [
        Box([3.0, 2.5, -0.1], [6.4, 5.4, 0.2]),
        Box([3.0, 2.5, 3.1], [6.4, 5.4, 0.2]),
        Box([3.0, -0.1, 1.5], [6.4, 0.2, 3.0]),
        Box([3.0, 5.1, 1.5], [6.4, 0.2, 3.0]),
        Box([-0.1, 2.5, 1.5], [0.2, 5.0, 3.0]),
        Box([6.1, 2.5, 1.5], [0.2, 5.0, 3.0]),
        Box([3.0, 0.225, 1.5], [0.1, 0.45, 3.0]),
        Box([3.0, 3.275, 1.5], [0.1, 3.45, 3.0]),
        Box([3.0, 1.0, 0.325], [0.1, 1.1, 0.65]),
        Box([3.0, 1.0, 2.375], [0.1, 1.1, 1.25]),
    ]


def _check_ramp(obstacles, points, end, radius, target):
    """Along the segment points[0] -> points[1] no obstacle comes closer (oracle: 1 mm samples
    of each primitive's own signed distance) than the smaller of its clearance at ``end`` and
    ``target``; 1e-9 m: round-off."""
    a, b = points
    ts = np.linspace(0.0, 1.0, max(2, int(np.linalg.norm(b - a) / 1e-3)))
    for obs in obstacles:
        own = float(obs.signed_distance(end)) - radius
        along = np.array([float(obs.signed_distance(a + t * (b - a))) for t in ts]) - radius
        assert along.min() >= min(own, target) - 1e-9


def test_robot_on_the_floor_keeps_the_window_margin():
    # The start stands on the floor: 0.4 - 0.3 = 0.1 m clearance, below the 0.2 m asked for.
    # The window leaves 0.25 m, so the corridor keeps all 0.2 m; only the take-off segment
    # starts at the floor's 0.1 m and ramps up.
    obstacles = floor_window_world()
    start, goal = np.array([1.0, 1.0, 0.4]), np.array([5.0, 1.0, 1.2])
    path = plan_guiding_path(obstacles, start, goal, radius=0.3, margin=0.2)
    assert path.full_margin and path.margin == 0.2 and path.tight_point is None
    assert path.take_off == 1 and path.landing == 0
    assert path.start_clearance == pytest.approx(0.1, abs=1e-12)  # 0.4 - 0.3 above the floor
    corridor = path.points[1:]
    # the corridor's clearance from Drake's distances (1 cm samples: within 5 mm of the true
    # minimum, distances being 1-Lipschitz) equals the one reported, and keeps the margin
    drake = drake_clearance(obstacles, corridor) - 0.3
    assert drake >= 0.2 - TOL
    assert path.clearance == pytest.approx(drake, abs=5e-3) and path.clearance <= drake + TOL
    # the take-off segment never comes closer to anything than the start already is
    _check_ramp(obstacles, path.points[:2], start, 0.3, 0.2)
    # it crosses the window wall inside the window
    crossing = [
        a + (b - a) * (3.0 - a[0]) / (b[0] - a[0])
        for a, b in zip(path.points[:-1], path.points[1:], strict=True)
        if a[0] < 3.0 <= b[0]
    ]
    assert len(crossing) == 1
    assert np.all(np.abs(crossing[0][1:] - [1.0, 1.2]) <= 0.55 - 0.3 - 0.2 + 1e-6)


def test_largest_margin_is_the_window_not_the_floor():
    # Asked for 0.4 m, more than the window's 0.25 m: the largest margin found is the
    # window's (to the bisection's 1 mm and the 0.2 mm pad), not the start's 0.1 m.
    obstacles = floor_window_world()
    start, goal = np.array([1.0, 1.0, 0.4]), np.array([5.0, 1.0, 1.2])
    path = plan_guiding_path(obstacles, start, goal, radius=0.3, margin=0.4)
    assert not path.full_margin
    assert 0.25 - 2e-3 <= path.margin <= 0.25 and path.clearance >= path.margin - TOL
    assert path.tight_obstacle in (6, 7, 8, 9)  # the window's frame, not the floor
    assert abs(path.tight_point[0] - 3.0) <= 0.05 + 0.25 + 0.4
    assert drake_clearance(obstacles, path.points[path.take_off :]) - 0.3 >= path.margin - TOL


def test_a_path_a_hair_below_its_margin_is_kept_not_refused(monkeypatch):
    # Every attempt at margin m returns a path through the gap that falls 0.4 mm short of m
    # (as regions leaking by a solver's tolerance would): it crosses at y0 = 0.4 - m + 0.4 mm,
    # 0.5 - y0 - 0.1 = m - 0.4 mm from the upper jamb. The planner keeps the best such path
    # with the margin it verifiably keeps instead of refusing a reachable goal.
    import lqgobs_drake.planning as planning

    obstacles = gap_wall()
    start, goal = np.array([-3.0, -1.0]), np.array([3.0, 1.0])
    calls = []

    def leaky(ctx, m, random_fallback):
        calls.append(m)
        y0 = 0.4 - m + 4e-4
        return np.array([ctx["start"], [-0.5, y0], [0.5, y0], ctx["goal"]]), 3

    monkeypatch.setattr(planning, "_attempt", leaky)
    path = plan_guiding_path(obstacles, start, goal, radius=0.1, margin=0.3)
    assert calls[0] == 0.3 and len(calls) <= 3  # the bracket [0.2996, 0.3] is below 1 mm
    assert path.clearance == pytest.approx(0.3 - 4e-4, abs=1e-9)  # the crossing's oracle
    assert path.margin == path.clearance and not path.full_margin
    assert path.tight_obstacle == 1 and abs(path.tight_point[0]) <= 0.2 + 1e-6
    assert drake_clearance(obstacles, path.points) - 0.1 >= path.margin - TOL


def test_canyon_start_and_goal_on_the_floor_keep_the_margin():
    # A dog-leg canyon 2.5 m wide (boxes 1-4) over a floor (box 0); start and goal stand on
    # the floor (0.53 - 0.3 = 0.23 m clearance). A path through the canyon keeps 0.95 m
    # from its walls, so the 0.34 m asked for is kept by the corridor.
    obstacles = [
        Box([5.0, 1.5, -0.1], [11.0, 6.0, 0.2]),
        Box([3.0, -1.75, 1.5], [6.0, 1.0, 3.0]),
        Box([2.0, 1.75, 1.5], [4.0, 1.0, 3.0]),
        Box([7.0, 4.75, 1.5], [6.0, 1.0, 3.0]),
        Box([8.0, 1.25, 1.5], [4.0, 1.0, 3.0]),
    ]
    start, goal = np.array([0.5, 0.0, 0.53]), np.array([9.5, 3.0, 0.53])
    path = plan_guiding_path(obstacles, start, goal, radius=0.3, margin=0.34)
    assert path.full_margin and path.take_off == 1 and path.landing == 1
    corridor = path.points[1:-1]
    assert drake_clearance(obstacles, corridor) - 0.3 >= 0.34 - TOL
    _check_ramp(obstacles, path.points[:2], start, 0.3, 0.34)
    _check_ramp(obstacles, path.points[-2:], goal, 0.3, 0.34)


def test_offset_doorways_at_the_papers_noise_are_never_refused():
    # Two 2.4 m doorways offset in y (walls at x = -2 and 2, obstacles 4-7) in a closed
    # 16 m x 10 m room (0-3); a robot of radius 0.2 keeps at most 1.2 - 0.2 = 1.0 m, a hair
    # below the 1.0037 m (1.25 x the paper's steady-state radius) asked for.
    def wall(x, yc):
        lo, hi = yc - 1.2 + 5.0, 5.0 - yc - 1.2
        return [Box([x, -5.0 + lo / 2], [0.2, lo]), Box([x, 5.0 - hi / 2], [0.2, hi])]

    obstacles = [
        Box([0.0, -5.1], [16.4, 0.2]),
        Box([0.0, 5.1], [16.4, 0.2]),
        Box([-8.1, 0.0], [0.2, 10.4]),
        Box([8.1, 0.0], [0.2, 10.4]),
        *wall(-2.0, -2.0),
        *wall(2.0, 2.0),
    ]
    start, goal = np.array([-6.0, -3.0]), np.array([6.0, 3.0])
    for seed in (0, 1):
        path = plan_guiding_path(obstacles, start, goal, radius=0.2, margin=1.0037, seed=seed)
        # 2 mm: the bisection's 1 mm plus the 0.2 mm pad, with room for the grid's bound
        assert not path.full_margin and 1.0 - 2e-3 <= path.margin <= 1.0
        assert path.tight_obstacle in (4, 5, 6, 7)
        assert drake_clearance(obstacles, path.points) - 0.2 >= path.margin - TOL


def test_margin_shape_keeps_the_ellipse_extent_across_each_face():
    # The 1 m gap of gap_wall leaves 0.4 m across (y) for a robot of radius 0.1: no path keeps
    # 0.6 m in every direction, but an ellipse 4x longer along x than across keeps only
    # 0.6 / 4 = 0.15 m across the gap's faces.
    obstacles = gap_wall()
    domain = (np.array([-4.0, -5.5]), np.array([4.0, 5.5]))
    start, goal = np.array([-3.0, -1.0]), np.array([3.0, 1.0])
    shape = np.diag([1.0, 1.0 / 16.0])
    kwargs = dict(radius=0.1, margin=0.6, domain=domain)
    plain = plan_guiding_path(obstacles, start, goal, **kwargs)
    same = plan_guiding_path(obstacles, start, goal, margin_shape=np.eye(2) * 3.0, **kwargs)
    np.testing.assert_array_equal(plain.points, same.points)  # isotropic: the plain margin
    path = plan_guiding_path(obstacles, start, goal, margin_shape=shape, **kwargs)
    assert not plain.full_margin and path.full_margin and path.shaped and not plain.shaped
    # oracle: 1 mm samples; each box's face along its axis k needs 0.6 sqrt(r_k^T S r_k), the
    # disc the full 0.6 m (plus the 0.1 m radius); 1e-6 m: round-off
    for a, b in zip(path.points[:-1], path.points[1:], strict=True):
        for t in np.linspace(0.0, 1.0, int(np.linalg.norm(b - a) / 1e-3) + 2):
            q = a + t * (b - a)
            for obs in obstacles:
                if isinstance(obs, Disc):
                    assert np.linalg.norm(q - obs.center) - obs.radius - 0.1 >= 0.6 - 1e-6
                    continue
                w = np.sqrt(np.diag(obs.rotation.T @ shape @ obs.rotation))
                excess = np.abs(obs.rotation.T @ (q - obs.center)) - obs.half_size - 0.1
                assert np.max(excess / (0.6 * w)) >= 1.0 - 1e-6
