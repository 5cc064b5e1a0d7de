"""The blocked-cycle fallbacks of ``select_target`` (docs/method.md §5): a free held target,
then a free stop point, else the target of least risk among the options it weighs
(``fallback_options``: the held target, the stop point and the path candidates nearest to
it), checked against an exhaustive evaluation of ``LQGObstacle.risk`` over those options."""

from __future__ import annotations

import numpy as np
import pytest

from lqgobs_drake.core.geometry.shapes import Box, Disc
from lqgobs_drake.core.obstacle.obstacle import LQGObstacle
from lqgobs_drake.core.selection.selection import (
    FALLBACK_CANDIDATES,
    GuidingPath,
    fallback_options,
    fallback_risk,
    select_target,
)
from lqgobs_drake.robots.planar import PlanarRobot

ROBOT = PlanarRobot(radius=0.2)
#: A wall whose face is 0.5 m north of the robot (0.3 m once grown by the radius).
WALL = Box(np.array([0.0, 1.5]), np.array([8.0, 2.0]))
FAR = Disc((5.0, -3.0), 0.3)  # far from every mean: culled, must not change the answer
#: Moving north at 0.3 m/s, towards the wall.
X_HAT = np.array([0.0, 0.0, 0.0, 0.3])
HELD = np.array([0.5, 0.3])


def exhaustive_risk(obstacle, x_hat, options):
    """Every option's ``risk`` over every primitive (no culling): (J, k)."""
    return obstacle.risk(x_hat, options)


def test_robot_next_to_a_wall_aims_away_from_it():
    obstacle = LQGObstacle(ROBOT, [WALL, FAR], p=0.01)
    path = GuidingPath([[-1.0, 0.3], [1.0, 0.3], [1.0, -1.0]], 0.1)
    options = np.vstack([HELD, X_HAT[:2], path.candidates])
    # The case: every option is inside (the present ellipsoid nearly touches the wall).
    assert obstacle.contains(X_HAT, options).all()
    sel = select_target(obstacle, path, X_HAT, HELD)
    assert sel.blocked and sel.fallback == "least_risk" and sel.index == -1
    assert sel.target[1] < X_HAT[1]  # on the far side from the wall
    # Oracle: the exhaustive risk (every primitive, every time), maximised over t_j, j >= 1.
    # Exact equality up to 1e-12 relative: the same distances, computed on fewer primitives.
    risk = exhaustive_risk(obstacle, X_HAT, options)
    late = risk[1:].max(axis=0)
    chosen = int(np.flatnonzero(np.all(options == sel.target, axis=1))[0])
    assert late[chosen] == pytest.approx(late.min(), rel=1e-12, abs=0)
    # fallback_risk is exact where it must be (the chosen target) and a lower bound elsewhere
    # that already exceeds the least risk.
    fast = fallback_risk(obstacle, X_HAT, options)
    assert fast[chosen] == pytest.approx(late[chosen], rel=1e-12, abs=0)
    assert np.all(fast <= late * (1 + 1e-12)) and np.all(fast >= late.min() * (1 - 1e-12))
    # It is also a least-risk choice for the maximum over every time, t = 0 included.
    full = risk.max(axis=0)
    assert full[chosen] <= full.min() * (1 + 1e-12)
    # The held target and the stop point were riskier: the old fallback (hold) is not chosen.
    assert late[0] > late[chosen] and late[1] > late[chosen]


def test_free_held_target_and_stop_point_keep_their_priority():
    obstacle = LQGObstacle(ROBOT, [WALL], p=0.01)
    # Every candidate lies in the wall's shadow; the held target is free: it is kept.
    path = GuidingPath([[0.0, 0.45], [1.0, 0.45]], 0.1)
    x_hat = np.array([0.0, -0.8, 0.0, 0.0])
    held = np.array([0.0, -0.8])
    assert obstacle.contains(x_hat, path.candidates).all()
    sel = select_target(obstacle, path, x_hat, held)
    assert sel.fallback == "last_target"
    np.testing.assert_array_equal(sel.target, held)
    # Held target inside, the stop point free: stop.
    sel = select_target(obstacle, path, x_hat, [0.5, 0.45])
    assert sel.fallback == "stop"
    np.testing.assert_allclose(sel.target, x_hat[:2])


