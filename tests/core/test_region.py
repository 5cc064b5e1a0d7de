"""The prediction-region obstacle (core.region): its compiled membership against the Boole sum
computed from scipy's tails, its boundary against a Monte Carlo of the exact linear loop
(between the tabulated times too), asymmetric bounds, state rows, the steady-state refusal.

Oracles: scipy.stats.norm tails of the tables' own Gaussian rows (every fine time and
sub-step bound, no screen); exact sampling of the augmented loop on sub-steps of Δ/16
(``prediction.discrete_step``), four between each of the tables' fine times.
"""

import numpy as np
import pytest
from scipy.stats import norm

from lqgobs_drake.core.model.limits import Limits
from lqgobs_drake.core.model.prediction import discrete_step
from lqgobs_drake.core.obstacle.region import (
    RegionObstacle,
    region_obstacle,
    region_rows,
    split_risk,
)
from lqgobs_drake.errors import LQGObsError, ModelError

# Planar: |a_i| within asymmetric bounds, the velocity within ±2 m/s per axis.
S_VEL = np.hstack([np.zeros((2, 2)), np.eye(2)])
LIMITS = Limits(
    input_lower=[-2.0, -3.0], input_upper=[3.0, 2.5], state_rows=S_VEL,
    state_lower=[-2.0, -2.0], state_upper=[2.0, 2.0],
)  # fmt: skip
X_MOVING = np.array([0.0, 0.0, 1.0, 0.0])  # at the origin, 1 m/s east


@pytest.fixture(scope="module")
def planar(planar_robot):
    cell = planar_robot.loop_cell
    return planar_robot, cell


def _region(planar, limits=LIMITS, p=0.01, **kw):
    robot, cell = planar
    _, _, x_bar, u_bar = robot.controller_gains()
    return region_obstacle(cell.closed_loop, cell.tables, limits, p, x_bar=x_bar, u_bar=u_bar, **kw)


def _scipy_inside(reg: RegionObstacle, x_hat, targets) -> np.ndarray:
    """The Boole sum of the tails with scipy.stats, every fine time and sub-step: > p?"""
    z_hi, z_lo = reg.margins(x_hat, targets)
    tails = norm.sf(z_hi).sum(-1) + norm.sf(z_lo).sum(-1)
    return np.any(tails > reg.p, axis=0)


def test_compiled_membership_is_the_boole_sum(planar, rng):
    reg = _region(planar)
    for x_hat in (X_MOVING, np.array([0.3, -0.2, 1.6, 0.9]), np.array([0.0, 0.0, -1.2, 0.4])):
        targets = x_hat[:2] + rng.uniform(-2.5, 2.5, (400, 2))
        want = _scipy_inside(reg, x_hat, targets)
        assert 40 < want.sum() < 360  # both answers well represented
        np.testing.assert_array_equal(reg.contains(x_hat, targets), want)
        # The screen is a necessary test: everything it flags is inside.
        assert np.all(want[reg.screen(x_hat, targets)])
        free = np.flatnonzero(~want)
        assert reg.furthest_free(x_hat, targets) == free[-1]


def test_asymmetric_bounds_and_state_rows_bind(planar):
    reg = _region(planar)
    # East: the upper acceleration bound 3.0; west: the lower one 2.0 binds sooner.
    east = np.c_[np.linspace(0, 3, 301), np.zeros(301)]
    reach_e = east[reg.furthest_free(np.zeros(4), east), 0]
    reach_w = east[reg.furthest_free(np.zeros(4), -east), 0]
    assert 0.05 < reach_w < reach_e
    # Only the velocity row: a robot at 2.5 m/s is outside its region at t = 0 whatever the
    # target (the state rows do not depend on it); at 1.5 m/s the stop point is free.
    vel_only = Limits(
        input_lower=[-np.inf] * 2, input_upper=[np.inf] * 2, state_rows=S_VEL,
        state_lower=[-2.0] * 2, state_upper=[2.0] * 2,
    )  # fmt: skip
    v = _region(planar, vel_only)
    fast = np.array([0.0, 0.0, 2.5, 0.0])
    assert v.contains(fast, east).all()
    assert not v.contains(np.array([0.0, 0.0, 1.5, 0.0]), np.zeros((1, 2)))[0]
    assert v.tables.num_rows == 2  # rows without a finite bound are dropped


