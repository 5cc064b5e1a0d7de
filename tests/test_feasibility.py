"""``lqgobs check`` and planned guiding paths: margins checked against Drake's own signed
distances (an oracle independent of the planner's and the checker's numpy distances), the
stop test on a hand-written path that passes too close, bad input, and the planned built-ins
flown over several seeds."""

import json

import numpy as np
import pytest
from pydrake.geometry import SceneGraph

from lqgobs_drake import load_scenario
from lqgobs_drake.cli import main
from lqgobs_drake.core.obstacle.obstacle import LQGObstacle
from lqgobs_drake.core.selection.selection import GuidingPath
from lqgobs_drake.feasibility import STOP_LOOKAHEAD, check_scenario
from lqgobs_drake.scenario import scenario_from_dict
from lqgobs_drake.scene import register_obstacles

#: m, slack on Drake's signed distances: the planner grows its obstacles 1e-4 m beyond the
#: margin and Drake's point-box/sphere/cylinder distances are exact to round-off, so 1e-6 m
#: absorbs only floating-point error, never a real shortfall.
TOL = 1e-6

#: A hand-written path that passes 0.2 m (beyond the 0.1 m radius) from the disc obstacles[1].
CLOSE = {
    "name": "close",
    "robot": {"type": "planar", "radius": 0.1},
    "start": [0.0, 0.0],
    "path": [[0.0, 0.0], [3.0, 0.0], [3.0, 4.0]],
    "obstacles": [
        {"type": "box", "center": [5.0, 5.0], "size": [1.0, 1.0]},
        {"type": "disc", "center": [1.5, 0.5], "radius": 0.2},
    ],
}


def drake_clearance(scenario, points) -> float:
    """Least Drake signed distance (m) from points every 1 cm along the polyline ``points``
    to the scenario's obstacles in a SceneGraph (planar ones are slabs about z = 0, so a
    query at z = 0 gives the planar distance), minus the robot's radius."""
    sg = SceneGraph()
    register_obstacles(sg, scenario.obstacles, scenario.dim)
    query = sg.get_query_output_port().Eval(sg.CreateDefaultContext())
    best = np.inf
    for a, b in zip(points[:-1], points[1:], strict=True):
        n = max(2, int(np.ceil(np.linalg.norm(b - a) / 0.01)) + 1)
        for t in np.linspace(0.0, 1.0, n):
            p = a + t * (b - a)
            p3 = np.append(p, 0.0) if p.size == 2 else p
            for res in query.ComputeSignedDistanceToPoint(p3, threshold=np.inf):
                best = min(best, res.distance)
    return best - scenario.robot_radius


def _room(**changes):
    """An 8 m x 6 m room split at x = 0 by a wall with a 3.2 m opening (see test_scenario)."""
    data = {
        "name": "room",
        "robot": {"type": "planar", "radius": 0.1},
        "start": [-2.0, 0.5],
        "goal": [2.0, -0.5],
        "obstacles": [
            {"type": "box", "center": [0.0, -3.1], "size": [8.4, 0.2]},
            {"type": "box", "center": [0.0, 3.1], "size": [8.4, 0.2]},
            {"type": "box", "center": [-4.1, 0.0], "size": [0.2, 6.0]},
            {"type": "box", "center": [4.1, 0.0], "size": [0.2, 6.0]},
            {"type": "box", "center": [0.0, -2.3], "size": [0.2, 1.4]},
            {"type": "box", "center": [0.0, 2.3], "size": [0.2, 1.4]},
        ],
    }
    data.update(changes)
    return data


@pytest.mark.parametrize("name", ["slalom", "forest", "room"])
def test_planned_path_keeps_its_margin(name):
    scenario = scenario_from_dict(_room(), "room.yaml") if name == "room" else load_scenario(name)
    plan = scenario.planned
    assert plan.full_margin and plan.margin == pytest.approx(plan.requested_margin, rel=1e-12)
    assert drake_clearance(scenario, scenario.path) >= plan.margin - TOL
    report = check_scenario(scenario)
    assert report.feasible and report.exit_code == 0 and report.stop is None
    # the checker's exact segment clearances agree with Drake's to the 1 cm sampling: a
    # sample lies within 5 mm of the true minimum, and distances are 1-Lipschitz
    least = min(s.clearance for s in report.segments)
    assert least == pytest.approx(drake_clearance(scenario, scenario.path), abs=5e-3)
    assert least <= drake_clearance(scenario, scenario.path) + TOL


