"""The first pass in blocks of time steps (``core.pair_blocks``) against the whole first pass
of the between-samples test (``LQGObstacle._between_first_values``, the oracle), on the same
relative chords: the same targets inside and the same flagged steps, then the same answers
after the refinement."""

import numpy as np
import pytest

from lqgobs_drake import LQGObstacle, PlanarRobot
from lqgobs_drake.core.ball_group import BallGroup
from lqgobs_drake.core.moving import peer_balls
from lqgobs_drake.core.pair_blocks import (
    BLOCK_STEPS,
    block_layout,
    blocked_chords,
    blocked_first_pass,
    kept_blocks,
)
from lqgobs_drake.core.prediction import prediction_tables

P = 0.02
#: Noise that differs between the axes (metrics not isotropic: the Euclidean bracket leaves
#: steps undecided), and the default isotropic noise.
ROBOTS = {
    "skewed": PlanarRobot(
        radius=0.2,
        motion_noise=np.diag([0.002, 0.03, 0.002, 0.03]),
        measurement_noise=np.diag([0.002, 0.05]),
    ),
    "isotropic": PlanarRobot(radius=0.2),
}


def _tables(robot, horizon):
    """The robot's prediction tables at rest (None: its own horizon, 130 times; else
    ``horizon`` s: 47 times for 1.5 s, whose 45 chords end in a shorter block)."""
    cell = robot.cell_at(np.zeros(4))
    return cell.tables if horizon is None else prediction_tables(cell.closed_loop, horizon=horizon)


def _group(rng, robot, count, horizon=None):
    """A ``BallGroup`` of ``count`` peers round the origin and its test."""
    tables = _tables(robot, horizon)
    static = LQGObstacle(robot, [], p=P, bound="ellipsoid", tables=tables, between_samples=True)
    x_hats = np.zeros((count, 4))
    x_hats[:, :2] = rng.uniform(-2, 2, (count, 2))
    x_hats[:, 2:] = rng.normal(0, 0.5, (count, 2))
    targets = x_hats[:, :2] + rng.uniform(-2, 2, (count, 2))
    balls = peer_balls(
        tables, x_hats, targets, np.full(count, 0.2), time=0.0, responsibilities=np.ones(count)
    )
    return BallGroup(static, balls, np.arange(count), p=P)


