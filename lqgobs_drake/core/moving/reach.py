"""Culling moving obstacles by reach (docs/method.md §9, "Culling by reach"): a moving
obstacle's test is built and run only when the obstacle can come within the robot's reach
over the horizon.

The test of moving obstacle i (``core.moving.moving.moving_obstacle_test``) looks at its one
grown primitive P_i (its pose now) for a target only when the box of that target's relative
points (the chords' midpoints and the ∞ mean of ``z(t) = μ(t) − r_i(t)``; on the grid alone
the means ``z(t_j)``), grown by ``g = max_j ρ_j (1 + κ_i)`` per coordinate, comes within its
reach ``R_i`` of P_i's bounding box (``LQGObstacle._near_targets``); a primitive it looks at
for no target leaves every target free, with every bound (the culling of docs/method.md §4,
which gives the same answers as testing every primitive). Here ``ρ_j = |h_j| + e_j`` is a
relative chord's half-length plus its error bound, ``κ_i`` the largest condition ratio
``√λ_max / √λ_min`` of the relative metric and ``R_i = r σ_i (1 + REACH_RTOL) + REACH_ATOL``,
with ``r = max(r_p, Φ⁻¹(1 − p_i))`` (at least ``HALFSPACE_CULL_DISTANCE`` for a summed
bound) and ``σ_i`` the largest standard deviation of ``Σ_q + Σ_o,i`` over the grid and the
steps. ``PendingTests.near`` keeps obstacle i unless every one of these is bounded away:

* the relative points of every target lie in the box ``Z_i`` of ``μ(t_j, c) − r_i(t_j)``
  over the tabulated times j (the ∞ entry held where the motion ends or the horizon leaves
  it) and the call's targets c, since a midpoint lies between two means; ``r_i(t_j)`` is the
  obstacle's predicted displacement (a known velocity's or a track's mean ``v t``, a waypoint
  path's, or a broadcast's);
* ``h_j = h_rob,j − Δr_j / 2`` and ``e_j = e_rob,j + ε_j`` (the obstacle's chord bound in
  the extra column), so ``ρ_j ≤ max ρ_rob + max_j(|Δr_j| / 2 + ε_j)``, with ``ε_j ≤ Δ/4 Σ_k
  |Δv_k|`` for a waypoint path (its kinks' velocity jumps; 0 for a constant velocity);
* ``λ_max(Σ_q + Σ_o) ≤ λ_max(Σ_q) + λ_o`` and ``λ_min(Σ_q + Σ_o) ≥ λ_min(Σ_q)`` entry by
  entry (Σ_o ⪰ 0), with ``λ_o`` a bound on Σ_o's largest eigenvalue at every time and on
  every step: 0 for a known obstacle (which then has the robot's σ and κ exactly); for a
  track of covariance P and acceleration noise q, ``Σ_o(s) = [I sI] P [I sI]ᵀ + q s³/3 I ⪯
  (λ_max(P)(1 + s²) + q s³/3) I``, increasing in s, and a step's bound ``Σ_o(a) + (Σ_o(b) −
  Σ_o(a))₊`` adds at most ``λ_max(P)(2Δ + 2sΔ) + q s²Δ``; for a broadcast, the trace;
* growing a box by g per coordinate lowers its Euclidean distance to another by at most
  ``g √d``.

So an obstacle whose primitive's box is farther than ``R_i + √d g_i`` (with a relative margin
``CULL_RTOL`` for round-off) from ``Z_i`` is one its own test would cull for every target:
leaving it out changes no answer of ``contains`` or ``furthest_free``. Its share of p is kept
(the risk split does not depend on which obstacles are culled), so the others' tests are the
same. The risks (``MovingWorldObstacle.risk``, ``risk_bounds``, which the least-risk fallback
weighs) look at a primitive only within the half-space reach of the box of the tabulated
means, where ``D < HALFSPACE_CULL_DISTANCE`` can hold (beyond it every term is 0.0 in double
precision): ``PendingTests.risk_near`` keeps obstacle i unless its primitive's box is farther
than ``max(r, HALFSPACE_CULL_DISTANCE) σ_i`` (with the same margins) from ``Z_i``, so the
others' tests are not built and their risks are 0.0, to the bit, as their tests give.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from ...errors import LQGObsError
from ..geometry.broadphase import box_distance
from ..geometry.shapes import Box
from ..obstacle.obstacle import LQGObstacle, ellipsoid_radius, halfspace_radius
from ..obstacle.terms import HALFSPACE_CULL_DISTANCE, REACH_ATOL, REACH_RTOL, SUMMED_BOUNDS
from .moving import MovingObstacle, moving_obstacle_prediction, moving_obstacle_test

__all__ = ["CULL_RTOL", "PendingTests"]

#: Relative (and absolute, m) margin of the reach bound over the tests' own culling, for
#: round-off in the boxes and metrics both compute.
CULL_RTOL = 1e-6


class PendingTests:
    """The tests of ``obstacles`` (``MovingObstacle`` s) at ``now`` s beside ``static``, at
    probabilities ``probs``, each built on first use (``test(i)``), with what culls them by
    reach (module doc): ``near(x_hat_ext, targets)`` gives the indices of those that may
    matter for the targets (k, d) and the robot's extended estimate ``[x̂, 1]`` (n + 1,)."""

    def __init__(
        self,
        static: LQGObstacle,
        obstacles: Sequence[MovingObstacle],
        probs: Sequence[float],
        *,
        now: float,
    ):
        self.static = static
        self.obstacles = list(obstacles)
        self.probs = [float(q) for q in probs]
        self.now = float(now)
        for m in self.obstacles:
            if m.dim != static.dim:
                raise LQGObsError(
                    f"{m.name} is {m.dim}-D but the robot's configuration is {static.dim}-D"
                )
        self._tests: list = [None] * len(self.obstacles)
        if self.obstacles:
            self._set_reaches()

    def __len__(self) -> int:
        return len(self.obstacles)

    def test(self, i: int) -> LQGObstacle:
        """The test of obstacle ``i`` (``moving_obstacle_test``), built once."""
        found = self._tests[i]
        if found is None:
            found = moving_obstacle_test(
                self.static, self.obstacles[i], now=self.now, p=self.probs[i]
            )
            self._tests[i] = found
        return found

    def all_tests(self) -> list[LQGObstacle]:
        """Every obstacle's test, in order."""
        return [self.test(i) for i in range(len(self))]

    def _motion(self, m: MovingObstacle, times: np.ndarray, held: np.ndarray):
        """``(displacement (J, d) m, chord bound m, Λ m²)`` of obstacle ``m`` on the tables'
        ``times`` (``held``: the ∞ entry at the last finite time): its displacement at each
        (as ``MovingObstacle.prediction``, up to round-off), a bound on its distance from its
        chords on every step, and one on the largest eigenvalue of its position covariance at
        every time and on every step (module doc)."""
        now = self.now
        if m.predicted is not None:
            pred = moving_obstacle_prediction(self.static, m, now=now)
            cov = np.concatenate([pred.covariance, pred.covariance_bound])
            lam = float(np.max(np.trace(cov, axis1=1, axis2=2), initial=0.0))
            return pred.displacement, float(np.max(pred.chord, initial=0.0)), lam
        step = float(np.max(np.diff(held), initial=0.0))
        if m.waypoints is not None:
            wp = m.waypoints
            disp = m.position(now + held) - m.position([now])
            if np.isinf(times[-1]):
                disp[-1] = wp[-1, 1:] - m.position([now])[0]  # held after the last
            seg = np.diff(wp[:, 1:], axis=0) / np.diff(wp[:, 0])[:, None]
            zero = np.zeros((1, m.dim))
            jumps = np.linalg.norm(np.diff(np.vstack([zero, seg, zero]), axis=0), axis=1)
            return disp, 0.25 * step * float(jumps.sum()), 0.0
        disp = held[:, None] * m.velocity[None, :]
        if m.covariance is None:
            return disp, 0.0, 0.0
        if now < m.epoch:
            raise LQGObsError(f"{m.name}: now = {now} s is before the track's epoch")
        # Σ_o(s) = [I sI] P [I sI]ᵀ + q s³/3 I ⪯ (λ (1 + s²) + q s³/3) I, increasing in s; a
        # step's bound Σ_o(a) + (Σ_o(b) − Σ_o(a))₊ adds at most λ (2Δ + 2 s Δ) + q s² Δ.
        lam = float(np.linalg.eigvalsh(m.covariance)[-1])
        q = m.acceleration_noise
        s = now - m.epoch + float(held[-1])
        top = lam * (1 + s * s) + q * s**3 / 3
        top += lam * (2 * step + 2 * s * step) + q * s * s * step
        return disp, 0.0, top

    def _set_reaches(self) -> None:
        """Per obstacle: the grown primitive's box ``(lo, hi)`` (M, d) at now, the
        displacements (M, J, d), the reach bound (M,), the grow bound's obstacle part (M,)
        and the condition bound (M,) (module doc)."""
        static = self.static
        between = static.between_samples
        metric = static.tables.between_metric if between else static.tables.metric
        lam_max = 1.0 / metric.sqrt_w_min**2  # (E,): λ_max(Σ_q + floor I) per entry
        w_max = metric.sqrt_w_max**2  # 1 / λ_min(Σ_q + floor I)
        times = np.asarray(static.tables.times, dtype=float)
        finite = times[np.isfinite(times)]
        held = np.where(np.isfinite(times), times, finite[-1])
        self.prim_lo, self.prim_hi = self._primitive_boxes(static.robot.radius)
        motions = [self._motion(m, times, held) for m in self.obstacles]
        self.disp = np.stack([mo[0] for mo in motions])  # (M, J, d)
        chord = np.array([mo[1] for mo in motions])
        cov = np.array([mo[2] for mo in motions]) * (1 + CULL_RTOL)  # (M,)
        nfin = finite.size
        steps = np.linalg.norm(np.diff(self.disp[:, :nfin], axis=1), axis=2) / 2  # (M, N)
        self.grow = np.zeros(len(self))
        self.cond = np.ones(len(self))
        if between:
            self.grow = (np.max(steps, axis=1, initial=0.0) + chord) * (1 + CULL_RTOL)
            cond = np.sqrt(np.max((lam_max[None, :] + cov[:, None]) * w_max[None, :], axis=1))
            self.cond = np.maximum(cond, metric.max_condition)
        sigma = np.sqrt(np.max(lam_max) + cov)
        self.sigma = sigma  # (M,) m: a bound on each test's standard deviations
        radii: dict = {}  # per probability: the quantiles cost more than the rest
        for q in self.probs:
            if q not in radii:
                radii[q] = self._radius(q)
        radius = np.array([radii[q] for q in self.probs])
        self.reach = radius * sigma * (1 + REACH_RTOL) + REACH_ATOL
        far = np.maximum(radius, HALFSPACE_CULL_DISTANCE)
        self.risk_reach = far * sigma * (1 + REACH_RTOL) + REACH_ATOL  # (M,) ``risk_near``

    def _primitive_boxes(self, radius: float) -> tuple[np.ndarray, np.ndarray]:
        """Bounding boxes ``(lo, hi)`` (M, d) m of the primitives at their (mean) poses now,
        grown by the robot's ``radius`` m (``primitive_bounds`` of the grown ``shape_at``,
        up to round-off)."""
        M, d = len(self), self.static.dim
        centers, half = np.empty((M, d)), np.empty((M, d))
        for i, m in enumerate(self.obstacles):
            shape = m.shape
            if m.predicted is not None:
                centers[i] = shape.center
            else:
                centers[i] = m.position([self.now])[0]
            if isinstance(shape, Box):
                half[i] = np.abs(shape.rotation) @ (shape.half_size + radius)
            else:
                half[i] = shape.radius + radius
        return centers - half, centers + half

    def _radius(self, q: float) -> float:
        """The radius (dimensionless) of the reach of a test at probability ``q`` (module
        doc)."""
        r = max(ellipsoid_radius(q, self.static.dim), halfspace_radius(q))
        if self.static.bound in SUMMED_BOUNDS and q < 1.0:
            r = max(r, HALFSPACE_CULL_DISTANCE)
        return r

    def near(self, x_ext: np.ndarray, targets: np.ndarray) -> np.ndarray:
        """Indices (ascending) of the obstacles whose tests may matter for ``targets`` (k, d)
        from the extended estimate ``x_ext`` (n + 1,): all but those farther than the reach
        bound (module doc)."""
        if not self.obstacles or not self.static.culling:
            return np.arange(len(self))
        if targets.shape[0] == 0:  # nothing to decide
            return np.zeros(0, dtype=np.intp)
        gap, bound = self.gaps(x_ext, targets)
        return np.flatnonzero(gap <= bound)

    def risk_near(self, x_ext: np.ndarray, targets: np.ndarray) -> np.ndarray:
        """Indices (ascending) of the obstacles whose risk terms (``LQGObstacle.risk`` and
        ``risk_bounds`` of their tests, for ``targets`` (k, d) from ``x_ext`` (n + 1,)) may
        be other than 0.0: all but those whose primitive's box lies farther from the box of
        the relative means (``relative_boxes``) than the half-space reach of their tests, a
        bound ``max(r, HALFSPACE_CULL_DISTANCE) σ_i`` on it (module doc): their tests leave
        every primitive out of the risks, which are then 0.0 to the bit."""
        if not self.obstacles or not self.static.culling:
            return np.arange(len(self))
        if targets.shape[0] == 0:
            return np.zeros(0, dtype=np.intp)
        lo, hi = self.relative_boxes(x_ext, targets)
        gap = box_distance(self.prim_lo, self.prim_hi, lo, hi)  # (M,)
        return np.flatnonzero(gap <= self.risk_reach * (1 + CULL_RTOL) + CULL_RTOL)

    def built(self) -> np.ndarray:
        """(M,) bool: the obstacles whose tests are built (``test``)."""
        return np.array([t is not None for t in self._tests], dtype=bool)

    def risk_slack(self, x_ext: np.ndarray, targets: np.ndarray, which) -> np.ndarray:
        """(k,): per target of ``targets`` (k, d) from ``x_ext`` (n + 1,), an upper bound on
        the sum over the obstacles ``which`` (indices) of their risk terms at any tabulated
        time, without their tests: a relative mean lies in its target's box of relative
        means, so its Euclidean distance to the grown primitive is at least the gap ``g``
        between that box and the primitive's, and ``D ≥ g / σ_i`` (σ_i bounds the test's
        standard deviations, module doc; with the margins ``CULL_RTOL``), whose risk the
        bound's own ``risk_of_distances`` gives. ``bound="exact"``: +inf (not bounded)."""
        which = np.asarray(which, dtype=np.intp)
        k = targets.shape[0]
        if which.size == 0:
            return np.zeros(k)
        if self.static.bound == "exact":
            return np.full(k, np.inf)
        means = self.static.tables.means_cm(x_ext[:-1], targets)  # (d, J, k)
        rel = means[None] - np.moveaxis(self.disp[which], 2, 1)[:, :, :, None]  # (W, d, J, k)
        lo, hi = rel.min(axis=2), rel.max(axis=2)  # (W, d, k)
        gap = np.maximum(self.prim_lo[which][:, :, None] - hi, lo - self.prim_hi[which][:, :, None])
        gap = np.sqrt(np.sum(np.maximum(gap, 0.0) ** 2, axis=1))  # (W, k)
        gap = np.maximum(gap * (1 - CULL_RTOL) - CULL_RTOL, 0.0)
        dist = gap / (self.sigma[which][:, None] * (1 + CULL_RTOL))
        terms = self.static.risk_of_distances(dist[None])  # (W, k): each its own test's
        return terms.sum(axis=0)

    def relative_boxes(self, x_ext: np.ndarray, targets: np.ndarray):
        """``(lo, hi)`` (M, d) m: per obstacle, the box of the relative means ``μ(t_j, c) −
        r(t_j)`` over the tabulated times and ``targets`` (k, d), from ``x_ext`` (n + 1,)."""
        means = self.static.tables.means_cm(x_ext[:-1], targets)  # (d, J, k)
        m_lo, m_hi = means.min(axis=2).T, means.max(axis=2).T  # (J, d)
        return np.min(m_lo[None] - self.disp, axis=1), np.max(m_hi[None] - self.disp, axis=1)

    def gaps(self, x_ext: np.ndarray, targets: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(gap, bound)`` (M,) m: each primitive's distance from the box of the relative
        means ``μ(t_j, c) − r(t_j)`` for ``targets`` (k, d) and ``x_ext`` (n + 1,), and the
        distance beyond which the obstacle is culled (module doc)."""
        tables = self.static.tables
        x_hat = x_ext[:-1]
        lo, hi = self.relative_boxes(x_ext, targets)
        rho = 0.0
        if self.static.between_samples:
            _, half, err = tables.between_values(x_hat, targets)
            rho = float(np.max(np.sqrt(np.einsum("djk,djk->jk", half, half)) + err))
        gap = box_distance(self.prim_lo, self.prim_hi, lo, hi)  # (M,)
        grow = (rho + self.grow) * (1.0 + self.cond) * np.sqrt(self.static.dim)
        return gap, (self.reach + grow) * (1 + CULL_RTOL) + CULL_RTOL
