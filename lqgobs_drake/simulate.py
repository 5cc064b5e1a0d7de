"""Run a scenario's diagram and summarise it (the numbers behind ``lqgobs run``)."""

from __future__ import annotations

import os
from dataclasses import dataclass

import numpy as np
from pydrake.common import RandomGenerator
from pydrake.geometry import Meshcat
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import EventStatus

from .diagram import build_diagram
from .faults import fault_counts
from .files import to_strict_json, write_text_atomically
from .scenario import Scenario
from .systems.selector import STATUS_FIELDS
from .visualization.meshcat import draw_run


@dataclass
class RunResult:
    """One simulated run: logs as arrays and the summary dict.

    ``times`` (N,) s and ``states`` (N, n) at every integrator step, ``x_hat`` (N, n),
    ``clearance`` (N,) m from Drake's geometry queries, ``cycle_times`` (K,),
    ``targets`` (K, d), ``status`` (K, ``len(STATUS_FIELDS)``) per selector cycle;
    ``positions`` (N, d) the robot's configurations (``RobotModel.configuration``).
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
    ``wrap_policy``: wraps the selector's policy (``diagram.build_diagram``).
    """
    duration = scenario.duration if duration is None else float(duration)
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
    )
    simulator = Simulator(diagram)
    context = simulator.get_mutable_context()
    diagram.SetRandomContext(context, RandomGenerator(int(seed)))
    plant = setup.subsystem(diagram, "plant")
    plant_context = plant.GetMyContextFromRoot(context)
    configuration = setup.robot.configuration
    goal = scenario.goal
    reached_at = [None]

    def monitor(root_context):
        x = plant_context.get_continuous_state_vector().CopyToVector()
        t = root_context.get_time()
        if progress is not None and t - progress.n >= 0.1:
            progress.update(t - progress.n)
        if (
            reached_at[0] is None
            and np.linalg.norm(configuration(x) - goal) <= scenario.goal_tolerance
        ):
            reached_at[0] = t
        if stop_at_goal and reached_at[0] is not None and t >= reached_at[0] + 1.0:
            return EventStatus.ReachedTermination(diagram, "goal reached")
        return EventStatus.Succeeded()

    simulator.set_monitor(monitor)
    if setup.visualizer is not None and record is not None:
        setup.visualizer.StartRecording(set_transforms_while_recording=False)
    simulator.Initialize()
    simulator.AdvanceTo(duration)
    times, states = _log(diagram, context, setup.prefix + "state_log")
    _, x_hat = _log(diagram, context, setup.prefix + "x_hat_log")
    _, clearance = _log(diagram, context, setup.prefix + "clearance_log")
    cycle_times, targets = _log(diagram, context, setup.prefix + "target_log")
    _, status_log = _log(diagram, context, setup.prefix + "status_log")
    selector = setup.subsystem(diagram, "selector")
    final_status = diagram.GetOutputPort(setup.prefix + "status").Eval(context)
    # The status logger publishes at each cycle time just before that cycle's update, so it
    # holds each cycle's predecessor; append the final state to complete the record.
    status = np.vstack([status_log, final_status[None]])
    status = status[status[:, 3] > 0]
    _, first = np.unique(status[:, 3], return_index=True)
    status = status[first]
    positions = configuration(states)
    summary = summarise(scenario, seed, times, positions, clearance[:, 0], status, reached_at[0])
    summary.update(fault_counts(diagram, context, status, selector.period, prefix=setup.prefix))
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
    )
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
    return result


def _time_mean(times: np.ndarray, values: np.ndarray) -> float:
    """Time-weighted mean of a logged signal (the integrator's steps are uneven)."""
    if values.size == 0:
        return float("inf")
    if values.size == 1 or times[-1] <= times[0]:
        return float(values[0])
    return float(np.trapezoid(values, times) / (times[-1] - times[0]))


def summarise(scenario, seed, times, positions, clearance, status, reached_at) -> dict:
    """The run summary of ``lqgobs run --summary`` (see the README for the fields);
    ``positions`` (N, d) the robot's configurations at ``times`` (N,)."""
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
