"""``bound="exact"`` of the LQG-Obstacle: the half-space risk tightened by the exact Gaussian
probability where it decides (docs/method.md §4, "Collision-probability bounds").

At a tabulated time t and target c, each primitive's term is ``min(Φ(−D_i), U_i, P̂_i)``,
with ``Φ(−D_i)`` the half-space bound (van den Berg et al., ICRA 2012, the separating
hyperplane at the Mahalanobis-nearest point), ``U_i`` (boxes only) the probability of the two
facet half-spaces that face the mean most (``box_upper_probability``, a bivariate normal
value) and ``P̂_i ≥ P(q ∈ O_i)`` the rigorous upper bound of ``core.geometry.exact`` for ``q ~ N(μ(t,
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

from ..geometry.exact import polygon_probability, primitive_probability
from ..geometry.shapes import Ball, Box
from ..model.prediction import COVARIANCE_FLOOR

__all__ = [
    "TERM_FLOOR",
    "bivariate_normal_cdf",
    "box_lower_probability",
    "box_upper_probability",
    "cheap_bounds",
    "disc_bounds",
    "exact_terms",
    "grid_inside",
    "risk_from_distances",
    "surely_above",
    "tightened_terms",
]

#: Half-space terms below Φ(−6) ≈ 1e-9 keep their value (an upper bound) instead of the exact
#: probability (the half-space test's own cut-off, ``obstacle.EXACT_RISK_CUTOFF``).
TERM_FLOOR = float(ndtr(-6.0))
#: Relative margin on the boxes' cheap bounds and on p where they decide (round-off).
BOUND_RTOL = 1e-9
#: Absolute margin of a 2-D box's closed-form probability (four CDFs of absolute error
#: ~1e-16 each, added and subtracted).
RECTANGLE_ATOL = 1e-13


def _sigma(tables, t: np.ndarray) -> np.ndarray:
    """Σ_q(t) + COVARIANCE_FLOOR · I (N, d, d) m² at table indices ``t`` (N,): the covariance
    whose inverse is the metric of the distances (``PredictionTables.metric``)."""
    d = tables.Sigma_q.shape[-1]
    return tables.Sigma_q[t] + COVARIANCE_FLOOR * np.eye(d)


def exact_terms(primitive, tables, means: np.ndarray, t: np.ndarray, halfspace: np.ndarray):
    """Terms ``min(Φ(−D), P̂)`` (N,) (``P̂`` alone where the mean is inside) of one
    primitive for ``means`` (N, d) m at table indices ``t`` (N,), given their terms so far
    ``halfspace`` (N,) (an upper bound of the probability, ``tightened_terms``, used as
    ``core.geometry.exact``'s cap); terms below ``TERM_FLOOR`` are kept. A 2-D box or disc keeps its
    ``tightened_terms`` value: a box's is exact, a disc's within its polygons' gap (0.2 % of
    its radius), and ``core.geometry.exact``'s certified envelope costs ~10 ms where it would be
    run."""
    out = np.array(halfspace, dtype=float)
    if primitive.dim == 2 and (isinstance(primitive, Box) or _is_disc(primitive)):
        return out  # ``tightened_terms`` already gave its exact (box) or polygon (disc) value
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
    q = np.matmul((means - centers)[:, None, :], rotations)[:, 0]
    S = np.matmul(np.matmul(np.swapaxes(rotations, 1, 2), sigma), rotations)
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
    if q.shape[-1] == 2:  # the closed form, and the facet bounds only where it is not used
        std = np.sqrt(np.einsum("naa->na", S))
        rect, ok = _rectangle_probability(q, S, h, std)
        lower = rect - RECTANGLE_ATOL
        upper = np.minimum(rect + RECTANGLE_ATOL, 1.0)
        if not ok.all():
            bad = np.flatnonzero(~ok)
            lower[bad], upper[bad] = _facet_bounds(q[bad], S[bad], h[bad])
        return lower, upper
    return _facet_bounds(q, S, h)


def _facet_bounds(q, S, h):
    """The facet-pair bounds of ``_bounds_from_frame`` (any d ≥ 2)."""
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


def _rectangle_probability(q, S, h, std):
    """``(P, ok)``: the exact probability (N,) of a 2-D box ``|z_a| ≤ h_a`` for ``z ~ N(q,
    S)`` (box frame, (N, 2) and (N, 2, 2)), by inclusion–exclusion of four bivariate normal
    CDFs at the box's corners (``bivariate_normal_cdf``); ``ok`` where all four are the
    closed form (elsewhere P is not used)."""
    lo = (-h - q) / std
    hi = (h - q) / std
    rho = S[:, 0, 1] / (std[:, 0] * std[:, 1])
    xs = np.concatenate([hi[:, 0], lo[:, 0], hi[:, 0], lo[:, 0]])
    ys = np.concatenate([hi[:, 1], hi[:, 1], lo[:, 1], lo[:, 1]])
    vals, exact = _bivariate(xs, ys, np.tile(rho, 4))
    n = q.shape[0]
    F = vals.reshape(4, n)
    ok = exact.reshape(4, n).all(axis=0)
    return np.clip(F[0] - F[1] - F[2] + F[3], 0.0, 1.0), ok


def _one_box(box: Box, means, sigma):
    """Box-frame means (N, d), covariances (N, d, d) and half sizes (N, d) of one box."""
    R = box.rotation
    q = (means - box.center) @ R
    S = R.T @ sigma @ R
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
    the exact probability, at the cost of a few one-dimensional functions. A 2-D box's is its
    exact probability (``_rectangle_probability``) plus ``RECTANGLE_ATOL``."""
    return _bounds_from_frame(*_one_box(box, means, sigma))[1]


