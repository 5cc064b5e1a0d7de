"""Culling moving obstacles by reach (docs/method.md §9, "Culling by reach";
``core.moving.reach``).

Oracle: the same world with culling off (``culling=False``: every moving obstacle's test built
and run on every target, every primitive tested against every mean), whose answers the culled
world must give exactly: ``contains`` per target, ``furthest_free``, and the selected candidate
of ``select_target``. The worlds hold obstacles placed just inside and just outside the culling
bound (grazing: 1 mm either side), fast ones (up to 8 m/s), waypoint paths and tracks with a
large covariance; every culled obstacle's own unculled test leaves every target free.
"""

import numpy as np
import pytest

from lqgobs_drake import Box, Disc, LQGObstacle, PlanarRobot
from lqgobs_drake.core.moving.moving import MovingObstacle, extend_estimate
from lqgobs_drake.core.moving.moving_world import moving_world
from lqgobs_drake.core.selection.selection import BUILD_FEW, least_risk, select_target

P = 0.05
NOW = 0.4
#: m: how far inside or outside the culling bound a grazing obstacle is put.
GRAZE = 1e-3
#: The obstacles put at the bound, and on which side (−1 inside, +1 outside): a slow one, a
#: fast one, a waypoint path and two tracks.
GRAZING = ((0, -1), (1, 1), (2, -1), (18, -1), (19, 1))


@pytest.fixture(scope="module")
def planar():
    return PlanarRobot(radius=0.2)


def _random_obstacle(rng, center, kind):
    """A moving obstacle of ``kind`` whose pose at ``NOW`` is near ``center`` (2,)."""
    shape_at = Disc if rng.random() < 0.7 else None
    v = rng.uniform(-1.5, 1.5, size=2)
    if kind == "fast":
        v = rng.uniform(-8.0, 8.0, size=2)
    shape = (
        Disc(center - NOW * v, rng.uniform(0.1, 0.5))
        if shape_at
        else Box(center - NOW * v, rng.uniform(0.2, 1.0, size=2))
    )
    if kind == "waypoints":
        start = center - NOW * v
        wp = np.array([[0.0, *start], [1.0, *(start + v)], [2.5, *(start + v + 0.6 * v[::-1])]])
        shape = Disc(start, rng.uniform(0.1, 0.5))
        return MovingObstacle(shape, waypoints=wp)
    if kind == "tracked":
        a = rng.normal(size=(4, 4)) * 0.1
        cov = a @ a.T + np.diag([0.01, 0.01, 0.1, 0.1])  # ~0.3 m/s of velocity std and more
        return MovingObstacle(
            Disc(center - NOW * v, 0.25), velocity=v, covariance=cov, acceleration_noise=0.05
        )
    return MovingObstacle(shape, velocity=v)


def _grazing(obstacle, offset):
    """``obstacle`` translated by ``offset`` (2,) m (its motion with it)."""
    shape = obstacle.shape
    moved = (
        Disc(shape.center + offset, shape.radius)
        if isinstance(shape, Disc)
        else Box(shape.center + offset, shape.size, rotation=shape.rotation)
    )
    if obstacle.waypoints is not None:
        wp = obstacle.waypoints.copy()
        wp[:, 1:] += offset
        return MovingObstacle(moved, waypoints=wp)
    return MovingObstacle(
        moved,
        velocity=obstacle.velocity,
        covariance=obstacle.covariance,
        acceleration_noise=obstacle.acceleration_noise,
    )


def _world(planar, rng, bound):
    """Static boxes, a robot state, candidates along a line and 24 moving obstacles (6 of
    them tracked), five of them moved to graze the culling bound from inside and outside."""
    static = LQGObstacle(planar, [Box([3.0, 2.5], [1.0, 0.4]), Box([-2.0, -3.0], [0.6, 0.6])],
                         p=P, bound=bound)  # fmt: skip
    x_hat = np.array([0.0, 0.0, *rng.uniform(-1.0, 1.0, size=2)])
    heading = rng.uniform(0, 2 * np.pi)
    cands = np.outer(np.linspace(0.1, 4.0, 40), [np.cos(heading), np.sin(heading)])
    # The known ones first, the tracked ones last: the order of the world's tests.
    kinds = ["velocity", "fast", "waypoints"] * 6 + ["tracked"] * 6
    moving = [_random_obstacle(rng, rng.uniform(-16.0, 16.0, size=2), k) for k in kinds]
    # Grazing: push four obstacles along +x until their gap is the bound ∓ GRAZE.
    world = moving_world(static, moving, now=NOW, p=P)
    x_ext = extend_estimate(x_hat)
    for i, sign in GRAZING:
        gap, bnd = world.pending.gaps(x_ext, cands)
        # Put the primitive to the right of its relative means' box, at gap = bound ± GRAZE.
        pend = world.pending
        lo, hi = pend.relative_boxes(x_ext, cands)
        dy = 0.5 * (lo[i, 1] + hi[i, 1]) - 0.5 * (pend.prim_lo[i, 1] + pend.prim_hi[i, 1])
        dx = hi[i, 0] + bnd[i] + sign * GRAZE - pend.prim_lo[i, 0]
        moving[i] = _grazing(moving[i], np.array([dx, dy]))
        world = moving_world(static, moving, now=NOW, p=P)
    return static, moving, x_hat, cands


