"""Rigorous, tight upper bounds of the collision probability ``P(q ∈ O)`` of one primitive.

For a Gaussian configuration ``q ~ N(μ, Σ)`` and a convex primitive ``O`` (a ball or an
oriented box, already grown by the robot radius: ``geometry``), the functions here return an
upper bound of ``P(q ∈ O)`` that is within ``max(1e-4 P, 1e-7)`` of the exact value, vectorised
over many means. They back ``bound="exact"`` of the membership test (docs/method.md, the
collision-probability bounds; van den Berg et al., ICRA 2012, Eq. 25 is the conservative
ellipsoid bound this one tightens).

Every number returned is an upper bound by construction, not by a "small error" argument:

* **Polygons in 2-D (the box) are exact.** After whitening (``u = Λ^{-½} Vᵀ (q − μ)``, so
  ``u ~ N(0, I)``) the probability of a convex polygon with the mean at the origin is
  ``[0 ∈ polygon] − Σ_edges sgn(h_e) (T(|h_e|, t_B/|h_e|) − T(|h_e|, t_A/|h_e|))``: the signed
  triangle fan from the origin, each triangle ``(0, A, B)`` integrated in polar coordinates,
  ``(1/2π) ∫ (1 − exp(−h²/(2 cos² ψ))) dψ``, which is Owen's T function (Owen 1956; scipy's
  ``owens_t``). Here ``h_e`` is the signed distance from the origin to the edge's line and
  ``t_A, t_B`` the positions of its ends along it. The angle terms sum to 2π·winding number,
  which is replaced by the inside indicator, so far-away polygons lose no digits to
  cancellation. Only floating-point rounding remains; ``POLYGON_ABS_SLACK`` is added for it.
* **Log-concave envelopes in one dimension (disc, sphere, 3-D box).** Slice ``O`` along a
  coordinate ``x`` that is independent of the others (an eigen-direction of Σ, or any direction
  after whitening). Then ``P = ∫ φ(x) g(x) dx`` with ``φ`` the Gaussian density of ``x`` and
  ``g(x)`` the probability of the slice under the other coordinates. ``g`` is log-concave
  (Prékopa's theorem: the marginal of the log-concave ``1_O · φ``), so every tangent of
  ``log g`` lies above it everywhere, as does the extension of every chord beyond its ends,
  while each chord lies below it between its ends. On each cell between nodes the upper bound
  takes the smaller of two such lines (tangents where ``g′`` is known in closed form, extended
  chords otherwise), the lower bound the chord; ``∫ φ(x) exp(α + βx) dx`` over an interval is a
  difference of two ``Φ`` values, so the Gaussian factor is integrated exactly and only the
  slowly varying ``log g`` is enveloped (second order in the cell width). Outside the window
  ``|x| ≤ WINDOW σ_x`` the bound ``g ≤ 1`` adds the Gaussian tail mass. The lower bound is a
  certificate: the cell count is raised (×2 per round, up to a cap) until
  ``upper − lower ≤ max(RTOL · upper, ATOL)``, so the returned upper bound is provably within
  that of the exact value. At the cap (``CELLS_MAX``, ``SPHERE_CELLS_MAX``) the bound stays
  rigorous but may be looser: measured ≤ 1.5 % relative for the sphere, ≤ 1 % for the 3-D box;
  the 2-D disc reaches the tolerance before its cap. Node values that are themselves bracketed
  (the sphere's inner disc)
  enter the envelope as ``[lower, upper]``: the extended chord through ``(x_{k−1}, ψ_{k−1})``,
  ``(x_k, ψ_k)`` only rises when ``ψ_k`` rises or ``ψ_{k−1}`` falls, so using the inner upper
  bound at ``x_k`` and the inner lower bound at ``x_{k−1}`` keeps it an upper bound.

  - disc: in Σ's eigenframe ``g(x) = Φ((y_c + h(x))/σ_y) − Φ((y_c − h(x))/σ_y)``,
    ``h(x) = √(r² − (x − x_c)²)``, with ``g′`` in closed form (tangent envelope). Nodes are
    ``x = x_c + r sin θ`` with ``θ`` uniform, dense at the square-root ends.
  - sphere: slice along one eigen-direction; each slice is a disc whose probability is
    bracketed by the disc bound above (extended-chord envelope over the brackets).
  - 3-D box: whitened, it is a parallelepiped; sliced along one of its edge directions lying
    in the face nearest to the mean, each slice is a convex polygon (≤ 6 vertices) whose
    probability is exact by Owen's T (extended-chord envelope). A box whose frame diagonalises
    Σ is a product of ``Φ`` differences instead (exact).

  The slicing axis is chosen so the nearest part of the boundary runs along it (where ``g`` is
  smooth), which keeps the cell count low.
* **Early out.** The half-space through the Euclidean nearest point ``p`` of ``O`` with normal
  ``n = (μ − p)/‖μ − p‖`` contains ``O``, so ``P ≤ Φ(−d_E / √(nᵀΣn))``. Where this is below
  ``TAIL_CUTOFF`` it is returned as is; elsewhere the result is capped by it (and by 1).

The envelope arithmetic is done in logarithms (``log_ndtr``), so nothing underflows before
``1e-300``; ``ROUNDING_RTOL`` is added to every envelope result for floating-point rounding.
"""

