"""Prediction tables (docs/method.md §2): the configuration's mean and covariance along the loop.

For a constant target ``c`` and an estimate ``x̂``, the configuration at time ``t`` is Gaussian
with mean ``μ(t, c) = CF(t) x̂ + CG(t) c`` and covariance ``Σ_q(t)``, where (in the notation of
docs/method.md §2, with ``ŷ(0) = (x̂, x̂)`` and ``Y(0) = diag(P, 0)``)

    CF(t) = C̃ F(t) [I; I],   CG(t) = C̃ G(t),   Σ_q(t) = C̃ Y(t) C̃ᵀ.

None of these depend on ``x̂`` or ``c``, so they are tabulated once per model on the grid
``t_j = j Δ`` for ``0 ≤ t_j ≤ T``, followed by one entry for ``t = ∞`` (the steady state:
``CF = 0``, ``CG = C̃(−Ã)⁻¹B̃`` (= I when the law settles at the target), ``Σ_q`` from the
Lyapunov equation), so that a target whose
final position is in collision is always caught.

The step matrices are exact: ``exp`` of the block matrix ``[[Ã, B̃], [0, 0]] Δ`` gives F(Δ) and
G(Δ), Van Loan's construction over one step gives the noise covariance Q_Δ accumulated in Δ,
and the tables follow by the recursions

    F(t+Δ) = F(Δ) F(t),   G(t+Δ) = G(t) + F(t) G(Δ),   Y(t+Δ) = F(Δ) Y(t) F(Δ)ᵀ + Q_Δ.

Van Loan over one step (not the whole horizon) avoids the overflow of ``exp(+|λ| t)`` for the
stiff modes of a quadrotor (docs/method.md §2).

Between two tabulated times the tables also carry ``BetweenSamples`` (docs/method.md §4,
"Between tabulated times"): the mean's acceleration and a bound on its higher-order terms at
each ``t_j`` (affine in ``x̂`` and ``c``, like ``μ``), which bound the mean's distance from the
chord ``[μ(t_j), μ(t_{j+1})]``, and a covariance ``Σ̄_j`` that dominates ``Σ_q(t)`` on the whole
step in the Loewner order. Both come from the flow *between* samples (for the quadrotor, the
flow between camera frames), with certified series bounds and no sampling of the curve.
"""

from __future__ import annotations

import dataclasses
import functools
from collections import OrderedDict
from dataclasses import dataclass

import numpy as np
from pydrake.math import RealContinuousLyapunovEquation
from scipy.linalg import expm

from ...errors import ModelError
from .linear import ClosedLoop

#: Default time step of the tables (s): the camera's frame period in the paper.
DEFAULT_TIME_STEP = 1.0 / 30.0
#: Lower bound on the horizon (s): the paper used 0 ≤ t ≤ 4 s.
MIN_HORIZON = 4.0
#: The automatic horizon spans this many time constants of the slowest visible mode.
HORIZON_TIME_CONSTANTS = 3.0
#: Added to Σ_q (m²) so that a noise-free model still has an invertible metric; it makes the
#: LQG-Obstacle at most 1e-6 · r_p m larger than the LQR-Obstacle.
COVARIANCE_FLOOR = 1e-12
#: Sub-steps per table step over which the covariance envelope Σ̄_j is built.
BETWEEN_SUBSTEPS = 8
#: Relative margin on the certified bounds, for round-off in their evaluation.
BOUND_RTOL = 1e-9
#: Most covariances whose metrics ``PredictionTables.share_metrics`` keeps per tables.
METRIC_MEMO_SIZE = 32
#: A flow with ‖Ã‖ Δ beyond this would overflow the series bounds.
_MAX_SERIES_ARGUMENT = 300.0


def discrete_step(A: np.ndarray, B: np.ndarray, M: np.ndarray, dt: float):
    """Exact one-step discretisation of ``ẏ = A y + B c + w``, ``w`` white with density M.

    Returns ``(F, G, Q)``: ``y(t+dt) = F y(t) + G c + e`` with ``e ~ N(0, Q)``.
    """
    n, d = A.shape[0], B.shape[1]
    block = np.zeros((n + d, n + d))
    block[:n, :n] = A
    block[:n, n:] = B
    expo = expm(block * dt)
    F, G = expo[:n, :n], expo[:n, n:]
    # Van Loan: expm([[-A, M], [0, Aᵀ]] dt) = [[·, F⁻¹Q], [0, Fᵀ]].
    van_loan = np.zeros((2 * n, 2 * n))
    van_loan[:n, :n] = -A
    van_loan[:n, n:] = M
    van_loan[n:, n:] = A.T
    vl = expm(van_loan * dt)
    Fv = vl[n:, n:].T
    Q = Fv @ vl[:n, n:]
    return F, G, 0.5 * (Q + Q.T)


