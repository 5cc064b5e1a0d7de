"""LQG-Obstacle membership against independent oracles: rollouts, exact reference, Drake."""

import tracemalloc
from types import SimpleNamespace

import numpy as np
import pytest
from scipy.linalg import expm
from scipy.spatial.transform import Rotation
from scipy.special import ndtr

from lqgobs_drake import Box, Disc, LQGObsError, LQGObstacle
from lqgobs_drake.core.geometry.shapes import Sphere
from lqgobs_drake.core.model.linear import LinearGaussianModel, closed_loop
from lqgobs_drake.core.obstacle.obstacle import (
    CONTAINS_CHUNK,
    COVARIANCE_FLOOR,
    HALFSPACE_CULL_DISTANCE,
)

try:
    from lqgobs_drake.robots import PlanarRobot
except ImportError:  # the robots package during its move
    from lqgobs_drake.robots.planar import PlanarRobot
from lqgobs_drake.analysis.baseline import BruteForceObstacle

OBSTACLES = [Disc((2.0, 0.3), 0.5), Box((0.5, -2.5), (2.0, 0.8), yaw=0.4)]


@pytest.fixture(scope="module")
def robot():
    return PlanarRobot(radius=0.1)


@pytest.fixture(scope="module")
def lqr_obstacle(robot):
    # The grid-only test: tests/core/test_between_samples.py covers the times between.
    return LQGObstacle(robot, OBSTACLES, p=1.0, between_samples=False)


def _rollout_min_signed_distance(robot, x0, targets, dt, t_end):
    """Fine-step exact rollout of the deterministic closed loop from x = x̂ = x0.

    Returns per target the minimum signed distance to the grown obstacles, the first time
    it is negative (inf if never) and the largest speed along the way.
    """
    loop = robot.closed_loop
    A_cl = robot.A - robot.B @ loop.L
    BE = robot.B @ loop.E
    n = 4
    block = np.zeros((n + 2, n + 2))
    block[:n, :n], block[:n, n:] = A_cl, BE
    step = expm(block * dt)
    F, G = step[:n, :n], step[:n, n:]
    grown = [o.grown(robot.radius) for o in OBSTACLES]
    x = np.repeat(x0[None], targets.shape[0], axis=0)
    min_sd = np.full(targets.shape[0], np.inf)
    first = np.full(targets.shape[0], np.inf)
    vmax = np.zeros(targets.shape[0])
    for k in range(int(round(t_end / dt)) + 1):
        sd = np.min([g.signed_distance(x[:, :2]) for g in grown], axis=0)
        first = np.where((sd < 0) & np.isinf(first), k * dt, first)
        min_sd = np.minimum(min_sd, sd)
        vmax = np.maximum(vmax, np.linalg.norm(x[:, 2:], axis=1))
        x = x @ F.T + targets @ G.T
    return min_sd, first, vmax


@pytest.mark.parametrize("x0", [np.array([0.0, 0.0, 1.0, 0.0]), np.array([-1.0, 1.5, 0.3, -0.8])])
def test_lqr_obstacle_matches_fine_rollout(robot, lqr_obstacle, x0, rng):
    tables = lqr_obstacle.tables
    targets = rng.uniform([-3, -5], [6, 4], size=(400, 2))
    inside = lqr_obstacle.contains(x0, targets)
    # 20 fine steps per grid step, so the grid times are a subset of the rollout's times.
    dt = tables.time_step / 20
    min_sd, first, vmax = _rollout_min_signed_distance(robot, x0, targets, dt, 40.0)
    enters = min_sd < 0
    assert 40 < inside.sum() < 360  # both outcomes well represented
    # Inside ⇒ the rollout enters (grid times are rollout times; 1e-9 m round-off).
    assert np.all(min_sd[inside] < 1e-9)
    # Outside but the rollout enters: only a graze between two grid samples, whose depth is
    # at most v_max Δ / 2, or an entry after the tabulated horizon.
    missed = enters & ~inside
    explained = (-min_sd[missed] <= vmax[missed] * tables.time_step / 2) | (
        first[missed] > tables.horizon
    )
    assert np.all(explained), (targets[missed][~explained], min_sd[missed][~explained])
    assert missed.sum() <= 0.03 * targets.shape[0]


