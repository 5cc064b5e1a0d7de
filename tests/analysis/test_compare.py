"""LQG-Obstacles beside its MPC peers in one diagram (``diagram.build_diagram(method=...)``,
``analysis.compare``): the peers' settings, the diagram's structure, the chance constraints'
tightening in the diagram's controller, a short seeded comparison and its reproducibility."""

import math

import numpy as np
import pytest
from conftest import wires, with_default_limits
from scipy.stats import norm

from lqgobs_drake.analysis.compare import (
    COMPARE_KEYS,
    benchmark_methods,
    compare,
    format_benchmark,
    format_comparison,
    strip_compare_timing,
)
from lqgobs_drake.diagram import build_diagram
from lqgobs_drake.errors import LQGObsError, ScenarioError
from lqgobs_drake.peers import METHODS, MpcOptions, chance_tightening, mpc_settings
from lqgobs_drake.scenario import scenario_from_dict
from lqgobs_drake.simulate import run_scenario
from lqgobs_drake.systems.mpc_controller import MPC_STATUS_FIELDS, MpcControllerSystem

#: The short comparison: 2 seeds of 2.5 simulated s of the disc scenario.
SEEDS, DURATION = 2, 2.5


@pytest.fixture(scope="module")
def disc():
    return with_default_limits("disc")  # the peers and the selector on the same limited robot


@pytest.fixture(scope="module")
def short(disc):
    scenario = disc.with_overrides(duration=DURATION)
    return scenario, compare(scenario, seeds=SEEDS, engine="serial")


def test_peer_settings_come_from_the_scenario(disc):
    s = mpc_settings("cc-mpc", robot_type="planar", p=disc.p, period=1 / 30)
    assert (s.chance, s.p, s.dt, s.input_limit, s.horizon, s.solver) == (
        True, 0.01, 1 / 30, 3.0, 25, "osqp",
    )  # fmt: skip
    assert s.quantile == pytest.approx(norm.isf(0.01), rel=1e-12)  # Φ⁻¹(0.99) = 2.3263
    plain = mpc_settings("mpc", robot_type="quadrotor", p=0.05, period=0.1)
    assert (plain.chance, plain.quantile, plain.dt) == (False, 0.0, 0.1)
    # the quadrotor's default limits about hover: body rates ±4 rad/s, force ±m g
    assert plain.input_limit == pytest.approx((4.0, 4.0, 4.0, 4.9), abs=1e-12)
    with pytest.raises(LQGObsError, match="not an MPC peer"):
        mpc_settings("lqg-obstacles", robot_type="planar", p=0.01, period=1 / 30)
    with pytest.raises(LQGObsError, match="horizon must be an integer >= 1, got 0"):
        MpcOptions(horizon=0)


