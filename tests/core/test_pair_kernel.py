"""The compiled first pass of a ball group (``core.kernels.pair_kernel``) against the numpy first
pass of the between-samples test (``LQGObstacle._between_first_values``, the oracle) on the same
relative chords: the same flagged and undecided steps, and the same answers once the exact
distances and the refinement have run."""

import numpy as np
import pytest

from lqgobs_drake import LQGObstacle, PlanarRobot
from lqgobs_drake.core.kernels.pair_kernel import first_pass_pairs, pair_steps
from lqgobs_drake.core.model.prediction import prediction_tables
from lqgobs_drake.core.moving.ball_group import BallGroup
from lqgobs_drake.core.moving.moving import peer_balls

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


def _group(rng, robot, count, horizon=None):
    """A ``BallGroup`` of ``count`` peers round the origin (tables of the robot's own horizon,
    130 times, or of ``horizon`` s)."""
    cell = robot.cell_at(np.zeros(4))
    tables = (
        cell.tables if horizon is None else prediction_tables(cell.closed_loop, horizon=horizon)
    )
    static = LQGObstacle(robot, [], p=P, bound="ellipsoid", tables=tables, between_samples=True)
    x_hats = np.zeros((count, 4))
    x_hats[:, :2] = rng.uniform(-2, 2, (count, 2))
    x_hats[:, 2:] = rng.normal(0, 0.5, (count, 2))
    targets = x_hats[:, :2] + rng.uniform(-2, 2, (count, 2))
    balls = peer_balls(
        tables, x_hats, targets, np.full(count, 0.2), time=0.0, responsibilities=np.ones(count)
    )
    return BallGroup(static, balls, np.arange(count), p=P)


