"""The constant-velocity Kalman filter of an obstacle's track (docs/method.md, "Moving
obstacles and several robots").

Oracles: the filter iterated to convergence (against Drake's DARE), a vectorised Monte Carlo of
true constant-velocity motion and noisy measurements (the estimation error's covariance), and
the closed-form prediction covariance against repeated one-step predictions.
"""

import numpy as np
import pytest

from lqgobs_drake import Disc, LQGObsError
from lqgobs_drake.core.moving.tracking import ConstantVelocityFilter, cv_transition, steady_state

PERIOD, Q_DENSITY, SIGMA = 0.1, 0.5, 0.1


@pytest.mark.parametrize("dim", [2, 3])
def test_iterated_filter_converges_to_the_dare_steady_state(dim):
    prior, post = steady_state(dim, period=PERIOD, q=Q_DENSITY, sigma=SIGMA)
    track = ConstantVelocityFilter(np.zeros(2 * dim), 4.0 * np.eye(2 * dim), Q_DENSITY, SIGMA)
    z = np.zeros(dim)
    for _ in range(400):
        track = track.predict(PERIOD)
        before = track.covariance
        track = track.update(z)
    # Converged to 1e-10 relative (the Riccati map contracts by ~0.9 per step here).
    np.testing.assert_allclose(before, prior, rtol=1e-10, atol=1e-14)
    np.testing.assert_allclose(track.covariance, post, rtol=1e-10, atol=1e-14)
    # Per axis the steady state is the same 2x2 block (axes are independent).
    assert np.allclose(post[0, 0], post[dim - 1, dim - 1]) and abs(post[0, 1]) < 1e-15


def test_estimation_error_covariance_matches_the_filter_by_monte_carlo():
    """20,000 independent tracks: true motion sampled exactly (white acceleration), noisy
    position measurements at 10 Hz; after 60 updates the empirical covariance of the error
    x − x̂ matches the filter's P entry by entry within 4 SE (SE of a sample covariance
    entry: √((P_aa P_bb + P_ab²) / n))."""
    rng = np.random.default_rng(20120514)
    trials, dim = 20_000, 2
    F, Q = cv_transition(dim, PERIOD, Q_DENSITY)
    P0 = np.diag([0.25, 0.25, 1.0, 1.0])
    truth = rng.standard_normal((trials, 4)) @ np.linalg.cholesky(P0).T
    track = ConstantVelocityFilter(np.zeros((trials, 4)), P0, Q_DENSITY, SIGMA)
    chol_q = np.linalg.cholesky(Q)
    for _ in range(60):
        truth = truth @ F.T + rng.standard_normal((trials, 4)) @ chol_q.T
        track = track.predict(PERIOD)
        z = truth[:, :dim] + SIGMA * rng.standard_normal((trials, dim))
        track = track.update(z)
    err = truth - track.mean
    emp = err.T @ err / trials
    P = track.covariance
    se = np.sqrt((np.outer(np.diag(P), np.diag(P)) + P**2) / trials)
    assert np.all(np.abs(emp - P) <= 4 * se)
    # The mean error is 0 within 4 SE too (unbiased).
    assert np.all(np.abs(err.mean(axis=0)) <= 4 * np.sqrt(np.diag(P) / trials))


def test_prediction_covariance_closed_form():
    rng = np.random.default_rng(4)
    A = rng.standard_normal((6, 6))
    P = A @ A.T / 6
    track = ConstantVelocityFilter(rng.standard_normal(6), P, 0.3, 0.1, time=2.0)
    times = np.array([0.0, 0.5, 1.0, 2.5])
    means, covs = track.prediction(times)
    d = 3
    Pp, Ppv, Pv = P[:d, :d], P[:d, d:], P[d:, d:]
    for t, m, S in zip(times, means, covs, strict=True):
        expect = Pp + t * (Ppv + Ppv.T) + t**2 * Pv + 0.3 * t**3 / 3 * np.eye(d)
        np.testing.assert_allclose(S, expect, rtol=1e-12, atol=1e-14)  # round-off
        np.testing.assert_allclose(m, track.mean[:d] + t * track.mean[d:], rtol=0, atol=1e-14)
    # Repeated one-step predictions (100 steps of 25 ms) reach the same covariance at 2.5 s.
    step = track
    for _ in range(100):
        step = step.predict(0.025)
    np.testing.assert_allclose(step.covariance[:d, :d], covs[-1], rtol=1e-10)
    assert step.time == pytest.approx(4.5)


def test_track_as_obstacle_predicts_like_the_filter():
    track = ConstantVelocityFilter(
        np.array([1.0, 2.0, 0.5, -0.3]), np.diag([0.02, 0.03, 0.1, 0.2]), 0.4, 0.1, time=1.0
    )
    obstacle = track.as_obstacle(Disc([0.0, 0.0], 0.3))
    times = np.array([0.0, 0.2, 1.0, 3.0, np.inf])
    disp, cov = obstacle.prediction(1.5, times)
    means, covs = track.prediction(0.5 + times[:-1])
    np.testing.assert_allclose(disp[:-1], means - means[0], rtol=0, atol=1e-14)
    np.testing.assert_allclose(cov[:-1], covs, rtol=1e-12)
    # ∞: held where the horizon leaves it.
    np.testing.assert_array_equal(disp[-1], disp[-2])
    np.testing.assert_array_equal(cov[-1], cov[-2])


def test_bad_inputs_name_the_value():
    with pytest.raises(LQGObsError, match="acceleration noise q"):
        ConstantVelocityFilter(np.zeros(4), np.eye(4), -1.0, 0.1)
    with pytest.raises(LQGObsError, match="measurement std sigma"):
        ConstantVelocityFilter(np.zeros(4), np.eye(4), 1.0, 0.0)
    with pytest.raises(LQGObsError, match="measurement std sigma"):
        ConstantVelocityFilter(np.zeros(4), np.eye(4), 1.0, np.nan)
    with pytest.raises(LQGObsError, match=r"mean must be \(2d,\)"):
        ConstantVelocityFilter(np.zeros(5), np.eye(5), 1.0, 0.1)
    with pytest.raises(LQGObsError, match="covariance must be positive semidefinite"):
        ConstantVelocityFilter(np.zeros(4), -np.eye(4), 1.0, 0.1)
    track = ConstantVelocityFilter(np.zeros(4), np.eye(4), 1.0, 0.1)
    with pytest.raises(LQGObsError, match="measurement must be finite of shape"):
        track.update(np.zeros(3))
    with pytest.raises(LQGObsError, match="dt must be finite"):
        track.predict(-0.1)
    with pytest.raises(LQGObsError, match="times must be finite"):
        track.prediction([0.0, np.nan])
    with pytest.raises(LQGObsError, match="acceleration noise q must be finite and > 0"):
        steady_state(2, period=0.1, q=0.0, sigma=0.1)
    with pytest.raises(LQGObsError, match="speed_std"):
        ConstantVelocityFilter.from_measurement([0.0, 0.0], sigma=0.1, q=1.0, speed_std=-1.0)
