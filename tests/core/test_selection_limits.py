"""Selection with limits (core.selection, core.policy; docs/method.md, "Limits and the trusted
region"): blocked cycles' fallbacks obey the region, the least-risk rule is lexicographic,
braking targets let a fast robot slow down within its limits, and the policy's memo knows
the limits.

Oracles: the t = 0 input of the chosen target in closed form (``u = −L x̂ + E c``, the
estimate known at t = 0), the region's own membership test (checked against scipy's tails
in test_region.py), and stand-in obstacles with known risks for the rule itself.
"""

import numpy as np
import pytest

from lqgobs_drake import Box, PlanarRobot
from lqgobs_drake.core.model.limits import Limits
from lqgobs_drake.core.selection.policy import PolicyMemo, SelectionPolicy, World
from lqgobs_drake.core.selection.selection import (
    GuidingPath,
    approach_stations,
    approach_targets,
    braking,
    braking_options,
    limited_least_risk,
)
from lqgobs_drake.errors import LQGObsError

ROBOT = PlanarRobot(radius=0.1)
S_VEL = np.hstack([np.zeros((2, 2)), np.eye(2)])
ACCEL = Limits(input_lower=[-2.0, -2.0], input_upper=[2.0, 2.0])
FULL = Limits(
    input_lower=[-3.0, -3.0], input_upper=[3.0, 3.0], state_rows=S_VEL,
    state_lower=[-2.0, -2.0], state_upper=[2.0, 2.0],
)  # fmt: skip


def _u0(target, x_hat):
    L, E, _, u_bar = ROBOT.controller_gains()
    return u_bar - L @ x_hat + E @ target


def test_fast_robot_toward_a_wall_brakes_within_its_limits():
    # 1.8 m/s east, a wall 1.5 m ahead, the path north: every path candidate is blocked (the
    # robot cannot turn in time). Stopping where it is needs a(0) = −√2 · 1.8 = −2.55 m/s²,
    # beyond the 2 m/s² limit: the unlimited selector sends it there; with the limit the
    # fallback is a braking target ahead, short of the wall, within the limit at t = 0.
    wall = Box([1.6, 0.0], [0.2, 4.0])
    north = GuidingPath([[0.0, 0.0], [0.0, 4.0]], 0.1)
    x = np.array([0.0, 0.0, 1.8, 0.0])
    limited = SelectionPolicy(ROBOT, north, p=0.01, bound="ellipsoid", limits=ACCEL)
    free = SelectionPolicy(ROBOT, north, p=0.01, bound="ellipsoid")
    sel = limited(x, np.zeros(2), World((wall,)))
    raw = free(x, np.zeros(2), World((wall,)))
    assert raw.blocked and np.abs(_u0(raw.target, x)).max() > 2.0
    assert sel.blocked and sel.fallback == "least_risk"
    assert np.abs(_u0(sel.target, x)).max() <= 2.0
    assert 0.3 < sel.target[0] < 1.5 - 0.1 and sel.target[1] == pytest.approx(0.0)
    region = limited.region_obstacle(ROBOT.cell_at(x))
    assert not region.contains(x, sel.target[None])[0]


