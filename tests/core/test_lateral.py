"""Lateral candidates (``core.selection.lateral``; docs/method.md §9, "Stepping aside"): a robot
whose path ahead is covered by a peer steps to the agreed side, outside the LQG-Obstacle, and with
nothing moving (or nothing in the way) a policy with lateral candidates chooses exactly what
one without them chooses."""

from __future__ import annotations

import numpy as np
import pytest

from lqgobs_drake.core.geometry.shapes import Box
from lqgobs_drake.core.moving.moving import Broadcast, peer_balls, peer_obstacle
from lqgobs_drake.core.moving.moving_world import moving_world
from lqgobs_drake.core.obstacle.obstacle import LQGObstacle
from lqgobs_drake.core.selection.lateral import (
    DEFAULT_WIDTHS_IN_RADII,
    MAX_STATIONS,
    LateralOptions,
    lateral_candidates,
    right_normals,
    select_or_step_aside,
    step_aside,
    thin,
)
from lqgobs_drake.core.selection.policy import SelectionPolicy, World
from lqgobs_drake.core.selection.selection import GuidingPath, select_target
from lqgobs_drake.errors import LQGObsError
from lqgobs_drake.robots.planar import PlanarRobot

ROBOT = PlanarRobot(radius=0.2)
#: East along y = 0, candidates every 0.1 m.
PATH = GuidingPath([[0.0, 0.0], [8.0, 0.0]], 0.1)
#: Robot a at rest 0.5 m along its path; its peer b at rest on the path 2.5 m ahead of it.
X_A = np.array([0.5, 0.0, 0.0, 0.0])
X_B = np.array([3.0, 0.0, 0.0, 0.0])


def _blocking_peer(x_b=X_B, responsibility=0.25):
    """Peer b standing on a's path (its broadcast target is where it is), a taking the
    yielding share of the pair's budget."""
    tables = ROBOT.cell_at(x_b).tables
    broadcast = Broadcast(x_b, x_b[:2].copy(), tables, ROBOT.radius, time=0.0)
    return peer_obstacle(broadcast, responsibility=responsibility)


def test_a_blocked_robot_steps_right_and_outside_the_lqg_obstacle():
    """Path candidates only: the furthest free one is 1.2 m along (b's predicted presence
    covers the path beyond). With lateral candidates: a target to the right of travel
    (y < 0 for a robot heading east), at a station further along by more than ``min_gain``
    (0.2 m), offset by one of the default widths exactly (to 1e-12 m), and free of the moving
    world built independently by ``moving_world`` (the same test the path candidates pass)."""
    peer = _blocking_peer()
    world = World((), moving=(peer,), time=0.0)
    plain = SelectionPolicy(ROBOT, PATH, p=0.01, bound="ellipsoid")
    aside = plain.with_lateral(LateralOptions())
    on_path = plain(X_A, X_A[:2], world)
    chosen = aside(X_A, X_A[:2], world)
    assert on_path.lateral == 0.0 and not on_path.blocked
    assert PATH.arc_length[on_path.index] == pytest.approx(1.2, abs=1e-9)
    assert chosen.lateral > 0 and not chosen.blocked
    assert chosen.target[1] < 0  # the right of travel
    station = PATH.candidates[chosen.index]
    np.testing.assert_allclose(chosen.target, station + [0.0, -chosen.lateral], atol=1e-12)
    defaults = ROBOT.radius * np.array(DEFAULT_WIDTHS_IN_RADII)
    assert np.min(np.abs(defaults - chosen.lateral)) < 1e-12
    assert PATH.arc_length[chosen.index] >= PATH.arc_length[on_path.index] + 0.2 - 1e-9
    oracle = moving_world(plain.obstacle(ROBOT.cell_at(X_A), world), [peer], now=0.0, p=0.01)
    assert not oracle.contains(X_A, chosen.target[None])[0]
    # Every lateral candidate offered further along than the one chosen (the stations beyond
    # the path's choice, thinned to MAX_STATIONS) is inside the moving world.
    widths = LateralOptions().resolved_widths(ROBOT.radius)
    arc = PATH.arc_length
    offered = thin(np.flatnonzero(arc > arc[on_path.index]), MAX_STATIONS)
    beyond, _, _ = lateral_candidates(PATH, offered[arc[offered] > arc[chosen.index]], widths)
    assert beyond.shape[0] > 0 and oracle.contains(X_A, beyond).all()
    # The mirror image: the left side gives the mirrored target (the problem is symmetric in
    # y), to 1e-12 m.
    left = plain.with_lateral(LateralOptions(side=-1))(X_A, X_A[:2], world)
    np.testing.assert_allclose(left.target, chosen.target * [1.0, -1.0], atol=1e-12)


