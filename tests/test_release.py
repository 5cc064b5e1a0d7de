"""A process that simulates many runs (a sweep worker, a notebook) does not keep each run's
caches: pydrake 1.51 never frees a diagram holding Python systems, so ``run_scenario`` empties
the memoised LQG-Obstacles of every run it ends (``simulate.release_caches``), unless the runs
share them on purpose (``core.policy.PolicyMemo``)."""

from __future__ import annotations

import gc

import numpy as np
import pytest

from lqgobs_drake import LQGObsError, load_scenario
from lqgobs_drake.analysis.sweep import TIMING_COLUMNS
from lqgobs_drake.core.policy import PolicyMemo, SelectionPolicy
from lqgobs_drake.diagram import build_diagram
from lqgobs_drake.peers.mpc import ModelPredictiveController
from lqgobs_drake.simulate import release_caches, run_scenario


def _alive(kind):
    gc.collect()
    return [o for o in gc.get_objects() if isinstance(o, kind)]


def test_the_cause_python_systems_outlive_their_diagram():
    """The leak this guards against, so that the test below is not vacuous: a built diagram
    whose selector holds a policy stays alive after every reference to it is dropped."""
    before = len(_alive(SelectionPolicy))
    build_diagram(load_scenario("disc"))
    assert len(_alive(SelectionPolicy)) == before + 1


def test_runs_leave_no_memoised_obstacles_behind():
    scenario = load_scenario("3-window").with_overrides(duration=0.5)
    robot = scenario.robot_model()
    earlier = {id(p) for p in _alive(SelectionPolicy)}
    for seed in range(2):
        run_scenario(scenario, seed=seed, robot=robot)
    policies = [p for p in _alive(SelectionPolicy) if id(p) not in earlier]
    assert len(policies) == 2  # both runs' policies are still alive (the pydrake leak) ...
    # ... but empty: the quadrotor's per-cell LQG-Obstacles (~0.2 GB a run) are gone.
    assert all(len(p.memo.obstacles) == 0 and len(p.memo.worlds) == 0 for p in policies)


def test_release_caches_reaches_the_mpc_peer_and_answers_are_unchanged():
    scenario = load_scenario("disc").with_overrides(duration=1.0)
    earlier = {id(c) for c in _alive(ModelPredictiveController)}
    first = run_scenario(scenario, seed=5, method="cc-mpc")
    controllers = [c for c in _alive(ModelPredictiveController) if id(c) not in earlier]
    assert len(controllers) == 1 and len(controllers[0]._models) == 0
    # A second run of the same seed after the release is bit-identical.
    again = run_scenario(scenario, seed=5, method="cc-mpc")
    np.testing.assert_array_equal(first.states, again.states)
    # Counting: one selector-like system per robot loop of a built diagram.
    diagram, _ = build_diagram(scenario)
    assert release_caches(diagram) == 1


def test_a_shared_memo_gives_the_same_runs_and_builds_no_obstacle_twice():
    """Runs of one scenario and robot model may share the selector's memo (a sweep does): the
    second run finds every loop cell's LQG-Obstacle the first one built, and its trajectory is
    bit for bit that of a run with fresh caches. Another model or scenario is refused."""
    scenario = load_scenario("3-window").with_overrides(duration=0.5)
    robot = scenario.robot_model()
    memo = PolicyMemo()
    run_scenario(scenario, seed=3, robot=robot, memo=memo)
    built = len(memo.obstacles)
    assert built == len(robot.cached_keys()) > 100  # one per cell warmed along the path
    again = run_scenario(scenario, seed=4, robot=robot, memo=memo)
    assert len(memo.obstacles) == built
    fresh = run_scenario(scenario, seed=4, robot=scenario.robot_model())
    np.testing.assert_array_equal(again.states, fresh.states)
    np.testing.assert_array_equal(again.targets, fresh.targets)
    timing = set(TIMING_COLUMNS)  # wall-clock measurements, not outcomes
    assert {k: v for k, v in again.summary.items() if k not in timing} == {
        k: v for k, v in fresh.summary.items() if k not in timing
    }
    with pytest.raises(LQGObsError, match="PolicyMemo"):
        run_scenario(scenario, seed=0, robot=scenario.robot_model(), memo=memo)
    with pytest.raises(LQGObsError, match="PolicyMemo"):
        run_scenario(scenario.with_overrides(p=0.01), seed=0, robot=robot, memo=memo)
