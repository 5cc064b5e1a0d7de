"""The control obstacle (van den Berg et al., ICRA 2012, §VI; docs/method.md, "The control
obstacle"): which targets make the commanded input exceed its limit with probability above p.

Along the predicted closed loop the commanded input is ``u(t) = u0 − L x̂(t) + E c`` (linear
coordinates of the estimate; ``u0`` the steady-state input ū, 0 for a robot linear about the
origin, ``(0, 0, 0, m g)`` for the hovering quadrotor). ``x̂(t)`` is part of the augmented state
``y = (x, x̂)``, so with the input rows ``C_u = [0, −L]`` (m, 2n) of y,

    u(t) ~ N(UF(t) x̂ + UG(t) c + u0, Σ_u(t)),   UF = C_u F [I; I],   UG = C_u G + E,
    Σ_u(t) = C_u Y(t) C_uᵀ,

tabulated exactly like the configuration (``core.model.prediction``), at the same times and from the
same one-step transition. The limit ``input_limit: u_max`` applies to the **total** input that
reaches the plant (the one ``systems.saturation`` clips), component by component: ``|u_i| ≤
u_max_i`` (u_max a number, or one per input component, in the input's units).

Membership. For each component i, instant t and side, ``u_i(t) > u_max_i`` (or ``< −u_max_i``)
is a half-space event of a one-dimensional Gaussian: ``P = Φ((μ_i − u_max_i) / σ_i)``. The
event "some component is beyond its limit at t" is the union of the ``2m`` events; Boole's
inequality bounds its probability by the sum of the ``2m`` tails (``risk``). ``test=
"halfspace"`` gives each (component, side) the share ``p / (2m)``: ``c`` is inside iff at some
time ``|μ_i| + z σ_i > u_max_i`` with ``z = Φ⁻¹(1 − p / (2m))``, i.e. outside the polytope
``{c : −u_max + zσ ≤ UF x̂ + UG c + u0 ≤ u_max − zσ}`` of every time (two half-spaces in c per
component and time). ``test="sum"`` is inside iff the sum of the tails exceeds p (tighter, not a
polytope). If the sum exceeds p some tail exceeds ``p / (2m)``, so ``"sum" ⊆ "halfspace"``, and
outside either set the input is within its limits with probability ≥ 1 − p at every instant
covered. ``p = 1`` tests the mean alone (``z = 0``: the deterministic control obstacle).

Grid and between its times (``between_samples=True``). The input is tabulated on sub-steps of
``h = Δ / refine`` (default 8 per configuration step, from the same exact flow); on sub-step k
its mean stays within ``e_k`` of the chord ``[μ(s_k), μ(s_{k+1})]`` (the certified chord bound
of ``prediction.BetweenSamples``, built for the rows ``C_u``), and ``σ_i(t)² ≤ v_{k,i}``, a
per-component bound from a certified series (``_variance_envelope``). A linear chord takes its
extremes at its end points, so on the whole sub-step ``|μ_i(t)| ≤ max(|μ_i(s_k)|,
|μ_i(s_{k+1})|) + e_k``: the tests above with these in place of ``|μ_i|``, ``σ_i`` cover every
instant of ``[0, T]``. Pairing the sub-step's largest mean with its largest variance is what
costs; finer sub-steps cost less of it. The quadrotor's estimate is predicted *continuously*
between camera frames (its input is not held) and jumps at each update; the input's *mean*
does not jump (x and x̂ have the same mean and the update ``J`` maps ``(m, m)`` to itself), its
covariance does, and the bound of each sub-step is built from the covariance at its start
(just after the update for a frame's first) along the between-frame flow. The ∞ entry is
tested as a point, as for the LQG-Obstacle; between T and ∞ nothing is tested
(docs/method.md, "What is guaranteed").
"""

from __future__ import annotations

import dataclasses
import functools
from dataclasses import dataclass
from typing import Literal

