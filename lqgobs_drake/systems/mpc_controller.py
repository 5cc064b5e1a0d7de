"""An MPC peer (``peers.mpc``) as a Drake system: a drop-in for the selector plus the LQG law.

Every ``period`` s from t = 0 it reads the estimate and the world (the obstacles, from the
SceneGraph's query port through a ``scene.ObstacleReader``, as the selector does), runs one MPC
cycle and holds the plant input in discrete state until the next cycle (a zero-order hold). The
previous cycle's plan (predicted positions and path arc length), which the next cycle linearises
its obstacle constraints at, is discrete state too, so a context holds all of the run's state.

Its ``"status"`` output starts with the selector's layout (``systems.selector.STATUS_FIELDS``),
so that a run's summary, overrun count and stall detection read either system alike: a cycle is
*blocked* when its QP failed (infeasible: the brake fallback of ``peers.mpc`` was applied), its
compute time is the whole MPC cycle (building and solving the QP), and its "candidate" is the
last guiding-path candidate not beyond the end of the plan's reference (``"target"``, the
reference at step H), −1 without candidates. For a relinearised robot (the quadrotor) it also
outputs the key of the loop cell each cycle used (``"linearization"``), as the selector does.

Moving obstacles: the controller predicts each along its motion over the horizon
(``peers.mpc.ModelPredictiveController.half_spaces``), a known one along its known motion and
a tracked one (given ``tracks``, ``systems.tracker.Track``: the selector's ``"tracks"`` input,
``systems.tracker.track_obstacles``) along its track's mean with the track's predicted
covariance.

A cycle's ``compute_ms`` is its whole wall-clock time, from reading the world to the input, as
the selector's; ``build_ms`` and ``qp_ms`` split the controller's part into building the
program and solving it.
"""

from __future__ import annotations

import time

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.geometry import QueryObject
from pydrake.systems.framework import EventStatus, LeafSystem

from ..errors import LQGObsError
from ..peers.mpc import MpcPlan
from .selector import STATUS_FIELDS
from .tracker import track_obstacles

#: Layout of the ``"status"`` output and discrete state: the selector's (``STATUS_FIELDS``;
#: ``compute_ms`` is the MPC cycle's wall-clock time, world read included), the last cycle's
#: feasible flag, the running count of infeasible cycles (equal to ``blocked_cycles``), the
#: last cycle's program-building and solving times (ms) and the running count of cycles whose
#: soft constraints gave way (``peers.mpc.MpcStep.softened``).
MPC_STATUS_FIELDS = STATUS_FIELDS + (
    "feasible",
    "infeasible_cycles",
    "build_ms",
    "qp_ms",
    "softened_cycles",
)


def mpc_status_record(
    feasible: bool, index: int, ms: float, period: float, previous, step=None
) -> list:
    """The next ``"status"`` (``MPC_STATUS_FIELDS``) after a cycle (``feasible`` flag,
    candidate ``index``, wall-clock ``ms``; ``period`` s) given the ``previous`` status;
    ``step`` (the cycle's ``peers.mpc.MpcStep``) gives the build and solve times and the
    softened flag (0 without it)."""
    blocked = float(not feasible)
    build, qp, soft = (0.0, 0.0, 0.0) if step is None else (
        step.build_ms, step.qp_ms, float(step.softened))  # fmt: skip
    return [
        blocked,
        float(index),
        ms,
        previous[3] + 1,
        previous[4] + blocked,
        previous[5] + float(ms > 1e3 * period),
        float(feasible),
        previous[7] + blocked,
        build,
        qp,
        previous[10] + soft,
    ]


