"""Culling of the LQG-Obstacle (docs/method.md §4, "Culling far primitives"): which
primitives may matter for which targets, from the targets' boxes and the primitives'
bounding boxes (the broad phase for a large world). Same answers as testing them all."""

from __future__ import annotations

import numpy as np

from ..geometry.broadphase import box_distance
from .terms import (
    GAP_BLOCK,
    SMALL_WORLD,
    flatnonzero,
)

__all__ = ["CullingMixin"]


class CullingMixin:
    """The culling passes of ``LQGObstacle`` (module doc); they read its bounding boxes
    ``_bounds_lo``, ``_bounds_hi`` and ``broadphase``."""

    def _near_targets(self, lo: np.ndarray, hi: np.ndarray, reaches: tuple[float, ...]):
        """Primitives (S,) that may matter and, per reach, which targets (S, k) bool they may
        matter for.

        ``lo``, ``hi`` (d, k) in m: each target's box around its means over time. A primitive
        is kept for a target when its bounding box is within the reach (m) of the target's box;
        the primitives (ascending) are those within ``reaches[0]``, the largest, of the box
        around all the targets (in a world of at most ``SMALL_WORLD`` primitives, those within
        it of some target's box: no more, and the broad phase's query would cost more than
        testing them all).
        """
        k = lo.shape[1]
        num = len(self.obstacles)
        if not self.culling:
            return np.arange(num), [np.ones((num, k), dtype=bool) for _ in reaches]
        if num == 1:  # one primitive (a moving obstacle's test): the same gaps, fewer steps
            return self._near_one(lo, hi, reaches)
        small = num <= SMALL_WORLD
        if small:
            cand = np.arange(num)
        else:
            cand = self.broadphase.query(lo.min(axis=1), hi.max(axis=1), reaches[0])
        near = [np.empty((cand.size, k), dtype=bool) for _ in reaches]
        for s in range(0, cand.size, GAP_BLOCK):
            idx = cand[s : s + GAP_BLOCK]
            plo = self._bounds_lo[idx][:, :, None]
            phi = self._bounds_hi[idx][:, :, None]
            dist = box_distance(plo, phi, lo[None], hi[None], axis=1)  # (S_b, k)
            for mask, reach in zip(near, reaches, strict=True):
                mask[s : s + GAP_BLOCK] = dist <= reach
        if small:
            keep = near[0].any(axis=1)
            return cand[keep], [mask[keep] for mask in near]
        return cand, near

    def _near_one(self, lo: np.ndarray, hi: np.ndarray, reaches: tuple[float, ...]):
        """``_near_targets`` of a world of one primitive."""
        plo, phi = self._bounds_lo[0][:, None], self._bounds_hi[0][:, None]
        dist = box_distance(plo, phi, lo, hi, axis=0)  # (k,)
        near = [(dist <= reach)[None, :] for reach in reaches]
        if not near[0].any():
            return np.zeros(0, dtype=np.intp), [mask[:0] for mask in near]
        return np.zeros(1, dtype=np.intp), near

    def _within_reach(self, lo: np.ndarray, hi: np.ndarray, reach: float) -> np.ndarray:
        """Indices (ascending) of the grown primitives whose bounding box is within ``reach``
        (m) of the box ``[lo, hi]`` (d,): ``broadphase.query``'s answer, computed directly in a
        world of at most ``SMALL_WORLD`` primitives (such as a moving obstacle's, built anew
        every cycle), where building the broad phase would cost more than it saves."""
        if len(self.obstacles) > SMALL_WORLD:
            return self.broadphase.query(lo, hi, reach)
        gap = box_distance(self._bounds_lo, self._bounds_hi, lo, hi)
        return flatnonzero(gap <= reach)
