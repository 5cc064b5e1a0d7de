"""Peers culled by reach before any per-pair work (``core.moving.peer_reach``).

The oracles: the pair-by-pair gaps of the ball group's own culling (brute force over every
ball and target), each culled ball's own test on relative tables (``moving_obstacle_test``,
built for that ball alone), and the same world without culling (``culling=False``: every pair
tested); and, for the selector's reading of the broadcasts, the same quantities read one peer
at a time."""

import dataclasses

import numpy as np
import pytest

from lqgobs_drake import Disc, LQGObstacle, PlanarRobot
from lqgobs_drake.core.moving.ball_group import BallGroup
from lqgobs_drake.core.moving.moving import extend_estimate, moving_obstacle_test, peer_balls
from lqgobs_drake.core.moving.moving_world import moving_world
from lqgobs_drake.core.moving.peer_reach import broadcast_groups, near_balls
from lqgobs_drake.core.selection.yielding import pair_share_now
from lqgobs_drake.robots.point3d import Point3DRobot
from lqgobs_drake.systems.selector import Peer, peer_broadcasts, peer_obstacles, peer_shares

P = 0.02
ROBOT = PlanarRobot(radius=0.2)
TABLES = ROBOT.cell_at(np.zeros(4)).tables


def _team(rng, count, spread, tables=TABLES, close=5):
    """``count`` peers, ``close`` of them within 3 m of the origin and the others scattered
    over a square of half-side ``spread`` m round it, each heading for a target up to 3 m
    away, at the team's shares 1/4 and 3/4."""
    x_hats = np.zeros((count, 4))
    x_hats[:, :2] = rng.uniform(-spread, spread, (count, 2))
    x_hats[:close, :2] = rng.uniform(-3, 3, (min(close, count), 2))
    x_hats[:, 2:] = rng.normal(0, 0.5, (count, 2))
    targets = x_hats[:, :2] + rng.uniform(-3, 3, (count, 2))
    weights = rng.choice([0.25, 0.75], count)
    return peer_balls(tables, x_hats, targets, np.full(count, 0.2), responsibilities=weights)


def _static(bound="ellipsoid", between=True, culling=True):
    return LQGObstacle(
        ROBOT, [], p=P, bound=bound, tables=TABLES, between_samples=between, culling=culling
    )


def test_near_balls_keeps_every_ball_a_pair_of_which_is_within_reach(rng):
    """On random boxes (targets, balls, growths, reaches), every ball ``near_balls`` drops has
    each of its pairs' gaps (the group's own formula, pair by pair) beyond its reach, and
    some are dropped and some kept (the check is not vacuous)."""
    dropped = kept = 0
    for _ in range(200):
        d, k, B = int(rng.integers(2, 4)), int(rng.integers(1, 20)), int(rng.integers(1, 30))
        lo_c = rng.uniform(-10, 10, (d, k))
        hi_c = lo_c + rng.uniform(0, 3, (d, k))
        grow_c = rng.uniform(0, 0.5, k)
        lo_b = rng.uniform(-15, 15, (d, B))
        hi_b = lo_b + rng.uniform(0, 3, (d, B))
        grow_b = rng.uniform(0, 0.5, B)
        t_lo, t_hi = -rng.uniform(0.2, 0.6, d), rng.uniform(0.2, 0.6, d)
        reach = rng.uniform(0, 3, B)
        near = near_balls(
            lo_c.min(axis=1), hi_c.max(axis=1), grow_c.max(), lo_b, hi_b, grow_b, t_lo, t_hi,
            reach,
        )  # fmt: skip
        # The pairs' gaps, brute force (B, k).
        g = grow_b[:, None] + grow_c[None, :]
        rel_lo = lo_c[:, None, :] - hi_b[:, :, None] - g
        rel_hi = hi_c[:, None, :] - lo_b[:, :, None] + g
        x = np.maximum(np.maximum(t_lo[:, None, None] - rel_hi, rel_lo - t_hi[:, None, None]), 0)
        gaps = np.sqrt((x * x).sum(axis=0))
        out = np.setdiff1d(np.arange(B), near)
        assert np.all(gaps[out] > reach[out, None])
        dropped += out.size
        kept += near.size
    assert dropped > 500 and kept > 500