#: Sides of the regular polygons about and in a disc for its cheap bounds: the circumscribed
#: one exceeds the disc by at most ``R (1 / cos(π/K) − 1)`` (0.2 % of R at K = 48), the
#: inscribed one falls short by ``R (1 − cos(π/K))``.
DISC_POLYGON_SIDES = 48


def disc_bounds(disc: Ball, means: np.ndarray, sigma: np.ndarray, *, lower: bool = True):
    """Lower and upper bounds (N,) of ``P(q ∈ disc)`` for a 2-D disc and ``q ~ N(means,
    sigma)``, means (N, 2) m and covariances (N, 2, 2) m²: the probabilities of the regular
    ``DISC_POLYGON_SIDES``-gons inscribed in the disc and circumscribed about it (one facing
    the mean with a vertex, the other with an edge), each exact up to rounding by Owen's T
    after whitening (``core.geometry.exact.polygon_probability``), with ``RECTANGLE_ATOL`` of
    margin. ``lower=False`` skips the inscribed polygon (the lower bound is then 0)."""
    K = DISC_POLYGON_SIDES
    v = means - disc.center
    toward = np.arctan2(v[:, 1], v[:, 0])[:, None]  # (N, 1)
    L = np.linalg.cholesky(sigma)  # Σ = L Lᵀ; u = L⁻¹ (x − μ) is standard normal
    l00, l10, l11 = (L[:, a, b][:, None] for a, b in ((0, 0), (1, 0), (1, 1)))
    steps = 2.0 * np.pi * np.arange(K)[None, :] / K

    def probability(radius, shift):
        angle = toward + shift + steps  # (N, K), counter-clockwise
        dx = disc.center[0] + radius * np.cos(angle) - means[:, :1]
        dy = disc.center[1] + radius * np.sin(angle) - means[:, 1:]
        u0 = dx / l00
        return polygon_probability(u0, (dy - l10 * u0) / l11)  # det L > 0: still CCW

    outer = probability(disc.radius / np.cos(np.pi / K), np.pi / K)
    upper = np.minimum(outer + RECTANGLE_ATOL, 1.0)
    if not lower:
        return np.zeros(means.shape[0]), upper
    inner = probability(disc.radius, 0.0)
    return np.maximum(inner - RECTANGLE_ATOL, 0.0), upper


def _is_disc(primitive) -> bool:
    return isinstance(primitive, Ball) and primitive.dim == 2


def cheap_bounds(primitive, tables, means: np.ndarray, t: np.ndarray):
    """Lower and upper bounds (N,) of ``P(q ∈ primitive)`` at means (N, d), table indices
    ``t`` (N,): a box's (``box_lower_probability``, ``box_upper_probability``), a disc's
    (``disc_bounds``); (0, 1) for a sphere (none cheap)."""
    sigma = _sigma(tables, t)
    if isinstance(primitive, Box):
        return _bounds_from_frame(*_one_box(primitive, means, sigma))
    if _is_disc(primitive):
        return disc_bounds(primitive, means, sigma)
    return np.zeros(means.shape[0]), np.ones(means.shape[0])


