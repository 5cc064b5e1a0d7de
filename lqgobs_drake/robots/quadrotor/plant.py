"""The 13-D quadrotor (docs/method.md §6): numpy dynamics and a scalar-convertible Drake plant.

State ``x = (p, v, r, w, phi)`` (13,): world position p (m), world velocity v (m/s), rotation
vector r (rad; ``R = exp([r])`` maps body to world), **body-frame** angular velocity w (rad/s)
and combined rotor force phi (N). Input ``u = (w*, phi*)`` (4,): commanded body rates (rad/s)
and force (N). Motion noise ``m`` (7,), ordered as in :mod:`.params`: world acceleration (3,
m/s^2), body angular acceleration (3, rad/s^2), force rate (1, N/s), each added to the
corresponding rate (so ``V = df/dm`` is constant, :func:`motion_noise_input_matrix`).

Angular-velocity convention: The model's ``r-dot = w + [r] w / 2 + (1 - (|r|/2)/tan(|r|/2)) [r]^2 w
/ |r|^2`` is the inverse *right* Jacobian of SO(3), i.e. ``d/dt exp([r]) = exp([r]) [w]`` with w
in the body frame (checked numerically in ``tests/robots/test_quadrotor_plant.py``). That is
the frame in which the gyro reads w and in which ``R^T`` expresses the accelerometer and
magnetometer.

The helpers work on float arrays and on object arrays of ``AutoDiffXd`` alike, and on batches:
any leading axes broadcast, the last axis is the vector's. Near ``|r| = 0`` the trigonometric
coefficients are replaced by Taylor series in ``|r|^2`` (never ``|r|`` itself, whose
derivative is undefined at 0), so AutoDiff derivatives are exact there too.
"""

from __future__ import annotations

import math

import numpy as np
from pydrake.autodiffutils import AutoDiffXd
from pydrake.systems.framework import BasicVector_, LeafSystem_
from pydrake.systems.scalar_conversion import TemplateSystem

from .params import (
    MOTION_NOISE_SIZE,
    NOISE_ACCEL,
    NOISE_ANG_ACCEL,
    NOISE_FORCE_RATE,
    QuadrotorParams,
)

STATE_SIZE = 13
INPUT_SIZE = 4
STATE_P = slice(0, 3)
STATE_V = slice(3, 6)
STATE_R = slice(6, 9)
STATE_W = slice(9, 12)
STATE_PHI = slice(12, 13)

_E3 = np.array([0.0, 0.0, 1.0])

# Below |r|^2 = 0.01 the Taylor series (terms to |r|^8) are exact to ~1e-17, while the closed
# forms lose ~1e-13 to cancellation at |r| = 0.1 and get worse as |r| shrinks.
_SMALL_THETA2 = 1e-2

# Taylor coefficients in t = |r|^2.
_SINC = (1.0, -1.0 / 6, 1.0 / 120, -1.0 / 5040, 1.0 / 362880)  # sin(th)/th
_COSC = (0.5, -1.0 / 24, 1.0 / 720, -1.0 / 40320, 1.0 / 3628800)  # (1 - cos th)/th^2
# (1 - (th/2) cot(th/2)) / th^2, from x cot x = 1 - x^2/3 - x^4/45 - 2x^6/945 - x^8/4725 - ...
_KINC = (1.0 / 12, 1.0 / 720, 1.0 / 30240, 1.0 / 1209600, 1.0 / 47900160)


def _value_of(e) -> float:
    if isinstance(e, AutoDiffXd):
        return e.value()
    try:
        return float(e)
    except TypeError as exc:
        raise TypeError(
            f"quadrotor model supports float and AutoDiffXd scalars, got {type(e).__name__}"
        ) from exc


def _values(a) -> np.ndarray:
    a = np.asarray(a)
    if a.dtype != object:
        return a.astype(float)
    return np.vectorize(_value_of, otypes=[float])(a)


def _horner(coeffs, t):
    acc = coeffs[-1] + 0 * t
    for c in reversed(coeffs[:-1]):
        acc = acc * t + c
    return acc


