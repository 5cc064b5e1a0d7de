"""Numbers for the quadrotor's linear model, discrete Kalman filter, prediction tables and the
cached relinearisation."""

from __future__ import annotations

import numpy as np
import pytest
from pydrake.systems.estimators import DiscreteTimeSteadyStateKalmanFilter

from lqgobs_drake.core.geometry.shapes import Box, Sphere
from lqgobs_drake.core.model.linear import pbh_uncontrollable_modes, pbh_unobservable_modes
from lqgobs_drake.core.obstacle.obstacle import LQGObstacle
from lqgobs_drake.errors import ModelError
from lqgobs_drake.robots.quadrotor import QuadrotorParams, hover_state
from lqgobs_drake.robots.quadrotor.cache import LinearizationCache
from lqgobs_drake.robots.quadrotor.linearization import (
    C_POSITION,
    X_TARGET,
    camera_jacobian,
    check_hover_model,
    discrete_kalman,
    hover_linearization_at,
    hover_lqr,
    linearize_hover,
    to_linear_coordinates,
)
from lqgobs_drake.robots.quadrotor.model import QuadrotorRobot
from lqgobs_drake.systems.controller import LQGController

P = QuadrotorParams()
DT = 1.0 / 30.0


@pytest.fixture(scope="module")
def cache():
    return LinearizationCache()


def test_hover_model_controllable_observable_and_closed_loop_stable(cache):
    lin = linearize_hover([2.0, 1.0, 1.2])
    check_hover_model(lin)  # raises if not
    assert pbh_uncontrollable_modes(lin.A, lin.B) == []
    assert pbh_unobservable_modes(lin.A, lin.H) == []
    # A, B (hence L) do not depend on the hover position; H does (the camera rows only).
    other = linearize_hover([8.0, 4.0, 2.0])
    np.testing.assert_array_equal(lin.A, other.A)
    np.testing.assert_array_equal(lin.B, other.B)
    assert np.abs(lin.H[0:3] - other.H[0:3]).max() > 0.1
    np.testing.assert_allclose(lin.H[3:], other.H[3:], atol=1e-12)
    assert np.abs(lin.A[:, 0:3]).max() == 0.0  # translation invariance
    eig = cache.lqr.closed_loop_eigenvalues
    assert eig.real.max() < 0
    # The regularised yaw is the slowest mode (~ -0.032 1/s); every other one is faster than
    # 1.3 1/s, with damping of at least 0.5 (the Butterworth pattern of a position cost).
    slow = np.sort(-eig.real)
    assert slow[0] == pytest.approx(0.0316, abs=2e-3)
    assert slow[1] > 1.3
    damping = -eig.real / np.abs(eig)
    assert damping.min() > 0.49


def test_lqr_law_in_absolute_coordinates_equals_deviation_form(cache):
    lqr = cache.lqr
    np.testing.assert_allclose(lqr.E, lqr.L @ X_TARGET, atol=1e-15)
    rng = np.random.default_rng(3)
    L, E, x_lin_bar, u_hover = QuadrotorRobot(cells=cache).controller_gains()
    controller = LQGController(L, E, x_bar=x_lin_bar, u_bar=u_hover)
    for _ in range(5):
        p0 = rng.uniform([0, 0, 0.5], [10, 5, 2.5])  # any hover as linearisation point
        x_bar, u_bar, c_bar = hover_state(p0), P.hover_input(), p0
        x_hat = hover_state(p0 + rng.normal(size=3)) + 0.1 * rng.normal(size=13)
        c = rng.uniform([0, 0, 0.5], [10, 5, 2.5])
        deviation = u_bar - lqr.L @ (x_hat - x_bar) + lqr.E @ (c - c_bar)
        np.testing.assert_allclose(controller.control(x_hat, c), deviation, atol=1e-10)
    # Hovering at the target is an equilibrium of the law: u = u_bar.
    np.testing.assert_allclose(controller.control(hover_state(c), c), P.hover_input(), atol=1e-12)


