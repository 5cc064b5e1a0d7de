"""Several robots in one diagram (``team``): prefixed loops in one SceneGraph, one team
selector choosing for every robot in one event, the team summary, sweep rows per robot, and
input limits in the diagram (``systems.saturation``)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from lqgobs_drake import load_scenario
from lqgobs_drake.analysis.sweep import meta_path, read_sweep_csv, strip_timing, sweep
from lqgobs_drake.diagram import build_diagram
from lqgobs_drake.errors import LQGObsError, ScenarioError
from lqgobs_drake.robots import RobotSpec
from lqgobs_drake.scenario import with_robots
from lqgobs_drake.simulate import run_scenario
from lqgobs_drake.team import (
    TEAM_LATERAL,
    TEAM_SELECTOR,
    build_team_diagram,
    pair_share,
    robot_distances,
    team_period,
)


def _pair(offset: float = 0.0):
    """Two planar robots of swap-4 on one line, head-on (``offset`` m: each path passes the
    midpoint that far to its right)."""
    base = load_scenario("swap-4")
    a, b = base.robots[0], base.robots[2]
    mid = 0.5 * (a.start + b.start)
    right = np.array([1.0, -1.0]) / np.sqrt(2.0)  # a's right, heading (1, 1)
    a = dataclasses.replace(a, path=np.array([a.start, mid + offset * right, b.start]))
    b = dataclasses.replace(b, path=np.array([b.start, mid - offset * right, a.start]))
    return with_robots(base, (a, b))


def test_two_robot_diagram_is_prefixed_with_one_team_selector():
    diagram, setup = build_team_diagram(_pair())
    names = {s.get_name() for s in diagram.GetSystems()}
    for robot in ("a", "c"):
        for system in ("plant", "estimator", "controller", "clearance"):
            assert f"{robot}/{system}" in names
        assert f"{robot}/selector" not in names and f"{robot}/peers" not in names
    assert {"scene_graph", TEAM_SELECTOR} <= names and "plant" not in names
    for port in ("state", "x_hat", "target", "status", "clearance"):
        assert diagram.HasOutputPort(f"a/{port}") and diagram.HasOutputPort(f"c/{port}")
    team = diagram.GetSubsystemByName(TEAM_SELECTOR)
    # Per robot: estimate (4), covariance (16), degraded flag (1) in; target (2), status
    # (6), holding flag (1), wish (2) out; one query input for the team.
    inputs = _port_sizes(team.get_input_port(i) for i in range(team.num_input_ports()))
    outputs = _port_sizes(team.get_output_port(i) for i in range(team.num_output_ports()))
    assert inputs.pop("geometry_query") == 0  # abstract
    for r in ("a", "c"):
        assert {k: v for k, v in inputs.items() if k.startswith(r)} == {
            f"{r}/x_hat": 4,
            f"{r}/covariance": 16,
            f"{r}/degraded": 1,
        }
        assert {k: v for k, v in outputs.items() if k.startswith(r)} == {
            f"{r}/target": 2,
            f"{r}/status": 6,
            f"{r}/holding": 1,
            f"{r}/wish": 2,
        }
    assert len(inputs) == 6 and len(outputs) == 8
    # Each robot's loop is wired to its member as to its own selector.
    connections = diagram.connection_map()
    for r in ("a", "c"):
        controller = diagram.GetSubsystemByName(f"{r}/controller")
        source, port = connections[(controller, controller.GetInputPort("target").get_index())]
        assert source is team and source.get_output_port(port).get_name() == f"{r}/target"
        source, port = connections[(team, team.GetInputPort(f"{r}/x_hat").get_index())]
        assert source.get_name() == f"{r}/estimator"
    # Two robots, two slots: robot k chooses at k period / 2, one event each.
    assert team.GetUniquePeriodicDiscreteUpdateAttribute() is None  # several timings
    assert team.slot_offsets() == [0.0, 0.5 * team.period]
    assert [team.slot_of(k) for k in range(2)] == [0, 1]
    # Each robot's input-limit monitor samples mid-cycle, half a period after it chooses.
    for k, r in enumerate(("a", "c")):
        monitor = diagram.GetSubsystemByName(f"{r}/input_limit_monitor")
        timing = monitor.GetUniquePeriodicDiscreteUpdateAttribute()
        expected = (k + 1) * 0.5 * team.period
        assert (timing.period_sec(), timing.offset_sec()) == (team.period, expected)
    members = [setup.member(r).cycle(diagram) for r in ("a", "c")]
    assert [m.name for m in members] == ["a", "c"] and members[0].system is team
    # The pair's two shares of the budget add up to 1; the later robot yields.
    assert members[0].peers[0].responsibility + members[1].peers[0].responsibility == 1.0
    assert members[1].peers[0].responsibility == pair_share(1, 0) < 0.5
    # Every robot's sphere is in the one SceneGraph; clearance is against obstacles only.
    assert [m.prefix for m in setup.members] == ["a/", "c/"]
    assert setup.members[0].scene_graph is setup.members[1].scene_graph


def test_team_selectors_step_aside_and_can_be_told_not_to():
    """Every robot of a team runs its policy with the team's lateral candidates
    (docs/method.md §9, "Stepping aside"); ``lateral=None`` gives path candidates only; the
    setup keeps the robot's own policy, without them."""
    diagram, setup = build_team_diagram(_pair(), warm=False)
    team = diagram.GetSubsystemByName(TEAM_SELECTOR)
    for name, member in zip(("a", "c"), setup.members, strict=True):
        policy = team.member(name).policy
        assert policy.lateral is TEAM_LATERAL and member.policy.lateral is None
        assert policy.path is member.policy.path
    diagram, setup = build_team_diagram(_pair(), warm=False, lateral=None)
    assert setup.member("a").cycle(diagram).policy.lateral is None


