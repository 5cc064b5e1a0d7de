"""Faults injected through the planar diagram: NaN and outlier measurements are
rejected and counted; selector cycles that overrun their period are detected, counted, and
the robot stays safe."""

import time

import numpy as np
import pytest
from pydrake.common import RandomGenerator
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource

from lqgobs_drake import LQGObsError, load_scenario
from lqgobs_drake.diagram import build_diagram
from lqgobs_drake.faults import FaultPlan, SensorFault, overrun_count
from lqgobs_drake.simulate import run_scenario
from lqgobs_drake.systems.estimators import (
    SteadyStateKalmanFilterSystem,
    innovation_gate,
    sampled_innovation_covariance,
)
from lqgobs_drake.systems.faults import SensorFaultInjector
from lqgobs_drake.systems.selector import STATUS_FIELDS


@pytest.fixture(scope="module")
def corridor():
    return load_scenario("l-corridor")


@pytest.fixture(scope="module")
def baseline(corridor):
    return run_scenario(corridor, seed=4)


def _estimator_derivative(z, *, covariance=True):
    A = np.block([[np.zeros((2, 2)), np.eye(2)], [np.zeros((2, 4))]])
    B = np.vstack([np.zeros((2, 2)), np.eye(2)])
    H = np.hstack([np.eye(2), np.zeros((2, 2))])
    K = np.vstack([np.sqrt(3) * np.eye(2), np.eye(2)])
    P = 0.01 * np.block([[np.sqrt(3) * np.eye(2), np.eye(2)], [np.eye(2), np.sqrt(3) * np.eye(2)]])
    S = sampled_innovation_covariance(H, P, 0.01 * np.eye(2), 0.005) if covariance else None
    x_hat = np.array([1.0, 2.0, 0.5, -0.5])
    kf = SteadyStateKalmanFilterSystem(A, B, H, K, x_hat, innovation_covariance=S)
    ctx = kf.CreateDefaultContext()
    kf.GetInputPort("z").FixValue(ctx, np.asarray(z, dtype=float))
    kf.GetInputPort("u").FixValue(ctx, np.array([0.1, 0.2]))
    prediction = A @ x_hat + B @ np.array([0.1, 0.2])
    xdot = kf.EvalTimeDerivatives(ctx).CopyToVector()
    with np.errstate(invalid="ignore"):
        correction = K @ (np.asarray(z) - H @ x_hat)
    return xdot, prediction, correction


def test_estimator_drops_the_correction_for_bad_samples():
    # A valid sample (3 σ off) gives the full filter; NaN, inf and a 50 m outlier only predict.
    xdot, prediction, correction = _estimator_derivative([1.0 + 4.2, 2.0])
    np.testing.assert_allclose(xdot, prediction + correction)
    for z in ([np.nan, 2.0], [1.0, np.inf], [51.0, 2.0]):
        xdot, prediction, _ = _estimator_derivative(z)
        np.testing.assert_allclose(xdot, prediction)
    # Without a covariance the gate checks finiteness only.
    xdot, prediction, correction = _estimator_derivative([51.0, 2.0], covariance=False)
    np.testing.assert_allclose(xdot, prediction + correction)
    # The gate: χ²₂ quantile at 1e-9 false alarms, −2 ln 1e-9.
    assert innovation_gate(2) == pytest.approx(-2 * np.log(1e-9), rel=1e-9)


def test_injector_applies_its_faults_by_time():
    builder = DiagramBuilder()
    src = builder.AddSystem(ConstantVectorSource(np.array([1.0, 2.0])))
    inj = builder.AddSystem(
        SensorFaultInjector(
            [SensorFault("nan", 1.0, 2.0), SensorFault("outlier", 3.0, 4.0, offset=(5, -5))],
            sensor_groups={"position": np.arange(2)},
            default_outliers={"position": (50.0, -40.0)},
            period=0.005,
        )
    )
    builder.Connect(src.get_output_port(), inj.GetInputPort("z"))
    diagram = builder.Build()
    ctx = diagram.CreateDefaultContext()
    inj_ctx = inj.GetMyContextFromRoot(ctx)
    for t, expected in ((0.5, [1, 2]), (1.5, [np.nan, np.nan]), (3.5, [6, -3]), (4.0, [1, 2])):
        ctx.SetTime(t)
        np.testing.assert_allclose(inj.GetOutputPort("z").Eval(inj_ctx), expected)


