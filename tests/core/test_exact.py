"""The rigorous upper bounds of P(q ∈ O) in ``core.geometry.exact``.

Tolerances: Monte Carlo checks use 10⁶ seeded samples and allow 4 standard errors either side
(a false failure about once in 16,000 runs) plus the method's stated tightness above. The 2-D
bounds are certified within ``max(RTOL · P, ATOL)`` (their lower-bound certificate), so 2-D
closed-form checks use ``max(1e-4 P, 1e-7)``. The 3-D bounds stop refining at a cell cap and
are looser (measured: sphere ≤ 1.5 % relative, box ≤ 1 %); those tolerances are the measured
ones, rounded up. "Never below" checks allow 1e-12 for the reference's own rounding.
"""

import numpy as np
import pytest
from pydrake.math import RollPitchYaw, RotationMatrix
from scipy import integrate
from scipy.special import ndtr
from scipy.stats import ncx2

from lqgobs_drake.core.geometry import exact
from lqgobs_drake.core.geometry.shapes import Box, Disc, Sphere, rotation_from_yaw

MC_SAMPLES = 10**6
TIGHT_2D = lambda p: np.maximum(1e-4 * p, 1e-7)  # noqa: E731
TIGHT_SPHERE = 0.015  # relative, measured
TIGHT_BOX3 = 0.01  # relative, measured


def _rot3(a, b, c):
    """Rz(c) Ry(b) Rx(a): roll a, pitch b, yaw c (rad)."""
    return RotationMatrix(RollPitchYaw(a, b, c)).matrix()


SIGMA_2D = rotation_from_yaw(0.7) @ np.diag([0.5**2, 0.15**2]) @ rotation_from_yaw(0.7).T
SIGMA_3D = _rot3(-0.2, 0.9, 0.3) @ np.diag([0.4, 0.2, 0.1]) ** 2 @ _rot3(-0.2, 0.9, 0.3).T


def _mc(inside, mean, sigma, seed):
    rng = np.random.default_rng(seed)
    x = rng.multivariate_normal(mean, sigma, size=MC_SAMPLES)
    p = np.mean(inside(x))
    return p, np.sqrt(max(p * (1 - p), 1e-12) / MC_SAMPLES)


def _check_mc(bound, p, se, rel_tight):
    assert bound >= p - 4 * se
    assert bound <= p + 4 * se + rel_tight(p)


def test_disc_against_monte_carlo():
    mean = np.array([1.3, 0.4])
    p, se = _mc(lambda x: np.sum(x**2, 1) <= 1.0, mean, SIGMA_2D, 1)
    bound = exact.ball_probability(mean[None], SIGMA_2D, np.zeros(2), 1.0)[0]
    assert 1e-3 < p < 0.3
    _check_mc(bound, p, se, TIGHT_2D)


def test_rotated_box_2d_against_monte_carlo():
    mean = np.array([1.2, 0.9])
    R = rotation_from_yaw(0.4)
    half = np.array([1.0, 0.5])
    p, se = _mc(lambda x: np.all(np.abs(x @ R) <= half, 1), mean, SIGMA_2D, 2)
    bound = exact.box_probability(mean[None], SIGMA_2D, np.zeros(2), half, R)[0]
    assert 1e-3 < p < 0.3
    _check_mc(bound, p, se, TIGHT_2D)


def test_sphere_against_monte_carlo():
    mean = np.array([0.9, 0.9, 0.2])
    p, se = _mc(lambda x: np.sum(x**2, 1) <= 1.0, mean, SIGMA_3D, 3)
    bound = exact.ball_probability(mean[None], SIGMA_3D, np.zeros(3), 1.0)[0]
    assert 1e-3 < p < 0.3
    _check_mc(bound, p, se, lambda q: TIGHT_SPHERE * q)


def test_rotated_box_3d_against_monte_carlo():
    mean = np.array([1.2, 0.3, -0.2])
    R = _rot3(0.4, -0.3, 0.8)
    half = np.array([1.0, 0.6, 0.4])
    p, se = _mc(lambda x: np.all(np.abs(x @ R) <= half, 1), mean, SIGMA_3D, 4)
    bound = exact.box_probability(mean[None], SIGMA_3D, np.zeros(3), half, R)[0]
    assert 1e-3 < p < 0.3
    _check_mc(bound, p, se, lambda q: TIGHT_BOX3 * q)


def test_isotropic_disc_matches_noncentral_chi2(rng):
    means = rng.normal(size=(100, 2)) * 1.2
    s = 0.3
    bound = exact.ball_probability(means, s**2 * np.eye(2), np.zeros(2), 1.0)
    ref = ncx2.cdf(1.0 / s**2, 2, np.sum(means**2, 1) / s**2)
    assert np.all(bound >= ref - 1e-12)
    assert np.all(bound <= ref + TIGHT_2D(ref))


