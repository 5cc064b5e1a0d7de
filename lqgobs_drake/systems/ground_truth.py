"""Ground truth from Drake's geometry: the robot's pose in the SceneGraph and its clearance."""

from __future__ import annotations

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.geometry import FramePoseVector, QueryObject
from pydrake.math import RigidTransform
from pydrake.systems.framework import LeafSystem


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
    """Ground truth from Drake's geometry queries: the robot's signed distance to the nearest
    obstacle (m; negative when penetrating). Input ports ``"geometry_query"`` and ``"state"``;
    output port ``"clearance"`` (1).

    With a robot geometry (``robot_geometry_id``), the distance is Drake's signed distance
    between the robot's sphere and each obstacle; a point robot (radius 0) uses the signed
    distance from its position to the obstacles.
    """

    def __init__(self, obstacle_ids, C, *, robot_geometry_id=None):
        super().__init__()
        self.obstacle_ids = list(obstacle_ids)
        self.robot_geometry_id = robot_geometry_id
        self.C = np.asarray(C, dtype=float)
        self.query_input = self.DeclareAbstractInputPort(
            name="geometry_query", model_value=AbstractValue.Make(QueryObject())
        )
        self.state_input = self.DeclareVectorInputPort(name="state", size=self.C.shape[1])
        self.clearance_output = self.DeclareVectorOutputPort(
            name="clearance", size=1, calc=self._calc_clearance
        )

    def clearance(self, query: QueryObject, position) -> float:
        """Signed distance (m) from the robot to the nearest obstacle for one query."""
        if not self.obstacle_ids:
            return np.inf
        if self.robot_geometry_id is not None:
            return min(
                query.ComputeSignedDistancePairClosestPoints(self.robot_geometry_id, gid).distance
                for gid in self.obstacle_ids
            )
        pos = np.asarray(position, dtype=float)
        if pos.size == 2:
            pos = np.append(pos, 0.0)
        ids = set(self.obstacle_ids)
        return min(
            r.distance for r in query.ComputeSignedDistanceToPoint(pos, np.inf) if r.id_G in ids
        )

    def _calc_clearance(self, context, output):
        query = self.query_input.Eval(context)
        output.SetFromVector([self.clearance(query, self.C @ self.state_input.Eval(context))])
