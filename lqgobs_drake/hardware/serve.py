"""The LQG-Obstacle controller of a scenario served over LCM, with a measurement watchdog.

``build_lcm_controller`` builds the controller's half of the loop (docs/method.md §1 and §5):
the robot model's estimator (``hardware.plant.add_robot_part``), the selector
(``systems.selector``) over the scenario's obstacles in the controller's own SceneGraph
(``scene.register_obstacles``, ``scene.ObstacleReader``) and the LQG law
(``systems.linear.linear_controller``), fed by the measurement channel and publishing the
command and status channels (docs/hardware.md).

Watchdog. ``MeasurementWatchdog`` samples the newest measurement message every command
period. When none has arrived for more than ``timeout`` s (counted from t = 0 before the
first), it *trips*: the law's target becomes the configuration of the estimate at the
instant of the trip (held, not following the estimate), and the estimator is fed its own
predicted measurement H x̂, so that it dead-reckons with the commanded input instead of
being pulled back to the stale reading (it does so already once a measurement is
``MEASUREMENT_HOLD_PERIODS`` command periods old, before the trip). The LQR law then brakes
the robot to rest at the place where the measurements stopped; a zero input deviation
(u = ū) would leave a double integrator coasting at its speed. A fresh measurement
releases it.

``run_served`` runs the controller alone in real time (the ``lqgobs serve`` command);
``run_in_process`` steps it alternately with a second diagram (the hardware) on one LCM.
"""

from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass

import numpy as np
from pydrake.common import RandomGenerator
from pydrake.common.value import AbstractValue
from pydrake.geometry import FramePoseVector, SceneGraph
from pydrake.lcm import DrakeLcm
from pydrake.math import RigidTransform
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder, LeafSystem
from pydrake.systems.lcm import LcmInterfaceSystem, LcmPublisherSystem, LcmSubscriberSystem

from ..core.moving.moving import MovingObstacle
from ..core.selection.policy import SelectionPolicy, World
from ..core.selection.selection import GuidingPath
from ..diagram import initial_target
from ..errors import LQGObsError, ScenarioError
from ..scene import ObstacleReader, register_moving_obstacles, register_obstacles
from ..systems.linear import linear_controller
from ..systems.noise import NOISE_SAMPLE_PERIOD
from ..systems.saturation import add_input_saturation
from ..systems.selector import STATUS_FIELDS, LQGObstacleSelector
from .applied import AppliedCommand, check_lag
from .messages import (
    SIGNAL_TYPE,
    LcmChannels,
    SignalEncoder,
    coordinate_names,
    make_signal,
    signal_values,
    to_microseconds,
)
from .plant import add_robot_part
from .timing import LoopTiming

#: Default watchdog timeout (s): the measurement period is 5 ms, so 40 periods missed.
DEFAULT_WATCHDOG = 0.2
#: Command periods a measurement is held for the estimator before it dead-reckons.
MEASUREMENT_HOLD_PERIODS = 4
#: Default period (s) of the status channel.
STATUS_PERIOD = 0.1
#: ``val`` entries of the watchdog part of the status, before the stop target (d entries).
WATCHDOG_FIELDS = ("watchdog_tripped", "measurement_age_s", "watchdog_trips")
#: ``val`` entries of the timing part of the status (docs/hardware.md).
TIMING_FIELDS = (
    "measurements_received",
    "commands_published",
    "latency_median_ms",
    "latency_p99_ms",
    "deadline_misses",
)


def status_fields(dim: int) -> tuple[str, ...]:
    """The ``coord`` of the status message of a ``dim``-D robot, in ``val`` order."""
    stop = tuple(f"stop_target_{i}" for i in range(dim))
    return tuple(STATUS_FIELDS) + WATCHDOG_FIELDS + stop + TIMING_FIELDS


