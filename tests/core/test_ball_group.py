"""Many peers in one pass (``core.moving.ball_group``): the stacked test of the balls of a
``MovingBalls`` against each ball's own test on relative tables (``moving_obstacle_test``,
the independent oracle), and the batch's construction against one broadcast at a time."""

import dataclasses

import numpy as np
import pytest

from lqgobs_drake import Disc, LQGObsError, LQGObstacle, PlanarRobot
from lqgobs_drake.core.moving.ball_group import BallGroup
from lqgobs_drake.core.moving.moving import Broadcast, MovingBalls, peer_balls, peer_obstacle
from lqgobs_drake.core.moving.moving_world import MovingWorldObstacle, moving_world
from lqgobs_drake.robots.point3d import Point3DRobot

P = 0.02
ROBOT = PlanarRobot(radius=0.2)
TABLES = ROBOT.cell_at(np.zeros(4)).tables


def _random_batch(rng, count, *, radii=None, weights=None, tables=TABLES, dim=2, around=None):
    """``count`` peers scattered round the origin (or 1-4 m from ``around`` (d,), so that
    none covers the robot there already), each heading for its own target."""
    x_hats = np.zeros((count, 2 * dim))
    x_hats[:, :dim] = rng.uniform(-3, 3, (count, dim))
    if around is not None:
        away = rng.normal(size=(count, dim))
        away *= rng.uniform(1.0, 4.0, (count, 1)) / np.linalg.norm(away, axis=1, keepdims=True)
        x_hats[:, :dim] = around + away
    x_hats[:, dim:] = rng.normal(0, 0.5, (count, dim))
    targets = x_hats[:, :dim] + rng.uniform(-3, 3, (count, dim))
    radii = np.full(count, 0.2) if radii is None else radii
    weights = rng.choice([0.25, 0.75], count) if weights is None else weights
    return peer_balls(tables, x_hats, targets, radii, time=0.0, responsibilities=weights)


def _own_estimate(rng, dim=2):
    x = np.zeros(2 * dim)
    x[:dim] = rng.uniform(-1, 1, dim)
    x[dim:] = rng.normal(0, 0.5, dim)
    return x


#: A robot whose noise differs between the axes: its metrics are not isotropic, so the
#: Euclidean bracket leaves steps undecided (exact distances in the first pass).
SKEWED = PlanarRobot(
    radius=0.2,
    motion_noise=np.diag([0.002, 0.03, 0.002, 0.03]),
    measurement_noise=np.diag([0.002, 0.05]),
)

CASES = [
    # (bound, between samples, culling, static primitives, mixed radii)
    ("ellipsoid", True, True, False, False),
    ("ellipsoid", True, True, True, True),
    ("ellipsoid-skewed", True, True, False, True),
    ("halfspace", True, True, False, True),
    ("halfspace", True, True, True, False),
    ("ellipsoid", False, True, True, False),
    ("halfspace", False, True, False, True),
    ("ellipsoid", True, False, False, False),
    ("halfspace", False, False, True, False),
]


