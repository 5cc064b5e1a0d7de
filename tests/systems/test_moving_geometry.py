"""Geometry that moves reaches the selector and the ground truth through the SceneGraph, with
no other change: a disc posed by ``ObstaclePoseSource`` blocks the path, then moves away."""

import numpy as np
import pytest
from pydrake.geometry import SceneGraph
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource

from lqgobs_drake.core.geometry.shapes import Box, Disc
from lqgobs_drake.core.selection.policy import SelectionPolicy
from lqgobs_drake.core.selection.selection import GuidingPath
from lqgobs_drake.robots import PlanarRobot
from lqgobs_drake.scene import ObstacleReader, register_moving_obstacles, register_obstacles
from lqgobs_drake.systems.ground_truth import ClearanceMonitor
from lqgobs_drake.systems.obstacle_poses import ObstaclePoseSource, constant_velocity
from lqgobs_drake.systems.selector import LQGObstacleSelector

#: The disc starts on the path 2 m ahead and leaves it northwards at 2 m/s.
DISC = Disc([2.0, 0.0], 0.4)
VELOCITY = [0.0, 2.0]


@pytest.fixture(scope="module")
def world():
    builder = DiagramBuilder()
    sg = builder.AddNamedSystem("scene_graph", SceneGraph())
    static = register_obstacles(sg, [Box([2.0, -3.0], [1.0, 0.5])], 2)
    source, frames, moving = register_moving_obstacles(sg, [DISC], 2)
    poses = builder.AddNamedSystem(
        "obstacle_poses", ObstaclePoseSource(frames, [constant_velocity(DISC.center, VELOCITY)])
    )
    builder.Connect(poses.GetOutputPort("geometry_pose"), sg.get_source_pose_port(source))
    robot = PlanarRobot(radius=0.1)
    path = GuidingPath([[0.0, 0.0], [4.0, 0.0]], 0.1)
    policy = SelectionPolicy(robot, path, p=0.01, bound="ellipsoid")
    ids = static + moving
    reader = ObstacleReader(ids, 2)
    selector = builder.AddNamedSystem(
        "selector",
        LQGObstacleSelector(policy, reader, num_states=4, initial_target=[0.0, 0.0]),
    )
    x_hat = builder.AddNamedSystem("x_hat", ConstantVectorSource(np.zeros(4)))
    builder.Connect(x_hat.get_output_port(), selector.GetInputPort("x_hat"))
    builder.Connect(sg.get_query_output_port(), selector.GetInputPort("geometry_query"))
    C = np.hstack([np.eye(2), np.zeros((2, 2))])
    clearance = builder.AddNamedSystem("clearance", ClearanceMonitor(ids, C, radius=0.1))
    builder.Connect(sg.get_query_output_port(), clearance.GetInputPort("geometry_query"))
    builder.Connect(x_hat.get_output_port(), clearance.GetInputPort("state"))
    diagram = builder.Build()
    return diagram, selector, clearance, reader, path


def test_the_reader_sees_the_disc_where_the_source_poses_it(world):
    diagram, selector, _, reader, _ = world
    ctx = diagram.CreateDefaultContext()
    query_port = diagram.GetSubsystemByName("scene_graph").get_query_output_port()
    sg_ctx = diagram.GetSubsystemByName("scene_graph").GetMyContextFromRoot(ctx)
    seen = []
    for t in (0.0, 0.5, 1.5):
        ctx.SetTime(t)
        w = reader.read(query_port.Eval(sg_ctx))
        assert isinstance(w.primitives[0], Box) and isinstance(w.primitives[1], Disc)
        np.testing.assert_allclose(w.primitives[1].center, DISC.center + np.array(VELOCITY) * t)
        np.testing.assert_allclose(w.primitives[0].center, [2.0, -3.0])  # anchored, unchanged
        seen.append(w.version)
    assert len(set(seen)) == 3  # the world's version changes whenever a pose does


def test_selector_and_ground_truth_follow_the_moving_disc(world):
    diagram, selector, clearance, _, path = world
    sim = Simulator(diagram)
    ctx = sim.get_mutable_context()
    # t = 0: the disc sits on the path 2 m ahead; the selector stops short of it.
    sim.AdvanceTo(0.0)
    sel_ctx = selector.GetMyContextFromRoot(ctx)
    first = selector.GetOutputPort("target").Eval(sel_ctx).copy()
    assert first[0] < 2.0 - 0.4
    c0 = clearance.GetOutputPort("clearance").Eval(clearance.GetMyContextFromRoot(ctx))[0]
    assert c0 == pytest.approx(2.0 - 0.4 - 0.1, abs=1e-9)  # Drake's distance to the disc
    # t = 3 s: the disc is 6 m north; the whole path is free and the goal is chosen.
    sim.AdvanceTo(3.0)
    target = selector.GetOutputPort("target").Eval(selector.GetMyContextFromRoot(ctx))
    np.testing.assert_allclose(target, path.goal)
    c3 = clearance.GetOutputPort("clearance").Eval(clearance.GetMyContextFromRoot(ctx))[0]
    # The anchored box is now the nearest obstacle: its corner (1.5, -2.75), less the radius.
    box_distance = np.hypot(1.5, 2.75) - 0.1
    assert c3 == pytest.approx(box_distance, abs=1e-9)
