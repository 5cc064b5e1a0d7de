"""The MPC peers (mpc, cc-mpc) against closed forms: the planar double integrator, whose exact
discretisation, noise and Kalman covariance are known by hand (docs/method.md §6a)."""

import math

import numpy as np
import pytest
from pydrake.geometry import SceneGraph
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource, LogVectorOutput

import lqgobs_drake.peers.mpc as mpc_module
from lqgobs_drake import PlanarRobot
from lqgobs_drake.core.geometry.shapes import Box, Disc
from lqgobs_drake.core.selection.policy import World
from lqgobs_drake.errors import LQGObsError
from lqgobs_drake.peers import (
    ModelPredictiveController,
    MpcSettings,
    chance_quantile,
    chance_tightening,
)
from lqgobs_drake.peers.mpc import tangent_half_spaces
from lqgobs_drake.robots.planar import DoubleIntegratorPlant
from lqgobs_drake.scene import ObstacleReader, register_obstacles
from lqgobs_drake.systems.mpc_controller import MPC_STATUS_FIELDS, MpcControllerSystem

DT = 1.0 / 30.0
H = 25
#: Φ⁻¹(0.99), from tables.
Z99 = 2.3263478740408408
PATH = np.array([[0.0, 0.0], [3.0, 0.0]])
#: One disc ahead, 0.15 m beside the path once grown by the robot's 0.1 m.
DISC = Disc([0.6, 0.45], 0.2)
GROWN = Disc([0.6, 0.45], 0.3)
X0 = np.array([0.0, 0.0, 1.0, 0.0])
#: Accuracy of a QP solution (OSQP at 1e-6 tolerances, Clarabel's interior point), m.
QP_TOL = 1e-5


@pytest.fixture(scope="module")
def robot():
    return PlanarRobot(radius=0.1)


def exact_model():
    """Zero-order hold of the 2-D double integrator over DT, by hand: (Ad, Bd, Qd) for the
    default motion noise density 0.01 I₄."""
    I2 = np.eye(2)
    Ad = np.block([[I2, DT * I2], [0 * I2, I2]])
    Bd = np.vstack([0.5 * DT**2 * I2, DT * I2])
    per_axis = 0.01 * np.array([[DT + DT**3 / 3, DT**2 / 2], [DT**2 / 2, DT]])
    return Ad, Bd, np.kron(per_axis, I2)


def position_covariances():
    """Σ_k (H+1, 2, 2): open loop from the Kalman P = 0.01 [[√3 I, I], [I, √3 I]]."""
    Ad, _, Qd = exact_model()
    X = 0.01 * np.kron(np.array([[math.sqrt(3), 1.0], [1.0, math.sqrt(3)]]), np.eye(2))
    out = [X[:2, :2]]
    for _ in range(H):
        X = Ad @ X @ Ad.T + Qd
        out.append(X[:2, :2])
    return np.array(out)


def rollout(x0, inputs):
    """Positions (H+1, 2) of the exact discrete model under ``inputs`` (H, 2)."""
    Ad, Bd, _ = exact_model()
    xs = [np.asarray(x0, float)]
    for u in inputs:
        xs.append(Ad @ xs[-1] + Bd @ u)
    return np.array(xs)[:, :2]