def test_model_error_names_model_and_position():
    # A vertical magnetic field cannot fix the yaw: (A, H) is not observable.
    lin = linearize_hover([1.0, 2.0, 1.5], QuadrotorParams(k_d=(0.0, 0.0, -1.0)))
    with pytest.raises(ModelError, match=r"quadrotor hover at \[1.0, 2.0, 1.5\].*not observable"):
        check_hover_model(lin)
    with pytest.raises(ModelError, match="camera's height"):
        linearize_hover([1.0, 2.0, P.p_bar[2]])
    # Without the regularising state cost the yaw is not detectable and the LQR fails.
    with pytest.raises(ModelError, match="detectable"):
        hover_lqr(lin.A, lin.B, regularization=0.0)


def test_discrete_kalman_gain_solves_its_riccati_equation():
    lin = linearize_hover([3.0, 1.5, 1.2])
    density = lin.V @ P.motion_noise_covariance() @ lin.V.T
    Nd = P.measurement_noise_covariance()
    kf = discrete_kalman(lin.A, lin.H, density, Nd, DT)
    assert kf.riccati_residual() < 1e-10
    Pm, K, H, F = kf.P_minus, kf.K, kf.H, kf.F
    # Filter form: K = P⁻Hᵀ(HP⁻Hᵀ + N)⁻¹, P⁺ = (I − KH)P⁻, P⁻ = F P⁺ Fᵀ + Qd.
    np.testing.assert_allclose(
        K, Pm @ H.T @ np.linalg.inv(H @ Pm @ H.T + Nd), rtol=1e-8, atol=1e-12
    )
    np.testing.assert_allclose(kf.P_plus, (np.eye(13) - K @ H) @ Pm, rtol=1e-7, atol=1e-14)
    np.testing.assert_allclose(F @ kf.P_plus @ F.T + kf.Qd, Pm, rtol=1e-7, atol=1e-14)
    # Drake's discrete filter returns the predictor-form gain F K.
    L_drake = DiscreteTimeSteadyStateKalmanFilter(F, H, kf.Qd, Nd)
    np.testing.assert_allclose(L_drake, F @ K, rtol=1e-6, atol=1e-9)
    # The error dynamics (I − KH)F are stable.
    assert np.abs(np.linalg.eigvals((np.eye(13) - K @ H) @ F)).max() < 1.0
    # The camera fixes the position to ~1-2 cm per frame at the realistic noise.
    std = np.sqrt(np.diag(kf.P_plus))
    assert 0.001 < std[0:3].max() < 0.03


def test_tables_limits_and_monotone_covariance(cache):
    cell = cache.cell_at([5.0, 2.5, 1.5])
    T = cell.tables
    assert T.times[-1] == np.inf and T.time_step == pytest.approx(DT)
    assert T.horizon == pytest.approx(3.0)  # 4 time constants of the 1.34 1/s position mode
    np.testing.assert_allclose(T.CG[-1], np.eye(3), atol=1e-9)
    np.testing.assert_array_equal(T.CF[-1], 0.0)
    np.testing.assert_allclose(T.CF[0], C_POSITION, atol=1e-15)
    np.testing.assert_allclose(T.Sigma_q[0], cell.kalman.P_plus[:3, :3], atol=1e-15)
    # By the horizon the mean has settled: |CF| ≤ 3 % of its start, CG within 3 % of I.
    assert np.abs(T.CF[-2]).max() < 0.03
    assert np.abs(T.CG[-2] - np.eye(3)).max() < 0.03
    # Σ_q(t) grows towards Σ_q(∞) and never exceeds it (the ∞ entry bounds the slow creep).
    for S in T.Sigma_q[:-1]:
        assert np.linalg.eigvalsh(T.Sigma_q[-1] - S).min() > -1e-9