def test_check_flags_a_path_that_passes_too_close():
    scenario = scenario_from_dict(CLOSE, "close.yaml")
    report = check_scenario(scenario)
    assert report.exit_code == 1 and not report.feasible
    seg0, seg1 = report.segments
    # oracle: the disc's centre is 0.5 m off the segment y = 0, its radius 0.2 m, the robot's
    # 0.1 m; 1e-9 m is round-off
    assert seg0.clearance == pytest.approx(0.2, abs=1e-9) and seg0.obstacle == 1 and not seg0.ok
    np.testing.assert_allclose(seg0.point, [1.5, 0.0], atol=1e-6)  # golden-section tolerance
    assert seg1.ok and seg1.clearance == pytest.approx(1.2, abs=1e-9)  # (3, 0.5): 1.5 - 0.3
    stop = report.stop
    assert stop is not None and stop.obstacle == 1 and stop.segment == 0
    assert stop.point[0] < 1.5 and stop.mahalanobis < stop.r_p
    segment_line, stop_line = report.warnings
    assert "path segment 0" in segment_line and "obstacles[1]" in segment_line
    assert "will stop at" in stop_line and "obstacles[1]" in stop_line
    # the selector's own test at the reported place: every candidate within the look-ahead
    # is inside, and the resting robot one candidate earlier still has a free one
    model = scenario.robot_model()
    path = GuidingPath(scenario.path, scenario.candidate_spacing)
    obstacle = LQGObstacle(model.cell_at(model.initial_state(stop.point, np.zeros(2))),
                           scenario.obstacles, p=scenario.p)  # fmt: skip
    i = int(np.flatnonzero(np.all(path.candidates == stop.point, axis=1))[0])
    arc = path.arc_length
    ahead = path.candidates[(arc >= arc[i]) & (arc <= arc[i] + STOP_LOOKAHEAD)]
    assert np.all(obstacle.contains(model.initial_state(stop.point, np.zeros(2)), ahead))
    prev = path.candidates[i - 1]
    before = path.candidates[(arc >= arc[i - 1]) & (arc <= arc[i - 1] + STOP_LOOKAHEAD)]
    assert not np.all(obstacle.contains(model.initial_state(prev, np.zeros(2)), before))


def test_check_cli_reports_and_writes_json(tmp_path, capsys):
    import yaml

    path = tmp_path / "close.yaml"
    path.write_text(yaml.safe_dump(CLOSE))
    out = tmp_path / "report.json"
    assert main(["check", str(path), "--json", str(out)]) == 1
    text = capsys.readouterr().out
    assert "TOO CLOSE" in text and "warning:" in text
    data = json.loads(out.read_text())
    assert data["feasible"] is False and data["stop"]["obstacle"] == 1
    assert main(["check", "slalom"]) == 0
    assert "planned path" in capsys.readouterr().out


def test_run_prints_the_warnings_first(tmp_path, capsys):
    import yaml

    path = tmp_path / "close.yaml"
    path.write_text(yaml.safe_dump(CLOSE))
    assert main(["run", str(path), "--duration", "0.2"]) == 0
    err = capsys.readouterr().err.splitlines()
    warnings = [line for line in err if line.startswith("lqgobs: warning: ")]
    assert len(warnings) == 2 and "path segment 0" in warnings[0]


