"""A degraded estimate's region (core.region ``RowTables.with_initial_covariance``) on the
quadrotor, whose rows mix units (body rates in rad/s, forces in N, tilts in rad).

Oracles: the rows' exact covariance inside every sub-step, from the degraded covariance at
its start carried by the loop's flow to 8 instants of it (``prediction.discrete_step``); and
the region at hover, which an estimate 1.5 times as uncertain must not fill: at hover every
row is many standard deviations inside its bounds (nominally the tails are below 1e-100).
"""

import numpy as np
import pytest

from lqgobs_drake import QuadrotorRobot
from lqgobs_drake.core.model.prediction import discrete_step
from lqgobs_drake.core.obstacle.region import DEFAULT_REFINE, fine_states, flow_steps
from lqgobs_drake.core.selection.policy import SelectionPolicy
from lqgobs_drake.core.selection.selection import GuidingPath

HOVER = np.array([0.0, 0.0, 1.5])


@pytest.fixture(scope="module")
def hover():
    robot = QuadrotorRobot(limits="default")
    path = GuidingPath([HOVER, HOVER + [2.0, 0.0, 0.0]], 0.1)
    policy = SelectionPolicy(robot, path, p=0.01, bound="ellipsoid", limits=robot.limits)
    x_hat = robot.initial_state(HOVER)
    cell = robot.cell_at(x_hat)
    return robot, policy, cell, x_hat


def test_degraded_envelope_bounds_the_exact_variance_inside_every_sub_step(hover):
    robot, policy, cell, x_hat = hover
    region = policy.region_obstacle(cell)
    loop, tables = cell.closed_loop, cell.tables
    P = loop.P
    degraded = region.tables.with_initial_covariance(P, 1.5 * P)
    env = np.einsum("kii->ki", degraded.tables.between.Sigma_bar)  # (K, r)
    C = policy_rows(policy, cell)
    flow = (loop.A_aug, loop.B_aug, loop.M_aug)
    n = P.shape[0]
    Y0 = np.zeros((2 * n, 2 * n))
    Y0[:n, :n] = 1.5 * P
    _, step_h = flow_steps(flow, tables.time_step, DEFAULT_REFINE)
    _, _, Ys = fine_states(tables.step, step_h, Y0, tables.num_times - 2, DEFAULT_REFINE)
    K = env.shape[0]
    h = tables.time_step / DEFAULT_REFINE
    worst = 0.0
    for tau in np.linspace(0.0, h, 8):
        F, _, Q = discrete_step(*flow, tau)
        Y = F @ Ys[:K] @ F.T + Q  # (K, 2n, 2n) at s_k + τ
        var = np.einsum("ia,kab,ib->ki", C, Y, C)
        worst = max(worst, float(np.max(var / env)))
    # Sound: never above the envelope (1e-9: the envelope's own relative margin).
    assert worst <= 1 + 1e-9
    # Row by row: the tilt rows' envelope is not charged the force rows' drift. The largest
    # ratio of exact variance to envelope is close to 1 somewhere (a tight bound), not 1e-3.
    assert worst > 0.5


def policy_rows(policy, cell):
    """The region's rows (r, 2n) for ``cell`` in the augmented coordinates."""
    from lqgobs_drake.core.obstacle.region import region_rows

    _, _, x_bar, u_bar = policy.robot.controller_gains()
    return region_rows(cell.closed_loop, policy.limits, x_bar, u_bar).rows


def test_a_slightly_degraded_hover_estimate_keeps_its_stop_target_free(hover):
    robot, policy, cell, x_hat = hover
    x_lin = robot.linear_coordinates(x_hat)
    here = cell.closed_loop.model.C @ x_lin
    P = cell.closed_loop.P
    for scale in (1.0, 1.01, 1.5, 3.0):
        region = policy.region_obstacle(cell, None if scale == 1.0 else scale * P)
        risk = region.fine_risk(x_lin, here[None])[:, 0].max()
        assert risk < 1e-6 * region.p, (scale, risk)
        assert not region.contains(x_lin, here[None])[0]
