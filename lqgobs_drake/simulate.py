"""Run a scenario's diagram and summarise it (the numbers behind ``lqgobs run``)."""

from __future__ import annotations

import os
from dataclasses import dataclass

import numpy as np
from pydrake.common import RandomGenerator
from pydrake.geometry import Meshcat, SceneGraph
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import Diagram, EventStatus

from . import allocator
from .core.moving.moving import MovingBalls, extend_estimate
from .core.moving.moving_world import moving_world
from .core.selection.selection import nearby_primitives
from .diagram import build_diagram
from .errors import LQGObsError
from .faults import fault_counts
from .files import to_strict_json, write_text_atomically
from .scenario import Scenario
from .systems.mpc_controller import MPC_STATUS_FIELDS
from .systems.selector import STATUS_FIELDS
from .team import build_team_diagram, robot_distances
from .visualization.meshcat import draw_run

#: Progress along the guiding path (m of arc length) that counts as progress for the stall
#: detector: more than the quadrotor's hover wobble (~5 cm), less than a candidate spacing.
STALL_PROGRESS_TOLERANCE = 0.1
#: How far ahead along the path (m of arc length) ``stall_reason`` looks for the targets the
#: robot could not take.
STALL_LOOKAHEAD = 2.0
#: Seconds a robot must have been at its goal at the end of a run for the run to count as
#: reaching it (``final_arrival``): a robot that touched its goal and left it, or that is at
#: it for less than this when the run ends, has not reached it. ``stop_at_goal`` ends a run
#: this long after the final arrival, so such a run reaches it.
GOAL_HOLD_S = 1.0
#: The share of the loop's stationary configuration spread that a goal's holding radius
#: holds (``goal_hold_radius``).
HOLD_COVERAGE = 0.999


def goal_hold_radius(robot, scenario) -> float:
    """The distance (m) from its goal beyond which a robot that arrived has left it: the
    goal's ``goal_tolerance``, or the radius that holds ``HOLD_COVERAGE`` of the robot's
    stationary configuration spread at rest at the goal when that is larger,
    ``√(χ²_d⁻¹(HOLD_COVERAGE) λ_max(Σ_q(∞)))`` (its loop cell there, ``Σ_q(∞)`` of its
    prediction tables). A noisy robot parked on its goal wanders with that spread (the planar
    robot about 0.26 m a coordinate at noise × 1, so 0.98 m), in and out of a smaller
    tolerance: it arrives when it first comes within the tolerance and leaves only beyond
    this radius."""
    from scipy.stats import chi2

    tolerance = float(scenario.goal_tolerance)
    cell = robot.cell_at(robot.initial_state(scenario.goal))
    sigma = np.asarray(cell.tables.Sigma_q[-1], dtype=float)
    top = float(np.linalg.eigvalsh(0.5 * (sigma + sigma.T))[-1])
    spread = float(np.sqrt(chi2.ppf(HOLD_COVERAGE, sigma.shape[0]) * max(top, 0.0)))
    return max(tolerance, spread)


def final_arrival(times, distances, tolerance: float, hold: float = GOAL_HOLD_S,
                  leave: float | None = None) -> float | None:  # fmt: skip
    """The start (s) of a robot's final stay at its goal, or None when it has not reached it.

    ``times`` (N,) s, ascending; ``distances`` (N,) m from the goal at those times;
    ``tolerance`` (m): the goal's; ``leave`` (m, at least ``tolerance``; None: the
    tolerance): the distance beyond which the robot has left (``goal_hold_radius``). A stay
    begins at a sample within ``tolerance`` and lasts until a sample beyond ``leave``; the
    final stay is the one that lasts at the last sample. The goal is reached when the final
    stay has lasted at least ``hold`` s by the last time (a NaN distance counts as beyond
    both)."""
    t = np.asarray(times, dtype=float)
    d = np.asarray(distances, dtype=float)
    leave = float(tolerance) if leave is None else max(float(leave), float(tolerance))
    beyond = np.flatnonzero(~(d <= leave))
    after = 0 if beyond.size == 0 else int(beyond[-1]) + 1
    inside = np.flatnonzero(d[after:] <= float(tolerance))
    if inside.size == 0:
        return None
    entered = float(t[after + int(inside[0])])
    return entered if float(t[-1]) - entered >= float(hold) else None


def goal_departures(distances, tolerance: float, leave: float | None = None) -> int:
    """How many times a robot left its goal in ``distances`` (N,) m from it: a sample beyond
    ``leave`` (m; None: ``tolerance``) after a stay began at one within ``tolerance``
    (``final_arrival``)."""
    d = np.asarray(distances, dtype=float)
    leave = float(tolerance) if leave is None else max(float(leave), float(tolerance))
    count, at = 0, False
    for value in d:
        if at and not value <= leave:
            count, at = count + 1, False
        elif not at and value <= float(tolerance):
            at = True
    return count


class GoalWatch:
    """Whether a robot is at its goal, updated sample by sample during a run (a simulator
    monitor's view of ``final_arrival`` and ``goal_departures``).

    ``update(t, distance)`` (s, m from the goal) returns whether the robot is at its goal: it
    arrives within ``tolerance`` (m) and leaves beyond ``leave`` (m; None: the tolerance;
    ``goal_hold_radius``); ``entered_at`` is the start of the current stay (None away),
    ``departures`` counts the times it left, and ``held(t)`` says whether the current stay
    has lasted ``hold`` s at ``t``: a run ended then has reached the goal (``final_arrival``
    of the same samples is ``entered_at``)."""

    def __init__(self, tolerance: float, hold: float = GOAL_HOLD_S, leave: float | None = None):
        self.tolerance = float(tolerance)
        self.hold = float(hold)
        self.leave = self.tolerance if leave is None else max(float(leave), self.tolerance)
        self.entered_at: float | None = None
        self.departures = 0

    @property
    def at_goal(self) -> bool:
        return self.entered_at is not None

    def update(self, t: float, distance: float) -> bool:
        if self.entered_at is None:
            if float(distance) <= self.tolerance:
                self.entered_at = float(t)
            return self.entered_at is not None
        if not float(distance) <= self.leave:
            self.departures += 1
            self.entered_at = None
            return False
        return True

    def held(self, t: float) -> bool:
        return self.entered_at is not None and float(t) - self.entered_at >= self.hold