@pytest.mark.parametrize("bound", ["ellipsoid", "halfspace"])
def test_least_risk_matches_an_exhaustive_search(bound):
    """Seeded random blocked cases among several primitives: the choice has the least risk of
    the exhaustive evaluation (1e-12 relative: the same distances on fewer primitives)."""
    rng = np.random.default_rng(7)
    checked = 0
    for _ in range(40):
        prims = [WALL, FAR] + [
            Disc(rng.uniform([-1.5, -1.5], [1.5, 0.2]), rng.uniform(0.05, 0.2)) for _ in range(3)
        ]
        obstacle = LQGObstacle(ROBOT, prims, p=0.01, bound=bound)
        x_hat = np.concatenate([rng.uniform([-0.3, -0.05], [0.3, 0.05]), [0.0, 0.3]])
        path = GuidingPath(rng.uniform([-1.5, -1.5], [1.5, 0.3], size=(3, 2)), 0.2)
        held = rng.uniform([-1, -1], [1, 0.3])
        sel = select_target(obstacle, path, x_hat, held)
        if sel.fallback != "least_risk":
            continue
        checked += 1
        options = fallback_options(path.candidates, held, x_hat[:2])
        late = exhaustive_risk(obstacle, x_hat, options)[1:].max(axis=0)
        chosen = int(np.flatnonzero(np.all(options == sel.target, axis=1))[0])
        assert late[chosen] <= late.min() * (1 + 1e-12)
    assert checked >= 5  # the seeded cases reach the fallback often enough to mean something