@pytest.mark.parametrize(
    "changes, message",
    [
        ({"goal": [0.0, -2.0]}, "inside obstacles[4]"),
        (
            {
                "obstacles": _room()["obstacles"][:4]
                + [{"type": "box", "center": [0.0, 0.0], "size": [0.2, 6.0]}]
            },
            "field 'goal' [2, -0.5] is unreachable",
        ),
        ({"planning": {"margin": 1.8}}, "field 'planning.margin' 1.8 m: no guiding path keeps"),
        ({"path": [[-2.0, 0.5], [2.0, -0.5]]}, "fields 'path' and 'goal' are both given"),
    ],
)
def test_bad_input_is_one_line_exit_2_nothing_written(changes, message, tmp_path, capsys):
    import yaml

    path = tmp_path / "bad.yaml"
    path.write_text(yaml.safe_dump(_room(**changes)))
    out = tmp_path / "report.json"
    assert main(["check", str(path), "--json", str(out)]) == 2
    captured = capsys.readouterr()
    lines = captured.err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"lqgobs: error: {path}: ")
    assert message in lines[0] and captured.out == ""
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bad.yaml"]


@pytest.mark.slow
@pytest.mark.parametrize("name", ["slalom", "forest"])
def test_planned_builtins_reach_the_goal(name):
    from lqgobs_drake.core.selection.policy import PolicyMemo
    from lqgobs_drake.simulate import run_scenario

    scenario = load_scenario(name)
    # One robot model and selector memo for the runs, as a sweep shares them. Three seeds; the
    # rates over 1,000 seeds come from the recorded sweeps (tests/test_sweep_results.py).
    robot, memo = scenario.robot_model(), PolicyMemo()
    runs = [run_scenario(scenario, seed=seed, robot=robot, memo=memo).summary for seed in range(3)]
    for s in runs:
        assert s["reached_goal"] and not s["collided"], (name, s["seed"])


# -- margins across the segment, take-off and landing, several robots ------------------------
def _doorways(gap: float, x_noise: float = 1.0, **changes):
    """Planar robot (radius 0.2) from [-6, 0] to [6, 0] straight through two doorways of width
    ``gap`` centred on y = 0 in walls at x = -2 and x = 2 (obstacles 0-3); ``x_noise`` scales
    the variances of the motion and measurement noise along x (the paper's 0.01 along y)."""
    half = 0.5 * gap
    walls = []
    for x in (-2.0, 2.0):
        walls += [
            {"type": "box", "center": [x, -0.5 * (5.0 + half)], "size": [0.2, 5.0 - half]},
            {"type": "box", "center": [x, 0.5 * (5.0 + half)], "size": [0.2, 5.0 - half]},
        ]
    data = {
        "name": "doorways",
        "robot": {
            "type": "planar",
            "radius": 0.2,
            "motion_noise": np.diag([0.01 * x_noise, 0.01, 0.01 * x_noise, 0.01]).tolist(),
            "measurement_noise": np.diag([0.01 * x_noise, 0.01]).tolist(),
        },
        "start": [-6.0, 0.0],
        "path": [[-6.0, 0.0], [6.0, 0.0]],
        "obstacles": walls,
    }
    data.update(changes)
    return data


def test_anisotropic_noise_needs_the_extent_across_the_doorways():
    # Noise 4x the variance along x: the steady-state ellipse's largest radius is 2x the one
    # across (y). The doorways leave 1.2 - 0.2 = 1.0 m across, more than the y extent.
    scenario = scenario_from_dict(_doorways(2.4, x_noise=4.0), "doorways.yaml")
    model = scenario.robot_model()
    sigma = model.cell_at(model.initial_state(scenario.start, np.zeros(2))).tables.Sigma_q[-1]
    r_p = np.sqrt(-2.0 * np.log(0.01))  # chi2 quantile for d = 2 in closed form
    across, largest = r_p * np.sqrt(sigma[1, 1]), r_p * np.sqrt(np.linalg.eigvalsh(sigma)[-1])
    assert largest == pytest.approx(2.0 * across, rel=1e-3)  # noise 4x the variance along x
    assert across < 1.0 < largest
    report = check_scenario(scenario)
    assert report.feasible and report.exit_code == 0
    (seg,) = report.segments
    assert seg.clearance == pytest.approx(1.0, abs=1e-9) and seg.ok and seg.role == ""
    assert seg.needed == pytest.approx(across, rel=1e-6)  # central differences: exact on a face
    assert report.needed_margin == pytest.approx(largest, rel=1e-12)
    # 1.8 m doorways leave 0.9 - 0.2 = 0.7 m across, below the y extent: flagged with it
    narrow = check_scenario(scenario_from_dict(_doorways(1.8, x_noise=4.0), "narrow.yaml"))
    assert not narrow.segments[0].ok
    assert narrow.segments[0].needed == pytest.approx(across, rel=1e-6)


