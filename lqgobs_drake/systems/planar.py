"""The planar robot's plant and position sensor as Drake systems."""

from __future__ import annotations

import numpy as np
from pydrake.systems.framework import BasicVector, BasicVector_, LeafSystem, LeafSystem_
from pydrake.systems.scalar_conversion import TemplateSystem


@TemplateSystem.define("PlanarRobotPlant_")
def PlanarRobotPlant_(T):
    """Template of the acceleration-controlled planar robot ``ṗ = v``, ``v̇ = u + noise``."""

    class Impl(LeafSystem_[T]):
        """Planar disc robot. State (p, v) ∈ R⁴ (m, m/s), by default ``initial_state`` (4,);
        input ports ``"u"`` (2, m/s²) and ``"motion_noise"`` (4, added to ẋ); output port
        ``"state"`` (4)."""

        def _construct(self, initial_state=None, converter=None):
            LeafSystem_[T].__init__(self, converter)
            x0 = np.zeros(4) if initial_state is None else np.asarray(initial_state, dtype=float)
            self.initial_state = x0
            self.DeclareContinuousState(BasicVector_[T](np.array([T(v) for v in x0])), 2, 2, 0)
            self.u_input = self.DeclareVectorInputPort(name="u", size=2)
            self.noise_input = self.DeclareVectorInputPort(name="motion_noise", size=4)
            self.state_output = self.DeclareVectorOutputPort(
                name="state",
                size=4,
                calc=self._calc_state,
                prerequisites_of_calc={self.xc_ticket()},
            )

        def _construct_copy(self, other, converter=None):
            Impl._construct(self, initial_state=other.initial_state, converter=converter)

        def DoCalcTimeDerivatives(self, context, derivatives):
            x = context.get_continuous_state_vector().CopyToVector()
            u = self.u_input.Eval(context)
            m = self.noise_input.Eval(context)
            xdot = np.array([x[2] + m[0], x[3] + m[1], u[0] + m[2], u[1] + m[3]])
            derivatives.get_mutable_vector().SetFromVector(xdot)

        def _calc_state(self, context, output):
            output.SetFromVector(context.get_continuous_state_vector().CopyToVector())

    return Impl


PlanarRobotPlant = PlanarRobotPlant_[None]


class PositionSensor(LeafSystem):
    """Linear sensor ``z = H x + n``: input ports ``"state"`` (n) and ``"measurement_noise"``
    (k); output port ``"z"`` (k). ``H`` is (k, n)."""

    def __init__(self, H):
        super().__init__()
        self.H = np.asarray(H, dtype=float)
        k, n = self.H.shape
        self.state_input = self.DeclareVectorInputPort(name="state", size=n)
        self.noise_input = self.DeclareVectorInputPort(name="measurement_noise", size=k)
        self.z_output = self.DeclareVectorOutputPort(name="z", size=k, calc=self._calc_z)

    def _calc_z(self, context, output: BasicVector):
        output.SetFromVector(
            self.H @ self.state_input.Eval(context) + self.noise_input.Eval(context)
        )
