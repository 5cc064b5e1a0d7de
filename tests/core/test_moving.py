"""Moving and uncertain obstacles, and two robots (docs/method.md, "Moving obstacles and
several robots").

Oracles: the static LQG-Obstacle (a motionless obstacle), a direct computation of the relative
mean and covariance, the closed loop rolled out with exact exponentials on a ~1 ms grid (as in
test_between_samples.py), and exact Monte Carlo sampling of the linear Gaussian loops at the
tabulated times (as in experiments/collision_probability.py).
"""

import numpy as np
import pytest
from scipy.linalg import expm

from lqgobs_drake import Box, Disc, LQGObsError, LQGObstacle, PlanarRobot
from lqgobs_drake.core.geometry.shapes import Sphere
from lqgobs_drake.core.model.prediction import discrete_step
from lqgobs_drake.core.moving.moving import (
    Broadcast,
    MovingObstacle,
    extend_estimate,
    moving_obstacle_test,
    peer_balls,
    peer_obstacle,
    relative_tables,
    risk_split,
)
from lqgobs_drake.core.moving.moving_world import MovingWorldObstacle, moving_world
from lqgobs_drake.core.moving.tracking import ConstantVelocityFilter, cv_transition
from lqgobs_drake.robots.point3d import Point3DRobot

#: Fine sub-steps per table step (Δ = 1/30 s: 0.98 ms).
SUBSTEPS = 34
#: Exact Monte Carlo trials per case: the binomial SE at p = 0.05 is 1.5e-3.
TRIALS = 20_000
P = 0.05


@pytest.fixture(scope="module")
def planar():
    return PlanarRobot(radius=0.2)


@pytest.fixture(scope="module")
def planar_static(planar):
    return LQGObstacle(planar, [], p=P)


def _fresh(tables):
    """A copy of ``tables`` with nothing derived kept (metrics, chords' rows)."""
    import dataclasses

    return dataclasses.replace(tables)


@pytest.mark.parametrize("kind", ["waypoints", "tracked"])
def test_relative_tables_reuse_the_robots_rows_and_metrics_exactly(planar_static, kind):
    """The relative tables' chord rows (built from the robot's own plus the displacement
    column) and memoised metrics equal those computed afresh on the same tables, bit for bit;
    the second relative tables of the same covariances share the first's metric objects."""
    obstacle = _waypoint_obstacle() if kind == "waypoints" else _tracked_obstacle()
    tables = planar_static.tables
    pred = obstacle.predict(0.2, tables.times)
    args = dict(chord=pred.chord, covariance_bound=pred.covariance_bound)
    rel = relative_tables(tables, pred.displacement, pred.covariance, **args)
    fresh = _fresh(rel)
    for got, want in zip(rel._between_rows, fresh._between_rows, strict=True):
        np.testing.assert_array_equal(got, want)
    for name in ("W", "w", "U", "sqrt_w_min", "sqrt_w_max"):
        np.testing.assert_array_equal(getattr(rel.metric, name), getattr(fresh.metric, name))
        np.testing.assert_array_equal(
            getattr(rel.between_metric, name), getattr(fresh.between_metric, name)
        )
    # Another displacement, the same covariances (a peer's at a fixed stagger): shared.
    again = relative_tables(tables, 2.0 * pred.displacement, pred.covariance, **args)
    if kind == "tracked":
        assert again.metric is rel.metric and again.between_metric is rel.between_metric
    x_ext = extend_estimate(np.array([0.3, -0.2, 1.0, 0.5]))
    targets = np.random.default_rng(5).uniform(-5, 8, size=(7, 2))
    for got, want in zip(
        again.between_values(x_ext, targets),
        _fresh(again).between_values(x_ext, targets),
        strict=True,
    ):
        np.testing.assert_array_equal(got, want)


