"""Numbers for the 13-D quadrotor (docs/method.md §6): equilibrium, linearisation, kinematics,
sensors.

Finite-difference tolerances: central differences with step h = 1e-6 have truncation error
~h^2 |f'''| ~ 1e-10 and round-off ~eps |f| / h ~ 1e-9 for |f| ~ 10 (the force lag k_phi = 40
sets the largest entries), so Jacobians are compared with atol 1e-6 * max(1, |J|).
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from pydrake.autodiffutils import AutoDiffXd, ExtractGradient, ExtractValue, InitializeAutoDiff
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import (
    ConstantVectorSource,
    FirstOrderTaylorApproximation,
    Linearize,
)
from scipy.spatial.transform import Rotation

from lqgobs_drake.robots.quadrotor import (
    MEAS_MAG,
    MEASUREMENT_SIZE,
    MOTION_NOISE_SIZE,
    STATE_SIZE,
    QuadrotorParams,
    QuadrotorPlant,
    QuadrotorPlant_,
    QuadrotorSensors,
    QuadrotorSensors_,
    hover_input,
    hover_state,
    motion_noise_input_matrix,
    quadrotor_dynamics,
    quadrotor_measurement,
    rotation_matrix,
    rotation_vector_rate,
)
from lqgobs_drake.robots.quadrotor.plant import _kinematic_coefficient

P = QuadrotorParams()
HOVER_P = np.array([2.0, 1.0, 1.0])
X_HOVER = hover_state(HOVER_P)
U_HOVER = hover_input()
# A tilted, moving, spinning state, off equilibrium.
X_TILT = np.concatenate(
    [[3.0, 1.5, 1.2], [1.0, -0.5, 0.2], [0.4, -0.3, 0.8], [0.5, -0.2, 0.3], [6.0]]
)
U_TILT = np.array([0.1, 0.2, -0.3, 4.0])
N_TILT = np.array([0.1, -0.2, 0.05, 0.3, 0.0, -0.1, 0.2])
H = 1e-6


def fd_jacobian(f, x0, h=H):
    x0 = np.asarray(x0, dtype=float)
    cols = []
    for i in range(x0.size):
        e = np.zeros_like(x0)
        e[i] = h
        cols.append((f(x0 + e) - f(x0 - e)) / (2 * h))
    return np.stack(cols, axis=-1)


def assert_jac_close(J, J_ref):
    np.testing.assert_allclose(J, J_ref, rtol=0, atol=1e-6 * max(1.0, np.abs(J_ref).max()))


def plant_context(plant, x, u, n=None):
    ctx = plant.CreateDefaultContext()
    ctx.SetContinuousState(x)
    plant.GetInputPort("u").FixValue(ctx, u)
    plant.GetInputPort("motion_noise").FixValue(
        ctx, np.zeros(MOTION_NOISE_SIZE) if n is None else n
    )
    return ctx


def sensors_context(sensors, x, n=None):
    ctx = sensors.CreateDefaultContext()
    sensors.GetInputPort("state").FixValue(ctx, x)
    sensors.GetInputPort("measurement_noise").FixValue(
        ctx, np.zeros(MEASUREMENT_SIZE) if n is None else n
    )
    return ctx


def fd_plant(x, u, n):
    A = fd_jacobian(lambda xx: quadrotor_dynamics(xx, u, n, P), x)
    B = fd_jacobian(lambda uu: quadrotor_dynamics(x, uu, n, P), u)
    V = fd_jacobian(lambda nn: quadrotor_dynamics(x, u, nn, P), n)
    return A, B, V


# (a) hover ------------------------------------------------------------------------------


def test_hover_is_equilibrium():
    xdot = quadrotor_dynamics(X_HOVER, U_HOVER, np.zeros(MOTION_NOISE_SIZE), P)
    assert np.abs(xdot).max() < 1e-12
    plant = QuadrotorPlant(P)
    ctx = plant_context(plant, X_HOVER, U_HOVER)
    assert np.abs(plant.EvalTimeDerivatives(ctx).CopyToVector()).max() < 1e-12
    np.testing.assert_array_equal(U_HOVER, [0, 0, 0, 0.5 * 9.8])
    np.testing.assert_array_equal(X_HOVER[12], 0.5 * 9.8)


def test_plant_ports_and_default_state():
    plant = QuadrotorPlant()
    assert plant.num_input_ports() == 2 and plant.num_output_ports() == 1
    assert plant.GetInputPort("u").size() == 4
    assert plant.GetInputPort("motion_noise").size() == MOTION_NOISE_SIZE == 7
    assert plant.GetOutputPort("state").size() == STATE_SIZE == 13
    assert plant.u_port.get_index() == plant.GetInputPort("u").get_index()
    ctx = plant.CreateDefaultContext()
    np.testing.assert_array_equal(
        ctx.get_continuous_state_vector().CopyToVector(), hover_state(np.zeros(3))
    )
    # No direct feedthrough, so the plant can close a loop through sensors and controller.
    assert not plant.HasAnyDirectFeedthrough()
    ctx.SetContinuousState(X_TILT)
    np.testing.assert_array_equal(plant.GetOutputPort("state").Eval(ctx), X_TILT)


def test_plant_derivatives_match_function_with_noise():
    plant = QuadrotorPlant(P)
    ctx = plant_context(plant, X_TILT, U_TILT, N_TILT)
    np.testing.assert_allclose(
        plant.EvalTimeDerivatives(ctx).CopyToVector(),
        quadrotor_dynamics(X_TILT, U_TILT, N_TILT, P),
        rtol=0,
        atol=1e-14,
    )
    # Noise enters additively through the constant V.
    np.testing.assert_allclose(
        quadrotor_dynamics(X_TILT, U_TILT, N_TILT, P) - quadrotor_dynamics(X_TILT, U_TILT, None, P),
        motion_noise_input_matrix() @ N_TILT,
        atol=1e-14,
    )


def test_unconnected_noise_port_is_zero_and_hover_simulates():
    b = DiagramBuilder()
    plant = b.AddSystem(QuadrotorPlant(P))
    src = b.AddSystem(ConstantVectorSource(U_HOVER))
    b.Connect(src.get_output_port(), plant.GetInputPort("u"))
    diagram = b.Build()
    sim = Simulator(diagram)
    ctx = plant.GetMyMutableContextFromRoot(sim.get_mutable_context())
    ctx.SetContinuousState(X_HOVER)
    sim.AdvanceTo(1.0)
    np.testing.assert_allclose(
        ctx.get_continuous_state_vector().CopyToVector(), X_HOVER, atol=1e-12
    )


def test_vectorised_batch_matches_rows():
    xs = np.stack([X_HOVER, X_TILT, hover_state([0.0, 0.0, 0.5])])
    us = np.stack([U_HOVER, U_TILT, U_HOVER])
    batch = quadrotor_dynamics(xs, us, None, P)
    rows = np.stack([quadrotor_dynamics(x, u, None, P) for x, u in zip(xs, us, strict=True)])
    np.testing.assert_allclose(batch, rows, atol=1e-14)
    zb = quadrotor_measurement(xs, None, P)
    zr = np.stack([quadrotor_measurement(x, None, P) for x in xs])
    np.testing.assert_allclose(zb, zr, atol=1e-14)
    # A batch mixing small and large |r| takes both branches of the series switch.
    rs = np.array([[0.0, 0.0, 0.0], [1e-9, 0.0, 0.0], [0.05, 0.0, 0.02], [0.4, -0.3, 0.8]])
    Rb = rotation_matrix(rs)
    for r, R in zip(rs, Rb, strict=True):
        np.testing.assert_allclose(R, Rotation.from_rotvec(r).as_matrix(), atol=1e-15)


def test_single_and_array_paths_agree_float_and_autodiff():
    # One vector takes a scalar fast path, a batch the array path: they must agree, values
    # and AutoDiff derivatives, on both sides of the small-|r| series switch.
    rng = np.random.default_rng(0)
    for r_mag in [0.0, 1e-6, 0.05, 1.0, 2.5]:
        x = rng.normal(size=13)
        x[2] -= 2.0  # below the camera
        x[6:9] *= r_mag / max(np.linalg.norm(x[6:9]), 1e-300)
        u, n, nz = rng.normal(size=4), rng.normal(size=7), rng.normal(size=13)
        np.testing.assert_allclose(
            quadrotor_dynamics(x, u, n, P), quadrotor_dynamics(x[None], u, n, P)[0], atol=1e-13
        )
        np.testing.assert_allclose(
            quadrotor_measurement(x, nz, P), quadrotor_measurement(x[None], nz, P)[0], atol=1e-13
        )
        x_ad = InitializeAutoDiff(x).reshape(-1)
        for single, batch in [
            (quadrotor_dynamics(x_ad, u, n, P), quadrotor_dynamics(x_ad[None], u, n, P)[0]),
            (quadrotor_measurement(x_ad, nz, P), quadrotor_measurement(x_ad[None], nz, P)[0]),
        ]:
            np.testing.assert_allclose(ExtractValue(single), ExtractValue(batch), atol=1e-13)
            np.testing.assert_allclose(ExtractGradient(single), ExtractGradient(batch), atol=1e-12)


# (b) linearisation ----------------------------------------------------------------------


def test_linearize_at_hover_matches_finite_differences():
    plant = QuadrotorPlant(P)
    ctx = plant_context(plant, X_HOVER, U_HOVER)
    lin_u = Linearize(plant, ctx, input_port_index=plant.GetInputPort("u").get_index())
    lin_m = Linearize(plant, ctx, input_port_index=plant.GetInputPort("motion_noise").get_index())
    A, B, V = fd_plant(X_HOVER, U_HOVER, np.zeros(MOTION_NOISE_SIZE))
    assert_jac_close(lin_u.A(), A)
    assert_jac_close(lin_u.B(), B)
    assert_jac_close(lin_m.A(), A)
    assert_jac_close(lin_m.B(), V)
    np.testing.assert_array_equal(lin_m.B(), motion_noise_input_matrix())
    # Known entries: tilt about +y accelerates +x, about +x accelerates -y; drag; lags.
    g, m = P.g, P.m
    assert lin_u.A()[3, 7] == pytest.approx(g) and lin_u.A()[4, 6] == pytest.approx(-g)
    assert lin_u.A()[5, 12] == pytest.approx(1 / m) and lin_u.A()[3, 3] == pytest.approx(-P.k_v / m)
    assert lin_u.B()[9, 0] == pytest.approx(P.k_w) and lin_u.B()[12, 3] == pytest.approx(P.k_phi)
    np.testing.assert_allclose(lin_u.A()[6:9, 9:12], np.eye(3), atol=1e-15)


@pytest.mark.parametrize("r_scale", [1.0, 0.05 / 0.9434, 2.5 / 0.9434])
def test_taylor_approximation_off_hover_matches_finite_differences(r_scale):
    # r_scale puts |r| inside the series branch (0.05), at 0.94 and at 2.5.
    x0 = X_TILT.copy()
    x0[6:9] *= r_scale
    plant = QuadrotorPlant(P)
    ctx = plant_context(plant, x0, U_TILT, N_TILT)
    aff_u = FirstOrderTaylorApproximation(plant, ctx, input_port_index=plant.u_port.get_index())
    aff_m = FirstOrderTaylorApproximation(
        plant, ctx, input_port_index=plant.motion_noise_port.get_index()
    )
    A, B, V = fd_plant(x0, U_TILT, N_TILT)
    assert_jac_close(aff_u.A(), A)
    assert_jac_close(aff_u.B(), B)
    assert_jac_close(aff_m.B(), V)
    f = quadrotor_dynamics(x0, U_TILT, N_TILT, P)
    np.testing.assert_allclose(aff_u.f0(), f - A @ x0 - B @ U_TILT, atol=1e-6)


def test_linearize_rejects_non_equilibrium():
    plant = QuadrotorPlant(P)
    ctx = plant_context(plant, X_TILT, U_TILT)
    with pytest.raises(RuntimeError, match="equilibrium"):
        Linearize(plant, ctx, input_port_index=plant.u_port.get_index())


# (c) rotation-vector kinematics ---------------------------------------------------------


@pytest.mark.parametrize(
    "r",
    [
        np.array([1e-9, -2e-9, 0.5e-9]),
        np.zeros(3),
        np.array([0.03, 0.05, -0.04]),  # inside the series branch
        np.array([0.4, -0.3, 0.8]),
        2.5 * np.array([0.48, -0.6, 0.64]),  # |r| = 2.5
    ],
)
def test_rotation_vector_rate_is_body_angular_velocity(r):
    """d/dt exp([r]) = exp([r]) [w]: the model's r-dot is the inverse right Jacobian (body w)."""
    w = np.array([0.7, -0.4, 1.1])
    r_dot = rotation_vector_rate(r, w)
    h = 1e-6
    R_dot = (rotation_matrix(r + h * r_dot) - rotation_matrix(r - h * r_dot)) / (2 * h)
    R = rotation_matrix(r)
    W = np.array([[0, -w[2], w[1]], [w[2], 0, -w[0]], [-w[1], w[0], 0]])
    np.testing.assert_allclose(R_dot, R @ W, atol=1e-8)
    if np.linalg.norm(r) > 0.1:
        # ... and not the world-frame (left) convention [w] exp([r]).
        assert np.abs(R_dot - W @ R).max() > 0.1