def _sampled_data_monte_carlo(cell, lqr, density, Nd, x_lin0, c, times, samples, rng, h=1e-3):
    """Euler–Maruyama (step h) of ẋ = Ax − BLx̂ + BEc + w, x̂̇ = (A − BL)x̂ + BEc, with the
    filter's update x̂⁺ = x̂⁻ + K(Hx + n − Hx̂⁻) every frame: independent of Van Loan."""
    A, B, H, K = cell.linearization.A, cell.linearization.B, cell.linearization.H, cell.K
    L, E = lqr.L, lqr.E
    chol_P = np.linalg.cholesky(cell.kalman.P_plus)
    x = x_lin0 + rng.standard_normal((samples, 13)) @ chol_P.T  # x ~ N(x̂, P⁺)
    x_hat = np.repeat(x_lin0[None], samples, axis=0)
    chol_M = np.linalg.cholesky(density + 1e-18 * np.eye(13))
    chol_N = np.linalg.cholesky(Nd)
    steps_per_frame = int(round(DT / h))
    out = {}
    frame = 0
    want = {int(round(t / DT)): t for t in times}
    while frame <= max(want):
        if frame in want:
            out[want[frame]] = x[:, 0:3].copy()
        for _ in range(steps_per_frame):
            u = -x_hat @ L.T + c @ E.T
            x = x + h * (x @ A.T + u @ B.T) + np.sqrt(h) * rng.standard_normal(x.shape) @ chol_M.T
            x_hat = x_hat + h * (x_hat @ A.T + u @ B.T)
        z = x @ H.T + rng.standard_normal((samples, 13)) @ chol_N.T
        x_hat = x_hat + (z - x_hat @ H.T) @ K.T
        frame += 1
    return out


def test_tables_match_brute_force_monte_carlo(cache):
    """CF x̂ + CG c and Σ_q(t) against 4000 Euler–Maruyama samples of the linear loop.

    Tolerances: the sample covariance of 4000 Gaussian samples has a relative standard error
    of sqrt(2/4000) = 2.2 %, the sample mean one of σ/63; Euler at h = 1 ms adds < 1 %.
    """
    cell = cache.cell_at([7.0, 1.5, 1.2])
    T = cell.tables
    density = cache.motion_density
    Nd = cache.measurement_noise
    x_lin0 = to_linear_coordinates(hover_state([7.0, 1.5, 1.2]), P)
    x_lin0[3:6] = [0.5, -0.3, 0.1]  # moving
    c = np.array([6.0, 2.0, 1.4])
    times = [10 * DT, 30 * DT, 60 * DT]
    mc = _sampled_data_monte_carlo(
        cell, cache.lqr, density, Nd, x_lin0, c, times, 4000, np.random.default_rng(7)
    )
    for t in times:
        j = int(round(t / DT))
        mean = T.CF[j] @ x_lin0 + T.CG[j] @ c
        sigma = T.Sigma_q[j]
        samples = mc[t]
        std = np.sqrt(np.diag(sigma))
        # Euler's bias on the mean (the 40 1/s force lag, h = 1 ms) is ~1 cm, so the mean is
        # checked against an accurate noise-free integration below, here only loosely.
        np.testing.assert_allclose(samples.mean(axis=0), mean, atol=5 * std.max() / 63 + 0.02)
        emp = np.cov(samples.T)
        np.testing.assert_allclose(np.sqrt(np.diag(emp)), std, rtol=0.06)
        # Correlations too (the tilt couples x and z only weakly; allow 0.06).
        corr = emp / np.outer(np.sqrt(np.diag(emp)), np.sqrt(np.diag(emp)))
        corr_ref = sigma / np.outer(std, std)
        np.testing.assert_allclose(corr, corr_ref, atol=0.06)


