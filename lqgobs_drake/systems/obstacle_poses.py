"""A source of obstacle poses: geometry that moves through the SceneGraph.

``ObstaclePoseSource`` poses obstacle frames along given trajectories of simulated time;
``scene.register_moving_obstacles`` registers the frames and their geometry. The selector
reads every obstacle from the SceneGraph's query port each cycle (``scene.ObstacleReader``:
anchored geometry once, geometry on moving frames at every read), and the ground truth
queries the same SceneGraph, so a moving obstacle needs no other change to be seen and
measured. (How the selector predicts an obstacle's future motion is a separate matter: the
world it is given is the one of the current instant.)
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.geometry import FramePoseVector
from pydrake.math import RigidTransform
from pydrake.systems.framework import LeafSystem


def constant_velocity(center, velocity) -> Callable[[float], np.ndarray]:
    """The position (d,) at time t (s) of a point moving from ``center`` (d,) m at ``velocity``
    (d,) m/s."""
    c0 = np.asarray(center, dtype=float)
    v = np.asarray(velocity, dtype=float)
    return lambda t: c0 + v * float(t)


class ObstaclePoseSource(LeafSystem):
    """Poses each obstacle frame at ``trajectories[i](t)`` (a function of time returning the
    frame's position, (2,) for a planar world at z = 0, or (3,)). Output port
    ``"geometry_pose"`` (FramePoseVector), to the SceneGraph's source pose port. The output is
    a pure function of the context's time."""

    def __init__(self, frame_ids: Sequence, trajectories: Sequence[Callable]):
        super().__init__()
        if len(frame_ids) != len(trajectories):
            raise ValueError("one trajectory per obstacle frame")
        self.frame_ids = list(frame_ids)
        self.trajectories = list(trajectories)
        self.DeclareAbstractOutputPort(
            name="geometry_pose",
            alloc=lambda: AbstractValue.Make(FramePoseVector()),
            calc=self._calc_poses,
        )

    def _calc_poses(self, context, output):
        poses = output.get_mutable_value()
        t = context.get_time()
        for frame, trajectory in zip(self.frame_ids, self.trajectories, strict=True):
            p = np.asarray(trajectory(t), dtype=float)
            poses.set_value(frame, RigidTransform(np.append(p, 0.0) if p.size == 2 else p))
