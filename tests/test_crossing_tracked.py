"""A tracked moving obstacle in the Drake diagram (the ``crossing-tracked`` built-in: the walker
of ``crossing`` observed with noise and tracked): the robot's ``ObstacleTracker`` reads the
walker's true position through the SceneGraph, adds seeded noise, filters it, and its track
reaches the selector, which predicts the uncertain walker (docs/method.md §9). The oracle is the
walker's true motion (centre + velocity t)."""

from __future__ import annotations

import numpy as np
import pytest
from pydrake.common import RandomGenerator
from pydrake.systems.analysis import Simulator
from scipy.stats import chi2

from lqgobs_drake import load_scenario
from lqgobs_drake.analysis.sweep import strip_timing, sweep
from lqgobs_drake.core.moving.tracking import cv_transition
from lqgobs_drake.diagram import build_diagram
from lqgobs_drake.simulate import run_scenario
from lqgobs_drake.systems.tracker import track_size

#: The walker is obstacles[8] of the file: its tracker's name.
TRACKER = "tracker_obstacle_8"
#: Seeds of the behaviour and NEES checks.
SEEDS = 10
#: s of each NEES run: 80 measurements, the walker crossing (0.4-2.5 s) and going on north.
NEES_SECONDS = 8.0


@pytest.fixture(scope="module")
def scenario():
    return load_scenario("crossing-tracked")


def _connected(diagram, dst, in_name):
    """The (system name, output port name) wired into ``dst``'s input ``in_name``."""
    source, index = diagram.connection_map()[(dst, dst.GetInputPort(in_name).get_index())]
    return source.get_name(), source.get_output_port(index).get_name()


def test_the_tracker_feeds_the_selector_through_the_tracks_port(scenario):
    diagram, setup = build_diagram(scenario)
    names = {s.get_name() for s in diagram.GetSystems()}
    assert {
        TRACKER, f"{TRACKER}_noise", f"{TRACKER}_noise_scaling", f"{TRACKER}_log", "tracks",
        "moving_obstacle_poses",
    } <= names  # fmt: skip
    tracker = diagram.GetSubsystemByName(TRACKER)
    mux = diagram.GetSubsystemByName("tracks")
    selector = diagram.GetSubsystemByName("selector")
    # Sizes: a planar track is time (1), mean (4), covariance (16); one track in all.
    assert tracker.GetOutputPort("track").size() == track_size(2) == 21
    assert tracker.GetInputPort("noise").size() == 2
    assert mux.get_output_port(0).size() == 21
    assert selector.GetInputPort("tracks").size() == 21
    assert _connected(diagram, selector, "tracks") == ("tracks", "y0")
    assert _connected(diagram, mux, "u0") == (TRACKER, "track")
    assert _connected(diagram, tracker, "noise") == (f"{TRACKER}_noise_scaling", "y0")
    assert _connected(diagram, tracker, "geometry_query") == ("scene_graph", "query")
    assert diagram.HasOutputPort("track_obstacle_8")
    # The selector's reader leaves the walker's geometry out (it sees the track only); the
    # ground truth measures it.
    reader = selector.reader
    assert len(reader.hidden) == 1 and not reader.motions
    assert len(setup.obstacle_ids) == len(scenario.obstacles) + 1
    assert len(setup.world.primitives) == len(scenario.obstacles)
    (first,) = setup.world.moving
    assert first.uncertain
    # The known crossing has no tracker and no tracks port.
    known, _ = build_diagram(load_scenario("crossing"))
    assert not any("track" in s.get_name() for s in known.GetSystems())
    assert not known.GetSubsystemByName("selector").HasInputPort("tracks")


def test_the_mpc_peer_reads_the_tracks_too(scenario):
    diagram, _ = build_diagram(scenario, method="mpc", warm=False)
    controller = diagram.GetSubsystemByName("controller")
    assert controller.GetInputPort("tracks").size() == 21
    assert _connected(diagram, controller, "tracks") == ("tracks", "y0")


