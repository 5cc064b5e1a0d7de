"""Drake systems of the quadrotor loop: discrete Kalman filter, LQG controller, selector.

Timing at each camera frame t_k (period Δ = 1/30 s), as the Drake simulator orders events:

1. the estimator's *unrestricted* update x̂⁺ = x̂⁻ + K (z − h(x̂⁻)) reads the sensors (the
   measurement-noise sample held over [t_{k−1}, t_k)) and the linearisation cell that the
   selector chose at t_{k−1};
2. the selector's *discrete* update then reads x̂⁺, relinearises (cached) at its position,
   chooses a target and outputs the new cell key;
3. between frames x̂ follows the nonlinear model's own prediction with the applied input u.

So the prediction tables the selector uses (time 0 just after an update, initial covariance
P⁺) describe exactly this filter, and the gain the estimator applies at the next frame is the
one those tables assumed.

Faults (issue 6). The measurement falls into sensor groups (``SENSOR_GROUPS``: camera,
accelerometer, magnetometer, gyro, altimeter). At each frame a group is *missing* (its
``"available"`` flag is 0: a dropped frame delivers no reading, which is not a zero reading) or
*rejected* (a non-finite entry, or its innovation fails a χ² gate, ``νᵀ S⁻¹ ν > χ²_k⁻¹(1 −
GATE_FALSE_ALARM)`` with ``S = H_g P⁻ H_gᵀ + N_g``); either way it is left out of the update,
and a frame without any group is a prediction only. With a group left out the steady-state
gain no longer applies, so the filter tracks its covariance: the optimal gain of the groups it
has, ``P⁺ = (I − K_a H_a) P⁻ (I − K_a H_a)ᵀ + K_a N_a K_aᵀ``, and ``P⁻ = F P⁺ Fᵀ + Q_d``
between frames (the gate uses this P⁻, so that the first frames after an outage, whose
innovations are large for a good reason, are not rejected in turn). Once every group is back
the filter applies the steady-state gain again (so that the tables' prediction from P⁺ holds,
see below) and propagates P⁺ with it until P⁺ ≤ (1 + ``RECOVERY_TOLERANCE``) × the cell's; then
it is nominal again. A fault-free run never leaves the nominal filter.

While the estimate is *degraded* (P⁺ above the cell's), the selector's LQG-Obstacle is the
one of the actual P⁺: the tables' covariance Σ_q(t_j) = C̃ Y_j C̃ᵀ is linear in the initial
Y_0 = diag(P⁺, 0), so it gains ``C̃ F_d^j diag(P⁺ − P⁺_cell, 0) F_d^jᵀ C̃ᵀ`` (exact, for future
frames that arrive). Targets chosen during an outage are therefore certified for the estimate
the robot really has; a long outage blocks the path and the robot holds or stops.
"""

from __future__ import annotations

import dataclasses
import time

import numpy as np
from pydrake.systems.framework import BasicVector, EventStatus, LeafSystem

from ..errors import LQGObsError
from ..faults import QUADROTOR_SENSORS, SensorFault
from ..core.selection import GuidingPath, select_target
from ..systems.common import GATE_FALSE_ALARM, STATUS_FIELDS, innovation_gate, status_record
from .cache import LinearizationCache, LinearizedCell
from .linearization import to_linear_coordinates
from .obstacle import CulledLQGObstacle
from .params import (
    MEAS_ACCEL,
    MEAS_ALT,
    MEAS_GYRO,
    MEAS_MAG,
    MEASUREMENT_SIZE,
    QuadrotorParams,
)
from .plant import INPUT_SIZE, STATE_SIZE, quadrotor_dynamics
from .sensors import quadrotor_measurement