@dataclass
class RunResult:
    """One simulated run: logs as arrays and the summary dict.

    ``times`` (N,) s and ``states`` (N, n) at every integrator step, ``x_hat`` (N, n),
    ``clearance`` (N,) m from Drake's geometry queries, ``cycle_times`` (K,),
    ``targets`` (K, d), ``status`` (K, ``len(STATUS_FIELDS)`` or more) per control cycle (the
    selector's, or the MPC peer's: ``systems.mpc_controller``); ``positions`` (N, d) the
    robot's configurations (``RobotModel.configuration``); ``method``. A run of several robots
    (``team``) has one result per robot in ``members`` (in file order, each with its own
    one-robot summary) and the team's summary; its own arrays are the first robot's.
    """

    scenario: Scenario
    seed: int
    times: np.ndarray
    states: np.ndarray
    x_hat: np.ndarray
    clearance: np.ndarray
    cycle_times: np.ndarray
    targets: np.ndarray
    status: np.ndarray
    summary: dict
    positions: np.ndarray
    method: str = "lqg-obstacles"
    members: tuple = ()

    @property
    def cycle_ms(self) -> np.ndarray:
        """Wall-clock time of each control cycle (K,), ms: the selector's policy call, or the
        MPC's whole cycle (building and solving its QP)."""
        if self.status.size == 0:
            return np.zeros(0)
        return self.status[:, STATUS_FIELDS.index("compute_ms")].copy()


def _log(diagram, context, name):
    """Sample times (N,) and values (N, k) of the logger ``name``."""
    logger = diagram.GetSubsystemByName(name)
    log = logger.FindLog(context)
    return log.sample_times().copy(), log.data().T.copy()


def run_scenario(
    scenario: Scenario,
    *,
    seed: int = 0,
    duration: float | None = None,
    meshcat: Meshcat | None = None,
    record: str | os.PathLike | None = None,
    stop_at_goal: bool = True,
    simulated_noise_scale: float | None = None,
    progress=None,
    faults=None,
    prediction_period: float | None = 1.0,
    robot=None,
    wrap_policy=None,
    stall_seconds: float | None = 3.0,
    stop_on_stall: float | None = None,
    method: str = "lqg-obstacles",
    mpc=None,
    memo=None,
    keep_freed_memory: bool = False,
) -> RunResult:
    """Simulate ``scenario`` with noise seeded by ``seed``; optionally record to HTML.

    ``record``: path of a self-contained Meshcat HTML file (a Meshcat is started if none is
    given). ``simulated_noise_scale`` simulates with another noise scale than the one the loop
    is designed for (see ``build_diagram``). ``stop_at_goal`` ends the run once the robot has
    stayed within ``goal_tolerance`` of the goal for ``GOAL_HOLD_S`` (a team: every robot at
    once), so that it has reached it; the summary's ``reached_goal`` means at the goal at the
    end of the run and for its last ``GOAL_HOLD_S`` (``summarise``), and a run whose
    ``duration`` ends sooner after the robot's last arrival has not reached it. ``duration``
    overrides the scenario's (s). ``progress``: an optional tqdm-like bar, advanced in
    simulated seconds.
    ``faults``: an optional ``faults.FaultPlan`` injected into the diagram (planar or quadrotor).
    ``prediction_period``: seconds between the predictions drawn into the recording (None:
    none; see ``visualization.meshcat.draw_run``). ``robot``: a prebuilt robot model of the
    scenario (shares its caches between runs; see ``diagram.build_diagram``);
    ``wrap_policy``: wraps the selector's policy (``diagram.build_diagram``). ``method``
    (``"lqg-obstacles"``, ``"cc-mpc"``, ``"mpc"``) and ``mpc`` (``peers.factory.MpcOptions``):
    the controller in the diagram's one controller slot (``diagram.build_diagram``); the
    summary is the same for every method (``summarise``), with ``method`` and
    ``infeasible_cycles``. ``memo``: the selector's ``core.selection.policy.PolicyMemo``, shared
    between runs of this scenario with one ``robot`` (``diagram.build_diagram``; one robot only).

    ``stall_seconds``: a run *stalls* when, away from the goal, its progress along the
    guiding path (the arc length of the path point nearest the robot, or of the free candidate
    it chose) has not grown by more than ``STALL_PROGRESS_TOLERANCE`` for this long (None: never).
    A stall is reported, not a reason to end the run: the robot may wait and go on (a moving
    obstacle or a peer passes). The summary's ``stalled`` (a stall lasts at the end of the run:
    never with ``reached_goal``), ``stall_time_s`` (when the latest stall was seen: the one that
    lasts, or the last one overcome), ``stall_position``, ``stall_reason`` (``stall_reason``,
    for the world the selector saw then), ``stall_count`` and ``stalled_s`` (the time without
    progress, over every stall, from its last progress to the next, the goal or the end)
    describe it.
    ``stop_on_stall`` (s, at least ``stall_seconds``; None: never): end the run once it has
    made no progress for this long.

    ``keep_freed_memory``: first set the C allocator to keep freed memory
    (``allocator.keep_freed_memory``: the selector's cycles then reuse it instead of taking
    new pages from the kernel). Off by default: the setting holds for the whole process and
    for every later allocation in it, a choice for the application (``lqgobs`` makes it),
    not for a library call.

    Its length is its keywords and their description: the steps are the helpers it calls.
    """
    check_stall_options(stall_seconds, stop_on_stall)
    if keep_freed_memory:
        allocator.keep_freed_memory()
    duration = scenario.duration if duration is None else float(duration)
    if len(scenario.robots) > 1:
        return _run_team(
            scenario, seed=seed, duration=duration, stop_at_goal=stop_at_goal,
            simulated_noise_scale=simulated_noise_scale, progress=progress, robot=robot,
            stall_seconds=stall_seconds, stop_on_stall=stop_on_stall, record=record,
            meshcat=meshcat, unsupported={
                "faults": faults, "wrap_policy": wrap_policy, "mpc": mpc,
                "method": None if method == "lqg-obstacles" else method, "memo": memo,
            },
        )  # fmt: skip
    if record is not None and meshcat is None:
        from pydrake.geometry import StartMeshcat

        meshcat = StartMeshcat()
    diagram, setup = build_diagram(
        scenario,
        meshcat=meshcat,
        simulated_noise_scale=simulated_noise_scale,
        faults=faults,
        robot=robot,
        wrap_policy=wrap_policy,
        method=method,
        mpc=mpc,
        memo=memo,
    )
    try:
        return _simulate(
            scenario, diagram, setup, seed=seed, duration=duration, stop_at_goal=stop_at_goal,
            stall=(stall_seconds, stop_on_stall), progress=progress, record=record,
            meshcat=meshcat, prediction_period=prediction_period,
        )  # fmt: skip
    finally:
        release_caches(diagram)