def test_rotation_matrix_matches_scipy_and_is_orthonormal():
    for r in [
        np.zeros(3),
        np.array([1e-9, 0, 0]),
        np.array([0.09, 0.02, -0.03]),
        np.array([0.4, -0.3, 0.8]),
        np.array([0.0, 3.0, 0.1]),
    ]:
        R = rotation_matrix(r)
        np.testing.assert_allclose(R, Rotation.from_rotvec(r).as_matrix(), atol=1e-15)
        np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-15)


def test_series_switch_is_continuous():
    # Either side of |r|^2 = 1e-2, series and closed form agree with the exact coefficient.
    for theta in [0.1 - 1e-9, 0.1 + 1e-9, 0.3]:
        exact = (1 - (theta / 2) / np.tan(theta / 2)) / theta**2
        assert float(_kinematic_coefficient(theta**2)) == pytest.approx(exact, rel=1e-11)
    assert float(_kinematic_coefficient(0.0)) == 1 / 12


def test_autodiff_derivatives_exact_at_zero_rotation():
    # At r = 0, d r-dot / d r = -[w]/2 exactly; a branch on |r| would give NaN here.
    w = np.array([0.7, -0.4, 1.1])
    r_ad = InitializeAutoDiff(np.zeros(3)).reshape(3)
    J = ExtractGradient(rotation_vector_rate(r_ad, w))
    W = np.array([[0, -w[2], w[1]], [w[2], 0, -w[0]], [-w[1], w[0], 0]])
    np.testing.assert_allclose(J, -0.5 * W, atol=1e-15)
    Jr = ExtractGradient(rotation_matrix(r_ad)[:, 2])  # d(R e3)/dr = -[e3] at r = 0
    np.testing.assert_allclose(Jr, [[0, 1, 0], [-1, 0, 0], [0, 0, 0]], atol=1e-15)