from __future__ import annotations

import itertools

import numpy as np
from scipy.special import erfcx, log_ndtr, logsumexp, ndtr, owens_t

from ...errors import LQGObsError
from .shapes import Ball, Box, Disc, Sphere

#: Target certified gap ``upper − lower ≤ max(RTOL · upper, ATOL)`` of the envelope bounds.
RTOL = 5e-5
ATOL = 5e-8
#: Slicing window in standard deviations of the slicing coordinate (tail ≤ 2 Φ(−9) ≈ 2e-19,
#: and it is added, not dropped).
WINDOW = 9.0
#: Below this half-space tail bound the bound itself is returned (no integration).
TAIL_CUTOFF = 1e-30
#: Relative allowance for floating-point rounding added to every envelope result.
ROUNDING_RTOL = 1e-10
#: Absolute allowance for rounding in an Owen's-T polygon sum (each term is accurate to a few
#: 1e-17; at most 12 of them per polygon).
POLYGON_ABS_SLACK = 1e-15
#: Cells per slicing direction: first round, and the cap of the refinement.
CELLS_START = 24
CELLS_MAX = 768
SPHERE_CELLS_START = 16
SPHERE_CELLS_MAX = 128

_LOG_SQRT_2PI = 0.5 * np.log(2.0 * np.pi)
_SQRT2 = np.sqrt(2.0)


# ---------------------------------------------------------------------------------------------
# one-dimensional pieces
# ---------------------------------------------------------------------------------------------
def _log_diff_ndtr(a, b):
    """log(Φ(b) − Φ(a)) elementwise for a ≤ b (−inf where a ≥ b), without cancellation."""
    a, b = np.broadcast_arrays(np.asarray(a, float), np.asarray(b, float))
    flip = a > 0  # both in the upper tail: use Φ(−a) − Φ(−b)
    lo = np.where(flip, -b, a)
    hi = np.where(flip, -a, b)
    la = log_ndtr(lo)
    lb = log_ndtr(hi)
    with np.errstate(divide="ignore", invalid="ignore"):
        out = lb + np.log(-np.expm1(la - lb))
    return np.where((lb == -np.inf) | ~(a < b), -np.inf, out)


def _log_gauss_line(a, b, alpha, beta):
    """log ∫_a^b φ(u) exp(α + βu) du for the standard normal density φ (elementwise).

    ``= α + β²/2 + log(Φ(b − β) − Φ(a − β))``; where both shifted ends lie in one tail the
    ``β²/2`` is cancelled analytically through ``erfcx`` (steep tangents near a support's end).
    """
    a, b, alpha, beta = np.broadcast_arrays(*(np.asarray(v, float) for v in (a, b, alpha, beta)))
    A, B = a - beta, b - beta
    lower = B <= 0  # both ends in the lower tail of the shifted Gaussian
    upper = A >= 0
    with np.errstate(invalid="ignore", over="ignore", divide="ignore"):
        plain = alpha + 0.5 * beta * beta + _log_diff_ndtr(A, B)
        # lower tail: Φ(x) = ½ erfcx(−x/√2) e^{−x²/2}
        eb, ea = erfcx(-B / _SQRT2), erfcx(-A / _SQRT2)
        t_low = (
            alpha
            + beta * b
            - 0.5 * b * b
            + np.log(0.5 * eb)
            + np.log(-np.expm1(np.log(ea / eb) - 0.5 * (b - a) * (2 * beta - a - b)))
        )
        fa, fb = erfcx(A / _SQRT2), erfcx(B / _SQRT2)
        t_up = (
            alpha
            + beta * a
            - 0.5 * a * a
            + np.log(0.5 * fa)
            + np.log(-np.expm1(np.log(fb / fa) - 0.5 * (b - a) * (a + b - 2 * beta)))
        )
    out = np.where(lower, t_low, np.where(upper, t_up, plain))
    return np.where(np.isfinite(alpha) & np.isfinite(beta) & (a < b), out, -np.inf)