def lq_tracking(x0, ref, S, velocity):
    """The unconstrained optimum by dynamic programming (backward Riccati recursion with the
    affine tracking term): inputs (H, 2) minimising Σ_{k=1}^{H−1} dt |p_k − r_k|² +
    Σ_{k=0}^{H−1} dt |u_k|² + (x_H − x_H^r)ᵀ S (x_H − x_H^r) (Q = R = I), the reference state
    ``x_k^r = (r_k, velocity)`` of a point moving along the path at ``velocity`` (2,) m/s."""
    Ad, Bd, _ = exact_model()
    Qx = np.diag([1.0, 1.0, 0.0, 0.0])
    xr = [np.concatenate([r, velocity]) for r in ref]
    P, q = S.copy(), -S @ xr[H]
    gains = [None] * H
    for k in range(H - 1, -1, -1):
        G = DT * np.eye(2) + Bd.T @ P @ Bd
        K = np.linalg.solve(G, Bd.T @ P @ Ad)
        k_ff = np.linalg.solve(G, Bd.T @ q)
        gains[k] = (K, k_ff)
        Qk = DT * Qx if k > 0 else np.zeros((4, 4))
        P_new = Qk + Ad.T @ P @ Ad - Ad.T @ P @ Bd @ K
        q = -Qk @ xr[k] + Ad.T @ q - Ad.T @ P @ Bd @ k_ff
        P = 0.5 * (P_new + P_new.T)
    x, inputs = np.asarray(x0, float), []
    for K, k_ff in gains:
        u = -K @ x - k_ff
        inputs.append(u)
        x = Ad @ x + Bd @ u
    return np.array(inputs)


# -- the chance constraint's closed form -----------------------------------------------------
def test_tightening_closed_form(rng):
    sigma = np.array([[0.04, 0.01], [0.01, 0.09]])
    n = np.array([0.6, 0.8])
    # nᵀΣn = 0.6²·0.04 + 2·0.6·0.8·0.01 + 0.8²·0.09 = 0.0816 m².
    assert chance_tightening(n, sigma, 0.01) == pytest.approx(Z99 * math.sqrt(0.0816), rel=1e-12)
    # The mass beyond the tightened plane is p: a seeded Monte Carlo, 4 binomial stds.
    tau = chance_tightening(n, sigma, 0.05)
    samples = rng.multivariate_normal(np.zeros(2), sigma, size=200_000)
    frac = np.mean(samples @ n < -tau)
    assert abs(frac - 0.05) < 4 * math.sqrt(0.05 * 0.95 / samples.shape[0])
    assert chance_quantile(0.5) == 0.0 and chance_quantile(0.9) == 0.0  # floored at 0
    assert MpcSettings(chance=False).quantile == 0.0


def test_box_tangent_half_spaces():
    box = Box([1.0, 2.0], [2.0, 1.0], yaw=math.pi / 2)  # world extent x ∈ [0.5, 1.5], y ∈ [1, 3]
    points = np.array([[3.0, 2.0], [2.5, 4.0], [1.0, 2.9], [0.6, 2.0]])
    n, b = tangent_half_spaces(box, points)
    s = math.sqrt(0.5)
    expected_n = np.array([[1.0, 0.0], [s, s], [0.0, 1.0], [-1.0, 0.0]])
    expected_b = np.array([1.5, s * 1.5 + s * 3.0, 3.0, -0.5])
    np.testing.assert_allclose(n, expected_n, atol=1e-12)
    np.testing.assert_allclose(b, expected_b, atol=1e-12)
    # No corner of the box violates any of them.
    corners = np.array([[0.5, 1.0], [1.5, 1.0], [0.5, 3.0], [1.5, 3.0]])
    assert np.all(corners @ n.T - b <= 1e-12)