def _small_or_exact(theta2, series, exact):
    """``series(theta2)`` where |r| is small, ``exact(theta2)`` elsewhere, AutoDiff-safe.

    The branch is chosen on the value only; ``exact`` never sees a small argument (it gets a
    harmless 1 there), so no 0/0 ever reaches a derivative.
    """
    theta2 = np.asarray(theta2)
    small = _values(theta2) < _SMALL_THETA2
    # np.asarray: on 0-d object arrays numpy ufuncs return bare scalars.
    if np.all(small):
        return np.asarray(series(theta2))
    if not np.any(small):
        return np.asarray(exact(theta2))
    safe = np.where(small, 0 * theta2 + 1.0, theta2)
    return np.where(small, series(theta2), exact(safe))


def _sinc(theta2):
    def exact(t2):
        th = np.sqrt(t2)
        return np.sin(th) / th

    return _small_or_exact(theta2, lambda t: _horner(_SINC, t), exact)


def _cosc(theta2):
    def exact(t2):
        return (1.0 - np.cos(np.sqrt(t2))) / t2

    return _small_or_exact(theta2, lambda t: _horner(_COSC, t), exact)


def _kinematic_coefficient(theta2):
    def exact(t2):
        half = 0.5 * np.sqrt(t2)
        return (1.0 - half / np.tan(half)) / t2

    return _small_or_exact(theta2, lambda t: _horner(_KINC, t), exact)


def _cross(a, b):
    a = np.asarray(a)
    b = np.asarray(b)
    return np.stack(
        [
            a[..., 1] * b[..., 2] - a[..., 2] * b[..., 1],
            a[..., 2] * b[..., 0] - a[..., 0] * b[..., 2],
            a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0],
        ],
        axis=-1,
    )


def row_dot(a, b):
    """``Σ_i a[..., i] b[..., i]``: the dot product along the last axis (floats or AutoDiff)."""
    return (np.asarray(a) * np.asarray(b)).sum(axis=-1)


def hat(r) -> np.ndarray:
    """Cross-product matrix ``[r]`` (..., 3, 3) of r (..., 3): ``[r] v = r x v``."""
    r = np.asarray(r)
    z = 0 * r[..., 0]
    return np.stack(
        [
            np.stack([z, -r[..., 2], r[..., 1]], axis=-1),
            np.stack([r[..., 2], z, -r[..., 0]], axis=-1),
            np.stack([-r[..., 1], r[..., 0], z], axis=-1),
        ],
        axis=-2,
    )


def rotation_matrix(r) -> np.ndarray:
    """Rotation ``exp([r])`` (..., 3, 3) of rotation vectors r (..., 3) (rad), by Rodrigues."""
    r = np.asarray(r)
    theta2 = row_dot(r, r)
    K = hat(r)
    a = _sinc(theta2)[..., None, None]
    b = _cosc(theta2)[..., None, None]
    return np.eye(3) + a * K + b * np.matmul(K, K)


def rotate(r, v, transpose: bool = False) -> np.ndarray:
    """``exp([r]) v`` (or ``exp([r])^T v`` if ``transpose``) for r, v (..., 3), no matrix built."""
    r = np.asarray(r)
    theta2 = row_dot(r, r)
    a = _sinc(theta2)[..., None]
    b = _cosc(theta2)[..., None]
    rxv = _cross(r, v)
    sign = -1.0 if transpose else 1.0
    return np.asarray(v) + sign * a * rxv + b * _cross(r, rxv)


def rotation_vector_rate(r, w) -> np.ndarray:
    """The model's ``r-dot`` (..., 3) for rotation vector r and body angular velocity w (..., 3)
    (docs/method.md §6)."""
    r = np.asarray(r)
    w = np.asarray(w)
    c = _kinematic_coefficient(row_dot(r, r))[..., None]
    rxw = _cross(r, w)
    return w + 0.5 * rxw + c * _cross(r, rxw)


# --- Single-vector path -----------------------------------------------------------------
# The same formulas on Python scalars (float or AutoDiffXd): ~10x faster than the array path
# for one state, which is what the Drake systems and the simulator evaluate.


