"""Linear models of the quadrotor about hover (docs/method.md §5, §6), from Drake's linearisation.

Absolute coordinates. Hover at any position ``p₀`` is a steady state, ``x̄(p₀) = (p₀, 0, 0, 0,
m g)`` with ``ū = (0, 0, 0, m g)``, and the dynamics do not depend on the position: ∂f/∂p = 0, so
A, B and V are the same at every hover. The deviation model about ``x̄(p₀)``,
``d/dt (x − x̄) = A (x − x̄) + B (u − ū)``, therefore also holds in the *absolute* coordinates

    x_lin = (p, v, r, w, φ − m g),   u_lin = u − ū,

because ``A x̄(p₀) = A (p₀, 0, …, 0) = 0`` (A's position columns vanish). Then the configuration
``C x_lin = p`` is absolute, the steady state at a target c is ``x_lin = X_c c`` with
``X_c = [I; 0]`` and ``u_lin = 0``, and the LQR law in deviation coordinates about any hover,
``u = ū − L (x̂ − x̄) + E (c − c̄)`` with ``E = L X_c``, equals ``u = ū − L x_lin(x̂) + E c``
(the ``p₀`` terms cancel: ``L x̄_lin(p₀) = L X_c p₀ = E c̄``). The prediction tables then give
``μ(t, c) = CF(t) x_lin(x̂) + CG(t) c`` with no per-linearisation offset.

Only the camera rows of H depend on the position (the image position and apparent radius of the
ball seen from ``p_bar``); the Kalman gain and prediction tables are therefore cached per
position cell (``cache.py``), while the LQR gains (A, B, Q, R only) are computed once. Drake's
``Linearize`` gives the model at one reference hover (``linearize_hover``); every other cell
takes it and replaces H's camera rows by their analytic Jacobian (``hover_linearization_at``).

Cost. ``QUADROTOR_Q`` weighs the position error only (a pure configuration cost, docs/method.md
§1), with the vertical axis four times stiffer than the horizontal ones: altitude is held by the
fast thrust loop, and a stiff altitude hold keeps the unmodelled height loss of a banked turn
small. ``(A, Q^½ C)`` is not detectable: the yaw angle r_z is an undamped integrator that the
position never sees, so the CARE has no stabilising solution. ``REGULARIZING_STATE_COST`` = 1e-3
on every non-position state makes it detectable; it places the yaw mode at −0.032 s⁻¹ (a ~32 s
time constant, irrelevant to the position) and moves the other closed-loop poles by < 1 %.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np
from pydrake.math import DiscreteAlgebraicRiccatiEquation
from pydrake.systems.controllers import LinearQuadraticRegulator
from pydrake.systems.primitives import Linearize

from ...core.model.linear import pbh_uncontrollable_modes, pbh_unobservable_modes
from ...core.model.prediction import discrete_step
from ...errors import ModelError, NumericalError
from .params import MEASUREMENT_SIZE, MOTION_NOISE_SIZE, QuadrotorParams
from .plant import STATE_PHI, STATE_SIZE, QuadrotorPlant, hover_state
from .sensors import QuadrotorSensors, quadrotor_measurement

#: Position cost Q (3, 3), m⁻²: pure configuration cost, altitude 4x stiffer (see module doc).
QUADROTOR_Q = np.diag([4.0, 4.0, 16.0])
#: Input cost R (4, 4) on (w* (rad/s)², φ* (N²)). With Q this gives horizontal closed-loop
#: poles at 2.4 s⁻¹ (damping ≥ 0.5, the Butterworth pattern of a pure position cost), a 33°
#: peak bank for a 3 m step and a steady hover wobble of ~5 cm at the realistic noise.
QUADROTOR_R = np.diag([1.0, 1.0, 1.0, 0.25])
#: Weight of the regularising cost on the 10 non-position states (see module doc).
REGULARIZING_STATE_COST = 1e-3

#: C (3, 13): the configuration (position) of the state.
C_POSITION = np.hstack([np.eye(3), np.zeros((3, STATE_SIZE - 3))])
#: X_c (13, 3): the steady state at target c is x_lin = X_c c (hover at c).
X_TARGET = C_POSITION.T.copy()


def to_linear_coordinates(x, params: QuadrotorParams) -> np.ndarray:
    """``x_lin = (p, v, r, w, φ − m g)`` (..., 13) of states x (..., 13)."""
    out = np.array(x, dtype=float)
    out[..., STATE_PHI] -= params.hover_force()
    return out


@dataclass(frozen=True)
class HoverLinearization:
    """Drake's linearisation at hover over ``position`` (3,), m.

    ``A`` (13, 13), ``B`` (13, 4), ``V`` = ∂f/∂m (13, 7), ``H`` (13, 13), ``W`` = ∂h/∂n
    (13, 13); ``x_bar`` (13,), ``u_bar`` (4,), ``z_bar = h(x̄)`` (13,).
    """

    position: np.ndarray
    x_bar: np.ndarray
    u_bar: np.ndarray
    z_bar: np.ndarray
    A: np.ndarray
    B: np.ndarray
    V: np.ndarray
    H: np.ndarray
    W: np.ndarray


def _checked_position(position, P: QuadrotorParams) -> np.ndarray:
    """``position`` as a finite (3,) array away from the camera's height, else ``ModelError``."""
    p = np.asarray(position, dtype=float).reshape(-1)
    if p.shape != (3,) or not np.all(np.isfinite(p)):
        raise ModelError(f"quadrotor: hover position must be 3 finite numbers, got {position!r}")
    if abs(p[2] - P.p_bar[2]) < 1e-3:
        raise ModelError(f"quadrotor: hover at {p.tolist()} is at the camera's height")
    return p


