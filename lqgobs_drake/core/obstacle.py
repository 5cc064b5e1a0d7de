"""The LQG-Obstacle membership test (van den Berg et al., ICRA 2012, §IV): which targets risk a
collision above p.

A target ``c`` is inside the LQG-Obstacle of an estimate ``x̂`` when, at some tabulated time
``t_j`` (the ∞ entry included), the configuration ``N(μ(t_j, c), Σ_q(t_j))`` is too likely to be
in the obstacle ``O = ∪ O_i``:

* ``bound="ellipsoid"`` (the paper's Eq. 25): ``min_i D_i < r_p``, ``r_p = (χ²_d⁻¹(1 − p))^½``,
  with ``D_i`` the Mahalanobis distance of ``μ`` to primitive ``O_i`` under ``Σ_q⁻¹``;
* ``bound="halfspace"``: the separating hyperplane at the Mahalanobis-nearest point of a convex
  ``O_i`` bounds ``P(q ∈ O_i) ≤ Φ(−D_i)``; the risk is split over the primitives by Boole's
  inequality, ``Σ_i Φ(−D_i) ≤ p`` (every split ``p_i`` with ``Σ p_i = p``, such as ``p/k`` over
  the k primitives that come near, certifies no more targets than this sum does). The target is
  inside only where the ellipsoid test also says inside, so ``"halfspace" ⊆ "ellipsoid"``
  always, and both sets certify ``P(collision at t) ≤ p`` at every tabulated t outside them;
* ``p = 1``: the LQR-Obstacle of the mean (``μ(t, c) ∈ O`` for some t).

The hot path decides most (time, target, primitive) triples from the Euclidean bracket
``d_E √λ_min ≤ D ≤ d_E √λ_max`` and computes the exact distance only for the undecided ones.

Culling (same answers). Since ``D ≥ d_E / σ_max(Σ_q(t))``, a primitive whose Euclidean distance
to every mean μ(t, c) is at least ``reach = r_p · max_t σ_max(Σ_q(t))`` has ``D ≥ r_p`` at every
time: it can neither put c inside with the ellipsoid bound or p = 1, nor is it near enough for
the bracket above to look at it. So each call bounds the means of its whole batch of targets by
one box and asks the ``BroadPhase`` for the primitives within ``reach`` of it, then bounds each
target's means (over t) by a box and tests a primitive only on the targets whose box comes
within ``reach`` of the primitive's bounding box. For the half-space bound the risk sums over
all primitives; a primitive farther than ``HALFSPACE_CULL_DISTANCE · max_t σ_max`` has
``D_lower ≥ 40`` and ``Φ(−40) ≈ 4e-350`` is below the smallest double, so the unculled sum
adds exactly 0.0 for it: leaving it out gives the identical float sum, and what it omits (less
than ``P · 4e-350``) is far below the sum's own round-off.
"""

from __future__ import annotations

import functools
from collections.abc import Sequence

import numpy as np
from scipy.special import ndtr, ndtri
from scipy.stats import chi2

from ..errors import LQGObsError
from .broadphase import BroadPhase, primitive_bounds
from .geometry import Ball, Box
from .prediction import COVARIANCE_FLOOR, PredictionTables, prediction_tables

__all__ = [
    "BOUNDS",
    "CONTAINS_CHUNK",
    "COVARIANCE_FLOOR",
    "EXACT_RISK_CUTOFF",
    "HALFSPACE_CULL_DISTANCE",
    "LQGObstacle",
    "ellipsoid_radius",
    "halfspace_radius",
    "validate_probability",
]