def rodrigues_scalar(t2, kinematic: bool = False):
    """(sin th/th, (1 - cos th)/th^2[, kinematic coefficient]) for th^2 = t2, a scalar."""
    if _value_of(t2) < _SMALL_THETA2:
        out = (_horner(_SINC, t2), _horner(_COSC, t2))
        return out + (_horner(_KINC, t2),) if kinematic else out
    fn = math if isinstance(t2, float) else np
    th = fn.sqrt(t2)
    out = (fn.sin(th) / th, (1.0 - fn.cos(th)) / t2)
    if kinematic:
        half = 0.5 * th
        out = out + ((1.0 - half / fn.tan(half)) / t2,)
    return out


def _cross3(a, b):
    return (
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    )


def rotate3(r, v, a, b, sign):
    """``v + sign a (r × v) + b r × (r × v)`` for 3-vectors as lists: Rodrigues' rotation of
    ``v`` by the rotation vector ``r`` with the coefficients ``a``, ``b`` of
    ``rodrigues_scalar`` (``sign`` −1: the inverse rotation)."""
    rxv = _cross3(r, v)
    rrxv = _cross3(r, rxv)
    return [v[i] + sign * a * rxv[i] + b * rrxv[i] for i in range(3)]


def as_scalars(a):
    """The elements of ``a`` as a list: Python floats for a float array, the elements
    themselves (AutoDiff or symbolic scalars) for an object array."""
    a = np.asarray(a)
    return a.tolist() if a.dtype != object else list(a)


def _dynamics_single(x, u, n, P):
    x = as_scalars(x)
    u = as_scalars(u)
    n = [0.0] * MOTION_NOISE_SIZE if n is None else as_scalars(n)
    v, r, w, phi = x[3:6], x[6:9], x[9:12], x[12]
    t2 = r[0] * r[0] + r[1] * r[1] + r[2] * r[2]
    a, b, c = rodrigues_scalar(t2, kinematic=True)
    # R e3 = e3 + a r x e3 + b r x (r x e3), with r x e3 = (r_y, -r_x, 0).
    thrust = (
        a * r[1] + b * r[0] * r[2],
        -a * r[0] + b * r[1] * r[2],
        1.0 - b * (r[0] * r[0] + r[1] * r[1]),
    )
    v_dot = [(phi * thrust[i] - P.k_v * v[i]) / P.m + n[i] for i in range(3)]
    v_dot[2] = v_dot[2] - P.g
    rxw = _cross3(r, w)
    rrxw = _cross3(r, rxw)
    r_dot = [w[i] + 0.5 * rxw[i] + c * rrxw[i] for i in range(3)]
    w_dot = [P.k_w * (u[i] - w[i]) + n[3 + i] for i in range(3)]
    phi_dot = P.k_phi * (u[3] - phi) + n[6]
    return np.array(v + v_dot + r_dot + w_dot + [phi_dot])


def motion_noise_input_matrix() -> np.ndarray:
    """``V = df/dm`` (13, 7): where each motion-noise component enters the state rates."""
    V = np.zeros((STATE_SIZE, MOTION_NOISE_SIZE))
    V[STATE_V, NOISE_ACCEL] = np.eye(3)
    V[STATE_W, NOISE_ANG_ACCEL] = np.eye(3)
    V[STATE_PHI, NOISE_FORCE_RATE] = 1.0
    return V


def quadrotor_dynamics(x, u, m_noise=None, params: QuadrotorParams | None = None) -> np.ndarray:
    """State rate ``x-dot = f(x, u, m)`` of docs/method.md §6 (..., 13).

    Args:
        x: state (..., 13) = (p, v, r, w, phi).
        u: input (..., 4) = (w*, phi*), rad/s and N.
        m_noise: motion noise (..., 7) = (accel, angular accel, force rate); None for zero.
        params: constants; defaults to ``QuadrotorParams()``.

    Float in, float out; object arrays of AutoDiffXd in, object arrays out.
    """
    P = QuadrotorParams() if params is None else params
    x = np.asarray(x)
    u = np.asarray(u)
    if x.ndim == 1 and u.ndim == 1 and (m_noise is None or np.ndim(m_noise) == 1):
        return _dynamics_single(x, u, m_noise, P)
    m_noise = np.zeros(MOTION_NOISE_SIZE) if m_noise is None else np.asarray(m_noise)
    lead = np.broadcast_shapes(x.shape[:-1], u.shape[:-1], m_noise.shape[:-1])
    x = np.broadcast_to(x, lead + x.shape[-1:])
    u = np.broadcast_to(u, lead + u.shape[-1:])
    m_noise = np.broadcast_to(m_noise, lead + m_noise.shape[-1:])
    v = x[..., STATE_V]
    r = x[..., STATE_R]
    w = x[..., STATE_W]
    phi = x[..., STATE_PHI]
    thrust_dir = rotate(r, np.broadcast_to(_E3, r.shape))
    gravity = np.array([0.0, 0.0, -P.g])
    v_dot = gravity + (phi * thrust_dir - P.k_v * v) / P.m + m_noise[..., NOISE_ACCEL]
    r_dot = rotation_vector_rate(r, w)
    w_dot = P.k_w * (u[..., 0:3] - w) + m_noise[..., NOISE_ANG_ACCEL]
    phi_dot = P.k_phi * (u[..., 3:4] - phi) + m_noise[..., NOISE_FORCE_RATE]
    return np.concatenate([v, v_dot, r_dot, w_dot, phi_dot], axis=-1)


