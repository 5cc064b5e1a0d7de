"""Faults injected through the quadrotor diagram: dropped camera frames, NaN and
outlier readings (rejected per sensor group by the χ² gate), selector overruns. Each run
checks Drake's ground-truth clearance, the fault counts against the injected numbers, the
estimate's error during and after the fault, and (for moderate faults) the goal."""

import numpy as np
import pytest
from pydrake.common import RandomGenerator
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource

from lqgobs_drake import LQGObsError, load_scenario
from lqgobs_drake.analysis.sweep import sweep, sweep_statistics
from lqgobs_drake.diagram import build_diagram
from lqgobs_drake.faults import FaultPlan, SensorFault
from lqgobs_drake.robots.quadrotor.model import (
    DEFAULT_GROUP_OUTLIERS,
    SENSOR_GROUPS,
    QuadrotorRobot,
)
from lqgobs_drake.simulate import run_scenario
from lqgobs_drake.systems.estimators import SteadyStateDiscreteKalmanFilter
from lqgobs_drake.systems.faults import SensorFaultInjector

NUM_SENSOR_GROUPS = len(SENSOR_GROUPS)

FRAME = 1.0 / 30.0
SEED = 1


def _frames(start, stop):
    """Camera frames k Δ (the estimator's instants) with start ≤ k Δ < stop."""
    k = np.arange(0, int(stop / FRAME) + 2)
    return int(np.count_nonzero((k * FRAME >= start) & (k * FRAME < stop)))


@pytest.fixture(scope="module")
def s_maze():
    return load_scenario("s-maze")


@pytest.fixture(scope="module")
def three_window():
    return load_scenario("3-window")


@pytest.fixture(scope="module")
def s_maze_robot(s_maze):
    """One robot model for the module's s-maze runs: its linearisation cells are built once
    and are the same for every run (a sweep shares a model among its runs the same way)."""
    return s_maze.robot_model()


@pytest.fixture(scope="module")
def three_window_robot(three_window):
    return three_window.robot_model()


def _position_error(result):
    return np.linalg.norm(result.x_hat[:, :3] - result.states[:, :3], axis=1)


def _check_safe(result):
    s = result.summary
    assert not s["collided"] and s["min_clearance_m"] > 0.0, s
    assert np.all(result.clearance > 0.0)
    assert np.all(np.isfinite(result.x_hat)) and np.all(np.isfinite(result.targets))


def _check_error_bounded(result, stop, *, during=0.15, after=0.1):
    err = _position_error(result)
    assert err.max() < during, err.max()
    late = result.times > stop + 1.0
    assert err[late].max() < after, err[late].max()


def _estimator_ports(scenario, plan, until, robot=None):
    """Simulate ``scenario`` with ``plan`` to ``until`` s; the estimator's fault outputs."""
    diagram, _ = build_diagram(scenario, faults=plan, robot=robot)
    sim = Simulator(diagram)
    ctx = sim.get_mutable_context()
    diagram.SetRandomContext(ctx, RandomGenerator(SEED))
    sim.AdvanceTo(until)
    est = diagram.GetSubsystemByName("estimator")
    est_ctx = est.GetMyContextFromRoot(ctx)
    return {
        name: est.GetOutputPort(name).Eval(est_ctx).copy()
        for name in ("rejected_by_group", "degraded", "dropped_frames", "rejected_measurements")
    }


def test_injector_applies_its_faults_per_sensor_group():
    builder = DiagramBuilder()
    src = builder.AddSystem(ConstantVectorSource(np.arange(13.0)))
    inj = builder.AddSystem(
        SensorFaultInjector(
            [
                SensorFault("drop", 1.0, 2.0, sensor="camera"),
                SensorFault("outlier", 3.0, 4.0, sensor="altimeter", offset=(2.0,)),
                SensorFault("nan", 5.0, 6.0, sensor="gyro"),
            ],
            sensor_groups=SENSOR_GROUPS,
            default_outliers=DEFAULT_GROUP_OUTLIERS,
            period=FRAME,
        )
    )
    builder.Connect(src.get_output_port(), inj.GetInputPort("z"))
    ctx = builder.Build().CreateDefaultContext()
    inj_ctx = inj.GetMyContextFromRoot(ctx)
    z_of = lambda: inj.GetOutputPort("z").Eval(inj_ctx)  # noqa: E731
    avail_of = lambda: inj.GetOutputPort("available").Eval(inj_ctx)  # noqa: E731
    ctx.SetTime(0.5)
    np.testing.assert_array_equal(z_of(), np.arange(13.0))
    np.testing.assert_array_equal(avail_of(), np.ones(NUM_SENSOR_GROUPS))
    ctx.SetTime(1.5)  # the camera's frame is missing: no value, and flagged as missing
    assert np.all(np.isnan(z_of()[:3])) and np.all(np.isfinite(z_of()[3:]))
    np.testing.assert_array_equal(avail_of(), [0, 1, 1, 1, 1])
    ctx.SetTime(3.5)
    np.testing.assert_array_equal(z_of(), np.arange(13.0) + np.eye(13)[12] * 2.0)
    ctx.SetTime(5.5)
    assert np.all(np.isnan(z_of()[9:12])) and np.all(np.isfinite(z_of()[:9]))
    np.testing.assert_array_equal(avail_of(), np.ones(NUM_SENSOR_GROUPS))
    with pytest.raises(LQGObsError, match="3 entries"):
        SensorFaultInjector(
            [SensorFault("outlier", 0, 1, sensor="camera", offset=(1,))],
            sensor_groups=SENSOR_GROUPS,
            default_outliers=DEFAULT_GROUP_OUTLIERS,
            period=1,
        )


