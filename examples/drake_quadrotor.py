"""Drake's own ``QuadrotorPlant`` flies a built-in scenario under LQG-Obstacles.

Nothing of the package is specific to this robot: the plant is Drake's
(``pydrake.examples.QuadrotorPlant``: state (x, y, z, roll, pitch, yaw) and their rates, 12;
input the four propeller forces, N), the obstacles and the guiding path are a built-in
scenario's, and ``lqgobs_drake.add_lqg_obstacle_controller`` linearises the plant about hover
and adds the selector, the Kalman filter and the LQG law. This file adds what a user's lab
would have: noise on the propeller forces and on the motion-capture measurement of the state,
the forces saturated at [0, f_max] (a propeller cannot pull), and a sphere of the robot's
radius in the SceneGraph, posed from the state.

Run: ``python examples/drake_quadrotor.py s-maze --seeds 3`` (also ``3-window``, ``forest``).
"""

from __future__ import annotations

import argparse

import numpy as np
from pydrake.common import RandomGenerator
from pydrake.common.value import AbstractValue
from pydrake.examples import QuadrotorPlant
from pydrake.geometry import (
    FramePoseVector,
    GeometryFrame,
    GeometryInstance,
    MakePhongIllustrationProperties,
    ProximityProperties,
    SceneGraph,
)
from pydrake.geometry import Sphere as DrakeSphere
from pydrake.math import RigidTransform, RollPitchYaw
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder, EventStatus, LeafSystem
from pydrake.systems.primitives import Adder, LogVectorOutput

from lqgobs_drake import Limits, add_lqg_obstacle_controller, load_scenario
from lqgobs_drake.scene import register_obstacles
from lqgobs_drake.systems.noise import NOISE_SAMPLE_PERIOD, add_noise, noise_scaling

#: Spectral density of the noise on each propeller force (N² s).
FORCE_NOISE = 2e-3
#: Spectral densities of the measurement noise: position (m² s), angles (rad² s), velocity
#: (m² s⁻¹), angular rates (rad² s⁻¹).
MEASUREMENT_NOISE = np.diag([1e-4] * 3 + [1e-4] * 3 + [1e-3] * 3 + [1e-3] * 3)
#: Largest propeller force, as a multiple of the hover force.
MAX_FORCE_RATIO = 2.5
#: LQR weights: position (Q), forces (R), and attitude and rates (the extra state cost, which
#: also makes the yaw, invisible in the position, detectable).
Q = 2.0 * np.eye(3)
R = 1.0 * np.eye(4)
STATE_COST = np.diag([0.0] * 3 + [1.0] * 3 + [0.2] * 3 + [0.1] * 3)
#: Only path candidates this close (m) are offered: the linearisation about hover stays valid.
LOOKAHEAD = 1.0


class SpherePose(LeafSystem):
    """Poses a frame of the SceneGraph at the quadrotor's position and attitude: input
    ``"state"`` (12), output ``"geometry_pose"``."""

    def __init__(self, frame_id):
        super().__init__()
        self.frame_id = frame_id
        self.DeclareVectorInputPort("state", 12)
        self.DeclareAbstractOutputPort(
            "geometry_pose",
            lambda: AbstractValue.Make(FramePoseVector()),
            self._calc,
            {self.all_input_ports_ticket()},
        )

    def _calc(self, context, output):
        x = self.get_input_port().Eval(context)
        poses = FramePoseVector()
        poses.set_value(self.frame_id, RigidTransform(RollPitchYaw(x[3:6]), x[:3]))
        output.set_value(poses)


def add_robot_sphere(builder, scene_graph, plant, radius: float):
    """A sphere of ``radius`` (m) on a frame that follows the plant's state, with proximity
    and illustration roles; returns its geometry id."""
    source = scene_graph.RegisterSource("quadrotor_sphere")
    frame = scene_graph.RegisterFrame(source, GeometryFrame("quadrotor"))
    gid = scene_graph.RegisterGeometry(
        source, frame, GeometryInstance(RigidTransform(), DrakeSphere(radius), "quadrotor")
    )
    scene_graph.AssignRole(source, gid, MakePhongIllustrationProperties([0.2, 0.4, 0.9, 1]))
    scene_graph.AssignRole(source, gid, ProximityProperties())
    pose = builder.AddNamedSystem("quadrotor_pose", SpherePose(frame))
    builder.Connect(plant.get_output_port(0), pose.get_input_port())
    builder.Connect(pose.get_output_port(), scene_graph.get_source_pose_port(source))
    return gid


