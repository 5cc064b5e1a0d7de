"""A robot's track of a moving obstacle: noisy position measurements through the SceneGraph and
a constant-velocity Kalman filter (``core.moving.tracking.ConstantVelocityFilter``; docs/method.md
§9, "Tracking an obstacle").

``ObstacleTracker`` reads the obstacle's true position from the SceneGraph's query port every
``period`` s, adds ``sigma`` times the sample on its ``noise`` input (a seeded N(0, I)
``RandomSource``, ``add_obstacle_tracker``), and runs one predict-update step of the filter. Its
``track`` output, ``track_vector(filter)``, is read back by ``track_obstacle`` into the uncertain
``MovingObstacle`` the selector predicts. The update is the discrete-state update; nothing else
has side effects.

In a scenario's diagram (``diagram.add_robot_loop``) each robot has one ``ObstacleTracker`` per
tracked obstacle, ``<prefix>tracker_obstacle_<i>`` (``i`` the obstacle's index in the file),
whose first belief is itself a measurement (``measure_first``); the tracks, concatenated by the
``Multiplexer`` ``<prefix>tracks``, reach the selector's (or the MPC peer's) ``"tracks"`` input,
which ``track_obstacles`` reads back with the ``Track`` of each (docs/method.md §9).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.geometry import QueryObject
from pydrake.systems.framework import DiagramBuilder, EventStatus, LeafSystem

from ..core.geometry.shapes import Ball, Box
from ..core.moving.moving import MovingObstacle
from ..core.moving.tracking import ConstantVelocityFilter
from ..errors import LQGObsError
from .noise import add_noise


def track_size(dim: int) -> int:
    """Length of a ``track`` vector of a d-D track: time, mean (2d), covariance (2d)²."""
    return 1 + 2 * dim + (2 * dim) ** 2


def track_vector(belief: ConstantVelocityFilter) -> np.ndarray:
    """``[time s, mean (2d) m and m/s, covariance (2d)² row-major]`` of a single track."""
    return np.r_[belief.time, belief.mean, belief.covariance.ravel()]


def track_obstacle(
    vector, shape: Ball | Box, *, q: float, sigma: float, now: float, name: str = "tracked"
) -> MovingObstacle:
    """The uncertain ``MovingObstacle`` of a ``track`` vector, predicted from its own time to
    ``now`` s (≥ its time): ``shape``'s geometry at the estimated position, moving at the
    estimated velocity, with the track's covariance and white-acceleration density ``q``."""
    vector = np.asarray(vector, dtype=float)
    d = shape.dim
    if vector.shape != (track_size(d),):
        raise LQGObsError(f"a {d}-D track has {track_size(d)} entries, got {vector.shape}")
    n = 2 * d
    belief = ConstantVelocityFilter(
        vector[1 : 1 + n], vector[1 + n :].reshape(n, n), q, sigma, time=vector[0]
    )
    lag = float(now) - belief.time
    if lag < -1e-12:
        raise LQGObsError(f"track of time {belief.time} s read at {now} s, before it")
    return belief.predict(max(lag, 0.0)).as_obstacle(shape, name=name)


@dataclass(frozen=True, eq=False)
class Track:
    """A tracked obstacle as a selector reads it from its ``"tracks"`` input: ``name`` (for
    messages), ``shape`` (its size and orientation; the centre is the track's mean),
    white-acceleration density ``q`` (m²/s³) and measurement std ``sigma`` (m)."""

    name: str
    shape: Ball | Box
    q: float
    sigma: float

    @property
    def size(self) -> int:
        """Entries of this track in the ``"tracks"`` input (``track_size``)."""
        return track_size(self.shape.dim)


def track_obstacles(tracks, values, now: float) -> tuple:
    """The uncertain ``MovingObstacle`` of each of ``tracks`` (``Track``) from the
    ``"tracks"`` input ``values`` (Σ ``track_size``,: the track vectors concatenated in order),
    predicted to ``now`` s (``track_obstacle``)."""
    values = np.asarray(values, dtype=float).reshape(-1)
    total = sum(track.size for track in tracks)
    if values.size != total:
        raise LQGObsError(f"the tracks input has {values.size} entries, the tracks {total}")
    out, k = [], 0
    for track in tracks:
        vector = values[k : k + track.size]
        k += track.size
        out.append(
            track_obstacle(
                vector, track.shape, q=track.q, sigma=track.sigma, now=now, name=track.name
            )
        )
    return tuple(out)


