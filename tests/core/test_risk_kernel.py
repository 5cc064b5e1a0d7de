"""The compiled scaled distances of a ball group's risk bounds (``core.kernels.risk_kernel``)
against numpy's own arithmetic (``geometry.ball_distance_cm`` on the relative means), to the bit."""

import numpy as np
import pytest

from lqgobs_drake.core.geometry.shapes import ball_distance_cm
from lqgobs_drake.core.kernels.risk_kernel import scaled_distances


@pytest.mark.parametrize("dim", [2, 3])
def test_scaled_distances_are_numpys_to_the_bit(dim, rng):
    """Random means of 1-40 targets against 1-9 balls over 130 times, some of them
    inside their ball (distance 0): both scaled distances equal numpy's exactly (the same
    operations in the same order), and the lower one is the larger (√λ_max ≥ √λ_min)."""
    for _ in range(20):
        J, k, B = 130, int(rng.integers(1, 41)), int(rng.integers(1, 10))
        means = rng.normal(0, 0.6, (dim, J, k))
        path = rng.normal(0, 0.6, (dim, J, B))
        radius = float(rng.uniform(0.2, 0.8))
        s_min = rng.uniform(1.0, 20.0, J)
        s_max = s_min * rng.uniform(1.0, 3.0, J)
        lower, upper = scaled_distances(means, path, radius, s_max, s_min)
        coords = means[:, None] - path.transpose(0, 2, 1)[:, :, :, None]  # (d, B, J, k)
        d_e = ball_distance_cm(coords, np.zeros(dim), radius)
        np.testing.assert_array_equal(lower, d_e * s_max[:, None])
        np.testing.assert_array_equal(upper, d_e * s_min[:, None])
        assert np.all(lower >= upper)
    assert (d_e == 0).mean() > 0.05  # some means inside: the clamp at 0 is exercised