def test_tables_mean_matches_accurate_noise_free_integration(cache):
    """μ(t, c) = CF x̂ + CG c against RK45 (rtol 1e-10) between frames plus the jump."""
    from scipy.integrate import solve_ivp

    cell = cache.cell_at([2.0, 3.5, 1.8])
    A, B, H, K = cell.linearization.A, cell.linearization.B, cell.linearization.H, cell.K
    L, E = cache.lqr.L, cache.lqr.E
    x_lin0 = to_linear_coordinates(hover_state([2.0, 3.5, 1.8]), P)
    x_lin0[3:6] = [-1.0, 0.4, 0.2]
    c = np.array([3.0, 3.0, 1.5])
    y = np.concatenate([x_lin0, x_lin0])

    def flow(_, y):
        x, xh = y[:13], y[13:]
        u = -L @ xh + E @ c
        return np.concatenate([A @ x + B @ u, A @ xh + B @ u])

    T = cell.tables
    for j in range(1, 61):
        y = solve_ivp(flow, (0, DT), y, rtol=1e-10, atol=1e-12).y[:, -1]
        y[13:] = y[13:] + K @ (H @ y[:13] - H @ y[13:])
        if j in (1, 15, 60):
            np.testing.assert_allclose(y[:3], T.CF[j] @ x_lin0 + T.CG[j] @ c, atol=1e-7)


def test_quantisation_error_of_the_cell_grid():
    """The 0.5 m grid's effect on the predicted position std, in the flight envelope
    (z ≤ 2.2 m): at most 3 mm, at most 8 % of Σ_q(∞)'s std (measured: 2.2 mm, 5.8 %)."""
    grid = LinearizationCache()
    exact = LinearizationCache(cell_size=1e-6)
    rng = np.random.default_rng(0)
    worst_abs = worst_inf = 0.0
    for p in rng.uniform([0.5, 0.5, 0.4], [9.5, 4.5, 2.2], size=(8, 3)):
        a = np.sqrt(np.einsum("jii->ji", grid.cell_at(p).tables.Sigma_q))
        b = np.sqrt(np.einsum("jii->ji", exact.cell_at(p).tables.Sigma_q))
        worst_abs = max(worst_abs, np.abs(a - b).max())
        worst_inf = max(worst_inf, (np.abs(a[-1] - b[-1]) / b[-1]).max())
    assert worst_abs < 3e-3
    assert worst_inf < 0.08
    assert grid.key([0.26, 0.24, 1.3]) == (1, 0, 3)
    np.testing.assert_allclose(grid.key_position((1, 0, 3)), [0.5, 0.0, 1.5])


def test_cache_hits_and_shared_lqr(cache):
    before = (cache.hits, cache.misses)
    a = cache.cell_at([4.1, 2.2, 1.4])
    b = cache.cell_at([3.9, 2.1, 1.6])  # same cell
    assert a is b
    assert cache.misses == before[1] + 1 and cache.hits == before[0] + 1
    np.testing.assert_array_equal(a.closed_loop.L, cache.lqr.L)
    assert a.closed_loop.model.num_states == 13
    assert a.closed_loop.model.num_configurations == 3


def test_cell_obstacle_is_the_union_of_its_primitives(cache):
    # The LQG-Obstacle culls far primitives; with the ellipsoid bound a target is inside the
    # union iff it is inside one primitive's, so the union of one-primitive obstacles (no
    # culling possible) is an independent reference.
    obstacles = [
        Box([5.0, -0.1, 1.75], [10.4, 0.2, 3.5]),
        Box([5.0, 2.5, -0.1], [10.4, 5.4, 0.2]),
        Box(
            [3.0, 2.0, 1.5],
            [0.4, 1.0, 3.0],
            rotation=np.array([[0, -1, 0], [1, 0, 0], [0, 0, 1.0]]),
        ),
        Box([6.0, 3.5, 1.2], [1.0, 1.0, 1.0]),
        Sphere([7.5, 1.5, 1.3], 0.4),
    ]
    robot = QuadrotorRobot(radius=0.3, cells=cache)
    cell = robot.cell_at(robot.initial_state([5.0, 2.0, 1.3]))
    rng = np.random.default_rng(11)
    for scale in (1.0, 5.0):
        tables = cell.tables
        if scale != 1.0:
            tables = tables.scaled_covariance(scale**2)  # keeps the between-sample bound
        culled = LQGObstacle(cell, obstacles, p=0.03, tables=tables)
        parts = [LQGObstacle(cell, [o], p=0.03, tables=tables) for o in obstacles]
        for _ in range(6):
            x = to_linear_coordinates(hover_state(rng.uniform([1, 0.5, 0.5], [9, 4.5, 2.5])), P)
            x[3:6] = rng.normal(scale=0.8, size=3)
            targets = rng.uniform([0, 0, 0], [10, 5, 3], size=(60, 3))
            union = np.any([part.contains(x, targets) for part in parts], axis=0)
            np.testing.assert_array_equal(culled.contains(x, targets), union)
            order = np.argsort(targets[:, 0])
            free = np.flatnonzero(~union[order])
            assert culled.furthest_free(x, targets[order]) == (free[-1] if free.size else -1)
        means = culled.means(x, targets[:5])
        np.testing.assert_allclose(
            culled.mahalanobis_distances(means),
            np.concatenate([part.mahalanobis_distances(means) for part in parts]),
            rtol=1e-12,
        )


