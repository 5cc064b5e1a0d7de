"""A robot's track of a moving obstacle (``systems.tracker``): noisy positions read through the
SceneGraph, a constant-velocity Kalman filter, and the uncertain obstacle the selector
predicts from it. The oracle is the obstacle's true motion, posed by ``ObstaclePoseSource``."""

import numpy as np
import pytest
from pydrake.common import RandomGenerator
from pydrake.geometry import SceneGraph
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from scipy.stats import chi2

from lqgobs_drake.core.geometry.shapes import Disc
from lqgobs_drake.core.moving.tracking import ConstantVelocityFilter
from lqgobs_drake.errors import LQGObsError
from lqgobs_drake.scene import register_moving_obstacles
from lqgobs_drake.systems.obstacle_poses import ObstaclePoseSource, constant_velocity
from lqgobs_drake.systems.tracker import (
    add_obstacle_tracker,
    track_obstacle,
    track_size,
    track_vector,
)

DISC = Disc([1.0, -2.0], 0.3)
VELOCITY = np.array([0.4, 1.4])
SIGMA, SPEED_STD, Q, PERIOD = 0.05, 1.0, 0.01, 0.1


def _tracking_diagram(q=Q):
    builder = DiagramBuilder()
    sg = builder.AddNamedSystem("scene_graph", SceneGraph())
    source, frames, (gid,) = register_moving_obstacles(sg, [DISC], 2)
    poses = builder.AddNamedSystem(
        "obstacle_poses", ObstaclePoseSource(frames, [constant_velocity(DISC.center, VELOCITY)])
    )
    builder.Connect(poses.GetOutputPort("geometry_pose"), sg.get_source_pose_port(source))
    first = ConstantVelocityFilter.from_measurement(
        DISC.center, sigma=SIGMA, q=q, speed_std=SPEED_STD
    )
    tracker = add_obstacle_tracker(
        builder, sg, gid, 2, first=first, period=PERIOD, name="walker_track"
    )
    return builder.Build(), tracker


def test_ports_and_the_track_layout():
    diagram, tracker = _tracking_diagram()
    names = {s.get_name() for s in diagram.GetSystems()}
    assert {"walker_track", "walker_track_noise", "walker_track_noise_scaling"} <= names
    assert tracker.GetOutputPort("track").size() == track_size(2) == 21
    assert tracker.GetInputPort("noise").size() == 2


def _nees_sum(q: float, seeds: int = 40) -> float:
    """Σ over seeded runs of eᵀ P⁻¹ e after 3 s (30 updates), e the track's error against the
    true (position, velocity)."""
    diagram, tracker = _tracking_diagram(q)
    total = 0.0
    for seed in range(seeds):
        sim = Simulator(diagram)
        ctx = sim.get_mutable_context()
        diagram.SetRandomContext(ctx, RandomGenerator(seed))
        sim.AdvanceTo(3.0 + 1e-9)
        vec = tracker.GetOutputPort("track").Eval(tracker.GetMyContextFromRoot(ctx))
        t, mean, P = vec[0], vec[1:5], vec[5:].reshape(4, 4)
        assert t == pytest.approx(3.0, abs=1e-9)
        e = mean - np.r_[DISC.center + t * VELOCITY, VELOCITY]
        total += float(e @ np.linalg.solve(P, e))
    return total


def test_the_track_is_consistent_with_the_true_motion_over_seeds():
    """NEES oracle: with the filter's model exact (the walker does not accelerate, q = 0) the
    normalised error is χ²_4 per run, so over 40 seeded runs the sum lies in the two-sided
    99 % band of χ²_160 (a stale or repeated noise sample, a wrong gain or covariance falls
    outside). With q > 0 and no acceleration the track is conservative: below the band."""
    lo, hi = chi2.ppf([0.005, 0.995], 4 * 40)
    assert lo < _nees_sum(0.0) < hi
    assert _nees_sum(Q) < lo


def test_the_selector_predicts_the_track_forward_to_now():
    belief = ConstantVelocityFilter(np.r_[2.0, 1.0, 0.5, -0.5], np.eye(4) * 0.01, Q, SIGMA, 4.0)
    moving = track_obstacle(track_vector(belief), DISC, q=Q, sigma=SIGMA, now=4.2)
    # Closed form: the mean moves 0.2 s at its velocity, the covariance grows by the CV model.
    np.testing.assert_allclose(moving.shape.center, [2.1, 0.9], rtol=0, atol=1e-12)
    np.testing.assert_allclose(moving.velocity, [0.5, -0.5], rtol=0, atol=1e-12)
    assert moving.epoch == pytest.approx(4.2) and moving.uncertain
    expected = belief.predict(0.2).covariance
    np.testing.assert_allclose(moving.covariance, expected, rtol=1e-12, atol=0)
    with pytest.raises(LQGObsError, match="before it"):
        track_obstacle(track_vector(belief), DISC, q=Q, sigma=SIGMA, now=3.0)
    with pytest.raises(LQGObsError, match="entries"):
        track_obstacle(np.zeros(5), DISC, q=Q, sigma=SIGMA, now=4.2)
