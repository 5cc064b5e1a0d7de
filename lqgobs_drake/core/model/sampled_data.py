"""Prediction tables (docs/method.md §2) for the quadrotor's sampled-data LQG loop.

The estimator is a discrete-time Kalman filter updated at every camera frame (period Δ), so the
tables must describe that loop, not the continuous one of docs/method.md §1. In linear
coordinates, over one frame the augmented state ``y = (x, x̂)`` flows by

    ẋ = A x − B L x̂ + B E c + V m,     x̂̇ = A x̂ − B L x̂ + B E c      (x̂ predicted open-loop)

(``Ã_c``, ``B̃_c``, ``M̃_c = diag(V M Vᵀ, 0)``; exact step ``F_c, G_c, Q_c`` by
``prediction.discrete_step``), and then jumps at the frame, ``x̂⁺ = x̂⁻ + K (H x + n − H x̂⁻)``:

    J = [[I, 0], [K H, I − K H]],   F_d = J F_c,   G_d = J G_c,
    Q_d = J Q_c Jᵀ + [[0, 0], [0, K N_d Kᵀ]].

Time 0 is the selection instant, just *after* a frame's update (the Drake simulator applies the
estimator's unrestricted update before the selector's discrete update at the same time, so the
selector reads x̂⁺). Given x̂⁺, the true state is ``x ~ N(x̂⁺, P⁺)``: ``ŷ(0) = (x̂, x̂)``,
``Y(0) = diag(P⁺, 0)``; then ``Y_{j+1} = F_d Y_j F_dᵀ + Q_d`` on the grid ``t_j = j Δ``, the
times just after each future update. The ``t = ∞`` entry is the discrete steady state
(``RealDiscreteLyapunovEquation``), ``CF = 0`` and ``CG = C̃ (I − F_d)⁻¹ G_d`` (= I).

Horizon: from the slowest mode of F_d that the configuration's *mean* sees (through CF or CG),
``T = max(2 s, 4 / rate)``: four time constants leave e⁻⁴ ≈ 2 % of the initial offset, and the
∞ entry covers the final position. (The planar robot's 4 s floor, the paper's value, would
double the quadrotor's table for nothing: its position modes decay at ~1.3 s⁻¹, T ≈ 3 s.)
Modes that only the covariance sees (the slow yaw estimation error couples weakly into
position) creep monotonically towards the ∞ entry, which bounds them.

Between frames (docs/method.md §4, "Between tabulated times") the tables' ``between`` bounds
come from the flow ``(Ã_c, B̃_c, M̃_c)``: the jump ``J`` leaves the true state alone
(``C̃ J = C̃``), so the configuration's mean and covariance are continuous at each frame and the
flow from the updated state at ``t_j`` describes them up to ``t_{j+1}``.
"""

from __future__ import annotations

import numpy as np
from pydrake.math import RealDiscreteLyapunovEquation

from ...errors import ModelError
from .prediction import PredictionTables, discrete_step, tables_from_step

#: The horizon spans this many time constants of the mean's slowest visible mode ...
HORIZON_TIME_CONSTANTS = 4.0
#: ... and at least this long (s).
MIN_HORIZON = 2.0


def between_frames_generator(A, B, motion_density, L, E):
    """``(Ã_c, B̃_c, M̃_c)``, shapes (2n, 2n), (2n, d), (2n, 2n): the flow of y = (x, x̂)
    between frames, x̂ predicted open-loop (arguments as in ``between_frames_step``)."""
    A = np.asarray(A, dtype=float)
    n = A.shape[0]
    Z = np.zeros((n, n))
    BL, BE = B @ L, B @ E
    A_c = np.block([[A, -BL], [Z, A - BL]])
    B_c = np.vstack([BE, BE])
    M_c = np.block([[motion_density, Z], [Z, Z]])
    return A_c, B_c, M_c


def between_frames_step(A, B, motion_density, L, E, dt: float):
    """Exact flow ``(F_c, G_c, Q_c)`` of y = (x, x̂) over one frame, x̂ predicted open-loop.

    ``A`` (n, n), ``B`` (n, m), ``motion_density`` V M Vᵀ (n, n), ``L`` (m, n), ``E`` (m, d),
    ``dt`` s. Independent of H: the quadrotor's cache computes it once.
    """
    return discrete_step(*between_frames_generator(A, B, motion_density, L, E), dt)