def add_noisy(builder, name: str, size: int, density, signal_port):
    """``signal + noise`` of spectral ``density`` (size, size): the adder's output port."""
    noise = add_noise(
        builder, f"{name}_noise", noise_scaling(density, NOISE_SAMPLE_PERIOD), NOISE_SAMPLE_PERIOD
    )
    adder = builder.AddNamedSystem(f"{name}_sum", Adder(2, size))
    if signal_port is not None:
        builder.Connect(signal_port, adder.get_input_port(0))
    builder.Connect(noise.get_output_port(), adder.get_input_port(1))
    return adder


def build(scenario):
    """The diagram of Drake's quadrotor in ``scenario`` (a 3-D ``Scenario``); returns
    ``(diagram, plant, controller, state_logger)``."""
    builder = DiagramBuilder()
    scene_graph = builder.AddNamedSystem("scene_graph", SceneGraph())
    obstacle_ids = register_obstacles(scene_graph, scenario.obstacles, 3)
    plant = builder.AddNamedSystem("quadrotor", QuadrotorPlant())
    hover = plant.m() * plant.g() / 4.0
    add_robot_sphere(builder, scene_graph, plant, scenario.robot_radius)
    forces = add_noisy(builder, "propeller", 4, FORCE_NOISE * np.eye(4), None)
    builder.Connect(forces.get_output_port(), plant.get_input_port(0))
    measured = add_noisy(builder, "mocap", 12, MEASUREMENT_NOISE, plant.get_output_port(0))
    x0 = np.concatenate([scenario.start, np.zeros(9)])
    controller = add_lqg_obstacle_controller(
        builder, plant, scene_graph=scene_graph, obstacle_ids=obstacle_ids,
        path=scenario.path, operating_point=(np.zeros(12), np.full(4, hover)),
        configuration=np.eye(3, 12), radius=scenario.robot_radius,
        motion_noise_density=FORCE_NOISE * np.eye(4), measurement_noise=MEASUREMENT_NOISE,
        actuation_sink=forces.get_input_port(0), measurement_source=measured.get_output_port(),
        initial_estimate=x0, Q=Q, R=R, state_cost=STATE_COST, p=scenario.p,
        bound=scenario.bound, lookahead=LOOKAHEAD, candidate_spacing=scenario.candidate_spacing,
        limits=Limits(np.zeros(4), np.full(4, MAX_FORCE_RATIO * hover)),
    )  # fmt: skip
    logger = LogVectorOutput(plant.get_output_port(0), builder, publish_period=0.01)
    diagram = builder.Build()
    return diagram, plant, controller, logger, x0


def clearance(scenario, positions) -> float:
    """The smallest distance (m) from the robot's sphere to an obstacle along ``positions``."""
    dist = np.min([o.signed_distance(positions) for o in scenario.obstacles], axis=0)
    return float(np.min(dist) - scenario.robot_radius)


def fly(scenario, seed: int, *, duration=None) -> dict:
    """One seeded flight; stops at the goal. ``reached_goal``, ``collided``,
    ``min_clearance_m``, ``time_s``."""
    diagram, plant, _, logger, x0 = build(scenario)
    simulator = Simulator(diagram)
    context = simulator.get_mutable_context()
    diagram.SetRandomContext(context, RandomGenerator(seed))
    plant.GetMyMutableContextFromRoot(context).SetContinuousState(x0)
    plant_context = plant.GetMyContextFromRoot(context)
    goal, tol = scenario.goal, scenario.goal_tolerance

    def at_goal(root):
        x = plant_context.get_continuous_state_vector().CopyToVector()
        if np.linalg.norm(x[:3] - goal) < tol and np.linalg.norm(x[6:9]) < 0.5:
            return EventStatus.ReachedTermination(diagram, "at the goal")
        return EventStatus.Succeeded()

    simulator.set_monitor(at_goal)
    simulator.AdvanceTo(scenario.duration if duration is None else duration)
    log = logger.FindLog(context)
    positions = log.data()[:3].T
    x = plant_context.get_continuous_state_vector().CopyToVector()
    return {
        "seed": seed,
        "reached_goal": bool(np.linalg.norm(x[:3] - goal) < tol),
        "min_clearance_m": clearance(scenario, positions),
        "collided": clearance(scenario, positions) <= 0.0,
        "time_s": float(context.get_time()),
    }


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("scenario", nargs="?", default="s-maze")
    parser.add_argument("--seeds", type=int, default=1)
    args = parser.parse_args(argv)
    scenario = load_scenario(args.scenario)
    for seed in range(args.seeds):
        print(fly(scenario, seed))


if __name__ == "__main__":
    main()