def test_lateral_candidates_change_nothing_without_a_hindrance():
    """A static world (no moving obstacle), and a peer far off the path (b 3 m north of the
    path's end, at rest: the path's own choice is as far as without it): the policy with
    lateral candidates gives the very same selection as the one without, bit for bit."""
    wall = Box(np.array([4.0, -1.6]), np.array([9.0, 0.3]))
    plain = SelectionPolicy(ROBOT, PATH, p=0.01, bound="ellipsoid")
    aside = plain.with_lateral(LateralOptions())
    far = _blocking_peer(np.array([8.0, 3.0, 0.0, 0.0]))
    for world in (World((wall,)), World((), moving=(far,), time=0.0)):
        a, b = plain(X_A, X_A[:2], world), aside(X_A, X_A[:2], world)
        assert a.index == b.index and np.array_equal(a.target, b.target)
        assert b.lateral == 0.0 and a.blocked == b.blocked


def test_tangents_and_right_normals():
    """A path east, a repeated point, then north: the tangent at each candidate is its
    segment's (the zero-length one takes the one before it); right of east is south, right
    of north is east; in 3-D a vertical tangent has no right (zero)."""
    path = GuidingPath([[0.0, 0.0], [1.0, 0.0], [1.0, 0.0], [1.0, 2.0]], 0.5)
    east = path.arc_length < 1.0 - 1e-9
    np.testing.assert_array_equal(path.tangents[east], np.tile([1.0, 0.0], (east.sum(), 1)))
    np.testing.assert_array_equal(path.tangents[~east], np.tile([0.0, 1.0], ((~east).sum(), 1)))
    normals = right_normals(np.array([[1.0, 0.0], [0.0, 1.0]]))
    np.testing.assert_array_equal(normals, [[0.0, -1.0], [1.0, 0.0]])
    normals3 = right_normals(np.array([[0.0, 0.0, 1.0], [0.6, 0.0, 0.8]]))
    np.testing.assert_array_equal(normals3, [[0.0, 0.0, 0.0], [0.0, -1.0, 0.0]])


def test_thin_keeps_the_last_and_the_count():
    idx = np.arange(10, 110)
    kept = thin(idx, 24)
    assert kept.size == 24 and kept[-1] == 109 and kept[0] == 10
    assert np.all(np.diff(kept) > 0)
    np.testing.assert_array_equal(thin(idx[:5], 24), idx[:5])


def test_lateral_candidates_order_by_station_then_least_width_last():
    targets, station, width = lateral_candidates(PATH, np.array([3, 5]), np.array([0.4, 0.8]))
    np.testing.assert_array_equal(station, [3, 3, 5, 5])
    np.testing.assert_array_equal(width, [0.8, 0.4, 0.8, 0.4])
    np.testing.assert_allclose(targets, [[0.3, -0.8], [0.3, -0.4], [0.5, -0.8], [0.5, -0.4]])


@pytest.mark.parametrize(
    "kwargs", [{"side": 0}, {"widths": ()}, {"widths": (0.3, -1.0)}, {"min_gain": -0.1}]
)
def test_lateral_options_are_validated(kwargs):
    with pytest.raises(LQGObsError):
        LateralOptions(**kwargs)


def test_policy_refuses_other_lateral_values():
    with pytest.raises(LQGObsError, match="LateralOptions"):
        SelectionPolicy(ROBOT, PATH, p=0.01, bound="ellipsoid", lateral=0.5)


