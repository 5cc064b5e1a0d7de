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

from collections.abc import Sequence

import numpy as np

from ...errors import LQGObsError
from ..geometry.broadphase import BroadPhase, primitive_bounds
from ..geometry.pairs import PrimitiveArrays, rotation_groups
from ..geometry.shapes import Ball, Box
from ..model.prediction import COVARIANCE_FLOOR, PredictionTables, prediction_tables
from .between import BetweenSamplesMixin
from .culling import CullingMixin
from .grid import GridMixin
from .internals import ObstacleInternals
from .risk import RiskMixin
from .terms import (
    BETWEEN_CHUNK,
    BETWEEN_REFINEMENT,
    BOUNDS,
    CONTAINS_CHUNK,
    EXACT_RISK_CUTOFF,
    FIRST_PASS_BUDGET,
    HALFSPACE_CULL_DISTANCE,
    REACH_ATOL,
    REACH_RTOL,
    chi2_sf,
    ellipsoid_radius,
    flatnonzero,
    halfspace_radius,
    validate_probability,
)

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


class LQGObstacle(CullingMixin, GridMixin, BetweenSamplesMixin, RiskMixin):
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

    #: The most (ball, primitive) pairs ``furthest_free`` brackets in one first pass over a chunk
    #: of targets before the grid screens it first (``FIRST_PASS_BUDGET``; set on an instance to
    #: take the other path: the answers are the same).
    first_pass_budget = FIRST_PASS_BUDGET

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
        self.reach = radius * sigma_max * (1 + REACH_RTOL) + REACH_ATOL
        self._halfspace_reach = max(
            self.reach, HALFSPACE_CULL_DISTANCE * sigma_max * (1 + REACH_RTOL) + REACH_ATOL
        )
        # Search-order hint of furthest_free only: never changes an answer.
        self._end_was_free = False
        # Per-rotation matrices of the boxes (they depend on the tables and a box's rotation,
        # not on its centre or size): shared by every box of one rotation.
        self._rotation_cache: dict = {}

    def internals(self) -> ObstacleInternals:
        """This obstacle's internal interface for the pair tests of moving balls and moving
        obstacles (``ObstacleInternals``: its thresholds and passes, by name)."""
        between = self.between_samples
        return ObstacleInternals(
            all_times=self._all_times,
            metric_eig=self._metric_eig,
            halfspace_reach=self._halfspace_reach,
            bounds_lo=self._bounds_lo,
            bounds_hi=self._bounds_hi,
            primitive_radius=self._arrays.radius,
            check_inputs=self._check_inputs,
            contains_checked=self._contains,
            inside=self._inside,
            risk_primitives=self._risk_primitives,
            tube_cond=self._tube_cond if between else None,
            first_midx=self._first_midx if between else None,
            first_s_max=self._first_s_max if between else None,
            first_cond=self._first_cond if between else None,
            first_r_lo=self._first_r_lo if between else None,
            first_c_hi=self._first_c_hi if between else None,
            between_first_values=self._between_first_values if between else None,
            between_refine=self._between_refine if between else None,
            pair_tube_bounds=self._pair_tube_bounds if between else None,
        )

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
        world of at most ``SMALL_WORLD`` primitives never needs it (``_near_targets``), such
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

    # -- exact distances (reference path, used by tests and plots) -------------------------
    def means(self, x_hat, targets) -> np.ndarray:
        """Means μ(t_j, c_i) (J, k, d) in m of the configuration for each tabulated time."""
        x_hat, targets = self._check_inputs(x_hat, targets)
        return self.tables.means(x_hat, targets)

    def mahalanobis_distances(self, means: np.ndarray, indices=None, times=None) -> np.ndarray:
        """Exact distances (P, J, k) from means (J, k, d) to each grown primitive (no culling),
        or to the primitives ``indices`` (P,) only, in that order. ``times`` (T,): the
        tabulated times (indices) of ``means`` (T, k, d), each point at its own time's
        metric (the same distances as at those times of all of them); None: all J."""
        if times is None:
            out = []
            for i in range(len(self.obstacles)) if indices is None else indices:
                obs = self.obstacles[i]
                if isinstance(obs, Box):
                    solvers = self._box_solvers_for(i)
                    out.append(obs.mahalanobis_distance(means, self.metric, solvers))
                else:
                    out.append(obs.mahalanobis_distance(means, self._metric_eig))
            return np.array(out)
        times = np.asarray(times, dtype=np.intp)
        T, k, d = means.shape
        tidx = np.repeat(times, k)
        eig = (self._metric_eig[0][times], self._metric_eig[1][times])
        out = []
        for i in range(len(self.obstacles)) if indices is None else indices:
            obs = self.obstacles[i]
            if isinstance(obs, Box):
                q = obs.to_box_frame(means).reshape(-1, d)
                dist = obs.mahalanobis_distance_local(q, self._box_solvers_for(i), tidx)
                out.append(dist.reshape(T, k))
            else:
                out.append(obs.mahalanobis_distance(means, eig))
        return np.array(out).reshape(-1, T, k)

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
            chunk = min(chunk, BETWEEN_CHUNK)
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
                free = flatnonzero(~self._contains(x_hat, targets[start:stop]))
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
        more than ``first_pass_budget`` (ball, primitive) pairs (many primitives near long
        chords), the grid screens first (``_furthest_free_screened``).
        """
        if not self.obstacles:
            return part.shape[0] - 1
        first = self._between_first(x_hat, part, budget=self.first_pass_budget)
        if first is None:
            return self._furthest_free_screened(x_hat, part)
        inside = first.inside.copy()
        order = flatnonzero(~inside)[::-1]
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
        order = flatnonzero(~grid_inside)[::-1]
        pos, group = 0, 4
        while pos < order.size:
            idx = order[pos : pos + group]
            free = flatnonzero(~self._contains(x_hat, part[idx]))
            if free.size:
                return int(idx[free[0]])  # idx descends: the first free one is the last
            pos += group
            group *= 4
        return -1
