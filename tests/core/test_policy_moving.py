"""A moving world through ``SelectionPolicy``: the obstacles whose motion is predicted
(``World.moving``) are tested on relative tables beside the static primitives
(docs/method.md §9), and a motionless one chooses exactly what the same obstacle chooses as a
static primitive."""

from __future__ import annotations

import numpy as np
import pytest

from lqgobs_drake.core.geometry.shapes import Box, Disc
from lqgobs_drake.core.moving.moving import MovingObstacle
from lqgobs_drake.core.moving.moving_world import moving_world
from lqgobs_drake.core.selection.policy import SelectionPolicy, World
from lqgobs_drake.core.selection.selection import GuidingPath
from lqgobs_drake.robots.planar import PlanarRobot

ROBOT = PlanarRobot(radius=0.2)
PATH = GuidingPath([[0.0, 0.0], [8.0, 0.0]], 0.1)
WALL = Box(np.array([4.0, -1.6]), np.array([9.0, 0.3]))
#: At rest, moving east at 1 m/s: a fast start, so far targets are reached early.
X_HAT = np.array([0.0, 0.0, 1.0, 0.0])


@pytest.mark.parametrize("bound", ["ellipsoid", "halfspace"])
def test_motionless_moving_obstacle_chooses_as_the_static_one(bound):
    disc = Disc((3.0, 0.9), 0.35)
    policy = SelectionPolicy(ROBOT, PATH, p=0.01, bound=bound)
    static = policy(X_HAT, X_HAT[:2], World((WALL, disc)))
    moving = policy(
        X_HAT,
        X_HAT[:2],
        World((WALL,), moving=(MovingObstacle(disc, velocity=np.zeros(2)),), time=2.0),
    )
    if bound == "ellipsoid":
        # Known obstacles share the robot's ellipsoid: the same test, the same answer.
        assert moving.index == static.index and np.array_equal(moving.target, static.target)
    else:
        # The half-space bound charges the moving obstacle its own share of p: never further.
        assert 0 <= moving.index <= static.index


def test_a_crossing_disc_shortens_the_choice_and_it_is_free():
    """A disc crossing the path at 1.4 m/s from the north, 3 m ahead: seen as static (where it
    is now, 2.5 m north of the path) it blocks nothing and the furthest candidate is chosen;
    with its motion the choice stops short of its crossing, and is free of the moving world
    (the oracle: ``MovingWorldObstacle.contains`` on the chosen target and all beyond)."""
    now = 1.0
    disc = MovingObstacle(Disc((3.0, 2.5 + 1.4 * now), 0.35), velocity=(0.0, -1.4))
    at_now = Disc(disc.position(now), 0.35)
    policy = SelectionPolicy(ROBOT, PATH, p=0.01, bound="ellipsoid")
    blind = policy(X_HAT, X_HAT[:2], World((WALL, at_now)))
    seen = policy(X_HAT, X_HAT[:2], World((WALL,), moving=(disc,), time=now))
    assert blind.index == PATH.candidates.shape[0] - 1 or blind.target[0] > 3.5
    assert 0 <= seen.index < blind.index
    static = policy.obstacle(ROBOT.cell_at(X_HAT), World((WALL,)))
    world = moving_world(static, [disc], now=now)
    idx = policy.offered(X_HAT[:2])
    inside = world.contains(X_HAT, PATH.candidates[idx])
    chosen = int(np.flatnonzero(idx == seen.index)[0])
    assert not inside[chosen] and inside[chosen + 1 :].all()
    # The disc's own crossing point is among the targets it excludes.
    crossing = np.flatnonzero(np.abs(PATH.candidates[idx][:, 0] - 3.0) < 0.05)
    assert inside[crossing].all()
