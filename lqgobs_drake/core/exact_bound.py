"""``bound="exact"`` of the LQG-Obstacle: the half-space risk tightened by the exact Gaussian
probability where it decides (docs/method.md §4, "Collision-probability bounds").

At a tabulated time t and target c, each primitive's term is ``min(Φ(−D_i), U_i, P̂_i)``,
with ``Φ(−D_i)`` the half-space bound (van den Berg et al., ICRA 2012, the separating
hyperplane at the Mahalanobis-nearest point), ``U_i`` (boxes only) the probability of the two
facet half-spaces that face the mean most (``box_upper_probability``, a bivariate normal
value) and ``P̂_i ≥ P(q ∈ O_i)`` the rigorous upper bound of ``core.exact`` for ``q ~ N(μ(t,
c), Σ_q(t))``; the terms are summed over the primitives (Boole), and c is inside when the sum
exceeds p at some time where the ellipsoid test also says inside. Every term is at most the
half-space one, so the exact set is contained in the half-space set, itself in the ellipsoid
set, and the sum bounds ``P(q(t) ∈ O)``.

The cheap brackets decide first: where the half-space sum is ≤ p, so is the exact one
(free); at the pairs whose half-space sum exceeds p the boxes' terms are lowered to ``U_i``
and pairs whose sum is then ≤ p are free too; a target whose boxes' lower bounds
(``box_lower_probability``, Bonferroni) already sum above p at some pair is inside (the exact
sum is at least that). ``P̂_i`` is computed only at the pairs these leave open, and only for
terms above ``TERM_FLOOR`` (smaller ones keep their value, a bound too, and they change the
sum by less than 1e-9 each). A target's pair of largest sum is tried first: when the exact
sum exceeds p there, its other pairs are not needed.
"""

from __future__ import annotations

import numpy as np
from scipy.special import ndtr, owens_t

from .exact import primitive_probability
from .geometry import Box
from .prediction import COVARIANCE_FLOOR

__all__ = [
    "TERM_FLOOR",
    "bivariate_normal_cdf",
    "box_lower_probability",
    "box_upper_probability",
    "exact_terms",
    "grid_inside",
    "risk_from_distances",
    "tightened_terms",
]

#: Half-space terms below Φ(−6) ≈ 1e-9 keep their value (an upper bound) instead of the exact
#: probability (the half-space test's own cut-off, ``obstacle.EXACT_RISK_CUTOFF``).
TERM_FLOOR = float(ndtr(-6.0))
#: Relative margin on the boxes' cheap bounds and on p where they decide (round-off).
BOUND_RTOL = 1e-9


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


def _box_frame(centers, rotations, means, sigma):
    """Box-frame means (N, d) and covariances (N, d, d) for boxes of ``centers`` (N, d) and
    ``rotations`` (N, d, d) (box to world), world means (N, d) and covariances (N, d, d)."""
    q = np.einsum("na,nab->nb", means - centers, rotations)
    S = np.einsum("nba,nbc,ncd->nad", rotations, sigma, rotations)
    return q, S


def _facet_pair(q, S, h):
    """For box-frame means, covariances and half sizes (N, d): the two facets facing the
    mean most, as ``(u, sign, a, b, rho)``: ``u`` (N, d) with ``P(sign_a z_a ≤ h_a) =
    Φ(u_a)``, the axes ``a``, ``b`` (N,) of the two smallest u, and the correlation ``rho``
    (N,) of ``sign_a z_a`` and ``sign_b z_b``."""
    std = np.sqrt(np.einsum("naa->na", S))
    sign = np.where(q >= 0.0, 1.0, -1.0)
    u = (h - sign * q) / std
    order = np.argsort(u, axis=-1)
    rows = np.arange(q.shape[0])
    a, b = order[:, 0], order[:, 1]
    rho = S[rows, a, b] / (std[rows, a] * std[rows, b]) * sign[rows, a] * sign[rows, b]
    return u, std, a, b, rho