def _series(C, A, h):
    """Terms ``U_k = C (A h)^k / k!`` (d, 2n) for ``k = 0, …, K`` and a bound on the spectral
    norms of all later ones, ``Σ_{k>K} ‖U_k‖ ≤ ‖U_K‖ x / (1 − x)``, ``x = ‖A‖ h / (K + 1) ≤ ½``
    (since ``‖U_{k+1}‖ ≤ ‖U_k‖ ‖A‖ h / (k + 1)``)."""
    arg = float(np.linalg.norm(A, 2)) * h
    if not np.isfinite(arg) or arg > _MAX_SERIES_ARGUMENT:
        raise ModelError(f"closed-loop matrix too large for the step: ‖Ã‖ Δ = {arg!r}")
    last = max(10, int(np.ceil(2.0 * arg)) + 2)
    term = np.array(C, dtype=float)
    terms = [term]
    for k in range(1, last + 1):
        term = term @ (A * h) / k
        terms.append(term)
    x = arg / (last + 1)
    return terms, _spectral_norm(term) * x / (1.0 - x)


def _spectral_norm(M) -> float:
    """``‖M‖₂`` of a matrix (d, k): for a single row or column its Euclidean norm (the same
    number, without a singular value decomposition)."""
    if min(M.shape) == 1:
        return float(np.sqrt(np.sum(M * M)))
    return float(np.linalg.norm(M, 2))


def drift_bound(C, A, h: float) -> float:
    """Certified ``κ ≥ max_{0 ≤ τ ≤ h} ‖C (e^{Aτ} − I)‖`` (spectral norm; h in s).

    ``C (e^{Aτ} − I) = Σ_{k≥1} C A^k τ^k / k!``, bounded term by term at τ = h.
    """
    terms, tail = _series(C, A, h)
    total = sum(_spectral_norm(t) for t in terms[1:]) + tail
    return total * (1 + BOUND_RTOL)


def chord_weights(C, A, dt: float) -> np.ndarray:
    """Per-component weights ``w`` (2n,) in s: the mean's distance from its chord over a step
    of ``dt`` s is at most ``dt²/8 ‖C A v‖ + Σ_i w_i |v_i|`` for ``v = ẏ(t_j)`` (units of v).

    With ``Φ(s) = ∫₀ˢ e^{Aτ} dτ``, ``μ(t_j+s) − chord(s) = C (Φ(s) − s/Δ Φ(Δ)) v`` ``=
    Σ_{k≥2} C A^{k−1} v (s^k − s Δ^{k−1}) / k!``. The k = 2 term is ``s(s − Δ)/2 · μ̈(t_j)``
    (at most Δ²/8 ‖μ̈‖); for k ≥ 3, ``|s^k − sΔ^{k−1}| ≤ c_k Δ^k`` with
    ``c_k = max_{u∈[0,1]} (u − u^k) = k^{−1/(k−1)} (1 − 1/k)``, so column i contributes at most
    ``Δ Σ_{k≥3} c_k ‖U_{k−1} e_i‖ / k`` with ``U_m = C (AΔ)^m / m!``; the tail of the series
    (``c_k / k ≤ 1``) is added to every column.
    """
    terms, tail = _series(C, A, dt)
    weights = np.zeros(A.shape[0])
    for m in range(2, len(terms)):
        k = m + 1
        u = k ** (-1.0 / (k - 1))
        weights += u * (1.0 - 1.0 / k) / k * np.linalg.norm(terms[m], axis=0)
    return dt * (weights + tail) * (1 + BOUND_RTOL)


def slowest_visible_rate(loop: ClosedLoop, *, rtol: float = 1e-6) -> float:
    """Decay rate (1/s) of the slowest mode of Ã that the configuration C̃ sees.

    A mode that C̃ does not see (a quadrotor's weakly regularised yaw) cannot delay a
    collision, so it must not set the horizon.
    """
    eigvals, eigvecs = np.linalg.eig(loop.A_aug)
    C_aug = loop.C_aug
    visible = []
    for lam, vec in zip(eigvals, eigvecs.T, strict=False):
        if np.linalg.norm(C_aug @ vec) > rtol * np.linalg.norm(vec) * max(
            1.0, np.linalg.norm(C_aug)
        ):
            visible.append(-lam.real)
    if not visible:
        raise ModelError(f"{loop.model.name}: no mode of the closed loop reaches the configuration")
    rate = min(visible)
    if rate <= 0:
        raise ModelError(f"{loop.model.name}: closed loop is not stable (rate {rate:.3g})")
    return rate


@dataclass(frozen=True)
class ConfigurationMetric:
    """The Mahalanobis metric ``W(t_j) = (Σ_q(t_j) + floor · I)⁻¹`` of the tables (m⁻²).

    ``W`` (J, d, d) symmetric; ``w`` (J, d) its eigenvalues (ascending) and ``U`` (J, d, d) the
    eigenvectors (columns); ``sqrt_w_min``/``sqrt_w_max`` (J,) = √λ_min(W), √λ_max(W), which
    bracket the Mahalanobis distance by the Euclidean one: ``d_E √λ_min ≤ D ≤ d_E √λ_max``.
    """

    W: np.ndarray
    w: np.ndarray
    U: np.ndarray
    sqrt_w_min: np.ndarray
    sqrt_w_max: np.ndarray

    @functools.cached_property
    def max_condition(self) -> float:
        """``max_j √λ_max / √λ_min``: the largest ratio of the bracket (kept with the metric,
        which relative tables of the same covariances share)."""
        return float(np.max(self.sqrt_w_max / self.sqrt_w_min))

    @functools.cached_property
    def sigma_max(self) -> float:
        """``max_j σ_max(Σ_q(t_j)) = 1 / min_j √λ_min(W(t_j))`` (m), with the bracket's numbers."""
        return 1.0 / float(np.min(self.sqrt_w_min))


