"""The planar Drake diagram: structure, pointwise math of its systems, behaviour."""

import numpy as np
import pytest
from pydrake.autodiffutils import AutoDiffXd
from pydrake.common import RandomGenerator
from pydrake.systems.analysis import Simulator
from pydrake.systems.primitives import Linearize

from lqgobs_drake import load_scenario
from lqgobs_drake.core.selection.policy import PolicyMemo
from lqgobs_drake.diagram import build_diagram
from lqgobs_drake.robots.planar import DoubleIntegratorPlant, DoubleIntegratorPlant_
from lqgobs_drake.scene import obstacles_from_scene_graph
from lqgobs_drake.simulate import run_scenario
from lqgobs_drake.systems.controller import LQGController
from lqgobs_drake.systems.estimators import SteadyStateKalmanFilterSystem
from lqgobs_drake.systems.ground_truth import ClearanceMonitor


@pytest.fixture(scope="module")
def corridor():
    return load_scenario("l-corridor")


@pytest.fixture(scope="module")
def built(corridor):
    return build_diagram(corridor)


def test_diagram_structure(built, corridor):
    diagram, setup = built
    assert diagram.get_name() == "lqgobs_l-corridor"
    names = {s.get_name() for s in diagram.GetSystems()}
    for name in (
        "scene_graph",
        "plant",
        "motion_noise",
        "measurement_noise",
        "sensors",
        "estimator",
        "selector",
        "controller",
        "robot_pose",
        "clearance",
        "state_log",
        "x_hat_log",
        "target_log",
        "status_log",
        "clearance_log",
    ):
        assert name in names
    sizes = {"state": 4, "x_hat": 4, "target": 2, "status": 6, "clearance": 1}
    for port, size in sizes.items():
        assert diagram.GetOutputPort(port).size() == size
    plant = diagram.GetSubsystemByName("plant")
    assert plant.GetInputPort("u").size() == 2 and plant.GetInputPort("motion_noise").size() == 4
    selector = diagram.GetSubsystemByName("selector")
    ctx = selector.CreateDefaultContext()
    assert ctx.num_discrete_state_groups() == 2 and ctx.num_continuous_states() == 0
    assert (
        diagram.GetSubsystemByName("estimator").CreateDefaultContext().num_continuous_states() == 4
    )
    # The selector's obstacles are the SceneGraph's, grown by the robot radius.
    from_scene = obstacles_from_scene_graph(setup.scene_graph, 2)
    assert len(from_scene) == len(corridor.obstacles) == len(setup.obstacle.obstacles)
    for a, b in zip(from_scene, corridor.obstacles, strict=True):
        np.testing.assert_allclose(a.center, b.center)
        np.testing.assert_allclose(a.size, b.size)


def test_plant_converts_to_autodiff_and_linearises():
    plant = DoubleIntegratorPlant()
    assert isinstance(plant.ToAutoDiffXd(), DoubleIntegratorPlant_[AutoDiffXd])
    ctx = plant.CreateDefaultContext()
    plant.GetInputPort("u").FixValue(ctx, np.zeros(2))
    plant.GetInputPort("motion_noise").FixValue(ctx, np.zeros(4))
    lin = Linearize(
        plant,
        ctx,
        input_port_index=plant.GetInputPort("u").get_index(),
        output_port_index=plant.GetOutputPort("state").get_index(),
    )
    I2, Z = np.eye(2), np.zeros((2, 2))
    np.testing.assert_array_equal(lin.A(), np.block([[Z, I2], [Z, Z]]))
    np.testing.assert_array_equal(lin.B(), np.vstack([Z, I2]))


