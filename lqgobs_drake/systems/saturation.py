"""The plant's input bounds as Drake systems: saturation and a monitor of the commanded input.

``add_input_saturation`` clips each component of the total input that reaches the plant to
``[lower_i, upper_i]`` (Drake's ``Saturation``; asymmetric bounds, such as a rotor force in
[0, f_max], and ±inf for a side without a bound), as the robot's actuators do: the input
bounds of its ``core.model.limits.Limits``. The estimator must be fed the *applied* (saturated)
input, the plant's. ``InputLimitMonitor`` reads the *commanded* input (before saturation)
once per control cycle and keeps the number of cycles at which some component was beyond its
bounds and the largest ``|u|∞``; ``input_limit_metrics`` computes the same from a log. The
symmetric form ``u_max`` (bounds ``±u_max``) is kept for callers of one ∞-norm limit.
"""

from __future__ import annotations

import numpy as np
from pydrake.systems.framework import DiagramBuilder, LeafSystem
from pydrake.systems.primitives import Saturation

from ..errors import LQGObsError


def input_bounds(size: int, *, u_max=None, lower=None, upper=None):
    """``(lower, upper)`` (size,) of either ``u_max`` (a number or ``size`` numbers, finite
    and > 0: the bounds ±u_max) or ``lower`` and ``upper`` (each a number or ``size`` numbers;
    ±inf or None: no bound on that side; NaN refused; lower ≤ upper). Raises ``LQGObsError``
    naming the bad argument."""
    size = int(size)
    if u_max is not None:
        if lower is not None or upper is not None:
            raise LQGObsError("give input_limit (u_max) or lower and upper bounds, not both")
        limit = _array(u_max, size, "input_limit")
        if not (np.all(np.isfinite(limit)) and np.all(limit > 0)):
            raise LQGObsError(f"input_limit must be finite and > 0, got {u_max!r}")
        return -limit, limit.copy()
    lo = np.full(size, -np.inf) if lower is None else _array(lower, size, "input lower bound")
    hi = np.full(size, np.inf) if upper is None else _array(upper, size, "input upper bound")
    bad = np.flatnonzero(lo > hi)
    if bad.size:
        i = int(bad[0])
        raise LQGObsError(f"input {i}: the lower bound {lo[i]:g} is above the upper {hi[i]:g}")
    return lo, hi


def _array(value, size: int, name: str) -> np.ndarray:
    try:
        arr = np.array(value, dtype=float)
    except (TypeError, ValueError, OverflowError) as exc:
        raise LQGObsError(f"{name} must be a number or {size} numbers, got {value!r}") from exc
    arr = np.full(size, float(arr)) if arr.ndim == 0 else arr
    if arr.shape != (size,) or np.any(np.isnan(arr)):
        raise LQGObsError(f"{name} must be a number or {size} numbers (not NaN), got {value!r}")
    return arr


def add_input_saturation(
    builder, *, size: int, u_max=None, lower=None, upper=None, name: str = "input_saturation"
):
    """Add a saturation of ``size`` inputs to ``builder``, named ``name``, at the bounds of
    ``input_bounds`` (``u_max``, or ``lower`` and ``upper``; input units): a diagram with
    input port ``"u"`` (the commanded input) and output port ``"u"`` (the applied one).
    Returns it."""
    lo, hi = input_bounds(size, u_max=u_max, lower=lower, upper=upper)
    inner = DiagramBuilder()
    sat = inner.AddNamedSystem("saturation", Saturation(lo, hi))
    inner.ExportInput(sat.get_input_port(0), "u")
    inner.ExportOutput(sat.get_output_port(0), "u")
    diagram = inner.Build()
    diagram.set_name(name)
    return builder.AddSystem(diagram)


def input_limit_metrics(commanded, u_max=None, *, lower=None, upper=None) -> dict:
    """``max_input`` (largest ``|u_i|``), ``input_over_limit_cycles`` (samples with some
    component outside its bounds) and ``input_over_limit_fraction`` (their fraction) of
    commanded inputs (T, m), one row per control cycle, before saturation; the bounds as in
    ``input_bounds``."""
    u = np.asarray(commanded, dtype=float)
    if u.ndim != 2 or u.shape[0] == 0:
        raise ValueError(f"commanded inputs must be a non-empty (T, m) array, got {u.shape}")
    lo, hi = input_bounds(u.shape[1], u_max=u_max, lower=lower, upper=upper)
    over = np.any((u < lo) | (u > hi), axis=1)
    out = {
        "max_input": float(np.max(np.abs(u))),
        "input_over_limit_fraction": float(over.mean()),
    }
    if u_max is None:
        out["input_over_limit_cycles"] = int(over.sum())
    return out


class InputLimitMonitor(LeafSystem):
    """Counts control cycles whose commanded input is beyond its bounds (``u_max``, or
    ``lower`` and ``upper``, as in ``input_bounds``). Input port ``"u"`` (m): the commanded
    input; every ``period`` s from ``offset`` s a discrete update samples it (as the other
    updates at that time see it) into the state ``(cycles, over_limit_cycles, max |u|∞)``, the
    output port ``"input_limit"`` (3). Sampled in the middle of each control cycle (``offset``
    half a period after the cycle's update), it sees the command held over that cycle."""

    def __init__(self, u_max=None, *, size: int, period: float, lower=None, upper=None, offset=0.0):
        super().__init__()
        self.lower, self.upper = input_bounds(size, u_max=u_max, lower=lower, upper=upper)
        self.symmetric = u_max is not None
        if not (np.isfinite(period) and period > 0):
            raise ValueError(f"period must be > 0 s, got {period!r}")
        self.u_input = self.DeclareVectorInputPort("u", int(size))
        self._state = self.DeclareDiscreteState(3)
        self.DeclareStateOutputPort("input_limit", self._state)
        self.DeclarePeriodicDiscreteUpdateEvent(float(period), float(offset), self._update)

    def _update(self, context, discrete_state):
        u = self.u_input.Eval(context)
        cycles, over, top = context.get_discrete_state(self._state).CopyToVector()
        beyond = float(np.any((u < self.lower) | (u > self.upper)))
        value = np.array([cycles + 1, over + beyond, max(top, float(np.max(np.abs(u))))])
        discrete_state.get_mutable_vector(self._state).SetFromVector(value)

    def metrics(self, context) -> dict:
        """``max_input`` and ``input_over_limit_fraction`` (0 before the first cycle) from
        this system's ``context``, and ``input_over_limit_cycles`` for bounds given as
        ``lower`` and ``upper``."""
        cycles, over, top = context.get_discrete_state(self._state).CopyToVector()
        out = {
            "max_input": float(top),
            "input_over_limit_fraction": float(over / cycles) if cycles else 0.0,
        }
        if not self.symmetric:
            out["input_over_limit_cycles"] = int(over)
        return out


__all__ = ["InputLimitMonitor", "add_input_saturation", "input_bounds", "input_limit_metrics"]