def test_take_off_from_the_floor_is_not_the_bottleneck(tmp_path, capsys):
    import yaml

    # The quadrotor on the floor of the window world (tests/test_planning.py): the plan keeps
    # the full margin through the window, the check calls neither end a bottleneck.
    from test_planning import floor_window_world

    boxes = floor_window_world()
    data = {
        "name": "floor-window",
        "robot": {"type": "quadrotor", "radius": 0.3},
        "start": [1.0, 1.0, 0.4],
        "goal": [5.0, 1.0, 1.2],
        "obstacles": [
            {"type": "box", "center": b.center.tolist(), "size": b.size.tolist()} for b in boxes
        ],
    }
    scenario = scenario_from_dict(data, "fw.yaml")
    plan = scenario.planned
    assert plan.full_margin and plan.take_off == 1 and plan.tight_point is None
    assert drake_clearance(scenario, plan.points[1:]) >= plan.margin - TOL
    report = check_scenario(scenario)
    assert report.feasible, report.warnings
    assert report.segments[0].ok
    path = tmp_path / "fw.yaml"
    path.write_text(yaml.safe_dump(data))
    assert main(["check", str(path)]) == 0
    out = capsys.readouterr().out.splitlines()
    assert "start clearance 0.100 m (obstacles[0])" in out
    assert any(line.startswith("goal clearance ") for line in out)
    assert not any("tight" in line for line in out)


def test_every_robot_is_checked_and_their_starts_against_each_other():
    data = {
        "name": "two",
        "robots": [
            {"name": "a", "type": "planar", "radius": 0.2, "start": [-6.0, 0.0],
             "path": [[-6.0, 0.0], [6.0, 0.0]]},
            {"name": "b", "type": "planar", "radius": 0.2, "start": [-6.0, 0.9],
             "path": [[-6.0, 0.9], [6.0, 4.0]]},
        ],
        "obstacles": _doorways(2.4)["obstacles"],
    }  # fmt: skip
    report = check_scenario(scenario_from_dict(data, "two.yaml"))
    assert [r.robot for r in report.robots] == ["a", "b"]
    a, b = report.robots
    assert a.feasible and not b.feasible and report.exit_code == 1
    # b's path runs into the wall at x = -2 (its y there is 0.9 + 4/12 * 3.1 > 1.2)
    assert any(s.clearance < 0 for s in b.segments)
    assert any(w.startswith("robot b: ") and "runs into" in w for w in report.warnings)
    # the starts 0.9 m apart: less than 2 x 0.2 m radii + 2 x 0.803 m margins
    need = 0.4 + 2 * a.needed_margin
    (pair,) = [w for w in report.warnings if "starts" in w]
    assert "robots a and b" in pair and f"({need:.3f} m)" in pair
    assert report.to_dict()["robots"][1]["robot"] == "b"


def test_a_stop_within_the_goal_tolerance_is_arrival():
    # The goal 0.25 m beyond a wall face: a robot resting there is blocked (the margin is
    # 0.8 m), but it stops within the 0.5 m tolerance of its goal: it has arrived.
    data = {
        "name": "goal-wall",
        "robot": {"type": "planar", "radius": 0.2},
        "start": [0.0, 0.0],
        "path": [[0.0, 0.0], [4.0, 0.0]],
        "obstacles": [{"type": "box", "center": [4.55, 0.0], "size": [0.2, 4.0]}],
    }
    blocked = check_scenario(scenario_from_dict({**data, "goal_tolerance": 0.05}, "g.yaml"))
    assert blocked.stop is not None and np.linalg.norm(blocked.stop.point - [4, 0]) > 0.05
    far = float(np.linalg.norm(blocked.stop.point - [4.0, 0.0]))
    arrived = check_scenario(scenario_from_dict({**data, "goal_tolerance": far + 0.01}, "g.yaml"))
    assert arrived.stop is None or np.linalg.norm(arrived.stop.point - [4, 0]) > far + 0.01


