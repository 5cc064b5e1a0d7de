"""The acceleration-controlled disc robot of the paper (§V-B), planar, as a robot model.

State ``x = (p, v)`` ∈ R^{2d} (m, m/s), input ``u = a`` ∈ R^d (m/s²), configuration and
measurement ``p`` ∈ R^d (m), d = 2. Defaults are the paper's: ``Q = R = I``, motion noise
spectral density ``M = 0.01 I`` and measurement noise ``N = 0.01 I``. The linear model is
Drake's linearisation of the plant (``DoubleIntegratorPlant_``, a ``TemplateSystem``); the
closed loop is continuous (LQR and steady-state Kalman filter, ``docs/method.md``).
``DoubleIntegratorRobot`` is written for any d; ``point3d`` is the same robot in 3-D.

Limits (``limits``, on by default; docs/method.md, "Limits and the trusted region"): each
acceleration component within ±``ACCELERATION_LIMIT`` (3.0 m/s², the input bounds at which the
plant saturates) and each velocity component within ±``SPEED_LIMIT`` (2.0 m/s, state rows on
v, certified by the selector), with ``core.model.limits.DEFAULT_LIMIT_SHARE`` of p. A scenario
overrides them with ``limits: {acceleration: A, speed: V, share: S}`` (A and V a number or
one per axis, > 0; ``speed: null`` or ``acceleration: null``: no such bound) or turns them off
with ``limits: off``.
"""

from __future__ import annotations

from functools import cached_property

import numpy as np
from pydrake.systems.framework import BasicVector, BasicVector_, LeafSystem, LeafSystem_
from pydrake.systems.primitives import Linearize
from pydrake.systems.scalar_conversion import TemplateSystem

from ..core.model.limits import Limits
from ..core.model.linear import ClosedLoop, LinearGaussianModel, as_matrix, check_psd, closed_loop
from ..core.model.prediction import PredictionTables, prediction_tables
from ..errors import LQGObsError, ModelError, ScenarioError
from ..systems.estimators import SteadyStateKalmanFilterSystem, sampled_innovation_covariance
from ..systems.faults import add_sensor_faults
from ..systems.linear import linear_filter, linear_plant, linear_sensor
from ..systems.noise import NOISE_SAMPLE_PERIOD, add_noise, noise_scaling
from .base import (
    MODEL_NOISE_FLOOR,
    LoopCell,
    RobotSpec,
    RobotSystems,
    applied_input,
    check_numbers,
    finite_or_none,
    limit_share,
    limit_values,
    limits_requested,
)

#: Least eigenvalue (m²·s) of the measurement-noise density in the *model*: a singular one
#: (a perfect sensor) is raised to it, so that the Kalman filter stays well posed and its
#: bandwidth finite (~10 rad/s against the default motion noise); the simulation uses the
#: noise as given.
MEASUREMENT_NOISE_FLOOR = 1e-6
#: Per-sample outlier offset (m) of a position reading, far beyond the held measurement noise
#: (1.4 m per 5 ms sample at the paper's noise).
POSITION_OUTLIER = (50.0, -40.0, 30.0)
#: m/s², default bound on each acceleration component: a wheeled or small aerial robot's
#: traction and thrust margin (about 0.3 g), which the plant's actuators saturate at.
ACCELERATION_LIMIT = 3.0
#: m/s, default bound on each velocity component: an indoor robot's safe speed among people.
SPEED_LIMIT = 2.0
#: The keys of a double integrator's ``limits:`` mapping.
LIMIT_KEYS = ("acceleration", "speed", "share")
_AXES = "xyz"


def double_integrator_limits(
    dim: int, acceleration=ACCELERATION_LIMIT, speed=SPEED_LIMIT, share=None
) -> Limits:
    """The ``Limits`` of the d-D double integrator (x = (p, v), u = a): ``|a_i| ≤
    acceleration_i`` (m/s², a number or (d,); None: no bound) on the input and ``|v_i| ≤
    speed_i`` (m/s; None: no bound) on the state rows ``[0 I]``; ``share`` of p (None: the
    default)."""
    a = np.broadcast_to(np.inf if acceleration is None else np.asarray(acceleration, float), dim)
    v = np.broadcast_to(np.inf if speed is None else np.asarray(speed, float), dim)
    extra = {} if share is None else {"share": share}
    return Limits(
        input_lower=-a,
        input_upper=a.copy(),
        state_rows=np.hstack([np.zeros((dim, dim)), np.eye(dim)]),
        state_lower=-v,
        state_upper=v.copy(),
        input_names=tuple(f"acceleration_{_AXES[i]}" for i in range(dim)),
        state_names=tuple(f"velocity_{_AXES[i]}" for i in range(dim)),
        **extra,
    )


