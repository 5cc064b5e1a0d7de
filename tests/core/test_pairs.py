"""Many primitives at once (``core.geometry.pairs``) against each primitive's own methods, and the
exact box distance with one half size per point against one box at a time."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from lqgobs_drake.core.geometry.pairs import PrimitiveArrays, rotation_groups
from lqgobs_drake.core.geometry.shapes import (
    Box,
    Disc,
    Sphere,
    box_distance_local,
    rotation_from_yaw,
)


def _world(rng, dim, count=12):
    """Balls, axis-aligned boxes and boxes of two rotations, mixed."""
    rotations = (
        [rotation_from_yaw(0.4), rotation_from_yaw(-1.1)]
        if dim == 2
        else [
            Rotation.from_euler("zy", [0.4, 0.2]).as_matrix(),
            Rotation.from_euler("x", 1.0).as_matrix(),
        ]
    )
    world = []
    for i in range(count):
        center = rng.uniform(-3, 3, dim)
        kind = i % 4
        if kind == 0:
            world.append(Disc(center, rng.uniform(0.1, 1)) if dim == 2 else Sphere(center, 0.5))
        elif kind == 1:
            world.append(Box(center, rng.uniform(0.1, 2, dim)))
        else:
            world.append(Box(center, rng.uniform(0.1, 2, dim), rotation=rotations[kind - 2]))
    return world


@pytest.mark.parametrize("dim", [2, 3])
def test_pair_distances_equal_each_primitives_own(dim, rng):
    """Euclidean distances of (primitive, point) pairs, for coordinates (d, n) and (d, P, n),
    equal ``euclidean_distance_cm`` of each pair's primitive to 1e-12 m (round-off of the
    rotation's sums); box-frame coordinates equal ``Box.to_box_frame``."""
    world = _world(rng, dim)
    arrays = PrimitiveArrays(world, dim)
    assert arrays.is_box.sum() == 9 and arrays.rotated.sum() == 6
    prim = rng.integers(0, len(world), 500)
    coords = arrays.centers[prim].T + rng.uniform(-2, 2, (dim, 500))  # about each pair's own
    got = arrays.euclidean_cm(prim, coords)
    want = np.array([world[i].euclidean_distance_cm(coords[:, [j]])[0] for j, i in enumerate(prim)])
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-12)
    assert (got == 0).any() and (got > 0).any()  # points inside and outside
    deep = rng.uniform(-5, 5, (dim, 7, 500))
    got = arrays.euclidean_cm(prim, deep)
    want = np.stack([world[i].euclidean_distance_cm(deep[:, :, j]) for j, i in enumerate(prim)], -1)
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-12)
    boxes = np.flatnonzero(arrays.is_box[prim])
    frame = arrays.box_frame(prim[boxes], coords[:, boxes].T)
    want = np.array([world[prim[j]].to_box_frame(coords[:, j]) for j in boxes])
    np.testing.assert_allclose(frame, want, rtol=0, atol=1e-12)


def test_all_boxes_take_the_box_formula_alone(rng):
    """A world of boxes only gives the same distances through its shortcut."""
    world = [Box(rng.uniform(-3, 3, 3), rng.uniform(0.1, 2, 3)) for _ in range(8)]
    arrays = PrimitiveArrays(world, 3)
    assert arrays.all_boxes and not arrays.any_rotated
    prim = rng.integers(0, 8, 200)
    coords = rng.uniform(-5, 5, (3, 200))
    want = np.array([world[i].euclidean_distance_cm(coords[:, [j]])[0] for j, i in enumerate(prim)])
    np.testing.assert_array_equal(arrays.euclidean_cm(prim, coords), want)


@pytest.mark.parametrize("dim", [2, 3])
def test_all_balls_take_the_ball_formula_alone_bit_for_bit(dim, rng):
    """A world of balls only (a moving obstacle's test) gives, through its in-place shortcut,
    exactly the mixed world's numbers (the same operations in the same order) and leaves the
    coordinates it was given untouched."""
    make = Disc if dim == 2 else Sphere
    balls = [make(rng.uniform(-3, 3, dim), rng.uniform(0.1, 1.0)) for _ in range(6)]
    only, mixed = (
        PrimitiveArrays(balls, dim),
        PrimitiveArrays([*balls, Box(np.zeros(dim), np.ones(dim))], dim),
    )
    assert only.all_balls and not mixed.all_balls and not only.rotated.any()
    for shape in ((dim, 300), (dim, 9, 300)):
        prim = rng.integers(0, len(balls), shape[-1])
        near = only.centers[prim].T.reshape((dim,) + (1,) * (len(shape) - 2) + (shape[-1],))
        coords = near + rng.uniform(-1.5, 1.5, shape)  # about each pair's own ball
        before = coords.copy()
        got = only.euclidean_cm(prim, coords)
        np.testing.assert_array_equal(got, mixed.euclidean_cm(prim, coords))
        np.testing.assert_array_equal(coords, before)
        assert (got == 0).any() and (got > 0).any()
    want = np.array(
        [balls[i].euclidean_distance_cm(coords[:, 0, [j]])[0] for j, i in enumerate(prim)]
    )
    np.testing.assert_allclose(got[0], want, rtol=0, atol=1e-12)


@pytest.mark.parametrize("dim", [2, 3])
def test_exact_box_distance_with_a_half_size_per_point(dim, rng):
    """Boxes of one rotation share their face solvers: one call with a half size per point
    gives each box's own ``mahalanobis_distance_local`` (the same arithmetic: bit for bit)."""
    R = rotation_from_yaw(0.3) if dim == 2 else Rotation.from_euler("z", 0.3).as_matrix()
    boxes = [Box(rng.uniform(-2, 2, dim), rng.uniform(0.2, 2, dim), rotation=R) for _ in range(5)]
    A = rng.normal(size=(9, dim, dim))
    metric = A @ np.swapaxes(A, 1, 2) + 0.1 * np.eye(dim)
    solvers = boxes[0].face_solvers(metric)
    which = rng.integers(0, 5, 300)
    q = rng.uniform(-4, 4, (300, dim))
    t = rng.integers(0, 9, 300)
    half = np.array([boxes[i].half_size for i in which])
    got = box_distance_local(q, half, solvers, t)
    want = np.array(
        [
            boxes[i].mahalanobis_distance_local(q[[j]], solvers, t[[j]])[0]
            for j, i in enumerate(which)
        ]
    )
    np.testing.assert_array_equal(got, want)
    assert (got == 0).any() and (got > 0).any()


def test_rotation_groups():
    """Boxes group by rotation key in order of first appearance; balls get −1."""
    ids, reps = rotation_groups([b"a", None, b"b", b"a", None, b"b", b"c"])
    np.testing.assert_array_equal(ids, [0, -1, 1, 0, -1, 1, 2])
    assert reps == [0, 2, 6]
    ids, reps = rotation_groups([])
    assert ids.size == 0 and reps == []