def test_a_fault_on_a_sensor_group_the_robot_lacks_is_refused_naming_its_groups():
    plan = FaultPlan(sensor_faults=(SensorFault("nan", 1.0, 2.0, sensor="lidar"),))
    with pytest.raises(LQGObsError, match="sensor groups are.*camera"):
        build_diagram(load_scenario("s-maze"), faults=plan)
    with pytest.raises(LQGObsError, match="sensor groups are.*position"):
        build_diagram(load_scenario("l-corridor"), faults=plan)


@pytest.mark.parametrize("available", [False, True])
def test_a_missing_or_zero_frame_is_a_prediction_not_a_zero_measurement(available):
    # The estimator alone, at hover with the hover input: its prediction stays at hover. A
    # zero reading (z = 0: the camera "sees" the robot at the image centre, far off) is
    # either flagged missing (a drop) or rejected by the gate; neither moves the estimate.
    robot = QuadrotorRobot(radius=0.3)
    x0 = robot.initial_state([5.0, 2.5, 1.5])
    builder = DiagramBuilder()
    est = builder.AddSystem(SteadyStateDiscreteKalmanFilter(robot, x0))
    for port, value in (
        ("z", np.zeros(13)),
        ("u", robot.params.hover_input()),
        ("linearization", np.asarray(robot.cell_key(x0), dtype=float)),
        ("available", np.full(NUM_SENSOR_GROUPS, float(available))),
    ):
        src = builder.AddSystem(ConstantVectorSource(value))
        builder.Connect(src.get_output_port(), est.GetInputPort(port))
    diagram = builder.Build()
    sim = Simulator(diagram)
    sim.AdvanceTo(0.49)  # frames 0, 1, …, 14
    ctx = est.GetMyContextFromRoot(sim.get_context())
    np.testing.assert_allclose(est.GetOutputPort("x_hat").Eval(ctx), x0, atol=1e-9)
    assert est.GetOutputPort("degraded").Eval(ctx)[0] == 1.0
    assert est.GetOutputPort("dropped_frames").Eval(ctx)[0] == (0 if available else 15)
    assert est.GetOutputPort("rejected_measurements").Eval(ctx)[0] == (15 if available else 0)
    # Without any reading the covariance grows: the position's std well above nominal.
    P = est.GetOutputPort("covariance").Eval(ctx).reshape(13, 13)
    nominal = robot.cell_at(x0).extra.kalman.P_plus
    assert np.all(np.diag(P)[:3] > 4 * np.diag(nominal)[:3])


def test_dropped_frames_burst_is_counted_and_safe(s_maze, s_maze_robot):
    # 0.5 s without any frame (t = 1.01–1.51 s, in the S-corridor): 15 prediction-only frames.
    start, stop = 1.01, 1.51
    plan = FaultPlan(sensor_faults=(SensorFault("drop", start, stop),))
    result = run_scenario(s_maze, seed=SEED, faults=plan, robot=s_maze_robot)
    s = result.summary
    n = _frames(start, stop)
    assert n == 15
    assert s["dropped_frames"] == n and s["injected_fault_samples"] == n
    assert s["rejected_samples"] == 0
    _check_safe(result)
    _check_error_bounded(result, stop)
    assert s["reached_goal"], s


