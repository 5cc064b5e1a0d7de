"""Exact Mahalanobis distances against a dense sampling of each primitive's surface, and the
balls' compiled Newton against scipy's root of the secular equation."""

import numpy as np
import pytest
from scipy.optimize import brentq
from scipy.spatial.transform import Rotation

from lqgobs_drake import Box, Disc, LQGObsError, Sphere
from lqgobs_drake.core.geometry.shapes import balls_mahalanobis


def _random_metric(rng, d, anisotropy=5.0):
    Q, _ = np.linalg.qr(rng.normal(size=(d, d)))
    sigma = Q @ np.diag(rng.uniform(0.05, 0.05 * anisotropy, d)) @ Q.T
    return np.linalg.inv(sigma)


def _sampled_distance(points, surface, W):
    diff = points[:, None, :] - surface[None, :, :]
    return np.sqrt(np.einsum("kna,ab,knb->kn", diff, W, diff).min(axis=1))


PRIMITIVES = [
    lambda rng: Disc(rng.normal(size=2), 0.7),
    lambda rng: Sphere(rng.normal(size=3), 0.6),
    lambda rng: Box(rng.normal(size=2), [1.4, 0.5], yaw=rng.uniform(0, np.pi)),
    lambda rng: Box(
        rng.normal(size=3), [1.0, 0.4, 0.7], rotation=Rotation.random(random_state=7).as_matrix()
    ),
]


@pytest.mark.parametrize("make", PRIMITIVES, ids=["disc", "sphere", "box2d", "box3d"])
def test_mahalanobis_distance_against_dense_surface_sampling(make, rng):
    prim = make(rng)
    d = prim.dim
    W = _random_metric(rng, d)
    points = prim.center + rng.normal(size=(60, d)) * 1.5
    if isinstance(prim, Box):
        exact = prim.mahalanobis_distance(points[None], W[None])[0]
        surface = prim.surface_points(120 if d == 2 else 60)
    else:
        w, U = np.linalg.eigh(W)
        exact = prim.mahalanobis_distance(points[None], (w[None], U[None]))[0]
        surface = prim.surface_points(20000 if d == 2 else 60000)
    sampled = _sampled_distance(points, surface, W)
    inside = prim.euclidean_distance(points) == 0
    assert np.all(exact[inside] == 0)
    out = ~inside
    assert out.sum() > 20
    # The exact minimum can only be below a sampled one; the gap is bounded by the sampling
    # density: sqrt(λ_max(W)) × (half the spacing of the samples), here ≤ 0.02 (2-D) and
    # ≤ 0.06 (3-D) in Mahalanobis units.
    gap = sampled[out] - exact[out]
    assert gap.min() > -1e-9
    assert gap.max() < (0.02 if d == 2 else 0.06)


@pytest.mark.parametrize("dim", [2, 3])
def test_balls_in_a_batch_have_their_own_distances_bit_for_bit(dim, rng):
    """``balls_mahalanobis`` of several balls, each under its own time-varying metric, equals
    each ball's ``mahalanobis_distance`` exactly: a ball stops iterating when its own elements
    have converged, whatever the others do (here an anisotropic metric that needs many Newton
    steps beside isotropic ones that need one)."""
    make = Disc if dim == 2 else Sphere
    J, k = 12, 25
    balls, eigs, means = [], [], []
    for b in range(5):
        W = np.stack([_random_metric(rng, dim, 1.0 if b % 2 else 40.0) for _ in range(J)])
        w, U = np.linalg.eigh(W)
        ball = make(rng.normal(size=dim), rng.uniform(0.2, 1.0))
        m = ball.center + rng.normal(size=(J, k, dim)) * 1.5
        m[0, 0] = ball.center  # a mean at the centre (inside)
        balls.append(ball)
        eigs.append((w, U))
        means.append(m)
    y = np.stack(
        [
            np.einsum("jba,jkb->jka", U, m - ball.center)
            for ball, (_, U), m in zip(balls, eigs, means, strict=True)
        ]
    )
    batch = balls_mahalanobis(
        y, np.stack([w for w, _ in eigs]), np.array([b.radius for b in balls])
    )
    for b, (ball, eig, m) in enumerate(zip(balls, eigs, means, strict=True)):
        np.testing.assert_array_equal(batch[b], ball.mahalanobis_distance(m, eig))
    assert np.all(batch[:, 0, 0] == 0) and (batch > 0).mean() > 0.5


def _secular_distance(y, w, radius):
    """The oracle: the distance from ``y`` (d,) (eigen-coordinates) to the ball of ``radius``
    at the origin under ``diag(w)``, from scipy's bracketing root of the secular equation
    ``|x(λ)| = ρ``, ``x_a = w_a y_a / (w_a + λ)`` (0 inside)."""
    if np.linalg.norm(y) <= radius:
        return 0.0

    def excess(lam):
        return np.linalg.norm(w * y / (w + lam)) - radius

    hi = 1.0
    while excess(hi) > 0:
        hi *= 2.0
    lam = brentq(excess, 0.0, hi, xtol=1e-15, rtol=1e-15, maxiter=500)
    return float(np.sqrt(np.sum(w * (lam * y / (w + lam)) ** 2)))