def test_cc_mpc_diagram_replaces_selector_and_law_only(disc):
    lqg, _ = build_diagram(disc)
    diagram, setup = build_diagram(disc, method="cc-mpc", mpc=MpcOptions(horizon=10))
    names = {s.get_name() for s in diagram.GetSystems()}
    assert "selector" not in names
    common = {
        "scene_graph", "plant", "motion_noise", "measurement_noise", "sensors", "estimator",
        "controller", "robot_pose", "clearance", "state_log", "x_hat_log", "target_log",
        "status_log", "clearance_log",
    }  # fmt: skip
    assert common <= names
    # Every other subsystem is the LQG-Obstacles diagram's: the slot is the only difference.
    assert names - {"controller"} == {s.get_name() for s in lqg.GetSystems()} - {
        "selector", "controller",
    }  # fmt: skip
    ctrl = diagram.GetSubsystemByName("controller")
    assert isinstance(ctrl, MpcControllerSystem)
    assert (setup.method, setup.cycle_system) == ("cc-mpc", "controller")
    assert setup.mpc_settings.p == disc.p and setup.mpc_settings.horizon == 10
    assert ctrl.controller.robot is setup.robot  # the same model: the same Q, R, path
    np.testing.assert_array_equal(ctrl.controller.path_points, setup.path.points)
    # Wiring, by name: estimate in, query in, input out to the plant and the estimator
    # through the robot's input saturation (its limits, as for LQG-Obstacles).
    wired = wires(diagram)
    assert wired[("controller", "x_hat")] == ("estimator", "x_hat")
    assert wired[("controller", "geometry_query")] == ("scene_graph", "query")
    assert wired[("input_saturation", "u")] == ("controller", "u")
    assert wired[("plant", "u")] == ("input_saturation", "u")
    assert wired[("estimator", "u")] == ("input_saturation", "u")
    sizes = {"state": 4, "x_hat": 4, "target": 2, "status": len(MPC_STATUS_FIELDS), "clearance": 1}
    for port, size in sizes.items():
        assert diagram.GetOutputPort(port).size() == size
    for bad in ({"fixed_target": [1.0, 0.0]}, {"discard_late": True}):
        with pytest.raises(ScenarioError, match="concern the selector"):
            build_diagram(disc, method="mpc", **bad)
    with pytest.raises(LQGObsError, match="method must be one of"):
        build_diagram(disc, method="rrt")


def test_quadrotor_peer_feeds_the_estimators_linearisation():
    diagram, setup = build_diagram(with_default_limits("s-maze"), method="mpc", warm=False)
    assert "selector" not in {s.get_name() for s in diagram.GetSystems()}
    # The selector's job for the relinearised estimator: the key of the cell the cycle used.
    assert wires(diagram)[("estimator", "linearization")] == ("controller", "linearization")
    settings = setup.mpc_settings
    assert settings.input_limit == pytest.approx((4.0, 4.0, 4.0, 4.9), abs=1e-12)
    assert settings.dt == pytest.approx(1 / 30)
    ctrl = diagram.GetSubsystemByName("controller")
    np.testing.assert_allclose(ctrl.controller.u_bar, setup.robot.controller_gains()[3])


def test_diagram_controller_tightens_by_the_closed_form(disc):
    """The diagram's cc-mpc, first cycle at the start of the disc scenario: each half-space is
    tightened by Φ⁻¹(1 − p) √(nᵀ Σ_k n) (p the scenario's), and mpc's by nothing."""
    for method, quantile in (("cc-mpc", 2.3263478740408408), ("mpc", 0.0)):
        diagram, setup = build_diagram(disc, method=method)
        ctrl = diagram.GetSubsystemByName("controller").controller
        step = ctrl(setup.initial_state, setup.world)
        cons = step.constraints
        assert step.feasible and len(cons) > 0  # the disc is within 1.5 m of the reference
        sigma = ctrl.model_at(setup.initial_state).Sigma[cons.steps]
        closed = [chance_tightening(n, s, disc.p) for n, s in zip(cons.normals, sigma, strict=True)]
        spread = np.sqrt(np.einsum("kd,kde,ke->k", cons.normals, sigma, cons.normals))
        np.testing.assert_allclose(cons.tightening, quantile * spread, rtol=1e-9, atol=1e-15)
        if quantile:
            np.testing.assert_allclose(cons.tightening, closed, rtol=1e-12)
            assert np.all(cons.tightening > 0.0)
        # The plan keeps every predicted position τ outside the disc's tangent planes.
        assert np.all(cons.slack(step.predicted) >= -1e-5)
        assert np.all(np.abs(step.inputs) <= 3.0 + 1e-5)


