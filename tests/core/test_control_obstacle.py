"""The control obstacle (core.obstacle.control_obstacle): input tables against independent oracles,
the half-space test against brute-force Gaussian tails, and Monte Carlo of the exact linear loop.

Oracles: the t = 0 closed form; direct ODE integration (``solve_ivp``) of the augmented mean
and covariance, with the quadrotor's frame update applied as a jump built from the cell's own
K, H and N_d; exact sampling of the loop on sub-steps of a frame (``prediction.discrete_step``
over Δ/4, with the update's noise at each frame) for the Monte Carlo. Only the targets are
chosen with ``ControlObstacle``.
"""

import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.stats import norm

from lqgobs_drake import Disc, LQGObstacle
from lqgobs_drake.core.model.prediction import discrete_step
from lqgobs_drake.core.obstacle.control_obstacle import (
    CombinedObstacle,
    ControlObstacle,
    input_rows,
    input_tables,
    split_risk,
)
from lqgobs_drake.errors import LQGObsError, ModelError
from lqgobs_drake.robots.quadrotor.model import QuadrotorRobot

X_MOVING = np.array([0.0, 0.0, 1.0, 0.0])  # planar: at the origin, 1 m/s east
HOVER = np.array([1.0, 1.0, 1.0])


@pytest.fixture(scope="module")
def planar(planar_robot):
    cell = planar_robot.loop_cell
    return cell, input_tables(cell.closed_loop, cell.tables)


@pytest.fixture(scope="module")
def quad():
    robot = QuadrotorRobot()
    cell = robot.cell_at(robot.initial_state(HOVER))
    u_bar = robot.controller_gains()[3]
    return robot, cell, input_tables(cell.closed_loop, cell.tables, u_bar=u_bar)


def _frame_jump(robot, cell):
    """(J (2n, 2n), K N_d Kᵀ (n, n)): the frame's update, from the cell's filter."""
    kf, lin = cell.extra.kalman, cell.extra.linearization
    n = lin.A.shape[0]
    KH = kf.K @ lin.H
    J = np.block([[np.eye(n), np.zeros((n, n))], [KH, np.eye(n) - KH]])
    Nd = lin.W @ robot.cells.measurement_noise @ lin.W.T
    return J, kf.K @ Nd @ kf.K.T


def _integrate(flow, y, Y, c, duration):
    """Mean (2n,) and covariance (2n, 2n) of ẏ = Ã y + B̃ c + m̃ after ``duration`` s, by
    ODE integration (rtol 1e-11)."""
    A, B, M = flow
    n2 = A.shape[0]

    def rhs(_, z):
        mean, cov = z[:n2], z[n2:].reshape(n2, n2)
        return np.concatenate([A @ mean + B @ c, (A @ cov + cov @ A.T + M).ravel()])

    z = solve_ivp(rhs, (0, duration), np.concatenate([y, Y.ravel()]), rtol=1e-11, atol=1e-14)
    out = z.y[:, -1]
    return out[:n2], out[n2:].reshape(n2, n2)


# -- tables ---------------------------------------------------------------------------------
def test_t0_is_the_control_law_with_no_variance(planar, quad):
    # At t = 0 the estimate is known: u(0) = u0 − L x̂ + E c exactly, Σ_u(0) = 0 (round-off
    # only: 1e-12 of the gains' size).
    for loop, it in ((planar[0].closed_loop, planar[1]), (quad[1].closed_loop, quad[2])):
        np.testing.assert_allclose(it.UF[0], -loop.L, atol=1e-12)
        np.testing.assert_allclose(it.UG[0], loop.E, atol=1e-12)
        assert np.max(np.abs(it.Sigma_u[0])) < 1e-12
    it = planar[1]
    c = np.array([[0.7, -0.2]])
    np.testing.assert_allclose(
        it.means(X_MOVING, c)[0, 0], -planar[0].closed_loop.L @ X_MOVING + c[0]
    )


