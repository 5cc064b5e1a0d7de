"""The input the served estimator integrates: each command as the robot applies it.

A robot on LCM applies a command from the moment it reads it until the next one. The
controller publishes its command every ``period`` s; when the robot reads each one ``lag``
whole periods after it was published (the transport's and the robot's own latency, rounded to
command periods), the input it applies over ``[t_k, t_k + period)`` is the command published
at ``t_k − lag · period``. An estimator that integrates the command at the instant it was
published predicts the robot's motion with a bias of one lag: small for one command, but
where no measurement corrects it (the watchdog's dead reckoning, docs/hardware.md) it becomes
the robot's drift. ``AppliedCommand`` holds the command over its period and delays it by
``lag`` periods, so that the estimator integrates what the robot applies (docs/hardware.md,
"Command lag"). With ``lag`` = 0 it is a zero-order hold of the command.
"""

from __future__ import annotations

import numpy as np
from pydrake.systems.framework import BasicVector, LeafSystem

from ..errors import LQGObsError

__all__ = ["AppliedCommand", "check_lag"]


def check_lag(lag, where: str = "--command-lag") -> int:
    """``lag`` as an int, or ``LQGObsError`` naming ``where`` unless it is a whole number of
    command periods >= 0."""
    whole = isinstance(lag, (int, np.integer)) and not isinstance(lag, bool)
    if not whole or lag < 0:
        raise LQGObsError(f"{where} must be a whole number of command periods >= 0, got {lag!r}")
    return int(lag)


class AppliedCommand(LeafSystem):
    """Input ``"u"`` (m inputs), output ``"applied"`` (m): the command sampled every
    ``period`` s from t = 0 and held, ``lag`` (an integer ≥ 0) samples late; before the
    robot has a command that old it applies ``initial`` (m,), the input it holds before its
    first command (the robot's ū)."""

    def __init__(self, period: float, lag: int, initial):
        super().__init__()
        if not np.isfinite(period) or period <= 0:
            raise LQGObsError(f"command period must be > 0 s, got {period!r}")
        initial = np.asarray(initial, dtype=float).reshape(-1)
        self.lag = check_lag(lag, "lag")
        self.size = initial.size
        self.DeclareVectorInputPort("u", self.size)
        # The samples from the newest to the one the robot applies now (lag + 1 of them).
        self._buffer = self.DeclareDiscreteState(np.tile(initial, self.lag + 1))
        self.DeclarePeriodicDiscreteUpdateEvent(
            period_sec=float(period), offset_sec=0.0, update=self._sample
        )
        self.DeclareVectorOutputPort("applied", self.size, self._applied)

    def _sample(self, context, discrete_state):
        old = context.get_discrete_state(self._buffer).get_value()
        new = np.concatenate([self.get_input_port(0).Eval(context), old[: self.lag * self.size]])
        discrete_state.get_mutable_vector(self._buffer).SetFromVector(new)

    def _applied(self, context, output: BasicVector):
        buffer = context.get_discrete_state(self._buffer).get_value()
        output.SetFromVector(buffer[self.lag * self.size :])
