"""Sensor fault injection as a Drake system, over a robot's sensor groups."""

from __future__ import annotations

import numpy as np
from pydrake.systems.framework import EventStatus, LeafSystem

from ..errors import LQGObsError
from ..faults import SensorFault


class SensorFaultInjector(LeafSystem):
    """Applies ``faults.SensorFault`` s to a measurement, per sensor group.

    ``sensor_groups``: group name → row indices of z (k,); ``default_outliers``: group name →
    the offsets an ``"outlier"`` fault without its own adds to those rows. A fault's
    ``sensor`` names one group (None: every group). Input port ``"z"`` (k); output ports
    ``"z"`` (k: NaN where a reading is missing or NaN, + offset for an outlier),
    ``"available"`` (one flag per group, 0 while a ``"drop"`` fault hits it) and
    ``"faulted_samples"`` (1): the number of instants (every ``period`` s from t = 0, the
    estimator's sampling) at which any fault was active.
    """

    def __init__(self, faults, *, sensor_groups: dict, default_outliers: dict, period: float):
        super().__init__()
        self.faults = tuple(faults)
        self.group_names = list(sensor_groups)
        self.group_rows = [np.asarray(r, dtype=int) for r in sensor_groups.values()]
        k = int(max((r.max() for r in self.group_rows if r.size), default=-1)) + 1
        self._resolved = []
        for f in self.faults:
            if not isinstance(f, SensorFault):
                raise LQGObsError(f"expected SensorFault, got {f!r}")
            if f.sensor is not None and f.sensor not in sensor_groups:
                raise LQGObsError(
                    f"sensor fault on {f.sensor!r}: this robot's sensor groups are "
                    f"{self.group_names}"
                )
            groups = self.group_names if f.sensor is None else [f.sensor]
            rows = np.concatenate([self.group_rows[self.group_names.index(g)] for g in groups])
            offset = None
            if f.kind == "outlier":
                default = np.concatenate([np.asarray(default_outliers[g], float) for g in groups])
                offset = default if f.offset is None else np.asarray(f.offset, dtype=float)
                if offset.size != default.size:
                    raise LQGObsError(
                        f"outlier offset for {f.sensor or 'every sensor'} must have "
                        f"{default.size} entries, got {offset.size}"
                    )
            flags = [self.group_names.index(g) for g in groups]
            self._resolved.append((f, rows, flags, offset))
        self.z_input = self.DeclareVectorInputPort("z", k)
        self.DeclareVectorOutputPort("z", k, self._calc_z)
        self.DeclareVectorOutputPort("available", len(self.group_rows), self._calc_available)
        self._count_index = self.DeclareDiscreteState(np.zeros(1))
        self.DeclareStateOutputPort("faulted_samples", self._count_index)
        self.DeclarePeriodicDiscreteUpdateEvent(float(period), 0.0, self._count)

    def _active(self, t: float):
        return [r for r in self._resolved if r[0].active(t)]

    def _calc_z(self, context, output):
        z = np.array(self.z_input.Eval(context), dtype=float)
        for fault, rows, _, offset in self._active(context.get_time()):
            z[rows] = z[rows] + offset if fault.kind == "outlier" else np.nan
        output.SetFromVector(z)

    def _calc_available(self, context, output):
        flags = np.ones(len(self.group_rows))
        for fault, _, groups, _ in self._active(context.get_time()):
            if fault.kind == "drop":
                flags[groups] = 0.0
        output.SetFromVector(flags)

    def _count(self, context, discrete_state):
        if self._active(context.get_time()):
            count = context.get_discrete_state(self._count_index).get_value()[0]
            discrete_state.get_mutable_vector(self._count_index).SetFromVector([count + 1])
        return EventStatus.Succeeded()


def add_sensor_faults(builder, robot, faults, measurement, *, prefix: str, period: float,
                      estimator=None):  # fmt: skip
    """Add ``prefix + "sensor_faults"`` (a ``SensorFaultInjector`` over ``robot``'s sensor
    groups, sampled every ``period`` s) after the ``measurement`` output port when ``faults``
    has sensor faults; its ``"available"`` flags go to ``estimator`` when that has such an
    input. Returns ``(measurement port for the estimator, injector or None)``."""
    if faults is None or not faults.sensor_faults:
        return measurement, None
    injector = builder.AddNamedSystem(
        f"{prefix}sensor_faults",
        SensorFaultInjector(
            faults.sensor_faults,
            sensor_groups=robot.sensor_groups,
            default_outliers=robot.default_outliers,
            period=period,
        ),
    )
    builder.Connect(measurement, injector.GetInputPort("z"))
    if estimator is not None and estimator.HasInputPort("available"):
        builder.Connect(injector.GetOutputPort("available"), estimator.GetInputPort("available"))
    return injector.GetOutputPort("z"), injector
