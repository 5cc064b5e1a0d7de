"""LQG-Obstacles for a Drake plant the user already has: ``add_lqg_obstacle_controller``.

The user's plant (a ``LeafSystem`` templated for AutoDiff, a ``Diagram``, a
``MultibodyPlant``, Drake's ``QuadrotorPlant``) stays in the user's diagram. This module
linearises it about an operating point (x̄, ū) with Drake's ``FirstOrderTaylorApproximation``
(A, B from the actuation input, H from the measurement output), designs the LQR gains and the
steady-state Kalman filter (``core.model.linear``, docs/method.md §1), tabulates the prediction
(``core.model.prediction``, §2), and adds one ``Diagram`` with the filter, the LQG law, an optional
input saturation and the LQG-Obstacle selector (``systems.selector``), connected to the plant.

Coordinates. The linear model is of the deviation δx = x − x̄. Its tables predict the
configuration of the linear coordinates ``x_lin = x − x̄ + P c̄`` (c̄ the configuration at x̄,
P (n, d) directions with A P = 0 and C P = I: moving the robot along them changes nothing of
its linear dynamics, as for a translation of a mobile base or a quadrotor), so that the
targets, the guiding path and the obstacles are all in the world's absolute coordinates.
An operating point whose configuration is 0 needs no P.

Relinearised (``operating_point`` a callback ``key -> (x̄, ū)``, ``cell_key(x̂) -> key``): the
plant is linearised per cell on first use (``selector_robot.RelinearizedRobot``); the
selector's ``"linearization"`` output carries the key of the cell it chose with, and the
filter and law (``systems.cell_lqg``) apply that cell's model and gains, as the package's
quadrotor does (docs/method.md §6 (b)).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from pydrake.systems.framework import DiagramBuilder, InputPort, OutputPort, PortDataType
from pydrake.systems.primitives import (
    Adder,
    ConstantVectorSource,
    FirstOrderTaylorApproximation,
    Integrator,
    MatrixGain,
    Multiplexer,
    Saturation,
)
from scipy.linalg import null_space

from .core.model.limits import Limits
from .core.model.linear import ClosedLoop, LinearGaussianModel, as_matrix, check_psd, closed_loop
from .core.model.prediction import DEFAULT_TIME_STEP, prediction_tables
from .core.selection.policy import SelectionPolicy
from .core.selection.selection import GuidingPath
from .errors import LQGObsError, ModelError
from .robots.base import LoopCell
from .scene import ObstacleReader
from .selector_robot import LinearizedRobot, RelinearizedRobot, SelectorRobot
from .systems.cell_lqg import CellKalmanFilter, CellLQGLaw
from .systems.linear import linear_controller
from .systems.selector import LQGObstacleSelector

__all__ = [
    "CellModel",
    "LQGObstacleController",
    "LinearizedPlant",
    "add_lqg_obstacle_controller",
]

#: Largest ‖f(x̄, ū)‖∞ (state units per s) accepted at an operating point: an equilibrium.
EQUILIBRIUM_TOLERANCE = 1e-6


@dataclass(frozen=True)
class LinearizedPlant:
    """A plant's first-order model about (x̄, ū): ``ẋ ≈ A δx + B δu + V m``,
    ``z ≈ z̄ + H δx``. ``A`` (n, n), ``B`` (n, m), ``V`` (n, r), ``H`` (k, n), ``z_bar`` (k,),
    ``x_bar`` (n,), ``u_bar`` (m,)."""

    A: np.ndarray
    B: np.ndarray
    V: np.ndarray
    H: np.ndarray
    z_bar: np.ndarray
    x_bar: np.ndarray
    u_bar: np.ndarray


@dataclass(frozen=True)
class LQGObstacleController:
    """What ``add_lqg_obstacle_controller`` added: the ``diagram`` (one subsystem of the
    user's builder) and in it the ``estimator``, ``controller`` (the LQG law),
    ``saturation`` (None without input bounds) and ``selector``; the ``robot``
    (``selector_robot.LinearizedRobot``, or ``RelinearizedRobot`` for a relinearised plant),
    ``policy`` (``core.selection.policy.SelectionPolicy``), ``linearization`` (``LinearizedPlant``)
    and ``closed_loop`` (``core.model.linear.ClosedLoop``) of the operating point (of the start's
    cell when relinearised).

    Ports of ``diagram``: ``measurement`` (input, k), ``geometry_query`` (input, the
    SceneGraph's query object), ``actuation`` (output, m: the input to apply), ``target``
    (output, d, m), ``status`` (output, ``systems.selector.STATUS_FIELDS``), ``x_hat``
    (output, n).
    """

    diagram: object
    estimator: object
    controller: object
    saturation: object
    selector: LQGObstacleSelector
    robot: SelectorRobot
    policy: SelectionPolicy
    linearization: LinearizedPlant
    closed_loop: ClosedLoop
    measurement_input: InputPort
    geometry_query_input: InputPort
    actuation_output: OutputPort
    target_output: OutputPort
    status_output: OutputPort
    x_hat_output: OutputPort


def _port_of(plant, port, kind: str, name: str):
    """``port`` (a port of ``plant`` or its name; None: the only vector port of ``kind``)."""
    ports = (
        [plant.get_input_port(i) for i in range(plant.num_input_ports())]
        if kind == "input"
        else [plant.get_output_port(i) for i in range(plant.num_output_ports())]
    )
    vector = [p for p in ports if p.get_data_type() == PortDataType.kVectorValued]
    if port is None:
        if len(vector) != 1:
            raise LQGObsError(
                f"{name}: the plant has {len(vector)} vector {kind} ports "
                f"({[p.get_name() for p in vector]}); name the one to use"
            )
        return vector[0]
    if isinstance(port, str):
        found = [p for p in vector if p.get_name() == port]
        if not found:
            raise LQGObsError(
                f"{name}: the plant has no vector {kind} port {port!r} "
                f"(it has {[p.get_name() for p in vector]})"
            )
        return found[0]
    wanted = InputPort if kind == "input" else OutputPort
    if not isinstance(port, wanted):
        raise LQGObsError(f"{name} must be an {kind} port of the plant or its name, got {port!r}")
    if not any(p is port or (p.get_index() == port.get_index() and _same(p, port)) for p in ports):
        raise LQGObsError(f"{name}: port {port.get_name()!r} is not a port of the plant")
    return port


def _same(a, b) -> bool:
    return a.get_system() is b.get_system()


def _vector(value, size: int, name: str) -> np.ndarray:
    arr = np.asarray(value, dtype=float).reshape(-1)
    if arr.shape != (size,) or not np.all(np.isfinite(arr)):
        raise LQGObsError(f"{name} must be {size} finite numbers, got {value!r}")
    return arr


def _linear_terms(plant, context, u_port, y_port):
    """``(A, B, f0, H, D, y0)`` of ``plant`` about ``context`` from ``u_port`` to ``y_port``."""
    affine = FirstOrderTaylorApproximation(
        plant,
        context,
        input_port_index=u_port.get_index(),
        output_port_index=y_port.get_index(),
    )
    return tuple(
        np.array(v, dtype=float)
        for v in (affine.A(), affine.B(), affine.f0(), affine.C(), affine.D(), affine.y0())
    )


def linearize_plant(plant, *, x_bar, u_bar, actuation, measurement, motion_noise):
    """The ``LinearizedPlant`` of a continuous-time ``plant`` about (``x_bar`` (n,), ``u_bar``
    (m,)): ``actuation`` and ``measurement`` are its input and output ports, ``motion_noise``
    an input port of the plant (its B is V) or a matrix V (n, r). Other vector inputs are held
    at 0. Raises ``ModelError`` naming ``operating_point`` if it is not an equilibrium and
    ``measurement`` if the output depends directly on the input."""
    n = plant.num_continuous_states()
    if n == 0 or plant.num_discrete_state_groups() > 0:
        raise ModelError(
            f"plant: a continuous-time plant is needed (it has {n} continuous states and "
            f"{plant.num_discrete_state_groups()} discrete state groups)"
        )
    x_bar = _vector(x_bar, n, "operating_point x̄")
    u_bar = _vector(u_bar, actuation.size(), "operating_point ū")
    context = plant.CreateDefaultContext()
    context.SetContinuousState(x_bar)
    for i in range(plant.num_input_ports()):
        port = plant.get_input_port(i)
        if port.get_data_type() == PortDataType.kVectorValued:
            port.FixValue(context, u_bar if port.get_index() == actuation.get_index() else
                          np.zeros(port.size()))  # fmt: skip
    A, B, f0, H, D, y0 = _linear_terms(plant, context, actuation, measurement)
    # Drake's affine form is ẋ = A x + B u + f0, y = C x + D u + y0 about (x̄, ū).
    xdot = f0 + A @ x_bar + B @ u_bar
    if np.max(np.abs(xdot), initial=0.0) > EQUILIBRIUM_TOLERANCE * max(1.0, np.max(np.abs(A))):
        raise ModelError(
            f"operating_point: (x̄, ū) is not an equilibrium of the plant "
            f"(‖ẋ‖∞ = {np.max(np.abs(xdot)):.3g}); give the state and input at rest"
        )
    z_bar = y0 + H @ x_bar + D @ u_bar
    if np.max(np.abs(D), initial=0.0) > 1e-12:
        raise ModelError(
            f"measurement: port {measurement.get_name()!r} depends directly on the actuation "
            "(D ≠ 0); give a measurement of the state"
        )
    if isinstance(motion_noise, InputPort):
        V = _linear_terms(plant, context, motion_noise, measurement)[1]
    else:
        V = as_matrix(motion_noise, "motion_noise V")
        if V.shape[0] != n:
            raise LQGObsError(f"motion_noise V must have {n} rows, got shape {V.shape}")
    return LinearizedPlant(A, B, V, H, z_bar, x_bar, u_bar)


def configuration_terms(configuration, x_bar):
    """``(C (d, n), c̄ (d,))``: the configuration map's Jacobian and value at ``x_bar``; a
    function is differentiated by central differences (step 1e-6 × max(1, |x̄_i|))."""
    if callable(configuration):
        value = np.asarray(configuration(x_bar), dtype=float).reshape(-1)
        c_bar = _vector(value, value.size, "configuration")
        C = np.empty((c_bar.size, x_bar.size))
        for i in range(x_bar.size):
            e = np.zeros(x_bar.size)
            e[i] = 1e-6 * max(1.0, abs(x_bar[i]))
            diff = np.asarray(configuration(x_bar + e), float) - configuration(x_bar - e)
            C[:, i] = diff / (2 * e[i])
    else:
        C = as_matrix(configuration, "configuration C")
        if C.shape[1] != x_bar.size:
            raise LQGObsError(
                f"configuration C must have {x_bar.size} columns (one per state), got {C.shape}"
            )
        c_bar = C @ x_bar
    if C.shape[0] not in (2, 3):
        raise LQGObsError(f"configuration must be 2-D or 3-D, got d = {C.shape[0]}")
    return C, c_bar


def translation_directions(A, C) -> np.ndarray:
    """P (n, d) with A P = 0 and C P = I (module doc), else ``ModelError`` naming
    ``operating_point``."""
    N = null_space(A)
    P = N @ np.linalg.pinv(C @ N) if N.size else np.zeros((A.shape[0], C.shape[0]))
    if not np.allclose(C @ P, np.eye(C.shape[0]), atol=1e-8):
        raise ModelError(
            "operating_point: its configuration is not 0 and the linear model is not invariant "
            "under a shift of the configuration; linearise about a state whose configuration is 0"
        )
    return P


def _pick_ports(builder, plant, *, actuation, measurement, actuation_sink, measurement_source):
    """The plant's actuation and measurement ports and where the controller connects."""
    if plant not in builder.GetSystems():
        raise LQGObsError("plant: add the plant to the builder before the controller")
    u_port = _port_of(plant, actuation, "input", "actuation")
    y_port = _port_of(plant, measurement, "output", "measurement")
    sink = u_port if actuation_sink is None else actuation_sink
    source = y_port if measurement_source is None else measurement_source
    if not isinstance(sink, InputPort) or sink.size() != u_port.size():
        raise LQGObsError(
            f"actuation_sink must be an input port of size {u_port.size()}, got {sink!r}"
        )
    if not isinstance(source, OutputPort) or source.size() != y_port.size():
        raise LQGObsError(
            f"measurement_source must be an output port of size {y_port.size()}, got {source!r}"
        )
    return u_port, y_port, sink, source


def affine_filter(lin: LinearizedPlant, K, x_hat0, *, name: str = "estimator"):
    """The steady-state Kalman filter about (x̄, ū) in the plant's own coordinates:
    ``x̂̇ = A (x̂ − x̄) + B (u − ū) + K (z − z̄ − H (x̂ − x̄))`` from ``x_hat0`` (n,). Inputs
    ``"z"`` (k), ``"u"`` (m); output ``"x_hat"`` (n). An ``Integrator`` fed back through
    ``MatrixGain`` s (it draws nothing from the diagram's random generator)."""
    A, B, H, K = lin.A, lin.B, lin.H, np.asarray(K, dtype=float)
    n, m = B.shape
    k = H.shape[0]
    drift = A - K @ H
    offset = -drift @ lin.x_bar - B @ lin.u_bar - K @ lin.z_bar
    builder = DiagramBuilder()
    mux = builder.AddNamedSystem("inputs", Multiplexer([k, m]))
    builder.ExportInput(mux.get_input_port(0), "z")
    builder.ExportInput(mux.get_input_port(1), "u")
    state = builder.AddNamedSystem("state", Integrator(n))
    state.set_default_integral_value(np.asarray(x_hat0, dtype=float))
    gains = (
        builder.AddNamedSystem("drift", MatrixGain(drift)),
        builder.AddNamedSystem("forcing", MatrixGain(np.hstack([K, B]))),
        builder.AddNamedSystem("offset", ConstantVectorSource(offset)),
    )
    total = builder.AddNamedSystem("sum", Adder(3, n))
    builder.Connect(state.get_output_port(), gains[0].get_input_port())
    builder.Connect(mux.get_output_port(0), gains[1].get_input_port())
    for i, system in enumerate(gains):
        builder.Connect(system.get_output_port(), total.get_input_port(i))
    builder.Connect(total.get_output_port(), state.get_input_port())
    builder.ExportOutput(state.get_output_port(), "x_hat")
    diagram = builder.Build()
    diagram.set_name(name)
    return diagram


def design_loop(lin: LinearizedPlant, C, *, M, N, Q, R, state_cost, name: str) -> ClosedLoop:
    """The LQG closed loop (``core.model.linear.closed_loop``) of the linearised plant with motion
    noise density ``M`` (r, r) through V, measurement noise density ``N`` (k, k), weights
    ``Q`` (d, d, default I), ``R`` (m, m, default I) and ``state_cost`` (n, n or None)."""
    d, m, k = C.shape[0], lin.B.shape[1], lin.H.shape[0]
    r = lin.V.shape[1]
    M = check_psd(M, "motion_noise_density M")
    N = check_psd(N, "measurement_noise N")
    if M.shape != (r, r):
        raise LQGObsError(f"motion_noise_density M must be {r}x{r} (V has {r} columns)")
    if N.shape != (k, k):
        raise LQGObsError(f"measurement_noise N must be {k}x{k} (the measurement has {k})")
    model = LinearGaussianModel(
        A=lin.A,
        B=lin.B,
        C=C,
        H=lin.H,
        motion_noise=lin.V @ M @ lin.V.T,
        measurement_noise=N,
        Q=np.eye(d) if Q is None else Q,
        R=np.eye(m) if R is None else R,
        state_cost=state_cost,
        name=name,
    )
    return closed_loop(model)


def _check_limits(limits, lin: LinearizedPlant):
    if limits is None:
        return None
    if not isinstance(limits, Limits):
        raise LQGObsError(f"limits must be a core.model.limits.Limits or None, got {limits!r}")
    if limits.num_inputs != lin.u_bar.size:
        raise LQGObsError(
            f"limits: {limits.num_inputs} input bounds for a plant of {lin.u_bar.size} inputs"
        )
    limits.check_inside(u=lin.u_bar, x=lin.x_bar, where="limits at the operating point")
    return limits


def _inner_diagram(model, robot, policy, reader, *, x_hat0, limits, period, name):
    """The controller's ``Diagram`` (ports: ``LQGObstacleController``) and its parts."""
    builder = DiagramBuilder()
    relinearized = isinstance(robot, RelinearizedRobot)
    key = robot.cell_key(x_hat0) if relinearized else ()
    n, m = model.lin.B.shape
    d, k = robot.dim, model.lin.H.shape[0]
    if relinearized:
        estimator = CellKalmanFilter(robot, x_hat0, key_size=len(key), sizes=(n, m, k))
        law = CellLQGLaw(robot, key_size=len(key), sizes=(n, m, d))
    else:
        estimator = affine_filter(model.lin, model.cell.closed_loop.K, x_hat0)
        L, E, x_offset, u_bar = robot.controller_gains()
        law = linear_controller(L, E, x_bar=x_offset, u_bar=u_bar)
    estimator = builder.AddNamedSystem("estimator", estimator)
    law = builder.AddNamedSystem("controller", law)
    selector = builder.AddNamedSystem(
        "selector",
        LQGObstacleSelector(
            policy, reader, num_states=n, initial_target=robot.configuration(x_hat0),
            initial_key=key, period=period,
        ),
    )  # fmt: skip
    if relinearized:
        for system in (estimator, law):
            builder.Connect(
                selector.GetOutputPort("linearization"), system.GetInputPort("linearization")
            )
    builder.ExportInput(estimator.GetInputPort("z"), "measurement")
    builder.ExportInput(selector.GetInputPort("geometry_query"), "geometry_query")
    builder.Connect(estimator.GetOutputPort("x_hat"), selector.GetInputPort("x_hat"))
    builder.Connect(estimator.GetOutputPort("x_hat"), law.GetInputPort("x_hat"))
    builder.Connect(selector.GetOutputPort("target"), law.GetInputPort("target"))
    actuation, saturation = _saturated(builder, law.GetOutputPort("u"), limits)
    builder.Connect(actuation, estimator.GetInputPort("u"))
    builder.ExportOutput(actuation, "actuation")
    builder.ExportOutput(selector.GetOutputPort("target"), "target")
    builder.ExportOutput(selector.GetOutputPort("status"), "status")
    builder.ExportOutput(estimator.GetOutputPort("x_hat"), "x_hat")
    diagram = builder.Build()
    diagram.set_name(name)
    return diagram, estimator, law, saturation, selector


def _saturated(builder, actuation, limits):
    """``(port, saturation)``: the actuation through a ``Saturation`` at the limits' input
    bounds (when one is finite), else as it is and None."""
    if limits is None or not np.any(np.isfinite(np.r_[limits.input_lower, limits.input_upper])):
        return actuation, None
    saturation = builder.AddNamedSystem(
        "saturation", Saturation(limits.input_lower, limits.input_upper)
    )
    builder.Connect(actuation, saturation.get_input_port(0))
    return saturation.get_output_port(0), saturation


def add_lqg_obstacle_controller(
    builder: DiagramBuilder,
    plant,
    *,
    scene_graph,
    obstacle_ids,
    path=None,
    goal=None,
    operating_point,
    configuration,
    radius: float,
    motion_noise_density,
    measurement_noise,
    motion_noise=None,
    actuation=None,
    measurement=None,
    actuation_sink=None,
    measurement_source=None,
    initial_estimate=None,
    Q=None,
    R=None,
    state_cost=None,
    p: float = 0.01,
    bound: str = "ellipsoid",
    limits: Limits | None = None,
    certify_limits: bool = False,
    input_limit=None,
    lookahead: float | None = None,
    candidate_spacing: float = 0.05,
    period: float = 1.0 / 30.0,
    time_step: float = DEFAULT_TIME_STEP,
    horizon: float | None = None,
    prefix: str = "",
    connect: bool = True,
    cell_key=None,
) -> LQGObstacleController:
    """Add an LQG-Obstacle controller for the user's ``plant`` to ``builder``.

    .. pydrake_system::

        name: LQGObstacleController
        input_ports:
        - measurement
        - geometry_query
        output_ports:
        - actuation
        - target
        - status
        - x_hat

    ``plant``: a continuous-time ``System`` already in ``builder`` with a vector actuation
    input (``actuation``: the port or its name; None: its only vector input) and a measurement
    output (``measurement``: likewise), of AutoDiff-convertible scalar type (Drake's C++
    systems, ``MultibodyPlant``, a ``TemplateSystem``). ``operating_point`` ``(x̄ (n,),
    ū (m,))``: an equilibrium to linearise about (``FirstOrderTaylorApproximation``); or a
    callback ``key -> (x̄, ū)`` with ``cell_key``, a function of the estimate (n,) returning
    its cell's key (a tuple of numbers): the plant is then relinearised per cell, each cell's
    loop built on first use, and the filter and law follow the cell the selector used
    (``systems.cell_lqg``; ``initial_estimate`` is then required).
    ``configuration``: the map from the state to the configuration in the world (m), a matrix
    C (d, n) or a function of a state (n,) (d = 2 or 3); ``radius`` (m): the sphere or disc
    that bounds the robot. ``motion_noise``: where the motion noise enters, an input port of
    the plant (None: the actuation input) or a matrix V (n, r); ``motion_noise_density`` M
    (r, r) and ``measurement_noise`` N (k, k): spectral densities (continuous white noise,
    units² · s). ``Q`` (d, d), ``R`` (m, m), ``state_cost`` (n, n): LQR weights
    (docs/method.md §1); ``initial_estimate`` (n,): the filter's start (default x̄).

    ``scene_graph``, ``obstacle_ids``: the SceneGraph and the obstacles' proximity geometry
    (``scene.register_obstacles``); ``path`` (w, d): the guiding path, its last point the goal,
    sampled every ``candidate_spacing`` m (or ``goal`` (d,): the straight line from the
    initial estimate's configuration); ``p``, ``bound``: the LQG-Obstacle's
    (docs/method.md §4); ``lookahead`` (m): only candidates this close are offered;
    ``input_limit``: the control obstacle's (``core.selection.policy.SelectionPolicy``); ``limits``
    (``core.model.limits.Limits``): the actuation is saturated at its input bounds; with
    ``certify_limits`` the policy certifies them too (their region, docs/method.md, "Limits and
    the trusted region"). Certification is off by default here: a plant whose predicted input
    at rest already spends the region's share of p (Drake's quadrotor with the example's
    noise) is otherwise blocked at its start. ``period`` (s): the selector's; ``time_step``,
    ``horizon`` (s): the tables'.

    With ``connect`` the controller's ``actuation`` drives ``actuation_sink`` (default the
    plant's actuation input), ``measurement_source`` (default the plant's measurement output)
    feeds ``measurement``, and the SceneGraph's query output feeds ``geometry_query``; put
    noise, sensors or a fault between them through these two. The diagram is named
    ``prefix + "lqg_obstacle_controller"``. Errors (``LQGObsError``) name the argument.

    Its length is its keywords and their description: the steps are the helpers it calls.
    """
    u_port, y_port, sink, source = _pick_ports(
        builder, plant, actuation=actuation, measurement=measurement,
        actuation_sink=actuation_sink, measurement_source=measurement_source,
    )  # fmt: skip
    noise = u_port if motion_noise is None else _noise_port(plant, motion_noise)

    def linearized(key=None):
        x_bar, u_bar = _operating_point(operating_point if key is None else operating_point(key))
        return linearize_plant(
            plant, x_bar=x_bar, u_bar=u_bar, actuation=u_port, measurement=y_port,
            motion_noise=noise,
        )  # fmt: skip

    kind = _check_relinearization(operating_point, cell_key, input_limit)
    design = dict(M=motion_noise_density, N=measurement_noise, Q=Q, R=R, state_cost=state_cost,
                  name=plant.get_name() or "plant")  # fmt: skip
    maker = CellMaker(configuration, radius, design, dict(time_step=time_step, horizon=horizon))
    robot, model = _robot_and_first_cell(
        kind, maker, linearized, cell_key, initial_estimate, lookahead=lookahead,
        num_states=plant.num_continuous_states(),
    )  # fmt: skip
    limits = _check_limits(limits, model.lin)
    x_hat0 = model.lin.x_bar if initial_estimate is None else initial_estimate
    x_hat0 = _vector(x_hat0, robot.num_states, "initial_estimate")
    path = _guiding_points(path, goal, robot.configuration(x_hat0))
    policy = _policy(robot, path, candidate_spacing, lookahead,
                     dict(p=p, bound=bound, input_limit=input_limit,
                          limits=limits if certify_limits else None))  # fmt: skip
    reader = ObstacleReader(obstacle_ids, robot.dim)
    world = reader.read(
        scene_graph.get_query_output_port().Eval(scene_graph.CreateDefaultContext())
    )
    policy.obstacle(model.cell, world).prepare()  # validates p, bound and the geometry
    period = float(period)
    if not (np.isfinite(period) and period > 0):
        raise LQGObsError(f"period must be > 0 s, got {period!r}")
    diagram, estimator, law, saturation, selector = _inner_diagram(
        model, robot, policy, reader, x_hat0=x_hat0, limits=limits, period=period,
        name=f"{prefix}lqg_obstacle_controller",
    )  # fmt: skip
    diagram = builder.AddNamedSystem(diagram.get_name(), diagram)
    if connect:
        builder.Connect(diagram.GetOutputPort("actuation"), sink)
        builder.Connect(source, diagram.GetInputPort("measurement"))
        builder.Connect(scene_graph.get_query_output_port(), diagram.GetInputPort("geometry_query"))
    return LQGObstacleController(
        diagram, estimator, law, saturation, selector, robot, policy, model.lin,
        model.cell.closed_loop, diagram.GetInputPort("measurement"),
        diagram.GetInputPort("geometry_query"), diagram.GetOutputPort("actuation"),
        diagram.GetOutputPort("target"), diagram.GetOutputPort("status"),
        diagram.GetOutputPort("x_hat"),
    )  # fmt: skip


def _robot_and_first_cell(kind, maker, linearized, cell_key, initial_estimate, *, lookahead,
                          num_states):  # fmt: skip
    """The ``LinearizedRobot`` (``kind`` ``"single"``) or ``RelinearizedRobot`` and the
    ``CellModel`` it starts in; ``linearized(key=None)`` is the plant's ``LinearizedPlant``."""
    if kind == "single":
        model = maker(linearized())
        robot = LinearizedRobot(
            model.cell, x_offset=model.x_offset, u_bar=model.u_bar,
            configuration_map=maker.configuration_map(model), lookahead=lookahead,
        )  # fmt: skip
        return robot, model
    x_start = _vector(initial_estimate, num_states, "initial_estimate")
    robot = RelinearizedRobot(
        lambda key: maker(linearized(key), key=key), cell_key,
        configuration_map=maker.configuration, radius=maker.radius, dim=None,
        num_states=num_states, lookahead=lookahead,
    )  # fmt: skip
    return robot, robot.model(robot.cell_key(x_start))


def _check_relinearization(operating_point, cell_key, input_limit) -> str:
    """``"single"`` (a pair (x̄, ū)) or ``"cells"`` (a callback and ``cell_key``)."""
    if not callable(operating_point):
        if cell_key is not None:
            raise LQGObsError("cell_key is only for an operating_point callback (key -> (x̄, ū))")
        return "single"
    if not callable(cell_key):
        raise LQGObsError(
            "cell_key must be a function of the estimate (n,) returning its cell's key (a tuple "
            f"of numbers) when operating_point is a callback, got {cell_key!r}"
        )
    if input_limit is not None:
        raise LQGObsError("input_limit is not supported with a relinearised operating_point")
    return "cells"


def _operating_point(operating_point):
    if not isinstance(operating_point, (tuple, list)):
        raise LQGObsError(
            f"operating_point must be a pair (x̄, ū) of arrays or a callback key -> (x̄, ū), "
            f"got {operating_point!r}"
        )
    if len(operating_point) != 2:
        raise LQGObsError(f"operating_point must be a pair (x̄, ū), got {len(operating_point)}")
    return operating_point


def _noise_port(plant, motion_noise):
    if isinstance(motion_noise, (InputPort, str)):
        return _port_of(plant, motion_noise, "input", "motion_noise")
    return motion_noise


@dataclass(frozen=True)
class CellModel:
    """One linearisation's loop: the ``cell`` (``LoopCell``), the ``lin`` (``LinearizedPlant``)
    it was designed for, ``x_offset`` (n,) (x̄ − P c̄, module doc) and ``u_bar`` (m,)."""

    cell: LoopCell
    lin: LinearizedPlant
    x_offset: np.ndarray
    u_bar: np.ndarray


class CellMaker:
    """Builds the ``CellModel`` of a ``LinearizedPlant``: the configuration map's Jacobian,
    the shift along the translation directions, the LQG design (``design_loop`` keywords
    ``design``) and the prediction tables (``prediction_tables`` keywords ``tables``)."""

    def __init__(self, configuration, radius, design: dict, tables: dict):
        try:
            radius = float(radius)
        except (TypeError, ValueError) as exc:
            raise LQGObsError(f"radius must be a number (m), got {radius!r}") from exc
        if not (np.isfinite(radius) and radius >= 0):
            raise LQGObsError(f"radius must be finite and >= 0 m, got {radius!r}")
        self.configuration, self.radius = configuration, radius
        self.design, self.tables = design, tables

    def configuration_map(self, model: CellModel):
        """The function given, else the matrix C."""
        if callable(self.configuration):
            return self.configuration
        return model.cell.closed_loop.model.C

    def __call__(self, lin: LinearizedPlant, *, key=()) -> CellModel:
        C, c_bar = configuration_terms(self.configuration, lin.x_bar)
        shift = np.zeros(lin.x_bar.size)
        if np.any(c_bar != 0):
            shift = translation_directions(lin.A, C) @ c_bar
        loop = design_loop(lin, C, **self.design)
        tables = prediction_tables(loop, **self.tables)
        cell = LoopCell(tuple(key), loop, tables, self.radius, C.shape[0])
        return CellModel(cell, lin, lin.x_bar - shift, lin.u_bar)


def _guiding_points(path, goal, start) -> np.ndarray:
    """The guiding path's points: ``path``, or the line ``start`` → ``goal``."""
    if (path is None) == (goal is None):
        raise LQGObsError("give the guiding path (path=) or its goal (goal=), exactly one")
    if path is not None:
        return path
    try:
        goal = np.asarray(goal, dtype=float).reshape(-1)
    except (TypeError, ValueError) as exc:
        raise LQGObsError(f"goal must be a point, got {goal!r}") from exc
    if goal.shape != start.shape:
        raise LQGObsError(f"goal must have {start.size} coordinates, got {goal.size}")
    return np.array([start, goal])


def _policy(robot, path, candidate_spacing, lookahead, options) -> SelectionPolicy:
    """The ``SelectionPolicy`` of ``robot`` along ``path`` (``options``: p, bound, ...)."""
    guiding = GuidingPath(path, candidate_spacing)
    if guiding.points.shape[1] != robot.dim:
        raise LQGObsError(
            f"path: points are {guiding.points.shape[1]}-D, the configuration {robot.dim}-D"
        )
    return SelectionPolicy(robot, guiding, **options, lookahead=lookahead)
