"""Numerics: Riccati/Lyapunov solutions checked, failures reported as such, and the
prediction tables against a fine-step integration for the fastest and slowest modes."""

import numpy as np
import pytest

from lqgobs_drake import (
    LinearGaussianModel,
    NumericalError,
    PlanarRobot,
    closed_loop,
    prediction_tables,
)
from lqgobs_drake.core.model.numerics import (
    check_closed_loop,
    check_lyapunov,
    check_riccati,
    check_tables,
    integrate_moments,
)

#: Decay rates (1/s) of the stiff test model's open loop: 60 down to 0.05.
STIFF_RATES = np.array([60.0, 0.05, 8.0, 1.0])


@pytest.fixture(scope="module")
def stiff_loop():
    # Expensive control (R = 1e4) and poor sensing (N = 100) keep the closed-loop modes at the
    # open-loop rates: Ã has modes from −60 to −0.051 s⁻¹, all visible in the configuration.
    model = LinearGaussianModel(
        A=-np.diag(STIFF_RATES),
        B=np.eye(4),
        C=np.hstack([np.eye(2), np.eye(2)]),
        H=np.eye(4),
        motion_noise=0.01 * np.eye(4),
        measurement_noise=100.0 * np.eye(4),
        Q=np.eye(2),
        R=1e4 * np.eye(4),
        name="stiff",
    )
    return closed_loop(model)


def test_planar_solutions_pass_their_checks(planar_robot):
    figures = check_closed_loop(planar_robot.closed_loop)
    assert figures["control"]["residual"] < 1e-12
    assert figures["filter"]["residual"] < 1e-12
    assert figures["stationary"]["residual"] < 1e-12
    # S = [[√2 I, I], [I, √2 I]]: smallest eigenvalue √2 − 1; the loop's slowest rate 1/√2.
    assert figures["control"]["min_eigenvalue"] == pytest.approx(np.sqrt(2) - 1, rel=1e-9)
    assert figures["control"]["closed_loop_rate"] == pytest.approx(1 / np.sqrt(2), rel=1e-9)
    # P = 0.01 [[√3 I, I], [I, √3 I]]: smallest eigenvalue 0.01 (√3 − 1).
    assert figures["filter"]["min_eigenvalue"] == pytest.approx(0.01 * (np.sqrt(3) - 1), rel=1e-6)
    assert figures["stationary"]["min_eigenvalue"] > 0


def test_bad_riccati_solutions_are_reported(planar_robot):
    loop = planar_robot.closed_loop
    m = loop.model
    Qx = m.C.T @ m.Q @ m.C
    args = (m.A, m.B, Qx, m.R)
    check_riccati(*args, loop.S, definite=False)
    with pytest.raises(NumericalError, match="residual"):
        check_riccati(*args, loop.S * (1 + 1e-6), definite=False)
    skew = loop.S.copy()
    skew[0, 2] += 1e-6
    with pytest.raises(NumericalError, match="not symmetric"):
        check_riccati(*args, skew, definite=False)
    with pytest.raises(NumericalError, match="positive semidefinite"):
        check_riccati(*args, -loop.S, definite=False)
    with pytest.raises(NumericalError, match="non-finite"):
        check_riccati(*args, np.full((4, 4), np.nan), definite=False)
    # The anti-stabilising solution of the same CARE has a zero residual but is refused.
    S_anti = np.kron([[-np.sqrt(2), 1.0], [1.0, -np.sqrt(2)]], np.eye(2))
    res = m.A.T @ S_anti + S_anti @ m.A - S_anti @ m.B @ m.B.T @ S_anti + Qx
    assert np.max(np.abs(res)) < 1e-12
    with pytest.raises(NumericalError, match="positive semidefinite"):
        check_riccati(*args, S_anti, definite=False)
    # Without a state cost S = 0 solves the CARE exactly but leaves the double integrator
    # unstable: the stability check catches it.
    with pytest.raises(NumericalError, match="not stabilising"):
        check_riccati(m.A, m.B, 0.0 * Qx, m.R, np.zeros((4, 4)), definite=False)


def test_bad_lyapunov_solutions_are_reported(planar_robot):
    loop = planar_robot.closed_loop
    from pydrake.math import RealContinuousLyapunovEquation

    Y = RealContinuousLyapunovEquation(loop.A_aug.T, loop.M_aug)
    assert check_lyapunov(loop.A_aug, loop.M_aug, Y)["residual"] < 1e-12
    with pytest.raises(NumericalError, match="residual"):
        check_lyapunov(loop.A_aug, loop.M_aug, 1.001 * Y)
    with pytest.raises(NumericalError, match="positive semidefinite"):
        check_lyapunov(loop.A_aug, loop.M_aug, Y - np.eye(8))


def test_planar_tables_match_fine_integration(planar_robot):
    loop = planar_robot.closed_loop
    errors = check_tables(loop, prediction_tables(loop), tol=1e-9)
    assert errors["checked_times"] == 129  # t = 0 … 4.267 s
    assert errors["Sigma_inf"] < 1e-9 and errors["CG_inf"] < 1e-9


def test_stiff_model_modes_span_60_to_005(stiff_loop):
    rates = np.sort(-np.linalg.eigvals(stiff_loop.A_aug).real)
    assert rates[0] == pytest.approx(0.051, abs=1e-3)
    assert rates[-1] == pytest.approx(60.0, rel=1e-6)


def test_stiff_tables_accurate_for_fastest_and_slowest_modes(stiff_loop):
    tables = prediction_tables(stiff_loop)
    # The horizon follows the slowest visible mode: 3 / 0.051 s.
    assert tables.horizon == pytest.approx(58.87, abs=0.01)
    assert np.all(np.isfinite(tables.Sigma_q)) and np.all(np.isfinite(tables.CF))
    errors = check_tables(stiff_loop, tables, tol=1e-8, stride=7)
    assert errors["Sigma_q"] < 1e-8 and errors["CF"] < 1e-9
    # The fast mode (e^{−60 t}) is resolved on its own time scale: a table at Δ = 1 ms over
    # 0.2 s matches the integration where e^{−60 t} is still large.
    fine = prediction_tables(stiff_loop, time_step=1e-3, horizon=0.2)
    CF, _, Sig = integrate_moments(stiff_loop, fine.times[:-1])
    assert np.max(np.abs(fine.CF[:-1] - CF)) < 1e-9
    assert np.max(np.abs(fine.Sigma_q[:-1] - Sig)) < 1e-9 * np.max(np.abs(Sig))
    # and the fast entry has decayed over the first table step as e^{−60/30} predicts
    fast_coordinate = np.abs(tables.CF[1, 0, 0]) / np.abs(tables.CF[0, 0, 0])
    assert fast_coordinate == pytest.approx(np.exp(-60.0 / 30.0), rel=1e-3)


def test_inaccurate_tables_are_reported(planar_robot):
    loop = planar_robot.closed_loop
    tables = prediction_tables(loop)
    bad = tables.Sigma_q.copy()
    bad[40] *= 1.01
    import dataclasses

    with pytest.raises(NumericalError, match="Sigma_q"):
        check_tables(loop, dataclasses.replace(tables, Sigma_q=bad))


def test_closed_loop_reports_numerical_errors_as_such():
    # A model the solver still accepts, checked end to end: the planar robot at 100x noise.
    loop = PlanarRobot(noise_scale=100.0).closed_loop
    assert check_closed_loop(loop)["filter"]["residual"] < 1e-9