@pytest.mark.parametrize("bound", ["ellipsoid", "halfspace"])
@pytest.mark.parametrize("p", [0.01, 0.05])
def test_fast_membership_equals_exact_reference(robot, bound, p, rng):
    # The reference is exact on the grid, so the grid-only test is compared with it.
    obs = LQGObstacle(robot, OBSTACLES, p=p, bound=bound, between_samples=False)
    x_hat = np.array([0.2, -0.4, 0.9, 0.2])
    targets = rng.uniform([-3, -5], [6, 4], size=(500, 2))
    dist = obs.mahalanobis_distances(obs.means(x_hat, targets))  # (P, J, k), all exact
    ell = dist.min(axis=0) < obs.radius
    if bound == "ellipsoid":
        reference = ell.any(axis=0)
    else:
        reference = (ell & (ndtr(-dist).sum(axis=0) > p)).any(axis=0)
    np.testing.assert_array_equal(obs.contains(x_hat, targets), reference)


def test_ellipsoid_membership_matches_drake_brute_force(robot, rng):
    obs = LQGObstacle(robot, OBSTACLES, p=0.01, between_samples=False)  # both on the grid
    brute = BruteForceObstacle(obs)
    x_hat = np.array([0.0, 0.0, 1.0, 0.0])
    targets = rng.uniform([-3, -5], [6, 4], size=(150, 2))
    fast = obs.contains(x_hat, targets)
    drake = brute.contains(x_hat, targets)
    dist = obs.mahalanobis_distances(obs.means(x_hat, targets)).min(axis=(0, 1))
    differ = fast != drake
    # Drake's ellipsoid queries are iterative (~1e-5 m); only targets whose distance is within
    # 1e-3 of the threshold r_p may come out differently.
    assert np.all(np.abs(dist[differ] - obs.radius) < 1e-3)
    assert differ.sum() <= 2 and 20 < fast.sum() < 130


def test_nesting_in_p_and_bound(robot, rng):
    x_hat = np.array([0.5, 0.2, 0.7, -0.4])
    targets = rng.uniform([-3, -5], [6, 4], size=(1500, 2))
    tables = None
    previous = None
    for p in (0.01, 0.02, 0.03, 0.05, 0.2, 1.0):
        ell = LQGObstacle(robot, OBSTACLES, p=p, tables=tables)
        tables = ell.tables
        half = LQGObstacle(robot, OBSTACLES, p=p, bound="halfspace", tables=tables)
        e, h = ell.contains(x_hat, targets), half.contains(x_hat, targets)
        assert np.all(e[h]), "halfspace must be contained in ellipsoid"
        if p < 1:
            assert h.sum() < e.sum()  # and strictly tighter here
        if previous is not None:
            assert np.all(previous[e]), f"obstacle for p={p} not inside the smaller p's"
        previous = e


def test_halfspace_outside_targets_satisfy_the_union_bound(robot, rng):
    p = 0.01
    obs = LQGObstacle(robot, OBSTACLES, p=p, bound="halfspace")
    x_hat = np.zeros(4)
    targets = rng.uniform([-3, -5], [6, 4], size=(400, 2))
    out = ~obs.contains(x_hat, targets)
    dist = obs.mahalanobis_distances(obs.means(x_hat, targets[out]))
    per_time_risk = ndtr(-dist).sum(axis=0)
    certified = (per_time_risk <= p) | (dist.min(axis=0) >= obs.radius)
    assert np.all(certified)