class MeasurementWatchdog(LeafSystem):
    """Decodes the measurement messages and stops the robot when they cease (module doc).

    Input ``"message"`` (``lcmt_drake_signal``, k values), ``"x_hat"`` (n), ``"target"``
    (d, the selector's). Outputs ``"z"`` (k: the newest measurement, straight from the input
    while fresh; with ``predict`` H (k, n), the prediction ``H x̂`` once it is stale),
    ``"available"`` (``groups`` flags: 1 while the measurement is fresh, for an estimator
    that predicts through missing readings),
    ``"stamp"`` (1: the newest measurement's timestamp in µs, −1 before the first),
    ``"target"`` (d: the selector's, or the stop target while tripped), ``"watchdog"``
    (``WATCHDOG_FIELDS`` then the stop target (d)). Sampled every ``period`` s. A
    measurement is stale ``hold`` s after its arrival; the watchdog trips ``timeout`` s after
    it (before the first measurement: after t = 0). ``configuration`` (x̂ ↦ c (dim,)) from the
    robot model; ``z0`` (k) the measurement held before the first one."""

    def __init__(self, *, z0, configuration, dim: int, num_states: int, timeout: float,
                 period: float, hold: float, predict=None, groups: int = 0):  # fmt: skip
        super().__init__()
        z0 = np.asarray(z0, dtype=float).reshape(-1)
        k, n, d = z0.size, int(num_states), int(dim)
        self.predict = None if predict is None else np.asarray(predict, dtype=float)
        self.configuration = configuration
        self.timeout = float(timeout)
        self.hold = min(float(hold), self.timeout)
        self.sizes = (k, n, d)
        # state: z (k), stamp, last arrival time, tripped, trips, stale, stop target (d)
        initial = np.concatenate([z0, [-1.0, 0.0, 0.0, 0.0, 0.0], np.zeros(d)])
        self._state = self.DeclareDiscreteState(initial)
        self.DeclareAbstractInputPort("message", AbstractValue.Make(SIGNAL_TYPE()))
        self.DeclareVectorInputPort("x_hat", n)
        self.DeclareVectorInputPort("target", d)
        self.DeclarePeriodicDiscreteUpdateEvent(period, 0.0, self._update)
        state = {self.discrete_state_ticket(self._state)}
        fresh = state | {self.input_port_ticket(self.GetInputPort("message").get_index())}
        self.DeclareVectorOutputPort(
            "z", k, lambda c, o: o.SetFromVector(self._fresh(c)[0]), prerequisites_of_calc=fresh
        )
        self.DeclareVectorOutputPort(
            "available", int(groups),
            lambda c, o: o.SetFromVector(np.full(int(groups), 1.0 - self._x(c)[k + 4])),
            prerequisites_of_calc=state,
        )  # fmt: skip
        self.DeclareVectorOutputPort(
            "stamp", 1, lambda c, o: o.SetAtIndex(0, self._fresh(c)[1]), prerequisites_of_calc=fresh
        )
        target_in = self.input_port_ticket(self.GetInputPort("target").get_index())
        self.DeclareVectorOutputPort(
            "target", d, self._calc_target, prerequisites_of_calc=state | {target_in}
        )
        self.DeclareVectorOutputPort(
            "watchdog", len(WATCHDOG_FIELDS) + d, self._calc_watchdog, prerequisites_of_calc=state
        )

    def _x(self, context) -> np.ndarray:
        return context.get_discrete_state(self._state).get_value()

    def _fresh(self, context):
        """``(z, stamp)``: the newest message's as soon as it is in the input (not only at the
        next sample), unless the measurement is stale (then the held or predicted one)."""
        k = self.sizes[0]
        x = self._x(context)
        if not x[k + 4]:
            msg = self.GetInputPort("message").Eval(context)
            z = signal_values(msg, k)
            if z is not None:
                return z, float(msg.timestamp)
        return x[:k], x[k]

    def _update(self, context, discrete_state):
        k = self.sizes[0]
        x = self._x(context).copy()
        t = context.get_time()
        msg = self.GetInputPort("message").Eval(context)
        z = signal_values(msg, k)
        if z is not None and msg.timestamp != x[k]:
            x[:k], x[k], x[k + 1] = z, msg.timestamp, t
            x[k + 2] = x[k + 4] = 0.0
        elif t - x[k + 1] > self.hold:
            x_hat = self.GetInputPort("x_hat").Eval(context)
            x[k + 4] = 1.0
            if t - x[k + 1] > self.timeout and x[k + 2] == 0.0:
                x[k + 2], x[k + 3] = 1.0, x[k + 3] + 1.0
                x[k + 5 :] = self.configuration(x_hat)
            if self.predict is not None:
                x[:k] = self.predict @ x_hat
        discrete_state.get_mutable_vector(self._state).SetFromVector(x)

    def _calc_target(self, context, output):
        k = self.sizes[0]
        x = self._x(context)
        output.SetFromVector(x[k + 5 :] if x[k + 2] else self.GetInputPort("target").Eval(context))

    def _calc_watchdog(self, context, output):
        k = self.sizes[0]
        x = self._x(context)
        age = context.get_time() - x[k + 1]
        output.SetFromVector(np.concatenate([[x[k + 2], age, x[k + 3]], x[k + 5 :]]))