def _track_rows(diagram, seed: int, seconds: float):
    """The tracker's logged tracks of a run of ``seed``: times (K,) s, means (K, 4), covariances
    (K, 4, 4), one row per measurement (the log repeats the first one, rows 0 and 1)."""
    simulator = Simulator(diagram)
    context = simulator.get_mutable_context()
    diagram.SetRandomContext(context, RandomGenerator(seed))
    simulator.AdvanceTo(seconds)
    data = diagram.GetSubsystemByName(f"{TRACKER}_log").FindLog(context).data().T
    _, rows = np.unique(data[:, 0], return_index=True)
    data = data[rows]
    return data[:, 0], data[:, 1:5], data[:, 5:].reshape(-1, 4, 4)


def _position_nees(scenario, times, means, covariances) -> np.ndarray:
    """eᵀ P_pp⁻¹ e (K,) of the position error e against the walker's true position."""
    (walker,) = scenario.moving
    error = means[:, :2] - walker.position(times)
    return np.einsum("ki,kij,kj->k", error, np.linalg.inv(covariances[:, :2, :2]), error)


def _expected_position_nees(scenario, count: int) -> np.ndarray:
    """E[eᵀ P_pp⁻¹ e] (count,) at the first ``count`` measurements, exactly, for the walker's
    true motion (no acceleration): the error's mean m (the first belief's velocity 0 against
    the true 1.4 m/s) and covariance C go through the filter's own gains K_k (which do not
    depend on the measurements): m ← (I − K H) F m, C ← (I − K H) F C Fᵀ (I − K H)ᵀ + σ² K Kᵀ;
    E = tr(P_pp⁻¹ (C_pp + m_p m_pᵀ))."""
    (walker,) = scenario.moving
    opts = walker.tracked
    sigma, period = opts.position_std, opts.period
    belief = opts.first_belief(np.zeros(2))
    F, _ = cv_transition(2, period, opts.acceleration_noise)
    H = np.hstack([np.eye(2), np.zeros((2, 2))])
    mean = np.r_[0.0, 0.0, -walker.velocity]
    cov = np.diag([sigma**2, sigma**2, 0.0, 0.0])
    out = []
    for _ in range(count):
        P = belief.covariance[:2, :2]
        out.append(np.trace(np.linalg.solve(P, cov[:2, :2] + np.outer(mean[:2], mean[:2]))))
        prior = belief.predict(period)
        gain = np.linalg.solve(
            prior.covariance[:2, :2] + sigma**2 * np.eye(2), prior.covariance[:2]
        ).T
        step = (np.eye(4) - gain @ H) @ F
        mean, cov = step @ mean, step @ cov @ step.T + sigma**2 * gain @ gain.T
        belief = prior.update(np.zeros(2))  # the covariance does not depend on z
    return np.array(out)


@pytest.mark.slow
def test_seeded_runs_reach_the_goal_without_collision(scenario):
    """Three seeds, serially (the suite's worker is one core); the rates over 1,000 seeds are
    checked from the recorded sweep (tests/test_sweep_results.py)."""
    rows = sweep(scenario, seeds=3, engine="serial", progress=False)
    assert len(rows) == 3
    assert not any(r["collided"] for r in rows)
    assert all(r["reached_goal"] for r in rows)
    assert min(r["min_clearance_m"] for r in rows) > 0


