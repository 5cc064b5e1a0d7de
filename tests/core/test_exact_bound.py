"""``bound="exact"`` of the LQG-Obstacle (``core.obstacle.exact_bound``).

Tolerances. Set inclusions (exact ⊆ halfspace ⊆ ellipsoid) are exact: the exact terms are
``min(Φ(−D_i), P̂_i)`` of the very half-space terms, summed in the same order, so no slack.
Monte Carlo checks use 10⁶ seeded samples and 4 standard errors (SE) either side, a false
failure about once in 16,000 runs per check; the upper side adds the method's certified
tightness (2-D: ``max(1e-4 P, 1e-7)``; 3-D, at the cell cap: 1.5 % for the sphere, 1 % for the
box, as measured in tests/core/test_exact.py). The boundary Monte Carlo uses 100,000 exact
trials of the linear Gaussian loop: at a peak near p = 0.01 the SE is ≈ 3e-4 = 0.03 p, so the
window [0.8 p, p] holds the peak with ≥ 4 SE to spare below (the analytic peak is ≈ 1.0 p) and
"≤ p" is checked as ≤ p + 4 SE (the peak of 300 sampled instants can exceed its mean).
"""

import numpy as np
import pytest
from pydrake.math import RollPitchYaw, RotationMatrix

from lqgobs_drake.analysis.bench import compare_bounds, record_cycles
from lqgobs_drake.core.geometry import exact
from lqgobs_drake.core.geometry.shapes import Box, Disc, Sphere, rotation_from_yaw
from lqgobs_drake.core.obstacle.obstacle import LQGObstacle
from lqgobs_drake.experiments.collision_probability import run_collision_probability
from lqgobs_drake.robots import PlanarRobot, Point3DRobot
from lqgobs_drake.scenario import load_scenario

MC_SAMPLES = 10**6
Z = 4.0


def _rot3(a, b, c):
    """Rz(c) Ry(b) Rx(a): roll a, pitch b, yaw c (rad)."""
    return RotationMatrix(RollPitchYaw(a, b, c)).matrix()


def _world(rng, dim, count):
    out = []
    for _ in range(count):
        c = rng.uniform(0.5, 3.5, dim) * np.r_[1.0, rng.choice([-1, 1]), 1.0][:dim]
        if rng.random() < 0.5:
            r = rng.uniform(0.2, 0.6)
            out.append(Disc(c, r) if dim == 2 else Sphere(c, r))
        elif dim == 2:
            out.append(Box(c, rng.uniform(0.2, 1.0, 2), yaw=rng.uniform(0, np.pi)))
        else:
            out.append(Box(c, rng.uniform(0.2, 1.0, 3), rotation=_rot3(*rng.uniform(-3, 3, 3))))
    return out


@pytest.mark.parametrize("dim", [2, 3])
@pytest.mark.parametrize("between", [False, True])
def test_exact_within_halfspace_within_ellipsoid(dim, between):
    rng = np.random.default_rng(10 + dim)
    robot = PlanarRobot() if dim == 2 else Point3DRobot()
    n = robot.closed_loop.model.num_states
    strict = 0
    for _ in range(2 if dim == 2 else 1):
        world = _world(rng, dim, 4)
        targets = rng.uniform(-1.0, 4.5, size=(80 if dim == 2 else 40, dim))
        x_hat = np.zeros(n)
        for p in (0.01, 0.05, 0.2):
            sets = {
                b: LQGObstacle(robot, world, p=p, bound=b, between_samples=between).contains(
                    x_hat, targets
                )
                for b in ("ellipsoid", "halfspace", "exact")
            }
            assert not np.any(sets["exact"] & ~sets["halfspace"])
            assert not np.any(sets["halfspace"] & ~sets["ellipsoid"])
            strict += int(np.sum(sets["halfspace"] & ~sets["exact"]))
            if between:  # documented: the between-samples test certifies as half-space does
                np.testing.assert_array_equal(sets["exact"], sets["halfspace"])
    if not between:
        assert strict > 0  # on the grid the exact bound frees targets the half-space keeps


