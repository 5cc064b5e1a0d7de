"""Numerical checks of the solvers' answers: Riccati, Lyapunov and prediction tables.

* ``check_riccati``: ``Aᵀ S + S A − S B R⁻¹ Bᵀ S + Q = 0`` (the control CARE; the filter's is the
  dual with ``A → Aᵀ, B → Hᵀ``): relative residual, symmetry, positive (semi)definiteness.
* ``check_lyapunov``: ``A Y + Y Aᵀ + M = 0`` for the stationary covariance of the augmented
  closed loop: the same three checks.
* ``check_closed_loop``: all of these for a ``ClosedLoop`` (S, P and the augmented Y_∞).
* ``integrate_moments`` / ``check_tables``: the prediction tables against an independent
  fine-step integration of the moment ODEs ``Ḟ = Ã F``, ``Ġ = Ã G + B̃``,
  ``Ẏ = Ã Y + Y Ãᵀ + M̃`` (SciPy's DOP853 at tight tolerances), the ∞ entry against the same
  integration carried on to 25 time constants of the slowest mode.

Every failure raises ``NumericalError`` naming the quantity and the measured value; on
success the checks return the measured figures.
"""

from __future__ import annotations

import numpy as np
from scipy.integrate import solve_ivp

from ...errors import NumericalError

#: Largest accepted relative residual of a Riccati or Lyapunov solution.
RESIDUAL_TOL = 1e-8
#: Largest accepted relative asymmetry ``|X − Xᵀ| / |X|`` of a solution.
SYMMETRY_TOL = 1e-9


def _scale(*mats) -> float:
    return max(1.0, *(float(np.max(np.abs(m))) for m in mats))


def _symmetric_definite(X: np.ndarray, name: str, *, definite: bool) -> dict:
    X = np.asarray(X, dtype=float)
    if X.ndim != 2 or X.shape[0] != X.shape[1]:
        raise NumericalError(f"{name}: solution is not a square matrix (shape {X.shape})")
    if not np.all(np.isfinite(X)):
        raise NumericalError(f"{name}: solution has non-finite entries")
    scale = _scale(X)
    asym = float(np.max(np.abs(X - X.T)) / scale)
    if asym > SYMMETRY_TOL:
        raise NumericalError(f"{name}: solution is not symmetric (relative asymmetry {asym:.3g})")
    eig = np.linalg.eigvalsh(0.5 * (X + X.T))
    floor = 1e-12 * scale
    if (definite and eig[0] <= floor) or eig[0] < -floor:
        kind = "positive definite" if definite else "positive semidefinite"
        raise NumericalError(f"{name}: solution is not {kind} (smallest eigenvalue {eig[0]:.3g})")
    return {"asymmetry": asym, "min_eigenvalue": float(eig[0])}


def check_riccati(A, B, Q, R, S, *, name: str = "Riccati", definite: bool = True) -> dict:
    """Check S against ``Aᵀ S + S A − S B R⁻¹ Bᵀ S + Q = 0``; returns ``residual`` (relative
    to max(1, |Q|, |S|)), ``asymmetry``, ``min_eigenvalue`` and ``closed_loop_rate`` (the
    slowest decay rate of A − B R⁻¹ Bᵀ S, 1/s, which must be > 0: S is stabilising)."""
    A, B, Q, R, S = (np.asarray(v, dtype=float) for v in (A, B, Q, R, S))
    out = _symmetric_definite(S, name, definite=definite)
    gain = np.linalg.solve(R, B.T @ S)
    res = A.T @ S + S @ A - S @ B @ gain + Q
    residual = float(np.max(np.abs(res)) / _scale(Q, S))
    if not np.isfinite(residual) or residual > RESIDUAL_TOL:
        raise NumericalError(f"{name}: relative residual {residual:.3g} > {RESIDUAL_TOL:g}")
    rate = float(-np.max(np.linalg.eigvals(A - B @ gain).real))
    if rate <= 0:
        raise NumericalError(f"{name}: solution is not stabilising (closed-loop rate {rate:.3g})")
    return {"residual": residual, "closed_loop_rate": rate, **out}


def check_lyapunov(A, M, Y, *, name: str = "Lyapunov", definite: bool = False) -> dict:
    """Check Y against ``A Y + Y Aᵀ + M = 0``; returns ``residual`` (relative to
    max(1, |M|, |A||Y|)), ``asymmetry`` and ``min_eigenvalue``."""
    A, M, Y = (np.asarray(v, dtype=float) for v in (A, M, Y))
    out = _symmetric_definite(Y, name, definite=definite)
    res = A @ Y + Y @ A.T + M
    scale = max(_scale(M), float(np.max(np.abs(A))) * float(np.max(np.abs(Y))))
    residual = float(np.max(np.abs(res)) / scale)
    if not np.isfinite(residual) or residual > RESIDUAL_TOL:
        raise NumericalError(f"{name}: relative residual {residual:.3g} > {RESIDUAL_TOL:g}")
    return {"residual": residual, **out}