def test_blocked_robot_is_not_sent_far():
    # 1.5 m/s east, a wall 0.7 m ahead, the goal 12 m behind. Without limits the goal itself
    # is free (the LQR pulls hard enough to avoid the wall: a(0) = −14 m/s²), so the robot
    # would sprint; with the limits every far target is out and the robot brakes near here.
    wall = Box([0.8, 0.0], [0.2, 4.0])
    back = GuidingPath([[0.0, 0.0], [-12.0, 0.0]], 0.1)
    x = np.array([0.0, 0.0, 1.5, 0.0])
    raw = SelectionPolicy(ROBOT, back, p=0.01, bound="ellipsoid")(x, x[:2], World((wall,)))
    assert not raw.blocked and raw.target[0] == pytest.approx(-12.0)
    limited = SelectionPolicy(ROBOT, back, p=0.01, bound="ellipsoid", limits=FULL)
    sel = limited(x, x[:2], World((wall,)))
    assert abs(sel.target[0]) < 1.5  # within a braking distance, not 12 m away
    # Nothing near is certified (the wall is too close to stop short of it for sure): the
    # fallback minimises collision + limit risk, which a target a hair over the limits' share
    # does here (limit risk 1.6e-3 against 1e-3; the best within the share has 5 % more
    # collision risk). Its input at t = 0 is within the bound.
    region = limited.region_obstacle(ROBOT.cell_at(x))
    assert region.coarse_risk(x, sel.target[None])[1:].max() < 0.01
    assert np.abs(_u0(sel.target, x)).max() <= 3.0


def test_braking_options_lie_along_the_velocity():
    policy = SelectionPolicy(ROBOT, GuidingPath([[0.0, 0.0], [1.0, 0.0]]), p=0.01,
                             bound="ellipsoid", limits=FULL)  # fmt: skip
    obstacle = policy.obstacle(ROBOT.loop_cell, World(()))
    x = np.array([1.0, 2.0, 0.6, -0.8])
    opts = braking_options(obstacle, x, x[:2], times=(0.5, 2.0))
    np.testing.assert_allclose(opts, [[1.15, 1.8], [1.6, 1.2]], atol=1e-12)  # here + v τ/2


def test_braking_keeps_the_targets_towards_which_the_robot_slows():
    # Oracle: a fine noise-free rollout of the planar loop (a = E c − L x, Euler steps of
    # 1 ms over 5 s) from 1.5 m/s towards each braking target here + v τ/2: its speed along
    # v never exceeds 1.5 m/s exactly for the kept ones. In closed form a(0) = (τ/2 − √2) v,
    # so τ = 3 and 4 s (beyond 2√2) speed the robot up first and are dropped.
    policy = SelectionPolicy(ROBOT, GuidingPath([[0.0, 0.0], [1.0, 0.0]]), p=0.01,
                             bound="ellipsoid", limits=FULL)  # fmt: skip
    obstacle = policy.obstacle(ROBOT.loop_cell, World(()))
    x = np.array([0.0, 0.0, 1.5, 0.0])
    options = braking_options(obstacle, x, x[:2])
    kept = braking(obstacle, x, options)
    np.testing.assert_allclose(kept[:, 0], 0.75 * np.array([0.25, 0.5, 1.0, 1.5, 2.0]))
    L, E, _, _ = ROBOT.controller_gains()
    for c in options:
        state, fastest = x.copy(), 0.0
        for _ in range(5_000):
            state = state + 1e-3 * np.r_[state[2:], E @ c - L @ state]
            fastest = max(fastest, state[2])
        assert (fastest <= 1.5) == any(np.allclose(c, k) for k in kept)


class _Stand:
    """A stand-in obstacle: ``risk`` (J, k) from a table of risks by target (the target's
    first coordinate is its number); inside iff that risk exceeds ``p``."""

    def __init__(self, risks, p):
        self.risks = np.asarray(risks, dtype=float)
        self.p = p

    def risk(self, x_hat, targets):
        return np.tile(self.risks[np.asarray(targets)[:, 0].astype(int)], (3, 1))

    def contains(self, x_hat, targets):
        return self.risk(x_hat, targets)[0] > self.p


class _StandRegion(_Stand):
    def coarse_risk(self, x_hat, targets):
        return self.risk(x_hat, targets)

    def coarse_max_risk(self, x_hat, targets):
        return self.coarse_risk(x_hat, targets)[1:].max(axis=0)


class _Limited:
    def __init__(self, collision, region):
        self.collision, self.region = collision, region

    def contains(self, x_hat, targets):
        return self.collision.contains(x_hat, targets) | self.region.contains(x_hat, targets)


