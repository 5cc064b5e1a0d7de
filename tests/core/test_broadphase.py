"""The broad phase against brute force: the same primitives, whatever the block structure."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from lqgobs_drake.core.geometry.broadphase import BroadPhase, box_distance, primitive_bounds
from lqgobs_drake.core.geometry.shapes import Box, Disc, Sphere
from lqgobs_drake.errors import LQGObsError


def _random_boxes(rng, count, dim):
    """AABBs of mixed sizes, a few of them huge (a floor, a long wall) and a few degenerate."""
    centers = rng.uniform(-50, 50, size=(count, dim))
    half = rng.uniform(0.05, 2.0, size=(count, dim))
    half[: count // 100] *= 30.0
    half[-3:] = 0.0  # points
    return centers - half, centers + half


def _brute_force(lo, hi, qlo, qhi, reach):
    gap = np.zeros(lo.shape[0])
    for a in range(lo.shape[1]):
        g = np.maximum(np.maximum(lo[:, a] - qhi[a], qlo[a] - hi[:, a]), 0.0)
        gap += g * g
    return np.flatnonzero(np.sqrt(gap) <= reach)


@pytest.mark.parametrize("dim", [2, 3])
def test_query_equals_brute_force(dim, rng):
    lo, hi = _random_boxes(rng, 3000, dim)
    trees = [BroadPhase(lo, hi), BroadPhase(lo, hi, block_size=1), BroadPhase(lo, hi, block_size=7)]
    hits = 0
    for q in range(300):
        c = rng.uniform(-60, 60, dim)
        half = rng.uniform(0, 6, dim) if q % 5 else np.zeros(dim)  # some queries are points
        reach = 0.0 if q % 7 == 0 else rng.uniform(0, 5)
        expected = _brute_force(lo, hi, c - half, c + half, reach)
        hits += expected.size
        for tree in trees:
            got = tree.query(c - half, c + half, reach)
            # Exact equality: both evaluate the same IEEE expression per box.
            np.testing.assert_array_equal(got, expected)
    assert hits > 300  # the queries do find boxes


def test_query_of_a_box_touching_at_zero_reach():
    tree = BroadPhase([[0.0, 0.0], [3.0, 0.0]], [[1.0, 1.0], [4.0, 1.0]])
    assert tree.query(np.array([1.0, 0.5]), np.array([2.0, 0.5]), 0.0).tolist() == [0]
    assert tree.query(np.array([1.5, 0.5]), np.array([2.0, 0.5]), 0.5).tolist() == [0]
    assert tree.query(np.array([1.5, 0.5]), np.array([2.0, 0.5]), 1.0).tolist() == [0, 1]
    assert tree.query(np.array([10.0, 10.0]), np.array([11.0, 11.0]), 1.0).size == 0


def test_box_distance_is_euclidean():
    lo, hi = np.array([[0.0, 0.0]]), np.array([[1.0, 1.0]])
    np.testing.assert_allclose(box_distance(lo, hi, np.array([4.0, 5.0]), np.array([6.0, 6.0])), 5)
    assert box_distance(lo, hi, np.array([0.5, 0.5]), np.array([3.0, 3.0]))[0] == 0.0


@pytest.mark.parametrize("dim", [2, 3])
def test_primitive_bounds_are_tight_boxes_around_primitives(dim, rng):
    prims = []
    for _ in range(40):
        c = rng.uniform(-5, 5, dim)
        if dim == 2:
            prims += [
                Disc(c, rng.uniform(0.1, 1)),
                Box(c, rng.uniform(0.1, 2, 2), yaw=rng.uniform(0, 7)),
            ]
        else:
            rot = Rotation.random(random_state=int(rng.integers(1 << 30))).as_matrix()
            prims += [Sphere(c, rng.uniform(0.1, 1)), Box(c, rng.uniform(0.1, 2, 3), rotation=rot)]
    lo, hi = primitive_bounds(prims)
    for i, prim in enumerate(prims):
        # A box's vertices (per_side=2) and a ball's extreme points attain the bounds.
        pts = prim.surface_points(2) if isinstance(prim, Box) else prim.surface_points(4000)
        if not isinstance(prim, Box):
            pts = np.vstack(
                [
                    pts,
                    prim.center + prim.radius * np.eye(dim),
                    prim.center - prim.radius * np.eye(dim),
                ]
            )
        # 1e-12 m: round-off of the rotation on coordinates of a few metres.
        assert np.all(pts >= lo[i] - 1e-12) and np.all(pts <= hi[i] + 1e-12)
        np.testing.assert_allclose(pts.min(axis=0), lo[i], atol=1e-12)
        np.testing.assert_allclose(pts.max(axis=0), hi[i], atol=1e-12)


def test_empty_and_invalid_inputs():
    tree = BroadPhase.from_primitives([], 3)
    assert len(tree) == 0 and tree.query(np.zeros(3), np.ones(3), 10.0).size == 0
    single = BroadPhase.from_primitives([Disc((1.0, 2.0), 0.5)], 2)
    assert single.query(np.zeros(2), np.zeros(2), 2.0).tolist() == [0]
    with pytest.raises(LQGObsError, match="lo <= hi"):
        BroadPhase([[1.0, 0.0]], [[0.0, 1.0]])
    with pytest.raises(LQGObsError, match=r"\(P, d\)"):
        BroadPhase(np.zeros((2, 2)), np.zeros((3, 2)))
    with pytest.raises(LQGObsError, match="shape"):
        single.query(np.zeros(3), np.zeros(3), 1.0)
    with pytest.raises(LQGObsError, match="needs dim"):
        primitive_bounds([])
