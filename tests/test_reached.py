"""A robot has reached its goal when it is at it at the end of the run and has been for the
run's last ``GOAL_HOLD_S`` (``simulate.final_arrival``); a robot is stalled when a stall lasts
at the end of the run, and the stall fields describe the latest stall. Pure logic on
synthetic trajectories, checked against brute-force oracles and hand-worked sequences, and one
short simulation that checks the monitor and the summary agree."""

from __future__ import annotations

import numpy as np
import pytest

from lqgobs_drake.cli import build_parser
from lqgobs_drake.cli.run import team_line
from lqgobs_drake.core.selection.selection import GuidingPath
from lqgobs_drake.scenario import scenario_from_dict
from lqgobs_drake.simulate import (
    GOAL_HOLD_S,
    ROBOT_FIELDS,
    STATUS_FIELDS,
    GoalWatch,
    StallDetector,
    final_arrival,
    goal_departures,
    observe,
    run_scenario,
    summarise,
    team_done,
)

TOL = 0.3


def brute_states(distances, tolerance, leave):
    """The oracle's state per sample: at the goal from a sample within ``tolerance`` until
    one beyond ``leave`` (written out sample by sample, no shared code with the package)."""
    out, at = [], False
    for d in distances:
        if at:
            at = d <= leave
        else:
            at = d <= tolerance
        out.append(at)
    return out


def brute_final_arrival(times, distances, tolerance, hold, leave=None):
    """The oracle: the start of the run of at-goal states that lasts to the end, if it lasted
    ``hold``."""
    leave = tolerance if leave is None else leave
    states = brute_states(distances, tolerance, leave)
    n = len(times)
    for i in range(n):
        if all(states[i:]) and (i == 0 or not states[i - 1]):
            return times[i] if times[-1] - times[i] >= hold else None
    return None


def brute_departures(distances, tolerance, leave=None):
    leave = tolerance if leave is None else leave
    states = brute_states(distances, tolerance, leave)
    return sum(1 for i in range(1, len(states)) if states[i - 1] and not states[i])


def random_run(rng, n):
    """Uneven ascending times (s) from 0 and distances (m) that wander across ``TOL``."""
    times = np.concatenate([[0.0], np.cumsum(rng.uniform(0.001, 0.3, n - 1))])
    distances = np.abs(TOL + np.cumsum(rng.normal(0.0, 0.08, n)))
    return times, distances


@pytest.mark.parametrize("leave", [None, TOL + 0.25])
def test_final_arrival_and_departures_match_the_brute_force_oracle(leave):
    """500 seeded random sequences (1 to 60 samples, holds 0 to 2 s), with the goal left at
    its tolerance or only beyond a larger holding radius: the vectorised rule, the
    brute-force search and the online ``GoalWatch`` fed sample by sample agree exactly (the
    same comparisons of the same floats: no tolerance)."""
    rng = np.random.default_rng(0)
    reached = 0
    for _ in range(500):
        times, distances = random_run(rng, int(rng.integers(1, 61)))
        hold = float(rng.choice([0.0, 0.5, GOAL_HOLD_S, 2.0]))
        want = brute_final_arrival(times, distances, TOL, hold, leave)
        assert final_arrival(times, distances, TOL, hold, leave) == want
        departures = brute_departures(distances, TOL, leave)
        assert goal_departures(distances, TOL, leave) == departures
        watch = GoalWatch(TOL, hold, leave)
        for t, d in zip(times, distances, strict=True):
            watch.update(t, d)
        assert watch.departures == departures
        assert watch.held(times[-1]) == (want is not None)
        if want is not None:
            assert watch.entered_at == want
            reached += 1
    assert 50 < reached < 450  # both outcomes are exercised


def test_a_robot_that_wanders_within_the_holding_radius_stays_at_its_goal():
    """Arrive within the tolerance, then wander out to 0.5 m and back (a parked robot's
    spread) and end 0.45 m off: with the goal left only beyond 0.6 m it has reached its goal
    at its first arrival, without a departure; at the tolerance alone it left three times
    and, ending outside, has not. Beyond the holding radius it has left."""
    t = np.arange(0.0, 10.01, 0.5)
    d = np.where(t < 2.0, 2.0, np.where(np.arange(t.size) % 3 == 0, 0.5, 0.1))
    d[-1] = 0.45
    assert final_arrival(t, d, TOL, leave=0.6) == 2.0 and goal_departures(d, TOL, 0.6) == 0
    assert final_arrival(t, d, TOL) is None and goal_departures(d, TOL) == 6
    d[10] = 0.61  # one sample beyond the holding radius at 5 s: left, back at 5.5 s
    assert final_arrival(t, d, TOL, leave=0.6) == 5.5 and goal_departures(d, TOL, 0.6) == 1
    # A holding radius below the tolerance is the tolerance.
    assert final_arrival(t, d, TOL, leave=0.1) == final_arrival(t, d, TOL)


