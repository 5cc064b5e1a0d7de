"""A ball group's risk bounds, their distances compiled (docs/method.md §9, "Many peers").

The least-risk fallback of a blocked cycle ranks its targets by the risk bounds of every ball
of a group (``core.moving.ball_group.BallGroup.risk_bounds``): the Euclidean distance ``d_E`` from
each relative mean ``μ(t_j, c) − o_b(t_j)`` to the ball, scaled by ``√λ_max`` and ``√λ_min``
of the metric at t_j, bounds the Mahalanobis distance below and above. In numpy that is
a dozen passes over (ball, time, target) arrays; ``scaled_distances`` computes both scaled
distances in one loop, with numpy's operations element by element (the differences, the
squares summed in order, the square root, the radius, the clamp at 0 and the scaling), so
the same numbers to the bit. The χ² tails of them stay numpy's (its vectorised ``exp`` differs
from the C library's in the last bit).
"""

from __future__ import annotations

import math

import numpy as np

from .jit import jit

__all__ = ["scaled_distances"]


@jit
def _scaled_distances(means, path, radius, s_max, s_min, lower, upper):
    d, J, k = means.shape
    B = path.shape[2]
    for b in range(B):
        for j in range(J):
            for c in range(k):  # the targets innermost: contiguous, vectorised
                x = means[0, j, c] - path[0, j, b]
                acc = x * x
                for a in range(1, d):
                    x = means[a, j, c] - path[a, j, b]
                    acc += x * x
                d_e = math.sqrt(acc) - radius
                if d_e < 0.0:
                    d_e = 0.0
                lower[b, j, c] = d_e * s_max[j]
                upper[b, j, c] = d_e * s_min[j]


def scaled_distances(means, path, radius: float, s_max, s_min):
    """``(d_E √λ_max, d_E √λ_min)`` (B, J, k) in Mahalanobis units: ``d_E`` the Euclidean
    distance from the robot's means ``means`` (d, J, k) m, relative to each ball's centre
    ``path`` (d, J, B) m at the same times, to a ball of ``radius`` m at that centre (0 inside);
    ``s_max``, ``s_min`` (J,) 1/m the metric's ``√λ_max`` and ``√λ_min`` per time."""
    means = np.ascontiguousarray(means, dtype=float)
    path = np.ascontiguousarray(path, dtype=float)
    J, k = means.shape[1:]
    shape = (path.shape[2], J, k)
    lower, upper = np.empty(shape), np.empty(shape)
    _scaled_distances(
        means, path, float(radius), np.ascontiguousarray(s_max, dtype=float),
        np.ascontiguousarray(s_min, dtype=float), lower, upper,
    )  # fmt: skip
    return lower, upper