def test_furthest_free_is_last_outside(robot, rng):
    obs = LQGObstacle(robot, OBSTACLES, p=0.01)
    targets = np.column_stack([np.linspace(-2, 6, 300), np.full(300, 0.2)])
    x_hat = np.array([0.0, 0.0, 1.0, 0.0])
    inside = obs.contains(x_hat, targets)
    expected = np.flatnonzero(~inside)[-1]
    assert obs.furthest_free(x_hat, targets, chunk=7) == expected
    assert obs.furthest_free(x_hat, targets[inside]) == -1


def test_public_api_example():
    robot = PlanarRobot()
    assert robot.radius == 0.0
    obs = LQGObstacle(robot, [Disc(center=(2.0, 0.3), radius=0.5)], p=0.01)
    inside = obs.contains(np.zeros(4), np.array([[2.0, 0.3], [-3.0, 0.0]]))
    assert inside.dtype == bool and inside.tolist() == [True, False]
    assert obs.radius == pytest.approx(3.0349, abs=1e-4)
    assert obs.halfspace_radius == pytest.approx(2.3263, abs=1e-4)


@pytest.mark.parametrize(
    "kwargs, message",
    [
        ({"p": 0}, r"p must be in \(0, 1\]"),
        ({"p": 1.5}, r"\(0, 1\]"),
        ({"p": "x"}, "number"),
        ({"bound": "box"}, "bound must be one of"),
    ],
)
def test_bad_options_are_refused(kwargs, message):
    with pytest.raises(LQGObsError, match=message):
        LQGObstacle(PlanarRobot(), OBSTACLES, **kwargs)


def test_bad_shapes_are_refused():
    obs = LQGObstacle(PlanarRobot(), OBSTACLES)
    with pytest.raises(LQGObsError, match="x_hat must have shape"):
        obs.contains(np.zeros(3), np.zeros((1, 2)))
    with pytest.raises(LQGObsError, match="targets must have shape"):
        obs.contains(np.zeros(4), np.zeros((2, 3)))
    with pytest.raises(LQGObsError, match="finite"):
        obs.contains(np.full(4, np.nan), np.zeros((1, 2)))
    with pytest.raises(LQGObsError, match="3-D but the robot"):
        LQGObstacle(PlanarRobot(), [Box((0, 0, 0), (1, 1, 1))])
    assert obs.contains(np.zeros(4), np.zeros((0, 2))).shape == (0,)


# -- culling, broad phase, chunking and copies: never a different answer ---------------------


def _double_integrator_robot(dim: int, radius: float = 0.1):
    """A d-D double integrator (the planar robot's model in d dimensions) with a disc radius."""
    eye, Z = np.eye(dim), np.zeros((dim, dim))
    C = np.hstack([eye, Z])
    model = LinearGaussianModel(
        A=np.block([[Z, eye], [Z, Z]]),
        B=np.vstack([Z, eye]),
        C=C,
        H=C,
        motion_noise=0.01 * np.eye(2 * dim),
        measurement_noise=0.01 * eye,
        Q=eye,
        R=eye,
        name=f"double integrator {dim}-D",
    )
    return SimpleNamespace(closed_loop=closed_loop(model), radius=radius, num_configurations=dim)


@pytest.fixture(scope="module")
def robots(robot):
    return {2: robot, 3: _double_integrator_robot(3)}


@pytest.fixture(scope="module")
def shared_tables(robots):
    return {d: LQGObstacle(r, []).tables for d, r in robots.items()}


def _random_world(rng, dim, count, span):
    """``count`` discs/spheres and rotated boxes with centres in [-span, span]^d."""
    out = []
    for _ in range(count):
        center = rng.uniform(-span, span, dim)
        if rng.random() < 0.5:
            out.append((Disc if dim == 2 else Sphere)(center, rng.uniform(0.1, 0.6)))
        elif dim == 2:
            out.append(Box(center, rng.uniform(0.1, 1.5, 2), yaw=rng.uniform(0, np.pi)))
        else:
            rot = Rotation.random(random_state=int(rng.integers(1 << 30))).as_matrix()
            out.append(Box(center, rng.uniform(0.1, 1.5, 3), rotation=rot))
    return out