@pytest.mark.slow
def test_the_robots_track_is_consistent_with_the_true_walker(scenario):
    """NEES of the logged track's position against the walker's true position, over the same
    10 seeds, 80 measurements each (0-7.9 s).

    χ² band: were the filter's model exact, each measurement's position NEES would be χ²₂, so
    the ensemble mean over M = 10 independent seeds at one time is χ²₂ₘ / M, two-sided 95 %
    band [0.96, 3.42]. The walker truly does not accelerate while the filter assumes q = 0.01
    m²/s³, so the track is conservative (expected NEES 1.58 in steady state, below 2) and the
    times are correlated: at least 80 % of the times must lie in the band (95 % expected of a
    consistent filter; measured 0.91, 0.88 and 0.94 on seeds 0-9, 10-19 and 20-29), and none
    above its 99.9 % point χ²₂ₘ,₀.₉₉₉ / M = 4.53 (an overconfident track: the robot would trust
    a wrong walker position). Oracle: the mean over seeds and times is the exact expectation
    from the filter's gains and the true motion (1.65) within 0.25 (measured 1.56, 1.60 and
    1.56 on the three seed sets); a stale noise sample, a σ off by 2 (NEES × 4 or ÷ 4) or a
    track a period late (a 0.14 m lag at 1.4 m/s against a 0.04 m std) falls far outside."""
    diagram, _ = build_diagram(scenario)
    nees = []
    for seed in range(SEEDS):
        times, means, covs = _track_rows(diagram, seed, NEES_SECONDS)
        np.testing.assert_allclose(times, 0.1 * np.arange(80), rtol=0, atol=1e-9)
        nees.append(_position_nees(scenario, times, means, covs))
    ensemble = np.mean(nees, axis=0)
    lo, hi, top = chi2.ppf([0.025, 0.975, 0.999], 2 * SEEDS) / SEEDS
    assert (lo, hi) == pytest.approx((0.959, 3.417), abs=1e-3)
    inside = (ensemble > lo) & (ensemble < hi)
    assert inside.mean() >= 0.8
    assert ensemble.max() < top
    expected = _expected_position_nees(scenario, ensemble.size)
    assert expected[0] == pytest.approx(2.0, abs=1e-12)  # the first measurement: χ²₂ exactly
    assert abs(ensemble.mean() - expected.mean()) < 0.25


def test_a_seeded_run_is_reproducible_and_seeds_differ_in_the_tracker_noise(scenario):
    """Same seed: the same summary (wall-clock columns aside) and bit-identical tracks; another
    seed: other measurements from the first one on (the tracker's own RandomSource)."""
    short = scenario.with_overrides(duration=2.0)
    first, again = (strip_timing([run_scenario(short, seed=7).summary])[0] for _ in range(2))
    assert first == again
    diagram, _ = build_diagram(scenario)
    seven = _track_rows(diagram, 7, 1.0)
    np.testing.assert_array_equal(seven[1], _track_rows(diagram, 7, 1.0)[1])
    eight = _track_rows(diagram, 8, 1.0)
    (walker,) = scenario.moving
    # The first measurements differ by noise of 0.05 m std: more than 1e-6 m apart.
    assert np.all(np.abs(seven[1][:, :2] - eight[1][:, :2]) > 1e-6)
    # The first belief is a measurement, not the true position (error ~ N(0, 0.05² I)).
    assert 0 < np.linalg.norm(seven[1][0, :2] - walker.position(0.0)) < 5 * 0.05


TEAM = """
name: team-tracked
robots:
  - {name: a, type: planar, radius: 0.2, start: [0.0, 0.0], path: [[0.0, 0.0], [6.0, 0.0]]}
  - {name: b, type: planar, radius: 0.2, start: [6.0, 1.0], path: [[6.0, 1.0], [0.0, 1.0]]}
obstacles:
  - type: disc
    center: [3.0, -3.0]
    radius: 0.25
    velocity: [0.0, 1.0]
    tracked: {position_std: 0.05, velocity_std: 1.0, acceleration_noise: 0.01}
p: 0.01
"""


def test_each_robot_of_a_team_tracks_with_its_own_tracker(tmp_path):
    """Every robot has its own sensor: a tracker per robot, with its own noise, into its own
    tracks input of the team's selector."""
    from lqgobs_drake.team import TEAM_SELECTOR, build_team_diagram

    path = tmp_path / "team-tracked.yaml"
    path.write_text(TEAM)
    diagram, _ = build_team_diagram(load_scenario(str(path)), warm=False)
    selector = diagram.GetSubsystemByName(TEAM_SELECTOR)
    for robot in ("a", "b"):
        mux = diagram.GetSubsystemByName(f"{robot}/tracks")
        assert _connected(diagram, selector, f"{robot}/tracks") == (f"{robot}/tracks", "y0")
        assert selector.member(robot).GetInputPort("tracks").size() == 21
        assert _connected(diagram, mux, "u0") == (f"{robot}/tracker_obstacle_0", "track")
        tracker = diagram.GetSubsystemByName(f"{robot}/tracker_obstacle_0")
        noise = _connected(diagram, tracker, "noise")
        assert noise == (f"{robot}/tracker_obstacle_0_noise_scaling", "y0")
