"""State estimators as Drake systems: one family, one port layout.

* ``SteadyStateKalmanFilterSystem``: the continuous-time steady-state filter of a linear
  model (the planar and point3d robots), with finiteness and χ² innovation gating.
* ``SteadyStateDiscreteKalmanFilter``: the discrete-time steady-state filter of a nonlinear
  model relinearised per cell and updated at a camera's frame rate (the quadrotor), gated per
  sensor group, with missing readings and covariance tracking while degraded.

Both take inputs ``"z"`` and ``"u"`` and give ``"x_hat"`` and ``"rejected_measurements"``.

Timing of the discrete filter at each frame t_k (period Δ), as the simulator orders events:
the estimator's unrestricted update x̂⁺ = x̂⁻ + K (z − h(x̂⁻)) runs first, with the cell the
selector chose at t_{k−1}; the selector's discrete update then reads x̂⁺; between frames x̂
follows the model's own prediction with the applied input. The sampled-data prediction tables
(``core.model.sampled_data``) describe exactly this filter.

Faults. The measurement falls into sensor groups. At each frame a group is *missing* (its
``"available"`` flag is 0: a dropped frame delivers no reading) or *rejected* (a non-finite
entry, or its innovation fails a χ² gate ``νᵀ S⁻¹ ν > χ²_k⁻¹(1 − GATE_FALSE_ALARM)`` with
``S = H_g P⁻ H_gᵀ + N_g``); either way it is left out of the update. With a group left out
the filter tracks its covariance (the optimal gain of the groups it has, Joseph form, and
``P⁻ = F P⁺ Fᵀ + Q_d`` between frames); once every group is back it applies the steady-state
gain again until P⁺ ≤ (1 + ``RECOVERY_TOLERANCE``) × the cell's, then it is nominal. While
degraded it outputs ``"degraded"`` = 1 and its P⁺ on ``"covariance"``, so that the selector
certifies targets for the estimate the robot really has (``docs/method.md``, "Faults").
"""

from __future__ import annotations

import numpy as np
from pydrake.systems.framework import BasicVector, EventStatus, LeafSystem

from ..errors import ModelError
from .noise import NOISE_SAMPLE_PERIOD

#: Default period (s) at which the continuous filter counts rejected measurement samples: the
#: noise sources' sample period.
DEFAULT_SAMPLE_PERIOD = NOISE_SAMPLE_PERIOD
#: Per-sample false-alarm probability of the innovation gate: a valid sample is rejected with
#: this probability (χ²_k quantile 41.4 for k = 2), so the gate never fires at realistic noise.
GATE_FALSE_ALARM = 1e-9


def innovation_gate(num_measurements: int, false_alarm: float = GATE_FALSE_ALARM) -> float:
    """χ²_k quantile (k = ``num_measurements``) that a valid innovation exceeds with
    probability ``false_alarm``."""
    from scipy.stats import chi2

    return float(chi2.isf(false_alarm, num_measurements))


def sampled_innovation_covariance(H, P, N, sample_period: float) -> np.ndarray:
    """Covariance (k, k) of the innovation of one held measurement sample, H P Hᵀ + N/h.

    ``P`` (n, n): the filter's error covariance; ``N`` (k, k): the measurement noise spectral
    density; ``sample_period`` h (s): how long each noise sample is held.
    """
    H, P, N = (np.asarray(v, dtype=float) for v in (H, P, N))
    return H @ P @ H.T + N / float(sample_period)


