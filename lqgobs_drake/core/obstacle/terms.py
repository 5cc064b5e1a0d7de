"""The LQG-Obstacle's constants and per-primitive terms (docs/method.md §4): the chance
bounds, the radii r_p and Φ⁻¹(1 − p), the half-space term Φ(−D), the χ² tail, the validation
of p, and the sizes and slacks the membership test works with."""

from __future__ import annotations

import functools

import numpy as np
from scipy.special import chdtrc, erfc, ndtr, ndtri
from scipy.stats import chi2

from ...errors import LQGObsError

__all__ = [
    "BETWEEN_CHUNK",
    "BETWEEN_REFINEMENT",
    "BOUNDS",
    "CONTAINS_CHUNK",
    "EXACT_RISK_CUTOFF",
    "FIRST_PASS_BUDGET",
    "GAP_BLOCK",
    "HALFSPACE_CULL_DISTANCE",
    "REACH_ATOL",
    "REACH_RTOL",
    "SMALL_WORLD",
    "SUMMED_BOUNDS",
    "chi2_sf",
    "ellipsoid_radius",
    "flatnonzero",
    "halfspace_radius",
    "halfspace_term",
    "validate_probability",
]

BOUNDS = ("ellipsoid", "halfspace", "exact")
#: The bounds that sum a risk over the primitives (Boole) and so need the half-space reach.
SUMMED_BOUNDS = ("halfspace", "exact")
#: Beyond this Mahalanobis distance a primitive's risk Φ(−D) < 1e-9 is bounded by Φ(−D_lower)
#: instead of being computed exactly (an upper bound, so conservative).
EXACT_RISK_CUTOFF = 6.0
#: Mahalanobis lower bound beyond which a primitive's half-space risk Φ(−D) is 0.0 in double
#: precision (``ndtr(−x) == 0`` for x ≥ 37.7), so it is culled without changing the sum.
HALFSPACE_CULL_DISTANCE = 40.0
#: ``contains`` processes this many targets at a time, so memory stays bounded (≈ 3 d J · 8
#: bytes per target of a chunk, about 6 MB for the planar robot) whatever the number of targets.
CONTAINS_CHUNK = 4096
#: How a chord piece that the first pass cannot certify is split: into 4, then each flagged
#: quarter into 4 again (1 → 4 → 16 pieces per step at most).
BETWEEN_REFINEMENT = (4, 4)
#: Targets per pass of the between-samples test (its memory is ≈ (d + 2 + r) N · 8 bytes per
#: target, r ≤ 2n the rate rows of ``BetweenSamples``).
BETWEEN_CHUNK = 1024
#: The most (ball, primitive) pairs that ``furthest_free`` brackets in one first pass over a
#: chunk of targets; beyond it the grid test screens the chunk first (measured crossover: the
#: quadrotor's chunks stay below about 12,000 pairs, the planar field-10k's start at 150,000).
FIRST_PASS_BUDGET = 30_000
#: Primitives per block when testing the targets' boxes against the primitives' boxes.
GAP_BLOCK = 256
#: Up to this many primitives, every one is tested against the targets' boxes directly.
SMALL_WORLD = 64
#: Relative and absolute slack (m) on the culling reach, for round-off in the bounding boxes.
REACH_RTOL = 1e-9
REACH_ATOL = 1e-9


def flatnonzero(a: np.ndarray) -> np.ndarray:
    """``np.flatnonzero`` for an array, without its wrapper's overhead (it runs many times
    per control cycle)."""
    return a.ravel().nonzero()[0]


def validate_probability(p) -> float:
    """Return ``p`` as a float in (0, 1], else raise ``LQGObsError`` naming it."""
    try:
        val = float(p)
    except (TypeError, ValueError, OverflowError) as exc:
        raise LQGObsError(f"p must be a number in (0, 1], got {p!r}") from exc
    if not (0.0 < val <= 1.0):
        raise LQGObsError(f"p must be in (0, 1], got {p!r}")
    return val


def halfspace_term(dist) -> np.ndarray:
    """The half-space bound ``Φ(−D)`` of ``P(q ∈ O)`` for Mahalanobis distances ``D`` (...),
    and 1 where ``D = 0`` (the mean is in O: the half-space argument needs a separating plane,
    and ``Φ(0) = ½`` would let a target whose mean is inside pass for p ≥ ½)."""
    dist = np.asarray(dist, dtype=float)
    return np.where(dist > 0.0, ndtr(-dist), 1.0)


@functools.lru_cache(maxsize=256)
def ellipsoid_radius(p: float, dim: int) -> float:
    """r_p = (χ²_d⁻¹(1 − p))^½: the contour holding 1 − p of a d-D Gaussian (0 for p = 1)."""
    return float(np.sqrt(chi2.ppf(1.0 - p, dim))) if p < 1 else 0.0


@functools.lru_cache(maxsize=256)
def halfspace_radius(p: float) -> float:
    """Φ⁻¹(1 − p): the one-dimensional quantile of a single separating hyperplane."""
    return float(ndtri(1.0 - p)) if p < 1 else 0.0


def chi2_sf(dof: int, x: np.ndarray) -> np.ndarray:
    """``P(χ²_dof > x)`` (elementwise): in closed form for 2 and 3 degrees of freedom
    (``exp(−x/2)``; ``erfc(√(x/2)) + √(2x/π) exp(−x/2)``), 4–8× cheaper than ``chdtrc`` and
    within 1e-14 relative of it; ``chdtrc`` otherwise (``chi2.sf`` without scipy.stats'
    per-call overhead)."""
    x = np.asarray(x, dtype=float)
    if dof == 2:
        return np.exp(-0.5 * x)
    if dof == 3:
        half = 0.5 * x
        # (the minimum keeps x = ∞ from making ∞ · 0)
        return erfc(np.sqrt(half)) + np.sqrt(np.minimum(x, 1e300) * (2.0 / np.pi)) * np.exp(-half)
    return chdtrc(dof, x)
