"""Broad phase: which of many primitives' axis-aligned bounding boxes come near a query box.

The membership test of ``obstacle`` (the LQG-Obstacle of van den Berg et al., ICRA 2012,
Eq. 25) only needs the primitives that the predicted means can come near: a primitive whose
bounding box stays farther than ``reach`` (m) from the box around all the means cannot change
the answer. ``BroadPhase`` finds those primitives among thousands without looking at each one.

Structure: a two-level bounding-volume hierarchy. The primitives are put in k-d order (recursive
median splits of their centres along the longest axis, each left part a whole number of blocks)
and cut into blocks of ``block_size`` consecutive primitives, so each block is spatially compact.
A query tests the (P / block_size) block boxes, then the primitives of the blocks that pass, all
in a handful of vectorised numpy operations: about 20 µs for 10,000 primitives, against
≈ 100 µs for testing every box. The distance used is the exact Euclidean distance between two
axis-aligned boxes (0 when they overlap), so the answer is exactly the brute-force one.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from ...errors import LQGObsError
from .shapes import Ball, Box


def primitive_bounds(primitives: Sequence[Ball | Box], dim: int | None = None):
    """Axis-aligned bounding boxes ``(lo, hi)``, each (P, d) in m, of balls and oriented boxes.

    A ball's box is ``center ± radius``; an oriented box's is ``center ± |R| half_size`` (the
    tightest axis-aligned box around it). ``dim`` gives d when ``primitives`` is empty.
    """
    primitives = list(primitives)
    if not primitives:
        if dim is None:
            raise LQGObsError("primitive_bounds needs dim for an empty list of primitives")
        return np.zeros((0, dim)), np.zeros((0, dim))
    centers = np.array([obs.center for obs in primitives], dtype=float)
    half = np.empty_like(centers)
    for i, obs in enumerate(primitives):
        if isinstance(obs, Box):
            half[i] = np.abs(obs.rotation) @ obs.half_size
        elif isinstance(obs, Ball):
            half[i] = obs.radius
        else:
            raise LQGObsError(f"primitive {i} is not a Disc, Sphere or Box: {obs!r}")
    return centers - half, centers + half


def box_distance(
    lo: np.ndarray, hi: np.ndarray, query_lo: np.ndarray, query_hi: np.ndarray, *, axis: int = -1
):
    """Euclidean distance in m between boxes ``[lo, hi]`` and ``[query_lo, query_hi]``
    (broadcast, the coordinates along ``axis``: by default boxes (..., d) against a query
    (d,), giving (...,)).

    0 where they overlap. Boxes with ``lo = +inf`` (padding) are at distance +inf.
    """
    gap = np.maximum(lo - query_hi, query_lo - hi)
    np.maximum(gap, 0.0, out=gap)
    gap *= gap
    return np.sqrt(gap.sum(axis=axis))


class BroadPhase:
    """Bounding-volume hierarchy over P axis-aligned boxes ``lo``, ``hi`` (P, d) in m.

    Built once per world (≈ 10 ms for 10,000 boxes); ``query(lo, hi, reach)`` returns the
    indices (ascending) of the boxes within Euclidean distance ``reach`` of the query box.
    ``block_size`` (default ≈ √P, between 8 and 128) is the number of boxes per leaf block.
    """

    def __init__(self, lo, hi, *, block_size: int | None = None):
        lo = np.array(lo, dtype=float)
        hi = np.array(hi, dtype=float)
        if lo.ndim != 2 or lo.shape != hi.shape:
            raise LQGObsError(f"lo and hi must both be (P, d), got {lo.shape} and {hi.shape}")
        if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi)) and np.all(lo <= hi)):
            raise LQGObsError("bounding boxes must be finite with lo <= hi")
        count, dim = lo.shape
        self.dim = dim
        self.lo, self.hi = lo, hi
        if block_size is None:
            block_size = int(np.clip(round(np.sqrt(count)), 8, 128))
        if int(block_size) < 1:
            raise LQGObsError(f"block_size must be >= 1, got {block_size!r}")
        self.block_size = B = int(block_size)
        order = self._kd_order(0.5 * (lo + hi), B)
        num_blocks = -(-count // B)
        padded = num_blocks * B
        index = np.full(padded, -1, dtype=np.intp)
        index[:count] = order
        block_lo = np.full((padded, dim), np.inf)
        block_hi = np.full((padded, dim), -np.inf)
        block_lo[:count] = lo[order]
        block_hi[:count] = hi[order]
        #: (num_blocks, B) primitive indices (−1 pads the last block) and their boxes.
        self._index = index.reshape(num_blocks, B)
        self._prim_lo = block_lo.reshape(num_blocks, B, dim)
        self._prim_hi = block_hi.reshape(num_blocks, B, dim)
        self._node_lo = self._prim_lo.min(axis=1)  # (num_blocks, d); padding is +inf
        self._node_hi = self._prim_hi.max(axis=1)

    @classmethod
    def from_primitives(cls, primitives: Sequence[Ball | Box], dim: int, **kwargs) -> BroadPhase:
        """The broad phase over the bounding boxes of ``primitives`` (all ``dim``-D)."""
        return cls(*primitive_bounds(primitives, dim), **kwargs)

    def __len__(self) -> int:
        return self.lo.shape[0]

    @staticmethod
    def _kd_order(centers: np.ndarray, block: int) -> np.ndarray:
        """A permutation putting spatially close centres into the same blocks of ``block``."""
        order = np.arange(centers.shape[0])
        stack = [(0, centers.shape[0])]
        while stack:
            start, end = stack.pop()
            n = end - start
            if n <= block:
                continue
            seg = order[start:end]
            pts = centers[seg]
            axis = int(np.argmax(pts.max(axis=0) - pts.min(axis=0)))
            split = block * (-(-n // (2 * block)))  # a whole number of blocks, ≥ n/2, < n
            order[start:end] = seg[np.argpartition(pts[:, axis], split - 1)]
            stack.append((start, start + split))
            stack.append((start + split, end))
        return order

    def query(self, lo, hi, reach: float = 0.0) -> np.ndarray:
        """Indices (ascending, int) of the boxes within distance ``reach`` (m) of ``[lo, hi]``.

        ``lo``, ``hi`` (d,) in m; a box counts when its Euclidean distance to the query box
        is ``<= reach``.
        """
        lo = np.asarray(lo, dtype=float)
        hi = np.asarray(hi, dtype=float)
        if lo.shape != (self.dim,) or hi.shape != (self.dim,):
            raise LQGObsError(f"query lo and hi must have shape ({self.dim},)")
        if self._index.size == 0:
            return np.zeros(0, dtype=np.intp)
        blocks = np.flatnonzero(box_distance(self._node_lo, self._node_hi, lo, hi) <= reach)
        if blocks.size == 0:
            return np.zeros(0, dtype=np.intp)
        near = box_distance(self._prim_lo[blocks], self._prim_hi[blocks], lo, hi) <= reach
        return np.sort(self._index[blocks][near])