@dataclass(frozen=True)
class BetweenSamples:
    """What bounds the mean and covariance between ``t_j`` and ``t_{j+1}``, j = 0 … N − 1
    (N steps of Δ s; docs/method.md §4, "Between tabulated times").

    ``accel_x`` (N, d, n), ``accel_c`` (N, d, d): ``μ̈(t_j) = accel_x[j] x̂ + accel_c[j] c``
    (m/s², the flow's acceleration just after ``t_j``). The higher-order terms: with
    ``δ = x̂ − steady_map c`` (n,), the estimate's offset from the steady state at c, and
    ``ŷ_∞ = steady c``, ``ẏ(t_j) = Ã F^j [I; I] δ + (Ã F^j ε + Ã ŷ_∞ + B̃) c`` (``ε = [I; I]
    steady_map − steady``, 0 in exact arithmetic), so ``Σ_i w_i |ẏ_i(t_j)| ≤ rate_gain[j] · |δ|
    + rate_offset[j] ‖c‖`` (m; ``w`` from ``chord_weights``; ``rate_gain`` (N, n) holds
    ``Σ_i w_i |(Ã F^j [I; I])_{i m}|``, ``rate_offset`` (N,)). The mean is within ``e_j =
    chord_scale ‖μ̈(t_j)‖ + rate_gain[j] · |δ| + rate_offset[j] ‖c‖`` (m) of the chord on the
    whole step,
    ``chord_scale = Δ²/8`` (s²). ``Sigma_bar`` (N, d, d): ``Σ̄_j ⪰ Σ_q(t)`` for every t in the
    step (m²). ``initial_rows`` (N, d, n) = ``C̃ Φ(t_j) [I; 0]``, how an initial estimation
    error reaches the configuration, and ``initial_drift`` (N,) bounds its change over the step
    in spectral norm (both for ``with_initial_covariance_change``). ``grid_covariance`` is the
    ``Σ_q`` these were built with: an obstacle refuses tables whose ``Sigma_q`` is another.
    """

    accel_x: np.ndarray
    accel_c: np.ndarray
    steady_map: np.ndarray
    rate_gain: np.ndarray
    rate_offset: np.ndarray
    chord_scale: float
    Sigma_bar: np.ndarray
    initial_rows: np.ndarray
    initial_drift: np.ndarray
    grid_covariance: np.ndarray

    def rate_term(self, x_hat: np.ndarray, targets: np.ndarray) -> np.ndarray:
        """``rate_gain[j] · |δ| + rate_offset[j] ‖c‖`` (N, k) in m, the higher-order part."""
        delta = np.abs(x_hat[:, None] - self.steady_map @ targets.T)  # (n, k)
        norm_c = np.sqrt(np.einsum("ka,ka->k", targets, targets))
        out = self.rate_gain @ delta
        out += self.rate_offset[:, None] * norm_c
        return out

    def chord_error(self, x_hat: np.ndarray, targets: np.ndarray) -> np.ndarray:
        """``e_j`` (N, k) in m for ``x_hat`` (n,) and ``targets`` (k, d)."""
        N, d, _ = self.accel_x.shape
        acc = (self.accel_c.reshape(N * d, d) @ targets.T).reshape(N, d, -1)
        acc += (self.accel_x @ x_hat)[:, :, None]
        err = self.chord_scale * np.sqrt(np.einsum("jak,jak->jk", acc, acc))
        return err + self.rate_term(x_hat, targets)

    def paired_chord_errors(self, x_hats: np.ndarray, targets: np.ndarray) -> np.ndarray:
        """``e_j`` (N, B) in m of B loops at once, loop b at estimate ``x_hats[b]`` (B, n)
        under target ``targets[b]`` (B, d) (``chord_error`` of each pair)."""
        N, d, n = self.accel_x.shape
        acc = (self.accel_c.reshape(N * d, d) @ targets.T).reshape(N, d, -1)
        acc += (self.accel_x.reshape(N * d, n) @ x_hats.T).reshape(N, d, -1)
        err = self.chord_scale * np.sqrt(np.einsum("jak,jak->jk", acc, acc))
        delta = np.abs(x_hats.T - self.steady_map @ targets.T)  # (n, B)
        norm_c = np.sqrt(np.einsum("ka,ka->k", targets, targets))
        return err + self.rate_gain @ delta + self.rate_offset[:, None] * norm_c


