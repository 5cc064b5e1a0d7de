"""The controller served over LCM against a diagram playing the robot, on one memq:// LCM."""

from __future__ import annotations

import json

import numpy as np
import pytest
from pydrake.lcm import DrakeLcm
from scipy.linalg import expm

from lqgobs_drake.cli import main
from lqgobs_drake.errors import LQGObsError
from lqgobs_drake.files import to_strict_json
from lqgobs_drake.hardware import (
    SIGNAL_TYPE,
    LcmChannels,
    LoopTiming,
    build_lcm_controller,
    build_lcm_hardware,
    run_in_process,
    status_fields,
)
from lqgobs_drake.scenario import load_scenario


def box_clearance(points, center, size, radius):
    """Signed distance (m) of discs of ``radius`` at ``points`` (w, 2) to an axis-aligned
    box: the closed form max(|p − c| − h, 0) outside, max(|p − c| − h) inside."""
    q = np.abs(points - center) - np.asarray(size) / 2
    outside = np.linalg.norm(np.maximum(q, 0.0), axis=1)
    inside = np.minimum(q.max(axis=1), 0.0)
    return outside + inside - radius


def min_clearance(scenario, positions) -> float:
    for obs in scenario.obstacles:  # every l-corridor wall is axis-aligned
        assert np.allclose(obs.rotation, np.eye(2))
    return min(
        box_clearance(positions, o.center, o.size, scenario.robot_radius).min()
        for o in scenario.obstacles
    )


class StatusRecorder:
    """Every status message on ``channel``, decoded: (timestamp s, {coord: value})."""

    def __init__(self, lcm, channel):
        self.messages = []
        lcm.Subscribe(channel, self._handle)

    def _handle(self, data):
        msg = SIGNAL_TYPE.decode(data)
        self.messages.append((msg.timestamp * 1e-6, dict(zip(msg.coord, msg.val, strict=True))))


def state_log(hardware, simulator):
    diagram, handles = hardware
    log = diagram.GetSubsystemByName(handles.state_log).FindLog(simulator.get_context())
    return log.sample_times(), log.data()


def test_served_controller_reaches_the_goal_over_memq():
    scenario = load_scenario("l-corridor")
    lcm = DrakeLcm("memq://")
    controller = build_lcm_controller(scenario, lcm=lcm, realtime_rate=0.0)
    hardware = build_lcm_hardware(scenario, lcm=lcm)
    status = StatusRecorder(lcm, controller[1].channels.status)
    c_sim, h_sim = run_in_process(controller, hardware, duration=15.0, seed=3)
    t, x = state_log(hardware, h_sim)
    distance = np.linalg.norm(x[:2].T - scenario.goal, axis=1)
    # The package's own simulation of this scenario (within the robot's speed and acceleration
    # limits) reaches the goal in about 13.3 s.
    assert distance.min() < scenario.goal_tolerance
    assert min_clearance(scenario, x[:2].T) > 0.0
    timing = controller[1].timing.summary()
    # One measurement every 5 ms from t = 0 to 15 s; each answered by a command.
    assert timing["measurements_received"] == 3001
    assert timing["latency_samples"] + timing["measurements_skipped"] >= 2990
    # The status channel: every 0.1 s from t = 0 (the one of t = 15 s still queued: no step
    # handled it), its entries named, the watchdog clear, the latency figures ordered.
    stamps = [ts for ts, _ in status.messages]
    assert np.allclose(stamps, np.arange(150) * 0.1)
    _, last = status.messages[-1]
    assert list(last) == list(status_fields(2))
    assert last["watchdog_tripped"] == 0.0 and last["watchdog_trips"] == 0.0
    assert 0.0 < last["latency_median_ms"] <= last["latency_p99_ms"]
    assert last["deadline_misses"] == -1.0  # not in real time: no schedule
    text = to_strict_json(timing)
    json.loads(text, parse_constant=lambda c: pytest.fail(f"non-strict JSON token {c}"))


