"""The C++ linear systems of a linear robot's loop (``systems.linear``) against the Python
systems they stand for: ports, values and derivatives at random points, the noise a seeded
diagram draws, and which filter a robot gets with and without sensor faults."""

import numpy as np
import pytest
from pydrake.common import RandomGenerator
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource, LogVectorOutput

from lqgobs_drake import PlanarRobot, load_scenario
from lqgobs_drake.diagram import build_diagram
from lqgobs_drake.faults import FaultPlan, SensorFault
from lqgobs_drake.robots.planar import DoubleIntegratorPlant, PositionSensor
from lqgobs_drake.robots.point3d import Point3DRobot
from lqgobs_drake.systems.controller import LQGController
from lqgobs_drake.systems.estimators import SteadyStateKalmanFilterSystem
from lqgobs_drake.systems.linear import (
    linear_controller,
    linear_filter,
    linear_plant,
    linear_sensor,
)
from lqgobs_drake.systems.noise import add_noise

ROBOTS = [PlanarRobot(radius=0.2), Point3DRobot(radius=0.25)]


def _values(system, inputs: dict):
    ctx = system.CreateDefaultContext()
    for name, value in inputs.items():
        system.GetInputPort(name).FixValue(ctx, value)
    return ctx


def _derivatives(system, ctx, x):
    ctx.SetContinuousState(x)
    return system.EvalTimeDerivatives(ctx).CopyToVector()


@pytest.mark.parametrize("robot", ROBOTS, ids=lambda r: r.type_name)
def test_each_system_matches_its_python_twin_pointwise(robot, rng):
    """Ports by name and size; at 20 random points the derivatives and outputs equal the
    Python systems' to 1e-12 (the same sums in another order)."""
    n, d = robot.num_states, robot.dim
    loop = robot.closed_loop
    x0 = rng.normal(size=n)
    plant, twin = linear_plant(robot.A, robot.B, x0), DoubleIntegratorPlant(dim=d, initial_state=x0)
    sensor, sensor_twin = linear_sensor(robot.H), PositionSensor(robot.H)
    kf = linear_filter(robot.A, robot.B, robot.H, loop.K, x0)
    kf_twin = SteadyStateKalmanFilterSystem(robot.A, robot.B, robot.H, loop.K, x0)
    L, E = loop.L, loop.E
    offsets = {
        "x_bar": rng.normal(size=n),
        "u_bar": rng.normal(size=d),
        "c_bar": rng.normal(size=d),
    }
    ctrl, ctrl_twin = linear_controller(L, E, **offsets), LQGController(L, E, **offsets)
    for system, names in [
        (plant, (("u", d), ("motion_noise", n))),
        (sensor, (("state", n), ("measurement_noise", d))),
        (kf, (("z", d), ("u", d))),
        (ctrl, (("x_hat", n), ("target", d))),
    ]:
        assert [(system.get_input_port(i).get_name(), system.get_input_port(i).size())
                for i in range(system.num_input_ports())] == list(names)  # fmt: skip
    assert plant.GetOutputPort("state").size() == n and kf.GetOutputPort("x_hat").size() == n
    # The default states are the initial ones.
    for system in (plant, kf):
        np.testing.assert_array_equal(
            system.CreateDefaultContext().get_continuous_state_vector().CopyToVector(), x0
        )
    for _ in range(20):
        x, u, w = rng.normal(size=n), rng.normal(size=d), rng.normal(size=n)
        z, c, v = rng.normal(size=d), rng.normal(size=d), rng.normal(size=d)
        got = _derivatives(plant, _values(plant, {"u": u, "motion_noise": w}), x)
        want = _derivatives(twin, _values(twin, {"u": u, "motion_noise": w}), x)
        np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-12)
        ctx = _values(kf, {"z": z, "u": u})
        ctx_twin = _values(kf_twin, {"z": z, "u": u})
        np.testing.assert_allclose(
            _derivatives(kf, ctx, x), _derivatives(kf_twin, ctx_twin, x), rtol=1e-12, atol=1e-12
        )
        np.testing.assert_array_equal(kf.GetOutputPort("x_hat").Eval(ctx), x)
        assert kf.GetOutputPort("rejected_measurements").Eval(ctx)[0] == 0.0
        inputs = {"state": x, "measurement_noise": v}
        np.testing.assert_allclose(
            sensor.GetOutputPort("z").Eval(_values(sensor, inputs)),
            sensor_twin.GetOutputPort("z").Eval(_values(sensor_twin, inputs)),
            rtol=1e-12, atol=1e-12,
        )  # fmt: skip
        inputs = {"x_hat": x, "target": c}
        np.testing.assert_allclose(
            ctrl.GetOutputPort("u").Eval(_values(ctrl, inputs)),
            ctrl_twin.control(x, c),
            rtol=1e-12, atol=1e-12,
        )  # fmt: skip


def _noisy_plant_log(plant, seed: int) -> np.ndarray:
    """Seed a diagram of ``plant`` (first) driven by a noise source, simulate 0.2 s: the
    logged states (the noise samples it integrated)."""
    builder = DiagramBuilder()
    builder.AddNamedSystem("plant", plant)
    noise = add_noise(builder, "motion_noise", np.eye(4), 0.01)
    builder.Connect(noise.GetOutputPort("y0"), plant.GetInputPort("motion_noise"))
    zero = builder.AddNamedSystem("zero", ConstantVectorSource(np.zeros(2)))
    builder.Connect(zero.get_output_port(), plant.GetInputPort("u"))
    log = LogVectorOutput(plant.GetOutputPort("state"), builder, publish_period=0.05)
    diagram = builder.Build()
    simulator = Simulator(diagram)
    diagram.SetRandomContext(simulator.get_mutable_context(), RandomGenerator(seed))
    simulator.AdvanceTo(0.2)
    return log.FindLog(simulator.get_context()).data()


def test_seeding_draws_nothing_from_the_noise_generator():
    """A stateful system placed before the noise source in a diagram leaves the seeded noise
    as it is (an ``AffineSystem`` with a state would draw its random initial state first and
    shift every sample): the same logged states as with the Python plant, to 1e-12."""
    robot = ROBOTS[0]
    x0 = np.array([0.5, -0.2, 0.0, 0.1])
    got = _noisy_plant_log(linear_plant(robot.A, robot.B, x0), seed=7)
    want = _noisy_plant_log(DoubleIntegratorPlant(dim=2, initial_state=x0), seed=7)
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-12)
    assert np.ptp(got[2]) > 0.01  # the noise moved it: the comparison is not of still plants


def test_a_robot_with_sensor_faults_keeps_the_gated_filter():
    """Without sensor faults the loop's filter is the C++ one; with them the gated Python
    filter, which rejects the faulty readings."""
    scenario = load_scenario("disc")
    diagram, _ = build_diagram(scenario, warm=False)
    assert not isinstance(diagram.GetSubsystemByName("estimator"), SteadyStateKalmanFilterSystem)
    faults = FaultPlan(sensor_faults=(SensorFault("nan", 1.0, 1.5),))
    diagram, _ = build_diagram(scenario, warm=False, faults=faults)
    assert isinstance(diagram.GetSubsystemByName("estimator"), SteadyStateKalmanFilterSystem)