def test_a_team_of_two_selector_periods_is_refused():
    with pytest.raises(ScenarioError, match=r"one selector period, got a 0.0333333 s, c 0.1 s"):
        team_period(("a", "c"), [_Framed(None), _Framed(0.1)], None)


def _port_sizes(ports) -> dict:
    """``{name: size}`` of ``ports`` (0 for an abstract port)."""
    return {p.get_name(): p.size() for p in ports}


@dataclasses.dataclass
class _Framed:
    """A stand-in robot model with an estimator frame of ``frame_period`` s (None: none)."""

    frame_period: float | None


def test_build_diagram_refuses_a_team_and_names_the_team_builder():
    with pytest.raises(ScenarioError, match="build_team_diagram"):
        build_diagram(load_scenario("swap-4"))


def test_robot_distance_in_the_summary_against_the_logged_positions():
    """Oracle: the least surface distance between the two robots from their logged true
    positions (numpy, independent of ``team.robot_distances``), to 1e-12 m."""
    result = run_scenario(_pair().with_overrides(duration=4.0), seed=3)
    a, c = result.members
    n = min(len(a.times), len(c.times))
    np.testing.assert_array_equal(a.times[:n], c.times[:n])  # one simulator, same steps
    gap = np.linalg.norm(a.positions[:n] - c.positions[:n], axis=1) - 0.4
    summary = result.summary
    assert summary["min_robot_distance_m"] == pytest.approx(gap.min(), abs=1e-12)
    assert summary["robot_robot_collisions"] == int(gap.min() < 0)
    assert [r["name"] for r in summary["robots"]] == ["a", "c"]
    assert summary["collided"] is (gap.min() < 0 or a.summary["collided"])


def test_robot_distances_shape_and_diagonal():
    q = np.array([[[0.0, 0.0]], [[1.0, 0.0]], [[0.0, 2.0]]])  # 3 robots, 1 sample
    gaps = robot_distances(q, [0.1, 0.2, 0.3])
    assert gaps.shape == (3, 3, 1) and np.isinf(gaps[0, 0, 0])
    assert gaps[0, 1, 0] == pytest.approx(0.7) and gaps[2, 0, 0] == pytest.approx(1.6)


def test_head_on_pair_neither_collides():
    """Two robots head-on on one line: with the broadcasts neither runs into the other (the
    pair is tested at its budget; 3 seeds, 8 s each)."""
    for seed in range(3):
        s = run_scenario(_pair(0.5).with_overrides(duration=8.0), seed=seed).summary
        assert s["robot_robot_collisions"] == 0 and not s["collided"]
        assert s["min_robot_distance_m"] > 0.0


def test_team_sweep_rows_one_per_robot(tmp_path):
    rows = sweep(
        _pair().with_overrides(duration=2.0), seeds=2, progress=False, out=tmp_path / "t.csv"
    )
    assert [(r["seed"], r["robot"]) for r in rows] == [(0, "a"), (0, "c"), (1, "a"), (1, "c")]
    header = (tmp_path / "t.csv").read_text().splitlines()[0].split(",")
    assert header[:3] == ["scenario", "seed", "robot"]
    assert "min_robot_distance_m" in header


