"""A robot the package did not write: ``add_lqg_obstacle_controller`` and scenario robot types.

Oracles: closed-form dynamics of a URDF base (masses on prismatic joints), central finite
differences of Drake's ``QuadrotorPlant`` derivatives, SciPy's Riccati solvers, and seeded
flights of the examples (goal reached, no collision on the logged trajectory).
"""

from __future__ import annotations

import importlib.util
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest
import scipy.linalg
from pydrake.examples import QuadrotorPlant
from pydrake.geometry import SceneGraph
from pydrake.multibody.parsing import Parser
from pydrake.multibody.plant import MultibodyPlant
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import LogVectorOutput

import lqgobs_drake
from lqgobs_drake import (
    Disc,
    Limits,
    LQGObsError,
    PlanarRobot,
    ScenarioError,
    SelectorRobot,
    add_lqg_obstacle_controller,
    load_scenario,
)
from lqgobs_drake.robots import RobotRegistry
from lqgobs_drake.scenario import scenario_from_dict
from lqgobs_drake.scene import register_obstacles

ROOT = Path(__file__).resolve().parents[1]


def _example(name):
    spec = importlib.util.spec_from_file_location(name, ROOT / "examples" / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


BASE = _example("multibody_base")
QUAD = _example("drake_quadrotor")


def _base_builder(obstacles=None):
    builder = DiagramBuilder()
    scene_graph = builder.AddNamedSystem("scene_graph", SceneGraph())
    obstacles = [Disc((2.0, 0.0), 0.3)] if obstacles is None else obstacles
    ids = register_obstacles(scene_graph, list(obstacles), 2)
    plant = builder.AddNamedSystem("base", MultibodyPlant(time_step=0.0))
    Parser(plant).AddModelsFromString(BASE.BASE_URDF, "urdf")
    plant.Finalize()
    return builder, scene_graph, ids, plant


def _base_kwargs(scene_graph, ids, plant, **changes):
    kwargs = dict(
        scene_graph=scene_graph,
        obstacle_ids=ids,
        path=[[0.0, 0.0], [4.0, 0.0]],
        operating_point=(np.zeros(4), np.zeros(2)),
        configuration=np.eye(2, 4),
        radius=0.1,
        actuation=plant.get_actuation_input_port(),
        measurement=plant.get_state_output_port(),
        motion_noise_density=0.01 * np.eye(2),
        measurement_noise=0.01 * np.eye(4),
    )
    kwargs.update(changes)
    return kwargs


def test_the_multibody_base_is_linearised_as_its_closed_form():
    builder, scene_graph, ids, plant = _base_builder()
    lqg = add_lqg_obstacle_controller(builder, plant, **_base_kwargs(scene_graph, ids, plant))
    lin = lqg.linearization
    # Joint x carries both bodies (0.4 + 0.6 kg), joint y the base (0.6 kg): ẍ = f_x / 1.0,
    # ÿ = f_y / 0.6. Drake's rigid-body algebra is exact to round-off (1e-12).
    A = np.block([[np.zeros((2, 2)), np.eye(2)], [np.zeros((2, 4))]])
    B = np.vstack([np.zeros((2, 2)), np.diag([1 / 1.0, 1 / 0.6])])
    np.testing.assert_allclose(lin.A, A, atol=1e-12)
    np.testing.assert_allclose(lin.B, B, atol=1e-12)
    np.testing.assert_allclose(lin.H, np.eye(4), atol=1e-12)
    np.testing.assert_allclose(lin.V, B, atol=1e-12)  # the noise enters with the forces
    # Gains against SciPy's Riccati solvers on the closed form (relative 1e-8: both solvers).
    loop = lqg.closed_loop
    C = np.eye(2, 4)
    S = scipy.linalg.solve_continuous_are(A, B, C.T @ C, np.eye(2))
    np.testing.assert_allclose(loop.L, B.T @ S, rtol=1e-8, atol=1e-10)
    P = scipy.linalg.solve_continuous_are(
        A.T, np.eye(4), B @ (0.01 * np.eye(2)) @ B.T, 0.01 * np.eye(4)
    )
    np.testing.assert_allclose(loop.K, P / 0.01, rtol=1e-6, atol=1e-8)  # K = P Hᵀ N⁻¹
    assert isinstance(lqg.robot, SelectorRobot)


def test_the_quadrotor_linearisation_matches_finite_differences():
    plant = QuadrotorPlant()
    hover = plant.m() * plant.g() / 4
    x_bar, u_bar = np.zeros(12), np.full(4, hover)
    from lqgobs_drake.controller import linearize_plant

    lin = linearize_plant(
        plant, x_bar=x_bar, u_bar=u_bar, actuation=plant.get_input_port(0),
        measurement=plant.get_output_port(0), motion_noise=plant.get_input_port(0),
    )  # fmt: skip
    context = plant.CreateDefaultContext()

    def f(x, u):
        context.SetContinuousState(x)
        plant.get_input_port(0).FixValue(context, u)
        return plant.EvalTimeDerivatives(context).CopyToVector()

    # Central differences with h = 1e-5: truncation ~ h² |f'''| and round-off ~ 1e-16 / h,
    # both below 1e-7 for these smooth trigonometric dynamics.
    h = 1e-5
    A = np.column_stack([(f(x_bar + h * e, u_bar) - f(x_bar - h * e, u_bar)) / (2 * h)
                         for e in np.eye(12)])  # fmt: skip
    B = np.column_stack([(f(x_bar, u_bar + h * e) - f(x_bar, u_bar - h * e)) / (2 * h)
                         for e in np.eye(4)])  # fmt: skip
    np.testing.assert_allclose(lin.A, A, atol=1e-7)
    np.testing.assert_allclose(lin.B, B, atol=1e-7)
    np.testing.assert_allclose(f(x_bar, u_bar), 0.0, atol=1e-12)  # hover is an equilibrium


def test_a_goal_is_the_straight_path_from_the_start():
    builder, scene_graph, ids, plant = _base_builder()
    x0 = np.array([0.5, -0.2, 0.0, 0.0])
    kwargs = _base_kwargs(scene_graph, ids, plant, path=None, goal=[4.0, 1.0])
    lqg = add_lqg_obstacle_controller(builder, plant, initial_estimate=x0, **kwargs)
    np.testing.assert_array_equal(lqg.policy.path.points, [[0.5, -0.2], [4.0, 1.0]])


def test_the_quadrotors_own_sphere_is_where_the_scene_graph_measures_it():
    """The example's sphere (posed from the plant's state) against the primitives: Drake's
    signed distance to the nearest obstacle is the primitives' minus the radius (1e-6 m:
    both exact for a sphere against boxes)."""
    scenario = load_scenario("s-maze")
    diagram, plant, _, _, x0 = QUAD.build(scenario)
    context = diagram.CreateDefaultContext()
    x = x0.copy()
    x[:6] = [4.0, 2.2, 1.3, 0.2, -0.1, 0.5]
    plant.GetMyMutableContextFromRoot(context).SetContinuousState(x)
    scene_graph = diagram.GetSubsystemByName("scene_graph")
    query = scene_graph.get_query_output_port().Eval(scene_graph.GetMyContextFromRoot(context))
    inspector = query.inspector()
    robot = [g for g in inspector.GetAllGeometryIds() if inspector.GetName(g) == "quadrotor"]
    phi = min(
        pair.distance
        for pair in query.ComputeSignedDistancePairwiseClosestPoints(max_distance=10.0)
        if robot[0] in (pair.id_A, pair.id_B)
    )
    assert abs(phi - QUAD.clearance(scenario, x[None, :3])) < 1e-6


def _actuation(lqg, x_hat, target):
    """The controller's law evaluated at ``x_hat`` and ``target`` (its own subsystem)."""
    law = lqg.controller
    ctx = law.CreateDefaultContext()
    law.GetInputPort("x_hat").FixValue(ctx, x_hat)
    law.GetInputPort("target").FixValue(ctx, target)
    return law.GetOutputPort("u").Eval(ctx)


def test_an_operating_point_away_from_the_origin_gives_the_same_law():
    """The base's linear model is the same everywhere (A P = 0): linearising at (1, 2) must
    give the law and the tables' configuration of linearising at the origin."""
    laws, configs = [], []
    x_hat, target = np.array([0.5, -0.3, 0.2, 0.1]), np.array([3.0, 1.0])
    for x_bar in (np.zeros(4), np.array([1.0, 2.0, 0.0, 0.0])):
        builder, scene_graph, ids, plant = _base_builder()
        kwargs = _base_kwargs(scene_graph, ids, plant, operating_point=(x_bar, np.zeros(2)))
        lqg = add_lqg_obstacle_controller(builder, plant, **kwargs)
        laws.append(_actuation(lqg, x_hat, target))
        tables = lqg.robot.loop_cell.tables
        x_lin = lqg.robot.linear_coordinates(x_hat)
        configs.append(tables.means(x_lin, target[None, :])[:, 0, :])  # (J, d)
    np.testing.assert_allclose(laws[0], laws[1], atol=1e-12)
    np.testing.assert_allclose(configs[0], configs[1], atol=1e-12)
    np.testing.assert_allclose(configs[0][0], x_hat[:2], atol=1e-12)  # μ(0) = C x̂


def test_the_filter_rests_at_the_operating_point():
    """x̂̇ = 0 at x̂ = x̄, z = z̄, u = ū (the affine filter's offset), here for the quadrotor."""
    builder = DiagramBuilder()
    scene_graph = builder.AddNamedSystem("scene_graph", SceneGraph())
    plant = builder.AddNamedSystem("quadrotor", QuadrotorPlant())
    hover = plant.m() * plant.g() / 4
    x_bar = np.r_[1.0, 2.0, 1.5, np.zeros(9)]
    lqg = add_lqg_obstacle_controller(
        builder, plant, scene_graph=scene_graph, obstacle_ids=[], path=[[1.0, 2.0, 1.5]],
        operating_point=(x_bar, np.full(4, hover)), configuration=np.eye(3, 12), radius=0.3,
        motion_noise_density=1e-3 * np.eye(4), measurement_noise=1e-4 * np.eye(12),
        state_cost=QUAD.STATE_COST, initial_estimate=x_bar,
    )  # fmt: skip
    est = lqg.estimator
    ctx = est.CreateDefaultContext()
    est.GetInputPort("z").FixValue(ctx, x_bar)
    est.GetInputPort("u").FixValue(ctx, np.full(4, hover))
    np.testing.assert_allclose(est.EvalTimeDerivatives(ctx).CopyToVector(), 0.0, atol=1e-12)
    # and the law at rest at a target there is the hover input
    u = _actuation(lqg, x_bar, x_bar[:3])
    np.testing.assert_allclose(u, hover, atol=1e-9)


@pytest.mark.parametrize(
    "change, field",
    [
        ({"operating_point": (np.array([0, 0, 1.0, 0]), np.zeros(2))}, "operating_point"),
        ({"operating_point": lambda x: x}, "operating_point"),
        ({"measurement_noise": np.eye(2)}, "measurement_noise"),
        ({"motion_noise_density": np.eye(3)}, "motion_noise_density"),
        ({"configuration": np.eye(2, 3)}, "configuration"),
        ({"actuation": "no_such_port"}, "actuation"),
        ({"actuation": 3}, "actuation must be an input port"),
        ({"goal": [1.0, 0.0]}, "exactly one"),
        ({"path": None}, "exactly one"),
        ({"path": None, "goal": [1.0, 0.0, 0.0]}, "goal must have 2"),
        ({"measurement": "actuation"}, "measurement: the plant has no vector output"),
        ({"cell_key": lambda x: (0.0,)}, "cell_key"),
        ({"operating_point": lambda key: (np.zeros(4), np.zeros(2))}, "cell_key"),
        ({"radius": -1.0}, "radius must"),
        ({"limits": Limits(np.zeros(3), np.ones(3))}, "limits"),
        ({"limits": Limits(np.ones(2), np.full(2, 2.0))}, "limits"),
        ({"p": 2.0}, "p must"),
        ({"bound": "nope"}, "bound must"),
        ({"path": [[0.0, 0.0, 0.0]]}, "path"),
        ({"period": 0.0}, "period must"),
        ({"initial_estimate": np.zeros(3)}, "initial_estimate"),
    ],
)
def test_errors_name_the_argument(change, field):
    builder, scene_graph, ids, plant = _base_builder()
    with pytest.raises(LQGObsError, match=field):
        add_lqg_obstacle_controller(
            builder, plant, **_base_kwargs(scene_graph, ids, plant, **change)
        )


def test_a_plant_outside_the_builder_is_refused():
    builder, scene_graph, ids, _ = _base_builder()
    other = MultibodyPlant(time_step=0.0)
    Parser(other).AddModelsFromString(BASE.BASE_URDF, "urdf")
    other.Finalize()
    with pytest.raises(LQGObsError, match="plant"):
        add_lqg_obstacle_controller(builder, other, **_base_kwargs(scene_graph, ids, other))


def test_the_public_names_and_the_port_block():
    for name in ("LQGObstacleSelector", "SelectionPolicy", "World", "ObstacleReader",
                 "add_lqg_obstacle_controller", "LQGObstacleController", "Limits",
                 "RobotRegistry", "SelectorRobot"):  # fmt: skip
        assert name in lqgobs_drake.__all__ and hasattr(lqgobs_drake, name), name
    doc = add_lqg_obstacle_controller.__doc__
    assert ".. pydrake_system::" in doc
    for port in ("measurement", "geometry_query", "actuation", "target", "status"):
        assert f"- {port}" in doc, port
    assert isinstance(PlanarRobot(), SelectorRobot)


def _scenario_data(robot_type):
    return {
        "name": "mine",
        "robot": {"type": robot_type, "radius": 0.2},
        "start": [0.0, 0.0],
        "path": [[0.0, 0.0], [3.0, 0.0]],
        "obstacles": [{"type": "disc", "center": [1.5, 2.0], "radius": 0.5}],
    }


def _make_planar(spec, *, noise_scale, source):
    return PlanarRobot(radius=spec.radius, noise_scale=noise_scale)


def test_a_registered_robot_type_is_the_callers_own():
    registry = RobotRegistry()
    registry.register_robot("lab-base", _make_planar)
    scenario = scenario_from_dict(_scenario_data("lab-base"), robots=registry)
    model = scenario.robot_model()
    assert isinstance(model, PlanarRobot) and model.radius == 0.2 and scenario.dim == 2
    # another registry (and the default one) does not know it: no state shared between them
    with pytest.raises(ScenarioError, match=r"field 'robot.type' must be one of"):
        scenario_from_dict(_scenario_data("lab-base"))
    with pytest.raises(ScenarioError, match=r"field 'robot.type'"):
        scenario_from_dict(_scenario_data("lab-base"), robots=RobotRegistry())
    with pytest.raises(LQGObsError, match="built-in"):
        registry.register_robot("planar", _make_planar)


@pytest.fixture
def factory_module(tmp_path, monkeypatch):
    (tmp_path / "my_lab_robots.py").write_text(
        textwrap.dedent(
            """
            from lqgobs_drake import PlanarRobot

            def make(spec, *, noise_scale, source):
                return PlanarRobot(radius=spec.radius, noise_scale=noise_scale)

            def broken(spec, *, noise_scale, source):
                raise RuntimeError("the lab's calibration file is missing")

            def not_a_robot(spec, *, noise_scale, source):
                return 42
            """
        )
    )
    monkeypatch.syspath_prepend(str(tmp_path))
    yield tmp_path
    sys.modules.pop("my_lab_robots", None)


def test_an_import_string_names_a_factory(factory_module):
    scenario = scenario_from_dict(_scenario_data("my_lab_robots:make"))
    assert isinstance(scenario.robot_model(), PlanarRobot) and scenario.dim == 2


@pytest.mark.parametrize(
    "robot_type, message",
    [
        ("my_lab_robots:missing", "cannot import the robot factory"),
        ("no_such_package.robots:make", "cannot import the robot factory"),
        ("my_lab_robots:broken", "calibration file is missing"),
        ("my_lab_robots:not_a_robot", "not a robot model"),
        ("nonsense", "must be one of"),
    ],
)
def test_a_bad_factory_is_one_line_naming_the_field(factory_module, robot_type, message):
    with pytest.raises(ScenarioError, match="field 'robot.type'") as info:
        scenario_from_dict(_scenario_data(robot_type))
    assert message in str(info.value) and "\n" not in str(info.value)


def test_the_cli_refuses_a_failing_factory_with_exit_code_2(factory_module, capsys):
    import yaml

    from lqgobs_drake.cli import main

    path = factory_module / "mine.yaml"
    path.write_text(yaml.safe_dump(_scenario_data("my_lab_robots:broken")))
    assert main(["check", str(path)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "field 'robot.type'" in err


def test_the_cli_runs_a_scenario_of_an_imported_robot_type(factory_module, capsys):
    """``lqgobs run`` of a file whose robot is ``my_lab_robots:make`` (a planar robot of the
    user's module): the run's summary is the built-in planar robot's for the same seed."""
    import json

    import yaml

    from lqgobs_drake.cli import main

    summaries = []
    for robot_type in ("my_lab_robots:make", "planar"):
        path = factory_module / f"{robot_type.replace(':', '_')}.yaml"
        path.write_text(yaml.safe_dump(_scenario_data(robot_type)))
        out = factory_module / f"{path.stem}.json"
        code = main(["run", str(path), "--duration", "1.0", "--seed", "3", "--summary", str(out)])
        assert code == 0, capsys.readouterr().err
        summaries.append(json.loads(out.read_text()))
    for key in ("min_clearance_m", "collided", "blocked_cycles"):
        assert summaries[0][key] == summaries[1][key], key  # same robot, same seed: same run


@pytest.mark.slow
@pytest.mark.parametrize("name", ["s-maze", "3-window", "forest"])
def test_drakes_quadrotor_flies_the_builtin_worlds(name):
    """Two seeds per world (the 20-seed figures are in the README): every flight at the goal
    without collision (the logged sphere, every 10 ms, never touches an obstacle)."""
    scenario = load_scenario(name)
    for seed in (0, 1):
        result = QUAD.fly(scenario, seed)
        assert result["reached_goal"] and not result["collided"], result


@pytest.mark.slow
def test_the_multibody_base_drives_the_l_corridor():
    scenario = load_scenario("l-corridor")
    for seed in (0, 1):
        result = BASE.drive(scenario, seed)
        assert result["reached_goal"] and not result["collided"], result


ARM_URDF = """<?xml version="1.0"?>
<robot name="arm">
  <link name="world"/>
  <link name="upper"><inertial><origin xyz="1 0 0"/><mass value="1.0"/>
    <inertia ixx="1e-3" iyy="1e-3" izz="1e-3" ixy="0" ixz="0" iyz="0"/></inertial></link>
  <link name="fore"><inertial><origin xyz="0.8 0 0"/><mass value="0.5"/>
    <inertia ixx="1e-3" iyy="1e-3" izz="1e-3" ixy="0" ixz="0" iyz="0"/></inertial></link>
  <joint name="shoulder" type="revolute"><parent link="world"/><child link="upper"/>
    <axis xyz="0 0 1"/><limit lower="-10" upper="10" effort="100" velocity="100"/></joint>
  <joint name="elbow" type="revolute"><parent link="upper"/><child link="fore"/>
    <origin xyz="1 0 0"/><axis xyz="0 0 1"/>
    <limit lower="-10" upper="10" effort="100" velocity="100"/></joint>
  <transmission type="SimpleTransmission" name="t1"><actuator name="m1"/>
    <joint name="shoulder"/><mechanicalReduction>1</mechanicalReduction></transmission>
  <transmission type="SimpleTransmission" name="t2"><actuator name="m2"/>
    <joint name="elbow"/><mechanicalReduction>1</mechanicalReduction></transmission>
</robot>
"""
#: Link lengths (m) and the point masses at their ends (kg) of ``ARM_URDF``; izz (kg m²).
L1, L2, M1, M2, IZZ = 1.0, 0.8, 1.0, 0.5, 1e-3
#: The relinearisation grid of the arm's joint angles (rad).
ARM_CELL = 0.25


def hand(x):
    """The arm's hand position (2,) m of a state (q1, q2, v1, v2): the configuration."""
    q1, q2 = x[0], x[1]
    return np.array(
        [L1 * np.cos(q1) + L2 * np.cos(q1 + q2), L1 * np.sin(q1) + L2 * np.sin(q1 + q2)]
    )


def _arm(obstacles, path, q0, seed_noise=True):
    """A horizontal two-link arm (gravity along its joint axes does no work: it rests at
    every angle with zero torque), relinearised on a grid of its joint angles."""
    builder = DiagramBuilder()
    scene_graph = builder.AddNamedSystem("scene_graph", SceneGraph())
    ids = register_obstacles(scene_graph, obstacles, 2)
    plant = builder.AddNamedSystem("arm", MultibodyPlant(time_step=0.0))
    Parser(plant).AddModelsFromString(ARM_URDF, "urdf")
    plant.Finalize()
    torques = BASE.add_noisy(builder, "torque", 2, 0.01 * np.eye(2), None)
    builder.Connect(torques.get_output_port(), plant.get_actuation_input_port())
    sensed = BASE.add_noisy(builder, "encoders", 4, 1e-4 * np.eye(4), plant.get_state_output_port())
    x0 = np.r_[q0, 0.0, 0.0]
    lqg = add_lqg_obstacle_controller(
        builder, plant, scene_graph=scene_graph, obstacle_ids=ids, path=path,
        operating_point=lambda key: (np.r_[key, 0.0, 0.0], np.zeros(2)),
        cell_key=lambda x: tuple(np.round(x[:2] / ARM_CELL) * ARM_CELL),
        configuration=hand, radius=0.1, actuation=plant.get_actuation_input_port(),
        measurement=plant.get_state_output_port(), motion_noise_density=0.01 * np.eye(2),
        measurement_noise=1e-4 * np.eye(4), actuation_sink=torques.get_input_port(0),
        measurement_source=sensed.get_output_port(), initial_estimate=x0, p=0.01,
        candidate_spacing=0.05, lookahead=0.5, Q=4 * np.eye(2), R=0.1 * np.eye(2),
    )  # fmt: skip
    logger = LogVectorOutput(plant.get_state_output_port(), builder, publish_period=0.01)
    return builder.Build(), plant, lqg, logger, x0


def test_each_cell_of_a_relinearised_arm_is_its_closed_form():
    q0 = np.array([-0.5, 1.5])
    _, _, lqg, _, x0 = _arm([Disc((1.3, 1.0), 0.2)], [hand(np.r_[q0, 0, 0]), [0.2, 1.3]], q0)
    robot = lqg.robot
    for key in ((-0.5, 1.5), (0.25, 2.0)):
        model = robot.model(key)
        q1, q2 = key
        c2 = np.cos(q2)
        # Point masses at the link ends plus each link's izz about its own axis.
        M = np.array(
            [[M1 * L1**2 + M2 * (L1**2 + L2**2 + 2 * L1 * L2 * c2) + 2 * IZZ,
              M2 * (L2**2 + L1 * L2 * c2) + IZZ],
             [M2 * (L2**2 + L1 * L2 * c2) + IZZ, M2 * L2**2 + IZZ]]
        )  # fmt: skip
        np.testing.assert_allclose(model.lin.B[2:], np.linalg.inv(M), rtol=1e-10)
        np.testing.assert_allclose(model.lin.A[:2, 2:], np.eye(2), atol=1e-12)
        np.testing.assert_allclose(model.lin.A[2:], 0.0, atol=1e-12)  # at rest, no torque
        J = np.array(
            [[-L1 * np.sin(q1) - L2 * np.sin(q1 + q2), -L2 * np.sin(q1 + q2)],
             [L1 * np.cos(q1) + L2 * np.cos(q1 + q2), L2 * np.cos(q1 + q2)]]
        )  # fmt: skip
        # The hand's Jacobian by central differences (step 1e-6: error ~1e-12 · |f'''|).
        np.testing.assert_allclose(model.cell.closed_loop.model.C[:, :2], J, atol=1e-8)
        # The tables' configuration is the hand's (to first order about the cell's angles).
        x = np.r_[np.array(key) + 0.01, 0.0, 0.0]
        x_lin = robot.linear_coordinates(x) if robot.cell_key(x) == key else None
        if x_lin is not None:
            mu0 = model.cell.tables.means(x_lin, hand(x)[None, :])[0, 0]
            np.testing.assert_allclose(mu0, hand(x), atol=2 * (L1 + L2) * 0.01**2)
    assert robot.cell_key(x0) == (-0.5, 1.5)


def test_a_relinearised_arm_reaches_around_an_obstacle():
    """The hand (a 0.1 m sphere) from (1.31, 0.19) to (0.2, 1.3) m past a pillar; the
    filter and law switch with the selector's cell (several are used)."""
    from pydrake.common import RandomGenerator
    from pydrake.systems.analysis import Simulator

    q0 = np.array([-0.5, 1.5])
    start, goal = hand(np.r_[q0, 0, 0]), np.array([0.2, 1.3])
    pillar = Disc((0.95, 0.95), 0.15)
    diagram, plant, lqg, logger, x0 = _arm([pillar], [start, [0.55, 0.45], goal], q0)
    simulator = Simulator(diagram)
    context = simulator.get_mutable_context()
    diagram.SetRandomContext(context, RandomGenerator(1))
    plant.SetPositionsAndVelocities(plant.GetMyMutableContextFromRoot(context), x0)
    simulator.AdvanceTo(8.0)
    states = logger.FindLog(context).data().T
    hands = np.array([hand(x) for x in states])
    assert np.linalg.norm(hands[-1] - goal) < 0.1
    assert np.min(pillar.signed_distance(hands)) > 0.1  # the hand's sphere never touches it
    assert len(lqg.robot.cached_keys()) >= 3


def test_a_diagram_of_a_python_plant_is_designed_as_the_builtin_planar_robot():
    """A ``Diagram`` (the package's templated double integrator and a ``MatrixGain`` that
    measures its position), its motion noise on its own input port: the gains are those of
    ``PlanarRobot`` with the same densities and weights (1e-9: the same solvers on the
    same matrices, reached by another path)."""
    from pydrake.systems.primitives import MatrixGain

    from lqgobs_drake.robots.planar import DoubleIntegratorPlant

    inner = DiagramBuilder()
    point = inner.AddNamedSystem("point", DoubleIntegratorPlant(dim=2))
    sensor = inner.AddNamedSystem("sensor", MatrixGain(np.eye(2, 4)))
    inner.Connect(point.GetOutputPort("state"), sensor.get_input_port())
    inner.ExportInput(point.GetInputPort("u"), "u")
    inner.ExportInput(point.GetInputPort("motion_noise"), "w")
    inner.ExportOutput(sensor.get_output_port(), "z")
    inner.ExportOutput(point.GetOutputPort("state"), "state")
    system = inner.Build()
    builder = DiagramBuilder()
    scene_graph = builder.AddNamedSystem("scene_graph", SceneGraph())
    ids = register_obstacles(scene_graph, [Disc((2.0, 0.3), 0.5)], 2)
    plant = builder.AddNamedSystem("my_point", system)
    lqg = add_lqg_obstacle_controller(
        builder, plant, scene_graph=scene_graph, obstacle_ids=ids, path=[[0, 0], [4, 0]],
        operating_point=(np.zeros(4), np.zeros(2)), configuration=np.eye(2, 4), radius=0.0,
        actuation="u", measurement="z", motion_noise="w",
        motion_noise_density=0.01 * np.eye(4), measurement_noise=0.01 * np.eye(2),
    )  # fmt: skip
    ours, theirs = lqg.closed_loop, PlanarRobot().closed_loop
    for name in ("L", "E", "K", "P", "S"):
        np.testing.assert_allclose(getattr(ours, name), getattr(theirs, name), atol=1e-9)
    np.testing.assert_allclose(lqg.linearization.V, np.eye(4), atol=1e-12)
    np.testing.assert_allclose(lqg.linearization.H, np.eye(2, 4), atol=1e-12)
    # and the two LQG-Obstacles agree on targets inside and outside
    from lqgobs_drake import LQGObstacle

    targets = np.array([[2.0, 0.3], [-3.0, 0.0], [1.4, 0.0]])
    x_hat = np.array([0.0, 0.0, 1.0, 0.0])
    mine = LQGObstacle(lqg.robot.loop_cell, [Disc((2.0, 0.3), 0.5)], p=0.01)
    builtin = LQGObstacle(PlanarRobot(), [Disc((2.0, 0.3), 0.5)], p=0.01)
    assert mine.contains(x_hat, targets).tolist() == builtin.contains(x_hat, targets).tolist()
