"""Robot models behind one protocol: the registry, the shared structure, and the third robot
(``point3d``, the planar robot's model in 3-D) on the quadrotor's worlds."""

import numpy as np
import pytest
import yaml

from lqgobs_drake import load_scenario
from lqgobs_drake.core.geometry.shapes import Sphere
from lqgobs_drake.core.obstacle.obstacle import LQGObstacle
from lqgobs_drake.diagram import build_diagram
from lqgobs_drake.robots import ROBOTS, Point3DRobot, RobotModel, RobotSpec
from lqgobs_drake.robots.planar import linearized_double_integrator
from lqgobs_drake.scenario import scenario_from_dict
from lqgobs_drake.simulate import run_scenario


def _point3d_copy(name: str, tmp_path, **changes):
    """A copy of a built-in scenario's file with the robot type set to point3d."""
    from importlib import resources as res

    text = (res.files("lqgobs_drake") / "scenarios" / f"{name}.yaml").read_text()
    data = yaml.safe_load(text)
    data["robot"]["type"] = "point3d"
    data.update(changes)
    path = tmp_path / f"{name}-point3d.yaml"
    path.write_text(yaml.safe_dump(data))
    return load_scenario(path)


@pytest.mark.parametrize("name", sorted(ROBOTS))
def test_every_registered_robot_implements_the_protocol(name):
    robot = ROBOTS[name].from_spec(RobotSpec(name, 0.2), noise_scale=1.0, source="test")
    assert isinstance(robot, RobotModel)
    assert robot.type_name == name and robot.dim in (2, 3) and robot.radius == 0.2
    x0 = robot.initial_state(np.arange(robot.dim, dtype=float) + 1.0)
    assert x0.shape == (robot.num_states,)
    np.testing.assert_allclose(robot.configuration(x0), np.arange(robot.dim) + 1.0)
    cell = robot.cell_at(x0)
    assert cell.key == robot.cell_key(x0) and len(cell.key) == robot.linearization_size
    assert cell.tables.CF.shape[1:] == (robot.dim, robot.num_states)
    L, E, x_bar, u_bar = robot.controller_gains()
    assert L.shape == (robot.num_inputs, robot.num_states)
    assert E.shape == (robot.num_inputs, robot.dim)
    # At rest at a target, the law holds the robot there: u = ū (hover for the quadrotor).
    np.testing.assert_allclose(
        u_bar - L @ (x0 - x_bar) + E @ robot.configuration(x0), u_bar, atol=1e-9
    )
    rows = np.concatenate(list(robot.sensor_groups.values()))
    assert np.array_equal(np.sort(rows), np.arange(robot.num_measurements))
    for group, offsets in robot.default_outliers.items():
        assert len(offsets) == len(robot.sensor_groups[group])


@pytest.mark.parametrize("dim", [2, 3])
def test_double_integrator_a_b_come_from_drakes_linearisation(dim):
    A, B = linearized_double_integrator(dim)
    Z, Id = np.zeros((dim, dim)), np.eye(dim)
    np.testing.assert_array_equal(A, np.block([[Z, Id], [Z, Z]]))
    np.testing.assert_array_equal(B, np.vstack([Z, Id]))


def test_point3d_gains_are_the_planar_closed_forms_in_3d():
    # Q = R = I, M = N = 0.01 I: L = [I, √2 I], E = I, K = [√3 I; I] · √(0.01/0.01) per axis.
    loop = Point3DRobot().closed_loop
    I3 = np.eye(3)
    np.testing.assert_allclose(loop.L, np.hstack([I3, np.sqrt(2) * I3]), atol=1e-12)
    np.testing.assert_allclose(loop.E, I3, atol=1e-12)
    np.testing.assert_allclose(loop.K, np.vstack([np.sqrt(3) * I3, I3]), atol=1e-9)
    # Each axis is the planar robot's: the 3-D steady-state covariance is its x block, ×I.
    planar = ROBOTS["planar"]().tables.Sigma_q[-1]
    # (rtol 1e-9 on the diagonal; the off-diagonal round-off of the Lyapunov solve is ~1e-16.)
    np.testing.assert_allclose(
        Point3DRobot().tables.Sigma_q[-1], planar[0, 0] * I3, rtol=1e-9, atol=1e-15
    )


def test_point3d_scenario_diagram_structure():
    scenario = scenario_from_dict(
        {
            "name": "p3",
            "robot": {"type": "point3d", "radius": 0.2},
            "start": [0.0, 0.0, 1.0],
            "path": [[0.0, 0.0, 1.0], [3.0, 0.0, 1.0]],
            "obstacles": [{"type": "sphere", "center": [1.5, 0.8, 1.0], "radius": 0.3}],
        }
    )
    diagram, setup = build_diagram(scenario)
    sizes = {"state": 6, "x_hat": 6, "target": 3, "clearance": 1}
    for port, size in sizes.items():
        assert diagram.GetOutputPort(port).size() == size
    assert isinstance(setup.robot, Point3DRobot)
    assert isinstance(setup.obstacle, LQGObstacle) and setup.obstacle.dim == 3
    assert isinstance(setup.world.primitives[0], Sphere)


def test_point3d_refuses_options_of_the_wrong_size():
    with pytest.raises(Exception, match=r"robot.*6x6"):
        scenario_from_dict(
            {
                "name": "p3",
                "robot": {"type": "point3d", "measurement_noise": np.eye(3).tolist(),
                          "motion_noise": np.eye(4).tolist()},
                "start": [0.0, 0.0, 1.0],
                "path": [[0.0, 0.0, 1.0]],
                "obstacles": [],
            }
        )  # fmt: skip


@pytest.mark.slow
@pytest.mark.parametrize("name", ["3-window", "s-maze"])
def test_point3d_flies_the_quadrotors_worlds(name, tmp_path):
    # The planar robot's noise (Σ_q(∞) = 0.07 I m², σ ≈ 0.26 m per axis) needs ~0.8 m of free
    # space around the path at p = 0.03, more than these windows (0.3 m beside the robot)
    # leave; at a fifth of that noise (σ ≈ 0.05 m) the same robot flies them.
    scenario = _point3d_copy(name, tmp_path, noise_scale=0.2)
    assert scenario.robot_type == "point3d" and scenario.dim == 3
    for seed in range(3):
        s = run_scenario(scenario, seed=seed).summary
        assert s["reached_goal"] and not s["collided"] and s["min_clearance_m"] > 0.0, s