class ObstaclePoseDecoder(LeafSystem):
    """Abstract input ``"message"`` (``lcmt_drake_signal``: the moving obstacles' positions,
    ``dim`` entries each, m, in the scenario's order) → abstract output ``"geometry_pose"``
    (``FramePoseVector`` of ``frame_ids``), at ``initial`` (each (dim,)) until a message of
    the right size arrives."""

    def __init__(self, frame_ids, initial, dim: int):
        super().__init__()
        self.frame_ids = list(frame_ids)
        self.dim = int(dim)
        self.initial = np.asarray(initial, dtype=float).reshape(len(self.frame_ids), self.dim)
        self.DeclareAbstractInputPort("message", AbstractValue.Make(SIGNAL_TYPE()))
        self.DeclareAbstractOutputPort(
            "geometry_pose", lambda: AbstractValue.Make(FramePoseVector()), self._calc
        )

    def _calc(self, context, output):
        size = self.initial.size
        values = signal_values(self.GetInputPort("message").Eval(context), size)
        positions = self.initial if values is None else values.reshape(self.initial.shape)
        poses = output.get_mutable_value()
        for frame, p in zip(self.frame_ids, positions, strict=True):
            poses.set_value(frame, RigidTransform(np.append(p, 0.0) if p.size == 2 else p))


class PosedObstacleReader:
    """The served selector's view of the obstacles: every primitive from the SceneGraph at its
    present pose (``scene.ObstacleReader``), and each moving one that the scenario gives a
    constant velocity (``velocities``: geometry id → (d,) m/s) predicted from that pose at
    that velocity from the cycle's time (a ``core.moving.moving.MovingObstacle`` whose epoch is
    now, docs/method.md §9). The poses come from the obstacles channel, the velocities from
    the scenario. Same ``read(query, time)`` as ``ObstacleReader``."""

    def __init__(self, geometry_ids, dim: int, velocities: dict):
        self.inner = ObstacleReader(geometry_ids, dim)
        self.geometry_ids = list(geometry_ids)
        self.velocities = {g: np.asarray(v, dtype=float) for g, v in velocities.items()}

    def read(self, query, time: float = 0.0) -> World:
        """The world at ``time`` (s) as ``query`` sees it."""
        world = self.inner.read(query, time)
        if not self.velocities:
            return world
        primitives, moving = [], []
        for gid, primitive in zip(self.geometry_ids, world.primitives, strict=True):
            if gid in self.velocities:
                moving.append(
                    MovingObstacle(primitive, velocity=self.velocities[gid], epoch=float(time))
                )
            else:
                primitives.append(primitive)
        return World(tuple(primitives), world.version, tuple(moving), float(time))


