"""The plant's input limit as Drake systems: saturation and a monitor of the commanded input.

``add_input_saturation`` clips the total input that reaches the plant at ``±u_max`` (Drake's
``Saturation``), the same input the control obstacle (``core.control_obstacle``) bounds. The
estimator must be fed the *applied* (saturated) input, the plant's. ``InputLimitMonitor`` reads
the *commanded* input (before saturation) once per control cycle and keeps the largest
``|u|∞`` and the number of cycles at which it was beyond the limit; ``input_limit_metrics``
computes the same from a log.
"""

from __future__ import annotations

import numpy as np
from pydrake.systems.framework import DiagramBuilder, LeafSystem
from pydrake.systems.primitives import Saturation

from ..core.control_obstacle import validate_input_limit


def add_input_saturation(builder, *, u_max, size: int, name: str = "input_saturation"):
    """Add a saturation of ``size`` inputs at ``±u_max`` (a number or ``size`` numbers > 0,
    input units) to ``builder``, named ``name``: a diagram with input port ``"u"`` (the
    commanded input) and output port ``"u"`` (the applied one). Returns it."""
    limit = validate_input_limit(u_max, int(size))
    inner = DiagramBuilder()
    sat = inner.AddNamedSystem("saturation", Saturation(-limit, limit))
    inner.ExportInput(sat.get_input_port(0), "u")
    inner.ExportOutput(sat.get_output_port(0), "u")
    diagram = inner.Build()
    diagram.set_name(name)
    return builder.AddSystem(diagram)


def input_limit_metrics(commanded, u_max) -> dict:
    """``max_input`` (largest ``|u|∞``) and ``input_over_limit_fraction`` (fraction of the
    samples with some ``|u_i| > u_max_i``) of commanded inputs (T, m), one row per control
    cycle, before saturation."""
    u = np.asarray(commanded, dtype=float)
    if u.ndim != 2 or u.shape[0] == 0:
        raise ValueError(f"commanded inputs must be a non-empty (T, m) array, got {u.shape}")
    limit = validate_input_limit(u_max, u.shape[1])
    over = np.any(np.abs(u) > limit, axis=1)
    return {
        "max_input": float(np.max(np.abs(u))),
        "input_over_limit_fraction": float(over.mean()),
    }


class InputLimitMonitor(LeafSystem):
    """Counts control cycles whose commanded input is beyond ``u_max`` (a number or one per
    input > 0). Input port ``"u"`` (m): the commanded input; every ``period`` s from t = 0 a
    discrete update samples it (as the other updates at that time see it) into the state
    ``(cycles, over_limit_cycles, max |u|∞)``, the output port ``"input_limit"`` (3)."""

    def __init__(self, u_max, *, size: int, period: float):
        super().__init__()
        self.u_max = validate_input_limit(u_max, int(size))
        if not (np.isfinite(period) and period > 0):
            raise ValueError(f"period must be > 0 s, got {period!r}")
        self.u_input = self.DeclareVectorInputPort("u", int(size))
        self._state = self.DeclareDiscreteState(3)
        self.DeclareStateOutputPort("input_limit", self._state)
        self.DeclarePeriodicDiscreteUpdateEvent(float(period), 0.0, self._update)

    def _update(self, context, discrete_state):
        u = self.u_input.Eval(context)
        cycles, over, top = context.get_discrete_state(self._state).CopyToVector()
        beyond = float(np.any(np.abs(u) > self.u_max))
        value = np.array([cycles + 1, over + beyond, max(top, float(np.max(np.abs(u))))])
        discrete_state.get_mutable_vector(self._state).SetFromVector(value)

    def metrics(self, context) -> dict:
        """``max_input`` and ``input_over_limit_fraction`` (0 before the first cycle) from
        this system's ``context``."""
        cycles, over, top = context.get_discrete_state(self._state).CopyToVector()
        return {
            "max_input": float(top),
            "input_over_limit_fraction": float(over / cycles) if cycles else 0.0,
        }


__all__ = ["InputLimitMonitor", "add_input_saturation", "input_limit_metrics"]
