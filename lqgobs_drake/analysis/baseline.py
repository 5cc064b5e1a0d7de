"""The paper's brute-force selection procedure on Drake's collision checker (paper §V-A).

For each time step t_j the 1 − p contour ellipsoid of the configuration, with axes from
``Σ_q(t_j)``, is one Drake ``Ellipsoid`` on its own frame in a separate ``SceneGraph`` that also
holds the configuration-space obstacles (grown by the robot's radius exactly as the core grows
them: balls exactly, boxes to the sharp-cornered box). For each candidate target c every
ellipsoid frame is posed at ``μ(t_j, c)`` and Drake's ``HasCollisions`` says whether any of
them touches an obstacle. This is equivalent to the paper's transformation of the obstacle
into target space (a linear map preserves intersection), and it is the independent oracle and
the speed baseline of the vectorised core. It implements the ellipsoid bound.
"""

from __future__ import annotations

import numpy as np
from pydrake.geometry import (
    CollisionFilterDeclaration,
    Ellipsoid,
    FramePoseVector,
    GeometryFrame,
    GeometryInstance,
    GeometrySet,
    ProximityProperties,
    SceneGraph,
)
from pydrake.math import RigidTransform, RotationMatrix

from ..core.obstacle.obstacle import LQGObstacle
from ..errors import LQGObsError
from ..scene import drake_shape_and_pose

#: Semi-axis (m) of a planar ellipse's ellipsoid along z: inside the obstacles' slab, so a
#: 3-D intersection at z = 0 is exactly the planar one.
PLANAR_THICKNESS = 0.01
#: Smallest semi-axis (m) given to Drake (a degenerate ellipsoid is not a valid shape).
MIN_SEMI_AXIS = 1e-6


class BruteForceObstacle:
    """Membership in the LQG-Obstacle by the paper's procedure with Drake's collision checker.

    ``obstacle``: the ``LQGObstacle`` whose tables, p and grown primitives are checked (its
    ``bound`` must be ``"ellipsoid"``; p < 1). ``contains(x_hat, targets)`` has the same
    signature and meaning as ``LQGObstacle.contains``.
    """

    def __init__(self, obstacle: LQGObstacle):
        if obstacle.bound != "ellipsoid" or obstacle.p >= 1:
            raise LQGObsError("the brute-force baseline implements the ellipsoid bound, p < 1")
        self.obstacle = obstacle
        self.dim = obstacle.dim
        tables = obstacle.tables
        self.scene_graph = SceneGraph()
        sg = self.scene_graph
        src = sg.RegisterSource("brute_force")
        for i, obs in enumerate(obstacle.obstacles):
            shape, pose = self._shape(obs)
            gid = sg.RegisterAnchoredGeometry(src, GeometryInstance(pose, shape, f"obstacle_{i}"))
            sg.AssignRole(src, gid, ProximityProperties())
        self.source_id = src
        self.frames = []
        self.rotations = []
        ellipsoid_ids = []
        for j in range(tables.num_times):
            w, U = np.linalg.eigh(tables.Sigma_q[j])
            semi = np.maximum(obstacle.radius * np.sqrt(np.maximum(w, 0.0)), MIN_SEMI_AXIS)
            if np.linalg.det(U) < 0:  # eigenvector signs are arbitrary: make it a rotation
                U = U.copy()
                U[:, 0] *= -1.0
            if self.dim == 2:
                semi = np.append(semi, PLANAR_THICKNESS)
                R = np.eye(3)
                R[:2, :2] = U
            else:
                R = U
            fid = sg.RegisterFrame(src, GeometryFrame(f"t{j}"))
            gid = sg.RegisterGeometry(
                src, fid, GeometryInstance(RigidTransform(), Ellipsoid(*semi), f"ellipsoid_{j}")
            )
            sg.AssignRole(src, gid, ProximityProperties())
            self.frames.append(fid)
            self.rotations.append(RotationMatrix(R))
            ellipsoid_ids.append(gid)
        sg.collision_filter_manager().Apply(
            CollisionFilterDeclaration().ExcludeWithin(GeometrySet(ellipsoid_ids))
        )
        self.context = sg.CreateDefaultContext()
        self.pose_port = sg.get_source_pose_port(src)
        self.query_port = sg.get_query_output_port()

    def _shape(self, obs):
        return drake_shape_and_pose(obs, self.dim)

    def _pose_and_query(self, means_one_target: np.ndarray) -> bool:
        poses = FramePoseVector()
        for j, fid in enumerate(self.frames):
            mu = means_one_target[j]
            pos = np.append(mu, 0.0) if self.dim == 2 else mu
            poses.set_value(fid, RigidTransform(self.rotations[j], pos))
        self.pose_port.FixValue(self.context, poses)
        return bool(self.query_port.Eval(self.context).HasCollisions())

    def contains(self, x_hat, targets) -> np.ndarray:
        """Which targets (k, d) are inside: (k,) bool, one Drake query per target."""
        means = self.obstacle.means(x_hat, targets)  # (J, k, d)
        return np.array(
            [self._pose_and_query(means[:, i]) for i in range(means.shape[1])], dtype=bool
        )

    def furthest_free(self, x_hat, targets, *, early_exit: bool = False) -> int:
        """The paper's selection: test every candidate, return the last free index or −1.

        ``early_exit`` tests from the end and stops at the first free one (same answer): a
        stronger baseline than the paper's, reported beside it.
        """
        if not early_exit:
            free = np.flatnonzero(~self.contains(x_hat, targets))
            return int(free[-1]) if free.size else -1
        means = self.obstacle.means(x_hat, targets)
        for i in range(means.shape[1] - 1, -1, -1):
            if not self._pose_and_query(means[:, i]):
                return i
        return -1