def test_fault_plan_validation():
    with pytest.raises(LQGObsError, match="kind"):
        SensorFault("dropout", 1.0, 2.0)
    with pytest.raises(LQGObsError, match="after its start"):
        SensorFault("nan", 2.0, 1.0)
    with pytest.raises(LQGObsError, match="offset must be finite"):
        SensorFault("outlier", 1.0, 2.0, offset=(np.nan, 0))
    with pytest.raises(LQGObsError, match="overrun_cycles must be >= 0"):
        FaultPlan(overrun_cycles=(-1,))


def test_nan_burst_is_rejected_and_counted(corridor, baseline):
    # 0.5 s of NaN from t = 2 s: 100 samples of 5 ms, every one rejected.
    plan = FaultPlan(sensor_faults=(SensorFault("nan", 2.0, 2.5),))
    result = run_scenario(corridor, seed=4, faults=plan)
    s = result.summary
    assert s["injected_fault_samples"] == 100 and s["rejected_samples"] == 100
    assert np.all(np.isfinite(result.x_hat)) and np.all(np.isfinite(result.targets))
    assert not s["collided"] and s["reached_goal"] and s["min_clearance_m"] > 0.05
    assert baseline.summary["rejected_samples"] == 0
    # Before the fault, the run is the fault-free one (same steps up to the fault's start).
    n = np.count_nonzero(result.times < 1.9)
    np.testing.assert_array_equal(result.times[:n], baseline.times[:n])
    np.testing.assert_allclose(result.states[:n], baseline.states[:n], atol=1e-9)


def test_outliers_are_rejected_and_counted(corridor, baseline):
    # 2 s of readings 64 m off (50 m, −40 m), from t = 1 s: 400 samples, all rejected; the
    # estimate's error stays that of a short outage (the filter predicts meanwhile).
    plan = FaultPlan(sensor_faults=(SensorFault("outlier", 1.0, 3.0),))
    result = run_scenario(corridor, seed=4, faults=plan)
    s = result.summary
    assert s["injected_fault_samples"] == 400 and s["rejected_samples"] == 400
    err = np.linalg.norm(result.x_hat[:, :2] - result.states[:, :2], axis=1)
    assert err.max() < 1.0
    assert not s["collided"] and s["reached_goal"]


class _SlowPolicy:
    """Wraps a selector policy (``build_diagram(wrap_policy=...)``): records, per call (one
    call per control cycle, 0-based), the held target it was given and the target it returned,
    and really takes ``delay_s`` of wall-clock time on the cycles ``slow``."""

    def __init__(self, slow=(), delay_s: float = 0.0):
        self.slow, self.delay_s = frozenset(slow), float(delay_s)
        self.given, self.returned = [], []

    def __call__(self, policy):
        def wrapped(x_hat, last_target, world, covariance):
            start = time.perf_counter()
            selection = policy(x_hat, last_target, world, covariance)
            if len(self.given) in self.slow:
                time.sleep(max(0.0, self.delay_s - (time.perf_counter() - start)))
            self.given.append(np.array(last_target, dtype=float))
            self.returned.append(np.array(selection.target, dtype=float))
            return selection

        return wrapped


#: Cycles 30–39 (t = 1.0–1.3 s, the disc scenario's robot passing the disc, its target moving
#: on most cycles) really take 45 ms of wall-clock time, longer than the 33.3 ms period.
SLOW_CYCLES = tuple(range(30, 40))
SLOW_DELAY_S = 0.045
SHORT = 2.0  # s simulated: 60 cycles


@pytest.fixture(scope="module")
def disc():
    return load_scenario("disc")


def _moving(recorder, cycles):
    """The cycles among ``cycles`` whose policy chose a target other than the held one (so
    that keeping the held target is observable)."""
    return [k for k in cycles if not np.allclose(recorder.returned[k], recorder.given[k])]