def _envelope(u, psi_hi, psi_lo, slope=None):
    """Log upper and lower bounds (M,) of ``∫_{u_0}^{u_n} φ(u) g(u) du`` for log-concave g ≤ 1.

    ``u`` (M, n) increasing standardised nodes; ``psi_hi ≥ log g ≥ psi_lo`` at them (M, n),
    −inf where unknown or at an end of g's support; ``slope`` (M, n) the exact derivative of
    ``log g`` (then ``psi_hi`` must equal ``log g``), or None for extended chords.
    """
    M, n = u.shape
    du = np.diff(u, axis=1)
    u0, u1 = u[:, :-1], u[:, 1:]
    with np.errstate(invalid="ignore", divide="ignore"):
        if slope is not None:
            a_val, a_slope = psi_hi[:, :-1], slope[:, :-1]
            b_val, b_slope = psi_hi[:, 1:], slope[:, 1:]
        else:
            a_val, b_val = psi_hi[:, :-1], psi_hi[:, 1:]
            a_slope = np.full((M, n - 1), np.nan)
            b_slope = np.full((M, n - 1), np.nan)
            # cell k: chord (k−1, k) extended to the right, chord (k+1, k+2) to the left
            a_slope[:, 1:] = (psi_hi[:, 1:-1] - psi_lo[:, :-2]) / du[:, :-1]
            b_slope[:, :-1] = (psi_lo[:, 2:] - psi_hi[:, 1:-1]) / du[:, 1:]
        a_ok = np.isfinite(a_val) & np.isfinite(a_slope)
        b_ok = np.isfinite(b_val) & np.isfinite(b_slope)
        # Any split point gives an upper bound (each line bounds log g on the whole cell);
        # the crossing of the two lines gives the smallest one.
        cross = (b_val - a_val + a_slope * u0 - b_slope * u1) / (a_slope - b_slope)
    cross = np.where(np.isfinite(cross), cross, 0.5 * (u0 + u1))
    split = np.clip(cross, u0, u1)
    split = np.where(a_ok & ~b_ok, u1, np.where(b_ok & ~a_ok, u0, split))
    a_part = _log_gauss_line(
        u0, split, np.where(a_ok, a_val - a_slope * u0, -np.inf), np.where(a_ok, a_slope, 0.0)
    )
    b_part = _log_gauss_line(
        split, u1, np.where(b_ok, b_val - b_slope * u1, -np.inf), np.where(b_ok, b_slope, 0.0)
    )
    cell_up = np.logaddexp(a_part, b_part)
    mass = _log_diff_ndtr(u0, u1)  # g ≤ 1
    cell_up = np.where(a_ok | b_ok, np.minimum(cell_up, mass), mass)
    with np.errstate(invalid="ignore", divide="ignore"):
        lo_ok = np.isfinite(psi_lo[:, :-1]) & np.isfinite(psi_lo[:, 1:])
        c_slope = np.where(lo_ok, (psi_lo[:, 1:] - psi_lo[:, :-1]) / du, 0.0)
    cell_lo = _log_gauss_line(
        u0, u1, np.where(lo_ok, psi_lo[:, :-1] - c_slope * u0, -np.inf), c_slope
    )
    return logsumexp(cell_up, axis=1), logsumexp(cell_lo, axis=1)


def _window(lo, hi, s):
    """Standardised window [a, b] (M,) of the support [lo, hi] (M,) for a coordinate of std s,
    and the log Gaussian mass (M,) of the support outside it (bounded with g ≤ 1)."""
    a = np.maximum(lo, -WINDOW * s)
    b = np.minimum(hi, WINDOW * s)
    empty = a >= b
    a = np.where(empty, lo, a) / s
    b = np.where(empty, hi, b) / s
    lo_s, hi_s = lo / s, hi / s
    tail = np.logaddexp(_log_diff_ndtr(lo_s, a), _log_diff_ndtr(b, hi_s))
    return a, b, empty, tail


def _graded(n):
    """Node fractions (n,) in [0, 1], dense at both ends (Chebyshev–Lobatto), where log g of a
    slice of a convex body is most curved (it tends to −∞ at the ends of the support)."""
    return 0.5 - 0.5 * np.cos(np.pi * np.linspace(0.0, 1.0, n))


def _gap_ok(log_up, log_lo):
    up, lo = np.exp(log_up), np.exp(log_lo)
    return up - lo <= np.maximum(RTOL * up, ATOL)


