"""Ground-truth clearance: Drake's signed distances, and the exact primitives beyond the
proximity limit, against independent computations."""

import numpy as np
import pytest
from pydrake.geometry import GeometryInstance, ProximityProperties, SceneGraph
from pydrake.geometry import Sphere as DrakeSphere
from pydrake.math import RigidTransform
from pydrake.systems.framework import DiagramBuilder

from lqgobs_drake import load_scenario
from lqgobs_drake.core.geometry.pairs import PrimitiveArrays
from lqgobs_drake.core.geometry.shapes import Box, Disc, Sphere
from lqgobs_drake.diagram import PROXIMITY_LIMIT, build_diagram
from lqgobs_drake.scenario import scenario_from_dict
from lqgobs_drake.scene import register_obstacles
from lqgobs_drake.systems.ground_truth import ClearanceMonitor


def _world(obstacles, dim):
    builder = DiagramBuilder()
    sg = builder.AddSystem(SceneGraph())
    ids = register_obstacles(sg, obstacles, dim)
    source = sg.RegisterSource("probe")
    return builder, sg, ids, source


def _pair_distances(obstacles, dim, radius, points):
    """Drake's sphere–obstacle signed distance (the independent oracle), per point."""
    out = []
    for q in points:
        builder, sg, ids, source = _world(obstacles, dim)
        pos = np.append(q, 0.0) if dim == 2 else q
        gid = sg.RegisterAnchoredGeometry(
            source, GeometryInstance(RigidTransform(pos), DrakeSphere(radius), "probe")
        )
        sg.AssignRole(source, gid, ProximityProperties())
        ctx = sg.CreateDefaultContext()
        query = sg.get_query_output_port().Eval(ctx)
        out.append(min(query.ComputeSignedDistancePairClosestPoints(gid, o).distance for o in ids))
    return np.array(out)


@pytest.mark.parametrize("dim", [2, 3])
def test_point_distance_minus_radius_is_the_sphere_distance(dim, rng):
    # For a ball robot and convex obstacles, sd(centre) − r is the ball's signed distance;
    # Drake's own sphere–obstacle query is the oracle (tolerance 1e-9 m: both exact).
    if dim == 2:
        obstacles = [Disc([1.0, 0.5], 0.4), Box([-1.0, 0.0], [0.6, 1.2], yaw=0.3)]
    else:
        obstacles = [Sphere([1.0, 0.5, 0.2], 0.4), Box([-1.0, 0.0, 0.0], [0.6, 1.2, 0.8])]
    radius = 0.2
    points = rng.uniform(-2.0, 2.0, size=(12, dim))
    points[:3] = [o.center for o in obstacles] + [obstacles[0].center + 0.35]  # inside, grazing
    builder, sg, ids, _ = _world(obstacles, dim)
    ctx = sg.CreateDefaultContext()
    query = sg.get_query_output_port().Eval(ctx)
    C = np.hstack([np.eye(dim), np.zeros((dim, dim))])
    monitor = ClearanceMonitor(ids, C, radius=radius)
    fallback = ClearanceMonitor(ids, C, radius=radius, primitives=obstacles)
    ours = np.array([monitor.clearance(query, q) for q in points])
    exact = np.array([fallback.clearance(query, q) for q in points])
    oracle = _pair_distances(obstacles, dim, radius, points)
    # The planar slab is 0.5 m high: a penetration deeper than 0.25 m reads as 0.25 m, the
    # same for both Drake queries; the exact primitives give the planar depth.
    np.testing.assert_allclose(ours, oracle, atol=1e-9)
    shallow = oracle > -0.2
    np.testing.assert_allclose(exact[shallow], oracle[shallow], atol=1e-9)
    assert (ours < 0).sum() >= 1 and (ours > 0).sum() >= 1  # both signs were exercised