def test_watchdog_stops_the_robot_when_measurements_stop():
    """Measurements relayed until t_cut, then cut: the watchdog trips one timeout later and
    the robot, braked to the estimate at the trip, comes to rest there; without the
    watchdog (a timeout longer than the run) it does not."""
    scenario = load_scenario("l-corridor")
    t_cut, timeout, end = 2.0, 0.2, 4.0
    finals = {}
    for name, limit in (("watchdog", timeout), ("none", 100.0)):
        lcm = DrakeLcm("memq://")
        raw = LcmChannels(measurement="RAW_MEASUREMENT")
        controller = build_lcm_controller(scenario, lcm=lcm, realtime_rate=0.0, watchdog=limit)
        hardware = build_lcm_hardware(scenario, lcm=lcm, channels=raw, noise_scale=0.0)
        clock = {"t": 0.0}
        measurement = controller[1].channels.measurement

        def relay(data, lcm=lcm, clock=clock, measurement=measurement):
            if clock["t"] < t_cut:
                lcm.Publish(measurement, data)

        lcm.Subscribe(raw.measurement, relay)
        status = StatusRecorder(lcm, controller[1].channels.status)
        _, h_sim = run_in_process(
            controller, hardware, duration=end, hook=lambda t, clock=clock: clock.update(t=t)
        )
        t, x = state_log(hardware, h_sim)
        finals[name] = (t, x, status.messages)
    t, x, messages = finals["watchdog"]
    tripped = [(ts, m) for ts, m in messages if m["watchdog_tripped"] == 1.0]
    assert all(m["watchdog_tripped"] == 0.0 for ts, m in messages if 0.3 < ts < t_cut + timeout)
    t_trip, first = tripped[0]
    # Tripped at the first status after the timeout (status every 0.1 s, sampled every 5 ms).
    assert t_cut + timeout <= t_trip <= t_cut + timeout + 0.1 + 0.01
    assert all(m["watchdog_tripped"] == 1.0 for ts, m in messages if ts >= t_trip)
    stop = np.array([first["stop_target_0"], first["stop_target_1"]])
    # Noise-free robot: the estimate is the true position up to the filter's transient and one
    # period's travel; the trip happened within (timeout, timeout + 5 ms] after the cut.
    i_trip = np.searchsorted(t, t_cut + timeout)
    assert np.linalg.norm(stop - x[:2, i_trip]) < 0.05
    speed_at_cut = np.linalg.norm(x[2:, np.searchsorted(t, t_cut)])
    assert speed_at_cut > 0.5
    # Oracle: with exact dead reckoning the loop after the trip is the LQG law's closed loop
    # ẋ = (A − B L) x + B E c_stop from the true state at the trip, in closed form (expm).
    # Tolerance 0.05 m and m/s: the trip instant is known to one 5 ms period and the command
    # reaches the plant one period late; at ~2 m/s each is about 1 cm.
    model = controller[1].model
    loop = model.cell_at(x[:, 0]).closed_loop
    L, E, _, _ = model.controller_gains()
    A, B = loop.model.A, loop.model.B
    t_trip_exact = t_cut + timeout + 0.005
    j = np.searchsorted(t, t_trip_exact)
    Acl = A - B @ L
    x_eq = -np.linalg.solve(Acl, B @ E @ stop)
    predicted = expm(Acl * (t[-1] - t[j])) @ (x[:, j] - x_eq) + x_eq
    assert np.allclose(x_eq[:2], stop, atol=1e-9)  # the law holds the robot at the stop target
    assert np.max(np.abs(x[:, -1] - predicted)) < 0.05
    assert np.linalg.norm(x[2:, -1]) < 0.5 * speed_at_cut
    assert min_clearance(scenario, x[:2].T) > 0.0
    _, x_none, _ = finals["none"]
    assert np.linalg.norm(x_none[:2, -1] - stop) > 0.5 or np.linalg.norm(x_none[2:, -1]) > 0.5


