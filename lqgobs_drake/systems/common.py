"""Robot-independent Drake systems: estimator, selector, controller, pose and clearance."""

from __future__ import annotations

import time

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.geometry import FramePoseVector, QueryObject
from pydrake.math import RigidTransform
from pydrake.systems.framework import BasicVector, EventStatus, LeafSystem

#: Layout of the selector's ``"status"`` output and discrete state.
STATUS_FIELDS = ("blocked", "candidate_index", "compute_ms", "cycles", "blocked_cycles")


class SteadyStateKalmanFilterSystem(LeafSystem):
    """Continuous-time steady-state Kalman filter ``x̂̇ = A x̂ + B u + K (z − H x̂)``.

    Input ports ``"z"`` (k) and ``"u"`` (m); output port ``"x_hat"`` (n); continuous state x̂,
    whose default is ``x_hat0`` (n,).
    """

    def __init__(self, A, B, H, K, x_hat0):
        super().__init__()
        self.A, self.B, self.H, self.K = (np.asarray(v, dtype=float) for v in (A, B, H, K))
        n, m = self.B.shape
        k = self.H.shape[0]
        self.DeclareContinuousState(BasicVector(np.asarray(x_hat0, dtype=float)))
        self.z_input = self.DeclareVectorInputPort(name="z", size=k)
        self.u_input = self.DeclareVectorInputPort(name="u", size=m)
        self.x_hat_output = self.DeclareVectorOutputPort(
            name="x_hat", size=n, calc=self._calc_x_hat, prerequisites_of_calc={self.xc_ticket()}
        )

    def DoCalcTimeDerivatives(self, context, derivatives):
        x_hat = context.get_continuous_state_vector().CopyToVector()
        z = self.z_input.Eval(context)
        u = self.u_input.Eval(context)
        xdot = self.A @ x_hat + self.B @ u + self.K @ (z - self.H @ x_hat)
        derivatives.get_mutable_vector().SetFromVector(xdot)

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
            [
                float(selection.blocked),
                float(selection.index),
                elapsed_ms,
                status[3] + 1,
                status[4] + float(selection.blocked),
            ]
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