@pytest.mark.parametrize("compiled", [True, False], ids=["compiled", "numpy"])
@pytest.mark.parametrize(("bound", "between", "culling", "walls", "mixed"), CASES)
def test_the_groups_answer_as_every_balls_own_test(
    rng, bound, between, culling, walls, mixed, compiled
):
    """On random worlds of 1-9 peers (near and far, some inside, some not), the world with
    ``BallGroup`` s and the world of the same balls one by one give the same membership and
    furthest free target, exactly, and the same risks and risk bounds to 1e-9 relative (the
    same differences, computed in another order: round-off of 1e-16 grows at most by the
    χ² tail's slope). A pair culled wrongly, a wrong chord error or a wrong ball fails it.
    ``compiled``: the ellipsoid bound's first pass compiled (``core.kernels.pair_kernel``) or in
    numpy: both must answer as the oracle (a step's threshold taken wrongly, a pair skipped,
    a flagged or undecided step lost on the way to the refinement fail it)."""
    robot = SKEWED if bound.endswith("-skewed") else ROBOT
    bound = bound.removesuffix("-skewed")
    tables = robot.cell_at(np.zeros(4)).tables
    inside_total = free_total = 0
    for _ in range(12):
        prims = [Disc(rng.uniform(-3, 3, 2), 0.3)] if walls else []
        static = LQGObstacle(
            robot, prims, p=P, bound=bound, tables=tables, between_samples=between,
            culling=culling,
        )  # fmt: skip
        count = int(rng.integers(1, 10))
        radii = rng.choice([0.15, 0.25], count) if mixed else None
        x_hat = _own_estimate(rng)
        batch = _random_batch(rng, count, radii=radii, around=x_hat[:2], tables=tables)
        # Chord bounds well above a robot's own (a ball that swerves between samples), so
        # that a group that dropped or misplaced them would answer otherwise.
        chord = batch.chord + rng.uniform(0.0, 0.25, batch.chord.shape)
        batch = dataclasses.replace(batch, chord=chord)
        grouped = moving_world(static, [batch], now=0.0, compiled=compiled)
        single = moving_world(static, list(batch.members()), now=0.0)
        assert not grouped.moving and sum(g.size for g in grouped.groups) == count
        assert len(single.moving) == count and not single.groups
        targets = x_hat[:2] + rng.uniform(-5, 5, (150, 2))
        got, want = grouped.contains(x_hat, targets), single.contains(x_hat, targets)
        np.testing.assert_array_equal(got, want)
        inside_total += int(want.sum())
        free_total += int((~want).sum())
        assert grouped.furthest_free(x_hat, targets) == single.furthest_free(x_hat, targets)
        few = targets[:25]
        np.testing.assert_allclose(
            grouped.risk(x_hat, few), single.risk(x_hat, few), rtol=1e-9, atol=1e-15
        )
        for got_b, want_b in zip(
            grouped.risk_bounds(x_hat, few), single.risk_bounds(x_hat, few), strict=True
        ):
            np.testing.assert_allclose(got_b, want_b, rtol=1e-9, atol=1e-15)
        lower_only = grouped.risk_bounds(x_hat, few, upper=False)
        assert lower_only[1] is None
        np.testing.assert_array_equal(lower_only[0], grouped.risk_bounds(x_hat, few)[0])
    # Both answers occur often: the comparison is not of empty worlds.
    assert inside_total > 150 and free_total > 150


def test_groups_split_by_radius_and_keep_the_budget(rng):
    """One group per radius, in the order of the balls, each ball at its own p (its slot);
    the world's budget counts every ball at its p, and a group that would overspend is
    refused."""
    static = LQGObstacle(ROBOT, [Disc([5.0, 5.0], 0.3)], p=P, tables=TABLES)
    batch = _random_batch(
        rng, 5, radii=np.array([0.2, 0.3, 0.2, 0.2, 0.3]), weights=np.array([1, 1, 1, 0.5, 1])
    )
    world = moving_world(static, [batch], now=0.0)
    # Static and separate groups: the five balls share half of p, each its slot times weight.
    slot = 0.5 * P / 5
    keys = [(float(g.test.obstacles[0].radius), g.size, len(g.tests)) for g in world.groups]
    assert keys == [pytest.approx((0.4, 3, 2)), pytest.approx((0.5, 2, 1))]
    np.testing.assert_allclose(world.groups[0].p, [slot, slot, 0.5 * slot])  # slot by slot
    np.testing.assert_allclose(world.groups[1].p, [slot, slot])
    assert [t.p for t in world.groups[0].tests] == pytest.approx([slot, 0.5 * slot])
    spent = world.static.p + sum(g.budget for g in world.groups)
    assert spent == pytest.approx(P - 0.5 * slot)
    greedy = BallGroup(static, batch, [0, 2], p=0.75 * P)
    with pytest.raises(LQGObsError, match="add to"):
        MovingWorldObstacle(world.static, p=P, groups=[greedy])
    with pytest.raises(ValueError, match="one radius"):
        BallGroup(static, batch, [0, 1], p=slot)


def test_a_batch_that_cannot_be_grouped_is_tested_ball_by_ball(rng):
    """Under the exact bound, or predicted at another time than the cycle's, the balls go
    through ``moving_obstacle_test`` one by one: the same answers as the members for the
    exact bound, and the members' own error for a stale broadcast."""
    static = LQGObstacle(ROBOT, [], p=P, bound="exact", tables=TABLES)
    batch = _random_batch(rng, 3)
    world = moving_world(static, [batch], now=0.0)
    assert not world.groups and len(world.moving) == 3
    x_hat = _own_estimate(rng)
    targets = rng.uniform(-4, 4, (60, 2))
    want = moving_world(static, list(batch.members()), now=0.0).contains(x_hat, targets)
    np.testing.assert_array_equal(world.contains(x_hat, targets), want)
    ellipsoid = LQGObstacle(ROBOT, [], p=P, tables=TABLES)
    with pytest.raises(LQGObsError, match="broadcast prediction made at 0.0 s"):
        moving_world(ellipsoid, [batch], now=0.5)