# (d) AutoDiff conversion ----------------------------------------------------------------


@pytest.mark.parametrize("x0,u0,n0", [(X_HOVER, U_HOVER, np.zeros(7)), (X_TILT, U_TILT, N_TILT)])
def test_plant_to_autodiff_matches_float(x0, u0, n0):
    params = QuadrotorParams(m=0.6, k_w=15.0)
    plant = QuadrotorPlant(params)
    ad = plant.ToAutoDiffXd()
    assert isinstance(ad, QuadrotorPlant_[AutoDiffXd]) and ad.params == params
    seeded = InitializeAutoDiff(np.concatenate([x0, u0, n0])).reshape(-1)
    ctx = ad.CreateDefaultContext()
    ctx.SetContinuousState(seeded[:13])
    ad.GetInputPort("u").FixValue(ctx, seeded[13:17])
    ad.GetInputPort("motion_noise").FixValue(ctx, seeded[17:])
    xdot = ad.EvalTimeDerivatives(ctx).CopyToVector()
    fctx = plant_context(plant, x0, u0, n0)
    np.testing.assert_allclose(
        ExtractValue(xdot).reshape(-1), plant.EvalTimeDerivatives(fctx).CopyToVector(), atol=1e-14
    )
    J = ExtractGradient(xdot)
    A = fd_jacobian(lambda xx: quadrotor_dynamics(xx, u0, n0, params), x0)
    B = fd_jacobian(lambda uu: quadrotor_dynamics(x0, uu, n0, params), u0)
    assert_jac_close(J[:, :13], A)
    assert_jac_close(J[:, 13:17], B)
    np.testing.assert_array_equal(J[:, 17:], motion_noise_input_matrix())
    # And the AutoDiff plant converts back.
    assert isinstance(ad.ToScalarType[float](), QuadrotorPlant_[float])