def check_closed_loop(loop) -> dict:
    """Check a ``linear.ClosedLoop``: the control Riccati solution S (stabilising, PSD), the
    filter's P (stabilising, positive definite) and the stationary covariance Y_∞ of the
    augmented loop (Lyapunov). Returns the figures under ``"control"``, ``"filter"`` and
    ``"stationary"``; raises ``NumericalError`` on the first failure."""
    from pydrake.math import RealContinuousLyapunovEquation

    m = loop.model
    Qx = m.C.T @ m.Q @ m.C + (0 if m.state_cost is None else m.state_cost)
    n = m.num_states
    M_reg = m.motion_noise + 1e-12 * np.eye(n) * max(
        1.0, float(np.max(np.abs(m.measurement_noise)))
    )
    control = check_riccati(
        m.A, m.B, Qx, m.R, loop.S, name=f"{m.name}: LQR Riccati", definite=False
    )
    filt = check_riccati(
        m.A.T, m.H.T, M_reg, m.measurement_noise, loop.P, name=f"{m.name}: Kalman Riccati"
    )
    Y = RealContinuousLyapunovEquation(loop.A_aug.T, loop.M_aug)
    stationary = check_lyapunov(loop.A_aug, loop.M_aug, Y, name=f"{m.name}: stationary Lyapunov")
    return {"control": control, "filter": filt, "stationary": stationary}


def integrate_moments(loop, times, *, rtol: float = 1e-11, atol: float = 1e-13):
    """Independent reference for the tables: integrate ``Ḟ = Ã F``, ``Ġ = Ã G + B̃`` and
    ``Ẏ = Ã Y + Y Ãᵀ + M̃`` from ``F = I, G = 0, Y = diag(P, 0)`` with DOP853.

    ``times`` (J,) finite, ascending, s. Returns ``(CF, CG, Sigma_q)`` with shapes
    (J, d, n), (J, d, d), (J, d, d), in the layout of ``prediction.PredictionTables``.
    """
    times = np.asarray(times, dtype=float)
    A, B, M = loop.A_aug, loop.B_aug, loop.M_aug
    n2, d = B.shape
    n = n2 // 2
    C = loop.C_aug
    stack = np.vstack([np.eye(n), np.eye(n)])
    Y0 = np.zeros((n2, n2))
    Y0[:n, :n] = loop.P

    def split(y):
        F = y[: n2 * n2].reshape(n2, n2)
        G = y[n2 * n2 : n2 * n2 + n2 * d].reshape(n2, d)
        Y = y[n2 * n2 + n2 * d :].reshape(n2, n2)
        return F, G, Y

    def rhs(_t, y):
        F, G, Y = split(y)
        AY = A @ Y
        return np.concatenate([(A @ F).ravel(), (A @ G + B).ravel(), (AY + AY.T + M).ravel()])

    y0 = np.concatenate([np.eye(n2).ravel(), np.zeros(n2 * d), Y0.ravel()])
    sol = solve_ivp(
        rhs, (0.0, float(times[-1])), y0, method="DOP853", t_eval=times, rtol=rtol, atol=atol
    )
    if not sol.success:
        raise NumericalError(f"moment integration failed: {sol.message}")
    CF, CG, Sig = [], [], []
    for y in sol.y.T:
        F, G, Y = split(y)
        CF.append(C @ F @ stack)
        CG.append(C @ G)
        Sig.append(C @ Y @ C.T)
    return np.array(CF), np.array(CG), np.array(Sig)


def table_errors(loop, tables, *, stride: int = 1) -> dict:
    """Largest errors of the finite-time table entries (every ``stride``-th, the last always
    included) against ``integrate_moments``: ``CF``, ``CG`` (absolute; both are O(1)) and
    ``Sigma_q`` (relative to max |Σ_q|), plus the ∞ entry's ``Sigma_inf`` (relative, against the
    integration carried on to 25 slowest time constants) and ``CG_inf`` (likewise)."""
    finite = np.flatnonzero(np.isfinite(tables.times))
    idx = np.unique(np.append(finite[::stride], finite[-1]))
    # The ∞ entry is checked against the integration carried on to 25 time constants of the
    # slowest mode (its remaining transient is below e⁻⁵⁰ relative).
    slowest = float(-np.max(np.linalg.eigvals(loop.A_aug).real))
    t_long = max(25.0 / slowest, float(tables.times[finite[-1]]) + 1.0)
    CF, CG, Sig = integrate_moments(loop, np.append(tables.times[idx], t_long))
    CF, CG, Sig, cg_inf, sig_inf = CF[:-1], CG[:-1], Sig[:-1], CG[-1], Sig[-1]
    sig_scale = float(np.max(np.abs(Sig)))
    return {
        "CF": float(np.max(np.abs(tables.CF[idx] - CF))),
        "CG": float(np.max(np.abs(tables.CG[idx] - CG))),
        "Sigma_q": float(np.max(np.abs(tables.Sigma_q[idx] - Sig)) / sig_scale),
        "Sigma_inf": float(
            np.max(np.abs(tables.Sigma_q[-1] - sig_inf))
            / max(float(np.max(np.abs(sig_inf))), 1e-300)
        ),
        "CG_inf": float(np.max(np.abs(tables.CG[-1] - cg_inf))),
        "checked_times": int(idx.size),
    }


def check_tables(loop, tables, *, tol: float = 1e-6, stride: int = 1) -> dict:
    """``table_errors``, raising ``NumericalError`` if any exceeds ``tol``."""
    errors = table_errors(loop, tables, stride=stride)
    for key in ("CF", "CG", "Sigma_q", "Sigma_inf", "CG_inf"):
        if not np.isfinite(errors[key]) or errors[key] > tol:
            raise NumericalError(
                f"{loop.model.name}: prediction table {key} is off by {errors[key]:.3g} "
                f"(tolerance {tol:g}) against a fine-step integration"
            )
    return errors
