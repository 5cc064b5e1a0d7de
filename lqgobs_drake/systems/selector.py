"""Robot-independent Drake systems: estimator, selector, controller, pose and clearance."""

from __future__ import annotations

import time

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.geometry import FramePoseVector, QueryObject
from pydrake.math import RigidTransform
from pydrake.systems.framework import BasicVector, EventStatus, LeafSystem

from ..errors import ModelError

#: Layout of the selector's ``"status"`` output and discrete state.
STATUS_FIELDS = ("blocked", "candidate_index", "compute_ms", "cycles", "blocked_cycles")


#: Per-sample false-alarm probability of the innovation gate: a valid sample is rejected with
#: this probability (χ²_k quantile 41.4 for k = 2), so the gate never fires at realistic noise.
GATE_FALSE_ALARM = 1e-9
#: Default period (s) at which the estimator counts rejected measurement samples (the
#: planar diagram's noise sample period, over which each held measurement sample is constant).
DEFAULT_SAMPLE_PERIOD = 0.005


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


def status_record(selection, elapsed_ms: float, previous) -> list[float]:
    """The selector's next ``status`` (``STATUS_FIELDS``) after ``selection``, given the
    ``previous`` status vector: blocked flag, candidate index, compute time, running counts."""
    return [
        float(selection.blocked),
        float(selection.index),
        elapsed_ms,
        previous[3] + 1,
        previous[4] + float(selection.blocked),
    ]


