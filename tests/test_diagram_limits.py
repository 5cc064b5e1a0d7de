"""The plant saturates at the robot's limits (asymmetric for the quadrotor's thrust), the
estimator reads the applied input, the selector gets the limits, and the summary's limit
figures agree with a recomputation from the logs."""

import numpy as np
import pytest
from conftest import wires, with_default_limits
from pydrake.common import RandomGenerator
from pydrake.common.eigen_geometry import AngleAxis
from pydrake.math import RotationMatrix
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource, LogVectorOutput

from lqgobs_drake.diagram import build_diagram
from lqgobs_drake.scenario import scenario_from_dict
from lqgobs_drake.simulate import limits_summary
from lqgobs_drake.systems.saturation import (
    InputLimitMonitor,
    add_input_saturation,
    input_limit_metrics,
)


def test_saturation_clips_asymmetric_bounds_and_the_monitor_counts_cycles():
    lower, upper = np.array([0.0, -1.0, -np.inf]), np.array([9.8, 1.0, 10.0])
    builder = DiagramBuilder()
    command = np.array([-3.0, 0.5, 12.0])
    src = builder.AddNamedSystem("command", ConstantVectorSource(command))
    sat = add_input_saturation(builder, size=3, lower=lower, upper=upper, name="sat")
    mon = builder.AddNamedSystem(
        "mon", InputLimitMonitor(size=3, period=0.1, lower=lower, upper=upper, offset=0.05)
    )
    builder.Connect(src.get_output_port(), sat.GetInputPort("u"))
    builder.Connect(src.get_output_port(), mon.GetInputPort("u"))
    log = LogVectorOutput(sat.GetOutputPort("u"), builder, 0.1)
    diagram = builder.Build()
    sim = Simulator(diagram)
    sim.AdvanceTo(1.0)
    ctx = sim.get_context()
    # each component clipped to its own side: 0 ≤ thrust, the middle one untouched, no floor
    applied = sat.GetOutputPort("u").Eval(sat.GetMyContextFromRoot(ctx))
    np.testing.assert_array_equal(applied, [0.0, 0.5, 10.0])
    np.testing.assert_array_equal(log.FindLog(ctx).data()[:, -1], [0.0, 0.5, 10.0])
    # samples at 0.05, 0.15, ..., 0.95 s: 10 cycles, every one beyond the bounds
    got = mon.metrics(mon.GetMyContextFromRoot(ctx))
    assert got == {
        "max_input": 12.0,
        "input_over_limit_fraction": 1.0,
        "input_over_limit_cycles": 10,
    }
    rows = np.array([[-3.0, 0.5, 12.0], [1.0, 0.0, -50.0], [9.8, 1.0, 10.0], [0.0, 1.1, 0.0]])
    assert input_limit_metrics(rows, lower=lower, upper=upper) == {
        "max_input": 50.0,
        "input_over_limit_fraction": 0.5,
        "input_over_limit_cycles": 2,
    }


def test_quadrotor_plant_and_estimator_get_the_saturated_input():
    diagram, setup = build_diagram(with_default_limits("3-window"), warm=False)
    wired = wires(diagram)
    for dst in (("plant", "u"), ("estimator", "u")):
        assert wired[dst] == ("input_saturation", "u")
    assert wired[("input_saturation", "u")] == ("controller", "u")
    assert wired[("input_limit_monitor", "u")] == ("controller", "u")
    assert setup.policy.limits is setup.robot.limits is not None
    sat = diagram.GetSubsystemByName("input_saturation")
    ctx = sat.CreateDefaultContext()
    port = sat.GetInputPort("u")
    f_max = 2 * 0.5 * 9.8
    for command, expected in (
        ([10.0, -10.0, 0.5, -5.0], [4.0, -4.0, 0.5, 0.0]),  # a negative force: none
        ([0.0, 0.0, 0.0, 20.0], [0.0, 0.0, 0.0, f_max]),
    ):
        port.FixValue(ctx, np.array(command))
        np.testing.assert_allclose(sat.GetOutputPort("u").Eval(ctx), expected, atol=1e-15)


def test_limits_off_leave_the_plant_unsaturated():
    data = {
        "name": "free",
        "robot": {"type": "planar", "radius": 0.1, "limits": "off"},
        "start": [0, 0],
        "path": [[0, 0], [3, 0]],
        "obstacles": [],
    }
    diagram, setup = build_diagram(scenario_from_dict(data), warm=False)
    names = {s.get_name() for s in diagram.GetSystems()}
    assert "input_saturation" not in names and "input_limit_monitor" not in names
    assert wires(diagram)[("plant", "u")] == ("controller", "u")
    assert setup.robot.limits is None and setup.policy.limits is None