# (e) sensors ----------------------------------------------------------------------------


def test_sensor_ports_and_values():
    sensors = QuadrotorSensors(P)
    assert sensors.GetInputPort("state").size() == 13
    assert sensors.GetInputPort("measurement_noise").size() == MEASUREMENT_SIZE == 13
    assert sensors.GetOutputPort("z").size() == 13
    n = np.linspace(-0.01, 0.01, 13)
    ctx = sensors_context(sensors, X_TILT, n)
    z = sensors.GetOutputPort("z").Eval(ctx)
    np.testing.assert_allclose(z, quadrotor_measurement(X_TILT, n, P), atol=1e-15)
    np.testing.assert_allclose(z - quadrotor_measurement(X_TILT, None, P), n, atol=1e-15)
    # Unconnected noise is zero.
    ctx2 = sensors.CreateDefaultContext()
    sensors.GetInputPort("state").FixValue(ctx2, X_TILT)
    np.testing.assert_allclose(sensors.GetOutputPort("z").Eval(ctx2), quadrotor_measurement(X_TILT))


def test_camera_matches_direct_computation():
    # Robot at (2, 1, 1) under the camera at (5, 2.5, 3.5): offsets (-3, -1.5, -2.5).
    z = quadrotor_measurement(X_HOVER, None, P)
    np.testing.assert_allclose(z[0:2], [-3 / -2.5, -1.5 / -2.5], atol=1e-15)
    assert z[2] == pytest.approx(np.arcsin(0.05 / np.sqrt(9 + 2.25 + 6.25)), rel=1e-14)
    # Straight below the camera, b = 0 and rho = arcsin(rho_b / height).
    params = QuadrotorParams(p_bar=(1.0, -2.0, 4.0), rho_b=0.1)
    z = quadrotor_measurement(hover_state([1.0, -2.0, 1.5], params), None, params)
    np.testing.assert_allclose(z[0:2], 0.0, atol=1e-15)
    assert z[2] == pytest.approx(np.arcsin(0.1 / 2.5), rel=1e-14)