def test_loop_timing_against_a_scripted_clock():
    now = {"t": 0.0}
    timing = LoopTiming(deadline=0.005, realtime_rate=1.0, clock=lambda: now["t"])
    # Measurements at wall 0, 10, 20 ms; commands 3, 14, 21 ms later, the second one late.
    latencies = [0.003, 0.004, 0.001]
    for i, lat in enumerate(latencies):
        now["t"] = 0.01 * i
        timing.on_measurement(1000 * i)
        now["t"] += lat
        timing.on_command(1000 * i, sim_time=0.01 * i)
    now["t"] = 0.05  # scheduled at 0.003 + 0.03: 17 ms late, a miss
    timing.on_command(2000, sim_time=0.03)
    s = timing.summary()
    assert s["latency_samples"] == 3
    assert s["latency_median_ms"] == pytest.approx(3.0)
    assert s["latency_p99_ms"] == pytest.approx(np.quantile([3.0, 4.0, 1.0], 0.99))
    assert s["deadline_misses"] == 1
    assert s["worst_lateness_ms"] == pytest.approx(17.0)
    with pytest.raises(LQGObsError, match="deadline"):
        LoopTiming(deadline=0.0, realtime_rate=1.0)


def test_cli_serve_without_a_robot_trips_the_watchdog(tmp_path):
    out = tmp_path / "serve.json"
    code = main(
        ["serve", "l-corridor", "--lcm-url", "memq://", "--duration", "0.4", "--watchdog",
         "0.1", "--status-json", str(out)]
    )  # fmt: skip
    assert code == 0
    summary = json.loads(
        out.read_text(), parse_constant=lambda c: pytest.fail(f"non-strict JSON token {c}")
    )
    assert summary["measurements_received"] == 0
    assert summary["watchdog_tripped"] is True and summary["watchdog_trips"] == 1
    assert summary["commands_published"] == 81  # every 5 ms from t = 0 to 0.4 s
    assert summary["latency_median_ms"] is None


@pytest.mark.parametrize(
    ("flags", "message"),
    [
        (["--lcm-url", "bogus"], "--lcm-url"),
        (["--lcm-url", "memq://", "--watchdog", "0"], "--watchdog"),
        (["--lcm-url", "memq://", "--duration", "-1"], "--duration"),
    ],
)
def test_cli_serve_rejects_bad_flags(flags, message, capsys):
    assert main(["serve", "l-corridor", *flags]) == 2
    assert message in capsys.readouterr().err


def test_moving_obstacle_is_posed_from_the_obstacles_channel():
    """The selector's world has the walker where the last obstacles message put it (its
    scenario position before any message), predicted at its known velocity from now."""
    from pydrake.systems.analysis import Simulator

    from lqgobs_drake.hardware.messages import make_signal

    scenario = load_scenario("crossing")
    lcm = DrakeLcm("memq://")
    diagram, handles = build_lcm_controller(scenario, lcm=lcm, realtime_rate=0.0)
    simulator = Simulator(diagram)
    simulator.Initialize()
    selector = diagram.GetSubsystemByName("selector")
    scene_graph = diagram.GetSubsystemByName("scene_graph")

    def world():
        ctx = scene_graph.GetMyContextFromRoot(simulator.get_context())
        query = scene_graph.get_query_output_port().Eval(ctx)
        return selector.reader.read(query, simulator.get_context().get_time())

    first = world()
    assert len(first.primitives) == len(scenario.obstacles)
    (walker,) = first.moving
    assert np.array_equal(walker.shape.center, scenario.moving[0].position(0.0))
    lcm.Publish(handles.channels.obstacles, make_signal([4.0, 0.5], ["x0", "y0"], 1).encode())
    simulator.AdvanceTo(0.02)
    (walker,) = world().moving
    assert np.array_equal(walker.shape.center, [4.0, 0.5])
    assert walker.shape.radius == pytest.approx(0.25)
    assert np.array_equal(walker.velocity, [0.0, 1.4]) and walker.epoch == pytest.approx(0.02)
    # Predicted from the pose at the message: 1.4 m/s north for 0.5 s.
    assert np.allclose(walker.position(0.52), [4.0, 1.2])