def test_the_holding_radius_holds_a_parked_robots_spread():
    """The planar robot parked at the disc world's goal for 20 s (the run continued after
    arrival): the share of its logged true positions within ``goal_hold_radius`` matches
    ``HOLD_COVERAGE`` of its stationary spread. Independent of the tables the radius is
    computed from: the simulated noise, filter and LQR. The samples are strongly correlated
    (about 250 a second, the loop's time constant about a second), so the tolerance is wide:
    at least 0.98 of the time (0.999 claimed), and the radius is larger than the 0.15 m
    tolerance; the robot never left its goal and has reached it at the end."""
    from lqgobs_drake import load_scenario
    from lqgobs_drake.simulate import HOLD_COVERAGE, goal_hold_radius

    disc = load_scenario("disc").with_overrides(duration=30.0)
    result = run_scenario(disc, seed=1, stop_at_goal=False, stall_seconds=None)
    radius = goal_hold_radius(disc.robot_model(), disc)
    assert radius > 4 * disc.goal_tolerance and HOLD_COVERAGE == 0.999
    parked = result.times > 10.0  # the robot arrives by 6 s (seed 1)
    distance = np.linalg.norm(result.positions[parked] - disc.goal, axis=1)
    assert (distance <= disc.goal_tolerance).mean() < 0.5  # in and out of the tolerance
    assert (distance <= radius).mean() >= 0.98
    assert result.summary["reached_goal"] and result.summary["left_goal_count"] == 0


def test_hand_worked_sequences():
    t = np.arange(0.0, 9.01, 0.5)  # 0, 0.5, ..., 9 s
    # Arrive at 2 s, leave at 4 s, return at 6 s and stay: reached at the return.
    d = np.where((t >= 2.0) & (t < 4.0) | (t >= 6.0), 0.1, 1.0)
    assert final_arrival(t, d, TOL) == 6.0 and goal_departures(d, TOL) == 1
    # Arrive at 2 s and drift away for good: not reached, one departure.
    d = np.where((t >= 2.0) & (t < 4.0), 0.1, 1.0)
    assert final_arrival(t, d, TOL) is None and goal_departures(d, TOL) == 1
    # The final stay starts 0.5 s before the end: too short; exactly GOAL_HOLD_S: reached.
    assert final_arrival(t, np.where(t >= 8.5, 0.1, 1.0), TOL) is None
    assert final_arrival(t, np.where(t >= 9.0 - GOAL_HOLD_S, 0.1, 1.0), TOL) == 8.0
    # At the goal from the first sample: reached at 0 s; NaN and the empty run are not.
    assert final_arrival(t, np.full(t.shape, 0.1), TOL) == 0.0
    assert final_arrival(t, np.where(t == 9.0, np.nan, 0.1), TOL) is None
    assert final_arrival([], [], TOL) is None and goal_departures([], TOL) == 0
    # On the tolerance counts as at the goal.
    assert final_arrival(t, np.full(t.shape, TOL), TOL) == 0.0


def scenario(**extra):
    return scenario_from_dict(
        {
            "name": "reach",
            "robot": {"type": "planar", "radius": 0.1},
            "start": [0.0, 0.0],
            "path": [[0.0, 0.0], [4.0, 0.0]],
            "obstacles": [{"type": "disc", "center": [0.0, 3.0], "radius": 0.2}],
            "duration": 10.0,
            **extra,
        },
        "reach.yaml",
    )


def summary_of(sc, times, positions):
    """``summarise`` of a synthetic log: clearance 1 m throughout, no control cycle."""
    status = np.zeros((0, len(STATUS_FIELDS)))
    return summarise(sc, 0, np.asarray(times), np.asarray(positions), np.ones(len(times)), status)


