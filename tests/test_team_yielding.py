"""Giving way at the goal in a team run (docs/method.md §9, "Giving way at the goal"): robot a
arrives first at its goal, which lies in a corridor on robot b's straight path; without the
rule b waits behind a for ever, with it a steps into the niche it came from, b passes, and a
returns to its goal."""

from __future__ import annotations

import functools

import numpy as np

import lqgobs_drake.simulate as simulate
from lqgobs_drake import load_scenario
from lqgobs_drake.team import build_team_diagram

#: a comes down a niche (2.4 m wide) into a corridor (2.4 m wide, walls at y = ±1.2) to its
#: goal at the origin; b runs the corridor from west to east through that goal. a is first in
#: the file (3/4 of the pair's budget while neither holds its goal).
NICHE = """\
name: niche-pass
description: "b runs east along a corridor through a's goal; a arrives first from a niche"
robots:
  - {name: a, type: planar, radius: 0.2, start: [0.0, 3.0], path: [[0.0, 3.0], [0.0, 0.0]]}
  - {name: b, type: planar, radius: 0.2, start: [-5.0, 0.0], path: [[-5.0, 0.0], [5.0, 0.0]]}
obstacles:
  - {type: box, center: [0.0, -1.35], size: [13.0, 0.3]}
  - {type: box, center: [-3.85, 1.35], size: [5.3, 0.3]}
  - {type: box, center: [3.85, 1.35], size: [5.3, 0.3]}
  - {type: box, center: [-1.35, 2.85], size: [0.3, 3.3]}
  - {type: box, center: [1.35, 2.85], size: [0.3, 3.3]}
  - {type: box, center: [0.0, 4.35], size: [3.0, 0.3]}
  - {type: box, center: [-6.65, 0.0], size: [0.3, 3.0]}
  - {type: box, center: [6.65, 0.0], size: [0.3, 3.0]}
p: 0.01
bound: ellipsoid
duration: 16.0
goal_tolerance: 0.2
candidate_spacing: 0.1
"""


def _niche(tmp_path):
    path = tmp_path / "niche.yaml"
    path.write_text(NICHE)
    return load_scenario(path)


def _goal_distances(result):
    """Each robot's distance (m) from its goal at every logged sample, in file order."""
    return [
        np.linalg.norm(m.positions - robot.goal, axis=1)
        for m, robot in zip(result.members, result.scenario.robots, strict=True)
    ]


def test_without_the_rule_b_waits_behind_a_for_ever(tmp_path, monkeypatch):
    """A robot holding its goal whatever comes (``yielding=False``): a sits on its goal and
    b, which cannot pass it in the corridor, never gets within 3 m of its own goal (12 s)."""
    monkeypatch.setattr(
        simulate, "build_team_diagram", functools.partial(build_team_diagram, yielding=False)
    )
    scenario = _niche(tmp_path).with_overrides(duration=12.0)
    result = simulate.run_scenario(scenario, seed=0, stop_at_goal=False)
    a, b = _goal_distances(result)
    assert a.min() <= 0.2
    assert b.min() > 3.0
    assert result.summary["robot_robot_collisions"] == 0 and not result.summary["collided"]


def test_a_robot_at_its_goal_steps_aside_and_returns(tmp_path):
    """With the rule (the team's default), seed 0, 16 s: a arrives first (within 0.4 m of
    its goal, ``yielding.ARRIVE_RADII`` radii, when b is still more than 4 m from its goal),
    later leaves its goal by more than 1 m (into the niche: it never steps onto b's path), b
    reaches its goal (within the goal tolerance), and at the end both hold their goals as
    targets and are within 0.8 m of them (about 3 σ of the planar robot's stationary spread,
    σ ≈ 0.26 m a coordinate); no collision of any kind."""
    scenario = _niche(tmp_path)
    result = simulate.run_scenario(scenario, seed=0, stop_at_goal=False)
    a, b = _goal_distances(result)
    times = result.members[0].times
    a_first = np.flatnonzero(a <= 0.4)[0]
    assert b[a_first] > 4.0 and b.min() <= 0.2
    a_first = times[a_first]
    after = times >= a_first
    away = np.flatnonzero(after & (a > 1.0))
    assert away.size and np.all(result.members[0].positions[away, 1] > 0.8)
    for member, robot, dist in zip(result.members, scenario.robots, (a, b), strict=True):
        np.testing.assert_array_equal(member.targets[-1], robot.goal)
        assert dist[-1] <= 0.8
    assert result.summary["robot_robot_collisions"] == 0 and not result.summary["collided"]