def test_continuous_tables_match_ode_integration(planar):
    cell, it = planar
    loop = cell.closed_loop
    flow = (loop.A_aug, loop.B_aug, loop.M_aug)
    C_u = input_rows(loop)
    c = np.array([1.3, -0.4])
    n = 4
    Y0 = np.zeros((8, 8))
    Y0[:n, :n] = loop.P
    for j in (1, 7, 30, 90):
        y, Y = _integrate(flow, np.tile(X_MOVING, 2), Y0, c, it.times[j])
        # The tables' exact expm recursion against an rtol-1e-11 ODE solve: 1e-8 absolute on
        # inputs of order 1 (m/s²) and variances of order 0.04 (m²/s⁴).
        np.testing.assert_allclose(
            it.means(X_MOVING, c[None])[j, 0], C_u @ y + loop.E @ c, atol=1e-8
        )
        np.testing.assert_allclose(it.Sigma_u[j], C_u @ Y @ C_u.T, atol=1e-8)
    # t = ∞: the planar robot settles at rest at c with zero input; the stationary covariance.
    np.testing.assert_allclose(it.means(X_MOVING, c[None])[-1, 0], 0.0, atol=1e-10)
    y, Y = _integrate(flow, np.zeros(8), np.zeros((8, 8)), np.zeros(2), 60.0)
    np.testing.assert_allclose(it.Sigma_u[-1], C_u @ Y @ C_u.T, atol=1e-7)


def test_sampled_data_tables_match_ode_integration_with_jumps(quad):
    robot, cell, it = quad
    loop = cell.closed_loop
    flow = (loop.A_aug, loop.B_aug, loop.M_aug)
    J, KNK = _frame_jump(robot, cell)
    C_u = input_rows(loop)
    n = 13
    x_lin = robot.linear_coordinates(robot.initial_state(HOVER, np.array([0.5, -0.3, 0.2])))
    c = np.array([2.0, 1.5, 1.4])
    y, Y = np.tile(x_lin, 2), np.zeros((2 * n, 2 * n))
    Y[:n, :n] = loop.P
    dt = cell.tables.time_step  # the frame period
    u_bar = robot.controller_gains()[3]
    checked = {1, 4, 12}
    for j in range(max(checked)):
        y, Y = _integrate(flow, y, Y, c, dt)
        pre_mean, pre_cov = C_u @ y + loop.E @ c + u_bar, C_u @ Y @ C_u.T
        y = J @ y
        Y = J @ Y @ J.T
        Y[n:, n:] += KNK
        if j + 1 in checked:
            # 1e-7 absolute on inputs of order 5 (N, rad/s) and variances of order 1.
            k = (j + 1) * it.refine  # the fine index of frame j + 1
            mean = it.means(x_lin, c[None])[k, 0]
            np.testing.assert_allclose(mean, C_u @ y + loop.E @ c + u_bar, atol=1e-7)
            np.testing.assert_allclose(it.Sigma_u[k], C_u @ Y @ C_u.T, atol=1e-7)
            # The update leaves the input's mean alone (the chord ends at the tabulated
            # value) but not its covariance, which Σ̄_j bounds up to the update.
            np.testing.assert_allclose(pre_mean, mean, atol=1e-7)
            assert np.max(np.abs(pre_cov - it.Sigma_u[k])) > 1e-3
            np.testing.assert_array_less(
                np.diag(pre_cov), np.diag(it.tables.between.Sigma_bar[k - 1]) * (1 + 1e-9)
            )