def _simulate(
    scenario, diagram, setup, *, seed, duration, stop_at_goal, stall, progress,
    record, meshcat, prediction_period,
) -> RunResult:  # fmt: skip
    """Simulate one robot's built ``diagram`` (``build_diagram``'s ``setup``) for
    ``run_scenario``, which releases its caches afterwards; the options are its own
    (``stall``: ``(stall_seconds, stop_on_stall)``)."""
    simulator, detector, goal = _advance(
        scenario, diagram, setup, seed=seed, duration=duration, stop_at_goal=stop_at_goal,
        stall=stall, progress=progress, recording=record is not None,
    )  # fmt: skip
    context = simulator.get_mutable_context()
    result = _result(scenario, seed, diagram, context, setup, detector, goal.leave)
    if record is not None:
        setup.visualizer.StopRecording()
        draw_run(
            meshcat,
            result,
            setup,
            animation=setup.visualizer.get_mutable_recording(),
            prediction_period=prediction_period,
        )
        setup.visualizer.PublishRecording()
        write_text_atomically(record, meshcat.StaticHtml())
    simulator.clear_monitor()  # (see release_caches)
    return result


def _advance(scenario, diagram, setup, *, seed, duration, stop_at_goal, stall, progress, recording):
    """Seed and run the simulator of ``diagram`` to ``duration`` (s), ended early
    ``GOAL_HOLD_S`` after the robot's arrival at the goal if it stays there
    (``stop_at_goal``) or after ``stop_on_stall`` s without progress (``stall``:
    ``(stall_seconds, stop_on_stall)``); returns ``(simulator, detector, goal)``: the
    ``Simulator`` (which owns the root context), the ``StallDetector``, closed at the run's
    last time, and the robot's ``GoalWatch``."""
    stall_seconds, stop_on_stall = stall
    simulator = Simulator(diagram)
    context = simulator.get_mutable_context()
    diagram.SetRandomContext(context, RandomGenerator(int(seed)))
    plant = setup.subsystem(diagram, "plant")
    plant_context = plant.GetMyContextFromRoot(context)
    configuration = setup.robot.configuration
    goal = GoalWatch(scenario.goal_tolerance, leave=goal_hold_radius(setup.robot, scenario))
    detector = StallDetector(setup.path, stall_seconds)
    status_port = diagram.GetOutputPort(setup.prefix + "status") if detector.enabled else None

    def candidate():
        status = status_port.Eval(context)
        return int(status[1]) if status[0] == 0 else -1

    def monitor(root_context):
        x = plant_context.get_continuous_state_vector().CopyToVector()
        t = root_context.get_time()
        if progress is not None and t - progress.n >= 0.1:
            progress.update(t - progress.n)
        q = configuration(x)
        distance = float(np.linalg.norm(q - scenario.goal))
        at_goal, began = observe(goal, detector, t, q, distance, candidate)
        if at_goal:
            if stop_at_goal and goal.held(t):
                return EventStatus.ReachedTermination(diagram, "goal reached")
            return EventStatus.Succeeded()
        if began:
            detector.explain(explain_stall(diagram, root_context, setup, detector))
        if stop_on_stall is not None and detector.idle_s(t) > stop_on_stall:
            return EventStatus.ReachedTermination(diagram, "stalled")
        return EventStatus.Succeeded()

    simulator.set_monitor(monitor)
    if setup.visualizer is not None and recording:
        setup.visualizer.StartRecording(set_transforms_while_recording=False)
    simulator.Initialize()
    simulator.AdvanceTo(duration)
    detector.close(context.get_time())
    return simulator, detector, goal


def explain_stall(diagram, root_context, setup, detector) -> str:
    """Why the robot of ``setup`` is stalled at ``root_context``'s time: ``stall_reason`` (or
    ``peer_stall_reason`` for an MPC peer) for its estimate and the world its control cycle
    sees then (moving obstacles, tracked obstacles and peers included)."""
    x_hat = diagram.GetOutputPort(setup.prefix + "x_hat").Eval(root_context)
    cycle = setup.cycle(diagram)
    cycle_context = cycle.GetMyContextFromRoot(root_context)
    if callable(getattr(cycle, "world", None)):
        world = cycle.world(cycle_context)
    else:
        query = cycle.GetInputPort("geometry_query").Eval(cycle_context)
        world = cycle.reader.read(query, root_context.get_time())
    if setup.mpc_settings is not None:
        return peer_stall_reason(setup, x_hat, world)
    return stall_reason(setup, x_hat, world, detector.progress)


def check_stall_options(stall_seconds, stop_on_stall) -> None:
    """Refuse a ``stop_on_stall`` (s) that is not a finite number of seconds, is shorter than
    ``stall_seconds`` or comes without it (``run_scenario``)."""
    if stop_on_stall is None:
        return
    value = float(stop_on_stall)
    if not (np.isfinite(value) and value > 0):
        raise LQGObsError(f"stop_on_stall must be > 0 s or None, got {stop_on_stall!r}")
    if stall_seconds is None:
        raise LQGObsError("stop_on_stall needs the stall detector: stall_seconds is None")
    if value < float(stall_seconds):
        raise LQGObsError(
            f"stop_on_stall ({stop_on_stall!r} s) must be at least stall_seconds "
            f"({stall_seconds!r} s): a run stops on a stall it has seen"
        )


def _result(scenario, seed, diagram, context, setup, stall, leave):
    """The ``RunResult`` of a finished simulation: its logs, the cycle status and the summary
    (``summarise`` with the goal's holding radius ``leave`` (m), the method's and faults'
    counts, the input limit's and the stall's)."""
    configuration = setup.robot.configuration
    times, states = _log(diagram, context, setup.prefix + "state_log")
    _, x_hat = _log(diagram, context, setup.prefix + "x_hat_log")
    _, clearance = _log(diagram, context, setup.prefix + "clearance_log")
    cycle_times, targets = _log(diagram, context, setup.prefix + "target_log")
    selector = setup.cycle(diagram)
    # The status logger publishes at each cycle time just before that cycle's update, so it
    # holds each cycle's predecessor; the final state completes the record.
    status = _cycle_status(diagram, context, setup.prefix)
    positions = configuration(states)
    summary = summarise(
        scenario, seed, times, positions, clearance[:, 0], status,
        leave=leave,
    )  # fmt: skip
    summary.update(
        method=setup.method,
        infeasible_cycles=infeasible_cycles(status),
        softened_cycles=mpc_count(status, "softened_cycles"),
    )
    summary.update(fault_counts(diagram, context, status, selector.period, prefix=setup.prefix))
    summary.update(limits_summary(diagram, context, setup, states))
    summary.update(stall.summary())
    result = RunResult(
        scenario,
        int(seed),
        times,
        states,
        x_hat,
        clearance[:, 0],
        cycle_times,
        targets,
        status,
        summary,
        positions,
        setup.method,
    )
    return result