def test_imu_matches_direct_computation():
    x = X_TILT
    p, v, r, w, phi = x[0:3], x[3:6], x[6:9], x[9:12], x[12]
    Rt = Rotation.from_rotvec(r).as_matrix().T
    z = quadrotor_measurement(x, None, P)
    np.testing.assert_allclose(z[3:6], (np.array([0, 0, phi]) - Rt @ (P.k_v * v)) / P.m, atol=1e-14)
    np.testing.assert_allclose(z[MEAS_MAG], Rt @ P.field_direction, atol=1e-15)
    assert np.linalg.norm(z[MEAS_MAG]) == pytest.approx(1.0, abs=1e-15)
    np.testing.assert_array_equal(z[9:12], w)
    assert z[12] == p[2]
    # At hover the accelerometer reads the specific force that cancels gravity: (0, 0, g).
    np.testing.assert_allclose(
        quadrotor_measurement(X_HOVER, None, P)[3:6], [0, 0, P.g], atol=1e-15
    )


@pytest.mark.parametrize("x0", [X_HOVER, X_TILT])
def test_sensor_linearization_and_autodiff_match_finite_differences(x0):
    sensors = QuadrotorSensors(P)
    ctx = sensors_context(sensors, x0)
    H_fd = fd_jacobian(lambda xx: quadrotor_measurement(xx, None, P), x0)
    lin = FirstOrderTaylorApproximation(
        sensors, ctx, input_port_index=sensors.GetInputPort("state").get_index()
    )
    assert lin.num_states() == 0
    assert_jac_close(lin.D(), H_fd)
    lin_n = FirstOrderTaylorApproximation(
        sensors, ctx, input_port_index=sensors.GetInputPort("measurement_noise").get_index()
    )
    np.testing.assert_array_equal(lin_n.D(), np.eye(13))
    ad = sensors.ToAutoDiffXd()
    assert isinstance(ad, QuadrotorSensors_[AutoDiffXd])
    actx = ad.CreateDefaultContext()
    ad.GetInputPort("state").FixValue(actx, InitializeAutoDiff(x0).reshape(-1))
    ad.GetInputPort("measurement_noise").FixValue(actx, [AutoDiffXd(0.0)] * 13)
    z = ad.GetOutputPort("z").Eval(actx)
    np.testing.assert_allclose(
        ExtractValue(z).reshape(-1), quadrotor_measurement(x0, None, P), atol=1e-15
    )
    assert_jac_close(ExtractGradient(z), H_fd)


