"""Robot descriptions: the planar disc robot of SPEC §5 as a linear Gaussian model."""

from __future__ import annotations

from functools import cached_property

import numpy as np

from .errors import ModelError
from .core.linear import ClosedLoop, LinearGaussianModel, as_matrix, check_psd, closed_loop

# Noise is scaled by ``noise_scale`` in standard deviation; a zero scale is floored at this
# value in the *model* only, so that the Kalman filter stays well posed (the simulation then
# runs noise-free and the LQG-Obstacle reduces to the LQR-Obstacle within 1e-6 of the noise).
MODEL_NOISE_FLOOR = 1e-6


def _noise_scale(value) -> float:
    try:
        scale = float(value)
    except (TypeError, ValueError, OverflowError) as exc:
        raise ModelError(f"noise_scale must be a number, got {value!r}") from exc
    if not np.isfinite(scale) or scale < 0:
        raise ModelError(f"noise_scale must be finite and >= 0, got {value!r}")
    return scale


class PlanarRobot:
    """The acceleration-controlled planar disc robot of SPEC §5 (paper §V-B).

    State ``x = (p, v)`` in R⁴ (m, m/s), input ``u = a`` in R² (m/s²), configuration and
    measurement ``p`` in R² (m). Defaults are the paper's: ``Q = R = I``, motion noise
    spectral density ``M = 0.01 I₄`` and measurement noise ``N = 0.01 I₂``. ``radius`` (m) is the
    disc's radius, by which obstacles are grown. ``noise_scale`` multiplies the noise standard
    deviations (covariances by its square).
    """

    num_states = 4
    num_inputs = 2
    num_configurations = 2
    name = "planar"

    def __init__(
        self,
        *,
        radius: float = 0.0,
        Q=None,
        R=None,
        motion_noise=None,
        measurement_noise=None,
        noise_scale: float = 1.0,
    ):
        try:
            radius = float(radius)
        except (TypeError, ValueError, OverflowError) as exc:
            raise ModelError(f"radius must be a number, got {radius!r}") from exc
        if not np.isfinite(radius) or radius < 0:
            raise ModelError(f"radius must be finite and >= 0, got {radius!r}")
        self.radius = radius
        self.noise_scale = _noise_scale(noise_scale)
        I2 = np.eye(2)
        self.A = np.block([[np.zeros((2, 2)), I2], [np.zeros((2, 2)), np.zeros((2, 2))]])
        self.B = np.vstack([np.zeros((2, 2)), I2])
        self.C = np.hstack([I2, np.zeros((2, 2))])
        self.H = self.C.copy()
        self.Q = I2 if Q is None else as_matrix(Q, "planar: Q")
        self.R = I2 if R is None else as_matrix(R, "planar: R")
        M0 = 0.01 * np.eye(4) if motion_noise is None else motion_noise
        N0 = 0.01 * np.eye(2) if measurement_noise is None else measurement_noise
        self.nominal_motion_noise = check_psd(M0, "planar: motion noise M")
        self.nominal_measurement_noise = check_psd(N0, "planar: measurement noise N")
        if self.nominal_motion_noise.shape != (4, 4):
            raise ModelError(
                f"planar: motion noise M must be 4x4, got {self.nominal_motion_noise.shape}"
            )
        if self.nominal_measurement_noise.shape != (2, 2):
            raise ModelError(
                "planar: measurement noise N must be 2x2, got "
                f"{self.nominal_measurement_noise.shape}"
            )

    @property
    def motion_noise(self) -> np.ndarray:
        """Simulated motion-noise spectral density (4, 4): nominal × noise_scale²."""
        return self.nominal_motion_noise * self.noise_scale**2

    @property
    def measurement_noise(self) -> np.ndarray:
        """Simulated measurement-noise spectral density (2, 2): nominal × noise_scale²."""
        return self.nominal_measurement_noise * self.noise_scale**2

    @cached_property
    def model(self) -> LinearGaussianModel:
        """The linear Gaussian model the controller, filter and obstacle are designed for."""
        scale2 = max(self.noise_scale, MODEL_NOISE_FLOOR) ** 2
        return LinearGaussianModel(
            A=self.A,
            B=self.B,
            C=self.C,
            H=self.H,
            motion_noise=self.nominal_motion_noise * scale2,
            measurement_noise=self.nominal_measurement_noise * scale2,
            Q=self.Q,
            R=self.R,
            name=self.name,
        )

    @cached_property
    def closed_loop(self) -> ClosedLoop:
        """LQR and Kalman gains and the augmented matrices (computed once, by Drake)."""
        return closed_loop(self.model)

    def state_from_configuration(self, position) -> np.ndarray:
        """The steady state at a position (2,): ``(p, 0)`` (4,)."""
        return np.concatenate([np.asarray(position, dtype=float), np.zeros(2)])