def release_caches(diagram) -> int:
    """Call ``release_caches()`` on every system of ``diagram`` (sub-diagrams included) that
    has one, and remove every geometry from its ``SceneGraph``s' models; returns how many
    systems released caches. pydrake 1.51 does not free a diagram that holds Python
    ``LeafSystem``s (the callbacks they declare are captured by C++, a cycle Python's collector
    cannot see: drake issues 22515 and 23930), so a process that simulates many runs keeps
    every diagram it built. ``run_scenario`` calls this when a run ends (and clears its
    simulator's monitor, a Python closure held by C++ that would keep the simulator, its
    context and logs alive too), so what each run keeps is its systems, not their caches (for
    the quadrotor about 0.2 GB a run: an LQG-Obstacle per linearisation cell) nor its
    geometry (a world of 1,000 proximity obstacles: about 0.12 GB a run, Drake's collision
    filter growing with the square of their number). The diagram cannot be simulated again."""
    count = 0
    for system in diagram.GetSystems():
        if isinstance(system, Diagram):
            count += release_caches(system)
        elif isinstance(system, SceneGraph):
            _remove_geometry(system)
        elif callable(getattr(system, "release_caches", None)):
            system.release_caches()
            count += 1
    return count


def _remove_geometry(scene_graph: SceneGraph) -> None:
    """Remove every geometry of ``scene_graph``'s model (each through its own source)."""
    inspector = scene_graph.model_inspector()
    sources = {inspector.GetName(s): s for s in inspector.GetAllSourceIds()}
    for gid in inspector.GetAllGeometryIds():
        scene_graph.RemoveGeometry(sources[inspector.GetOwningSourceName(gid)], gid)


def input_limit_summary(diagram, context, prefix: str = "") -> dict:
    """``max_input`` and ``input_over_limit_fraction`` of the commanded input, per control
    cycle (``systems.saturation.InputLimitMonitor``; and ``input_over_limit_cycles``), for a
    robot whose limits bound its input; {} without."""
    name = f"{prefix}input_limit_monitor"
    if not diagram.HasSubsystemNamed(name):
        return {}
    monitor = diagram.GetSubsystemByName(name)
    return monitor.metrics(monitor.GetMyContextFromRoot(context))


def limits_summary(diagram, context, setup, states) -> dict:
    """What a robot did against its limits (docs/cli.md, "lqgobs run"): ``limits`` (whether they
    are on), the input monitor's ``max_input``, ``input_over_limit_cycles`` and
    ``input_over_limit_fraction`` (``input_limit_summary``: commanded inputs beyond the
    bounds, per control cycle, before saturation; only when some input is bounded), and the
    robot's own ``limit_report`` of its logged true ``states`` (N, n) and commanded inputs
    (largest accelerations and speed; the quadrotor's body rates, thrust and tilt)."""
    robot = setup.robot
    out = {"limits": getattr(robot, "limits", None) is not None}
    out.update(input_limit_summary(diagram, context, setup.prefix))
    report = getattr(robot, "limit_report", None)
    name = f"{setup.prefix}u_command_log"
    if callable(report) and diagram.HasSubsystemNamed(name):
        _, commanded = _log(diagram, context, name)
        count = min(len(states), len(commanded))
        out.update(report(states[:count], commanded[:count]))
    return out


def _cycle_status(diagram, context, prefix: str) -> np.ndarray:
    """Per-cycle status (K, fields) of a robot's selector, one row per cycle (see
    ``run_scenario``: the logger holds each cycle's predecessor, the final state appended)."""
    _, status_log = _log(diagram, context, prefix + "status_log")
    final_status = diagram.GetOutputPort(prefix + "status").Eval(context)
    status = np.vstack([status_log, final_status[None]])
    status = status[status[:, 3] > 0]
    _, first = np.unique(status[:, 3], return_index=True)
    return status[first]


def _run_team(
    scenario, *, seed, duration, stop_at_goal, simulated_noise_scale, progress, robot,
    stall_seconds, stop_on_stall, record, meshcat, unsupported,
) -> RunResult:  # fmt: skip
    """``run_scenario`` for several robots (``team``): every robot's loop in one diagram; the
    run ends (with ``stop_at_goal``) once every robot has been at its goal for
    ``GOAL_HOLD_S`` at once (so each has reached it), and, given ``stop_on_stall``, after that
    many seconds in which no robot short of its goal moved along its path (a standstill of the
    team: a robot that waits for another is not stalled while that one moves). Every robot is
    watched to the end: one that leaves its goal is no longer at it, and its stall detector
    resumes. Each robot's summary reports its own goal and stalls (``summarise``,
    ``StallDetector``).
    ``record``: as for one robot; every robot's guiding path, flown trajectory and target are
    drawn under ``/drawing/<name>`` (``draw_team_run``). Returns the team's result
    (``RunResult.members``, ``team_summary``)."""
    given = [name for name, value in unsupported.items() if value is not None]
    if given:
        raise LQGObsError(
            f"{scenario.source}: {', '.join(given)} not supported for several robots yet"
        )
    if record is not None and meshcat is None:
        from pydrake.geometry import StartMeshcat

        meshcat = StartMeshcat()
    diagram, team = build_team_diagram(
        scenario, robot=robot, simulated_noise_scale=simulated_noise_scale, meshcat=meshcat
    )
    simulator = Simulator(diagram)
    context = simulator.get_mutable_context()
    diagram.SetRandomContext(context, RandomGenerator(int(seed)))
    watches = [_Watch(diagram, m, stall_seconds) for m in team.members]

    def monitor(root_context):
        t = root_context.get_time()
        if progress is not None and t - progress.n >= 0.1:
            progress.update(t - progress.n)
        for w in watches:
            w.update(diagram, root_context, t)
        done = team_done(watches, t, stop_at_goal, stop_on_stall)
        if done is not None:
            return EventStatus.ReachedTermination(diagram, done)
        return EventStatus.Succeeded()

    simulator.set_monitor(monitor)
    if team.visualizer is not None and record is not None:
        team.visualizer.StartRecording(set_transforms_while_recording=False)
    simulator.Initialize()
    simulator.AdvanceTo(duration)
    for w in watches:
        w.stall.close(context.get_time())
    members = tuple(w.result(diagram, context, seed) for w in watches)
    summary = team_summary(scenario, seed, members)
    first = members[0]
    result = RunResult(
        scenario, int(seed), first.times, first.states, first.x_hat, first.clearance,
        first.cycle_times, first.targets, first.status, summary, first.positions,
        first.method, members,
    )  # fmt: skip
    if record is not None:
        team.visualizer.StopRecording()
        draw_team_run(meshcat, result, team, animation=team.visualizer.get_mutable_recording())
        team.visualizer.PublishRecording()
        write_text_atomically(record, meshcat.StaticHtml())
    simulator.clear_monitor()  # (see release_caches)
    release_caches(diagram)
    return result


