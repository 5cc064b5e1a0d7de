"""The quadrotor scenario's Drake diagram (issue 3), called by ``diagram.build_diagram``.

Subsystems (by name): ``scene_graph``, ``motion_noise``, ``motion_noise_scaling``, ``plant``,
``measurement_noise``, ``measurement_noise_scaling``, ``sensors``, ``estimator``, ``selector``,
``controller``, ``robot_pose``, ``clearance`` and the loggers ``state_log``, ``x_hat_log``,
``target_log``, ``status_log``, ``clearance_log``. Exported outputs: ``state``, ``x_hat``,
``target``, ``status``, ``clearance`` (as the planar diagram, so ``simulate.run_scenario``
runs it unchanged). The estimator's ``covariance`` and ``degraded`` outputs feed the selector
(after a sensor fault it certifies targets for the estimate's actual covariance).

Faults (issue 6, ``faults.FaultPlan``): sensor faults (NaN, outliers, dropped frames) are
applied by a ``sensor_faults`` subsystem (``systems.QuadrotorSensorFaults``) between
``sensors`` and ``estimator``, which also tells the estimator which sensor groups delivered
no reading; selector overruns wrap the selector's policy (the late result and its cell key
are discarded, the held target and key kept).

Noise, only through ``RandomSource`` s: motion noise (7) sampled every
``NOISE_SAMPLE_PERIOD`` = 5 ms and scaled by sqrt(M / h) (white noise of spectral density M);
measurement noise (13) sampled at the camera's rate and scaled by the per-sample stds (every
sensor, IMU included, is read by the estimator at the camera's 30 Hz frames). Both are scaled
by ``scenario.noise_scale``.

Start: the robot hovers at rest at ``scenario.start`` and the estimate starts there too. The
selector's initial target, which it holds while no candidate has been free yet, is the guiding
path's second point (the take-off point of S-Maze), or the start for a one-point path.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from pydrake.geometry import (
    Meshcat,
    MeshcatVisualizer,
    SceneGraph,
)
from pydrake.systems.framework import Diagram, DiagramBuilder

from ..diagram import add_ground_truth, add_noise, add_scene, finish_diagram
from ..errors import ScenarioError
from ..faults import FaultPlan, held_selection
from ..scenario import Scenario, obstacles_from_scene_graph
from ..core.selection import GuidingPath
from .cache import LinearizationCache, shared_cache
from .linearization import C_POSITION
from .params import QuadrotorParams
from .plant import QuadrotorPlant, hover_state
from .sensors import QuadrotorSensors
from .systems import (
    QuadrotorController,
    QuadrotorKalmanFilter,
    QuadrotorPolicy,
    QuadrotorSelector,
    QuadrotorSensorFaults,
)

#: Sample period (s) of the held Gaussian samples that approximate the motion's white noise.
NOISE_SAMPLE_PERIOD = 0.005


@dataclass
class QuadrotorSetup:
    """What ``build_quadrotor_diagram`` made besides the diagram: the linearisation cache
    (with the selector's obstacles, read back from the SceneGraph), the guiding path, the
    obstacle geometry ids, the SceneGraph, the visualiser (or None) and the constants."""

    cache: LinearizationCache
    path: GuidingPath
    obstacle_ids: list
    scene_graph: SceneGraph
    params: QuadrotorParams
    initial_state: np.ndarray
    visualizer: MeshcatVisualizer | None = None

    @property
    def obstacle(self):
        """The LQG-Obstacle of the cell at the start (for plots and diagnostics)."""
        return self.cache.cell_at(self.initial_state[:3]).obstacle


def build_quadrotor_diagram(
    scenario: Scenario,
    *,
    meshcat: Meshcat | None = None,
    selector_period: float | None = None,
    log_period: float = 0.0,
    simulated_noise_scale: float | None = None,
    params: QuadrotorParams | None = None,
    cache: LinearizationCache | None = None,
    warm: bool = True,
    faults: FaultPlan | None = None,
) -> tuple[Diagram, QuadrotorSetup]:
    """Build the closed-loop diagram of a quadrotor ``scenario``; returns ``(diagram, setup)``.

    ``selector_period`` (s) must be a whole number of camera frames (default: one frame), so
    that the selector always reads an estimate just after an update. ``log_period`` 0 logs at
    every integrator step. ``simulated_noise_scale``: the filter, tables and LQG-Obstacle are
    designed for ``scenario.noise_scale``; the simulated noise uses this scale when given.
    ``cache``: a ``LinearizationCache`` for the same scenario settings (obstacles, p, bound,
    noise scale, params); by default the process-wide ``shared_cache`` of those settings, so
    that runs with different seeds share the cells. ``warm``: build the cells along the
    guiding path before the run (so that the control cycles rarely miss). ``faults``: an
    optional ``faults.FaultPlan`` (see the module doc).
    """
    if scenario.robot_type != "quadrotor":
        raise ScenarioError(
            f"{scenario.source}: robot type {scenario.robot_type!r} is not quadrotor"
        )
    P = QuadrotorParams() if params is None else params
    frame = 1.0 / P.sample_rate
    period = frame if selector_period is None else float(selector_period)
    frames = period / frame
    if not (period > 0 and abs(frames - round(frames)) < 1e-6 and round(frames) >= 1):
        raise ScenarioError(
            f"selector period {period!r} s must be a whole number of camera frames ({frame:.6g} s)"
        )
    x0 = hover_state(scenario.start, P)
    x0[3:6] = scenario.start_velocity if scenario.start_velocity is not None else 0.0

    builder = DiagramBuilder()
    scene = add_scene(builder, scenario)
    scene_graph, obstacle_ids = scene.scene_graph, scene.obstacle_ids
    radius = scenario.robot_radius

    path = GuidingPath(scenario.path, scenario.candidate_spacing)
    if cache is None:
        # The selector's obstacles are read back from the SceneGraph: one source of truth.
        cache = shared_cache(
            obstacles_from_scene_graph(scene_graph, 3),
            radius=radius,
            p=scenario.p,
            bound=scenario.bound,
            noise_scale=scenario.noise_scale,
            params=P,
        )
    if warm:
        cache.warm_along(path.points)
    scale = scenario.noise_scale if simulated_noise_scale is None else float(simulated_noise_scale)
    if not (np.isfinite(scale) and scale >= 0):
        raise ScenarioError(f"simulated_noise_scale must be >= 0, got {simulated_noise_scale!r}")

    plant = builder.AddNamedSystem("plant", QuadrotorPlant(P, initial_state=x0))
    motion_scaling = add_noise(
        builder,
        "motion_noise",
        np.diag(P.motion_noise_std(scale) / np.sqrt(NOISE_SAMPLE_PERIOD)),
        NOISE_SAMPLE_PERIOD,
    )
    # Measurement noise is a per-frame sample: one held sample per camera frame.
    measurement_scaling = add_noise(
        builder, "measurement_noise", np.diag(P.measurement_noise_std(scale)), frame
    )
    sensors = builder.AddNamedSystem("sensors", QuadrotorSensors(P))
    estimator = builder.AddNamedSystem("estimator", QuadrotorKalmanFilter(cache, x0, period=frame))
    initial_target = path.points[1] if path.points.shape[0] > 1 else scenario.start
    policy = QuadrotorPolicy(cache, path)
    injector = None
    if faults is not None:
        # An overrunning cycle's result is discarded whole: target and cell key (None).
        policy = faults.wrap_policy(policy, discarded=lambda last: (held_selection(last), None))
        if faults.sensor_faults:
            injector = builder.AddNamedSystem(
                "sensor_faults", QuadrotorSensorFaults(faults.sensor_faults, period=frame)
            )
    selector = builder.AddNamedSystem(
        "selector",
        QuadrotorSelector(
            policy,
            initial_target=initial_target,
            initial_key=cache.key(scenario.start),
            period=period,
        ),
    )
    controller = builder.AddNamedSystem("controller", QuadrotorController(cache))
    clearance = add_ground_truth(builder, scene, C_POSITION)

    def connect(src, out_name, dst, in_name):
        builder.Connect(src.GetOutputPort(out_name), dst.GetInputPort(in_name))

    connect(motion_scaling, "y0", plant, "motion_noise")
    connect(measurement_scaling, "y0", sensors, "measurement_noise")
    connect(plant, "state", sensors, "state")
    if injector is None:
        connect(sensors, "z", estimator, "z")
    else:
        connect(sensors, "z", injector, "z")
        connect(injector, "z", estimator, "z")
        connect(injector, "available", estimator, "available")
    connect(controller, "u", estimator, "u")
    connect(controller, "u", plant, "u")
    connect(estimator, "x_hat", selector, "x_hat")
    connect(estimator, "covariance", selector, "covariance")
    connect(estimator, "degraded", selector, "degraded")
    connect(estimator, "x_hat", controller, "x_hat")
    connect(selector, "target", controller, "target")
    connect(selector, "linearization", estimator, "linearization")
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
        selector_period=period,
    )
    setup = QuadrotorSetup(cache, path, obstacle_ids, scene_graph, P, x0, visualizer)
    return diagram, setup
