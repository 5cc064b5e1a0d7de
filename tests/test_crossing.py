"""A known moving obstacle in the Drake diagram (the ``crossing`` built-in: a walker crosses
the L-corridor's east leg through two doorways at 1.4 m/s): the SceneGraph poses it along its
true motion, the selector predicts it, and the ground truth measures the robot against it."""

from __future__ import annotations

import numpy as np
import pytest

from lqgobs_drake import load_scenario
from lqgobs_drake.analysis.sweep import sweep
from lqgobs_drake.diagram import build_diagram
from lqgobs_drake.simulate import run_scenario


@pytest.fixture(scope="module")
def crossing():
    return load_scenario("crossing")


def test_the_walker_is_posed_geometry_and_the_selector_predicts_it(crossing):
    diagram, setup = build_diagram(crossing)
    names = {s.get_name() for s in diagram.GetSystems()}
    assert "moving_obstacle_poses" in names
    (walker,) = crossing.moving
    # The reader leaves the walker out of the static primitives and hands its motion on.
    assert len(setup.world.primitives) == len(crossing.obstacles)
    assert len(setup.world.moving) == 1
    np.testing.assert_array_equal(setup.world.moving[0].velocity, walker.velocity)
    # The ground truth measures the walker too: its geometry is among the monitored ids.
    assert len(setup.obstacle_ids) == len(crossing.obstacles) + 1


def test_clearance_from_the_walker_against_its_true_path(crossing):
    """Oracle: the robot's distance to the walker from the logged positions and the walker's
    analytic motion (centre + velocity t), minus both radii; the ground truth (Drake's signed
    distance through the SceneGraph) is at most that (it is the minimum over every obstacle),
    and equal to it (to 1e-6 m, the query's round-off) wherever the walker is the nearest."""
    result = run_scenario(crossing.with_overrides(duration=6.0), seed=0)
    (walker,) = crossing.moving
    times = np.asarray(result.times)
    positions = np.asarray(result.positions)[:, :2]
    centres = walker.shape.center[None, :] + times[:, None] * walker.velocity[None, :]
    to_walker = (
        np.linalg.norm(positions - centres, axis=1) - walker.shape.radius - crossing.robot_radius
    )
    clearance = np.asarray(result.clearance).ravel()
    assert np.all(clearance <= to_walker + 1e-6)
    # The walker comes within 1.2 m of the robot (it crosses in front of it) and is then
    # the nearest obstacle at some instants: there the two agree.
    assert to_walker.min() < 1.2
    nearest = np.flatnonzero(np.abs(clearance - to_walker) < 1e-6)
    assert nearest.size > 0
    assert to_walker.min() > 0 and result.summary["collided"] is False


def _walker_gap(result, crossing) -> float:
    """The least distance (m) between the robot's logged disc and the walker's true disc."""
    (walker,) = crossing.moving
    times = np.asarray(result.times)
    centres = walker.shape.center[None, :] + times[:, None] * walker.velocity[None, :]
    positions = np.asarray(result.positions)[:, :2]
    gap = np.linalg.norm(positions - centres, axis=1) - walker.shape.radius
    return float(gap.min() - crossing.robot_radius)


def test_without_the_prediction_the_robot_runs_into_the_walker(crossing, monkeypatch):
    """The prediction is what keeps the robot clear: a selector that takes the walker for a
    disc at rest where it starts (the same diagram, the motion handed to the reader replaced by
    a zero velocity) crosses x = 4 m as the walker does. Paired over seeds 0-3: with the
    prediction no run collides; blind, the robot comes nearer the walker in every seed and
    runs into it in most (measured: walker gap -0.31, +0.03, -0.06, -0.17 m blind against
    +0.33, +0.60, +0.83, +0.08 m predicted). Whether a blind run touches depends on where the
    noise has put it as the walker passes, hence "most", not "all"."""
    import lqgobs_drake.diagram as diagram_module
    from lqgobs_drake.core.moving.moving import MovingObstacle

    short = crossing.with_overrides(duration=4.0)
    seeds = range(4)
    seen = [run_scenario(short, seed=s) for s in seeds]
    build = diagram_module._add_moving_obstacles

    def blind(builder, scene_graph, scenario):
        ids, motions = build(builder, scene_graph, scenario)
        still = {g: MovingObstacle(m.shape, velocity=np.zeros(2)) for g, m in motions.items()}
        return ids, still

    monkeypatch.setattr(diagram_module, "_add_moving_obstacles", blind)
    unseen = [run_scenario(short, seed=s) for s in seeds]
    assert all(not r.summary["collided"] and r.summary["min_clearance_m"] > 0 for r in seen)
    for a, b in zip(seen, unseen, strict=True):
        assert _walker_gap(b, crossing) < _walker_gap(a, crossing)
    assert sum(r.summary["collided"] for r in unseen) >= 2


def test_five_seeds_reach_the_goal_without_collision(crossing):
    # Seeds 0-4 (of 1,000 seeds, 4 brief touches and 3 stalls, none among these: the recorded
    # sweep, checked by tests/test_sweep_results.py). Serial: a worker of the suite is one
    # core, and two more processes would crowd it.
    rows = sweep(crossing, seeds=5, progress=False, engine="serial")
    assert len(rows) == 5
    assert not any(r["collided"] for r in rows)
    assert all(r["reached_goal"] for r in rows)
    assert min(r["min_clearance_m"] for r in rows) > 0
