"""The quadrotor's sensors of docs/method.md §6: pure-numpy measurement model and a Drake system.

Measurement ``z`` (13,), ordered as in :mod:`.params`:

    b (2)    camera image position ((p_x - pb_x)/(p_z - pb_z), (p_y - pb_y)/(p_z - pb_z))
    rho (1)  apparent ball radius arcsin(rho_b / |p - p_bar|), rad
    a (3)    accelerometer ((0, 0, phi) - R^T k_v v) / m, m/s^2, body frame
    d (3)    magnetometer R^T k_d, unitless, body frame
    w (3)    rate gyro, rad/s, body frame
    p_z (1)  altimeter, m

plus additive noise ``n`` (13,) in the same order (so ``W = dh/dn = I``). The ball sits on top
of the robot; its offset (a few cm) is neglected and p is used as the ball's position. The
camera looks straight down from ``p_bar`` (above the robot, so ``p_z - pb_z < 0``). Sampling at
the camera's 30 Hz is the estimator's business: this is a continuous, direct-feedthrough map.
"""

from __future__ import annotations

import math

import numpy as np
from pydrake.autodiffutils import AutoDiffXd
from pydrake.systems.framework import LeafSystem_
from pydrake.systems.scalar_conversion import TemplateSystem

from .params import MEASUREMENT_SIZE, QuadrotorParams
from .plant import (
    STATE_P,
    STATE_PHI,
    STATE_R,
    STATE_SIZE,
    STATE_V,
    STATE_W,
    as_scalars,
    rodrigues_scalar,
    rotate,
    rotate3,
    row_dot,
)

_E3 = np.array([0.0, 0.0, 1.0])


def _measurement_single(x, n, P):
    """The same as the array path, on Python scalars (float or AutoDiffXd), ~10x faster."""
    x = as_scalars(x)
    p, v, r, w, phi = x[0:3], x[3:6], x[6:9], x[9:12], x[12]
    rel = [p[i] - P.p_bar[i] for i in range(3)]
    floats = all(isinstance(e, float) for e in rel)
    sqrt, asin = (math.sqrt, math.asin) if floats else (np.sqrt, np.arcsin)
    dist = sqrt(rel[0] * rel[0] + rel[1] * rel[1] + rel[2] * rel[2])
    t2 = r[0] * r[0] + r[1] * r[1] + r[2] * r[2]
    a, b = rodrigues_scalar(t2)
    drag = rotate3(r, [P.k_v * vi for vi in v], a, b, -1.0)
    accel = [-drag[0] / P.m, -drag[1] / P.m, (phi - drag[2]) / P.m]
    mag = rotate3(r, list(P.k_d), a, b, -1.0)
    z = [rel[0] / rel[2], rel[1] / rel[2], asin(P.rho_b / dist)]
    z = z + accel + mag + w + [p[2]]
    if n is not None:
        z = [zi + ni for zi, ni in zip(z, as_scalars(n), strict=True)]
    return np.array(z)


def quadrotor_measurement(x, n=None, params: QuadrotorParams | None = None) -> np.ndarray:
    """Measurement ``z = h(x, n)`` (..., 13) of state x (..., 13) with additive noise n.

    ``n`` (..., 13) is ordered as z; None means zero. Works on float arrays and on object
    arrays of AutoDiffXd; leading axes broadcast.
    """
    P = QuadrotorParams() if params is None else params
    x = np.asarray(x)
    if x.ndim == 1 and (n is None or np.ndim(n) == 1):
        return _measurement_single(x, n, P)
    p = x[..., STATE_P]
    v = x[..., STATE_V]
    r = x[..., STATE_R]
    w = x[..., STATE_W]
    phi = x[..., STATE_PHI]
    rel = p - P.camera_position
    image = rel[..., 0:2] / rel[..., 2:3]
    # np.asarray: on 0-d object arrays numpy ufuncs return bare scalars.
    radius = np.asarray(np.arcsin(P.rho_b / np.sqrt(np.asarray(row_dot(rel, rel)))))[..., None]
    accel = (phi * _E3 - rotate(r, P.k_v * v, transpose=True)) / P.m
    mag = rotate(r, np.broadcast_to(P.field_direction, r.shape), transpose=True)
    z = np.concatenate([image, radius, accel, mag, w, p[..., 2:3]], axis=-1)
    if n is not None:
        z = z + np.asarray(n)
    return z


def measurement_noise_input_matrix() -> np.ndarray:
    """``W = dh/dn`` (13, 13): the identity, the noise being additive."""
    return np.eye(MEASUREMENT_SIZE)


@TemplateSystem.define("QuadrotorSensors_", T_list=[float, AutoDiffXd])
def QuadrotorSensors_(T):
    """Scalar-convertible Drake system of the quadrotor's sensors (float and AutoDiffXd).

    Input ports: ``"state"`` (13); ``"measurement_noise"`` (13), zero if left unconnected.
    Output port: ``"z"`` (13), direct feedthrough of both inputs. No state.
    """

    class Impl(LeafSystem_[T]):
        def _construct(self, params: QuadrotorParams | None = None, converter=None):
            LeafSystem_[T].__init__(self, converter=converter)
            self.params = QuadrotorParams() if params is None else params
            self.state_port = self.DeclareVectorInputPort("state", STATE_SIZE)
            self.measurement_noise_port = self.DeclareVectorInputPort(
                "measurement_noise", MEASUREMENT_SIZE
            )
            self.z_port = self.DeclareVectorOutputPort("z", MEASUREMENT_SIZE, self._calc_z)

        def _construct_copy(self, other, converter=None):
            Impl._construct(self, params=other.params, converter=converter)

        def _calc_z(self, context, output):
            x = self.state_port.Eval(context)
            n = (
                self.measurement_noise_port.Eval(context)
                if self.measurement_noise_port.HasValue(context)
                else None
            )
            output.SetFromVector(quadrotor_measurement(x, n, self.params))

    return Impl


QuadrotorSensors = QuadrotorSensors_[None]