def test_exact_risk_below_halfspace_and_matches_contains():
    robot = PlanarRobot()
    world = [Disc([2.0, 0.3], 0.5), Box([2.2, -0.9], [0.6, 0.5], yaw=0.4)]
    targets = np.stack([np.linspace(0.5, 3.0, 16), np.full(16, -0.2)], axis=1)
    x_hat = np.zeros(robot.closed_loop.model.num_states)
    hs = LQGObstacle(robot, world, p=0.01, bound="halfspace", between_samples=False)
    ex = LQGObstacle(robot, world, p=0.01, bound="exact", between_samples=False)
    r_hs, r_ex = hs.risk(x_hat, targets), ex.risk(x_hat, targets)
    assert r_ex.shape == r_hs.shape == (robot_times(ex), 16)
    assert np.all(r_ex <= r_hs + 1e-15)
    # Where the ellipsoid test says inside, contains is "exact risk > p at some time"; the
    # risk uses exact distances, the hot path the bracket (same terms above 1e-9), so only
    # targets with their peak risk within 1e-6 of p could differ.
    peak = r_ex.max(axis=0)
    clear = np.abs(peak - 0.01) > 1e-6
    ell = LQGObstacle(robot, world, p=0.01, between_samples=False).contains(x_hat, targets)
    np.testing.assert_array_equal(ex.contains(x_hat, targets)[clear], ((peak > 0.01) & ell)[clear])


def robot_times(obstacle):
    return obstacle.tables.num_times


def test_copies_and_furthest_free_keep_the_exact_bound():
    robot = PlanarRobot()
    world = [Disc([2.0, 0.1], 0.5)]
    ex = LQGObstacle(robot, world, p=0.01, bound="exact", between_samples=False)
    x_hat = np.zeros(robot.closed_loop.model.num_states)
    targets = np.stack([np.linspace(0.0, 3.0, 61), np.zeros(61)], axis=1)
    inside = ex.contains(x_hat, targets)
    free = np.flatnonzero(~inside)
    assert ex.furthest_free(x_hat, targets) == free[-1]
    assert ex.with_tables(robot, ex.tables).bound == "exact"
    np.testing.assert_array_equal(ex.with_tables(robot, ex.tables).contains(x_hat, targets), inside)
    moved = ex.with_obstacles([Disc([2.0, 0.1], 0.5)])
    np.testing.assert_array_equal(moved.contains(x_hat, targets), inside)
    unculled = LQGObstacle(robot, world, p=0.01, bound="exact", between_samples=False, culling=0)
    np.testing.assert_array_equal(unculled.contains(x_hat, targets), inside)


# -- per-primitive probability against Monte Carlo ---------------------------------------
SIGMA_2D = rotation_from_yaw(0.7) @ np.diag([0.5**2, 0.15**2]) @ rotation_from_yaw(0.7).T
SIGMA_3D = _rot3(-0.2, 0.9, 0.3) @ np.diag([0.4, 0.2, 0.1]) ** 2 @ _rot3(-0.2, 0.9, 0.3).T
R3 = _rot3(0.4, -0.3, 0.8)
CASES = {
    "disc": (Disc([0.0, 0.0], 1.0), SIGMA_2D, [1.3, 0.4], lambda q: np.maximum(1e-4 * q, 1e-7)),
    "box2": (Box([0.0, 0.0], [2.0, 1.0], yaw=0.4), SIGMA_2D, [1.2, 0.9], lambda q: 1e-7),
    "sphere": (Sphere([0.0, 0.0, 0.0], 1.0), SIGMA_3D, [0.9, 0.9, 0.2], lambda q: 0.015 * q),
    "box3": (Box([0, 0, 0], [2.0, 1.2, 0.8], rotation=R3), SIGMA_3D, [1.2, 0.3, -0.2], 0.01),
}