def test_anisotropic_noise_plans_through_the_doorways_with_the_extent_across():
    # The doorways of the anisotropic test above, 2.6 m wide, in a closed room: no path keeps
    # the ellipse's largest radius (2x 1.25 x 0.80 m = 2.0 m) in every direction, but across
    # the doorways (y) the ellipse reaches only half of it, and 1.3 - 0.2 = 1.1 m is left.
    room = [
        {"type": "box", "center": [0.0, -5.1], "size": [16.4, 0.2]},
        {"type": "box", "center": [0.0, 5.1], "size": [16.4, 0.2]},
        {"type": "box", "center": [-8.1, 0.0], "size": [0.2, 10.4]},
        {"type": "box", "center": [8.1, 0.0], "size": [0.2, 10.4]},
    ]
    data = _doorways(2.6, x_noise=4.0)
    data = {**data, "goal": [6.0, 0.0], "obstacles": data["obstacles"] + room}
    data.pop("path")
    scenario = scenario_from_dict(data, "doorways.yaml")
    plan = scenario.planned
    assert plan.shaped and plan.full_margin and not scenario.planning_warnings()
    # it goes through both doorways: crossing x = -2 and x = 2 with |y| < 1.3 - 0.2
    for x in (-2.0, 2.0):
        ys = [
            a[1] + (b[1] - a[1]) * (x - a[0]) / (b[0] - a[0])
            for a, b in zip(plan.points[:-1], plan.points[1:], strict=True)
            if (a[0] - x) * (b[0] - x) <= 0 and a[0] != b[0]
        ]
        assert len(ys) == 1 and abs(ys[0]) < 1.1
    # across the doorways it keeps the ellipse's extent there (Drake's distances, 1 cm)
    model = scenario.robot_model()
    sigma = model.cell_at(model.initial_state(scenario.start, np.zeros(2))).tables.Sigma_q[-1]
    across = plan.requested_margin * np.sqrt(sigma[1, 1] / np.linalg.eigvalsh(sigma)[-1])
    assert drake_clearance(scenario, plan.points) >= across - TOL
    report = check_scenario(scenario)
    assert report.feasible, report.warnings


def test_take_off_must_move_away_not_hug_the_wall():
    # A planar robot (radius 0.2) starts 0.3 m beyond the wall's face y = -0.5 (obstacles[0]),
    # below the 0.80 m it needs. Leaving straight away from the wall is a take-off; running
    # along the wall at 0.3 m is too close all the way to the segment's far end.
    base = {
        "name": "wall",
        "robot": {"type": "planar", "radius": 0.2},
        "start": [0.0, 0.0],
        "obstacles": [{"type": "box", "center": [2.5, -1.0], "size": [9.0, 1.0]}],
    }
    away = check_scenario(
        scenario_from_dict({**base, "path": [[0, 0], [0, 1.5], [5, 1.5]]}, "away.yaml")
    )
    seg = away.segments[0]
    assert seg.ok and seg.role == "take-off" and seg.clearance == pytest.approx(0.3, abs=1e-9)
    assert not any("path segment" in w for w in away.warnings)
    hug = check_scenario(scenario_from_dict({**base, "path": [[0, 0], [5, 0], [5, 2]]}, "h.yaml"))
    seg = hug.segments[0]
    assert not seg.ok and seg.role == "" and seg.obstacle == 0
    assert seg.needed == pytest.approx(hug.needed_margin, rel=1e-6)  # isotropic noise
    assert any("path segment 0" in w for w in hug.warnings)
