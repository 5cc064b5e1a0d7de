"""An LQG-Obstacle that skips, per candidate, the primitives its predicted path cannot reach.

With the paper's ellipsoid bound (and for p = 1), a target is inside the LQG-Obstacle of a union
of primitives iff it is inside that of at least one primitive (``min_i D_i < r_p`` ⟺
``∃ i: D_i < r_p``). A primitive can only matter for a candidate c if some mean μ(t, c) comes
within ``reach = r_p · max_t σ_max(Σ_q(t))`` (Euclidean) of it, since ``D ≥ d_E / σ_max``. So
per cycle the candidates' mean paths are bounded by boxes (min/max over t), and each primitive's
exact test runs only on the candidates whose box comes within reach of the primitive's bounding
box. The answer is identical to ``LQGObstacle`` (tested); in the lab scenarios, with walls all
around, it is several times faster. The half-space bound sums the risk over primitives, so for
it nothing is skipped.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from ..core.geometry import Ball, Box
from ..core.obstacle import COVARIANCE_FLOOR, LQGObstacle


def _bounding_box(obs) -> tuple[np.ndarray, np.ndarray]:
    if isinstance(obs, Box):
        half = np.abs(obs.rotation) @ obs.half_size
        return obs.center - half, obs.center + half
    return obs.center - obs.radius, obs.center + obs.radius


class CulledLQGObstacle(LQGObstacle):
    """``LQGObstacle`` with per-candidate culling of far primitives (same answers).

    Arguments as ``LQGObstacle``; ``tables`` is required in practice (shared by the parts).
    """

    def __init__(self, robot, obstacles: Sequence[Ball | Box], **kwargs):
        super().__init__(robot, [], **kwargs)
        obstacles = list(obstacles)
        decomposable = self.bound == "ellipsoid" or self.p >= 1.0
        groups = [[o] for o in obstacles] if decomposable else [obstacles]
        self._parts = [
            LQGObstacle(robot, group, p=self.p, bound=self.bound, tables=self.tables)
            for group in groups
            if group
        ]
        self.workspace_obstacles = obstacles
        self.obstacles = [o for part in self._parts for o in part.obstacles]
        boxes = [
            np.array([_bounding_box(o) for o in part.obstacles]) for part in self._parts
        ]  # each (P_i, 2, d)
        self._part_lo = [b[:, 0].min(axis=0) for b in boxes]
        self._part_hi = [b[:, 1].max(axis=0) for b in boxes]
        sigma_max = np.sqrt(
            np.linalg.eigvalsh(self.tables.Sigma_q + COVARIANCE_FLOOR * np.eye(self.dim))[:, -1]
        )
        # 1e-9 m of slack for round-off in the bounding boxes.
        self.reach = float(self.radius * sigma_max.max()) * (1 + 1e-9) + 1e-9
        self.culling = decomposable
        # Search-order hint only (see furthest_free): never changes an answer.
        self._last_was_end = False

    def mahalanobis_distances(self, means: np.ndarray) -> np.ndarray:
        """Exact distances (P, J, k) from means (J, k, d) to each grown primitive."""
        return np.concatenate([part.mahalanobis_distances(means) for part in self._parts])

    def contains(self, x_hat, targets) -> np.ndarray:
        """Which of ``targets`` (k, d) lie inside the LQG-Obstacle of ``x_hat`` (n,): (k,) bool."""
        x_hat, targets = self._check_inputs(x_hat, targets)
        k = targets.shape[0]
        inside = np.zeros(k, dtype=bool)
        if k == 0 or not self._parts:
            return inside
        if not self.culling:
            return self._parts[0].contains(x_hat, targets)
        means = self.tables.means_cm(x_hat, targets)  # (d, J, k)
        lo, hi = means.min(axis=1), means.max(axis=1)  # (d, k)
        for part, plo, phi in zip(self._parts, self._part_lo, self._part_hi, strict=True):
            gap = np.maximum(plo[:, None] - hi, 0.0) + np.maximum(lo - phi[:, None], 0.0)
            near = (np.sqrt(np.sum(gap * gap, axis=0)) < self.reach) & ~inside
            if near.any():
                idx = np.flatnonzero(near)
                inside[idx] = part.contains(x_hat, targets[idx])
        return inside

    def furthest_free(self, x_hat, targets, *, chunk: int = 24) -> int:
        """Index of the last target (k, d) outside the obstacle, or −1 if none is free.

        Searched from the end in chunks of ``chunk``, doubling, as
        ``LQGObstacle.furthest_free`` — except that when the previous search found the very
        last target free (an open stretch of path, where it usually still is), the last
        target is tried alone first, which is several times cheaper than a chunk. The search
        order changes the time only, never the answer.
        """
        x_hat, targets = self._check_inputs(x_hat, targets)
        k = targets.shape[0]
        stop = k
        size = 1 if self._last_was_end else chunk
        while stop > 0:
            start = max(0, stop - size)
            free = np.flatnonzero(~self.contains(x_hat, targets[start:stop]))
            if free.size:
                found = int(start + free[-1])
                self._last_was_end = found == k - 1
                return found
            stop = start
            size = chunk if size < chunk else 2 * size
        self._last_was_end = False
        return -1
