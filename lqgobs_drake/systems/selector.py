"""The LQG-Obstacle selector as a Drake system: one for every robot.

Every ``period`` s from t = 0 the selector reads the estimate and the world (the obstacles,
from the SceneGraph's query port, so that geometry that moves needs no other change), calls
its policy (``core.policy.SelectionPolicy``) and holds the chosen target in discrete state.

Overruns. A cycle whose computation took longer than ``period`` of wall-clock time is an
overrun and is counted (``status`` field ``overrun_cycles``). The simulated clock does not
wait for the computation, so by default the result is still applied at its instant: runs stay
deterministic for a seed, whatever the machine's load. With ``discard_late=True`` (real-time
emulation) a late result is discarded and the held target kept, as a real-time executor must;
the prediction behind the held target assumed it held, so the guarantee is kept. The cycles
``injected_overruns`` (0-based) are made to take ``overrun_delay_s`` and are always discarded.
"""

from __future__ import annotations

import time

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.geometry import QueryObject
from pydrake.systems.framework import EventStatus, LeafSystem

from ..core.selection import Selection

#: Layout of the selector's ``"status"`` output and discrete state.
STATUS_FIELDS = (
    "blocked",
    "candidate_index",
    "compute_ms",
    "cycles",
    "blocked_cycles",
    "overrun_cycles",
)


def status_record(selection: Selection, elapsed_ms: float, overrun: bool, previous) -> list:
    """The selector's next ``status`` (``STATUS_FIELDS``) after ``selection``, given the
    ``previous`` status vector: blocked flag, candidate index, compute time, running counts."""
    return [
        float(selection.blocked),
        float(selection.index),
        elapsed_ms,
        previous[3] + 1,
        previous[4] + float(selection.blocked),
        previous[5] + float(overrun),
    ]


def held_selection(last_target) -> Selection:
    """What a discarded (late) cycle yields: the held target and the held cell key."""
    return Selection(np.array(last_target, dtype=float), -1, False, "overrun", key=None)


class LQGObstacleSelector(LeafSystem):
    """Picks a target outside the LQG-Obstacle every ``period`` s and holds it.

    ``policy(x_hat, last_target, world, covariance) -> Selection`` (``core.policy``);
    ``reader``: a ``scene.ObstacleReader`` turning the query object into the world.
    Input ports ``"x_hat"`` (n), ``"geometry_query"`` (the SceneGraph's query object) and,
    optional, ``"covariance"`` (n²) and ``"degraded"`` (1): while degraded the policy is given
    the estimate's covariance. Output ports (discrete state): ``"target"`` (d, m), ``"status"``
    (``STATUS_FIELDS``: blocked flag, candidate index, the cycle's wall-clock compute time in
    ms, running counts of cycles, blocked cycles and overruns) and, when
    ``linearization_size`` > 0, ``"linearization"``: the key of the loop cell the cycle used
    (the estimator's next update applies it).
    """

    def __init__(
        self,
        policy,
        reader,
        *,
        num_states: int,
        initial_target,
        initial_key=(),
        period: float = 1.0 / 30.0,
        discard_late: bool = False,
        injected_overruns=(),
        overrun_delay_s: float = 0.05,
    ):
        super().__init__()
        self.policy = policy
        self.reader = reader
        self.period = float(period)
        self.discard_late = bool(discard_late)
        self.injected_overruns = frozenset(int(c) for c in injected_overruns)
        self.overrun_delay_s = float(overrun_delay_s)
        initial_key = np.asarray(initial_key, dtype=float).reshape(-1)
        self.x_hat_input = self.DeclareVectorInputPort(name="x_hat", size=num_states)
        self.query_input = self.DeclareAbstractInputPort(
            name="geometry_query", model_value=AbstractValue.Make(QueryObject())
        )
        self.covariance_input = self.DeclareVectorInputPort("covariance", num_states**2)
        self.degraded_input = self.DeclareVectorInputPort("degraded", 1)
        self._target_index = self.DeclareDiscreteState(np.asarray(initial_target, dtype=float))
        self._status_index = self.DeclareDiscreteState(np.zeros(len(STATUS_FIELDS)))
        self.DeclarePeriodicDiscreteUpdateEvent(
            period_sec=self.period, offset_sec=0.0, update=self._update
        )
        self.target_output = self.DeclareStateOutputPort("target", self._target_index)
        self.status_output = self.DeclareStateOutputPort("status", self._status_index)
        self._key_index = None
        if initial_key.size:
            self._key_index = self.DeclareDiscreteState(initial_key)
            self.DeclareStateOutputPort("linearization", self._key_index)

    def _covariance(self, context):
        if self.degraded_input.HasValue(context) and self.degraded_input.Eval(context)[0] > 0.5:
            n = self.x_hat_input.size()
            return self.covariance_input.Eval(context).reshape(n, n)
        return None

    def _update(self, context, discrete_state):
        x_hat = self.x_hat_input.Eval(context)
        last = context.get_discrete_state(self._target_index).get_value()
        status = context.get_discrete_state(self._status_index).get_value()
        world = self.reader.read(self.query_input.Eval(context), context.get_time())
        covariance = self._covariance(context)
        injected = int(status[3]) in self.injected_overruns
        start = time.perf_counter()
        selection = self.policy(x_hat, last, world, covariance)
        if injected:
            while time.perf_counter() - start < self.overrun_delay_s:
                time.sleep(0.002)
        elapsed_ms = (time.perf_counter() - start) * 1e3
        overrun = injected or elapsed_ms > 1e3 * self.period
        if injected or (overrun and self.discard_late):
            selection = held_selection(last)
        discrete_state.get_mutable_vector(self._target_index).SetFromVector(selection.target)
        discrete_state.get_mutable_vector(self._status_index).SetFromVector(
            status_record(selection, elapsed_ms, overrun, status)
        )
        if self._key_index is not None and selection.key is not None:
            discrete_state.get_mutable_vector(self._key_index).SetFromVector(
                np.asarray(selection.key, dtype=float)
            )
        return EventStatus.Succeeded()