def _pair_chords(rng, group, m):
    """The robot's chords for ``m`` pairs (one target per pair): random walks through the
    balls' region, a fifth of them ending (the ∞ entry) exactly on their ball's ∞ entry while
    their chords stay 25 m away, so that the ∞ entry alone decides; half-chords and errors of
    up to 8 cm. Returns the chords and each pair's ball."""
    N = group.test.tables.num_times - 2
    start = rng.uniform(-3, 3, (2, 1, m))
    mid = start + np.cumsum(rng.normal(0, 0.06, (2, N + 1, m)), axis=1)
    half = rng.normal(0, 0.03, (2, N, m))
    err = rng.uniform(0, 0.08, (N, m))
    bb = rng.integers(0, group.size, m)
    ends = rng.choice(m, size=m // 5, replace=False)
    mid[:, :N, ends] += 25.0
    mid[:, N, ends] = group._mid_cm[:, N, bb[ends]]
    return (mid, half, err), bb


def _steps(test):
    return test._first_c_hi, test._first_cond, test._first_r_lo


@pytest.mark.parametrize("horizon", [None, 1.5])
@pytest.mark.parametrize("robot", sorted(ROBOTS))
def test_the_kernel_flags_as_the_numpy_first_pass(rng, robot, horizon):
    """Over 30 random groups of 100 pairs (each pair its own target): the pairs the kernel
    finds inside are those with a step whose ``d_E < c_hi``; its flagged steps of the other
    pairs are the numpy pass's flags, its undecided steps those the numpy pass sent to the
    exact distance; and after the exact distances and the refinement
    (``BallGroup._test_compiled``) every target's answer is the numpy test's
    (``BallGroup._test_pairs``). Flagged, undecided (skewed noise) and ∞-entry steps occur,
    and so do both answers. ``horizon`` 1.5 s: 45 chords instead of 128. (The last check runs
    every ball against every target: ``near_first_pass`` culls the pairs out of reach.)"""
    totals = dict(inside=0, free=0, flagged=0, undecided=0)
    for _ in range(30):
        group = _group(rng, ROBOTS[robot], int(rng.integers(1, 8)), horizon)
        test = group.test
        robot_chords, bb = _pair_chords(rng, group, 100)
        kk = np.arange(100)
        ball = (group._mid_cm, group._half_cm, group._chord)
        radius = test._arrays.radius[0]
        inside = np.zeros(100, dtype=bool)
        flagged, undecided = first_pass_pairs(
            robot_chords, ball, bb, kk, _steps(test), radius, inside
        )
        # The oracle's per-step quantities, from the numpy pass's own arithmetic.
        mid, half, err = robot_chords
        points = mid - group._mid_cm[:, :, bb]
        rel_half = half - group._half_cm[:, :, bb]
        rel_err = err + group._chord[:, bb]
        d_e = np.maximum(np.sqrt(np.einsum("djk,djk->jk", points, points)) - radius, 0.0)
        N = rel_half.shape[1]
        rho = np.zeros((N + 1, 100))
        rho[:N] = np.sqrt(np.einsum("djk,djk->jk", rel_half, rel_half)) + rel_err
        c_hi, cond, r_lo = (np.reshape(a, (-1, 1)) for a in _steps(test))
        np.testing.assert_array_equal(inside, (d_e < c_hi).any(axis=0))
        want_flag = (d_e < c_hi + rho) & ~inside[None]
        want_und = (d_e < cond * rho + r_lo) & ~(d_e < c_hi + rho) & ~inside[None]
        got_flag = np.zeros_like(want_flag)
        got_flag[flagged[1], flagged[0]] = True
        got_und = np.zeros_like(want_und)
        got_und[undecided[1], undecided[0]] = True
        np.testing.assert_array_equal(got_flag[:, ~inside], want_flag[:, ~inside])
        np.testing.assert_array_equal(got_und[:, ~inside], want_und[:, ~inside])
        # pair_steps gives the same chords back.
        pts, hv, length, e = pair_steps(robot_chords, ball, bb, kk, flagged)
        np.testing.assert_array_equal(pts, points[:, flagged[1], flagged[0]])
        np.testing.assert_array_equal(length + e, rho[flagged[1], flagged[0]])
        # The whole test of every (ball, target) pair, both ways: with the culling and the
        # compiled pass, and in numpy on all pairs.
        got = np.zeros(100, dtype=bool)
        group._test_compiled(robot_chords, got)
        want = np.zeros(100, dtype=bool)
        all_b, all_k = np.divmod(np.arange(group.size * 100), 100)
        group._test_pairs(mid, half, err, all_b, all_k, want)
        np.testing.assert_array_equal(got, want)
        totals["inside"] += int(want.sum())
        totals["free"] += int((~want).sum())
        totals["flagged"] += int(want_flag.sum())
        totals["undecided"] += int(want_und.sum())
    assert totals["inside"] > 300 and totals["free"] > 300 and totals["flagged"] > 30
    if robot == "skewed":
        assert totals["undecided"] > 50


def test_the_infinity_entry_decides_alone(rng):
    """A pair whose chords stay 25 m away but whose ∞ entry lies on its ball's is inside: the
    ∞ entry is tested, and its flag counts as inside."""
    group = _group(rng, ROBOTS["isotropic"], 3)
    robot_chords, _ = _pair_chords(rng, group, 1)
    mid = robot_chords[0]
    N = group.test.tables.num_times - 2
    mid[:, :N, 0] = 25.0 + mid[:, :N, 0]
    mid[:, N, 0] = group._mid_cm[:, N, 1]
    got = np.zeros(1, dtype=bool)
    group._test_compiled(robot_chords, got)
    assert got.tolist() == [True]
    mid[:, N, 0] += 25.0  # and free once the ∞ entry is away too
    got[:] = False
    group._test_compiled(robot_chords, got)
    assert got.tolist() == [False]


def test_a_target_found_inside_skips_its_other_pairs(rng):
    """Pairs of one target: once a pair finds it inside, the later pairs add no steps."""
    group = _group(rng, ROBOTS["isotropic"], 2)
    (mid, half, err), _ = _pair_chords(rng, group, 1)
    mid[:] = group._mid_cm[:, :, :1]  # on ball 0 at every step
    inside = np.zeros(1, dtype=bool)
    flagged, undecided = first_pass_pairs(
        (mid, half, err), (group._mid_cm, group._half_cm, group._chord), np.array([0, 1]),
        np.array([0, 0]), _steps(group.test), group.test._arrays.radius[0], inside,
    )  # fmt: skip
    assert inside.tolist() == [True]
    assert flagged.shape == (2, 0) and undecided.shape == (2, 0)