def test_short_comparison_has_every_key_and_sane_values(short):
    scenario, result = short
    assert list(result["methods"]) == list(METHODS)
    assert result["seeds"] == [0, 1]
    rows = result["rows"]
    assert [(r["seed"], r["method"]) for r in rows] == [(s, m) for s in (0, 1) for m in METHODS]
    for method, stats in result["methods"].items():
        assert set(COMPARE_KEYS) <= set(stats), method
        assert stats["runs"] == SEEDS and stats["collisions"] == 0
        # 0 of 2: the exact one-sided bound 1 − 0.05^(1/2).
        assert stats["collision_rate_upper95"] == pytest.approx(1 - math.sqrt(0.05), abs=1e-12)
        # 2.5 s is too short to reach the goal 5.2 m of path away.
        assert stats["goal_rate"] == 0.0 and stats["time_to_goal_median_s"] is None
        # The path passes 1.1 m from the disc: every method keeps 0.3 m to 1.2 m.
        assert 0.3 < stats["min_clearance_p5_m"] < 1.2
        assert 0 < stats["cycle_ms_median"] <= stats["cycle_ms_p95"] < 1e3
        assert stats["infeasible_cycles"] == 0
        peer = method != "lqg-obstacles"
        assert ("qp_ms_p95" in stats) == peer and ("build_ms_median" in stats) == peer
    for r in rows:
        # A cycle every 1/30 s at t = 0 … 74/30 s (the one at 2.5 s would come after the end).
        assert r["cycles"] == len(r["cycle_ms"]) == 75
        assert r["simulated_s"] == pytest.approx(DURATION)
        assert not r["stalled"]
    # The peers move along the path at 1 m/s; the start velocity is 1 m/s along x.
    table = format_comparison(result["methods"])
    assert len(table.splitlines()) == 1 + len(METHODS) and "cc-mpc" in table
    # LQG-Obstacles against each peer, on the two seeds: no collision, no discordant seed
    assert list(result["paired"]) == ["lqg-obstacles vs cc-mpc", "lqg-obstacles vs mpc"]
    for pair in result["paired"].values():
        assert pair["collisions"]["pairs"] == SEEDS and pair["collisions"]["p_value"] == 1.0
        assert pair["time_to_goal_s"]["pairs"] == 0  # no run reaches the goal in 2.5 s


def test_seeded_comparison_is_reproducible(short):
    scenario, first = short
    again = compare(scenario, seeds=[1], engine="serial")
    strip = strip_compare_timing(first)
    again_rows = strip_compare_timing(again)["rows"]
    assert again_rows == [r for r in strip["rows"] if r["seed"] == 1]
    assert again_rows[0]["min_clearance_m"] != again_rows[1]["min_clearance_m"]  # methods differ


def test_resumed_comparison_equals_an_uninterrupted_one(short, tmp_path):
    """A comparison stopped after its first seed (its rows file cut in the middle of the next
    line, as a kill leaves it) and resumed gives the uninterrupted comparison's rows and
    statistics (timing aside); the first seed's rows are read back, not rerun (their wall
    times are the stopped run's), and the file then holds both seeds."""
    from lqgobs_drake.analysis.checkpoint import compare_signature, read_rows

    scenario, whole = short
    rows_file = tmp_path / "rows.jsonl"
    stopped = compare(scenario, seeds=[0], engine="serial", rows_file=rows_file)
    with open(rows_file, "ab") as f:
        f.write(b'{"rows": [{"seed": "1", "meth')  # the kill
    resumed = compare(scenario, seeds=SEEDS, engine="serial", rows_file=rows_file, resume=True)
    assert strip_compare_timing(resumed) == strip_compare_timing(whole)
    first = [r for r in resumed["rows"] if r["seed"] == 0]
    assert [r["wall_s"] for r in first] == [r["wall_s"] for r in stopped["rows"]]
    assert [r["cycle_ms"] for r in first] == [r["cycle_ms"] for r in stopped["rows"]]
    signature = compare_signature(scenario, METHODS, None)
    assert sorted(read_rows(rows_file, signature, METHODS)) == [0, 1]