@pytest.mark.parametrize("dim", [2, 3])
def test_balls_mahalanobis_against_the_secular_equation(dim, rng):
    """The compiled Newton (``core.kernels.ball_distance``) against scipy's root of the secular
    equation, over 600 points of balls under metrics of condition 1-10⁴: to 1e-10 relative
    (both converge to round-off; 1e-10 leaves room for the slope of the distance in λ at
    the worst conditioning). Inside points give 0 exactly."""
    y = rng.normal(0, 0.7, (3, 20, 10, dim))
    w = 10.0 ** rng.uniform(0, 4, (3, 20, dim))
    w[0] = w[0, :, :1]  # an isotropic metric: one Newton step
    radius = rng.uniform(0.2, 1.0, 3)
    got = balls_mahalanobis(y, w, radius)
    for b, j, c in np.ndindex(*got.shape):
        want = _secular_distance(y[b, j, c], w[b, j], radius[b])
        if want == 0.0:
            assert got[b, j, c] == 0.0
        else:
            assert got[b, j, c] == pytest.approx(want, rel=1e-10)
    assert 0.1 < (got == 0).mean() < 0.9


def test_balls_mahalanobis_names_bad_shapes():
    with pytest.raises(ValueError, match="do not agree"):
        balls_mahalanobis(np.zeros((2, 3, 4, 2)), np.ones((2, 3, 3)), np.ones(2))


@pytest.mark.parametrize("make", PRIMITIVES, ids=["disc", "sphere", "box2d", "box3d"])
def test_euclidean_bracket(make, rng):
    prim = make(rng)
    W = _random_metric(rng, prim.dim)
    w, U = np.linalg.eigh(W)
    points = prim.center + rng.normal(size=(200, prim.dim)) * 2
    if isinstance(prim, Box):
        exact = prim.mahalanobis_distance(points[None], W[None])[0]
    else:
        exact = prim.mahalanobis_distance(points[None], (w[None], U[None]))[0]
    d_e = prim.euclidean_distance(points)
    assert np.all(d_e * np.sqrt(w[0]) <= exact + 1e-9)
    assert np.all(exact <= d_e * np.sqrt(w[-1]) + 1e-9)
    cm = prim.euclidean_distance_cm(np.ascontiguousarray(points.T))
    np.testing.assert_allclose(cm, d_e, atol=1e-12)


def test_isotropic_metric_reduces_to_euclidean(rng):
    box = Box([1.0, 2.0], [2.0, 1.0], yaw=0.3)
    pts = rng.normal(size=(100, 2)) * 3
    sigma = 0.25  # Σ = σ² I: D = d_E / σ
    W = np.eye(2) / sigma**2
    np.testing.assert_allclose(
        box.mahalanobis_distance(pts[None], W[None])[0],
        box.euclidean_distance(pts) / sigma,
        atol=1e-9,
    )


def test_grown_box_is_conservative_superset_of_rounded_box(rng):
    box = Box([0.0, 0.0], [2.0, 1.0], yaw=0.4)
    r = 0.3
    grown = box.grown(r)
    # Points of the exact Minkowski sum B ⊕ ball(r) are all inside the sharp grown box, and
    # the grown box adds only its four corners: points within r of B are inside it.
    pts = rng.uniform(-3, 3, size=(20000, 2))
    in_exact = box.euclidean_distance(pts) <= r
    in_grown = grown.euclidean_distance(pts) == 0
    assert np.all(in_grown[in_exact])
    extra = in_grown & ~in_exact
    assert extra.any()
    # The extra region lies only in the corners, within (√2 − 1) r of the exact set.
    assert box.euclidean_distance(pts[extra]).max() <= np.sqrt(2) * r + 1e-9


def test_ball_growth_is_exact():
    disc = Disc([1.0, 1.0], 0.5).grown(0.25)
    assert disc.radius == 0.75


@pytest.mark.parametrize(
    "make, message",
    [
        (lambda: Disc([0, 0], -1), "radius"),
        (lambda: Disc([0, 0, 0], 1), "2 entries"),
        (lambda: Box([0, 0], [1, -1]), "positive"),
        (lambda: Box([0, 0], [1, 1, 1]), "2 entries"),
        (lambda: Sphere([0, np.nan, 0], 1), "finite"),
        (lambda: Box([0, 0], [1, 1], yaw="x"), "yaw"),
    ],
)
def test_bad_primitives_are_refused(make, message):
    with pytest.raises(LQGObsError, match=message):
        make()
