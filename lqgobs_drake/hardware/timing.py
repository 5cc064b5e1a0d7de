"""Wall-clock bookkeeping of a controller served over LCM: latency and deadline misses.

``LoopTiming`` is told when each measurement arrives (``on_measurement``: its timestamp, at
the moment the LCM handler receives it) and when each command goes out (``on_command``: the
timestamp of the newest measurement the command was computed from). The latency of a
measurement is the wall-clock time from its arrival to the first command that used it; a
measurement superseded before any command used it has none (it is counted as ``skipped``).
A deadline miss is a command that goes out more than ``deadline`` s of wall clock after its
scheduled instant, the instant at which a simulator running at ``realtime_rate`` reaches the
command's simulated time (counted from the first command); with ``realtime_rate`` 0 (as fast
as possible) there is no schedule and no miss is counted.
"""

from __future__ import annotations

import time

import numpy as np

from ..errors import LQGObsError


class LoopTiming:
    """Latencies (s) from a measurement's arrival to its command, and deadline misses.

    ``deadline`` (s, > 0): the lateness of a command beyond which it is a miss;
    ``realtime_rate`` (>= 0): the simulator's target rate; ``clock``: a function returning
    wall-clock seconds (default ``time.perf_counter``)."""

    def __init__(self, *, deadline: float, realtime_rate: float, clock=time.perf_counter):
        deadline, realtime_rate = float(deadline), float(realtime_rate)
        if not (np.isfinite(deadline) and deadline > 0):
            raise LQGObsError(f"deadline must be > 0 s, got {deadline!r}")
        if not (np.isfinite(realtime_rate) and realtime_rate >= 0):
            raise LQGObsError(f"realtime_rate must be finite and >= 0, got {realtime_rate!r}")
        self.deadline = deadline
        self.realtime_rate = realtime_rate
        self.clock = clock
        self.latencies: list[float] = []
        self.arrivals: dict[int, float] = {}
        self.answered = -1
        self.measurements = 0
        self.skipped = 0
        self.commands = 0
        self.misses = 0
        self.worst_lateness = 0.0
        self._origin: tuple[float, float] | None = None

    def on_measurement(self, stamp: int) -> None:
        """A measurement of timestamp ``stamp`` (µs) arrived now."""
        self.measurements += 1
        self.arrivals.setdefault(int(stamp), self.clock())

    def on_command(self, stamp: int, sim_time: float) -> None:
        """A command computed from the measurement ``stamp`` (µs; < 0: none yet) goes out now,
        at simulated time ``sim_time`` (s)."""
        now = self.clock()
        self.commands += 1
        if self._origin is None:
            self._origin = (now, float(sim_time))
        elif self.realtime_rate > 0:
            wall0, t0 = self._origin
            lateness = now - (wall0 + (float(sim_time) - t0) / self.realtime_rate)
            self.worst_lateness = max(self.worst_lateness, lateness)
            self.misses += int(lateness > self.deadline)
        stamp = int(stamp)
        if stamp < 0 or stamp <= self.answered:
            return
        older = [s for s in self.arrivals if s < stamp]
        self.skipped += len(older)
        for s in older:
            del self.arrivals[s]
        arrival = self.arrivals.pop(stamp, None)
        if arrival is not None:
            self.latencies.append(now - arrival)
        self.answered = stamp

    def latency_ms(self) -> tuple[float, float]:
        """``(median, p99)`` of the latencies in ms (NaN before the first)."""
        if not self.latencies:
            return float("nan"), float("nan")
        lat = np.asarray(self.latencies) * 1e3
        return float(np.median(lat)), float(np.quantile(lat, 0.99))

    def summary(self) -> dict:
        """The figures as JSON-ready numbers (None where there is none)."""
        median, p99 = self.latency_ms()
        schedule = self.realtime_rate > 0
        return {
            "measurements_received": self.measurements,
            "commands_published": self.commands,
            "latency_samples": len(self.latencies),
            "measurements_skipped": self.skipped,
            "latency_median_ms": None if np.isnan(median) else median,
            "latency_p99_ms": None if np.isnan(p99) else p99,
            "deadline_s": self.deadline,
            "realtime_rate": self.realtime_rate,
            "deadline_misses": self.misses if schedule else None,
            "worst_lateness_ms": self.worst_lateness * 1e3 if schedule else None,
        }