def _sample_rows(planar, reg, x_hat, target, *, trials, seed, sub=16):
    """Exact samples (S, trials, r) of the rows on sub-steps Δ/sub of the whole horizon."""
    robot, cell = planar
    loop = cell.closed_loop
    rows = region_rows(loop, LIMITS, *robot.controller_gains()[2:])
    rng = np.random.default_rng(seed)
    F, G, Q = discrete_step(loop.A_aug, loop.B_aug, loop.M_aug, cell.tables.time_step / sub)
    n = x_hat.size
    chol = np.linalg.cholesky(Q + 1e-14 * np.eye(2 * n))
    x = x_hat + rng.standard_normal((trials, n)) @ np.linalg.cholesky(loop.P).T
    y = np.hstack([x, np.repeat(x_hat[None], trials, axis=0)])
    feed = rows.feedforward @ target + rows.offset
    out = []
    for _ in range((cell.tables.num_times - 2) * sub + 1):
        out.append(y @ rows.rows.T + feed)
        y = y @ F.T + G @ target + rng.standard_normal((trials, 2 * n)) @ chol.T
    return np.array(out)


def _violations(samples, limits=LIMITS):
    lo = np.concatenate([limits.input_lower, limits.state_lower])
    hi = np.concatenate([limits.input_upper, limits.state_upper])
    return np.any((samples < lo) | (samples > hi), axis=-1).mean(axis=1)  # per instant


def test_boundary_target_by_monte_carlo(planar):
    # p = 0.05 for the region so that 10,000 runs resolve it (binomial SE 2.2e-3 at p).
    p, trials = 0.05, 10_000
    reg = _region(planar, p=p)
    line = np.c_[np.linspace(0.0, 6.0, 601), np.zeros(601)]
    k = reg.furthest_free(X_MOVING, line)
    assert 0 < k < 600
    se = np.sqrt(p * (1 - p) / trials)
    just_out = _violations(_sample_rows(planar, reg, X_MOVING, line[k], trials=trials, seed=3))
    print(f"outside: worst {just_out.max():.4f} = {just_out.max() / p:.3f} p")
    # Every instant (the samples are 4 per fine time): at most p within 3 SE.
    assert just_out.max() <= p + 3 * se
    # Not absurdly conservative: the boundary target reaches a good part of p.
    assert just_out.max() >= 0.3 * p
    # A target well inside (0.3 m further) violates with probability above p.
    further = line[min(k + 60, 600)]
    inside = _violations(_sample_rows(planar, reg, X_MOVING, further, trials=trials, seed=4))
    assert reg.contains(X_MOVING, further[None])[0]
    assert inside.max() > p + 3 * se


def test_steady_state_outside_a_bound_is_refused(planar):
    bad = Limits(input_lower=[0.5, -1.0], input_upper=[1.0, 1.0])  # ū = 0 not inside
    with pytest.raises(ModelError, match=r"u\[0\].*steady state"):
        _region(planar, bad)
    edge = Limits(
        input_lower=[-1.0, -1.0], input_upper=[1.0, 1.0], state_rows=S_VEL,
        state_lower=[0.0, -1.0], state_upper=[1.0, 1.0], state_names=("v_x", "v_y"),
    )  # fmt: skip
    with pytest.raises(ModelError, match="v_x"):  # S x̄ = 0 on the bound: not strictly inside
        _region(planar, edge)


def test_degraded_estimate_widens_the_region(planar):
    robot, cell = planar
    reg = _region(planar)
    P = cell.closed_loop.P
    tables = reg.tables.with_initial_covariance(P, 9.0 * P)
    wide = RegionObstacle(tables, reg.lower, reg.upper, reg.p)
    line = np.c_[np.linspace(0.0, 3.0, 301), np.zeros(301)]
    normal = reg.contains(X_MOVING, line)
    degraded = wide.contains(X_MOVING, line)
    assert np.all(degraded[normal]) and degraded.sum() > normal.sum()
    np.testing.assert_array_equal(degraded, _scipy_inside(wide, X_MOVING, line))


def test_split_risk_and_bad_share():
    assert split_risk(0.01, 0.1) == pytest.approx((0.009, 0.001))
    with pytest.raises(LQGObsError, match="share"):
        split_risk(0.01, 1.0)