def test_resume_from_rows_of_another_comparison_is_refused(short, tmp_path):
    """Rows signed for another scenario (or other peer options) are refused, naming the file
    (the command line's test checks that the file is left as it was)."""
    scenario, _ = short
    rows_file = tmp_path / "rows.jsonl"
    compare(scenario, seeds=[0], engine="serial", methods=("mpc",), rows_file=rows_file)
    for other, mpc in ((scenario.with_overrides(p=0.02), None), (scenario, MpcOptions(horizon=5))):
        with pytest.raises(LQGObsError, match=r"rows.jsonl: rows of another comparison"):
            compare(other, seeds=[0], methods=("mpc",), mpc=mpc, rows_file=rows_file, resume=True)


def test_peer_parked_at_a_wall_stalls_with_a_reason():
    wall = scenario_from_dict(
        {
            "name": "stall",
            "robot": {"type": "planar", "radius": 0.1},
            "start": [0.0, 0.0],
            "path": [[0.0, 0.0], [4.0, 0.0]],
            "obstacles": [{"type": "box", "center": [2.0, 0.0], "size": [0.2, 4.0]}],
            "duration": 8.0,
        },
        "stall.yaml",
    )
    # Noise-free (the maximum-likelihood execution): with noise the peers' hard constraints
    # turn infeasible near the wall and the brake fallback lets the noise push them on.
    for method, parked in (("mpc", 1.644), ("cc-mpc", 1.092)):
        s = run_scenario(
            wall, seed=0, method=method, simulated_noise_scale=0.0, stop_on_stall=3.0
        ).summary
        assert s["stalled"] and not s["collided"] and not s["reached_goal"], method
        assert s["stall_reason"].startswith(f"{method}: no progress")
        assert "obstacles[0]" in s["stall_reason"]
        # Parked before the wall's face (x = 1.9 m, 1.8 m for the robot's centre): mpc 16 cm
        # short of it (its reference runs up to 0.25 m ahead of it, so the plan keeps
        # room to move), cc-mpc further back by its tightening (measured, seed 0; the soft
        # constraints park it where the hard ones do, to 1e-7 m).
        assert s["stall_position"][0] == pytest.approx(parked, abs=0.01), method
        # Ended at the stall (stop_on_stall = stall_seconds): the run stops when it is seen.
        assert s["simulated_s"] == pytest.approx(s["stall_time_s"], abs=0.05)
        assert s["simulated_s"] < 8.0 and s["infeasible_cycles"] == 0


def test_benchmark_times_every_method_in_one_process(disc):
    bench = benchmark_methods([disc], duration=1.0, methods=("lqg-obstacles", "mpc"))
    per = bench["scenarios"]["disc"]
    assert list(per) == ["lqg-obstacles", "mpc"]
    for r in per.values():
        assert (
            r["cycles"] == 30 and 0 < r["cycle_ms_median"] <= r["cycle_ms_p95"] <= r["cycle_ms_max"]
        )
        assert r["simulated_s"] == pytest.approx(1.0) and r["wall_s"] > 0
    # The MPC's cycle splits into building the program and solving it, both within the cycle
    # time, which also holds the world read (as the selector's does).
    mpc = per["mpc"]
    assert 0 < mpc["build_ms_median"] <= mpc["build_ms_p95"]
    assert 0 < mpc["qp_ms_median"] <= mpc["qp_ms_p95"]
    assert "build_ms_median" not in per["lqg-obstacles"]
    text = format_benchmark(bench)
    assert "building the program" in text and text.count("building the program") == 1
    from lqgobs_drake.analysis.compare import CompareChunks

    row = CompareChunks(disc.with_overrides(duration=0.5), ["mpc"], [[0]]).run(0, "mpc")
    parts = np.asarray(row["build_ms"]) + np.asarray(row["qp_ms"])
    assert len(parts) == len(row["cycle_ms"]) == 15
    assert np.all(parts <= np.asarray(row["cycle_ms"]))  # each cycle: its parts within it