def _random_queries(rng, dim, count):
    """Estimates x̂ (n,) and targets (count, d) around them."""
    pos = rng.uniform(-3, 3, dim)
    x_hat = np.concatenate([pos, rng.normal(scale=0.7, size=dim)])
    return x_hat, pos + rng.uniform(-6, 6, size=(count, dim))


#: Half-widths (m) that leave both outcomes well represented for targets within 6 m of x̂.
WORLD_SPAN = {(2, 50): 15.0, (2, 500): 50.0, (3, 50): 10.0, (3, 500): 25.0}


def _culled_answers(robot, world, kwargs, queries) -> np.ndarray:
    """Membership of every query ``(x_hat, targets)`` with culling, asserted identical (not
    close: a culled primitive provably cannot change the answer) to the answers without it."""
    culled = LQGObstacle(robot, world, **kwargs)
    reference = LQGObstacle(robot, world, culling=False, **kwargs)
    answers = []
    for x_hat, targets in queries:
        inside = culled.contains(x_hat, targets)
        np.testing.assert_array_equal(inside, reference.contains(x_hat, targets))
        answers.append(inside)
    return np.concatenate(answers)


@pytest.mark.parametrize("p", [0.01, 0.2, 1.0])
@pytest.mark.parametrize("bound", ["ellipsoid", "halfspace"])
@pytest.mark.parametrize("count", [50, 500])
@pytest.mark.parametrize("dim", [2, 3])
def test_culling_never_changes_membership(robots, shared_tables, dim, count, bound, p, rng):
    world = _random_world(rng, dim, count, WORLD_SPAN[dim, count])
    kwargs = {"p": p, "bound": bound, "tables": shared_tables[dim]}
    queries = [_random_queries(rng, dim, 150) for _ in range(2)]
    answers = _culled_answers(robots[dim], world, kwargs, queries)
    assert 0 < answers.sum() < answers.size  # both outcomes represented


@pytest.mark.parametrize("bound", ["ellipsoid", "halfspace"])
@pytest.mark.parametrize("dim", [2, 3])
def test_culling_a_world_of_one_primitive_never_changes_membership(
    robots, shared_tables, dim, bound, rng
):
    # A world of one primitive (every moving obstacle's test) culls by its own short path:
    # the same answers as no culling, with the primitive near some targets and far from others.
    kwargs = {"p": 0.05, "bound": bound, "tables": shared_tables[dim]}
    answers = np.concatenate(
        [
            _culled_answers(
                robots[dim], _random_world(rng, dim, 1, 4.0), kwargs,
                [_random_queries(rng, dim, 60)],
            )
            for _ in range(12)
        ]
    )  # fmt: skip
    assert 0 < answers.sum() < answers.size  # both outcomes represented


@pytest.mark.parametrize("p", [0.01, 0.2, 1.0])
@pytest.mark.parametrize("dim", [2, 3])
def test_ellipsoid_union_equals_loop_over_single_primitives(robots, shared_tables, dim, p, rng):
    # With the ellipsoid bound (and p = 1) the obstacle of a union is the union of obstacles.
    world = _random_world(rng, dim, 80, WORLD_SPAN[dim, 50])
    tables = shared_tables[dim]
    obs = LQGObstacle(robots[dim], world, p=p, tables=tables)
    singles = [LQGObstacle(robots[dim], [o], p=p, tables=tables, culling=False) for o in world]
    x_hat, targets = _random_queries(rng, dim, 200)
    brute = np.zeros(targets.shape[0], dtype=bool)
    for single in singles:
        brute |= single.contains(x_hat, targets)
    np.testing.assert_array_equal(obs.contains(x_hat, targets), brute)
    assert 0 < brute.sum() < brute.size