def test_summary_reports_the_final_stay_and_distance():
    """The summary of a synthetic log: the robot reaches the goal (4, 0) at 3 s, is pushed
    3 m away at 5 s, and either stays there (not reached, 3 m short) or comes back at 8 s
    (reached at 8 s). Distances are exact in binary (0 and 3 m)."""
    sc = scenario(goal_tolerance=TOL)
    times = np.arange(0.0, 10.01, 0.25)
    away = np.where(times < 3.0, 0.0, np.where(times < 5.0, 4.0, 1.0))
    positions = np.stack([away, np.zeros_like(times)], axis=1)
    s = summary_of(sc, times, positions)
    assert not s["reached_goal"] and s["time_to_goal_s"] is None
    assert s["final_distance_to_goal_m"] == 3.0 and s["left_goal_count"] == 1
    assert s["first_arrival_s"] == 3.0
    back = np.where(times >= 8.0, 4.0, away)
    s = summary_of(sc, times, np.stack([back, np.zeros_like(times)], axis=1))
    assert s["reached_goal"] and s["time_to_goal_s"] == 8.0
    assert s["final_distance_to_goal_m"] == 0.0 and s["left_goal_count"] == 1
    assert s["first_arrival_s"] == 3.0
    s = summary_of(sc, times, np.zeros((times.size, 2)))  # never there
    assert s["first_arrival_s"] is None and s["left_goal_count"] == 0
    assert s["final_distance_to_goal_m"] == 4.0 and not s["reached_goal"]


PATH = GuidingPath([[0.0, 0.0], [4.0, 0.0]], 0.1)
GOAL = np.array([4.0, 0.0])


def watch_run(times, xs, seconds=3.0, tolerance=TOL):
    """Feed a straight-line trajectory ``xs`` (m along the path) through ``observe`` as a
    monitor does (no free candidate held), close the detector at the end; returns the goal
    summary of the same samples and the stall summary."""
    goal, detector = GoalWatch(tolerance), StallDetector(PATH, seconds)
    for t, x in zip(times, xs, strict=True):
        q = np.array([x, 0.0])
        _, began = observe(goal, detector, t, q, float(np.linalg.norm(q - GOAL)), lambda: -1)
        if began:
            detector.explain(f"stall at {t:g} s")
    detector.close(times[-1])
    distances = np.abs(np.asarray(xs) - GOAL[0])
    return final_arrival(times, distances, tolerance), detector.summary()


#: Samples every 0.25 s (exact in binary, so the detector's comparisons of elapsed seconds
#: with ``stall_seconds`` are exact).
STEP = 0.25


def jumps(duration, moves):
    """Times every ``STEP`` to ``duration`` (s) and positions (m along the path) that jump to
    ``x`` at each ``(t, x)`` of ``moves`` and stay there (0 m before the first)."""
    times = np.arange(0.0, duration + STEP / 2, STEP)
    xs = np.zeros_like(times)
    for t, x in moves:
        xs[times >= t] = x
    return times, xs


def test_an_overcome_stall_is_not_a_stall_at_the_end():
    """Parked at x = 1 m from 1 s (its last progress), seen stalled 3 s later (the first
    sample beyond: 4.25 s), on to the goal at 6 s and there to the end at 10 s: reached at
    6 s, not stalled; the stall fields are the overcome stall's, 5 s long (1 s to 6 s)."""
    reached, s = watch_run(*jumps(10.0, [(1.0, 1.0), (6.0, 4.0)]))
    assert reached == 6.0 and not s["stalled"]
    assert s["stall_count"] == 1 and s["stall_time_s"] == 4.25
    assert s["stall_position"] == [1.0, 0.0] and s["stall_reason"] == "stall at 4.25 s"
    assert s["stalled_s"] == 5.0


def test_a_robot_pushed_off_its_goal_stalls_again():
    """At the goal from 1 s, pushed back to x = 2 m at 5 s and parked there to the end at
    12 s: not reached, stalled. Its last progress is its last sample at the goal (4.75 s: a
    push back is no progress), so the stall is seen at 8 s and lasts 7.25 s to the end."""
    reached, s = watch_run(*jumps(12.0, [(1.0, 4.0), (5.0, 2.0)]))
    assert reached is None and s["stalled"] and s["stall_count"] == 1
    assert s["stall_position"] == [2.0, 0.0] and s["stall_time_s"] == 8.0
    assert s["stalled_s"] == 7.25 and s["stall_reason"] == "stall at 8 s"


