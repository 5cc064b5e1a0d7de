"""No silent parking: a run that stops progressing along its guiding path before the goal is
reported as stalled, with when, where, why and for how long in all; the run goes on (the
robot may wait and reach its goal), and ends at a stall only with ``stop_on_stall``
(``simulate.run_scenario``)."""

from __future__ import annotations

import numpy as np
import pytest

from lqgobs_drake.core.selection.selection import GuidingPath
from lqgobs_drake.errors import LQGObsError
from lqgobs_drake.scenario import scenario_from_dict
from lqgobs_drake.simulate import (
    STALL_PROGRESS_TOLERANCE,
    StallDetector,
    moving_name,
    path_arc_length,
    run_scenario,
)

#: A wall across the guiding path (its face at x = 1.9 m); obstacles[1] is a far disc.
WALL = {"type": "box", "center": [2.0, 0.0], "size": [0.2, 4.0]}
FAR = {"type": "disc", "center": [0.0, 3.0], "radius": 0.2}


def scenario(obstacles, duration=8.0):
    """A straight 4 m path; the goal tolerance (0.6 m) is well beyond the planar robot's rest
    spread at its goal (about 0.26 m a coordinate), so a robot that gets there stays there for
    ``GOAL_HOLD_S`` and has reached it."""
    return scenario_from_dict(
        {
            "name": "stall",
            "robot": {"type": "planar", "radius": 0.1},
            "start": [0.0, 0.0],
            "path": [[0.0, 0.0], [4.0, 0.0]],
            "obstacles": obstacles,
            "duration": duration,
            "goal_tolerance": 0.6,
        },
        "stall.yaml",
    )


def test_path_arc_length_against_hand_projection():
    path = GuidingPath([[0.0, 0.0], [2.0, 0.0], [2.0, 3.0]], 0.1)
    # Hand-computed projections: onto the first segment, the corner, the second segment.
    assert path_arc_length(path, [1.2, -0.4]) == pytest.approx(1.2, abs=1e-12)
    assert path_arc_length(path, [2.5, -0.5]) == pytest.approx(2.0, abs=1e-12)
    assert path_arc_length(path, [2.3, 1.7]) == pytest.approx(3.7, abs=1e-12)
    assert path_arc_length(path, [9.0, 9.0]) == pytest.approx(5.0, abs=1e-12)


def test_detector_counts_progress_beyond_the_tolerance_only():
    path = GuidingPath([[0.0, 0.0], [4.0, 0.0]], 0.1)
    det = StallDetector(path, 3.0)
    assert not det.update(0.0, [0.0, 0.0], -1)
    # Wobbling by less than the tolerance for 3 s is no progress.
    wobble = 0.9 * STALL_PROGRESS_TOLERANCE
    assert not det.update(2.0, [wobble, 0.0], -1)
    assert not det.update(3.0, [0.0, 0.0], -1)
    assert det.update(3.01, [wobble, 0.0], -1)
    assert det.stalled_at == pytest.approx(3.01) and det.progress == 0.0
    # A new free candidate further along is progress, even with the robot at rest.
    det = StallDetector(path, 3.0)
    det.update(0.0, [0.0, 0.0], 5)
    assert not det.update(2.9, [0.0, 0.0], 10)
    assert not det.update(5.8, [0.0, 0.0], 10)
    assert det.update(5.91, [0.0, 0.0], 10)
    assert det.progress == pytest.approx(1.0)  # candidate 10 at 1.0 m
    with pytest.raises(LQGObsError, match="stall_seconds"):
        StallDetector(path, 0.0)


def test_path_through_a_wall_stalls_and_says_which_obstacle():
    result = run_scenario(scenario([FAR, WALL]), seed=1, stop_on_stall=3.0)
    s = result.summary
    assert s["stalled"] and not s["reached_goal"] and not s["collided"]
    # It parks in front of the wall (face at x = 1.9 m) and the run ends at the stall.
    x, y = s["stall_position"]
    assert 0.5 < x < 1.9 and abs(y) < 0.5
    assert s["stall_time_s"] >= 3.0
    # The run ends at the monitor call that saw the stall (integrator steps are < 0.05 s).
    assert s["simulated_s"] == pytest.approx(s["stall_time_s"], abs=0.05)
    assert s["simulated_s"] < 8.0
    assert s["stall_reason"] == (
        "the LQG-Obstacle of obstacles[1] covers every target ahead within 2 m"
    )
    assert np.isfinite(s["stall_time_s"])
    # One stall, from the last progress (3 s before it was seen) to the end.
    assert s["stall_count"] == 1
    assert s["stalled_s"] == pytest.approx(s["simulated_s"] - s["stall_time_s"] + 3.0, abs=0.05)


def test_by_default_a_stall_is_reported_and_the_run_goes_on():
    """The same wall without ``stop_on_stall``: the run lasts its whole duration, and the stall
    lasts from its last progress to the end (one stall: the wall never opens)."""
    s = run_scenario(scenario([FAR, WALL], duration=9.0), seed=1).summary
    assert s["stalled"] and not s["reached_goal"]
    assert s["simulated_s"] == pytest.approx(9.0)
    assert s["stall_count"] == 1
    # The stall was seen 3 s (stall_seconds) after its last progress, so it began then.
    assert s["stalled_s"] == pytest.approx(9.0 - s["stall_time_s"] + 3.0, abs=0.05)
    assert s["stall_reason"].startswith("the LQG-Obstacle of obstacles[1] covers")


def test_stop_on_stall_is_checked():
    with pytest.raises(LQGObsError, match=r"stop_on_stall \(1.0 s\) must be at least"):
        run_scenario(scenario([FAR]), stop_on_stall=1.0)
    with pytest.raises(LQGObsError, match="stop_on_stall must be > 0 s"):
        run_scenario(scenario([FAR]), stop_on_stall=float("nan"))
    with pytest.raises(LQGObsError, match="stall_seconds is None"):
        run_scenario(scenario([FAR]), stall_seconds=None, stop_on_stall=5.0)


