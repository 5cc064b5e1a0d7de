"""An MPC peer (``peers.mpc``) as a Drake system: a drop-in for the selector plus the LQG law.

Every ``period`` s from t = 0 it reads the estimate and the world (the obstacles, from the
SceneGraph's query port through a ``scene.ObstacleReader``, as the selector does), runs one MPC
cycle and holds the plant input in discrete state until the next cycle (a zero-order hold). The
previous cycle's plan (predicted positions and path arc length), which the next cycle linearises
its obstacle constraints at, is discrete state too, so a context holds all of the run's state.
"""

from __future__ import annotations

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.geometry import QueryObject
from pydrake.systems.framework import EventStatus, LeafSystem

from ..errors import LQGObsError
from ..peers.mpc import MpcPlan

#: Layout of the ``"status"`` output and discrete state.
MPC_STATUS_FIELDS = ("feasible", "solve_ms", "cycles", "infeasible_cycles")


class MpcControllerSystem(LeafSystem):
    """Runs ``controller`` (a ``peers.mpc.ModelPredictiveController``) every ``period`` s.

    ``reader``: a ``scene.ObstacleReader`` turning the query object into the world;
    ``num_states`` n and ``num_inputs`` m: the robot's. Input ports ``"x_hat"`` (n) and
    ``"geometry_query"`` (the SceneGraph's query object). Output ports (discrete state): ``"u"``
    (m): the absolute plant input ``ū + u_lin`` (the quadrotor's hover input added; the planar
    robot's ū = 0), ``ū`` before the first cycle; ``"status"`` (``MPC_STATUS_FIELDS``: the last
    cycle's feasible flag, its wall-clock time in ms, running counts of cycles and infeasible
    cycles); ``"plan"`` ((H+1) d): the last cycle's predicted positions, row-major, m.
    """

    def __init__(self, controller, reader, *, num_states: int, num_inputs: int, period=1 / 30):
        super().__init__()
        period = float(period)
        if not (np.isfinite(period) and period > 0):
            raise LQGObsError(f"MPC controller period must be > 0 s, got {period!r}")
        u_bar = np.asarray(controller.u_bar, dtype=float)
        if u_bar.shape != (num_inputs,):
            raise LQGObsError(
                f"MPC controller has {u_bar.size} inputs, the system was given {num_inputs}"
            )
        self.controller = controller
        self.reader = reader
        self.period = period
        settings = controller.settings
        self._plan_shape = (settings.horizon + 1, controller.robot.dim)
        self.x_hat_input = self.DeclareVectorInputPort(name="x_hat", size=num_states)
        self.query_input = self.DeclareAbstractInputPort(
            name="geometry_query", model_value=AbstractValue.Make(QueryObject())
        )
        self._u_index = self.DeclareDiscreteState(u_bar)
        self._status_index = self.DeclareDiscreteState(np.zeros(len(MPC_STATUS_FIELDS)))
        # Plan memory: s_0 (m), then the predicted positions (H+1, d), row-major.
        self._plan_index = self.DeclareDiscreteState(np.zeros(1 + int(np.prod(self._plan_shape))))
        self.DeclarePeriodicDiscreteUpdateEvent(
            period_sec=self.period, offset_sec=0.0, update=self._update
        )
        self.u_output = self.DeclareStateOutputPort("u", self._u_index)
        self.status_output = self.DeclareStateOutputPort("status", self._status_index)
        self.DeclareVectorOutputPort(
            "plan", int(np.prod(self._plan_shape)), self._calc_plan, {self.xd_ticket()}
        )

    def _previous(self, context):
        status = context.get_discrete_state(self._status_index).get_value()
        if status[2] < 1:
            return None
        memory = context.get_discrete_state(self._plan_index).get_value()
        return MpcPlan(memory[1:].reshape(self._plan_shape).copy(), float(memory[0]))

    def _update(self, context, discrete_state):
        x_hat = self.x_hat_input.Eval(context)
        world = self.reader.read(self.query_input.Eval(context))
        status = context.get_discrete_state(self._status_index).get_value()
        step = self.controller(x_hat, world, self._previous(context))
        discrete_state.get_mutable_vector(self._u_index).SetFromVector(step.u_plant)
        discrete_state.get_mutable_vector(self._status_index).SetFromVector(
            [
                float(step.feasible),
                step.solve_ms,
                status[2] + 1,
                status[3] + float(not step.feasible),
            ]
        )
        discrete_state.get_mutable_vector(self._plan_index).SetFromVector(
            np.concatenate([[step.arc_length], step.predicted.ravel()])
        )
        return EventStatus.Succeeded()

    def _calc_plan(self, context, output):
        output.SetFromVector(context.get_discrete_state(self._plan_index).get_value()[1:])