class SteadyStateKalmanFilterSystem(LeafSystem):
    """Continuous-time steady-state Kalman filter ``x̂̇ = A x̂ + B u + K (z − H x̂)``.

    Input ports ``"z"`` (k) and ``"u"`` (m); output ports ``"x_hat"`` (n) and
    ``"rejected_measurements"`` (1); continuous state x̂, whose default is ``x_hat0`` (n,).

    Faults (issue 6): a measurement with a non-finite entry, or (when ``innovation_covariance``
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


class LQGController(LeafSystem):
    """The LQG law ``u = ū − L (x̂ − x̄) + E (c − c̄)`` (for the planar robot ū, x̄, c̄ = 0).

    Input ports ``"x_hat"`` (n) and ``"target"`` (d); output port ``"u"`` (m).
    """

    def __init__(self, L, E, *, x_bar=None, u_bar=None, c_bar=None):
        super().__init__()
        self.L, self.E = np.asarray(L, dtype=float), np.asarray(E, dtype=float)
        m, n = self.L.shape
        d = self.E.shape[1]
        self.x_bar = np.zeros(n) if x_bar is None else np.asarray(x_bar, dtype=float)
        self.u_bar = np.zeros(m) if u_bar is None else np.asarray(u_bar, dtype=float)
        self.c_bar = np.zeros(d) if c_bar is None else np.asarray(c_bar, dtype=float)
        self.x_hat_input = self.DeclareVectorInputPort(name="x_hat", size=n)
        self.target_input = self.DeclareVectorInputPort(name="target", size=d)
        self.u_output = self.DeclareVectorOutputPort(name="u", size=m, calc=self._calc_u)

    def _calc_u(self, context, output):
        x_hat = self.x_hat_input.Eval(context)
        c = self.target_input.Eval(context)
        u = self.u_bar - self.L @ (x_hat - self.x_bar) + self.E @ (c - self.c_bar)
        output.SetFromVector(u)


class LQGObstacleSelector(LeafSystem):
    """Picks a target outside the LQG-Obstacle every ``period`` s and holds it.

    ``policy(x_hat, last_target) -> Selection`` is the numerical core (for example
    ``functools.partial(select_target, obstacle, path)``). Input port ``"x_hat"`` (n);
    output ports ``"target"`` (d) and ``"status"`` (see ``STATUS_FIELDS``: blocked flag, chosen
    candidate index, the cycle's wall-clock compute time in ms, and running counts of cycles
    and blocked cycles). Both outputs are discrete state, updated at ``period`` from t = 0.
    The compute time is the one non-deterministic number; nothing in the loop depends on it.
    """

    def __init__(self, policy, *, num_states: int, initial_target, period: float = 1.0 / 30.0):
        super().__init__()
        self.policy = policy
        self.period = float(period)
        initial_target = np.asarray(initial_target, dtype=float)
        self.x_hat_input = self.DeclareVectorInputPort(name="x_hat", size=num_states)
        self._target_index = self.DeclareDiscreteState(initial_target)
        self._status_index = self.DeclareDiscreteState(np.zeros(len(STATUS_FIELDS)))
        self.DeclarePeriodicDiscreteUpdateEvent(
            period_sec=self.period, offset_sec=0.0, update=self._update
        )
        self.target_output = self.DeclareStateOutputPort("target", self._target_index)
        self.status_output = self.DeclareStateOutputPort("status", self._status_index)

    def _update(self, context, discrete_state):
        x_hat = self.x_hat_input.Eval(context)
        last = context.get_discrete_state(self._target_index).get_value()
        status = context.get_discrete_state(self._status_index).get_value()
        start = time.perf_counter()
        selection = self.policy(x_hat, last)
        elapsed_ms = (time.perf_counter() - start) * 1e3
        discrete_state.get_mutable_vector(self._target_index).SetFromVector(selection.target)
        discrete_state.get_mutable_vector(self._status_index).SetFromVector(
            status_record(selection, elapsed_ms, status)
        )
        return EventStatus.Succeeded()


class RobotPose(LeafSystem):
    """Places the robot's geometry frame at its position: input ``"state"`` (n), output
    ``"geometry_pose"`` (FramePoseVector). ``C`` (d, n) extracts the position; a planar
    position sits at z = 0."""

    def __init__(self, frame_id, C):
        super().__init__()
        self.frame_id = frame_id
        self.C = np.asarray(C, dtype=float)
        self.state_input = self.DeclareVectorInputPort(name="state", size=self.C.shape[1])
        self.pose_output = self.DeclareAbstractOutputPort(
            name="geometry_pose",
            alloc=lambda: AbstractValue.Make(FramePoseVector()),
            calc=self._calc_pose,
        )

    def _calc_pose(self, context, output):
        pos = self.C @ self.state_input.Eval(context)
        if pos.size == 2:
            pos = np.append(pos, 0.0)
        output.get_mutable_value().set_value(self.frame_id, RigidTransform(pos))


class ClearanceMonitor(LeafSystem):
    """Ground truth from Drake's geometry queries: the robot's signed distance to the nearest
    obstacle (m; negative when penetrating). Input ports ``"geometry_query"`` and ``"state"``;
    output port ``"clearance"`` (1).

    With a robot geometry (``robot_geometry_id``), the distance is Drake's signed distance
    between the robot's sphere and each obstacle; a point robot (radius 0) uses the signed
    distance from its position to the obstacles.
    """

    def __init__(self, obstacle_ids, C, *, robot_geometry_id=None):
        super().__init__()
        self.obstacle_ids = list(obstacle_ids)
        self.robot_geometry_id = robot_geometry_id
        self.C = np.asarray(C, dtype=float)
        self.query_input = self.DeclareAbstractInputPort(
            name="geometry_query", model_value=AbstractValue.Make(QueryObject())
        )
        self.state_input = self.DeclareVectorInputPort(name="state", size=self.C.shape[1])
        self.clearance_output = self.DeclareVectorOutputPort(
            name="clearance", size=1, calc=self._calc_clearance
        )

    def clearance(self, query: QueryObject, position) -> float:
        """Signed distance (m) from the robot to the nearest obstacle for one query."""
        if not self.obstacle_ids:
            return np.inf
        if self.robot_geometry_id is not None:
            return min(
                query.ComputeSignedDistancePairClosestPoints(self.robot_geometry_id, gid).distance
                for gid in self.obstacle_ids
            )
        pos = np.asarray(position, dtype=float)
        if pos.size == 2:
            pos = np.append(pos, 0.0)
        ids = set(self.obstacle_ids)
        return min(
            r.distance for r in query.ComputeSignedDistanceToPoint(pos, np.inf) if r.id_G in ids
        )

    def _calc_clearance(self, context, output):
        query = self.query_input.Eval(context)
        output.SetFromVector([self.clearance(query, self.C @ self.state_input.Eval(context))])
