"""Moving and uncertain obstacles, and several robots (docs/method.md, "Moving obstacles and
several robots"; van den Berg et al., ICRA 2012, §IV for the static test reused here).

The configuration ``q(t) ~ N(μ(t), Σ_q(t))`` and an obstacle whose reference point is
``o(t) ~ N(o(now) + r(t), Σ_o(t))``, independent of q, meet when ``q(t) − r(t) − (o(t) − o(now)
− r(t))`` enters the obstacle's shape at its pose at ``now``. The *relative* configuration
``z(t) = q(t) − o(t) + o(now) ~ N(μ(t) − r(t), Σ_q(t) + Σ_o(t))`` (r the predicted displacement)
is therefore tested, unchanged, by ``LQGObstacle`` against the shape at its pose at ``now``, on
the ``relative_tables``:

* the mean ``μ(t_j) − r(t_j) = [CF_j, −r(t_j)] [x̂; 1] + CG_j c``: one more state component,
  equal to 1, carries the displacement (``extend_estimate``);
* the covariance ``Σ_q(t_j) + Σ_o(t_j)``;
* between tabulated times (``BetweenSamples``): the chord of a difference is the difference of
  the chords, so ``|z(t) − chord_z(t)| ≤ e_j + ε_j`` with ``e_j`` the robot's bound and ``ε_j``
  the obstacle's (``ObstaclePrediction.chord``); the extra state component enters
  ``δ = x̂ − steady_map c`` as exactly 1 (``steady_map``'s extra row is 0), so ``ε_j`` is put in
  ``rate_gain``'s extra column (and the extra column of ``accel_x`` is 0: the obstacle's part of
  the chord error is all in ``ε_j``). ``Σ̄_j + Σ̄_o,j ⪰ Σ_q(t) + Σ_o(t)`` on the step when each
  term dominates its own.

Obstacle motions (``MovingObstacle``): a constant velocity (``ε_j = 0``: a linear function is
its own chord), timed waypoints (piecewise linear: a kink of velocity jump ``Δv`` at ``s`` inside
``[a, b]`` deviates ``|Δv| (s − a)(b − s)/(b − a) ≤ |Δv| Δ/4`` from the chord, and the
deviations of several kinks add), a tracked constant-velocity estimate with covariance
(``Σ_o`` convex in time: ``Σ̄_o,j`` from the two ends), or another robot's broadcast prediction
(``peer_obstacle``: its own tables' mean, ``Σ_q`` and between-sample bounds; the robots of
one model together, ``peer_balls``, tested in one pass by ``core.moving.ball_group``). Beyond the
horizon (the tables' ``t = ∞`` entry) an obstacle whose motion does not end (a non-zero
velocity, a track) is held where the horizon leaves it; the guarantee for such an obstacle
covers the horizon ``[0, T]``, which recedes as the robot re-selects every cycle.

The risk split of a world (``risk_split``, ``core.moving.moving_world``): every event "collision
with obstacle i at t" is bounded through one Gaussian variable. With ``bound="ellipsoid"`` the
static primitives and the *known* moving ones (``Σ_o = 0``) are all tested against the same
robot ellipsoid ``{q : (q − μ)ᵀ Σ_q⁻¹ (q − μ) ≤ r_p²}`` (moved by ``−r(t)``, which moves the
ellipsoid, not its shape), so a collision with any of them means q left that one ellipsoid:
probability ≤ p, no split. An uncertain obstacle has its own variable ``q − o_i``, so Boole's
inequality charges each separately: ``P(any) ≤ p_shared + Σ_i p_i``. With ``bound="halfspace"``
each LQG-Obstacle bounds the sum of its primitives' risks by its own p, and these p add up
(Boole) over the static obstacle and every moving one.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from dataclasses import dataclass
from types import SimpleNamespace

import numpy as np

from ...errors import LQGObsError
from ..geometry.shapes import Ball, Box, Disc, Sphere
from ..model.prediction import BetweenSamples, PredictionTables
from ..obstacle.obstacle import BOUNDS, LQGObstacle, validate_probability

__all__ = [
    "DEFAULT_UNCERTAIN_SHARE",
    "Broadcast",
    "budget_members",
    "MovingBalls",
    "MovingObstacle",
    "ObstaclePrediction",
    "extend_estimate",
    "moving_obstacle_prediction",
    "moving_obstacle_test",
    "peer_balls",
    "peer_obstacle",
    "relative_tables",
    "risk_split",
]

#: Fraction of p given to the uncertain obstacles together when there are any (the rest goes
#: to the static and known moving ones).
DEFAULT_UNCERTAIN_SHARE = 0.5
#: The share of the pairwise budget each of two robots takes when they avoid each other.
RECIPROCAL_RESPONSIBILITY = 0.5
#: Relative margin on the obstacles' bounds for round-off in their evaluation.
_BOUND_RTOL = 1e-9
#: Relative slack of the budget check (round-off of the split's arithmetic).
BUDGET_RTOL = 1e-12


# -- validation --------------------------------------------------------------------------------
def _array(value, name: str, shape: tuple[int, ...]) -> np.ndarray:
    """``value`` as a finite float array of ``shape``, else ``LQGObsError`` naming ``name``."""
    try:
        arr = np.array(value, dtype=float)
    except (TypeError, ValueError, OverflowError) as exc:
        raise LQGObsError(f"{name} must be numbers of shape {shape}, got {value!r}") from exc
    if arr.shape != shape:
        raise LQGObsError(f"{name} must have shape {shape}, got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise LQGObsError(f"{name} must be finite, got {arr.tolist()}")
    return arr


def _scalar(value, name: str, *, minimum: float = -np.inf) -> float:
    try:
        val = float(value)
    except (TypeError, ValueError, OverflowError) as exc:
        raise LQGObsError(f"{name} must be a number, got {value!r}") from exc
    if not (np.isfinite(val) and val >= minimum):
        raise LQGObsError(f"{name} must be finite and >= {minimum}, got {value!r}")
    return val


def _psd(value, name: str, size: int) -> np.ndarray:
    mat = _array(value, name, (size, size))
    scale = max(1.0, float(np.max(np.abs(mat))))
    if not np.allclose(mat, mat.T, atol=1e-9 * scale):
        raise LQGObsError(f"{name} must be symmetric")
    mat = 0.5 * (mat + mat.T)
    if np.linalg.eigvalsh(mat)[0] < -1e-9 * scale:
        raise LQGObsError(f"{name} must be positive semidefinite")
    return mat


def _relative_times(times) -> np.ndarray:
    """Tabulated relative times (J,) s: finite, ≥ 0, increasing, then optionally ∞ at the end."""
    t = np.array(times, dtype=float).reshape(-1)
    finite = t[np.isfinite(t)]
    if t.size == 0 or finite.size == 0 or np.any(np.isnan(t)) or np.any(t < 0):
        raise LQGObsError(f"times must be non-negative seconds, got {t.tolist()}")
    if np.any(np.isinf(t[:-1])) or np.any(np.diff(finite) <= 0):
        raise LQGObsError("times must be increasing, with ∞ only as the last entry")
    return t


def _positive_part(mat: np.ndarray) -> np.ndarray:
    """The positive part (..., d, d) of symmetric matrices: ``U max(λ, 0) Uᵀ``."""
    lam, U = np.linalg.eigh(0.5 * (mat + np.swapaxes(mat, -1, -2)))
    return np.einsum("...ak,...k,...bk->...ab", U, np.maximum(lam, 0.0), U)


# -- an obstacle's prediction ----------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class ObstaclePrediction:
    """An obstacle's predicted motion on a robot's table times.

    ``times`` (J,) s relative to now (the last may be ∞); ``displacement`` (J, d) m of the
    obstacle's reference point from its position now; ``covariance`` (J, d, d) m² of its
    position; ``chord`` (N,) m bounds the displacement's distance from the chord between
    ``t_j`` and ``t_{j+1}`` on step j (N = number of finite times − 1), and
    ``covariance_bound`` (N, d, d) m² dominates the covariance on the whole step (Loewner).
    """

    times: np.ndarray
    displacement: np.ndarray
    covariance: np.ndarray
    chord: np.ndarray
    covariance_bound: np.ndarray

    @property
    def known(self) -> bool:
        """Whether the obstacle's position is deterministic (every covariance is 0)."""
        return not (np.any(self.covariance) or np.any(self.covariance_bound))