def _two_steps(obstacle, static, x, path, offered, here, held, options, radius):
    """The cycle as ``select_target`` then ``step_aside`` give it (the oracle):
    ``(target, index, blocked, fallback, lateral)``."""
    sel = select_target(obstacle, path.candidates[offered], x, held)
    index = int(offered[sel.index]) if sel.index >= 0 else -1
    aside = step_aside(obstacle, static, x, path, offered, index, here, options, radius=radius)
    if aside is None:
        return sel.target, index, sel.blocked, sel.fallback, 0.0
    return aside[0], aside[1], False, "", aside[2]


@pytest.mark.parametrize("offered_count", [12, 80])
def test_the_batched_cycle_chooses_as_the_two_steps(rng, offered_count):
    """``select_or_step_aside`` against ``select_target`` then ``step_aside`` on 150 random
    crowded cycles (4-12 peers round a robot on or beside its path, a random held target):
    the same target, index, blocked flag, fallback and lateral offset, bit for bit.
    ``offered_count`` path candidates are offered (fewer than the first chunk, or more, with
    peers at rest on its far end: a free candidate before a blocked end). Every kind of
    outcome occurs: a path candidate, a lateral one, and each fallback."""
    tables = ROBOT.cell_at(np.zeros(4)).tables
    static = LQGObstacle(ROBOT, [], p=0.01, bound="ellipsoid", tables=tables)
    kinds = set()
    for _ in range(150):
        # A third of the cycles offer no lateral candidate (a gain no step can make).
        options = LateralOptions(min_gain=100.0 if rng.random() < 1 / 3 else None)
        count = int(rng.integers(4, 13))
        x = np.array([rng.uniform(0.5, 2.0), rng.normal(0, 0.1), *rng.normal(0, 0.3, 2)])
        peers = np.zeros((count, 4))
        peers[:, :2] = x[:2] + rng.uniform(-2.5, 2.5, (count, 2))
        peers[:, 2:] = rng.normal(0, 0.5, (count, 2))
        aims = peers[:, :2] + rng.uniform(-2, 2, (count, 2))
        first = int(np.searchsorted(PATH.arc_length, x[0] - 0.3))
        offered = np.arange(first, min(first + offered_count, PATH.candidates.shape[0]))
        scene = int(rng.integers(0, 3))
        if scene == 1:  # four peers at rest on the path by a robot beside it, at rest: a
            # blocked path with the stop point often free
            x[1:] = [2.5, 0.0, 0.0]
            peers[:4] = 0.0
            peers[:4, 0] = x[0] + np.array([-0.3, 0.2, 0.7, 1.2])
        elif scene == 2:  # four at rest on the far end of the offered stretch: when more
            # than the first chunk is offered, a free candidate before a blocked end
            peers[:4] = 0.0
            peers[:4, :2] = PATH.candidates[
                offered[[-28, -20, -12, -4]] if offered.size > 28 else offered[-4:]
            ]
        if scene:
            aims[:4] = peers[:4, :2]
        balls = peer_balls(
            tables, peers, aims, np.full(count, 0.2), time=0.0,
            responsibilities=rng.choice([0.25, 0.75], count),
        )  # fmt: skip
        world = moving_world(static, [balls], now=0.0, p=0.01)
        here = int(offered[np.argmin(np.linalg.norm(PATH.candidates[offered] - x[:2], axis=1))])
        # The held target: near the robot (often free), on a peer (inside) or anywhere.
        held = [x[:2] + rng.normal(0, 0.05, 2), peers[0, :2], x[:2] + rng.uniform(-1, 1, 2)]
        held = held[int(rng.integers(0, 3))]
        want = _two_steps(world, static, x, PATH, offered, here, held, options, ROBOT.radius)
        got = select_or_step_aside(
            world, static, x, PATH, offered, here, held, options, radius=ROBOT.radius
        )
        assert np.array_equal(got.target, want[0])
        assert (got.index, got.blocked, got.fallback, got.lateral) == want[1:]
        kinds.add("lateral" if want[4] else (want[3] or "path"))
    assert kinds == {"path", "lateral", "last_target", "stop", "least_risk"}, kinds