#: The sensor groups of z (``faults.QUADROTOR_SENSORS``): each is gated, and may be missing,
#: on its own (a dropped camera frame need not lose the IMU).
SENSOR_GROUPS = dict(
    zip(QUADROTOR_SENSORS, (slice(0, 3), MEAS_ACCEL, MEAS_MAG, MEAS_GYRO, MEAS_ALT), strict=True)
)
NUM_SENSOR_GROUPS = len(SENSOR_GROUPS)
GROUP_ROWS = tuple(np.arange(sl.start, sl.stop) for sl in SENSOR_GROUPS.values())
#: Default outlier offsets per group, each ~100 per-sample stds (``params``): image position
#: (normalised) and radius (rad); m/s²; unit-vector components; rad/s; m.
DEFAULT_GROUP_OUTLIERS = {
    "camera": (0.3, -0.25, 0.0),
    "accelerometer": (5.0, -4.0, 3.0),
    "magnetometer": (1.0, -0.8, 0.6),
    "gyro": (0.5, -0.4, 0.3),
    "altimeter": (5.0,),
}
#: A degraded filter is nominal again once its P⁺ ≤ (1 + this) × the cell's P⁺.
RECOVERY_TOLERANCE = 0.01


def _joseph(P_minus, K, H, N):
    IKH = np.eye(P_minus.shape[0]) - K @ H
    P = IKH @ P_minus @ IKH.T + K @ N @ K.T
    return 0.5 * (P + P.T)