def test_the_latest_of_several_stalls_is_reported():
    """Parked at 1 m (1-5 s, seen at 4.25 s) and at 2 m (5-10 s, seen at 8.25 s), then at the
    goal from 10 s to 16 s: reached, not stalled, two stalls of 4 s and 5 s; the second's
    time, position and reason are reported."""
    reached, s = watch_run(*jumps(16.0, [(1.0, 1.0), (5.0, 2.0), (10.0, 4.0)]))
    assert reached == 10.0 and not s["stalled"] and s["stall_count"] == 2
    assert s["stall_position"] == [2.0, 0.0] and s["stall_time_s"] == 8.25
    assert s["stall_reason"] == "stall at 8.25 s" and s["stalled_s"] == 9.0


def test_reached_and_stalled_exclude_each_other_on_random_runs():
    """300 seeded random walks along the path that stop, go on, are pushed back 1.5 m now
    and then, and visit the goal: a run that reached its goal (``final_arrival`` of the
    samples the monitor saw) is never stalled, and a stall that lasts at the end is reported
    with its reason. Both outcomes, and robots that left their goal, are exercised."""
    rng = np.random.default_rng(1)
    seen = {"reached": 0, "stalled": 0, "left": 0}
    for _ in range(300):
        n = int(rng.integers(40, 200))
        times = np.concatenate([[0.0], np.cumsum(rng.uniform(0.02, 0.2, n - 1))])
        moving = rng.random(n) < rng.uniform(0.3, 1.0)
        steps = np.where(moving, rng.normal(0.15, 0.1, n), 0.0)
        steps[rng.random(n) < 0.02] = -1.5
        xs = np.clip(np.cumsum(steps), 0.0, 4.0)
        reached, s = watch_run(times, xs, seconds=1.0)
        assert not (reached is not None and s["stalled"])
        if s["stalled"]:
            assert s["stall_reason"].startswith("stall at")
        seen["reached"] += reached is not None
        seen["stalled"] += s["stalled"]
        seen["left"] += goal_departures(np.abs(xs - GOAL[0]), TOL) > 0
    assert min(seen.values()) > 20


def test_team_line_and_robot_fields_give_the_final_distance():
    assert {"final_distance_to_goal_m", "first_arrival_s", "left_goal_count"} <= set(ROBOT_FIELDS)
    robot = {
        "name": "f", "reached_goal": False, "time_to_goal_s": None, "collided": False,
        "final_distance_to_goal_m": 3.04, "stalled": False, "overrun_cycles": 0,
    }  # fmt: skip
    summary = {
        "scenario": "six", "seed": 0, "p": 0.01, "noise_scale": 1.0, "collided": False,
        "robot_robot_collisions": 0, "min_robot_distance_m": 0.5, "selector_ms_median": 1.0,
        "selector_ms_p95": 2.0, "overrun_cycles": 0,
        "robots": [robot, {**robot, "name": "g", "reached_goal": True, "time_to_goal_s": 5.5}],
    }  # fmt: skip
    line = team_line(summary)
    assert "f goal not reached (3.04 m off)" in line and "g at goal 5.50 s" in line
    # An older summary without the final distance: the note alone.
    del robot["final_distance_to_goal_m"]
    assert "f goal not reached," in team_line(summary)


def test_the_run_help_states_the_hold(capsys):
    with pytest.raises(SystemExit):
        build_parser().parse_args(["run", "--help"])
    assert f"for its last {GOAL_HOLD_S:g} s;" in " ".join(capsys.readouterr().out.split())


def test_a_run_stopped_at_the_goal_has_reached_it():
    """A free straight run with a goal tolerance well beyond the planar robot's rest spread
    (0.6 m against about 0.26 m a coordinate): the monitor ends the run when the robot has
    been at its goal for GOAL_HOLD_S, and the summary, from the logged samples, agrees: the
    run lasted exactly that long after the final arrival (the same samples: no tolerance)."""
    s = run_scenario(scenario(goal_tolerance=0.6), seed=0).summary
    assert s["reached_goal"] and not s["stalled"] and s["simulated_s"] < 10.0
    assert s["simulated_s"] - s["time_to_goal_s"] == pytest.approx(GOAL_HOLD_S, abs=0.05)
    assert s["simulated_s"] - s["time_to_goal_s"] >= GOAL_HOLD_S
    assert s["final_distance_to_goal_m"] <= 0.6
    # Without stop_at_goal the run lasts its duration; reached or not, the summary tells the
    # truth about the end: reached means every logged sample of the last GOAL_HOLD_S within
    # the goal's holding radius (goal_hold_radius: its rest spread, beyond the tolerance), and a
    # robot at its goal is not stalled.
    result = run_scenario(scenario(goal_tolerance=0.6), seed=0, stop_at_goal=False)
    s = result.summary
    assert s["simulated_s"] == pytest.approx(10.0)
    d = np.linalg.norm(result.positions - result.scenario.goal, axis=1)
    last = result.times >= result.times[-1] - GOAL_HOLD_S
    leave = s["goal_hold_radius_m"]
    assert leave >= 0.6
    if s["reached_goal"]:
        assert np.all(d[last] <= leave) and not s["stalled"]
    assert s["final_distance_to_goal_m"] == pytest.approx(d[-1], abs=1e-12)


