"""A diagram that plays the robot on LCM: the scenario's plant and noisy sensors.

``build_lcm_hardware`` adds the robot model's own plant, motion and measurement noise and
sensors (``robots.RobotModel.add_systems``, without its estimator), applies the input of the
newest command message and publishes the measurement every ``measurement_period`` s
(docs/hardware.md). Its noise is seeded like any diagram's (``SetRandomContext``).

``add_robot_part`` is the split of a robot model's systems at the measurement that this
diagram and the served controller (``hardware.serve``) share: ``"hardware"`` keeps everything
but the estimator, ``"controller"`` only the estimator.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from pydrake.systems.framework import DiagramBuilder, LeafSystem
from pydrake.systems.lcm import LcmInterfaceSystem, LcmPublisherSystem, LcmSubscriberSystem
from pydrake.systems.primitives import LogVectorOutput

from ..errors import LQGObsError
from ..systems.noise import NOISE_SAMPLE_PERIOD
from .messages import SIGNAL_TYPE, LcmChannels, SignalDecoder, SignalEncoder, coordinate_names

#: The parts ``add_robot_part`` can keep.
PARTS = ("hardware", "controller")


def add_robot_part(builder: DiagramBuilder, model, part: str, *, initial_state, noise_scale):
    """Add ``model``'s systems (``RobotModel.add_systems``) to ``builder`` and remove those
    that are not ``part``'s: ``"hardware"`` loses the ``estimator``, ``"controller"`` keeps
    only it. Returns the ``robots.RobotSystems`` (the removed ones set to None)."""
    if part not in PARTS:
        raise LQGObsError(f"part must be one of {PARTS}, got {part!r}")
    before = {s.get_name() for s in builder.GetSystems()}
    systems = model.add_systems(
        builder, prefix="", initial_state=initial_state, simulated_noise_scale=noise_scale
    )
    keep = systems.estimator.get_name()
    added = [s for s in builder.GetSystems() if s.get_name() not in before]
    for system in added:
        if (system.get_name() == keep) != (part == "controller"):
            builder.RemoveSystem(system)
    if part == "controller":
        systems.plant = systems.sensors = systems.measurement = None
    else:
        systems.estimator = None
    return systems


class ObstaclePositions(LeafSystem):
    """Output ``"positions"`` (Σ d): the true positions (m) of the scenario's moving obstacles
    ``specs`` (``scenario.MovingObstacleSpec``) at the context's time, concatenated."""

    def __init__(self, specs, dim: int):
        super().__init__()
        self.specs = list(specs)
        self.DeclareVectorOutputPort(
            "positions", len(self.specs) * int(dim), self._calc,
            prerequisites_of_calc={self.time_ticket()},
        )  # fmt: skip

    def _calc(self, context, output):
        t = context.get_time()
        output.SetFromVector(np.concatenate([spec.position(t) for spec in self.specs]))


def _add_obstacle_publisher(builder, scenario, lcm, channel: str, period: float) -> None:
    """``obstacle_positions``, ``obstacle_encoder`` and ``obstacle_publisher`` (every
    ``period`` s): the moving obstacles' true positions on ``channel``."""
    positions = builder.AddNamedSystem(
        "obstacle_positions", ObstaclePositions(scenario.moving, scenario.dim)
    )
    size = positions.GetOutputPort("positions").size()
    encoder = builder.AddNamedSystem("obstacle_encoder", SignalEncoder(coordinate_names("p", size)))
    publisher = builder.AddNamedSystem(
        "obstacle_publisher",
        LcmPublisherSystem.Make(channel, SIGNAL_TYPE, lcm, publish_period=period),
    )
    builder.Connect(positions.GetOutputPort("positions"), encoder.GetInputPort("value"))
    builder.Connect(encoder.GetOutputPort("message"), publisher.get_input_port(0))


@dataclass
class LcmHardwareHandles:
    """What ``build_lcm_hardware`` made: the robot ``model``, its ``initial_state`` (n,),
    the ``channels``, the ``measurement_period`` (s) and the name of the state logger
    (``"state_log"``, the true state every ``log_period`` s)."""

    model: object
    initial_state: np.ndarray
    channels: LcmChannels
    measurement_period: float
    state_log: str = "state_log"