# ---------------------------------------------------------------------------------------------
# disc: tangent envelope in Σ's eigenframe
# ---------------------------------------------------------------------------------------------
def _disc_bounds(cx, cy, r, sx, sy, n):
    """Log bounds (M,) of P(‖(x, y) − (cx, cy)‖ ≤ r) for independent x ~ N(0, sx²), y ~ N(0, sy²).

    All arguments (M,); sliced along x with ``n`` nodes.
    """
    a, b, empty, tail = _window(cx - r, cx + r, sx)
    sin_a = np.clip((a * sx - cx) / r, -1.0, 1.0)
    sin_b = np.clip((b * sx - cx) / r, -1.0, 1.0)
    ta, tb = np.arcsin(sin_a), np.arcsin(sin_b)
    th = ta[:, None] + (tb - ta)[:, None] * np.linspace(0.0, 1.0, n)[None, :]
    u = (cx[:, None] + r[:, None] * np.sin(th)) / sx[:, None]
    u[:, 0], u[:, -1] = a, b
    half = r[:, None] * np.cos(th)
    hi = (cy[:, None] + half) / sy[:, None]
    lo = (cy[:, None] - half) / sy[:, None]
    psi = _log_diff_ndtr(lo, hi)
    with np.errstate(over="ignore", invalid="ignore"):
        ratio = np.exp(-0.5 * hi * hi - _LOG_SQRT_2PI - psi) + np.exp(
            -0.5 * lo * lo - _LOG_SQRT_2PI - psi
        )
        slope = -np.tan(th) * (sx / sy)[:, None] * ratio  # d log g / du
    # the window's ends at the support's ends: g = 0 there, no tangent
    at_end = np.zeros(th.shape, dtype=bool)
    at_end[:, 0] = sin_a <= -1.0
    at_end[:, -1] = sin_b >= 1.0
    psi = np.where(at_end, -np.inf, psi)
    slope = np.where(at_end | ~np.isfinite(psi), np.nan, slope)
    up, low = _envelope(u, psi, psi, slope)
    up = np.logaddexp(up, tail)
    mass = _log_diff_ndtr((cx - r) / sx, (cx + r) / sx)
    up = np.where(empty, mass, np.minimum(up, mass))
    low = np.where(empty, -np.inf, low)
    return up, low


def _order_axes(c, s):
    """Per-problem axis order (M, d): slicing axes first, the one pointing at the obstacle last.

    The axes are sorted by |c_k|/s_k, the whitened offset of the centre along each axis.
    """
    return np.argsort(np.abs(c) / s, axis=1)


def _adaptive(bounds, args, start, cap):
    """Run ``bounds(*args, n)`` and refine (n ×2) the problems whose certified gap is too big."""
    up, low = bounds(*args, start)
    todo = ~_gap_ok(up, low)
    n = start
    while todo.any() and n < cap:
        n *= 2
        idx = np.flatnonzero(todo)
        u2, l2 = bounds(*(x[idx] for x in args), n)
        up[idx], low[idx] = np.minimum(up[idx], u2), np.maximum(low[idx], l2)
        todo[idx] = ~_gap_ok(up[idx], low[idx])
    return up, low


def _sphere_bounds(c, r, s, n):
    """Log bounds (M,) of P(‖q − c‖ ≤ r) for q with independent N(0, s_k²) coordinates.

    ``c`` (M, 3), ``r`` (M,), ``s`` (M, 3), sliced along axis 0 with ``n`` cells, each slice's
    disc bracketed with ``n`` cells along axis 1.
    """
    M = c.shape[0]
    a, b, empty, tail = _window(c[:, 0] - r, c[:, 0] + r, s[:, 0])
    sin_a = np.clip((a * s[:, 0] - c[:, 0]) / r, -1.0, 1.0)
    sin_b = np.clip((b * s[:, 0] - c[:, 0]) / r, -1.0, 1.0)
    ta, tb = np.arcsin(sin_a), np.arcsin(sin_b)
    th = ta[:, None] + (tb - ta)[:, None] * np.linspace(0.0, 1.0, n)[None, :]
    u = (c[:, 0:1] + r[:, None] * np.sin(th)) / s[:, 0:1]
    u[:, 0], u[:, -1] = a, b
    rho = np.maximum(r[:, None] * np.cos(th), 1e-300)
    rep = lambda v: np.repeat(v, n)  # noqa: E731
    up_in, lo_in = _disc_bounds(
        rep(c[:, 1]), rep(c[:, 2]), rho.reshape(-1), rep(s[:, 1]), rep(s[:, 2]), n
    )
    psi_hi, psi_lo = up_in.reshape(M, n), lo_in.reshape(M, n)
    at_end = np.zeros((M, n), dtype=bool)
    at_end[:, 0] = sin_a <= -1.0
    at_end[:, -1] = sin_b >= 1.0
    psi_hi = np.where(at_end, -np.inf, psi_hi)
    psi_lo = np.where(at_end, -np.inf, psi_lo)
    up, low = _envelope(u, psi_hi, psi_lo)
    up = np.logaddexp(up, tail)
    mass = _log_diff_ndtr((c[:, 0] - r) / s[:, 0], (c[:, 0] + r) / s[:, 0])
    up = np.where(empty, mass, np.minimum(up, mass))
    return up, np.where(empty, -np.inf, low)