def draw_team_run(meshcat, result, team, *, animation=None) -> None:
    """Draw a finished team run: each robot's guiding path, trajectory and animated target
    under ``/drawing/<name>`` (``visualization.meshcat.draw_run``), the camera on the first
    robot's scene (a 3-D one seen through its walls)."""
    for k, (member, setup) in enumerate(zip(result.members, team.members, strict=True)):
        draw_run(
            meshcat, member, setup, animation=animation, prediction_period=None,
            camera=k == 0, root=f"/drawing/{team.names[k]}",
        )  # fmt: skip


def team_done(watches, t: float, stop_at_goal: bool, stop_on_stall) -> str | None:
    """Why a team run ends at ``t`` (s), or None: with ``stop_at_goal``, every robot at its
    goal for ``GOAL_HOLD_S`` at once; given ``stop_on_stall`` (s; None: never), none of those
    short of their goals moved along their paths for that long since the last robot's movement
    or arrival. ``watches``: one per robot, each with its ``goal`` (a ``GoalWatch``) and
    ``last_progress`` (s: its last movement along its path or arrival at its goal)."""
    if stop_at_goal and all(w.goal.held(t) for w in watches):
        return "every robot at its goal"
    if stop_on_stall is None:
        return None
    last = max(w.last_progress for w in watches)
    return "the team stalled" if t - last > float(stop_on_stall) else None


class _Watch:
    """One robot of a team run: whether it is at its goal (``GoalWatch``), when it last moved
    along its path (by more than ``STALL_PROGRESS_TOLERANCE`` of arc length, either way: a
    robot that backs off for another is active) or arrived at its goal, and its stall
    detector, updated by the monitor."""

    def __init__(self, diagram, setup, stall_seconds):
        self.setup = setup
        self.plant = setup.subsystem(diagram, "plant")
        self.goal = GoalWatch(
            setup.scenario.goal_tolerance, leave=goal_hold_radius(setup.robot, setup.scenario)
        )
        self.stall = StallDetector(setup.path, stall_seconds)
        self.status_port = diagram.GetOutputPort(setup.prefix + "status")
        self.moved_from = None  # arc length (m) at the last movement along the path
        self.last_progress = 0.0
        self.index = -1  # the free candidate the selector holds at the last update (−1: none)

    def _candidate(self, root_context) -> int:
        status = self.status_port.Eval(root_context)
        self.index = int(status[1]) if status[0] == 0 else -1
        return self.index

    def update(self, diagram, root_context, t) -> None:
        """Update at time ``t`` (s) of ``root_context`` (of ``diagram``)."""
        scenario = self.setup.scenario
        plant_context = self.plant.GetMyContextFromRoot(root_context)
        x = plant_context.get_continuous_state_vector().CopyToVector()
        q = self.setup.robot.configuration(x)
        was_at_goal = self.goal.at_goal
        at_goal, began = observe(
            self.goal, self.stall, t, q, float(np.linalg.norm(q - scenario.goal)),
            lambda: self._candidate(root_context),
        )  # fmt: skip
        if at_goal:
            if not was_at_goal:  # an arrival counts as movement
                self.moved_from, self.last_progress = path_arc_length(self.setup.path, q), t
            return
        if not self.stall.enabled:
            return  # movement only matters to the stall detector
        arc = path_arc_length(self.setup.path, q)
        # A robot that holds its goal as target is arriving (its stationary spread may keep it
        # just outside the goal tolerance for a while), as StallDetector counts it.
        holding_goal = self.index == self.setup.path.candidates.shape[0] - 1
        moved = self.moved_from is None or abs(arc - self.moved_from) > STALL_PROGRESS_TOLERANCE
        if holding_goal or moved:
            self.moved_from, self.last_progress = arc, t
        if began:
            self.stall.explain(explain_stall(diagram, root_context, self.setup, self.stall))

    def result(self, diagram, context, seed) -> RunResult:
        """This robot's ``RunResult`` with its one-robot summary."""
        setup, prefix = self.setup, self.setup.prefix
        times, states = _log(diagram, context, prefix + "state_log")
        _, x_hat = _log(diagram, context, prefix + "x_hat_log")
        _, clearance = _log(diagram, context, prefix + "clearance_log")
        cycle_times, targets = _log(diagram, context, prefix + "target_log")
        status = _cycle_status(diagram, context, prefix)
        positions = setup.robot.configuration(states)
        summary = summarise(
            setup.scenario, seed, times, positions, clearance[:, 0], status,
            leave=self.goal.leave,
        )  # fmt: skip
        selector = setup.cycle(diagram)
        summary.update(fault_counts(diagram, context, status, selector.period, prefix=prefix))
        summary.update(limits_summary(diagram, context, setup, states))
        summary.update(self.stall.summary())
        summary["robot"] = setup.scenario.robot_names[0]
        return RunResult(
            setup.scenario, int(seed), times, states, x_hat, clearance[:, 0], cycle_times,
            targets, status, summary, positions, setup.method,
        )  # fmt: skip


#: Per-robot fields of a team summary's ``robots`` entries (beside ``name``).
ROBOT_FIELDS = (
    "reached_goal", "collided", "min_clearance_m", "time_to_goal_s", "first_arrival_s",
    "final_distance_to_goal_m", "left_goal_count", "blocked_cycles",
    "overrun_cycles", "stalled", "stall_time_s", "stall_position", "stall_reason",
    "stalled_s", "stall_count", "max_input", "input_over_limit_fraction",
    "input_over_limit_cycles", "max_speed_mps",
)  # fmt: skip