def _pick(collision_risks, region_risks):
    opts = np.c_[np.arange(len(collision_risks), dtype=float), np.zeros(len(collision_risks))]
    both = _Limited(_Stand(collision_risks, 0.01), _StandRegion(region_risks, 0.01))
    return limited_least_risk(both, None, opts)


def test_least_risk_takes_a_certified_option_first():
    # Options 1 and 3 are outside both obstacles: the least collision risk of those (3),
    # though option 0 has the least collision risk of all (its region risk is 0.5).
    assert _pick([0.001, 0.009, 0.2, 0.005], [0.5, 0.001, 0.0, 0.0]) == 3


def test_least_risk_without_a_certified_option_minimises_the_boole_sum():
    # None is outside both. Collision + limit risks: 0.5, 0.4, 0.92, 0.6. The option of least
    # limit risk (2) would fly on into what blocks the robot (collision risk 0.9); the sum,
    # which bounds P(collision or a limit violated), takes option 1.
    assert _pick([0.0, 0.1, 0.9, 0.2], [0.5, 0.3, 0.02, 0.4]) == 1
    # All within the limits' share, none clear of collision: the least collision risk (2).
    assert _pick([0.5, 0.3, 0.02, 0.4], [0.001, 0.0, 0.005, 0.0]) == 2
    # Ties go to the first.
    assert _pick([0.1, 0.2, 0.1], [0.1, 0.0, 0.1]) == 0
    # Every sum is 1 or more (the bound says nothing): collision risk alone ranks them, ties
    # to the first (the held target), whatever the limit risks.
    assert _pick([1.0, 1.0, 1.0], [0.9, 0.2, 0.0]) == 0
    assert _pick([1.0, 0.97, 1.0], [0.9, 0.2, 0.0]) == 1


def test_policy_splits_p_and_keys_its_memo_by_the_limits():
    path = GuidingPath([[0.0, 0.0], [4.0, 0.0]], 0.1)
    policy = SelectionPolicy(ROBOT, path, p=0.01, bound="ellipsoid", limits=FULL)
    assert policy.collision_p == pytest.approx(0.009) and policy.region_p == pytest.approx(0.001)
    assert policy.obstacle(ROBOT.loop_cell, World(())).p == pytest.approx(0.009)
    memo = PolicyMemo()
    SelectionPolicy(ROBOT, path, p=0.01, bound="ellipsoid", limits=FULL, memo=memo)
    SelectionPolicy(ROBOT, path, p=0.01, bound="ellipsoid", limits=FULL, memo=memo)  # same
    with pytest.raises(LQGObsError, match="PolicyMemo"):
        SelectionPolicy(ROBOT, path, p=0.01, bound="ellipsoid", limits=ACCEL, memo=memo)
    with pytest.raises(LQGObsError, match="PolicyMemo"):
        SelectionPolicy(ROBOT, path, p=0.01, bound="ellipsoid", memo=memo)
    with pytest.raises(LQGObsError, match="not both"):
        SelectionPolicy(ROBOT, path, p=0.01, bound="ellipsoid", limits=FULL, input_limit=1.0)


def test_a_degraded_estimate_gets_its_own_region():
    path = GuidingPath([[0.0, 0.0], [4.0, 0.0]], 0.1)
    policy = SelectionPolicy(ROBOT, path, p=0.01, bound="ellipsoid", limits=FULL)
    x = np.array([0.0, 0.0, 1.0, 0.0])
    cell = ROBOT.loop_cell
    normal = policy(x, x[:2], World(()))
    degraded = policy(x, x[:2], World(()), covariance=2.0 * cell.closed_loop.P)
    assert 0 <= degraded.index < normal.index  # a less certain robot aims shorter
    assert policy.region_obstacle(cell) is policy.region_obstacle(cell)  # memoised


