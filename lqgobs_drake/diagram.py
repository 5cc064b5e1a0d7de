"""Factories that wire a scenario's Drake diagram (SPEC §4, issue 2).

``build_diagram(scenario)`` returns a named ``Diagram``; every subsystem is added with
``AddNamedSystem`` and every connection is made between named ports. Subsystems (by name):
``scene_graph``, ``motion_noise``, ``motion_noise_scaling``, ``plant``, ``measurement_noise``,
``measurement_noise_scaling``, ``sensor``, ``estimator``, ``selector``, ``controller``,
``robot_pose``, ``clearance``, and the loggers ``state_log``, ``x_hat_log``, ``target_log``,
``status_log``, ``clearance_log``. Exported ports: outputs ``state``, ``x_hat``, ``target``,
``status``, ``clearance``.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import partial

import numpy as np
from pydrake.common import RandomDistribution
from pydrake.geometry import (
    GeometryFrame,
    GeometryInstance,
    MakePhongIllustrationProperties,
    Meshcat,
    MeshcatVisualizer,
    MeshcatVisualizerParams,
    ProximityProperties,
    Role,
    SceneGraph,
)
from pydrake.geometry import Sphere as DrakeSphere
from pydrake.math import RigidTransform
from pydrake.systems.framework import Diagram, DiagramBuilder
from pydrake.systems.primitives import LogVectorOutput, MatrixGain, RandomSource

from .errors import LQGObsError, ScenarioError
from .core.obstacle import LQGObstacle
from .robots import PlanarRobot
from .scenario import Scenario, obstacles_from_scene_graph, register_obstacles
from .core.selection import GuidingPath, select_target
from .systems import (
    ClearanceMonitor,
    LQGController,
    LQGObstacleSelector,
    PlanarRobotPlant,
    PositionSensor,
    RobotPose,
    SteadyStateKalmanFilterSystem,
)
from .systems.common import sampled_innovation_covariance

#: Sample period (s) of the held Gaussian samples that approximate white noise.
NOISE_SAMPLE_PERIOD = 0.005
#: The selector's period (s): the paper's camera rate.
SELECTOR_PERIOD = 1.0 / 30.0
ROBOT_COLOR = (0.15, 0.35, 0.85, 1.0)


@dataclass
class PlanarSetup:
    """What ``build_diagram`` made besides the diagram: the robot model, the LQG-Obstacle
    (built from the SceneGraph's obstacles), the guiding path and the obstacle geometry ids."""

    robot: PlanarRobot
    obstacle: LQGObstacle
    path: GuidingPath
    obstacle_ids: list
    scene_graph: SceneGraph
    visualizer: MeshcatVisualizer | None = None


def noise_scaling(density: np.ndarray, sample_period: float) -> np.ndarray:
    """Gain G with G Gᵀ = density / h: maps N(0, I) held for h to white noise of ``density``."""
    density = np.asarray(density, dtype=float)
    w, U = np.linalg.eigh(0.5 * (density + density.T))
    return U @ np.diag(np.sqrt(np.maximum(w, 0.0) / sample_period))


def add_noise(builder: DiagramBuilder, name: str, gain, sample_period: float) -> MatrixGain:
    """Add a seeded Gaussian ``RandomSource`` named ``name`` held for ``sample_period`` s and
    the ``MatrixGain`` ``name + "_scaling"`` that shapes it (``gain`` (k, m): N(0, I_m) samples
    to the noise); returns the gain system, whose output ``"y0"`` is the noise (k)."""
    gain = np.atleast_2d(np.asarray(gain, dtype=float))
    source = builder.AddNamedSystem(
        name, RandomSource(RandomDistribution.kGaussian, gain.shape[1], sample_period)
    )
    scaling = builder.AddNamedSystem(f"{name}_scaling", MatrixGain(gain))
    builder.Connect(source.GetOutputPort("output"), scaling.GetInputPort("u0"))
    return scaling


def _simulated(nominal: np.ndarray, scale: float) -> np.ndarray:
    return nominal * scale**2


def planar_robot_for(scenario: Scenario) -> PlanarRobot:
    """The planar robot model a scenario asks for (radius and noise scale)."""
    if scenario.robot_type != "planar":
        raise ScenarioError(f"{scenario.source}: robot type {scenario.robot_type!r} is not planar")
    try:
        return PlanarRobot(
            radius=scenario.robot_radius, noise_scale=scenario.noise_scale, **scenario.robot_noise
        )
    except LQGObsError as exc:
        raise ScenarioError(f"{scenario.source}: {exc}") from exc


def build_diagram(
    scenario: Scenario,
    *,
    meshcat: Meshcat | None = None,
    noise_sample_period: float = NOISE_SAMPLE_PERIOD,
    selector_period: float = SELECTOR_PERIOD,
    log_period: float = 0.0,
    simulated_noise_scale: float | None = None,
    faults=None,
) -> tuple[Diagram, PlanarSetup]:
    """Build the closed-loop diagram of ``scenario``; returns ``(diagram, setup)``.

    ``meshcat``: when given, a ``MeshcatVisualizer`` (illustration role, 30 Hz) is added.
    ``log_period`` 0 logs the state and clearance at every integrator step (so that the
    minimum clearance is not missed between samples). The robot starts at rest at
    ``scenario.start`` (or with ``start_velocity``), and so does the estimate.
    ``simulated_noise_scale``: the controller, filter and LQG-Obstacle are designed for
    ``scenario.noise_scale``; the simulated noise uses this scale instead when given (0 gives
    the maximum-likelihood execution of the paper's Fig. 5a).
    ``faults``: an optional ``faults.FaultPlan``: its sensor faults are applied by a
    ``sensor_faults`` subsystem between ``sensor`` and ``estimator``, its selector overruns by
    wrapping the selector's policy (the quadrotor's: see ``quadrotor.diagram``).
    """
    if scenario.robot_type == "quadrotor":
        from .quadrotor.diagram import build_quadrotor_diagram

        return build_quadrotor_diagram(
            scenario,
            meshcat=meshcat,
            selector_period=selector_period,
            log_period=log_period,
            simulated_noise_scale=simulated_noise_scale,
            faults=faults,
        )
    robot = planar_robot_for(scenario)
    loop = robot.closed_loop
    sim_scale = robot.noise_scale if simulated_noise_scale is None else float(simulated_noise_scale)
    if not (np.isfinite(sim_scale) and sim_scale >= 0):
        raise ScenarioError(f"simulated_noise_scale must be >= 0, got {simulated_noise_scale!r}")
    x0 = np.concatenate([scenario.start, scenario.start_velocity])

    builder = DiagramBuilder()
    scene = add_scene(builder, scenario)
    scene_graph, obstacle_ids = scene.scene_graph, scene.obstacle_ids
    # The selector's obstacles are read back from the SceneGraph: one source of truth.
    obstacles = obstacles_from_scene_graph(scene_graph, scenario.dim)
    obstacle = LQGObstacle(robot, obstacles, p=scenario.p, bound=scenario.bound)
    path = GuidingPath(scenario.path, scenario.candidate_spacing)

    plant = builder.AddNamedSystem("plant", PlanarRobotPlant(initial_state=x0))
    motion_scaling = add_noise(
        builder,
        "motion_noise",
        noise_scaling(_simulated(robot.nominal_motion_noise, sim_scale), noise_sample_period),
        noise_sample_period,
    )
    measurement_scaling = add_noise(
        builder,
        "measurement_noise",
        noise_scaling(_simulated(robot.nominal_measurement_noise, sim_scale), noise_sample_period),
        noise_sample_period,
    )
    sensor = builder.AddNamedSystem("sensor", PositionSensor(robot.H))
    estimator = builder.AddNamedSystem(
        "estimator",
        SteadyStateKalmanFilterSystem(
            robot.A,
            robot.B,
            robot.H,
            loop.K,
            x0,
            innovation_covariance=sampled_innovation_covariance(
                robot.H, loop.P, loop.model.measurement_noise, noise_sample_period
            ),
            sample_period=noise_sample_period,
        ),
    )
    policy = partial(select_target, obstacle, path)
    injector = None
    if faults is not None:
        policy = faults.wrap_policy(policy)
        injector = faults.injector(num_measurements=2, sample_period=noise_sample_period)
        if injector is not None:
            injector = builder.AddNamedSystem("sensor_faults", injector)
    selector = builder.AddNamedSystem(
        "selector",
        LQGObstacleSelector(
            policy,
            num_states=4,
            initial_target=scenario.start,
            period=selector_period,
        ),
    )
    controller = builder.AddNamedSystem("controller", LQGController(loop.L, loop.E))
    clearance = add_ground_truth(builder, scene, robot.C)

    def connect(src, out_name, dst, in_name):
        builder.Connect(src.GetOutputPort(out_name), dst.GetInputPort(in_name))

    connect(motion_scaling, "y0", plant, "motion_noise")
    connect(measurement_scaling, "y0", sensor, "measurement_noise")
    connect(plant, "state", sensor, "state")
    if injector is None:
        connect(sensor, "z", estimator, "z")
    else:
        connect(sensor, "z", injector, "z")
        connect(injector, "z", estimator, "z")
    connect(controller, "u", estimator, "u")
    connect(controller, "u", plant, "u")
    connect(estimator, "x_hat", selector, "x_hat")
    connect(estimator, "x_hat", controller, "x_hat")
    connect(selector, "target", controller, "target")
    diagram, visualizer = finish_diagram(
        builder,
        scenario,
        scene,
        plant=plant,
        estimator=estimator,
        selector=selector,
        clearance=clearance,
        meshcat=meshcat,
        log_period=log_period,
        selector_period=selector_period,
    )
    return diagram, PlanarSetup(robot, obstacle, path, obstacle_ids, scene_graph, visualizer)


@dataclass
class Scene:
    """The scene a factory registers: the ``SceneGraph``, the obstacles' geometry ids, and the
    robot's source, frame and (for a radius > 0) proximity geometry id."""

    scene_graph: SceneGraph
    obstacle_ids: list
    robot_source: object
    frame_id: object
    robot_geometry_id: object | None


def add_scene(builder: DiagramBuilder, scenario: Scenario) -> Scene:
    """Add the ``scene_graph`` with the scenario's obstacles and the robot's sphere.

    The sphere has the scenario's robot radius (proximity role, for the ground-truth
    clearance) or, for a point robot, 5 cm for illustration only.
    """
    scene_graph = builder.AddNamedSystem("scene_graph", SceneGraph())
    obstacle_ids = register_obstacles(scene_graph, scenario)
    robot_source = scene_graph.RegisterSource("robot")
    frame_id = scene_graph.RegisterFrame(robot_source, GeometryFrame("robot"))
    radius = scenario.robot_radius
    gid = scene_graph.RegisterGeometry(
        robot_source,
        frame_id,
        GeometryInstance(RigidTransform(), DrakeSphere(radius if radius > 0 else 0.05), "robot"),
    )
    scene_graph.AssignRole(robot_source, gid, MakePhongIllustrationProperties(ROBOT_COLOR))
    robot_geometry_id = None
    if radius > 0:
        scene_graph.AssignRole(robot_source, gid, ProximityProperties())
        robot_geometry_id = gid
    return Scene(scene_graph, obstacle_ids, robot_source, frame_id, robot_geometry_id)


def add_ground_truth(builder: DiagramBuilder, scene: Scene, C) -> ClearanceMonitor:
    """Add ``robot_pose`` (the robot's frame at its position) and ``clearance`` (Drake's signed
    distance to the obstacles), wired to the SceneGraph; their ``"state"`` inputs are wired
    to the plant by ``finish_diagram``. ``C`` (d, n) extracts the position."""
    pose = builder.AddNamedSystem("robot_pose", RobotPose(scene.frame_id, C))
    clearance = builder.AddNamedSystem(
        "clearance",
        ClearanceMonitor(scene.obstacle_ids, C, robot_geometry_id=scene.robot_geometry_id),
    )
    builder.Connect(
        pose.GetOutputPort("geometry_pose"),
        scene.scene_graph.get_source_pose_port(scene.robot_source),
    )
    builder.Connect(
        scene.scene_graph.get_query_output_port(), clearance.GetInputPort("geometry_query")
    )
    return clearance


def finish_diagram(
    builder,
    scenario,
    scene,
    *,
    plant,
    estimator,
    selector,
    clearance,
    meshcat,
    log_period,
    selector_period,
):
    """Wire the plant to the ground truth, add the loggers and exported outputs and, with a
    ``meshcat``, the visualizer; build and name the diagram. Returns (diagram, visualizer)."""
    pose = builder.GetSubsystemByName("robot_pose")
    builder.Connect(plant.GetOutputPort("state"), pose.GetInputPort("state"))
    builder.Connect(plant.GetOutputPort("state"), clearance.GetInputPort("state"))
    _add_loggers(builder, plant, estimator, selector, clearance, log_period, selector_period)
    visualizer = None
    if meshcat is not None:
        visualizer = MeshcatVisualizer.AddToBuilder(
            builder,
            scene.scene_graph,
            meshcat,
            MeshcatVisualizerParams(publish_period=1.0 / 30.0, role=Role.kIllustration),
        )
    diagram = builder.Build()
    diagram.set_name(f"lqgobs_{scenario.name}")
    return diagram, visualizer


def _add_loggers(builder, plant, estimator, selector, clearance, log_period, selector_period):
    for name, port, period in (
        ("state_log", plant.GetOutputPort("state"), log_period),
        ("x_hat_log", estimator.GetOutputPort("x_hat"), log_period),
        ("clearance_log", clearance.GetOutputPort("clearance"), log_period),
        ("target_log", selector.GetOutputPort("target"), selector_period),
        ("status_log", selector.GetOutputPort("status"), selector_period),
    ):
        logger = LogVectorOutput(port, builder, publish_period=period)
        logger.set_name(name)
    for name in ("state", "x_hat", "target", "status", "clearance"):
        src = {
            "state": plant,
            "x_hat": estimator,
            "target": selector,
            "status": selector,
            "clearance": clearance,
        }[name]
        builder.ExportOutput(src.GetOutputPort(name), name)
