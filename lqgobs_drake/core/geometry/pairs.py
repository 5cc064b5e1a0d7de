"""Many primitives at once: balls and boxes as arrays, for distances of (primitive, point) pairs.

The membership test of ``core.obstacle.obstacle`` (the LQG-Obstacle of van den Berg et al., ICRA
2012, Eq. 25) brackets the Mahalanobis distance of each (primitive, predicted mean) pair by
Euclidean distances. Looping over the primitives costs a dozen small numpy operations per primitive,
which for the few primitives near a robot is most of a control cycle. ``PrimitiveArrays`` holds the
primitives' centres, half sizes, radii and rotations as arrays, so that the Euclidean distances
of every pair, whatever primitive each belongs to, take one pass; ``rotation_groups`` names the
boxes that share a rotation, whose exact-distance matrices (``Box.face_solvers``) are the same.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from .shapes import Ball, Box

__all__ = ["PrimitiveArrays", "rotation_groups"]


class PrimitiveArrays:
    """The ``primitives`` (a sequence of ``Ball`` and ``Box`` of dimension ``dim``) as arrays.

    ``centers`` (S, d) m; ``half`` (S, d) m, a box's half sizes (0 for a ball); ``radius`` (S,)
    m, a ball's radius (0 for a box); ``rotation`` (S, d, d), a box's rotation (identity for a
    ball); ``is_box`` (S,) and ``rotated`` (S,) bool (a box whose rotation is not the identity).
    """

    def __init__(self, primitives: Sequence[Ball | Box], dim: int):
        primitives = list(primitives)
        S = len(primitives)
        self.dim = int(dim)
        self.centers = np.zeros((S, dim))
        self.half = np.zeros((S, dim))
        self.radius = np.zeros(S)
        self.rotation = np.zeros((S, dim, dim))
        self.rotation[:, np.arange(dim), np.arange(dim)] = 1.0  # identity until a box says
        self.is_box = np.zeros(S, dtype=bool)
        for i, obs in enumerate(primitives):
            self.centers[i] = obs.center
            if isinstance(obs, Box):
                self.is_box[i] = True
                self.half[i] = obs.half_size
                self.rotation[i] = obs.rotation
            else:
                self.radius[i] = obs.radius
        self.rotated = np.zeros(S, dtype=bool)
        if self.is_box.any():  # (a ball's rotation is the identity)
            self.rotated = self.is_box & ~np.all(self.rotation == np.eye(dim)[None], axis=(1, 2))
        self.all_boxes = bool(self.is_box.all())
        self.all_balls = not self.is_box.any()
        self.any_rotated = bool(self.rotated.any())

    def local_cm(self, prim: np.ndarray, coords: np.ndarray) -> np.ndarray:
        """Coordinates (d, ..., n) of ``coords`` (d, ..., n) in the frames of primitives
        ``prim`` (n,), one per last index: ``(x − centre) R`` for a box, ``x − centre`` for a
        ball."""
        shape = (self.dim,) + (1,) * (coords.ndim - 2) + (prim.size,)
        local = coords - self.centers[prim].T.reshape(shape)
        if self.any_rotated:
            rot = self.rotated[prim]
            if rot.any():
                R = self.rotation[prim[rot]]  # (m, d, d)
                local[..., rot] = np.einsum("a...m,mab->b...m", local[..., rot], R)
        return local

    def euclidean_cm(self, prim: np.ndarray, coords: np.ndarray) -> np.ndarray:
        """Euclidean distances (..., n) in m from ``coords`` (d, ..., n) to primitives ``prim``
        (n,), one per last index (0 inside): as each primitive's ``euclidean_distance_cm``."""
        local = self.local_cm(prim, coords)
        shape = (self.dim,) + (1,) * (coords.ndim - 2) + (prim.size,)
        if self.all_boxes:
            return _box_euclidean(local, self.half[prim].T.reshape(shape))
        if self.all_balls:
            return _ball_euclidean(local, self.radius[prim])
        box = self.is_box[prim]
        out = np.empty(local.shape[1:])
        if box.any():
            out[..., box] = _box_euclidean(
                local[..., box], self.half[prim[box]].T.reshape(shape[:-1] + (int(box.sum()),))
            )
        ball = ~box
        if ball.any():
            diff = local[..., ball]
            dist = np.sqrt(np.sum(diff * diff, axis=0)) - self.radius[prim[ball]]
            out[..., ball] = np.maximum(dist, 0.0)
        return out

    def signed_distances(self, point, prim) -> np.ndarray:
        """Signed Euclidean distances (n,) in m (negative inside) from one ``point`` (d,) to
        primitives ``prim`` (n,): each primitive's ``signed_distance``, to round-off, in one
        pass (a ground-truth clearance over the candidates of a broad phase)."""
        prim = np.asarray(prim, dtype=np.intp)
        diff = np.asarray(point, dtype=float) - self.centers[prim]  # (n, d)
        out = np.empty(prim.size)
        box = self.is_box[prim]
        if not box.all():
            ball = ~box
            out[ball] = np.linalg.norm(diff[ball], axis=-1) - self.radius[prim[ball]]
        if box.any():
            local = np.einsum("na,nab->nb", diff[box], self.rotation[prim[box]])
            excess = np.abs(local) - self.half[prim[box]]
            outside = np.sqrt(np.sum(np.maximum(excess, 0.0) ** 2, axis=-1))
            inside = np.all(excess <= 0, axis=-1)
            out[box] = np.where(inside, np.max(excess, axis=-1), outside)
        return out

    def box_frame(self, prim: np.ndarray, points: np.ndarray) -> np.ndarray:
        """Box-frame coordinates (n, d) of ``points`` (n, d), point i in box ``prim[i]``'s."""
        return self.local_cm(prim, np.ascontiguousarray(points.T)).T


def _box_euclidean(local: np.ndarray, half: np.ndarray) -> np.ndarray:
    """Distances (...,) from box-frame coordinates ``local`` (d, ...) to boxes of half sizes
    ``half`` (d, ...) (broadcast), summed axis by axis as ``Box.euclidean_distance_cm``."""
    excess = np.abs(local)
    excess -= half
    np.maximum(excess, 0.0, out=excess)
    excess *= excess
    acc = excess[0]  # a view: summed in place, in the same order
    for a in range(1, excess.shape[0]):
        acc += excess[a]
    return np.sqrt(acc, out=acc)


def _ball_euclidean(local: np.ndarray, radius: np.ndarray) -> np.ndarray:
    """Distances (..., n) from coordinates ``local`` (d, ..., n) relative to the balls'
    centres to the balls of ``radius`` (n,) (0 inside), in place in ``local`` and with the
    same operations, in the same order, as the mixed case: ``max(√(Σ_a x_a²) − r, 0)``."""
    local *= local
    acc = local[0]
    for a in range(1, local.shape[0]):
        acc += local[a]
    np.sqrt(acc, out=acc)
    acc -= radius
    return np.maximum(acc, 0.0, out=acc)


def rotation_groups(keys: Sequence) -> tuple[np.ndarray, list[int]]:
    """Group ids (S,) int of primitives by rotation key (``keys[i]`` None for a ball, which
    gets −1) and, per group, the index of its first primitive (the one whose per-rotation
    matrices the group shares)."""
    ids = np.full(len(keys), -1, dtype=int)
    first: dict = {}
    reps: list[int] = []
    for i, key in enumerate(keys):
        if key is None:
            continue
        group = first.get(key)
        if group is None:
            group = first[key] = len(reps)
            reps.append(i)
        ids[i] = group
    return ids, reps