@dataclass(frozen=True)
class PredictionTables:
    """Tabulated CF (J, d, n), CG (J, d, d), Σ_q (J, d, d) at ``times`` (J,) seconds.

    The last entry is ``t = ∞`` (``times[-1] == inf``). ``step`` holds the exact one-step
    transition ``(F, G, Q)`` of the augmented state over ``time_step`` seconds, which the
    exact Monte Carlo sampler reuses. ``between`` (``BetweenSamples`` or None) bounds the mean
    and covariance between the tabulated times.
    """

    times: np.ndarray
    CF: np.ndarray
    CG: np.ndarray
    Sigma_q: np.ndarray
    time_step: float
    horizon: float
    step: tuple[np.ndarray, np.ndarray, np.ndarray]
    between: BetweenSamples | None = None

    @property
    def num_times(self) -> int:
        """J, the number of tabulated times (the ∞ entry included)."""
        return self.times.shape[0]

    @functools.cached_property
    def metric(self) -> ConfigurationMetric:
        """The metric ``(Σ_q + COVARIANCE_FLOOR · I)⁻¹`` and its eigendecomposition.

        Computed on first use and kept on this tables object (``cached_property`` stores it in
        the instance's ``__dict__``, which a frozen dataclass allows), so every LQG-Obstacle
        built on the same tables shares it; ``dataclasses.replace`` makes new tables and hence
        a new metric.
        """
        d = self.Sigma_q.shape[-1]
        W = np.linalg.inv(self.Sigma_q + COVARIANCE_FLOOR * np.eye(d))
        W = 0.5 * (W + np.swapaxes(W, 1, 2))
        w, U = np.linalg.eigh(W)
        return ConfigurationMetric(W, w, U, np.sqrt(w[:, 0]), np.sqrt(w[:, -1]))

    @functools.cached_property
    def between_metric(self) -> ConfigurationMetric:
        """The metric of the grid (J entries, as ``metric``) followed by that of ``Σ̄_j +
        COVARIANCE_FLOOR · I`` (N entries): index ``J + j`` is step j's. Kept like ``metric``."""
        if self.between is None:
            raise ModelError("these prediction tables carry no between-sample bounds")
        grid = self.metric
        d = self.Sigma_q.shape[-1]
        W = np.linalg.inv(self.between.Sigma_bar + COVARIANCE_FLOOR * np.eye(d))
        W = 0.5 * (W + np.swapaxes(W, 1, 2))
        w, U = np.linalg.eigh(W)
        return ConfigurationMetric(
            np.concatenate([grid.W, W]),
            np.concatenate([grid.w, w]),
            np.concatenate([grid.U, U]),
            np.concatenate([grid.sqrt_w_min, np.sqrt(w[:, 0])]),
            np.concatenate([grid.sqrt_w_max, np.sqrt(w[:, -1])]),
        )

    def scaled_covariance(self, factor: float):
        """These tables with every covariance (``Sigma_q`` and ``Σ̄_j``) times ``factor`` > 0:
        ``Σ_q(t) ⪯ Σ̄_j`` stays true (for tests and noise-scale studies)."""
        factor = float(factor)
        if not (np.isfinite(factor) and factor > 0):
            raise ModelError(f"covariance factor must be positive, got {factor!r}")
        sigma = self.Sigma_q * factor
        if self.between is None:
            return dataclasses.replace(self, Sigma_q=sigma)
        between = dataclasses.replace(
            self.between, Sigma_bar=self.between.Sigma_bar * factor, grid_covariance=sigma
        )
        return dataclasses.replace(self, Sigma_q=sigma, between=between)

    def with_initial_covariance_change(self, Sigma_q: np.ndarray, dP: np.ndarray):
        """These tables with ``Sigma_q`` (J, d, d) for the initial covariance changed by ``dP``
        (n, n), with ``Σ̄_j`` updated soundly: ``r(t) dP r(t)ᵀ ⪯ r(t) dP₊ r(t)ᵀ`` ``⪯ (1 + α)
        r_j dP₊ r_jᵀ + (1 + 1/α) ε_j² ‖dP₊‖ I`` on step j (``r_j = initial_rows[j]``,
        ``ε_j = initial_drift[j]``, ``dP₊`` the positive part of dP, any α > 0)."""
        if self.between is None:
            return dataclasses.replace(self, Sigma_q=Sigma_q)
        b = self.between
        dP = 0.5 * (np.asarray(dP, dtype=float) + np.asarray(dP, dtype=float).T)
        lam, vec = np.linalg.eigh(dP)
        lam = np.maximum(lam, 0.0)
        root = vec * np.sqrt(lam)  # dP₊ = root rootᵀ
        top = float(lam.max())
        grid = b.initial_rows @ root  # (N, d, n)
        near = np.einsum("jan,jbn->jab", grid, grid)
        scale = np.sqrt(np.linalg.eigvalsh(near)[:, -1])  # ‖r_j dP₊^½‖
        drift = b.initial_drift * np.sqrt(top)  # ≥ ‖(r(t) − r_j) dP₊^½‖
        d = Sigma_q.shape[-1]
        # (1 + α) a² + (1 + 1/α) e² is least at α = e / a: (a + e)², split over the two terms.
        alpha = np.where(scale > 0, drift / np.maximum(scale, 1e-300), 1.0)
        extra = (1 + alpha)[:, None, None] * near + (
            np.where(drift > 0, (1 + 1 / np.maximum(alpha, 1e-300)) * drift**2, 0.0)[:, None, None]
            * np.eye(d)
        )
        sigma_bar = b.Sigma_bar + extra * (1 + BOUND_RTOL)
        between = dataclasses.replace(b, Sigma_bar=sigma_bar, grid_covariance=Sigma_q)
        return dataclasses.replace(self, Sigma_q=Sigma_q, between=between)

    @functools.cached_property
    def _between_rows(self):
        """Rows (R, n) and (R, d), coordinate-major, of the chords' midpoints with the ∞ mean
        (d (N + 1)), their half-vectors (d N) and ``u = (δ, c)`` (n + d), stacked for one
        product with ``x̂`` and one with c; and gains (N, n + d) with ``e_j ≤ gains[j] · |u|``.

        ``μ̈(t_j) = accel_x[j] x̂ + accel_c[j] c = accel_x[j] δ + (accel_x[j] steady_map +
        accel_c[j]) c``, so ``‖μ̈(t_j)‖ ≤ Σ_m ‖accel_x[j] e_m‖ |δ_m| + Σ_a ‖(accel_x[j]
        steady_map + accel_c[j]) e_a‖ |c_a|``; the rate term adds ``rate_gain`` on ``|δ|`` and
        ``rate_offset`` on each ``|c_a|`` (``‖c‖ ≤ Σ_a |c_a|``)."""
        b = self.between
        J, d, n = self.CF.shape
        rows = []
        for table, u in (
            (self.CF, np.vstack([np.eye(n), np.zeros((d, n))])),
            (self.CG, np.vstack([-b.steady_map, np.eye(d)])),
        ):
            mid = np.concatenate([0.5 * (table[1:-1] + table[:-2]), table[-1:]])
            half = 0.5 * (table[1:-1] - table[:-2])
            parts = [np.moveaxis(m, 1, 0).reshape(-1, m.shape[-1]) for m in (mid, half)]
            rows.append(np.ascontiguousarray(np.concatenate([*parts, u])))
        acc_c = b.accel_x @ b.steady_map + b.accel_c  # (N, d, d)
        gains = np.hstack(
            [
                b.chord_scale * np.linalg.norm(b.accel_x, axis=1) + b.rate_gain,
                b.chord_scale * np.linalg.norm(acc_c, axis=1) + b.rate_offset[:, None],
            ]
        )
        return rows[0], rows[1], np.ascontiguousarray(gains * (1 + BOUND_RTOL))

    @functools.cached_property
    def _metric_memo(self) -> OrderedDict:
        """Metrics of other tables on these times, by their covariances (``share_metrics``)."""
        return OrderedDict()

    def share_metrics(self, other: PredictionTables) -> None:
        """Give ``other`` (tables derived from these, e.g. relative tables with an obstacle's
        covariance added) its ``metric`` and ``between_metric``, computed once per distinct
        ``other.Sigma_q`` and ``Σ̄_j`` and memoised here (the last ``METRIC_MEMO_SIZE``): two
        robots' covariances do not change from cycle to cycle, so a robot's test of another
        costs no eigendecomposition after the first. The same covariances give the same
        metrics, bit for bit."""
        b = other.between
        key = (other.Sigma_q.tobytes(), None if b is None else b.Sigma_bar.tobytes())
        found = self._metric_memo.get(key)
        if found is None:
            found = (other.metric, None if b is None else other.between_metric)
            self._metric_memo[key] = found
            while len(self._metric_memo) > METRIC_MEMO_SIZE:
                self._metric_memo.popitem(last=False)
        else:
            self._metric_memo.move_to_end(key)
            vars(other)["metric"] = found[0]
            if found[1] is not None:
                vars(other)["between_metric"] = found[1]

    def padded_between_rows(self, cf_column: np.ndarray, rate_column: np.ndarray):
        """``_between_rows`` of these tables with one more state component appended: its CF
        column ``cf_column`` (J, d), a zero ``accel_x`` column, its ``rate_gain`` column
        ``rate_column`` (N,) and a zero row of ``steady_map`` (the relative tables of
        ``core.moving.moving``). Equal to computing them afresh on the padded tables, from these
        tables' own rows (computed once) and the new column: the robot's part is not redone
        each cycle."""
        rows_x, new_c, gains = self._padded_rows
        J, d, n = self.CF.shape
        N = J - 2
        col = np.asarray(cf_column, dtype=float)
        mid = np.concatenate([0.5 * (col[1:-1] + col[:-2]), col[-1:]])  # (N + 1, d)
        half = 0.5 * (col[1:-1] - col[:-2])  # (N, d)
        head = d * (2 * N + 1)
        new_x = rows_x.copy()
        new_x[: d * (N + 1), n] = mid.T.reshape(-1)  # the column, coordinate-major
        new_x[d * (N + 1) : head, n] = half.T.reshape(-1)
        new_gains = np.empty((gains.shape[0], gains.shape[1] + 1))
        new_gains[:, :n] = gains[:, :n]
        new_gains[:, n] = np.asarray(rate_column, dtype=float) * (1 + BOUND_RTOL)
        new_gains[:, n + 1 :] = gains[:, n:]
        return new_x, new_c, new_gains

    @functools.cached_property
    def _padded_rows(self):
        """What ``padded_between_rows`` shares between its calls: the rows for ``x̂`` with a
        zero column appended (its new column is written into a copy), the rows for c (the
        same for every appended column) and ``_between_rows``' gains."""
        rows_x, rows_c, gains = self._between_rows
        J, d, n = self.CF.shape
        head = d * (2 * (J - 2) + 1)
        u_x = np.vstack([np.eye(n + 1), np.zeros((d, n + 1))])
        u_c = np.vstack([-self.between.steady_map, np.zeros((1, d)), np.eye(d)])
        new_x = np.vstack([np.hstack([rows_x[:head], np.zeros((head, 1))]), u_x])
        new_c = np.vstack([rows_c[:head], u_c])
        return np.ascontiguousarray(new_x), np.ascontiguousarray(new_c), gains

    def between_values(self, x_hat: np.ndarray, targets: np.ndarray):
        """The chords of the mean path for ``x_hat`` (n,) and ``targets`` (k, d): ``(mid
        (d, N + 1, k), half (d, N, k), e (N, k))`` in m, the chords' midpoints followed by the
        ∞ mean, their half-vectors ``(μ(t_{j+1}) − μ(t_j)) / 2`` and a bound on the chord
        error, ``gains · |u|`` of ``_between_rows`` (at least ``BetweenSamples.chord_error``),
        from one product (the selector's hot path)."""
        rows_x, rows_c, gains = self._between_rows
        J, d, _ = self.CF.shape
        N = J - 2
        k = targets.shape[0]
        vals = rows_c @ targets.T
        vals += (rows_x @ x_hat)[:, None]
        mid = vals[: d * (N + 1)].reshape(d, N + 1, k)
        half = vals[d * (N + 1) : d * (2 * N + 1)].reshape(d, N, k)
        err = gains @ np.abs(vals[d * (2 * N + 1) :])
        return mid, half, err

    def means(self, x_hat: np.ndarray, targets: np.ndarray) -> np.ndarray:
        """Means ``μ(t_j, c_i)`` (J, k, d) for ``x_hat`` (n,) and ``targets`` (k, d)."""
        return np.moveaxis(self.means_cm(x_hat, targets), 0, -1)

    def means_cm(self, x_hat: np.ndarray, targets: np.ndarray, times=None) -> np.ndarray:
        """Coordinate-major means (d, J, k): the layout of the vectorised hot path.

        ``times``: optional indices into the table (a subset of the J times).
        """
        CF, CG = (self.CF, self.CG) if times is None else (self.CF[times], self.CG[times])
        J, d, _ = CG.shape
        offset = CF @ x_hat  # (J, d)
        cm = (CG.reshape(J * d, d) @ targets.T).reshape(J, d, -1).transpose(1, 0, 2)
        return cm + offset.T[:, :, None]