# -- first cycles on the hand-checked case ----------------------------------------------------
def test_cc_mpc_first_cycle_constraints_active(robot):
    settings = MpcSettings(horizon=H, dt=DT, input_limit=3.0, chance=True, p=0.01)
    step = ModelPredictiveController(robot, PATH, settings)(X0, World((DISC,)))
    assert step.feasible
    assert np.all(np.abs(step.inputs) <= 3.0 + QP_TOL)
    # Reference: 1 m/s along the path from the nearest point, the robot's own position.
    ref = np.stack([np.arange(H + 1) * DT, np.zeros(H + 1)], axis=1)
    np.testing.assert_allclose(step.reference, ref, atol=1e-12)
    # Half-spaces tangent to the grown disc at the reference, tightened by Φ⁻¹(0.99)√(nᵀΣ_k n).
    cons = step.constraints
    np.testing.assert_array_equal(cons.steps, np.arange(1, H + 1))  # all within 1.5 m
    diff = ref[cons.steps] - GROWN.center
    normals = diff / np.linalg.norm(diff, axis=1, keepdims=True)
    sigma = position_covariances()[cons.steps]
    tau = Z99 * np.sqrt(np.einsum("kd,kde,ke->k", normals, sigma, normals))
    np.testing.assert_allclose(cons.normals, normals, atol=1e-12)
    np.testing.assert_allclose(cons.tightening, tau, rtol=1e-9)
    np.testing.assert_allclose(cons.bounds, normals @ GROWN.center + 0.3 + tau, atol=1e-10)
    # The plan, rolled out independently, satisfies them; some sit on the boundary.
    predicted = rollout(X0, step.inputs)
    np.testing.assert_allclose(step.predicted, predicted, atol=1e-12)
    margin = np.einsum("kd,kd->k", normals, predicted[cons.steps] - GROWN.center) - 0.3 - tau
    assert margin.min() >= -QP_TOL
    on_boundary = np.abs(margin) <= QP_TOL
    assert step.active_constraints == np.count_nonzero(on_boundary) >= 1
    # Binding: without the obstacle the plan is different.
    free = ModelPredictiveController(robot, PATH, settings)(X0, World(()))
    assert np.max(np.abs(free.inputs - step.inputs)) > 0.1
    # A half-space at least τ off the disc's tangent keeps the mean τ clear of the disc.
    k = cons.steps[on_boundary]
    assert np.all(GROWN.signed_distance(predicted[k]) >= tau[on_boundary] - QP_TOL)


def test_mpc_first_cycle_is_untightened(robot):
    settings = MpcSettings(horizon=H, dt=DT, input_limit=3.0, chance=False)
    step = ModelPredictiveController(robot, PATH, settings)(X0, World((DISC,)))
    assert step.feasible and np.all(np.abs(step.inputs) <= 3.0 + QP_TOL)
    assert np.all(step.constraints.tightening == 0.0)
    # The path clears the grown disc by 0.15 m: nothing binds, the plan is the LQ optimum.
    assert step.active_constraints == 0
    ref = np.stack([np.arange(H + 1) * DT, np.zeros(H + 1)], axis=1)
    lq = lq_tracking(X0, ref, robot.closed_loop.S, np.array([1.0, 0.0]))
    np.testing.assert_allclose(step.inputs, lq, atol=QP_TOL)


@pytest.mark.parametrize("solver", ["osqp", "clarabel"])
def test_unconstrained_mpc_equals_lq_solution(robot, solver):
    x0 = np.array([0.2, 0.1, 0.5, -0.3])
    settings = MpcSettings(horizon=H, dt=DT, chance=False, solver=solver, v_ref=0.8)
    far = World((Disc([0.5, 5.0], 0.2),))  # 4.7 m off the path: beyond obstacle_radius
    step = ModelPredictiveController(robot, PATH, settings)(x0, far)
    assert step.feasible and len(step.constraints) == 0
    ref = np.stack([0.2 + 0.8 * DT * np.arange(H + 1), np.zeros(H + 1)], axis=1)
    np.testing.assert_allclose(step.reference, ref, atol=1e-12)
    lq = lq_tracking(x0, ref, robot.closed_loop.S, np.array([0.8, 0.0]))
    np.testing.assert_allclose(step.inputs, lq, atol=QP_TOL)
    np.testing.assert_allclose(step.u, lq[0], atol=QP_TOL)
    np.testing.assert_allclose(step.u_plant, step.u)  # planar: ū = 0