@pytest.mark.parametrize("bound", ["ellipsoid", "halfspace"])
@pytest.mark.parametrize("dim", [2, 3])
def test_culled_membership_equals_exact_distances(robots, shared_tables, dim, bound, rng):
    p = 0.05
    world = _random_world(rng, dim, 50, WORLD_SPAN[dim, 50])
    obs = LQGObstacle(
        robots[dim], world, p=p, bound=bound, tables=shared_tables[dim], between_samples=False
    )
    x_hat, targets = _random_queries(rng, dim, 100 if dim == 2 else 50)
    dist = obs.mahalanobis_distances(obs.means(x_hat, targets))  # (P, J, k), all exact
    ell = dist.min(axis=0) < obs.radius
    risk = ndtr(-dist).sum(axis=0)
    reference = (ell if bound == "ellipsoid" else ell & (risk > p)).any(axis=0)
    inside = obs.contains(x_hat, targets)
    # Ties only: the exact distances converge to 1e-12 relative, and the fast path bounds a
    # term Φ(−D) < 1e-9 by Φ(−D_lower), so only a target with some D within 1e-9 of r_p or a
    # risk within P · 1e-9 of p may differ.
    tie = (np.abs(dist.min(axis=0) - obs.radius) < 1e-9).any(axis=0)
    if bound == "halfspace":
        tie |= (np.abs(risk - p) < dist.shape[0] * 1e-9).any(axis=0)
    assert np.all(tie[inside != reference])
    assert 0 < reference.sum() < reference.size


def test_far_halfspace_risk_is_exactly_zero():
    # The half-space culling omits only terms Φ(−D), D ≥ 40, that the sum adds as 0.0.
    assert ndtr(-HALFSPACE_CULL_DISTANCE) == 0.0
    assert np.all(ndtr(-np.linspace(HALFSPACE_CULL_DISTANCE, 1e6, 1001)) == 0.0)


@pytest.mark.parametrize("bound", ["ellipsoid", "halfspace"])
@pytest.mark.parametrize("count", [20, 120])
@pytest.mark.parametrize("dim", [2, 3])
def test_risk_leaves_out_only_terms_that_are_exactly_zero(robots, shared_tables, dim, count,
                                                          bound, rng):  # fmt: skip
    # Oracle: the risk from the exact distances to every primitive (none left out). Equal bit
    # for bit: a primitive beyond the half-space reach adds a term of exactly 0.0. Worlds of
    # 20 primitives take the direct path (no broad phase), of 120 the broad phase.
    world = _random_world(rng, dim, count, WORLD_SPAN[dim, 50] * (2 if count < 50 else 4))
    obs = LQGObstacle(robots[dim], world, p=0.05, bound=bound, tables=shared_tables[dim])
    kept = 0
    for _ in range(3):
        x_hat, targets = _random_queries(rng, dim, 15)
        means = obs.means(x_hat, targets)
        dist = obs.mahalanobis_distances(means)  # (P, J, k)
        np.testing.assert_array_equal(obs.risk(x_hat, targets), obs.risk_of_distances(dist))
        flat = means.reshape(-1, dim)
        near = obs._within_reach(flat.min(axis=0), flat.max(axis=0), obs._halfspace_reach)
        np.testing.assert_array_equal(
            near, obs.broadphase.query(flat.min(axis=0), flat.max(axis=0), obs._halfspace_reach)
        )
        assert np.all(dist[np.setdiff1d(np.arange(count), near)] >= HALFSPACE_CULL_DISTANCE)
        kept += near.size
    assert 0 < kept < 3 * count  # some primitives are left out, some are not


def test_broad_phase_skips_far_primitives(robot, rng):
    far = _random_world(rng, 2, 2000, 100.0)
    far = [o for o in far if np.all(np.abs(o.center) > 30.0)]
    obs = LQGObstacle(robot, OBSTACLES + far, p=0.01)
    x_hat = np.array([0.2, -0.4, 0.9, 0.2])
    targets = rng.uniform([-3, -5], [6, 4], size=(300, 2))
    means = obs.tables.means_cm(x_hat, targets)
    lo, hi = means.min(axis=(1, 2)), means.max(axis=(1, 2))
    assert obs.broadphase.query(lo, hi, obs.reach).tolist() == [0, 1]  # only the near two
    near_only = LQGObstacle(robot, OBSTACLES, p=0.01, tables=obs.tables)
    np.testing.assert_array_equal(obs.contains(x_hat, targets), near_only.contains(x_hat, targets))


