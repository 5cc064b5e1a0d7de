"""``bound="exact"`` of the LQG-Obstacle: the half-space risk tightened by the exact Gaussian
probability where it decides (docs/method.md §4, "Collision-probability bounds").

At a tabulated time t and target c, each primitive's term is ``min(Φ(−D_i), P̂_i)``, with
``Φ(−D_i)`` the half-space bound (van den Berg et al., ICRA 2012, the separating hyperplane at
the Mahalanobis-nearest point) and ``P̂_i ≥ P(q ∈ O_i)`` the rigorous upper bound of
``core.exact`` for ``q ~ N(μ(t, c), Σ_q(t))``; the terms are summed over the primitives
(Boole), and c is inside when the sum exceeds p at some time where the ellipsoid test also
says inside. Every term is at most the half-space one, so the exact set is contained in the
half-space set, itself in the ellipsoid set, and the sum bounds ``P(q(t) ∈ O)``.

The cheap brackets decide first: where the half-space sum is ≤ p, so is the exact one
(free); ``P̂_i`` is computed only at (time, target) pairs whose half-space sum exceeds p, and
only for terms above ``TERM_FLOOR`` (smaller ones keep their half-space value, a bound too,
and they change the sum by less than 1e-9 each). A target's pair of largest half-space sum
is tried first: when the exact sum exceeds p there, its other pairs are not needed.
"""

from __future__ import annotations

import numpy as np
from scipy.special import ndtr

from .exact import primitive_probability
from .prediction import COVARIANCE_FLOOR

__all__ = ["TERM_FLOOR", "exact_terms", "grid_inside", "risk_from_distances"]

#: Half-space terms below Φ(−6) ≈ 1e-9 keep their value (an upper bound) instead of the exact
#: probability (the half-space test's own cut-off, ``obstacle.EXACT_RISK_CUTOFF``).
TERM_FLOOR = float(ndtr(-6.0))


def _sigma(tables, t: np.ndarray) -> np.ndarray:
    """Σ_q(t) + COVARIANCE_FLOOR · I (N, d, d) m² at table indices ``t`` (N,): the covariance
    whose inverse is the metric of the distances (``PredictionTables.metric``)."""
    d = tables.Sigma_q.shape[-1]
    return tables.Sigma_q[t] + COVARIANCE_FLOOR * np.eye(d)


def exact_terms(primitive, tables, means: np.ndarray, t: np.ndarray, halfspace: np.ndarray):
    """Terms ``min(Φ(−D), P̂)`` (N,) (``P̂`` alone where the mean is inside) of one
    primitive for ``means`` (N, d) m at table indices ``t`` (N,), given their half-space
    terms ``halfspace`` (N,) (an upper bound of the probability, used as ``core.exact``'s
    cap); terms below ``TERM_FLOOR`` are kept."""
    out = np.array(halfspace, dtype=float)
    todo = np.flatnonzero(out >= TERM_FLOOR)
    if todo.size:
        # Φ(−0) = ½ marks a mean inside the primitive, where no half-space bounds P: cap 1.
        cap = np.where(out[todo] >= 0.5, 1.0, out[todo])
        out[todo] = primitive_probability(primitive, means[todo], _sigma(tables, t[todo]), cap=cap)
    return out


def _exact_sums(obstacle, means_cm, jj, kk, times, risk, parts, q):
    """The exact sums (Q,) at the pairs ``q`` (Q,) (indices into ``jj``, ``kk``)."""
    pos = np.full(jj.size, -1)
    pos[q] = np.arange(q.size)
    total = risk[q].copy()
    for i, sel, term in parts:
        hit = pos[sel] >= 0
        if not hit.any():
            continue
        sub = sel[hit]
        means = means_cm[:, jj[sub], kk[sub]].T
        new = exact_terms(obstacle.obstacles[i], obstacle.tables, means, times[jj[sub]], term[hit])
        np.add.at(total, pos[sub], new - term[hit])
    return total


def grid_inside(obstacle, inside, means_cm, jj, kk, times, risk, parts) -> np.ndarray:
    """``inside`` (k,) bool updated with the exact bound on the tabulated grid.

    ``means_cm`` (d, J, k) m; ``jj``, ``kk`` (M,) the (local time, target) pairs where the
    ellipsoid test says inside and no target is decided yet; ``times`` (J,) table indices;
    ``risk`` (M,) their half-space sums; ``parts`` the half-space terms, a list of
    ``(primitive index, pair indices (m,), terms (m,))``.
    """
    p = obstacle.p
    hot = np.flatnonzero((risk > p) & ~inside[kk])  # only these can be inside
    if hot.size == 0:
        return inside
    # Each target's pair of largest half-space sum first.
    order = hot[np.lexsort((-risk[hot], kk[hot]))]
    first = order[np.concatenate([[True], kk[order][1:] != kk[order][:-1]])]
    for q in (first, None):
        if q is None:
            q = hot[~inside[kk[hot]]]
            q = np.setdiff1d(q, first, assume_unique=True)
            if q.size == 0:
                break
        total = _exact_sums(obstacle, means_cm, jj, kk, times, risk, parts, q)
        inside[kk[q[total > p]]] = True
    return inside


def risk_from_distances(obstacle, means: np.ndarray, dist: np.ndarray) -> np.ndarray:
    """The exact bound's risk (J, k), capped at 1, from means (J, k, d) m and the exact
    Mahalanobis distances (P, J, k) to every grown primitive (``LQGObstacle.risk``)."""
    J, k, d = means.shape
    t = np.repeat(np.arange(J), k)
    flat = means.reshape(-1, d)
    total = np.zeros(J * k)
    for i, obs in enumerate(obstacle.obstacles):
        total += exact_terms(obs, obstacle.tables, flat, t, ndtr(-dist[i].reshape(-1)))
    return np.minimum(total, 1.0).reshape(J, k)