def _inside(obs, x):
    if isinstance(obs, Box):
        return np.all(np.abs(obs.to_box_frame(x)) <= obs.half_size, axis=1)
    return np.sum((x - obs.center) ** 2, axis=1) <= obs.radius**2


@pytest.mark.parametrize("name", list(CASES))
def test_primitive_probability_against_monte_carlo(name):
    obs, sigma, mean, tight = CASES[name]
    tight = tight if callable(tight) else (lambda q, t=tight: t * q)
    mean = np.asarray(mean, dtype=float)
    x = np.random.default_rng(hash(name) % 2**32).multivariate_normal(mean, sigma, MC_SAMPLES)
    mc = float(np.mean(_inside(obs, x)))
    se = np.sqrt(mc * (1 - mc) / MC_SAMPLES)
    bound = exact.primitive_probability(obs, mean[None], sigma)[0]
    assert 1e-3 < mc < 0.5
    assert bound >= mc - Z * se  # an upper bound
    assert bound <= mc + Z * se + tight(mc)


def test_box3_far_tail_uses_the_mahalanobis_half_space():
    """The 3-D box's envelope is loose where its slices' probabilities are at rounding level;
    the Mahalanobis half-space cap keeps the result at most Φ(−D) (it was up to 0.03 where
    the exact value is below 1e-30)."""
    obs = Box([0, 0, 0], [2.0, 1.2, 0.8], rotation=R3)
    means = np.array([[3.0, 2.5, 1.5], [0.0, 3.0, 0.0], [4.0, 0.0, 2.0]])
    bound = exact.primitive_probability(obs, means, SIGMA_3D)
    cap = exact.mahalanobis_tail(obs, means, SIGMA_3D[None])
    assert np.all(bound <= cap)
    assert np.all(cap < 1e-6)


# -- the boundary target of the disc setting ---------------------------------------------
@pytest.mark.slow
def test_peak_probability_at_the_exact_boundary_is_near_p():
    p, trials = 0.01, 100_000
    res = run_collision_probability(trials=trials, p=p, bound="exact", seed=3, progress=False)
    peak, se = res["max_instant_probability"], res["max_instant_stderr"]
    assert 0.8 * p <= peak <= p + Z * se
    assert se < 0.04 * p
    # the analytic peak (quadrature) is the bound's p up to the bisection tolerance and the
    # exact bound's certified tightness
    assert 0.99 * p <= res["analytic_max_instant_probability"] <= p
    assert res["max_bound_risk"] <= p


# -- the bench's comparison --------------------------------------------------------------
def test_bench_reports_the_exact_bounds_cost():
    scenario = load_scenario("disc")
    calls = record_cycles(scenario, seed=0)[:20]
    grid = compare_bounds(scenario, calls, repeats=1, between_samples=False)
    for key in ("halfspace_ms_median", "exact_ms_median", "halfspace_ms_p95", "exact_ms_p95"):
        assert grid[key] > 0
    assert grid["ratio_median"] == pytest.approx(
        grid["exact_ms_median"] / grid["halfspace_ms_median"]
    )
    assert 0.0 <= grid["same_choice"] <= 1.0 and grid["between_samples"] is False


# -- the boxes' cheap bounds ------------------------------------------------------------------
def test_bivariate_normal_cdf_against_scipy():
    """Owen's-T formula against scipy's bivariate normal CDF (1e-9 absolute: both are exact
    to round-off here), the ill-conditioned cases falling back to the bound min(Φ(h), Φ(k))."""
    from scipy.special import ndtr
    from scipy.stats import multivariate_normal

    from lqgobs_drake.core.obstacle.exact_bound import bivariate_normal_cdf

    rng = np.random.default_rng(2)
    h, k = rng.normal(scale=2.0, size=(2, 200))
    rho = rng.uniform(-0.99, 0.99, size=200)
    got = bivariate_normal_cdf(h, k, rho)
    want = [
        multivariate_normal(mean=[0.0, 0.0], cov=[[1.0, r], [r, 1.0]]).cdf([a, b])
        for a, b, r in zip(h, k, rho, strict=True)
    ]
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-9)
    edge = bivariate_normal_cdf(np.array([0.0, 1.0]), np.array([-1.0, 2.0]), np.array([0.3, 1.0]))
    np.testing.assert_array_equal(edge, np.minimum(ndtr([0.0, 1.0]), ndtr([-1.0, 2.0])))