def prediction_tables(
    loop: ClosedLoop,
    *,
    time_step: float = DEFAULT_TIME_STEP,
    horizon: float | None = None,
) -> PredictionTables:
    """Tabulate the closed loop's prediction on ``0, Δ, …, T`` and at ``t = ∞``.

    ``horizon=None`` chooses ``T = max(4 s, 3 / rate)`` from the slowest mode of Ã visible in
    the configuration (for the planar robot: 4.24 s, about the paper's 4 s), rounded up to a
    whole number of steps. ``time_step`` Δ is in seconds.
    """
    if not (np.isfinite(time_step) and time_step > 0):
        raise ModelError(f"time_step must be positive, got {time_step!r}")
    if horizon is None:
        horizon = max(MIN_HORIZON, HORIZON_TIME_CONSTANTS / slowest_visible_rate(loop))
    if not (np.isfinite(horizon) and horizon > 0):
        raise ModelError(f"horizon must be positive, got {horizon!r}")
    num_steps = int(np.ceil(horizon / time_step - 1e-9))
    A, B, M = loop.A_aug, loop.B_aug, loop.M_aug
    n = A.shape[0] // 2
    step = discrete_step(A, B, M, time_step)
    Y0 = np.zeros_like(A)
    Y0[:n, :n] = loop.P
    return tables_from_step(
        step,
        loop.C_aug,
        Y0,
        num_steps=num_steps,
        time_step=time_step,
        CG_inf=loop.C_aug @ np.linalg.solve(-A, B),
        Y_inf=RealContinuousLyapunovEquation(A.T, M),
        generator=(A, B, M),
    )