def _speeds(states, dim: int) -> tuple[float | None, float | None]:
    """(largest speed |v|, largest |v_i|) in m/s of states (N, 2d); None without any."""
    v = np.asarray(states, dtype=float)[:, dim : 2 * dim]
    if v.size == 0:
        return None, None
    return finite_or_none(np.linalg.norm(v, axis=1).max()), finite_or_none(np.abs(v).max())


def validate_noise_scale(value) -> float:
    """``value`` as a finite float ≥ 0, else ``ModelError`` naming it."""
    try:
        scale = float(value)
    except (TypeError, ValueError, OverflowError) as exc:
        raise ModelError(f"noise_scale must be a number, got {value!r}") from exc
    if not np.isfinite(scale) or scale < 0:
        raise ModelError(f"noise_scale must be finite and >= 0, got {value!r}")
    return scale


@TemplateSystem.define("DoubleIntegratorPlant_")
def DoubleIntegratorPlant_(T):
    """Template of the acceleration-controlled point ``ṗ = v``, ``v̇ = u`` (+ noise) in R^d."""

    class Impl(LeafSystem_[T]):
        """State (p, v) ∈ R^{2d} (m, m/s), by default ``initial_state`` (2d,); input ports
        ``"u"`` (d, m/s²) and ``"motion_noise"`` (2d, added to ẋ); output ``"state"`` (2d)."""

        def _construct(self, dim=2, initial_state=None, converter=None):
            LeafSystem_[T].__init__(self, converter)
            self.dim = int(dim)
            n = 2 * self.dim
            x0 = np.zeros(n) if initial_state is None else np.asarray(initial_state, dtype=float)
            self.initial_state = x0
            self.DeclareContinuousState(
                BasicVector_[T](np.array([T(v) for v in x0])), self.dim, self.dim, 0
            )
            self.u_input = self.DeclareVectorInputPort(name="u", size=self.dim)
            self.noise_input = self.DeclareVectorInputPort(name="motion_noise", size=n)
            self.state_output = self.DeclareVectorOutputPort(
                name="state",
                size=n,
                calc=self._calc_state,
                prerequisites_of_calc={self.xc_ticket()},
            )

        def _construct_copy(self, other, converter=None):
            Impl._construct(
                self, dim=other.dim, initial_state=other.initial_state, converter=converter
            )

        def DoCalcTimeDerivatives(self, context, derivatives):
            d = self.dim
            x = context.get_continuous_state_vector().CopyToVector()
            u = self.u_input.Eval(context)
            m = self.noise_input.Eval(context)
            xdot = np.concatenate([x[d:] + m[:d], u + m[d:]])
            derivatives.get_mutable_vector().SetFromVector(xdot)

        def _calc_state(self, context, output):
            output.SetFromVector(context.get_continuous_state_vector().CopyToVector())

    return Impl


DoubleIntegratorPlant = DoubleIntegratorPlant_[None]


class PositionSensor(LeafSystem):
    """Linear sensor ``z = H x + n``: input ports ``"state"`` (n) and ``"measurement_noise"``
    (k); output port ``"z"`` (k). ``H`` is (k, n)."""

    def __init__(self, H):
        super().__init__()
        self.H = np.asarray(H, dtype=float)
        k, n = self.H.shape
        self.state_input = self.DeclareVectorInputPort(name="state", size=n)
        self.noise_input = self.DeclareVectorInputPort(name="measurement_noise", size=k)
        self.z_output = self.DeclareVectorOutputPort(name="z", size=k, calc=self._calc_z)

    def _calc_z(self, context, output: BasicVector):
        output.SetFromVector(
            self.H @ self.state_input.Eval(context) + self.noise_input.Eval(context)
        )


def linearized_double_integrator(dim: int) -> tuple[np.ndarray, np.ndarray]:
    """``(A, B)`` (2d, 2d), (2d, d) of ``DoubleIntegratorPlant`` by Drake's ``Linearize``."""
    plant = DoubleIntegratorPlant(dim=dim)
    ctx = plant.CreateDefaultContext()
    plant.get_input_port(0).FixValue(ctx, np.zeros(dim))
    plant.get_input_port(1).FixValue(ctx, np.zeros(2 * dim))
    lin = Linearize(plant, ctx, input_port_index=plant.get_input_port(0).get_index())
    return lin.A().copy(), lin.B().copy()