def linearize_hover(position, params: QuadrotorParams | None = None) -> HoverLinearization:
    """Linearise plant and sensors at hover over ``position`` (3,) with Drake's ``Linearize``.

    Raises ``ModelError`` naming the position if it is not finite or is at the camera's
    height (where the image position is undefined).
    """
    P = QuadrotorParams() if params is None else params
    p = _checked_position(position, P)
    x_bar = hover_state(p, P)
    u_bar = P.hover_input()
    plant = QuadrotorPlant(P)
    ctx = plant.CreateDefaultContext()
    ctx.SetContinuousState(x_bar)
    plant.u_port.FixValue(ctx, u_bar)
    plant.motion_noise_port.FixValue(ctx, np.zeros(MOTION_NOISE_SIZE))
    out = plant.state_port.get_index()
    lin_u = Linearize(plant, ctx, input_port_index=plant.u_port.get_index(), output_port_index=out)
    lin_m = Linearize(
        plant, ctx, input_port_index=plant.motion_noise_port.get_index(), output_port_index=out
    )
    sensors = QuadrotorSensors(P)
    sctx = sensors.CreateDefaultContext()
    sensors.state_port.FixValue(sctx, x_bar)
    sensors.measurement_noise_port.FixValue(sctx, np.zeros(MEASUREMENT_SIZE))
    z_bar = sensors.z_port.Eval(sctx).copy()
    H = Linearize(sensors, sctx, input_port_index=sensors.state_port.get_index()).D()
    W = Linearize(sensors, sctx, input_port_index=sensors.measurement_noise_port.get_index()).D()
    return HoverLinearization(
        p.copy(), x_bar, u_bar, z_bar, lin_u.A(), lin_u.B(), lin_m.B(), H.copy(), W.copy()
    )


def camera_jacobian(position, params: QuadrotorParams | None = None) -> np.ndarray:
    """∂(b, ρ)/∂p (3, 3) of the camera rows of z at hover over ``position`` (3,), m → per m.

    With ``r = p − p̄`` and ``d = |r|``: ``b = (r_x / r_z, r_y / r_z)`` gives the rows
    ``(1/r_z, 0, −r_x/r_z²)`` and ``(0, 1/r_z, −r_y/r_z²)``; ``ρ = arcsin(ρ_b / d)`` gives
    ``−ρ_b r / (d² √(d² − ρ_b²))``. At hover these are the only entries of H that depend on
    the position (the attitude is level, the velocity zero).
    """
    P = QuadrotorParams() if params is None else params
    rel = np.asarray(position, dtype=float).reshape(3) - P.camera_position
    rz = rel[2]
    d2 = float(rel @ rel)
    out = np.zeros((3, 3))
    out[0] = (1.0 / rz, 0.0, -rel[0] / rz**2)
    out[1] = (0.0, 1.0 / rz, -rel[1] / rz**2)
    out[2] = -P.rho_b * rel / (d2 * np.sqrt(d2 - P.rho_b**2))
    return out


