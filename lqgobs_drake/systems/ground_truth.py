"""Ground truth from Drake's geometry: the robot's pose in the SceneGraph and its clearance."""

from __future__ import annotations

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.geometry import FramePoseVector, QueryObject
from pydrake.math import RigidTransform
from pydrake.systems.framework import LeafSystem

from ..core.geometry.broadphase import BroadPhase
from ..core.geometry.pairs import PrimitiveArrays


class RobotPose(LeafSystem):
    """Places the robot's geometry frame at its position: input ``"state"`` (n), output
    ``"geometry_pose"`` (FramePoseVector). ``C`` (d, n) extracts the position; a planar
    position sits at z = 0."""

    def __init__(self, frame_id, C):
        super().__init__()
        self.frame_id = frame_id
        self.C = np.asarray(C, dtype=float)
        self.state_input = self.DeclareVectorInputPort(name="state", size=self.C.shape[1])
        self.pose_output = self.DeclareAbstractOutputPort(
            name="geometry_pose",
            alloc=lambda: AbstractValue.Make(FramePoseVector()),
            calc=self._calc_pose,
        )

    def _calc_pose(self, context, output):
        pos = self.C @ self.state_input.Eval(context)
        if pos.size == 2:
            pos = np.append(pos, 0.0)
        output.get_mutable_value().set_value(self.frame_id, RigidTransform(pos))


class ClearanceMonitor(LeafSystem):
    """Ground truth: the robot's signed distance to the nearest obstacle (m; negative when
    penetrating). Input ports ``"geometry_query"`` and ``"state"``; output ``"clearance"`` (1).

    The distance is Drake's signed distance from the robot's centre to the obstacles' proximity
    geometry (``QueryObject.ComputeSignedDistanceToPoint``, through Drake's broad phase with a
    growing threshold), minus the robot's ``radius`` (m): for a ball robot and a convex
    obstacle that is exactly the signed distance between the two. A world too large for
    proximity roles (``primitives`` given: see ``diagram.PROXIMITY_LIMIT``) uses the exact
    signed distances of its primitives instead: the candidates of a ``core.geometry.broadphase``
    query, all at once (``core.geometry.pairs.PrimitiveArrays.signed_distances``), queried again out
    to the nearest one found when that lies beyond the threshold (a primitive whose bounding box is
    farther than the threshold may still be nearer than every candidate); the two agree to
    round-off where both apply (tested).
    """

    #: Thresholds (m) tried in turn; the first that finds an obstacle decides.
    THRESHOLDS = (0.5, 2.0, 8.0, 32.0, np.inf)

    def __init__(self, obstacle_ids, C, *, radius: float = 0.0, primitives=None):
        super().__init__()
        self.obstacle_ids = list(obstacle_ids)
        self._ids = set(self.obstacle_ids)
        self.radius = float(radius)
        self.C = np.asarray(C, dtype=float)
        self.primitives = None if primitives is None else list(primitives)
        self._broadphase = self._arrays = None
        if self.primitives:
            self._broadphase = BroadPhase.from_primitives(self.primitives, self.C.shape[0])
            self._arrays = PrimitiveArrays(self.primitives, self.C.shape[0])
        self.query_input = self.DeclareAbstractInputPort(
            name="geometry_query", model_value=AbstractValue.Make(QueryObject())
        )
        self.state_input = self.DeclareVectorInputPort(name="state", size=self.C.shape[1])
        self.clearance_output = self.DeclareVectorOutputPort(
            name="clearance", size=1, calc=self._calc_clearance
        )

    def clearance(self, query: QueryObject, position) -> float:
        """Signed distance (m) from the robot at ``position`` (d,) to the nearest obstacle."""
        if not self.obstacle_ids:
            return np.inf
        pos = np.asarray(position, dtype=float)
        if self.primitives is not None:
            return self._primitive_clearance(pos)
        pos3 = np.append(pos, 0.0) if pos.size == 2 else pos
        for threshold in self.THRESHOLDS:
            hits = [
                r.distance
                for r in query.ComputeSignedDistanceToPoint(pos3, threshold)
                if r.id_G in self._ids
            ]
            if hits:
                return min(hits) - self.radius
        return np.inf

    def _primitive_clearance(self, pos: np.ndarray) -> float:
        for threshold in self.THRESHOLDS:
            idx = self._broadphase.query(pos, pos, threshold)
            if idx.size:
                best = float(np.min(self._arrays.signed_distances(pos, idx)))
                if best > threshold:  # a primitive outside the threshold may be nearer
                    idx = self._broadphase.query(pos, pos, best)
                    best = float(np.min(self._arrays.signed_distances(pos, idx)))
                return best - self.radius
        return np.inf

    def _calc_clearance(self, context, output):
        query = self.query_input.Eval(context)
        output.SetFromVector([self.clearance(query, self.C @ self.state_input.Eval(context))])