class ObstacleTracker(LeafSystem):
    """Tracks the obstacle of proximity geometry ``geometry_id`` in a ``dim``-D world.

    Inputs ``geometry_query`` (the SceneGraph's ``QueryObject``) and ``noise`` (d, N(0, I)
    samples); output ``track`` (``track_vector``). ``first``: the belief at t = 0
    (``TrackedOptions.first_belief``); measurements every ``period`` s from t = period, of std
    ``first.sigma`` m. Positions are the geometry frame's origin, the primitive's centre.
    ``measure_first``: the first measurement is made at initialization (t = 0: the true
    position plus ``first.sigma`` times the noise sample then) and replaces ``first``'s
    position, so that the first belief's error has the covariance it claims and a selector's
    cycle at t = 0 sees it; the periodic update then runs from t = 0 (a no-op there: no time
    has passed since that measurement), on the same instants k · ``period`` as a logger of
    that period. Else ``first`` is used as given.
    """

    def __init__(
        self,
        geometry_id,
        dim: int,
        *,
        first: ConstantVelocityFilter,
        period: float,
        measure_first: bool = False,
    ):
        super().__init__()
        period = float(period)
        if not (np.isfinite(period) and period > 0):
            raise LQGObsError(f"tracking period must be > 0 s, got {period!r}")
        if first.dim != dim or first.mean.ndim != 1:
            raise LQGObsError(f"the first belief must be one {dim}-D track")
        self.geometry_id = geometry_id
        self.dim = int(dim)
        self.q, self.sigma, self.period = first.q, first.sigma, period
        self.query_input = self.DeclareAbstractInputPort(
            "geometry_query", AbstractValue.Make(QueryObject())
        )
        self.noise_input = self.DeclareVectorInputPort("noise", self.dim)
        self._state = self.DeclareDiscreteState(track_vector(first))
        self.measure_first = bool(measure_first)
        self.DeclarePeriodicDiscreteUpdateEvent(
            period_sec=period, offset_sec=0.0 if self.measure_first else period,
            update=self._update,
        )  # fmt: skip
        self.DeclareStateOutputPort("track", self._state)
        if self.measure_first:
            self.DeclareInitializationDiscreteUpdateEvent(self._measure_first)

    def _measurement(self, context) -> np.ndarray:
        """The true position (d,) m plus ``sigma`` times the noise sample."""
        query = self.query_input.Eval(context)
        true = query.GetPoseInWorld(self.geometry_id).translation()[: self.dim]
        return true + self.sigma * self.noise_input.Eval(context)

    def _measure_first(self, context, discrete_state):
        vector = np.array(context.get_discrete_state(self._state).get_value())
        vector[1 : 1 + self.dim] = self._measurement(context)
        vector[0] = context.get_time()
        discrete_state.get_mutable_vector(self._state).SetFromVector(vector)
        return EventStatus.Succeeded()

    def _update(self, context, discrete_state):
        vector = context.get_discrete_state(self._state).get_value()
        n = 2 * self.dim
        belief = ConstantVelocityFilter(
            vector[1 : 1 + n], vector[1 + n :].reshape(n, n), self.q, self.sigma, vector[0]
        )
        now = context.get_time()
        if now <= belief.time:  # the initialization's measurement is this instant's
            discrete_state.get_mutable_vector(self._state).SetFromVector(vector)
            return EventStatus.Succeeded()
        belief = belief.predict(now - belief.time).update(self._measurement(context))
        discrete_state.get_mutable_vector(self._state).SetFromVector(track_vector(belief))
        return EventStatus.Succeeded()


def add_obstacle_tracker(
    builder: DiagramBuilder,
    scene_graph,
    geometry_id,
    dim: int,
    *,
    first: ConstantVelocityFilter,
    period: float,
    name: str,
    measure_first: bool = False,
) -> ObstacleTracker:
    """Add an ``ObstacleTracker`` named ``name`` with its seeded measurement noise
    (``name + "_noise"``, N(0, I) held for ``period`` s, a fresh sample at every measurement
    and at initialization), wired to ``scene_graph``'s query; ``measure_first``: the
    tracker's."""
    tracker = builder.AddNamedSystem(
        name,
        ObstacleTracker(geometry_id, dim, first=first, period=period, measure_first=measure_first),
    )
    noise = add_noise(builder, f"{name}_noise", np.eye(dim), period)
    builder.Connect(noise.get_output_port(), tracker.GetInputPort("noise"))
    builder.Connect(scene_graph.get_query_output_port(), tracker.GetInputPort("geometry_query"))
    return tracker
