"""The LCM messages between the controller and the robot, and the systems that translate them.

Every channel carries Drake's generic vector message ``drake.lcmt_drake_signal`` (fields
``dim``, ``val[dim]``, ``coord[dim]``, ``timestamp``): ``val`` holds the numbers, ``coord``
names each of them, ``timestamp`` is an integer in microseconds (docs/hardware.md).

``SignalEncoder`` turns a vector input into a message (its ``coord`` fixed, its timestamp the
sender's simulated time, or a stamp given on a second input); ``signal_values`` reads a
message back, checking its size.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from drake import lcmt_drake_signal
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import LeafSystem

from ..errors import LQGObsError

#: The one LCM type of every channel.
SIGNAL_TYPE = lcmt_drake_signal
#: Microseconds per second: the unit of every ``timestamp``.
MICROSECONDS = 1_000_000


@dataclass(frozen=True)
class LcmChannels:
    """The channel names: ``measurement`` (robot → controller: the measurement z),
    ``command`` (controller → robot: the input u), ``status`` (controller → anyone) and
    ``obstacles`` (anyone → controller: the moving obstacles' positions)."""

    measurement: str = "LQGOBS_MEASUREMENT"
    command: str = "LQGOBS_COMMAND"
    status: str = "LQGOBS_STATUS"
    obstacles: str = "LQGOBS_OBSTACLES"

    def __post_init__(self):
        names = [self.measurement, self.command, self.status, self.obstacles]
        fields = ("measurement", "command", "status", "obstacles")
        for field_name, value in zip(fields, names, strict=True):
            if not isinstance(value, str) or not value:
                raise LQGObsError(f"channel {field_name} must be a non-empty string, got {value!r}")
        if len(set(names)) != len(names):
            raise LQGObsError(f"LCM channels must be distinct, got {names}")


def to_microseconds(seconds: float) -> int:
    """``seconds`` (s) as the integer microseconds of a ``timestamp``."""
    return int(round(float(seconds) * MICROSECONDS))


def make_signal(values, coord, timestamp: int) -> lcmt_drake_signal:
    """An ``lcmt_drake_signal`` of ``values`` (dim,) named ``coord`` at ``timestamp`` (µs)."""
    msg = lcmt_drake_signal()
    msg.val = [float(v) for v in np.asarray(values, dtype=float).reshape(-1)]
    msg.dim = len(msg.val)
    msg.coord = list(coord)
    msg.timestamp = int(timestamp)
    return msg


def signal_values(msg, size: int) -> np.ndarray | None:
    """The ``val`` (size,) of ``msg``, or None when it is not a ``size``-vector of finite
    numbers (the subscriber's empty message before the first one arrives, or a malformed
    one)."""
    if msg is None or msg.dim != size or len(msg.val) != size:
        return None
    values = np.asarray(msg.val, dtype=float)
    return values if np.all(np.isfinite(values)) else None


class SignalEncoder(LeafSystem):
    """Input ``"value"`` (size) → abstract output ``"message"`` (``lcmt_drake_signal``, its
    ``coord`` = ``coord``). The timestamp is the context's time in µs, or with
    ``stamped`` the value of the input ``"stamp"`` (1, µs) rounded to an integer."""

    def __init__(self, coord, *, stamped: bool = False):
        super().__init__()
        self.coord = [str(c) for c in coord]
        self.stamped = bool(stamped)
        self.DeclareVectorInputPort("value", len(self.coord))
        if self.stamped:
            self.DeclareVectorInputPort("stamp", 1)
        self.DeclareAbstractOutputPort(
            "message", lambda: AbstractValue.Make(lcmt_drake_signal()), self._calc
        )

    def _calc(self, context, output):
        value = self.GetInputPort("value").Eval(context)
        if self.stamped:
            stamp = int(round(float(self.GetInputPort("stamp").Eval(context)[0])))
        else:
            stamp = to_microseconds(context.get_time())
        output.set_value(make_signal(value, self.coord, stamp))


class SignalDecoder(LeafSystem):
    """Abstract input ``"message"`` (``lcmt_drake_signal``) → output ``"value"`` (size): the
    message's ``val``, or ``default`` (size,) while no message of that size has arrived."""

    def __init__(self, size: int, default):
        super().__init__()
        self.size = int(size)
        self.default = np.asarray(default, dtype=float).reshape(self.size)
        self.DeclareAbstractInputPort("message", AbstractValue.Make(lcmt_drake_signal()))
        self.DeclareVectorOutputPort("value", self.size, self._calc)

    def _calc(self, context, output):
        values = signal_values(self.GetInputPort("message").Eval(context), self.size)
        output.SetFromVector(self.default if values is None else values)


def coordinate_names(prefix: str, size: int) -> list[str]:
    """``[prefix0, prefix1, ...]``: the default ``coord`` of a ``size``-vector."""
    return [f"{prefix}{i}" for i in range(int(size))]
