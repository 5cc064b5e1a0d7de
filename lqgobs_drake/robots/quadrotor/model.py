"""The 13-D quadrotor of the paper (§V-C) as a robot model.

The plant and sensors are scalar-convertible Drake systems (``plant``, ``sensors``); the
loop is relinearised about hover at the estimate's position, with the Kalman gain and the
sampled-data prediction tables cached per position cell (``cache``); the estimator is the
discrete steady-state filter at the camera's frame rate (``systems.estimators``); the law
``u = ū − L x_lin(x̂) + E c`` is the same in every cell. Constants in ``params``;
``docs/method.md`` ("The quadrotor") explains the model.

Limits (``limits``, on by default; their values and reasons in ``params``): the commanded
body rates within ±``BODY_RATE_LIMIT`` and the commanded rotor force in [0, f_max], f_max =
``THRUST_TO_WEIGHT`` m g (the plant saturates there), and the trusted region as state rows:
the tilt octagon on the rotation vector within ±``TILT_LIMIT``, the body rates and the rotor
force within the same bounds as their commands. A scenario overrides them with ``limits:
{thrust: [LO, HI], body_rate: W, tilt: THETA, share: S}`` (0 ≤ LO < m g < HI; W a number or
three, > 0; 0 < THETA < π/2; null: no such bound) or turns them off with ``limits: off``.
"""

from __future__ import annotations

import numpy as np