# (f) controllability and observability at hover ----------------------------------------


def _rank(M, tol_rel=1e-9):
    s = np.linalg.svd(M, compute_uv=False)
    return int(np.sum(s > tol_rel * max(1.0, np.linalg.norm(M, 2))))


def _pbh_deficient_modes(A, B, observe=False):
    """Eigenvalues at which the PBH rank test fails (controllability, or observability)."""
    bad = []
    n = A.shape[0]
    for lam in np.unique(np.round(np.linalg.eigvals(A), 9)):
        pencil = lam * np.eye(n) - A
        M = np.vstack([pencil, B]) if observe else np.hstack([pencil, B])
        if _rank(M) < n:
            bad.append(lam)
    return bad


def _hover_model(params=P):
    plant = QuadrotorPlant(params)
    ctx = plant_context(plant, hover_state(HOVER_P, params), hover_input(params))
    lin = Linearize(plant, ctx, input_port_index=plant.u_port.get_index())
    sensors = QuadrotorSensors(params)
    sctx = sensors_context(sensors, hover_state(HOVER_P, params))
    H_ = Linearize(sensors, sctx, input_port_index=sensors.GetInputPort("state").get_index()).D()
    return lin.A(), lin.B(), H_


def test_hover_model_controllable_and_observable():
    A, B, H_ = _hover_model()
    assert sorted(np.unique(np.round(np.linalg.eigvals(A).real, 9))) == [-40, -20, -0.3, 0]
    assert _pbh_deficient_modes(A, B) == []
    assert _pbh_deficient_modes(A, H_, observe=True) == []


def test_yaw_observable_only_through_magnetometer():
    A, _, H_ = _hover_model()
    no_mag = np.delete(H_, np.r_[MEAS_MAG], axis=0)
    assert _pbh_deficient_modes(A, no_mag, observe=True) == [0]
    # The unobservable direction is the yaw angle r_z.
    ns = np.linalg.svd(np.vstack([A, no_mag]))[2][-1]
    np.testing.assert_allclose(np.abs(ns), np.eye(13)[8], atol=1e-9)
    # A vertical field (no horizontal component) cannot fix yaw either.
    A2, _, H2 = _hover_model(QuadrotorParams(k_d=(0, 0, -1)))
    assert _pbh_deficient_modes(A2, H2, observe=True) == [0]


# params ---------------------------------------------------------------------------------


def test_params_noise_matrices():
    p = QuadrotorParams()
    assert np.linalg.norm(p.field_direction) == pytest.approx(1.0, abs=1e-15)
    assert p.field_direction[1] > 0 and p.field_direction[2] < 0  # north and down
    M = p.motion_noise_covariance()
    assert M.shape == (7, 7) and np.allclose(M, np.diag(np.diag(M)))
    np.testing.assert_allclose(p.motion_noise_covariance(3.0), 9.0 * M)
    np.testing.assert_allclose(np.diag(M), [0.01] * 3 + [0.09] * 3 + [0.01])
    N = p.measurement_noise_covariance()
    assert N.shape == (13, 13)
    np.testing.assert_allclose(p.measurement_noise_covariance(2.0), 4.0 * N)
    np.testing.assert_allclose(np.sqrt(N[0, 0]), 0.003)
    np.testing.assert_allclose(p.measurement_noise_spectral_density(), N / 30.0)
    np.testing.assert_allclose(p.motion_noise_sample_covariance(0.01), M / 0.01)
    np.testing.assert_array_equal(p.hover_input(), hover_input(p))
    with pytest.raises(ValueError):
        QuadrotorParams(k_d=(0, 0, 0))
    with pytest.raises(dataclasses.FrozenInstanceError):
        p.m = 1.0  # type: ignore[misc]
