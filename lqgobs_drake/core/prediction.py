"""Prediction tables (docs/method.md §2): the configuration's mean and covariance along the loop.

For a constant target ``c`` and an estimate ``x̂``, the configuration at time ``t`` is Gaussian
with mean ``μ(t, c) = CF(t) x̂ + CG(t) c`` and covariance ``Σ_q(t)``, where (in the notation of
docs/method.md §2, with ``ŷ(0) = (x̂, x̂)`` and ``Y(0) = diag(P, 0)``)

    CF(t) = C̃ F(t) [I; I],   CG(t) = C̃ G(t),   Σ_q(t) = C̃ Y(t) C̃ᵀ.

None of these depend on ``x̂`` or ``c``, so they are tabulated once per model on the grid
``t_j = j Δ`` for ``0 ≤ t_j ≤ T``, followed by one entry for ``t = ∞`` (the steady state:
``CF = 0``, ``CG = C̃(−Ã)⁻¹B̃`` (= I when the law settles at the target), ``Σ_q`` from the
Lyapunov equation), so that a target whose
final position is in collision is always caught.

The step matrices are exact: ``exp`` of the block matrix ``[[Ã, B̃], [0, 0]] Δ`` gives F(Δ) and
G(Δ), Van Loan's construction over one step gives the noise covariance Q_Δ accumulated in Δ,
and the tables follow by the recursions

    F(t+Δ) = F(Δ) F(t),   G(t+Δ) = G(t) + F(t) G(Δ),   Y(t+Δ) = F(Δ) Y(t) F(Δ)ᵀ + Q_Δ.

Van Loan over one step (not the whole horizon) avoids the overflow of ``exp(+|λ| t)`` for the
stiff modes of a quadrotor (docs/method.md §2).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np
from pydrake.math import RealContinuousLyapunovEquation
from scipy.linalg import expm

from ..errors import ModelError
from .linear import ClosedLoop

#: Default time step of the tables (s): the camera's frame period in the paper.
DEFAULT_TIME_STEP = 1.0 / 30.0
#: Lower bound on the horizon (s): the paper used 0 ≤ t ≤ 4 s.
MIN_HORIZON = 4.0
#: The automatic horizon spans this many time constants of the slowest visible mode.
HORIZON_TIME_CONSTANTS = 3.0
#: Added to Σ_q (m²) so that a noise-free model still has an invertible metric; it makes the
#: LQG-Obstacle at most 1e-6 · r_p m larger than the LQR-Obstacle.
COVARIANCE_FLOOR = 1e-12


def discrete_step(A: np.ndarray, B: np.ndarray, M: np.ndarray, dt: float):
    """Exact one-step discretisation of ``ẏ = A y + B c + w``, ``w`` white with density M.

    Returns ``(F, G, Q)``: ``y(t+dt) = F y(t) + G c + e`` with ``e ~ N(0, Q)``.
    """
    n, d = A.shape[0], B.shape[1]
    block = np.zeros((n + d, n + d))
    block[:n, :n] = A
    block[:n, n:] = B
    expo = expm(block * dt)
    F, G = expo[:n, :n], expo[:n, n:]
    # Van Loan: expm([[-A, M], [0, Aᵀ]] dt) = [[·, F⁻¹Q], [0, Fᵀ]].
    van_loan = np.zeros((2 * n, 2 * n))
    van_loan[:n, :n] = -A
    van_loan[:n, n:] = M
    van_loan[n:, n:] = A.T
    vl = expm(van_loan * dt)
    Fv = vl[n:, n:].T
    Q = Fv @ vl[:n, n:]
    return F, G, 0.5 * (Q + Q.T)


def slowest_visible_rate(loop: ClosedLoop, *, rtol: float = 1e-6) -> float:
    """Decay rate (1/s) of the slowest mode of Ã that the configuration C̃ sees.

    A mode that C̃ does not see (a quadrotor's weakly regularised yaw) cannot delay a
    collision, so it must not set the horizon.
    """
    eigvals, eigvecs = np.linalg.eig(loop.A_aug)
    C_aug = loop.C_aug
    visible = []
    for lam, vec in zip(eigvals, eigvecs.T, strict=False):
        if np.linalg.norm(C_aug @ vec) > rtol * np.linalg.norm(vec) * max(
            1.0, np.linalg.norm(C_aug)
        ):
            visible.append(-lam.real)
    if not visible:
        raise ModelError(f"{loop.model.name}: no mode of the closed loop reaches the configuration")
    rate = min(visible)
    if rate <= 0:
        raise ModelError(f"{loop.model.name}: closed loop is not stable (rate {rate:.3g})")
    return rate


@dataclass(frozen=True)
class ConfigurationMetric:
    """The Mahalanobis metric ``W(t_j) = (Σ_q(t_j) + floor · I)⁻¹`` of the tables (m⁻²).

    ``W`` (J, d, d) symmetric; ``w`` (J, d) its eigenvalues (ascending) and ``U`` (J, d, d) the
    eigenvectors (columns); ``sqrt_w_min``/``sqrt_w_max`` (J,) = √λ_min(W), √λ_max(W), which
    bracket the Mahalanobis distance by the Euclidean one: ``d_E √λ_min ≤ D ≤ d_E √λ_max``.
    """

    W: np.ndarray
    w: np.ndarray
    U: np.ndarray
    sqrt_w_min: np.ndarray
    sqrt_w_max: np.ndarray


@dataclass(frozen=True)
class PredictionTables:
    """Tabulated CF (J, d, n), CG (J, d, d), Σ_q (J, d, d) at ``times`` (J,) seconds.

    The last entry is ``t = ∞`` (``times[-1] == inf``). ``step`` holds the exact one-step
    transition ``(F, G, Q)`` of the augmented state over ``time_step`` seconds, which the
    exact Monte Carlo sampler reuses.
    """

    times: np.ndarray
    CF: np.ndarray
    CG: np.ndarray
    Sigma_q: np.ndarray
    time_step: float
    horizon: float
    step: tuple[np.ndarray, np.ndarray, np.ndarray]

    @property
    def num_times(self) -> int:
        """J, the number of tabulated times (the ∞ entry included)."""
        return self.times.shape[0]

    @functools.cached_property
    def metric(self) -> ConfigurationMetric:
        """The metric ``(Σ_q + COVARIANCE_FLOOR · I)⁻¹`` and its eigendecomposition.

        Computed on first use and kept on this tables object (``cached_property`` stores it in
        the instance's ``__dict__``, which a frozen dataclass allows), so every LQG-Obstacle
        built on the same tables shares it; ``dataclasses.replace`` makes new tables and hence
        a new metric.
        """
        d = self.Sigma_q.shape[-1]
        W = np.linalg.inv(self.Sigma_q + COVARIANCE_FLOOR * np.eye(d))
        W = 0.5 * (W + np.swapaxes(W, 1, 2))
        w, U = np.linalg.eigh(W)
        return ConfigurationMetric(W, w, U, np.sqrt(w[:, 0]), np.sqrt(w[:, -1]))

    def means(self, x_hat: np.ndarray, targets: np.ndarray) -> np.ndarray:
        """Means ``μ(t_j, c_i)`` (J, k, d) for ``x_hat`` (n,) and ``targets`` (k, d)."""
        return np.moveaxis(self.means_cm(x_hat, targets), 0, -1)

    def means_cm(self, x_hat: np.ndarray, targets: np.ndarray, times=None) -> np.ndarray:
        """Coordinate-major means (d, J, k): the layout of the vectorised hot path.

        ``times``: optional indices into the table (a subset of the J times).
        """
        CF, CG = (self.CF, self.CG) if times is None else (self.CF[times], self.CG[times])
        J, d, _ = CG.shape
        offset = CF @ x_hat  # (J, d)
        cm = (CG.reshape(J * d, d) @ targets.T).reshape(J, d, -1).transpose(1, 0, 2)
        return cm + offset.T[:, :, None]


def prediction_tables(
    loop: ClosedLoop,
    *,
    time_step: float = DEFAULT_TIME_STEP,
    horizon: float | None = None,
) -> PredictionTables:
    """Tabulate the closed loop's prediction on ``0, Δ, …, T`` and at ``t = ∞``.

    ``horizon=None`` chooses ``T = max(4 s, 3 / rate)`` from the slowest mode of Ã visible in
    the configuration (for the planar robot: 4.24 s, about the paper's 4 s), rounded up to a
    whole number of steps. ``time_step`` Δ is in seconds.
    """
    if not (np.isfinite(time_step) and time_step > 0):
        raise ModelError(f"time_step must be positive, got {time_step!r}")
    if horizon is None:
        horizon = max(MIN_HORIZON, HORIZON_TIME_CONSTANTS / slowest_visible_rate(loop))
    if not (np.isfinite(horizon) and horizon > 0):
        raise ModelError(f"horizon must be positive, got {horizon!r}")
    num_steps = int(np.ceil(horizon / time_step - 1e-9))
    A, B, M = loop.A_aug, loop.B_aug, loop.M_aug
    n = A.shape[0] // 2
    step = discrete_step(A, B, M, time_step)
    Y0 = np.zeros_like(A)
    Y0[:n, :n] = loop.P
    return tables_from_step(
        step,
        loop.C_aug,
        Y0,
        num_steps=num_steps,
        time_step=time_step,
        CG_inf=loop.C_aug @ np.linalg.solve(-A, B),
        Y_inf=RealContinuousLyapunovEquation(A.T, M),
    )


def tables_from_step(
    step, C_aug, Y0, *, num_steps: int, time_step: float, CG_inf, Y_inf
) -> PredictionTables:
    """Tables from the exact one-step transition ``step = (F, G, Q)`` of the augmented state.

    ``C_aug`` (d, 2n) = [C, 0]; ``Y0`` (2n, 2n) the initial covariance of y = (x, x̂) given
    x̂; ``CG_inf`` (d, d) and ``Y_inf`` (2n, 2n) the limits for the t = ∞ entry. Used by the
    continuous-time loop above and by the quadrotor's sampled-data loop. Only the rows C̃F(t)
    are propagated (d rows instead of 2n).
    """
    F_step, G_step, Q_step = step
    d, n2 = C_aug.shape
    n = n2 // 2
    stack = np.vstack([np.eye(n), np.eye(n)])
    times = np.empty(num_steps + 2)
    CF = np.empty((num_steps + 2, d, n))
    CG = np.empty((num_steps + 2, d, d))
    Sigma = np.empty((num_steps + 2, d, d))
    CF_rows = np.array(C_aug, dtype=float)
    CG_t = np.zeros((d, d))
    Y = np.array(Y0, dtype=float)
    for j in range(num_steps + 1):
        times[j] = j * time_step
        CF[j] = CF_rows @ stack
        CG[j] = CG_t
        Sigma[j] = C_aug @ Y @ C_aug.T
        CG_t = CG_t + CF_rows @ G_step
        CF_rows = CF_rows @ F_step
        Y = F_step @ Y @ F_step.T + Q_step
    times[-1] = np.inf
    CF[-1] = 0.0
    CG[-1] = CG_inf
    Sigma[-1] = C_aug @ Y_inf @ C_aug.T
    Sigma = 0.5 * (Sigma + np.swapaxes(Sigma, 1, 2))
    return PredictionTables(
        times=times,
        CF=CF,
        CG=CG,
        Sigma_q=Sigma,
        time_step=float(time_step),
        horizon=num_steps * time_step,
        step=(F_step, G_step, Q_step),
    )
