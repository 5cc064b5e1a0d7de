"""The LQG-Obstacle's membership test on the tabulated grid (docs/method.md §4): the
ellipsoid, half-space and exact bounds and p = 1, from the Euclidean bracket of each
(primitive, mean) pair and the exact distance where it leaves the answer open."""

from __future__ import annotations

import numpy as np

from ..geometry.shapes import Box, box_distance_local
from ..model.prediction import COVARIANCE_FLOOR
from . import exact_bound
from .terms import (
    EXACT_RISK_CUTOFF,
    SUMMED_BOUNDS,
    flatnonzero,
    halfspace_term,
)

__all__ = ["GridMixin"]


class GridMixin:
    """The grid passes of ``LQGObstacle`` (module doc), on its tables, metric and
    primitives."""

    def _box_solvers_for(self, i: int):
        return self._per_rotation("grid", i, lambda obs: obs.face_solvers(self.metric))

    def _inside(self, means_cm: np.ndarray, times: np.ndarray, exact=None) -> np.ndarray:
        """Membership (k,) for coordinate-major means (d, J, k) at table indices ``times``;
        ``exact=False`` gives the half-space answer for ``bound="exact"``."""
        k = means_cm.shape[2]
        if k == 0 or not self.obstacles:
            return np.zeros(k, dtype=bool)
        halfspace = self.bound in SUMMED_BOUNDS and self.p < 1.0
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
            idx = flatnonzero(near[s] & ~inside)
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
                pos = flatnonzero(np.isfinite(near_box).any(axis=0))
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
            sel = flatnonzero(near_any[s][kk])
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
            idx = flatnonzero(near[s] & ~inside)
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
            pos = flatnonzero(groups == group)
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
            todo = flatnonzero(~res & (lower < r))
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