@pytest.mark.slow
def test_served_quadrotor_flies_3_window_over_memq():
    """The relinearised quadrotor (frame-based filter) through the three windows to the goal."""
    scenario = load_scenario("3-window")
    lcm = DrakeLcm("memq://")
    controller = build_lcm_controller(scenario, lcm=lcm, realtime_rate=0.0)
    hardware = build_lcm_hardware(scenario, lcm=lcm)
    assert hardware[1].measurement_period == pytest.approx(1.0 / 30.0)
    c_sim, h_sim = run_in_process(controller, hardware, duration=11.0, seed=1)
    t, x = state_log(hardware, h_sim)
    positions = x[:3].T
    assert np.linalg.norm(positions - scenario.goal, axis=1).min() < scenario.goal_tolerance
    for obs in scenario.obstacles:
        assert np.allclose(obs.rotation, np.eye(3))
    clearance = min(
        box_clearance(positions, o.center, o.size, scenario.robot_radius).min()
        for o in scenario.obstacles
    )
    assert clearance > 0.0
    watchdog = controller[0].GetSubsystemByName("measurement_watchdog")
    w = watchdog.GetOutputPort("watchdog").Eval(watchdog.GetMyContextFromRoot(c_sim.get_context()))
    assert w[2] == 0.0  # never tripped: a frame every 1/30 s
    # Every frame reached the filter in time: none dropped, and none gated out (the gate's
    # false-alarm rate is 1e-9 per group and frame: a rejection would be a frame-old reading).
    estimator = controller[0].GetSubsystemByName("estimator")
    e_ctx = estimator.GetMyContextFromRoot(c_sim.get_context())
    assert estimator.GetOutputPort("dropped_frames").Eval(e_ctx)[0] == 0.0
    assert estimator.GetOutputPort("rejected_measurements").Eval(e_ctx)[0] == 0.0


def _cut_frames_run(limits: str, lag: int, t_cut: float = 2.0):
    """3-window, noise-free robot, frames cut at ``t_cut`` s, 5 s in all: the hardware's true
    (t, x), the watchdog's output and the estimate at the end, and the true speed at the cut."""
    from conftest import with_limits

    scenario = with_limits("3-window", limits)
    lcm = DrakeLcm("memq://")
    raw = LcmChannels(measurement="RAW_MEASUREMENT")
    controller = build_lcm_controller(scenario, lcm=lcm, realtime_rate=0.0, command_lag=lag)
    hardware = build_lcm_hardware(scenario, lcm=lcm, channels=raw, noise_scale=0.0)
    clock = {"t": 0.0}
    measurement = controller[1].channels.measurement

    def relay(data):
        if clock["t"] < t_cut:
            lcm.Publish(measurement, data)

    lcm.Subscribe(raw.measurement, relay)
    c_sim, h_sim = run_in_process(
        controller, hardware, duration=5.0, hook=lambda t: clock.update(t=t)
    )
    t, x = state_log(hardware, h_sim)
    c_ctx = c_sim.get_context()
    watchdog = controller[0].GetSubsystemByName("measurement_watchdog")
    w = watchdog.GetOutputPort("watchdog").Eval(watchdog.GetMyContextFromRoot(c_ctx))
    estimator = controller[0].GetSubsystemByName("estimator")
    x_hat = estimator.GetOutputPort("x_hat").Eval(estimator.GetMyContextFromRoot(c_ctx))
    speed_at_cut = np.linalg.norm(x[3:6, np.searchsorted(t, t_cut)])
    return x, w, x_hat, speed_at_cut