def test_reference_velocity_along_the_path_and_zero_at_its_end(robot):
    settings = MpcSettings(horizon=4, dt=0.25, v_ref=2.0)
    path = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 3.0]])  # a corner at 1 m, end at 4 m
    ctrl = ModelPredictiveController(robot, path, settings)
    # From s0 = 0.25 m the points are at 0.25, 0.75, 1.25, 1.75, 2.25 m (and 2.75 m): each
    # step of 0.5 m runs along x, then across the corner (0.25 m of x, 0.25 m of y), then y.
    vel = ctrl.reference_velocity(0.25)
    np.testing.assert_allclose(vel, [[2, 0], [1, 1], [0, 2], [0, 2], [0, 2]], atol=1e-12)
    # From 3.5 m the reference reaches the end (4 m) after one step and stays: 0 after it.
    end = ctrl.reference_velocity(3.5)
    np.testing.assert_allclose(end, [[0, 2], [0, 0], [0, 0], [0, 0], [0, 0]], atol=1e-12)


def test_velocity_maps_solve_the_moving_steady_state():
    """x = X_c y + X_v ẏ, u = U_c y + U_v ẏ solves ẋ = A x + B u with C x = y for y moving at a
    constant velocity: A X_v + B U_v = X_c and C X_v = 0, for the planar robot (closed form:
    the velocity itself) and the quadrotor's hover linearisation (drag needs a tilt)."""
    from lqgobs_drake.peers.mpc import steady_state_maps, velocity_maps
    from lqgobs_drake.robots import QuadrotorRobot

    planar = PlanarRobot(radius=0.1)
    model = planar.cell_at(planar.initial_state(np.zeros(2), np.zeros(2))).closed_loop.model
    Xc, _ = steady_state_maps(model)
    Xv, Uv = velocity_maps(model, Xc)
    np.testing.assert_allclose(Xv, np.vstack([np.zeros((2, 2)), np.eye(2)]), atol=1e-12)
    np.testing.assert_allclose(Uv, 0.0, atol=1e-12)
    quad = QuadrotorRobot()
    model = quad.cell_at(quad.initial_state(np.zeros(3), np.zeros(3))).closed_loop.model
    Xc, Uc = steady_state_maps(model)
    Xv, Uv = velocity_maps(model, Xc)
    A, B, C = (np.asarray(v, float) for v in (model.A, model.B, model.C))
    np.testing.assert_allclose(A @ Xv + B @ Uv, Xc, atol=1e-9)
    np.testing.assert_allclose(C @ Xv, 0.0, atol=1e-12)
    assert np.abs(Uv).max() > 0.05  # climbing against drag takes thrust
    # A model that cannot hold a moving configuration (ẋ = −x + u, y = x, but u fixed at 0 by
    # a zero B): zeros, not a least-squares guess.
    stuck = type("M", (), {"A": -np.eye(1), "B": np.zeros((1, 1)), "C": np.eye(1)})
    Xv, Uv = velocity_maps(stuck, np.eye(1))
    assert not Xv.any() and not Uv.any()


def test_free_space_plan_keeps_up_with_its_reference(robot):
    """Noise-free, no obstacle, 3 s on the exact discrete model from rest: the robot settles at
    the reference's 1 m/s (a plan that asks to stop at its horizon's end would crawl behind
    it: with standstill reference states the speed stays below 0.6 m/s)."""
    settings = MpcSettings(horizon=H, dt=DT, input_limit=3.0, chance=False)
    ctrl = ModelPredictiveController(robot, np.array([[0.0, 0.0], [10.0, 0.0]]), settings)
    Ad, Bd, _ = exact_model()
    x, previous = np.zeros(4), None
    for _ in range(90):
        step = ctrl(x, World(()), previous)
        previous = step.plan
        x = Ad @ x + Bd @ step.u
    # The LQ loop's error to a reference moving at 1 m/s decays; after 3 s the speed is
    # within 2 % of it and the lateral state is untouched.
    assert x[2] == pytest.approx(1.0, abs=0.02)
    assert abs(x[1]) < 1e-9 and abs(x[3]) < 1e-9