# -- the membership test ------------------------------------------------------------------------
def _brute_tails(it, x_hat, targets, u_max):
    """Per (time, target, component, side) tails (J, k, m, 2) by scipy's normal sf."""
    mu = np.einsum("jmn,n->jm", it.UF, x_hat)[:, None] + np.einsum("jmd,kd->jkm", it.UG, targets)
    mu += it.offset
    sd = np.sqrt(np.einsum("jii->ji", it.Sigma_u))[:, None]
    with np.errstate(divide="ignore", invalid="ignore"):
        up = np.where(sd > 0, norm.sf(u_max, mu, np.where(sd > 0, sd, 1)), (mu > u_max) * 1.0)
        lo = np.where(sd > 0, norm.cdf(-u_max, mu, np.where(sd > 0, sd, 1)), (mu < -u_max) * 1.0)
    return np.stack([up, lo], axis=-1)


def test_halfspace_and_sum_tests_match_brute_force_tails(planar, rng):
    _, it = planar
    u_max, p = 1.5, 0.01
    targets = np.array([1.4, 0.0]) + rng.uniform(-1.0, 1.0, (400, 2)) * [1.0, 2.0]
    tails = _brute_tails(it, X_MOVING, targets, u_max)
    half = ControlObstacle(it, u_max, p, between_samples=False)
    summ = ControlObstacle(it, u_max, p, test="sum", between_samples=False)
    want_half = np.any(tails > p / 4, axis=(0, 2, 3))  # share p/(2m), m = 2
    want_sum = np.any(tails.sum(axis=(2, 3)) > p, axis=0)
    assert 50 < want_half.sum() < 350  # both answers are well represented
    np.testing.assert_array_equal(half.contains(X_MOVING, targets), want_half)
    np.testing.assert_array_equal(summ.contains(X_MOVING, targets), want_sum)
    # risk is the Boole sum (to 1e-12: ndtr against scipy.stats); sum ⊆ halfspace.
    np.testing.assert_allclose(
        half.risk(X_MOVING, targets), it.coarse(np.minimum(tails.sum(axis=(2, 3)), 1)), atol=1e-12
    )
    assert np.all(want_half[want_sum]) and want_half.sum() > want_sum.sum()
    # The between-samples sets contain the grid-only ones, and only a thin rim is added.
    full = ControlObstacle(it, u_max, p).contains(X_MOVING, targets)
    assert np.all(full[want_half]) and 0 < (full & ~want_half).sum() < 0.1 * targets.shape[0]


def _sample_inputs(flow, tables, C_u, E, u0, x_hat, P, target, *, trials, jump=None, seed=0):
    """Exact samples of the input (S, trials, m) on sub-steps Δ/4 of the whole horizon:
    the flow's exact step, then (``jump`` = (J, K N_d Kᵀ)) the frame's update; kept at every
    sub-step, and just before each update too."""
    rng = np.random.default_rng(seed)
    dt = tables.time_step / 4
    F, G, Q = discrete_step(*flow, dt)
    n2 = F.shape[0]
    n = n2 // 2
    chol = np.linalg.cholesky(Q + 1e-14 * np.eye(n2))
    x = x_hat + rng.standard_normal((trials, n)) @ np.linalg.cholesky(P + 1e-14 * np.eye(n)).T
    y = np.hstack([x, np.repeat(x_hat[None], trials, axis=0)])
    drift = G @ target
    out = []
    for _ in range(tables.num_times - 2):
        for _ in range(4):
            out.append(y @ C_u.T)
            y = y @ F.T + drift + rng.standard_normal((trials, n2)) @ chol.T
        if jump is not None:
            out.append(y @ C_u.T)  # just before the update
            J, KNK = jump
            y = y @ J.T
            y[:, n:] += (
                rng.standard_normal((trials, n)) @ np.linalg.cholesky(KNK + 1e-14 * np.eye(n)).T
            )
    out.append(y @ C_u.T)
    return np.array(out) + E @ target + u0


def _boundary(obs, x_hat, base, direction):
    """Bisection along ``base + s · direction``, s ∈ [0, 4]: the last free point (1e-6 of s)."""
    lo, hi = 0.0, 4.0
    assert not obs.contains(x_hat, base)[0] and obs.contains(x_hat, base + hi * direction)[0]
    while hi - lo > 1e-6:
        mid = 0.5 * (lo + hi)
        lo, hi = (lo, mid) if obs.contains(x_hat, base + mid * direction)[0] else (mid, hi)
    return base + lo * direction


