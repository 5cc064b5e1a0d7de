"""The built-in ``plaza`` scenario: a planar robot across an open plaza among 20 pedestrians
(10 of them tracked) and benches, whose far pedestrians are culled by reach (docs/method.md
§9, "Culling by reach").

Oracle: the robot's distance to every pedestrian from the logged positions and the
pedestrian's analytic true motion (centre + velocity t), minus both radii.
"""

import numpy as np
import pytest

from lqgobs_drake import load_scenario
from lqgobs_drake.simulate import run_scenario


@pytest.fixture(scope="module")
def plaza():
    return load_scenario("plaza")


def test_plaza_is_a_crowd_of_twenty_with_ten_tracked(plaza):
    assert len(plaza.moving) == 20
    assert sum(not spec.known for spec in plaza.moving) == 10
    assert len(plaza.obstacles) == 6  # the benches


@pytest.mark.slow
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_plaza_runs_without_collision(plaza, seed):
    """6 s: both crossing pedestrians reach the robot's line (t = 2 s and 5 s). The robot
    keeps clear of every pedestrian's true disc, and the known crosser comes within 2 m of it:
    it is in the way (the robot, within its speed limit, waits for it at 1.6 m in seeds 1-2);
    a run that never met it would not test the avoidance."""
    result = run_scenario(plaza.with_overrides(duration=6.0), seed=seed)
    assert not result.summary["collided"]
    times = np.asarray(result.times)
    positions = np.asarray(result.positions)[:, :2]
    gaps = []
    for spec in plaza.moving:
        centres = spec.shape.center[None, :] + times[:, None] * spec.velocity[None, :]
        dist = np.linalg.norm(positions - centres, axis=1)
        gaps.append(dist.min() - spec.shape.radius - plaza.robot_radius)
    assert min(gaps) > 0.0
    assert gaps[0] < 2.0


def test_plaza_cycles_give_the_unculled_answers(plaza):
    """On recorded cycles of plaza (the tracked pedestrians as the selector's filters see
    them), the culled world answers as the world with culling off, and culls most of the 20
    pedestrians once the tracks have settled (after 0.5 s)."""
    from lqgobs_drake import LQGObstacle
    from lqgobs_drake.analysis.bench import record_cycles
    from lqgobs_drake.core.moving.moving import extend_estimate
    from lqgobs_drake.core.moving.moving_world import moving_world
    from lqgobs_drake.core.selection.policy import SelectionPolicy
    from lqgobs_drake.core.selection.selection import GuidingPath

    calls = record_cycles(plaza.with_overrides(duration=2.5), seed=0)
    path = GuidingPath(plaza.path, plaza.candidate_spacing)
    robot = plaza.robot_model()
    policy = SelectionPolicy(robot, path, p=plaza.p, bound=plaza.bound)
    culled_counts = []
    for x_hat, _, world, cov in calls[::6]:
        _, obstacle, static = policy.obstacles_at(x_hat, world, cov)
        off = LQGObstacle(
            static.robot, static.workspace_obstacles, p=static.p, bound=static.bound,
            tables=static.tables, culling=False, between_samples=static.between_samples,
        )  # fmt: skip
        reference = moving_world(off, world.moving, now=world.time, p=policy.collision_p)
        x_lin = robot.linear_coordinates(x_hat)
        cands = path.candidates[policy.offered(robot.configuration(x_hat))]
        np.testing.assert_array_equal(
            obstacle.contains(x_lin, cands), reference.contains(x_lin, cands)
        )
        assert obstacle.furthest_free(x_lin, cands) == reference.furthest_free(x_lin, cands)
        if world.time > 0.5:
            near = obstacle.pending.near(extend_estimate(x_lin), cands)
            culled_counts.append(len(world.moving) - near.size)
    assert culled_counts and min(culled_counts) >= 15
