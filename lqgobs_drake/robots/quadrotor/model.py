"""The 13-D quadrotor of the paper (§V-C) as a robot model.

The plant and sensors are scalar-convertible Drake systems (``plant``, ``sensors``); the
loop is relinearised about hover at the estimate's position, with the Kalman gain and the
sampled-data prediction tables cached per position cell (``cache``); the estimator is the
discrete steady-state filter at the camera's frame rate (``systems.estimators``); the law
``u = ū − L x_lin(x̂) + E c`` is the same in every cell. Constants in ``params``;
``docs/method.md`` ("The quadrotor") explains the model.
"""

from __future__ import annotations

import numpy as np

from ...errors import LQGObsError, ScenarioError
from ...systems.estimators import SteadyStateDiscreteKalmanFilter
from ...systems.faults import add_sensor_faults
from ...systems.noise import NOISE_SAMPLE_PERIOD, add_noise
from ..base import LoopCell, RobotSpec, RobotSystems
from ..planar import validate_noise_scale
from .cache import LinearizationCache
from .linearization import C_POSITION, to_linear_coordinates
from .params import (
    MEAS_ACCEL,
    MEAS_ALT,
    MEAS_GYRO,
    MEAS_MAG,
    MEASUREMENT_SIZE,
    QuadrotorParams,
)
from .plant import (
    INPUT_SIZE,
    STATE_PHI,
    STATE_SIZE,
    QuadrotorPlant,
    hover_state,
    quadrotor_dynamics,
)
from .sensors import QuadrotorSensors, quadrotor_measurement

#: The sensor groups of z: each is gated, and may be missing, on its own (a dropped camera
#: frame need not lose the IMU).
SENSOR_GROUPS = {
    "camera": np.arange(0, 3),
    "accelerometer": np.arange(MEAS_ACCEL.start, MEAS_ACCEL.stop),
    "magnetometer": np.arange(MEAS_MAG.start, MEAS_MAG.stop),
    "gyro": np.arange(MEAS_GYRO.start, MEAS_GYRO.stop),
    "altimeter": np.arange(MEAS_ALT.start, MEAS_ALT.stop),
}
#: Default outlier offsets per group, each ~100 per-sample stds (``params``): image position
#: (normalised) and radius (rad); m/s²; unit-vector components; rad/s; m.
DEFAULT_GROUP_OUTLIERS = {
    "camera": (0.3, -0.25, 0.0),
    "accelerometer": (5.0, -4.0, 3.0),
    "magnetometer": (1.0, -0.8, 0.6),
    "gyro": (0.5, -0.4, 0.3),
    "altimeter": (5.0,),
}
#: Look-ahead radius (m): only guiding-path candidates this close to the estimate are offered.
#: The law is linear about hover; a target 8 m away banks the robot 70° at 8 m/s, far outside
#: the linearisation, while 2.5 m keeps the bank near 35° and the speed near 2.5 m/s.
LOOKAHEAD = 3.5
#: Half-widths (m; x, y, z) of the tube of cells built around the guiding path before a run.
#: The robot cuts the path's corners by up to 0.65 m horizontally and 0.55 m vertically (s-maze
#: and 3-window, seeds 0-3); with the cells' rounding this tube held every cell those runs
#: used (none built in a control cycle), where the path's own cells left 14-16 per run.
WARM_MARGIN = (0.5, 0.5, 0.25)