class LoopTimer(LeafSystem):
    """Tells ``timing`` (``hardware.timing.LoopTiming``) of each command as it goes out:
    a periodic publish event every ``period`` s (the command publisher's) reading the input
    ``"stamp"`` (1, µs), and the abstract output ``"status"`` (the status message: the
    selector's ``"selector_status"`` input, the ``"watchdog"`` input and ``timing``'s
    figures, ``coord`` = ``fields``)."""

    def __init__(self, timing: LoopTiming, *, period: float, fields, watchdog_size: int):
        super().__init__()
        self.timing = timing
        self.fields = list(fields)
        self.DeclareVectorInputPort("stamp", 1)
        self.DeclareVectorInputPort("selector_status", len(STATUS_FIELDS))
        self.DeclareVectorInputPort("watchdog", watchdog_size)
        self.DeclarePeriodicPublishEvent(period, 0.0, self._on_command)
        self.DeclareAbstractOutputPort(
            "status", lambda: AbstractValue.Make(SIGNAL_TYPE()), self._calc_status
        )

    def _on_command(self, context):
        stamp = int(round(float(self.GetInputPort("stamp").Eval(context)[0])))
        self.timing.on_command(stamp, context.get_time())

    def _calc_status(self, context, output):
        summary = self.timing.summary()
        median, p99 = self.timing.latency_ms()
        misses = summary["deadline_misses"]
        values = np.concatenate([
            self.GetInputPort("selector_status").Eval(context),
            self.GetInputPort("watchdog").Eval(context),
            [summary["measurements_received"], summary["commands_published"], median, p99,
             -1.0 if misses is None else misses],
        ])  # fmt: skip
        output.set_value(make_signal(values, self.fields, to_microseconds(context.get_time())))


@dataclass
class LcmControllerHandles:
    """What ``build_lcm_controller`` made: ``scenario``, robot ``model``, ``policy``, the
    ``lcm`` and its ``channels``, the ``timing`` (``LoopTiming``), the ``watchdog`` timeout
    (s), ``command_period`` (s), ``realtime_rate`` and the status ``fields``."""

    scenario: object
    model: object
    policy: SelectionPolicy
    lcm: DrakeLcm
    channels: LcmChannels
    timing: LoopTiming
    watchdog: float
    command_period: float
    realtime_rate: float
    fields: tuple


def open_lcm(lcm_url: str) -> DrakeLcm:
    """A ``DrakeLcm`` on ``lcm_url`` (e.g. ``memq://``, ``udpm://239.255.76.67:7667?ttl=0``);
    ``LQGObsError`` naming ``--lcm-url`` when LCM refuses it."""
    if not isinstance(lcm_url, str) or "://" not in lcm_url:
        raise LQGObsError(f"--lcm-url must be an LCM URL such as memq://, got {lcm_url!r}")
    try:
        return DrakeLcm(lcm_url)
    except RuntimeError as exc:
        raise LQGObsError(f"--lcm-url {lcm_url!r}: LCM refused it ({exc})") from exc


def _positive(value, name: str) -> float:
    try:
        value = float(value)
    except (TypeError, ValueError) as exc:
        raise LQGObsError(f"{name} must be a number > 0 s, got {value!r}") from exc
    if not (math.isfinite(value) and value > 0):
        raise LQGObsError(f"{name} must be a finite number > 0 s, got {value!r}")
    return value