def _bounds_from_frame(q, S, h):
    """Lower and upper bounds (N,) of ``P(z ∈ box)`` from box-frame means, covariances and
    half sizes (N, d): ``box_lower_probability`` and ``box_upper_probability``."""
    u, std, a, b, rho = _facet_pair(q, S, h)
    rows = np.arange(q.shape[0])
    both, exact = _bivariate(u[rows, a], u[rows, b], rho)
    upper = np.minimum(both * (1 + BOUND_RTOL) + 1e-15, 1.0)
    # The other constraints' violation probabilities: both facets of every other axis, and
    # the far facet of a and b (P(sign z < −h) = Φ(−(h + |q|)/σ) there).
    tails = ndtr((q - h) / std) + ndtr((-q - h) / std)  # (N, d), both facets
    far = ndtr(-(h + np.abs(q)) / std)  # the far facet only
    rest = tails.sum(axis=-1) - tails[rows, a] - tails[rows, b] + far[rows, a] + far[rows, b]
    # Fréchet's Φ(u_a) + Φ(u_b) − 1 where the bivariate value is not trusted.
    pair_low = np.where(exact, both, ndtr(u[rows, a]) + ndtr(u[rows, b]) - 1.0)
    lower = (pair_low - rest) * (1 - BOUND_RTOL) - 1e-15
    return lower, upper


def _one_box(box: Box, means, sigma):
    n = means.shape[0]
    centers = np.broadcast_to(box.center, (n, box.dim))
    rotations = np.broadcast_to(box.rotation, (n, box.dim, box.dim))
    q, S = _box_frame(centers, rotations, means, sigma)
    return q, S, np.broadcast_to(box.half_size, q.shape)


def box_lower_probability(box: Box, means: np.ndarray, sigma: np.ndarray) -> np.ndarray:
    """A lower bound (N,) of ``P(q ∈ box)`` for ``q ~ N(means, sigma)``, means (N, d) m and
    covariances (N, d, d) m² (Bonferroni): the box is the two half-spaces of
    ``box_upper_probability`` cut by its other 2d − 2 facets, so ``P(box) ≥ P(both) − Σ
    P(q beyond another facet)``, each a one-dimensional Gaussian tail (Fréchet's
    ``Φ(u_a) + Φ(u_b) − 1`` for ``P(both)`` where the bivariate formula is not used). Beside
    an edge or a facet and far from the rest of the box it is close to the probability; it
    may be negative (then it says nothing)."""
    return _bounds_from_frame(*_one_box(box, means, sigma))[0]


def _bivariate(h: np.ndarray, k: np.ndarray, rho: np.ndarray):
    """``(value, exact)``: ``bivariate_normal_cdf`` and where it is the formula's value (not
    the fallback ``min(Φ(h), Φ(k))``)."""
    h, k, rho = (np.asarray(v, dtype=float) for v in (h, k, rho))
    trivial = np.minimum(ndtr(h), ndtr(k))
    bad = (np.abs(h) < 1e-9) | (np.abs(k) < 1e-9) | (np.abs(rho) > 1.0 - 1e-3)
    hs = np.where(bad, 1.0, h)
    ks = np.where(bad, 1.0, k)
    root = np.sqrt(1.0 - np.where(bad, 0.0, rho) ** 2)
    beta = np.where(hs * ks < 0, 0.5, 0.0)
    val = (
        0.5 * ndtr(hs)
        + 0.5 * ndtr(ks)
        - owens_t(hs, (ks - rho * hs) / (hs * root))
        - owens_t(ks, (hs - rho * ks) / (ks * root))
        - beta
    )
    exact = ~bad & np.isfinite(val)
    return np.where(exact, np.clip(val, 0.0, trivial), trivial), exact


def bivariate_normal_cdf(h: np.ndarray, k: np.ndarray, rho: np.ndarray) -> np.ndarray:
    """``P(X ≤ h, Y ≤ k)`` (N,) for standard normals of correlation ``rho`` (N,), by Owen's
    T function: ``½Φ(h) + ½Φ(k) − T(h, a_h) − T(k, a_k) − β`` with ``a_h = (k − ρh) / (h
    √(1 − ρ²))``, ``a_k`` likewise and ``β = ½`` when ``hk < 0`` (Owen 1956). Where it is
    ill-conditioned (h or k ≈ 0, |ρ| ≈ 1) it returns ``min(Φ(h), Φ(k))``, an upper bound."""
    return _bivariate(h, k, rho)[0]


def box_upper_probability(box: Box, means: np.ndarray, sigma: np.ndarray) -> np.ndarray:
    """An upper bound (N,) of ``P(q ∈ box)`` for ``q ~ N(means, sigma)``, means (N, d) m and
    covariances (N, d, d) m²: the box lies in the two half-spaces of its facets that face the
    mean most (the two smallest ``(h_a − |q_a|) / σ_a`` in the box frame), whose joint
    probability is a bivariate normal one (``bivariate_normal_cdf``). Beside a box's edge,
    where the half-space bound at the nearest point counts about twice the mass, it is nearly
    the exact probability, at the cost of a few one-dimensional functions."""
    return _bounds_from_frame(*_one_box(box, means, sigma))[1]