@pytest.mark.parametrize("dim", [2, 3])
def test_box_cheap_bounds_bracket_monte_carlo(dim):
    """``box_lower_probability`` ≤ P(q ∈ box) ≤ ``box_upper_probability`` against 10⁶ seeded
    samples per case (4 SE either side), for means beside a facet, an edge and a corner of
    rotated boxes with correlated covariances; beside an edge the upper bound is well below
    the half-space term Φ(−D) (what makes it worth having), and beside a facet the lower bound
    is within 10 % of the probability (what lets it decide)."""
    from scipy.special import ndtr

    from lqgobs_drake.core.obstacle.exact_bound import box_lower_probability, box_upper_probability

    rng = np.random.default_rng(7 + dim)
    rot = rotation_from_yaw(0.4) if dim == 2 else _rot3(0.3, -0.5, 0.8)
    box = Box(np.full(dim, 1.0), np.r_[2.0, 1.0, 1.5][:dim], rotation=rot)
    A = rng.normal(size=(dim, dim))
    sigma = 0.04 * (A @ A.T / dim + 0.5 * np.eye(dim))
    h = box.half_size
    local = {
        "facet": np.r_[h[0] + 0.15, 0.0, 0.0][:dim],
        "edge": np.r_[h[0] + 0.1, h[1] + 0.1, 0.0][:dim],
        "corner": h + 0.1,
    }
    W = np.linalg.inv(sigma)
    for name, q in local.items():
        mean = box.center + rot @ q
        samples = rng.multivariate_normal(mean, sigma, size=MC_SAMPLES)
        inside = np.all(np.abs(box.to_box_frame(samples)) <= h, axis=-1)
        p_mc = inside.mean()
        se = np.sqrt(max(p_mc * (1 - p_mc), 1e-12) / MC_SAMPLES)
        low = box_lower_probability(box, mean[None], sigma[None])[0]
        up = box_upper_probability(box, mean[None], sigma[None])[0]
        assert low <= p_mc + Z * se, (name, low, p_mc)
        assert up >= p_mc - Z * se, (name, up, p_mc)
        if name == "edge":
            D = box.mahalanobis_distance(mean[None, None], W[None])[0, 0]
            assert up < 0.8 * ndtr(-D), (up, ndtr(-D))
        if name == "facet":
            assert low >= 0.9 * p_mc - Z * se, (low, p_mc)


def test_two_d_box_bounds_are_its_exact_probability():
    """A 2-D box's cheap bounds are its exact probability (to ``RECTANGLE_ATOL``): against
    scipy's bivariate normal CDF at the four corners (an independent algorithm) and against
    ``core.geometry.exact``'s polygon integral, for rotated boxes and correlated covariances."""
    from scipy.stats import multivariate_normal

    from lqgobs_drake.core.obstacle.exact_bound import (
        RECTANGLE_ATOL,
        box_lower_probability,
        box_upper_probability,
    )

    rng = np.random.default_rng(4)
    for _ in range(30):
        box = Box(rng.normal(size=2), rng.uniform(0.2, 2.0, 2), yaw=rng.uniform(-3, 3))
        A = rng.normal(size=(2, 2))
        sigma = 0.05 * (A @ A.T + 0.3 * np.eye(2))
        mean = box.center + rng.normal(size=2) * 1.2
        q = box.to_box_frame(mean[None])[0]
        S = box.rotation.T @ sigma @ box.rotation
        mvn = multivariate_normal(mean=q, cov=S)
        h = box.half_size
        want = mvn.cdf(h) - mvn.cdf([-h[0], h[1]]) - mvn.cdf([h[0], -h[1]]) + mvn.cdf(-h)
        low = box_lower_probability(box, mean[None], sigma[None])[0]
        up = box_upper_probability(box, mean[None], sigma[None])[0]
        assert low <= up and up - low <= 2 * RECTANGLE_ATOL + 1e-12
        assert abs(0.5 * (low + up) - want) < 1e-7  # scipy's CDF: 1e-8-ish absolute
        ref = exact.primitive_probability(box, mean[None], sigma[None], cap=np.ones(1))[0]
        assert abs(0.5 * (low + up) - ref) <= max(1e-4 * ref, 1e-7)  # the polygon's tolerance


