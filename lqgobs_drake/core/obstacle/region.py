"""The prediction-region obstacle (docs/method.md, "Limits and the trusted region"): which
targets make the robot leave its input bounds or its trusted state region with probability
above p at some instant of the prediction.

Rows of the augmented state ``y = (x, x̂)`` (linear coordinates, ``core.prediction``):

* input rows ``[0, −L]`` with feedforward ``E`` and offset ``ū``: the commanded input
  ``u(t) = ū − L x̂(t) + E c``;
* state rows ``[S, 0]`` with offset ``S x̄`` and no feedforward: ``S x(t)`` of the true state
  in the model's own coordinates (``x = x_lin + x̄``).

Each row ``r`` is Gaussian along the predicted closed loop, ``r(t) ~ N(RF(t) x̂ + RG(t) c +
r0, σ_r(t)²)``, with ``RF = C F [I; I]`` and ``RG = C G + E_r``: the tables are those of the
configuration, for other rows, on sub-steps of ``h = Δ / refine`` from the same one-step
transition. Each row has a lower and an upper bound (``±inf``: that side is not tested).

Membership (the Boole sum). At an instant the event "some bound is violated" is the union of
the one-sided events ``r > upper`` and ``r < lower``, each the tail of a one-dimensional
Gaussian; its probability is at most the sum of the tails. A target is inside the region
obstacle iff at some covered instant that sum exceeds p. Outside it, at every covered instant
the input is within its bounds and the state within its region with probability ≥ 1 − p.

Between tabulated times. On sub-step k the mean of each row stays within ``w_r e_k`` of the
chord between its end points (``prediction.BetweenSamples`` for the rows scaled by ``1/w_r``,
so that one Euclidean chord bound serves rows of different units), and ``σ_r(t)² ≤ v_{k,r}``
(``variance_envelope``). A chord takes its extremes at its end points, so on the whole
sub-step the mean of row r lies in ``[min(ends) − w_r e_k, max(ends) + w_r e_k]``: testing the
upper side with the top of that interval and the lower side with its bottom, with ``σ_r² =
v_{k,r}``, bounds every instant of ``[0, T]``. The ∞ entry is tested as a point.

Speed. Per cycle x̂ is fixed, so the x̂ part of every mean is computed once. The tails are
screened with two thresholds on the standardised margins ``z``: some ``z < Φ⁻¹(1 − p)`` puts
a target inside at once (one tail alone exceeds p); every ``z ≥ Φ⁻¹(1 − p / s)`` (s the
number of finite sides) leaves that instant outside (each tail ≤ p / s). Only the entries
left undecided get their tails computed. The decisions are those of the full sum.

Shared parts. The cells of one flow (the quadrotor's, relinearised per position: each cell
has its own filter gain, covariance and frame update) share what depends on the flow, the
rows and the grid alone (``FlowParts``): the flow's steps and bounds, the envelope's series
and the maps from a step's covariance to its sub-instants' (``CovarianceMaps``), and the
means. The estimation error's mean is 0, so the means stay on x = x̂, where a frame's update
acts as the identity: they are predicted with the flow's own step, once, whenever a cell's
step acts there as the flow's does (``same_mean_step``). A cell computes its covariances.
"""

from __future__ import annotations

import dataclasses
import functools
import threading
from dataclasses import dataclass

import numpy as np
from pydrake.math import RealContinuousLyapunovEquation, RealDiscreteLyapunovEquation
from scipy.special import ndtr, ndtri

from ...errors import LQGObsError, ModelError
from ..kernels.region_kernel import region_contains, region_furthest_free, tail_table
from ..model.limits import Limits
from ..model.linear import ClosedLoop
from ..model.prediction import (
    FlowBounds,
    PredictionTables,
    chord_terms,
    discrete_step,
    drift_bound,
    flow_bounds,
)
from .obstacle import validate_probability

__all__ = [
    "DEFAULT_REFINE",
    "BETWEEN_SUBSTEPS_FINE",
    "CovarianceMaps",
    "FlowParts",
    "LimitedObstacle",
    "RegionObstacle",
    "RegionRows",
    "RowMeans",
    "RowTables",
    "UnionSearch",
    "affine_rows",
    "block_means",
    "covariance_maps",
    "envelope_from_forms",
    "envelope_series",
    "fine_states",
    "flow_parts",
    "flow_steps",
    "mean_steady",
    "region_rows",
    "row_means",
    "row_tables",
    "region_obstacle",
    "same_mean_step",
    "same_step",
    "scaled_flow_bounds",
    "split_risk",
    "step_covariances",
    "sub_steps",
    "symmetric_input_limits",
    "variance_envelope",
]

#: Relative margin on the rate terms, as the configuration's between-samples bounds take.
BOUND_RTOL = 1e-9
#: Relative tolerance under which the flow's one-step matrices equal the tables' (no jump).
SAME_STEP_RTOL = 1e-10
#: Sub-steps of the flow per configuration step on which the rows are tabulated and bounded.
DEFAULT_REFINE = 8
#: Sub-sub-steps of each of those over which the covariance envelope is built.
BETWEEN_SUBSTEPS_FINE = 2
#: Standard deviations below this (row units) count as this in the tail probabilities.
SD_FLOOR = 1e-150
#: Targets tested per chunk when searching from the end for the furthest free one.
CHUNK = 8
#: Relative allowance on the upper value of a time's Boole sum in
#: ``RegionObstacle.coarse_max_risk`` (its summed tails' round-off).
MAX_RISK_RTOL = 1e-9
#: Targets of the first full chunk of ``LimitedObstacle.search`` (after the region's furthest
#: free target alone), doubling from there.
UNION_CHUNK = 24
#: Sub-steps per block of the block screen (``RegionBlocks``).
BLOCK = 16
#: Multiply-adds of one product in ``CovarianceMaps.apply`` at most (its columns are cut in
#: blocks this small): a product this small runs on the calling thread, so the per-cell work
#: does not wait for other threads on a loaded machine.
SMALL_PRODUCT = 2**18
#: Relative allowance for rounding in the compiled block screen's regrouped sums (the x̂ and
#: target parts of the block centres summed apart): far above the sums' rounding error, far
#: below any margin that matters.
ROUND_SLACK = 1e-12


def affine_rows(F_rows, G_rows, x_hat, targets) -> np.ndarray:
    """``F_rows[j] x̂ + G_rows[j] c`` (J, k, r) for F_rows (J, r, n), G_rows (J, r, d)."""
    J, r, d = G_rows.shape
    out = (G_rows.reshape(J * r, d) @ targets.T).reshape(J, r, -1).transpose(0, 2, 1)
    return out + (F_rows @ x_hat)[:, None, :]


def same_step(a, b) -> bool:
    """Whether two steps (F, G, ·) have the same F and G (to ``SAME_STEP_RTOL`` of their
    largest entries): the frame's update J changes both where it acts."""
    return all(
        np.max(np.abs(x - y)) <= SAME_STEP_RTOL * max(1.0, float(np.max(np.abs(x))))
        for x, y in zip(a[:2], b[:2], strict=True)
    )


def sub_steps(flow_h, refine: int) -> tuple:
    """``(F_h^s, g_s, Q_s)`` for s = 0 … refine − 1, shapes (refine, 2n, 2n), (refine, 2n, d),
    (refine, 2n, 2n): s sub-steps of the flow's ``flow_h = (F_h, G_h, Q_h)``, with ``g_s =
    Σ_{i<s} F_h^i G_h`` and ``Q_s = Σ_{i<s} F_h^i Q_h F_h^iᵀ``."""
    F_h, G_h, Q_h = flow_h
    n2, d = G_h.shape
    Fs = np.empty((refine, n2, n2))
    gs = np.empty((refine, n2, d))
    Qs = np.empty((refine, n2, n2))
    Fs[0], gs[0], Qs[0] = np.eye(n2), np.zeros((n2, d)), np.zeros((n2, n2))
    for i in range(1, refine):
        Fs[i], gs[i] = F_h @ Fs[i - 1], F_h @ gs[i - 1] + G_h
        Qs[i] = F_h @ Qs[i - 1] @ F_h.T + Q_h
    return Fs, gs, Qs


def step_covariances(step, Y0, num_steps: int) -> np.ndarray:
    """``Y_j`` (N + 1, 2n, 2n): the covariance of y at the steps' starts ``t_j`` under the
    tables' ``step = (F, G, Q)``, ``Y_{j+1} = F Y_j Fᵀ + Q`` from ``Y0``."""
    F, _, Q = step
    Y = np.empty((num_steps + 1, *F.shape))
    Y[0] = np.asarray(Y0, dtype=float)
    for j in range(num_steps):
        Y[j + 1] = F @ Y[j] @ F.T + Q
    return Y