def team_summary(scenario, seed, members) -> dict:
    """The summary of a team run from its ``members`` (one ``RunResult`` each): the one-robot
    fields over the team (``reached_goal``: every robot; ``collided``: any collision, with an
    obstacle or between robots; ``min_clearance_m``: to the obstacles; ``time_to_goal_s``: the
    last robot's; counts summed, ``overrun_cycles`` too: the cycles of every robot whose
    computation took longer than its control period; cycle times over every robot's cycles),
    and
    ``robot_robot_collisions`` (pairs of robots whose spheres overlapped at some logged
    instant), ``min_robot_distance_m`` (the least surface distance between two robots,
    ``team.robot_distances``, from the logged true positions at the common integrator steps)
    and ``robots``: per robot ``name`` and ``ROBOT_FIELDS``."""
    pair_min = pairwise_minimum(members)
    names = [m.summary["robot"] for m in members]
    robots = []
    for k, m in enumerate(members):
        entry = {"name": names[k]}
        entry.update({f: m.summary[f] for f in ROBOT_FIELDS if f in m.summary})
        entry["collided"] = bool(m.summary["collided"] or np.min(pair_min[k]) < 0.0)
        robots.append(entry)
    ms = np.concatenate([m.cycle_ms for m in members])
    times = [m.summary["time_to_goal_s"] for m in members]
    upper = np.triu(pair_min, 1)[np.triu_indices(len(members), 1)]
    summary = {
        "scenario": scenario.name,
        "seed": int(seed),
        "p": scenario.p,
        "bound": scenario.bound,
        "noise_scale": scenario.noise_scale,
        "reached_goal": all(r["reached_goal"] for r in robots),
        "collided": any(r["collided"] for r in robots),
        "min_clearance_m": min(m.summary["min_clearance_m"] for m in members),
        "time_to_goal_s": None if None in times else float(max(times)),
        "simulated_s": max(m.summary["simulated_s"] for m in members),
        "cycles": sum(m.summary["cycles"] for m in members),
        "blocked_cycles": sum(m.summary["blocked_cycles"] for m in members),
        "overrun_cycles": sum(m.summary.get("overrun_cycles", 0) for m in members),
        "selector_ms_median": float(np.median(ms)) if ms.size else None,
        "selector_ms_p95": float(np.percentile(ms, 95)) if ms.size else None,
        "robot_robot_collisions": int(np.sum(upper < 0.0)),
        "min_robot_distance_m": float(np.min(upper)),
        "robots": robots,
    }
    if any("max_input" in m.summary for m in members):
        summary["max_input"] = max(m.summary.get("max_input", 0.0) for m in members)
        summary["input_over_limit_fraction"] = max(
            m.summary.get("input_over_limit_fraction", 0.0) for m in members
        )
    return summary


def pairwise_minimum(members) -> np.ndarray:
    """(R, R) least surface distance (m) between each two robots of a team run over the
    logged samples (``team.robot_distances``; +∞ on the diagonal). The robots' loggers sample
    at the same integrator steps; a shorter log is cut to the common length."""
    count = min(m.positions.shape[0] for m in members)
    positions = np.stack([m.positions[:count] for m in members])
    radii = [m.scenario.robot_radius for m in members]
    return robot_distances(positions, radii).min(axis=2)


def infeasible_cycles(status: np.ndarray) -> int:
    """Cycles whose QP failed and fell back to the brake (``systems.mpc_controller``), from
    the per-cycle ``status`` (K, fields); 0 for the selector, which solves no QP (its own
    fallback, when no candidate is free, is counted in ``blocked_cycles``)."""
    return mpc_count(status, "infeasible_cycles")


def mpc_count(status: np.ndarray, field: str) -> int:
    """The final value of the MPC peer's running count ``field`` (``MPC_STATUS_FIELDS``:
    ``"infeasible_cycles"``, ``"softened_cycles"``) in the per-cycle ``status`` (K, fields);
    0 for the selector's status."""
    if status.size == 0 or status.shape[1] < len(MPC_STATUS_FIELDS):
        return 0
    return int(status[-1, MPC_STATUS_FIELDS.index(field)])


def path_arc_length(path, q) -> float:
    """Arc length (m) along ``path`` (a ``GuidingPath``) of its point nearest ``q`` (d,)."""
    return path.nearest_arc_length(q)


class StallDetector:
    """Watches one run's progress along its guiding path (see ``run_scenario``).

    ``update(t, q, index)`` with the time (s), the robot's configuration (d,) and the free
    candidate the selector holds (−1: none) returns True when a stall begins: no growth of more
    than ``STALL_PROGRESS_TOLERANCE`` m in either progress measure for ``seconds``. A robot
    that holds the goal itself as its target is arriving, not stalled: its noise may keep it
    outside the goal tolerance for a while, but nothing blocks it; a robot at its goal
    (``at_goal``) is not watched, and counts as progressing. A stall lasts until the next
    progress, the goal or the run's end (``close``); ``stalls`` holds each as ``[start, end]``
    (s; ``start`` the last progress before it, ``end`` None while it lasts). The latest
    stall's time, position, progress (m of arc length) and reason (``explain``) are kept for
    the summary: the one that lasts at the end of the run, or else the last one overcome.
    """

    def __init__(self, path, seconds: float | None):
        if seconds is not None and not (np.isfinite(float(seconds)) and float(seconds) > 0):
            raise LQGObsError(f"stall_seconds must be > 0 s or None, got {seconds!r}")
        self.path = path
        self.seconds = None if seconds is None else float(seconds)
        self.best = [-np.inf, -np.inf]  # position's and target's arc lengths, m
        self.last_progress = 0.0
        self.stalled_at: float | None = None
        self.position = None
        self.progress = 0.0
        self.reason: str | None = None
        self.stalls: list[list] = []
        self.lasting: bool | None = None  # whether a stall lasted at the run's end (close)

    @property
    def enabled(self) -> bool:
        return self.seconds is not None

    @property
    def stalled_now(self) -> bool:
        """Whether a stall lasts at the last update."""
        return bool(self.stalls) and self.stalls[-1][1] is None

    def idle_s(self, t: float) -> float:
        """Seconds since the last progress, at ``t`` (s)."""
        return float(t) - self.last_progress

    def _progressed(self, q, index: int) -> bool:
        if index == self.path.candidates.shape[0] - 1:
            return True
        arcs = (
            path_arc_length(self.path, q),
            float(self.path.arc_length[index]) if index >= 0 else -np.inf,
        )
        grew = False
        for k, arc in enumerate(arcs):
            if arc > self.best[k] + STALL_PROGRESS_TOLERANCE or (
                self.best[k] == -np.inf and arc > -np.inf
            ):
                self.best[k] = arc
                grew = True
        return grew

    def update(self, t: float, q, index: int) -> bool:
        if self._progressed(q, index):
            self.finish(t)
            self.last_progress = float(t)
            return False
        if self.stalled_now or t - self.last_progress <= self.seconds:
            return False
        self.stalls.append([self.last_progress, None])
        self.stalled_at = float(t)
        self.position = np.array(q, dtype=float)
        self.progress = max(self.best)
        self.reason = None
        return True

    def at_goal(self, t: float) -> None:
        """The robot is at its goal at ``t`` (s): a stall that lasts ends, and the time counts
        as progress, to the end of the path. A robot that leaves its goal again is watched
        from then on: pushed back, it progresses only by holding the goal as its target."""
        self.finish(t)
        self.last_progress = float(t)
        self.best[0] = max(self.best[0], float(self.path.arc_length[-1]))

    def explain(self, reason: str) -> None:
        """Keep ``reason`` for the stall that just began."""
        self.reason = str(reason)

    def finish(self, t: float) -> None:
        """End a stall that lasts, at ``t`` (s): progress or the goal."""
        if self.stalled_now:
            self.stalls[-1][1] = float(t)

    def close(self, t: float) -> None:
        """The run ends at ``t`` (s): note whether a stall lasts, and end it there."""
        self.lasting = self.stalled_now
        self.finish(t)

    def summary(self) -> dict:
        """``stalled`` (a stall lasts at the end of the run: ``close``), ``stall_time_s``,
        ``stall_position`` (d list), ``stall_reason`` (the latest stall's), ``stall_count`` and
        ``stalled_s`` (every stall's length, summed)."""
        if not self.stalls:
            return {
                "stalled": False, "stall_time_s": None, "stall_position": None,
                "stall_reason": None, "stall_count": 0, "stalled_s": 0.0,
            }  # fmt: skip
        lasting = self.stalled_now if self.lasting is None else self.lasting
        end = max(self.stalled_at, self.stalls[-1][1] or self.stalled_at)
        return {
            "stalled": bool(lasting),
            "stall_time_s": self.stalled_at,
            "stall_position": [float(v) for v in self.position],
            "stall_reason": self.reason,
            "stall_count": len(self.stalls),
            "stalled_s": float(sum((b if b is not None else end) - a for a, b in self.stalls)),
        }