def hover_linearization_at(
    position, reference: HoverLinearization, params: QuadrotorParams | None = None
) -> HoverLinearization:
    """The linearisation at hover over ``position`` (3,) from ``reference`` (Drake's, at any
    hover, for the same ``params``) without another ``Linearize``: A, B, V, W are the
    reference's (they do not depend on the position, module doc) and H is the reference's with
    its camera rows from ``camera_jacobian``. Matches ``linearize_hover`` to round-off (tested
    to 1e-9), ~50x cheaper. Raises ``ModelError`` as ``linearize_hover`` does.
    """
    P = QuadrotorParams() if params is None else params
    p = _checked_position(position, P)
    x_bar = hover_state(p, P)
    H = reference.H.copy()
    H[0:3, 0:3] = camera_jacobian(p, P)
    z_bar = quadrotor_measurement(x_bar, None, P)
    return HoverLinearization(
        p.copy(), x_bar, reference.u_bar, z_bar, reference.A, reference.B, reference.V, H,
        reference.W,
    )  # fmt: skip


def check_hover_model(lin: HoverLinearization, *, controllability: bool = True) -> None:
    """PBH tests: raise ``ModelError`` naming the position if (A, B) is not controllable or
    (A, H) not observable. ``controllability=False`` skips the first (A, B being the same at
    every hover, one check serves all)."""
    where = f"quadrotor hover at {np.round(lin.position, 4).tolist()}"
    bad = pbh_uncontrollable_modes(lin.A, lin.B) if controllability else []
    if bad:
        raise ModelError(
            f"{where}: (A, B) is not controllable; modes {', '.join(f'{z:.4g}' for z in bad)}"
        )
    bad = pbh_unobservable_modes(lin.A, lin.H)
    if bad:
        raise ModelError(
            f"{where}: (A, H) is not observable; modes {', '.join(f'{z:.4g}' for z in bad)}"
        )


@dataclass(frozen=True)
class HoverLQR:
    """LQR gains of the hover model: ``u = ū − L x_lin + E c``.

    ``L`` (4, 13), ``E`` = L X_c (4, 3), ``S`` (13, 13) the CARE solution, ``Qx`` (13, 13) the
    full state cost CᵀQC + regularisation, ``Q`` (3, 3), ``R`` (4, 4).
    """

    A: np.ndarray
    B: np.ndarray
    Q: np.ndarray
    R: np.ndarray
    Qx: np.ndarray
    L: np.ndarray
    E: np.ndarray
    S: np.ndarray

    @cached_property
    def closed_loop_eigenvalues(self) -> np.ndarray:
        """Eigenvalues (13,) of A − B L, 1/s."""
        return np.linalg.eigvals(self.A - self.B @ self.L)


def hover_lqr(
    A,
    B,
    *,
    Q=QUADROTOR_Q,
    R=QUADROTOR_R,
    regularization: float = REGULARIZING_STATE_COST,
    name: str = "quadrotor",
) -> HoverLQR:
    """LQR for ``(A, B)`` with position cost Q plus ``regularization`` on the other states."""
    A, B = np.asarray(A, dtype=float), np.asarray(B, dtype=float)
    Q, R = np.asarray(Q, dtype=float), np.asarray(R, dtype=float)
    others = np.eye(STATE_SIZE) - C_POSITION.T @ C_POSITION
    Qx = C_POSITION.T @ Q @ C_POSITION + regularization * others
    try:
        L, S = LinearQuadraticRegulator(A, B, Qx, R)
    except RuntimeError as exc:
        raise ModelError(f"{name}: LQR failed ({exc}); is (A, Q^½C) detectable?") from exc
    res = A.T @ S + S @ A - S @ B @ np.linalg.solve(R, B.T @ S) + Qx
    if np.max(np.abs(res)) > 1e-8 * max(1.0, np.max(np.abs(S))):
        raise NumericalError(f"{name}: LQR Riccati residual {np.max(np.abs(res)):.3g}")
    if np.max(np.linalg.eigvals(A - B @ L).real) >= 0:
        raise ModelError(f"{name}: LQR closed loop is not stable")
    return HoverLQR(A, B, Q, R, Qx, L, L @ X_TARGET, S)