def surely_above(box, tables, means: np.ndarray, t: np.ndarray, p: float) -> np.ndarray:
    """Where one box (or disc) alone puts more than ``p`` on the configuration, as far as
    cheap lower bounds show: (N,) bool for means (N, d) m at table indices ``t`` (N,); True
    means the exact sum, at least the primitive's probability, exceeds p (the target is
    inside); False decides nothing. A box: first ``1 − Σ`` of its 2d one-dimensional tails
    (Bonferroni), then, where that fails, ``box_lower_probability``; a disc: its
    ``disc_bounds``."""
    if not isinstance(box, Box):
        return cheap_bounds(box, tables, means, t)[0] > p * (1 + BOUND_RTOL)
    q, S, h = _one_box(box, means, _sigma(tables, t))
    std = np.sqrt(np.einsum("naa->na", S))
    tails = ndtr((q - h) / std) + ndtr((-q - h) / std)
    hit = (1.0 - tails.sum(axis=-1)) * (1 - BOUND_RTOL) - 1e-15 > p * (1 + BOUND_RTOL)
    rest = np.flatnonzero(~hit)
    if rest.size:
        low = _bounds_from_frame(q[rest], S[rest], h[rest])[0]
        hit[rest[low > p * (1 + BOUND_RTOL)]] = True
    return hit


def tightened_terms(primitive, tables, means: np.ndarray, t: np.ndarray, halfspace):
    """The half-space terms (N,) of one primitive at ``means`` (N, d), table indices ``t``
    (N,), lowered to the upper bound of ``cheap_bounds`` where that is smaller (boxes and
    discs; a sphere keeps its half-space term): each still bounds ``P(q ∈ O_i)``."""
    out = np.array(halfspace, dtype=float)
    if (isinstance(primitive, Box) or _is_disc(primitive)) and out.size:
        out = _lowered(out, cheap_bounds(primitive, tables, means, t)[1])
    return out


def _lowered(term: np.ndarray, upper: np.ndarray) -> np.ndarray:
    """A half-space term lowered to a cheap upper bound: ``min(Φ(−D), U)``, but ``U`` alone
    where the mean is inside the primitive (``Φ(−0) = ½`` there bounds nothing)."""
    return np.where(term >= 0.5, upper, np.minimum(term, upper))


def _box_bounds(obstacle, means_cm, jj, kk, times, hot, parts):
    """The sums (M,) of the terms with every box's and disc's term at the pairs ``hot``
    lowered by its cheap upper bound (``cheap_bounds``; the other pairs keep theirs: they are
    not used), those terms (``parts``' layout), and the sums (M,) of the cheap lower bounds
    (0 off ``hot``; a lower bound of the exact sum, spheres contributing 0). All boxes at
    once, each disc at once."""
    in_hot = np.zeros(jj.size, dtype=bool)
    in_hot[hot] = True
    entries = []  # (part index, positions in the part): the boxes, stacked below
    discs = []  # (disc, pair indices, means, covariances): lower bounds once sums are known
    terms = [term for _, _, term in parts]
    lower = np.zeros(jj.size)
    for n, (i, sel, term) in enumerate(parts):
        obs = obstacle.obstacles[i]
        if isinstance(obs, Box) or _is_disc(obs):
            use = np.flatnonzero(in_hot[sel] & (term >= TERM_FLOOR))
            if use.size == 0:
                continue
            if isinstance(obs, Box):
                entries.append((n, use))
                continue
            sub = sel[use]
            means = means_cm[:, jj[sub], kk[sub]].T
            sigma = _sigma(obstacle.tables, times[jj[sub]])
            upper = disc_bounds(obs, means, sigma, lower=False)[1]
            discs.append((obs, sub, means, sigma))
            terms[n] = term.copy()
            terms[n][use] = _lowered(term[use], upper)
    risk = np.zeros(jj.size)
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
            term[use] = _lowered(term[use], upper[start : start + count])
            terms[n] = term
            start += count
    out = []
    for (i, sel, _), term in zip(parts, terms, strict=True):
        np.add.at(risk, sel, term)
        out.append((i, sel, term))
    for disc, sub, means, sigma in discs:  # a disc's lower bound only where the sum is open
        need = np.flatnonzero(risk[sub] > obstacle.p)
        if need.size:
            low = disc_bounds(disc, means[need], sigma[need])[0]
            np.add.at(lower, sub[need], low)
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