@pytest.mark.parametrize("test", ["halfspace", "sum"])
def test_planar_boundary_target_stays_below_p_by_monte_carlo(planar, test):
    cell, it = planar
    loop = cell.closed_loop
    u_max, p, trials = 1.5, 0.01, 20_000
    obs = ControlObstacle(it, u_max, p, test=test)
    base = loop.L @ X_MOVING  # u(0) = 0 there: the input's peak comes later
    target = _boundary(obs, X_MOVING, base, np.array([0.6, 0.8]))
    u = _sample_inputs(
        (loop.A_aug, loop.B_aug, loop.M_aug),
        cell.tables,
        input_rows(loop),
        loop.E,
        0.0,
        X_MOVING,
        loop.P,
        target,
        trials=trials,
        seed=3,
    )
    over = np.any(np.abs(u) > u_max, axis=-1).mean(axis=1)  # per instant
    worst = over.max()
    print(f"planar {test}: worst {worst:.5f} = {worst / p:.3f} p")
    se = np.sqrt(p * (1 - p) / trials)  # binomial SE at p: 7e-4
    # Per instant at most p within 3 SE; and not absurdly conservative (measured: see report).
    assert worst <= p + 3 * se, worst
    assert worst >= (0.1 if test == "halfspace" else 0.3) * p, worst
    # A target far inside is excluded and exceeds the limit surely; the current steady state
    # (rest at the origin, target 0) is free.
    far = base + 3.0 * np.array([0.6, 0.8])
    assert obs.contains(X_MOVING, far)[0]
    assert not obs.contains(np.zeros(4), np.zeros(2))[0]


def test_quadrotor_boundary_limit_stays_below_p_by_monte_carlo(quad):
    # A target's deterministic first frame binds along any ray from hover (the input peaks at
    # t = 0, where the estimate is known and the input has no variance: there the boundary is
    # exact and a Monte Carlo sees 0). So the boundary is approached in u_max instead: the
    # least limit at which hovering in place is free, set by the input's noise.
    robot, cell, it = quad
    loop = cell.closed_loop
    p, trials = 0.03, 20_000
    x_lin = robot.linear_coordinates(robot.initial_state(HOVER))
    lo, hi = 5.0, 8.0  # inside, free (m g = 4.9 N)
    assert ControlObstacle(it, lo, p, test="sum").contains(x_lin, HOVER)[0]
    assert not ControlObstacle(it, hi, p, test="sum").contains(x_lin, HOVER)[0]
    while hi - lo > 1e-6:
        mid = 0.5 * (lo + hi)
        free = not ControlObstacle(it, mid, p, test="sum").contains(x_lin, HOVER)[0]
        lo, hi = (lo, mid) if free else (mid, hi)
    u_max = hi
    u = _sample_inputs(
        (loop.A_aug, loop.B_aug, loop.M_aug),
        cell.tables,
        input_rows(loop),
        loop.E,
        it.offset,
        x_lin,
        loop.P,
        HOVER,
        trials=trials,
        jump=_frame_jump(robot, cell),
        seed=5,
    )
    over = np.any(np.abs(u) > u_max, axis=-1).mean(axis=1)
    worst = over.max()
    print(f"quadrotor: u_max {u_max:.4f}, worst {worst:.5f} = {worst / p:.3f} p")
    se = np.sqrt(p * (1 - p) / trials)  # 1.2e-3
    assert worst <= p + 3 * se, worst
    assert worst >= 0.3 * p, worst


# -- validation -----------------------------------------------------------------------------
@pytest.mark.parametrize("bad", [0.0, -1.0, float("nan"), float("inf"), [1.0, 2.0, 3.0], "x"])
def test_bad_input_limit_is_named(planar, bad):
    with pytest.raises(LQGObsError, match="input_limit"):
        ControlObstacle(planar[1], bad, 0.01)