BOUNDS = ("ellipsoid", "halfspace")
#: Beyond this Mahalanobis distance a primitive's risk Φ(−D) < 1e-9 is bounded by Φ(−D_lower)
#: instead of being computed exactly (an upper bound, so conservative).
EXACT_RISK_CUTOFF = 6.0
#: Mahalanobis lower bound beyond which a primitive's half-space risk Φ(−D) is 0.0 in double
#: precision (``ndtr(−x) == 0`` for x ≥ 37.7), so it is culled without changing the sum.
HALFSPACE_CULL_DISTANCE = 40.0
#: ``contains`` processes this many targets at a time, so memory stays bounded (≈ 3 d J · 8
#: bytes per target of a chunk, about 6 MB for the planar robot) whatever the number of targets.
CONTAINS_CHUNK = 4096
#: Primitives per block when testing the targets' boxes against the primitives' boxes.
_GAP_BLOCK = 256
#: Relative and absolute slack (m) on the culling reach, for round-off in the bounding boxes.
_REACH_RTOL = 1e-9
_REACH_ATOL = 1e-9


def validate_probability(p) -> float:
    """Return ``p`` as a float in (0, 1], else raise ``LQGObsError`` naming it."""
    try:
        val = float(p)
    except (TypeError, ValueError, OverflowError) as exc:
        raise LQGObsError(f"p must be a number in (0, 1], got {p!r}") from exc
    if not (0.0 < val <= 1.0):
        raise LQGObsError(f"p must be in (0, 1], got {p!r}")
    return val


@functools.lru_cache(maxsize=256)
def ellipsoid_radius(p: float, dim: int) -> float:
    """r_p = (χ²_d⁻¹(1 − p))^½: the contour holding 1 − p of a d-D Gaussian (0 for p = 1)."""
    return float(np.sqrt(chi2.ppf(1.0 - p, dim))) if p < 1 else 0.0


@functools.lru_cache(maxsize=256)
def halfspace_radius(p: float) -> float:
    """Φ⁻¹(1 − p): the one-dimensional quantile of a single separating hyperplane."""
    return float(ndtri(1.0 - p)) if p < 1 else 0.0