from ...core.model.limits import Limits
from ...errors import LQGObsError, ModelError, ScenarioError
from ...systems.estimators import SteadyStateDiscreteKalmanFilter
from ...systems.faults import add_sensor_faults
from ...systems.noise import NOISE_SAMPLE_PERIOD, add_noise
from ..base import (
    LoopCell,
    RobotSpec,
    RobotSystems,
    applied_input,
    finite_or_none,
    limit_number,
    limit_share,
    limit_values,
    limits_requested,
)
from ..planar import validate_noise_scale
from .cache import LinearizationCache
from .linearization import C_POSITION, to_linear_coordinates
from .params import (
    BODY_RATE_LIMIT,
    MEAS_ACCEL,
    MEAS_ALT,
    MEAS_GYRO,
    MEAS_MAG,
    MEASUREMENT_SIZE,
    THRUST_TO_WEIGHT,
    TILT_LIMIT,
    QuadrotorParams,
)
from .plant import (
    INPUT_SIZE,
    STATE_PHI,
    STATE_R,
    STATE_SIZE,
    STATE_V,
    STATE_W,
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
#: The keys of a quadrotor's ``limits:`` mapping.
LIMIT_KEYS = ("thrust", "body_rate", "tilt", "share")
#: The rows of the tilt octagon on (r_x, r_y) (4, 2): r_x, r_y, (r_x ± r_y)/√2.
TILT_OCTAGON = np.array(
    [[1.0, 0.0], [0.0, 1.0], [np.sqrt(0.5), np.sqrt(0.5)], [np.sqrt(0.5), -np.sqrt(0.5)]]
)


def quadrotor_limits(
    params: QuadrotorParams | None = None,
    *,
    thrust="default",
    body_rate=BODY_RATE_LIMIT,
    tilt=TILT_LIMIT,
    share=None,
) -> Limits:
    """The ``Limits`` of the quadrotor (x = (p, v, r, w, φ), u = (w*, φ*)): inputs ``|w*_i| ≤
    body_rate_i`` (rad/s, a number or (3,)) and ``thrust[0] ≤ φ* ≤ thrust[1]`` (N; default
    [0, ``THRUST_TO_WEIGHT`` m g]); state rows: the tilt octagon ``TILT_OCTAGON`` on (r_x, r_y)
    within ±``tilt`` (rad), ``|w_i| ≤ body_rate_i`` and φ within ``thrust``. None for any of
    them: no such bound. ``share`` of p (None: the default)."""
    P = QuadrotorParams() if params is None else params
    if isinstance(thrust, str) and thrust == "default":
        thrust = (0.0, THRUST_TO_WEIGHT * P.hover_force())
    lo, hi = (-np.inf, np.inf) if thrust is None else (float(thrust[0]), float(thrust[1]))
    w = np.broadcast_to(np.inf if body_rate is None else np.asarray(body_rate, float), 3)
    theta = np.inf if tilt is None else float(tilt)
    rows = np.zeros((8, STATE_SIZE))
    rows[:4, STATE_R.start : STATE_R.start + 2] = TILT_OCTAGON
    rows[4:7, STATE_W] = np.eye(3)
    rows[7, STATE_PHI] = 1.0
    upper = np.concatenate([np.full(4, theta), w, [hi]])
    lower = np.concatenate([np.full(4, -theta), -w, [lo]])
    extra = {} if share is None else {"share": share}
    return Limits(
        input_lower=np.concatenate([-w, [lo]]),
        input_upper=np.concatenate([w, [hi]]),
        state_rows=rows,
        state_lower=lower,
        state_upper=upper,
        input_names=("body_rate_x*", "body_rate_y*", "body_rate_z*", "thrust*"),
        state_names=(
            "tilt_x",
            "tilt_y",
            "tilt_x+y",
            "tilt_x-y",
            "body_rate_x",
            "body_rate_y",
            "body_rate_z",
            "rotor_force",
        ),  # fmt: skip
        **extra,
    )


def true_tilt(states) -> np.ndarray:
    """The tilt (..., ) rad of states (..., 13): the angle ``arccos(R_zz)`` between the body's
    thrust axis and the world's z, with ``R = exp([r])``: ``1 − R_zz = (1 − cos|r|)
    (r_x² + r_y²) / |r|²``."""
    r = np.asarray(states, dtype=float)[..., STATE_R]
    theta2 = np.sum(r * r, axis=-1)
    horizontal = np.sum(r[..., :2] ** 2, axis=-1)
    theta = np.sqrt(theta2)
    # (1 − cos θ)/θ² = 2 sin²(θ/2)/θ², stable near θ = 0 (where it tends to 1/2).
    with np.errstate(invalid="ignore", divide="ignore"):
        exact = 2.0 * np.sin(theta / 2) ** 2 / np.maximum(theta2, 1e-300)
        half = np.where(theta > 1e-8, exact, 0.5)
    return np.arccos(np.clip(1.0 - half * horizontal, -1.0, 1.0))


class QuadrotorRobot:
    """The quadrotor of ``params`` with ``radius`` (m), designed for ``noise_scale``.

    Owns its ``LinearizationCache`` (``cells``): diagrams built from the same robot share the
    cells (a cell is built once, then looked up). ``limits``: a
    ``core.model.limits.Limits`` (4 inputs, rows of 13 states), None (off: the hover-linear
    model unconstrained) or ``"default"`` (``quadrotor_limits``, the default).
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
        limits: Limits | None | str = "default",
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
        self.limits = self._checked_limits(limits)

    def _checked_limits(self, limits) -> Limits | None:
        """``limits`` resolved (``"default"``: ``quadrotor_limits``), its sizes checked, and
        hover (x̄, ū) inside it."""
        if isinstance(limits, str) and limits == "default":
            limits = quadrotor_limits(self.params)
        if limits is None:
            return None
        if not isinstance(limits, Limits):
            raise ModelError(f"limits must be a Limits, None or 'default', got {limits!r}")
        if limits.num_inputs != INPUT_SIZE or (
            limits.num_state_rows and limits.state_rows.shape[1] != STATE_SIZE
        ):
            raise ModelError(
                f"quadrotor: limits must bound {INPUT_SIZE} inputs and rows of {STATE_SIZE} "
                f"states, got {limits.num_inputs} and {limits.state_rows.shape}"
            )
        hover = hover_state(np.zeros(3), self.params)
        limits.check_inside(self.params.hover_input(), hover, where="hover")
        return limits

    OPTION_KEYS = ("limits",)

    @classmethod
    def from_spec(cls, spec: RobotSpec, *, noise_scale: float, source: str):
        """The robot a scenario's ``robot:`` mapping asks for: radius and ``limits`` (its
        noise is set by its constants)."""
        unknown = set(spec.options) - set(cls.OPTION_KEYS)
        if unknown:
            raise ScenarioError(
                f"{source}: field 'robot' has unknown keys {sorted(unknown)} for the "
                "quadrotor (its noise is set by its constants)"
            )
        limits = cls.limits_from_spec(spec.options.get("limits", "on"), "robot.limits", source)
        try:
            return cls(radius=spec.radius, noise_scale=noise_scale, limits=limits)
        except LQGObsError as exc:
            if isinstance(exc, ScenarioError):
                raise
            raise ScenarioError(f"{source}: field 'robot': {exc}") from exc

    @classmethod
    def default_limits(cls) -> tuple[Limits, np.ndarray]:
        """``(limits, ū)``: the default ``Limits`` (``quadrotor_limits``) and the hover input
        (4,) of the default ``QuadrotorParams``."""
        params = QuadrotorParams()
        return quadrotor_limits(params), params.hover_input()

    @classmethod
    def limits_from_spec(cls, raw, key: str, source: str, params=None) -> Limits | None:
        """The ``Limits`` of a scenario's ``limits`` field ``raw`` (named ``key``; see the
        module doc), or None for ``off``."""
        given = limits_requested(raw, key, source, LIMIT_KEYS)
        if given is None:
            return None
        P = QuadrotorParams() if params is None else params
        thrust = _thrust_range(given.get("thrust", "default"), f"{key}.thrust", source, P)
        rate = (
            limit_values(given["body_rate"], 3, f"{key}.body_rate", source)
            if "body_rate" in given
            else BODY_RATE_LIMIT
        )
        tilt = TILT_LIMIT
        if "tilt" in given:
            tilt = given["tilt"]
            if tilt is not None:
                tilt = limit_number(tilt, f"{key}.tilt", source)
                if tilt >= np.pi / 2:
                    raise ScenarioError(
                        f"{source}: field '{key}.tilt' must be < π/2 rad (a tilt the hover "
                        f"model can hold), got {given['tilt']!r}"
                    )
        share = limit_share(given, f"{key}.share", source)
        return quadrotor_limits(P, thrust=thrust, body_rate=rate, tilt=tilt, share=share)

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

    def limit_report(self, states, commanded) -> dict:
        """What the quadrotor did, over true states (N, 13) and commanded inputs (N, 4) logged
        at the same instants: ``max_commanded_body_rate`` (rad/s, largest |w*_i| before
        saturation), ``min_commanded_thrust`` / ``max_commanded_thrust`` (N, before
        saturation), ``min_applied_thrust`` / ``max_applied_thrust`` (N, after it),
        ``max_body_rate`` (rad/s, largest true |w_i|), ``max_tilt_rad`` (largest true tilt,
        ``true_tilt``), ``max_rotor_force`` / ``min_rotor_force`` (N, the state φ) and
        ``max_speed_mps``."""
        u = np.asarray(commanded, dtype=float).reshape(-1, INPUT_SIZE)
        x = np.asarray(states, dtype=float).reshape(-1, STATE_SIZE)
        applied = applied_input(self.limits, u)

        def ext(values, fn):
            return finite_or_none(fn(values)) if values.size else None

        return {
            "max_commanded_body_rate": ext(np.abs(u[:, :3]), np.max),
            "min_commanded_thrust": ext(u[:, 3], np.min),
            "max_commanded_thrust": ext(u[:, 3], np.max),
            "min_applied_thrust": ext(applied[:, 3], np.min),
            "max_applied_thrust": ext(applied[:, 3], np.max),
            "max_body_rate": ext(np.abs(x[:, STATE_W]), np.max),
            "max_tilt_rad": ext(true_tilt(x), np.max),
            "min_rotor_force": ext(x[:, STATE_PHI.start], np.min),
            "max_rotor_force": ext(x[:, STATE_PHI.start], np.max),
            "max_speed_mps": ext(np.linalg.norm(x[:, STATE_V], axis=1), np.max),
        }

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


def _thrust_range(value, key: str, source: str, params: QuadrotorParams):
    """A scenario's ``thrust: [LO, HI]`` (N, field ``key``): ``"default"`` kept, None (no
    bound) kept, else 0 ≤ LO < m g < HI, both finite."""
    if value is None or (isinstance(value, str) and value == "default"):
        return value
    if not isinstance(value, (list, tuple)) or len(value) != 2:
        raise ScenarioError(
            f"{source}: field '{key}' must be [LO, HI] in N (such as [0, 9.8]), got {value!r}"
        )
    lo = limit_number(value[0], f"{key}[0]", source, lower=None)
    hi = limit_number(value[1], f"{key}[1]", source)
    if lo > hi:
        raise ScenarioError(f"{source}: field '{key}': the lower bound {lo:g} is above {hi:g}")
    hover = params.hover_force()
    if not lo < hover < hi:
        raise ScenarioError(
            f"{source}: field '{key}' [{lo:g}, {hi:g}] N cannot hover: the hover force m g = "
            f"{hover:.4g} N must lie strictly inside it"
        )
    return lo, hi