def test_team_sweep_resumes_a_seed_cut_between_its_robots_rows(tmp_path):
    """A kill between a run's robot rows leaves a seed half written: the resumed sweep reruns
    that seed, keeps the whole seeds as written (timings included) and ends with the
    uninterrupted CSV, every (seed, robot) once."""
    scenario = _pair().with_overrides(duration=1.0)
    whole = tmp_path / "whole.csv"
    rows = sweep(scenario, seeds=3, progress=False, out=whole)
    lines = whole.read_text().splitlines(keepends=True)  # header, 6 rows in order
    cut = tmp_path / "cut.csv"
    # seed 2 whole, then seed 0's first robot only, then a line cut off mid-cell
    cut.write_text("".join(lines[:1] + lines[5:7] + lines[1:2]) + lines[2][:25])
    meta_path(cut).write_text(meta_path(whole).read_text())  # its provenance
    again = sweep(scenario, seeds=3, progress=False, out=cut, resume=True)
    assert strip_timing(again) == strip_timing(rows)
    assert again[4:] == read_sweep_csv(whole)[4:]  # seed 2 not rerun: its timings as written
    assert strip_timing(read_sweep_csv(cut)) == strip_timing(read_sweep_csv(whole))
    assert cut.read_text().splitlines()[0] == whole.read_text().splitlines()[0]  # the header


def test_team_sweep_resume_refuses_a_robot_row_twice(tmp_path):
    scenario = _pair().with_overrides(duration=1.0)
    out = tmp_path / "twice.csv"
    sweep(scenario, seeds=1, progress=False, out=out)
    lines = out.read_text().splitlines(keepends=True)
    out.write_text("".join(lines + lines[1:2]))
    with pytest.raises(LQGObsError, match=r"seed 0 has a robot's row twice"):
        sweep(scenario, seeds=1, progress=False, out=out, resume=True)


def test_one_robot_rows_have_no_robot_column():
    (row,) = sweep(load_scenario("disc").with_overrides(duration=1.0), seeds=1, progress=False)
    assert "robot" not in row and "robot_robot_collisions" not in row


def _disc_limited(acceleration: float):
    """The disc scenario (6 s) with its robot's acceleration bound set to ``acceleration``."""
    base = load_scenario("disc").with_overrides(duration=6.0)
    spec = RobotSpec(base.robot.type, base.robot.radius, {"limits": {"acceleration": acceleration}})
    return with_robots(base, (dataclasses.replace(base.robots[0], spec=spec),))


def test_input_limited_run_saturates_and_reports_the_limit():
    """A planar disc run with a tight acceleration bound (0.8 m/s²): the saturation sits
    between the controller and both the plant and the estimator, the monitor counts the
    commanded input per control cycle, and the applied input never exceeds the bound."""
    limited = _disc_limited(0.8)
    diagram, _ = build_diagram(limited)
    names = {s.get_name() for s in diagram.GetSystems()}
    assert {"input_saturation", "input_limit_monitor"} <= names
    s = run_scenario(limited, seed=0).summary
    assert 0.0 < s["max_input"] and s["max_applied_acceleration"] <= 0.8 + 1e-12
    assert s["input_over_limit_fraction"] == pytest.approx(
        s["input_over_limit_cycles"] / s["cycles"], abs=1e-12
    )


def test_input_limited_run_stays_within_the_bound_most_cycles():
    """With the limits certified, the fraction of cycles whose command is beyond 0.8 m/s²
    stays below p = 0.01 plus three binomial standard errors of the cycle count,
    3·sqrt(p(1 − p)/K) (0.022 for K = 180 cycles)."""
    limited = _disc_limited(0.8)
    s = run_scenario(limited, seed=0).summary
    tol = 3 * np.sqrt(0.01 * 0.99 / s["cycles"])
    assert s["input_over_limit_fraction"] <= limited.p + tol


@pytest.mark.slow
def test_head_on_pair_on_one_line_passes():
    """Two robots head-on on one straight line (no keep-right kink): each steps to its right
    of the other and both reach their goals (at them at the end: arrived within the 0.2 m
    tolerance and not left beyond the holding radius since, ``simulate.goal_hold_radius``),
    with no collision (2 seeds, up to 20 s each; the run ends once both have held their
    goals for ``GOAL_HOLD_S``)."""
    rows = sweep(
        _pair(0.0).with_overrides(duration=20.0), seeds=2, progress=False, stall_seconds=None
    )
    assert len(rows) == 4
    assert all(r["reached_goal"] for r in rows)
    assert not any(r["collided"] for r in rows)
    assert all(r["robot_robot_collisions"] == 0 for r in rows)