def test_peer_balls_are_the_broadcasts_one_by_one(rng):
    """A batch of B broadcasts holds, ball by ball, what ``peer_obstacle`` of each broadcast
    gives: its centre, path (the tables' means), covariance, chord bound (``chord_error`` of
    its own estimate and target), time and weight; for planar and 3-D robots."""
    for robot in (ROBOT, Point3DRobot(radius=0.25)):
        dim = robot.num_configurations
        tables = robot.cell_at(np.zeros(robot.num_states)).tables
        x_hats = rng.normal(0, 1, (4, robot.num_states))
        targets = rng.uniform(-2, 2, (4, dim))
        weights = np.array([0.25, 0.75, 0.5, 1.0])
        batch = peer_balls(
            tables, x_hats, targets, np.full(4, robot.radius), time=2.0, responsibilities=weights
        )
        for b, member in enumerate(batch.members()):
            one = peer_obstacle(
                Broadcast(x_hats[b], targets[b], tables, robot.radius, time=2.0),
                responsibility=weights[b],
            )
            means = tables.means(x_hats[b], targets[b][None])[:, 0]
            np.testing.assert_allclose(batch.path[b], means, atol=1e-12)
            np.testing.assert_array_equal(member.shape.center, batch.path[b, 0])
            chord = tables.between.chord_error(x_hats[b], targets[b][None])[:, 0]
            for got in (member, one):
                pred = got.predicted
                np.testing.assert_allclose(got.shape.center, means[0], atol=1e-12)
                np.testing.assert_allclose(pred.displacement, means - means[0], atol=1e-12)
                np.testing.assert_array_equal(pred.covariance, tables.Sigma_q)
                np.testing.assert_allclose(pred.chord, chord, rtol=1e-12, atol=1e-15)
                assert got.epoch == 2.0 and got.uncertain and got.budget_weight == weights[b]


def test_peer_balls_name_the_bad_field():
    x = np.zeros((2, 4))
    c = np.zeros((2, 2))
    with pytest.raises(LQGObsError, match=r"broadcast target must have shape \(2, 2\)"):
        peer_balls(TABLES, x, np.zeros((2, 3)), [0.2, 0.2])
    with pytest.raises(LQGObsError, match="broadcast radius must be >= 0"):
        peer_balls(TABLES, x, c, [0.2, -0.1])
    with pytest.raises(LQGObsError, match="responsibilities must be in"):
        peer_balls(TABLES, x, c, [0.2, 0.2], responsibilities=[0.5, 0.0])
    with pytest.raises(LQGObsError, match="broadcast x_hat must be finite"):
        peer_balls(TABLES, np.full((2, 4), np.nan), c, [0.2, 0.2])
    assert isinstance(peer_balls(TABLES, x, c, [0.2, 0.2]), MovingBalls)


def test_a_crowds_least_risk_is_the_exhaustive_one(rng):
    """The least-risk fallback against peers in ``BallGroup`` s (branch and bound on the
    lower bounds alone): its choice has the exhaustive least of ``risk``'s maximum over
    t_j, j ≥ 1, exactly (the same exact risks, target by target), over 10 crowds of 4-9
    peers round the robot and 40 options each, most of them inside."""
    from lqgobs_drake.core.selection.selection import fallback_risk

    static = LQGObstacle(ROBOT, [], p=P, tables=TABLES)
    skipped = 0
    for _ in range(10):
        x_hat = _own_estimate(rng)
        batch = _random_batch(rng, int(rng.integers(4, 10)), around=x_hat[:2])
        world = moving_world(static, [batch], now=0.0)
        assert world.groups
        options = x_hat[:2] + rng.uniform(-2, 2, (40, 2))
        late = np.array([world.risk(x_hat, options[[c]])[1:, 0].max() for c in range(40)])
        fast = fallback_risk(world, x_hat, options)
        best = int(np.argmin(fast))
        assert late[best] == late.min() and fast[best] == late[best]
        # (a lower bound may exceed the exact risk by round-off: 1e-12 relative)
        assert np.all(fast <= late * (1 + 1e-12)) and np.all(fast[fast != late] > late.min())
        skipped += int(np.count_nonzero(fast != late))
    assert skipped > 0  # the search left some options at their lower bound
