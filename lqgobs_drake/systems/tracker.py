"""A robot's track of a moving obstacle: noisy position measurements through the SceneGraph and
a constant-velocity Kalman filter (``core.tracking.ConstantVelocityFilter``; docs/method.md §9,
"Tracking an obstacle").

``ObstacleTracker`` reads the obstacle's true position from the SceneGraph's query port every
``period`` s, adds ``sigma`` times the sample on its ``noise`` input (a seeded N(0, I)
``RandomSource``, ``add_obstacle_tracker``), and runs one predict-update step of the filter. Its
``track`` output, ``track_vector(filter)``, is read back by ``track_obstacle`` into the uncertain
``MovingObstacle`` the selector predicts. The update is the discrete-state update; nothing else
has side effects.
"""

from __future__ import annotations

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.geometry import QueryObject
from pydrake.systems.framework import DiagramBuilder, EventStatus, LeafSystem

from ..core.geometry import Ball, Box
from ..core.moving import MovingObstacle
from ..core.tracking import ConstantVelocityFilter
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


class ObstacleTracker(LeafSystem):
    """Tracks the obstacle of proximity geometry ``geometry_id`` in a ``dim``-D world.

    Inputs ``geometry_query`` (the SceneGraph's ``QueryObject``) and ``noise`` (d, N(0, I)
    samples); output ``track`` (``track_vector``). ``first``: the belief at t = 0
    (``TrackedOptions.first_belief``); measurements every ``period`` s from t = period, of std
    ``first.sigma`` m. Positions are the geometry frame's origin, the primitive's centre.
    """

    def __init__(self, geometry_id, dim: int, *, first: ConstantVelocityFilter, period: float):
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
        self.DeclarePeriodicDiscreteUpdateEvent(
            period_sec=period, offset_sec=period, update=self._update
        )
        self.DeclareStateOutputPort("track", self._state)

    def _update(self, context, discrete_state):
        vector = context.get_discrete_state(self._state).get_value()
        n = 2 * self.dim
        belief = ConstantVelocityFilter(
            vector[1 : 1 + n], vector[1 + n :].reshape(n, n), self.q, self.sigma, vector[0]
        )
        now = context.get_time()
        query = self.query_input.Eval(context)
        true = query.GetPoseInWorld(self.geometry_id).translation()[: self.dim]
        z = true + self.sigma * self.noise_input.Eval(context)
        belief = belief.predict(now - belief.time).update(z)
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
) -> ObstacleTracker:
    """Add an ``ObstacleTracker`` named ``name`` with its seeded measurement noise
    (``name + "_noise"``, N(0, I) held for ``period`` s), wired to ``scene_graph``'s query."""
    tracker = builder.AddNamedSystem(
        name, ObstacleTracker(geometry_id, dim, first=first, period=period)
    )
    noise = add_noise(builder, f"{name}_noise", np.eye(dim), period)
    builder.Connect(noise.get_output_port(), tracker.GetInputPort("noise"))
    builder.Connect(scene_graph.get_query_output_port(), tracker.GetInputPort("geometry_query"))
    return tracker