def _watchdog(model, estimator, x0, *, timeout, period) -> MeasurementWatchdog:
    """The watchdog for ``model``'s ``estimator``: one that predicts through missing readings
    (an ``"available"`` input: a frame-based filter) is told when the measurement is stale,
    which a frame later than the hold; a continuous filter of one linear model (linear
    coordinates = the state) is fed the prediction ``H x̂``."""
    hold = MEASUREMENT_HOLD_PERIODS * period
    common = dict(configuration=model.configuration, dim=model.dim,
                  num_states=model.num_states, timeout=timeout, period=period)  # fmt: skip
    if estimator.HasInputPort("available"):
        groups = estimator.GetInputPort("available").size()
        return MeasurementWatchdog(
            z0=model.measurement(x0), hold=hold + model.frame_period, groups=groups, **common
        )
    if model.linearization_size or not np.allclose(model.linear_coordinates(x0), x0):
        raise ScenarioError(
            f"serve: the estimator of robot type {model.type_name!r} can neither skip a "
            "missing measurement nor be fed a linear prediction of one"
        )
    H = model.cell_at(x0).closed_loop.model.H
    return MeasurementWatchdog(z0=H @ x0, hold=hold, predict=H, **common)


def _check_scenario(scenario):
    if len(scenario.robot_names) > 1:
        raise ScenarioError(f"{scenario.source}: serve runs one robot, the scenario has several")
    if any(not m.known for m in scenario.moving):
        raise ScenarioError(f"{scenario.source}: serve does not support tracked obstacles")
    return scenario.robot_model()


def build_lcm_controller(
    scenario,
    *,
    lcm_url: str | None = None,
    lcm: DrakeLcm | None = None,
    channels: LcmChannels | None = None,
    watchdog: float = DEFAULT_WATCHDOG,
    command_period: float = NOISE_SAMPLE_PERIOD,
    status_period: float = STATUS_PERIOD,
    realtime_rate: float = 1.0,
    deadline: float | None = None,
    command_lag: int = 0,
):
    """The controller of ``scenario`` (a ``Scenario``) on LCM: ``(diagram,
    LcmControllerHandles)``. Give ``lcm_url`` or an open ``lcm`` (a ``DrakeLcm``; share one
    between diagrams for ``memq://``). ``watchdog`` (s): the timeout (module doc);
    ``command_period`` (s): of the command publisher and the watchdog; ``status_period``
    (s); ``realtime_rate``: the rate the simulator will run at (the deadline schedule,
    ``hardware.timing``); ``deadline`` (s, default one command period); ``command_lag``: how
    many command periods after its publication the robot applies a command (a whole number
    >= 0; the estimator integrates each command that late, ``hardware.applied``).

    Subsystems: ``lcm``, ``measurement_subscriber``, ``measurement_watchdog``,
    ``scene_graph``, ``estimator``, ``selector``, ``controller`` (the LQG law), optional
    ``input_saturation``, ``applied_input`` (the command held over its period, the
    estimator's input), ``command_encoder``, ``command_publisher``, ``loop_timer``,
    ``status_publisher``."""
    if (lcm is None) == (lcm_url is None):
        raise LQGObsError("give exactly one of lcm_url and lcm")
    lcm = open_lcm(lcm_url) if lcm is None else lcm
    channels = LcmChannels() if channels is None else channels
    model = _check_scenario(scenario)
    period = _positive(command_period, "command_period")
    lag = check_lag(command_lag)
    timing = LoopTiming(
        deadline=period if deadline is None else _positive(deadline, "deadline"),
        realtime_rate=realtime_rate,
    )
    builder = DiagramBuilder()
    builder.AddNamedSystem("lcm", LcmInterfaceSystem(lcm))
    x0 = model.initial_state(scenario.start, scenario.start_velocity)
    policy, selector = _add_selector(builder, scenario, model, x0, lcm, channels)
    watchdog_system, u = _add_loop(
        builder, model, selector, x0, timeout=_positive(watchdog, "--watchdog"), period=period,
        limits=model.limits, lag=lag,
    )  # fmt: skip
    subscriber = builder.AddNamedSystem(
        "measurement_subscriber",
        LcmSubscriberSystem.Make(channels.measurement, SIGNAL_TYPE, lcm),
    )
    builder.Connect(subscriber.get_output_port(0), watchdog_system.GetInputPort("message"))
    fields = status_fields(model.dim)
    _add_publishers(builder, model, u, lcm, channels, timing, fields, period,
                    _positive(status_period, "status_period"))  # fmt: skip
    lcm.Subscribe(channels.measurement, _arrival_handler(timing))
    diagram = builder.Build()
    diagram.set_name(f"lqgobs_served_{scenario.name}")
    handles = LcmControllerHandles(
        scenario, model, policy, lcm, channels, timing, float(watchdog), period,
        float(realtime_rate), fields,
    )  # fmt: skip
    return diagram, handles