class QuadrotorRobot:
    """The quadrotor of ``params`` with ``radius`` (m), designed for ``noise_scale``.

    Owns its ``LinearizationCache`` (``cells``): diagrams built from the same robot share the
    cells (a cell takes ~4 ms to build, a hit ~10 µs).
    """

    type_name = "quadrotor"
    dim = 3
    num_states = STATE_SIZE
    num_inputs = INPUT_SIZE
    num_measurements = MEASUREMENT_SIZE
    num_configurations = 3
    linearization_size = 3
    lookahead = LOOKAHEAD
    sensor_groups = SENSOR_GROUPS
    default_outliers = DEFAULT_GROUP_OUTLIERS

    def __init__(
        self,
        *,
        radius: float = 0.0,
        noise_scale: float = 1.0,
        params: QuadrotorParams | None = None,
        cells: LinearizationCache | None = None,
    ):
        self.radius = float(radius)
        if not (np.isfinite(self.radius) and self.radius >= 0):
            raise LQGObsError(f"radius must be finite and >= 0, got {radius!r}")
        self.noise_scale = validate_noise_scale(noise_scale)
        self.params = QuadrotorParams() if params is None else params
        self.cells = (
            LinearizationCache(noise_scale=self.noise_scale, params=self.params)
            if cells is None
            else cells
        )
        self.frame_period = 1.0 / self.params.sample_rate
        self.selector_period = self.frame_period

    @classmethod
    def from_spec(cls, spec: RobotSpec, *, noise_scale: float, source: str):
        """The robot a scenario's ``robot:`` mapping asks for (no options beyond radius)."""
        if spec.options:
            raise ScenarioError(
                f"{source}: field 'robot' has unknown keys {sorted(spec.options)} for the "
                "quadrotor (its noise is set by its constants)"
            )
        return cls(radius=spec.radius, noise_scale=noise_scale)

    # -- linear loop -----------------------------------------------------------------------
    @property
    def F(self) -> np.ndarray:
        """Between-frame state transition (13, 13) (the same in every cell)."""
        return self.cells.F

    @property
    def Qd(self) -> np.ndarray:
        """Motion-noise covariance (13, 13) accumulated over one frame."""
        return self.cells.Qd

    def cell_key(self, x_hat) -> tuple:
        """Key of the position cell nearest the estimate's position."""
        return self.cells.key(np.asarray(x_hat)[:3])

    def cell(self, key) -> LoopCell:
        """The loop cell of ``key`` (built on first use)."""
        c = self.cells.cell(key)
        return LoopCell(c.key, c.closed_loop, c.tables, self.radius, 3, extra=c)

    def cell_at(self, x_hat) -> LoopCell:
        """The loop cell linearised at hover nearest the estimate's position."""
        return self.cell(self.cell_key(x_hat))

    def cached_keys(self) -> list:
        """Keys of the cells built so far."""
        return self.cells.keys()

    def warm_along(self, points, *, margin=WARM_MARGIN) -> int:
        """Build the cells of a tube of half-widths ``margin`` (m) around a polyline (w, 3)
        before a run (see ``cache.warm_along``), so that cell building leaves the control
        cycle; returns the number built."""
        return self.cells.warm_along(points, margin=margin)

    def dynamics(self, x, u) -> np.ndarray:
        """Noise-free state rate f(x, u) (13,)."""
        return quadrotor_dynamics(x, u, None, self.params)

    def measurement(self, x) -> np.ndarray:
        """Noise-free measurement h(x) (13,) (NaN-safe)."""
        with np.errstate(invalid="ignore"):
            return quadrotor_measurement(x, None, self.params)

    def initial_state(self, start, start_velocity=None) -> np.ndarray:
        """Hover at ``start`` (3,), moving at ``start_velocity`` (3,) if given: (13,)."""
        x0 = hover_state(start, self.params)
        if start_velocity is not None:
            x0[3:6] = start_velocity
        return x0

    def configuration(self, states) -> np.ndarray:
        """Positions (..., 3) of states (..., 13)."""
        return np.asarray(states)[..., :3]

    def linear_coordinates(self, x_hat) -> np.ndarray:
        """``x_lin = (p, v, r, w, φ − m g)``: the tables' coordinates."""
        return to_linear_coordinates(x_hat, self.params)

    def controller_gains(self):
        """``(L, E, x̄, ū)``: ``u = ū − L (x̂ − x̄) + E c`` with x̄ = (0, …, 0, m g)."""
        x_bar = np.zeros(STATE_SIZE)
        x_bar[STATE_PHI] = self.params.hover_force()
        return self.cells.lqr.L, self.cells.lqr.E, x_bar, self.params.hover_input()

    @property
    def C(self) -> np.ndarray:
        """C (3, 13): the configuration of the state."""
        return C_POSITION

    # -- the Drake systems -----------------------------------------------------------------
    def add_systems(
        self,
        builder,
        *,
        prefix: str,
        initial_state,
        simulated_noise_scale: float,
        faults=None,
        noise_sample_period: float = NOISE_SAMPLE_PERIOD,
    ) -> RobotSystems:
        """Add ``plant``, ``motion_noise`` (white, held ``noise_sample_period`` s),
        ``measurement_noise`` (one held sample per camera frame), ``sensors``, optional
        ``sensor_faults`` and the discrete ``estimator``, named with ``prefix``."""
        P = self.params
        h = noise_sample_period
        frame = self.frame_period
        scale = float(simulated_noise_scale)
        plant = builder.AddNamedSystem(
            f"{prefix}plant", QuadrotorPlant(P, initial_state=initial_state)
        )
        motion = add_noise(
            builder, f"{prefix}motion_noise", np.diag(P.motion_noise_std(scale) / np.sqrt(h)), h
        )
        measurement = add_noise(
            builder, f"{prefix}measurement_noise", np.diag(P.measurement_noise_std(scale)), frame
        )
        sensors = builder.AddNamedSystem(f"{prefix}sensors", QuadrotorSensors(P))
        estimator = builder.AddNamedSystem(
            f"{prefix}estimator",
            SteadyStateDiscreteKalmanFilter(self, initial_state, period=frame),
        )
        builder.Connect(motion.GetOutputPort("y0"), plant.GetInputPort("motion_noise"))
        builder.Connect(measurement.GetOutputPort("y0"), sensors.GetInputPort("measurement_noise"))
        builder.Connect(plant.GetOutputPort("state"), sensors.GetInputPort("state"))
        z, injector = add_sensor_faults(
            builder,
            self,
            faults,
            sensors.GetOutputPort("z"),
            prefix=prefix,
            period=frame,
            estimator=estimator,
        )
        return RobotSystems(plant, sensors, estimator, z, injector)
