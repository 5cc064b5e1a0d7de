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
from .core.selection import nearby_primitives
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
    method: str = "lqg-obstacles",
    mpc=None,
    memo=None,
    keep_freed_memory: bool = False,
) -> RunResult:
    """Simulate ``scenario`` with noise seeded by ``seed``; optionally record to HTML.

    ``record``: path of a self-contained Meshcat HTML file (a Meshcat is started if none is
    given). ``simulated_noise_scale`` simulates with another noise scale than the one the loop
    is designed for (see ``build_diagram``). ``stop_at_goal`` ends the run one second after
    the robot first comes within ``goal_tolerance`` of the goal. ``duration`` overrides the
    scenario's (s). ``progress``: an optional tqdm-like bar, advanced in simulated seconds.
    ``faults``: an optional ``faults.FaultPlan`` injected into the diagram (planar or quadrotor).
    ``prediction_period``: seconds between the predictions drawn into the recording (None:
    none; see ``visualization.meshcat.draw_run``). ``robot``: a prebuilt robot model of the
    scenario (shares its caches between runs; see ``diagram.build_diagram``);
    ``wrap_policy``: wraps the selector's policy (``diagram.build_diagram``). ``method``
    (``"lqg-obstacles"``, ``"cc-mpc"``, ``"mpc"``) and ``mpc`` (``peers.factory.MpcOptions``):
    the controller in the diagram's one controller slot (``diagram.build_diagram``); the
    summary is the same for every method (``summarise``), with ``method`` and
    ``infeasible_cycles``. ``memo``: the selector's ``core.policy.PolicyMemo``, shared between
    runs of this scenario with one ``robot`` (``diagram.build_diagram``; one robot only).

    ``stall_seconds``: a run *stalls* when, before reaching the goal, its progress along the
    guiding path (the arc length of the path point nearest the robot, or of the free candidate
    it chose) has not grown by more than ``STALL_PROGRESS_TOLERANCE`` for this long (None: never).
    With ``stop_at_goal`` (the run ends once its outcome is known) a stalled run ends there,
    which saves the time, and the memory of the logs, of a long ``duration`` spent parked;
    without it the run goes on and only the first stall is reported. The summary's ``stalled``,
    ``stall_time_s``, ``stall_position`` and ``stall_reason`` (``stall_reason``) describe it.

    ``keep_freed_memory``: first set the C allocator to keep freed memory
    (``allocator.keep_freed_memory``: the selector's cycles then reuse it instead of taking
    new pages from the kernel). Off by default: the setting holds for the whole process and
    for every later allocation in it, a choice for the application (``lqgobs`` makes it),
    not for a library call.
    """
    if keep_freed_memory:
        allocator.keep_freed_memory()
    duration = scenario.duration if duration is None else float(duration)
    if len(scenario.robots) > 1:
        return _run_team(
            scenario, seed=seed, duration=duration, stop_at_goal=stop_at_goal,
            simulated_noise_scale=simulated_noise_scale, progress=progress, robot=robot,
            stall_seconds=stall_seconds, record=record, meshcat=meshcat, unsupported={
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
            stall_seconds=stall_seconds, progress=progress, record=record, meshcat=meshcat,
            prediction_period=prediction_period,
        )  # fmt: skip
    finally:
        release_caches(diagram)


def _simulate(
    scenario, diagram, setup, *, seed, duration, stop_at_goal, stall_seconds, progress,
    record, meshcat, prediction_period,
) -> RunResult:  # fmt: skip
    """Simulate one robot's built ``diagram`` (``build_diagram``'s ``setup``) for
    ``run_scenario``, which releases its caches afterwards; the options are its own."""
    simulator, reached_at, stall = _advance(
        scenario, diagram, setup, seed=seed, duration=duration, stop_at_goal=stop_at_goal,
        stall_seconds=stall_seconds, progress=progress, recording=record is not None,
    )  # fmt: skip
    context = simulator.get_mutable_context()
    result = _result(scenario, seed, diagram, context, setup, reached_at, stall, stop_at_goal)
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


def _advance(
    scenario, diagram, setup, *, seed, duration, stop_at_goal, stall_seconds, progress, recording
):
    """Seed and run the simulator of ``diagram`` to ``duration`` (s), ended early one second
    after the goal or at a stall (``stop_at_goal``); returns ``(simulator, reached_at,
    stall)``: the ``Simulator`` (which owns the root context), ``[t]`` of the first arrival
    (``[None]`` if none) and the ``StallDetector``."""
    simulator = Simulator(diagram)
    context = simulator.get_mutable_context()
    diagram.SetRandomContext(context, RandomGenerator(int(seed)))
    plant = setup.subsystem(diagram, "plant")
    plant_context = plant.GetMyContextFromRoot(context)
    configuration = setup.robot.configuration
    goal = scenario.goal
    reached_at = [None]
    stall = StallDetector(setup.path, stall_seconds)
    status_port = diagram.GetOutputPort(setup.prefix + "status") if stall.enabled else None

    def monitor(root_context):
        x = plant_context.get_continuous_state_vector().CopyToVector()
        t = root_context.get_time()
        if progress is not None and t - progress.n >= 0.1:
            progress.update(t - progress.n)
        q = configuration(x)
        if reached_at[0] is None and np.linalg.norm(q - goal) <= scenario.goal_tolerance:
            reached_at[0] = t
        if stop_at_goal and reached_at[0] is not None and t >= reached_at[0] + 1.0:
            return EventStatus.ReachedTermination(diagram, "goal reached")
        if reached_at[0] is None and stall.enabled and stall.stalled_at is None:
            status = status_port.Eval(root_context)
            if stall.update(t, q, int(status[1]) if status[0] == 0 else -1) and stop_at_goal:
                return EventStatus.ReachedTermination(diagram, "stalled")
        return EventStatus.Succeeded()

    simulator.set_monitor(monitor)
    if setup.visualizer is not None and recording:
        setup.visualizer.StartRecording(set_transforms_while_recording=False)
    simulator.Initialize()
    simulator.AdvanceTo(duration)
    return simulator, reached_at, stall


def _result(scenario, seed, diagram, context, setup, reached_at, stall, stop_at_goal):
    """The ``RunResult`` of a finished simulation: its logs, the cycle status and the summary
    (``summarise``, the method's and faults' counts, the input limit's and the stall's)."""
    configuration = setup.robot.configuration
    times, states = _log(diagram, context, setup.prefix + "state_log")
    _, x_hat = _log(diagram, context, setup.prefix + "x_hat_log")
    _, clearance = _log(diagram, context, setup.prefix + "clearance_log")
    cycle_times, targets = _log(diagram, context, setup.prefix + "target_log")
    selector = setup.subsystem(diagram, setup.cycle_system)
    # The status logger publishes at each cycle time just before that cycle's update, so it
    # holds each cycle's predecessor; the final state completes the record.
    status = _cycle_status(diagram, context, setup.prefix)
    positions = configuration(states)
    summary = summarise(scenario, seed, times, positions, clearance[:, 0], status, reached_at[0])
    summary.update(method=setup.method, infeasible_cycles=infeasible_cycles(status))
    summary.update(fault_counts(diagram, context, status, selector.period, prefix=setup.prefix))
    summary.update(input_limit_summary(diagram, context, setup.prefix))
    if stall.stalled_at is not None and stop_at_goal:
        # The run ended at the stall: the world the selector saw then.
        query = selector.GetInputPort("geometry_query")
        world = selector.reader.read(query.Eval(selector.GetMyContextFromRoot(context)))
    else:
        world = setup.world  # a static world's (a moving one's is only approximated)
    summary.update(stall.summary(setup, times, x_hat, world))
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
    cycle (``systems.saturation.InputLimitMonitor``), for a robot with an input limit; {}
    without one."""
    name = f"{prefix}input_limit_monitor"
    if not diagram.HasSubsystemNamed(name):
        return {}
    monitor = diagram.GetSubsystemByName(name)
    return monitor.metrics(monitor.GetMyContextFromRoot(context))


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
    stall_seconds, record, meshcat, unsupported,
) -> RunResult:  # fmt: skip
    """``run_scenario`` for several robots (``team``): every robot's loop in one diagram; the
    run ends (with ``stop_at_goal``) one second after every robot has reached its goal, or
    after ``stall_seconds`` in which no robot short of its goal moved along its path (a
    standstill of the team: a robot that waits for another is not stalled while that one
    moves). Each robot's summary still reports its own first stall (``StallDetector``).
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
    watches = [_Watch(diagram, context, m, stall_seconds) for m in team.members]
    done_at = [None]

    def monitor(root_context):
        t = root_context.get_time()
        if progress is not None and t - progress.n >= 0.1:
            progress.update(t - progress.n)
        for w in watches:
            w.update(root_context, t)
        if done_at[0] is None and _team_done(watches, t, stall_seconds):
            done_at[0] = t
        if stop_at_goal and done_at[0] is not None and t >= done_at[0] + 1.0:
            return EventStatus.ReachedTermination(diagram, "every robot done")
        return EventStatus.Succeeded()

    simulator.set_monitor(monitor)
    if team.visualizer is not None and record is not None:
        team.visualizer.StartRecording(set_transforms_while_recording=False)
    simulator.Initialize()
    simulator.AdvanceTo(duration)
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


def _team_done(watches, t: float, stall_seconds) -> bool:
    """Whether a team run's outcome is known at ``t``: every robot at its goal, or none of
    those short of it moved along its path for ``stall_seconds`` (None: never) since the last
    robot's movement or arrival."""
    if all(w.reached_at is not None for w in watches):
        return True
    if stall_seconds is None:
        return False
    last = max(w.last_progress for w in watches)
    return t - last > float(stall_seconds)


class _Watch:
    """One robot of a team run: its goal time, when it last moved along its path (by more
    than ``STALL_PROGRESS_TOLERANCE`` of arc length, either way: a robot that backs off for
    another is active) and its stall detector, updated by the monitor."""

    def __init__(self, diagram, context, setup, stall_seconds):
        self.setup = setup
        plant = setup.subsystem(diagram, "plant")
        self.plant_context = plant.GetMyContextFromRoot(context)
        self.stall = StallDetector(setup.path, stall_seconds)
        self.status_port = diagram.GetOutputPort(setup.prefix + "status")
        self.reached_at = None
        self.moved_from = None  # arc length (m) at the last movement along the path
        self.last_progress = 0.0

    def update(self, root_context, t) -> None:
        """Update at time ``t`` (s)."""
        scenario = self.setup.scenario
        if self.reached_at is not None:
            return
        x = self.plant_context.get_continuous_state_vector().CopyToVector()
        q = self.setup.robot.configuration(x)
        if np.linalg.norm(q - scenario.goal) <= scenario.goal_tolerance:
            self.reached_at = self.last_progress = t
            return
        if not self.stall.enabled:
            return  # movement only matters to the stall cut-off
        arc = path_arc_length(self.setup.path, q)
        status = self.status_port.Eval(root_context)
        index = int(status[1]) if status[0] == 0 else -1
        # A robot that holds its goal as target is arriving (its stationary spread may keep it
        # just outside the goal tolerance for a while), as StallDetector counts it.
        holding_goal = index == self.setup.path.candidates.shape[0] - 1
        moved = self.moved_from is None or abs(arc - self.moved_from) > STALL_PROGRESS_TOLERANCE
        if holding_goal or moved:
            self.moved_from, self.last_progress = arc, t
        if self.stall.stalled_at is None:
            self.stall.update(t, q, index)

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
            setup.scenario, seed, times, positions, clearance[:, 0], status, self.reached_at
        )
        selector = setup.subsystem(diagram, "selector")
        summary.update(fault_counts(diagram, context, status, selector.period, prefix=prefix))
        summary.update(input_limit_summary(diagram, context, prefix))
        summary.update(self.stall.summary(setup, times, x_hat, setup.world))
        summary["robot"] = setup.scenario.robot_names[0]
        return RunResult(
            setup.scenario, int(seed), times, states, x_hat, clearance[:, 0], cycle_times,
            targets, status, summary, positions, setup.method,
        )  # fmt: skip