class SteadyStateKalmanFilterSystem(LeafSystem):
    """Continuous-time steady-state Kalman filter ``x̂̇ = A x̂ + B u + K (z − H x̂)``.

    Input ports ``"z"`` (k) and ``"u"`` (m); output ports ``"x_hat"`` (n) and
    ``"rejected_measurements"`` (1); continuous state x̂, whose default is ``x_hat0`` (n,).

    Faults: a measurement with a non-finite entry, or (when ``innovation_covariance``
    S (k, k) is given: the covariance of one held measurement sample's innovation, H P Hᵀ + N/h)
    one whose innovation ``ν = z − H x̂`` fails the χ² gate ``νᵀ S⁻¹ ν > gate`` (default
    ``innovation_gate(k)``), is rejected: while it persists the correction term is dropped and
    the filter predicts, ``x̂̇ = A x̂ + B u`` (a missing update, not a zero measurement). Every
    ``sample_period`` s (from t = 0) a discrete update checks the measurement and counts the
    rejected samples; the count is the ``"rejected_measurements"`` output. Valid measurements
    give exactly the unmodified filter.
    """

    def __init__(
        self,
        A,
        B,
        H,
        K,
        x_hat0,
        *,
        innovation_covariance=None,
        gate: float | None = None,
        sample_period: float = DEFAULT_SAMPLE_PERIOD,
    ):
        super().__init__()
        self.A, self.B, self.H, self.K = (np.asarray(v, dtype=float) for v in (A, B, H, K))
        n, m = self.B.shape
        k = self.H.shape[0]
        if innovation_covariance is None:
            self.innovation_information = None
        else:
            S = np.asarray(innovation_covariance, dtype=float)
            if S.shape != (k, k) or not np.all(np.isfinite(S)):
                raise ModelError(f"innovation_covariance must be a finite {k}x{k} matrix")
            self.innovation_information = np.linalg.inv(0.5 * (S + S.T))
        self.gate = innovation_gate(k) if gate is None else float(gate)
        self.sample_period = float(sample_period)
        self.DeclareContinuousState(BasicVector(np.asarray(x_hat0, dtype=float)))
        self._rejected_index = self.DeclareDiscreteState(np.zeros(1))
        self.z_input = self.DeclareVectorInputPort(name="z", size=k)
        self.u_input = self.DeclareVectorInputPort(name="u", size=m)
        self.x_hat_output = self.DeclareVectorOutputPort(
            name="x_hat", size=n, calc=self._calc_x_hat, prerequisites_of_calc={self.xc_ticket()}
        )
        self.rejected_output = self.DeclareStateOutputPort(
            "rejected_measurements", self._rejected_index
        )
        self.DeclarePeriodicDiscreteUpdateEvent(
            period_sec=self.sample_period, offset_sec=0.0, update=self._count_rejected
        )

    def measurement_valid(self, z: np.ndarray, x_hat: np.ndarray) -> bool:
        """Whether measurement ``z`` (k,) passes the finiteness check and the χ² gate."""
        if not np.all(np.isfinite(z)):
            return False
        if self.innovation_information is None:
            return True
        nu = z - self.H @ x_hat
        return bool(nu @ self.innovation_information @ nu <= self.gate)

    def DoCalcTimeDerivatives(self, context, derivatives):
        x_hat = context.get_continuous_state_vector().CopyToVector()
        z = self.z_input.Eval(context)
        u = self.u_input.Eval(context)
        xdot = self.A @ x_hat + self.B @ u
        if self.measurement_valid(z, x_hat):
            xdot = xdot + self.K @ (z - self.H @ x_hat)
        derivatives.get_mutable_vector().SetFromVector(xdot)

    def _count_rejected(self, context, discrete_state):
        x_hat = context.get_continuous_state_vector().CopyToVector()
        if not self.measurement_valid(self.z_input.Eval(context), x_hat):
            count = context.get_discrete_state(self._rejected_index).get_value()[0]
            discrete_state.get_mutable_vector(self._rejected_index).SetFromVector([count + 1])
        return EventStatus.Succeeded()

    def _calc_x_hat(self, context, output):
        output.SetFromVector(context.get_continuous_state_vector().CopyToVector())


#: A degraded filter is nominal again once its P⁺ ≤ (1 + this) × the cell's P⁺.
RECOVERY_TOLERANCE = 0.01


def _joseph(P_minus, K, H, N):
    IKH = np.eye(P_minus.shape[0]) - K @ H
    P = IKH @ P_minus @ IKH.T + K @ N @ K.T
    return 0.5 * (P + P.T)