import numpy as np
from pydrake.math import RealContinuousLyapunovEquation, RealDiscreteLyapunovEquation
from scipy.special import ndtr, ndtri

from ...errors import LQGObsError, ModelError
from ..model.linear import ClosedLoop
from ..model.prediction import FlowBounds, PredictionTables, discrete_step, flow_bounds
from ..model.prediction import between_samples as between_samples_of
from .obstacle import validate_probability
from .region import affine_rows, fine_states, same_step, variance_envelope

__all__ = [
    "TESTS",
    "CombinedObstacle",
    "ControlObstacle",
    "InputTables",
    "input_rows",
    "input_tables",
    "split_risk",
    "validate_input_limit",
]

TESTS = ("halfspace", "sum")
#: Sub-steps of the flow per configuration step on which the input is tabulated and bounded.
DEFAULT_REFINE = 8
#: Sub-sub-steps of each of those over which the covariance envelope Σ̄ is built.
BETWEEN_SUBSTEPS_FINE = 2
#: Standard deviations below this (input units) count as 0 in the tail probabilities.
_SD_FLOOR = 1e-150


def input_rows(loop: ClosedLoop) -> np.ndarray:
    """``C_u = [0, −L]`` (m, 2n): the commanded input's deviation from ``E c`` as rows of y."""
    L = np.asarray(loop.L, dtype=float)
    return np.hstack([np.zeros_like(L), -L])