def test_least_risk_weighs_a_bounded_set_near_the_robot():
    """On a long path the fallback weighs only the held target, the stop point and
    ``FALLBACK_CANDIDATES`` candidates (half of them the nearest to the stop point, the rest
    spread along the path), and picks the least risk among them."""
    obstacle = LQGObstacle(ROBOT, [WALL, FAR], p=0.01)
    far_leg = np.column_stack([np.linspace(1.0, 40.0, 50), np.full(50, 0.35)])
    path = GuidingPath(np.vstack([[[-1.0, 0.3], [1.0, 0.3]], far_leg, [[40.0, -1.0]]]), 0.1)
    assert path.candidates.shape[0] > 10 * FALLBACK_CANDIDATES
    here = X_HAT[:2]
    options = fallback_options(path.candidates, HELD, here)
    assert options.shape == (2 + FALLBACK_CANDIDATES, 2)
    np.testing.assert_array_equal(options[:2], [HELD, here])
    # The nearest candidates and the first and last, in their order along the path.
    dist = np.linalg.norm(path.candidates - here, axis=1)
    nearest = np.argsort(dist, kind="stable")[: FALLBACK_CANDIDATES // 2]
    index = [int(np.flatnonzero(np.all(path.candidates == o, axis=1))[0]) for o in options[2:]]
    assert index == sorted(index) and set(nearest) <= set(index)
    assert index[0] == 0 and index[-1] == path.candidates.shape[0] - 1
    # Blocked, with a way out south at the end of the path: it is weighed and chosen.
    cands = np.vstack([path.candidates[:60], [[0.3, -1.0], [0.6, -1.0]]])
    assert obstacle.contains(X_HAT, cands).all()
    sel = select_target(obstacle, cands, X_HAT, HELD)
    assert sel.fallback == "least_risk" and sel.target[1] < X_HAT[1]  # away from the wall
    weighed = fallback_options(cands, HELD, here)
    late = exhaustive_risk(obstacle, X_HAT, weighed)[1:].max(axis=0)
    chosen = int(np.flatnonzero(np.all(weighed == sel.target, axis=1))[0])
    assert late[chosen] <= late.min() * (1 + 1e-12)
    # A short path keeps every candidate.
    short = fallback_options(path.candidates[:5], HELD, here)
    np.testing.assert_array_equal(short[2:], path.candidates[:5])


@pytest.mark.parametrize("bound", ["ellipsoid", "halfspace"])
def test_risk_bounds_bracket_the_risk(bound, rng):
    """``risk_bounds`` (the Euclidean bracket, far primitives left out) holds ``risk`` (exact
    distances to every primitive) between them at every time and target, on random worlds;
    the gap closes far from the primitives (both 0.0 there)."""
    for _ in range(4):
        world = [
            Box(rng.uniform(-3, 3, 2), rng.uniform(0.2, 1.5, 2), yaw=rng.uniform(0, 3))
            for _ in range(3)
        ] + [Disc(rng.uniform(-3, 3, 2), rng.uniform(0.1, 0.6)) for _ in range(3)]
        world.append(Disc((40.0, 40.0), 0.5))  # beyond the half-space reach of every mean
        obstacle = LQGObstacle(ROBOT, world, p=0.01, bound=bound)
        x_hat = np.concatenate([rng.uniform(-1, 1, 2), rng.uniform(-0.5, 0.5, 2)])
        targets = rng.uniform(-4, 4, (60, 2))
        risk = obstacle.risk(x_hat, targets)
        lower, upper = obstacle.risk_bounds(x_hat, targets)
        assert np.all(lower <= risk * (1 + 1e-12)) and np.all(risk <= upper * (1 + 1e-12))
        assert (upper > lower).any() and (risk > 0.01).any()


@pytest.mark.parametrize("bound", ["ellipsoid", "halfspace"])
def test_moving_world_risk_bounds_bracket_the_risk(bound, rng):
    """``MovingWorld.risk_bounds`` (every obstacle's Euclidean bracket, the moving ones on
    their relative tables) holds the world's ``risk`` between them at every time and target,
    with known and uncertain (peer-like) moving discs."""
    from lqgobs_drake.core.moving.moving import MovingObstacle, ObstaclePrediction
    from lqgobs_drake.core.moving.moving_world import moving_world

    static = LQGObstacle(ROBOT, [WALL], p=0.01, bound=bound)
    times = static.tables.times
    for _ in range(4):
        walker = MovingObstacle(
            Disc(rng.uniform([-1.5, -1.5], [1.5, -0.5]), 0.3), velocity=rng.uniform(-1, 1, 2)
        )
        J, N = times.size, times.size - 2
        cov = np.eye(2)[None] * np.linspace(0.01, 0.2, J)[:, None, None]
        peer = MovingObstacle(
            Disc(rng.uniform([-2, 0.6], [2, 1.5]), 0.2),
            predicted=ObstaclePrediction(
                times=times,
                displacement=np.outer(np.minimum(times, 5.0), rng.uniform(-0.5, 0.5, 2)),
                covariance=cov,
                chord=np.zeros(N),
                covariance_bound=cov[1 : N + 1],
            ),
            budget_weight=0.5,
        )
        world = moving_world(static, [walker, peer], now=0.0, p=0.01)
        x_hat = np.concatenate([rng.uniform([-0.5, -0.3], [0.5, 0.1]), rng.uniform(-0.3, 0.3, 2)])
        targets = rng.uniform([-3, -2], [3, 0.4], (40, 2))
        risk = world.risk(x_hat, targets)
        lower, upper = world.risk_bounds(x_hat, targets)
        assert np.all(lower <= risk * (1 + 1e-12)) and np.all(risk <= upper * (1 + 1e-12))
        assert (upper > lower).any() and (risk > 0.01).any()


def _asking(method: str, call, *args):
    """``call(*args)``'s result and the ``LQGObstacle``s that ran their own ``method`` in it."""
    own, asked = getattr(LQGObstacle, method), []
    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(LQGObstacle, method, lambda o, *a: asked.append(o) or own(o, *a))
        return call(*args), asked


@pytest.mark.parametrize("bound", ["ellipsoid", "halfspace"])
def test_moving_world_risks_and_bounds_of_many_balls_are_each_balls_own(bound, rng):
    """The moving balls' bounds and exact risks, each computed in one pass over all of them,
    are every ball's own ``LQGObstacle.risk_bounds`` and ``risk`` bit for bit: near and far
    (beyond the half-space reach, left out there as 0.0) peer-like discs, a known walker, and
    a moving box (its own path)."""
    from lqgobs_drake.core.moving.moving import MovingObstacle, ObstaclePrediction
    from lqgobs_drake.core.moving.moving_world import moving_world

    static = LQGObstacle(ROBOT, [WALL], p=0.01, bound=bound)
    times = static.tables.times
    J, N = times.size, times.size - 2
    for _ in range(3):
        cov = np.eye(2)[None] * np.linspace(0.01, 0.2, J)[:, None, None]
        peers = [
            MovingObstacle(
                Disc(center, rng.uniform(0.1, 0.3)),
                predicted=ObstaclePrediction(
                    times=times,
                    displacement=np.outer(np.minimum(times, 5.0), rng.uniform(-0.5, 0.5, 2)),
                    covariance=cov * rng.uniform(0.5, 2.0),
                    chord=np.zeros(N),
                    covariance_bound=cov[1 : N + 1],
                ),
                budget_weight=0.5,
            )
            for center in [*rng.uniform(-2, 2, (4, 2)), (60.0, -60.0)]
        ]
        walker = MovingObstacle(Disc(rng.uniform(-1.5, 1.5, 2), 0.3), velocity=(0.5, 0.0))
        crate = MovingObstacle(Box(rng.uniform(-2, 2, 2), (0.4, 0.3)), velocity=(0.0, 0.4))
        world = moving_world(static, [walker, crate, *peers], now=0.0, p=0.01)
        x_hat = np.concatenate([rng.uniform(-0.5, 0.5, 2), rng.uniform(-0.3, 0.3, 2)])
        targets = rng.uniform([-3, -2], [3, 0.4], (30, 2))
        x_ext = np.append(x_hat, 1.0)
        batched, asked = _asking("risk_bounds", world._moving_risk_bounds, x_ext, targets)
        assert asked == [world.moving[1]]  # only the box asks for its own: the balls are batched
        assert len(batched) == len(world.moving) == 7
        for (lower, upper), obs in zip(batched, world.moving, strict=True):
            own_lower, own_upper = obs.risk_bounds(x_ext, targets)
            np.testing.assert_array_equal(lower, own_lower)
            np.testing.assert_array_equal(upper, own_upper)
        far = world.moving[-1]  # the disc at (60, -60): left out by its own bounds
        assert not np.any(batched[-1][1]) and far.risk_bounds(x_ext, targets)[1].max() == 0.0
        assert any(np.any(lo > 0) for lo, _ in batched)  # some are near enough to count
        risks, asked = _asking("risk", world._moving_risks, x_ext, targets)
        assert asked == [world.moving[1]]  # again only the box computes its own
        for risk, obs in zip(risks, world.moving, strict=True):
            np.testing.assert_array_equal(risk, obs.risk(x_ext, targets))
        assert not np.any(risks[-1]) and any(np.any(r > 0) for r in risks[2:-1])


def test_moving_world_least_risk_is_the_exhaustive_one(rng):
    """In a world of moving obstacles the least-risk fallback searches by branch and bound on
    ``MovingWorld.risk_bounds``: its choice is the exhaustive ``risk``'s least maximum over
    t_j, j >= 1 (to 1e-12 relative: the same distances, computed target by target), its
    value there is exact, and everywhere else a lower bound at least that least."""
    from lqgobs_drake.core.moving.moving import MovingObstacle
    from lqgobs_drake.core.moving.moving_world import moving_world

    static = LQGObstacle(ROBOT, [WALL], p=0.01)
    checked = 0
    for _ in range(6):
        walker = MovingObstacle(
            Disc(rng.uniform([-1.5, -1.5], [1.5, -0.5]), 0.3), velocity=rng.uniform(-1, 1, 2)
        )
        world = moving_world(static, [walker], now=0.0, p=0.01)
        x_hat = np.concatenate([rng.uniform([-0.5, -0.3], [0.5, 0.1]), rng.uniform(-0.3, 0.3, 2)])
        options = np.vstack([x_hat[:2], rng.uniform([-3, -2], [3, 0.4], (30, 2))])
        late = world.risk(x_hat, options)[1:].max(axis=0)
        exact_calls = []
        risk = world.risk
        world.risk = lambda x, t, risk=risk, log=exact_calls: log.append(len(t)) or risk(x, t)
        fast = fallback_risk(world, x_hat, options)
        best = int(np.argmin(fast))
        assert late[best] == pytest.approx(late.min(), rel=1e-12, abs=0)
        assert fast[best] == pytest.approx(late[best], rel=1e-12, abs=0)
        assert np.all(fast <= late * (1 + 1e-12)) and np.all(fast >= late.min() * (1 - 1e-12))
        assert set(exact_calls) == {1}  # target by target
        checked += len(options) - len(exact_calls)  # targets never computed exactly
    assert checked > 0  # the search did skip some
