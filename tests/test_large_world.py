"""Registering a large world: the number of per-geometry role assignments (each of which Drake
checks against every anchored geometry) stays bounded, and the merged mesh draws every
primitive where the SceneGraph holds it."""

import numpy as np
import pytest
from pydrake.geometry import Role, SceneGraph

from lqgobs_drake.core.geometry.shapes import Box, Disc, Sphere
from lqgobs_drake.errors import LQGObsError
from lqgobs_drake.scene import (
    MERGED_MESH_NAME,
    ROLE_LIMIT,
    merged_obstacle_mesh,
    obstacles_from_scene_graph,
    register_obstacles,
)


class CountingSceneGraph:
    """A ``SceneGraph`` that counts the roles given to anchored geometry: by ``AssignRole``
    and by properties carried by the registered ``GeometryInstance``."""

    def __init__(self):
        self.scene_graph = SceneGraph()
        self.roles = 0
        self.registered = 0

    def RegisterSource(self, name):
        return self.scene_graph.RegisterSource(name)

    def RegisterAnchoredGeometry(self, source, instance):
        self.registered += 1
        self.roles += sum(
            props is not None
            for props in (
                instance.illustration_properties(),
                instance.proximity_properties(),
                instance.perception_properties(),
            )
        )
        return self.scene_graph.RegisterAnchoredGeometry(source, instance)

    def AssignRole(self, source, gid, properties):
        self.roles += 1
        return self.scene_graph.AssignRole(source, gid, properties)


def _world(rng, n):
    out = []
    for i in range(n):
        c = rng.uniform(-50.0, 50.0, 2)
        out.append(Disc(c, 0.2) if i % 2 else Box(c, [0.4, 0.2], yaw=rng.uniform(-3, 3)))
    return out


@pytest.mark.parametrize("extra", [1, 400])
def test_role_assignments_do_not_grow_beyond_the_limit(rng, extra):
    # Each role assignment scans every anchored geometry, so a count that grows with n makes
    # registration ~ n². Beyond ROLE_LIMIT the count is 1 (the merged mesh) whatever n.
    n = ROLE_LIMIT + extra
    obstacles = _world(rng, n)
    counting = CountingSceneGraph()
    ids = register_obstacles(counting, obstacles, 2, proximity=False)
    assert len(ids) == n
    assert counting.registered == n + 1
    assert counting.roles == 1
    inspector = counting.scene_graph.model_inspector()
    assert inspector.NumGeometriesWithRole(Role.kIllustration) == 1
    assert inspector.NumGeometriesWithRole(Role.kProximity) == 0
    back = obstacles_from_scene_graph(counting.scene_graph, 2)
    assert len(back) == n
    for got, want in zip(back[:50], obstacles[:50], strict=True):
        np.testing.assert_allclose(got.center, want.center, atol=1e-12)


def test_a_small_world_keeps_its_per_geometry_roles(rng):
    counting = CountingSceneGraph()
    register_obstacles(counting, _world(rng, 10), 2)
    assert counting.roles == 20  # proximity and illustration, each geometry
    inspector = counting.scene_graph.model_inspector()
    assert inspector.NumGeometriesWithRole(Role.kProximity) == 10


def test_proximity_beyond_the_limit_is_refused(rng):
    with pytest.raises(LQGObsError, match="ROLE_LIMIT"):
        register_obstacles(SceneGraph(), _world(rng, ROLE_LIMIT + 1), 2, proximity=True)


def _mesh_arrays(mesh):
    text = mesh.source().in_memory().mesh_file.contents().decode()
    rows = [line.split() for line in text.splitlines()]
    verts = np.array([r[1:] for r in rows if r[0] == "v"], dtype=float)
    tris = np.array([r[1:] for r in rows if r[0] == "f"], dtype=int) - 1
    return verts, tris


@pytest.mark.parametrize("dim", [2, 3])
def test_the_merged_mesh_lies_on_the_primitives(rng, dim):
    # Oracle: each primitive's own signed distance (core.geometry.shapes) at the mesh's vertices,
    # which lie on its boundary: boxes' corners and discs' prism corners exactly, the
    # icosahedron's vertices on the sphere. Tolerance 1e-3 m: the OBJ text keeps mm. Planar
    # primitives are slabs of PLANAR_EXTRUSION about z = 0: |z| is 0.25 at every vertex.
    if dim == 2:
        obstacles = [Disc([1.0, 2.0], 0.3), Box([-2.0, 0.5], [1.0, 0.4], yaw=0.7)]
        per = [16, 8]
    else:
        R = np.linalg.qr(rng.normal(size=(3, 3)))[0]
        R *= np.sign(np.linalg.det(R))
        obstacles = [Sphere([1.0, 2.0, 3.0], 0.5), Box([0.0, -1.0, 2.0], [1, 2, 3], rotation=R)]
        per = [12, 8]
    verts, tris = _mesh_arrays(merged_obstacle_mesh(obstacles, dim))
    assert len(verts) == sum(per)
    start = 0
    for k in (1, 0):  # the mesh holds the boxes first, then the discs or spheres
        block = verts[start : start + per[k]]
        start += per[k]
        d = obstacles[k].signed_distance(block[:, :dim])
        np.testing.assert_allclose(d, 0.0, atol=1e-3)
        if dim == 2:
            np.testing.assert_allclose(np.abs(block[:, 2]), 0.25, atol=1e-3)
    assert tris.min() == 0 and tris.max() == len(verts) - 1


def test_the_merged_mesh_is_drawn_under_its_name(rng):
    sg = SceneGraph()
    register_obstacles(sg, _world(rng, ROLE_LIMIT + 1), 2, proximity=False)
    inspector = sg.model_inspector()
    names = [inspector.GetName(g) for g in inspector.GetAllGeometryIds(Role.kIllustration)]
    assert names == [MERGED_MESH_NAME]


def test_the_registration_benchmark_registers_each_world():
    from lqgobs_drake.analysis.bench import benchmark_registration

    rows = benchmark_registration((10, ROLE_LIMIT + 1))
    assert [r["primitives"] for r in rows] == [10, ROLE_LIMIT + 1]
    # the small world: its discs; the large one: its discs and the merged mesh
    assert [r["geometries"] for r in rows] == [10, ROLE_LIMIT + 2]
    assert all(r["cpu_s"] >= 0 and r["wall_s"] > 0 for r in rows)
