"""A constant-velocity Kalman filter for an obstacle's position measurements (docs/method.md,
"Moving obstacles and several robots").

State ``x = (position, velocity)`` ∈ R^{2d} (m, m/s), d = 2 or 3; the velocity is driven by
white acceleration of density ``q`` (m²/s³) on each axis, so over ``τ`` s

    F(τ) = [[I, τ I], [0, I]],   Q(τ) = q [[τ³/3 I, τ²/2 I], [τ²/2 I, τ I]]

(exact discretisation); measurements ``z = position + v``, ``v ~ N(0, σ² I)`` (σ in m). The
prediction ``τ`` s ahead has position covariance ``P_pp + τ (P_pv + P_vp) + τ² P_vv +
q τ³/3 I``: it grows quickly. ``steady_state`` solves the filter's discrete algebraic Riccati
equation with Drake (``pydrake.math.DiscreteAlgebraicRiccatiEquation``).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np
from pydrake.math import DiscreteAlgebraicRiccatiEquation

from ...errors import LQGObsError
from ..geometry.shapes import Ball, Box
from .moving import MovingObstacle

__all__ = ["ConstantVelocityFilter", "cv_transition", "steady_state"]


def _number(value, name: str, *, positive: bool = False) -> float:
    try:
        val = float(value)
    except (TypeError, ValueError, OverflowError) as exc:
        raise LQGObsError(f"{name} must be a number, got {value!r}") from exc
    if not np.isfinite(val) or val < 0 or (positive and val == 0):
        raise LQGObsError(
            f"{name} must be finite and {'> 0' if positive else '>= 0'}, got {value!r}"
        )
    return val


def cv_transition(dim: int, dt: float, q: float) -> tuple[np.ndarray, np.ndarray]:
    """``(F (2d, 2d), Q (2d, 2d))`` of the constant-velocity model over ``dt`` s with white
    acceleration of density ``q`` m²/s³."""
    dt = _number(dt, "dt")
    eye = np.eye(dim)
    F = np.block([[eye, dt * eye], [np.zeros((dim, dim)), eye]])
    Q = q * np.kron(np.array([[dt**3 / 3, dt**2 / 2], [dt**2 / 2, dt]]), eye)
    return F, Q


def steady_state(dim: int, *, period: float, q: float, sigma: float):
    """``(P_prior, P_posterior)`` (2d, 2d): the steady covariance before and after a
    measurement, for measurements every ``period`` s with std ``sigma`` m and density ``q``
    m²/s³ (> 0). Drake's DARE with ``A = Fᵀ, B = Hᵀ`` is the filter's prior Riccati equation
    ``P = F P Fᵀ − F P Hᵀ (H P Hᵀ + R)⁻¹ H P Fᵀ + Q``."""
    q = _number(q, "acceleration noise q", positive=True)
    sigma = _number(sigma, "measurement std sigma", positive=True)
    period = _number(period, "period", positive=True)
    F, Q = cv_transition(dim, period, q)
    H = np.hstack([np.eye(dim), np.zeros((dim, dim))])
    R = sigma**2 * np.eye(dim)
    prior = DiscreteAlgebraicRiccatiEquation(F.T, H.T, Q, R)
    prior = 0.5 * (prior + prior.T)
    gain = np.linalg.solve(H @ prior @ H.T + R, H @ prior).T
    post = (np.eye(2 * dim) - gain @ H) @ prior
    return prior, 0.5 * (post + post.T)


@dataclass(frozen=True, eq=False)
class ConstantVelocityFilter:
    """The filter's belief at ``time`` s: ``mean`` (2d,) or a batch (k, 2d) of means that share
    one ``covariance`` (2d, 2d) (the covariance does not depend on the measurements, so k
    independent tracks of one sensor run at once), white-acceleration density ``q`` m²/s³ and
    measurement std ``sigma`` m. ``predict`` and ``update`` return new filters."""

    mean: np.ndarray
    covariance: np.ndarray
    q: float
    sigma: float
    time: float = 0.0

    def __post_init__(self):
        mean = np.array(self.mean, dtype=float)
        if mean.ndim not in (1, 2) or mean.shape[-1] not in (4, 6):
            raise LQGObsError(f"mean must be (2d,) or (k, 2d) with d = 2 or 3, got {mean.shape}")
        if not np.all(np.isfinite(mean)):
            raise LQGObsError("mean must be finite")
        n = mean.shape[-1]
        cov = np.array(self.covariance, dtype=float)
        if cov.shape != (n, n) or not np.all(np.isfinite(cov)):
            raise LQGObsError(f"covariance must be a finite ({n}, {n}) matrix, got {cov.shape}")
        if not np.allclose(cov, cov.T, atol=1e-9 * max(1.0, np.abs(cov).max())):
            raise LQGObsError("covariance must be symmetric")
        if np.linalg.eigvalsh(cov)[0] < -1e-9 * max(1.0, np.abs(cov).max()):
            raise LQGObsError("covariance must be positive semidefinite")
        object.__setattr__(self, "mean", mean)
        object.__setattr__(self, "covariance", 0.5 * (cov + cov.T))
        object.__setattr__(self, "q", _number(self.q, "acceleration noise q"))
        object.__setattr__(
            self, "sigma", _number(self.sigma, "measurement std sigma", positive=True)
        )
        t = float(self.time)
        if not np.isfinite(t):
            raise LQGObsError(f"time must be finite, got {self.time!r}")
        object.__setattr__(self, "time", t)

    @classmethod
    def from_measurement(cls, z, *, sigma: float, q: float, speed_std: float, time: float = 0.0):
        """A first belief from one position ``z`` (d,) m: velocity 0 with std ``speed_std``
        m/s per axis, position std ``sigma``."""
        z = np.asarray(z, dtype=float)
        if z.shape not in ((2,), (3,)):
            raise LQGObsError(f"measurement must have 2 or 3 entries, got shape {z.shape}")
        d = z.size
        s = _number(sigma, "measurement std sigma", positive=True)
        v = _number(speed_std, "speed_std")
        cov = np.diag(np.r_[np.full(d, s**2), np.full(d, v**2)])
        return cls(np.r_[z, np.zeros(d)], cov, q, s, time)

    @property
    def dim(self) -> int:
        """d, the dimension of the space."""
        return self.mean.shape[-1] // 2

    def predict(self, dt: float) -> ConstantVelocityFilter:
        """The belief ``dt`` s (≥ 0) later: ``x̂ ← F x̂``, ``P ← F P Fᵀ + Q``."""
        F, Q = cv_transition(self.dim, dt, self.q)
        return dataclasses.replace(
            self,
            mean=self.mean @ F.T,
            covariance=F @ self.covariance @ F.T + Q,
            time=self.time + float(dt),
        )

    def update(self, z) -> ConstantVelocityFilter:
        """The belief after position measurements ``z`` (d,) or (k, d) m (one per mean)."""
        d = self.dim
        z = np.asarray(z, dtype=float)
        if z.shape != self.mean.shape[:-1] + (d,) or not np.all(np.isfinite(z)):
            raise LQGObsError(f"measurement must be finite of shape {self.mean.shape[:-1] + (d,)}")
        P = self.covariance
        S = P[:d, :d] + self.sigma**2 * np.eye(d)
        K = np.linalg.solve(S, P[:d]).T  # (2d, d)
        innovation = z - self.mean[..., :d]
        post = P - K @ P[:d]
        return dataclasses.replace(
            self, mean=self.mean + innovation @ K.T, covariance=0.5 * (post + post.T)
        )

    def prediction(self, times) -> tuple[np.ndarray, np.ndarray]:
        """Mean positions (J, d) (or (J, k, d) for a batch) and position covariances (J, d, d)
        ``times`` (J,) s after ``time`` (finite, ≥ 0), in closed form."""
        t = np.asarray(times, dtype=float).reshape(-1)
        if not np.all(np.isfinite(t)) or np.any(t < 0):
            raise LQGObsError(f"times must be finite and >= 0, got {t.tolist()}")
        d = self.dim
        P = self.covariance
        pos, vel = self.mean[..., :d], self.mean[..., d:]
        means = pos[None] + t.reshape((-1,) + (1,) * pos.ndim) * vel[None]
        s = t[:, None, None]
        cov = (
            P[:d, :d]
            + s * (P[:d, d:] + P[d:, :d])
            + s**2 * P[d:, d:]
            + (self.q * s**3 / 3) * np.eye(d)
        )
        return means, 0.5 * (cov + np.swapaxes(cov, 1, 2))

    def as_obstacle(self, shape: Ball | Box, *, name: str = "tracked obstacle") -> MovingObstacle:
        """The tracked obstacle as an uncertain ``MovingObstacle``: ``shape``'s geometry at the
        estimated position at ``time``, moving at the estimated velocity (single track)."""
        if self.mean.ndim != 1:
            raise LQGObsError("as_obstacle needs a single track, not a batch")
        d = self.dim
        if shape.dim != d:
            raise LQGObsError(f"shape is {shape.dim}-D, the track {d}-D")
        center = self.mean[:d]
        if isinstance(shape, Box):
            placed = Box(center, shape.size, rotation=shape.rotation)
        else:
            placed = type(shape)(center, shape.radius)
        return MovingObstacle(
            placed,
            velocity=self.mean[d:],
            covariance=self.covariance,
            acceleration_noise=self.q,
            epoch=self.time,
            name=name,
        )