class QuadrotorKalmanFilter(LeafSystem):
    """Steady-state discrete-time Kalman filter for the nonlinear quadrotor, with gating,
    missing readings and covariance tracking while degraded (see the module doc).

    Continuous state x̂ (13,), default ``x_hat0``: between updates ẋ̂ = f(x̂, u, 0). Every
    ``period`` s from t = 0, an unrestricted update x̂⁺ = x̂⁻ + K (z − h(x̂⁻)) with the gain of
    the cell named by the ``"linearization"`` input (3 ints as floats). Input ports ``"z"``
    (13), ``"u"`` (4), ``"linearization"`` (3) and ``"available"`` (one flag per sensor
    group, 0 = no reading this frame; all 1 if unconnected). Output ports ``"x_hat"`` (13),
    ``"covariance"`` (169, P⁺ of the last update, row-major), ``"degraded"`` (1: the filter
    is tracking P⁺ after a fault), and counts since t = 0: ``"rejected_measurements"`` (frames
    with a group rejected), ``"dropped_frames"`` (frames with a group missing) and
    ``"rejected_by_group"`` (per group).
    """

    def __init__(
        self,
        cache: LinearizationCache,
        x_hat0,
        *,
        period: float | None = None,
        false_alarm: float = GATE_FALSE_ALARM,
    ):
        super().__init__()
        self.cache = cache
        self.params: QuadrotorParams = cache.params
        self.period = cache.frame_period if period is None else float(period)
        x_hat0 = np.asarray(x_hat0, dtype=float)
        self.gates = np.array(
            [innovation_gate(g.stop - g.start, false_alarm) for g in SENSOR_GROUPS.values()]
        )
        self.DeclareContinuousState(BasicVector(x_hat0))
        P0 = cache.cell_at(x_hat0[:3]).kalman.P_plus
        self._P_index = self.DeclareDiscreteState(P0.reshape(-1))
        self._degraded_index = self.DeclareDiscreteState(np.zeros(1))
        self._rejected_index = self.DeclareDiscreteState(np.zeros(1))
        self._dropped_index = self.DeclareDiscreteState(np.zeros(1))
        self._by_group_index = self.DeclareDiscreteState(np.zeros(NUM_SENSOR_GROUPS))
        self.z_input = self.DeclareVectorInputPort("z", MEASUREMENT_SIZE)
        self.u_input = self.DeclareVectorInputPort("u", INPUT_SIZE)
        self.linearization_input = self.DeclareVectorInputPort("linearization", 3)
        self.available_input = self.DeclareVectorInputPort("available", NUM_SENSOR_GROUPS)
        self.x_hat_output = self.DeclareVectorOutputPort(
            "x_hat", STATE_SIZE, self._calc_x_hat, prerequisites_of_calc={self.xc_ticket()}
        )
        self.DeclareStateOutputPort("covariance", self._P_index)
        self.DeclareStateOutputPort("degraded", self._degraded_index)
        self.DeclareStateOutputPort("rejected_measurements", self._rejected_index)
        self.DeclareStateOutputPort("dropped_frames", self._dropped_index)
        self.DeclareStateOutputPort("rejected_by_group", self._by_group_index)
        self.DeclarePeriodicUnrestrictedUpdateEvent(self.period, 0.0, self._update)

    def DoCalcTimeDerivatives(self, context, derivatives):
        x_hat = context.get_continuous_state_vector().CopyToVector()
        u = self.u_input.Eval(context)
        derivatives.get_mutable_vector().SetFromVector(
            quadrotor_dynamics(x_hat, u, None, self.params)
        )

    def screen(self, nu, P_minus, cell: LinearizedCell, available):
        """Per group (``SENSOR_GROUPS`` order): (used, rejected) bool arrays for innovation
        ``nu`` (13,) under prior covariance ``P_minus``; ``available`` (groups,) bool."""
        H, N = cell.kalman.H, cell.kalman.Nd
        used = np.zeros(NUM_SENSOR_GROUPS, dtype=bool)
        rejected = np.zeros(NUM_SENSOR_GROUPS, dtype=bool)
        for g, sl in enumerate(SENSOR_GROUPS.values()):
            if not available[g]:
                continue
            v = nu[sl]
            if not np.all(np.isfinite(v)):
                rejected[g] = True
                continue
            S = H[sl] @ P_minus @ H[sl].T + N[sl, sl]
            rejected[g] = not float(v @ np.linalg.solve(S, v)) <= self.gates[g]
            used[g] = not rejected[g]
        return used, rejected

    def _update(self, context, state):
        x_prior = context.get_continuous_state_vector().CopyToVector()
        z = self.z_input.Eval(context)
        key = np.rint(self.linearization_input.Eval(context)).astype(int)
        cell = self.cache.cell(key)
        if self.available_input.HasValue(context):
            available = self.available_input.Eval(context) > 0.5
        else:
            available = np.ones(NUM_SENSOR_GROUPS, dtype=bool)
        discrete = context.get_discrete_state()
        degraded = discrete.get_vector(self._degraded_index).GetAtIndex(0) > 0.5
        kf = cell.kalman
        if degraded:
            P_plus = discrete.get_vector(self._P_index).CopyToVector().reshape(STATE_SIZE, -1)
            P_minus = self.cache.F @ P_plus @ self.cache.F.T + self.cache.Qd
        else:
            P_minus = kf.P_minus
        with np.errstate(invalid="ignore"):
            nu = z - quadrotor_measurement(x_prior, None, self.params)
        used, rejected = self.screen(nu, P_minus, cell, available)
        if used.all():
            # The steady-state gain, also while recovering: the tables assume it.
            x_post = x_prior + cell.K @ nu
            if degraded:
                P_new = _joseph(P_minus, cell.K, kf.H, kf.Nd)
                degraded = not self._recovered(P_new, kf.P_plus)
            if not degraded:
                P_new = kf.P_plus
        else:
            rows = np.concatenate([GROUP_ROWS[g] for g in np.flatnonzero(used)] + [[]])
            rows = rows.astype(int)
            if rows.size:
                H, N = kf.H[rows], kf.Nd[np.ix_(rows, rows)]
                K = np.linalg.solve(H @ P_minus @ H.T + N, H @ P_minus).T
                x_post = x_prior + K @ nu[rows]
                P_new = _joseph(P_minus, K, H, N)
            else:
                x_post, P_new = x_prior, 0.5 * (P_minus + P_minus.T)
            degraded = True
        state.get_mutable_continuous_state().get_mutable_vector().SetFromVector(x_post)
        out = state.get_mutable_discrete_state()
        out.get_mutable_vector(self._P_index).SetFromVector(np.asarray(P_new).reshape(-1))
        out.get_mutable_vector(self._degraded_index).SetFromVector([float(degraded)])
        for index, add in (
            (self._rejected_index, float(rejected.any())),
            (self._dropped_index, float(not available.all())),
        ):
            out.get_mutable_vector(index).SetFromVector(
                discrete.get_vector(index).CopyToVector() + add
            )
        out.get_mutable_vector(self._by_group_index).SetFromVector(
            discrete.get_vector(self._by_group_index).CopyToVector() + rejected
        )
        return EventStatus.Succeeded()

    @staticmethod
    def _recovered(P, P_nominal) -> bool:
        # Largest generalised eigenvalue of (P, P_nominal): how much worse than nominal the
        # estimate is in its worst direction.
        L = np.linalg.cholesky(P_nominal)
        M = np.linalg.solve(L, np.linalg.solve(L, P).T)
        return float(np.linalg.eigvalsh(0.5 * (M + M.T))[-1]) <= 1.0 + RECOVERY_TOLERANCE

    def _calc_x_hat(self, context, output):
        output.SetFromVector(context.get_continuous_state_vector().CopyToVector())


