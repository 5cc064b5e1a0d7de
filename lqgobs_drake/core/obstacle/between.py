"""The LQG-Obstacle's test between the tabulated times (docs/method.md §4, "Between
tabulated times"): one ball per step about its chord's midpoint (the first pass), then the
flagged balls split (``BETWEEN_REFINEMENT``); the ∞ entry is tested as a point."""

from __future__ import annotations

import dataclasses

import numpy as np

from ..geometry.shapes import Box, box_distance_local
from ..model.prediction import COVARIANCE_FLOOR
from .terms import (
    BETWEEN_REFINEMENT,
    EXACT_RISK_CUTOFF,
    SUMMED_BOUNDS,
    flatnonzero,
    halfspace_term,
)

__all__ = ["BetweenPass", "BetweenSamplesMixin"]


@dataclasses.dataclass(frozen=True)
class BetweenPass:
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


class BetweenSamplesMixin:
    """The between-samples passes of ``LQGObstacle`` (module doc), on its tables'
    ``between_metric`` and the first pass's thresholds set with its tables."""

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

        Returns a ``BetweenPass``: the targets it found inside and the (step, target) balls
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
        summed = self.bound in SUMMED_BOUNDS and self.p < 1.0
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
            step, owner = np.divmod(flatnonzero(maybe & ~certain), k)
        else:
            inside, maybe = self._first_pass(points, rho, near)
            step, owner = (maybe & ~inside[None, :]).nonzero()
        point = step == N  # the ∞ entry has ρ = 0: never pending, and not split if it were
        inside[owner[point]] = True
        keep = ~point & ~inside[owner]
        return BetweenPass(inside, step[keep], owner[keep], points, half, length, err, near)

    def _between_refine(self, first: BetweenPass, inside: np.ndarray, targets=None):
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
        if self.bound in SUMMED_BOUNDS and self.p < 1.0:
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
        und = flatnonzero((d_e < rq / s_min[pq]) & ~din)  # neither bound decides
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
            sel = flatnonzero(near[s][owner] & ~done[owner] & ~maybe)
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
        todo = flatnonzero(ell_m & ~maybe & ~done[owner])
        if todo.size == 0:
            return certain, maybe
        risk_m = np.zeros(todo.size)
        risk_c = np.zeros(todo.size)
        shrink = rho[todo] * s_max[todo]
        for s, i in enumerate(cand):
            sub = flatnonzero(near_any[s][owner[todo]])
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
            todo = flatnonzero((lo < thr) & (up >= thr))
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