@dataclass(frozen=True)
class InputTables:
    """The commanded input's prediction on a grid ``refine`` times finer than the
    configuration tables' (module doc), K = N · refine sub-steps of ``h = Δ / refine`` s.

    ``tables``: ``PredictionTables`` on the fine times ``s_k = k h`` (k = 0 … K) and ∞, for
    the rows ``C_u``: its ``CF`` (K + 2, m, n) is UF, ``CG`` (K + 2, m, d) + ``feedforward``
    is UG, ``Sigma_q`` (K + 2, m, m) is Σ_u (input units²), and ``between`` bounds the flow on
    each sub-step; ``feedforward`` E (m, d); ``offset`` u0 (m,), the steady-state input;
    ``refine`` the sub-steps per configuration step; ``num_times`` J the configuration
    tables' (``coarse(values)`` maps per-sub-step values to them); ``last_rows`` (m, n):
    ``(C_u Φ(T))[:, :n]``, how an initial estimation error reaches the input at T (the
    earlier rows are ``tables.between.initial_rows``).
    """

    tables: PredictionTables
    feedforward: np.ndarray
    offset: np.ndarray
    refine: int
    num_times: int
    last_rows: np.ndarray

    @property
    def times(self) -> np.ndarray:
        """Fine times (K + 2,) in s, the last one ∞."""
        return self.tables.times

    @property
    def num_inputs(self) -> int:
        """m, the input dimension."""
        return self.tables.CF.shape[1]

    @property
    def UF(self) -> np.ndarray:
        """(K + 2, m, n): the input mean's gain on the estimate x̂ (linear coordinates)."""
        return self.tables.CF

    @functools.cached_property
    def UG(self) -> np.ndarray:
        """(K + 2, m, d): the input mean's gain on the target c (E included)."""
        return self.tables.CG + self.feedforward[None]

    @property
    def Sigma_u(self) -> np.ndarray:
        """(K + 2, m, m): the input's covariance at the fine times (input units²)."""
        return self.tables.Sigma_q

    def means(self, x_hat: np.ndarray, targets: np.ndarray) -> np.ndarray:
        """Input means (K + 2, k, m) at the fine times for x̂ (n,) and targets (k, d)."""
        return affine_rows(self.UF, self.UG, x_hat, targets) + self.offset

    def coarse(self, values: np.ndarray) -> np.ndarray:
        """Per fine time values (K + 2, ...) → (J, ...): the largest over the sub-steps of
        each configuration step ``[t_j, t_{j+1})``, then t = T and ∞."""
        r, K = self.refine, self.times.shape[0] - 2
        steps = values[:K].reshape(K // r, r, *values.shape[1:]).max(axis=1)
        return np.concatenate([steps, values[K:]])

    def with_initial_covariance(self, P_nominal, P) -> InputTables:
        """These tables for the initial estimation-error covariance ``P`` (n, n) instead of
        ``P_nominal`` (a degraded estimate): Σ_u and Σ̄_k updated as the configuration's
        (``PredictionTables.with_initial_covariance_change``)."""
        dP = np.asarray(P, dtype=float) - np.asarray(P_nominal, dtype=float)
        rows = self.tables.between.initial_rows  # (K, m, n); the K-th from the last grid row
        sigma = self.Sigma_u.copy()
        sigma[:-2] += np.einsum("jan,nm,jbm->jab", rows, dP, rows)
        last = self.last_rows
        sigma[-2] += last @ dP @ last.T
        sigma = 0.5 * (sigma + np.swapaxes(sigma, 1, 2))
        return dataclasses.replace(
            self, tables=self.tables.with_initial_covariance_change(sigma, dP)
        )


def _chord_error(b, x_hat, targets) -> np.ndarray:
    """``BetweenSamples.chord_error`` (N, k) for rows of any number m (there m = d is
    assumed): ``h²/8 ‖accel_x[j] x̂ + accel_c[j] c‖ + rate_term``, in the rows' units."""
    acc = affine_rows(b.accel_x, b.accel_c, x_hat, targets)
    err = b.chord_scale * np.sqrt(np.sum(acc * acc, axis=-1))
    return err + b.rate_term(x_hat, targets)


def input_tables(
    loop: ClosedLoop,
    tables: PredictionTables,
    *,
    u_bar=None,
    refine: int = DEFAULT_REFINE,
    between_samples: bool = True,
    bounds: FlowBounds | None = None,
) -> InputTables:
    """``InputTables`` of the loop whose configuration ``tables`` are given.

    ``loop``: its ``L``, ``E``, ``P`` (the estimate's error covariance at t = 0: P⁺ for the
    quadrotor) and ``(A_aug, B_aug, M_aug)``, the flow between two tabulated times (the
    continuous closed loop, or the quadrotor's between-frame flow). ``tables.step`` is the exact
    one-step transition (with the frame's update for the quadrotor); the input tables use the
    same step and horizon, each step cut in ``refine`` sub-steps of the flow (the bound over a
    sub-step pairs the largest mean with the largest variance on it, so finer is tighter).
    ``u_bar`` (m,): the steady-state input u0 (default 0). ``bounds``:
    ``prediction.flow_bounds(flow, input_rows(loop), time_step=Δ / refine,
    substeps=BETWEEN_SUBSTEPS_FINE)`` computed beforehand (the quadrotor's cells share one
    flow); None computes it here.
    """
    refine = int(refine)
    if refine < 1:
        raise ModelError(f"refine must be a whole number >= 1, got {refine!r}")
    C_u = input_rows(loop)
    m, n2 = C_u.shape
    n = n2 // 2
    E = np.asarray(loop.E, dtype=float)
    u0 = np.zeros(m) if u_bar is None else np.asarray(u_bar, dtype=float).reshape(-1)
    if u0.shape != (m,) or not np.all(np.isfinite(u0)):
        raise ModelError(f"u_bar must be {m} finite numbers, got {u_bar!r}")
    flow = tuple(np.asarray(a, dtype=float) for a in (loop.A_aug, loop.B_aug, loop.M_aug))
    dt = tables.time_step
    h = dt / refine
    F, G, Q = tables.step
    if same_step(discrete_step(*flow, dt), tables.step):
        Y_inf = RealContinuousLyapunovEquation(flow[0].T, flow[2])
    else:  # a frame's update between the steps
        Y_inf = RealDiscreteLyapunovEquation(F.T, Q)
    Y0 = np.zeros((n2, n2))
    Y0[:n, :n] = loop.P
    N = tables.num_times - 2
    Phi, Gam, Ys = fine_states(tables.step, discrete_step(*flow, h), Y0, N, refine)
    steady = np.linalg.solve(np.eye(n2) - F, G)
    stack = np.vstack([np.eye(n), np.eye(n)])
    K = N * refine
    times = np.append(np.arange(K + 1) * h, np.inf)
    UF = np.concatenate([C_u @ Phi @ stack, np.zeros((1, m, n))])
    CG = np.concatenate([C_u @ Gam, (C_u @ steady)[None]])
    Y_all = np.concatenate([Ys, Y_inf[None]])
    sigma = C_u @ Y_all @ C_u.T
    sigma = 0.5 * (sigma + np.swapaxes(sigma, 1, 2))
    between = None
    if between_samples:
        if bounds is None:
            bounds = flow_bounds(flow, C_u, time_step=h, substeps=BETWEEN_SUBSTEPS_FINE)
        between = between_samples_of(
            flow,
            C_u,
            Phi[:K],
            Gam[:K],
            Ys[:K],
            steady,
            time_step=h,
            substeps=bounds.substeps,
            bounds=bounds,
        )
        between = dataclasses.replace(
            between,
            Sigma_bar=variance_envelope(flow, C_u, Ys[:K], h),
            grid_covariance=sigma,
        )
    utab = PredictionTables(
        times=times,
        CF=UF,
        CG=CG,
        Sigma_q=sigma,
        time_step=h,
        horizon=K * h,
        step=discrete_step(*flow, h),
        between=between,
    )
    return InputTables(utab, E, u0, refine, tables.num_times, (C_u @ Phi[K])[:, :n])


def validate_input_limit(u_max, num_inputs: int) -> np.ndarray:
    """``u_max`` (a number or ``num_inputs`` numbers, each finite and > 0) as an (m,) array,
    else ``LQGObsError`` naming ``input_limit`` and the value."""
    try:
        arr = np.array(u_max, dtype=float)
    except (TypeError, ValueError, OverflowError) as exc:
        raise LQGObsError(
            f"input_limit must be a number or {num_inputs} numbers, got {u_max!r}"
        ) from exc
    if arr.ndim == 0:
        arr = np.full(num_inputs, float(arr))
    if arr.shape != (num_inputs,):
        raise LQGObsError(
            f"input_limit must be a number or {num_inputs} numbers (one per input), "
            f"got shape {arr.shape}: {u_max!r}"
        )
    if not np.all(np.isfinite(arr)) or np.any(arr <= 0):
        raise LQGObsError(f"input_limit must be finite and > 0, got {u_max!r}")
    return arr


def split_risk(p: float, input_share: float) -> tuple[float, float]:
    """``(p_collision, p_input) = ((1 − s) p, s p)`` for ``input_share`` s in (0, 1): with the
    LQG-Obstacle at p_collision and the control obstacle at p_input, Boole's inequality bounds
    P(collision or input beyond its limit, at an instant) by p."""
    p = validate_probability(p)
    s = float(input_share)
    if not 0.0 < s < 1.0:
        raise LQGObsError(f"input_share must be in (0, 1), got {input_share!r}")
    return (1.0 - s) * p, s * p


class ControlObstacle:
    """The targets whose commanded input exceeds ``u_max`` with probability above ``p`` at some
    instant (module doc), for the input ``tables`` (``InputTables``).

    ``u_max``: a number or one per input (> 0, input units), applied to the total input
    ``u0 + …``; ``p`` in (0, 1]. ``test``: ``"halfspace"`` (share p/(2m) per component and
    side: a polytope in c per time) or ``"sum"`` (the Boole sum of the 2m tails ≤ p).
    ``between_samples``: cover every instant of [0, T] (module doc); False: the grid only.
    Raises ``ModelError`` naming ``input_limit`` when the steady-state input itself is beyond
    the limit (a quadrotor too weak to hover).

    ``contains(x_hat, targets)``: x_hat (n,) in the tables' linear coordinates, targets (k, d)
    → (k,) bool, the argument order of ``LQGObstacle.contains``.
    """

    def __init__(
        self,
        tables: InputTables,
        u_max,
        p: float = 0.01,
        *,
        test: Literal["halfspace", "sum"] = "halfspace",
        between_samples: bool = True,
    ):
        if not isinstance(tables, InputTables):
            raise LQGObsError(f"tables must be InputTables (see input_tables), got {tables!r}")
        if test not in TESTS:
            raise LQGObsError(f"test must be one of {TESTS}, got {test!r}")
        self.tables = tables
        self.num_inputs = tables.num_inputs
        self.u_max = validate_input_limit(u_max, self.num_inputs)
        self.p = validate_probability(p)
        self.test = test
        self.between_samples = bool(between_samples) and tables.tables.between is not None
        over = np.abs(tables.offset) >= self.u_max
        if np.any(over):
            i = int(np.flatnonzero(over)[0])
            raise ModelError(
                f"input_limit {self.u_max[i]:g} is not above the steady-state input "
                f"|u0[{i}]| = {abs(tables.offset[i]):g} (the hover input for a quadrotor): "
                "the robot cannot hold any steady state within it"
            )
        share = self.p / (2 * self.num_inputs)
        self.quantile = float(ndtri(1.0 - share)) if self.p < 1 else 0.0

    # -- inputs ------------------------------------------------------------------------------
    def _check_inputs(self, x_hat, targets):
        n = self.tables.UF.shape[2]
        d = self.tables.UG.shape[2]
        x_hat = np.asarray(x_hat, dtype=float)
        if x_hat.shape != (n,):
            raise LQGObsError(f"x_hat must have shape ({n},), got {x_hat.shape}")
        targets = np.asarray(targets, dtype=float)
        if targets.ndim == 1 and targets.shape == (d,):
            targets = targets[None]
        if targets.ndim != 2 or targets.shape[1] != d:
            raise LQGObsError(f"targets must have shape (k, {d}), got {targets.shape}")
        if not (np.all(np.isfinite(x_hat)) and np.all(np.isfinite(targets))):
            raise LQGObsError("x_hat and targets must be finite")
        return x_hat, targets

    # -- the bounds ------------------------------------------------------------------------
    def _grid(self, x_hat, targets):
        """``|μ_i|`` bound (J, k, m) and σ_i (J, 1, m) at the tabulated times."""
        sd = np.sqrt(np.maximum(np.einsum("jii->ji", self.tables.Sigma_u), 0.0))
        return np.abs(self.tables.means(x_hat, targets)), sd[:, None, :]

    def _steps(self, x_hat, targets):
        """Bounds on each step j (N, k, m) of ``|μ_i(t)|`` and σ_i (N, 1, m) (module doc)."""
        t = self.tables
        b = t.tables.between
        grid = np.abs(t.means(x_hat, targets))
        err = _chord_error(b, x_hat, targets)  # (N, k), input units
        top = np.maximum(grid[:-2], grid[1:-1]) + err[:, :, None]
        sd = np.sqrt(np.einsum("jii->ji", b.Sigma_bar))
        return top, sd[:, None, :]

    def _bounds(self, x_hat, targets):
        """The (mean bound, σ) pairs whose tests decide membership."""
        out = [self._grid(x_hat, targets)]
        if self.between_samples:
            out.append(self._steps(x_hat, targets))
        return out

    def _tails(self, top, sd) -> np.ndarray:
        """Boole sum (..., k) of the 2m tails for ``|μ_i| ≤ top`` and σ_i = ``sd``."""
        s = np.maximum(sd, _SD_FLOOR)
        upper = ndtr((top - self.u_max) / s)
        lower = ndtr((-self.u_max - top) / s)
        return np.minimum(np.sum(upper + lower, axis=-1), 1.0)

    def _flags(self, top, sd) -> np.ndarray:
        """Per time (T, k): the test of the module doc on one (mean bound, σ) pair."""
        if self.test == "halfspace" or self.p >= 1:
            return np.any(top + self.quantile * sd > self.u_max, axis=-1)
        return self._tails(top, sd) > self.p

    # -- membership ------------------------------------------------------------------------
    def contains(self, x_hat, targets) -> np.ndarray:
        """Which of ``targets`` (k, d) are in the control obstacle of ``x_hat`` (n,): (k,)."""
        x_hat, targets = self._check_inputs(x_hat, targets)
        inside = np.zeros(targets.shape[0], dtype=bool)
        for top, sd in self._bounds(x_hat, targets):
            inside |= np.any(self._flags(top, sd), axis=0)
        return inside

    def furthest_free(self, x_hat, targets) -> int:
        """Index of the last of ``targets`` (k, d) outside the control obstacle, or −1."""
        free = np.flatnonzero(~self.contains(x_hat, targets))
        return int(free[-1]) if free.size else -1

    def risk(self, x_hat, targets) -> np.ndarray:
        """Per-time bounds (J, k) of P(some component beyond its limit), at the configuration
        tables' J times: for j < N the largest over the fine times (and, with
        ``between_samples``, the sub-steps) in ``[t_j, t_{j+1})`` of the Boole sum of the 2m
        tails; then t = T and ∞."""
        x_hat, targets = self._check_inputs(x_hat, targets)
        bounds = self._bounds(x_hat, targets)
        risk = self._tails(*bounds[0])
        if len(bounds) > 1:
            risk[:-2] = np.maximum(risk[:-2], self._tails(*bounds[1]))
        return self.tables.coarse(risk)

    def max_risk(self, x_hat, targets) -> np.ndarray:
        """``risk`` maximised over time: (k,)."""
        return self.risk(x_hat, targets).max(axis=0)


class CombinedObstacle:
    """The union of an ``LQGObstacle`` (``collision``) and a ``ControlObstacle`` (``control``)
    of the same loop: a drop-in ``obstacle`` for ``selection.select_target``.

    Each keeps its own guarantee: outside the union, at every covered instant P(collision) ≤
    ``collision.p`` and P(input beyond its limit) ≤ ``control.p``; by Boole P(either) ≤ their
    sum (``split_risk`` chooses the two for a joint bound p). The collision claim is the
    LQG-Obstacle's for the unsaturated linear loop; saturation (the plant clips the input) only
    happens on the event the control obstacle bounds per instant, and its effect on the path
    afterwards is not bounded here.
    """

    def __init__(self, collision, control: ControlObstacle):
        self.collision = collision
        self.control = control
        self.robot = collision.robot
        self.p = collision.p

    def contains(self, x_hat, targets) -> np.ndarray:
        """(k,) bool: inside either obstacle (``x_hat`` (n,), ``targets`` (k, d))."""
        return self.control.contains(x_hat, targets) | self.collision.contains(x_hat, targets)

    def furthest_free(self, x_hat, targets) -> int:
        """Index of the last target (k, d) outside both, or −1: the control test screens all
        the targets (cheap), the LQG-Obstacle searches only those it leaves free."""
        targets = np.asarray(targets, dtype=float)
        free = np.flatnonzero(~self.control.contains(x_hat, targets))
        if free.size == 0:
            return -1
        found = self.collision.furthest_free(x_hat, targets[free])
        return int(free[found]) if found >= 0 else -1

    def risk(self, x_hat, targets) -> np.ndarray:
        """Per-time bound (J, k) of P(collision or input beyond its limit): the sum of the two
        obstacles' ``risk`` (same tabulated times), capped at 1."""
        total = self.collision.risk(x_hat, targets) + self.control.risk(x_hat, targets)
        return np.minimum(total, 1.0)