def test_a_world_beyond_the_proximity_limit_uses_exact_primitives(rng):
    # PROXIMITY_LIMIT + 1 small discs far from the robot, and one near it: the clearance the
    # diagram reports is the exact distance to the near one (independent numpy computation).
    n = PROXIMITY_LIMIT + 1
    far = rng.uniform(20.0, 60.0, size=(n - 1, 2))
    obstacles = [{"type": "disc", "center": c.tolist(), "radius": 0.1} for c in far]
    obstacles.append({"type": "disc", "center": [1.0, 0.7], "radius": 0.3})
    scenario = scenario_from_dict(
        {
            "name": "large",
            "robot": {"type": "planar", "radius": 0.1},
            "start": [0.0, 0.0],
            "path": [[0.0, 0.0], [2.0, 0.0]],
            "obstacles": obstacles,
        }
    )
    diagram, setup = build_diagram(scenario, warm=False)
    inspector = setup.scene_graph.model_inspector()
    assert len(inspector.GetAllGeometryIds()) == n + 1  # the obstacles and the robot
    ctx = diagram.CreateDefaultContext()
    plant = setup.subsystem(diagram, "plant")
    for q in ([0.0, 0.0], [1.0, 0.2], [1.5, 0.9]):
        plant.GetMyMutableContextFromRoot(ctx).SetContinuousState([*q, 0.0, 0.0])
        got = diagram.GetOutputPort("clearance").Eval(ctx)[0]
        centers = np.vstack([far, [[1.0, 0.7]]])
        radii = np.r_[np.full(n - 1, 0.1), 0.3]
        expected = np.min(np.linalg.norm(centers - q, axis=1) - radii) - 0.1
        assert got == pytest.approx(expected, abs=1e-12)


def test_the_built_in_worlds_keep_drakes_ground_truth():
    for name in ("l-corridor", "s-maze", "slalom"):
        scenario = load_scenario(name)
        assert len(scenario.obstacles) <= PROXIMITY_LIMIT
        diagram, _ = build_diagram(scenario, warm=False)
        assert diagram.GetSubsystemByName("clearance").primitives is None


@pytest.mark.parametrize("dim", [2, 3])
def test_packed_signed_distances_are_each_primitives_own(dim, rng):
    # PrimitiveArrays computes every candidate at once; each primitive's own signed_distance
    # is the oracle (tolerance 1e-12 m: the same formulas, summed in another order).
    obstacles = []
    for _ in range(40):
        c = rng.uniform(-3.0, 3.0, dim)
        if rng.random() < 0.5:
            obstacles.append((Disc if dim == 2 else Sphere)(c, rng.uniform(0.1, 1.0)))
        else:
            rot = np.linalg.qr(rng.normal(size=(dim, dim)))[0]
            obstacles.append(Box(c, rng.uniform(0.2, 1.5, dim), rotation=rot))
    arrays = PrimitiveArrays(obstacles, dim)
    for point in rng.uniform(-4.0, 4.0, size=(30, dim)):
        idx = np.sort(rng.choice(len(obstacles), size=12, replace=False))
        expected = [float(obstacles[i].signed_distance(point)) for i in idx]
        np.testing.assert_allclose(arrays.signed_distances(point, idx), expected, atol=1e-12)
    inside = arrays.signed_distances(obstacles[0].center, [0])
    assert inside[0] < 0  # the sign inside is kept


def test_the_exact_clearance_looks_past_the_first_threshold():
    # A long box at 45° whose bounding box lies within the first threshold (0.5 m) of the
    # robot while the box itself is 1.0 m away, and a disc 0.8 m away, outside that
    # threshold: the clearance is the disc's (a minimum over the first candidates alone would
    # give the box's 1.0 m).
    yaw = np.pi / 4
    box = Box([2.0, 2.0], [4.0, 0.2], yaw=yaw)
    q = np.array([2.0, 2.0]) + (1.0 + 0.1) * np.array([-np.sin(yaw), np.cos(yaw)])
    disc = Disc(q + [0.0, -1.1], 0.3)  # its surface 0.8 m from q
    C = np.hstack([np.eye(2), np.zeros((2, 2))])
    monitor = ClearanceMonitor([1, 2], C, radius=0.0, primitives=[box, disc])
    lo, hi = monitor._broadphase.lo, monitor._broadphase.hi
    gaps = np.linalg.norm(np.maximum(np.maximum(lo - q, q - hi), 0.0), axis=1)
    assert gaps[0] <= 0.5 < gaps[1]  # the setting is what the test says
    assert float(box.signed_distance(q)) == pytest.approx(1.0, abs=1e-12)
    assert monitor.clearance(None, q) == pytest.approx(0.8, abs=1e-12)