@pytest.mark.slow
@pytest.mark.parametrize(
    ("name", "seeds"),
    [("swap-4", 2), ("quad-swap", 2), ("swap-8", [0]), ("swap-8", [1])],
)
def test_swaps_have_no_collision_of_any_kind(name, seeds):
    """Seeded runs through the robots' meeting at the centre (the window, for the two
    quadrotors), at the scenario's full duration (30 s, swap-8 40 s; the run ends once every
    robot has held its goal for ``GOAL_HOLD_S`` at once): every robot reaches its goal (at it
    at the end:
    arrived within the tolerance, not left beyond the holding radius since,
    ``simulate.goal_hold_radius``), with no collision of any kind (robot–obstacle
    or robot–robot). The robots step aside to their right (docs/method.md §9, "Stepping
    aside"); the quadrotor that yields steps aside before the wall. The default stall cut-off
    (3 s) is on: a robot that holds its goal as target counts as arriving while its stationary
    spread (planar: σ ≈ 0.26 m a coordinate) keeps it just outside the 0.2 m tolerance, so
    only robots that truly stop short end a run early. Two seeds of swap-4 and quad-swap;
    swap-8 (eight robots, the costliest run) seeds 0 and 1 as two cases, serially (the
    suite's worker is one core): the rates over 1,000 seeds are checked from the recorded
    sweeps (tests/test_sweep_results.py).

    swap-8 with the robots' default limits (2 m/s) needs the team's rules for giving way
    (docs/method.md §9, "Giving way at the goal", "Gridlock"): the robots that arrive first
    hold their goals on the ring (3.06 m apart), and a robot still outside the ring needs
    more room than two parked neighbours leave; without the rules 7 of 8 arrive on seed 0
    and 6 of 8 on seed 1."""
    scenario = load_scenario(name)
    rows = sweep(scenario, seeds=seeds, progress=False, engine="serial")
    count = seeds if isinstance(seeds, int) else len(seeds)
    assert len(rows) == count * len(scenario.robots)
    assert all(r["reached_goal"] for r in rows)
    assert not any(r["collided"] for r in rows)
    assert all(r["robot_robot_collisions"] == 0 for r in rows)


def test_team_statistics_count_runs_not_robots():
    """A team's rows (one per robot) are merged per seed before the statistics: a run
    collided when any robot did or two robots touched, reached its goal when every robot
    did (then at the last robot's time); the bound is over runs (0 of 2 → 1 − 0.05^(1/2)),
    and a world without obstacles has no clearance distribution (strict JSON: None)."""
    from lqgobs_drake.analysis.statistics import upper_bound
    from lqgobs_drake.analysis.sweep import format_statistics, sweep_statistics

    def row(seed, robot, **kw):
        base = {
            "seed": seed, "robot": robot, "collided": False, "reached_goal": True,
            "time_to_goal_s": 3.0, "min_clearance_m": float("inf"), "blocked_cycles": 1,
            "selector_ms_p95": 2.0, "robot_robot_collisions": 0, "min_robot_distance_m": 0.5,
            "overrun_cycles": 0,
        }  # fmt: skip
        return {**base, **kw}

    rows = [
        row(0, "a"), row(0, "b", time_to_goal_s=7.5, blocked_cycles=4),
        row(1, "a", reached_goal=False, time_to_goal_s=None, min_robot_distance_m=0.2),
        row(1, "b", overrun_cycles=3),
        row(2, "a", robot_robot_collisions=1, min_robot_distance_m=-0.01),
        row(2, "b", robot_robot_collisions=1, min_robot_distance_m=-0.01),
    ]  # fmt: skip
    stats = sweep_statistics(rows)
    assert (stats["runs"], stats["robot_runs"]) == (3, 6)
    assert stats["collisions"] == 1 and stats["collision_seeds"] == [2]
    assert stats["collision_rate_upper95"] == pytest.approx(upper_bound(1, 3))
    assert stats["goal_rate"] == pytest.approx(2 / 3)
    # The runs that reached: seed 0 at its last robot's 7.5 s, seed 2 at 3.0 s.
    assert stats["time_to_goal_s"] == pytest.approx(5.25)
    assert stats["blocked_cycles"] == {"total": 9, "mean": 3.0, "max": 5}
    assert stats["faults"]["overrun_cycles"] == 3
    assert stats["min_clearance_m"]["min"] is None
    assert stats["min_robot_distance_m"]["min"] == -0.01
    assert stats["min_robot_distance_m"]["max"] == 0.5
    text = format_statistics(stats)
    assert "3 runs: 1 collided" in text and "min clearance: none" in text
    assert "6 robot runs" in text
    # One robot alone: no merge, every row a run.
    single = [{k: v for k, v in row(seed, "").items() if k != "robot"} for seed in (0, 1)]
    alone = sweep_statistics(single)
    assert alone["runs"] == 2 and "robot_runs" not in alone