class SteadyStateDiscreteKalmanFilter(LeafSystem):
    """Steady-state discrete-time Kalman filter for a nonlinear, relinearised robot, with
    per-group gating, missing readings and covariance tracking while degraded (module doc).

    ``model`` provides ``dynamics(x, u)`` (n,), ``measurement(x)`` (k,), ``sensor_groups``
    (name → rows of z), ``num_states``, ``num_inputs``, ``num_measurements``,
    ``linearization_size`` and the cells: ``cell(key)`` (with ``K`` and ``kalman``: ``P_plus``,
    ``P_minus``, ``H``, ``Nd``), ``cell_at(x_hat)``, and the between-frame ``F``, ``Qd``.

    Continuous state x̂ (n,), default ``x_hat0``: between updates ẋ̂ = f(x̂, u, 0). Every
    ``period`` s from t = 0, an unrestricted update x̂⁺ = x̂⁻ + K (z − h(x̂⁻)) with the gain of
    the cell named by the ``"linearization"`` input (ints as floats). Input ports ``"z"``
    (k), ``"u"`` (m), ``"linearization"`` (the cell key) and ``"available"`` (one flag per sensor
    group, 0 = no reading this frame; all 1 if unconnected). Output ports ``"x_hat"`` (n),
    ``"covariance"`` (n², P⁺ of the last update, row-major), ``"degraded"`` (1: the filter
    is tracking P⁺ after a fault), and counts since t = 0: ``"rejected_measurements"`` (frames
    with a group rejected), ``"dropped_frames"`` (frames with a group missing) and
    ``"rejected_by_group"`` (per group).
    """

    def __init__(
        self,
        model,
        x_hat0,
        *,
        period: float | None = None,
        false_alarm: float = GATE_FALSE_ALARM,
    ):
        super().__init__()
        self.model = model
        self.period = model.frame_period if period is None else float(period)
        groups = [np.asarray(rows, dtype=int) for rows in model.sensor_groups.values()]
        self.group_rows = groups
        n, m, k = model.num_states, model.num_inputs, model.num_measurements
        num_groups = len(groups)
        x_hat0 = np.asarray(x_hat0, dtype=float)
        self.gates = np.array([innovation_gate(rows.size, false_alarm) for rows in groups])
        self.DeclareContinuousState(BasicVector(x_hat0))
        P0 = model.cell_at(x_hat0).extra.kalman.P_plus
        self._P_index = self.DeclareDiscreteState(P0.reshape(-1))
        self._degraded_index = self.DeclareDiscreteState(np.zeros(1))
        self._rejected_index = self.DeclareDiscreteState(np.zeros(1))
        self._dropped_index = self.DeclareDiscreteState(np.zeros(1))
        self._by_group_index = self.DeclareDiscreteState(np.zeros(num_groups))
        self.z_input = self.DeclareVectorInputPort("z", k)
        self.u_input = self.DeclareVectorInputPort("u", m)
        self.linearization_input = self.DeclareVectorInputPort(
            "linearization", model.linearization_size
        )
        self.available_input = self.DeclareVectorInputPort("available", num_groups)
        self.x_hat_output = self.DeclareVectorOutputPort(
            "x_hat", n, self._calc_x_hat, prerequisites_of_calc={self.xc_ticket()}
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
        derivatives.get_mutable_vector().SetFromVector(self.model.dynamics(x_hat, u))

    def screen(self, nu, P_minus, cell, available):
        """Per group (``model.sensor_groups`` order): (used, rejected) bool arrays for innovation
        ``nu`` (k,) under prior covariance ``P_minus``; ``available`` (groups,) bool."""
        H, N = cell.kalman.H, cell.kalman.Nd
        used = np.zeros(len(self.group_rows), dtype=bool)
        rejected = np.zeros(len(self.group_rows), dtype=bool)
        for g, sl in enumerate(self.group_rows):
            if not available[g]:
                continue
            v = nu[sl]
            if not np.all(np.isfinite(v)):
                rejected[g] = True
                continue
            S = H[sl] @ P_minus @ H[sl].T + N[np.ix_(sl, sl)]
            rejected[g] = not float(v @ np.linalg.solve(S, v)) <= self.gates[g]
            used[g] = not rejected[g]
        return used, rejected

    def _update(self, context, state):
        x_prior = context.get_continuous_state_vector().CopyToVector()
        z = self.z_input.Eval(context)
        key = np.rint(self.linearization_input.Eval(context)).astype(int)
        cell = self.model.cell(tuple(key)).extra
        if self.available_input.HasValue(context):
            available = self.available_input.Eval(context) > 0.5
        else:
            available = np.ones(len(self.group_rows), dtype=bool)
        discrete = context.get_discrete_state()
        degraded = discrete.get_vector(self._degraded_index).GetAtIndex(0) > 0.5
        kf = cell.kalman
        if degraded:
            P_plus = (
                discrete.get_vector(self._P_index).CopyToVector().reshape(self.model.num_states, -1)
            )
            P_minus = self.model.F @ P_plus @ self.model.F.T + self.model.Qd
        else:
            P_minus = kf.P_minus
        with np.errstate(invalid="ignore"):
            nu = z - self.model.measurement(x_prior)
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
            rows = np.concatenate([self.group_rows[g] for g in np.flatnonzero(used)] + [[]])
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
