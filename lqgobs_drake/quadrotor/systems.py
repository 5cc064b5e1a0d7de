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
"""

from __future__ import annotations

import dataclasses
import time

import numpy as np
from pydrake.systems.framework import BasicVector, EventStatus, LeafSystem

from ..selection import GuidingPath, select_target
from ..systems.common import STATUS_FIELDS
from .cache import LinearizationCache
from .linearization import to_linear_coordinates
from .params import MEASUREMENT_SIZE, QuadrotorParams
from .plant import INPUT_SIZE, STATE_SIZE, quadrotor_dynamics
from .sensors import quadrotor_measurement


class QuadrotorKalmanFilter(LeafSystem):
    """Steady-state discrete-time Kalman filter for the nonlinear quadrotor.

    Continuous state x̂ (13,), default ``x_hat0``: between updates ẋ̂ = f(x̂, u, 0). Every
    ``period`` s from t = 0, an unrestricted update x̂⁺ = x̂⁻ + K (z − h(x̂⁻)) with the gain of
    the cell named by the ``"linearization"`` input (3 ints as floats). Input ports ``"z"``
    (13), ``"u"`` (4), ``"linearization"`` (3); output port ``"x_hat"`` (13).
    """

    def __init__(self, cache: LinearizationCache, x_hat0, *, period: float | None = None):
        super().__init__()
        self.cache = cache
        self.params: QuadrotorParams = cache.params
        self.period = cache.frame_period if period is None else float(period)
        self.DeclareContinuousState(BasicVector(np.asarray(x_hat0, dtype=float)))
        self.z_input = self.DeclareVectorInputPort("z", MEASUREMENT_SIZE)
        self.u_input = self.DeclareVectorInputPort("u", INPUT_SIZE)
        self.linearization_input = self.DeclareVectorInputPort("linearization", 3)
        self.x_hat_output = self.DeclareVectorOutputPort(
            "x_hat", STATE_SIZE, self._calc_x_hat, prerequisites_of_calc={self.xc_ticket()}
        )
        self.DeclarePeriodicUnrestrictedUpdateEvent(self.period, 0.0, self._update)

    def DoCalcTimeDerivatives(self, context, derivatives):
        x_hat = context.get_continuous_state_vector().CopyToVector()
        u = self.u_input.Eval(context)
        derivatives.get_mutable_vector().SetFromVector(
            quadrotor_dynamics(x_hat, u, None, self.params)
        )

    def _update(self, context, state):
        x_prior = context.get_continuous_state_vector().CopyToVector()
        z = self.z_input.Eval(context)
        key = np.rint(self.linearization_input.Eval(context)).astype(int)
        gain = self.cache.cell(key).K
        x_post = x_prior + gain @ (z - quadrotor_measurement(x_prior, None, self.params))
        state.get_mutable_continuous_state().get_mutable_vector().SetFromVector(x_post)
        return EventStatus.Succeeded()

    def _calc_x_hat(self, context, output):
        output.SetFromVector(context.get_continuous_state_vector().CopyToVector())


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

    ``__call__(x_hat, last_target) -> (Selection, key)``; the selection's ``index`` is into
    ``path.candidates``.
    """

    def __init__(self, cache: LinearizationCache, path: GuidingPath, *, lookahead=LOOKAHEAD):
        self.cache = cache
        self.path = path
        self.lookahead = float(lookahead)
        if not self.lookahead > 0:
            raise ValueError(f"lookahead must be > 0 m, got {lookahead!r}")

    def offered(self, position) -> np.ndarray:
        """Indices (ascending) of the candidates offered at ``position`` (3,)."""
        dist = np.linalg.norm(self.path.candidates - np.asarray(position)[None, :3], axis=1)
        idx = np.flatnonzero(dist <= self.lookahead)
        return idx if idx.size else np.array([int(np.argmin(dist))])

    def __call__(self, x_hat, last_target):
        key = self.cache.key(x_hat[:3])
        cell = self.cache.cell(key)
        x_lin = to_linear_coordinates(x_hat, self.cache.params)
        idx = self.offered(x_hat[:3])
        sel = select_target(
            cell.obstacle, _Candidates(self.path.candidates[idx]), x_lin, last_target
        )
        if sel.index >= 0:
            sel = dataclasses.replace(sel, index=int(idx[sel.index]))
        return sel, key


class QuadrotorSelector(LeafSystem):
    """Every ``period`` s from t = 0: choose the target outside the LQG-Obstacle of x̂.

    Input port ``"x_hat"`` (13). Output ports (all discrete state): ``"target"`` (3, m),
    ``"status"`` (``STATUS_FIELDS``, as ``systems.common.LQGObstacleSelector``: blocked flag,
    candidate index, the cycle's wall-clock time in ms — relinearisation included — and the
    running counts of cycles and blocked cycles) and ``"linearization"`` (3): the key of the
    cell the cycle used, which the estimator's next update applies.
    """

    def __init__(self, policy: QuadrotorPolicy, *, initial_target, initial_key, period: float):
        super().__init__()
        self.policy = policy
        self.period = float(period)
        self.x_hat_input = self.DeclareVectorInputPort("x_hat", STATE_SIZE)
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
        start = time.perf_counter()
        selection, key = self.policy(x_hat, last)
        elapsed_ms = (time.perf_counter() - start) * 1e3
        discrete_state.get_mutable_vector(self._target_index).SetFromVector(selection.target)
        discrete_state.get_mutable_vector(self._key_index).SetFromVector(np.asarray(key, float))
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
