"""The world in Drake's ``SceneGraph``: obstacles and robots as geometry, and back again.

The ``SceneGraph`` is the one home of the obstacles. ``register_obstacles`` puts a
scenario's primitives in it (planar ones extruded into slabs about z = 0, discs as
cylinders, so that 3-D queries at z = 0 give the planar distances); ``ObstacleReader`` reads
them back as ``core.geometry.shapes`` primitives from a ``QueryObject`` (anchored geometry once,
geometry on moving frames at every read), which is how the selector sees the world each cycle;
``drake_shape_and_pose`` is the one conversion from a primitive to a Drake shape and pose.

Drake checks the name of every geometry given a role against all the geometry of its frame,
and every anchored geometry hangs from the world frame, so giving roles to n anchored
geometries one by one costs ~ n². A world of more than ``ROLE_LIMIT`` primitives is therefore
registered without per-geometry roles (the selector reads shapes and poses, which need none)
and drawn as one merged mesh (``merged_obstacle_mesh``), which keeps registration linear in n.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from pydrake.common import MemoryFile
from pydrake.geometry import Box as DrakeBox
from pydrake.geometry import (
    Cylinder,
    GeometryFrame,
    GeometryInstance,
    InMemoryMesh,
    MakePhongIllustrationProperties,
    Mesh,
    ProximityProperties,
    SceneGraph,
)
from pydrake.geometry import Sphere as DrakeSphere
from pydrake.math import RigidTransform, RotationMatrix

from .core.geometry.shapes import Ball, Box, Disc, Sphere
from .core.selection.policy import World
from .errors import LQGObsError

#: Height (m) of the slab by which a planar scenario's 2-D obstacles are extruded in Drake.
PLANAR_EXTRUSION = 0.5
OBSTACLE_COLOR = (0.55, 0.55, 0.6, 1.0)
ROBOT_COLOR = (0.15, 0.35, 0.85, 1.0)
#: Name of the SceneGraph source that owns the scenario's obstacles.
OBSTACLE_SOURCE = "obstacles"
#: Most static obstacles registered each with its own roles (see the module doc); a larger
#: world's primitives get none and are drawn as one mesh named ``MERGED_MESH_NAME``.
ROLE_LIMIT = 2000
MERGED_MESH_NAME = "merged_obstacles"
#: Sides of the prism that draws a disc in the merged mesh.
MESH_DISC_SIDES = 8


def drake_shape_and_pose(obs: Ball | Box, dim: int):
    """Drake shape and world pose of a primitive of a ``dim``-D world (planar: a slab of
    ``PLANAR_EXTRUSION`` m about z = 0)."""
    if isinstance(obs, Box):
        if dim == 2:
            yaw = float(np.arctan2(obs.rotation[1, 0], obs.rotation[0, 0]))
            shape = DrakeBox(obs.size[0], obs.size[1], PLANAR_EXTRUSION)
            pose = RigidTransform(RotationMatrix.MakeZRotation(yaw), [*obs.center, 0.0])
        else:
            shape = DrakeBox(*obs.size)
            pose = RigidTransform(RotationMatrix(obs.rotation), obs.center)
        return shape, pose
    if dim == 2:
        return Cylinder(obs.radius, PLANAR_EXTRUSION), RigidTransform([*obs.center, 0.0])
    return DrakeSphere(obs.radius), RigidTransform(obs.center)


def _upright(R: np.ndarray) -> bool:
    """Whether rotation ``R`` (3, 3) keeps the z axis: ``np.allclose(R[2], [0, 0, 1],
    atol=1e-9)`` written out, as it runs once per primitive of a world read."""
    z = R[2]
    return abs(z[0]) <= 1e-9 and abs(z[1]) <= 1e-9 and abs(z[2] - 1.0) <= 1e-9 + 1e-5


def primitive_from_shape(shape, X: RigidTransform, dim: int, name: str = "geometry"):
    """The ``Disc``/``Sphere``/``Box`` of a Drake shape at world pose ``X`` in a ``dim``-D
    world (planar: boxes and z-aligned cylinders, projected onto z = 0)."""
    R = X.rotation().matrix()
    t = X.translation()
    if isinstance(shape, DrakeBox):
        size = np.array([shape.width(), shape.depth(), shape.height()])
        if dim == 2:
            if not _upright(R):
                raise LQGObsError(f"geometry {name!r} is tilted out of the plane")
            return Box(t[:2], size[:2], rotation=R[:2, :2])
        return Box(t, size, rotation=R)
    if isinstance(shape, Cylinder) and dim == 2:
        if not _upright(R):
            raise LQGObsError(f"geometry {name!r} is tilted out of the plane")
        return Disc(t[:2], shape.radius())
    if isinstance(shape, DrakeSphere) and dim == 3:
        return Sphere(t, shape.radius())
    raise LQGObsError(
        f"geometry {name!r}: {type(shape).__name__} is not supported for a {dim}-D robot"
    )


def register_obstacles(scene_graph: SceneGraph, obstacles, dim: int, *, proximity=True) -> list:
    """Register ``obstacles`` (primitives) as anchored geometry of the source
    ``OBSTACLE_SOURCE``; returns their geometry ids, in order. Up to ``ROLE_LIMIT`` of them,
    each gets the illustration role and (``proximity``) the proximity role; a larger world's
    primitives get no role and one extra geometry, ``MERGED_MESH_NAME``, draws them all
    (``proximity`` must then be False: Drake's collision filter is ~ n² too)."""
    obstacles = list(obstacles)
    source = scene_graph.RegisterSource(OBSTACLE_SOURCE)
    roles = len(obstacles) <= ROLE_LIMIT
    if proximity and not roles:
        raise LQGObsError(
            f"proximity=True for {len(obstacles)} obstacles: at most ROLE_LIMIT = {ROLE_LIMIT} "
            "get Drake proximity roles"
        )
    ids = []
    for i, obs in enumerate(obstacles):
        shape, pose = drake_shape_and_pose(obs, dim)
        gid = scene_graph.RegisterAnchoredGeometry(
            source, GeometryInstance(pose, shape, f"obstacle_{i}")
        )
        if roles:
            if proximity:
                scene_graph.AssignRole(source, gid, ProximityProperties())
            scene_graph.AssignRole(source, gid, MakePhongIllustrationProperties(OBSTACLE_COLOR))
        ids.append(gid)
    if not roles:
        mesh = GeometryInstance(
            RigidTransform(), merged_obstacle_mesh(obstacles, dim), MERGED_MESH_NAME
        )
        mesh.set_illustration_properties(MakePhongIllustrationProperties(OBSTACLE_COLOR))
        scene_graph.RegisterAnchoredGeometry(source, mesh)
    return ids


def _unit_prism(sides: int) -> tuple[np.ndarray, np.ndarray]:
    """Vertices (2·sides, 3) and triangles (4·sides − 4, 3) of a prism over the unit
    ``sides``-gon, z in [−1/2, 1/2], faces wound outward."""
    a = np.linspace(0.0, 2.0 * np.pi, sides, endpoint=False)
    ring = np.column_stack([np.cos(a), np.sin(a)])
    verts = np.vstack([np.column_stack([ring, np.full(sides, -0.5)]),
                       np.column_stack([ring, np.full(sides, 0.5)])])  # fmt: skip
    k = np.arange(sides)
    nxt = (k + 1) % sides
    sides_tri = np.vstack([np.column_stack([k, nxt, nxt + sides]),
                           np.column_stack([k, nxt + sides, k + sides])])  # fmt: skip
    fan = np.arange(1, sides - 1)
    top = np.column_stack([np.full(sides - 2, sides), fan + sides, fan + 1 + sides])
    bottom = np.column_stack([np.zeros(sides - 2, int), fan + 1, fan])
    return verts, np.vstack([sides_tri, top, bottom])


def _unit_cube() -> tuple[np.ndarray, np.ndarray]:
    """Vertices (8, 3) in [−1/2, 1/2]³ and its 12 outward-wound triangles."""
    verts, tris = _unit_prism(4)
    rot = RotationMatrix.MakeZRotation(np.pi / 4).matrix()
    return verts @ rot.T * np.array([np.sqrt(0.5), np.sqrt(0.5), 1.0]), tris


def _unit_sphere() -> tuple[np.ndarray, np.ndarray]:
    """An icosahedron on the unit sphere: vertices (12, 3), 20 outward-wound triangles."""
    g = (1.0 + np.sqrt(5.0)) / 2.0
    v = np.array([[-1, g, 0], [1, g, 0], [-1, -g, 0], [1, -g, 0], [0, -1, g], [0, 1, g],
                  [0, -1, -g], [0, 1, -g], [g, 0, -1], [g, 0, 1], [-g, 0, -1], [-g, 0, 1]],
                 dtype=float)  # fmt: skip
    t = np.array([[0, 11, 5], [0, 5, 1], [0, 1, 7], [0, 7, 10], [0, 10, 11], [1, 5, 9],
                  [5, 11, 4], [11, 10, 2], [10, 7, 6], [7, 1, 8], [3, 9, 4], [3, 4, 2],
                  [3, 2, 6], [3, 6, 8], [3, 8, 9], [4, 9, 5], [2, 4, 11], [6, 2, 10],
                  [8, 6, 7], [9, 8, 1]])  # fmt: skip
    return v / np.linalg.norm(v[0]), t


def _placements(obstacles, dim: int) -> dict[str, np.ndarray]:
    """Per kind of unit solid (``"box"``, ``"disc"``, ``"sphere"``) the affine maps (N, 3, 4)
    that place it on each primitive where ``drake_shape_and_pose`` puts the Drake shape: the
    rotation times the size in the first three columns, the centre in the last."""
    maps: dict[str, list] = {"box": [], "disc": [], "sphere": []}
    for obs in obstacles:
        A = np.zeros((3, 4))
        if isinstance(obs, Box) and dim == 2:
            kind = "box"
            A[:2, :2] = obs.rotation * obs.size
            A[2, 2] = PLANAR_EXTRUSION
        elif isinstance(obs, Box):
            kind, A[:, :3] = "box", obs.rotation * obs.size
        elif dim == 2:
            kind, A[:, :3] = "disc", np.diag([obs.radius, obs.radius, PLANAR_EXTRUSION])
        else:
            kind, A[:, :3] = "sphere", obs.radius * np.eye(3)
        A[:dim, 3] = obs.center
        maps[kind].append(A)
    return {kind: np.array(m) for kind, m in maps.items() if m}


def merged_obstacle_mesh(obstacles, dim: int) -> Mesh:
    """One in-memory OBJ mesh (world coordinates, m) drawing every primitive of ``obstacles``
    where ``drake_shape_and_pose`` places it: boxes as boxes, discs as ``MESH_DISC_SIDES``-sided
    prisms of the slab's height, spheres as icosahedra. Linear in the number of primitives."""
    units = {"box": _unit_cube(), "disc": _unit_prism(MESH_DISC_SIDES), "sphere": _unit_sphere()}
    verts, tris, start = [], [], 0
    for kind, A in _placements(obstacles, dim).items():
        unit_v, unit_t = units[kind]
        placed = np.einsum("nij,vj->nvi", A[:, :, :3], unit_v) + A[:, None, :, 3]
        verts.append(placed.reshape(-1, 3))
        offsets = start + len(unit_v) * np.arange(len(A))
        tris.append((unit_t[None] + offsets[:, None, None]).reshape(-1, 3))
        start += placed.shape[0] * placed.shape[1]
    if not verts:
        raise LQGObsError("merged_obstacle_mesh needs at least one obstacle")
    text = _obj_text(np.vstack(verts), np.vstack(tris))
    return Mesh(InMemoryMesh(mesh_file=MemoryFile(text, ".obj", MERGED_MESH_NAME)), 1.0)


def _obj_text(verts: np.ndarray, tris: np.ndarray) -> str:
    """OBJ text of vertices (V, 3) in m (mm resolution) and 0-based triangles (T, 3)."""
    v = ("v %.3f %.3f %.3f\n" * len(verts)) % tuple(verts.ravel().tolist())
    f = ("f %d %d %d\n" * len(tris)) % tuple((tris + 1).ravel().tolist())
    return v + f


def register_moving_obstacles(
    scene_graph: SceneGraph, obstacles, dim: int, *, name: str = "moving_obstacles"
) -> tuple:
    """Register ``obstacles`` (primitives at their t = 0 pose) each on its own frame of a new
    source ``name``, with proximity and illustration roles. The geometry sits at the frame's
    origin with the primitive's rotation, so a frame posed at a position places the primitive's
    centre there. Returns ``(source_id, frame_ids, geometry_ids)``."""
    source = scene_graph.RegisterSource(name)
    frames, ids = [], []
    for i, obs in enumerate(obstacles):
        frame = scene_graph.RegisterFrame(source, GeometryFrame(f"{name}_{i}"))
        shape, pose = drake_shape_and_pose(obs, dim)
        local = RigidTransform(pose.rotation(), np.zeros(3))
        gid = scene_graph.RegisterGeometry(
            source, frame, GeometryInstance(local, shape, f"obstacle_moving_{i}")
        )
        scene_graph.AssignRole(source, gid, ProximityProperties())
        scene_graph.AssignRole(source, gid, MakePhongIllustrationProperties(OBSTACLE_COLOR))
        frames.append(frame)
        ids.append(gid)
    return source, frames, ids


@dataclass
class RobotGeometry:
    """A robot's geometry in the SceneGraph: its source, frame and sphere (the proximity
    geometry id is None for a point robot, whose 5 cm sphere is only drawn)."""

    source_id: object
    frame_id: object
    geometry_id: object | None


def register_robot(scene_graph: SceneGraph, name: str, radius: float) -> RobotGeometry:
    """Register a robot of ``radius`` (m) as a sphere on its own frame, source ``name``."""
    source = scene_graph.RegisterSource(name)
    frame = scene_graph.RegisterFrame(source, GeometryFrame(name))
    shape = DrakeSphere(radius if radius > 0 else 0.05)
    gid = scene_graph.RegisterGeometry(
        source, frame, GeometryInstance(RigidTransform(), shape, name)
    )
    scene_graph.AssignRole(source, gid, MakePhongIllustrationProperties(ROBOT_COLOR))
    if radius > 0:
        scene_graph.AssignRole(source, gid, ProximityProperties())
        return RobotGeometry(source, frame, gid)
    return RobotGeometry(source, frame, None)


def obstacles_from_scene_graph(scene_graph_or_inspector, dim: int) -> list[Ball | Box]:
    """The anchored geometry of the obstacle source of a ``SceneGraph`` (or its inspector) as
    primitives, in registration order."""
    inspector = (
        scene_graph_or_inspector.model_inspector()
        if isinstance(scene_graph_or_inspector, SceneGraph)
        else scene_graph_or_inspector
    )
    world = inspector.world_frame_id()
    return [
        primitive_from_shape(
            inspector.GetShape(g), inspector.GetPoseInFrame(g), dim, inspector.GetName(g)
        )
        for g in inspector.GetAllGeometryIds()
        if inspector.GetFrameId(g) == world and inspector.GetName(g).startswith("obstacle_")
    ]


class ObstacleReader:
    """Reads the obstacles of a ``dim``-D world from a ``QueryObject``.

    ``geometry_ids``: the obstacles' proximity geometry (anchored or on moving frames; robots
    excluded). Anchored ones are converted once; moving ones are re-posed at every ``read``
    (``QueryObject.GetPoseInWorld``). ``read`` returns a ``core.selection.policy.World`` whose
    ``version`` changes exactly when a pose does. The memo of the anchored primitives is a
    pure function of the geometry, so repeated reads give the same answer. ``motions``:
    geometry id → its known motion (the world's ``moving``); ``hidden``: geometry the reader
    leaves out (a tracked obstacle, which the selector sees through its track only,
    ``systems.tracker``; the ground truth measures it).
    """

    def __init__(self, geometry_ids, dim: int, *, motions=None, hidden=()):
        self.geometry_ids = list(geometry_ids)
        self.dim = int(dim)
        #: geometry id → its predicted motion (``core.moving.moving.MovingObstacle``, at t = 0).
        self.motions = dict(motions or {})
        #: geometry ids left out of every read.
        self.hidden = frozenset(hidden)
        unknown = (set(self.motions) | self.hidden) - set(self.geometry_ids)
        if unknown:
            raise LQGObsError(
                f"motions or hidden geometry given that the reader does not read: {unknown}"
            )
        both = set(self.motions) & self.hidden
        if both:
            raise LQGObsError(f"geometry both hidden and given a motion: {both}")
        self._anchored: tuple | None = None
        self._static: World | None = None

    def read(self, query, time: float = 0.0) -> World:
        """The world that ``query`` sees at ``time`` (s): the primitives in the order of
        ``geometry_ids``, except the hidden ones and those with a predicted motion, which are
        its ``moving`` obstacles (their motion's prediction is made from ``time``)."""
        world = self._read_primitives(query)
        if not self.motions:
            return world
        return World(world.primitives, world.version, tuple(self.motions.values()), float(time))

    def _read_primitives(self, query) -> World:
        inspector = query.inspector()
        if self._anchored is None:
            world = inspector.world_frame_id()
            anchored, moving = [], []
            for i, gid in enumerate(self.geometry_ids):
                if gid in self.motions or gid in self.hidden:
                    continue
                if inspector.GetFrameId(gid) == world:
                    X = inspector.GetPoseInFrame(gid)
                    shape = inspector.GetShape(gid)
                    anchored.append((i, primitive_from_shape(shape, X, self.dim, str(gid))))
                else:
                    moving.append((i, gid))
            self._anchored = (tuple(anchored), tuple(moving))
        anchored, moving = self._anchored
        if not moving:
            if self._static is None:
                self._static = World(tuple(p for _, p in anchored), version=0)
            return self._static
        placed = dict(anchored)
        poses = []
        for i, gid in moving:
            X = query.GetPoseInWorld(gid)
            placed[i] = primitive_from_shape(inspector.GetShape(gid), X, self.dim, str(gid))
            poses.append(X.GetAsMatrix34().tobytes())
        return World(tuple(placed[i] for i in sorted(placed)), hash(tuple(poses)))