# -- a motionless obstacle is a static one ----------------------------------------------------
def _world_case(which):
    if which == "planar":
        robot = PlanarRobot(radius=0.2)
        prims = [Disc([3.0, 0.5], 0.5), Box([2.0, -2.0], [1.0, 0.5], yaw=0.3)]
        x_hat = np.array([0.0, 0.0, 1.0, 0.2])
    else:
        robot = Point3DRobot(radius=0.2)
        prims = [Sphere([3.0, 0.5, 1.0], 0.5), Box([2.0, -2.0, 0.0], [1.0, 0.5, 2.0])]
        x_hat = np.array([0.0, 0.0, 0.0, 1.0, 0.2, 0.1])
    return robot, prims, x_hat


@pytest.mark.parametrize("which", ["planar", "3d"])
@pytest.mark.parametrize("bound", ["ellipsoid", "halfspace"])
@pytest.mark.parametrize("between", [True, False])
def test_motionless_obstacle_gives_exactly_the_static_answer(which, bound, between):
    robot, prims, x_hat = _world_case(which)
    rng = np.random.default_rng(11)
    targets = rng.uniform(-6, 6, size=(600, robot.num_configurations))
    base = LQGObstacle(robot, [], p=P, bound=bound, between_samples=between)
    for prim in prims:
        static = base.with_obstacles([prim])
        d = prim.dim
        for motion in (
            {"velocity": np.zeros(d)},
            {"waypoints": np.r_[0.0, prim.center][None]},  # one waypoint: held forever
        ):
            world = moving_world(base, [MovingObstacle(prim, **motion)], now=1.7)
            inside = world.contains(x_hat, targets)
            # Bit for bit: the same booleans and the same risk floats (0 tolerance).
            assert np.array_equal(inside, static.contains(x_hat, targets))
            assert 0 < inside.sum() < targets.shape[0]  # the test can fail both ways
            assert np.array_equal(world.risk(x_hat, targets[:50]), static.risk(x_hat, targets[:50]))
    if bound == "ellipsoid":
        # Static and known moving primitives share the robot's ellipsoid at the full p.
        world = moving_world(
            base.with_obstacles(prims[:1]),
            [MovingObstacle(prims[1], velocity=np.zeros(prims[1].dim))],
            now=0.0,
        )
        both = base.with_obstacles(prims)
        assert world.static.p == P and world.moving[0].p == P
        assert np.array_equal(world.contains(x_hat, targets), both.contains(x_hat, targets))
        assert np.array_equal(world.risk(x_hat, targets[:50]), both.risk(x_hat, targets[:50]))


def test_a_moving_obstacle_is_the_static_one_at_its_future_pose(planar_static):
    """An obstacle at velocity v blocks, at t_j, what the static one at o + v t_j blocks:
    with between_samples off and a single tabulated time kept, the tests coincide."""
    x_hat = np.array([0.0, 0.0, 1.0, 0.0])
    base = LQGObstacle(planar_static.robot, [], p=P, between_samples=False)
    moving = MovingObstacle(Disc([3.0, -2.0], 0.4), velocity=[0.0, 1.4])
    test = moving_obstacle_test(base, moving, now=0.0, p=P)
    rng = np.random.default_rng(5)
    targets = rng.uniform(-1, 7, size=(400, 2))
    j = 45  # t = 1.5 s
    rel = test.tables.means_cm(extend_estimate(x_hat), targets, times=np.array([j]))
    ref = base.tables.means_cm(x_hat, targets, times=np.array([j]))
    shift = np.array([0.0, 1.4]) * base.tables.times[j]
    np.testing.assert_allclose(rel + shift[:, None, None], ref, rtol=0, atol=1e-12)