def _arrival_handler(timing: LoopTiming):
    def handler(data: bytes) -> None:
        try:
            timing.on_measurement(SIGNAL_TYPE.decode(data).timestamp)
        except Exception:  # noqa: BLE001 - an LCM handler must not raise; a bad message is ignored
            return

    return handler


def _add_selector(builder, scenario, model, x0, lcm, channels):
    """``scene_graph`` with the obstacles (the moving ones posed from the obstacles channel)
    and the ``selector``; returns (policy, selector)."""
    scene_graph = builder.AddNamedSystem("scene_graph", SceneGraph())
    ids = register_obstacles(scene_graph, scenario.obstacles, scenario.dim)
    static = ObstacleReader(list(ids), scenario.dim)  # the moving ones are posed in a diagram
    moving_ids = _add_moving(builder, scene_graph, scenario, lcm, channels)
    velocities = {
        gid: m.velocity
        for gid, m in zip(moving_ids, scenario.moving, strict=True)
        if m.velocity is not None
    }
    ids += moving_ids
    path = GuidingPath(scenario.path, scenario.candidate_spacing)
    model.warm_along(path.points)
    policy = SelectionPolicy(model, path, p=scenario.p, bound=scenario.bound, limits=model.limits)
    reader = PosedObstacleReader(ids, scenario.dim, velocities)
    world = static.read(
        scene_graph.get_query_output_port().Eval(scene_graph.CreateDefaultContext())
    )
    policy.obstacle(model.cell_at(x0), world)
    policy.warm(world)
    # The target held until the first free candidate, as in ``lqgobs run``.
    initial = initial_target(scenario, model)
    selector = builder.AddNamedSystem(
        "selector",
        LQGObstacleSelector(
            policy, reader, num_states=model.num_states, initial_target=initial,
            initial_key=model.cell_key(x0), period=selector_period(model),
        ),
    )  # fmt: skip
    builder.Connect(scene_graph.get_query_output_port(), selector.GetInputPort("geometry_query"))
    return policy, selector


def _add_moving(builder, scene_graph, scenario, lcm, channels) -> list:
    """The moving obstacles on frames posed by ``obstacle_pose_decoder`` from the
    ``obstacle_subscriber``; returns their geometry ids (none without moving obstacles)."""
    if not scenario.moving:
        return []
    source, frames, ids = register_moving_obstacles(
        scene_graph, [m.shape for m in scenario.moving], scenario.dim
    )
    subscriber = builder.AddNamedSystem(
        "obstacle_subscriber", LcmSubscriberSystem.Make(channels.obstacles, SIGNAL_TYPE, lcm)
    )
    decoder = builder.AddNamedSystem(
        "obstacle_pose_decoder",
        ObstaclePoseDecoder(frames, [m.position(0.0) for m in scenario.moving], scenario.dim),
    )
    builder.Connect(subscriber.get_output_port(0), decoder.GetInputPort("message"))
    builder.Connect(
        decoder.GetOutputPort("geometry_pose"), scene_graph.get_source_pose_port(source)
    )
    return list(ids)


def selector_period(model) -> float:
    """The selector's period (s): the estimator's frame, else 1/30 s (as ``lqgobs run``)."""
    return float(model.frame_period or 1.0 / 30.0)