def build_lcm_hardware(
    scenario,
    *,
    lcm,
    channels: LcmChannels | None = None,
    measurement_period: float | None = None,
    noise_scale: float | None = None,
    log_period: float = 0.01,
):
    """The robot of ``scenario`` (a ``Scenario``) on the ``lcm`` (a ``DrakeLcm``): returns
    ``(diagram, LcmHardwareHandles)``.

    Subsystems: ``lcm`` (``LcmInterfaceSystem``), ``command_subscriber`` and
    ``command_decoder`` (the newest command's u, ū before the first), the robot's ``plant``,
    noise and ``sensors``, ``measurement_encoder`` and ``measurement_publisher`` (every
    ``measurement_period`` s from t = 0, default the estimator's frame or the noise's 5 ms;
    timestamp: the simulated time in µs), with moving obstacles ``obstacle_positions``,
    ``obstacle_encoder`` and ``obstacle_publisher`` (their true positions, as often), and the
    state logger. ``noise_scale``: the
    simulated noise's (default the scenario's). Exported output ``"state"`` (n)."""
    channels = LcmChannels() if channels is None else channels
    model = scenario.robot_model()
    period = measurement_period
    if period is None:
        period = model.frame_period or NOISE_SAMPLE_PERIOD
    period = float(period)
    if not (np.isfinite(period) and period > 0):
        raise LQGObsError(f"measurement_period must be > 0 s, got {measurement_period!r}")
    scale = scenario.noise_scale if noise_scale is None else float(noise_scale)
    x0 = model.initial_state(scenario.start, scenario.start_velocity)
    builder = DiagramBuilder()
    builder.AddNamedSystem("lcm", LcmInterfaceSystem(lcm))
    systems = add_robot_part(builder, model, "hardware", initial_state=x0, noise_scale=scale)
    subscriber = builder.AddNamedSystem(
        "command_subscriber", LcmSubscriberSystem.Make(channels.command, SIGNAL_TYPE, lcm)
    )
    u_bar = model.controller_gains()[3]
    decoder = builder.AddNamedSystem("command_decoder", SignalDecoder(model.num_inputs, u_bar))
    builder.Connect(subscriber.get_output_port(0), decoder.GetInputPort("message"))
    builder.Connect(decoder.GetOutputPort("value"), systems.plant.GetInputPort("u"))
    encoder = builder.AddNamedSystem(
        "measurement_encoder", SignalEncoder(coordinate_names("z", model.num_measurements))
    )
    publisher = builder.AddNamedSystem(
        "measurement_publisher",
        LcmPublisherSystem.Make(channels.measurement, SIGNAL_TYPE, lcm, publish_period=period),
    )
    builder.Connect(systems.measurement, encoder.GetInputPort("value"))
    builder.Connect(encoder.GetOutputPort("message"), publisher.get_input_port(0))
    if scenario.moving:
        _add_obstacle_publisher(builder, scenario, lcm, channels.obstacles, period)
    state = systems.plant.GetOutputPort("state")
    LogVectorOutput(state, builder, publish_period=log_period).set_name("state_log")
    builder.ExportOutput(state, "state")
    diagram = builder.Build()
    diagram.set_name(f"lqgobs_hardware_{scenario.name}")
    return diagram, LcmHardwareHandles(model, x0, channels, period)


def run_hardware(scenario, *, lcm_url: str, duration: float, seed: int = 0,
                 realtime_rate: float = 1.0) -> dict:  # fmt: skip
    """Play the robot of ``scenario`` on ``lcm_url`` for ``duration`` s at ``realtime_rate``
    with its noise seeded by ``seed`` (for a controller served in another process); returns
    ``{"times": (w,), "states": (n, w)}``, the true state every 0.01 s."""
    from pydrake.common import RandomGenerator
    from pydrake.lcm import DrakeLcm
    from pydrake.systems.analysis import Simulator

    diagram, handles = build_lcm_hardware(scenario, lcm=DrakeLcm(lcm_url))
    simulator = Simulator(diagram)
    diagram.SetRandomContext(simulator.get_mutable_context(), RandomGenerator(int(seed)))
    simulator.set_target_realtime_rate(float(realtime_rate))
    simulator.AdvanceTo(float(duration))
    log = diagram.GetSubsystemByName(handles.state_log).FindLog(simulator.get_context())
    return {"times": log.sample_times().copy(), "states": log.data().copy()}
