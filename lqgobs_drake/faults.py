"""Fault plans: bad sensor samples, dropped frames and selector overruns.

A ``FaultPlan`` describes the faults of one run:

* ``SensorFault``: between ``start`` and ``stop`` (s, simulated time) a sensor group returns
  NaN (``kind="nan"``), its reading plus an ``offset`` (``kind="outlier"``; without one, the
  robot's default offsets, about 100 noise standard deviations), or no reading at all
  (``kind="drop"``: a missed frame, which is not a zero reading). ``sensor`` names one of the
  robot's sensor groups (``RobotModel.sensor_groups``; the planar robot has one,
  ``"position"``; the quadrotor five), None hits all of them. ``build_diagram`` applies them
  with ``systems.faults.SensorFaultInjector`` between the sensors and the estimator, which
  rejects such samples (a missing update) and counts them.
* selector overruns: in the control cycles ``overrun_cycles`` (0-based) the selection takes
  ``overrun_delay_s`` of wall-clock time, longer than the selector's period. The selector
  (``systems.selector.LQGObstacleSelector``) treats every cycle whose computation took longer
  than its period the same way, injected or real: the late result is discarded and the held
  target kept (the prediction behind it assumed it held), and the cycle is counted.
  ``OverrunPolicy`` makes the injected ones take that long.

``simulate.run_scenario(scenario, faults=plan)`` runs a plan.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass

import numpy as np

from .core.selection.selection import Selection
from .errors import LQGObsError
from .systems.selector import STATUS_FIELDS

SENSOR_FAULT_KINDS = ("nan", "outlier", "drop")


def _time(value, name: str) -> float:
    if isinstance(value, bool):
        raise LQGObsError(f"{name} must be a time in s, got {value!r}")
    try:
        val = float(value)
    except (TypeError, ValueError) as exc:
        raise LQGObsError(f"{name} must be a time in s, got {value!r}") from exc
    if math.isnan(val) or val < 0:
        raise LQGObsError(f"{name} must be >= 0, got {value!r}")
    return val


@dataclass(frozen=True)
class SensorFault:
    """The sensor returns NaN (``kind="nan"``), its reading + ``offset`` ((k,);
    ``kind="outlier"``; None: the robot's default) or nothing (``kind="drop"``) for simulated
    times ``start <= t < stop`` (s). ``sensor``: the robot's sensor group the fault hits
    (``RobotModel.sensor_groups``); None: every group."""

    kind: str
    start: float
    stop: float
    offset: tuple | None = None
    sensor: str | None = None

    def __post_init__(self):
        if self.kind not in SENSOR_FAULT_KINDS:
            raise LQGObsError(
                f"sensor fault kind must be one of {SENSOR_FAULT_KINDS}, got {self.kind!r}"
            )
        start, stop = _time(self.start, "fault start"), _time(self.stop, "fault stop")
        if stop <= start:
            raise LQGObsError(f"fault stop ({stop}) must be after its start ({start})")
        if self.sensor is not None and not isinstance(self.sensor, str):
            raise LQGObsError(f"sensor must be a sensor group name or None, got {self.sensor!r}")
        offset = self.offset
        if offset is not None:
            try:
                offset = tuple(float(v) for v in np.asarray(offset, dtype=float).reshape(-1))
            except (TypeError, ValueError) as exc:
                raise LQGObsError(f"outlier offset must be numbers, got {self.offset!r}") from exc
            if not all(math.isfinite(v) for v in offset):
                raise LQGObsError(f"outlier offset must be finite, got {self.offset!r}")
        object.__setattr__(self, "start", start)
        object.__setattr__(self, "stop", stop)
        object.__setattr__(self, "offset", offset)

    def active(self, t: float) -> bool:
        """Whether the fault is on at time ``t`` (s)."""
        return self.start <= t < self.stop

    def apply(self, z: np.ndarray) -> np.ndarray:
        """The faulty reading for a true reading ``z`` (k,) (a drop reads as NaN: there is
        no value; the injector also flags it as missing)."""
        if self.kind in ("nan", "drop"):
            return np.full_like(z, np.nan)
        if self.offset is None or len(self.offset) != z.size:
            size = 0 if self.offset is None else len(self.offset)
            raise LQGObsError(f"outlier offset has {size} entries, z has {z.size}")
        return z + np.asarray(self.offset)


def held_selection(last_target) -> Selection:
    """What an overrunning cycle yields: the held target (``fallback="overrun"``)."""
    return Selection(np.array(last_target, dtype=float), -1, False, "overrun")


class OverrunPolicy:
    """Wraps a selector policy ``policy(x_hat, last_target, *extra)`` so that the calls
    numbered ``cycles`` (0-based, one call per control cycle) overrun: they spend ``delay_s``
    s of wall-clock time and their late result is discarded, the held target kept
    (``discarded(last_target)``, by default ``held_selection``: ``Selection(last_target, -1,
    blocked=False, fallback="overrun")``). ``calls`` counts the calls and ``overruns`` the
    injected overruns. Use a fresh wrapper per run."""

    def __init__(
        self,
        policy: Callable,
        cycles: Iterable[int],
        delay_s: float,
        *,
        discarded: Callable = held_selection,
    ):
        self.policy = policy
        self.cycles = frozenset(int(c) for c in cycles)
        self.delay_s = float(delay_s)
        self.discarded = discarded
        self.calls = 0
        self.overruns = 0

    def __call__(self, x_hat, last_target, *extra):
        index = self.calls
        self.calls += 1
        if index not in self.cycles:
            return self.policy(x_hat, last_target, *extra)
        self.overruns += 1
        deadline = time.perf_counter() + self.delay_s
        self.policy(x_hat, last_target, *extra)  # the work is done, but too late to be used
        while time.perf_counter() < deadline:
            time.sleep(max(0.0, min(0.005, deadline - time.perf_counter())))
        return self.discarded(last_target)


@dataclass(frozen=True)
class FaultPlan:
    """The faults of one run: ``sensor_faults`` (``SensorFault`` s), ``overrun_cycles``
    (0-based control-cycle indices) and ``overrun_delay_s`` (s of wall-clock time each
    overrunning cycle takes; must exceed the selector's period to be detected)."""

    sensor_faults: tuple = ()
    overrun_cycles: tuple = ()
    overrun_delay_s: float = 0.05

    def __post_init__(self):
        faults = tuple(self.sensor_faults)
        for f in faults:
            if not isinstance(f, SensorFault):
                raise LQGObsError(f"sensor_faults must hold SensorFault s, got {f!r}")
        try:
            cycles = tuple(sorted({int(c) for c in self.overrun_cycles}))
        except (TypeError, ValueError) as exc:
            raise LQGObsError(
                f"overrun_cycles must be integers, got {self.overrun_cycles!r}"
            ) from exc
        if cycles and cycles[0] < 0:
            raise LQGObsError(f"overrun_cycles must be >= 0, got {cycles[0]}")
        delay = _time(self.overrun_delay_s, "overrun_delay_s")
        object.__setattr__(self, "sensor_faults", faults)
        object.__setattr__(self, "overrun_cycles", cycles)
        object.__setattr__(self, "overrun_delay_s", delay)

    def wrap_policy(self, policy: Callable, *, discarded: Callable = held_selection) -> Callable:
        """``policy`` wrapped in an ``OverrunPolicy`` (unchanged if there are no overruns);
        ``discarded(last_target)`` is what an overrunning cycle yields."""
        if not self.overrun_cycles:
            return policy
        return OverrunPolicy(policy, self.overrun_cycles, self.overrun_delay_s, discarded=discarded)


def overrun_count(status: np.ndarray, period: float) -> int:
    """Cycles whose compute time exceeded the period: ``status`` (K, 5) as logged by the
    selector (``STATUS_FIELDS``), ``period`` in s."""
    status = np.asarray(status, dtype=float)
    if status.size == 0:
        return 0
    ms = status[:, STATUS_FIELDS.index("compute_ms")]
    return int(np.count_nonzero(ms > 1e3 * float(period)))


def fault_counts(diagram, context, status: np.ndarray, period: float, *, prefix: str = "") -> dict:
    """The summary's fault fields for a finished run of ``diagram`` in ``context``.

    ``rejected_samples``: measurement samples the estimator rejected (None when the
    estimator does not count them; the quadrotor's: camera frames in which at least one
    sensor group was rejected); ``injected_fault_samples``: samples (frames) the injector
    named ``"sensor_faults"`` corrupted or dropped (0 without one); ``overrun_cycles``: cycles
    whose compute time exceeded ``period`` (s); and, only when the estimator counts them (the
    quadrotor's), ``dropped_frames``: frames in which a sensor group delivered no reading.
    ``prefix``: the robot's name prefix in the diagram.
    """

    def final(system_name: str, port: str):
        system_name = prefix + system_name
        if not diagram.HasSubsystemNamed(system_name):
            return None
        system = diagram.GetSubsystemByName(system_name)
        if not system.HasOutputPort(port):
            return None
        value = system.GetOutputPort(port).Eval(system.GetMyContextFromRoot(context))
        return int(round(float(value[0])))

    injected = final("sensor_faults", "faulted_samples")
    counts = {
        "rejected_samples": final("estimator", "rejected_measurements"),
        "injected_fault_samples": 0 if injected is None else injected,
        "overrun_cycles": overrun_count(status, period),
    }
    dropped = final("estimator", "dropped_frames")
    if dropped is not None:
        counts["dropped_frames"] = dropped
    return counts