@dataclass(frozen=True, eq=False)
class CovarianceMaps:
    """Linear maps from the covariance ``Y_j`` of y at a step's start to what the region needs
    of the covariance ``Y_{j,s} = F_h^s Y_j F_h^sᵀ + Q_s`` at its sub-instants s < refine,
    without forming ``Y_{j,s}``: on the upper triangle of ``Y_j`` (``upper``, P = n₂(n₂ + 1)/2
    entries) the ``weights`` and ``offset`` (refine, M) (the ``Q_s`` part) give per sub-step
    the M values ``(C Y Cᵀ)_{ab}`` (a ≤ b, the rows' covariance, ``pairs``), then, with
    ``num_terms`` T > 0, ``u_i Y u_iᵀ`` for the rows u_i of the series terms
    (``envelope_series``' U) and ``tr Y``. ``weights`` (B, P, w): the (P, refine · M) map cut
    in B blocks of w columns (zero-padded; ``SMALL_PRODUCT``). Functions of the flow's
    sub-step and the rows alone."""

    upper: tuple
    pairs: tuple
    weights: np.ndarray
    offset: np.ndarray
    num_terms: int

    def apply(self, Y: np.ndarray) -> tuple:
        """For the step starts' covariances ``Y`` (N, 2n, 2n): the rows' covariance (K, r, r)
        (K = N · refine sub-instants, row units²), and with terms the quadratic forms (K, T) and
        the traces (K,), else None and None."""
        N = Y.shape[0]
        refine, M = self.offset.shape
        packed = np.ascontiguousarray(Y[:, self.upper[0], self.upper[1]])  # (N, P)
        vals = np.matmul(packed, self.weights)  # (B, N, w): one small product per block
        vals = vals.transpose(1, 0, 2).reshape(N, -1)[:, : refine * M].reshape(N, refine, M)
        vals = (vals + self.offset[None]).reshape(N * refine, M)
        a, b = self.pairs
        r = int(a.max()) + 1
        sigma = np.empty((N * refine, r, r))
        sigma[:, a, b] = vals[:, : a.size]
        sigma[:, b, a] = vals[:, : a.size]
        if not self.num_terms:
            return sigma, None, None
        quad = vals[:, a.size : a.size + self.num_terms]
        return sigma, quad, vals[:, -1]