@pytest.mark.parametrize("compiled", [True, False], ids=["compiled", "numpy"])
@pytest.mark.parametrize("bound", ["ellipsoid", "halfspace"])
def test_a_culled_peer_is_free_for_every_target_alone(rng, bound, compiled):
    """Random teams of 10-40 peers spread over up to 30 m (90 m for the half-space bound): the
    balls the group's reach bound drops (``near_balls`` on the call's targets, as
    ``BallGroup`` forms it) are each free for every target under their own test built alone
    (the oracle); and the grouped world answers
    (membership and furthest free target) as the same world without culling, exactly."""
    static = _static(bound)
    unculled = _static(bound, culling=False)
    culled_total = inside_total = 0
    for _ in range(6):
        # (the half-space bound's reach is 40 standard deviations: its peers farther out)
        spread = rng.uniform(5, 30) * (3.0 if bound == "halfspace" else 1.0)
        batch = _team(rng, int(rng.integers(10, 41)), spread=spread)
        x_hat = np.concatenate([rng.uniform(-2, 2, 2), rng.normal(0, 0.5, 2)])
        x_ext = extend_estimate(x_hat)
        targets = x_hat[:2] + rng.uniform(-4, 4, (60, 2))
        world = moving_world(static, [batch], now=0.0, compiled=compiled)
        plain = moving_world(unculled, [batch], now=0.0, compiled=compiled)
        got, want = world.contains(x_hat, targets), plain.contains(x_hat, targets)
        np.testing.assert_array_equal(got, want)
        assert world.furthest_free(x_hat, targets) == plain.furthest_free(x_hat, targets)
        inside_total += int(want.sum())
        members = batch.members()
        for group in world.groups:
            mid, half, err = group.test.tables.between_values(x_ext, targets)
            shared = group.test.internals()
            grow = 1.0 + shared.tube_cond
            rho = np.sqrt(np.einsum("djk,djk->jk", half, half)) + err
            reach = group._slot_reach[group._slot]
            if bound == "halfspace":  # the numpy pass culls at each slot's half-space reach
                reach = group._halfspace_reach
            near = near_balls(
                mid.min(axis=(1, 2)), mid.max(axis=(1, 2)), rho.max() * grow,
                group._boxes[0], group._boxes[1], group._rho_max * grow,
                shared.bounds_lo[0], shared.bounds_hi[0], reach,
            )  # fmt: skip
            for b in np.setdiff1d(np.arange(group.size), near):
                ball = int(group._index[b])
                alone = moving_obstacle_test(static, members[ball], now=0.0, p=group.p[b])
                assert not alone.contains(x_ext, targets).any()
                culled_total += 1
    assert culled_total > 50 and inside_total > 20


def test_culling_keeps_every_peers_share_and_risk(rng):
    """A world whose peers are mostly out of reach keeps every ball's share of p (the same
    groups and budget as without culling) and the same risks and risk bounds, exactly: the
    risks look at every peer."""
    batch = _team(rng, 30, spread=25.0)
    x_hat = np.array([0.3, -0.2, 0.1, 0.4])
    targets = x_hat[:2] + rng.uniform(-3, 3, (20, 2))
    world = moving_world(_static(), [batch], now=0.0)
    plain = moving_world(_static(culling=False), [batch], now=0.0)
    assert [g.budget for g in world.groups] == [g.budget for g in plain.groups]
    np.testing.assert_array_equal(world.risk(x_hat, targets), plain.risk(x_hat, targets))
    for got, want in zip(
        world.risk_bounds(x_hat, targets), plain.risk_bounds(x_hat, targets), strict=True
    ):
        np.testing.assert_array_equal(got, want)