@dataclass(frozen=True, eq=False)
class MovingObstacle:
    """A primitive that translates (a box keeps its orientation): ``shape`` (``Disc``,
    ``Sphere`` or ``Box``) at its pose at time ``epoch`` s (default 0, the scenario's start)
    and exactly one motion:

    * ``velocity`` (d,) m/s, constant; optionally uncertain, as a tracked estimate:
      ``covariance`` (2d, 2d) m², m²/s, m²/s² of (position, velocity) at ``epoch`` and
      ``acceleration_noise`` q (m²/s³), the density of the white acceleration after it;
    * ``waypoints`` (w, 1 + d): rows (time s, position of the reference point m), times
      strictly increasing, linear between and held before the first and after the last; the
      shape's centre must be the waypoints' position at ``epoch``;
    * ``predicted``: an ``ObstaclePrediction`` made at ``epoch`` (another robot's broadcast,
      ``peer_obstacle``), valid only for ``now == epoch`` and its own times.

    ``budget_weight`` in (0, 1] scales this obstacle's share of the risk when it is
    uncertain (``risk_split``; two robots avoiding each other use
    ``RECIPROCAL_RESPONSIBILITY``). Errors name the field (``LQGObsError``).
    """

    shape: Ball | Box
    velocity: np.ndarray | None = None
    waypoints: np.ndarray | None = None
    covariance: np.ndarray | None = None
    acceleration_noise: float = 0.0
    epoch: float = 0.0
    predicted: ObstaclePrediction | None = None
    budget_weight: float = 1.0
    name: str = "moving obstacle"

    def __post_init__(self):
        if not isinstance(self.shape, (Ball, Box)):
            raise LQGObsError(f"{self.name}: shape must be a Disc, Sphere or Box")
        d = self.shape.dim
        motions = [m is not None for m in (self.velocity, self.waypoints, self.predicted)]
        if sum(motions) != 1:
            raise LQGObsError(
                f"{self.name}: give exactly one of velocity, waypoints or predicted "
                f"(got {sum(motions)})"
            )
        set_ = object.__setattr__
        set_(self, "epoch", _scalar(self.epoch, f"{self.name}: epoch"))
        set_(
            self,
            "acceleration_noise",
            _scalar(self.acceleration_noise, f"{self.name}: acceleration_noise", minimum=0.0),
        )
        weight = _scalar(self.budget_weight, f"{self.name}: budget_weight", minimum=0.0)
        if not 0.0 < weight <= 1.0:
            raise LQGObsError(f"{self.name}: budget_weight must be in (0, 1], got {weight!r}")
        set_(self, "budget_weight", weight)
        if self.velocity is not None:
            set_(self, "velocity", _array(self.velocity, f"{self.name}: velocity", (d,)))
        if self.covariance is not None or self.acceleration_noise > 0:
            if self.velocity is None:
                raise LQGObsError(
                    f"{self.name}: covariance and acceleration_noise need a velocity (a track)"
                )
            cov = np.zeros((2 * d, 2 * d)) if self.covariance is None else self.covariance
            set_(self, "covariance", _psd(cov, f"{self.name}: covariance", 2 * d))
        if self.waypoints is not None:
            set_(self, "waypoints", self._checked_waypoints(d))
        if self.predicted is not None and not isinstance(self.predicted, ObstaclePrediction):
            raise LQGObsError(f"{self.name}: predicted must be an ObstaclePrediction")

    def _checked_waypoints(self, d: int) -> np.ndarray:
        name = f"{self.name}: waypoints"
        try:
            wp = np.array(self.waypoints, dtype=float)
        except (TypeError, ValueError, OverflowError) as exc:
            raise LQGObsError(
                f"{name} must be rows (time, position), got {self.waypoints!r}"
            ) from exc
        if wp.ndim != 2 or wp.shape[0] < 1 or wp.shape[1] != 1 + d:
            raise LQGObsError(f"{name} must have shape (w, {1 + d}), got {wp.shape}")
        if not np.all(np.isfinite(wp)):
            raise LQGObsError(f"{name} must be finite")
        bad = np.flatnonzero(np.diff(wp[:, 0]) <= 0)
        if bad.size:
            i = int(bad[0])
            raise LQGObsError(
                f"{name}: times must be strictly increasing, row {i + 1} has time "
                f"{wp[i + 1, 0]!r} after {wp[i, 0]!r}"
            )
        at_epoch = self._interpolate(wp, np.array([self.epoch]))[0]
        if not np.allclose(at_epoch, self.shape.center, rtol=0.0, atol=1e-9):
            raise LQGObsError(
                f"{name}: the position at epoch {self.epoch} s is {at_epoch.tolist()}, "
                f"the shape's centre is {self.shape.center.tolist()}"
            )
        return wp

    @staticmethod
    def _interpolate(wp: np.ndarray, t: np.ndarray) -> np.ndarray:
        """Positions (k, d) of the waypoint path at absolute times ``t`` (k,), held at the ends."""
        return np.stack([np.interp(t, wp[:, 0], wp[:, 1 + a]) for a in range(wp.shape[1] - 1)], -1)

    @property
    def dim(self) -> int:
        """d, the dimension of the space."""
        return self.shape.dim

    @property
    def uncertain(self) -> bool:
        """Whether the obstacle's position is random (a track, or a peer robot)."""
        if self.predicted is not None:
            return not self.predicted.known
        return self.covariance is not None

    def position(self, t) -> np.ndarray:
        """The reference point (k, d) m at absolute times ``t`` (k,) s (the mean, if tracked;
        not defined for a ``predicted`` motion except at ``epoch``)."""
        t = np.atleast_1d(np.asarray(t, dtype=float))
        if self.waypoints is not None:
            return self._interpolate(self.waypoints, t)
        if self.predicted is not None:
            if not np.all(t == self.epoch):
                raise LQGObsError(f"{self.name}: a broadcast is only known at its epoch")
            return np.tile(self.shape.center, (t.size, 1))
        return self.shape.center + np.outer(t - self.epoch, self.velocity)

    def shape_at(self, t: float) -> Ball | Box:
        """The primitive at its (mean) pose at absolute time ``t`` s."""
        if self.predicted is not None and t == self.epoch:
            return self.shape  # a broadcast's pose is known at its epoch only: its own
        center = self.position([t])[0]
        if isinstance(self.shape, Box):
            return Box(center, self.shape.size, rotation=self.shape.rotation)
        return type(self.shape)(center, self.shape.radius)

    def prediction(self, now: float, times) -> tuple[np.ndarray, np.ndarray]:
        """``(displacement (J, d) m, covariance (J, d, d) m²)`` at ``now + times`` (times (J,)
        s relative, the last may be ∞) from the position at ``now`` s.

        At ∞: the limit for waypoints and a zero velocity, else held at the last finite time.
        Covariance: 0 for a known obstacle; for a track ``Σ_o(s) = P_pp + s (P_pv + P_vp) +
        s² P_vv + q s³/3 I`` with ``s = now + t − epoch`` (the position block of
        ``F(s) P F(s)ᵀ + Q(s)`` of the constant-velocity model).
        """
        return self._prediction(_scalar(now, "now"), _relative_times(times))

    def _prediction(self, now: float, times: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``prediction`` for checked ``now`` and ``times``."""
        if self.predicted is not None:
            return self._predicted(now, times)
        held = np.where(np.isfinite(times), times, times[np.isfinite(times)][-1])
        t_abs = now + held
        disp = self.position(t_abs) - self.position([now])
        if np.isinf(times[-1]) and self.waypoints is not None:
            disp[-1] = self.waypoints[-1, 1:] - self.position([now])[0]  # held after the last
        d = self.dim
        cov = np.zeros((times.size, d, d))
        if self.covariance is not None:
            cov = self._track_covariance(t_abs - self.epoch, now)
        return disp, cov

    def _track_covariance(self, s: np.ndarray, now: float) -> np.ndarray:
        if now < self.epoch:
            raise LQGObsError(f"{self.name}: now = {now} s is before the track's epoch")
        d = self.dim
        P = self.covariance
        Ppp, Ppv, Pvv = P[:d, :d], P[:d, d:], P[d:, d:]
        s = s[:, None, None]
        cov = (
            Ppp + s * (Ppv + Ppv.T) + s**2 * Pvv + (self.acceleration_noise * s**3 / 3) * np.eye(d)
        )
        return 0.5 * (cov + np.swapaxes(cov, 1, 2))

    def _predicted(self, now: float, times: np.ndarray):
        pred = self.predicted
        if now != self.epoch or not np.array_equal(times, pred.times):
            raise LQGObsError(
                f"{self.name}: a broadcast prediction made at {self.epoch} s on its own table "
                f"times is used at now = {now} s on other times"
            )
        return pred.displacement.copy(), pred.covariance.copy()

    def step_bounds(self, now: float, times) -> tuple[np.ndarray, np.ndarray]:
        """``(chord (N,) m, covariance_bound (N, d, d) m²)`` on the N steps between the finite
        ``times`` (relative s).

        Chord: 0 for a constant velocity; for waypoints the kinks ``s_k`` strictly inside a
        step ``[a, b]`` add ``|Δv_k| (s_k − a)(b − s_k)/(b − a)`` (the path is linear plus
        ramps ``Δv_k (t − s_k)₊``; a ramp's largest distance from its chord is at the kink,
        and distances add by the triangle inequality). Covariance of a track: ``Σ_o(s)`` has
        ``d²Σ_o/ds² = 2 P_vv + 2 q s I ⪰ 0`` for s ≥ 0, so each ``zᵀ Σ_o(s) z`` is convex and at
        most its larger end value, and ``Σ_o(a) + (Σ_o(b) − Σ_o(a))₊`` dominates both ends.
        """
        return self._step_bounds(_scalar(now, "now"), _relative_times(times))

    def _step_bounds(self, now: float, times: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``step_bounds`` for checked ``now`` and ``times``."""
        if self.predicted is not None:
            self._predicted(now, times)  # the same checks
            return self.predicted.chord.copy(), self.predicted.covariance_bound.copy()
        finite = times[np.isfinite(times)]
        a, b = now + finite[:-1], now + finite[1:]
        N, d = a.size, self.dim
        chord = np.zeros(N)
        if self.waypoints is not None:
            chord = self._kink_chord(a, b)
        bound = np.zeros((N, d, d))
        if self.covariance is not None:
            lo = self._track_covariance(a - self.epoch, now)
            hi = self._track_covariance(b - self.epoch, now)
            bound = (lo + _positive_part(hi - lo)) * (1 + _BOUND_RTOL)
        return chord, bound

    def _kink_chord(self, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        wp = self.waypoints
        seg = np.diff(wp[:, 1:], axis=0) / np.diff(wp[:, 0])[:, None]  # (w − 1, d)
        zero = np.zeros((1, self.dim))
        jump = np.linalg.norm(np.diff(np.vstack([zero, seg, zero]), axis=0), axis=1)  # (w,)
        s = wp[None, :, 0]
        lo, hi = a[:, None], b[:, None]
        inner = (s > lo) & (s < hi)
        dev = np.where(inner, (s - lo) * (hi - s) / (hi - lo), 0.0) * jump[None, :]
        return dev.sum(axis=1) * (1 + _BOUND_RTOL)

    def predict(self, now: float, times) -> ObstaclePrediction:
        """``prediction`` and ``step_bounds`` together (``times`` checked once)."""
        return self._predict(_scalar(now, "now"), _relative_times(times))

    def _predict(self, now: float, times: np.ndarray) -> ObstaclePrediction:
        """``predict`` for a checked ``now`` and ``times`` (a table's own times)."""
        disp, cov = self._prediction(now, times)
        chord, bound = self._step_bounds(now, times)
        return ObstaclePrediction(times, disp, cov, chord, bound)


# -- relative tables -------------------------------------------------------------------------
def extend_estimate(x_hat) -> np.ndarray:
    """``[x̂, 1]`` (n + 1,): the estimate for relative tables."""
    return np.append(np.asarray(x_hat, dtype=float), 1.0)


def _pad_column(arr: np.ndarray, column=0.0) -> np.ndarray:
    """``arr`` (..., a, n) with one more last column (..., a, n + 1) equal to ``column``."""
    out = np.empty(arr.shape[:-1] + (arr.shape[-1] + 1,))
    out[..., :-1] = arr
    out[..., -1] = column
    return out


def relative_tables(
    tables: PredictionTables,
    displacement,
    covariance,
    *,
    chord=None,
    covariance_bound=None,
) -> PredictionTables:
    """Tables of the relative configuration ``q(t) − (o(t) − o(now))`` for the estimate
    ``[x̂, 1]`` (n + 1,) (module doc).

    ``displacement`` (J, d) m and ``covariance`` (J, d, d) m² at the tables' times (J,);
    ``chord`` (N,) m and ``covariance_bound`` (N, d, d) m² bound the obstacle between them
    (``MovingObstacle.step_bounds``; needed when ``tables.between`` is set). A known
    obstacle (all covariances 0) keeps the tables' own ``Sigma_q``, ``Σ̄_j`` and metrics
    (the same objects); an uncertain one's are memoised on ``tables`` by covariance
    (``PredictionTables.share_metrics``). The chords' rows are built from the robot's own and
    the displacement column (``PredictionTables.padded_between_rows``). ``tables.step`` is
    kept: it is the robot's transition, for samplers.
    """
    J, d, _ = tables.CF.shape
    disp = _array(displacement, "displacement", (J, d))
    cov = _array(covariance, "covariance", (J, d, d))
    cov_bar = None
    if tables.between is not None:
        N = J - 2
        if chord is None or covariance_bound is None:
            raise LQGObsError("tables with between-sample bounds need chord and covariance_bound")
        chord = _array(chord, "chord", (N,))
        cov_bar = _array(covariance_bound, "covariance_bound", (N, d, d))
        if np.any(chord < 0):
            raise LQGObsError("chord must be >= 0")
    return checked_relative_tables(tables, disp, cov, chord, cov_bar)


def checked_relative_tables(tables, disp, cov, chord, cov_bar) -> PredictionTables:
    """``relative_tables`` for checked arrays (``chord``, ``cov_bar`` None without
    between-sample bounds)."""
    d = tables.CF.shape[1]
    CF = _pad_column(tables.CF, -disp)
    b = tables.between
    known = not (np.any(cov) or (b is not None and np.any(cov_bar)))
    sigma = tables.Sigma_q
    if not known:
        sigma = tables.Sigma_q + cov
        sigma = 0.5 * (sigma + np.swapaxes(sigma, 1, 2))
    between = None
    if b is not None:
        between = BetweenSamples(
            accel_x=_pad_column(b.accel_x),
            accel_c=b.accel_c,
            steady_map=np.vstack([b.steady_map, np.zeros((1, d))]),
            rate_gain=_pad_column(b.rate_gain, chord),
            rate_offset=b.rate_offset,
            chord_scale=b.chord_scale,
            Sigma_bar=b.Sigma_bar if known else b.Sigma_bar + cov_bar,
            initial_rows=_pad_column(b.initial_rows),
            initial_drift=b.initial_drift,
            grid_covariance=sigma,
        )
    out = dataclasses.replace(tables, CF=CF, Sigma_q=sigma, between=between)
    if known:
        # The same covariances: share the metrics (cached_property lives in __dict__).
        vars(out)["metric"] = tables.metric
        if b is not None and "between_metric" in vars(tables):
            vars(out)["between_metric"] = tables.between_metric
    else:
        tables.share_metrics(out)
    if b is not None:
        vars(out)["_between_rows"] = tables.padded_between_rows(-disp, chord)
    return out


class AugmentedRobot:
    """The robot as a relative-tables ``LQGObstacle`` sees it: the same radius and
    configuration dimension, an estimate of n + 1 components ``[x̂, 1]``."""

    def __init__(self, robot):
        self.robot = robot
        self.radius = robot.radius
        self.num_configurations = robot.num_configurations
        model = robot.closed_loop.model
        self.closed_loop = SimpleNamespace(
            model=SimpleNamespace(num_states=model.num_states + 1, name=f"{model.name} relative")
        )


def moving_obstacle_prediction(
    static: LQGObstacle, obstacle: MovingObstacle, *, now: float
) -> ObstaclePrediction:
    """``obstacle``'s ``ObstaclePrediction`` at ``now`` s on the table times of ``static``
    (what ``moving_obstacle_test`` builds its relative tables from)."""
    if obstacle.dim != static.dim:
        raise LQGObsError(
            f"{obstacle.name} is {obstacle.dim}-D but the robot's configuration is {static.dim}-D"
        )
    # The prediction on the static tables' own times: well-formed by construction, so the
    # relative tables are built without checking it again (this runs per obstacle and cycle).
    return obstacle._predict(_scalar(now, "now"), np.asarray(static.tables.times, dtype=float))


def moving_obstacle_test(
    static: LQGObstacle,
    obstacle: MovingObstacle,
    *,
    now: float,
    p: float,
    prediction: ObstaclePrediction | None = None,
) -> LQGObstacle:
    """The LQG-Obstacle (for ``[x̂, 1]``) of one moving obstacle at ``now`` s, with the robot,
    tables, bound and options of ``static`` and probability ``p``. ``prediction``: the
    obstacle's ``moving_obstacle_prediction`` at ``now``, when already made."""
    pred = prediction
    if pred is None:
        pred = moving_obstacle_prediction(static, obstacle, now=now)
    between = static.tables.between is not None
    tables = checked_relative_tables(
        static.tables,
        pred.displacement,
        pred.covariance,
        pred.chord if between else None,
        pred.covariance_bound if between else None,
    )
    return LQGObstacle(
        AugmentedRobot(static.robot),
        [obstacle.shape_at(now)],
        p=p,
        bound=static.bound,
        tables=tables,
        culling=static.culling,
        between_samples=static.between_samples,
    )


# -- the risk split --------------------------------------------------------------------------
def budget_members(moving) -> tuple[int, list[float]]:
    """``(known, weights)`` of a world's ``moving`` obstacles (``MovingObstacle`` s and
    ``MovingBalls``, each ball of which is an uncertain obstacle): how many are known, and
    the ``budget_weight`` of each uncertain one, in order (``risk_split``'s counts)."""
    known, weights = 0, []
    for m in moving:
        if isinstance(m, MovingBalls):
            weights.extend(float(w) for w in m.budget_weights)
        elif m.uncertain:
            weights.append(m.budget_weight)
        else:
            known += 1
    return known, weights


def risk_split(
    p: float,
    *,
    bound: str,
    has_static: bool,
    known: int,
    uncertain_weights: Sequence[float] = (),
    uncertain_share: float = DEFAULT_UNCERTAIN_SHARE,
) -> tuple[float, list[float], list[float]]:
    """``(p_static, p_known (known,), p_uncertain (k,))`` with total collision probability ≤ p.

    The *shared* group (the static obstacle, and with ``bound="ellipsoid"`` the known moving
    ones, which use the same robot ellipsoid) is charged once; every other obstacle is its own
    *separate* group. No separate group: the shared one takes p. No shared group: the
    separate ones share p equally. Both: the shared one takes ``(1 − s) p`` and the separate
    ones ``s p`` equally (``s = uncertain_share``); an uncertain obstacle's slot is then scaled
    by its weight in (0, 1]. Boole: ``P(any) ≤ p_shared + Σ p_i ≤ p``. ``p_static`` depends
    only on whether separate groups exist, so a selector can keep its static obstacle for the
    two values.
    """
    p = validate_probability(p)
    if bound not in BOUNDS:
        raise LQGObsError(f"bound must be one of {BOUNDS}, got {bound!r}")
    share = _scalar(uncertain_share, "uncertain_share", minimum=0.0)
    if not 0.0 < share < 1.0:
        raise LQGObsError(f"uncertain_share must be in (0, 1), got {uncertain_share!r}")
    weights = [float(w) for w in uncertain_weights]
    if any(not 0.0 < w <= 1.0 for w in weights):
        raise LQGObsError(f"uncertain weights must be in (0, 1], got {weights}")
    known_shared = bound == "ellipsoid"
    separate = len(weights) + (0 if known_shared else known)
    shared = has_static or (known_shared and known > 0)
    if separate == 0:
        return p, [p] * known, []
    slot = (share * p if shared else p) / separate
    p_shared = (1.0 - share) * p if shared else p
    p_known = [p_shared if known_shared else slot] * known
    return p_shared, p_known, [slot * w for w in weights]


# -- several robots --------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class Broadcast:
    """What a robot tells the others at ``time`` s: its estimate ``x_hat`` (n,), chosen
    ``target`` (d,) m, prediction ``tables`` (with between-sample bounds, for a
    between-samples test) and ``radius`` (m)."""

    x_hat: np.ndarray
    target: np.ndarray
    tables: PredictionTables
    radius: float
    time: float = 0.0


def ball_primitive(center: np.ndarray, radius: float) -> Ball:
    """A ``Disc`` (d = 2) or ``Sphere`` (d = 3) of ``radius`` m about ``center`` (d,) m."""
    return Disc(center, radius) if center.size == 2 else Sphere(center, radius)


def peer_obstacle(
    broadcast: Broadcast,
    *,
    responsibility: float = RECIPROCAL_RESPONSIBILITY,
    name: str = "peer robot",
) -> MovingObstacle:
    """Robot b, from its ``broadcast``, as an uncertain ``MovingObstacle`` for robot a.

    b's configuration is ``N(μ_b(t), Σ_b(t))`` with ``μ_b(t_j) = CF_j x̂_b + CG_j c_b``,
    independent of a's (the two robots' noises and filters are separate), so the relative
    ``q_a − q_b`` has covariance ``Σ_a + Σ_b``; a ball of b's radius about ``μ_b(0)``, grown
    by a's radius, is the pair's collision set. Between samples: b's chord error
    (``BetweenSamples.chord_error``) and ``Σ̄_j`` of b's tables. ``responsibility`` (the
    obstacle's ``budget_weight``) is the share of the pairwise budget robot a takes: with the
    default ½ each of the two robots tests the pair at half of it (docs/method.md). The
    member of the one-peer ``peer_balls``.
    """
    tables = broadcast.tables
    n, d = tables.CF.shape[2], tables.CF.shape[1]
    x_hat = _array(broadcast.x_hat, "broadcast x_hat", (n,))
    target = _array(broadcast.target, "broadcast target", (d,))
    balls = peer_balls(
        tables,
        x_hat[None],
        target[None],
        [broadcast.radius],
        time=broadcast.time,
        responsibilities=[responsibility],
        names=[name],
    )
    return balls.members()[0]


@dataclass(frozen=True, eq=False)
class MovingBalls:
    """B uncertain balls predicted together at ``epoch`` s on the table ``times`` (J,) s of
    one prediction (several peer robots of one model, ``peer_balls``): what ``MovingObstacle``
    s with ``predicted`` motions hold, as arrays, so that a robot tests them all in one pass
    (``core.moving.ball_group``).

    ``path`` (B, J, d) m: each ball's mean centre at the times (its centre now is
    ``path[:, 0]``); ``radii`` (B,) m; ``covariance`` (J, d, d) m² of every centre (the same
    for all: one model's Σ_q); ``chord`` (B, N) m, each centre's distance from its chords,
    and ``covariance_bound`` (N, d, d) m² between the times; ``budget_weights`` (B,) in
    (0, 1] (``MovingObstacle.budget_weight``) and ``names``. ``members()``: the equivalent
    ``MovingObstacle`` s.
    """

    times: np.ndarray
    path: np.ndarray
    radii: np.ndarray
    covariance: np.ndarray
    chord: np.ndarray
    covariance_bound: np.ndarray
    budget_weights: np.ndarray
    names: tuple
    epoch: float = 0.0

    #: Every ball's position is random (a broadcast's covariance).
    uncertain = True

    def __len__(self) -> int:
        return self.path.shape[0]

    @property
    def dim(self) -> int:
        """d, the dimension of the space."""
        return self.path.shape[2]

    def members(self) -> tuple[MovingObstacle, ...]:
        """One ``MovingObstacle`` per ball, in order: a ``Disc``/``Sphere`` of its radius at
        its centre now, its ``predicted`` motion and weight."""
        out = []
        for b in range(len(self)):
            pred = ObstaclePrediction(
                times=self.times.copy(),
                displacement=self.path[b] - self.path[b, 0],
                covariance=self.covariance.copy(),
                chord=self.chord[b].copy(),
                covariance_bound=self.covariance_bound.copy(),
            )
            out.append(
                MovingObstacle(
                    ball_primitive(self.path[b, 0].copy(), float(self.radii[b])),
                    predicted=pred,
                    epoch=self.epoch,
                    budget_weight=float(self.budget_weights[b]),
                    name=self.names[b],
                )
            )
        return tuple(out)


def peer_balls(
    tables: PredictionTables,
    x_hats,
    targets,
    radii,
    *,
    time: float = 0.0,
    responsibilities=None,
    names=None,
) -> MovingBalls:
    """B robots of one model (its prediction ``tables``), from their broadcasts at ``time``
    s, as ``MovingBalls``: estimates ``x_hats`` (B, n), chosen ``targets`` (B, d) m and
    ``radii`` (B,) m; ``responsibilities`` (B,) the share of each pairwise budget the
    receiving robot takes (default ``RECIPROCAL_RESPONSIBILITY``). Each ball is the
    ``peer_obstacle`` of its broadcast: centres ``μ_b(t_j) = CF_j x̂_b + CG_j c_b``, covariance
    the tables' ``Σ_q``, chords from ``BetweenSamples.paired_chord_errors``."""
    J, d, n = tables.CF.shape
    x_hats = np.asarray(x_hats, dtype=float)
    B = x_hats.shape[0] if x_hats.ndim == 2 else 0
    x_hats = _array(x_hats, "broadcast x_hat", (B, n))
    targets = _array(targets, "broadcast target", (B, d))
    radii = _array(radii, "broadcast radius", (B,))
    if np.any(radii < 0):
        raise LQGObsError(f"broadcast radius must be >= 0, got {radii.tolist()}")
    if responsibilities is None:
        responsibilities = [RECIPROCAL_RESPONSIBILITY] * B
    weights = _array(responsibilities, "responsibilities", (B,))
    if np.any(~((weights > 0) & (weights <= 1))):
        raise LQGObsError(f"responsibilities must be in (0, 1], got {weights.tolist()}")
    names = tuple(f"peer robot {b}" for b in range(B)) if names is None else tuple(names)
    if len(names) != B:
        raise LQGObsError(f"names must have {B} entries, got {len(names)}")
    path = (tables.CF.reshape(J * d, n) @ x_hats.T).reshape(J, d, B)
    path += (tables.CG.reshape(J * d, d) @ targets.T).reshape(J, d, B)
    b = tables.between
    N = J - 2
    chord = np.zeros((B, N)) if b is None else b.paired_chord_errors(x_hats, targets).T
    cov_bar = np.zeros((N, d, d)) if b is None else np.array(b.Sigma_bar, dtype=float)
    return MovingBalls(
        times=np.array(tables.times, dtype=float),
        path=np.ascontiguousarray(path.transpose(2, 0, 1)),
        radii=np.maximum(radii, 1e-12),
        covariance=np.array(tables.Sigma_q, dtype=float),
        chord=np.ascontiguousarray(chord),
        covariance_bound=cov_bar,
        budget_weights=weights,
        names=names,
        epoch=_scalar(time, "broadcast time"),
    )