@pytest.mark.parametrize("dim", [2, 3])
def test_surely_above_only_where_the_box_holds_more_than_p(dim):
    """``surely_above`` (the exact bound's one-box shortcut) says True only where the box's
    probability exceeds p (10⁶ seeded samples, 4 SE below), and it does decide means inside
    or just outside the box (so the shortcut is used)."""
    from lqgobs_drake.core.model.prediction import COVARIANCE_FLOOR
    from lqgobs_drake.core.obstacle.exact_bound import surely_above

    rng = np.random.default_rng(21 + dim)
    rot = rotation_from_yaw(-0.7) if dim == 2 else _rot3(-0.2, 0.6, 1.1)
    box = Box(np.zeros(dim), np.r_[1.2, 0.6, 0.9][:dim], rotation=rot)
    A = rng.normal(size=(dim, dim))
    sigma = 0.02 * (A @ A.T / dim + 0.5 * np.eye(dim))
    tables = type("T", (), {"Sigma_q": (sigma - COVARIANCE_FLOOR * np.eye(dim))[None]})()
    p = 0.05
    h = box.half_size
    offsets = [np.zeros(dim), 0.5 * h, np.r_[h[0] + 0.05, 0.0, 0.0][:dim], h + 0.05]
    decided = 0
    for off in offsets:
        mean = rot @ off
        hit = surely_above(box, tables, mean[None], np.zeros(1, dtype=int), p)[0]
        samples = rng.multivariate_normal(mean, sigma, size=MC_SAMPLES)
        p_mc = np.all(np.abs(box.to_box_frame(samples)) <= box.half_size, axis=-1).mean()
        se = np.sqrt(p_mc * (1 - p_mc) / MC_SAMPLES)
        if hit:
            assert p_mc > p - Z * se, (off, p_mc)
            decided += 1
    assert decided >= 2


def test_disc_polygon_bounds_bracket_the_certified_probability():
    """A disc's inscribed and circumscribed 48-gons bracket its probability: against
    ``core.geometry.exact``'s certified value (within ``max(1e-4 P, 1e-7)``, so that much slack),
    for correlated covariances and means inside, near and far; and the bracket is narrow (≤ 5 %
    of P where P > 1e-4; measured 3.3 %), which lets the bound skip the certified integral."""
    from lqgobs_drake.core.obstacle.exact_bound import disc_bounds

    rng = np.random.default_rng(9)
    disc = Disc([0.5, -0.3], 0.7)
    means = disc.center + rng.normal(size=(60, 2)) * 1.2
    A = rng.normal(size=(60, 2, 2))
    sigma = 0.03 * (A @ np.swapaxes(A, 1, 2)) + 0.01 * np.eye(2)
    low, up = disc_bounds(disc, means, sigma)
    ref = exact.primitive_probability(disc, means, sigma, cap=np.ones(60))
    slack = np.maximum(1e-4 * ref, 1e-7)
    assert np.all(low <= ref + slack) and np.all(up >= ref - slack)
    big = ref > 1e-4
    assert big.sum() > 20 and np.all((up - low)[big] <= 0.05 * ref[big])