#: Per-robot fields of a team summary's ``robots`` entries (beside ``name``).
ROBOT_FIELDS = (
    "reached_goal", "collided", "min_clearance_m", "time_to_goal_s", "blocked_cycles",
    "stalled", "max_input", "input_over_limit_fraction",
)  # fmt: skip


def team_summary(scenario, seed, members) -> dict:
    """The summary of a team run from its ``members`` (one ``RunResult`` each): the one-robot
    fields over the team (``reached_goal``: every robot; ``collided``: any collision, with an
    obstacle or between robots; ``min_clearance_m``: to the obstacles; ``time_to_goal_s``: the
    last robot's; counts summed; cycle times over every robot's cycles), and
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
    if status.size == 0 or status.shape[1] < len(MPC_STATUS_FIELDS):
        return 0
    return int(status[-1, MPC_STATUS_FIELDS.index("infeasible_cycles")])


def path_arc_length(path, q) -> float:
    """Arc length (m) along ``path`` (a ``GuidingPath``) of its point nearest ``q`` (d,)."""
    return path.nearest_arc_length(q)


class StallDetector:
    """Watches one run's progress along its guiding path (see ``run_scenario``).

    ``update(t, q, index)`` with the time (s), the robot's configuration (d,) and the free
    candidate the selector holds (−1: none) returns True once the run has stalled: no growth
    of more than ``STALL_PROGRESS_TOLERANCE`` m in either progress measure for ``seconds``.
    A robot that holds the goal itself as its target is arriving, not stalled: its noise may
    keep it outside the goal tolerance for a while, but nothing blocks it.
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

    @property
    def enabled(self) -> bool:
        return self.seconds is not None

    def update(self, t: float, q, index: int) -> bool:
        if self.stalled_at is not None:
            return True
        if index == self.path.candidates.shape[0] - 1:
            self.last_progress = t
            return False
        arcs = (
            path_arc_length(self.path, q),
            float(self.path.arc_length[index]) if index >= 0 else -np.inf,
        )
        for k, arc in enumerate(arcs):
            if arc > self.best[k] + STALL_PROGRESS_TOLERANCE or (
                self.best[k] == -np.inf and arc > -np.inf
            ):
                self.best[k] = arc
                self.last_progress = t
        if t - self.last_progress > self.seconds:
            self.stalled_at = float(t)
            self.position = np.array(q, dtype=float)
            self.progress = max(self.best)
            return True
        return False

    def summary(self, setup, times, x_hat, world) -> dict:
        """``stalled``, ``stall_time_s``, ``stall_position`` (d list) and ``stall_reason``."""
        if self.stalled_at is None:
            return {
                "stalled": False, "stall_time_s": None, "stall_position": None,
                "stall_reason": None,
            }  # fmt: skip
        k = min(int(np.searchsorted(times, self.stalled_at)), len(times) - 1)
        return {
            "stalled": True,
            "stall_time_s": self.stalled_at,
            "stall_position": [float(v) for v in self.position],
            "stall_reason": (
                stall_reason(setup, x_hat[k], world, self.progress)
                if setup.mpc_settings is None
                else peer_stall_reason(setup, x_hat[k], world)
            ),
        }


