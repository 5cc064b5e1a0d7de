"""A blocked cycle with limits reuses what its search of the path learnt
(``LimitedObstacle.search``, ``selection.blocked_selection``), and the least-risk fallback
sums the region's tails only where their maximum can be (``RegionObstacle.coarse_max_risk``),
and ranks by exact distances only where the Euclidean bracket leaves the least open
(``selection.fallback_risk``).

Oracles: the union's membership from the two obstacles' own ``contains`` on every target,
the fallbacks run without the search's verdicts (every option tested again), and
``coarse_risk`` summed at every time. All three are the same computations up to which
targets and times are evaluated, so the answers must agree exactly (tolerance 0): the same
index, the same chosen target to the bit, the same maximum to the bit.
"""

import numpy as np
import pytest

from lqgobs_drake import Box, LQGObstacle, PlanarRobot
from lqgobs_drake.core.geometry.shapes import Ball
from lqgobs_drake.core.model.limits import Limits
from lqgobs_drake.core.selection.policy import SelectionPolicy, World
from lqgobs_drake.core.selection.selection import (
    GuidingPath,
    blocked_selection,
    fallback_risk,
    nearby_primitives,
    stop_point,
)

ROBOT = PlanarRobot(radius=0.1)
FULL = Limits(
    input_lower=[-3.0, -3.0], input_upper=[3.0, 3.0],
    state_rows=np.hstack([np.zeros((2, 2)), np.eye(2)]),
    state_lower=[-2.0, -2.0], state_upper=[2.0, 2.0],
)  # fmt: skip
PATH = GuidingPath([[0.0, 0.0], [3.0, 0.0], [3.0, 3.0]], 0.1)


def _cases(seed: int, count: int):
    """``count`` seeded (world, x_hat (4,), held target (2,)): a few boxes and balls near the
    path and a robot near its start moving at up to 2 m/s, so that many cycles are blocked."""
    rng = np.random.default_rng(seed)
    for _ in range(count):
        prims = [
            Box(rng.uniform([0.3, -0.6], [3.2, 2.5]), rng.uniform(0.05, 0.6, 2))
            for _ in range(rng.integers(1, 4))
        ]
        prims += [Ball(rng.uniform([0.3, -0.6], [3.2, 2.5]), rng.uniform(0.1, 0.5))]
        x = np.r_[rng.uniform([-0.3, -0.3], [0.6, 0.3]), rng.uniform(-2.0, 2.0, 2)]
        yield World(tuple(prims)), x, x[:2] + rng.uniform(-0.2, 0.2, 2)


@pytest.fixture(scope="module")
def policy():
    return SelectionPolicy(ROBOT, PATH, p=0.01, bound="ellipsoid", limits=FULL)


def test_search_matches_the_union_and_its_verdicts_hold(policy):
    blocked = 0
    for world, x, _ in _cases(0, 40):
        _, obstacle, _ = policy.obstacles_at(x, world)
        cands = PATH.candidates[policy.offered(x[:2])]
        in_region = obstacle.region.contains(x, cands)
        in_collision = obstacle.collision.contains(x, cands)
        outside = np.flatnonzero(~in_region & ~in_collision)
        found = obstacle.search(x, cands)
        assert found.index == (outside[-1] if outside.size else -1)
        assert obstacle.furthest_free(x, cands) == found.index
        # A verdict of the search is the obstacle's own.
        assert np.all(in_region[found.region_inside])
        assert np.all(in_collision[found.collision_inside])
        if found.index < 0:
            blocked += 1
            assert found.inside.all()
    assert blocked >= 5  # the cases exercise the blocked search


def test_blocked_fallbacks_are_the_same_with_the_search_verdicts(policy):
    blocked = 0
    for world, x, held in _cases(1, 60):
        _, obstacle, _ = policy.obstacles_at(x, world)
        cands = PATH.candidates[policy.offered(x[:2])]
        found = obstacle.search(x, cands)
        if found.index >= 0:
            continue
        blocked += 1
        here = stop_point(obstacle, x)
        inside = obstacle.contains(x, np.vstack([held, here]))
        reused = blocked_selection(obstacle, x, cands, held, here, inside, found)
        anew = blocked_selection(obstacle, x, cands, held, here, inside)
        assert reused.fallback == anew.fallback
        assert np.array_equal(reused.target, anew.target)
    assert blocked >= 5


def test_coarse_max_risk_is_the_maximum_of_coarse_risk(policy):
    rng = np.random.default_rng(2)
    region = policy.region_obstacle(ROBOT.loop_cell)
    for _ in range(20):
        x = np.r_[rng.uniform(-1.0, 1.0, 2), rng.uniform(-2.5, 2.5, 2)]
        targets = x[:2] + rng.uniform(-4.0, 4.0, (int(rng.integers(1, 40)), 2))
        full = region.coarse_risk(x, targets)
        assert np.array_equal(region.coarse_max_risk(x, targets), full[1:].max(axis=0))
    assert region.coarse_max_risk(x, targets[:0]).shape == (0,)


def _fallback_reference(obstacle, x_hat, options):
    """``fallback_risk``'s values with every nearby (primitive, time) distance computed
    exactly for each target (no pruning, no branch and bound)."""
    idx = nearby_primitives(obstacle, x_hat, options)
    means = obstacle.means(x_hat, options)
    exact = obstacle.mahalanobis_distances(means, idx)[:, 1:]
    return obstacle.risk_of_distances(exact).max(axis=0)


def test_fallback_risk_prunes_to_the_same_bits():
    # Oracle: the exact least-risk value from every nearby primitive at every time (the
    # ellipsoid bound's risk is that of the least distance, which the pruned pairs cannot
    # hold): the chosen option and its value agree to the bit, and every other value is a
    # lower bound (relative 1e-12: the Euclidean bracket's round-off).
    checked = 0
    for world, x, held in _cases(3, 40):
        obstacle = LQGObstacle(ROBOT, world.primitives, p=0.01, bound="ellipsoid")
        here = x[:2]
        options = np.vstack([held, here, PATH.candidates[::6]])
        if not obstacle.contains(x, options).all():
            continue
        checked += 1
        fast = fallback_risk(obstacle, x, options)
        want = _fallback_reference(obstacle, x, options)
        best = int(np.argmin(fast))
        assert best == int(np.argmin(want))
        assert fast[best] == want[best]
        assert np.all(fast <= want * (1 + 1e-12))
    assert checked >= 5


def test_distances_at_a_subset_of_times_are_those_times_of_all():
    rng = np.random.default_rng(4)
    for world, x, _ in _cases(5, 10):
        obstacle = LQGObstacle(ROBOT, world.primitives, p=0.01, bound="ellipsoid")
        targets = x[:2] + rng.uniform(-2.0, 2.0, (3, 2))
        means = obstacle.means(x, targets)
        times = np.sort(rng.choice(means.shape[0], 7, replace=False))
        full = obstacle.mahalanobis_distances(means)
        part = obstacle.mahalanobis_distances(means[times], times=times)
        assert np.array_equal(part, full[:, times])