def _robot_chords(rng, group, k):
    """Chords of ``k`` targets: random walks through the balls' region, some of them ending
    (the ∞ entry) exactly on a ball's ∞ entry while their chords stay away from it, so that
    the ∞ entry alone decides; half-chords and errors of a few cm."""
    N = group.test.tables.num_times - 2
    start = rng.uniform(-3, 3, (2, 1, k))
    mid = start + np.cumsum(rng.normal(0, 0.06, (2, N + 1, k)), axis=1)
    half = rng.normal(0, 0.03, (2, N, k))
    err = rng.uniform(0, 0.02, (N, k))
    ends = rng.choice(k, size=k // 5, replace=False)
    ball = rng.integers(0, group.size, ends.size)
    mid[:, N, ends] = group._mid_cm[:, N, ball]
    mid[:, :N, ends] += 25.0  # far from every ball before the end
    return mid, half, err


@pytest.mark.parametrize("horizon", [None, 1.5])
@pytest.mark.parametrize("robot", sorted(ROBOTS))
def test_blocks_give_the_first_pass_and_the_refinement(rng, robot, horizon):
    """Over 30 random groups and 60 targets each, every (ball, target) pair: the blocked
    first pass finds the same pairs inside and flags the same (step, pair) balls as the whole
    first pass, and the refinement of each says the same pairs are inside. Both outcomes
    occur, and so do flagged steps, undecided ones (skewed noise) and ∞ entries that decide
    alone. ``horizon``: the robot's tables (128 chords, 8 full blocks) or 1.5 s (45 chords:
    the last block of chords is shorter)."""
    inside_total = flagged_total = free_total = 0
    for _ in range(30):
        group = _group(rng, ROBOTS[robot], int(rng.integers(1, 8)), horizon)
        test = group.test
        layout, balls = group._blocks()
        mid, half, err = _robot_chords(rng, group, 60)
        bb, kk = np.divmod(np.arange(group.size * 60), 60)
        points = mid[:, :, kk] - group._mid_cm[:, :, bb]
        want = test._between_first_values(
            points, half[:, :, kk] - group._half_cm[:, :, bb], err[:, kk] + group._chord[:, bb]
        )
        rho = np.sqrt(np.einsum("djk,djk->jk", half, half)) + err
        chords = blocked_chords(layout, mid, half, err, rho)
        pair, block = kept_blocks(layout, chords, balls, bb, kk, test._arrays.radius[0])
        got = blocked_first_pass(test, layout, chords, balls, bb, kk, pair, block)
        np.testing.assert_array_equal(got.inside, want.inside)
        flagged = sorted(zip(got.step, got.owner, strict=True))
        assert flagged == sorted(zip(want.step, want.owner, strict=True))
        refined_got = test._between_refine(got, got.inside.copy())
        refined_want = test._between_refine(want, want.inside.copy())
        np.testing.assert_array_equal(refined_got, refined_want)
        inside_total += int(refined_want.sum())
        free_total += int((~refined_want).sum())
        flagged_total += int(want.step.size)
    assert inside_total > 100 and free_total > 100 and flagged_total > 100


def test_the_infinity_entry_decides_alone(rng):
    """A target whose chords stay 25 m away but whose ∞ entry lies on a ball's is inside in
    both passes: the ∞ entry is tested, and its flag counts as inside."""
    group = _group(rng, ROBOTS["isotropic"], 3)
    test = group.test
    layout, balls = group._blocks()
    mid, half, err = _robot_chords(rng, group, 10)
    N = test.tables.num_times - 2
    mid[:, : N + 1, 0] = 25.0 + mid[:, : N + 1, 0]
    mid[:, N, 0] = group._mid_cm[:, N, 1]
    bb, kk = np.array([1]), np.array([0])
    rho = np.sqrt(np.einsum("djk,djk->jk", half, half)) + err
    chords = blocked_chords(layout, mid, half, err, rho)
    pair, block = kept_blocks(layout, chords, balls, bb, kk, test._arrays.radius[0])
    assert block.tolist() == [layout.starts.size - 1]  # only the ∞ entry's block is kept
    got = blocked_first_pass(test, layout, chords, balls, bb, kk, pair, block)
    assert got.inside.tolist() == [True]


@pytest.mark.parametrize("horizon", [None, 1.5])
def test_block_layout_covers_every_step_once(horizon):
    """The blocks cover the N chords and the ∞ entry exactly once, ``BLOCK_STEPS`` at a
    time (the ∞ entry alone), the rest padded; the block bound's constants are the largest of
    the steps' thresholds; the blocked chords hold every step's values where the layout says,
    NaN (midpoints) and 0 (chords) in the pads."""
    robot = ROBOTS["skewed"]
    tables = _tables(robot, horizon)
    test = LQGObstacle(robot, [], p=P, bound="ellipsoid", tables=tables, between_samples=True)
    layout = block_layout(test)
    N = tables.num_times - 2
    real = layout.steps[layout.steps <= N]
    assert sorted(real.tolist()) == list(range(N + 1))
    assert layout.steps[-1, 0] == N and np.all(layout.steps[-1, 1:] == N + 1)
    assert layout.steps.shape[1] == BLOCK_STEPS
    for b, steps in enumerate(layout.steps):
        steps = steps[steps <= N]
        assert layout.slope[b] >= max(1.0, test._first_cond[steps, 0].max())
        assert layout.const[b] >= max(test._first_r_lo[steps, 0].max(),
                                      test._first_c_hi[steps, 0].max())  # fmt: skip
    assert block_layout(test) is layout  # memoised on the test
    rng = np.random.default_rng(3)
    mid, half, err = rng.normal(size=(2, N + 1, 5)), rng.normal(size=(2, N, 5)), rng.random((N, 5))
    rho = rng.random((N, 5))
    chords = blocked_chords(layout, mid, half, err, rho)
    for b, steps in enumerate(layout.steps):
        real = steps <= N
        np.testing.assert_array_equal(
            chords.mid[:, b][:, :, real], mid[:, steps[real]].transpose(2, 0, 1)
        )
        assert np.isnan(chords.mid[:, b][:, :, ~real]).all()
        chord = steps < N
        np.testing.assert_array_equal(
            chords.half[:, b][:, :, chord], half[:, steps[chord]].transpose(2, 0, 1)
        )
        np.testing.assert_array_equal(chords.err[:, b][:, chord], err[steps[chord]].T)
        assert not chords.half[:, b][:, :, ~chord].any() and not chords.err[:, b][:, ~chord].any()
        np.testing.assert_array_equal(chords.lo[:, b], mid[:, steps[real]].min(axis=1).T)
        np.testing.assert_array_equal(chords.hi[:, b], mid[:, steps[real]].max(axis=1).T)
        widest = rho[steps[chord]].max(axis=0) if chord.any() else np.zeros(5)
        np.testing.assert_array_equal(chords.rho[:, b], widest)
    assert (layout.steps > N).any()  # pads exist (the ∞ entry's block at least)