def test_controller_and_filter_pointwise():
    L = np.array([[1.0, 0, np.sqrt(2), 0], [0, 1.0, 0, np.sqrt(2)]])
    ctrl = LQGController(L, np.eye(2))
    ctx = ctrl.CreateDefaultContext()
    x_hat, c = np.array([0.5, -1.0, 0.2, 0.3]), np.array([2.0, 1.0])
    ctrl.GetInputPort("x_hat").FixValue(ctx, x_hat)
    ctrl.GetInputPort("target").FixValue(ctx, c)
    np.testing.assert_allclose(ctrl.GetOutputPort("u").Eval(ctx), -L @ x_hat + c)

    A = np.block([[np.zeros((2, 2)), np.eye(2)], [np.zeros((2, 4))]])
    B = np.vstack([np.zeros((2, 2)), np.eye(2)])
    H = np.hstack([np.eye(2), np.zeros((2, 2))])
    K = np.vstack([np.sqrt(3) * np.eye(2), np.eye(2)])
    kf = SteadyStateKalmanFilterSystem(A, B, H, K, x_hat)
    ctx = kf.CreateDefaultContext()
    z, u = np.array([0.7, -0.9]), np.array([0.1, 0.2])
    kf.GetInputPort("z").FixValue(ctx, z)
    kf.GetInputPort("u").FixValue(ctx, u)
    deriv = kf.EvalTimeDerivatives(ctx).CopyToVector()
    np.testing.assert_allclose(deriv, A @ x_hat + B @ u + K @ (z - H @ x_hat))
    np.testing.assert_allclose(kf.GetOutputPort("x_hat").Eval(ctx), x_hat)


def test_clearance_is_drakes_signed_distance(built):
    diagram, setup = built
    ctx = diagram.CreateDefaultContext()
    plant = diagram.GetSubsystemByName("plant")
    clearance = diagram.GetSubsystemByName("clearance")
    assert isinstance(clearance, ClearanceMonitor)
    plant_ctx = plant.GetMyMutableContextFromRoot(ctx)
    # Robot of radius 0.1 at y = 0.9: the north wall's face is at y = 1.2 → 0.2 m.
    plant_ctx.SetContinuousState([3.0, 0.9, 0.0, 0.0])
    assert diagram.GetOutputPort("clearance").Eval(ctx)[0] == pytest.approx(0.2, abs=1e-9)
    plant_ctx.SetContinuousState([3.0, 1.25, 0.0, 0.0])  # 0.15 m into the wall
    assert diagram.GetOutputPort("clearance").Eval(ctx)[0] == pytest.approx(-0.15, abs=1e-9)


def test_selector_picks_furthest_free_candidate(built):
    diagram, setup = built
    selector = diagram.GetSubsystemByName("selector")
    root = diagram.CreateDefaultContext()
    x_hat = np.array([0.0, 0.0, 0.0, 0.0])
    estimator = diagram.GetSubsystemByName("estimator")
    estimator.GetMyMutableContextFromRoot(root).SetContinuousState(x_hat)
    # The selector reads the estimate and the obstacles (the SceneGraph's query port).
    ctx = selector.GetMyContextFromRoot(root)
    state = selector.EvalUniquePeriodicDiscreteUpdate(ctx)
    target = state.get_vector(0).CopyToVector()
    status = state.get_vector(1).CopyToVector()
    # the selector refuses a candidate inside the LQG-Obstacle or its limits' region
    inside = setup.policy.contains(x_hat, setup.path.candidates, setup.world)
    expected = np.flatnonzero(~inside)[-1]
    collision_only = np.flatnonzero(~setup.obstacle.contains(x_hat, setup.path.candidates))[-1]
    assert expected <= collision_only
    assert status[1] == expected and status[0] == 0 and status[3] == 1
    np.testing.assert_allclose(target, setup.path.candidates[expected])
    assert 0 < expected < setup.path.candidates.shape[0] - 1  # not the goal, round the corner


def _run_once(diagram, seed, t_end=2.0):
    sim = Simulator(diagram)
    ctx = sim.get_mutable_context()
    diagram.SetRandomContext(ctx, RandomGenerator(seed))
    sim.AdvanceTo(t_end)
    return diagram.GetOutputPort("state").Eval(ctx).copy()


def test_same_seed_same_run_different_seeds_differ(built):
    diagram, _ = built
    a, b, c = _run_once(diagram, 5), _run_once(diagram, 5), _run_once(diagram, 6)
    np.testing.assert_array_equal(a, b)
    assert np.linalg.norm(a - c) > 1e-3