class QuadrotorSensorFaults(LeafSystem):
    """Applies ``faults.SensorFault`` s to the quadrotor's measurement, per sensor group.

    Input port ``"z"`` (13); output ports ``"z"`` (13, the faulty reading: NaN where a
    reading is missing or NaN, + offset for an outlier), ``"available"`` (one flag per
    ``SENSOR_GROUPS`` group, 0 while a ``"drop"`` fault hits it) and ``"faulted_samples"``
    (1): the number of frames (every ``period`` s from t = 0, the estimator's instants) at
    which any fault was active. A fault's ``sensor`` None hits every group; an outlier without
    an offset uses ``DEFAULT_GROUP_OUTLIERS``.
    """

    def __init__(self, faults, *, period: float):
        super().__init__()
        self.faults = tuple(faults)
        self._offsets = []
        for f in self.faults:
            if not isinstance(f, SensorFault):
                raise LQGObsError(f"expected SensorFault, got {f!r}")
            groups = list(SENSOR_GROUPS) if f.sensor is None else [f.sensor]
            offset = None
            if f.kind == "outlier":
                default = np.concatenate([DEFAULT_GROUP_OUTLIERS[g] for g in groups])
                offset = default if f.offset is None else np.asarray(f.offset, dtype=float)
                if offset.size != default.size:
                    raise LQGObsError(
                        f"outlier offset for {f.sensor or 'every sensor'} must have "
                        f"{default.size} entries, got {offset.size}"
                    )
            self._offsets.append((groups, offset))
        self.z_input = self.DeclareVectorInputPort("z", MEASUREMENT_SIZE)
        self.DeclareVectorOutputPort("z", MEASUREMENT_SIZE, self._calc_z)
        self.DeclareVectorOutputPort("available", NUM_SENSOR_GROUPS, self._calc_available)
        self._count_index = self.DeclareDiscreteState(np.zeros(1))
        self.DeclareStateOutputPort("faulted_samples", self._count_index)
        self.DeclarePeriodicDiscreteUpdateEvent(float(period), 0.0, self._count)

    def _active(self, t: float):
        return [
            (f, g, o) for f, (g, o) in zip(self.faults, self._offsets, strict=True) if f.active(t)
        ]

    def _calc_z(self, context, output):
        z = np.array(self.z_input.Eval(context), dtype=float)
        for fault, groups, offset in self._active(context.get_time()):
            rows = np.concatenate([GROUP_ROWS[list(SENSOR_GROUPS).index(g)] for g in groups])
            z[rows] = z[rows] + offset if fault.kind == "outlier" else np.nan
        output.SetFromVector(z)

    def _calc_available(self, context, output):
        flags = np.ones(NUM_SENSOR_GROUPS)
        names = list(SENSOR_GROUPS)
        for fault, groups, _ in self._active(context.get_time()):
            if fault.kind == "drop":
                flags[[names.index(g) for g in groups]] = 0.0
        output.SetFromVector(flags)

    def _count(self, context, discrete_state):
        if self._active(context.get_time()):
            count = context.get_discrete_state(self._count_index).get_value()[0]
            discrete_state.get_mutable_vector(self._count_index).SetFromVector([count + 1])
        return EventStatus.Succeeded()


