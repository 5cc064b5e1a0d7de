"""LQG-Obstacle membership against independent oracles: rollouts, exact reference, Drake."""

import numpy as np
import pytest
from scipy.linalg import expm
from scipy.special import ndtr

from lqgobs_drake import Box, Disc, LQGObsError, LQGObstacle, PlanarRobot
from lqgobs_drake.baseline import BruteForceObstacle

OBSTACLES = [Disc((2.0, 0.3), 0.5), Box((0.5, -2.5), (2.0, 0.8), yaw=0.4)]


@pytest.fixture(scope="module")
def robot():
    return PlanarRobot(radius=0.1)


@pytest.fixture(scope="module")
def lqr_obstacle(robot):
    return LQGObstacle(robot, OBSTACLES, p=1.0)


def _rollout_min_signed_distance(robot, x0, targets, dt, t_end):
    """Fine-step exact rollout of the deterministic closed loop from x = x̂ = x0.

    Returns per target the minimum signed distance to the grown obstacles, the first time
    it is negative (inf if never) and the largest speed along the way.
    """
    loop = robot.closed_loop
    A_cl = robot.A - robot.B @ loop.L
    BE = robot.B @ loop.E
    n = 4
    block = np.zeros((n + 2, n + 2))
    block[:n, :n], block[:n, n:] = A_cl, BE
    step = expm(block * dt)
    F, G = step[:n, :n], step[:n, n:]
    grown = [o.grown(robot.radius) for o in OBSTACLES]
    x = np.repeat(x0[None], targets.shape[0], axis=0)
    min_sd = np.full(targets.shape[0], np.inf)
    first = np.full(targets.shape[0], np.inf)
    vmax = np.zeros(targets.shape[0])
    for k in range(int(round(t_end / dt)) + 1):
        sd = np.min([g.signed_distance(x[:, :2]) for g in grown], axis=0)
        first = np.where((sd < 0) & np.isinf(first), k * dt, first)
        min_sd = np.minimum(min_sd, sd)
        vmax = np.maximum(vmax, np.linalg.norm(x[:, 2:], axis=1))
        x = x @ F.T + targets @ G.T
    return min_sd, first, vmax


@pytest.mark.parametrize("x0", [np.array([0.0, 0.0, 1.0, 0.0]), np.array([-1.0, 1.5, 0.3, -0.8])])
def test_lqr_obstacle_matches_fine_rollout(robot, lqr_obstacle, x0, rng):
    tables = lqr_obstacle.tables
    targets = rng.uniform([-3, -5], [6, 4], size=(400, 2))
    inside = lqr_obstacle.contains(x0, targets)
    # 20 fine steps per grid step, so the grid times are a subset of the rollout's times.
    dt = tables.time_step / 20
    min_sd, first, vmax = _rollout_min_signed_distance(robot, x0, targets, dt, 40.0)
    enters = min_sd < 0
    assert 40 < inside.sum() < 360  # both outcomes well represented
    # Inside ⇒ the rollout enters (grid times are rollout times; 1e-9 m round-off).
    assert np.all(min_sd[inside] < 1e-9)
    # Outside but the rollout enters: only a graze between two grid samples, whose depth is
    # at most v_max Δ / 2, or an entry after the tabulated horizon.
    missed = enters & ~inside
    explained = (-min_sd[missed] <= vmax[missed] * tables.time_step / 2) | (
        first[missed] > tables.horizon
    )
    assert np.all(explained), (targets[missed][~explained], min_sd[missed][~explained])
    assert missed.sum() <= 0.03 * targets.shape[0]


@pytest.mark.parametrize("bound", ["ellipsoid", "halfspace"])
@pytest.mark.parametrize("p", [0.01, 0.05])
def test_fast_membership_equals_exact_reference(robot, bound, p, rng):
    obs = LQGObstacle(robot, OBSTACLES, p=p, bound=bound)
    x_hat = np.array([0.2, -0.4, 0.9, 0.2])
    targets = rng.uniform([-3, -5], [6, 4], size=(500, 2))
    dist = obs.mahalanobis_distances(obs.means(x_hat, targets))  # (P, J, k), all exact
    ell = dist.min(axis=0) < obs.radius
    if bound == "ellipsoid":
        reference = ell.any(axis=0)
    else:
        reference = (ell & (ndtr(-dist).sum(axis=0) > p)).any(axis=0)
    np.testing.assert_array_equal(obs.contains(x_hat, targets), reference)