@dataclasses.dataclass(frozen=True)
class FlowBounds:
    """What ``between_samples`` needs of the flow ``(Ã, B̃, M̃)`` alone, whatever the tables.

    ``F_h`` (2n, 2n), ``Q_h`` (2n, 2n): the exact step of ``h = time_step / substeps`` s;
    ``kappa_h``, ``kappa_step``: ``drift_bound`` over h and over the whole step (no unit: a
    spectral norm); ``q_h``: ``λ_max(C̃ Q_h C̃ᵀ)`` (m²); ``weights`` (2n,): ``chord_weights``
    (s). A robot whose cells share one flow (the quadrotor's hovers) computes them once.
    """

    generator: tuple
    time_step: float
    substeps: int
    F_h: np.ndarray
    Q_h: np.ndarray
    kappa_h: float
    kappa_step: float
    q_h: float
    weights: np.ndarray


def flow_bounds(generator, C_aug, *, time_step: float, substeps: int = BETWEEN_SUBSTEPS):
    """``FlowBounds`` of the flow ``generator = (Ã, B̃, M̃)`` seen through ``C_aug`` (d, 2n),
    for steps of ``time_step`` s cut in ``substeps``."""
    A_f, B_f, M_f = (np.asarray(a, dtype=float) for a in generator)
    C_aug = np.asarray(C_aug, dtype=float)
    h = time_step / substeps
    F_h, _, Q_h = discrete_step(A_f, B_f, M_f, h)
    return FlowBounds(
        generator=(A_f, B_f, M_f),
        time_step=float(time_step),
        substeps=int(substeps),
        F_h=F_h,
        Q_h=Q_h,
        kappa_h=drift_bound(C_aug, A_f, h),
        kappa_step=drift_bound(C_aug, A_f, time_step),
        q_h=float(np.linalg.eigvalsh(C_aug @ Q_h @ C_aug.T)[-1]),
        weights=chord_weights(C_aug, A_f, time_step),
    )


