"""Giving way at the goal (``core.selection.yielding``; docs/method.md §9, "Giving way at the
goal"): the share switch keeps every pair's shares within 1 over staggered updates, the ring
round a goal leaves out the other robots' goals and paths, and a robot holding its goal takes
the goal when it is free, else the nearest free ring target, outside the LQG-Obstacle."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from lqgobs_drake.core.moving.moving import Broadcast, peer_obstacle
from lqgobs_drake.core.moving.moving_world import moving_world
from lqgobs_drake.core.selection.lateral import DEFAULT_WIDTHS_IN_RADII
from lqgobs_drake.core.selection.policy import SelectionPolicy, World
from lqgobs_drake.core.selection.selection import GuidingPath, Selection
from lqgobs_drake.core.selection.yielding import (
    RING_ANGLES_DEG,
    GoalYielding,
    clear_way_targets,
    goal_yielding,
    holds_goal,
    pair_share_now,
    polyline_distance,
    select_at_goal,
    share_for,
    yield_targets,
)
from lqgobs_drake.errors import LQGObsError
from lqgobs_drake.robots.planar import PlanarRobot

ROBOT = PlanarRobot(radius=0.2)
#: East along y = 0 to the goal (8, 0), candidates every 0.1 m.
PATH = GuidingPath([[0.0, 0.0], [8.0, 0.0]], 0.1)
X_GOAL = np.array([8.0, 0.0, 0.0, 0.0])
YIELD = 0.25


def _in_force_after(order, flags, rule):
    """Replay staggered updates: ``order`` the robot (0 or 1) updating at each step, ``flags``
    [robot][its k-th update] its holding flag then; robot 0 is the earlier of the pair (fixed
    share 1 − YIELD). Returns the pair's shares in force after each update (the share each
    robot certified its target at, until its next update)."""
    base = (1.0 - YIELD, YIELD)
    shares = list(base)  # before any update: both flags 0, the fixed split
    broadcast = [False, False]
    count = [0, 0]
    out = []
    for robot in order:
        now = flags[robot][count[robot]]
        count[robot] += 1
        peer = broadcast[1 - robot]
        shares[robot] = rule(base[robot], broadcast[robot], now, peer)
        broadcast[robot] = now
        out.append(tuple(shares))
    return out


def _switch(base, before, now, peer):
    return pair_share_now(base, before, now, peer, YIELD)


def _naive(base, before, now, peer):
    return share_for(base, now, peer, YIELD)


def test_share_switch_keeps_every_pair_within_its_budget_over_staggered_updates():
    """Every flag history of 5 updates per robot (1,024 pairs of histories), both update orders:
    after each update the two shares in force add up to at most 1 (exactly: they are sums of
    0.25 and 0.75, no rounding). The naive rule (each robot's share from its new flag at once)
    exceeds 1 for some history, so the check can fail: the delay is what keeps the bound."""
    histories = list(itertools.product([False, True], repeat=5))
    worst, naive_worst = 0.0, 0.0
    for first in (0, 1):
        order = [first, 1 - first] * 5
        for fa, fb in itertools.product(histories, histories):
            for a, b in _in_force_after(order, (fa, fb), _switch):
                worst = max(worst, a + b)
            for a, b in _in_force_after(order, (fa, fb), _naive):
                naive_worst = max(naive_worst, a + b)
    assert worst <= 1.0
    assert naive_worst == 1.5


def test_share_switch_gives_way_once_both_have_seen_the_flag():
    """The earlier robot (3/4) arrives: at its update it lowers its share to 1/4 at once; the
    later one, at its next update, sees the flag and raises its share to 3/4; a robot that
    stops holding raises its share one update later than it lowers the other's."""
    flags = ([True, True, False, False], [False] * 4)
    steps = _in_force_after([0, 1] * 4, flags, _switch)
    assert steps == [
        (0.25, 0.25),  # robot 0 holds: lowered at once
        (0.25, 0.75),  # robot 1 has seen it: raised
        (0.25, 0.75),
        (0.25, 0.75),
        (0.25, 0.75),  # robot 0 stops holding: stays low for this update (the lesser)
        (0.25, 0.25),  # robot 1 sees it and lowers at once
        (0.75, 0.25),  # robot 0 raises one update after its change
        (0.75, 0.25),
    ]


def test_holds_goal_arrives_within_the_arrive_radius_and_keeps_within_the_keep_radius():
    rule = goal_yielding(PATH, ROBOT.radius)
    assert rule.arrive_radius == pytest.approx(2 * 0.2)
    assert rule.keep_radius == pytest.approx(16 * 0.2 + 2 * 0.2)
    near, aside, far = [7.7, 0.0], [8.0, -3.5], [8.0, -3.7]
    assert holds_goal(near, False, rule) and holds_goal(near, True, rule)
    assert not holds_goal(aside, False, rule) and holds_goal(aside, True, rule)
    assert not holds_goal(far, True, rule)


def test_ring_is_ordered_by_offset_then_the_side_rule_and_starts_to_the_right():
    """The ring of a path heading east: least offset first; at one offset the right of travel
    (−y) first, then by the angle from it, counter-clockwise (towards travel: +45° is
    forward-right) before clockwise, the left last; every target exactly its offset from the
    goal (to 1e-12 m)."""
    widths = np.array([0.8, 0.4])
    targets, offsets = yield_targets([8.0, 0.0], [1.0, 0.0], widths)
    assert offsets.tolist() == [0.4] * 8 + [0.8] * 8
    np.testing.assert_allclose(np.linalg.norm(targets - [8.0, 0.0], axis=1), offsets, atol=1e-12)
    np.testing.assert_allclose(targets[0], [8.0, -0.4], atol=1e-12)
    h = 0.4 / np.sqrt(2.0)
    np.testing.assert_allclose(targets[1], [8.0 + h, -h], atol=1e-12)  # +45°: forward-right
    np.testing.assert_allclose(targets[2], [8.0 - h, -h], atol=1e-12)  # −45°: back-right
    np.testing.assert_allclose(targets[3], [8.4, 0.0], atol=1e-12)  # +90°: ahead
    np.testing.assert_allclose(targets[4], [7.6, 0.0], atol=1e-12)  # −90°: back along the path
    np.testing.assert_allclose(targets[7], [8.0, 0.4], atol=1e-12)  # 180°: the left
    assert len(RING_ANGLES_DEG) == 8


def test_ring_leaves_out_other_goals_and_paths():
    """Another robot's goal 0.8 m to the right of a's goal, a third robot's path crossing
    north–south 1.2 m ahead of it: every ring target kept lies beyond the clearance (0.6 m)
    from both, and the ones left out are exactly those within it (brute force over the full
    ring, the distance to the segment by dense sampling, which agrees with
    ``polyline_distance`` to 1e-3 m); the order (least offset first) is kept."""
    goal_b = np.array([8.0, -0.8])
    path_c = np.array([[9.2, -5.0], [9.2, 5.0]])
    full = goal_yielding(PATH, ROBOT.radius)
    goals_only = goal_yielding(PATH, ROBOT.radius, other_goals=[goal_b], clearances=[0.6])
    both = goal_yielding(
        PATH,
        ROBOT.radius,
        other_goals=[goal_b, [20.0, 20.0]],
        clearances=[0.6, 0.6],
        other_paths=[np.array([[20.0, 15.0], [20.0, 20.0]]), path_c],
    )
    dense = np.linspace(path_c[0], path_c[1], 20001)
    d_goal = np.linalg.norm(full.targets - goal_b, axis=1)
    d_path = np.min(np.linalg.norm(full.targets[:, None] - dense[None], axis=2), axis=1)
    np.testing.assert_allclose(polyline_distance(full.targets, path_c), d_path, atol=1e-3)
    np.testing.assert_array_equal(goals_only.targets, full.targets[d_goal > 0.6])
    np.testing.assert_array_equal(both.targets, full.targets[(d_goal > 0.6) & (d_path > 0.6)])
    assert full.targets.shape[0] > goals_only.targets.shape[0] > both.targets.shape[0] > 0
    assert np.all(np.diff(both.offsets) >= 0)


def test_goal_yielding_refuses_bad_settings():
    with pytest.raises(LQGObsError, match="yield_share"):
        goal_yielding(PATH, 0.2, yield_share=0.75)
    with pytest.raises(LQGObsError, match="offsets"):
        goal_yielding(PATH, 0.2, widths=[0.4, -1.0])
    with pytest.raises(LQGObsError, match="arrive_radius"):
        goal_yielding(PATH, 0.2, arrive_radius=-0.1)
    with pytest.raises(LQGObsError, match="yielding"):
        SelectionPolicy(ROBOT, PATH, p=0.01, bound="ellipsoid").with_yielding("yes")
    assert isinstance(goal_yielding(PATH, 0.2), GoalYielding)


def _coming_peer(x_b, target_b, responsibility=YIELD):
    """Peer b at ``x_b`` (n,) heading for ``target_b`` (d,), a at the yielding share."""
    tables = ROBOT.cell_at(x_b).tables
    broadcast = Broadcast(x_b, np.asarray(target_b, float), tables, ROBOT.radius, time=0.0)
    return peer_obstacle(broadcast, responsibility=responsibility)


def test_robot_holding_its_goal_steps_aside_to_the_nearest_free_ring_target():
    """a rests at its goal (8, 0); b, 2 m north of it, heads for 1 m north of it. At the
    yielding share the goal is inside (b's certified motion covers it); the choice is the
    first free ring target in the rule's order: free of the moving world built independently
    by ``moving_world``, every earlier ring target inside it, none within the clearance of
    the other goal (0.8 m south of a's, excluded), and ``lateral`` its offset. With b far
    away, the goal itself is chosen; a policy not told it holds its goal selects as usual."""
    rule = goal_yielding(PATH, ROBOT.radius, other_goals=[[8.0, -0.8]], clearances=[0.6])
    policy = SelectionPolicy(ROBOT, PATH, p=0.01, bound="ellipsoid").with_yielding(rule)
    x_b = np.array([8.0, 2.0, 0.0, 0.0])
    peer = _coming_peer(x_b, [8.0, 1.0])
    world = World((), moving=(peer,), time=0.0)
    chosen = policy(X_GOAL, X_GOAL[:2], world, holding=True)
    oracle = moving_world(policy.obstacle(ROBOT.cell_at(X_GOAL), world), [peer], now=0.0, p=0.01)
    assert oracle.contains(X_GOAL, PATH.goal[None])[0]
    assert not oracle.contains(X_GOAL, chosen.target[None])[0]
    k = int(np.flatnonzero(np.all(rule.targets == chosen.target, axis=1))[0])
    assert k > 0 and oracle.contains(X_GOAL, rule.targets[:k]).all()
    assert chosen.lateral == pytest.approx(np.linalg.norm(chosen.target - PATH.goal), abs=1e-12)
    assert chosen.index == PATH.candidates.shape[0] - 1 and not chosen.blocked
    assert np.linalg.norm(chosen.target - [8.0, -0.8]) > 0.6
    assert chosen.target[1] < 0  # away from b, to the south
    widths = ROBOT.radius * np.asarray(DEFAULT_WIDTHS_IN_RADII)
    assert np.min(np.abs(widths - chosen.lateral)) < 1e-12
    # The robot's own selection without the rule: never a ring target.
    plain = policy(X_GOAL, X_GOAL[:2], world)
    assert plain.lateral == 0.0
    # b far away: the goal.
    far = World((), moving=(_coming_peer(np.array([0.0, 6.0, 0, 0]), [0.0, 6.0]),), time=0.0)
    home = policy(X_GOAL, X_GOAL[:2], far, holding=True)
    np.testing.assert_array_equal(home.target, PATH.goal)
    assert home.lateral == 0.0


def test_select_at_goal_is_none_when_nothing_round_the_goal_is_free():
    """b standing on a's goal: the goal and every ring target within 3.2 m are inside (a
    cannot certify any of them at 1/4 of the pair's budget), so the rule gives way to the
    usual selection (None)."""
    rule = goal_yielding(PATH, ROBOT.radius, widths=[0.4, 0.8])
    policy = SelectionPolicy(ROBOT, PATH, p=0.01, bound="ellipsoid")
    x_b = np.array([8.3, 0.0, 0.0, 0.0])
    world = World((), moving=(_coming_peer(x_b, [8.3, 0.0]),), time=0.0)
    _, obstacle, _ = policy.obstacles_at(X_GOAL, world)
    assert obstacle.contains(X_GOAL, rule.targets).all()
    assert select_at_goal(obstacle, X_GOAL, rule, 80) is None


def test_a_robot_holding_its_goal_makes_way_for_a_blocked_peer_s_wish():
    """b stands blocked 2 m north of a's goal and wishes for the point 1 m south of it (it
    broadcasts its held target, where it is, and that wish). b's real broadcast leaves a's
    goal free; its wish covers it. a steps to the first ring target free of both worlds (each
    built independently by ``moving_world``), and every earlier ring target is inside one of
    them; without the wish a keeps its goal."""
    rule = goal_yielding(PATH, ROBOT.radius)
    policy = SelectionPolicy(ROBOT, PATH, p=0.01, bound="ellipsoid").with_yielding(rule)
    x_b = np.array([8.0, 2.0, 0.0, 0.0])
    real = _coming_peer(x_b, [8.0, 2.0])
    wish = _coming_peer(x_b, [8.0, -1.0])
    world = World((), moving=(real,), time=0.0)
    wished = World((), moving=(wish,), time=0.0)
    static = policy.obstacle(ROBOT.cell_at(X_GOAL), world)
    real_o = moving_world(static, [real], now=0.0, p=0.01)
    wish_o = moving_world(static, [wish], now=0.0, p=0.01)
    goal = PATH.goal[None]
    assert not real_o.contains(X_GOAL, goal)[0] and wish_o.contains(X_GOAL, goal)[0]
    kept = policy(X_GOAL, X_GOAL[:2], world, holding=True)
    np.testing.assert_array_equal(kept.target, PATH.goal)
    chosen = policy(X_GOAL, X_GOAL[:2], world, holding=True, wished=wished)
    assert chosen.lateral > 0
    assert not real_o.contains(X_GOAL, chosen.target[None])[0]
    assert not wish_o.contains(X_GOAL, chosen.target[None])[0]
    k = int(np.flatnonzero(np.all(rule.targets == chosen.target, axis=1))[0])
    earlier = rule.targets[:k]
    assert np.all(real_o.contains(X_GOAL, earlier) | wish_o.contains(X_GOAL, earlier))


def test_policy_wish_is_the_target_or_the_furthest_offered_candidate_when_blocked():
    policy = SelectionPolicy(ROBOT, PATH, p=0.01, bound="ellipsoid", lookahead=2.0)
    x = np.array([1.0, 0.0, 0.0, 0.0])
    free = Selection(np.array([2.5, 0.0]), 25, False)
    np.testing.assert_array_equal(policy.wish(x, free), [2.5, 0.0])
    blocked = Selection(np.array([1.0, 0.0]), -1, True, "stop")
    np.testing.assert_allclose(policy.wish(x, blocked), [3.0, 0.0], atol=1e-12)


def test_clear_way_targets_step_off_the_other_paths_and_goals():
    """A robot standing 0.5 m north of another's path (y = 0) is in its way (clearance 0.6 m
    plus the margin of 3 radii, 1.2 m in all): it is offered ring targets at most 6 radii
    from where it stands, each farther than 1.2 m from that path and 0.6 m from the goal,
    least offset first. Standing 2 m from the path and goal, it is in nobody's way (None)."""
    rule = goal_yielding(
        GuidingPath([[0.0, 5.0], [0.0, 9.0]], 0.1),
        ROBOT.radius,
        other_goals=[[-4.0, 0.0]],
        clearances=[0.6],
        other_paths=[np.array([[4.0, 0.0], [-4.0, 0.0]])],
    )
    here = np.array([0.0, 0.5])
    targets = clear_way_targets(here, [0.0, 1.0], rule)
    assert targets.shape[0] > 0
    assert np.all(np.abs(targets[:, 1]) > 1.2)
    offsets = np.linalg.norm(targets - here, axis=1)
    assert np.all(offsets <= 6 * 0.2 + 1e-12) and np.all(np.diff(offsets) >= -1e-12)
    np.testing.assert_allclose(targets[0], [0.0, 1.3], atol=1e-12)  # 0.8 m ahead (north)
    assert clear_way_targets([0.0, 2.0], [0.0, 1.0], rule) is None
    assert clear_way_targets([-3.5, 1.5], [0.0, 1.0], rule) is None


def test_peer_broadcast_layout_and_shares():
    """The ``"peers"`` input of one peer: estimate (4), target (2), holding flag (1), wish (2);
    the shares follow ``pair_share_now`` of the flags."""
    from lqgobs_drake.systems.selector import Peer, peer_broadcasts, peer_shares

    peer = Peer("b", ROBOT, 0.75)
    assert peer.size == 9
    values = np.array([1.0, 2.0, 0.1, 0.2, 3.0, 4.0, 1.0, 5.0, 6.0])
    ((got, x_hat, target, holding, wish),) = peer_broadcasts([peer], values)
    assert got is peer and holding
    np.testing.assert_array_equal(x_hat, [1.0, 2.0, 0.1, 0.2])
    np.testing.assert_array_equal(target, [3.0, 4.0])
    np.testing.assert_array_equal(wish, [5.0, 6.0])
    rule = goal_yielding(PATH, ROBOT.radius)
    assert peer_shares([peer], values, False, False, rule) == [0.75]  # b holds: 3/4 anyway
    assert peer_shares([peer], values, True, True, rule) == [0.75]  # both hold: fixed
    values[6] = 0.0
    assert peer_shares([peer], values, True, True, rule) == [0.25]  # only this one holds
    assert peer_shares([peer], values, False, True, rule) == [0.25]  # lowered at once
    assert peer_shares([peer], values, True, False, rule) == [0.25]  # raised a cycle later
    assert peer_shares([peer], values, True, True, None) == [0.75]  # no rule: fixed