def test_ellipsoid_membership_matches_drake_brute_force(robot, rng):
    obs = LQGObstacle(robot, OBSTACLES, p=0.01)
    brute = BruteForceObstacle(obs)
    x_hat = np.array([0.0, 0.0, 1.0, 0.0])
    targets = rng.uniform([-3, -5], [6, 4], size=(150, 2))
    fast = obs.contains(x_hat, targets)
    drake = brute.contains(x_hat, targets)
    dist = obs.mahalanobis_distances(obs.means(x_hat, targets)).min(axis=(0, 1))
    differ = fast != drake
    # Drake's ellipsoid queries are iterative (~1e-5 m); only targets whose distance is within
    # 1e-3 of the threshold r_p may come out differently.
    assert np.all(np.abs(dist[differ] - obs.radius) < 1e-3)
    assert differ.sum() <= 2 and 20 < fast.sum() < 130


def test_nesting_in_p_and_bound(robot, rng):
    x_hat = np.array([0.5, 0.2, 0.7, -0.4])
    targets = rng.uniform([-3, -5], [6, 4], size=(1500, 2))
    tables = None
    previous = None
    for p in (0.01, 0.02, 0.03, 0.05, 0.2, 1.0):
        ell = LQGObstacle(robot, OBSTACLES, p=p, tables=tables)
        tables = ell.tables
        half = LQGObstacle(robot, OBSTACLES, p=p, bound="halfspace", tables=tables)
        e, h = ell.contains(x_hat, targets), half.contains(x_hat, targets)
        assert np.all(e[h]), "halfspace must be contained in ellipsoid"
        if p < 1:
            assert h.sum() < e.sum()  # and strictly tighter here
        if previous is not None:
            assert np.all(previous[e]), f"obstacle for p={p} not inside the smaller p's"
        previous = e


def test_halfspace_outside_targets_satisfy_the_union_bound(robot, rng):
    p = 0.01
    obs = LQGObstacle(robot, OBSTACLES, p=p, bound="halfspace")
    x_hat = np.zeros(4)
    targets = rng.uniform([-3, -5], [6, 4], size=(400, 2))
    out = ~obs.contains(x_hat, targets)
    dist = obs.mahalanobis_distances(obs.means(x_hat, targets[out]))
    per_time_risk = ndtr(-dist).sum(axis=0)
    certified = (per_time_risk <= p) | (dist.min(axis=0) >= obs.radius)
    assert np.all(certified)


def test_furthest_free_is_last_outside(robot, rng):
    obs = LQGObstacle(robot, OBSTACLES, p=0.01)
    targets = np.column_stack([np.linspace(-2, 6, 300), np.full(300, 0.2)])
    x_hat = np.array([0.0, 0.0, 1.0, 0.0])
    inside = obs.contains(x_hat, targets)
    expected = np.flatnonzero(~inside)[-1]
    assert obs.furthest_free(x_hat, targets, chunk=7) == expected
    assert obs.furthest_free(x_hat, targets[inside]) == -1


def test_public_api_example():
    robot = PlanarRobot()
    assert robot.radius == 0.0
    obs = LQGObstacle(robot, [Disc(center=(2.0, 0.3), radius=0.5)], p=0.01)
    inside = obs.contains(np.zeros(4), np.array([[2.0, 0.3], [-3.0, 0.0]]))
    assert inside.dtype == bool and inside.tolist() == [True, False]
    assert obs.radius == pytest.approx(3.0349, abs=1e-4)
    assert obs.halfspace_radius == pytest.approx(2.3263, abs=1e-4)


@pytest.mark.parametrize(
    "kwargs, message",
    [
        ({"p": 0}, r"p must be in \(0, 1\]"),
        ({"p": 1.5}, r"\(0, 1\]"),
        ({"p": "x"}, "number"),
        ({"bound": "box"}, "bound must be one of"),
    ],
)
def test_bad_options_are_refused(kwargs, message):
    with pytest.raises(LQGObsError, match=message):
        LQGObstacle(PlanarRobot(), OBSTACLES, **kwargs)


def test_bad_shapes_are_refused():
    obs = LQGObstacle(PlanarRobot(), OBSTACLES)
    with pytest.raises(LQGObsError, match="x_hat must have shape"):
        obs.contains(np.zeros(3), np.zeros((1, 2)))
    with pytest.raises(LQGObsError, match="targets must have shape"):
        obs.contains(np.zeros(4), np.zeros((2, 3)))
    with pytest.raises(LQGObsError, match="finite"):
        obs.contains(np.full(4, np.nan), np.zeros((1, 2)))
    with pytest.raises(LQGObsError, match="3-D but the robot"):
        LQGObstacle(PlanarRobot(), [Box((0, 0, 0), (1, 1, 1))])
    assert obs.contains(np.zeros(4), np.zeros((0, 2))).shape == (0,)