def stall_reason(setup, x_hat, world, progress: float, ahead: float = STALL_LOOKAHEAD) -> str:
    """Why the targets ahead were refused: the primitive with the largest risk (the least
    Mahalanobis distance, over the tabulated times) for the path candidates with arc length in
    ``(progress, progress + ahead]`` m, under the estimate ``x_hat`` (n,) and ``world``
    (``core.policy.World``) with the setup's policy (docs/method.md §4-§5)."""
    path, robot = setup.path, setup.robot
    ahead_idx = np.flatnonzero(
        (path.arc_length > progress + 1e-9) & (path.arc_length <= progress + ahead)
    )
    if ahead_idx.size == 0:
        ahead_idx = np.array([path.candidates.shape[0] - 1])
    targets = path.candidates[ahead_idx]
    cell = robot.cell_at(x_hat)
    obstacle = setup.policy.obstacle(cell, world)
    x_lin = robot.linear_coordinates(x_hat)
    near = nearby_primitives(obstacle, x_lin, targets) if obstacle.obstacles else []
    if len(near) == 0:
        return f"no obstacle comes near the {targets.shape[0]} targets ahead within {ahead:g} m"
    inside = obstacle.contains(x_lin, targets)
    sub = obstacle.with_obstacles([obstacle.workspace_obstacles[i] for i in near])
    dist = sub.mahalanobis_distances(sub.means(x_lin, targets))  # (S, J, k)
    # Per primitive and target: does it alone put the target inside (the ellipsoid test)?
    alone = dist.min(axis=1) < obstacle.radius  # (S, k)
    s = int(np.argmin(dist.reshape(dist.shape[0], -1).min(axis=1)))
    name = f"obstacles[{int(near[s])}]"
    within = f"every target ahead within {ahead:g} m"
    if inside.all() and alone[s].all():
        return f"the LQG-Obstacle of {name} covers {within}"
    if inside.all():
        return f"the LQG-Obstacle covers {within}; {name} comes closest"
    return (
        f"{int(inside.sum())} of {inside.size} targets ahead within {ahead:g} m are inside; "
        f"{name} comes closest"
    )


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


def summarise(scenario, seed, times, positions, clearance, status, reached_at) -> dict:
    """The run summary of ``lqgobs run --summary`` (see the README for the fields);
    ``positions`` (N, d) the robot's configurations at ``times`` (N,). ``selector_ms_median``
    and ``selector_ms_p95`` are the control cycle's times (ms): the selector's, or an MPC
    peer's whole cycle (``docs/method.md`` §10)."""
    ms = status[:, STATUS_FIELDS.index("compute_ms")] if status.size else np.zeros(0)
    cycles = int(status[-1, 3]) if status.size else 0
    blocked = int(status[-1, 4]) if status.size else 0
    min_clear = float(np.min(clearance)) if clearance.size else float("inf")
    final_pos = positions[-1]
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
        "final_distance_to_goal_m": float(np.linalg.norm(final_pos - scenario.goal)),
        "cycles": cycles,
        "blocked_cycles": blocked,
        "selector_ms_median": float(np.median(ms)) if ms.size else None,
        "selector_ms_p95": float(np.percentile(ms, 95)) if ms.size else None,
    }


def summary_json(summary: dict) -> str:
    """The summary as strict, pretty JSON text (no NaN or Infinity: null where no value)."""
    return to_strict_json(summary)