def covariance_maps(flow_h, refine: int, C_rows, terms=None, *, num_steps: int = 1):
    """``CovarianceMaps`` of the rows ``C_rows`` (r, 2n) and the series rows ``terms`` (T, 2n)
    (None: the rows' covariance alone) over ``refine`` sub-steps of the flow's ``flow_h``, for
    ``num_steps`` N step starts at a time (it sets the blocks' width)."""
    Fs, _, Qs = sub_steps(flow_h, int(refine))
    C = np.asarray(C_rows, dtype=float)
    r, n2 = C.shape
    a, b = np.triu_indices(r)
    iu, ju = np.triu_indices(n2)
    CF = C @ Fs  # (refine, r, 2n)
    # Per sub-step, the quadratic forms' matrices W with value Σ_pq W_pq Y_pq, M of them.
    parts = [CF[:, a, :, None] * CF[:, b, None, :]]  # (refine, r(r+1)/2, 2n, 2n)
    offs = [(C @ Qs @ C.T)[:, a, b]]
    if terms is not None:
        U = np.asarray(terms, dtype=float)
        UF = U @ Fs  # (refine, T, 2n)
        parts.append(UF[:, :, :, None] * UF[:, :, None, :])
        parts.append((np.swapaxes(Fs, 1, 2) @ Fs)[:, None])  # tr(F Y Fᵀ) = Σ (FᵀF)_pq Y_pq
        offs.append(np.einsum("ip,spq,iq->si", U, Qs, U))
        offs.append(np.einsum("spp->s", Qs)[:, None])
    W = np.concatenate(parts, axis=1)
    # A symmetric Y from its upper triangle: W_pq + W_qp off the diagonal, W_pp on it.
    packed = (W + np.swapaxes(W, 2, 3))[:, :, iu, ju]
    packed[:, :, iu == ju] *= 0.5
    cols = packed.shape[0] * packed.shape[1]
    flat = packed.transpose(2, 0, 1).reshape(iu.size, cols)
    width = max(1, SMALL_PRODUCT // (max(1, int(num_steps)) * iu.size))
    blocks = -(-cols // width)
    padded = np.zeros((iu.size, blocks * width))
    padded[:, :cols] = flat
    weights = np.ascontiguousarray(padded.reshape(iu.size, blocks, width).transpose(1, 0, 2))
    return CovarianceMaps(
        upper=(iu, ju), pairs=(a, b), weights=weights, offset=np.concatenate(offs, axis=1),
        num_terms=0 if terms is None else int(np.shape(terms)[0]),
    )  # fmt: skip


def fine_states(step, flow_h, Y0, num_steps: int, refine: int, *, basis=None, gain=True):
    """The augmented state at every sub-instant ``s_k``, k = 0 … N · refine: ``Phi`` (K + 1,
    2n, b) and ``Gam`` (K + 1, 2n, d) with ``ŷ(s_k) = Phi[k] z + Gam[k] c`` for ``ŷ(0) = basis
    z`` (``basis`` (2n, b); None: the identity, b = 2n), and its covariance ``Ys`` (K + 1, 2n,
    2n) from ``Y0`` (None: not computed, ``Ys`` None); ``gain`` False: ``Gam`` not computed
    (None). Within a step the flow's sub-step
    ``flow_h``; at each step's end the tables' exact ``step`` (with the frame's update) from the
    step's start: ``s_{j r + s}`` is s sub-steps of the flow from the step's start ``t_j``, so
    with ``F_h^s``, ``g_s = Σ_{i<s} F_h^i G_h`` and ``Q_s = Σ_{i<s} F_h^i Q_h F_h^iᵀ`` every
    sub-instant follows from the N step starts by one product per sub-step s."""
    F, G, _ = step
    n2, d = G.shape
    X = np.eye(n2) if basis is None else np.asarray(basis, dtype=float)
    b = X.shape[1]
    K = num_steps * refine
    # The steps' starts: F^j X, Γ_j, Y_j (N + 1 of them).
    P0 = np.empty((num_steps + 1, n2, b))
    P0[0] = X
    for j in range(num_steps):
        P0[j + 1] = F @ P0[j]
    Fs, gs, Qs = sub_steps(flow_h, refine)
    by_sub = (num_steps, refine)  # the first K entries as (step, sub-step)
    Phi = np.empty((K + 1, n2, b))
    Phi_v = Phi[:K].reshape(*by_sub, n2, b)
    for i in range(refine):  # one batched product per sub-step over the step starts
        Phi_v[:, i] = Fs[i] @ P0[:num_steps]
    Phi[K] = P0[num_steps]
    Gam = None
    if gain:
        g0 = np.empty((num_steps + 1, n2, d))
        g0[0] = np.zeros((n2, d))
        for j in range(num_steps):
            g0[j + 1] = F @ g0[j] + G
        Gam = np.empty((K + 1, n2, d))
        Gam_v = Gam[:K].reshape(*by_sub, n2, d)
        for i in range(refine):
            Gam_v[:, i] = Fs[i] @ g0[:num_steps] + gs[i]
        Gam[K] = g0[num_steps]
    if Y0 is None:
        return Phi, Gam, None
    Y = step_covariances(step, Y0, num_steps)
    Ys = np.empty((K + 1, n2, n2))
    Ys_v = Ys[:K].reshape(*by_sub, n2, n2)
    for i in range(refine):
        Ys_v[:, i] = Fs[i] @ Y[:num_steps] @ Fs[i].T + Qs[i]
    Ys[K] = Y[num_steps]
    return Phi, Gam, Ys


def envelope_series(flow, C_rows, h: float, Q_h=None) -> tuple:
    """What ``variance_envelope`` needs of the flow ``(Ã, B̃, M̃)`` and rows ``C_rows`` (r, 2n)
    alone: ``(U, tail, q)``, ``U`` ((L + 1) r, 2n) the series terms ``U_l = C (Ã h)^l / l!``,
    l = 0 … L, stacked, ``tail`` the bound of the series' rest per unit ``‖Z‖``, ``q`` (r,) the
    diagonal of ``C Q_h Cᵀ`` (row units²; ``Q_h`` the flow's noise over h, computed when None).
    """
    A = np.asarray(flow[0], dtype=float)
    C_rows = np.asarray(C_rows, dtype=float)
    arg = float(np.linalg.norm(A, 2)) * h
    last = max(10, int(np.ceil(2.0 * arg)) + 2)
    terms, term = [C_rows], C_rows
    for k in range(1, last + 1):
        term = term @ (A * h) / k
        terms.append(term)
    x = arg / (last + 1)
    tail_rows = float(np.linalg.norm(term, 2)) * x / (1.0 - x)
    if Q_h is None:
        Q_h = discrete_step(*flow, h)[2]
    q = np.einsum("ia,ab,ib->i", C_rows, Q_h, C_rows)
    return np.concatenate(terms), tail_rows, q


def variance_envelope(flow, C_rows, Ys, h: float, Q_h=None, *, series=None) -> np.ndarray:
    """Per-row bounds ``diag(v)`` (K, r, r) with ``v_i ≥ σ_i(s_k + τ)²`` for every ``τ ∈ [0,
    h]`` (row units²), from the covariance ``Ys`` (K, 2n, 2n) of y at ``s_k``.

    ``σ_i² = ‖c_i e^{Ãτ} Z‖² + q_i(τ)`` with ``Z Zᵀ = Y_k`` and ``q(τ) = C Q(τ) Cᵀ`` ``⪯
    q(h)``; ``‖c_i e^{Ãτ} Z‖ ≤ ‖c_i Z‖ + Σ_{l≥1} ‖c_i Ã^l Z‖ h^l / l!``, the series cut where
    ``x = ‖Ã‖ h / (l + 1) ≤ ½`` and its tail bounded by ``‖Z‖ ‖U_L‖ x / (1 − x)`` (``U_l =
    C (Ã h)^l / l!``). ``‖u Z‖ = (u Y_k uᵀ)^½`` needs no factor of Y_k, and ``‖Z‖ ≤ (tr
    Y_k)^½``. ``Q_h``: the flow's noise over h (computed when None). ``series``:
    ``envelope_series(flow, C_rows, h, Q_h)`` computed beforehand (the same numbers; cells of
    one flow share it). Only the diagonal is used (the rows are tested one by one); it is far
    tighter than a Loewner envelope through ``‖Y_k‖`` when the rows see fast states."""
    U, tail_rows, q = envelope_series(flow, C_rows, h, Q_h) if series is None else series
    # ‖u Z‖² = u Y_k uᵀ for every term's every row at once: (K, (L + 1) r).
    quad = np.einsum("kia,ia->ki", U @ Ys, U)
    return envelope_from_forms(quad, np.einsum("kaa->k", Ys), tail_rows, q)


def envelope_from_forms(quad, trace, tail_rows: float, q) -> np.ndarray:
    """``variance_envelope`` from the quadratic forms ``quad`` (K, (L + 1) r) of its series
    rows (``envelope_series``' U, in order) with the covariances, their traces (K,), the
    series' tail factor and ``q`` (r,): diag(v) (K, r, r), row units²."""
    r = q.shape[0]
    K = quad.shape[0]
    root = np.sqrt(np.maximum(quad, 0.0)).reshape(K, -1, r).sum(axis=1)
    norm_Z = np.sqrt(np.maximum(trace, 0.0))
    root += (tail_rows * norm_Z)[:, None]
    var = (root**2 + q[None]) * (1 + 1e-9)
    return var[:, :, None] * np.eye(r)[None]


# -- the rows ------------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class RegionRows:
    """Bounded rows of the augmented state y = (x, x̂) (module doc), r of them.

    ``rows`` (r, 2n); ``feedforward`` (r, d): the target's direct part (E for an input row, 0
    for a state row); ``offset`` (r,): the row's value at the linearisation (ū, or S x̄);
    ``lower``, ``upper`` (r,): its bounds (row units; ±inf: no bound on that side);
    ``names`` (r,); ``scale`` (r,) > 0: the row's unit for the chord bound (its half-width,
    or the distance from the offset to its one finite bound).
    """

    rows: np.ndarray
    feedforward: np.ndarray
    offset: np.ndarray
    lower: np.ndarray
    upper: np.ndarray
    names: tuple
    scale: np.ndarray

    @property
    def size(self) -> int:
        """r, the number of rows."""
        return self.rows.shape[0]


def symmetric_input_limits(u_max, num_inputs: int, share: float) -> Limits:
    """``Limits`` of ``|u_i| ≤ u_max_i`` on the total input, no state rows, at ``share``."""
    arr = np.array(u_max, dtype=float)
    arr = np.full(num_inputs, float(arr)) if arr.ndim == 0 else arr
    return Limits(input_lower=-arr, input_upper=arr, share=share)


def region_rows(loop: ClosedLoop, limits: Limits, x_bar, u_bar) -> RegionRows:
    """The rows of ``limits`` for the loop (its ``L``, ``E``) about ``(x̄, ū)`` (n,), (m,),
    the rows with no finite bound dropped. Raises ``ModelError`` naming the bound when the
    steady state itself is not strictly inside it (no target could then be certified)."""
    if not isinstance(limits, Limits):
        raise LQGObsError(f"limits must be a Limits, got {limits!r}")
    L = np.asarray(loop.L, dtype=float)
    E = np.asarray(loop.E, dtype=float)
    m, n = L.shape
    d = E.shape[1]
    x_bar = np.zeros(n) if x_bar is None else np.asarray(x_bar, dtype=float).reshape(-1)
    u_bar = np.zeros(m) if u_bar is None else np.asarray(u_bar, dtype=float).reshape(-1)
    if limits.num_inputs != m:
        raise ModelError(f"limits have {limits.num_inputs} input bounds, the robot {m} inputs")
    S = limits.state_rows
    if limits.num_state_rows and S.shape[1] != n:
        raise ModelError(f"limits' state_rows have {S.shape[1]} columns, the state has {n}")
    rows = [np.hstack([np.zeros((m, n)), -L])]
    feed, offset = [E], [u_bar]
    lower, upper = [limits.input_lower], [limits.input_upper]
    names = list(limits.input_names)
    if limits.num_state_rows:
        rows.append(np.hstack([S, np.zeros_like(S)]))
        feed.append(np.zeros((S.shape[0], d)))
        offset.append(S @ x_bar)
        lower.append(limits.state_lower)
        upper.append(limits.state_upper)
        names += list(limits.state_names)
    rows, feed = np.vstack(rows), np.vstack(feed)
    offset, lower, upper = np.concatenate(offset), np.concatenate(lower), np.concatenate(upper)
    for i in range(rows.shape[0]):
        if not lower[i] < offset[i] < upper[i]:
            raise ModelError(
                f"limit {names[i]} [{lower[i]:g}, {upper[i]:g}] does not strictly contain the "
                f"steady state's value {offset[i]:g}: the robot cannot hold any steady state "
                "within it"
            )
    keep = np.flatnonzero(np.isfinite(lower) | np.isfinite(upper))
    lo, hi, off = lower[keep], upper[keep], offset[keep]
    both = np.isfinite(lo) & np.isfinite(hi)
    scale = np.where(both, 0.5 * (hi - lo), np.minimum(hi - off, off - lo))
    return RegionRows(
        rows=rows[keep],
        feedforward=feed[keep],
        offset=off,
        lower=lo,
        upper=hi,
        names=tuple(names[i] for i in keep),
        scale=scale,
    )


# -- the tables ----------------------------------------------------------------------------
@dataclass(frozen=True)
class RowTables:
    """The rows' prediction on a grid ``refine`` times finer than the configuration tables'
    (module doc), K = N · refine sub-steps of ``h = Δ / refine`` s.

    ``tables``: ``PredictionTables`` on the fine times ``s_k = k h`` (k = 0 … K) and ∞ for the
    rows scaled by ``1 / scale``: its ``CF`` (K + 2, r, n) is RF, ``CG`` + ``feedforward`` is
    RG, ``Sigma_q`` (K + 2, r, r) the rows' covariance (row units², not scaled); ``between``
    bounds the flow on each sub-step (its chord terms in scaled units, its ``Sigma_bar`` and
    ``initial_rows`` in row units). ``feedforward`` (r, d); ``offset`` (r,); ``scale`` (r,);
    ``refine``; ``num_times`` J the configuration tables'; ``last_rows`` (r, n): ``(C Φ(T))[:,
    :n]``, how an initial estimation error reaches the rows at T. ``initial_spread`` (K, 2n,
    n): ``Φ(s_k)[:, :n]``, how it reaches the augmented state at each sub-instant, and
    ``row_drift`` (r,): per row ``κ_i ≥ max_{τ ≤ h} ‖c_i (e^{Ãτ} − I)‖`` (row units), for a
    degraded estimate's envelope (``with_initial_covariance``); None without
    ``between_samples``. ``mean_tables``: the ``RowMeans`` these tables' means are (None: unknown);
    the region's block bounds of the cells sharing them share theirs.
    """

    tables: PredictionTables
    feedforward: np.ndarray
    offset: np.ndarray
    refine: int
    num_times: int
    last_rows: np.ndarray
    scale: np.ndarray
    initial_spread: np.ndarray | None = None
    row_drift: np.ndarray | None = None
    mean_tables: RowMeans | None = None

    @property
    def times(self) -> np.ndarray:
        """Fine times (K + 2,) in s, the last one ∞."""
        return self.tables.times

    @property
    def num_rows(self) -> int:
        """r, the number of rows."""
        return self.tables.CF.shape[1]

    @property
    def UF(self) -> np.ndarray:
        """(K + 2, r, n): the rows' mean gain on the estimate x̂ (linear coordinates)."""
        return self.tables.CF

    @functools.cached_property
    def UG(self) -> np.ndarray:
        """(K + 2, r, d): the rows' mean gain on the target c (feedforward included)."""
        return self.tables.CG + self.feedforward[None]

    @property
    def Sigma_u(self) -> np.ndarray:
        """(K + 2, r, r): the rows' covariance at the fine times (row units²)."""
        return self.tables.Sigma_q

    def means(self, x_hat: np.ndarray, targets: np.ndarray) -> np.ndarray:
        """Row means (K + 2, k, r) at the fine times for x̂ (n,) and targets (k, d)."""
        return affine_rows(self.UF, self.UG, x_hat, targets) + self.offset

    def coarse(self, values: np.ndarray) -> np.ndarray:
        """Per fine time values (K + 2, ...) → (J, ...): the largest over the sub-steps of
        each configuration step ``[t_j, t_{j+1})``, then t = T and ∞."""
        r, K = self.refine, self.times.shape[0] - 2
        steps = values[:K].reshape(K // r, r, *values.shape[1:]).max(axis=1)
        return np.concatenate([steps, values[K:]])

    def with_initial_covariance(self, P_nominal, P) -> RowTables:
        """These tables for the initial estimation-error covariance ``P`` (n, n) instead of
        ``P_nominal`` (a degraded estimate): the rows' covariance at the fine times gains
        ``r_k dP r_kᵀ`` (``dP = P − P_nominal``), and the sub-step envelope of row i gains
        ``(a_ki + e_ki)²`` with ``a_ki = ‖r_ki dP₊^½‖`` and ``e_ki = κ_i ‖Φ(s_k)[:, :n]
        dP₊^½‖_F`` (``row_drift``, ``initial_spread``), a bound of ``‖(r_i(t) − r_ki) dP₊^½‖``
        on the sub-step: row by row, so that a row of small units (a tilt) is not charged the
        drift of a row of large ones (a force)."""
        dP = np.asarray(P, dtype=float) - np.asarray(P_nominal, dtype=float)
        dP = 0.5 * (dP + dP.T)
        between = self.tables.between
        sigma = self.Sigma_u.copy()
        last = self.last_rows
        sigma[-2] += last @ dP @ last.T
        if between is None:
            return dataclasses.replace(self, tables=dataclasses.replace(self.tables, Sigma_q=sigma))
        rows = between.initial_rows  # (K, r, n), row units; the K-th from the last grid row
        sigma[:-2] += np.einsum("jan,nm,jbm->jab", rows, dP, rows)
        sigma = 0.5 * (sigma + np.swapaxes(sigma, 1, 2))
        lam, vec = np.linalg.eigh(dP)
        lam = np.maximum(lam, 0.0)
        root = vec * np.sqrt(lam)  # dP₊ = root rootᵀ
        spread = rows @ root  # (K, r, n)
        a = np.sqrt(np.einsum("jam,jam->ja", spread, spread))
        reach = self.initial_spread @ root  # (K, 2n, n): ‖·‖_F ≥ ‖Φ(s_k)[:, :n] dP₊^½‖
        e = self.row_drift[None, :] * np.sqrt(np.einsum("jab,jab->j", reach, reach))[:, None]
        extra = (a + e) ** 2 * (1 + BOUND_RTOL)
        r = self.num_rows
        sigma_bar = between.Sigma_bar + extra[:, :, None] * np.eye(r)[None]
        between = dataclasses.replace(between, Sigma_bar=sigma_bar, grid_covariance=sigma)
        return dataclasses.replace(
            self, tables=dataclasses.replace(self.tables, Sigma_q=sigma, between=between)
        )


@dataclass(frozen=True, eq=False)
class RowMeans:
    """The rows' mean tables on the fine grid (``RowTables``' doc): ``RF`` (K + 2, r, n),
    ``CG`` (K + 2, r, d) (without the feedforward), ``steady`` (2n, d): ``ŷ_∞ = steady c``, and
    ``between``: the chord terms (``prediction.chord_terms``) of the rows scaled by ``1 /
    scale``, None without ``between_samples``; its initial rows are not the cell's (each cell
    sets its own, ``row_tables``). ``blocks``: what ``RegionBlocks`` derives from these means
    alone (``block_means``), per block size and feedforward, kept for the cells sharing them."""

    RF: np.ndarray
    CG: np.ndarray
    steady: np.ndarray
    between: object = None

    def __post_init__(self):
        object.__setattr__(self, "blocks", {})


@dataclass(frozen=True, eq=False)
class FlowParts:
    """What ``row_tables`` needs of a flow ``(Ã, B̃, M̃)``, its rows and its grid alone, so that
    the cells of one flow share it: ``flow``; ``C`` (r, 2n) and ``scale`` (r,) the rows';
    ``time_step`` Δ (s), ``refine``, ``num_times`` J the configuration tables'; ``steps``
    (``flow_steps``); ``bounds`` (``scaled_flow_bounds``), ``row_drift`` (r,) (each row's
    ``drift_bound`` over h = Δ / refine) and ``series`` (``envelope_series``), all None without
    ``between_samples``; ``means``: the rows' means predicted with the flow's own step over Δ
    (``RowMeans``), which are every cell's whose step acts on the mean as it does
    (``same_mean_step``); ``covariance``: the sub-steps' ``CovarianceMaps`` of the rows (and
    of the series terms with ``between_samples``)."""

    flow: tuple
    C: np.ndarray
    scale: np.ndarray
    time_step: float
    refine: int
    num_times: int
    steps: tuple
    means: RowMeans
    covariance: CovarianceMaps
    bounds: FlowBounds | None = None
    row_drift: np.ndarray | None = None
    series: tuple | None = None

    def matches(self, flow, rows: RegionRows, time_step: float, refine: int, num_times: int):
        """Whether these parts are those of ``flow``, ``rows`` (their matrices equal to the
        bit) and the grid ``(time_step, refine, num_times)``."""
        same = (float(time_step), int(refine), int(num_times)) == (
            self.time_step, self.refine, self.num_times,
        )  # fmt: skip
        pairs = [*zip(self.flow, flow, strict=True), (self.C, rows.rows), (self.scale, rows.scale)]
        return same and all(np.array_equal(a, b) for a, b in pairs)


def mean_steady(step) -> np.ndarray:
    """``steady`` (2n, d): the fixed point ``ŷ_∞ = steady c`` of the step ``(F, G, ·)`` on the
    mean's subspace ``x = x̂`` (the estimate's rows: ``s = (I − F₂ [I; I])⁻¹ G₂`` and ``steady
    = [s; s]``), which the step keeps (the estimation error's mean stays 0). Raises
    ``ModelError`` when the step does not keep that subspace (to ``SAME_STEP_RTOL``)."""
    F, G = (np.asarray(a, dtype=float) for a in step[:2])
    n = F.shape[0] // 2
    FS = F[:, :n] + F[:, n:]  # F [I; I]
    scale = max(1.0, float(np.max(np.abs(F))), float(np.max(np.abs(G))))
    gap = max(float(np.max(np.abs(FS[:n] - FS[n:]))), float(np.max(np.abs(G[:n] - G[n:]))))
    if gap > SAME_STEP_RTOL * scale:
        raise ModelError(
            f"the loop's step moves the estimation error's mean off 0 (gap {gap:.3g}): its "
            "rows' steady state is not on x = x̂"
        )
    s = np.linalg.solve(np.eye(n) - FS[n:], G[n:])
    return np.vstack([s, s])


def same_mean_step(a, b) -> bool:
    """Whether two steps (F, G, ·) act alike on the mean's subspace x = x̂: ``F [I; I]`` and
    ``G`` equal to ``SAME_STEP_RTOL`` of their largest entries (a frame's update acts on x −
    x̂ alone, so it changes neither)."""
    n = a[0].shape[0] // 2
    stack = np.vstack([np.eye(n), np.eye(n)])
    return same_step((a[0] @ stack, a[1]), (b[0] @ stack, b[1]))


def row_means(step, step_h, rows: RegionRows, num_steps: int, refine: int, bounds=None):
    """``RowMeans`` of ``rows`` predicted with ``step`` (its F, G) over Δ and the flow's
    ``step_h`` over h = Δ / refine, on N = ``num_steps`` steps; ``bounds`` (the flow's
    ``scaled_flow_bounds``): its chord terms, None: none."""
    C = rows.rows
    r, n2 = C.shape
    n = n2 // 2
    stack = np.vstack([np.eye(n), np.eye(n)])
    Phi, Gam, _ = fine_states(step, step_h, None, num_steps, refine)
    steady = mean_steady(step)
    K = num_steps * refine
    RF = np.concatenate([C @ Phi @ stack, np.zeros((1, r, n))])
    CG = np.concatenate([C @ Gam, (C @ steady)[None]])
    between = None
    if bounds is not None:
        Cs = C / rows.scale[:, None]
        between = chord_terms(bounds, Cs, Phi[:K], Gam[:K], steady, time_step=bounds.time_step)
    return RowMeans(RF=RF, CG=CG, steady=steady, between=between)


def flow_parts(
    loop: ClosedLoop,
    rows: RegionRows,
    time_step: float,
    num_times: int,
    *,
    refine: int = DEFAULT_REFINE,
    between_samples: bool = True,
) -> FlowParts:
    """``FlowParts`` of the loop's flow (``A_aug``, ``B_aug``, ``M_aug``) for ``rows`` on
    configuration tables of ``num_times`` J times ``time_step`` Δ s apart, cut in ``refine``."""
    refine = int(refine)
    if refine < 1:
        raise ModelError(f"refine must be a whole number >= 1, got {refine!r}")
    flow = tuple(np.asarray(a, dtype=float) for a in (loop.A_aug, loop.B_aug, loop.M_aug))
    C = rows.rows
    h = time_step / refine
    steps = flow_steps(flow, time_step, refine)
    bounds = drift = series = None
    if between_samples:
        bounds = scaled_flow_bounds(loop, rows, time_step, refine)
        drift = np.array([drift_bound(C[i : i + 1], flow[0], h) for i in range(C.shape[0])])
        series = envelope_series(flow, C, h, Q_h=steps[1][2])
    means = row_means(steps[0], steps[1], rows, int(num_times) - 2, refine, bounds)
    covariance = covariance_maps(steps[1], refine, C, None if series is None else series[0],
                                 num_steps=int(num_times) - 2)  # fmt: skip
    return FlowParts(
        flow=flow, C=C, scale=rows.scale, time_step=float(time_step), refine=refine,
        num_times=int(num_times), steps=steps, means=means, covariance=covariance,
        bounds=bounds, row_drift=drift, series=series,
    )  # fmt: skip


def row_tables(
    loop: ClosedLoop,
    tables: PredictionTables,
    rows: RegionRows,
    *,
    refine: int = DEFAULT_REFINE,
    between_samples: bool = True,
    parts: FlowParts | None = None,
) -> RowTables:
    """``RowTables`` of ``rows`` for the loop whose configuration ``tables`` are given.

    ``loop``: its ``P`` (the estimate's error covariance at t = 0: P⁺ for the quadrotor) and
    ``(A_aug, B_aug, M_aug)``, the flow between two tabulated times. ``tables.step`` is the
    exact one-step transition (with the frame's update for the quadrotor); the row tables use
    the same step and horizon, each step cut in ``refine`` sub-steps of the flow.

    The means stay on the subspace x = x̂ (the estimation error's mean is 0), on which a
    frame's update acts as the identity: when the tables' step acts there as the flow's own
    step does (``same_mean_step``), the mean tables are the flow's (``FlowParts.means``),
    else they are predicted with the tables' step. The covariances are the cell's. ``parts``:
    ``flow_parts(loop, rows, Δ, J, refine=, between_samples=)`` computed beforehand (cells
    that share one flow share it; the same numbers); None computes it here.
    """
    refine = int(refine)
    if parts is None:
        parts = flow_parts(loop, rows, tables.time_step, tables.num_times, refine=refine,
                           between_samples=between_samples)  # fmt: skip
    flow = tuple(np.asarray(a, dtype=float) for a in (loop.A_aug, loop.B_aug, loop.M_aug))
    if not parts.matches(flow, rows, tables.time_step, refine, tables.num_times):
        raise ModelError("parts are another flow's, rows' or grid's (see flow_parts)")
    if between_samples and parts.bounds is None:
        raise ModelError("parts were computed without between_samples")
    C = rows.rows
    r, n2 = C.shape
    n = n2 // 2
    h = tables.time_step / refine
    F, G, Q = tables.step
    step_dt, step_h = parts.steps
    if same_step(step_dt, tables.step):
        Y_inf = RealContinuousLyapunovEquation(flow[0].T, flow[2])
    else:  # a frame's update between the steps
        Y_inf = RealDiscreteLyapunovEquation(F.T, Q)
    Y0 = np.zeros((n2, n2))
    Y0[:n, :n] = loop.P
    N = tables.num_times - 2
    K = N * refine
    first = np.vstack([np.eye(n), np.zeros((n, n))])  # how x(0) − x̂(0) enters
    Phi_x, _, _ = fine_states(tables.step, step_h, None, N, refine, basis=first, gain=False)
    means = parts.means
    if not same_mean_step(step_dt, tables.step):
        means = row_means(tables.step, step_h, rows, N, refine, parts.bounds)
    times = np.append(np.arange(K + 1) * h, np.inf)
    # The covariances at the sub-instants through the flow's maps, from the steps' starts.
    Y = step_covariances(tables.step, Y0, N)
    sub, quad, trace = parts.covariance.apply(Y[:N])
    sigma = np.concatenate([sub, C @ np.stack([Y[N], Y_inf]) @ C.T])
    sigma = 0.5 * (sigma + np.swapaxes(sigma, 1, 2))
    between = spread = None
    if between_samples:
        Cs = C / rows.scale[:, None]
        between = dataclasses.replace(
            means.between,
            Sigma_bar=envelope_from_forms(quad, trace, *parts.series[1:]),
            grid_covariance=sigma,
            initial_rows=(Cs @ Phi_x[:K]) * rows.scale[None, :, None],
        )
        spread = np.ascontiguousarray(Phi_x[:K])
    rtab = PredictionTables(
        times=times, CF=means.RF, CG=means.CG, Sigma_q=sigma, time_step=h, horizon=K * h,
        step=step_h, between=between,
    )  # fmt: skip
    return RowTables(
        rtab, rows.feedforward, rows.offset, refine, tables.num_times, C @ Phi_x[K],
        rows.scale, spread, parts.row_drift if between_samples else None, means,
    )  # fmt: skip


def flow_steps(flow, time_step: float, refine: int) -> tuple:
    """``(discrete_step(*flow, Δ), discrete_step(*flow, Δ / refine))`` for ``row_tables``."""
    return discrete_step(*flow, time_step), discrete_step(*flow, time_step / int(refine))


def scaled_flow_bounds(loop: ClosedLoop, rows: RegionRows, time_step: float, refine: int):
    """``FlowBounds`` of the loop's flow for ``rows`` scaled by ``1 / scale``, on sub-steps of
    ``time_step / refine`` s (what ``row_means`` takes as ``bounds``)."""
    flow = tuple(np.asarray(a, dtype=float) for a in (loop.A_aug, loop.B_aug, loop.M_aug))
    Cs = rows.rows / rows.scale[:, None]
    return flow_bounds(flow, Cs, time_step=time_step / int(refine), substeps=BETWEEN_SUBSTEPS_FINE)


# -- the obstacle --------------------------------------------------------------------------
def block_means(tables: RowTables, size: int) -> dict:
    """What ``RegionBlocks`` holds of the means of ``tables`` alone (its doc), by attribute
    name: ``R_inf``, ``mid``, ``spread``, ``eps``, ``gain``, ``cgain``, ``steady_map``, the flat
    layouts and the exact test's gathered gains, for blocks of ``size`` sub-steps."""
    b = tables.tables.between
    K = tables.UF.shape[0] - 2
    nb = -(-K // size)
    M = b.steady_map
    RF, RG = tables.UF[: K + 1], tables.UG[: K + 1]
    R_inf = tables.UG[K + 1]
    eps = np.abs(RF @ M + RG - R_inf)
    eta = np.abs(b.accel_x @ M + b.accel_c)  # (K, r, d), 0 in exact arithmetic
    g = b.chord_scale * np.linalg.norm(b.accel_x, axis=1) + b.rate_gain  # (K, n)
    h = b.chord_scale * np.linalg.norm(eta, axis=1) + b.rate_offset[:, None]  # (K, d)
    r, n = RF.shape[1:]
    d = RG.shape[2]
    mid, spread = np.empty((nb, r, n)), np.empty((nb, r, n))
    eps_b = np.empty((nb, r, d))
    gain, cgain = np.empty((nb, n)), np.empty((nb, d))
    for i in range(nb):
        grid = slice(i * size, min((i + 1) * size, K) + 1)
        sub = slice(i * size, min((i + 1) * size, K))
        hi, lo = RF[grid].max(axis=0), RF[grid].min(axis=0)
        mid[i], spread[i] = 0.5 * (hi + lo), 0.5 * (hi - lo) * (1 + 1e-12)
        eps_b[i] = eps[grid].max(axis=0)
        gain[i], cgain[i] = g[sub].max(axis=0), h[sub].max(axis=0)
    # Per block, the gains its exact test gathers (grid times, then sub-steps).
    grid = np.minimum(np.arange(nb)[:, None] * size + np.arange(size + 1), K)
    sub = np.minimum(np.arange(nb)[:, None] * size + np.arange(size), K - 1)
    return {
        "R_inf": R_inf, "mid": mid, "spread": spread, "eps": eps_b, "gain": gain,
        "cgain": cgain, "steady_map": M, "mid_flat": mid.reshape(nb * r, n),
        "spread_flat": np.concatenate([spread, eps_b], axis=2).reshape(nb * r, n + d),
        "gain_flat": np.concatenate([gain, cgain], axis=1),  # (nb, n + d)
        "grid": grid, "sub": sub,
        "UG": np.ascontiguousarray(tables.UG[grid]),  # (nb, B + 1, r, d)
        # The x̂ gains in the same layout, flat for one product per cycle.
        "UF_flat": np.ascontiguousarray(tables.UF[grid]).reshape(-1, n),
        "accel_x_flat": np.ascontiguousarray(b.accel_x[sub]).reshape(-1, n),
        "accel_c": np.ascontiguousarray(b.accel_c[sub]),  # (nb, B, r, d)
        "rate_gain": np.ascontiguousarray(b.rate_gain[sub]),  # (nb, B, n)
        "rate_offset": np.ascontiguousarray(b.rate_offset[sub]),  # (nb, B)
    }  # fmt: skip


class RegionBlocks:
    """Bounds of the rows' means over blocks of ``size`` sub-steps, for the block screen.

    With ``δ = x̂ − M c`` (``M`` the steady estimate at c, ``between.steady_map``), the mean
    at fine time k is ``r0 + R∞ c + RF(k) δ + ε(k) c`` where ``R∞`` is the ∞ entry's gain and
    ``ε(k) = RF(k) M + RG(k) − R∞`` vanishes in exact arithmetic (a loop started at its
    steady state stays there). Over the grid times of block b, ``RF(k) = mid_b + Δ(k)`` with
    ``|Δ(k)| ≤ spread_b`` entrywise, so every mean there and its chord error lie within
    ``r0 + R∞ c + mid_b δ ± (spread_b |δ| + eps_b |c| + w (gain_b |δ| + cgain_b |c|))``,
    ``gain_b``, ``cgain_b`` bounding the chord error ``e_k`` of every sub-step in it (the
    ``BetweenSamples`` terms split on ``δ`` and c). ``sd_max`` (nb, r): the largest standard
    deviation of the block (grid and sub-step envelope). A block whose interval clears both
    bounds by ``Φ⁻¹(1 − p / sides)`` of that deviation is outside at all its instants.
    """

    def __init__(self, tables: RowTables, size: int):
        b = tables.tables.between
        K = tables.UF.shape[0] - 2
        self.size = int(size)
        means = tables.mean_tables
        if means is None:
            shared = block_means(tables, self.size)
        else:  # the cells of one mean share it (per block size and feedforward)
            key = (self.size, tables.feedforward.tobytes())
            shared = means.blocks.get(key)
            if shared is None:
                shared = means.blocks[key] = block_means(tables, self.size)
        vars(self).update(shared)
        sd_g = np.sqrt(np.maximum(np.einsum("jii->ji", tables.Sigma_u[: K + 1]), 0.0))
        sd_s = np.sqrt(np.einsum("jii->ji", b.Sigma_bar))
        starts = np.arange(0, K, self.size)
        # Per block the largest deviation over its grid times (its end included) and sub-steps.
        grid_max = np.maximum.reduceat(sd_g[:K], starts, axis=0)
        ends = np.minimum(starts + self.size, K)
        grid_max = np.maximum(grid_max, sd_g[ends])
        self.sd_max = np.maximum(grid_max, np.maximum.reduceat(sd_s, starts, axis=0))
        self.offset = tables.offset
        self.scale = tables.scale

    def bounds(self, x_hat, targets):
        """Upper and lower bounds (nb, k, r) of the rows' means and chord errors over each
        block, and the ∞ entry's mean (k, r), for x̂ (n,) and targets (k, d)."""
        nb, r, n = self.mid.shape
        k = targets.shape[0]
        delta = x_hat[:, None] - self.steady_map @ targets.T  # (n, k)
        both = np.vstack([np.abs(delta), np.abs(targets).T])  # (n + d, k)
        centre = targets @ self.R_inf.T + self.offset  # (k, r)
        mid = (self.mid_flat @ delta).reshape(nb, r, k)
        half = (self.spread_flat @ both).reshape(nb, r, k)
        half += (self.gain_flat @ both)[:, None, :] * self.scale[None, :, None]
        mid += centre.T[None]
        return np.swapaxes(mid + half, 1, 2), np.swapaxes(mid - half, 1, 2), centre


class RegionObstacle:
    """The targets that make some row of ``tables`` (``RowTables``) leave ``[lower, upper]``
    (r,) with probability above ``p`` at some instant (module doc), by the Boole sum.

    ``p`` in (0, 1): the region's share of the selector's bound (``split_risk``).
    ``between_samples``: cover every instant of [0, T] (module doc); False: the grid only.
    ``names`` (r,): the bounds' names. ``contains(x_hat, targets)``: x_hat (n,) in the tables'
    linear coordinates, targets (k, d) → (k,) bool, as ``LQGObstacle.contains``.
    """

    def __init__(self, tables: RowTables, lower, upper, p: float, *, between_samples=True,
                 names=()):  # fmt: skip
        if not isinstance(tables, RowTables):
            raise LQGObsError(f"tables must be RowTables (see row_tables), got {tables!r}")
        self.tables = tables
        r = tables.num_rows
        self.lower = np.asarray(lower, dtype=float).reshape(r)
        self.upper = np.asarray(upper, dtype=float).reshape(r)
        self.names = tuple(names) or tuple(f"row[{i}]" for i in range(r))
        self.p = validate_probability(p)
        if self.p >= 1.0:
            raise LQGObsError(f"the region's p must be below 1, got {p!r}")
        self.between_samples = bool(between_samples) and tables.tables.between is not None
        sides = int(np.isfinite(self.lower).sum() + np.isfinite(self.upper).sum())
        self.z_out = float(ndtri(1.0 - self.p))  # one tail alone above p: inside
        self.z_in = float(ndtri(1.0 - self.p / max(sides, 1)))  # every tail ≤ p / sides
        sd = np.sqrt(np.maximum(np.einsum("jii->ji", tables.Sigma_u), 0.0))
        parts = [sd]
        if self.between_samples:
            parts.append(np.sqrt(np.einsum("jii->ji", tables.tables.between.Sigma_bar)))
        self.inv_sd = 1.0 / np.maximum(np.concatenate(parts), SD_FLOOR)  # (T, r)
        self.num_fine = tables.UF.shape[0]  # K + 2
        self.blocks = RegionBlocks(tables, BLOCK) if self.between_samples else None
        self.kernel_bounds = (self.upper, self.lower, self.z_out, self.z_in, self.p, tail_table())
        self.kernel_exact = None
        if self.blocks is not None:
            bl = self.blocks
            self.block_inv = np.ascontiguousarray(
                np.concatenate([self.inv_sd[bl.grid], self.inv_sd[self.num_fine + bl.sub]], axis=1)
            )
            nb, r = bl.sd_max.shape
            n = bl.mid.shape[2]
            # The block centres' target part ``(mid_b M) c`` (the x̂ part is the cycle's); the
            # target's spread widened by a rounding allowance for the regrouped sums.
            mid_steady = bl.mid @ bl.steady_map  # (nb, r, d)
            spread = bl.spread_flat.reshape(nb, r, -1).copy()
            spread[:, :, n:] += ROUND_SLACK * (np.abs(mid_steady) + np.abs(bl.R_inf)[None])
            self.kernel_blocks = (
                np.ascontiguousarray(mid_steady), np.ascontiguousarray(spread), bl.gain_flat,
                bl.sd_max, np.ascontiguousarray(bl.R_inf), bl.offset, bl.scale,
                np.ascontiguousarray(bl.steady_map),
                np.ascontiguousarray(self.inv_sd[self.num_fine - 1]),
            )  # fmt: skip
            self.kernel_exact = (
                bl.UF_flat.reshape(nb, bl.size + 1, r, n), bl.UG,
                bl.accel_x_flat.reshape(nb, bl.size, r, n), bl.accel_c, bl.rate_gain,
                bl.rate_offset, self.block_inv, float(tables.tables.between.chord_scale),
                np.ascontiguousarray(tables.offset, dtype=float),
            )  # fmt: skip
        J, r, d = tables.UG[: self.num_fine - 1 : tables.refine].shape
        self.coarse_gain = np.ascontiguousarray(
            tables.UG[: self.num_fine - 1 : tables.refine]
        ).reshape(J * r, d)
        self.coarse_inv = np.ascontiguousarray(self.inv_sd[: self.num_fine - 1 : tables.refine])
        # A few configuration times, denser early where the loop moves fastest (the quick
        # screen of ``furthest_free``).
        quick = np.unique(np.r_[np.arange(5), np.round(np.geomspace(6, J - 1, 10))].astype(int))
        self.quick = quick[quick < J]
        self.quick_gain = np.ascontiguousarray(
            self.coarse_gain.reshape(J, r, d)[self.quick]
        ).reshape(-1, d)
        self.quick_inv = self.coarse_inv[self.quick][:, None, :]
        self._cycle: tuple = (None, None)
        self._kernel_cycle: tuple | None = None

    # -- per cycle ----------------------------------------------------------------------------
    def _base(self, x_hat: np.ndarray):
        """The x̂ parts (kept for the cycle's estimate): the means' (K + 2, r) and the chord
        accelerations' (K, r, 1), scaled."""
        key = x_hat.tobytes()
        if self._cycle[0] == key:
            return self._cycle[1]
        t = self.tables
        base = t.UF @ x_hat + t.offset
        acc = None
        if self.between_samples:
            acc = (t.tables.between.accel_x @ x_hat)[:, :, None]
        coarse = np.ascontiguousarray(base[: self.num_fine - 1 : t.refine])
        self._cycle = (key, (base, acc, coarse))
        return base, acc, coarse

    def _check(self, x_hat, targets):
        n, d = self.tables.UF.shape[2], self.tables.UG.shape[2]
        x_hat = np.asarray(x_hat, dtype=float)
        if x_hat.shape != (n,):
            raise LQGObsError(f"x_hat must have shape ({n},), got {x_hat.shape}")
        targets = np.asarray(targets, dtype=float)
        if targets.ndim == 1 and targets.shape == (d,):
            targets = targets[None]
        if targets.ndim != 2 or targets.shape[1] != d:
            raise LQGObsError(f"targets must have shape (k, {d}), got {targets.shape}")
        return x_hat, targets

    def margins(self, x_hat, targets, *, fine: int | None = None):
        """Standardised margins ``z`` to the upper and lower bounds, each (T, k, r): the fine
        times (the first ``fine`` + 1 of them when given; the grid only), then, with
        ``between_samples`` and ``fine`` None, the sub-steps (module doc)."""
        t = self.tables
        base, acc0, _ = self._base(x_hat)
        stop = self.num_fine if fine is None else min(int(fine) + 1, self.num_fine)
        UG = t.UG[:stop]
        J, r, d = UG.shape
        mean = (UG.reshape(J * r, d) @ targets.T).reshape(J, r, -1).transpose(0, 2, 1)
        mean += base[:stop, None, :]
        inv = self.inv_sd
        if fine is not None or not self.between_samples:
            return (self.upper - mean) * inv[:stop, None], (mean - self.lower) * inv[:stop, None]
        b = t.tables.between
        K = stop - 2
        acc = (b.accel_c.reshape(K * r, d) @ targets.T).reshape(K, r, -1) + acc0
        err = b.chord_scale * np.sqrt(np.einsum("jak,jak->jk", acc, acc))
        err += b.rate_term(x_hat, targets)
        err = err[:, :, None] * t.scale  # (K, k, r), row units
        top = np.maximum(mean[:K], mean[1 : K + 1]) + err
        bot = np.minimum(mean[:K], mean[1 : K + 1]) - err
        z_hi = np.concatenate([self.upper - mean, self.upper - top]) * inv[:, None]
        z_lo = np.concatenate([mean - self.lower, bot - self.lower]) * inv[:, None]
        return z_hi, z_lo

    def _decide(self, z_hi, z_lo) -> np.ndarray:
        """(k,) bool: some instant's Boole sum of tails above p (screened, module doc)."""
        zmin = np.minimum(z_hi.min(axis=-1), z_lo.min(axis=-1))  # (T, k)
        inside = np.any(zmin < self.z_out, axis=0)
        open_t, open_k = np.nonzero((zmin < self.z_in) & ~inside[None])
        if open_t.size:
            tails = ndtr(-z_hi[open_t, open_k]).sum(-1) + ndtr(-z_lo[open_t, open_k]).sum(-1)
            inside[open_k[tails > self.p]] = True
        return inside

    # -- membership -----------------------------------------------------------------------
    def contains(self, x_hat, targets, *, screened: bool = False) -> np.ndarray:
        """Which of ``targets`` (k, d) are in the region obstacle of ``x_hat`` (n,): (k,).
        ``screened``: the targets have passed ``screen`` already (it is not repeated)."""
        x_hat, targets = self._check(x_hat, targets)
        if targets.shape[0] == 0:
            return np.zeros(0, dtype=bool)
        if self.blocks is None:
            return self._decide(*self.margins(x_hat, targets))
        return self._block_contains(x_hat, targets, screened)

    def _block_contains(self, x_hat, targets, screened: bool) -> np.ndarray:
        """``contains`` by the compiled block test (``region_kernel``): per target the ∞
        entry, then the blocks in time order, each certified free by its interval or tested
        exactly on its own times, until an instant is inside. ``screened`` does not change
        the answer (the compiled test needs no screen)."""
        del screened
        return region_contains(self.kernel_blocks, self._exact_data(x_hat), self.kernel_bounds,
                               self.cycle_data(x_hat), x_hat, targets)  # fmt: skip

    def _exact_data(self, x_hat) -> tuple:
        """The compiled test's exact data: the blocks' gains (their x̂ parts are computed in
        the test, for the blocks it opens)."""
        del x_hat
        return self.kernel_exact

    def cycle_data(self, x_hat) -> tuple:
        """What the compiled test shares between the calls of one estimate ``x_hat`` (n,) on
        one thread: the x̂ part of the block centres ``mid_b x̂`` (nb, r) with its rounding
        allowance (nb, r), and the x̂ parts of the blocks' means (nb, B + 1, r) and chord
        accelerations (nb, B, r), filled by the test on a block's first opening (``ready``
        (nb,) bool)."""
        key = (x_hat.tobytes(), threading.get_ident())
        found = self._kernel_cycle
        if found is not None and found[0] == key:
            return found[1]
        bl = self.blocks
        nb, r, n = bl.mid.shape
        x_hat = np.ascontiguousarray(x_hat, dtype=float)
        centre = bl.mid @ x_hat
        slack = ROUND_SLACK * (np.abs(bl.mid) @ np.abs(x_hat) + np.abs(bl.offset)[None])
        data = (
            np.ascontiguousarray(centre), np.ascontiguousarray(slack),
            np.empty((nb, bl.size + 1, r)), np.empty((nb, bl.size, r)),
            np.zeros(nb, dtype=np.bool_),
        )  # fmt: skip
        self._kernel_cycle = (key, data)
        return data

    def screen(self, x_hat, targets) -> np.ndarray:
        """(k,) bool: targets already inside by the Boole sum at the configuration tables'
        finite times alone (a necessary test: a target it flags is inside; one it leaves may
        be too)."""
        x_hat, targets = self._check(x_hat, targets)
        z_hi, z_lo = self.coarse_margins(x_hat, targets)
        return self._decide(z_hi, z_lo)

    def quick_screen(self, x_hat, targets) -> np.ndarray:
        """(k,) bool: ``screen`` at a few of its times only (``quick``; also necessary)."""
        x_hat, targets = self._check(x_hat, targets)
        base = self._base(x_hat)[2][self.quick]
        r = self.tables.num_rows
        mean = (self.quick_gain @ targets.T).reshape(self.quick.size, r, -1).transpose(0, 2, 1)
        mean += base[:, None, :]
        return self._decide((self.upper - mean) * self.quick_inv,
                            (mean - self.lower) * self.quick_inv)  # fmt: skip

    def coarse_margins(self, x_hat, targets):
        """Standardised margins (J − 1, k, r) to the upper and lower bounds at the
        configuration tables' finite times (``x_hat``, ``targets`` checked)."""
        base = self._base(x_hat)[2]
        r = self.tables.num_rows
        J = base.shape[0]
        mean = (self.coarse_gain @ targets.T).reshape(J, r, -1).transpose(0, 2, 1)
        mean += base[:, None, :]
        inv = self.coarse_inv[:, None, :]
        return (self.upper - mean) * inv, (mean - self.lower) * inv

    def coarse_risk(self, x_hat, targets) -> np.ndarray:
        """(J − 1, k): the Boole sum of the tails at the configuration tables' finite times
        (capped at 1): a lower bound of ``risk`` there, for ranking targets that are all
        inside."""
        x_hat, targets = self._check(x_hat, targets)
        z_hi, z_lo = self.coarse_margins(x_hat, targets)
        return np.minimum(ndtr(-z_hi).sum(-1) + ndtr(-z_lo).sum(-1), 1.0)

    def coarse_max_risk(self, x_hat, targets) -> np.ndarray:
        """(k,): ``coarse_risk`` maximised over its times after the first (all of them when
        it has one), to the bit, with the tails summed only where the maximum can be. Per
        time and target, with ``z`` the least margin of its rows, ``Φ(−z)`` is at most the
        sum of the tails and ``2 r Φ(−z)`` at least it (r rows, two sides each): a time
        whose upper value is below the largest lower value of its target cannot hold that
        target's maximum, and is not summed."""
        x_hat, targets = self._check(x_hat, targets)
        z_hi, z_lo = self.coarse_margins(x_hat, targets)
        if z_hi.shape[0] > 1:
            z_hi, z_lo = z_hi[1:], z_lo[1:]
        k = targets.shape[0]
        if k == 0:
            return np.zeros(0)
        least = ndtr(-np.minimum(z_hi.min(axis=-1), z_lo.min(axis=-1)))  # (J', k)
        floor = least.max(axis=0)  # the maximum is at least this
        upper = least * (2.0 * z_hi.shape[-1]) * (1.0 + MAX_RISK_RTOL)
        jj, kk = np.nonzero(upper >= floor[None, :])
        tails = ndtr(-z_hi[jj, kk]).sum(-1) + ndtr(-z_lo[jj, kk]).sum(-1)
        out = np.zeros(k)
        np.maximum.at(out, kk, np.minimum(tails, 1.0))
        return out

    def furthest_free(self, x_hat, targets) -> int:
        """Index of the last of ``targets`` (k, d) outside the region obstacle, or −1: the
        compiled test one target at a time from the end, stopping at the first outside
        (without it: the quick screen, then chunks from the end that double)."""
        x_hat, targets = self._check(x_hat, targets)
        if self.blocks is not None:
            if targets.shape[0] == 0:
                return -1
            return region_furthest_free(self.kernel_blocks, self._exact_data(x_hat),
                                        self.kernel_bounds, self.cycle_data(x_hat), x_hat,
                                        targets)  # fmt: skip
        idx = np.flatnonzero(~self.quick_screen(x_hat, targets))
        hi, size = idx.size, CHUNK
        while hi > 0:
            chunk = idx[max(0, hi - size) : hi]
            free = chunk[~self.contains(x_hat, targets[chunk])]
            if free.size:
                return int(free[-1])
            hi, size = hi - chunk.size, 2 * size
        return -1

    def fine_risk(self, x_hat, targets) -> np.ndarray:
        """(K + 2, k): per fine time the Boole sum of the tails (capped at 1), for j < K the
        larger of the time's and its sub-step's (with ``between_samples``)."""
        x_hat, targets = self._check(x_hat, targets)
        z_hi, z_lo = self.margins(x_hat, targets)
        tails = np.minimum(ndtr(-z_hi).sum(-1) + ndtr(-z_lo).sum(-1), 1.0)
        grid = tails[: self.num_fine]
        if self.between_samples:
            K = self.num_fine - 2
            grid[:K] = np.maximum(grid[:K], tails[self.num_fine :])
        return grid

    def risk(self, x_hat, targets) -> np.ndarray:
        """Per-time bounds (J, k) of P(some bound violated) at the configuration tables' J
        times: the largest ``fine_risk`` over each step, then t = T and ∞."""
        return self.tables.coarse(self.fine_risk(x_hat, targets))

    def max_risk(self, x_hat, targets, *, skip_start: bool = False) -> np.ndarray:
        """``risk`` maximised over time: (k,). ``skip_start``: without the first sub-step (t
        = 0 and its chord), where the state rows do not depend on the target."""
        fine = self.fine_risk(x_hat, targets)
        return (fine[1:] if skip_start else fine).max(axis=0)


@dataclass(frozen=True)
class UnionSearch:
    """What ``LimitedObstacle.search`` found for targets (k, d): ``index``, the last outside
    both obstacles (−1: none), and per target what its search decided on the way:
    ``region_inside`` (k,) bool, inside the region obstacle; ``collision_inside`` (k,) bool,
    inside the collision obstacle (False: free of it, or not tested). When ``index`` is −1
    every target is inside one of the two (``inside``)."""

    index: int
    region_inside: np.ndarray
    collision_inside: np.ndarray

    @property
    def inside(self) -> np.ndarray:
        """(k,) bool: the targets known inside the union."""
        return self.region_inside | self.collision_inside


class LimitedObstacle:
    """The union of a collision obstacle (``collision``: an ``LQGObstacle`` or a moving world)
    and a ``RegionObstacle`` (``region``) of the same loop: a drop-in ``obstacle`` for
    ``selection.select_target`` whose fallbacks then obey the region too.

    Each keeps its own guarantee: outside the union, at every covered instant P(collision) ≤
    ``collision.p`` and P(some limit violated) ≤ ``region.p``; by Boole P(either) ≤ their sum
    (``split_risk`` chooses the two for a joint bound p). The collision claim is the
    LQG-Obstacle's for the unsaturated linear loop.
    """

    def __init__(self, collision, region: RegionObstacle):
        self.collision = collision
        self.region = region
        self.robot = collision.robot
        self.p = collision.p

    def contains(self, x_hat, targets) -> np.ndarray:
        """(k,) bool: inside either obstacle (``x_hat`` (n,), ``targets`` (k, d)); the region
        is tested only on the targets the collision test leaves free."""
        targets = np.asarray(targets, dtype=float)
        inside = np.array(self.collision.contains(x_hat, targets), dtype=bool)
        rest = np.flatnonzero(~inside)
        if rest.size:
            inside[rest] = self.region.contains(x_hat, targets[rest])
        return inside

    def furthest_free(self, x_hat, targets) -> int:
        """Index of the last target (k, d) outside both, or −1 (``search``)."""
        return self.search(x_hat, targets).index

    def search(self, x_hat, targets, *, chunk: int = UNION_CHUNK) -> UnionSearch:
        """``furthest_free`` with what the search learnt of each target (``UnionSearch``).

        The region's furthest free target first (from the end: every later target is inside
        it), then the collision search (``furthest_free``) on the ``chunk`` targets up to it,
        where the free stretch usually ends; if the target it finds is outside the region
        too, it is the answer. Else, from there backwards in chunks of ``2 chunk`` that double,
        the region's test on the chunk and the collision search on the targets of it the
        region leaves free, until one is free of both. Past the first chunk the costlier
        collision test runs only on targets outside the region, which is what a cycle whose
        path is blocked saves; every target of it is then known inside one of the two, and
        the ones outside the region inside the collision obstacle, which its fallbacks reuse
        (``selection.blocked_selection``)."""
        targets = np.asarray(targets, dtype=float)
        targets = targets[None] if targets.ndim == 1 else targets
        k = targets.shape[0]
        chunk = max(int(chunk), 1)
        region_in = np.zeros(k, dtype=bool)
        collision_in = np.zeros(k, dtype=bool)
        last = self.region.furthest_free(x_hat, targets)
        region_in[last + 1 :] = True
        if last < 0:
            return UnionSearch(-1, region_in, collision_in)
        start = max(0, last + 1 - chunk)
        found = self.collision.furthest_free(x_hat, targets[start : last + 1])
        stop = start if found < 0 else start + found
        collision_in[stop + (found >= 0) : last + 1] = True
        if found >= 0:
            if stop == last or not self.region.contains(x_hat, targets[stop : stop + 1])[0]:
                return UnionSearch(stop, region_in, collision_in)
            region_in[stop] = True
        size = 2 * chunk
        while stop > 0:
            start = max(0, stop - size)
            region_in[start:stop] = self.region.contains(x_hat, targets[start:stop])
            free = start + np.flatnonzero(~region_in[start:stop])
            if free.size:
                found = self.collision.furthest_free(x_hat, targets[free])
                collision_in[free[found + 1 :]] = True
                if found >= 0:
                    return UnionSearch(int(free[found]), region_in, collision_in)
            stop, size = start, 2 * size
        return UnionSearch(-1, region_in, collision_in)

    def risk(self, x_hat, targets) -> np.ndarray:
        """Per-time bound (J, k) of P(collision or some limit violated): the sum of the two
        obstacles' ``risk`` (same tabulated times), capped at 1."""
        total = self.collision.risk(x_hat, targets) + self.region.risk(x_hat, targets)
        return np.minimum(total, 1.0)


def split_risk(p: float, share: float) -> tuple[float, float]:
    """``(p_collision, p_region) = ((1 − s) p, s p)`` for ``share`` s in (0, 1): with the
    LQG-Obstacle at p_collision and the region obstacle at p_region, Boole's inequality bounds
    P(collision or some limit violated, at an instant) by p."""
    p = validate_probability(p)
    s = float(share)
    if not 0.0 < s < 1.0:
        raise LQGObsError(f"share must be in (0, 1), got {share!r}")
    return (1.0 - s) * p, s * p


def region_obstacle(loop, tables, limits: Limits, p_region: float, *, x_bar=None, u_bar=None,
                    refine: int = DEFAULT_REFINE, between_samples: bool = True,
                    parts: FlowParts | None = None) -> RegionObstacle:  # fmt: skip
    """The ``RegionObstacle`` of ``limits`` for the loop with configuration ``tables`` about
    ``(x̄, ū)``, at ``p_region`` (``row_tables`` for ``refine`` and ``parts``)."""
    rows = region_rows(loop, limits, x_bar, u_bar)
    rt = row_tables(loop, tables, rows, refine=refine, between_samples=between_samples,
                    parts=parts)  # fmt: skip
    return RegionObstacle(rt, rows.lower, rows.upper, p_region,
                          between_samples=between_samples, names=rows.names)  # fmt: skip
