"""The one factory that wires a scenario's Drake diagram, for every robot.

``build_diagram(scenario)`` returns ``(diagram, setup)``. Every subsystem is added with
``AddNamedSystem`` and every connection is made between named ports. Per robot (names
prefixed by ``prefix``, empty for a one-robot scenario): the robot model's own systems
(``plant``, ``motion_noise``, ``measurement_noise`` and their ``_scaling`` gains, ``sensor`` or
``sensors``, optional ``sensor_faults``, ``estimator``; see ``robots``), then ``selector``
(``systems.selector``: reads the estimate and the SceneGraph's query port; for a robot of a
team, its member of the team's one selector, ``systems.team_selector``, supplied by
``team.build_team_diagram``), ``controller``
(``systems.controller``), ``robot_pose`` and ``clearance`` (``systems.ground_truth``), and the
loggers ``state_log``, ``x_hat_log``, ``target_log``, ``status_log``, ``clearance_log`` and
``u_command_log`` (the commanded input, before saturation, at the state's instants).
Shared: ``scene_graph`` (the obstacles and every robot's sphere) and, in a moving world,
``moving_obstacle_poses`` (every moving obstacle's frame along its true motion). Exported
outputs (prefixed likewise): ``state``, ``x_hat``, ``target``, ``status``, ``clearance``,
``u_command``.

Limits (docs/method.md, "Limits and the trusted region"): the robot model's ``limits``
(``robots.RobotModel.limits``) go to the selection policy (``SelectionPolicy(limits=)``), and,
when they bound some input, an ``input_saturation`` (``systems.saturation``: Drake's
``Saturation`` at their per-component lower and upper bounds) sits between the controller and
the plant, whose applied input the estimator reads too, and an ``input_limit_monitor``
counts the control cycles whose commanded input is beyond them (exported ``input_limit``).
The MPC peers get the same input bounds (``peers.factory.mpc_settings``).

Tracked obstacles (a ``tracked:`` block; docs/method.md §9): per robot and tracked obstacle
``obstacles[i]``, an ``ObstacleTracker`` ``tracker_obstacle_<i>`` (``systems.tracker``: the
obstacle's true position from the query port plus the seeded noise of its own
``tracker_obstacle_<i>_noise`` ``RandomSource``) and its logger ``tracker_obstacle_<i>_log``
(the track at every multiple of the tracking period, just before that instant's measurement:
rows 0 and 1 both hold the first measurement's track, of time 0; each row carries its track's
time, so ``np.unique`` on column 0 gives one row per measurement); a
``Multiplexer`` ``tracks`` concatenates the robot's tracks into the selector's (or the MPC
peer's) ``"tracks"`` input. Exported: ``track_obstacle_<i>``. The selector's reader leaves
the tracked geometry out; the ground truth measures it.

One controller slot: ``method="cc-mpc"`` or ``"mpc"`` (``peers.factory.METHODS``) replaces the
selector and the LQG law by one ``controller``, a ``systems.mpc_controller.MpcControllerSystem``
(inputs ``x_hat``, ``geometry_query``; outputs ``u``, ``target``, ``status``, ``plan`` and, for a
relinearised robot, ``linearization``), and leaves every other subsystem, port, seed and logger
as it is, so that two methods' runs of one seed differ by the method only.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from pydrake.geometry import Meshcat, MeshcatVisualizer, MeshcatVisualizerParams, Role, SceneGraph
from pydrake.systems.framework import Diagram, DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource, LogVectorOutput, Multiplexer

from .core.obstacle.obstacle import LQGObstacle
from .core.selection.policy import PolicyMemo, SelectionPolicy, World, rest_limits_problem
from .core.selection.selection import GuidingPath
from .errors import LimitsUnmetError, ScenarioError
from .peers.factory import MPC_METHODS, MpcOptions, check_method, mpc_settings
from .peers.mpc import ModelPredictiveController, MpcSettings
from .robots.base import RobotModel
from .scenario import Scenario
from .scene import (
    ObstacleReader,
    RobotGeometry,
    register_moving_obstacles,
    register_obstacles,
    register_robot,
)
from .systems.ground_truth import ClearanceMonitor, RobotPose
from .systems.linear import linear_controller
from .systems.mpc_controller import MpcControllerSystem
from .systems.noise import NOISE_SAMPLE_PERIOD
from .systems.obstacle_poses import ObstaclePoseSource
from .systems.saturation import InputLimitMonitor, add_input_saturation
from .systems.selector import LQGObstacleSelector
from .systems.tracker import Track, add_obstacle_tracker

#: Names of the exported outputs (each prefixed by the robot's prefix).
EXPORTED_OUTPUTS = ("state", "x_hat", "target", "status", "clearance", "u_command")
#: Most obstacles given Drake proximity roles. Drake's collision filter keeps a record per pair
#: of geometries, so registering n proximity geometries costs time and memory ~ n² (measured:
#: 2,000 boxes 2.4 s, 4,000 boxes 15 s); a larger world is registered for illustration only
#: and its ground-truth clearance comes from the primitives' exact signed distances.
PROXIMITY_LIMIT = 1500


@dataclass
class DiagramSetup:
    """What ``build_diagram`` made besides the diagram.

    ``robot``: the robot model (``robots.RobotModel``); ``policy``: the selector's
    ``core.selection.policy.SelectionPolicy``; ``path``: the guiding path; ``world``: the obstacles
    as the selector sees them at t = 0; ``scene_graph``, ``obstacle_ids`` (geometry ids, in the
    scenario's order), ``robot_geometry``; ``initial_state`` (n,); ``prefix``; ``visualizer``
    (a ``MeshcatVisualizer`` or None); ``method`` (``peers.factory.METHODS``);
    ``cycle_system``: the name (without prefix) of the periodic system whose ``"status"`` is
    exported (``"selector"``, or the MPC's ``"controller"``); ``mpc_settings``: the peer's
    ``MpcSettings`` (None for LQG-Obstacles); ``shared_cycle``: the name of the system that
    runs this robot's control cycle together with other robots' (a team's ``team_selector``,
    ``systems.team_selector``; None: the robot's own ``cycle_system``).
    """

    scenario: Scenario
    robot: RobotModel
    policy: SelectionPolicy
    path: GuidingPath
    world: World
    scene_graph: SceneGraph
    obstacle_ids: list
    robot_geometry: RobotGeometry
    initial_state: np.ndarray
    prefix: str = ""
    visualizer: MeshcatVisualizer | None = None
    method: str = "lqg-obstacles"
    cycle_system: str = "selector"
    mpc_settings: MpcSettings | None = None
    shared_cycle: str | None = None

    @property
    def obstacle(self) -> LQGObstacle:
        """The LQG-Obstacle at the initial state (for plots and diagnostics)."""
        return self.policy.obstacle(self.robot.cell_at(self.initial_state), self.world)

    def subsystem(self, diagram: Diagram, name: str):
        """This robot's subsystem ``name`` of ``diagram`` (the prefix added)."""
        return diagram.GetSubsystemByName(self.prefix + name)

    def cycle(self, diagram: Diagram):
        """This robot's control cycle in ``diagram``: its own periodic system
        (``cycle_system``: its selector or MPC controller), or its member of the shared one
        (``systems.team_selector.TeamSelector.member``). Either has ``period``, ``world`` (or
        ``reader``), ``GetMyContextFromRoot`` and the ports of a selector."""
        if self.shared_cycle is None:
            return self.subsystem(diagram, self.cycle_system)
        shared = diagram.GetSubsystemByName(self.shared_cycle)
        return shared.member(self.scenario.robot_names[0])


def _simulated_scale(scenario: Scenario, value) -> float:
    scale = scenario.noise_scale if value is None else float(value)
    if not (np.isfinite(scale) and scale >= 0):
        raise ScenarioError(f"simulated_noise_scale must be finite and >= 0, got {value!r}")
    return scale


def check_rest_within_limits(policy: SelectionPolicy, model, scenario: Scenario) -> None:
    """Refuse a robot that cannot even rest within its limits: ``LimitsUnmetError`` (a
    ``ScenarioError``) naming the scenario, when at rest at its start the robot's own noise
    leaves its limits with a probability above the share of p they are given
    (``core.selection.policy.rest_limits_problem``). Every target would then be inside the
    region obstacle at every cycle, and the fallbacks alone would drive the robot."""
    problem = rest_limits_problem(policy, model.initial_state(scenario.start))
    if problem is not None:
        raise LimitsUnmetError(
            f"{scenario.name}: at noise_scale {scenario.noise_scale:g} {problem}; lower "
            "noise_scale, widen the robot's limits or turn them off (limits: off)"
        )


def selector_period_of(robot, value) -> float:
    """The selector's period (s) for ``robot`` from the scenario's ``value`` (None: the
    estimator's frame period, or 1/30 s for a continuous estimator); a whole number of frames,
    else ``ScenarioError`` naming the period."""
    frame = robot.frame_period
    period = (frame or 1.0 / 30.0) if value is None else float(value)
    if not (np.isfinite(period) and period > 0):
        raise ScenarioError(f"selector period must be > 0 s, got {value!r}")
    if frame is not None:
        frames = period / frame
        if abs(frames - round(frames)) > 1e-6 or round(frames) < 1:
            raise ScenarioError(
                f"selector period {period!r} s must be a whole number of the estimator's "
                f"frames ({frame:.6g} s)"
            )
    return period


def build_diagram(
    scenario: Scenario,
    *,
    meshcat: Meshcat | None = None,
    faults=None,
    robot: RobotModel | None = None,
    simulated_noise_scale: float | None = None,
    log_period: float = 0.0,
    selector_period: float | None = None,
    noise_sample_period: float = NOISE_SAMPLE_PERIOD,
    prefix: str = "",
    wrap_policy: Callable | None = None,
    discard_late: bool = False,
    fixed_target=None,
    warm: bool = True,
    method: str = "lqg-obstacles",
    mpc: MpcOptions | None = None,
    memo: PolicyMemo | None = None,
) -> tuple[Diagram, DiagramSetup]:
    """Build the closed-loop diagram of ``scenario``; returns ``(diagram, setup)``.

    ``meshcat``: add a ``MeshcatVisualizer`` (illustration role, 30 Hz). ``faults``: a
    ``faults.FaultPlan`` (sensor faults between the sensors and the estimator; injected
    selector overruns). ``robot``: a prebuilt model of the scenario's robot (share one between
    runs to share its caches; default ``scenario.robot_model()``). ``simulated_noise_scale``:
    the loop is designed for ``scenario.noise_scale``; the simulated noise uses this scale
    when given (0: the maximum-likelihood execution). ``log_period`` 0 logs the state and the
    clearance at every integrator step. ``selector_period`` (s; default 1/30 s, or the
    estimator's frame). ``prefix``: prepended to every robot subsystem and exported port.
    ``wrap_policy(policy) -> policy``: wraps the selector's policy (e.g. to record its inputs).
    ``discard_late``: discard a cycle's result when its computation overran its period (see
    ``systems.selector``). ``fixed_target`` (d,): replace the selector by a constant target
    (a system named ``selector`` too, without status). ``warm``: build the robot's loop
    cells along the path and the selector's first LQG-Obstacle (or the MPC's first QP model)
    before the run. ``method``: ``"lqg-obstacles"`` (default), ``"cc-mpc"`` or ``"mpc"`` (module
    doc); ``mpc``: the peers' ``peers.factory.MpcOptions`` (horizon, solver, reference speed;
    the MPC's rate is ``selector_period``, 30 Hz by default). ``wrap_policy``, ``fixed_target``,
    ``discard_late`` and injected overruns concern the selector and are refused with a peer.
    ``memo``: the selection policy's ``core.selection.policy.PolicyMemo``, to share between the runs
    of one scenario with one ``robot`` (a sweep does), so that a run finds the LQG-Obstacles the
    earlier ones built (default: a new one).
    """
    names = scenario.robot_names
    if len(names) > 1:
        raise ScenarioError(
            f"{scenario.source}: a scenario of {len(names)} robots ({', '.join(names)}): "
            "build its diagram with team.build_team_diagram (run_scenario does)"
        )
    _check_method_options(
        check_method(method), mpc, wrap_policy=wrap_policy, fixed_target=fixed_target,
        discard_late=discard_late, faults=faults,
    )  # fmt: skip
    builder = DiagramBuilder()
    scene = add_scene(builder, scenario)
    setup = add_robot_loop(
        builder, scene, scenario, robot,
        faults=faults, simulated_noise_scale=simulated_noise_scale, log_period=log_period,
        selector_period=selector_period, noise_sample_period=noise_sample_period,
        prefix=prefix, wrap_policy=wrap_policy, discard_late=discard_late,
        fixed_target=fixed_target, warm=warm, method=method, mpc=mpc, memo=memo,
    )  # fmt: skip
    setup.visualizer = add_visualizer(builder, scene.scene_graph, meshcat)
    diagram = builder.Build()
    diagram.set_name(f"lqgobs_{scenario.name}")
    return diagram, setup


@dataclass
class Scene:
    """The shared part of a diagram: ``scene_graph``, the obstacles' geometry ``obstacle_ids``
    (static in the scenario's order, then the moving ones), ``motions`` (geometry id → the
    ``core.moving.moving.MovingObstacle`` the selectors predict, for the known motions),
    ``proximity`` (whether the static obstacles have Drake proximity roles,
    ``PROXIMITY_LIMIT``) and ``tracked``: ``(geometry id, scenario.MovingObstacleSpec)`` of
    each obstacle the robots track (each robot's loop adds its own trackers)."""

    scene_graph: SceneGraph
    obstacle_ids: list
    motions: dict
    proximity: bool
    tracked: tuple = ()


def add_scene(builder: DiagramBuilder, scenario: Scenario) -> Scene:
    """Add ``scene_graph`` with the scenario's static and moving obstacles to ``builder``."""
    scene_graph = builder.AddNamedSystem("scene_graph", SceneGraph())
    proximity = len(scenario.obstacles) <= PROXIMITY_LIMIT
    obstacle_ids = register_obstacles(
        scene_graph, scenario.obstacles, scenario.dim, proximity=proximity
    )
    moving_ids, motions = _add_moving_obstacles(builder, scene_graph, scenario)
    tracked = tuple(
        (gid, spec) for gid, spec in zip(moving_ids, scenario.moving, strict=True) if not spec.known
    )
    return Scene(scene_graph, list(obstacle_ids) + moving_ids, motions, proximity, tracked)


def add_visualizer(builder, scene_graph, meshcat: Meshcat | None) -> MeshcatVisualizer | None:
    """A ``MeshcatVisualizer`` of the illustration role at 30 Hz (None without ``meshcat``)."""
    if meshcat is None:
        return None
    return MeshcatVisualizer.AddToBuilder(
        builder,
        scene_graph,
        meshcat,
        MeshcatVisualizerParams(publish_period=1.0 / 30.0, role=Role.kIllustration),
    )


def add_robot_loop(
    builder: DiagramBuilder,
    scene: Scene,
    scenario: Scenario,
    robot: RobotModel | None = None,
    *,
    faults=None,
    simulated_noise_scale: float | None = None,
    log_period: float = 0.0,
    selector_period: float | None = None,
    noise_sample_period: float = NOISE_SAMPLE_PERIOD,
    prefix: str = "",
    wrap_policy: Callable | None = None,
    discard_late: bool = False,
    fixed_target=None,
    warm: bool = True,
    method: str = "lqg-obstacles",
    mpc: MpcOptions | None = None,
    peers=(),
    offset: float = 0.0,
    lookahead: float | None = None,
    memo: PolicyMemo | None = None,
    policy: SelectionPolicy | None = None,
    selector=None,
) -> DiagramSetup:
    """Add one robot's closed loop (module doc) to ``builder``, in ``scene``; returns its
    setup (``visualizer`` None). ``scenario`` is the robot's one-robot view
    (``Scenario.robot_scenario``); the options are ``build_diagram``'s. ``peers``: the other
    robots' ``systems.selector.Peer`` (the selector gets a ``"peers"`` input, wired by the
    caller); ``offset`` (s): the phase of the selector's periodic update; ``lookahead`` (m):
    the selection policy's, instead of the robot's (``team``); ``memo``: ``build_diagram``'s.
    ``policy``: the robot's ``robot_policy``, made by the caller (default: made here).
    ``selector``: the robot's member of a shared selector
    (``systems.team_selector.TeamMember``, its query input wired by the caller), wired as the
    robot's selector instead of adding one (``peers``, ``wrap_policy``, ``discard_late``,
    ``fixed_target`` and ``faults`` then do not apply: its cycle has them; ``offset`` is the
    member's)."""
    model = _robot_of(scenario, robot)
    sim_scale = _simulated_scale(scenario, simulated_noise_scale)
    period = selector_period_of(model, selector_period)
    if selector is not None:
        _check_shared_selector(
            selector, period, peers=peers, offset=offset, wrap_policy=wrap_policy,
            discard_late=discard_late, fixed_target=fixed_target, faults=faults, method=method,
        )  # fmt: skip
        offset = selector.offset
    if policy is None:
        policy = robot_policy(scenario, model, lookahead=lookahead, memo=memo)
    path = policy.path
    scene_graph, obstacle_ids = scene.scene_graph, scene.obstacle_ids
    geometry = register_robot(scene_graph, f"{prefix}robot", scenario.robot_radius)
    x0 = model.initial_state(scenario.start, scenario.start_velocity)
    if warm:
        model.warm_along(path.points)
    systems = model.add_systems(
        builder, prefix=prefix, initial_state=x0, simulated_noise_scale=sim_scale,
        faults=faults, noise_sample_period=noise_sample_period,
    )  # fmt: skip
    reader, world = read_world(scene, scenario)
    tracks, tracks_port = _add_trackers(builder, scene, prefix)
    world = _with_first_beliefs(world, scene.tracked)
    connect = _connector(builder)
    settings = None
    if method in MPC_METHODS:
        settings, ports = _add_mpc_slot(
            builder, scene, model, path, reader, x0, systems, (tracks, tracks_port),
            method=method, p=scenario.p, period=period, mpc=mpc, prefix=prefix, warm=warm,
        )  # fmt: skip
    else:
        ports = _add_lqg_slot(
            builder, scene, model, policy, reader, scenario, x0, systems, world,
            (tracks, tracks_port), prefix=prefix, period=period, warm=warm, faults=faults,
            wrap_policy=wrap_policy, discard_late=discard_late, fixed_target=fixed_target,
            peers=peers, offset=offset, selector=selector,
        )  # fmt: skip
    _wire_plant(
        builder, connect, systems, model, ports, scene=scene,
        geometry=geometry, world=world, prefix=prefix, period=period, offset=offset,
        log_period=log_period,
    )  # fmt: skip
    _log_tracks(builder, scene, tracks, prefix)
    shared = None if selector is None else selector.system.get_name()
    return DiagramSetup(
        scenario, model, policy, path, world, scene_graph, obstacle_ids, geometry, x0, prefix,
        None, method, "controller" if settings is not None else "selector", settings, shared,
    )  # fmt: skip


def robot_policy(
    scenario: Scenario, model: RobotModel, *, lookahead=None, memo: PolicyMemo | None = None
) -> SelectionPolicy:
    """The selection policy of the robot of ``scenario`` (a one-robot view) with ``model``: its
    guiding path, p, bound and limits; ``lookahead`` (m; None: the robot's) and ``memo`` as
    ``add_robot_loop``'s. With limits, refused when the robot cannot rest within them
    (``check_rest_within_limits``)."""
    path = GuidingPath(scenario.path, scenario.candidate_spacing)
    policy = SelectionPolicy(
        model, path, p=scenario.p, bound=scenario.bound, lookahead=lookahead,
        memo=memo, memo_scope=scenario, limits=model.limits,
    )  # fmt: skip
    if policy.limits is not None:
        check_rest_within_limits(policy, model, scenario)
    return policy


def initial_target(scenario: Scenario, model: RobotModel) -> np.ndarray:
    """The target a selector holds before its first free candidate (d,): the path's second
    point (a take-off point) for a robot that relinearises, else the start."""
    pts = scenario.path
    if model.linearization_size and pts.shape[0] > 1:
        return np.asarray(pts[1], dtype=float)
    return np.asarray(scenario.start, dtype=float)


def _check_shared_selector(selector, period: float, *, peers, offset, wrap_policy,
                           discard_late, fixed_target, faults, method) -> None:  # fmt: skip
    """Refuse ``add_robot_loop`` options that a shared ``selector`` holds itself, another
    method, or a period other than its own."""
    if selector.period != period:
        raise ScenarioError(
            f"robot {selector.name!r}: selector period {period!r} s, the shared selector's "
            f"{selector.period!r} s"
        )
    if method != "lqg-obstacles":
        raise ScenarioError(
            f"robot {selector.name!r}: a shared selector runs lqg-obstacles, not {method!r}"
        )
    given = {
        "peers": len(peers) > 0, "offset": offset not in (0.0, selector.offset),
        "wrap_policy": wrap_policy is not None,
        "discard_late": bool(discard_late), "fixed_target": fixed_target is not None,
        "faults": faults is not None,
    }  # fmt: skip
    used = [name for name, value in given.items() if value]
    if used:
        raise ScenarioError(
            f"robot {selector.name!r}: {', '.join(used)} concern the selector; a shared "
            "selector's cycle holds them"
        )


def _robot_of(scenario: Scenario, robot: RobotModel | None) -> RobotModel:
    """The robot model of ``add_robot_loop``: ``robot``, or the scenario's own when None;
    raises ``ScenarioError`` if ``robot`` is not the scenario's type and dimension."""
    model = scenario.robot_model() if robot is None else robot
    # A robot given must be the scenario's type (the scenario's own model is, by construction,
    # also when its type is a user's factory whose model names itself otherwise).
    if robot is not None and (model.type_name != scenario.robot_type or model.dim != scenario.dim):
        raise ScenarioError(
            f"{scenario.source}: the robot model given is {model.type_name!r}, the scenario's "
            f"robot is {scenario.robot_type!r}"
        )
    return model


def read_world(scene: Scene, scenario: Scenario) -> tuple[ObstacleReader, World]:
    """The ``ObstacleReader`` of ``scene``'s obstacles (its tracked ones hidden) and the world
    it reads from the scene graph's default context (t = 0)."""
    scene_graph = scene.scene_graph
    reader = ObstacleReader(
        scene.obstacle_ids, scenario.dim, motions=scene.motions,
        hidden=[g for g, _ in scene.tracked],
    )  # fmt: skip
    world = reader.read(
        scene_graph.get_query_output_port().Eval(scene_graph.CreateDefaultContext())
    )
    return reader, world


def _add_mpc_slot(builder, scene: Scene, model, path, reader, x0, systems, trackers, *,
                  method: str, p: float, period: float, mpc, prefix: str, warm: bool):  # fmt: skip
    """The controller slot of an MPC peer ``method`` (``_add_mpc``), wired to the estimator and
    to ``trackers`` = ``(tracks, tracks_port)`` of ``_add_trackers``; returns its
    ``MpcSettings`` and its ports ``(u, target, status)``."""
    tracks, tracks_port = trackers
    settings = mpc_settings(
        method, robot_type=model.type_name, p=p, period=period, options=mpc,
        limits=model.limits, u_bar=model.controller_gains()[3],
    )  # fmt: skip
    slot = _add_mpc(
        builder, scene.scene_graph, model, path, reader, settings, x0, prefix, warm, tracks
    )
    return settings, _wire_mpc(_connector(builder), slot, systems, model, tracks_port)


def _add_lqg_slot(
    builder, scene: Scene, model, policy, reader, scenario, x0, systems, world, trackers, *,
    prefix, period, warm, faults, wrap_policy, discard_late, fixed_target, peers, offset,
    selector=None,
):  # fmt: skip
    """The controller slot of LQG-Obstacles: the selector (or the shared ``selector``'s
    member) and the LQG law (``_add_lqg``), the ``policy`` first warmed on ``world`` if
    ``warm``, the selector's ``"tracks"`` input wired to ``trackers`` = ``(tracks,
    tracks_port)`` of ``_add_trackers``; returns the ports ``(u, target, status)``."""
    tracks, tracks_port = trackers
    if warm:
        policy.obstacle(model.cell_at(x0), world)
        policy.warm(world)
    selector, ports = _add_lqg(
        builder, scene.scene_graph, model, policy, reader, scenario, x0, systems,
        prefix=prefix, period=period, faults=faults, wrap_policy=wrap_policy,
        discard_late=discard_late, fixed_target=fixed_target, peers=peers, offset=offset,
        tracks=tracks, selector=selector,
    )  # fmt: skip
    if tracks_port is not None and selector.HasInputPort("tracks"):
        _connector(builder)(tracks_port, selector, "tracks")
    return ports


def _wire_plant(builder, connect, systems, model, ports, *, scene: Scene, geometry, world,
                prefix: str, period: float, offset: float, log_period: float) -> None:  # fmt: skip
    """Close the robot's loop around its selector or controller, whose ``ports`` are
    ``(u, target, status)``: the measurement to the estimator, the command (saturated and
    monitored at the model's input limits, if any) to the estimator and the plant, the ground
    truth's clearance, and the loggers of the loop's outputs."""
    u_port, target_port, status_port = ports
    plant, estimator = systems.plant, systems.estimator
    connect(systems.measurement, estimator, "z")
    command_port, monitor = u_port, None
    if _bounds_inputs(model.limits):
        u_port, monitor = _add_input_limit(
            builder, u_port, model.limits, prefix, period, offset + 0.5 * period
        )
    connect(u_port, estimator, "u")
    connect(u_port, plant, "u")
    clearance = _add_ground_truth(
        builder, scene.scene_graph, geometry, scene.obstacle_ids, model, prefix,
        primitives=None if scene.proximity else world.primitives,
    )  # fmt: skip
    connect(
        plant.GetOutputPort("state"), builder.GetSubsystemByName(f"{prefix}robot_pose"), "state"
    )
    connect(plant.GetOutputPort("state"), clearance, "state")
    outputs = {
        "state": plant.GetOutputPort("state"),
        "x_hat": estimator.GetOutputPort("x_hat"),
        "target": target_port,
        "clearance": clearance.GetOutputPort("clearance"),
        "u_command": command_port,
    }
    if status_port is not None:
        outputs["status"] = status_port
    if monitor is not None:
        outputs["input_limit"] = monitor.GetOutputPort("input_limit")
    _add_loggers(builder, outputs, prefix, log_period, period)


def _wire_mpc(connect, slot, systems, model, tracks_port):
    """Connect an MPC peer's ``slot`` to the robot's estimator (and the trackers' ``tracks``
    port, if any); returns its ``(u, target, status)`` output ports."""
    connect(systems.estimator.GetOutputPort("x_hat"), slot, "x_hat")
    if tracks_port is not None:
        connect(tracks_port, slot, "tracks")
    if model.linearization_size:
        connect(slot.GetOutputPort("linearization"), systems.estimator, "linearization")
    return tuple(slot.GetOutputPort(n) for n in ("u", "target", "status"))


def _log_tracks(builder, scene: Scene, tracks, prefix: str) -> None:
    """Log and export each tracker's ``track`` output (``PREFIXNAME_log``, ``PREFIXTRACK``)."""
    for (_, spec), track in zip(scene.tracked, tracks, strict=True):
        name = _tracker_name(spec)
        port = builder.GetSubsystemByName(f"{prefix}{name}").GetOutputPort("track")
        logger = LogVectorOutput(port, builder, publish_period=spec.tracked.period)
        logger.set_name(f"{prefix}{name}_log")
        builder.ExportOutput(port, f"{prefix}{track.name}")


def _bounds_inputs(limits) -> bool:
    """Whether ``limits`` (a ``core.model.limits.Limits`` or None) bound some input component."""
    if limits is None:
        return False
    return bool(np.any(np.isfinite(limits.input_lower)) or np.any(np.isfinite(limits.input_upper)))


def _add_input_limit(builder, u_port, limits, prefix: str, period: float, offset: float):
    """``input_saturation`` (``systems.saturation``) at the input bounds of ``limits`` after
    the commanded ``u_port`` and an ``input_limit_monitor`` of the commanded input, sampled
    once per control cycle at ``offset`` + k ``period`` s (mid-cycle); returns the applied
    input's port and the monitor."""
    lo, hi = limits.input_lower, limits.input_upper
    size = limits.num_inputs
    saturation = add_input_saturation(
        builder, size=size, lower=lo, upper=hi, name=f"{prefix}input_saturation"
    )
    monitor = builder.AddNamedSystem(
        f"{prefix}input_limit_monitor",
        InputLimitMonitor(size=size, period=period, lower=lo, upper=hi, offset=offset),
    )
    builder.Connect(u_port, saturation.GetInputPort("u"))
    builder.Connect(u_port, monitor.GetInputPort("u"))
    return saturation.GetOutputPort("u"), monitor


def _add_moving_obstacles(builder, scene_graph, scenario) -> tuple[list, dict]:
    """Register the scenario's moving obstacles on frames posed by an ``ObstaclePoseSource``
    named ``moving_obstacle_poses`` (their true motion, tracked ones too); returns their
    proximity geometry ids (in ``scenario.moving``'s order) and, for the reader, each known
    one's motion as the selector predicts it (a known velocity or timed waypoints). The
    tracked ones have no entry: the robots see them through their trackers
    (``_add_trackers``)."""
    moving = scenario.moving
    if not moving:
        return [], {}
    source, frames, ids = register_moving_obstacles(
        scene_graph, [m.shape for m in moving], scenario.dim
    )
    poses = builder.AddNamedSystem(
        "moving_obstacle_poses", ObstaclePoseSource(frames, [m.position for m in moving])
    )
    builder.Connect(poses.GetOutputPort("geometry_pose"), scene_graph.get_source_pose_port(source))
    motions = {gid: m.to_moving_obstacle() for gid, m in zip(ids, moving, strict=True) if m.known}
    return list(ids), motions


def _tracker_name(spec) -> str:
    """``tracker_obstacle_<i>``: the tracker of ``obstacles[i]`` (without the robot prefix)."""
    return f"tracker_obstacle_{spec.index}"


def _add_trackers(builder, scene: Scene, prefix: str):
    """One ``ObstacleTracker`` per tracked obstacle of ``scene`` (``<prefix>tracker_obstacle_<i>``,
    its first belief a measurement at t = 0, its noise seeded with the diagram's) and the
    ``Multiplexer`` ``<prefix>tracks`` of their tracks; returns the ``systems.tracker.Track`` s
    (named ``track_obstacle_<i>``) and the multiplexer's output port (None without any)."""
    if not scene.tracked:
        return (), None
    ports = []
    for gid, spec in scene.tracked:
        options = spec.tracked
        first = options.first_belief(spec.position(0.0))
        tracker = add_obstacle_tracker(
            builder, scene.scene_graph, gid, spec.dim, first=first, period=options.period,
            name=f"{prefix}{_tracker_name(spec)}", measure_first=True,
        )  # fmt: skip
        ports.append(tracker.GetOutputPort("track"))
    mux = builder.AddNamedSystem(f"{prefix}tracks", Multiplexer([p.size() for p in ports]))
    for k, port in enumerate(ports):
        builder.Connect(port, mux.GetInputPort(f"u{k}"))
    return scene_tracks(scene), mux.GetOutputPort("y0")


def scene_tracks(scene: Scene) -> tuple[Track, ...]:
    """The ``systems.tracker.Track`` of each obstacle ``scene`` has robots track, in order
    (named ``track_obstacle_<i>``): what a selector reads from its ``"tracks"`` input."""
    return tuple(
        Track(
            f"track_obstacle_{spec.index}",
            spec.shape,
            q=spec.tracked.acceleration_noise,
            sigma=spec.tracked.position_std,
        )
        for _, spec in scene.tracked
    )


def _with_first_beliefs(world: World, tracked) -> World:
    """``world`` (read at t = 0) with each tracked obstacle at its first belief about its true
    position (the selector's first cycle sees a measured one): for the setup's diagnostics."""
    if not tracked:
        return world
    firsts = tuple(
        spec.tracked.first_belief(spec.position(0.0)).as_obstacle(spec.shape, name=spec.name)
        for _, spec in tracked
    )
    return dataclasses.replace(world, moving=tuple(world.moving) + firsts, time=0.0)


def _check_method_options(method, mpc, *, wrap_policy, fixed_target, discard_late, faults):
    """Refuse options that do not apply to ``method``."""
    if method not in MPC_METHODS:
        if mpc is not None:
            raise ScenarioError(f"MPC options apply to {', '.join(MPC_METHODS)}, not {method!r}")
        return
    if mpc is not None and not isinstance(mpc, MpcOptions):
        raise ScenarioError(f"mpc must be MpcOptions, got {type(mpc).__name__}")
    selector_only = {
        "wrap_policy": wrap_policy is not None,
        "fixed_target": fixed_target is not None,
        "discard_late": bool(discard_late),
        "injected overruns": faults is not None and bool(faults.overrun_cycles),
    }
    used = [name for name, given in selector_only.items() if given]
    if used:
        raise ScenarioError(f"{', '.join(used)} concern the selector, not method {method!r}")


def _add_mpc(builder, scene_graph, model, path, reader, settings, x0, prefix, warm, tracks=()):
    """The MPC peer ``controller`` (``MpcControllerSystem``), its query input wired (its
    ``"tracks"`` input, given ``tracks``, is wired by the caller)."""
    controller = ModelPredictiveController(model, path, settings)
    if warm:
        controller.model_at(x0)
    system = builder.AddNamedSystem(
        f"{prefix}controller",
        MpcControllerSystem(
            controller,
            reader,
            num_states=model.num_states,
            num_inputs=model.num_inputs,
            period=settings.dt,
            candidate_arc_lengths=path.arc_length,
            initial_key=model.cell_key(x0) if model.linearization_size else (),
            tracks=tracks,
        ),
    )
    builder.Connect(scene_graph.get_query_output_port(), system.GetInputPort("geometry_query"))
    return system


def _add_lqg(
    builder, scene_graph, model, policy, reader, scenario, x0, systems, *, prefix, period,
    faults, wrap_policy, discard_late, fixed_target, peers=(), offset=0.0, tracks=(),
    selector=None,
):  # fmt: skip
    """The selector (a shared ``selector``'s member, if given) and the LQG law
    (``controller``), wired to the estimator; returns the selector and the ports ``(u,
    target, status)`` (status None for a fixed target). The selector's ``"tracks"`` input
    (given ``tracks``) is wired by the caller."""
    if selector is None:
        selector = _add_selector(
            builder, scene_graph, model, policy, reader, scenario, x0,
            prefix=prefix, period=period, faults=faults, wrap_policy=wrap_policy,
            discard_late=discard_late, fixed_target=fixed_target, peers=peers, offset=offset,
            tracks=tracks,
        )  # fmt: skip
    L, E, x_bar, u_bar = model.controller_gains()
    controller = builder.AddNamedSystem(
        f"{prefix}controller",
        linear_controller(L, E, x_bar=x_bar, u_bar=u_bar),
    )
    estimator = systems.estimator
    connect = _connector(builder)
    connect(estimator.GetOutputPort("x_hat"), controller, "x_hat")
    # A fixed target is a ConstantVectorSource (output "y0"); the selector's is "target".
    target_port = selector.get_output_port(0) if fixed_target is not None else None
    target_port = target_port or selector.GetOutputPort("target")
    connect(target_port, controller, "target")
    if fixed_target is None:
        connect(estimator.GetOutputPort("x_hat"), selector, "x_hat")
        for name in ("covariance", "degraded"):
            if estimator.HasOutputPort(name):
                connect(estimator.GetOutputPort(name), selector, name)
        if model.linearization_size:
            connect(selector.GetOutputPort("linearization"), estimator, "linearization")
    elif model.linearization_size:
        key = ConstantVectorSource(np.asarray(model.cell_key(x0), dtype=float))
        key = builder.AddNamedSystem(f"{prefix}linearization", key)
        connect(key.get_output_port(), estimator, "linearization")
    status = selector.GetOutputPort("status") if selector.HasOutputPort("status") else None
    return selector, (controller.GetOutputPort("u"), target_port, status)


def _connector(builder: DiagramBuilder):
    def connect(output_port, dst, in_name: str):
        builder.Connect(output_port, dst.GetInputPort(in_name))

    return connect


def _add_selector(
    builder, scene_graph, model, policy, reader, scenario, x0, *, prefix, period, faults,
    wrap_policy, discard_late, fixed_target, peers=(), offset=0.0, tracks=(),
):  # fmt: skip
    name = f"{prefix}selector"
    if fixed_target is not None:
        target = np.asarray(fixed_target, dtype=float).reshape(-1)
        if target.shape != (scenario.dim,):
            raise ScenarioError(f"fixed_target must have {scenario.dim} entries")
        return builder.AddNamedSystem(name, ConstantVectorSource(target))
    initial = initial_target(scenario, model)
    selector = builder.AddNamedSystem(
        name,
        LQGObstacleSelector(
            policy if wrap_policy is None else wrap_policy(policy),
            reader,
            num_states=model.num_states,
            initial_target=initial,
            initial_key=model.cell_key(x0),
            period=period,
            discard_late=discard_late,
            injected_overruns=() if faults is None else faults.overrun_cycles,
            overrun_delay_s=0.05 if faults is None else faults.overrun_delay_s,
            peers=peers,
            tracks=tracks,
            offset=offset,
        ),
    )
    builder.Connect(scene_graph.get_query_output_port(), selector.GetInputPort("geometry_query"))
    return selector


def _add_ground_truth(builder, scene_graph, geometry, obstacle_ids, model, prefix, primitives):
    """``robot_pose`` (the robot's frame at its position) and ``clearance`` (Drake's signed
    distance to the obstacles), wired to the SceneGraph; their ``"state"`` inputs are wired to
    the plant by the caller."""
    C = np.hstack([np.eye(model.dim), np.zeros((model.dim, model.num_states - model.dim))])
    pose = builder.AddNamedSystem(f"{prefix}robot_pose", RobotPose(geometry.frame_id, C))
    clearance = builder.AddNamedSystem(
        f"{prefix}clearance",
        ClearanceMonitor(obstacle_ids, C, radius=model.radius, primitives=primitives),
    )
    builder.Connect(
        pose.GetOutputPort("geometry_pose"), scene_graph.get_source_pose_port(geometry.source_id)
    )
    builder.Connect(scene_graph.get_query_output_port(), clearance.GetInputPort("geometry_query"))
    return clearance


def _add_loggers(builder, outputs: dict, prefix: str, log_period: float, period: float):
    for name, port in outputs.items():
        rate = period if name in ("target", "status") else log_period
        logger = LogVectorOutput(port, builder, publish_period=rate)
        logger.set_name(f"{prefix}{name}_log")
        builder.ExportOutput(port, f"{prefix}{name}")
