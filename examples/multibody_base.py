"""A ``MultibodyPlant`` robot from a URDF string drives the L-corridor under LQG-Obstacles.

The robot is a mobile base on two actuated prismatic joints (x, then y) over the floor,
parsed by Drake from the URDF below (no download), its state ``(q_x, q_y, v_x, v_y)`` (m,
m/s) and its input the two joint forces (N). ``lqgobs_drake.add_lqg_obstacle_controller``
linearises the plant at rest at the origin (its linear model is the same at every position:
the configuration is a translation of it) and adds the selector, Kalman filter and LQG law.
This file adds the noise: on the joint forces and on the measured state.

Run: ``python examples/multibody_base.py --seeds 3``.
"""

from __future__ import annotations

import argparse

import numpy as np
from pydrake.common import RandomGenerator
from pydrake.geometry import SceneGraph
from pydrake.multibody.parsing import Parser
from pydrake.multibody.plant import MultibodyPlant
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder, EventStatus
from pydrake.systems.primitives import Adder, LogVectorOutput

from lqgobs_drake import add_lqg_obstacle_controller, load_scenario
from lqgobs_drake.scene import register_obstacles
from lqgobs_drake.systems.noise import NOISE_SAMPLE_PERIOD, add_noise, noise_scaling

BASE_URDF = """<?xml version="1.0"?>
<robot name="base">
  <link name="world"/>
  <link name="carriage">
    <inertial><mass value="0.4"/><inertia ixx="0.01" iyy="0.01" izz="0.01"
      ixy="0" ixz="0" iyz="0"/></inertial>
  </link>
  <link name="base">
    <inertial><mass value="0.6"/><inertia ixx="0.01" iyy="0.01" izz="0.01"
      ixy="0" ixz="0" iyz="0"/></inertial>
    <visual><geometry><cylinder radius="0.1" length="0.2"/></geometry></visual>
  </link>
  <joint name="x" type="prismatic">
    <parent link="world"/><child link="carriage"/><axis xyz="1 0 0"/>
    <limit lower="-100" upper="100" effort="100" velocity="100"/>
  </joint>
  <joint name="y" type="prismatic">
    <parent link="carriage"/><child link="base"/><axis xyz="0 1 0"/>
    <limit lower="-100" upper="100" effort="100" velocity="100"/>
  </joint>
  <transmission type="SimpleTransmission" name="x_drive">
    <actuator name="x_motor"/><joint name="x"/><mechanicalReduction>1</mechanicalReduction>
  </transmission>
  <transmission type="SimpleTransmission" name="y_drive">
    <actuator name="y_motor"/><joint name="y"/><mechanicalReduction>1</mechanicalReduction>
  </transmission>
</robot>
"""
#: Spectral density of the noise on each joint force (N² s).
FORCE_NOISE = 0.01
#: Spectral densities of the measurement noise: positions (m² s), velocities (m² s⁻¹).
MEASUREMENT_NOISE = np.diag([0.01, 0.01, 0.01, 0.01])


def add_noisy(builder, name: str, size: int, density, signal_port):
    """``signal + noise`` of spectral ``density`` (size, size): the adder."""
    noise = add_noise(
        builder, f"{name}_noise", noise_scaling(density, NOISE_SAMPLE_PERIOD), NOISE_SAMPLE_PERIOD
    )
    adder = builder.AddNamedSystem(f"{name}_sum", Adder(2, size))
    if signal_port is not None:
        builder.Connect(signal_port, adder.get_input_port(0))
    builder.Connect(noise.get_output_port(), adder.get_input_port(1))
    return adder


def build(scenario):
    """The diagram of the base in ``scenario`` (a planar ``Scenario``); returns
    ``(diagram, plant, controller, state_logger, x0)``."""
    builder = DiagramBuilder()
    scene_graph = builder.AddNamedSystem("scene_graph", SceneGraph())
    obstacle_ids = register_obstacles(scene_graph, scenario.obstacles, 2)
    plant = builder.AddNamedSystem("base", MultibodyPlant(time_step=0.0))
    Parser(plant).AddModelsFromString(BASE_URDF, "urdf")
    plant.Finalize()
    forces = add_noisy(builder, "drive", 2, FORCE_NOISE * np.eye(2), None)
    builder.Connect(forces.get_output_port(), plant.get_actuation_input_port())
    measured = add_noisy(builder, "odometry", 4, MEASUREMENT_NOISE, plant.get_state_output_port())
    x0 = np.concatenate([scenario.start, np.zeros(2)])
    controller = add_lqg_obstacle_controller(
        builder, plant, scene_graph=scene_graph, obstacle_ids=obstacle_ids,
        path=scenario.path, operating_point=(np.zeros(4), np.zeros(2)),
        configuration=np.eye(2, 4), radius=scenario.robot_radius,
        actuation=plant.get_actuation_input_port(), measurement=plant.get_state_output_port(),
        motion_noise_density=FORCE_NOISE * np.eye(2), measurement_noise=MEASUREMENT_NOISE,
        actuation_sink=forces.get_input_port(0), measurement_source=measured.get_output_port(),
        initial_estimate=x0, p=scenario.p, bound=scenario.bound,
        candidate_spacing=scenario.candidate_spacing,
    )  # fmt: skip
    logger = LogVectorOutput(plant.get_state_output_port(), builder, publish_period=0.01)
    return builder.Build(), plant, controller, logger, x0


def drive(scenario, seed: int, *, duration=None) -> dict:
    """One seeded run; stops at the goal. ``reached_goal``, ``collided``,
    ``min_clearance_m``, ``time_s``."""
    diagram, plant, _, logger, x0 = build(scenario)
    simulator = Simulator(diagram)
    context = simulator.get_mutable_context()
    diagram.SetRandomContext(context, RandomGenerator(seed))
    plant_context = plant.GetMyMutableContextFromRoot(context)
    plant.SetPositionsAndVelocities(plant_context, x0)
    goal, tol = scenario.goal, scenario.goal_tolerance

    def at_goal(root):
        if np.linalg.norm(plant.GetPositions(plant_context) - goal) < tol:
            return EventStatus.ReachedTermination(diagram, "at the goal")
        return EventStatus.Succeeded()

    simulator.set_monitor(at_goal)
    simulator.AdvanceTo(scenario.duration if duration is None else duration)
    positions = logger.FindLog(context).data()[:2].T
    dist = np.min([o.signed_distance(positions) for o in scenario.obstacles], axis=0)
    clear = float(np.min(dist) - scenario.robot_radius)
    return {
        "seed": seed,
        "reached_goal": bool(np.linalg.norm(plant.GetPositions(plant_context) - goal) < tol),
        "min_clearance_m": clear,
        "collided": clear <= 0.0,
        "time_s": float(context.get_time()),
    }


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenario", default="l-corridor")
    parser.add_argument("--seeds", type=int, default=1)
    args = parser.parse_args(argv)
    scenario = load_scenario(args.scenario)
    for seed in range(args.seeds):
        print(drive(scenario, seed))


if __name__ == "__main__":
    main()
