"""The LQG-Obstacle membership test (SPEC §3): which targets risk a collision above p.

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
"""

from __future__ import annotations

import functools
from collections.abc import Sequence

import numpy as np
from scipy.special import ndtr, ndtri
from scipy.stats import chi2

from ..errors import LQGObsError
from .geometry import Ball, Box
from .prediction import PredictionTables, prediction_tables

BOUNDS = ("ellipsoid", "halfspace")
# id(tables) → (tables, metric, eig, √w_min, √w_max); the tables object is kept to make the
# id unambiguous.
_METRIC_CACHE: dict[int, tuple] = {}
#: Beyond this Mahalanobis distance a primitive's risk Φ(−D) < 1e-9 is bounded by Φ(−D_lower)
#: instead of being computed exactly (an upper bound, so conservative).
EXACT_RISK_CUTOFF = 6.0
#: Added to Σ_q (m²) so that a noise-free model still has an invertible metric; it makes the
#: LQG-Obstacle at most 1e-6 · r_p m larger than the LQR-Obstacle.
COVARIANCE_FLOOR = 1e-12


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
    robot's configuration dimension. ``tables`` may be shared between obstacles of one model.

    ``contains(x_hat, targets)``: x_hat (n,), targets (k, d) → (k,) bool.
    """

    def __init__(
        self,
        robot,
        obstacles: Sequence[Ball | Box],
        *,
        p: float = 0.01,
        bound: str = "ellipsoid",
        tables: PredictionTables | None = None,
    ):
        self.p = validate_probability(p)
        if bound not in BOUNDS:
            raise LQGObsError(f"bound must be one of {BOUNDS}, got {bound!r}")
        self.bound = bound
        if not all(hasattr(robot, a) for a in ("closed_loop", "radius", "num_configurations")):
            raise LQGObsError(f"robot must be a robot model such as PlanarRobot, got {robot!r}")
        self.robot = robot
        self.dim = robot.num_configurations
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
        self.obstacles = [obs.grown(robot.radius) for obs in obstacles]
        self.tables = tables if tables is not None else prediction_tables(robot.closed_loop)
        self.radius = ellipsoid_radius(self.p, self.dim)
        self.halfspace_radius = halfspace_radius(self.p)
        self._all_times = np.arange(self.tables.num_times)
        self._setup_metric()

    def _setup_metric(self):
        # The metric Σ_q⁻¹ depends on the tables only: computed once per tables object and
        # shared by every obstacle built on them (the quadrotor builds one per primitive).
        cache = _METRIC_CACHE.get(id(self.tables))
        if cache is None or cache[0] is not self.tables:
            sigma = self.tables.Sigma_q + COVARIANCE_FLOOR * np.eye(self.dim)
            metric = np.linalg.inv(sigma)
            metric = 0.5 * (metric + np.swapaxes(metric, 1, 2))
            w, U = np.linalg.eigh(metric)
            cache = (self.tables, metric, (w, U), np.sqrt(w[:, 0]), np.sqrt(w[:, -1]))
            if len(_METRIC_CACHE) > 256:
                _METRIC_CACHE.clear()
            _METRIC_CACHE[id(self.tables)] = cache
        _, self.metric, self._metric_eig, self._sqrt_w_min, self._sqrt_w_max = cache
        # A box's face solvers are built on first use: most boxes are never near enough to
        # need an exact distance, and building them all is most of the cost of a new model.
        self._box_solver_cache: list = [None] * len(self.obstacles)
        self._box_metric_cache: list = [None] * len(self.obstacles)

    def _box_solvers_for(self, i: int):
        if self._box_solver_cache[i] is None:
            self._box_solver_cache[i] = self.obstacles[i].face_solvers(self.metric)
        return self._box_solver_cache[i]

    # -- exact distances (reference path, used by tests and plots) -------------------------
    def means(self, x_hat, targets) -> np.ndarray:
        """Means μ(t_j, c_i) (J, k, d) of the configuration for each tabulated time."""
        x_hat, targets = self._check_inputs(x_hat, targets)
        return self.tables.means(x_hat, targets)

    def mahalanobis_distances(self, means: np.ndarray) -> np.ndarray:
        """Exact distances (P, J, k) from means (J, k, d) to each grown primitive."""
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
    def contains(self, x_hat, targets) -> np.ndarray:
        """Which of ``targets`` (k, d) lie inside the LQG-Obstacle of ``x_hat`` (n,): (k,) bool."""
        x_hat, targets = self._check_inputs(x_hat, targets)
        if targets.shape[0] == 0:
            return np.zeros(0, dtype=bool)
        return self._contains(x_hat, targets)

    def _contains(self, x_hat: np.ndarray, targets: np.ndarray) -> np.ndarray:
        # (A first pass over one time in four, to catch blocked targets early, was measured
        # slower on l-corridor: 0.78 vs 0.47 ms median.)
        return self._inside(self.tables.means_cm(x_hat, targets), self._all_times)

    def furthest_free(self, x_hat, targets, *, chunk: int = 24) -> int:
        """Index of the last target (k, d) outside the obstacle, or −1 if none is free.

        Targets are tested in chunks from the end, so the search stops at the first chunk
        that holds a free one: the selector's hot path (targets ordered along the path).
        """
        x_hat, targets = self._check_inputs(x_hat, targets)
        k = targets.shape[0]
        stop = k
        while stop > 0:
            start = max(0, stop - chunk)
            inside = self._contains(x_hat, targets[start:stop])
            free = np.flatnonzero(~inside)
            if free.size:
                return int(start + free[-1])
            stop = start
            chunk *= 2  # blocked stretches tend to be long: widen the search
        return -1

    def _inside(self, means_cm: np.ndarray, times: np.ndarray) -> np.ndarray:
        """Membership (k,) for coordinate-major means (d, J, k) at table indices ``times``."""
        _, J, k = means_cm.shape
        if self.p >= 1.0:
            hit = np.zeros((J, k), dtype=bool)
            for obs in self.obstacles:
                hit |= obs.euclidean_distance_cm(means_cm) <= 0.0
            return hit.any(axis=0)
        r = self.radius
        sqrt_w_min = self._sqrt_w_min[times]
        sqrt_w_max = self._sqrt_w_max[times]
        r_lo = r / sqrt_w_min[:, None]  # d_E ≥ r_lo ⇒ D ≥ r (decided outside)
        r_hi = r / sqrt_w_max[:, None]  # d_E < r_hi ⇒ D < r (decided inside)
        d_e_all = []
        undecided = np.zeros((J, k), dtype=bool)
        decided_in = np.zeros((J, k), dtype=bool)
        for obs in self.obstacles:
            d_e = obs.euclidean_distance_cm(means_cm)
            near = d_e < r_lo
            decided_in |= d_e < r_hi
            undecided |= near
            d_e_all.append(d_e)
        ellipsoid_in = decided_in
        todo = undecided & ~decided_in
        if todo.any():
            jj, kk = np.nonzero(todo)
            found = np.zeros(jj.size, dtype=bool)
            for i in range(len(self.obstacles)):
                sel = (d_e_all[i][jj, kk] < r_lo[jj, 0]) & ~found
                if not sel.any():
                    continue
                idx = np.flatnonzero(sel)
                found[idx[self._closer_than(i, means_cm, jj[idx], kk[idx], times, r)]] = True
            ellipsoid_in = ellipsoid_in.copy()
            ellipsoid_in[jj[found], kk[found]] = True
        if self.bound == "ellipsoid":
            return ellipsoid_in.any(axis=0)
        # Half-space test, only where the ellipsoid test says inside. A single primitive with
        # D_upper below the one-dimensional quantile already has Φ(−D) > p: inside for sure.
        r_hs_hi = self.halfspace_radius / sqrt_w_max[:, None]
        sure = np.zeros((J, k), dtype=bool)
        for d_e in d_e_all:
            sure |= d_e < r_hs_hi
        inside = sure.any(axis=0)
        jj, kk = np.nonzero(ellipsoid_in & ~inside[None, :])
        if jj.size == 0:
            return inside
        risk = np.zeros(jj.size)
        for i in range(len(self.obstacles)):
            dist = d_e_all[i][jj, kk] * sqrt_w_min[jj]
            near = dist < EXACT_RISK_CUTOFF
            if near.any():
                dist[near] = self._exact(i, means_cm, jj[near], kk[near], times)
            risk += ndtr(-dist)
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
        """Per-time diag(Rᵀ Σ_q R) (J, d) and Rᵀ Σ_q⁻¹ R (J, d, d) in box i's frame."""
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
        """Per-time collision risk bounds (J, k) for diagnostics and plots.

        ``"ellipsoid"``: the largest p for which each target is outside at that time, i.e.
        ``1 − χ²_d(min_i D_i²)``; ``"halfspace"``: ``Σ_i Φ(−D_i)`` (capped at 1).
        """
        means = self.means(x_hat, targets)
        dist = self.mahalanobis_distances(means)
        if self.bound == "ellipsoid":
            return chi2.sf(np.min(dist, axis=0) ** 2, self.dim)
        return np.minimum(np.sum(ndtr(-dist), axis=0), 1.0)