def closed_loop_clearance(robot, settings, steps=45):
    """Noise-free closed loop on the exact discrete model: min clearance (m) to the grown
    disc, and whether every cycle was feasible."""
    ctrl = ModelPredictiveController(robot, PATH, settings)
    Ad, Bd, _ = exact_model()
    x, previous, clearance, feasible = X0.copy(), None, [], True
    for _ in range(steps):
        step = ctrl(x, World((DISC,)), previous)
        feasible &= step.feasible
        previous = step.plan
        x = Ad @ x + Bd @ step.u
        clearance.append(float(GROWN.signed_distance(x[:2])))
    return min(clearance), feasible, x


def test_cc_mpc_keeps_larger_clearance_than_mpc(robot):
    base = dict(horizon=H, dt=DT, input_limit=3.0)
    cc, cc_ok, cc_x = closed_loop_clearance(robot, MpcSettings(chance=True, p=0.01, **base))
    plain, ok, x = closed_loop_clearance(robot, MpcSettings(chance=False, **base))
    assert cc_ok and ok
    assert plain >= -QP_TOL  # mpc keeps the mean outside the grown disc
    assert plain == pytest.approx(0.15, abs=1e-3)  # it follows the path, 0.15 m off
    assert cc > plain + 0.1
    assert min(cc_x[0], x[0]) > 0.9  # both got past the grown disc (x ≤ 0.9 m) in 1.5 s