class DoubleIntegratorRobot:
    """A disc/ball robot of ``radius`` (m) with acceleration input in R^d (see module doc).

    ``Q`` (d, d), ``R`` (d, d); ``motion_noise`` (2d, 2d) and ``measurement_noise`` (d, d):
    symmetric positive semidefinite spectral densities (default 0.01 I each); a singular
    measurement noise is raised to ``MEASUREMENT_NOISE_FLOOR`` in the model (the filter needs
    it definite) and simulated as given. ``noise_scale`` multiplies the noise standard
    deviations (covariances by its square). ``limits``: a ``core.model.limits.Limits`` of d
    inputs and 2d-column state rows, None (off: the unconstrained linear model) or
    ``"default"`` (``double_integrator_limits``, the default).
    """

    type_name = "double-integrator"
    dim = 2
    lookahead = None
    linearization_size = 0
    frame_period = None
    selector_period = 1.0 / 30.0

    def __init__(
        self,
        *,
        radius: float = 0.0,
        Q=None,
        R=None,
        motion_noise=None,
        measurement_noise=None,
        noise_scale: float = 1.0,
        limits: Limits | None | str = "default",
    ):
        d = self.dim
        try:
            radius = float(radius)
        except (TypeError, ValueError, OverflowError) as exc:
            raise ModelError(f"radius must be a number, got {radius!r}") from exc
        if not np.isfinite(radius) or radius < 0:
            raise ModelError(f"radius must be finite and >= 0, got {radius!r}")
        self.radius = radius
        self.noise_scale = validate_noise_scale(noise_scale)
        name = self.type_name
        self.A, self.B = linearized_double_integrator(d)
        Id = np.eye(d)
        self.C = np.hstack([Id, np.zeros((d, d))])
        self.H = self.C.copy()
        self.Q = Id if Q is None else as_matrix(Q, f"{name}: Q")
        self.R = Id if R is None else as_matrix(R, f"{name}: R")
        M0 = 0.01 * np.eye(2 * d) if motion_noise is None else motion_noise
        N0 = 0.01 * Id if measurement_noise is None else measurement_noise
        self.nominal_motion_noise = check_psd(M0, f"{name}: motion noise M")
        self.nominal_measurement_noise = check_psd(N0, f"{name}: measurement noise N")
        for mat, label, size in (
            (self.nominal_motion_noise, "motion noise M", 2 * d),
            (self.nominal_measurement_noise, "measurement noise N", d),
        ):
            if mat.shape != (size, size):
                raise ModelError(f"{name}: {label} must be {size}x{size}, got {mat.shape}")
        self.num_states = 2 * d
        self.num_inputs = d
        self.num_measurements = d
        self.num_configurations = d
        self.sensor_groups = {"position": np.arange(d)}
        self.default_outliers = {"position": POSITION_OUTLIER[:d]}
        self.limits = self._checked_limits(limits)

    def _checked_limits(self, limits) -> Limits | None:
        """``limits`` resolved (``"default"``: ``double_integrator_limits``), its sizes checked
        against the robot's, and the steady state (at rest, u = 0) inside it."""
        if isinstance(limits, str) and limits == "default":
            limits = double_integrator_limits(self.dim)
        if limits is None:
            return None
        if not isinstance(limits, Limits):
            raise ModelError(f"limits must be a Limits, None or 'default', got {limits!r}")
        rows = limits.state_rows
        if limits.num_inputs != self.num_inputs or (
            limits.num_state_rows and rows.shape[1] != self.num_states
        ):
            raise ModelError(
                f"{self.type_name}: limits must bound {self.num_inputs} inputs and rows of "
                f"{self.num_states} states, got {limits.num_inputs} and {rows.shape}"
            )
        limits.check_inside(np.zeros(self.num_inputs), np.zeros(self.num_states), where="rest")
        return limits

    # -- scenario configuration ------------------------------------------------------------
    OPTION_KEYS = ("motion_noise", "measurement_noise", "limits")

    @classmethod
    def from_spec(cls, spec: RobotSpec, *, noise_scale: float, source: str):
        """The robot a scenario's ``robot:`` mapping asks for; errors name file and field."""
        unknown = set(spec.options) - set(cls.OPTION_KEYS)
        if unknown:
            raise ScenarioError(f"{source}: field 'robot' has unknown keys {sorted(unknown)}")
        noise = {
            "limits": cls.limits_from_spec(spec.options.get("limits", "on"), "robot.limits", source)
        }
        for key in ("motion_noise", "measurement_noise"):
            if key in spec.options:
                try:
                    value = check_numbers(spec.options[key], f"robot.{key}", source)
                    noise[key] = check_psd(value, f"{source}: field 'robot.{key}'")
                except LQGObsError as exc:
                    raise ScenarioError(str(exc)) from exc
        try:
            return cls(radius=spec.radius, noise_scale=noise_scale, **noise)
        except LQGObsError as exc:
            if isinstance(exc, ScenarioError):
                raise
            raise ScenarioError(f"{source}: field 'robot': {exc}") from exc

    @classmethod
    def default_limits(cls) -> tuple[Limits, np.ndarray]:
        """``(limits, ū)``: the type's default ``Limits`` and its steady input (d,) (zero)."""
        return double_integrator_limits(cls.dim), np.zeros(cls.dim)

    @classmethod
    def limits_from_spec(cls, raw, key: str, source: str) -> Limits | None:
        """The ``Limits`` of a scenario's ``limits`` field ``raw`` (named ``key``; see the
        module doc), or None for ``off``."""
        given = limits_requested(raw, key, source, LIMIT_KEYS)
        if given is None:
            return None
        d = cls.dim
        values = {}
        for name, default in (("acceleration", ACCELERATION_LIMIT), ("speed", SPEED_LIMIT)):
            values[name] = (
                limit_values(given[name], d, f"{key}.{name}", source)
                if name in given
                else np.full(d, default)
            )
        share = limit_share(given, f"{key}.share", source)
        return double_integrator_limits(d, values["acceleration"], values["speed"], share)

    def limit_report(self, states, commanded) -> dict:
        """``max_acceleration`` (largest commanded |a_i|, m/s², before saturation),
        ``max_applied_acceleration`` (after it), ``max_speed_mps`` (largest |v|) and
        ``max_axis_speed_mps`` (largest |v_i|) over states (N, 2d) and commanded inputs
        (N, d) logged at the same instants."""
        u = np.asarray(commanded, dtype=float)
        applied = applied_input(self.limits, u)
        speed, axis = _speeds(states, self.dim)
        return {
            "max_acceleration": finite_or_none(np.abs(u).max()) if u.size else None,
            "max_applied_acceleration": (finite_or_none(np.abs(applied).max()) if u.size else None),
            "max_speed_mps": speed,
            "max_axis_speed_mps": axis,
        }

    # -- the linear Gaussian loop ----------------------------------------------------------
    @property
    def motion_noise(self) -> np.ndarray:
        """Simulated motion-noise spectral density (2d, 2d): nominal × noise_scale²."""
        return self.nominal_motion_noise * self.noise_scale**2

    @property
    def measurement_noise(self) -> np.ndarray:
        """Simulated measurement-noise spectral density (d, d): nominal × noise_scale²."""
        return self.nominal_measurement_noise * self.noise_scale**2

    @cached_property
    def model(self) -> LinearGaussianModel:
        """The linear Gaussian model the controller, filter and obstacle are designed for."""
        scale2 = max(self.noise_scale, MODEL_NOISE_FLOOR) ** 2
        N = self.nominal_measurement_noise * scale2
        least = float(np.linalg.eigvalsh(N).min())
        floor = MEASUREMENT_NOISE_FLOOR * scale2
        if least < floor:
            N = N + (floor - least) * np.eye(self.dim)
        return LinearGaussianModel(
            A=self.A,
            B=self.B,
            C=self.C,
            H=self.H,
            motion_noise=self.nominal_motion_noise * scale2,
            measurement_noise=N,
            Q=self.Q,
            R=self.R,
            name=self.type_name,
        )

    @cached_property
    def closed_loop(self) -> ClosedLoop:
        """LQR and Kalman gains and the augmented matrices (computed once, by Drake)."""
        return closed_loop(self.model)

    @cached_property
    def tables(self) -> PredictionTables:
        """Prediction tables of the continuous closed loop (``core.model.prediction``)."""
        return prediction_tables(self.closed_loop)

    @cached_property
    def loop_cell(self) -> LoopCell:
        """The one loop cell of this linear robot (key ``()``)."""
        return LoopCell((), self.closed_loop, self.tables, self.radius, self.dim)

    def cell_at(self, x_hat) -> LoopCell:
        """The loop cell at any estimate: the robot is linear (``loop_cell``)."""
        return self.loop_cell

    def cell_key(self, x_hat) -> tuple:
        """``()``: a single linear model."""
        return ()

    def warm_along(self, points) -> int:
        """Nothing to build ahead (one cell); returns 0."""
        return 0

    def cell(self, key) -> LoopCell:
        """The loop cell of ``key`` (only ``()``)."""
        return self.loop_cell

    def cached_keys(self) -> list:
        """Keys of the cells built so far: the one cell."""
        return [()]

    def state_from_configuration(self, position) -> np.ndarray:
        """The steady state at a position (d,): ``(p, 0)`` (2d,)."""
        return np.concatenate([np.asarray(position, dtype=float), np.zeros(self.dim)])

    def initial_state(self, start, start_velocity=None) -> np.ndarray:
        """``(start, start_velocity)`` (2d,): the state at ``start`` (d,), at rest by default."""
        v = np.zeros(self.dim) if start_velocity is None else np.asarray(start_velocity, float)
        return np.concatenate([np.asarray(start, dtype=float), v])

    def configuration(self, states) -> np.ndarray:
        """Positions (..., d) of states (..., 2d)."""
        return np.asarray(states)[..., : self.dim]

    def linear_coordinates(self, x_hat) -> np.ndarray:
        """The state itself: the model is linear about the origin."""
        return np.asarray(x_hat, dtype=float)

    def controller_gains(self):
        """``(L, E, x̄, ū)`` of ``u = −L x̂ + E c`` (x̄ = 0, ū = 0)."""
        loop = self.closed_loop
        return loop.L, loop.E, np.zeros(self.num_states), np.zeros(self.num_inputs)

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
        """Add ``plant``, ``motion_noise``, ``measurement_noise`` (with their ``_scaling``),
        ``sensors``, optional ``sensor_faults`` and ``estimator``, named with ``prefix``.

        The plant and sensors are Drake's C++ linear systems (``systems.linear``); so is the
        filter, unless ``faults`` has sensor faults: then it is the gated
        ``SteadyStateKalmanFilterSystem``, which rejects a faulty measurement (a reading the
        simulated Gaussian noise never gives, so the two filters agree on every other run)."""
        h = noise_sample_period
        scale2 = float(simulated_noise_scale) ** 2
        plant = builder.AddNamedSystem(
            f"{prefix}plant", linear_plant(self.A, self.B, initial_state)
        )
        motion = add_noise(
            builder,
            f"{prefix}motion_noise",
            noise_scaling(self.nominal_motion_noise * scale2, h),
            h,
        )
        measurement = add_noise(
            builder,
            f"{prefix}measurement_noise",
            noise_scaling(self.nominal_measurement_noise * scale2, h),
            h,
        )
        sensor = builder.AddNamedSystem(f"{prefix}sensors", linear_sensor(self.H))
        loop = self.closed_loop
        if faults is not None and faults.sensor_faults:
            filter_ = SteadyStateKalmanFilterSystem(
                self.A,
                self.B,
                self.H,
                loop.K,
                initial_state,
                innovation_covariance=sampled_innovation_covariance(
                    self.H, loop.P, loop.model.measurement_noise, h
                ),
                sample_period=h,
            )
        else:
            filter_ = linear_filter(self.A, self.B, self.H, loop.K, initial_state)
        estimator = builder.AddNamedSystem(f"{prefix}estimator", filter_)
        builder.Connect(motion.GetOutputPort("y0"), plant.GetInputPort("motion_noise"))
        builder.Connect(measurement.GetOutputPort("y0"), sensor.GetInputPort("measurement_noise"))
        builder.Connect(plant.GetOutputPort("state"), sensor.GetInputPort("state"))
        z, injector = add_sensor_faults(
            builder, self, faults, sensor.GetOutputPort("z"), prefix=prefix, period=h
        )
        return RobotSystems(plant, sensor, estimator, z, injector)


class PlanarRobot(DoubleIntegratorRobot):
    """The planar disc robot of the paper (§V-B): d = 2 (see the module doc)."""

    type_name = "planar"
    dim = 2