def _add_loop(builder, model, selector, x0, *, timeout, period, limits, lag=0):
    """The estimator, the watchdog, the LQG law and (``limits``, a ``core.model.limits.Limits`` or
    None) its saturation at the input bounds, wired, the estimator integrating each command
    ``lag`` periods late; returns the watchdog and the port of the input to command."""
    systems = add_robot_part(builder, model, "controller", initial_state=x0, noise_scale=0.0)
    estimator = systems.estimator
    watchdog = builder.AddNamedSystem(
        "measurement_watchdog", _watchdog(model, estimator, x0, timeout=timeout, period=period)
    )
    if estimator.HasInputPort("available"):
        builder.Connect(watchdog.GetOutputPort("available"), estimator.GetInputPort("available"))
    if model.linearization_size:
        builder.Connect(
            selector.GetOutputPort("linearization"), estimator.GetInputPort("linearization")
        )
    for name in ("covariance", "degraded"):
        if estimator.HasOutputPort(name) and selector.HasInputPort(name):
            builder.Connect(estimator.GetOutputPort(name), selector.GetInputPort(name))
    L, E, x_bar, u_bar = model.controller_gains()
    law = builder.AddNamedSystem("controller", linear_controller(L, E, x_bar=x_bar, u_bar=u_bar))
    x_hat = estimator.GetOutputPort("x_hat")
    builder.Connect(watchdog.GetOutputPort("z"), estimator.GetInputPort("z"))
    builder.Connect(x_hat, selector.GetInputPort("x_hat"))
    builder.Connect(x_hat, watchdog.GetInputPort("x_hat"))
    builder.Connect(x_hat, law.GetInputPort("x_hat"))
    builder.Connect(selector.GetOutputPort("target"), watchdog.GetInputPort("target"))
    builder.Connect(watchdog.GetOutputPort("target"), law.GetInputPort("target"))
    u = law.GetOutputPort("u")
    if limits is not None:
        saturation = add_input_saturation(
            builder, size=model.num_inputs, lower=limits.input_lower, upper=limits.input_upper
        )
        builder.Connect(u, saturation.GetInputPort("u"))
        u = saturation.GetOutputPort("u")
    # The robot applies each command from when it reads it until the next: the estimator
    # integrates the same held input, ``lag`` command periods late (hardware.applied).
    applied = builder.AddNamedSystem(
        "applied_input", AppliedCommand(period, lag, model.controller_gains()[3])
    )
    builder.Connect(u, applied.GetInputPort("u"))
    builder.Connect(applied.GetOutputPort("applied"), estimator.GetInputPort("u"))
    builder.ExportOutput(u, "u")
    builder.ExportOutput(x_hat, "x_hat")
    return watchdog, u


def _add_publishers(builder, model, u, lcm, channels, timing, fields, period, status_period):
    """``command_encoder``/``command_publisher`` (every ``period`` s), ``loop_timer`` and
    ``status_publisher`` (every ``status_period`` s)."""
    watchdog = builder.GetSubsystemByName("measurement_watchdog")
    encoder = builder.AddNamedSystem(
        "command_encoder", SignalEncoder(coordinate_names("u", model.num_inputs), stamped=True)
    )
    command = builder.AddNamedSystem(
        "command_publisher",
        LcmPublisherSystem.Make(channels.command, SIGNAL_TYPE, lcm, publish_period=period),
    )
    timer = builder.AddNamedSystem(
        "loop_timer",
        LoopTimer(timing, period=period, fields=fields,
                  watchdog_size=watchdog.GetOutputPort("watchdog").size()),
    )  # fmt: skip
    status = builder.AddNamedSystem(
        "status_publisher",
        LcmPublisherSystem.Make(channels.status, SIGNAL_TYPE, lcm, publish_period=status_period),
    )
    builder.Connect(u, encoder.GetInputPort("value"))
    builder.Connect(watchdog.GetOutputPort("stamp"), encoder.GetInputPort("stamp"))
    builder.Connect(watchdog.GetOutputPort("stamp"), timer.GetInputPort("stamp"))
    builder.Connect(watchdog.GetOutputPort("watchdog"), timer.GetInputPort("watchdog"))
    builder.Connect(
        builder.GetSubsystemByName("selector").GetOutputPort("status"),
        timer.GetInputPort("selector_status"),
    )
    builder.Connect(encoder.GetOutputPort("message"), command.get_input_port(0))
    builder.Connect(timer.GetOutputPort("status"), status.get_input_port(0))