def test_real_overruns_are_counted_and_applied_by_default(disc):
    recorder = _SlowPolicy(SLOW_CYCLES, SLOW_DELAY_S)
    result = run_scenario(disc, seed=4, duration=SHORT, wrap_policy=recorder)
    s = result.summary
    ms = result.status[:, STATUS_FIELDS.index("compute_ms")]
    assert np.all(ms[list(SLOW_CYCLES)] >= 1e3 * SLOW_DELAY_S)
    # Every slowed cycle is counted (and any real overrun of a loaded machine besides).
    assert s["overrun_cycles"] == overrun_count(result.status, 1 / 30) >= len(SLOW_CYCLES)
    assert result.status[-1, STATUS_FIELDS.index("overrun_cycles")] == s["overrun_cycles"]
    # By default a late result is applied at its instant: the target chosen at cycle k
    # (result.targets[k + 1]) is the policy's answer, on the slowed cycles too.
    assert len(_moving(recorder, SLOW_CYCLES)) >= 5
    for k in range(result.cycle_times.size - 1):
        np.testing.assert_array_equal(result.targets[k + 1], recorder.returned[k])
    assert not s["collided"]


def test_real_overruns_are_discarded_with_discard_late(disc):
    recorder = _SlowPolicy(SLOW_CYCLES, SLOW_DELAY_S)
    diagram, _ = build_diagram(disc, discard_late=True, wrap_policy=recorder)
    simulator = Simulator(diagram)
    context = simulator.get_mutable_context()
    diagram.SetRandomContext(context, RandomGenerator(4))
    simulator.AdvanceTo(SHORT)
    status = diagram.GetOutputPort("status").Eval(context)
    cycles = len(recorder.returned)
    assert status[STATUS_FIELDS.index("cycles")] == cycles >= 60
    late = status[STATUS_FIELDS.index("overrun_cycles")]
    assert late >= len(SLOW_CYCLES)
    # Cycle k + 1 is given the target held after cycle k: on the slowed cycles the held target
    # is kept, on the others (each far below the period) the policy's answer is applied.
    moving = _moving(recorder, SLOW_CYCLES)
    assert len(moving) >= 5
    for k in range(cycles - 1):
        expected = recorder.given[k] if k in SLOW_CYCLES else recorder.returned[k]
        if k in SLOW_CYCLES or late == len(SLOW_CYCLES):  # no other cycle overran
            np.testing.assert_array_equal(recorder.given[k + 1], expected, err_msg=f"cycle {k}")
    # Through the slowed block the target held before it stays.
    np.testing.assert_array_equal(
        recorder.given[SLOW_CYCLES[-1] + 1], recorder.given[SLOW_CYCLES[0]]
    )


@pytest.mark.parametrize("discard_late", [False, True])
def test_injected_overruns_are_always_discarded(disc, discard_late):
    injected = tuple(range(30, 40))
    plan = FaultPlan(overrun_cycles=injected, overrun_delay_s=0.04)
    recorder = _SlowPolicy()
    diagram, _ = build_diagram(disc, faults=plan, discard_late=discard_late, wrap_policy=recorder)
    simulator = Simulator(diagram)
    context = simulator.get_mutable_context()
    diagram.SetRandomContext(context, RandomGenerator(4))
    simulator.AdvanceTo(SHORT)
    status = diagram.GetOutputPort("status").Eval(context)
    assert status[STATUS_FIELDS.index("overrun_cycles")] >= len(injected)
    assert len(_moving(recorder, injected)) >= 5
    for k in injected:  # the held target is kept, whatever the policy answered
        np.testing.assert_array_equal(recorder.given[k + 1], recorder.given[k])
    # The cycle after the injected ones applies its answer again.
    k = injected[-1] + 1
    np.testing.assert_array_equal(recorder.given[k + 1], recorder.returned[k])


def test_selector_overruns_are_counted_and_safe(corridor, baseline):
    # Cycles 60–99 (t = 2.0–3.3 s, the approach to the corner) each take 40 ms > 33.3 ms;
    # their results are discarded and the held target kept.
    cycles = tuple(range(60, 100))
    plan = FaultPlan(overrun_cycles=cycles, overrun_delay_s=0.04)
    result = run_scenario(corridor, seed=4, faults=plan)
    s = result.summary
    assert s["overrun_cycles"] >= 40  # the 40 injected (and any real one on a loaded machine)
    ms = result.status[:, 2]
    assert np.all(ms[60:100] > 1e3 / 30)
    # During the overruns the target does not change.
    assert np.all(result.targets[61:101] == result.targets[60])
    assert not s["collided"] and s["reached_goal"] and s["min_clearance_m"] > 0.05
    assert overrun_count(result.status, 1 / 30) == s["overrun_cycles"]