def test_analytic_camera_rows_match_drakes_linearize():
    """``hover_linearization_at`` (the reference's A, B, V, W and an analytic camera Jacobian)
    against Drake's ``Linearize`` at each position: 1e-9 absolute (the entries are O(1) and
    Drake's autodiff derivatives are exact to round-off, ~1e-15)."""
    ref = linearize_hover([0.0, 0.0, 1.0])
    rng = np.random.default_rng(3)
    for p in rng.uniform([-1.0, -1.0, 0.2], [11.0, 6.0, 3.2], size=(6, 3)):
        drake = linearize_hover(p)
        fast = hover_linearization_at(p, ref)
        for name in ("A", "B", "V", "H", "W", "x_bar", "u_bar", "z_bar"):
            np.testing.assert_allclose(
                getattr(fast, name), getattr(drake, name), rtol=0, atol=1e-9, err_msg=name
            )
        np.testing.assert_allclose(fast.H[0:3, 0:3], camera_jacobian(p), rtol=0, atol=0)
    with pytest.raises(ModelError, match="camera's height"):
        hover_linearization_at([1.0, 1.0, P.p_bar[2]], ref)


def test_warm_tube_builds_the_cells_around_the_path():
    """``warm_along`` with a margin: exactly the cells nearest some point within the margin
    (per axis) of the path, counted against a dense brute-force enumeration of such points."""
    cache = LinearizationCache()
    path = np.array([[1.0, 1.0, 1.0], [2.2, 1.3, 1.1]])
    margin = (0.5, 0.5, 0.25)
    built = cache.warm_along(path, step=0.05, margin=margin)
    # Oracle: sample the path densely, offset each sample over a fine grid of the margin box.
    s = np.linspace(0.0, 1.0, 121)[:, None]
    pts = path[0] + s * (path[1] - path[0])
    offs = np.stack(
        np.meshgrid(*[np.linspace(-m, m, 11) for m in margin], indexing="ij"), axis=-1
    ).reshape(-1, 3)
    expect = {cache.key(q) for q in (pts[:, None, :] + offs[None]).reshape(-1, 3)}
    assert set(cache.keys()) == expect and built == len(expect)
    before = cache.misses
    for q in pts:
        cache.cell_at(q + np.array([0.49, -0.49, 0.24]))
    assert cache.misses == before  # every cell of the tube was built ahead of time
    assert cache.warm_along(path, step=0.05, margin=margin) == 0
    with pytest.raises(ModelError, match="warm margin"):
        cache.warm_along(path, margin=-0.1)


def test_quadrotor_robot_warms_its_default_tube():
    robot = QuadrotorRobot(radius=0.3)
    path = np.array([[1.0, 1.0, 1.0], [1.6, 1.0, 1.0]])
    built = robot.warm_along(path)
    assert built == len(robot.cached_keys()) > 2  # more than the path's own two cells
    assert set(robot.cached_keys()) >= {robot.cells.key(q) for q in path}