def test_many_random_cycles_choose_the_same_target_with_culling(rng):
    """Over 40 random crowded cycles (a wall, 20-60 peers, a guiding line of candidates), the
    furthest free candidate with culling is the one without, and a far peer added to a world
    changes no membership answer while it is out of reach (a culled peer decides nothing)."""
    for _ in range(40):
        prims = [Disc(rng.uniform(-3, 3, 2), 0.3)]
        static = LQGObstacle(ROBOT, prims, p=P, bound="ellipsoid", tables=TABLES,
                             between_samples=True)  # fmt: skip
        plain = LQGObstacle(ROBOT, prims, p=P, bound="ellipsoid", tables=TABLES,
                            between_samples=True, culling=False)  # fmt: skip
        batch = _team(rng, int(rng.integers(20, 61)), spread=rng.uniform(4, 20))
        x_hat = np.concatenate([rng.uniform(-1, 1, 2), rng.normal(0, 0.3, 2)])
        heading = rng.normal(size=2)
        heading /= np.linalg.norm(heading)
        line = x_hat[:2] + np.linspace(0.1, 6.0, 48)[:, None] * heading
        world = moving_world(static, [batch], now=0.0)
        without = moving_world(plain, [batch], now=0.0)
        assert world.furthest_free(x_hat, line) == without.furthest_free(x_hat, line)
        np.testing.assert_array_equal(world.contains(x_hat, line), without.contains(x_hat, line))


def _mixed_peers():
    planar, other = PlanarRobot(radius=0.2), PlanarRobot(radius=0.3)
    point = Point3DRobot(radius=0.25)
    models = [planar, point, planar, other, point, planar]
    shares = [0.75, 0.25, 0.25, 0.5, 0.75, 0.25]
    pairs = enumerate(zip(models, shares, strict=True))
    return [Peer(f"r{i}", m, responsibility=s) for i, (m, s) in pairs]


def _values(rng, peers):
    """A random ``"peers"`` input vector for ``peers`` and, per peer, its fields."""
    fields, chunks = [], []
    for peer in peers:
        n, d = peer.model.num_states, peer.model.dim
        x, t, w = rng.normal(0, 2, n), rng.uniform(-3, 3, d), rng.uniform(-3, 3, d)
        flag = float(rng.random() < 0.5)
        fields.append((x, t, flag > 0.5, w))
        chunks += [x, t, [flag], w]
    return np.concatenate(chunks), fields


def test_broadcasts_read_as_arrays_are_each_peers_fields(rng):
    """``peer_broadcasts`` (and ``broadcast_groups``) give each peer's estimate, target, flag
    and wish as slicing its own entries would, for peers of mixed sizes; a vector of the wrong
    length is refused by name."""
    peers = _mixed_peers()
    for _ in range(5):
        values, fields = _values(rng, peers)
        got = peer_broadcasts(peers, values)
        assert [g[0] for g in got] == peers
        for (_, x, t, flag, w), (x0, t0, f0, w0) in zip(got, fields, strict=True):
            np.testing.assert_array_equal(x, x0)
            np.testing.assert_array_equal(t, t0)
            np.testing.assert_array_equal(w, w0)
            assert flag == f0
    vector = np.arange(31.0)
    vector[[6, 28]] = [0.0, 1.0]  # the planar peers' flags
    groups = broadcast_groups([(4, 2), (6, 3), (4, 2)], vector)
    assert [g.index.tolist() for g in groups] == [[0, 2], [1]]
    np.testing.assert_array_equal(groups[0].x_hats, [[0, 1, 2, 3], [22, 23, 24, 25]])
    np.testing.assert_array_equal(groups[1].wishes, [[19, 20, 21]])
    np.testing.assert_array_equal(groups[0].holding, [False, True])
    with pytest.raises(Exception, match="peers input"):
        broadcast_groups([(4, 2)], np.zeros(10))


