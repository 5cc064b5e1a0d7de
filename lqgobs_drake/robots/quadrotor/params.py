"""Every constant of the 13-D quadrotor model (docs/method.md §6), in one documented place.

Frames and units: the world frame is the lab's, x east, y north, z up (m); the body frame is
the robot's, z along the rotor thrust. ``R = exp([r])`` maps body to world coordinates. The
paper (an AscTec Research Pilot) prints no constants; the values below are plausible ones,
with mass, drag and force lag from related work of the same group (docs/method.md §6).

Noise conventions (read before using the covariances):

* Motion noise is **continuous-time white noise**; the ``*_std`` values are square roots of
  its spectral density (units of the perturbed rate per sqrt(Hz)). Its covariance over a
  short hold of ``dt`` seconds is ``M / dt`` (``QuadrotorParams.motion_noise_sample_covariance``).
* Measurement noise is given as a **discrete-time per-sample standard deviation** for samples
  taken at ``sample_rate`` (the camera's 30 Hz, at which the estimator reads every sensor; the
  IMU stds are those of a reading low-pass filtered to that rate). The equivalent
  continuous-time spectral density is ``N_d / sample_rate``.
* ``scale`` arguments multiply every standard deviation, i.e. covariances by ``scale**2``
  (the paper §V: 0, 1, 2, 5 x the realistic noise).

Limits (``QuadrotorRobot.limits``, on by default, ``limits: off`` for none; docs/method.md,
"Limits and the trusted region"), on u = (w*, phi*) and on the true state x = (p, v, r, w, phi):

* ``THRUST_TO_WEIGHT`` (2): the rotors' largest combined force is f_max = 2 m g (9.8 N for
  0.5 kg), a research quadrotor's usual thrust-to-weight ratio; rotors only push, so the
  commanded force phi* lies in [0, f_max] (the plant saturates it there), and so does the
  rotor force phi (a state row).
* ``BODY_RATE_LIMIT`` (4 rad/s, about 230 deg/s, per axis): on the commanded body rates w*
  (saturated) and on the body rates w (state rows). Autopilots of this class limit the rate
  set-points of their attitude loops to about 200-220 deg/s; beyond that the hover
  linearisation of the attitude kinematics is poor within one control period.
* ``TILT_LIMIT`` (0.5 rad, 29 deg): the trusted region of the hover linearisation, as the
  regular octagon |r_x|, |r_y|, |r_x + r_y| / sqrt(2), |r_x - r_y| / sqrt(2) <= 0.5 on the
  rotation vector. The true tilt arccos(R_zz) is at most |(r_x, r_y)| for any yaw (the yaw
  only shrinks it), so the octagon bounds it by 0.5 / cos(pi/8) = 0.541 rad (31 deg), reached
  at its vertices with no yaw; its inscribed disc is the tilt 0.5 rad at no yaw.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

# Ordering of the motion-noise vector (an input of the plant, docs/method.md §6 "V = df/dm").
MOTION_NOISE_SIZE = 7
NOISE_ACCEL = slice(0, 3)  # added to v-dot, m/s^2 (world frame)
NOISE_ANG_ACCEL = slice(3, 6)  # added to w-dot, rad/s^2 (body frame)
NOISE_FORCE_RATE = slice(6, 7)  # added to phi-dot, N/s

# Ordering of the measurement vector z (output "z" of the sensors) and its noise.
MEASUREMENT_SIZE = 13
MEAS_IMAGE = slice(0, 2)  # camera image position b, normalised image coordinates (tan of angle)
MEAS_RADIUS = slice(2, 3)  # apparent ball radius rho, rad
MEAS_ACCEL = slice(3, 6)  # accelerometer a, m/s^2 (body frame)
MEAS_MAG = slice(6, 9)  # magnetometer d, unit vector (body frame), unitless
MEAS_GYRO = slice(9, 12)  # rate gyro w, rad/s (body frame)
MEAS_ALT = slice(12, 13)  # altimeter p_z, m

# Default limits (module doc).
THRUST_TO_WEIGHT = 2.0  # f_max / (m g)
BODY_RATE_LIMIT = 4.0  # rad/s, per axis, commanded and true body rates
TILT_LIMIT = 0.5  # rad, half-width of the tilt octagon on (r_x, r_y)


def _unit(v) -> tuple[float, float, float]:
    a = np.asarray(v, dtype=float)
    return tuple(float(c) for c in a / np.linalg.norm(a))


# Magnetic inclination of 65 deg (e.g. North Carolina, where the paper's lab is): the field
# points north (+y) and steeply down. Its horizontal part is what makes yaw observable.
_INCLINATION = np.deg2rad(65.0)
_K_D_DEFAULT = _unit((0.0, np.cos(_INCLINATION), -np.sin(_INCLINATION)))


@dataclass(frozen=True)
class QuadrotorParams:
    """Physical, sensor and noise constants of the quadrotor of docs/method.md §6.

    Dynamics and geometry:
        m: mass, kg (0.5).
        g: gravity, m/s^2 (9.8, as in the paper).
        k_v: rotor drag / inflow coefficient, N s/m (0.15): drag force ``-k_v v``.
        k_w: angular-velocity tracking gain of the low-level controller, 1/s (20).
        k_phi: rotor force lag, 1/s (40).
        radius: bounding-sphere radius by which obstacles are grown, m (0.3).
        rho_b: radius of the ball on top of the robot seen by the camera, m (0.05).
        p_bar: overhead camera position, m: the ceiling centre of a 10 m x 5 m lab, 3.5 m high.
        k_d: Earth's magnetic field direction in the world frame, unit vector (normalised on
            construction).

    Motion noise, continuous-time spectral density as std per sqrt(Hz):
        accel_noise_std: on v-dot, m/s^2/sqrt(Hz) (0.1: air currents, rotor wash).
        ang_accel_noise_std: on w-dot, rad/s^2/sqrt(Hz) (0.3: imperfect rate tracking).
        force_rate_noise_std: on phi-dot, N/s/sqrt(Hz) (0.1: rotor speed jitter).

    Measurement noise, discrete-time per-sample std at ``sample_rate``:
        image_noise_std: camera image position, normalised image units (0.003, about one
            pixel of a 640-px camera with a 90 deg field of view; ~8 mm at 2.5 m).
        radius_noise_std: apparent radius, rad (0.0015, half a pixel).
        accel_meas_noise_std: accelerometer, m/s^2 (0.05, MEMS plus rotor vibration).
        mag_noise_std: magnetometer, unitless components of the unit field vector (0.01).
        gyro_noise_std: rate gyro, rad/s (0.005).
        altimeter_noise_std: altimeter, m (0.05).
        sample_rate: rate at which the measurement stds apply, Hz (30, the camera).
    """

    m: float = 0.5
    g: float = 9.8
    k_v: float = 0.15
    k_w: float = 20.0
    k_phi: float = 40.0
    radius: float = 0.3
    rho_b: float = 0.05
    p_bar: tuple[float, float, float] = (5.0, 2.5, 3.5)
    k_d: tuple[float, float, float] = field(default=_K_D_DEFAULT)

    accel_noise_std: float = 0.1
    ang_accel_noise_std: float = 0.3
    force_rate_noise_std: float = 0.1

    image_noise_std: float = 0.003
    radius_noise_std: float = 0.0015
    accel_meas_noise_std: float = 0.05
    mag_noise_std: float = 0.01
    gyro_noise_std: float = 0.005
    altimeter_noise_std: float = 0.05
    sample_rate: float = 30.0

    def __post_init__(self):
        # Frozen: normalise through object.__setattr__ so k_d is always a unit vector and
        # both vectors are hashable tuples of floats whatever sequence was passed.
        p_bar = tuple(float(c) for c in np.asarray(self.p_bar, dtype=float).reshape(3))
        object.__setattr__(self, "p_bar", p_bar)
        k_d = np.asarray(self.k_d, dtype=float).reshape(3)
        if not np.linalg.norm(k_d) > 0:
            raise ValueError("k_d must be a nonzero vector")
        object.__setattr__(self, "k_d", _unit(k_d))
        for name in ("m", "k_w", "k_phi", "sample_rate"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)!r}")

    @property
    def camera_position(self) -> np.ndarray:
        """``p_bar`` as an array (3,), m."""
        return np.array(self.p_bar)

    @property
    def field_direction(self) -> np.ndarray:
        """``k_d`` as an array (3,), unit vector in the world frame."""
        return np.array(self.k_d)

    def hover_force(self) -> float:
        """Rotor force that balances gravity, N: ``m g``."""
        return self.m * self.g

    def hover_input(self) -> np.ndarray:
        """Steady-state input ``u_bar = (w*, phi*) = (0, 0, 0, m g)`` (4,), rad/s and N."""
        return np.array([0.0, 0.0, 0.0, self.hover_force()])

    def motion_noise_std(self, scale: float = 1.0) -> np.ndarray:
        """Square roots of the motion-noise spectral density, ordered as the noise vector (7,)."""
        std = np.concatenate(
            [
                np.full(3, self.accel_noise_std),
                np.full(3, self.ang_accel_noise_std),
                [self.force_rate_noise_std],
            ]
        )
        return scale * std

    def motion_noise_covariance(self, scale: float = 1.0) -> np.ndarray:
        """Continuous-time spectral density M of the motion noise (7, 7), diagonal.

        Ordered (accel (3), angular accel (3), force rate (1)); map it into the state with
        ``V = motion_noise_input_matrix()`` as ``V M V^T``. ``scale`` multiplies the stds.
        """
        return np.diag(self.motion_noise_std(scale) ** 2)

    def motion_noise_sample_covariance(self, dt: float, scale: float = 1.0) -> np.ndarray:
        """Covariance (7, 7) of motion noise held constant over steps of ``dt`` s: ``M / dt``.

        This is what a zero-order-hold noise source must produce for the integrated effect to
        match the continuous-time density M.
        """
        return self.motion_noise_covariance(scale) / dt

    def measurement_noise_std(self, scale: float = 1.0) -> np.ndarray:
        """Per-sample measurement-noise stds at ``sample_rate``, ordered as z (13,)."""
        std = np.concatenate(
            [
                np.full(2, self.image_noise_std),
                [self.radius_noise_std],
                np.full(3, self.accel_meas_noise_std),
                np.full(3, self.mag_noise_std),
                np.full(3, self.gyro_noise_std),
                [self.altimeter_noise_std],
            ]
        )
        return scale * std

    def measurement_noise_covariance(self, scale: float = 1.0) -> np.ndarray:
        """Discrete-time per-sample covariance N_d of the measurement noise (13, 13), diagonal.

        For samples at ``sample_rate`` Hz, ordered as z: (b (2), rho, a (3), d (3), gyro (3),
        p_z). ``scale`` multiplies the stds (covariance by ``scale**2``).
        """
        return np.diag(self.measurement_noise_std(scale) ** 2)

    def measurement_noise_spectral_density(self, scale: float = 1.0) -> np.ndarray:
        """Continuous-time spectral density (13, 13) equivalent to N_d: ``N_d / sample_rate``.

        Use this one with a continuous-time Kalman filter (docs/method.md §1).
        """
        return self.measurement_noise_covariance(scale) / self.sample_rate
