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
* ``bound="exact"``: each half-space term is replaced by ``min(Φ(−D_i), P̂_i)``, with ``P̂_i``
  the rigorous upper bound of the Gaussian probability ``P(q ∈ O_i)`` of ``core.geometry.exact``,
  computed only where the half-space sum exceeds p (``core.obstacle.exact_bound``); so
  ``"exact" ⊆ "halfspace"`` on the tabulated grid. Between the tabulated times the
  certification exists only for the Mahalanobis-distance form (below), so with
  ``between_samples=True`` the exact bound certifies the continuous path with the half-space
  test: its answers are then the half-space ones; the exact bound is tighter on the grid
  (``between_samples=False``), where it decides each tabulated time;
* ``p = 1``: the LQR-Obstacle of the mean (``μ(t, c) ∈ O`` for some t).

Between the tabulated times (``between_samples=True``, the default; docs/method.md §4, "Between
tabulated times"), the tests cover the continuous mean path and covariance on ``[0, T]``: on
step j the mean stays within ``e_j`` (``BetweenSamples.chord_error``) of the chord
``[μ(t_j), μ(t_{j+1})]``, and ``Σ̄_j ⪰ Σ_q(t)``. A piece of the chord with centre ``m`` and
half-length ``h`` lies in the ball ``(m, ρ = h + e_j)``; the Mahalanobis distance of any point of
it is at least ``D(m) − ρ √λ_max(Σ̄_j⁻¹)``, which replaces ``D`` in both bounds (p = 1:
``d_E(m) ≤ ρ``). Pieces that this does not certify are split (``BETWEEN_REFINEMENT``) and the
finest still flagged make the target inside; a chord point with ``D(m) < r_p`` (or inside, for
p = 1) makes it inside at once. The ∞ entry is tested as a point. ``between_samples=False`` is
the test on the grid alone.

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

import dataclasses
import functools
from collections.abc import Sequence

import numpy as np
from scipy.special import chdtrc, erfc, ndtr, ndtri
from scipy.stats import chi2

from ...errors import LQGObsError
from ..geometry.broadphase import BroadPhase, box_distance, primitive_bounds
from ..geometry.pairs import PrimitiveArrays, rotation_groups
from ..geometry.shapes import Ball, Box, box_distance_local
from ..model.prediction import COVARIANCE_FLOOR, PredictionTables, prediction_tables
from . import exact_bound

__all__ = [
    "BETWEEN_REFINEMENT",
    "BOUNDS",
    "CONTAINS_CHUNK",
    "COVARIANCE_FLOOR",
    "EXACT_RISK_CUTOFF",
    "HALFSPACE_CULL_DISTANCE",
    "LQGObstacle",
    "chi2_sf",
    "ellipsoid_radius",
    "halfspace_radius",
    "validate_probability",
]

BOUNDS = ("ellipsoid", "halfspace", "exact")
#: The bounds that sum a risk over the primitives (Boole) and so need the half-space reach.
_SUMMED = ("halfspace", "exact")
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
_BETWEEN_CHUNK = 1024
#: The most (ball, primitive) pairs that ``furthest_free`` brackets in one first pass over a
#: chunk of targets; beyond it the grid test screens the chunk first (measured crossover: the
#: quadrotor's chunks stay below about 12,000 pairs, the planar field-10k's start at 150,000).
_FIRST_PASS_BUDGET = 30_000
#: Primitives per block when testing the targets' boxes against the primitives' boxes.
_GAP_BLOCK = 256
#: Up to this many primitives, every one is tested against the targets' boxes directly.
_SMALL_WORLD = 64
#: Relative and absolute slack (m) on the culling reach, for round-off in the bounding boxes.
_REACH_RTOL = 1e-9
_REACH_ATOL = 1e-9


def _flatnonzero(a: np.ndarray) -> np.ndarray:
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


@dataclasses.dataclass(frozen=True)
class _BetweenPass:
    """What the between-samples first pass leaves for the refinement (k targets, N steps):
    ``inside`` (k,) bool; the flagged balls' ``step`` and ``owner`` (target) (m,) int; the
    chord midpoints ``points`` (d, N+1, k) and half-chords ``half`` (d, N, k) m, the chords'
    ``length`` and errors ``err`` (N, k) m; ``near`` from ``_near_targets``."""

    inside: np.ndarray
    step: np.ndarray
    owner: np.ndarray
    points: np.ndarray
    half: np.ndarray
    length: np.ndarray
    err: np.ndarray
    near: tuple


class LQGObstacle:
    """The LQG-Obstacle of a robot among convex primitives, for probability bound ``p``.

    ``robot`` provides ``closed_loop`` and ``radius`` (obstacles are grown by it: see
    ``geometry``); ``obstacles`` are workspace primitives (``Disc``/``Sphere``/``Box``) of the
    robot's configuration dimension. ``tables`` may be shared between obstacles of one model
    (they carry the metric ``tables.metric``, computed once). ``culling=False`` tests every
    primitive against every target (the reference the culled answers are tested against).
    ``between_samples=True`` certifies the continuous mean path and covariance between the
    tabulated times too (module doc); ``False`` tests the grid alone.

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
        between_samples: bool = True,
    ):
        self.p = validate_probability(p)
        if bound not in BOUNDS:
            raise LQGObsError(f"bound must be one of {BOUNDS}, got {bound!r}")
        self.bound = bound
        if not all(hasattr(robot, a) for a in ("closed_loop", "radius", "num_configurations")):
            raise LQGObsError(f"robot must be a robot model such as PlanarRobot, got {robot!r}")
        self.culling = bool(culling)
        self.between_samples = bool(between_samples)
        self._set_tables(robot, tables)
        self._set_obstacles(obstacles)

    def _set_tables(self, robot, tables: PredictionTables | None) -> None:
        """Everything that depends on the robot's loop and tables (not on the primitives)."""
        self.robot = robot
        self.dim = robot.num_configurations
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
        if self.between_samples:
            between = self.tables.between
            if between is None:
                raise LQGObsError(
                    "between_samples=True needs tables with between-sample bounds "
                    "(prediction_tables or sampled_data_tables), got tables without them"
                )
            if between.grid_covariance is not self.tables.Sigma_q:
                raise LQGObsError(
                    "the tables' Sigma_q was replaced without updating their between-sample "
                    "covariance: use PredictionTables.with_initial_covariance_change"
                )
            tube = self.tables.between_metric  # grid entries, then one per step
            self._tube_metric = tube
            self._tube_cond = tube.max_condition
            J = self.tables.num_times
            # The first pass's balls: one per step (metric J + j), then the ∞ entry (J − 1).
            self._first_midx = np.concatenate([J + np.arange(J - 2), [J - 1]])
            s_min = tube.sqrt_w_min[self._first_midx][:, None]
            s_max = tube.sqrt_w_max[self._first_midx][:, None]
            # Thresholds of the first pass, per ball (P, 1): see _first_pass.
            self._first_s_max = s_max
            self._first_cond = s_max / s_min
            self._first_r_lo = self.radius / s_min
            self._first_c_hi = self.radius / s_max
            sigma_max = tube.sigma_max
        else:
            sigma_max = metric.sigma_max
        radius = max(self.radius, self.halfspace_radius)
        self.reach = radius * sigma_max * (1 + _REACH_RTOL) + _REACH_ATOL
        self._halfspace_reach = max(
            self.reach, HALFSPACE_CULL_DISTANCE * sigma_max * (1 + _REACH_RTOL) + _REACH_ATOL
        )
        # Search-order hint of furthest_free only: never changes an answer.
        self._end_was_free = False
        # Per-rotation matrices of the boxes (they depend on the tables and a box's rotation,
        # not on its centre or size): shared by every box of one rotation.
        self._rotation_cache: dict = {}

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
        self._broadphase = None  # built on first use (``broadphase``)
        self._rotation_keys = [
            obs.rotation.tobytes() if isinstance(obs, Box) else None for obs in self.obstacles
        ]
        self._arrays = PrimitiveArrays(self.obstacles, self.dim)
        self._set_groups()

    @property
    def broadphase(self) -> BroadPhase:
        """The ``BroadPhase`` over the grown primitives' bounding boxes, built on first use: a
        world of at most ``_SMALL_WORLD`` primitives never needs it (``_near_targets``), such
        as the one moving obstacle a selector tests on its relative tables every cycle."""
        if self._broadphase is None:
            self._broadphase = BroadPhase(self._bounds_lo, self._bounds_hi)
        return self._broadphase

    def _set_groups(self) -> None:
        """The boxes grouped by rotation key (``pairs.rotation_groups``): a group shares its
        per-rotation matrices, so its exact distances are computed in one pass."""
        self._groups, self._group_rep = rotation_groups(self._rotation_keys)

    def _per_rotation(self, kind: str, i: int, build):
        """``build(box)`` for box i, computed once per (kind, rotation) on these tables."""
        key = (kind, self._rotation_keys[i])
        found = self._rotation_cache.get(key)
        if found is None:
            found = build(self.obstacles[i])
            self._rotation_cache[key] = found
        return found

    def prepare(self, max_rotations: int = 8) -> int:
        """Build now what the exact box distances need on these tables (the face solvers and
        box-frame metrics of ``geometry.Box``), when the boxes have at most ``max_rotations``
        distinct rotations; else leave it to first use. Never changes an answer: it moves the
        cost of a cell's first cycle (≈ 2 ms per rotation for the quadrotor) to the warm-up.
        Returns the number of rotations built."""
        first = {}
        for i, key in enumerate(self._rotation_keys):
            if key is not None and key not in first:
                first[key] = i
        if len(first) > max_rotations:
            return 0
        for i in first.values():
            self._box_solvers_for(i)
            self._box_metric_for(i)
            if self.between_samples:
                self._tube_box_for(i)
        return len(first)

    def _reference_contains(self, x_hat, targets) -> np.ndarray:
        """``contains`` with every box's matrices built for that box alone, not shared per
        rotation: the reference that the shared ones are tested against (same answers)."""
        ref = object.__new__(type(self))
        ref.__dict__.update(self.__dict__)
        ref._rotation_keys = [
            None if key is None else ("box", i) for i, key in enumerate(self._rotation_keys)
        ]
        ref._rotation_cache = {}
        ref._set_groups()
        return ref.contains(x_hat, targets)

    def with_tables(self, robot, tables: PredictionTables | None = None) -> LQGObstacle:
        """A copy for another loop (``robot``, e.g. another relinearisation cell of the same
        robot) and ``tables``, sharing the grown primitives and the broad phase: equal to
        ``LQGObstacle(robot, self.workspace_obstacles, ...)`` with the same options, without
        regrowing the primitives (``robot`` must have the same radius and dimension, else they
        are regrown)."""
        if not all(hasattr(robot, a) for a in ("closed_loop", "radius", "num_configurations")):
            raise LQGObsError(f"robot must be a robot model such as PlanarRobot, got {robot!r}")
        new = object.__new__(type(self))
        new.p, new.bound = self.p, self.bound
        new.culling, new.between_samples = self.culling, self.between_samples
        new._set_tables(robot, tables)
        if robot.num_configurations == self.dim and robot.radius == self.robot.radius:
            for key in (
                "workspace_obstacles",
                "obstacles",
                "_bounds_lo",
                "_bounds_hi",
                "_rotation_keys",
                "_arrays",
                "_groups",
                "_group_rep",
            ):
                setattr(new, key, getattr(self, key))
            new._broadphase = self.broadphase  # built once, shared by every copy
        else:
            new._set_obstacles(self.workspace_obstacles)
        return new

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
                    "_broadphase",
                    "_rotation_keys",
                    "_arrays",
                    "_groups",
                    "_group_rep",
                )
            }
        )
        new._end_was_free = False
        new._set_obstacles(obstacles)  # the per-rotation matrices stay shared (same tables)
        return new

    def _box_solvers_for(self, i: int):
        return self._per_rotation("grid", i, lambda obs: obs.face_solvers(self.metric))

    # -- exact distances (reference path, used by tests and plots) -------------------------
    def means(self, x_hat, targets) -> np.ndarray:
        """Means μ(t_j, c_i) (J, k, d) in m of the configuration for each tabulated time."""
        x_hat, targets = self._check_inputs(x_hat, targets)
        return self.tables.means(x_hat, targets)

    def mahalanobis_distances(self, means: np.ndarray, indices=None) -> np.ndarray:
        """Exact distances (P, J, k) from means (J, k, d) to each grown primitive (no culling),
        or to the primitives ``indices`` (P,) only, in that order."""
        out = []
        for i in range(len(self.obstacles)) if indices is None else indices:
            obs = self.obstacles[i]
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
        if self.between_samples:
            chunk = min(chunk, _BETWEEN_CHUNK)
            if k <= chunk:
                return self._inside_between(x_hat, targets)
            out = np.empty(k, dtype=bool)
            for start in range(0, k, chunk):
                out[start : start + chunk] = self._inside_between(
                    x_hat, targets[start : start + chunk]
                )
            return out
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
            if self.between_samples:
                found = self._furthest_free_between(x_hat, targets[start:stop])
                found = start + found if found >= 0 else -1
            else:
                free = _flatnonzero(~self._contains(x_hat, targets[start:stop]))
                found = int(start + free[-1]) if free.size else -1
            if found >= 0:
                self._end_was_free = found == k - 1
                return int(found)
            stop = start
            size = chunk if size < chunk else 2 * size  # blocked stretches tend to be long
        self._end_was_free = False
        return -1

    def _furthest_free_between(self, x_hat, part: np.ndarray) -> int:
        """The last index of ``part`` (m, d) free under the between-samples test, or −1.

        The first pass (``_between_first``) runs on all of ``part`` at once: it decides most
        targets inside, and leaves the rest with their flagged balls. Only those are refined,
        from the last one backwards in groups of 4, 16, 64, …: the answer is the full test's,
        with the costly refinement spent on few targets (the last candidates, near the end of
        the free stretch, are the ones that usually decide). Where the first pass would bracket
        more than ``_FIRST_PASS_BUDGET`` (ball, primitive) pairs (many primitives near long
        chords), the grid screens first (``_furthest_free_screened``).
        """
        if not self.obstacles:
            return part.shape[0] - 1
        first = self._between_first(x_hat, part, budget=_FIRST_PASS_BUDGET)
        if first is None:
            return self._furthest_free_screened(x_hat, part)
        inside = first.inside.copy()
        order = _flatnonzero(~inside)[::-1]
        pos, group = 0, 4
        while pos < order.size:
            idx = order[pos : pos + group]
            self._between_refine(first, inside, idx)
            free = idx[~inside[idx]]
            if free.size:  # idx descends: the first free one is the last
                return int(free[0])
            pos += group
            group *= 4
        return -1

    def _furthest_free_screened(self, x_hat, part: np.ndarray) -> int:
        """``_furthest_free_between`` by the grid screen: a target inside on the tabulated grid
        is inside the between-samples obstacle too (it contains the grid's), so the grid test
        (whose means bound fewer primitives than the chords' balls) runs on ``part`` first, and
        only the targets it leaves free get the full test, from the last one backwards in
        groups of 4, 16, 64, … (under ``bound="exact"`` the grid's half-space answer screens:
        the between-samples test certifies with the half-space bound, whose grid obstacle
        contains the exact one's, so it screens out more and never a target that is free)."""
        grid_inside = self._inside(self.tables.means_cm(x_hat, part), self._all_times, exact=False)
        order = _flatnonzero(~grid_inside)[::-1]
        pos, group = 0, 4
        while pos < order.size:
            idx = order[pos : pos + group]
            free = _flatnonzero(~self._contains(x_hat, part[idx]))
            if free.size:
                return int(idx[free[0]])  # idx descends: the first free one is the last
            pos += group
            group *= 4
        return -1

    def _near_targets(self, lo: np.ndarray, hi: np.ndarray, reaches: tuple[float, ...]):
        """Primitives (S,) that may matter and, per reach, which targets (S, k) bool they may
        matter for.

        ``lo``, ``hi`` (d, k) in m: each target's box around its means over time. A primitive
        is kept for a target when its bounding box is within the reach (m) of the target's box;
        the primitives (ascending) are those within ``reaches[0]``, the largest, of the box
        around all the targets (in a world of at most ``_SMALL_WORLD`` primitives, those within
        it of some target's box: no more, and the broad phase's query would cost more than
        testing them all).
        """
        k = lo.shape[1]
        num = len(self.obstacles)
        if not self.culling:
            return np.arange(num), [np.ones((num, k), dtype=bool) for _ in reaches]
        if num == 1:  # one primitive (a moving obstacle's test): the same gaps, fewer steps
            return self._near_one(lo, hi, reaches)
        small = num <= _SMALL_WORLD
        if small:
            cand = np.arange(num)
        else:
            cand = self.broadphase.query(lo.min(axis=1), hi.max(axis=1), reaches[0])
        near = [np.empty((cand.size, k), dtype=bool) for _ in reaches]
        for s in range(0, cand.size, _GAP_BLOCK):
            idx = cand[s : s + _GAP_BLOCK]
            plo = self._bounds_lo[idx][:, :, None]
            phi = self._bounds_hi[idx][:, :, None]
            dist = box_distance(plo, phi, lo[None], hi[None], axis=1)  # (S_b, k)
            for mask, reach in zip(near, reaches, strict=True):
                mask[s : s + _GAP_BLOCK] = dist <= reach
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

    def _inside(self, means_cm: np.ndarray, times: np.ndarray, exact=None) -> np.ndarray:
        """Membership (k,) for coordinate-major means (d, J, k) at table indices ``times``;
        ``exact=False`` gives the half-space answer for ``bound="exact"``."""
        k = means_cm.shape[2]
        if k == 0 or not self.obstacles:
            return np.zeros(k, dtype=bool)
        halfspace = self.bound in _SUMMED and self.p < 1.0
        lo, hi = means_cm.min(axis=1), means_cm.max(axis=1)  # (d, k)
        if not halfspace:
            near = self._near_targets(lo, hi, (self.reach,))
            if self.p >= 1.0:
                return self._inside_mean(means_cm, near)
            return self._inside_ellipsoid(means_cm, times, near)
        # The risk sum needs the primitives within the half-space reach, the ellipsoid test
        # only those within self.reach.
        near = self._near_targets(lo, hi, (self._halfspace_reach, self.reach))
        return self._inside_halfspace(
            means_cm, times, near, self.bound == "exact" and exact is not False
        )

    def _inside_halfspace(self, means_cm: np.ndarray, times: np.ndarray, near, exact: bool):
        """The half-space bound (``exact``: the exact one) on the grid, for means (d, J, k) at
        table indices ``times`` (J,); ``near`` from ``_near_targets`` (both reaches): the
        ellipsoid test first, then the risk sum where it says inside."""
        _, J, k = means_cm.shape
        inside = np.zeros(k, dtype=bool)
        cand, (near_any, near) = near
        if cand.size == 0:
            return inside

        def subset(idx):
            return means_cm if idx.size == k else means_cm[:, :, idx]

        r = self.radius
        sqrt_w_min = self._sqrt_w_min[times]
        sqrt_w_max = self._sqrt_w_max[times]
        r_lo = r / sqrt_w_min[:, None]  # d_E ≥ r_lo ⇒ D ≥ r (decided outside)
        r_hi = r / sqrt_w_max[:, None]  # d_E < r_hi ⇒ D < r (decided inside)
        r_hs_hi = self.halfspace_radius / sqrt_w_max[:, None]
        # Ellipsoid test, pass 1: the Euclidean bracket. ``ell_in`` (J, k) marks the (time,
        # target) pairs decided inside; ``inside`` holds the targets where a single primitive
        # has D_upper below the one-dimensional quantile (Φ(−D) > p: inside for sure).
        ell_in = np.zeros((J, k), dtype=bool)
        undecided = []  # (primitive, target indices (m,), undecided pairs (J, m))
        for s, i in enumerate(cand):
            idx = _flatnonzero(near[s] & ~inside)
            if idx.size == 0:
                continue
            d_e = self.obstacles[i].euclidean_distance_cm(subset(idx))  # (J, m)
            din = d_e < r_hi
            ell_in[:, idx] |= din
            if not exact:  # Φ(−D) > p alone: inside (the exact term may be below p)
                inside[idx[(d_e < r_hs_hi).any(axis=0)]] = True
            elif isinstance(self.obstacles[i], Box) or self.dim == 2:
                # One box's or disc's cheap lower bound above p alone: inside.
                # At each target's time nearest it (the likeliest to decide it).
                near_box = np.where(d_e < r_hs_hi, d_e, np.inf)
                pos = _flatnonzero(np.isfinite(near_box).any(axis=0))
                if pos.size:
                    jj = np.argmin(near_box[:, pos], axis=0)
                    hit = exact_bound.surely_above(
                        self.obstacles[i], self.tables, subset(idx)[:, jj, pos].T,
                        times[jj], self.p,
                    )  # fmt: skip
                    inside[idx[pos[hit]]] = True
            und = (d_e < r_lo) & ~din
            if und.any():
                undecided.append((i, idx, und))
        # Pass 2: exact distances for the undecided pairs not yet decided by another primitive.
        for i, idx, und in undecided:
            jj, pos = (und & ~ell_in[:, idx] & ~inside[idx][None, :]).nonzero()
            if jj.size == 0:
                continue
            kk = idx[pos]
            closer = self._pair_closer_than(np.full(jj.size, i), means_cm, jj, kk, times, r)
            ell_in[jj[closer], kk[closer]] = True
        # Half-space test, only where the ellipsoid test says inside and no single primitive
        # already decided: the risk Σ_i Φ(−D_i), summed in primitive order.
        jj, kk = (ell_in & ~inside[None, :]).nonzero()
        if jj.size == 0:
            return inside
        risk = np.zeros(jj.size)
        parts = []  # the terms, for the exact bound
        for s, i in enumerate(cand):
            sel = _flatnonzero(near_any[s][kk])
            if sel.size == 0:
                continue
            js, ks = jj[sel], kk[sel]
            dist = self.obstacles[i].euclidean_distance_cm(means_cm[:, js, ks]) * sqrt_w_min[js]
            close = dist < EXACT_RISK_CUTOFF
            if close.any():
                dist[close] = self._exact(i, means_cm, js[close], ks[close], times)
            term = halfspace_term(dist)
            risk[sel] += term
            if exact:
                parts.append((i, sel, term))
        if exact:
            return exact_bound.grid_inside(self, inside, means_cm, jj, kk, times, risk, parts)
        inside[kk[risk > self.p]] = True
        return inside

    def _inside_mean(self, means_cm: np.ndarray, near) -> np.ndarray:
        """p = 1 (the LQR-Obstacle of the mean): whether a mean (d, J, k) is in a primitive."""
        k = means_cm.shape[2]
        inside = np.zeros(k, dtype=bool)
        cand, (near,) = near
        for s, i in enumerate(cand):
            idx = _flatnonzero(near[s] & ~inside)
            if idx.size:
                d_e = self.obstacles[i].euclidean_distance_cm(means_cm[:, :, idx])
                inside[idx[(d_e <= 0.0).any(axis=0)]] = True
        return inside

    def _inside_ellipsoid(self, means_cm: np.ndarray, times: np.ndarray, near) -> np.ndarray:
        """The ellipsoid bound on the grid: whether ``min_i D_i < r_p`` at some time, for means
        (d, J, k) at table indices ``times`` (J,); ``near`` from ``_near_targets``.

        Every (primitive, target) pair the culling keeps is bracketed at once
        (``pairs.PrimitiveArrays``): ``d_E < r_p / √λ_max`` decides inside, ``d_E ≥ r_p /
        √λ_min`` outside, and the pairs in between get the box bounds or the exact distance
        (``_pair_closer_than``).
        """
        k = means_cm.shape[2]
        inside = np.zeros(k, dtype=bool)
        cand, (near,) = near
        ps, pk = near.nonzero()  # the pairs, primitive-major
        if ps.size == 0:
            return inside
        prim = cand[ps]
        r = self.radius
        r_lo = r / self._sqrt_w_min[times][:, None]  # d_E ≥ r_lo ⇒ D ≥ r (outside)
        r_hi = r / self._sqrt_w_max[times][:, None]  # d_E < r_hi ⇒ D < r (inside)
        d_e = self._arrays.euclidean_cm(prim, means_cm[:, :, pk])  # (J, pairs)
        din = d_e < r_hi
        inside[pk[din.any(axis=0)]] = True
        jj, pn = ((d_e < r_lo) & ~din & ~inside[pk][None, :]).nonzero()
        if jj.size:
            kk = pk[pn]
            inside[kk[self._pair_closer_than(prim[pn], means_cm, jj, kk, times, r)]] = True
        return inside

    def _by_rotation(self, prim: np.ndarray):
        """Yield ``(i, is_box, positions)`` covering the pairs of primitives ``prim`` (n,):
        per rotation group of boxes, a representative box i (whose per-rotation matrices the
        group shares), then per ball the ball i."""
        groups = self._groups[prim]
        if self._arrays.all_boxes and not self._arrays.any_rotated:
            yield self._group_rep[int(groups[0])], True, np.arange(prim.size)
            return
        for group in np.unique(groups):
            pos = _flatnonzero(groups == group)
            if group >= 0:
                yield self._group_rep[int(group)], True, pos
                continue
            for i in np.unique(prim[pos]):
                yield int(i), False, pos[prim[pos] == i]

    def _box_bracket(self, prim, coords, sigma_diag, W_box):
        """Box-frame points (n, d), half sizes (n, d) and the cheap bounds (n,) on the
        Mahalanobis distances from ``coords`` (d, n) to boxes ``prim`` (n,) of one rotation,
        whose box-frame variances ``sigma_diag`` (n, d) and metrics ``W_box`` (n, d, d) are
        given per point: the distance to the supporting half-space of a face (a lower bound,
        since the box lies inside it) and to the Euclidean projection onto the box (an upper
        bound, since that point is in the box)."""
        q = self._arrays.local_cm(prim, coords).T
        h = self._arrays.half[prim]
        excess = np.abs(q)
        excess -= h
        np.maximum(excess, 0.0, out=excess)
        ratio = excess / np.sqrt(sigma_diag)
        lower = ratio[:, 0]
        for a in range(1, ratio.shape[1]):  # the largest, coordinate by coordinate
            lower = np.maximum(lower, ratio[:, a])
        err = np.copysign(excess, q)  # q − clip(q, −h, h), to the bit
        upper = np.sqrt(np.einsum("na,nab,nb->n", err, W_box, err))
        return q, h, lower, upper

    def _pair_closer_than(self, prim, means_cm, jj, kk, times, r) -> np.ndarray:
        """Whether D < r for the (time, target) pairs ``jj``, ``kk`` (n,) of means (d, J, k)
        to primitives ``prim`` (n,): the box bounds first (``_box_bracket``), exact where they
        leave it open."""
        out = np.empty(jj.size, dtype=bool)
        for i, is_box, pos in self._by_rotation(prim):
            if not is_box:
                out[pos] = self._exact(i, means_cm, jj[pos], kk[pos], times) < r
                continue
            t = times[jj[pos]]
            sigma_diag, W_box = self._box_metric_for(i)
            solvers = self._box_solvers_for(i)
            q, h, lower, upper = self._box_bracket(
                prim[pos], means_cm[:, jj[pos], kk[pos]], sigma_diag[t], W_box[t]
            )
            res = upper < r
            todo = _flatnonzero(~res & (lower < r))
            if todo.size:
                res[todo] = box_distance_local(q[todo], h[todo], solvers, t[todo]) < r
            out[pos] = res
        return out

    def _box_metric_for(self, i: int):
        """Per-time diag(Rᵀ Σ_q R) (J, d) in m² and Rᵀ Σ_q⁻¹ R (J, d, d) in box i's frame."""

        def build(obs):
            R = obs.rotation
            sigma = self.tables.Sigma_q + COVARIANCE_FLOOR * np.eye(self.dim)
            sigma_box = np.einsum("ab,jbc,cd->jad", R.T, sigma, R)
            W_box = np.einsum("ab,jbc,cd->jad", R.T, self.metric, R)
            return np.einsum("jaa->ja", sigma_box), W_box

        return self._per_rotation("grid metric", i, build)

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

    # -- between the tabulated times ------------------------------------------------------
    def _inside_between(self, x_hat, targets) -> np.ndarray:
        """Membership (k,) over the continuous mean path on [0, T] and the ∞ entry."""
        if targets.shape[0] == 0 or not self.obstacles:
            return np.zeros(targets.shape[0], dtype=bool)
        first = self._between_first(x_hat, targets)
        return self._between_refine(first, first.inside.copy())

    def _between_first(self, x_hat, targets, *, budget: int | None = None):
        """The first pass of the between-samples test for ``targets`` (k, d), k ≥ 1: each step
        as one ball about its chord's midpoint, and the ∞ entry as a point.

        Returns a ``_BetweenPass``: the targets it found inside and the (step, target) balls
        it left flagged, which ``_between_refine`` splits; a target neither inside nor with a
        flagged ball is free. None, before any bracketing, when the (ball, primitive) pairs
        to bracket would be more than ``budget``."""
        points, half, err = self.tables.between_values(x_hat, targets)  # (d, N+1, k), (d, N, k)
        return self._between_first_values(points, half, err, budget=budget)

    def _between_first_values(self, points, half, err, *, budget: int | None = None):
        """``_between_first`` from the chords of the mean paths: midpoints with the ∞ mean
        ``points`` (d, N + 1, k), half-vectors ``half`` (d, N, k) and error bounds ``err``
        (N, k) in m (``PredictionTables.between_values``, or the relative configurations of
        several moving balls at once, ``core.moving.ball_group``)."""
        k = points.shape[2]
        N = self.tables.num_times - 2
        rho = np.empty((N + 1, k))
        np.sqrt(np.einsum("djk,djk->jk", half, half), out=rho[:N])
        length = 2.0 * rho[:N]  # the chords' lengths
        rho[:N] += err
        rho[N] = 0.0
        # Every ball, and every chord (within ρ of its midpoint), lies in the centres' box
        # grown by max ρ; beyond the reach plus max ρ · cond more a primitive cannot matter.
        grow = rho.max(axis=0) * (1.0 + self._tube_cond)
        lo = points.min(axis=1) - grow
        hi = points.max(axis=1) + grow
        summed = self.bound in _SUMMED and self.p < 1.0
        reaches = (self._halfspace_reach, self.reach) if summed else (self.reach,)
        near = self._near_targets(lo, hi, reaches)  # the first mask: the largest reach
        if budget is not None and np.count_nonzero(near[1][0]) * (N + 1) > budget:
            return None
        if summed:
            owner = np.tile(np.arange(k), N + 1)
            certain, maybe = self._flags(
                points.reshape(self.dim, -1),
                np.repeat(self._first_midx, k),
                rho.reshape(-1),
                owner,
                near,
            )
            inside = np.zeros(k, dtype=bool)
            inside[owner[certain]] = True
            step, owner = np.divmod(_flatnonzero(maybe & ~certain), k)
        else:
            inside, maybe = self._first_pass(points, rho, near)
            step, owner = (maybe & ~inside[None, :]).nonzero()
        point = step == N  # the ∞ entry has ρ = 0: never pending, and not split if it were
        inside[owner[point]] = True
        keep = ~point & ~inside[owner]
        return _BetweenPass(inside, step[keep], owner[keep], points, half, length, err, near)

    def _between_refine(self, first: _BetweenPass, inside: np.ndarray, targets=None):
        """Split the balls that ``first`` left flagged (``BETWEEN_REFINEMENT``) and mark
        ``inside`` (k,) bool, in place, for the targets whose finest pieces stay flagged; only
        the targets ``targets`` (indices; all when None). Returns ``inside``."""
        step, owner = first.step, first.owner
        if targets is not None:
            mine = np.zeros(inside.size, dtype=bool)
            mine[targets] = True
            sel = mine[owner]
            step, owner = step[sel], owner[sel]
        points, half, length, err = first.points, first.half, first.length, first.err
        J = self.tables.num_times
        u0 = np.zeros(step.size)
        width = 1.0
        for parts in BETWEEN_REFINEMENT:
            keep = ~inside[owner]
            step, owner, u0 = step[keep], owner[keep], u0[keep]
            if step.size == 0:
                return inside
            width /= parts
            step = np.repeat(step, parts)
            owner = np.repeat(owner, parts)
            u0 = (u0[:, None] + np.arange(parts) * width).reshape(-1)  # each piece's start
            centre = points[:, step, owner] + (2.0 * u0 + width - 1.0) * half[:, step, owner]
            radius = 0.5 * width * length[step, owner] + err[step, owner]
            certain, maybe = self._flags(centre, J + step, radius, owner, first.near)
            inside[owner[certain]] = True
            flagged = maybe & ~certain
            step, owner, u0 = step[flagged], owner[flagged], u0[flagged]
        inside[owner] = True  # still flagged at the finest split
        return inside

    def _first_pass(self, points, rho, near):
        """The first pass, ellipsoid bound or p = 1: ``(inside (k,), maybe (P, k))`` for balls
        about ``points`` (d, P, k) of radii ``rho`` (P, k) m under the metrics
        ``_first_midx`` (P,); ``near`` from ``_near_targets``. A target is inside once a centre
        is (``maybe`` is then incomplete for it); ``maybe`` flags the balls not certified.

        Every (primitive, target) pair the culling keeps is bracketed at once, for all the
        target's balls (``pairs.PrimitiveArrays``); the pairs the bracket leaves open get the
        box bounds or the exact distance (``_pair_tube_bounds``).
        """
        _, P, k = points.shape
        inside = np.zeros(k, dtype=bool)
        maybe = np.zeros((P, k), dtype=bool)
        cand, (near,) = near
        ps, pk = near.nonzero()  # the pairs, primitive-major
        if ps.size == 0:
            return inside, maybe
        far = None
        if cand.size == 1 and k > ps.size >= k // 2:
            # One primitive near most targets (a moving ball's test): the distances to all of
            # them cost less than gathering the near ones; the others are put beyond every
            # threshold below, so they are neither flagged nor inside, as when left out.
            far = np.ones(k, dtype=bool)
            far[pk] = False
            ps, pk = np.zeros(k, dtype=np.intp), np.arange(k)
        prim = cand[ps]
        full = ps.size == k and cand.size == 1  # one primitive near every target: pk = 0 … k − 1
        if full:
            d_e = self._arrays.euclidean_cm(prim, points)  # (P, k)
            if far is not None:
                d_e[:, far] = np.inf
            rho_n = rho
        else:
            d_e = self._arrays.euclidean_cm(prim, points[:, :, pk])  # (P, pairs)
            rho_n = rho[:, pk]
        if self.p >= 1.0:
            jj, pn = (d_e <= rho_n).nonzero()
            maybe[jj, pk[pn]] = True
            inside[pk[(d_e <= 0.0).any(axis=0)]] = True
            return inside, maybe
        # With r_eff = r_p + ρ √λ_max (D(centre) ≥ r_eff certifies the ball):
        c_hi = self._first_c_hi  # d_E < r_p / √λ_max ⇒ D(centre) < r_p (inside)
        din = d_e < c_hi + rho_n  # d_E < r_eff / √λ_max ⇒ D < r_eff (flagged)
        # d_E ≥ r_eff / √λ_min ⇒ D ≥ r_eff (certified); in between: undecided.
        und = (d_e < self._first_cond * rho_n + self._first_r_lo) & ~din
        if full:  # the same steps without the gathers: maybe is din, und excludes it
            np.copyto(maybe, din)
            inside[(d_e < c_hi).any(axis=0)] = True
            jj, pn = (und & ~inside[None, :]).nonzero()
        else:
            jj, pn = din.nonzero()
            maybe[jj, pk[pn]] = True
            inside[pk[(d_e < c_hi).any(axis=0)]] = True
            jj, pn = (und & ~maybe[:, pk] & ~inside[pk][None, :]).nonzero()
        if jj.size == 0:
            return inside, maybe
        kk = pk[pn]
        r = self.radius
        thr = r + rho[jj, kk] * self._first_s_max[jj, 0]
        lower, upper = self._pair_tube_bounds(
            prim[pn], points[:, jj, kk], self._first_midx[jj], thr
        )
        flag = lower < thr
        maybe[jj[flag], kk[flag]] = True
        inside[kk[upper < r]] = True
        return inside, maybe

    def _flags(self, pts, midx, rho, owner, near):
        """Per ball: ``(certain, maybe)`` (Q,) bool for balls of centres ``pts`` (d, Q) m and
        radii ``rho`` (Q,) m under the metrics ``midx`` (Q,) of ``tables.between_metric``.

        ``maybe``: the bound (module doc) does not certify the whole ball; ``certain``: not
        even its centre. ``owner`` (Q,) indexes the targets, and ``near`` is
        ``_near_targets`` of boxes that bound each target's balls (reaches: the half-space one
        first for that bound). A target with a certain ball is inside, and its other balls are
        skipped (their flags are then incomplete).
        """
        Q = pts.shape[1]
        certain = np.zeros(Q, dtype=bool)
        maybe = np.zeros(Q, dtype=bool)
        if self.bound in _SUMMED and self.p < 1.0:
            return self._flags_halfspace(pts, midx, rho, owner, near, certain, maybe)
        cand, (near,) = near
        ps, pq = near[:, owner].nonzero()  # the (primitive, ball) pairs, primitive-major
        if ps.size == 0:
            return certain, maybe
        prim = cand[ps]
        d_e = self._arrays.euclidean_cm(prim, pts[:, pq])
        if self.p >= 1.0:
            maybe[pq[d_e <= rho[pq]]] = True
            certain[pq[d_e <= 0.0]] = True
            return certain, maybe
        tube = self._tube_metric
        s_min, s_max = tube.sqrt_w_min[midx], tube.sqrt_w_max[midx]
        r = self.radius
        r_eff = r + rho * s_max  # D(centre) ≥ r_eff certifies the ball
        rq = r_eff[pq]
        din = d_e < rq / s_max[pq]  # ⇒ D < r_eff: flagged
        maybe[pq[din]] = True
        hit = pq[d_e < r / s_max[pq]]  # ⇒ D(centre) < r: inside
        certain[hit] = True
        done = np.zeros(near.shape[1], dtype=bool)
        done[owner[hit]] = True
        und = _flatnonzero((d_e < rq / s_min[pq]) & ~din)  # neither bound decides
        und = und[~maybe[pq[und]] & ~done[owner[pq[und]]]]
        if und.size == 0:
            return certain, maybe
        q = pq[und]
        lower, upper = self._pair_tube_bounds(prim[und], pts[:, q], midx[q], r_eff[q])
        maybe[q[lower < r_eff[q]]] = True
        certain[q[upper < r]] = True
        return certain, maybe

    def _flags_halfspace(self, pts, midx, rho, owner, near, certain, maybe):
        """``_flags`` for the half-space (and exact) bound: the ellipsoid flags, then the risk
        sums where the ellipsoid test flags a ball and no single primitive decided it."""
        Q = pts.shape[1]
        cand, (near_any, near) = near
        done = np.zeros(near.shape[1], dtype=bool)
        if cand.size == 0:
            return certain, maybe
        tube = self._tube_metric
        s_min, s_max = tube.sqrt_w_min[midx], tube.sqrt_w_max[midx]
        r = self.radius
        r_eff = r + rho * s_max  # D(centre) ≥ r_eff certifies the ball
        r_lo = r_eff / s_min  # d_E ≥ r_lo ⇒ D ≥ r_eff
        r_hi = r_eff / s_max  # d_E < r_hi ⇒ D < r_eff
        c_hi = r / s_max  # d_E < c_hi ⇒ D(centre) < r
        hs_eff = self.halfspace_radius + rho * s_max
        hs_hi, hs_c = hs_eff / s_max, self.halfspace_radius / s_max
        ell_c = np.zeros(Q, dtype=bool)
        ell_m = np.zeros(Q, dtype=bool)
        undecided = []
        for s, i in enumerate(cand):
            sel = _flatnonzero(near[s][owner] & ~done[owner] & ~maybe)
            if sel.size == 0:
                continue
            d_e = self.obstacles[i].euclidean_distance_cm(pts[:, sel])
            din = d_e < r_hi[sel]
            ell_m[sel[din]] = True
            ell_c[sel[d_e < c_hi[sel]]] = True
            # One primitive alone above p (Φ(−D) > p): decided as in the grid test.
            maybe[sel[d_e < hs_hi[sel]]] = True
            hit = sel[d_e < hs_c[sel]]
            certain[hit] = True
            done[owner[hit]] = True
            und = (d_e < r_lo[sel]) & ~din
            if und.any():
                undecided.append((i, sel[und]))
        for i, sel in undecided:
            sel = sel[~ell_m[sel] & ~done[owner[sel]]]
            if sel.size == 0:
                continue
            lower, upper = self._pair_tube_bounds(
                np.full(sel.size, i), pts[:, sel], midx[sel], r_eff[sel]
            )
            ell_m[sel[lower < r_eff[sel]]] = True
            ell_c[sel[upper < r]] = True
        # The risk sums Σ_i Φ(−max(0, D_i − ρ √λ_max)) (maybe) and Σ_i Φ(−D_i) (certain), only
        # where the ellipsoid test flags the ball and no single primitive decided it.
        todo = _flatnonzero(ell_m & ~maybe & ~done[owner])
        if todo.size == 0:
            return certain, maybe
        risk_m = np.zeros(todo.size)
        risk_c = np.zeros(todo.size)
        shrink = rho[todo] * s_max[todo]
        for s, i in enumerate(cand):
            sub = _flatnonzero(near_any[s][owner[todo]])
            if sub.size == 0:
                continue
            q = todo[sub]
            dist = self.obstacles[i].euclidean_distance_cm(pts[:, q]) * s_min[q]
            exact = dist - shrink[sub] < EXACT_RISK_CUTOFF
            if exact.any():
                dist[exact] = self._tube_exact(i, pts[:, q[exact]].T, midx[q[exact]])
            risk_m[sub] += halfspace_term(np.maximum(dist - shrink[sub], 0.0))
            risk_c[sub] += halfspace_term(dist)
        maybe[todo[risk_m > self.p]] = True
        certain[todo[(risk_c > self.p) & ell_c[todo]]] = True
        return certain, maybe

    def _tube_exact(self, i, pts, midx) -> np.ndarray:
        """Exact distances (Q,) from ``pts`` (Q, d) to primitive i under metrics ``midx``."""
        obs = self.obstacles[i]
        if isinstance(obs, Box):
            solvers = self._tube_box_for(i)[2]
            return obs.mahalanobis_distance_local(obs.to_box_frame(pts), solvers, midx)
        tube = self._tube_metric
        return obs.mahalanobis_distance(pts[:, None, :], (tube.w[midx], tube.U[midx]))[:, 0]

    def _pair_tube_bounds(self, prim, coords, midx, threshold):
        """Lower and upper bounds (n,) on the distances from ``coords`` (d, n) to primitives
        ``prim`` (n,) under the metrics ``midx`` (n,) of ``tables.between_metric``: the box
        bounds (``_box_bracket``), exact where they leave ``D < threshold`` (n,) open (balls:
        exact)."""
        lower = np.empty(prim.size)
        upper = np.empty(prim.size)
        for i, is_box, pos in self._by_rotation(prim):
            m = midx[pos]
            if not is_box:
                lower[pos] = upper[pos] = self._tube_exact(i, coords[:, pos].T, m)
                continue
            sigma_diag, W_box, solvers = self._tube_box_for(i)
            q, h, lo, up = self._box_bracket(prim[pos], coords[:, pos], sigma_diag[m], W_box[m])
            thr = threshold[pos]
            todo = _flatnonzero((lo < thr) & (up >= thr))
            if todo.size:
                lo[todo] = up[todo] = box_distance_local(q[todo], h[todo], solvers, m[todo])
            lower[pos], upper[pos] = lo, up
        return lower, upper

    def _tube_box_for(self, i: int):
        """Box i's diag(Rᵀ Σ R) (T, d), Rᵀ W R (T, d, d) and face solvers over the metrics of
        ``tables.between_metric`` (T = J + N entries)."""

        def build(obs):
            R = obs.rotation
            W = self._tube_metric.W
            sigma = np.concatenate([self.tables.Sigma_q, self.tables.between.Sigma_bar])
            sigma = sigma + COVARIANCE_FLOOR * np.eye(self.dim)
            sigma_box = np.einsum("ab,jbc,cd->jad", R.T, sigma, R)
            W_box = np.einsum("ab,jbc,cd->jad", R.T, W, R)
            return np.einsum("jaa->ja", sigma_box), W_box, obs.face_solvers(W)

        return self._per_rotation("tube", i, build)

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
        flat = means.reshape(-1, means.shape[-1])
        return self._within_reach(flat.min(axis=0), flat.max(axis=0), self._halfspace_reach)

    def _within_reach(self, lo: np.ndarray, hi: np.ndarray, reach: float) -> np.ndarray:
        """Indices (ascending) of the grown primitives whose bounding box is within ``reach``
        (m) of the box ``[lo, hi]`` (d,): ``broadphase.query``'s answer, computed directly in a
        world of at most ``_SMALL_WORLD`` primitives (such as a moving obstacle's, built anew
        every cycle), where building the broad phase would cost more than it saves."""
        if len(self.obstacles) > _SMALL_WORLD:
            return self.broadphase.query(lo, hi, reach)
        gap = box_distance(self._bounds_lo, self._bounds_hi, lo, hi)
        return _flatnonzero(gap <= reach)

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