@pytest.mark.slow
@pytest.mark.parametrize(("limits", "lag"), [("off", 1), ("on", 1), ("on", 0)])
def test_watchdog_holds_the_quadrotor_where_its_measurements_stopped(limits, lag):
    """3-window, noise-free robot, frames cut at 2 s: the watchdog trips 0.2 s later, the
    frame filter predicts through the missing frames, and the quadrotor brakes to the stop
    target (the estimate's position at the trip).

    Without measurements the filter integrates the held commands, which reach the in-process
    robot one 5 ms period late (``run_in_process``; docs/hardware.md, "Command lag"). Told
    that lag, the robot comes to rest within 0.2 m of the stop target and below 0.15 m/s
    2.8 s after the cut, with the limits on or off (estimate 0.11 m from the truth and truth
    0.11-0.12 m/s seen: the hover-linear filter's own error over the outage). Not told it,
    with the limits on the braking commands sit on the body-rate bounds, the lag biases the
    attitude estimate by about 0.01 rad, which no measurement corrects, and the truth drifts
    on at more than 0.2 m/s (0.32 m/s seen).
    What holds in every case: the estimate comes to rest at the stop target, and the robot
    has braked from above 1 m/s."""
    x, w, x_hat, speed_at_cut = _cut_frames_run(limits, lag)
    assert w[0] == 1.0 and w[2] == 1.0
    stop = w[3:6]
    assert speed_at_cut > 1.0
    # The loop settles on its own estimate: 2.8 s after the trip, within 0.05 m of the stop
    # target, and 0.1 m/s (the attitude loop still rings after braking from above 1 m/s:
    # 0.05-0.07 m/s seen at 5 s).
    assert np.linalg.norm(x_hat[:3] - stop) < 0.05 and np.linalg.norm(x_hat[3:6]) < 0.1
    if lag == 1:
        assert np.linalg.norm(x[:3, -1] - stop) < 0.2
        assert np.linalg.norm(x[3:6, -1]) < 0.15
    else:
        assert 0.2 < np.linalg.norm(x[3:6, -1]) < 0.5 * speed_at_cut


def test_applied_command_is_held_and_delayed_by_whole_periods():
    """``AppliedCommand``: sampled every period from t = 0, held, and ``lag`` samples late;
    ū before the robot has a command that old (a ramp input, read at mid-period)."""
    from pydrake.systems.analysis import Simulator
    from pydrake.systems.framework import DiagramBuilder
    from pydrake.systems.primitives import ConstantVectorSource, Integrator

    from lqgobs_drake.hardware.applied import AppliedCommand

    period, initial = 0.01, np.array([9.0, -1.0])
    for lag in (0, 1, 3):
        builder = DiagramBuilder()
        slope = builder.AddSystem(ConstantVectorSource(np.array([1.0, 2.0])))
        ramp = builder.AddSystem(Integrator(2))  # u(t) = (t, 2 t)
        builder.Connect(slope.get_output_port(), ramp.get_input_port())
        applied = builder.AddSystem(AppliedCommand(period, lag, initial))
        builder.Connect(ramp.get_output_port(), applied.GetInputPort("u"))
        diagram = builder.Build()
        sim = Simulator(diagram)
        for k in range(8):
            sim.AdvanceTo((k + 0.5) * period)
            ctx = applied.GetMyContextFromRoot(sim.get_context())
            out = applied.GetOutputPort("applied").Eval(ctx)
            sample = k - lag  # the sample taken at (k - lag) periods
            expected = initial if sample < 0 else sample * period * np.array([1.0, 2.0])
            np.testing.assert_allclose(out, expected, rtol=0, atol=1e-12)


@pytest.mark.parametrize("bad", [-1, 1.5, True, "2"])
def test_a_command_lag_that_is_not_whole_periods_is_refused(bad):
    from lqgobs_drake.hardware.applied import check_lag

    with pytest.raises(LQGObsError, match="--command-lag"):
        check_lag(bad)


@pytest.mark.slow
def test_served_controller_passes_the_walker_posed_over_lcm():
    """crossing: the robot side publishes the walker's true position, the controller predicts
    it at its known velocity from each pose; the robot reaches the goal clear of the walls
    and of the walker (its true disc along its true motion)."""
    scenario = load_scenario("crossing")
    lcm = DrakeLcm("memq://")
    controller = build_lcm_controller(scenario, lcm=lcm, realtime_rate=0.0)
    hardware = build_lcm_hardware(scenario, lcm=lcm)
    # 16 s: within its speed limit the robot waits for the walker and arrives after 10 s.
    _, h_sim = run_in_process(controller, hardware, duration=16.0, seed=0)
    t, x = state_log(hardware, h_sim)
    positions = x[:2].T
    assert np.linalg.norm(positions - scenario.goal, axis=1).min() < scenario.goal_tolerance
    assert min_clearance(scenario, positions) > 0.0
    walker = scenario.moving[0]
    gap = np.linalg.norm(positions - walker.position(t), axis=1)
    assert (gap - walker.shape.radius - scenario.robot_radius).min() > 0.0