# ---------------------------------------------------------------------------------------------
# polygons: Owen's T
# ---------------------------------------------------------------------------------------------
def _polygon_probability(vx, vy):
    """P(u ∈ polygon) (...,) for u ~ N(0, I₂) and convex polygons with vertices (..., K).

    Vertices in counter-clockwise order; repeated vertices (zero-length edges) are allowed.
    Exact up to rounding (see the module docstring).
    """
    bx, by = np.roll(vx, -1, axis=-1), np.roll(vy, -1, axis=-1)
    ex, ey = bx - vx, by - vy
    length = np.hypot(ex, ey)
    ok = length > 0
    safe = np.where(ok, length, 1.0)
    ex, ey = ex / safe, ey / safe
    h = ey * vx - ex * vy  # signed distance to the edge's line, > 0 with the origin inside
    ta = ex * vx + ey * vy
    tb = ex * bx + ey * by
    inside = np.all(~ok | (h >= 0), axis=-1)
    habs = np.maximum(np.abs(h[ok]), 1e-300)
    with np.errstate(over="ignore"):
        dt = owens_t(habs, tb[ok] / habs) - owens_t(habs, ta[ok] / habs)
    terms = np.zeros(h.shape)
    terms[ok] = np.where(h[ok] >= 0, dt, -dt)
    return np.clip(inside - np.sum(terms, axis=-1), 0.0, 1.0)


def polygon_probability(vx, vy):
    """``P(u ∈ polygon)`` (...,) for ``u ~ N(0, I₂)`` and convex polygons with vertices
    ``vx``, ``vy`` (..., K) in counter-clockwise order, exact up to rounding (Owen's T per
    edge; the module docstring)."""
    return _polygon_probability(np.asarray(vx, dtype=float), np.asarray(vy, dtype=float))


def _ccw(px, py, valid):
    """Sort polygon points (..., K) counter-clockwise about their centroid; invalid points are
    replaced by a valid one (they become zero-length edges)."""
    count = np.maximum(np.sum(valid, axis=-1, keepdims=True), 1)
    cx = np.sum(np.where(valid, px, 0.0), axis=-1, keepdims=True) / count
    cy = np.sum(np.where(valid, py, 0.0), axis=-1, keepdims=True) / count
    first = np.argmax(valid, axis=-1)[..., None]
    px = np.where(valid, px, np.take_along_axis(px, first, axis=-1))
    py = np.where(valid, py, np.take_along_axis(py, first, axis=-1))
    order = np.argsort(np.arctan2(py - cy, px - cx), axis=-1)
    return np.take_along_axis(px, order, axis=-1), np.take_along_axis(py, order, axis=-1)


# the 12 edges of a parallelepiped: direction axis and the signs of the start vertex
_EDGE_AXIS = []
_EDGE_START = []
for _axis in range(3):
    for _signs in itertools.product((-1.0, 1.0), repeat=2):
        _start = np.insert(np.array(_signs), _axis, -1.0)
        _EDGE_AXIS.append(_axis)
        _EDGE_START.append(_start)
_EDGE_AXIS = np.array(_EDGE_AXIS)
_EDGE_START = np.array(_EDGE_START)  # (12, 3)