def test_infeasible_cycle_brakes(robot):
    # 2 m/s towards a disc 0.25 m ahead (grown) with 1 m/s²: no input avoids it.
    settings = MpcSettings(horizon=H, dt=DT, input_limit=1.0, chance=False)
    step = ModelPredictiveController(robot, PATH, settings)(
        np.array([0.0, 0.0, 2.0, 0.0]), World((Disc([0.45, 0.0], 0.1),))
    )
    assert not step.feasible
    # Brake: −L x + E C x = −√2 v = (−2.83, 0), scaled into the 1 m/s² limit.
    np.testing.assert_allclose(step.u, [-1.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(step.predicted, rollout([0, 0, 2, 0], np.tile([-1, 0], (H, 1))))


# -- bad input --------------------------------------------------------------------------------
@pytest.mark.parametrize(
    ("kwargs", "named"),
    [
        ({"horizon": 0}, "0"),
        ({"horizon": 2.5}, "2.5"),
        ({"dt": 0.0}, "0.0"),
        ({"p": 0.0}, "0.0"),
        ({"p": 1.5}, "1.5"),
        ({"input_limit": -1.0}, "-1.0"),
        ({"solver": "gurobi"}, "'gurobi'"),
    ],
)
def test_bad_settings_raise_one_line(kwargs, named):
    with pytest.raises(LQGObsError) as err:
        MpcSettings(**kwargs)
    assert "\n" not in str(err.value) and named in str(err.value)


def test_unavailable_solver_raises(monkeypatch):
    class Unavailable:
        def available(self):
            return False

    monkeypatch.setattr(mpc_module, "OsqpSolver", Unavailable)
    with pytest.raises(LQGObsError, match="'osqp' is not available") as err:
        MpcSettings(solver="osqp")
    assert "\n" not in str(err.value)


def test_bad_path_raises(robot):
    with pytest.raises(LQGObsError, match=r"\(w, 2\).*\(2, 3\)"):
        ModelPredictiveController(robot, [[0, 0, 0], [1, 0, 0]])


# -- the Drake system -------------------------------------------------------------------------
def test_mpc_controller_system_drives_planar_plant(robot):
    settings = MpcSettings(horizon=H, dt=DT, input_limit=3.0, chance=True, p=0.01)
    builder = DiagramBuilder()
    scene_graph = builder.AddSystem(SceneGraph())
    ids = register_obstacles(scene_graph, [DISC], 2)
    plant = builder.AddSystem(DoubleIntegratorPlant(dim=2, initial_state=X0))
    noise = builder.AddSystem(ConstantVectorSource(np.zeros(4)))
    ctrl = builder.AddSystem(
        MpcControllerSystem(
            ModelPredictiveController(robot, PATH, settings),
            ObstacleReader(ids, 2),
            num_states=4,
            num_inputs=2,
            period=DT,
        )
    )
    builder.Connect(noise.get_output_port(), plant.GetInputPort("motion_noise"))
    builder.Connect(plant.GetOutputPort("state"), ctrl.GetInputPort("x_hat"))
    builder.Connect(scene_graph.get_query_output_port(), ctrl.GetInputPort("geometry_query"))
    builder.Connect(ctrl.GetOutputPort("u"), plant.GetInputPort("u"))
    u_log = LogVectorOutput(ctrl.GetOutputPort("u"), builder, publish_period=DT / 2)
    x_log = LogVectorOutput(plant.GetOutputPort("state"), builder, publish_period=DT / 2)
    diagram = builder.Build()
    simulator = Simulator(diagram)
    simulator.AdvanceTo(1.0)
    context = simulator.get_context()
    status = ctrl.GetOutputPort("status").Eval(ctrl.GetMyContextFromRoot(context))
    fields = dict(zip(MPC_STATUS_FIELDS, status, strict=True))
    assert fields["cycles"] == 30  # t = 0, 1/30, …, 29/30 s (the one at 1 s comes after)
    assert fields["infeasible_cycles"] == 0 and fields["feasible"] == 1.0
    u = u_log.FindLog(context).data()
    assert np.all(np.abs(u) <= 3.0 + QP_TOL)
    states = x_log.FindLog(context).data()
    assert np.all(GROWN.signed_distance(states[:2].T) > 0.15)
    assert states[0, -1] > 0.5  # it moved along the path
    plan = ctrl.GetOutputPort("plan").Eval(ctrl.GetMyContextFromRoot(context))
    assert plan.shape == (2 * (H + 1),)


def test_far_obstacle_leaves_cc_mpc_unconstrained_within_its_input_limit(robot):
    # At rest 0.5 m beside the path: the unconstrained LQ plan's peak input is 1.39 m/s²
    # (x, to reach the reference's 1 m/s), so a 0.5 m/s² limit binds. The disc is 3.8 m off
    # the path: beyond obstacle_radius.
    x0 = np.array([0.0, 0.5, 0.0, 0.0])
    far = World((Disc([1.5, 4.0], 0.2),))
    free = ModelPredictiveController(robot, PATH, MpcSettings(horizon=H, dt=DT))(x0, far)
    limited = MpcSettings(horizon=H, dt=DT, input_limit=0.5, chance=True, p=0.01)
    step = ModelPredictiveController(robot, PATH, limited)(x0, far)
    assert step.feasible and len(step.constraints) == 0 and step.active_constraints == 0
    ref = np.stack([DT * np.arange(H + 1), np.zeros(H + 1)], axis=1)
    lq = lq_tracking(x0, ref, robot.closed_loop.S, np.array([1.0, 0.0]))
    np.testing.assert_allclose(free.inputs, lq, atol=QP_TOL)
    assert np.max(np.abs(free.inputs)) == pytest.approx(1.3945, abs=1e-3)
    assert np.max(np.abs(step.inputs)) == pytest.approx(0.5, abs=QP_TOL)  # the box binds
    assert step.u[0] == pytest.approx(0.5, abs=QP_TOL)
    np.testing.assert_allclose(step.predicted, rollout(x0, step.inputs), atol=1e-12)


def test_broad_phase_keeps_every_half_space_of_the_full_scan(robot, rng):
    """Among 400 random discs and boxes, the half-spaces built after the bounding-box cull
    are exactly those of examining every primitive (an obstacle is constrained where its
    grown shape is within obstacle_radius of a linearisation point)."""
    prims = []
    for _ in range(200):
        prims.append(Disc(rng.uniform(-10, 10, 2), rng.uniform(0.05, 0.5)))
        prims.append(Box(rng.uniform(-10, 10, 2), rng.uniform(0.1, 1.0, 2), yaw=rng.uniform(0, 3)))
    world = World(tuple(prims))
    settings = MpcSettings(horizon=H, dt=DT, chance=True, p=0.01)
    ctrl = ModelPredictiveController(robot, PATH, settings)
    model = ctrl.model_at(X0)
    lin = np.cumsum(rng.normal(0.0, 0.3, size=(H + 1, 2)), axis=0)
    got = ctrl.half_spaces(model, world, lin)
    expected = []
    for i, prim in enumerate(prims):
        near = np.flatnonzero(prim.grown(0.1).signed_distance(lin[1:]) <= 1.5) + 1
        expected += [(int(k), i) for k in near]
    assert len(expected) > 20  # the walk passes near some of them
    pairs = zip(got.steps.tolist(), got.obstacles.tolist(), strict=True)
    assert sorted(pairs) == sorted(expected)
    # The same tuple again reuses the grown primitives; a new world is grown anew.
    assert ctrl._grown(world.primitives)[0] is ctrl._grown(world.primitives)[0]
    assert ctrl._grown(world.primitives[:10])[0] is not ctrl._grown(world.primitives)[0]


# -- soft constraints, the stopping reference, predicted obstacles -----------------------------
def test_soft_constraints_keep_the_qp_feasible_where_the_hard_one_is_not(robot):
    """The constructed infeasible case (2 m/s towards a grown disc 0.25 m ahead, 1 m/s²):
    hard, the QP fails and the cycle brakes; soft (ρ = 1e4 per m), it is solved, reports
    the slack it needed and brakes within the limit. Where the hard QP is feasible (the
    first-cycle case), the soft one returns the same plan with no slack (the exact penalty:
    ρ exceeds the multipliers)."""
    start, disc = np.array([0.0, 0.0, 2.0, 0.0]), World((Disc([0.45, 0.0], 0.1),))
    hard = MpcSettings(horizon=H, dt=DT, input_limit=1.0, chance=False)
    soft = MpcSettings(horizon=H, dt=DT, input_limit=1.0, chance=False, slack_weight=1e4)
    assert not ModelPredictiveController(robot, PATH, hard)(start, disc).feasible
    step = ModelPredictiveController(robot, PATH, soft)(start, disc)
    assert step.feasible and step.softened
    # From 2 m/s at −1 m/s² the robot needs 2 m to stop: the disc's near side (0.25 m) is
    # passed through, so the slack is at least the overrun of the first constrained steps.
    assert step.max_slack > 0.1
    np.testing.assert_allclose(step.u, [-1.0, 0.0], atol=QP_TOL)  # full braking
    assert np.all(np.abs(step.inputs) <= 1.0 + QP_TOL)
    base = dict(horizon=H, dt=DT, input_limit=3.0, chance=True, p=0.01)
    hard_ok = ModelPredictiveController(robot, PATH, MpcSettings(**base))(X0, World((DISC,)))
    soft_ok = ModelPredictiveController(robot, PATH, MpcSettings(slack_weight=1e4, **base))(
        X0, World((DISC,))
    )
    assert hard_ok.feasible and soft_ok.feasible and not soft_ok.softened
    assert soft_ok.max_slack < ACTIVE
    np.testing.assert_allclose(soft_ok.inputs, hard_ok.inputs, atol=1e-3)


ACTIVE = mpc_module.ACTIVE_TOLERANCE


def test_stopping_reference_brakes_at_the_given_deceleration(robot):
    """The reference's arc lengths with a stop deceleration a: v_ref until the braking
    distance v_ref²/(2a) before the end, then falling speeds; it reaches the end and stays."""
    settings = MpcSettings(horizon=60, dt=0.05, v_ref=1.0, stop_deceleration=2.0)
    ctrl = ModelPredictiveController(robot, np.array([[0.0, 0.0], [1.0, 0.0]]), settings)
    arcs = ctrl.reference_arcs(0.0)
    speed = np.diff(arcs) / 0.05
    # Each step's speed is min(v_ref, √(2 a (1 − s_k))) at its start, cut to land on the end.
    left = np.maximum(1.0 - arcs[:-1], 0.0)
    expected = np.minimum(np.minimum(1.0, np.sqrt(4.0 * left)), left / 0.05)
    np.testing.assert_allclose(speed, expected, atol=1e-12)
    assert speed[0] == pytest.approx(1.0) and arcs[-1] == 1.0 and np.all(np.diff(arcs) >= 0)
    assert np.all(arcs <= 1.0)  # never past the end
    # the first steps run at 1 m/s until 0.75 m (braking distance 1/(2·2) = 0.25 m)
    np.testing.assert_allclose(speed[arcs[:-1] <= 0.75 - 1e-9], 1.0, rtol=1e-12)
    vel = ctrl.reference_velocity(0.0)
    assert vel[-1, 0] == 0.0 and vel[0, 0] == pytest.approx(1.0)


def test_predicted_obstacle_constraint_offset_closed_form(robot):
    """A tracked disc moving at v with a covariance: at step k cc-mpc's half-space is tangent
    to the grown disc at its predicted centre c + v t_k (t_k = k dt) and tightened by
    Φ⁻¹(1 − p) √(nᵀ (Σ_k + Σ_o(t_k)) n) with Σ_o(s) = P_pp + s (P_pv + P_vp) + s² P_vv +
    q s³/3 I (the constant-velocity model's position covariance)."""
    from lqgobs_drake.core.moving.moving import MovingObstacle

    v = np.array([-0.5, 0.2])
    P = np.diag([0.01, 0.02, 0.03, 0.04])
    P[0, 2] = P[2, 0] = 0.005
    q = 0.1
    obstacle = MovingObstacle(Disc([1.0, 0.8], 0.2), velocity=v, covariance=P,
                              acceleration_noise=q)  # fmt: skip
    settings = MpcSettings(horizon=H, dt=DT, input_limit=3.0, chance=True, p=0.01)
    ctrl = ModelPredictiveController(robot, PATH, settings)
    model = ctrl.model_at(X0)
    lin = np.stack([np.linspace(0.0, 0.8, H + 1), np.zeros(H + 1)], axis=1)
    now = 0.0
    cons = ctrl.half_spaces(model, World(()), lin, moving=(obstacle,), now=now)
    assert len(cons) > 0 and np.all(cons.obstacles == 0)
    Sigma = position_covariances()
    for k, n, b, tau in zip(cons.steps, cons.normals, cons.bounds, cons.tightening, strict=True):
        t = k * DT
        centre = np.array([1.0, 0.8]) + v * t
        diff = lin[k] - centre
        expected_n = diff / np.linalg.norm(diff)
        cov = P[:2, :2] + t * (P[:2, 2:] + P[2:, :2]) + t**2 * P[2:, 2:] + q * t**3 / 3 * np.eye(2)
        expected_tau = Z99 * math.sqrt(expected_n @ (Sigma[k] + cov) @ expected_n)
        np.testing.assert_allclose(n, expected_n, atol=1e-12)
        assert tau == pytest.approx(expected_tau, rel=1e-9)
        assert b == pytest.approx(expected_n @ centre + 0.3 + expected_tau, rel=1e-9)
    # a known (untracked) motion moves the plane the same way, untightened by the obstacle
    known = MovingObstacle(Disc([1.0, 0.8], 0.2), velocity=v)
    plain = ctrl.half_spaces(model, World(()), lin, moving=(known,), now=now)
    np.testing.assert_array_equal(plain.steps, cons.steps)
    robot_only = Z99 * np.sqrt(np.einsum("kd,kde,ke->k", plain.normals, Sigma[plain.steps],
                                         plain.normals))  # fmt: skip
    np.testing.assert_allclose(plain.tightening, robot_only, rtol=1e-9)
