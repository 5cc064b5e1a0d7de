"""The LQG control law as a Drake system."""

from __future__ import annotations

import numpy as np
from pydrake.systems.framework import LeafSystem


class LQGController(LeafSystem):
    """The LQG law ``u = ū − L (x̂ − x̄) + E (c − c̄)``: ū, x̄, c̄ = 0 for a robot that is
    linear about the origin; the quadrotor's x̄, ū are hover (``RobotModel.controller_gains``).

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

    def control(self, x_hat, target) -> np.ndarray:
        """The law for one estimate (n,) and target (d,): u (m,)."""
        x_hat, target = np.asarray(x_hat, dtype=float), np.asarray(target, dtype=float)
        return self.u_bar - self.L @ (x_hat - self.x_bar) + self.E @ (target - self.c_bar)

    def _calc_u(self, context, output):
        output.SetFromVector(
            self.control(self.x_hat_input.Eval(context), self.target_input.Eval(context))
        )