def _covariance_envelope(bounds: FlowBounds, C_aug, Y, substeps: int) -> np.ndarray:
    """``Σ̄_j = β B_ref`` (N, d, d) m² (``between_samples``' doc): the envelope ``B_m`` of each
    sub-step of each step from ``Y`` (N, 2n, 2n), ``B_ref`` the middle sub-step's (floored) and
    ``β`` (with its round-off margin) the largest ``λ_max(B_ref⁻¹ B_m)``."""
    d = C_aug.shape[0]
    F_h, Q_h, kappa_h, q_h = bounds.F_h, bounds.Q_h, bounds.kappa_h, bounds.q_h
    eye = np.eye(d)
    Ym = np.array(Y, dtype=float)
    envelope = []
    for _ in range(substeps):
        S = C_aug @ Ym @ C_aug.T
        S = 0.5 * (S + np.swapaxes(S, 1, 2))
        lam_S = np.linalg.eigvalsh(S)
        c = kappa_h**2 * np.sqrt(np.einsum("jab,jab->j", Ym, Ym))  # ‖Y‖_F ≥ ‖Y‖
        # (1 + α) S + (1 + 1/α) c I with α = √(c / λ_min(S)): (1 + α) S + (c + √(c λ_min)) I.
        lam_min = np.maximum(lam_S[:, 0], COVARIANCE_FLOOR)
        alpha = np.sqrt(c / lam_min)
        envelope.append(
            (1 + alpha)[:, None, None] * S + (c + np.sqrt(c * lam_min) + q_h)[:, None, None] * eye
        )
        Ym = F_h @ Ym @ F_h.T + Q_h
    ref = envelope[substeps // 2] + COVARIANCE_FLOOR * eye
    chol = np.linalg.cholesky(ref)
    beta = np.ones(ref.shape[0])
    for Bm in envelope:
        X = np.linalg.solve(chol, np.swapaxes(np.linalg.solve(chol, Bm), 1, 2))
        beta = np.maximum(beta, np.linalg.eigvalsh(0.5 * (X + np.swapaxes(X, 1, 2)))[:, -1])
    return (beta * (1 + BOUND_RTOL))[:, None, None] * ref


def between_samples(
    generator,
    C_aug,
    powers,
    Gamma,
    Y,
    steady,
    *,
    time_step: float,
    substeps: int = BETWEEN_SUBSTEPS,
    bounds: FlowBounds | None = None,
) -> BetweenSamples:
    """``BetweenSamples`` for the flow ``ẏ = Ã y + B̃ c + m̃`` (``generator = (Ã, B̃, M̃)``)
    that runs on each step ``[t_j, t_{j+1}]`` from the tabulated state at ``t_j``.

    ``powers`` (N, 2n, 2n) = ``F^j`` of the tables' one-step transition, ``Gamma`` (N, 2n, d):
    ``ŷ(t_j) = F^j [I; I] x̂ + Gamma[j] c``; ``Y`` (N, 2n, 2n) the covariance of y at ``t_j``,
    all just after ``t_j`` (for the quadrotor, after the frame's update); ``steady`` (2n, d):
    ``ŷ_∞ = steady c``, a fixed point of the step (``Gamma[j] = (I − F^j) steady``).
    ``time_step`` Δ in s.

    The covariance envelope: on a sub-step of ``h = Δ / substeps`` from ``Y_m``,
    ``Σ_q = C̃ e^{Ãτ} Y_m e^{Ãᵀτ} C̃ᵀ + C̃ Q(τ) C̃ᵀ``, and with ``‖C̃ (e^{Ãτ} − I)‖ ≤ κ_h``
    (``drift_bound``) and ``Q(τ) ⪯ Q(h)``, ``Σ_q ⪯ (1 + α) C̃ Y_m C̃ᵀ + ((1 + 1/α) κ_h² ‖Y_m‖ +
    λ_max(C̃ Q(h) C̃ᵀ)) I =: B_m``; then ``Σ̄_j = β B_ref`` with ``β = max_m λ_max(B_ref⁻¹ B_m)``.
    ``bounds``: ``flow_bounds(generator, C_aug, time_step=time_step, substeps=substeps)``
    computed beforehand (the same numbers; None: computed here).
    """
    C_aug = np.asarray(C_aug, dtype=float)
    if bounds is None:
        bounds = flow_bounds(generator, C_aug, time_step=time_step, substeps=substeps)
    elif bounds.time_step != float(time_step) or bounds.substeps != int(substeps):
        raise ModelError(
            f"flow bounds for steps of {bounds.time_step} s / {bounds.substeps}, "
            f"tables of {time_step} s / {substeps}"
        )
    n = C_aug.shape[1] // 2
    Psi = powers[:, :, :n]
    sigma_bar = _covariance_envelope(bounds, C_aug, Y, substeps)
    return dataclasses.replace(
        chord_terms(bounds, C_aug, powers, Gamma, steady, time_step=time_step),
        Sigma_bar=0.5 * (sigma_bar + np.swapaxes(sigma_bar, 1, 2)),
        initial_drift=bounds.kappa_step * np.linalg.norm(Psi, ord=2, axis=(1, 2)),
    )


def chord_terms(bounds: FlowBounds, C_aug, powers, Gamma, steady, *, time_step: float):
    """The chord terms of ``between_samples`` for the rows ``C_aug`` (r, 2n) of the flow of
    ``bounds`` (its generator and weights): the accelerations, the rate terms and the initial
    rows, as a ``BetweenSamples`` whose covariance envelope, grid covariance and initial
    drift are left empty (``between_samples`` adds its Loewner envelope; the region obstacle
    its row-by-row one). ``powers``, ``Gamma``, ``steady`` and ``time_step`` as there."""
    A_f, B_f, _ = bounds.generator
    n = C_aug.shape[1] // 2
    stack = np.vstack([np.eye(n), np.eye(n)])
    V = A_f @ (powers @ stack)  # (N, 2n, n): ẏ(t_j) = V x̂ + W c
    W = A_f @ Gamma + B_f
    CA = C_aug @ A_f
    weights = bounds.weights
    # ẏ(t_j) = Ã F^j (ŷ(0) − ŷ_∞) + (Ã ŷ_∞ + B̃) c, ŷ(0) − ŷ_∞ = [I; I] δ + ε c.
    steady = np.asarray(steady, dtype=float)
    steady_map = steady[:n]
    eps = stack @ steady_map - steady
    rate_gain = np.einsum("i,jim->jm", weights, np.abs(V))
    residual = A_f @ powers @ eps + (A_f @ steady + B_f)  # (N, 2n, d)
    rate_offset = np.sqrt(np.einsum("jim,jim->ji", residual, residual)) @ weights
    return BetweenSamples(
        accel_x=CA @ V,
        accel_c=CA @ W,
        steady_map=steady_map,
        rate_gain=rate_gain * (1 + BOUND_RTOL),
        rate_offset=rate_offset * (1 + BOUND_RTOL),
        chord_scale=time_step**2 / 8.0,
        Sigma_bar=np.empty(0),
        initial_rows=C_aug @ powers[:, :, :n],
        initial_drift=np.empty(0),
        grid_covariance=np.empty(0),
    )


def tables_from_step(
    step,
    C_aug,
    Y0,
    *,
    num_steps: int,
    time_step: float,
    CG_inf,
    Y_inf,
    generator=None,
    bounds: FlowBounds | None = None,
) -> PredictionTables:
    """Tables from the exact one-step transition ``step = (F, G, Q)`` of the augmented state.

    ``C_aug`` (d, 2n) = [C, 0]; ``Y0`` (2n, 2n) the initial covariance of y = (x, x̂) given
    x̂; ``CG_inf`` (d, d) and ``Y_inf`` (2n, 2n) the limits for the t = ∞ entry. Used by the
    continuous-time loop above and by the quadrotor's sampled-data loop. Only the rows C̃F(t)
    are propagated (d rows instead of 2n) for the tables themselves. ``generator``
    ``(Ã, B̃, M̃)``: the flow between two tabulated times, from which ``between`` is built
    (None: no ``between``); ``bounds`` its ``flow_bounds``, if computed beforehand.
    """
    F_step, G_step, Q_step = step
    d, n2 = C_aug.shape
    n = n2 // 2
    stack = np.vstack([np.eye(n), np.eye(n)])
    times = np.empty(num_steps + 2)
    CF = np.empty((num_steps + 2, d, n))
    CG = np.empty((num_steps + 2, d, d))
    Sigma = np.empty((num_steps + 2, d, d))
    CF_rows = np.array(C_aug, dtype=float)
    CG_t = np.zeros((d, d))
    Y = np.array(Y0, dtype=float)
    for j in range(num_steps + 1):
        times[j] = j * time_step
        CF[j] = CF_rows @ stack
        CG[j] = CG_t
        Sigma[j] = C_aug @ Y @ C_aug.T
        CG_t = CG_t + CF_rows @ G_step
        CF_rows = CF_rows @ F_step
        Y = F_step @ Y @ F_step.T + Q_step
    times[-1] = np.inf
    CF[-1] = 0.0
    CG[-1] = CG_inf
    Sigma[-1] = C_aug @ Y_inf @ C_aug.T
    Sigma = 0.5 * (Sigma + np.swapaxes(Sigma, 1, 2))
    between = None
    if generator is not None:
        # The full augmented state at the start of each step (2n rows: the flow needs them).
        powers = np.empty((num_steps, n2, n2))
        Gamma = np.empty((num_steps, n2, d))
        Ys = np.empty((num_steps, n2, n2))
        power, Gamma_t, Y = np.eye(n2), np.zeros((n2, d)), np.array(Y0, dtype=float)
        for j in range(num_steps):
            powers[j], Gamma[j], Ys[j] = power, Gamma_t, Y
            power, Gamma_t = F_step @ power, F_step @ Gamma_t + G_step
            Y = F_step @ Y @ F_step.T + Q_step
        steady = np.linalg.solve(np.eye(n2) - F_step, G_step)
        between = dataclasses.replace(
            between_samples(
                generator, C_aug, powers, Gamma, Ys, steady, time_step=time_step, bounds=bounds
            ),
            grid_covariance=Sigma,
        )
    return PredictionTables(
        times=times,
        CF=CF,
        CG=CG,
        Sigma_q=Sigma,
        time_step=float(time_step),
        horizon=num_steps * time_step,
        step=(F_step, G_step, Q_step),
        between=between,
    )