def test_detector_counts_every_stall_and_its_length():
    """By hand: progress at 0 s, none until 5 s (a stall seen at 3.01 s, from 0 s), progress at
    5 s (it ends: 5 s long), none again until the run ends at 9.5 s (seen at 8.1 s, from 5 s:
    4.5 s long). In all 2 stalls and 9.5 s; the latest's time, position and reason are kept,
    and it lasts at the end: stalled. Ended by progress before the end instead: not."""
    path = GuidingPath([[0.0, 0.0], [4.0, 0.0]], 0.1)
    det = StallDetector(path, 3.0)
    assert not det.update(0.0, [0.0, 0.0], -1)
    assert det.update(3.01, [0.0, 0.0], -1)
    det.explain("first")
    assert not det.update(4.0, [0.0, 0.0], -1)  # the same stall goes on
    assert not det.update(5.0, [1.0, 0.0], -1)  # progress: it ends
    assert not det.stalled_now
    assert det.update(8.1, [1.0, 0.0], -1)
    det.explain("second")
    det.close(9.5)
    s = det.summary()
    assert det.stalls == [[0.0, 5.0], [5.0, 9.5]]
    assert s["stall_count"] == 2 and s["stalled_s"] == pytest.approx(9.5, abs=1e-12)
    assert s["stall_time_s"] == 8.1 and s["stall_position"] == [1.0, 0.0]
    assert s["stall_reason"] == "second" and s["stalled"]
    assert not det.update(9.6, [2.0, 0.0], -1)  # progress after the close
    det.close(9.6)
    s = det.summary()
    assert not s["stalled"] and s["stall_count"] == 2 and s["stall_reason"] == "second"


def test_free_run_does_not_stall_and_the_stall_can_be_disabled():
    s = run_scenario(scenario([FAR], duration=8.0), seed=0).summary
    assert s["reached_goal"] and not s["stalled"]
    assert s["stall_position"] is None and s["stall_reason"] is None and s["stall_time_s"] is None
    s = run_scenario(scenario([WALL], duration=5.0), seed=1, stall_seconds=None).summary
    assert not s["stalled"] and s["simulated_s"] == pytest.approx(5.0)


def test_without_stop_at_goal_a_stall_is_reported_and_the_run_goes_on():
    s = run_scenario(scenario([WALL], duration=8.0), seed=1, stop_at_goal=False).summary
    assert s["stalled"] and s["stall_time_s"] < 8.0 and s["simulated_s"] == pytest.approx(8.0)
    assert s["stall_reason"].startswith("the LQG-Obstacle of obstacles[0] covers")


#: A disc on the path (obstacles[1], after a static far one) until t = 9 s, gone north by
#: 10 s (timed waypoints).
MOVER = {
    "type": "disc", "center": [2.0, 0.0], "radius": 0.3,
    "waypoints": [[0.0, 2.0, 0.0], [9.0, 2.0, 0.0], [10.0, 2.0, 3.0]],
}  # fmt: skip


def test_a_robot_that_waits_for_a_moving_obstacle_reaches_its_goal_and_the_reason_names_it():
    """The robot parks before the disc (a stall, seen 3 s after its last progress), waits, and
    reaches the goal once the disc has gone: not stalled at the end, one stall overcome; the
    reason names the moving obstacle by its file entry (no static obstacle comes near the
    targets ahead: the far disc is 3 m off)."""
    s = run_scenario(scenario([FAR, MOVER], duration=16.0), seed=1).summary
    assert s["reached_goal"] and not s["collided"] and not s["stalled"]
    assert s["stall_time_s"] < 9.0 < s["time_to_goal_s"]
    assert s["stall_reason"] == (
        "the LQG-Obstacle of obstacles[1] covers every target ahead within 2 m"
    )
    # The stall lasts from the last progress (3 s before it was seen) until the robot moves
    # on (the disc's timed motion is known: targets it will have left are free before 9 s),
    # which is after it was seen and before the goal.
    assert s["stall_count"] == 1
    start = s["stall_time_s"] - 3.0
    assert s["stall_time_s"] < start + s["stalled_s"] < s["time_to_goal_s"]


def test_the_reason_names_a_peer_that_blocks_the_path():
    """Robot c parked 1.2 m ahead on robot a's path: a's reason names ``robot c``, in the world
    a's selector sees at that instant (its peers' broadcasts)."""
    from lqgobs_drake.simulate import explain_stall
    from lqgobs_drake.team import build_team_diagram

    robots = [
        {"name": "a", "start": [0.0, 0.0], "path": [[0.0, 0.0], [6.0, 0.0]]},
        {"name": "c", "start": [1.2, 0.0], "path": [[1.2, 0.0], [1.2, 4.0]]},
    ]
    team_scenario = scenario_from_dict(
        {
            "name": "blocked",
            "robots": [{**r, "type": "planar", "radius": 0.2} for r in robots],
            "obstacles": [FAR],
            "duration": 5.0,
        },
        "blocked.yaml",
    )
    diagram, team = build_team_diagram(team_scenario)
    context = diagram.CreateDefaultContext()
    a = team.member("a")
    reason = explain_stall(diagram, context, a, StallDetector(a.path, 3.0))
    assert reason == "the LQG-Obstacle of robot c covers every target ahead within 2 m"
    # A tracked obstacle's track is named by its file entry (diagram: track_obstacle_<i>).
    assert moving_name("track_obstacle_8") == "obstacles[8] (tracked)"
    assert moving_name("robot c") == "robot c"