def tightened_terms(primitive, tables, means: np.ndarray, t: np.ndarray, halfspace):
    """The half-space terms (N,) of one primitive at ``means`` (N, d), table indices ``t``
    (N,), lowered to ``box_upper_probability`` where that is smaller (boxes; a ball keeps
    its half-space term): each still bounds ``P(q ∈ O_i)``."""
    out = np.array(halfspace, dtype=float)
    if isinstance(primitive, Box) and out.size:
        out = np.minimum(out, box_upper_probability(primitive, means, _sigma(tables, t)))
    return out


def _box_bounds(obstacle, means_cm, jj, kk, times, hot, parts):
    """The sums (M,) of the terms with every box's term at the pairs ``hot`` lowered by its
    ``box_upper_probability`` (the other pairs keep theirs: they are not used), those terms
    (``parts``' layout), and the sums (M,) of the boxes' ``box_lower_probability`` (0 off
    ``hot``; a lower bound of the exact sum, balls contributing 0). All boxes at once."""
    in_hot = np.zeros(jj.size, dtype=bool)
    in_hot[hot] = True
    entries = []  # (part index, positions in the part)
    for n, (i, sel, term) in enumerate(parts):
        if isinstance(obstacle.obstacles[i], Box):
            use = np.flatnonzero(in_hot[sel] & (term >= TERM_FLOOR))
            if use.size:
                entries.append((n, use))
    risk = np.zeros(jj.size)
    lower = np.zeros(jj.size)
    terms = [term for _, _, term in parts]
    if entries:
        boxes = [obstacle.obstacles[parts[n][0]] for n, _ in entries]
        counts = [use.size for _, use in entries]
        pair = np.concatenate([parts[n][1][use] for n, use in entries])
        centers = np.repeat(np.array([b.center for b in boxes]), counts, axis=0)
        rotations = np.repeat(np.array([b.rotation for b in boxes]), counts, axis=0)
        half = np.repeat(np.array([b.half_size for b in boxes]), counts, axis=0)
        means = means_cm[:, jj[pair], kk[pair]].T
        q, S = _box_frame(centers, rotations, means, _sigma(obstacle.tables, times[jj[pair]]))
        low, upper = _bounds_from_frame(q, S, half)
        np.add.at(lower, pair, np.maximum(low, 0.0))
        start = 0
        for (n, use), count in zip(entries, counts, strict=True):
            term = terms[n].copy()
            term[use] = np.minimum(term[use], upper[start : start + count])
            terms[n] = term
            start += count
    out = []
    for (i, sel, _), term in zip(parts, terms, strict=True):
        np.add.at(risk, sel, term)
        out.append((i, sel, term))
    return risk, out, lower


def grid_inside(obstacle, inside, means_cm, jj, kk, times, risk, parts) -> np.ndarray:
    """``inside`` (k,) bool updated with the exact bound on the tabulated grid.

    ``means_cm`` (d, J, k) m; ``jj``, ``kk`` (M,) the (local time, target) pairs where the
    ellipsoid test says inside and no target is decided yet; ``times`` (J,) table indices;
    ``risk`` (M,) their half-space sums; ``parts`` the half-space terms, a list of
    ``(primitive index, pair indices (m,), terms (m,))``. The boxes' cheap bounds come first
    (``_box_bounds``): pairs whose lowered sum is ≤ p are free of them, and targets with a
    pair whose lower bounds already exceed p are inside, both without the exact terms.
    """
    p = obstacle.p
    hot = np.flatnonzero((risk > p) & ~inside[kk])  # only these can be inside
    if hot.size == 0:
        return inside
    risk, parts, lower = _box_bounds(obstacle, means_cm, jj, kk, times, hot, parts)
    hot = hot[risk[hot] > p]
    if hot.size == 0:
        return inside
    inside[kk[hot[lower[hot] > p * (1 + BOUND_RTOL)]]] = True
    hot = hot[~inside[kk[hot]]]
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
        terms = tightened_terms(obs, obstacle.tables, flat, t, ndtr(-dist[i].reshape(-1)))
        total += exact_terms(obs, obstacle.tables, flat, t, terms)
    return np.minimum(total, 1.0).reshape(J, k)