def served_summary(diagram, context, handles: LcmControllerHandles, *, wall_s: float) -> dict:
    """The run's summary (for ``files.to_strict_json``: NaN becomes null): the timing
    figures, the watchdog's state and the selector's counts at the end of ``context``, and
    ``wall_s`` (s) of wall clock."""
    watchdog = diagram.GetSubsystemByName("measurement_watchdog")
    w = watchdog.GetOutputPort("watchdog").Eval(watchdog.GetMyContextFromRoot(context))
    selector = diagram.GetSubsystemByName("selector")
    s = selector.GetOutputPort("status").Eval(selector.GetMyContextFromRoot(context))
    sim_s = context.get_time()
    return {
        "scenario": handles.scenario.name,
        "channels": dataclasses.asdict(handles.channels),
        "simulated_s": sim_s,
        "wall_s": wall_s,
        "achieved_realtime_rate": sim_s / wall_s if wall_s > 0 else None,
        **handles.timing.summary(),
        "watchdog_timeout_s": handles.watchdog,
        "watchdog_tripped": bool(w[0]),
        "watchdog_trips": int(w[2]),
        "measurement_age_s": float(w[1]),
        "selector_cycles": int(s[STATUS_FIELDS.index("cycles")]),
        "selector_blocked_cycles": int(s[STATUS_FIELDS.index("blocked_cycles")]),
        "selector_overrun_cycles": int(s[STATUS_FIELDS.index("overrun_cycles")]),
    }


def run_served(diagram, handles: LcmControllerHandles, *, duration: float) -> dict:
    """Run the controller alone for ``duration`` s at ``handles.realtime_rate``; returns
    ``served_summary``."""
    simulator = Simulator(diagram)
    simulator.set_target_realtime_rate(handles.realtime_rate)
    start = time.perf_counter()
    simulator.Initialize()
    simulator.AdvanceTo(_positive(duration, "--duration"))
    wall = time.perf_counter() - start
    return served_summary(diagram, simulator.get_context(), handles, wall_s=wall)


def run_in_process(controller, hardware, *, duration: float, step: float = NOISE_SAMPLE_PERIOD,
                   seed: int = 0, hook=None, realtime_rate: float = 0.0):  # fmt: skip
    """Step the ``(diagram, handles)`` of the controller and of the hardware alternately by
    ``step`` s up to ``duration`` s on their shared LCM (the hardware first, so each
    controller step sees the measurements up to its end). The hardware's noise is seeded
    with ``seed``. ``hook(t)``, if given, runs after each pair of steps. ``realtime_rate``:
    the controller's simulator's target rate (0: as fast as possible; the hardware follows it
    step by step). Returns the two simulators."""
    (c_diagram, _), (h_diagram, _) = controller, hardware
    h_sim, c_sim = Simulator(h_diagram), Simulator(c_diagram)
    c_sim.set_target_realtime_rate(float(realtime_rate))
    h_diagram.SetRandomContext(h_sim.get_mutable_context(), RandomGenerator(int(seed)))
    h_sim.Initialize()
    c_sim.Initialize()
    steps = int(math.ceil(_positive(duration, "duration") / _positive(step, "step") - 1e-9))
    for i in range(1, steps + 1):
        t = min(i * step, duration)
        h_sim.AdvanceTo(t)
        c_sim.AdvanceTo(t)
        if hook is not None:
            hook(t)
    return c_sim, h_sim