def _unculled(planar, static, moving):
    off = LQGObstacle(planar, static.workspace_obstacles, p=P, bound=static.bound, culling=False)
    return moving_world(off, moving, now=NOW, p=P)


@pytest.mark.parametrize("bound", ["ellipsoid", "halfspace"])
@pytest.mark.parametrize("seed", range(6))
def test_culling_by_reach_gives_the_unculled_answers(planar, bound, seed):
    rng = np.random.default_rng(seed)
    static, moving, x_hat, cands = _world(planar, rng, bound)
    culled = moving_world(static, moving, now=NOW, p=P)
    reference = _unculled(planar, static, moving)
    x_ext = extend_estimate(x_hat)
    near = culled.pending.near(x_ext, cands)
    gap, bnd = culled.pending.gaps(x_ext, cands)
    # The grazing ones sit where they were put, just inside or just outside.
    idx = [i for i, _ in GRAZING]
    sides = np.array([sign for _, sign in GRAZING])
    assert [i in near for i in idx] == (sides < 0).tolist()
    np.testing.assert_allclose(gap[idx] - bnd[idx], sides * GRAZE, atol=1e-6)
    assert 0 < near.size < len(moving)  # the worlds exercise both sides
    # Every culled obstacle's own test, unculled, leaves every target free.
    for i in sorted(set(range(len(moving))) - set(near.tolist())):
        test = reference.pending.test(i)
        assert not test.contains(x_ext, cands).any()
    # The same answers as the unculled world.
    np.testing.assert_array_equal(culled.contains(x_hat, cands), reference.contains(x_hat, cands))
    assert culled.furthest_free(x_hat, cands) == reference.furthest_free(x_hat, cands)
    last = cands[0]
    a = select_target(culled, cands, x_hat, last)
    b = select_target(reference, cands, x_hat, last)
    assert (a.index, a.blocked) == (b.index, b.blocked)
    np.testing.assert_array_equal(a.target, b.target)


@pytest.mark.parametrize("bound", ["ellipsoid", "halfspace"])
@pytest.mark.parametrize("seed", range(4))
def test_risks_culled_by_reach_are_the_unculled_ones(planar, bound, seed):
    # The risks build only the tests of the obstacles within the half-space reach of the
    # targets' relative means (``PendingTests.risk_near``); the others' risks are 0.0, so the
    # world's risks and lower risk bounds are the unculled world's to the bit (tolerance 0),
    # on all the candidates and on each alone (as the least-risk search asks).
    rng = np.random.default_rng(100 + seed)
    static, moving, x_hat, cands = _world(planar, rng, bound)
    culled = moving_world(static, moving, now=NOW, p=P)
    reference = _unculled(planar, static, moving)
    x_ext = extend_estimate(x_hat)
    assert culled.pending.risk_near(x_ext, cands).size < len(moving)
    for targets in (cands, cands[[3]], cands[[-1]]):
        np.testing.assert_array_equal(culled.risk(x_hat, targets), reference.risk(x_hat, targets))
        lower, _ = culled.risk_bounds(x_hat, targets, upper=False)
        want, _ = reference.risk_bounds(x_hat, targets, upper=False)
        np.testing.assert_array_equal(lower, want)
    assert culled.risk(x_hat, cands).max() > 0  # some risk is not 0


@pytest.mark.parametrize("bound", ["ellipsoid", "halfspace"])
@pytest.mark.parametrize("seed", range(4))
def test_least_risk_without_unbuilt_tests_is_the_exact_least(planar, bound, seed):
    # Oracle: every option's exact risk (each test built), plus a random offset, minimised
    # (ties to the first: the first options are repeated at the end). The search that
    # leaves unbuilt tests out as long as their bounded share cannot change the order must
    # pick the same option, and say the same about a threshold on either side of its risk.
    # Its intervals hold the exact risks (relative round-off allowance 1e-9).
    rng = np.random.default_rng(200 + seed)
    static, moving, x_hat, cands = _world(planar, rng, bound)
    options = np.vstack([cands[::2], cands[:3]])
    offset = rng.uniform(0.0, 0.02, options.shape[0])
    offset[-3:] = offset[:3]
    reference = moving_world(static, moving, now=NOW, p=P)
    exact = np.array(
        [reference.risk(x_hat, options[[j]])[1:, 0].max() for j in range(len(options))]
    )
    want = int(np.argmin(exact + offset))
    fresh = moving_world(static, moving, now=NOW, p=P)
    risk, slack = fresh.partial_risk(x_hat, options)
    assert not fresh.pending.built().any()  # partial_risk builds no test
    assert slack.max() > 0  # the unbuilt tests are bounded, not ignored
    assert fresh.unbuilt_near(x_hat, options) > BUILD_FEW  # the search bounds them
    full = reference.risk(x_hat, options)
    assert np.all(risk <= full * (1 + 1e-9))
    assert np.all(full <= (risk + slack) * (1 + 1e-9))
    least = exact[want] + offset[want]
    for below in (None, least * 0.5, least * 2.0 + 1e-12):
        world = moving_world(static, moving, now=NOW, p=P)
        index, under = least_risk(world, x_hat, options, offset, below=below)
        assert index == want
        assert under == (below is None or least < below)
    # Some tests built already (by a membership test): the same answer.
    world = moving_world(static, moving, now=NOW, p=P)
    world.contains(x_hat, cands)
    assert least_risk(world, x_hat, options, offset)[0] == want