def test_noise_free_run_is_deterministic_and_reaches_goal(corridor):
    r1 = run_scenario(corridor, seed=1, simulated_noise_scale=0.0)
    r2 = run_scenario(corridor, seed=2, simulated_noise_scale=0.0)
    np.testing.assert_allclose(r1.states, r2.states)
    assert r1.summary["reached_goal"] and not r1.summary["collided"]


def test_l_corridor_reaches_goal_without_collision_for_5_seeds(corridor):
    # One robot model and selector memo for the runs, as a sweep shares them. Five seeds; the
    # rates over 1,000 seeds come from the recorded sweep (tests/test_sweep_results.py).
    robot, memo = corridor.robot_model(), PolicyMemo()
    results = [
        run_scenario(corridor, seed=seed, robot=robot, memo=memo).summary for seed in range(5)
    ]
    failures = [
        (s["seed"], s["reached_goal"], s["min_clearance_m"])
        for s in results
        if not s["reached_goal"] or s["collided"]
    ]
    assert not failures
    # The summaries are also self-consistent.
    for s in results:
        assert s["cycles"] >= 30 * s["time_to_goal_s"] - 1
        assert s["min_clearance_m"] > 0 and s["selector_ms_median"] > 0


def test_estimator_is_consistent_nees(built):
    """x − x̂ of the simulated robot against the filter's P: NEES inside its χ² band.

    20 seeds × 6 instants (1 s apart, after x(0) ~ N(x̂(0), P)) give 120 samples of a χ²₄
    variable, whose mean has standard deviation √(8/120) = 0.26 if independent; the instants
    of one run are correlated (filter poles at −0.87 s⁻¹), so the band is widened to ±1.0.
    """
    diagram, setup = built
    P = setup.robot.closed_loop.P
    P_inv = np.linalg.inv(P)
    sim = Simulator(diagram)
    ctx = sim.get_mutable_context()
    plant = diagram.GetSubsystemByName("plant")
    nees = []
    for seed in range(20):
        ctx.SetTime(0.0)
        diagram.SetDefaultContext(ctx)
        diagram.SetRandomContext(ctx, RandomGenerator(seed))
        plant_ctx = plant.GetMyMutableContextFromRoot(ctx)
        x0 = plant_ctx.get_continuous_state_vector().CopyToVector()
        offset = np.linalg.cholesky(P) @ np.random.default_rng(seed).standard_normal(4)
        plant_ctx.SetContinuousState(x0 + offset)
        sim.Initialize()
        for t in range(1, 7):
            sim.AdvanceTo(float(t))
            err = diagram.GetOutputPort("state").Eval(ctx) - diagram.GetOutputPort("x_hat").Eval(
                ctx
            )
            nees.append(err @ P_inv @ err)
    assert 3.0 < np.mean(nees) < 5.0, np.mean(nees)


def test_a_prefix_names_every_robot_subsystem_and_port(corridor):
    # Several robots share one diagram by name prefixes; the SceneGraph is shared.
    diagram, setup = build_diagram(corridor, prefix="a_")
    names = {s.get_name() for s in diagram.GetSystems()}
    robot_parts = ("plant", "sensors", "estimator", "selector", "controller", "clearance")
    assert {f"a_{n}" for n in robot_parts} <= names and "scene_graph" in names
    assert not ({*robot_parts} & names)
    for port in ("state", "x_hat", "target", "status", "clearance"):
        assert diagram.HasOutputPort(f"a_{port}") and not diagram.HasOutputPort(port)
    assert setup.subsystem(diagram, "plant") is diagram.GetSubsystemByName("a_plant")
    # And it runs as the unprefixed diagram does (same seed, same state after 1 s).
    plain, _ = build_diagram(corridor)
    states = []
    for d, port in ((diagram, "a_state"), (plain, "state")):
        sim = Simulator(d)
        d.SetRandomContext(sim.get_mutable_context(), RandomGenerator(5))
        sim.AdvanceTo(1.0)
        states.append(d.GetOutputPort(port).Eval(sim.get_context()).copy())
    np.testing.assert_array_equal(states[0], states[1])