def observe(goal: GoalWatch, detector: StallDetector, t: float, q, distance: float, candidate):
    """One monitor step of a robot at ``t`` (s), configuration ``q`` (d,), ``distance`` (m)
    from its goal: update its ``GoalWatch`` and, away from the goal, its ``StallDetector`` with
    ``candidate()`` (the free candidate its selector holds, −1: none; called only then).
    Returns ``(at_goal, stall_began)``: the caller explains a stall that began."""
    if goal.update(t, distance):
        detector.at_goal(t)
        return True, False
    if not detector.enabled:
        return False, False
    return False, detector.update(t, q, candidate())


def _binding_limit(region, x_lin, targets) -> str:
    """``"the limit on NAME"``: the bound of ``region`` (``core.obstacle.region.RegionObstacle``)
    with the least standardised margin over ``targets`` (k, d) and the tabulated times."""
    z_hi, z_lo = region.margins(x_lin, targets)
    least = np.minimum(z_hi.min(axis=(0, 1)), z_lo.min(axis=(0, 1)))  # (r,)
    return f"the limit on {region.names[int(np.argmin(least))]}"


def stall_reason(setup, x_hat, world, progress: float, ahead: float = STALL_LOOKAHEAD) -> str:
    """Why the targets ahead were refused: what covers the path candidates with arc length in
    ``(progress, progress + ahead]`` m, under the estimate ``x_hat`` (n,) and ``world``
    (``core.selection.policy.World``: its primitives, ``obstacles[i]``; its moving obstacles,
    tracked obstacles and peers, by their names, ``robot NAME`` for a peer) with the setup's policy
    and its split of p (docs/method.md §4-§5, §9), and the input limit's control obstacle. Names
    the one that covers every target, else how many each covers (saying when the limits'
    region is among them), else the one that comes closest (the least Mahalanobis distance of
    a primitive, the largest risk of a moving one)."""
    path, robot, policy = setup.path, setup.robot, setup.policy
    ahead_idx = np.flatnonzero(
        (path.arc_length > progress + 1e-9) & (path.arc_length <= progress + ahead)
    )
    if ahead_idx.size == 0:
        ahead_idx = np.array([path.candidates.shape[0] - 1])
    targets = path.candidates[ahead_idx]
    cell = robot.cell_at(x_hat)
    x_lin = robot.linear_coordinates(x_hat)
    static = policy.obstacle(cell, world)
    # (name, targets it alone puts inside (k,), closeness: lower is closer), by kind.
    names = static_names(setup.scenario, len(world.primitives))
    parts = _static_blockers(static, x_lin, targets, names) + _moving_blockers(
        static, world, x_lin, targets, policy.p
    )
    if policy.limits is not None:
        region = policy.region_obstacle(cell)
        inside = region.contains(x_lin, targets)
        parts.append((_binding_limit(region, x_lin, targets), inside, np.inf))
    k = targets.shape[0]
    within = f"every target ahead within {ahead:g} m"
    if not parts:
        return f"no obstacle comes near the {k} targets ahead within {ahead:g} m"
    inside = np.any([covered for _, covered, _ in parts], axis=0)
    if static.obstacles:
        inside |= static.contains(x_lin, targets)
    best = max(parts, key=lambda part: int(part[1].sum()))
    if inside.all() and best[1].all():
        if best[0].startswith("the limit on "):
            return f"{best[0]} rules out {within}"
        return f"the LQG-Obstacle of {best[0]} covers {within}"
    counts = sorted(
        ((int(c.sum()), name) for name, c, _ in parts if c.any()), key=lambda item: -item[0]
    )
    if counts:
        detail = ", ".join(f"{name} covers {n}" for n, name in counts)
    else:
        detail = f"{min(parts, key=lambda part: part[2])[0]} comes closest"
    if inside.all():
        limited = any(name.startswith("the limit on ") and c.any() for name, c, _ in parts)
        what = "the LQG-Obstacle and the limits cover" if limited else "the LQG-Obstacle covers"
        return f"{what} {within}; {detail}"
    return f"{int(inside.sum())} of {k} targets ahead within {ahead:g} m are inside; {detail}"


def static_names(scenario, count: int) -> list[str]:
    """The names of a world's ``count`` static primitives: ``obstacles[i]``, ``i`` the entry
    of the scenario file (its moving obstacles, named so too, skipped); the primitive's own
    index when the world holds other primitives than the file's static ones."""
    moving = {int(m.index) for m in getattr(scenario, "moving", ())}
    files = [i for i in range(count + len(moving)) if i not in moving]
    if len(getattr(scenario, "obstacles", ())) != count:
        files = list(range(count))
    return [f"obstacles[{i}]" for i in files[:count]]