def test_a_team_ends_when_every_robot_has_held_its_goal_at_once():
    """Robot a at its goal from 1 s, b from 2 s; a is pushed off at 2.5 s and is back at 3 s:
    the team is done at 4 s (a's stay since 3 s has lasted GOAL_HOLD_S), not at 3 s (b's
    first second; a is away). Without stop_at_goal it is never done at the goal; a standstill
    of stop_on_stall seconds since the last movement or arrival (3 s) ends it too."""
    from types import SimpleNamespace

    a = SimpleNamespace(goal=GoalWatch(TOL), last_progress=3.0)
    b = SimpleNamespace(goal=GoalWatch(TOL), last_progress=2.0)
    done = {}
    for t in np.arange(0.0, 6.01, 0.25):
        a.goal.update(t, 0.0 if 1.0 <= t < 2.5 or t >= 3.0 else 1.0)
        b.goal.update(t, 0.0 if t >= 2.0 else 1.0)
        for stop in (True, False):
            why = team_done([a, b], t, stop, None)
            if why is not None:
                done.setdefault(stop, (t, why))
    assert done == {True: (3.0 + GOAL_HOLD_S, "every robot at its goal")}
    assert team_done([a, b], 6.0, False, 3.0) is None  # 3 s since a's arrival: not beyond
    assert team_done([a, b], 6.25, False, 3.0) == "the team stalled"


def test_a_team_robot_that_leaves_its_goal_is_watched_to_the_end():
    """Robot a parks on its goal (2, 0), which lies on robot b's path; as b passes, a is
    displaced beyond its 0.5 m tolerance and comes back. a's final arrival is after its
    first, the logged distances confirm it left and stayed for the last GOAL_HOLD_S, and the
    run ended once both robots had been at their goals that long at once (the first sample
    from then: integrator steps are < 0.05 s). Seed 0, one 7 s run."""
    robots = [
        {"name": "a", "start": [2.0, -1.5], "path": [[2.0, -1.5], [2.0, 0.0]]},
        {"name": "b", "start": [-3.0, 0.0], "path": [[-3.0, 0.0], [6.0, 0.0]]},
    ]
    team = scenario_from_dict(
        {
            "name": "pass-by",
            "robots": [{**r, "type": "planar", "radius": 0.4} for r in robots],
            "obstacles": [{"type": "disc", "center": [0.0, 5.0], "radius": 0.2}],
            "duration": 16.0,
            "goal_tolerance": 0.5,
        },
        "pass-by.yaml",
    )
    result = run_scenario(team, seed=0)
    s = result.summary
    assert s["reached_goal"] and not s["collided"]
    left = 0
    for member, entry in zip(result.members, s["robots"], strict=True):
        assert entry["reached_goal"] and not entry["stalled"]
        d = np.linalg.norm(member.positions - member.scenario.goal, axis=1)
        t = member.times
        assert np.all(d[t >= t[-1] - GOAL_HOLD_S] <= 0.5)
        assert entry["final_distance_to_goal_m"] == pytest.approx(d[-1], abs=1e-12)
        away = np.any(d[(t > entry["first_arrival_s"]) & (t < entry["time_to_goal_s"])] > 0.5)
        assert away == (entry["left_goal_count"] > 0)
        left += entry["left_goal_count"] > 0
    assert left >= 1  # the pass-by displaced a robot from its goal
    last_arrival = max(entry["time_to_goal_s"] for entry in s["robots"])
    assert GOAL_HOLD_S <= s["simulated_s"] - last_arrival < GOAL_HOLD_S + 0.05
    assert s["simulated_s"] < 16.0