def hover_state(position, params: QuadrotorParams | None = None) -> np.ndarray:
    """Steady state hovering at ``position`` (..., 3), m: ``(p, 0, 0, 0, m g)`` (..., 13)."""
    P = QuadrotorParams() if params is None else params
    p = np.asarray(position, dtype=float)
    lead = p.shape[:-1]
    zeros = np.zeros(lead + (9,))
    force = np.full(lead + (1,), P.hover_force())
    return np.concatenate([p, zeros, force], axis=-1)


def hover_input(params: QuadrotorParams | None = None) -> np.ndarray:
    """Input that holds a hover: ``(0, 0, 0, m g)`` (4,)."""
    return (QuadrotorParams() if params is None else params).hover_input()


@TemplateSystem.define("QuadrotorPlant_", T_list=[float, AutoDiffXd])
def QuadrotorPlant_(T):
    """Scalar-convertible Drake system of the 13-D quadrotor (float and AutoDiffXd).

    Input ports: ``"u"`` (4) = (w*, phi*); ``"motion_noise"`` (7), zero if left unconnected.
    Output port: ``"state"`` (13), the continuous state (no direct feedthrough).
    Default state: ``initial_state`` (13,), by default hovering at the origin (phi = m g).
    """

    class Impl(LeafSystem_[T]):
        def _construct(
            self, params: QuadrotorParams | None = None, initial_state=None, converter=None
        ):
            LeafSystem_[T].__init__(self, converter=converter)
            self.params = QuadrotorParams() if params is None else params
            if initial_state is None:
                x0 = hover_state(np.zeros(3), self.params)
            else:
                x0 = np.asarray(initial_state, dtype=float).reshape(-1)
                if x0.shape != (STATE_SIZE,) or not np.all(np.isfinite(x0)):
                    raise ValueError(
                        f"initial_state must be {STATE_SIZE} finite numbers, got {initial_state!r}"
                    )
            self.initial_state = x0
            self.DeclareContinuousState(BasicVector_[T]([T(float(c)) for c in x0]), 0, 0, 13)
            self.u_port = self.DeclareVectorInputPort("u", INPUT_SIZE)
            self.motion_noise_port = self.DeclareVectorInputPort("motion_noise", MOTION_NOISE_SIZE)
            self.state_port = self.DeclareVectorOutputPort(
                "state", STATE_SIZE, self._calc_state, prerequisites_of_calc={self.xc_ticket()}
            )

        def _construct_copy(self, other, converter=None):
            Impl._construct(
                self, params=other.params, initial_state=other.initial_state, converter=converter
            )

        def DoCalcTimeDerivatives(self, context, derivatives):
            x = context.get_continuous_state_vector().CopyToVector()
            u = self.u_port.Eval(context)
            n = (
                self.motion_noise_port.Eval(context)
                if self.motion_noise_port.HasValue(context)
                else None
            )
            derivatives.get_mutable_vector().SetFromVector(quadrotor_dynamics(x, u, n, self.params))

        def _calc_state(self, context, output):
            output.SetFromVector(context.get_continuous_state_vector().CopyToVector())

    return Impl


QuadrotorPlant = QuadrotorPlant_[None]