def _reference_obstacles(peers, values, now, shares, wished):
    """The batches read one peer at a time: each peer's entries sliced, its cell looked up
    at its estimate, the peers of one tables batched in their order."""
    batches, k = {}, 0
    for peer, share in zip(peers, shares, strict=True):
        n, d = peer.model.num_states, peer.model.dim
        x, t = values[k : k + n], values[k + n : k + n + d]
        w = values[k + n + d + 1 : k + n + 2 * d + 1]
        k += peer.size
        tables = peer.model.cell_at(x).tables
        batches.setdefault(id(tables), (tables, []))[1].append((peer, x, w if wished else t, share))
    return [
        peer_balls(
            tables,
            np.array([m[1] for m in ms]),
            np.array([m[2] for m in ms]),
            [m[0].model.radius for m in ms],
            time=now,
            responsibilities=[m[3] for m in ms],
            names=[f"robot {m[0].name}" for m in ms],
        )  # fmt: skip
        for tables, ms in batches.values()
    ]


def test_peer_obstacles_and_shares_are_the_peers_one_by_one(rng):
    """The batches of ``peer_obstacles`` hold, in the order of the peers, each peer's ball as
    ``peer_balls`` of its broadcast alone gives it (path, chords, radius, share, name), one
    batch per prediction tables, and bit for bit as reading the peers one at a time batches
    them; ``peer_shares`` is ``pair_share_now`` peer by peer."""
    peers = _mixed_peers()
    rule = dataclasses.make_dataclass("Rule", ["yield_share"])(0.25)
    for wished in (False, True):
        values, fields = _values(rng, peers)
        shares = [0.1 * (i + 1) for i in range(len(peers))]
        batches = peer_obstacles(peers, values, 1.5, shares, wished=wished)
        names = [n for b in batches for n in b.names]
        assert sorted(names) == sorted(f"robot {p.name}" for p in peers)
        assert len(batches) == 3  # the planar 0.2 m, the point3d and the planar 0.3 m models
        for batch in batches:
            for b, name in enumerate(batch.names):
                i = int(name.removeprefix("robot r"))
                peer, (x, t, _, w) = peers[i], fields[i]
                tables = peer.model.cell_at(x).tables
                one = peer_balls(tables, x[None], (w if wished else t)[None],
                                 [peer.model.radius], time=1.5,
                                 responsibilities=[shares[i]])  # fmt: skip
                # (one product per batch: BLAS may sum in another order than for one column)
                np.testing.assert_allclose(batch.path[b], one.path[0], rtol=1e-12, atol=1e-12)
                np.testing.assert_allclose(batch.chord[b], one.chord[0], rtol=1e-12, atol=1e-12)
                assert batch.radii[b] == one.radii[0] and batch.epoch == 1.5
                assert batch.budget_weights[b] == shares[i]
        for got, want in zip(
            batches, _reference_obstacles(peers, values, 1.5, shares, wished), strict=True
        ):
            assert got.names == want.names
            for field in ("path", "chord", "radii", "budget_weights", "covariance"):
                np.testing.assert_array_equal(getattr(got, field), getattr(want, field))
        for before in (False, True):
            for now in (False, True):
                want = [
                    pair_share_now(p.responsibility, before, now, f[2], 0.25)
                    for p, f in zip(peers, fields, strict=True)
                ]
                assert peer_shares(peers, values, before, now, rule) == want
        assert peer_shares(peers, values, False, True, None) == [p.responsibility for p in peers]


def test_a_group_of_far_peers_only_is_free_everywhere(rng):
    """A group every ball of which is out of reach answers free for every target without
    testing a pair (the compiled pass and numpy), as each ball's own test does."""
    batch = _team(rng, 12, spread=2.0)
    batch = dataclasses.replace(batch, path=batch.path + 60.0)  # every ball 60 m away
    x_hat = np.zeros(4)
    targets = rng.uniform(-3, 3, (30, 2))
    for compiled in (True, False):
        group = BallGroup(_static(), batch, np.arange(12), p=np.full(12, P / 24), compiled=compiled)
        assert not group.contains(extend_estimate(x_hat), targets).any()