# -- approach targets ----------------------------------------------------------------------
ALONG_X = GuidingPath([[-3.0, 0.0], [10.0, 0.0]], 0.1)
OFF_PATH = np.array([0.0, 5.0, 0.0, 0.0])  # at rest, 5 m beside the path


def test_approach_targets_and_stations_in_order_of_preference():
    here = np.array([1.0, 2.0])
    stations = np.array([[3.0, 2.0], [1.0, 6.0]])
    got = approach_targets(stations, here, fractions=(0.25, 0.5))
    np.testing.assert_allclose(got, [[1.5, 2.0], [2.0, 2.0], [1.0, 3.0], [1.0, 4.0]])
    cands = np.c_[np.arange(100.0), np.zeros(100)]
    # From the candidate nearest here (x = 40) to the last, at most 4, the last kept.
    idx = approach_stations(cands, np.array([40.2, 3.0]), count=4)
    np.testing.assert_array_equal(idx, [40, 60, 79, 99])
    np.testing.assert_array_equal(approach_stations(cands[:3], here, count=4), [1, 2])


def test_a_robot_beside_its_path_approaches_it_within_its_limits():
    # Oracle: the t = 0 input u = −L x̂ + E c is exact (Σ_u(0) = 0), and here u_y(0) =
    # c_y − 5 = −5 for every path candidate, beyond the 3 m/s² bound: the region holds every
    # candidate, though the way to each is free (no obstacle). The held target (where the
    # robot stands) is free, and holding it is all the fallbacks without approach targets did:
    # the robot would stay 5 m beside its path for ever.
    policy = SelectionPolicy(ROBOT, ALONG_X, p=0.01, bound="ellipsoid", limits=FULL)
    region = policy.region_obstacle(ROBOT.loop_cell)
    assert all(abs(_u0(c, OFF_PATH)[1]) > 3.0 for c in ALONG_X.candidates)
    assert region.contains(OFF_PATH, ALONG_X.candidates).all()
    sel = policy(OFF_PATH, OFF_PATH[:2], World(()))
    assert sel.blocked and sel.fallback == "approach" and sel.index == -1
    assert not region.contains(OFF_PATH, sel.target[None])[0]  # certified
    assert np.abs(_u0(sel.target, OFF_PATH)).max() <= 3.0
    assert sel.target[1] < 5.0 - 1.0  # a step of more than 1 m towards the path


def test_approach_brings_the_robot_back_to_its_path():
    # Noise-free rollout of the limited loop (a = clip(−L x + E c, ±3), Euler steps of 1 ms,
    # a new target every 1/30 s): within 6 s the robot is back on its path (within 0.3 m;
    # the oracle is the distance to the line y = 0), and every target chosen is outside the
    # region (the region's own test).
    policy = SelectionPolicy(ROBOT, ALONG_X, p=0.01, bound="ellipsoid", limits=FULL)
    region = policy.region_obstacle(ROBOT.loop_cell)
    L, E, _, _ = ROBOT.controller_gains()
    x, target = OFF_PATH.copy(), OFF_PATH[:2].copy()
    for _ in range(180):
        sel = policy(x, target, World(()))
        target = sel.target
        assert not region.contains(x, target[None])[0]
        for _ in range(33):
            a = np.clip(E @ target - L @ x, -3.0, 3.0)
            x = x + 1e-3 * np.r_[x[2:], a]
    assert abs(x[1]) < 0.3 and x[0] > 0.0


def test_no_approach_without_a_way_free_of_collision():
    # A wall between the robot and its whole path: every station's way crosses it, so the
    # robot holds its target (the approach needs a station the collision obstacle leaves free).
    wall = Box([3.5, 2.5], [16.0, 0.4])
    policy = SelectionPolicy(ROBOT, ALONG_X, p=0.01, bound="ellipsoid", limits=FULL)
    sel = policy(OFF_PATH, OFF_PATH[:2], World((wall,)))
    assert sel.blocked and sel.fallback == "last_target"