class MpcControllerSystem(LeafSystem):
    """Runs ``controller`` (a ``peers.mpc.ModelPredictiveController``) every ``period`` s.

    ``reader``: a ``scene.ObstacleReader`` turning the query object into the world;
    ``num_states`` n and ``num_inputs`` m: the robot's; ``candidate_arc_lengths`` (c,): the
    guiding path's candidates' arc lengths (m; None: no candidates); ``initial_key``: the loop
    cell key before the first cycle (non-empty for a relinearised robot: adds the
    ``"linearization"`` output). Input ports ``"x_hat"`` (n) and ``"geometry_query"`` (the
    SceneGraph's query object). Output ports (discrete state): ``"u"`` (m): the absolute plant
    input ``ū + u_lin`` (the quadrotor's hover input added; the planar robot's ū = 0), ``ū``
    before the first cycle; ``"target"`` (d): the reference at the end of the horizon, m;
    ``"status"`` (``MPC_STATUS_FIELDS``, module doc); ``"plan"`` ((H+1) d): the last cycle's
    predicted positions, row-major, m; ``"linearization"`` (the cell key), when keyed.
    ``tracks`` (``systems.tracker.Track``): adds the input ``"tracks"`` (Σ ``Track.size``,
    module doc).
    """

    def __init__(
        self,
        controller,
        reader,
        *,
        num_states: int,
        num_inputs: int,
        period: float = 1 / 30,
        candidate_arc_lengths=None,
        initial_key=(),
        tracks=(),
    ):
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
        dim = controller.robot.dim
        self._plan_shape = (settings.horizon + 1, dim)
        arcs = () if candidate_arc_lengths is None else candidate_arc_lengths
        self._candidate_arcs = np.asarray(arcs, dtype=float).reshape(-1)
        initial_key = np.asarray(initial_key, dtype=float).reshape(-1)
        self.x_hat_input = self.DeclareVectorInputPort(name="x_hat", size=num_states)
        self.query_input = self.DeclareAbstractInputPort(
            name="geometry_query", model_value=AbstractValue.Make(QueryObject())
        )
        self.tracks = tuple(tracks)
        self.tracks_input = None
        if self.tracks:
            size = sum(track.size for track in self.tracks)
            self.tracks_input = self.DeclareVectorInputPort("tracks", size)
        self._u_index = self.DeclareDiscreteState(u_bar)
        self._status_index = self.DeclareDiscreteState(np.zeros(len(MPC_STATUS_FIELDS)))
        self._target_index = self.DeclareDiscreteState(np.asarray(controller.path_points[0]))
        # Plan memory: s_0 (m), then the predicted positions (H+1, d), row-major.
        self._plan_index = self.DeclareDiscreteState(np.zeros(1 + int(np.prod(self._plan_shape))))
        self.DeclarePeriodicDiscreteUpdateEvent(
            period_sec=self.period, offset_sec=0.0, update=self._update
        )
        self.u_output = self.DeclareStateOutputPort("u", self._u_index)
        self.target_output = self.DeclareStateOutputPort("target", self._target_index)
        self.status_output = self.DeclareStateOutputPort("status", self._status_index)
        self.DeclareVectorOutputPort(
            "plan", int(np.prod(self._plan_shape)), self._calc_plan, {self.xd_ticket()}
        )
        self._key_index = None
        if initial_key.size:
            self._key_index = self.DeclareDiscreteState(initial_key)
            self.DeclareStateOutputPort("linearization", self._key_index)

    def release_caches(self) -> None:
        """Forget the controller's memoised QP models (rebuilt on demand, the same)."""
        self.controller.clear_memos()

    def candidate_index(self, arc_length: float) -> int:
        """The last candidate whose arc length is at most ``arc_length`` (m), −1 if none."""
        return int(np.searchsorted(self._candidate_arcs, arc_length + 1e-9, side="right")) - 1

    def _previous(self, context):
        status = context.get_discrete_state(self._status_index).get_value()
        if status[3] < 1:
            return None
        memory = context.get_discrete_state(self._plan_index).get_value()
        return MpcPlan(memory[1:].reshape(self._plan_shape).copy(), float(memory[0]))

    def _update(self, context, discrete_state):
        x_hat = self.x_hat_input.Eval(context)
        start = time.perf_counter()  # from here, as the selector's cycle: world read included
        now = context.get_time()
        world = self.reader.read(self.query_input.Eval(context), now)
        moving = tuple(world.moving)
        if self.tracks_input is not None:
            moving += track_obstacles(self.tracks, self.tracks_input.Eval(context), now)
        status = context.get_discrete_state(self._status_index).get_value()
        step = self.controller(x_hat, world, self._previous(context), moving=moving, now=now)
        ms = (time.perf_counter() - start) * 1e3
        end = self.controller.reference_arcs(step.arc_length)[-2]  # the reference at step H
        index = self.candidate_index(end)
        discrete_state.get_mutable_vector(self._u_index).SetFromVector(step.u_plant)
        discrete_state.get_mutable_vector(self._target_index).SetFromVector(step.reference[-1])
        discrete_state.get_mutable_vector(self._status_index).SetFromVector(
            mpc_status_record(step.feasible, index, ms, self.period, status, step)
        )
        if self._key_index is not None:
            key = self.controller.robot.cell_key(x_hat)
            discrete_state.get_mutable_vector(self._key_index).SetFromVector(
                np.asarray(key, dtype=float)
            )
        discrete_state.get_mutable_vector(self._plan_index).SetFromVector(
            np.concatenate([[step.arc_length], step.predicted.ravel()])
        )
        return EventStatus.Succeeded()

    def _calc_plan(self, context, output):
        output.SetFromVector(context.get_discrete_state(self._plan_index).get_value()[1:])
