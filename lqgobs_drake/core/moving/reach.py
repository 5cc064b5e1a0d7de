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

* the relative points lie in ``B ⊖ D_i``, B the box of the robot's means ``μ(t_j, c)`` over
  all tabulated times and the call's targets and ``D_i`` the box of the obstacle's
  displacements ``r_i(t_j)`` (midpoints lie between two means); the distance from
  ``B ⊖ D_i`` to P_i's box is that from B to the swept box ``P_i ⊕ D_i``, the primitive's
  box moved along its predicted motion over ``[now, now + T]`` (and held at ∞);
* ``h_j = h_rob,j − Δr_j / 2`` and ``e_j = e_rob,j + ε_j`` (the obstacle's chord bound in
  the extra column), so ``ρ_j ≤ max ρ_rob + max_j(|Δr_j| / 2 + ε_j)``;
* ``λ_max(Σ_q + Σ_o) ≤ λ_max(Σ_q) + tr Σ_o`` and ``λ_min(Σ_q + Σ_o) ≥ λ_min(Σ_q)`` entry by
  entry (Σ_o ⪰ 0), which bound σ_i and κ_i from the robot's own metric (a known obstacle,
  Σ_o = 0, has the robot's σ and κ exactly);
* growing a box by g per coordinate lowers its Euclidean distance to another by at most
  ``g √d``.

So an obstacle whose swept box is farther than ``R_i + √d g_i`` (with a relative margin
``CULL_RTOL`` for round-off) from B is one its own test would cull for every target: leaving
it out changes no answer of ``contains`` or ``furthest_free``. Its share of p is kept (the
risk split does not depend on which obstacles are culled), so the others' tests are the same.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from ..geometry.broadphase import box_distance, primitive_bounds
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
        self.now = now
        self._preds = [moving_obstacle_prediction(static, m, now=now) for m in self.obstacles]
        self._tests: list = [None] * len(self.obstacles)
        self._set_reaches()

    def __len__(self) -> int:
        return len(self.obstacles)

    def test(self, i: int) -> LQGObstacle:
        """The test of obstacle ``i`` (``moving_obstacle_test``), built once."""
        found = self._tests[i]
        if found is None:
            found = moving_obstacle_test(
                self.static,
                self.obstacles[i],
                now=self.now,
                p=self.probs[i],
                prediction=self._preds[i],
            )
            self._tests[i] = found
        return found

    def all_tests(self) -> list[LQGObstacle]:
        """Every obstacle's test, in order."""
        return [self.test(i) for i in range(len(self))]

    def _set_reaches(self) -> None:
        """Per obstacle: the swept box ``(lo, hi)`` (M, d), the reach bound (M,) and the grow
        bound's obstacle part (M,) and condition bound (M,) (module doc)."""
        static = self.static
        M, d = len(self.obstacles), static.dim
        between = static.between_samples
        metric = static.tables.between_metric if between else static.tables.metric
        lam_max = 1.0 / metric.sqrt_w_min**2  # (E,): λ_max(Σ_q + floor I) per entry
        w_max = metric.sqrt_w_max**2  # 1 / λ_min(Σ_q + floor I)
        summed = static.bound in SUMMED_BOUNDS
        self.swept_lo = np.empty((M, d))
        self.swept_hi = np.empty((M, d))
        self.reach = np.empty(M)
        self.grow = np.zeros(M)
        self.cond = np.ones(M)
        prims = [m.shape_at(self.now).grown(static.robot.radius) for m in self.obstacles]
        lo, hi = primitive_bounds(prims, d)
        radii: dict = {}
        for i, pred in enumerate(self._preds):
            disp = pred.displacement
            self.swept_lo[i] = lo[i] + disp.min(axis=0)
            self.swept_hi[i] = hi[i] + disp.max(axis=0)
            trace = np.trace(pred.covariance, axis1=1, axis2=2)
            if between:
                trace = np.concatenate([trace, np.trace(pred.covariance_bound, axis1=1, axis2=2)])
                steps = np.linalg.norm(np.diff(disp[:-1], axis=0), axis=1) / 2
                self.grow[i] = float(np.max(steps + pred.chord, initial=0.0))
                cond = np.sqrt(np.max((lam_max + trace) * w_max))
                self.cond[i] = max(cond, metric.max_condition)
            sigma = np.sqrt(np.max(lam_max + trace))
            q = self.probs[i]
            r = radii.get(q)
            if r is None:
                r = max(ellipsoid_radius(q, d), halfspace_radius(q))
                if summed and q < 1.0:
                    r = max(r, HALFSPACE_CULL_DISTANCE)
                radii[q] = r
            self.reach[i] = r * sigma * (1 + REACH_RTOL) + REACH_ATOL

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

    def gaps(self, x_ext: np.ndarray, targets: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(gap, bound)`` (M,) m: each swept box's distance from the box of the robot's
        means for ``targets`` (k, d) and ``x_ext`` (n + 1,), and the distance beyond which the
        obstacle is culled (module doc)."""
        tables = self.static.tables
        x_hat = x_ext[:-1]
        means = tables.means_cm(x_hat, targets)  # (d, J, k)
        lo, hi = means.min(axis=(1, 2)), means.max(axis=(1, 2))
        rho = 0.0
        if self.static.between_samples:
            _, half, err = tables.between_values(x_hat, targets)
            rho = float(np.max(np.sqrt(np.einsum("djk,djk->jk", half, half)) + err))
        gap = box_distance(self.swept_lo, self.swept_hi, lo, hi)  # (M,)
        grow = (rho + self.grow) * (1.0 + self.cond) * np.sqrt(lo.size)
        return gap, (self.reach + grow) * (1 + CULL_RTOL) + CULL_RTOL