def _slice_probability(C, E, zeta):
    """Exact P (M, n) of the slices {u: u_3 = ζ} of parallelepipeds under N(0, I₂) in (u_1, u_2).

    ``C`` (M, 3) centres, ``E`` (M, 3, 3) half-edge vectors as columns, ``zeta`` (M, n).
    """
    start = C[:, None, :] + np.einsum("mij,kj->mki", E, _EDGE_START)  # (M, 12, 3)
    direc = 2.0 * np.transpose(E[:, :, _EDGE_AXIS], (0, 2, 1))  # (M, 12, 3)
    dz = direc[:, None, :, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (zeta[:, :, None] - start[:, None, :, 2]) / dz  # (M, n, 12)
    valid = (dz != 0) & (t >= 0) & (t <= 1)
    t = np.where(valid, t, 0.0)
    px = start[:, None, :, 0] + t * direc[:, None, :, 0]
    py = start[:, None, :, 1] + t * direc[:, None, :, 1]
    px, py = _ccw(px, py, valid)
    prob = _polygon_probability(px, py)
    return np.where(np.sum(valid, axis=-1) >= 3, prob, 0.0)


def _box3_bounds(C, E, n):
    """Log bounds (M,) of P(u ∈ parallelepiped) for u ~ N(0, I₃), sliced along u_3 (n nodes)."""
    ext = np.sum(np.abs(E[:, 2, :]), axis=-1)
    lo, hi = C[:, 2] - ext, C[:, 2] + ext
    a, b, empty, tail = _window(lo, hi, np.ones_like(lo))
    u = a[:, None] + (b - a)[:, None] * _graded(n)[None, :]
    prob = _slice_probability(C, E, u)
    with np.errstate(divide="ignore"):
        psi_hi = np.log(prob + POLYGON_ABS_SLACK)
        psi_lo = np.log(np.maximum(prob - POLYGON_ABS_SLACK, 0.0))
    at_end = np.zeros(u.shape, dtype=bool)
    at_end[:, 0] = a <= lo
    at_end[:, -1] = b >= hi
    psi_hi = np.where(at_end, -np.inf, psi_hi)
    psi_lo = np.where(at_end, -np.inf, psi_lo)
    up, low = _envelope(u, psi_hi, psi_lo)
    up = np.logaddexp(up, tail)
    mass = _log_diff_ndtr(lo, hi)
    up = np.where(empty, mass, np.minimum(up, mass))
    return up, np.where(empty, -np.inf, low)


# ---------------------------------------------------------------------------------------------
# inputs, tails and the public functions
# ---------------------------------------------------------------------------------------------
def _inputs(means, sigma):
    means = np.asarray(means, dtype=float)
    if means.ndim == 1:
        means = means[None]
    if means.ndim != 2 or means.shape[1] not in (2, 3):
        raise LQGObsError(f"means must have shape (N, 2) or (N, 3), got {means.shape}")
    N, d = means.shape
    sigma = np.asarray(sigma, dtype=float)
    if sigma.shape == (d, d):
        sigma = sigma[None]
    elif sigma.shape != (N, d, d):
        raise LQGObsError(f"sigma must have shape ({d}, {d}) or ({N}, {d}, {d}), got {sigma.shape}")
    if not (np.all(np.isfinite(means)) and np.all(np.isfinite(sigma))):
        raise LQGObsError("means and sigma must be finite")
    sigma = 0.5 * (sigma + np.swapaxes(sigma, 1, 2))
    lam, V = np.linalg.eigh(sigma)
    if np.any(lam <= 0):
        raise LQGObsError("sigma must be positive definite")
    return means, sigma, lam, V


def _halfspace_tail(diff, dist, sigma):
    """Φ(−d_E/σ_n) (N,): ``diff`` (N, d) points from the primitive towards the mean along the
    normal of its supporting half-space, ``dist`` (N,) the Euclidean distance d_E."""
    with np.errstate(invalid="ignore", divide="ignore"):
        normal = diff / np.linalg.norm(diff, axis=1, keepdims=True)
        var = np.einsum(
            "na,nab,nb->n",
            normal,
            np.broadcast_to(sigma, (diff.shape[0],) + sigma.shape[1:]),
            normal,
        )
        tail = ndtr(-dist / np.sqrt(var))
    return np.where(dist > 0, tail, 1.0)


def mahalanobis_tail(primitive, means, sigma) -> np.ndarray:
    """Φ(−D) (N,): the half-space bound through the Mahalanobis-nearest point of ``primitive``
    (the tightest half-space containing it), D the Mahalanobis distance from ``means`` (N, d)
    m under ``Σ⁻¹``, ``sigma`` (N, d, d) or (1, d, d) m²; 1 where the mean is inside (no
    half-space through the mean bounds P there)."""
    N, d = means.shape
    W = np.linalg.inv(np.broadcast_to(sigma, (N, d, d)))
    W = 0.5 * (W + np.swapaxes(W, 1, 2))
    if isinstance(primitive, Box):
        dist = primitive.mahalanobis_distance(means[:, None, :], W)[:, 0]
    else:
        dist = primitive.mahalanobis_distance(means[:, None, :], np.linalg.eigh(W))[:, 0]
    return np.where(dist > 0, ndtr(-dist), 1.0)


def _cap(tail, cap, make, means, sigma):
    """The early-out bound (N,): the Euclidean-normal ``tail`` and ``cap`` (N,), a caller's
    upper bound of the probability, or when None the Mahalanobis half-space bound of the
    primitive ``make()``."""
    if cap is None:
        cap = mahalanobis_tail(make(), means, sigma)
    return np.minimum(tail, np.broadcast_to(np.asarray(cap, dtype=float), tail.shape))


def _finish(result, tail, todo, log_up):
    result[todo] = np.minimum(np.exp(log_up) * (1.0 + ROUNDING_RTOL), tail[todo])
    return np.minimum(result, 1.0)


def _per_mean(lam, V, N):
    return np.broadcast_to(lam, (N, lam.shape[1])), np.broadcast_to(V, (N,) + V.shape[1:])


def ball_probability(means, sigma, center, radius, *, cap=None) -> np.ndarray:
    """Upper bound (N,) of ``P(‖q − center‖ ≤ radius)`` for ``q ~ N(means[i], Σ_i)``.

    ``means`` (N, d) in m, d = 2 or 3; ``sigma`` (N, d, d) or a shared (d, d) in m²;
    ``center`` (d,) m; ``radius`` m. 2-D: certified within ``max(RTOL · P, ATOL)`` of the
    exact value; 3-D: see the cap in the module docstring. ``cap`` (N,): upper bounds of the
    probability the caller already has (such as Φ(−D)); None computes the Mahalanobis
    half-space bound. The result never exceeds it.
    """
    means, sigma, lam, V = _inputs(means, sigma)
    N, d = means.shape
    center = np.asarray(center, dtype=float).reshape(d)
    radius = float(radius)
    diff = means - center
    norm = np.linalg.norm(diff, axis=1)
    tail = _halfspace_tail(diff, norm - radius, sigma)
    make = lambda: (Disc if d == 2 else Sphere)(center, radius)  # noqa: E731
    tail = _cap(tail, cap, make, means, sigma)
    result = tail.copy()
    todo = tail > TAIL_CUTOFF
    if not todo.any():
        return np.minimum(result, 1.0)
    lam, V = _per_mean(lam, V, N)
    lam, V = lam[todo], V[todo]
    c = np.einsum("mab,ma->mb", V, -diff[todo])  # centre relative to the mean, eigenframe
    s = np.sqrt(lam)
    order = _order_axes(c, s)
    c = np.take_along_axis(c, order, axis=1)
    s = np.take_along_axis(s, order, axis=1)
    r = np.full(c.shape[0], radius)
    if d == 2:
        log_up, _ = _adaptive(
            _disc_bounds, (c[:, 0], c[:, 1], r, s[:, 0], s[:, 1]), CELLS_START, CELLS_MAX
        )
    else:
        log_up, _ = _adaptive(_sphere_bounds, (c, r, s), SPHERE_CELLS_START, SPHERE_CELLS_MAX)
    return _finish(result, tail, todo, log_up)


def _box_whitened(lam, V, R, half, c_rel):
    """Whitened centre (M, d) and half-edge columns (M, d, d) of the box (mean at the origin)."""
    W = np.swapaxes(V, 1, 2) / np.sqrt(lam)[:, :, None]  # Λ^{-½} Vᵀ
    C = np.einsum("mab,mb->ma", W, c_rel)
    E = np.einsum("mab,bc->mac", W, R * half[None, :])
    return C, E


def box_probability(means, sigma, center, half_size, rotation, *, cap=None) -> np.ndarray:
    """Upper bound (N,) of ``P(q ∈ box)`` for ``q ~ N(means[i], Σ_i)`` and an oriented box.

    ``means`` (N, d) m; ``sigma`` (N, d, d) or (d, d) m²; ``center`` (d,) m; ``half_size`` (d,)
    m; ``rotation`` (d, d) from the box frame to the world (columns are the box axes);
    ``cap`` as in ``ball_probability``.
    """
    means, sigma, lam, V = _inputs(means, sigma)
    N, d = means.shape
    center = np.asarray(center, dtype=float).reshape(d)
    half = np.asarray(half_size, dtype=float).reshape(d)
    R = np.asarray(rotation, dtype=float).reshape(d, d)
    local = (means - center) @ R
    nearest = np.clip(local, -half, half)
    diff = (local - nearest) @ R.T
    tail = _halfspace_tail(diff, np.linalg.norm(diff, axis=1), sigma)
    tail = _cap(tail, cap, lambda: Box(center, 2.0 * half, rotation=R), means, sigma)
    result = tail.copy()
    todo = tail > TAIL_CUTOFF
    if not todo.any():
        return np.minimum(result, 1.0)
    idx = np.flatnonzero(todo)
    sig_box = np.einsum("ab,mbc,cd->mad", R.T, np.broadcast_to(sigma, (N, d, d))[idx], R)
    var = np.einsum("maa->ma", sig_box)
    off = sig_box - var[:, :, None] * np.eye(d)
    diagonal = np.all(np.abs(off) <= 1e-14 * np.sqrt(var[:, :, None] * var[:, None, :]), (1, 2))
    out = np.empty(idx.size)
    if diagonal.any():  # product of Φ differences in the box frame: exact
        q = local[idx[diagonal]]
        s = np.sqrt(var[diagonal])
        out[diagonal] = np.exp(np.sum(_log_diff_ndtr((-half - q) / s, (half - q) / s), axis=1)) * (
            1.0 + ROUNDING_RTOL
        )
    gen = ~diagonal
    if gen.any():
        lam_m, V_m = _per_mean(lam, V, N)
        sel = idx[gen]
        C, E = _box_whitened(lam_m[sel], V_m[sel], R, half, center - means[sel])
        if d == 2:
            sx = np.array([-1.0, 1.0, 1.0, -1.0])
            sy = np.array([-1.0, -1.0, 1.0, 1.0])
            vx = C[:, 0:1] + E[:, 0, 0:1] * sx + E[:, 0, 1:2] * sy
            vy = C[:, 1:2] + E[:, 1, 0:1] * sx + E[:, 1, 1:2] * sy
            flip = (E[:, 0, 0] * E[:, 1, 1] - E[:, 0, 1] * E[:, 1, 0]) < 0
            vx = np.where(flip[:, None], vx[:, ::-1], vx)
            vy = np.where(flip[:, None], vy[:, ::-1], vy)
            out[gen] = _polygon_probability(vx, vy) + POLYGON_ABS_SLACK
        else:
            C, E = _slicing_frame(C, E)
            log_up, _ = _adaptive(_box3_bounds, (C, E), CELLS_START, CELLS_MAX)
            out[gen] = np.exp(log_up) * (1.0 + ROUNDING_RTOL)
    result[idx] = np.minimum(out, tail[idx])
    return np.minimum(result, 1.0)


def _slicing_frame(C, E):
    """Rotate whitened boxes so axis 2 runs along an edge lying in the face nearest the origin.

    ``C`` (M, 3), ``E`` (M, 3, 3) → the same in the new orthonormal frame (still N(0, I)).
    """
    normals = np.stack(
        [np.cross(E[:, :, (k + 1) % 3], E[:, :, (k + 2) % 3]) for k in range(3)], axis=1
    )  # (M, 3 faces, 3)
    normals /= np.linalg.norm(normals, axis=2, keepdims=True)
    reach = np.abs(np.einsum("mka,mak->mk", normals, E))  # the face's offset from the centre
    excess = np.abs(np.einsum("mka,ma->mk", normals, C)) - reach
    k = np.argmax(excess, axis=1)
    rows = np.arange(C.shape[0])
    n_hat = normals[rows, k]
    j1, j2 = (k + 1) % 3, (k + 2) % 3
    e_j1, e_j2 = E[rows, :, j1], E[rows, :, j2]
    longer = np.linalg.norm(e_j1, axis=1) >= np.linalg.norm(e_j2, axis=1)
    axis = np.where(longer[:, None], e_j1, e_j2)
    e3 = axis / np.linalg.norm(axis, axis=1, keepdims=True)
    e1 = n_hat - np.sum(n_hat * e3, axis=1, keepdims=True) * e3
    e1 /= np.linalg.norm(e1, axis=1, keepdims=True)
    e2 = np.cross(e3, e1)
    F = np.stack([e1, e2, e3], axis=1)  # rows: the new axes
    return np.einsum("mab,mb->ma", F, C), np.einsum("mab,mbc->mac", F, E)


def primitive_probability(primitive, means, sigma, *, cap=None) -> np.ndarray:
    """Upper bound (N,) of ``P(q ∈ primitive)`` for a ``Ball`` or ``Box`` (see above); ``cap``
    as in ``ball_probability``."""
    if isinstance(primitive, Ball):
        return ball_probability(means, sigma, primitive.center, primitive.radius, cap=cap)
    if isinstance(primitive, Box):
        return box_probability(
            means, sigma, primitive.center, primitive.half_size, primitive.rotation, cap=cap
        )
    raise LQGObsError(f"primitive must be a Ball or a Box, got {primitive!r}")