def _static_blockers(static, x_lin, targets, names) -> list:
    """``stall_reason``'s parts for the primitives of ``static`` near ``targets``: per
    primitive, ``(names[i], the targets it alone puts inside, its least Mahalanobis distance
    less the obstacle's radius)``, nearest first."""
    near = nearby_primitives(static, x_lin, targets) if static.obstacles else []
    if len(near) == 0:
        return []
    sub = static.with_obstacles([static.workspace_obstacles[i] for i in near])
    dist = sub.mahalanobis_distances(sub.means(x_lin, targets))  # (S, J, k)
    alone = dist.min(axis=1) < static.radius  # (S, k): the ellipsoid test, per primitive
    closest = dist.reshape(dist.shape[0], -1).min(axis=1) - static.radius
    order = np.argsort(closest, kind="stable")
    return [(names[int(near[s])], alone[s], float(closest[s])) for s in order]


def _moving_blockers(static, world, x_lin, targets, p: float) -> list:
    """``stall_reason``'s parts for the moving obstacles of ``world`` (a ``MovingBalls``
    batch, the peers, ball by ball): ``(name, the targets its test at its share of p puts
    inside, 1 − its largest risk)`` (``core.moving_world.moving_world``, as the policy splits
    p)."""
    if not world.moving:
        return []
    singles = []
    for m in world.moving:
        singles.extend(m.members() if isinstance(m, MovingBalls) else [m])
    combined = moving_world(static, singles, now=world.time, p=p)
    # moving_world orders its tests the known obstacles first, then the uncertain ones.
    ordered = [m for m in singles if not m.uncertain] + [m for m in singles if m.uncertain]
    x_ext = extend_estimate(x_lin)
    parts = []
    for m, test in zip(ordered, combined.moving, strict=True):
        risk = float(np.max(test.risk(x_ext, targets)))
        parts.append((moving_name(m.name), test.contains(x_ext, targets), 1.0 - risk))
    return parts


def moving_name(name: str) -> str:
    """How ``stall_reason`` names a moving obstacle: its own name (``obstacles[i]`` for a
    scenario's known motion, ``robot NAME`` for a peer), a tracked one's track
    (``track_obstacle_<i>``, ``diagram``) as ``obstacles[i] (tracked)``."""
    prefix = "track_obstacle_"
    if name.startswith(prefix) and name[len(prefix) :].isdigit():
        return f"obstacles[{name[len(prefix) :]}] (tracked)"
    return name


def peer_stall_reason(setup, x_hat, world) -> str:
    """Why an MPC peer stopped progressing: the primitive nearest the estimated position
    ``x_hat`` (n,) among ``world``'s, and its clearance (m, the robot's radius taken off)."""
    q = setup.robot.configuration(np.asarray(x_hat, dtype=float))
    if not world.primitives:
        return f"{setup.method}: no progress along the path, and no obstacle in the world"
    dist = [float(prim.signed_distance(q[None])[0]) for prim in world.primitives]
    i = int(np.argmin(dist))
    clear = dist[i] - setup.robot.radius
    return (
        f"{setup.method}: no progress along the path; obstacles[{i}] is nearest, "
        f"{clear:.2f} m clear of the estimated position"
    )


def _time_mean(times: np.ndarray, values: np.ndarray) -> float:
    """Time-weighted mean of a logged signal (the integrator's steps are uneven)."""
    if values.size == 0:
        return float("inf")
    if values.size == 1 or times[-1] <= times[0]:
        return float(values[0])
    return float(np.trapezoid(values, times) / (times[-1] - times[0]))


def summarise(scenario, seed, times, positions, clearance, status, *, leave=None) -> dict:
    """The run summary of ``lqgobs run --summary`` (docs/cli.md lists the fields);
    ``positions`` (N, d) the robot's configurations at ``times`` (N,); ``leave`` (m; None: the
    goal tolerance): the distance beyond which the robot has left its goal
    (``goal_hold_radius``), reported as ``goal_hold_radius_m``. ``reached_goal``: at the goal
    at the end of the run, for its last ``GOAL_HOLD_S`` s (``final_arrival``), then
    ``time_to_goal_s`` the start of that final stay (else None); ``first_arrival_s``: when the
    robot first came within ``goal_tolerance`` (s; None if never), ``left_goal_count``: how
    many times it left its goal after arriving (``goal_departures``);
    ``final_distance_to_goal_m`` (m).
    ``selector_ms_median`` and ``selector_ms_p95`` are the control cycle's times (ms): the
    selector's, or an MPC peer's whole cycle (``docs/method.md`` §10)."""
    ms = status[:, STATUS_FIELDS.index("compute_ms")] if status.size else np.zeros(0)
    cycles = int(status[-1, 3]) if status.size else 0
    blocked = int(status[-1, 4]) if status.size else 0
    min_clear = float(np.min(clearance)) if clearance.size else float("inf")
    distances = np.linalg.norm(np.asarray(positions) - scenario.goal, axis=1)
    tolerance = scenario.goal_tolerance
    leave = float(tolerance) if leave is None else max(float(leave), float(tolerance))
    reached_at = final_arrival(times, distances, tolerance, leave=leave)
    inside = np.flatnonzero(distances <= tolerance)
    return {
        "scenario": scenario.name,
        "seed": int(seed),
        "p": scenario.p,
        "bound": scenario.bound,
        "noise_scale": scenario.noise_scale,
        "reached_goal": reached_at is not None,
        "collided": bool(min_clear < 0.0),
        "min_clearance_m": min_clear,
        "mean_clearance_m": _time_mean(times, clearance),
        "time_to_goal_s": None if reached_at is None else float(reached_at),
        "simulated_s": float(times[-1]) if times.size else 0.0,
        "final_distance_to_goal_m": float(distances[-1]),
        "first_arrival_s": float(times[inside[0]]) if inside.size else None,
        "left_goal_count": goal_departures(distances, tolerance, leave),
        "goal_hold_radius_m": leave,
        "cycles": cycles,
        "blocked_cycles": blocked,
        "selector_ms_median": float(np.median(ms)) if ms.size else None,
        "selector_ms_p95": float(np.percentile(ms, 95)) if ms.size else None,
    }


def summary_json(summary: dict) -> str:
    """The summary as strict, pretty JSON text (no NaN or Infinity: null where no value)."""
    return to_strict_json(summary)
