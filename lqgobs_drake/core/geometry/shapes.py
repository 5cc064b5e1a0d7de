"""Configuration-space obstacle primitives and exact, vectorised Mahalanobis distances.

A primitive is a convex set in R^d (d = 2 or 3): a ball (``Disc`` in 2-D, ``Sphere`` in 3-D)
or an oriented box (``Box``). ``grown(radius)`` turns a workspace obstacle into the
configuration-space obstacle of a disc/sphere robot: a ball grows exactly; a box grows to the
sharp-cornered box ``size + 2 r``, a superset of the exact rounded box ``B ⊕ ball(r)`` (so every
distance to it is a lower bound of the distance to the exact set: conservative, and tested).

Distances: for means ``μ`` (..., d) and a metric ``W = Σ⁻¹`` the Mahalanobis distance
``D(μ) = min_{o ∈ O} ((μ − o)ᵀ W (μ − o))^½`` is computed exactly:

* ball: the nearest point solves the secular equation of the point–ellipsoid problem
  (Newton on ``1/|z(λ)|``, which converges monotonically, to 1e-12 relative; compiled, in
  ``core.kernels.ball_distance``);
* box: in the box frame the problem is a box-constrained quadratic program; its minimiser lies
  in the relative interior of one face (vertex, edge, facet or the interior), and on each face the
  constrained minimiser is a linear solve, so the minimum over the 3^d faces whose minimiser is
  feasible is the exact distance.

The cheap Euclidean distance ``d_E`` brackets it: ``d_E √λ_min(W) ≤ D ≤ d_E √λ_max(W)``, which
the membership test uses to skip the exact computation where the answer is already decided.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np

from ...errors import LQGObsError
from ..kernels.ball_distance import balls_mahalanobis


def _vector(value, name: str, dim: int | None = None) -> np.ndarray:
    try:
        vec = np.array(value, dtype=float).reshape(-1)
    except (TypeError, ValueError, OverflowError) as exc:
        raise LQGObsError(f"{name} must be a list of numbers, got {value!r}") from exc
    if dim is not None and vec.shape != (dim,):
        raise LQGObsError(f"{name} must have {dim} entries, got {vec.size}")
    if vec.size not in (2, 3):
        raise LQGObsError(f"{name} must have 2 or 3 entries, got {vec.size}")
    if not np.all(np.isfinite(vec)):
        raise LQGObsError(f"{name} must be finite, got {value!r}")
    return vec


def _positive(value, name: str, *, allow_zero: bool = False) -> float:
    try:
        val = float(value)
    except (TypeError, ValueError, OverflowError) as exc:
        raise LQGObsError(f"{name} must be a number, got {value!r}") from exc
    if not np.isfinite(val) or val < 0 or (val == 0 and not allow_zero):
        raise LQGObsError(f"{name} must be {'>= 0' if allow_zero else '> 0'}, got {value!r}")
    return val


def rotation_from_yaw(yaw: float) -> np.ndarray:
    """Rotation (2, 2) by ``yaw`` radians."""
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, -s], [s, c]])


@dataclass(frozen=True, init=False)
class Ball:
    """A ball of ``radius`` (m) about ``center`` (d,) in R^d; see ``Disc`` and ``Sphere``."""

    center: np.ndarray
    radius: float

    def __init__(self, center, radius: float, *, name: str = "ball"):
        object.__setattr__(self, "center", _vector(center, f"{name} center"))
        object.__setattr__(self, "radius", _positive(radius, f"{name} radius"))

    @property
    def dim(self) -> int:
        """d, the dimension of the space."""
        return self.center.size

    def grown(self, radius: float) -> Ball:
        """The configuration-space obstacle for a robot of ``radius`` (exact)."""
        return type(self)(self.center, self.radius + radius)

    def euclidean_distance(self, points: np.ndarray) -> np.ndarray:
        """Euclidean distance (...,) from ``points`` (..., d) to the ball (0 inside)."""
        return np.maximum(np.linalg.norm(points - self.center, axis=-1) - self.radius, 0.0)

    def signed_distance(self, points: np.ndarray) -> np.ndarray:
        """Signed Euclidean distance (negative inside) from ``points`` (..., d)."""
        return np.linalg.norm(points - self.center, axis=-1) - self.radius

    def euclidean_distance_cm(self, coords: np.ndarray) -> np.ndarray:
        """As ``euclidean_distance`` for coordinate-major ``coords`` (d, ...): the hot path."""
        return ball_distance_cm(coords, self.center, self.radius)

    def surface_points(self, count: int) -> np.ndarray:
        """``count`` points (count, d) spread over the boundary (for tests and drawing)."""
        if self.dim == 2:
            ang = np.linspace(0, 2 * np.pi, count, endpoint=False)
            unit = np.stack([np.cos(ang), np.sin(ang)], axis=-1)
        else:  # Fibonacci sphere
            k = np.arange(count) + 0.5
            polar = np.arccos(1 - 2 * k / count)
            azim = np.pi * (1 + 5**0.5) * k
            unit = np.stack(
                [np.cos(azim) * np.sin(polar), np.sin(azim) * np.sin(polar), np.cos(polar)], -1
            )
        return self.center + self.radius * unit

    def mahalanobis_distance(self, means: np.ndarray, metric_eig) -> np.ndarray:
        """Exact Mahalanobis distance (J, k) from ``means`` (J, k, d) to the ball.

        ``metric_eig = (w, U)``: eigenvalues (J, d) and eigenvectors (J, d, d) of W = Σ⁻¹ at
        each of the J times.
        """
        w, U = metric_eig
        y = np.einsum("jba,jkb->jka", U, means - self.center)  # eigen-coordinates of μ − o
        return balls_mahalanobis(y[None], w[None], np.array([self.radius]))[0]


def ball_distance_cm(coords: np.ndarray, center, radius) -> np.ndarray:
    """Euclidean distance (...) in m from coordinate-major points ``coords`` (d, ...) to balls
    of ``center`` (d, ...) and ``radius`` (...), broadcast against the points (0 inside): one
    ball (``Ball.euclidean_distance_cm``) or many at once."""
    acc = None
    for a in range(coords.shape[0]):
        diff = coords[a] - center[a]
        diff *= diff
        acc = diff if acc is None else acc.__iadd__(diff)
    np.sqrt(acc, out=acc)
    acc -= radius
    return np.maximum(acc, 0.0, out=acc)


class Disc(Ball):
    """A disc obstacle in the plane: ``center`` (2,) and ``radius`` (m)."""

    def __init__(self, center, radius: float):
        super().__init__(_vector(center, "disc center", 2), radius, name="disc")


class Sphere(Ball):
    """A sphere obstacle in space: ``center`` (3,) and ``radius`` (m)."""

    def __init__(self, center, radius: float):
        super().__init__(_vector(center, "sphere center", 3), radius, name="sphere")


def _face_table(dim: int):
    """Every face of the cube [-1, 1]^dim except the interior: (signs, free mask) pairs."""
    faces = []
    for signs in itertools.product((-1, 0, 1), repeat=dim):
        if any(signs):
            faces.append(np.array(signs, dtype=float))
    return np.array(faces)  # (3^d − 1, d); 0 marks a free coordinate


def _orthonormal(rotation: np.ndarray) -> bool:
    """Whether ``RᵀR = I`` (``np.allclose(RᵀR, I, atol=1e-9)``, written out: a world of
    thousands of boxes checks it once per box)."""
    eye = np.eye(rotation.shape[0])
    return bool(np.all(np.abs(rotation.T @ rotation - eye) <= 1e-9 + 1e-5 * eye))


@dataclass(frozen=True, init=False)
class Box:
    """An oriented box: ``center`` (d,), full side lengths ``size`` (d,) in m, ``rotation``
    (d, d) from the box frame to the world (2-D: give ``yaw`` in radians instead)."""

    center: np.ndarray
    size: np.ndarray
    rotation: np.ndarray

    def __init__(self, center, size, *, yaw: float = 0.0, rotation=None):
        center = _vector(center, "box center")
        size = _vector(size, "box size", center.size)
        if np.any(size <= 0):
            raise LQGObsError(f"box size must be positive, got {size.tolist()}")
        if rotation is None:
            try:
                yaw = float(yaw)
            except (TypeError, ValueError, OverflowError) as exc:
                raise LQGObsError(f"box yaw must be a number, got {yaw!r}") from exc
            if not np.isfinite(yaw):
                raise LQGObsError(f"box yaw must be finite, got {yaw!r}")
            rot2 = rotation_from_yaw(yaw)
            rotation = (
                rot2
                if center.size == 2
                else np.block([[rot2, np.zeros((2, 1))], [np.zeros((1, 2)), np.ones((1, 1))]])
            )
        try:
            rotation = np.array(rotation, dtype=float)
        except (TypeError, ValueError, OverflowError) as exc:
            raise LQGObsError(f"box rotation must be a numeric matrix, got {rotation!r}") from exc
        if rotation.shape != (center.size, center.size) or not _orthonormal(rotation):
            raise LQGObsError("box rotation must be an orthonormal matrix of the box's dimension")
        object.__setattr__(self, "center", center)
        object.__setattr__(self, "size", size)
        object.__setattr__(self, "rotation", rotation)
        # An axis-aligned box skips the rotation in the hot path.
        object.__setattr__(self, "_aligned", bool(np.array_equal(rotation, np.eye(center.size))))

    @property
    def dim(self) -> int:
        """d, the dimension of the space."""
        return self.center.size

    @property
    def half_size(self) -> np.ndarray:
        """Half side lengths (d,)."""
        return 0.5 * self.size

    def grown(self, radius: float) -> Box:
        """Sharp-cornered box grown by ``radius`` on every side: a superset of B ⊕ ball(r)."""
        return Box(self.center, self.size + 2.0 * radius, rotation=self.rotation)

    def to_box_frame(self, points: np.ndarray) -> np.ndarray:
        """Coordinates (..., d) of ``points`` (..., d) in the box frame."""
        return (points - self.center) @ self.rotation

    def euclidean_distance(self, points: np.ndarray) -> np.ndarray:
        """Euclidean distance (...,) from ``points`` (..., d) to the box (0 inside)."""
        excess = np.maximum(np.abs(self.to_box_frame(points)) - self.half_size, 0.0)
        return np.sqrt(np.sum(excess * excess, axis=-1))

    def euclidean_distance_cm(self, coords: np.ndarray) -> np.ndarray:
        """As ``euclidean_distance`` for coordinate-major ``coords`` (d, ...): the hot path."""
        h = self.half_size
        acc = None
        for a in range(self.dim):
            if self._aligned:
                local = coords[a] - self.center[a]
            else:
                local = sum(
                    self.rotation[b, a] * (coords[b] - self.center[b]) for b in range(self.dim)
                )
            np.abs(local, out=local)
            local -= h[a]
            np.maximum(local, 0.0, out=local)
            local *= local
            acc = local if acc is None else acc.__iadd__(local)
        return np.sqrt(acc, out=acc)

    def signed_distance(self, points: np.ndarray) -> np.ndarray:
        """Signed Euclidean distance (negative inside) from ``points`` (..., d)."""
        excess = np.abs(self.to_box_frame(points)) - self.half_size
        outside = np.sqrt(np.sum(np.maximum(excess, 0.0) ** 2, axis=-1))
        return np.where(np.all(excess <= 0, axis=-1), np.max(excess, axis=-1), outside)

    def surface_points(self, per_side: int) -> np.ndarray:
        """Points on the boundary, a grid of ``per_side`` per edge on every facet."""
        h = self.half_size
        grid = np.linspace(-1.0, 1.0, per_side)
        pts = []
        for axis in range(self.dim):
            others = [a for a in range(self.dim) if a != axis]
            mesh = np.meshgrid(*([grid] * len(others)), indexing="ij")
            flat = np.stack([m.reshape(-1) for m in mesh], axis=-1)
            for sign in (-1.0, 1.0):
                local = np.zeros((flat.shape[0], self.dim))
                local[:, axis] = sign
                local[:, others] = flat
                pts.append(local * h)
        local = np.concatenate(pts)
        return self.center + local @ self.rotation.T

    def face_solvers(self, metric: np.ndarray):
        """Per-face matrices for ``mahalanobis_distance``, for metrics (J, d, d) in the world.

        Returns ``(signs, fixed, slack, maps)`` over the F = 3^d faces of the box (facets,
        edges, vertices, and last the interior), coordinate-major (the faces last, so that
        ``box_distance_local`` works on long rows): ``signs`` (d, F), ±1 for a coordinate held
        at ±half, 0 for a free one; ``fixed`` (d, F), 1.0 where a coordinate is held; ``slack``
        (d, F), ∞ where it is held (a held coordinate is on the face by construction, whatever
        the rounding of ``q − e``), else 0; and ``maps`` (2d, d, J, F) that take a point's
        error from face f at time j, ``e = fixed_f q − signs_f h``, to the face's minimiser
        and its value: ``maps[i, a, j, f]`` is row i, column a of that face's map, whose
        first d rows give ``y − q`` (the free coordinates' correction from the Schur gain, the
        held ones moved onto the face) and last d the Schur complement S with ``eᵀ S e`` the
        face's squared distance. The interior has y = q and value 0, so it is feasible
        exactly for the points inside.
        """
        W = np.einsum("ab,jbc,cd->jad", self.rotation.T, metric, self.rotation)
        J, d = W.shape[0], W.shape[1]
        signs = np.vstack([_face_table(d), np.zeros((1, d))])
        fixed = (signs != 0).astype(float)
        maps = np.zeros((J, signs.shape[0], 2 * d, d))
        for f in range(signs.shape[0] - 1):
            held = np.flatnonzero(fixed[f])
            free = np.flatnonzero(fixed[f] == 0)
            Wbb = W[:, held[:, None], held[None, :]]
            if free.size:
                Wff = W[:, free[:, None], free[None, :]]
                Wfb = W[:, free[:, None], held[None, :]]
                gain = np.linalg.solve(Wff, Wfb)  # y_F = q_F + gain e_B
                maps[:, f, free[:, None], held[None, :]] = gain
                Wbb = Wbb - np.swapaxes(Wfb, 1, 2) @ gain
            maps[:, f, held, held] = -1.0  # y_B = q_B − e_B = ±half
            maps[:, f, d + held[:, None], held[None, :]] = Wbb
        slack = np.where(fixed > 0, np.inf, 0.0)
        return signs.T.copy(), fixed.T.copy(), slack.T.copy(), maps.transpose(2, 3, 0, 1).copy()

    def mahalanobis_distance_local(self, q: np.ndarray, solvers, time_index: np.ndarray):
        """Exact distance (N,) for box-frame points ``q`` (N, d) at times ``time_index`` (N,)
        (``box_distance_local`` with this box's half sizes)."""
        return box_distance_local(q, self.half_size, solvers, time_index)

    def mahalanobis_distance(self, means: np.ndarray, metric: np.ndarray, solvers=None):
        """Exact Mahalanobis distance (J, k) from ``means`` (J, k, d), metric (J, d, d)."""
        if solvers is None:
            solvers = self.face_solvers(metric)
        J, k, d = means.shape
        q = self.to_box_frame(means).reshape(-1, d)
        tidx = np.repeat(np.arange(J), k)
        return self.mahalanobis_distance_local(q, solvers, tidx).reshape(J, k)


#: Points per block of ``box_distance_local`` (its arrays are (2d, d, block, 3^d)).
_FACE_BLOCK = 2048


def box_distance_local(q: np.ndarray, half: np.ndarray, solvers, time_index: np.ndarray):
    """Exact Mahalanobis distance (N,) from box-frame points ``q`` (N, d) to the boxes
    ``[−half, half]`` (half sizes (d,), one box, or (N, d), one per point), at the metrics
    ``time_index`` (N,) of ``solvers`` (``Box.face_solvers``: every box of one rotation shares
    them, whatever its centre and size).

    Every face at once, per block of points: the minimiser on a face holds its constrained
    coordinates and solves for the free ones; a face counts only where its free coordinates
    lie on it (within 1e-12 of the half sizes), and the distance is the least value over
    those faces (0 inside: the interior face). The arrays are coordinate-major, (d, n, F):
    every elementwise step runs over the n · F (point, face) pairs at once rather than over
    rows of d.
    """
    signs, fixed, slack, maps = solvers
    half = np.asarray(half, dtype=float)
    d = q.shape[1]
    out = np.empty(q.shape[0])
    fixed, signs, slack = fixed[:, None, :], signs[:, None, :], slack[:, None, :]  # (d, 1, F)
    for start in range(0, q.shape[0], _FACE_BLOCK):
        qc = q[start : start + _FACE_BLOCK].T[:, :, None]  # (d, n, 1)
        h = (
            half[:, None, None]
            if half.ndim == 1
            else half[start : start + _FACE_BLOCK].T[:, :, None]
        )
        err = qc * fixed - signs * h  # (d, n, F)
        g = maps[:, :, time_index[start : start + _FACE_BLOCK]]  # (2d, d, n, F)
        prod = np.einsum("iant,ant->int", g, err)  # (2d, n, F): the map applied to the error
        y = prod[:d]
        y += qc
        ok = np.abs(y) <= h * (1 + 1e-12) + slack  # (d, n, F)
        feasible = ok.all(axis=0)  # (n, F): every coordinate on the face
        val = np.einsum("ant,ant->nt", err, prod[d:])
        val[~feasible] = np.inf
        out[start : start + _FACE_BLOCK] = np.sqrt(np.maximum(val.min(axis=1), 0.0))
    return out