@pytest.mark.parametrize("bound", ["ellipsoid", "halfspace"])
def test_chunked_contains_equals_unchunked(robot, bound, rng):
    world = OBSTACLES + _random_world(rng, 2, 30, 12.0)
    obs = LQGObstacle(robot, world, p=0.02, bound=bound)
    x_hat = np.array([0.5, 0.2, 0.7, -0.4])
    targets = rng.uniform([-6, -6], [6, 6], size=(5000, 2))
    whole = obs.contains(x_hat, targets, chunk=10**9)
    for chunk in (CONTAINS_CHUNK, 997, 1):
        if chunk == 1:
            # One target at a time: the slowest split, checked on a subset.
            np.testing.assert_array_equal(obs.contains(x_hat, targets[:200], chunk=1), whole[:200])
        else:
            np.testing.assert_array_equal(obs.contains(x_hat, targets, chunk=chunk), whole)
    assert 0 < whole.sum() < whole.size


def test_contains_memory_is_bounded_by_the_chunk(robot, rng):
    obs = LQGObstacle(robot, OBSTACLES, p=0.01)
    x_hat = np.array([0.2, -0.4, 0.9, 0.2])
    targets = rng.uniform([-3, -5], [6, 4], size=(100_000, 2))
    tracemalloc.start()
    try:
        obs.contains(x_hat, targets)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    # Unchunked, the means alone would be 100,000 · J · d · 8 bytes ≈ 200 MB; a chunk of 4096
    # targets needs ≈ 20 MB, so 60 MB leaves room for numpy's temporaries without allowing
    # memory that grows with the number of targets.
    assert peak < 60e6


def test_with_obstacles_equals_a_fresh_obstacle(robot, rng):
    first = LQGObstacle(robot, OBSTACLES, p=0.03, bound="halfspace")
    other = _random_world(rng, 2, 30, 12.0)
    copy = first.with_obstacles(other)
    fresh = LQGObstacle(robot, other, p=0.03, bound="halfspace", tables=first.tables)
    assert copy.tables is first.tables and copy.metric is first.metric
    assert copy.robot is first.robot and (copy.p, copy.bound) == (first.p, first.bound)
    assert (copy.radius, copy.halfspace_radius, copy.reach) == (
        fresh.radius,
        fresh.halfspace_radius,
        fresh.reach,
    )
    assert copy.workspace_obstacles == other and len(copy.obstacles) == len(other)
    x_hat = np.array([0.5, 0.2, 0.7, -0.4])
    targets = rng.uniform([-6, -6], [6, 6], size=(400, 2))
    np.testing.assert_array_equal(copy.contains(x_hat, targets), fresh.contains(x_hat, targets))
    path = np.column_stack([np.linspace(-2, 6, 80), np.full(80, 0.2)])
    assert copy.furthest_free(x_hat, path) == fresh.furthest_free(x_hat, path)
    means = fresh.means(x_hat, targets[:7])
    np.testing.assert_array_equal(
        copy.mahalanobis_distances(means), fresh.mahalanobis_distances(means)
    )
    # The original is untouched.
    assert first.workspace_obstacles == OBSTACLES
    np.testing.assert_array_equal(
        first.contains(x_hat, targets),
        LQGObstacle(robot, OBSTACLES, p=0.03, bound="halfspace").contains(x_hat, targets),
    )


