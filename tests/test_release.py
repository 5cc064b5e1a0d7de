"""A process that simulates many runs (a sweep worker, a notebook) does not keep each run's
caches: pydrake 1.51 never frees a diagram holding Python systems, so ``run_scenario`` empties
the memoised LQG-Obstacles of every run it ends (``simulate.release_caches``)."""

from __future__ import annotations

import gc

import numpy as np

from lqgobs_drake import load_scenario
from lqgobs_drake.core.policy import SelectionPolicy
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
    assert all(len(p._memo) == 0 and len(p._worlds) == 0 for p in policies)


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