class QuadrotorController(LeafSystem):
    """LQG law about hover, ``u = ū − L x_lin(x̂) + E c`` (= ū − L (x̂ − x̄) + E (c − c̄) about
    any hover x̄, c̄; see ``linearization``). L, E are the same in every cell of the cache (A, B
    do not depend on the hover position), so no cell key is needed here.

    Input ports ``"x_hat"`` (13) and ``"target"`` (3, m); output port ``"u"`` (4).
    """

    def __init__(self, cache: LinearizationCache):
        super().__init__()
        self.params = cache.params
        self.L = cache.lqr.L.copy()
        self.E = cache.lqr.E.copy()
        self.u_bar = self.params.hover_input()
        self.x_hat_input = self.DeclareVectorInputPort("x_hat", STATE_SIZE)
        self.target_input = self.DeclareVectorInputPort("target", 3)
        self.u_output = self.DeclareVectorOutputPort("u", INPUT_SIZE, self._calc_u)

    def control(self, x_hat, target) -> np.ndarray:
        """The law for one estimate (13,) and target (3,): u (4,)."""
        x_lin = to_linear_coordinates(x_hat, self.params)
        return self.u_bar - self.L @ x_lin + self.E @ np.asarray(target, dtype=float)

    def _calc_u(self, context, output):
        output.SetFromVector(
            self.control(self.x_hat_input.Eval(context), self.target_input.Eval(context))
        )


#: Look-ahead radius (m): only guiding-path candidates this close to the estimate are offered.
#: The law is linear about hover; a target 8 m away banks the robot 70° at 8 m/s, far outside
#: the linearisation, while 2.5 m keeps the bank near 35° and the speed near 2.5 m/s.
LOOKAHEAD = 3.5


class _Candidates:
    """The part of a guiding path offered in one cycle (``select_target`` reads only
    ``candidates``)."""

    def __init__(self, candidates: np.ndarray):
        self.candidates = candidates


class QuadrotorPolicy:
    """One control cycle's numerics: relinearise (cached) at x̂'s position, then
    ``selection.select_target`` on that cell's LQG-Obstacle, over the path candidates within
    ``lookahead`` m of the estimated position (at least the nearest one).

    ``__call__(x_hat, last_target, covariance=None) -> (Selection, key)``; the selection's
    ``index`` is into ``path.candidates``. ``covariance``: the estimate's actual P⁺ (13, 13)
    when the estimator is degraded (None: the cell's own), see ``degraded_obstacle``.
    """

    def __init__(self, cache: LinearizationCache, path: GuidingPath, *, lookahead=LOOKAHEAD):
        self.cache = cache
        self.path = path
        self.lookahead = float(lookahead)
        if not self.lookahead > 0:
            raise ValueError(f"lookahead must be > 0 m, got {lookahead!r}")
        self._initial_rows: dict = {}

    def degraded_obstacle(self, cell: LinearizedCell, covariance) -> CulledLQGObstacle:
        """The LQG-Obstacle of ``cell`` for an estimate of covariance ``covariance`` (13, 13)
        instead of the cell's P⁺: Σ_q(t_j) + C̃ F_d^j diag(P⁺ − P⁺_cell, 0) F_d^jᵀ C̃ᵀ."""
        tables = cell.tables
        rows = self._initial_rows.get(cell.key)
        if rows is None:
            # (C̃ F_d^j)[:, :n]: how the initial state error reaches the position at t_j.
            F_d = tables.step[0]
            n = F_d.shape[0] // 2
            Ct = np.hstack([cell.closed_loop.model.C, np.zeros((3, n))])
            rows = np.empty((tables.num_times - 1, 3, n))
            for j in range(rows.shape[0]):
                rows[j] = Ct[:, :n]
                Ct = Ct @ F_d
            self._initial_rows[cell.key] = rows
        dP = np.asarray(covariance, dtype=float) - cell.kalman.P_plus
        sigma = tables.Sigma_q.copy()
        sigma[:-1] += np.einsum("jan,nm,jbm->jab", rows, dP, rows)
        sigma = 0.5 * (sigma + np.swapaxes(sigma, 1, 2))
        return CulledLQGObstacle(
            cell,
            self.cache.obstacles,
            p=self.cache.p,
            bound=self.cache.bound,
            tables=dataclasses.replace(tables, Sigma_q=sigma),
        )

    def offered(self, position) -> np.ndarray:
        """Indices (ascending) of the candidates offered at ``position`` (3,)."""
        dist = np.linalg.norm(self.path.candidates - np.asarray(position)[None, :3], axis=1)
        idx = np.flatnonzero(dist <= self.lookahead)
        return idx if idx.size else np.array([int(np.argmin(dist))])

    def __call__(self, x_hat, last_target, covariance=None):
        key = self.cache.key(x_hat[:3])
        cell = self.cache.cell(key)
        obstacle = cell.obstacle if covariance is None else self.degraded_obstacle(cell, covariance)
        x_lin = to_linear_coordinates(x_hat, self.cache.params)
        idx = self.offered(x_hat[:3])
        sel = select_target(obstacle, _Candidates(self.path.candidates[idx]), x_lin, last_target)
        if sel.index >= 0:
            sel = dataclasses.replace(sel, index=int(idx[sel.index]))
        return sel, key