def test_metric_lives_on_the_tables(robot):
    import dataclasses

    from lqgobs_drake.core.obstacle import obstacle as obstacle_module

    assert not hasattr(obstacle_module, "_METRIC_CACHE")
    a = LQGObstacle(robot, OBSTACLES, p=0.01)
    b = LQGObstacle(robot, OBSTACLES[:1], p=0.2, bound="halfspace", tables=a.tables)
    assert a.metric is b.metric is a.tables.metric.W
    metric = a.tables.metric
    sigma = a.tables.Sigma_q + COVARIANCE_FLOOR * np.eye(2)
    # Inverse to round-off: Σ_q's condition number is below 1e4 here, so 1e-9 is ample.
    np.testing.assert_allclose(metric.W @ sigma, np.broadcast_to(np.eye(2), sigma.shape), atol=1e-9)
    np.testing.assert_allclose(metric.sqrt_w_min**2, np.linalg.eigvalsh(metric.W)[:, 0], rtol=1e-12)
    scaled = dataclasses.replace(a.tables, Sigma_q=4.0 * a.tables.Sigma_q)
    assert scaled.metric is not metric
    np.testing.assert_allclose(scaled.metric.sqrt_w_max, metric.sqrt_w_max / 2, rtol=1e-9)


def test_furthest_free_search_hint_never_changes_the_answer(robot, rng):
    obs = LQGObstacle(robot, OBSTACLES, p=0.01)
    reference = LQGObstacle(robot, OBSTACLES, p=0.01, tables=obs.tables)
    x_hat = np.array([0.0, 0.0, 1.0, 0.0])
    for trial in range(12):
        # Paths that end free and paths that end blocked, in a random order.
        end = rng.uniform([-3, -4], [6, 4])
        path = np.linspace(rng.uniform([-3, -4], [6, 4]), end, 60)
        if trial % 3 == 0:
            path = np.vstack([path, [[2.0, 0.3]]])  # ends inside the disc
        inside = reference.contains(x_hat, path)
        expected = int(np.flatnonzero(~inside)[-1]) if (~inside).any() else -1
        assert obs.furthest_free(x_hat, path, chunk=int(rng.integers(1, 30))) == expected


# -- per-rotation box matrices and copies for other tables: the same answers -----------------