@dataclass(frozen=True)
class DiscreteKalman:
    """Steady-state discrete-time Kalman filter of the model sampled every ``dt`` s.

    Model: ``x_{k+1} = F x_k + (B part) + w_k``, ``w_k ~ N(0, Qd)``; ``z_k = H x_k + n_k``,
    ``n_k ~ N(0, Nd)``. ``P_minus`` (n, n) solves the filter DARE (prior covariance just before
    an update), ``K`` (n, k) is the *filter-form* gain ``x̂⁺ = x̂⁻ + K (z − H x̂⁻)``, ``P_plus``
    = (I − K H) P⁻ the posterior covariance just after an update. Drake's
    ``DiscreteTimeSteadyStateKalmanFilter`` returns the predictor-form gain ``F K``.
    """

    F: np.ndarray
    Qd: np.ndarray
    H: np.ndarray
    Nd: np.ndarray
    dt: float
    P_minus: np.ndarray
    P_plus: np.ndarray
    K: np.ndarray

    def riccati_residual(self) -> float:
        """Max-abs residual of the DARE ``P⁻ = F (P⁻ − P⁻Hᵀ(HP⁻Hᵀ+N)⁻¹HP⁻) Fᵀ + Qd``, relative."""
        Pm, F, H = self.P_minus, self.F, self.H
        S = H @ Pm @ H.T + self.Nd
        rhs = F @ (Pm - Pm @ H.T @ np.linalg.solve(S, H @ Pm)) @ F.T + self.Qd
        return float(np.max(np.abs(rhs - Pm)) / max(np.max(np.abs(Pm)), 1e-300))


def discrete_kalman(A, H, motion_density, Nd, dt: float, *, name: str = "quadrotor"):
    """Steady-state discrete Kalman filter for ``ẋ = A x + B u + w`` (w white, density
    ``motion_density`` (n, n)) sampled exactly every ``dt`` s with per-sample measurement
    covariance ``Nd`` (k, k). Returns a ``DiscreteKalman``.
    """
    A = np.asarray(A, dtype=float)
    n = A.shape[0]
    F, _, Qd = discrete_step(A, np.zeros((n, 1)), np.asarray(motion_density, dtype=float), dt)
    return kalman_from_discrete(F, Qd, H, Nd, dt, name=name)


def kalman_from_discrete(F, Qd, H, Nd, dt: float, *, name: str = "quadrotor") -> DiscreteKalman:
    """As ``discrete_kalman`` for an already discretised model: ``F`` (n, n), ``Qd`` (n, n)."""
    F, Qd = np.asarray(F, dtype=float), np.asarray(Qd, dtype=float)
    H, Nd = np.asarray(H, dtype=float), np.asarray(Nd, dtype=float)
    n = F.shape[0]
    try:
        # Drake's DARE is the control form AᵀXA − X − AᵀXB(BᵀXB+R)⁻¹BᵀXA + Q = 0; the filter's
        # prior covariance is its dual with (A, B) → (Fᵀ, Hᵀ).
        Pm = DiscreteAlgebraicRiccatiEquation(F.T, H.T, Qd, Nd)
    except RuntimeError as exc:
        raise ModelError(f"{name}: discrete Kalman Riccati equation failed ({exc})") from exc
    Pm = 0.5 * (Pm + Pm.T)
    S = H @ Pm @ H.T + Nd
    K = np.linalg.solve(S, H @ Pm).T
    IKH = np.eye(n) - K @ H
    # Joseph form: symmetric and PSD to round-off.
    Pp = IKH @ Pm @ IKH.T + K @ Nd @ K.T
    kf = DiscreteKalman(F, Qd, H, Nd, float(dt), Pm, 0.5 * (Pp + Pp.T), K)
    if kf.riccati_residual() > 1e-8:
        raise NumericalError(
            f"{name}: discrete Kalman Riccati residual {kf.riccati_residual():.3g}"
        )
    return kf
