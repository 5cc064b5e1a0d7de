"""What a finished run leaves behind in its process.

pydrake 1.51 never frees a diagram that holds Python systems, so ``run_scenario`` releases
what it can when a run ends (``simulate.release_caches``): the systems' caches, the
simulator's monitor and the SceneGraph's geometry, whose collision filter grows with the
square of the number of proximity obstacles. These tests check what is released; the resident
memory that saves depends on the machine and is a benchmark (``analysis.memory``).
"""

from __future__ import annotations

import numpy as np

from lqgobs_drake import load_scenario, simulate
from lqgobs_drake.analysis.bench import brute_force_cycles, reachable_primitives
from lqgobs_drake.core.geometry.shapes import Box
from lqgobs_drake.core.selection.policy import SelectionPolicy, World
from lqgobs_drake.core.selection.selection import GuidingPath
from lqgobs_drake.diagram import build_diagram
from lqgobs_drake.simulate import release_caches


def test_release_empties_the_scene_graph_and_the_caches():
    scenario = load_scenario("disc")
    diagram, setup = build_diagram(scenario, warm=False)
    inspector = setup.scene_graph.model_inspector()
    assert inspector.num_geometries() == 2  # the disc and the robot
    assert release_caches(diagram) == 1  # the selector holds the only caches
    assert inspector.num_geometries() == 0


def test_a_run_releases_the_diagram_it_built(monkeypatch):
    """``run_scenario`` ends by releasing its diagram: the SceneGraph holds no geometry and
    the selector no memoised LQG-Obstacle, though pydrake keeps the diagram itself alive. (The
    resident memory this saves is a measurement: ``analysis.memory.released_run_memory``.)"""
    built, held = [], []

    def build_and_keep(*args, **kwargs):
        built.append(build_diagram(*args, **kwargs))
        return built[-1]

    def count_then_release(diagram):  # also called on the plant's sub-diagram
        if diagram.HasSubsystemNamed("selector"):
            held.append(len(diagram.GetSubsystemByName("selector").policy.memo.obstacles))
        return release_caches(diagram)

    monkeypatch.setattr(simulate, "build_diagram", build_and_keep)
    monkeypatch.setattr(simulate, "release_caches", count_then_release)
    scenario = load_scenario("l-corridor").with_overrides(duration=0.3)
    result = simulate.run_scenario(scenario, seed=1)
    assert result.summary["cycles"] > 0
    ((diagram, setup),) = built
    assert held[0] > 0  # the run did memoise LQG-Obstacles, and the release emptied them:
    assert setup.scene_graph.model_inspector().num_geometries() == 0
    policy = diagram.GetSubsystemByName("selector").policy
    assert len(policy.memo.obstacles) == 0 and len(policy.memo.worlds) == 0
    # The control: a diagram built the same way and not run holds the corridor's walls and
    # the robot.
    _, fresh = build_diagram(scenario, warm=False)
    assert fresh.scene_graph.model_inspector().num_geometries() == len(scenario.obstacles) + 1


def _far_boxes(rng, count):
    """``count`` randomly rotated 0.3 m boxes 40-80 m from the L-corridor."""
    angle = rng.uniform(0.0, 2.0 * np.pi, count)
    dist = rng.uniform(40.0, 80.0, count)
    centers = np.column_stack([np.cos(angle), np.sin(angle)]) * dist[:, None] + [4.0, 4.0]
    yaws = rng.uniform(-3.0, 3.0, count)
    return [Box(c, [0.3, 0.2], yaw=y) for c, y in zip(centers, yaws, strict=True)]


def test_the_brute_force_holds_only_the_primitives_its_ellipsoids_reach(rng):
    # Drake's collision filter keeps a record per pair of a SceneGraph's geometries, so the
    # brute force of bench must not hold the far boxes: its scenes hold at most the corridor's
    # six walls and one ellipsoid per tabulated time. Oracle for its answers: the vectorised
    # grid test over the whole world, which must choose the same candidate on every cycle.
    base = load_scenario("l-corridor")
    scenario = base.with_overrides(obstacles=tuple(base.obstacles) + tuple(_far_boxes(rng, 500)))
    robot = scenario.robot_model()
    path = GuidingPath(scenario.path, scenario.candidate_spacing)
    robot.warm_along(path.points)
    policy = SelectionPolicy(robot, path, p=scenario.p, bound=scenario.bound)
    world = World(tuple(scenario.obstacles))
    calls = []
    for q in ([0.0, 0.0], [4.0, 0.3], [7.5, 1.0], [8.2, 5.0]):
        x_hat = robot.initial_state(np.array(q), np.zeros(2))
        calls.append((x_hat, np.array(q), world, None))
    cycles = brute_force_cycles(policy, calls)
    assert len(cycles) == len(calls)
    for brute, grid, x_lin, _, cands in cycles:
        held = brute.scene_graph.model_inspector().num_geometries()
        assert held <= len(base.obstacles) + grid.tables.num_times
        assert len(grid.obstacles) == len(scenario.obstacles)
        assert brute.furthest_free(x_lin, cands) == grid.furthest_free(x_lin, cands)
    near = reachable_primitives(cycles[0][1], cycles[0][2], cycles[0][4])
    assert 0 < near.size <= len(base.obstacles)
    assert near.max() < len(base.obstacles)  # the walls come first; no far box is reachable
