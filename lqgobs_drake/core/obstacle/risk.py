"""The LQG-Obstacle's collision risks per tabulated time (docs/method.md §4-§5): exact, and
cheap bounds from the Euclidean bracket, for the least-risk fallback, diagnostics and plots."""

from __future__ import annotations

import numpy as np

from . import exact_bound
from .terms import (
    chi2_sf,
    halfspace_term,
)

__all__ = ["RiskMixin"]


class RiskMixin:
    """The risks of ``LQGObstacle`` (module doc)."""

    def risk_bounds(self, x_hat, targets, *, upper: bool = True):
        """Lower and upper bounds (J, k) on ``risk``, from the Euclidean bracket
        ``d_E √λ_min(W) ≤ D ≤ d_E √λ_max(W)`` alone (no exact distance): cheap, to rank many
        targets by risk (``selection.fallback_risk``). A primitive farther than the half-space
        reach from every mean has ``D ≥ 40`` (``HALFSPACE_CULL_DISTANCE``), whose risk is 0.0
        in double precision under either bound, so it is left out. ``bound="exact"``: the
        trivial bounds 0 and 1. ``upper=False``: the lower bound alone (the upper is None)."""
        means = self.means(x_hat, targets)  # (J, k, d)
        J, k = means.shape[:2]
        zeros = np.zeros((J, k))
        if self.bound == "exact":
            return zeros, (np.ones((J, k)) if upper else None)
        idx = self._risk_primitives(means)
        if idx.size == 0:
            return zeros, (zeros.copy() if upper else None)
        coords = np.moveaxis(means, -1, 0)  # (d, J, k)
        d_e = np.array([self.obstacles[i].euclidean_distance_cm(coords) for i in idx])
        metric = self.tables.metric
        lower = self.risk_of_distances(d_e * metric.sqrt_w_max[None, :, None])
        if not upper:
            return lower, None
        return lower, self.risk_of_distances(d_e * metric.sqrt_w_min[None, :, None])

    def _risk_primitives(self, means: np.ndarray) -> np.ndarray:
        """The primitives (ascending) within the half-space reach of the box around ``means``
        (J, k, d): the only ones whose risk terms are not exactly 0.0."""
        # Reduced over the first two axes in place (a reshape of the strided means would copy
        # them, and reduce along the short axis): the same box.
        lo, hi = means.min(axis=(0, 1)), means.max(axis=(0, 1))
        return self._within_reach(lo, hi, self._halfspace_reach)

    def risk_of_distances(self, dist: np.ndarray) -> np.ndarray:
        """``risk`` (...) from distances (S, ...) to primitives: ``"ellipsoid"``, else the
        half-space sum (for ``"exact"`` its upper bound, which the least-risk fallback ranks
        by)."""
        if self.bound == "ellipsoid":
            return chi2_sf(self.dim, np.min(dist, axis=0) ** 2)
        return np.minimum(np.sum(halfspace_term(dist), axis=0), 1.0)

    def risk(self, x_hat, targets) -> np.ndarray:
        """Per-time collision risk bounds (J, k), for the least-risk fallback, diagnostics and
        plots.

        ``"ellipsoid"``: the largest p for which each target is outside at that time, i.e.
        ``1 − χ²_d(min_i D_i²)``; ``"halfspace"``: ``Σ_i Φ(−D_i)`` (capped at 1); ``"exact"``:
        ``Σ_i min(Φ(−D_i), P̂_i)`` (capped at 1; ``exact_bound.risk_from_distances``). A
        primitive beyond the half-space reach of every mean has ``D ≥ 40``, whose term is 0.0
        in double precision under the first two bounds (a χ²_d tail at 1600 and Φ(−40) both
        underflow), so it is left out there without changing a bit of the answer.
        """
        means = self.means(x_hat, targets)
        if self.bound == "exact":
            return exact_bound.risk_from_distances(self, means, self.mahalanobis_distances(means))
        idx = self._risk_primitives(means)
        if idx.size == 0:
            return np.zeros(means.shape[:2])
        return self.risk_of_distances(self.mahalanobis_distances(means, idx))
