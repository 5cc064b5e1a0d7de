"""Prediction tables against independent computations (matrix exponential, ODE integration)."""

import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.linalg import expm

from lqgobs_drake import PlanarRobot, prediction_tables
from lqgobs_drake.core.model.prediction import discrete_step, slowest_visible_rate


@pytest.fixture(scope="module")
def tables():
    return prediction_tables(PlanarRobot().closed_loop)


def test_grid_and_horizon(tables):
    # Slowest visible mode −0.707 s⁻¹: three time constants, 4.24 s, on a 1/30 s grid.
    assert slowest_visible_rate(PlanarRobot().closed_loop) == pytest.approx(1 / np.sqrt(2))
    assert tables.horizon == pytest.approx(128 / 30)
    assert tables.times[0] == 0 and np.isinf(tables.times[-1])
    np.testing.assert_allclose(np.diff(tables.times[:-1]), 1 / 30)


def test_tables_match_direct_exponential(tables):
    loop = PlanarRobot().closed_loop
    A, B, C = loop.A_aug, loop.B_aug, loop.C_aug
    stack = np.vstack([np.eye(4), np.eye(4)])
    for j in (1, 17, 90, tables.num_times - 2):
        t = tables.times[j]
        F = expm(A * t)
        G = np.linalg.solve(A, (F - np.eye(8))) @ B  # ∫ exp(τA) dτ B, A invertible here
        np.testing.assert_allclose(tables.CF[j], C @ F @ stack, atol=1e-12)
        np.testing.assert_allclose(tables.CG[j], C @ G, atol=1e-12)


def test_covariance_matches_ode_integration(tables):
    loop = PlanarRobot().closed_loop
    A, M, C = loop.A_aug, loop.M_aug, loop.C_aug
    Y0 = np.zeros((8, 8))
    Y0[:4, :4] = loop.P

    def rhs(_, y):
        Y = y.reshape(8, 8)
        return (A @ Y + Y @ A.T + M).ravel()

    t_eval = tables.times[[10, 60, 120]]
    sol = solve_ivp(rhs, (0, t_eval[-1]), Y0.ravel(), t_eval=t_eval, rtol=1e-11, atol=1e-14)
    for k, j in enumerate((10, 60, 120)):
        Y = sol.y[:, k].reshape(8, 8)
        np.testing.assert_allclose(tables.Sigma_q[j], C @ Y @ C.T, rtol=1e-7, atol=1e-12)


def test_infinite_time_entry(tables):
    np.testing.assert_allclose(tables.CG[-1], np.eye(2), atol=1e-12)
    np.testing.assert_allclose(tables.CF[-1], 0.0)
    # The finite tables approach the limit: by 4.27 s within 6 % (e^{-0.707 t} decay).
    assert np.max(np.abs(tables.CG[-2] - tables.CG[-1])) < 0.06
    assert np.max(np.abs(tables.Sigma_q[-2] - tables.Sigma_q[-1])) < 1e-3


def test_discrete_step_matches_integration():
    rng = np.random.default_rng(3)
    A = rng.normal(size=(3, 3)) - 2 * np.eye(3)
    B = rng.normal(size=(3, 1))
    M = np.diag([0.3, 0.1, 0.2])
    F, G, Q = discrete_step(A, B, M, 0.2)
    np.testing.assert_allclose(F, expm(0.2 * A))
    taus = np.linspace(0, 0.2, 4001)
    Fs = np.array([expm(A * s) for s in taus])
    Q_num = np.trapezoid(Fs @ M @ np.swapaxes(Fs, 1, 2), taus, axis=0)
    G_num = np.trapezoid(Fs, taus, axis=0) @ B
    np.testing.assert_allclose(Q, Q_num, rtol=1e-6)
    np.testing.assert_allclose(G, G_num, rtol=1e-6)


def test_means_layouts_agree(tables, rng):
    x_hat = rng.normal(size=4)
    targets = rng.normal(size=(7, 2))
    means = tables.means(x_hat, targets)
    np.testing.assert_allclose(means[5, 3], tables.CF[5] @ x_hat + tables.CG[5] @ targets[3])
    np.testing.assert_allclose(np.moveaxis(tables.means_cm(x_hat, targets), 0, -1), means)


def test_drift_bound_is_certified_and_tight():
    from lqgobs_drake.core.model.prediction import drift_bound

    loop = PlanarRobot().closed_loop
    A, C = loop.A_aug, loop.C_aug
    h = 1 / 30
    bound = drift_bound(C, A, h)
    sampled = max(np.linalg.norm(C @ (expm(A * s) - np.eye(8)), 2) for s in np.linspace(0, h, 201))
    # An upper bound on the sampled maximum over [0, h] ...
    assert bound >= sampled
    # ... within 10 % of it: the series is summed term by term, a little above the norm.
    assert bound < 1.1 * sampled


def test_between_sample_tables_match_a_fine_step(tables):
    # μ̈(t_j) from the tables against a central difference of exact means at t_j ± 1e-4 s.
    loop = PlanarRobot().closed_loop
    A, B, C = loop.A_aug, loop.B_aug, loop.C_aug
    x_hat, c = np.array([0.3, -0.2, 1.5, 0.4]), np.array([4.0, -2.0])
    b = tables.between
    block = np.zeros((10, 10))
    block[:8, :8], block[:8, 8:] = A, B
    y0 = np.concatenate([x_hat, x_hat, c])
    for j in (5, 60):
        t, eps = tables.times[j], 1e-4
        mu = [C @ (expm(block * (t + s)) @ y0)[:8] for s in (-eps, 0.0, eps)]
        acc = (mu[0] - 2 * mu[1] + mu[2]) / eps**2
        # Central difference: O(eps²) truncation and ~1e-16/eps² round-off, so 1e-4 m/s².
        np.testing.assert_allclose(b.accel_x[j] @ x_hat + b.accel_c[j] @ c, acc, atol=1e-4)
    # Σ̄ dominates the grid covariance at both ends of each step.
    for j in (0, 40, tables.num_times - 3):
        for end in (j, j + 1):
            gap = np.linalg.eigvalsh(b.Sigma_bar[j] - tables.Sigma_q[end])
            assert gap.min() >= -1e-15