def with_frame_update(flow, H, Nd, K):
    """Compose the between-frames ``flow`` (F_c, G_c, Q_c) with the frame's update
    ``x̂⁺ = x̂⁻ + K (H x + n − H x̂⁻)``: returns ``(F_d, G_d, Q_d)``."""
    F_c, G_c, Q_c = flow
    n = F_c.shape[0] // 2
    KH = K @ H
    J = np.block([[np.eye(n), np.zeros((n, n))], [KH, np.eye(n) - KH]])
    Q_d = J @ Q_c @ J.T
    Q_d[n:, n:] += K @ Nd @ K.T
    return J @ F_c, J @ G_c, 0.5 * (Q_d + Q_d.T)


def sampled_data_step(A, B, motion_density, H, Nd, L, E, K, dt: float):
    """One frame of the augmented loop: ``(F_d, G_d, Q_d)``, shapes (2n, 2n), (2n, d), (2n, 2n).

    ``A`` (n, n), ``B`` (n, m), ``motion_density`` V M Vᵀ (n, n), ``H`` (k, n), ``Nd`` (k, k)
    per-sample, ``L`` (m, n), ``E`` (m, d), ``K`` (n, k) filter-form gain, ``dt`` s.
    """
    return with_frame_update(between_frames_step(A, B, motion_density, L, E, dt), H, Nd, K)


def mean_visible_rate(F_d, C_aug, n: int, dt: float, *, rtol: float = 1e-6) -> float:
    """Decay rate (1/s) of the slowest mode of F_d that reaches the configuration's mean.

    A mode i counts if its residue ``C̃ v_i w_iᴴ`` acts on the mean's inputs: the initial
    ``(x̂, x̂)`` direction or the target (which enters like a constant, through ``G``).
    """
    eigvals, right = np.linalg.eig(F_d)
    left = np.linalg.inv(right)
    stack = np.vstack([np.eye(n), np.eye(n)])
    rates = []
    scale = np.linalg.norm(C_aug)
    for i, lam in enumerate(eigvals):
        out = C_aug @ right[:, i]
        into_mean = left[i] @ stack
        if np.linalg.norm(out) * np.linalg.norm(into_mean) > rtol * scale:
            mag = abs(lam)
            rates.append(np.inf if mag == 0 else -np.log(mag) / dt)
    if not rates:
        raise ModelError("quadrotor: no closed-loop mode reaches the configuration")
    rate = min(rates)
    if not rate > 0:
        raise ModelError(f"quadrotor: sampled-data closed loop is not stable (rate {rate:.3g})")
    return float(rate)


def sampled_data_tables(
    A,
    B,
    motion_density,
    H,
    Nd,
    L,
    E,
    K,
    P_plus,
    C,
    dt: float,
    *,
    horizon: float | None = None,
    flow=None,
    bounds=None,
) -> PredictionTables:
    """``PredictionTables`` of the sampled-data loop on ``t_j = j dt`` (0 ≤ t_j ≤ T) and ∞.

    Arguments as in ``sampled_data_step``, plus ``P_plus`` (n, n) the filter's posterior
    covariance and ``C`` (d, n). ``horizon`` (s) defaults to the mean's slowest visible mode.
    ``flow``: a precomputed ``between_frames_step`` (it does not depend on H or K), and
    ``bounds`` the ``prediction.flow_bounds`` of ``between_frames_generator`` (nor do they).
    ``step`` holds ``(F_d, G_d, Q_d)``.
    """
    A = np.asarray(A, dtype=float)
    n = A.shape[0]
    if flow is None:
        flow = between_frames_step(A, B, motion_density, L, E, dt)
    F_d, G_d, Q_d = with_frame_update(flow, H, Nd, K)
    C_aug = np.hstack([C, np.zeros_like(C)])
    if horizon is None:
        rate = mean_visible_rate(F_d, C_aug, n, dt)
        horizon = max(MIN_HORIZON, HORIZON_TIME_CONSTANTS / rate)
    if not (np.isfinite(horizon) and horizon > 0):
        raise ModelError(f"horizon must be positive, got {horizon!r}")
    steps = int(np.ceil(horizon / dt - 1e-9))
    Y0 = np.zeros((2 * n, 2 * n))
    Y0[:n, :n] = P_plus
    return tables_from_step(
        (F_d, G_d, Q_d),
        C_aug,
        Y0,
        num_steps=steps,
        time_step=dt,
        CG_inf=C_aug @ np.linalg.solve(np.eye(2 * n) - F_d, G_d),
        # RealDiscreteLyapunovEquation solves Aᵀ X A − X + Q = 0: pass F_dᵀ for X = F X Fᵀ + Q.
        Y_inf=RealDiscreteLyapunovEquation(F_d.T, Q_d),
        # Between frames the loop flows without the update: the true configuration's mean and
        # covariance are continuous across the jump (C̃ J = C̃), so the flow bounds them.
        generator=between_frames_generator(A, B, motion_density, L, E),
        bounds=bounds,
    )