def _row(seed, method, *, collided=False, t_goal=None, simulated=20.0, clearance=0.5):
    return {
        "seed": seed, "method": method, "collided": collided, "reached_goal": t_goal is not None,
        "time_to_goal_s": t_goal, "simulated_s": simulated, "min_clearance_m": clearance,
        "blocked_cycles": 0, "infeasible_cycles": 0, "cycles": 3, "stalled": False,
        "selector_ms_p95": 1.0, "wall_s": 1.0, "cycle_ms": [1.0, 2.0, 3.0],
    }  # fmt: skip


def test_paired_statistics_and_rates_from_constructed_rows():
    """Synthetic rows with known answers: 6 seeds, "a" collides on seeds 0-4, "b" on seed 0
    only (4 discordant seeds, all "a": McNemar exact p = 2 · 2⁻⁴ = 1/8); "a" reaches the goal
    2 s after "b" on seeds 4, 5 (the only seeds where both reach it)."""
    from scipy.stats import binomtest

    from lqgobs_drake.analysis.compare import compare_pairs, method_statistics, rows_for_json

    rows = []
    for s in range(6):
        rows.append(_row(s, "a", collided=s < 5, t_goal=12.0 + s if s >= 4 else None))
        rows.append(_row(s, "b", collided=s == 0, t_goal=10.0 + s if s >= 3 else None))
    pair = compare_pairs(rows, ["a", "b"])["a vs b"]
    c = pair["collisions"]
    assert (c["both"], c["first_only"], c["second_only"], c["neither"]) == (1, 4, 0, 1)
    assert c["p_value"] == pytest.approx(binomtest(4, 4, 0.5).pvalue, rel=1e-12)
    assert c["p_value"] == pytest.approx(1 / 8, rel=1e-12)
    t = pair["time_to_goal_s"]
    assert t["pairs"] == 2 and t["median_difference"] == pytest.approx(2.0)
    assert t["interval"] == pytest.approx([2.0, 2.0])  # every difference is 2 s
    a = method_statistics([r for r in rows if r["method"] == "a"])
    # motion: 4 runs of 20 s without the goal, then 16 s and 17 s to it: 113 s
    assert a["motion_minutes"] == pytest.approx(113 / 60)
    assert a["collisions_per_run"] == pytest.approx(5 / 6)
    assert a["collisions_per_minute"] == pytest.approx(5 / (113 / 60))
    assert a["time_to_goal_median_interval95"] == pytest.approx([16.0, 17.0])  # n = 2: its ends
    json_rows = rows_for_json([{**rows[0], "min_clearance_m": math.inf}])
    assert json_rows[0]["min_clearance_m"] is None and "cycle_ms" not in json_rows[0]


def test_a_peer_stops_at_the_goal_without_overshoot(disc):
    """The disc scenario run 9 s past its start by the mpc peer, noise-free (the overshoot of a
    noisy run is the noise's): braking its reference at 1 m/s² (the default) the robot comes
    to rest at the goal, no further than 1 cm past it along the last path segment; a
    reference that stops at once at the goal (``stop_deceleration=None``) leaves the robot
    to brake on its own, past the goal by more than 5 cm."""
    scenario = disc.with_overrides(duration=9.0)
    goal, path = np.asarray(scenario.goal), np.asarray(scenario.path)
    along = (path[-1] - path[-2]) / np.linalg.norm(path[-1] - path[-2])
    past = {}
    for decel in (1.0, None):
        run = run_scenario(
            scenario, seed=0, method="mpc", mpc=MpcOptions(stop_deceleration=decel),
            stop_at_goal=False, simulated_noise_scale=0.0,
        )  # fmt: skip
        past[decel] = float(np.max((run.positions - goal) @ along))
        if decel is not None:
            assert run.summary["reached_goal"]
            assert np.linalg.norm(run.positions[-1] - goal) < 0.01  # at rest at the goal
            assert np.linalg.norm(run.states[-1, 2:]) < 0.01
    assert past[1.0] < 0.01 and past[None] > 0.05, past