def test_quadrotor_too_weak_to_hover_is_named(quad):
    with pytest.raises(ModelError, match="input_limit 4.*hover"):
        ControlObstacle(quad[2], 4.0, 0.03)  # m g = 4.9 N
    ControlObstacle(quad[2], [2.0, 2.0, 2.0, 6.0], 0.03)  # per component: can hover


def test_bad_shapes_and_options(planar):
    obs = ControlObstacle(planar[1], 1.0, 0.01)
    with pytest.raises(LQGObsError, match="x_hat"):
        obs.contains(np.zeros(3), np.zeros((1, 2)))
    with pytest.raises(LQGObsError, match="targets"):
        obs.contains(np.zeros(4), np.zeros((1, 3)))
    with pytest.raises(LQGObsError, match="test"):
        ControlObstacle(planar[1], 1.0, 0.01, test="exact")
    with pytest.raises(LQGObsError, match="p must"):
        ControlObstacle(planar[1], 1.0, 0.0)


# -- union with the LQG-Obstacle ----------------------------------------------------------------
def test_combined_is_the_union_and_finds_the_last_free(planar, rng):
    cell, it = planar
    collision = LQGObstacle(cell, [Disc((2.0, 0.3), 0.5)], p=0.01)
    control = ControlObstacle(it, 2.5, 0.01)
    both = CombinedObstacle(collision, control)
    targets = np.column_stack([np.linspace(-1, 4, 120), rng.uniform(-0.5, 0.5, 120)])
    inside = collision.contains(X_MOVING, targets) | control.contains(X_MOVING, targets)
    assert 10 < inside.sum() < 110
    np.testing.assert_array_equal(both.contains(X_MOVING, targets), inside)
    free = np.flatnonzero(~inside)
    assert both.furthest_free(X_MOVING, targets) == free[-1]
    assert both.risk(X_MOVING, targets).shape == (cell.tables.num_times, 120)
    assert split_risk(0.01, 0.25) == pytest.approx((0.0075, 0.0025))


# -- plant saturation and the monitor ------------------------------------------------------------
def test_saturation_clips_and_monitor_counts_cycles():
    from pydrake.systems.analysis import Simulator
    from pydrake.systems.framework import DiagramBuilder
    from pydrake.systems.primitives import ConstantVectorSource

    from lqgobs_drake.systems.saturation import (
        InputLimitMonitor,
        add_input_saturation,
        input_limit_metrics,
    )

    builder = DiagramBuilder()
    src = builder.AddSystem(ConstantVectorSource(np.array([3.0, -0.5, -7.0])))
    sat = add_input_saturation(builder, u_max=[2.0, 2.0, 5.0], size=3, name="sat")
    mon = builder.AddSystem(InputLimitMonitor(2.0, size=3, period=0.1))
    builder.Connect(src.get_output_port(0), sat.GetInputPort("u"))
    builder.Connect(src.get_output_port(0), mon.GetInputPort("u"))
    diagram = builder.Build()
    sim = Simulator(diagram)
    sim.AdvanceTo(0.95)  # updates at 0, 0.1, …, 0.9: 10 cycles
    ctx = sim.get_context()
    np.testing.assert_array_equal(
        sat.GetOutputPort("u").Eval(sat.GetMyContextFromRoot(ctx)), [2.0, -0.5, -5.0]
    )
    got = mon.metrics(mon.GetMyContextFromRoot(ctx))
    assert got == {"max_input": 7.0, "input_over_limit_fraction": 1.0}
    log = np.array([[0.5, 0.1], [2.5, 0.0], [0.0, -1.9], [-3.0, 0.0]])
    assert input_limit_metrics(log, 2.0) == {"max_input": 3.0, "input_over_limit_fraction": 0.5}
    with pytest.raises(LQGObsError, match="input_limit"):
        add_input_saturation(builder, u_max=-1.0, size=3)