def test_isotropic_sphere_matches_noncentral_chi2(rng):
    means = rng.normal(size=(6, 3)) * 0.8
    s = 0.3
    bound = exact.ball_probability(means, s**2 * np.eye(3), np.zeros(3), 1.0)
    ref = ncx2.cdf(1.0 / s**2, 3, np.sum(means**2, 1) / s**2)
    assert np.all(bound >= ref - 1e-12)
    assert np.all(bound <= ref + TIGHT_SPHERE * ref + 1e-7)


@pytest.mark.parametrize("d", [2, 3])
def test_axis_aligned_box_with_diagonal_sigma_is_a_product(rng, d):
    half = np.array([1.0, 0.6, 0.4])[:d]
    std = np.array([0.2, 0.3, 0.1])[:d]
    means = rng.normal(size=(50, d))
    bound = exact.box_probability(means, np.diag(std**2), np.zeros(d), half, np.eye(d))
    ref = np.prod(ndtr((half - means) / std) - ndtr((-half - means) / std), axis=1)
    assert np.all(bound >= ref - 1e-15)
    assert np.all(bound <= ref * (1 + 1e-9) + 1e-15)


def _disc_reference(mean, sigma, radius):
    """P(‖q‖ ≤ radius) by adaptive quadrature of the eigenframe integral (tight tolerance)."""
    lam, V = np.linalg.eigh(sigma)
    c = V.T @ (-mean)
    sx, sy = np.sqrt(lam)

    def f(x):
        h = np.sqrt(max(radius**2 - (x - c[0]) ** 2, 0.0))
        dens = np.exp(-0.5 * (x / sx) ** 2) / (sx * np.sqrt(2 * np.pi))
        return dens * (ndtr((c[1] + h) / sy) - ndtr((c[1] - h) / sy))

    return integrate.quad(f, c[0] - radius, c[0] + radius, epsabs=1e-15, epsrel=1e-12, limit=400)[0]


def test_disc_upper_bound_on_random_cases(rng):
    for _ in range(25):
        A = rng.normal(size=(2, 2))
        sigma = A @ A.T * 0.1 + 0.01 * np.eye(2)
        mean = rng.normal(size=2) * 1.5
        bound = exact.ball_probability(mean[None], sigma, np.zeros(2), 1.0)[0]
        ref = _disc_reference(mean, sigma, 1.0)
        assert bound >= ref - 1e-12
        assert bound <= ref + TIGHT_2D(ref) + 1e-12


def test_box_2d_upper_bound_on_random_cases(rng):
    for _ in range(10):
        A = rng.normal(size=(2, 2))
        sigma = A @ A.T * 0.1 + 0.01 * np.eye(2)
        mean = rng.normal(size=2)
        R = rotation_from_yaw(rng.uniform(0, np.pi))
        half = np.array([0.8, 0.3])
        bound = exact.box_probability(mean[None], sigma, np.zeros(2), half, R)[0]
        W = np.linalg.inv(sigma)
        norm = 1.0 / (2 * np.pi * np.sqrt(np.linalg.det(sigma)))

        def dens(y, x, W=W, R=R, mean=mean, norm=norm):
            e = R @ np.array([x, y]) - mean
            return norm * np.exp(-0.5 * e @ W @ e)

        ref = integrate.dblquad(dens, -half[0], half[0], -half[1], half[1], epsabs=1e-13)[0]
        assert bound >= ref - 1e-10
        assert bound <= ref + 1e-9


def test_far_tail_is_monotone_and_above_exact():
    s = 0.2
    dist = np.linspace(1.5, 6.0, 40)  # distance of the mean from the disc's centre
    means = np.stack([dist, np.zeros_like(dist)], axis=1)
    bound = exact.ball_probability(means, s**2 * np.eye(2), np.zeros(2), 1.0)
    ref = ncx2.cdf(1.0 / s**2, 2, dist**2 / s**2)
    assert np.all(np.diff(bound) <= 0)
    assert np.all(bound >= ref * (1 - 1e-9))
    assert bound[-1] < 1e-30


def test_primitive_dispatch(rng):
    means = rng.normal(size=(5, 2))
    sigma = 0.04 * np.eye(2)
    disc = Disc([0.2, 0.1], 0.5)
    box = Box([0.0, 0.3], [1.0, 0.4], yaw=0.3)
    np.testing.assert_allclose(
        exact.primitive_probability(disc, means, sigma),
        exact.ball_probability(means, sigma, disc.center, disc.radius),
    )
    np.testing.assert_allclose(
        exact.primitive_probability(box, means, sigma),
        exact.box_probability(means, sigma, box.center, box.half_size, box.rotation),
    )
    sph = Sphere([0, 0, 0], 0.5)
    assert exact.primitive_probability(sph, np.array([[5.0, 0, 0]]), 0.01 * np.eye(3))[0] < 1e-30