class QuadrotorSelector(LeafSystem):
    """Every ``period`` s from t = 0: choose the target outside the LQG-Obstacle of x̂.

    Input ports ``"x_hat"`` (13) and, optional, the estimator's ``"covariance"`` (169) and
    ``"degraded"`` (1): while degraded, the policy is given the covariance (the LQG-Obstacle of
    the estimate the robot really has). Output ports (all discrete state): ``"target"`` (3, m),
    ``"status"`` (``STATUS_FIELDS``, as ``systems.common.LQGObstacleSelector``: blocked flag,
    candidate index, the cycle's wall-clock time in ms — relinearisation included — and the
    running counts of cycles and blocked cycles) and ``"linearization"`` (3): the key of the
    cell the cycle used, which the estimator's next update applies. A policy may return the
    key None (an overrunning cycle's discarded result, ``faults.OverrunPolicy``): the held
    key is kept.
    """

    def __init__(self, policy: QuadrotorPolicy, *, initial_target, initial_key, period: float):
        super().__init__()
        self.policy = policy
        self.period = float(period)
        self.x_hat_input = self.DeclareVectorInputPort("x_hat", STATE_SIZE)
        self.covariance_input = self.DeclareVectorInputPort("covariance", STATE_SIZE**2)
        self.degraded_input = self.DeclareVectorInputPort("degraded", 1)
        self._target_index = self.DeclareDiscreteState(np.asarray(initial_target, dtype=float))
        self._status_index = self.DeclareDiscreteState(np.zeros(len(STATUS_FIELDS)))
        self._key_index = self.DeclareDiscreteState(np.asarray(initial_key, dtype=float))
        self.DeclarePeriodicDiscreteUpdateEvent(self.period, 0.0, self._update)
        self.target_output = self.DeclareStateOutputPort("target", self._target_index)
        self.status_output = self.DeclareStateOutputPort("status", self._status_index)
        self.linearization_output = self.DeclareStateOutputPort("linearization", self._key_index)

    def _update(self, context, discrete_state):
        x_hat = self.x_hat_input.Eval(context)
        last = context.get_discrete_state(self._target_index).get_value()
        status = context.get_discrete_state(self._status_index).get_value()
        # The covariance is passed only while degraded: nominal cycles keep the two-argument
        # policy protocol (``quadrotor.bench`` wraps the policy with it).
        extra = ()
        if self.degraded_input.HasValue(context) and self.degraded_input.Eval(context)[0] > 0.5:
            extra = (self.covariance_input.Eval(context).reshape(STATE_SIZE, STATE_SIZE),)
        start = time.perf_counter()
        selection, key = self.policy(x_hat, last, *extra)
        elapsed_ms = (time.perf_counter() - start) * 1e3
        if key is None:
            key = context.get_discrete_state(self._key_index).get_value()
        discrete_state.get_mutable_vector(self._target_index).SetFromVector(selection.target)
        discrete_state.get_mutable_vector(self._key_index).SetFromVector(np.asarray(key, float))
        discrete_state.get_mutable_vector(self._status_index).SetFromVector(
            status_record(selection, elapsed_ms, status)
        )
        return EventStatus.Succeeded()