def _simulate(scenario, seconds: float, seed: int = 0, **options):
    diagram, setup = build_diagram(scenario, **options)
    sim = Simulator(diagram)
    ctx = sim.get_mutable_context()
    diagram.SetRandomContext(ctx, RandomGenerator(seed))
    sim.AdvanceTo(seconds)
    logs = {}
    for name in ("state_log", "u_command_log"):
        log = diagram.GetSubsystemByName(name).FindLog(ctx)
        logs[name] = (log.sample_times().copy(), log.data().T.copy())
    return diagram, setup, ctx, logs


def _mid_cycle_rows(times, period: float, end: float) -> np.ndarray:
    """Log rows at the monitor's sample times (k + 1/2) period (the last row at each)."""
    rows = []
    for k in range(int(end / period + 1e-9)):
        t = (k + 0.5) * period
        if t > end:
            break
        hits = np.flatnonzero(np.abs(times - t) < 1e-9)
        assert hits.size, f"no log sample at {t} s"
        rows.append(hits[-1])
    return np.array(rows)


def test_planar_monitor_and_summary_match_the_logs():
    # l-corridor's first seconds command beyond 3 m/s² (the first target is far ahead)
    scenario = with_default_limits("l-corridor")
    diagram, setup, ctx, logs = _simulate(scenario, 3.0, fixed_target=scenario.goal)
    times, u = logs["u_command_log"]
    st_times, states = logs["state_log"]
    np.testing.assert_array_equal(times, st_times)  # logged at the same instants
    summary = limits_summary(diagram, ctx, setup, states)
    rows = _mid_cycle_rows(times, 1 / 30, 3.0)
    over = np.any(np.abs(u[rows]) > 3.0, axis=1)
    assert summary["limits"] is True
    assert over.sum() > 0  # the test sees saturated cycles (a far target, held fixed)
    assert summary["input_over_limit_cycles"] == int(over.sum())
    assert summary["input_over_limit_fraction"] == pytest.approx(over.mean(), abs=1e-15)
    assert summary["max_input"] == pytest.approx(np.abs(u[rows]).max(), abs=1e-12)
    assert summary["max_acceleration"] == pytest.approx(np.abs(u).max(), abs=1e-12)
    assert summary["max_applied_acceleration"] == pytest.approx(3.0, abs=1e-12)
    speed = np.linalg.norm(states[:, 2:4], axis=1)
    assert summary["max_speed_mps"] == pytest.approx(speed.max(), abs=1e-12)
    assert summary["max_axis_speed_mps"] == pytest.approx(np.abs(states[:, 2:4]).max(), abs=1e-12)


@pytest.mark.slow
def test_quadrotor_summary_matches_the_logs():
    scenario = with_default_limits("s-maze")
    diagram, setup, ctx, logs = _simulate(scenario, 2.0)
    _, u = logs["u_command_log"]
    _, states = logs["state_log"]
    summary = limits_summary(diagram, ctx, setup, states)
    tilt = []
    for r in states[:, 6:9]:
        theta = np.linalg.norm(r)
        R = RotationMatrix(AngleAxis(theta, r / theta)).matrix() if theta > 0 else np.eye(3)
        tilt.append(np.arccos(np.clip(R[2, 2], -1, 1)))
    assert summary["max_tilt_rad"] == pytest.approx(max(tilt), abs=1e-12)
    assert summary["max_commanded_body_rate"] == pytest.approx(np.abs(u[:, :3]).max(), abs=1e-12)
    assert summary["min_commanded_thrust"] == pytest.approx(u[:, 3].min(), abs=1e-12)
    f_max = 2 * 0.5 * 9.8
    assert summary["min_applied_thrust"] == pytest.approx(max(0.0, u[:, 3].min()), abs=1e-12)
    assert summary["max_applied_thrust"] == pytest.approx(min(f_max, u[:, 3].max()), abs=1e-12)
    assert summary["max_body_rate"] == pytest.approx(np.abs(states[:, 9:12]).max(), abs=1e-12)
    assert summary["min_rotor_force"] == pytest.approx(states[:, 12].min(), abs=1e-12)
    speed = np.linalg.norm(states[:, 3:6], axis=1).max()
    assert summary["max_speed_mps"] == pytest.approx(speed, abs=1e-12)
    # the rotor force follows the saturated command: it never exceeds f_max by more than its
    # noise (0.1 N/s/√Hz held 5 ms: 1.4 N/s per sample, ~0.05 N over a 40 1/s lag)
    assert states[:, 12].max() <= f_max + 0.05