def test_camera_only_drop_keeps_the_imu_updates(three_window, three_window_robot):
    # 1 s of missing camera frames while the IMU, magnetometer and altimeter still update.
    start, stop = 2.01, 3.01
    plan = FaultPlan(sensor_faults=(SensorFault("drop", start, stop, sensor="camera"),))
    result = run_scenario(three_window, seed=SEED, faults=plan, robot=three_window_robot)
    s = result.summary
    assert s["dropped_frames"] == s["injected_fault_samples"] == _frames(start, stop) == 30
    assert s["rejected_samples"] == 0
    _check_safe(result)
    _check_error_bounded(result, stop)
    assert s["reached_goal"], s


def test_nan_camera_is_rejected_per_group_and_the_filter_recovers(s_maze, s_maze_robot):
    start, stop = 1.01, 1.51
    plan = FaultPlan(sensor_faults=(SensorFault("nan", start, stop, sensor="camera"),))
    result = run_scenario(s_maze, seed=SEED, faults=plan, robot=s_maze_robot)
    s = result.summary
    n = _frames(start, stop)
    assert s["rejected_samples"] == s["injected_fault_samples"] == n
    assert s["dropped_frames"] == 0
    _check_safe(result)
    _check_error_bounded(result, stop)
    assert s["reached_goal"], s
    # Only the camera group was rejected, and 2 s after the fault the filter is nominal
    # again (P⁺ within 1 % of the cell's steady state: measured 1.3 s in this flight).
    ports = _estimator_ports(s_maze, plan, stop + 2.0, s_maze_robot)
    np.testing.assert_array_equal(ports["rejected_by_group"], [n, 0, 0, 0, 0])
    assert ports["degraded"][0] == 0.0


def test_outliers_are_rejected_by_the_gate(three_window, three_window_robot):
    # 1 s of camera readings ~100 σ off (the default offset): every one fails the χ² gate.
    start, stop = 2.01, 3.01
    plan = FaultPlan(sensor_faults=(SensorFault("outlier", start, stop, sensor="camera"),))
    result = run_scenario(three_window, seed=SEED, faults=plan, robot=three_window_robot)
    s = result.summary
    assert s["rejected_samples"] == s["injected_fault_samples"] == _frames(start, stop)
    assert s["dropped_frames"] == 0
    _check_safe(result)
    _check_error_bounded(result, stop)
    assert s["reached_goal"], s


def test_long_outage_blocks_the_selector_and_stays_safe(s_maze, s_maze_robot):
    # 2 s without frames: the selector certifies targets for the growing covariance, so the
    # path ahead is blocked for a while (the robot holds), and nothing collides.
    start, stop = 1.01, 3.01
    plan = FaultPlan(sensor_faults=(SensorFault("drop", start, stop),))
    result = run_scenario(s_maze, seed=SEED, faults=plan, robot=s_maze_robot)
    s = result.summary
    assert s["dropped_frames"] == s["injected_fault_samples"] == _frames(start, stop) == 60
    assert s["blocked_cycles"] > 0
    _check_safe(result)
    _check_error_bounded(result, stop, during=0.6)


def test_selector_overruns_are_counted_held_and_safe(s_maze, s_maze_robot):
    # Cycles 30–59 (t = 1.0–2.0 s, the corridor) take 40 ms > 33.3 ms: results discarded.
    cycles = tuple(range(30, 60))
    plan = FaultPlan(overrun_cycles=cycles, overrun_delay_s=0.04)
    result = run_scenario(s_maze, seed=SEED, faults=plan, robot=s_maze_robot)
    s = result.summary
    assert s["overrun_cycles"] >= len(cycles)  # the injected (and any real one, on a busy CI)
    assert np.all(result.status[30:60, 2] > 1e3 * FRAME)
    np.testing.assert_array_equal(result.targets[31:61], np.repeat(result.targets[30:31], 30, 0))
    assert s["rejected_samples"] == s["dropped_frames"] == s["injected_fault_samples"] == 0
    _check_safe(result)
    assert s["reached_goal"], s


@pytest.mark.parametrize("name", ["s-maze", "3-window"])
def test_reduced_sweep_is_safe_and_fault_free(name):
    # Two seeds: no collision, the goal, no false alarm of the gate. The 1,000-seed sweeps
    # (tests/test_sweep_results.py) give the rates.
    rows = sweep(load_scenario(name), seeds=2, progress=False)
    stats = sweep_statistics(rows)
    assert stats["collisions"] == 0 and stats["goal_rate"] == 1.0, stats
    assert stats["min_clearance_m"]["min"] > 0.0
    assert stats["faults"]["rejected_samples"] == 0
    assert all(r["dropped_frames"] == 0 for r in rows)