# -- relative tables against a direct computation --------------------------------------------
def _fine_rollout(loop, tables, x_hat, targets):
    """Means (S, k, d) on t = i Δ / SUBSTEPS, 0 ≤ t ≤ T (exact exponentials of the flow)."""
    A, B = loop.A_aug, loop.B_aug
    n2, d = A.shape[0], B.shape[1]
    block = np.zeros((n2 + d, n2 + d))
    block[:n2, :n2], block[:n2, n2:] = A, B
    step = expm(block * tables.time_step / SUBSTEPS)
    F, G = step[:n2, :n2], step[:n2, n2:]
    y = np.tile(np.concatenate([x_hat, x_hat]), (targets.shape[0], 1))
    out = [y @ loop.C_aug.T]
    for _ in range((tables.num_times - 2) * SUBSTEPS):
        y = y @ F.T + targets @ G.T
        out.append(y @ loop.C_aug.T)
    return np.array(out)


def _fine_robot_covariance(loop, tables):
    """Σ_q on the fine grid (S, d, d) from Y(0) = diag(P, 0)."""
    F, _, Q = discrete_step(loop.A_aug, loop.B_aug, loop.M_aug, tables.time_step / SUBSTEPS)
    n2 = F.shape[0]
    Y = np.zeros((n2, n2))
    Y[: n2 // 2, : n2 // 2] = loop.P
    out = [loop.C_aug @ Y @ loop.C_aug.T]
    for _ in range((tables.num_times - 2) * SUBSTEPS):
        Y = F @ Y @ F.T + Q
        out.append(loop.C_aug @ Y @ loop.C_aug.T)
    return np.array(out)


def _waypoint_obstacle():
    # Kinks at 0.51 s, 1.23 s and 2.0 s: inside steps of Δ = 1/30 s (and one on a step end).
    wp = np.array([[0.0, 4.0, -3.0], [0.51, 4.0, -2.2], [1.23, 3.0, -1.0], [2.0, 3.5, 0.0]])
    return MovingObstacle(Disc(wp[0, 1:], 0.3), waypoints=wp)


def _tracked_obstacle():
    cov = np.array(
        [
            [0.04, 0.01, -0.02, 0.0],
            [0.01, 0.03, 0.0, -0.015],
            [-0.02, 0.0, 0.05, 0.01],
            [0.0, -0.015, 0.01, 0.04],
        ]
    )  # negative position-velocity correlation: Σ_o(t) first shrinks along some directions
    return MovingObstacle(
        Disc([4.0, -3.0], 0.3),
        velocity=[-0.3, 1.2],
        covariance=cov,
        acceleration_noise=0.2,
        epoch=0.0,
    )


@pytest.mark.parametrize("kind", ["waypoints", "tracked"])
def test_relative_tables_match_a_direct_computation(planar, planar_static, kind):
    now = 0.2
    obstacle = _waypoint_obstacle() if kind == "waypoints" else _tracked_obstacle()
    tables = planar_static.tables
    pred = obstacle.predict(now, tables.times)
    rel = relative_tables(
        tables,
        pred.displacement,
        pred.covariance,
        chord=pred.chord,
        covariance_bound=pred.covariance_bound,
    )
    loop = planar.closed_loop
    x_hat = np.array([0.3, -0.2, 1.0, 0.5])
    rng = np.random.default_rng(3)
    targets = rng.uniform(-5, 8, size=(12, 2))
    t = tables.times[:-1]  # the finite times
    # Direct obstacle path: np.interp of the waypoints, or the mean o + v s.
    if kind == "waypoints":
        wp = obstacle.waypoints

        def path(tt):
            return np.stack([np.interp(now + tt, wp[:, 0], wp[:, a]) for a in (1, 2)], -1)
    else:

        def path(tt):
            return obstacle.shape.center + np.outer(now + tt, obstacle.velocity)

    o_now = path(np.zeros(1))[0]
    direct = tables.means(x_hat, targets)[:-1] - (path(t) - o_now)[:, None, :]
    got = rel.means(extend_estimate(x_hat), targets)[:-1]
    np.testing.assert_allclose(got, direct, rtol=0, atol=1e-12)  # 1e-12 m: round-off
    if kind == "tracked":
        # Σ_o(t_j) from F(s) P F(s)ᵀ + Q(s) of the constant-velocity model (s = now + t_j).
        sigma_o = []
        for s in now + t:
            F, Q = cv_transition(2, s, obstacle.acceleration_noise)
            sigma_o.append((F @ obstacle.covariance @ F.T + Q)[:2, :2])
        np.testing.assert_allclose(
            rel.Sigma_q[:-1], tables.Sigma_q[:-1] + np.array(sigma_o), rtol=1e-12, atol=1e-15
        )
    assert rel.between.grid_covariance is rel.Sigma_q
    # Between samples: the fine relative path stays within the chord bound ...
    fine_t = np.arange((tables.num_times - 2) * SUBSTEPS + 1) * tables.time_step / SUBSTEPS
    fine = _fine_rollout(loop, tables, x_hat, targets) - (path(fine_t) - o_now)[:, None, :]
    N = tables.num_times - 2
    steps = np.stack([fine[j * SUBSTEPS : (j + 1) * SUBSTEPS + 1] for j in range(N)])
    u = (np.arange(SUBSTEPS + 1) / SUBSTEPS)[None, :, None, None]
    chord = steps[:, :1] + u * (steps[:, -1:] - steps[:, :1])
    true = np.linalg.norm(steps - chord, axis=-1).max(axis=1)  # (N, k)
    bound = rel.between.chord_error(extend_estimate(x_hat), targets)
    _, _, fast = rel.between_values(extend_estimate(x_hat), targets)
    assert np.all(bound >= true - 1e-12)  # 1e-12 m: round-off of the rollout
    assert np.all(fast >= true - 1e-12)
    if kind == "waypoints":
        # The kinks' steps are where the obstacle's own chord term is needed: without it the
        # robot's bound alone fails there (so the test can fail).
        robot_only = tables.between.chord_error(x_hat, targets)
        assert np.any(robot_only < true - 1e-6)
    # ... and Σ_q(t) + Σ_o(t) ⪯ Σ̄_j on the fine grid (1e-9: the eigenvalue test's round-off).
    sigma_fine = _fine_robot_covariance(loop, tables)
    if kind == "tracked":
        sigma_fine = sigma_fine + np.array(
            [
                (F @ obstacle.covariance @ F.T + Q)[:2, :2]
                for F, Q in (cv_transition(2, now + s, obstacle.acceleration_noise) for s in fine_t)
            ]
        )
    worst = 0.0
    for j in range(N):
        chol = np.linalg.cholesky(rel.between.Sigma_bar[j])
        for S in sigma_fine[j * SUBSTEPS : (j + 1) * SUBSTEPS + 1]:
            X = np.linalg.solve(chol, np.linalg.solve(chol, S).T)
            worst = max(worst, np.linalg.eigvalsh(0.5 * (X + X.T))[-1])
    assert worst <= 1 + 1e-9


def test_track_covariance_bound_is_needed_and_tight():
    """Σ_o(t) of the track is not monotone (it shrinks first along some direction), and the
    step bound Σ_o(a) + (Σ_o(b) − Σ_o(a))₊ is within 2 % of the true step maximum."""
    obstacle = _tracked_obstacle()
    times = np.r_[np.arange(0, 61) / 30.0, np.inf]
    _, cov = obstacle.prediction(0.0, times)
    drop = np.linalg.eigvalsh(cov[1] - cov[0])[0]
    assert drop < 0  # not monotone: the ends alone would not dominate in general
    _, bound = obstacle.step_bounds(0.0, times)
    s = np.linspace(0, 1 / 30.0, 41)
    ratios = []
    for j in range(60):
        _, fine = obstacle.prediction(0.0, times[j] + s)
        chol = np.linalg.cholesky(bound[j])
        X = np.linalg.solve(chol, np.swapaxes(np.linalg.solve(chol, fine), 1, 2))
        ratios.append(np.linalg.eigvalsh(0.5 * (X + np.swapaxes(X, 1, 2)))[:, -1].max())
    assert max(ratios) <= 1 + 1e-9
    assert min(ratios) > 0.98


def test_kink_chord_bound_against_the_path():
    wp = np.array([[0.0, 0.0, 0.0], [0.01, 0.3, 0.0], [0.02, 0.3, 0.5], [1.0, 1.0, 1.0]])
    obstacle = MovingObstacle(Disc([0.0, 0.0], 0.1), waypoints=wp)
    times = np.r_[np.arange(0, 40) / 30.0, np.inf]
    chord, _ = obstacle.step_bounds(0.0, times)
    for j in range(39):
        s = np.linspace(times[j], times[j + 1], 2001)
        path = obstacle.position(s)
        line = path[:1] + (s - s[0])[:, None] / (s[-1] - s[0]) * (path[-1] - path[0])
        true = np.linalg.norm(path - line, axis=1).max()
        assert chord[j] >= true - 1e-12  # 1e-12 m: round-off
        if j == 0:
            # Two opposing kinks in the first step add (triangle inequality): 3.1x measured.
            assert chord[j] <= 4.0 * true
        else:
            # Within a step with one kink the bound is exact; 1e-6 relative covers the kink
            # falling between the 2001 sample points (Δ/2000 off the kink: 5e-4 of the value).
            kinks = np.sum((wp[:, 0] > times[j]) & (wp[:, 0] < times[j + 1]))
            if kinks == 1:
                assert chord[j] == pytest.approx(true, rel=1e-3)
            else:
                assert chord[j] == 0.0


# -- the risk split ---------------------------------------------------------------------------
def test_risk_split_keeps_the_total_below_p():
    p_s, p_k, p_u = risk_split(0.1, bound="ellipsoid", has_static=True, known=3)
    assert (p_s, p_k, p_u) == (0.1, [0.1] * 3, [])
    p_s, p_k, p_u = risk_split(
        0.1, bound="ellipsoid", has_static=True, known=2, uncertain_weights=[1.0, 0.5]
    )
    assert p_s == pytest.approx(0.05) and p_k == [p_s, p_s]
    assert p_u == pytest.approx([0.025, 0.0125])
    p_s, p_k, p_u = risk_split(
        0.1, bound="halfspace", has_static=True, known=2, uncertain_weights=[1.0]
    )
    assert p_s + sum(p_k) + sum(p_u) == pytest.approx(0.1)
    assert p_k == pytest.approx([0.05 / 3] * 2)
    p_s, p_k, p_u = risk_split(0.1, bound="halfspace", has_static=False, known=1)
    assert p_k == [0.1]
    with pytest.raises(LQGObsError, match="uncertain_share"):
        risk_split(0.1, bound="ellipsoid", has_static=True, known=0, uncertain_share=1.0)


def test_world_refuses_an_overspent_budget(planar_static):
    moving = moving_obstacle_test(
        planar_static, _tracked_obstacle(), now=0.0, p=0.6 * planar_static.p
    )
    static = planar_static.with_obstacles([Disc([5.0, 5.0], 1.0)])
    with pytest.raises(LQGObsError, match="add to"):
        MovingWorldObstacle(static, [moving], p=P)
    MovingWorldObstacle(None, [moving], p=P)  # alone it is within p


# -- Monte Carlo ------------------------------------------------------------------------------
def _sample_positions(loop, x_hat, target, num_steps, time_step, rng, *, chunk=2048):
    """Exact samples (J, d, TRIALS) of the configuration at t_j = j Δ, j = 0..num_steps.

    Trials run in chunks of ``chunk``: an (8, 8) @ (8, 2048) product stays below OpenBLAS's
    threading threshold (a threaded one is many times slower on 2 shared cores)."""
    F, G, Q = discrete_step(loop.A_aug, loop.B_aug, loop.M_aug, time_step)
    n = loop.model.num_states

    def factor(mat):
        w, U = np.linalg.eigh(0.5 * (mat + mat.T))
        return U * np.sqrt(np.maximum(w, 0.0))

    drift, noise, p_factor = (G @ target)[:, None], factor(Q), factor(loop.P)
    out = np.empty((num_steps + 1, loop.C_aug.shape[0], TRIALS))
    for start in range(0, TRIALS, chunk):
        size = min(chunk, TRIALS - start)
        y = np.empty((2 * n, size))
        y[:n] = x_hat[:, None] + p_factor @ rng.standard_normal((n, size))
        y[n:] = x_hat[:, None]
        for j in range(num_steps + 1):
            out[j, :, start : start + size] = loop.C_aug @ y
            y = F @ y + noise @ rng.standard_normal((2 * n, size)) + drift
    return out


def _bisect(world, x_hat, free, inside, tol=1e-4, *, inside_may_be_free=False):
    """The free end of the boundary on the segment [free, inside] (both (d,) m), or ``inside``
    itself when it is free and ``inside_may_be_free``."""
    assert not world.contains(x_hat, free)[0]
    if inside_may_be_free and not world.contains(x_hat, inside)[0]:
        return inside
    assert world.contains(x_hat, inside)[0]
    lo, hi = 0.0, 1.0
    while hi - lo > tol / np.linalg.norm(inside - free):
        mid = 0.5 * (lo + hi)
        if world.contains(x_hat, free + mid * (inside - free))[0]:
            hi = mid
        else:
            lo = mid
    return free + lo * (inside - free)


def _check_mc(hits, p, label):
    """Per-instant MC probability (J,) ≤ p + 3 SE, SE the binomial one at p (TRIALS)."""
    prob = hits.mean(axis=1)
    se = np.sqrt(p * (1 - p) / TRIALS)
    worst = float(prob.max())
    print(f"{label}: max per-instant P = {worst:.4g}, ratio to p = {worst / p:.3f}, SE = {se:.2g}")
    assert worst <= p + 3 * se
    return worst


@pytest.mark.parametrize("bound", ["ellipsoid", "halfspace"])
def test_crossing_pedestrian_boundary_target_keeps_p(planar, planar_static, bound):
    """A disc crossing the robot's path at walking speed (1.4 m/s); the target on the boundary
    of the moving LQG-Obstacle (between samples on) keeps every instant's collision ≤ p."""
    base = LQGObstacle(planar, [], p=P, bound=bound, tables=planar_static.tables)
    ped = MovingObstacle(Disc([3.0, -3.0], 0.3), velocity=[0.0, 1.4])
    world = moving_world(base, [ped], now=0.0)
    x_hat = np.zeros(4)
    target = _bisect(world, x_hat, np.array([0.5, 0.0]), np.array([4.0, 0.0]))
    tables = base.tables
    N = tables.num_times - 2
    rng = np.random.default_rng(20120514)
    q = _sample_positions(planar.closed_loop, x_hat, target, N, tables.time_step, rng)
    o = ped.position(tables.times[:-1])  # (J, 2), deterministic
    r = ped.shape.radius + planar.radius
    hits = np.linalg.norm(q - o[:, :, None], axis=1) < r
    worst = _check_mc(hits, P, f"crossing disc, {bound}")
    # Not far in free space (measured 0.07 p for the ellipsoid, 0.62 p for the half-space).
    assert worst > (0.02 if bound == "ellipsoid" else 0.2) * P


@pytest.mark.parametrize("bound", ["ellipsoid", "halfspace"])
def test_tracked_obstacle_boundary_target_keeps_p(planar, planar_static, bound):
    """An obstacle known only through a constant-velocity track (10 Hz, σ = 0.1 m): its true
    motion is sampled from the track's own model, independently of the robot's loop."""
    rng = np.random.default_rng(77)
    track = ConstantVelocityFilter(
        np.array([3.0, -3.0, 0.0, 1.4]), np.diag([0.01, 0.01, 0.04, 0.04]), q=0.01, sigma=0.1
    )
    for _ in range(10):
        track = track.predict(0.1).update(track.mean[:2] + 0.1 * rng.standard_normal(2))
    obstacle = track.as_obstacle(Disc([0.0, 0.0], 0.3))
    base = LQGObstacle(planar, [], p=P, bound=bound, tables=planar_static.tables)
    world = moving_world(base, [obstacle], now=track.time)
    x_hat = np.zeros(4)
    target = _bisect(world, x_hat, np.array([0.5, 0.0]), np.array([4.0, 0.0]))
    tables = planar_static.tables
    N = tables.num_times - 2
    q = _sample_positions(planar.closed_loop, x_hat, target, N, tables.time_step, rng)
    # The obstacle's truth: (position, velocity) ~ N(track mean, P), then white acceleration.
    F, Q = cv_transition(2, tables.time_step, track.q)
    state = track.mean[:, None] + np.linalg.cholesky(track.covariance) @ rng.standard_normal(
        (4, TRIALS)
    )
    chol_q = np.linalg.cholesky(Q)
    r = obstacle.shape.radius + planar.radius
    hits = np.empty((N + 1, TRIALS), dtype=bool)
    for j in range(N + 1):
        hits[j] = np.linalg.norm(q[j] - state[:2], axis=0) < r
        state = F @ state + chol_q @ rng.standard_normal((4, TRIALS))
    worst = _check_mc(hits, P, f"tracked obstacle, {bound}")
    # Not far in free space (measured 0.05 p for the ellipsoid, conservative in 2-D).
    assert worst > (0.02 if bound == "ellipsoid" else 0.2) * P


def _head_on(planar, tables):
    x_a = np.array([-3.0, 0.0, 1.0, 0.0])
    x_b = np.array([3.0, 0.0, -1.0, 0.0])
    return x_a, x_b


def _choose(planar, tables, x_own, partner: Broadcast, free, inside, bound):
    """A robot's boundary target against its partner's broadcast (a world of the peer alone:
    the pair is tested at half of p, the reciprocal split), tested as a team's selector tests
    its peers (``peer_balls``, one ``BallGroup``)."""
    base = LQGObstacle(planar, [], p=P, bound=bound, tables=tables)
    batch = peer_balls(
        partner.tables, partner.x_hat[None], partner.target[None], [partner.radius],
        time=partner.time,
    )  # fmt: skip
    world = moving_world(base, [batch], now=partner.time)
    assert not world.moving and world.groups[0].p == pytest.approx(P / 2)
    return _bisect(world, x_own, free, inside, inside_may_be_free=True)


@pytest.mark.slow
@pytest.mark.parametrize("bound", ["ellipsoid", "halfspace"])
@pytest.mark.parametrize("protocol", ["staggered", "simultaneous"])
def test_two_robots_head_on_keep_the_pairwise_p(planar, planar_static, protocol, bound):
    """Two planar robots on a head-on course, each avoiding the other's broadcast prediction
    with half of the pairwise budget p. Staggered: b decides on a's fresh target, so b's test
    covers the pair flown (guaranteed ≤ p/2). Simultaneous: each decides on the other's
    previous target (not covered by a theorem: measured). Both loops sampled independently."""
    tables = planar_static.tables
    x_a, x_b = _head_on(planar, tables)
    goal_a, goal_b = np.array([3.0, 0.0]), np.array([-3.0, 0.0])
    old_a = Broadcast(x_a, goal_a, tables, planar.radius)
    old_b = Broadcast(x_b, goal_b, tables, planar.radius)
    # Each keeps to its right: a (heading +x) towards −y, b (heading −x) towards +y.
    c_a = _choose(planar, tables, x_a, old_b, np.array([-3.0, -2.5]), goal_a, bound)
    seen_a = Broadcast(x_a, c_a, tables, planar.radius) if protocol == "staggered" else old_a
    c_b = _choose(planar, tables, x_b, seen_a, np.array([3.0, 2.5]), goal_b, bound)
    print(f"targets: a {c_a}, b {c_b}")
    N = tables.num_times - 2
    rng = np.random.default_rng(2012)
    q_a = _sample_positions(planar.closed_loop, x_a, c_a, N, tables.time_step, rng)
    q_b = _sample_positions(planar.closed_loop, x_b, c_b, N, tables.time_step, rng)
    hits = np.linalg.norm(q_a - q_b, axis=1) < 2 * planar.radius
    _check_mc(hits, P, f"two robots, {protocol}, {bound}")
    if protocol == "staggered":
        _check_mc(hits, P / 2, f"two robots, staggered, {bound}, against b's own p/2")


# -- errors -----------------------------------------------------------------------------------
def test_bad_descriptions_name_the_field():
    disc = Disc([0.0, 0.0], 0.5)
    with pytest.raises(LQGObsError, match=r"waypoints: times must be strictly increasing"):
        MovingObstacle(disc, waypoints=[[0.0, 0.0, 0.0], [2.0, 1.0, 0.0], [1.0, 2.0, 0.0]])
    with pytest.raises(LQGObsError, match=r"waypoints: times must be strictly increasing"):
        MovingObstacle(disc, waypoints=[[0.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
    with pytest.raises(LQGObsError, match=r"waypoints must have shape \(w, 3\)"):
        MovingObstacle(disc, waypoints=[[0.0, 0.0, 0.0, 0.0]])
    with pytest.raises(LQGObsError, match=r"waypoints: the position at epoch"):
        MovingObstacle(disc, waypoints=[[0.0, 1.0, 0.0]])
    with pytest.raises(LQGObsError, match=r"velocity must be finite"):
        MovingObstacle(disc, velocity=[np.nan, 0.0])
    with pytest.raises(LQGObsError, match=r"velocity must have shape \(2,\)"):
        MovingObstacle(disc, velocity=[1.0, 0.0, 0.0])
    with pytest.raises(LQGObsError, match=r"acceleration_noise must be finite and >= 0"):
        MovingObstacle(disc, velocity=[1.0, 0.0], acceleration_noise=-1.0)
    with pytest.raises(LQGObsError, match=r"covariance must be positive semidefinite"):
        MovingObstacle(disc, velocity=[1.0, 0.0], covariance=-np.eye(4))
    with pytest.raises(LQGObsError, match="exactly one of velocity, waypoints or predicted"):
        MovingObstacle(disc, velocity=[1.0, 0.0], waypoints=[[0.0, 0.0, 0.0]])
    with pytest.raises(LQGObsError, match="budget_weight"):
        MovingObstacle(disc, velocity=[1.0, 0.0], budget_weight=0.0)
    # A negative velocity component is a motion like any other.
    back = MovingObstacle(disc, velocity=[-1.0, -2.0])
    np.testing.assert_array_equal(back.position([2.0])[0], [-2.0, -4.0])


def test_broadcast_is_only_valid_at_its_time(planar_static, planar):
    tables = planar_static.tables
    peer = peer_obstacle(Broadcast(np.zeros(4), np.ones(2), tables, planar.radius, time=1.0))
    with pytest.raises(LQGObsError, match="broadcast prediction made at 1.0 s"):
        peer.prediction(1.1, tables.times)
    with pytest.raises(LQGObsError, match="3-D but the robot's configuration is 2-D"):
        moving_obstacle_test(
            planar_static, MovingObstacle(Sphere([0, 0, 0], 1.0), velocity=[0, 0, 0]), now=0, p=P
        )
