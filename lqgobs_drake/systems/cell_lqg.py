"""The Kalman filter and LQG law of a robot relinearised per cell, as Drake systems.

Both read the key of the loop cell the selector used (its ``"linearization"`` output) and apply
that cell's model, gains and operating point (x̄, ū) (``controller.CellModel``, built by
``selector_robot.RelinearizedRobot.model``):

* ``CellKalmanFilter``: ``x̂̇ = A (x̂ − x̄) + B (u − ū) + K (z − z̄ − H (x̂ − x̄))``, inputs
  ``"z"`` (k), ``"u"`` (m), ``"linearization"``; output ``"x_hat"`` (n), from ``x_hat0``.
* ``CellLQGLaw``: ``u = ū − L (x̂ − x_offset) + E c``, inputs ``"x_hat"`` (n), ``"target"``
  (d), ``"linearization"``; output ``"u"`` (m).
"""

from __future__ import annotations

import numpy as np
from pydrake.systems.framework import BasicVector, LeafSystem


class CellKalmanFilter(LeafSystem):
    """The steady-state Kalman filter of the cell named by the ``"linearization"`` input
    (module doc); ``robot``: a ``selector_robot.RelinearizedRobot``; ``key_size``: the key's
    length; ``sizes``: ``(n, m, k)``."""

    def __init__(self, robot, x_hat0, *, key_size: int, sizes: tuple):
        super().__init__()
        self.robot = robot
        n, m, k = sizes
        self.DeclareContinuousState(BasicVector(np.asarray(x_hat0, dtype=float)))
        self.z_input = self.DeclareVectorInputPort("z", k)
        self.u_input = self.DeclareVectorInputPort("u", m)
        self.key_input = self.DeclareVectorInputPort("linearization", key_size)
        self.DeclareVectorOutputPort(
            "x_hat", n, self._calc_x_hat, prerequisites_of_calc={self.xc_ticket()}
        )

    def DoCalcTimeDerivatives(self, context, derivatives):
        model = self.robot.model(self.key_input.Eval(context))
        lin, K = model.lin, model.cell.closed_loop.K
        dx = context.get_continuous_state_vector().CopyToVector() - lin.x_bar
        du = self.u_input.Eval(context) - lin.u_bar
        innovation = self.z_input.Eval(context) - lin.z_bar - lin.H @ dx
        derivatives.get_mutable_vector().SetFromVector(lin.A @ dx + lin.B @ du + K @ innovation)

    def _calc_x_hat(self, context, output):
        output.SetFromVector(context.get_continuous_state_vector().CopyToVector())


class CellLQGLaw(LeafSystem):
    """The LQG law of the cell named by the ``"linearization"`` input (module doc)."""

    def __init__(self, robot, *, key_size: int, sizes: tuple):
        super().__init__()
        self.robot = robot
        n, m, d = sizes
        self.x_hat_input = self.DeclareVectorInputPort("x_hat", n)
        self.target_input = self.DeclareVectorInputPort("target", d)
        self.key_input = self.DeclareVectorInputPort("linearization", key_size)
        self.DeclareVectorOutputPort("u", m, self._calc_u)

    def _calc_u(self, context, output):
        L, E, x_offset, u_bar = self.robot.gains_of(self.key_input.Eval(context))
        x_hat = self.x_hat_input.Eval(context)
        output.SetFromVector(u_bar - L @ (x_hat - x_offset) + E @ self.target_input.Eval(context))