class LQGObstacle:
    """The LQG-Obstacle of a robot among convex primitives, for probability bound ``p``.

    ``robot`` provides ``closed_loop`` and ``radius`` (obstacles are grown by it: see
    ``geometry``); ``obstacles`` are workspace primitives (``Disc``/``Sphere``/``Box``) of the
    robot's configuration dimension. ``tables`` may be shared between obstacles of one model
    (they carry the metric ``tables.metric``, computed once). ``culling=False`` tests every
    primitive against every target (the reference the culled answers are tested against).

    ``contains(x_hat, targets)``: x_hat (n,), targets (k, d) → (k,) bool.
    Attributes: ``radius`` r_p and ``halfspace_radius`` Φ⁻¹(1 − p) (dimensionless),
    ``reach`` (m), the Euclidean distance beyond which a primitive is culled, ``obstacles``
    the grown primitives and ``workspace_obstacles`` the given ones.
    """

    def __init__(
        self,
        robot,
        obstacles: Sequence[Ball | Box],
        *,
        p: float = 0.01,
        bound: str = "ellipsoid",
        tables: PredictionTables | None = None,
        culling: bool = True,
    ):
        self.p = validate_probability(p)
        if bound not in BOUNDS:
            raise LQGObsError(f"bound must be one of {BOUNDS}, got {bound!r}")
        self.bound = bound
        if not all(hasattr(robot, a) for a in ("closed_loop", "radius", "num_configurations")):
            raise LQGObsError(f"robot must be a robot model such as PlanarRobot, got {robot!r}")
        self.robot = robot
        self.dim = robot.num_configurations
        self.culling = bool(culling)
        self.tables = tables if tables is not None else prediction_tables(robot.closed_loop)
        self.radius = ellipsoid_radius(self.p, self.dim)
        self.halfspace_radius = halfspace_radius(self.p)
        self._all_times = np.arange(self.tables.num_times)
        metric = self.tables.metric  # shared by every obstacle on these tables
        self.metric = metric.W
        self._metric_eig = (metric.w, metric.U)
        self._sqrt_w_min, self._sqrt_w_max = metric.sqrt_w_min, metric.sqrt_w_max
        # max_t σ_max(Σ_q(t)) = 1 / min_t √λ_min(W(t)), with the numbers the bracket uses, so
        # d_E ≥ reach implies d_E ≥ r / √λ_min(W(t)) (decided outside) at every t.
        sigma_max = 1.0 / float(np.min(self._sqrt_w_min))
        radius = max(self.radius, self.halfspace_radius)
        self.reach = radius * sigma_max * (1 + _REACH_RTOL) + _REACH_ATOL
        self._halfspace_reach = max(
            self.reach, HALFSPACE_CULL_DISTANCE * sigma_max * (1 + _REACH_RTOL) + _REACH_ATOL
        )
        # Search-order hint of furthest_free only: never changes an answer.
        self._end_was_free = False
        self._set_obstacles(obstacles)

    def _set_obstacles(self, obstacles) -> None:
        try:
            obstacles = list(obstacles)
        except TypeError as exc:
            raise LQGObsError(f"obstacles must be a list of primitives, got {obstacles!r}") from exc
        for i, obs in enumerate(obstacles):
            if not isinstance(obs, (Ball, Box)):
                raise LQGObsError(f"obstacle {i} is not a Disc, Sphere or Box: {obs!r}")
            if obs.dim != self.dim:
                raise LQGObsError(
                    f"obstacle {i} is {obs.dim}-D but the robot's configuration is {self.dim}-D"
                )
        self.workspace_obstacles = obstacles
        self.obstacles = [obs.grown(self.robot.radius) for obs in obstacles]
        self._bounds_lo, self._bounds_hi = primitive_bounds(self.obstacles, self.dim)
        self.broadphase = BroadPhase(self._bounds_lo, self._bounds_hi)
        # A box's face solvers are built on first use: most boxes are never near enough to
        # need an exact distance, and building them all is most of the cost of a new model.
        self._box_solver_cache: list = [None] * len(self.obstacles)
        self._box_metric_cache: list = [None] * len(self.obstacles)

    def with_obstacles(self, obstacles: Sequence[Ball | Box]) -> LQGObstacle:
        """A copy among other workspace primitives, sharing robot, p, bound, tables and metric.

        Costs growing the primitives and building the broad phase, not the tables or the
        metric: ≈ 0.1 ms for a few primitives; for 10,000 ≈ 0.35 s, nearly all of it the
        re-validation in ``Box``/``Ball`` construction (the broad phase itself ≈ 10 ms).
        """
        new = object.__new__(type(self))
        new.__dict__.update(
            {
                key: value
                for key, value in self.__dict__.items()
                if key
                not in (
                    "workspace_obstacles",
                    "obstacles",
                    "_bounds_lo",
                    "_bounds_hi",
                    "broadphase",
                    "_box_solver_cache",
                    "_box_metric_cache",
                )
            }
        )
        new._end_was_free = False
        new._set_obstacles(obstacles)
        return new

    def _box_solvers_for(self, i: int):
        if self._box_solver_cache[i] is None:
            self._box_solver_cache[i] = self.obstacles[i].face_solvers(self.metric)
        return self._box_solver_cache[i]

    # -- exact distances (reference path, used by tests and plots) -------------------------
    def means(self, x_hat, targets) -> np.ndarray:
        """Means μ(t_j, c_i) (J, k, d) in m of the configuration for each tabulated time."""
        x_hat, targets = self._check_inputs(x_hat, targets)
        return self.tables.means(x_hat, targets)

    def mahalanobis_distances(self, means: np.ndarray) -> np.ndarray:
        """Exact distances (P, J, k) from means (J, k, d) to each grown primitive (no culling)."""
        out = []
        for i, obs in enumerate(self.obstacles):
            if isinstance(obs, Box):
                out.append(obs.mahalanobis_distance(means, self.metric, self._box_solvers_for(i)))
            else:
                out.append(obs.mahalanobis_distance(means, self._metric_eig))
        return np.array(out)

    def _check_inputs(self, x_hat, targets):
        n = self.robot.closed_loop.model.num_states
        try:
            x_hat = np.asarray(x_hat, dtype=float)
        except (TypeError, ValueError, OverflowError) as exc:
            raise LQGObsError(f"x_hat must be {n} numbers, got {x_hat!r}") from exc
        if x_hat.shape != (n,):
            raise LQGObsError(f"x_hat must have shape ({n},), got {x_hat.shape}")
        try:
            targets = np.asarray(targets, dtype=float)
        except (TypeError, ValueError, OverflowError) as exc:
            raise LQGObsError(f"targets must be a (k, {self.dim}) array, got {targets!r}") from exc
        if targets.ndim == 1 and targets.shape == (self.dim,):
            targets = targets[None]
        if targets.ndim != 2 or targets.shape[1] != self.dim:
            raise LQGObsError(f"targets must have shape (k, {self.dim}), got {targets.shape}")
        if not (np.all(np.isfinite(x_hat)) and np.all(np.isfinite(targets))):
            raise LQGObsError("x_hat and targets must be finite")
        return x_hat, targets

    # -- membership ------------------------------------------------------------------------
    def contains(self, x_hat, targets, *, chunk: int = CONTAINS_CHUNK) -> np.ndarray:
        """Which of ``targets`` (k, d) lie inside the LQG-Obstacle of ``x_hat`` (n,): (k,) bool.

        Targets are processed ``chunk`` at a time (memory O(chunk · J), not O(k · J)); the
        answer does not depend on ``chunk``.
        """
        x_hat, targets = self._check_inputs(x_hat, targets)
        return self._contains(x_hat, targets, chunk=chunk)

    def _contains(self, x_hat, targets, *, chunk: int = CONTAINS_CHUNK) -> np.ndarray:
        k = targets.shape[0]
        chunk = max(1, int(chunk))
        if k <= chunk:
            return self._inside(self.tables.means_cm(x_hat, targets), self._all_times)
        out = np.empty(k, dtype=bool)
        for start in range(0, k, chunk):
            part = targets[start : start + chunk]
            out[start : start + chunk] = self._inside(
                self.tables.means_cm(x_hat, part), self._all_times
            )
        return out

    def furthest_free(self, x_hat, targets, *, chunk: int = 24) -> int:
        """Index of the last target (k, d) outside the obstacle, or −1 if none is free.

        Targets are tested in chunks of ``chunk`` from the end, doubling, so the search stops
        at the first chunk that holds a free one: the selector's hot path (targets ordered
        along the path). When the previous search found the very last target free (an open
        stretch of path, where it usually still is), the last target is tried alone first,
        which is several times cheaper than a chunk. That hint changes the search order,
        hence the time, never the answer.
        """
        x_hat, targets = self._check_inputs(x_hat, targets)
        k = targets.shape[0]
        stop = k
        size = 1 if self._end_was_free else chunk
        while stop > 0:
            start = max(0, stop - size)
            free = np.flatnonzero(~self._contains(x_hat, targets[start:stop]))
            if free.size:
                found = int(start + free[-1])
                self._end_was_free = found == k - 1
                return found
            stop = start
            size = chunk if size < chunk else 2 * size  # blocked stretches tend to be long
        self._end_was_free = False
        return -1

    def _near_targets(self, lo: np.ndarray, hi: np.ndarray, reaches: tuple[float, ...]):
        """Primitives (S,) that may matter and, per reach, which targets (S, k) bool they may
        matter for.

        ``lo``, ``hi`` (d, k) in m: each target's box around its means over time. A primitive
        is kept for a target when its bounding box is within the reach (m) of the target's box;
        the primitives (ascending) are those within ``reaches[0]``, the largest, of the box
        around all the targets.
        """
        k = lo.shape[1]
        num = len(self.obstacles)
        if not self.culling:
            return np.arange(num), [np.ones((num, k), dtype=bool) for _ in reaches]
        cand = self.broadphase.query(lo.min(axis=1), hi.max(axis=1), reaches[0])
        near = [np.empty((cand.size, k), dtype=bool) for _ in reaches]
        for s in range(0, cand.size, _GAP_BLOCK):
            idx = cand[s : s + _GAP_BLOCK]
            plo = self._bounds_lo[idx][:, :, None]
            phi = self._bounds_hi[idx][:, :, None]
            gap = np.maximum(plo - hi[None], lo[None] - phi)  # (S_b, d, k)
            np.maximum(gap, 0.0, out=gap)
            gap *= gap
            dist = np.sqrt(gap.sum(axis=1))
            for mask, reach in zip(near, reaches, strict=True):
                mask[s : s + _GAP_BLOCK] = dist <= reach
        return cand, near

    def _inside(self, means_cm: np.ndarray, times: np.ndarray) -> np.ndarray:
        """Membership (k,) for coordinate-major means (d, J, k) at table indices ``times``."""
        _, J, k = means_cm.shape
        inside = np.zeros(k, dtype=bool)
        if k == 0 or not self.obstacles:
            return inside
        halfspace = self.bound == "halfspace" and self.p < 1.0
        lo, hi = means_cm.min(axis=1), means_cm.max(axis=1)  # (d, k)
        if halfspace:
            # The risk sum needs the primitives within the half-space reach, the ellipsoid test
            # only those within self.reach.
            cand, (near_any, near) = self._near_targets(lo, hi, (self._halfspace_reach, self.reach))
        else:
            cand, (near,) = self._near_targets(lo, hi, (self.reach,))
        if cand.size == 0:
            return inside

        def subset(idx):
            return means_cm if idx.size == k else means_cm[:, :, idx]

        if self.p >= 1.0:
            for s, i in enumerate(cand):
                idx = np.flatnonzero(near[s] & ~inside)
                if idx.size:
                    d_e = self.obstacles[i].euclidean_distance_cm(subset(idx))
                    inside[idx[(d_e <= 0.0).any(axis=0)]] = True
            return inside

        r = self.radius
        sqrt_w_min = self._sqrt_w_min[times]
        sqrt_w_max = self._sqrt_w_max[times]
        r_lo = r / sqrt_w_min[:, None]  # d_E ≥ r_lo ⇒ D ≥ r (decided outside)
        r_hi = r / sqrt_w_max[:, None]  # d_E < r_hi ⇒ D < r (decided inside)
        r_hs_hi = self.halfspace_radius / sqrt_w_max[:, None]
        # Ellipsoid test, pass 1: the Euclidean bracket. ``ell_in`` (J, k) marks the (time,
        # target) pairs decided inside; in half-space mode ``inside`` holds the targets where a
        # single primitive has D_upper below the one-dimensional quantile (Φ(−D) > p: inside
        # for sure), in ellipsoid mode the targets decided inside.
        ell_in = np.zeros((J, k), dtype=bool)
        undecided = []  # (primitive, target indices (m,), undecided pairs (J, m))
        for s, i in enumerate(cand):
            idx = np.flatnonzero(near[s] & ~inside)
            if idx.size == 0:
                continue
            d_e = self.obstacles[i].euclidean_distance_cm(subset(idx))  # (J, m)
            din = d_e < r_hi
            if halfspace:
                ell_in[:, idx] |= din
                inside[idx[(d_e < r_hs_hi).any(axis=0)]] = True
            else:
                inside[idx[din.any(axis=0)]] = True
            und = (d_e < r_lo) & ~din
            if und.any():
                undecided.append((i, idx, und))
        # Pass 2: exact distances for the undecided pairs not yet decided by another primitive.
        for i, idx, und in undecided:
            keep = ~inside[idx]
            if halfspace:
                und = und & ~ell_in[:, idx]
            jj, pos = np.nonzero(und & keep[None, :])
            if jj.size == 0:
                continue
            kk = idx[pos]
            closer = self._closer_than(i, means_cm, jj, kk, times, r)
            if halfspace:
                ell_in[jj[closer], kk[closer]] = True
            else:
                inside[kk[closer]] = True
        if not halfspace:
            return inside
        # Half-space test, only where the ellipsoid test says inside and no single primitive
        # already decided: the risk Σ_i Φ(−D_i), summed in primitive order.
        jj, kk = np.nonzero(ell_in & ~inside[None, :])
        if jj.size == 0:
            return inside
        risk = np.zeros(jj.size)
        for s, i in enumerate(cand):
            sel = np.flatnonzero(near_any[s][kk])
            if sel.size == 0:
                continue
            js, ks = jj[sel], kk[sel]
            dist = self.obstacles[i].euclidean_distance_cm(means_cm[:, js, ks]) * sqrt_w_min[js]
            exact = dist < EXACT_RISK_CUTOFF
            if exact.any():
                dist[exact] = self._exact(i, means_cm, js[exact], ks[exact], times)
            risk[sel] += ndtr(-dist)
        inside[kk[risk > self.p]] = True
        return inside

    def _closer_than(self, i, means_cm, jj, kk, times, r) -> np.ndarray:
        """Whether D_i < r for the given (time, target) pairs: exact where it must be.

        For a box, two cheap bounds come first: the distance to the face's supporting
        half-space (a lower bound, since the box lies inside it) and the distance to the
        Euclidean projection onto the box (an upper bound, since that point is in the box).
        """
        obs = self.obstacles[i]
        if not isinstance(obs, Box):
            return self._exact(i, means_cm, jj, kk, times) < r
        t = times[jj]
        q = obs.to_box_frame(means_cm[:, jj, kk].T)  # (N, d) in the box frame
        sigma_diag, W_box = self._box_metric_for(i)
        excess = np.maximum(np.abs(q) - obs.half_size, 0.0)
        lower = np.max(excess / np.sqrt(sigma_diag[t]), axis=-1)
        err = q - np.clip(q, -obs.half_size, obs.half_size)
        upper = np.sqrt(np.einsum("na,nab,nb->n", err, W_box[t], err))
        out = upper < r
        todo = np.flatnonzero(~out & (lower < r))
        if todo.size:
            solvers = self._box_solvers_for(i)
            out[todo] = obs.mahalanobis_distance_local(q[todo], solvers, t[todo]) < r
        return out

    def _box_metric_for(self, i: int):
        """Per-time diag(Rᵀ Σ_q R) (J, d) in m² and Rᵀ Σ_q⁻¹ R (J, d, d) in box i's frame."""
        if self._box_metric_cache[i] is None:
            R = self.obstacles[i].rotation
            sigma = self.tables.Sigma_q + COVARIANCE_FLOOR * np.eye(self.dim)
            sigma_box = np.einsum("ab,jbc,cd->jad", R.T, sigma, R)
            W_box = np.einsum("ab,jbc,cd->jad", R.T, self.metric, R)
            self._box_metric_cache[i] = (np.einsum("jaa->ja", sigma_box), W_box)
        return self._box_metric_cache[i]

    def _exact(self, i, means_cm, jj, kk, times) -> np.ndarray:
        obs = self.obstacles[i]
        pts = means_cm[:, jj, kk].T
        jj = times[jj]  # local time index → table index
        if isinstance(obs, Box):
            return obs.mahalanobis_distance_local(
                obs.to_box_frame(pts), self._box_solvers_for(i), jj
            )
        w, U = self._metric_eig
        return obs.mahalanobis_distance(pts[:, None, :], (w[jj], U[jj]))[:, 0]

    def risk(self, x_hat, targets) -> np.ndarray:
        """Per-time collision risk bounds (J, k) for diagnostics and plots (no culling).

        ``"ellipsoid"``: the largest p for which each target is outside at that time, i.e.
        ``1 − χ²_d(min_i D_i²)``; ``"halfspace"``: ``Σ_i Φ(−D_i)`` (capped at 1).
        """
        means = self.means(x_hat, targets)
        dist = self.mahalanobis_distances(means)
        if self.bound == "ellipsoid":
            return chi2.sf(np.min(dist, axis=0) ** 2, self.dim)
        return np.minimum(np.sum(ndtr(-dist), axis=0), 1.0)
