"""Gains against the closed forms of docs/method.md §6 and the model's validation."""

import numpy as np
import pytest

from lqgobs_drake import LinearGaussianModel, ModelError, PlanarRobot, closed_loop

S2, S3 = np.sqrt(2.0), np.sqrt(3.0)
I2 = np.eye(2)


def test_lqr_gains_match_closed_form(planar_robot):
    loop = planar_robot.closed_loop
    # Closed form for the double integrator with Q = R = I: L = [I, √2 I], E = I.
    np.testing.assert_allclose(loop.L, np.hstack([I2, S2 * I2]), atol=1e-9)
    np.testing.assert_allclose(loop.E, I2, atol=1e-9)


def test_kalman_gain_and_covariance_match_closed_form(planar_robot):
    loop = planar_robot.closed_loop
    np.testing.assert_allclose(loop.K, np.vstack([S3 * I2, I2]), atol=1e-8)
    P = 0.01 * np.block([[S3 * I2, I2], [I2, S3 * I2]])
    np.testing.assert_allclose(loop.P, P, atol=1e-9)
    # K = P Hᵀ N⁻¹ ties the two together.
    np.testing.assert_allclose(loop.K, loop.P @ planar_robot.H.T / 0.01, atol=1e-8)


def test_riccati_residuals_and_stability(planar_robot):
    m, loop = planar_robot.model, planar_robot.closed_loop
    A, B, Q = m.A, m.B, m.C.T @ m.Q @ m.C
    res = A.T @ loop.S + loop.S @ A - loop.S @ B @ B.T @ loop.S + Q
    assert np.max(np.abs(res)) < 1e-10
    res_p = (
        A @ loop.P
        + loop.P @ A.T
        + m.motion_noise
        - loop.P @ m.H.T @ np.linalg.inv(m.measurement_noise) @ m.H @ loop.P
    )
    # 1e-10: the filter is solved with M + 1e-12 I (see linear.closed_loop), plus round-off.
    assert np.max(np.abs(res_p)) < 1e-10
    assert np.max(np.linalg.eigvals(loop.A_aug).real) < -0.7  # LQR −0.707, filter −0.866


def test_augmented_matrices_structure(planar_robot):
    loop = planar_robot.closed_loop
    A, B, H = planar_robot.A, planar_robot.B, planar_robot.H
    BL, KH = B @ loop.L, loop.K @ H
    np.testing.assert_allclose(loop.A_aug, np.block([[A, -BL], [KH, A - BL - KH]]))
    np.testing.assert_allclose(loop.M_aug[4:, 4:], loop.K @ (0.01 * I2) @ loop.K.T)
    np.testing.assert_allclose(loop.C_aug @ np.arange(8.0), [0.0, 1.0])


def _toy_model(**kwargs):
    # A spring-damper whose position needs a steady input 4/3 c to be held at c.
    A = np.array([[0.0, 1.0], [-2.0, -0.3]])
    B = np.array([[0.0], [1.5]])
    C = np.array([[1.0, 0.0]])
    return LinearGaussianModel(
        A=A,
        B=B,
        C=C,
        H=C,
        motion_noise=0.01 * np.eye(2),
        measurement_noise=[[0.01]],
        Q=[[3.0]],
        R=[[0.5]],
        **kwargs,
    )


def _steady_configuration(model, loop, c):
    A, B = model.A, model.B
    return model.C @ np.linalg.solve(-(A - B @ loop.L), B @ loop.E @ c)


def test_steady_state_form_settles_at_target_and_paper_form_trades_off():
    paper = _toy_model()
    regulated = _toy_model(steady_state_map=(np.array([[1.0], [0.0]]), np.array([[4.0 / 3.0]])))
    c = np.array([0.7])
    # u = u*(c) − L(x − x*(c)) regulates to c exactly, whatever the costs (docs/method.md §1) ...
    assert _steady_configuration(regulated, closed_loop(regulated), c) == pytest.approx(
        c, abs=1e-12
    )
    # ... while the paper's E is the LQ tracking optimum, which trades error against the
    # holding input: it stops short, at 0.54 for these numbers.
    assert _steady_configuration(paper, closed_loop(paper), c) == pytest.approx([0.54], abs=1e-9)


def test_paper_E_equals_steady_state_form_for_planar_robot(planar_robot):
    # x*(c) = (c, 0), u*(c) = 0: E = L Cᵀ = I (docs/method.md §1).
    np.testing.assert_allclose(
        planar_robot.closed_loop.E, planar_robot.closed_loop.L @ planar_robot.C.T, atol=1e-9
    )


@pytest.mark.parametrize(
    "kwargs, message",
    [
        ({"motion_noise": -0.01 * np.eye(4)}, "not positive semidefinite"),
        (
            {"motion_noise": np.array([[0, 1, 0, 0], [0, 0, 0, 0], [0] * 4, [0] * 4]) + np.eye(4)},
            "not symmetric",
        ),
        ({"measurement_noise": np.eye(3)}, "must be 2x2"),
        ({"Q": -np.eye(2)}, "positive definite"),
    ],
)
def test_bad_matrices_are_refused_with_their_name(kwargs, message):
    with pytest.raises(ModelError, match=message):
        _ = PlanarRobot(**kwargs).closed_loop


def test_uncontrollable_model_names_the_mode():
    A = np.diag([-1.0, 0.5])
    B = np.array([[1.0], [0.0]])  # the unstable mode at 0.5 cannot be reached
    C = np.eye(2)
    model = LinearGaussianModel(
        A=A,
        B=B,
        C=C,
        H=C,
        motion_noise=np.eye(2),
        measurement_noise=np.eye(2),
        Q=np.eye(2),
        R=[[1.0]],
        name="toy",
    )
    with pytest.raises(ModelError, match=r"toy: \(A, B\) is not controllable.*0\.5"):
        closed_loop(model)


def test_unobservable_model_is_refused():
    A = np.array([[0.0, 1.0], [0.0, 0.0]])
    B = np.array([[0.0], [1.0]])
    H = np.array([[0.0, 1.0]])  # velocity only: the position is unobservable
    model = LinearGaussianModel(
        A=A,
        B=B,
        C=np.array([[1.0, 0.0]]),
        H=H,
        motion_noise=np.eye(2),
        measurement_noise=[[1.0]],
        Q=[[1.0]],
        R=[[1.0]],
        name="velocity-only",
    )
    with pytest.raises(ModelError, match="not observable"):
        closed_loop(model)


def test_noise_scale_scales_covariances():
    robot = PlanarRobot(noise_scale=2.0)
    np.testing.assert_allclose(robot.motion_noise, 0.04 * np.eye(4))
    np.testing.assert_allclose(robot.closed_loop.P, 4 * PlanarRobot().closed_loop.P, rtol=1e-9)
    with pytest.raises(ModelError, match="noise_scale"):
        PlanarRobot(noise_scale=-1)