def _mixed_world(rng, dim, count, span):
    """``_random_world`` plus axis-aligned boxes, several of one rotation (shared matrices)."""
    world = _random_world(rng, dim, count, span)
    rot = (
        np.array([[np.cos(0.4), -np.sin(0.4)], [np.sin(0.4), np.cos(0.4)]])
        if dim == 2
        else Rotation.from_euler("z", 0.4).as_matrix()
    )
    for _ in range(count // 2):
        center = rng.uniform(-span, span, dim)
        size = rng.uniform(0.1, 1.5, dim)
        world.append(Box(center, size) if rng.random() < 0.5 else Box(center, size, rotation=rot))
    return world


@pytest.mark.parametrize("p", [0.01, 0.2, 1.0])
@pytest.mark.parametrize("bound", ["ellipsoid", "halfspace"])
@pytest.mark.parametrize("dim", [2, 3])
def test_shared_box_matrices_equal_the_per_box_reference(robots, shared_tables, dim, bound, p, rng):
    """Boxes of one rotation share their face solvers and box-frame metrics; the answers are
    those of matrices built for every box alone (``_reference_contains``), between the
    tabulated times (the default) and on the grid alone."""
    counts = []
    for between in (True, False):
        for _ in range(3):
            world = _mixed_world(rng, dim, 40, WORLD_SPAN[dim, 50])
            obstacle = LQGObstacle(
                robots[dim], world, p=p, bound=bound, tables=shared_tables[dim],
                between_samples=between,
            )  # fmt: skip
            x_hat, targets = _random_queries(rng, dim, 300)
            fast = obstacle.contains(x_hat, targets)
            np.testing.assert_array_equal(fast, obstacle._reference_contains(x_hat, targets))
            counts.append(fast.sum())
            # Building them in advance changes nothing either.
            obstacle.prepare()
            np.testing.assert_array_equal(obstacle.contains(x_hat, targets), fast)
    assert 0 < sum(counts) < 6 * 300  # both outcomes represented


@pytest.mark.parametrize("bound", ["ellipsoid", "halfspace"])
def test_with_tables_equals_a_fresh_obstacle(robot, bound, rng):
    """``with_tables`` (another loop's tables, e.g. degraded ones) shares the grown primitives
    and the broad phase and answers as a freshly built obstacle on those tables."""
    world = _mixed_world(rng, 2, 30, 10.0)
    first = LQGObstacle(robot, world, p=0.03, bound=bound)
    first.prepare()
    sigma = first.tables.Sigma_q.copy()
    dP = 0.05 * np.eye(4)
    sigma[:-1] += 0.05 * np.eye(2)
    other = first.tables.with_initial_covariance_change(sigma, dP)
    for tables in (first.tables, other):
        copy = first.with_tables(robot, tables)
        fresh = LQGObstacle(robot, world, p=0.03, bound=bound, tables=tables)
        assert copy.obstacles is first.obstacles and copy.broadphase is first.broadphase
        assert copy.tables is tables and copy.reach == fresh.reach
        x_hat = np.array([0.5, 0.2, 0.7, -0.4])
        targets = rng.uniform([-6, -6], [6, 6], size=(400, 2))
        inside = copy.contains(x_hat, targets)
        np.testing.assert_array_equal(inside, fresh.contains(x_hat, targets))
        assert 0 < inside.sum() < inside.size
        means = fresh.means(x_hat, targets[:5])
        np.testing.assert_array_equal(
            copy.mahalanobis_distances(means), fresh.mahalanobis_distances(means)
        )
    # Another radius: the primitives are grown again.
    bigger = SimpleNamespace(closed_loop=robot.closed_loop, radius=0.3, num_configurations=2)
    copy = first.with_tables(bigger, first.tables)
    fresh = LQGObstacle(bigger, world, p=0.03, bound=bound, tables=first.tables)
    x_hat, targets = np.zeros(4), rng.uniform(-6, 6, size=(300, 2))
    np.testing.assert_array_equal(copy.contains(x_hat, targets), fresh.contains(x_hat, targets))


@pytest.mark.parametrize("p", [0.5, 0.7, 0.99])
def test_halfspace_mean_inside_is_inside_for_large_p(p):
    """For p ≥ ½ the half-space term of a mean inside a primitive is 1, not Φ(0) = ½: a
    target that puts the robot's mean inside an obstacle for good is in the LQG-Obstacle for
    every p < 1 (a robot at rest aims at the disc's centre)."""
    from lqgobs_drake.core.geometry.shapes import Disc
    from lqgobs_drake.robots.planar import PlanarRobot

    robot = PlanarRobot(radius=0.1)
    obstacle = LQGObstacle(robot, [Disc((3.0, 0.0), 0.5)], p=p, bound="halfspace")
    x_hat = np.zeros(4)
    assert obstacle.contains(x_hat, np.array([[3.0, 0.0]]))[0]
    assert not obstacle.contains(x_hat, np.array([[-3.0, 0.0]]))[0]
    assert obstacle.risk(x_hat, np.array([[3.0, 0.0]]))[-1, 0] == 1.0


@pytest.mark.parametrize("dof", [1, 2, 3, 4, 6])
def test_chi2_survival_matches_scipy(dof):
    """``chi2_sf`` (closed forms for 2 and 3 degrees of freedom) against scipy.stats'
    ``chi2.sf`` from 0 to deep in the tail (1e-304 at x = 1400), to 1e-13 relative (the
    closed forms' round-off is a few 1e-15), and exactly 0 at x = ∞."""
    from scipy.stats import chi2

    from lqgobs_drake.core.obstacle.obstacle import chi2_sf

    x = np.concatenate([[0.0], np.geomspace(1e-8, 1400.0, 400)])
    np.testing.assert_allclose(chi2_sf(dof, x), chi2.sf(x, dof), rtol=1e-13, atol=0)
    assert chi2_sf(dof, np.inf) == 0.0
