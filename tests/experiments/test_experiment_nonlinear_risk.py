"""The nonlinear-quadrotor risk experiment: its boundary search, its ground truth and, at a
reduced trial count, its statistics against the per-instant bound p."""

import json

import numpy as np
import pytest

from lqgobs_drake.cli import main
from lqgobs_drake.core.selection.policy import World
from lqgobs_drake.errors import LQGObsError
from lqgobs_drake.experiments import nonlinear_risk as nr
from lqgobs_drake.robots.quadrotor import rotation_matrix
from lqgobs_drake.scenario import clearance_of, scenario_from_dict


def _strict_loads(text: str):
    def refuse(token):
        raise AssertionError(f"non-standard JSON token {token}")

    return json.loads(text, parse_constant=refuse)


def test_boundary_on_ray_bisects_a_known_boundary():
    # Oracle: the set {x > 1.2345} along a ray from x = 0 to x = 3 has its boundary at 1.2345.
    def contains(targets):
        return targets[:, 0] > 1.2345

    point, dist = nr.boundary_on_ray(contains, [0.0, 0.5, 1.0], [3.0, 0.5, 1.0], tol=1e-6)
    assert not contains(point[None, :])[0]  # returned on the free side
    assert point[0] == pytest.approx(1.2345, abs=1e-6) and dist == pytest.approx(point[0])
    np.testing.assert_array_equal(point[1:], [0.5, 1.0])
    with pytest.raises(LQGObsError, match="no free point"):
        nr.boundary_on_ray(contains, [2.0, 0, 0], [3.0, 0, 0])
    with pytest.raises(LQGObsError, match="never enters"):
        nr.boundary_on_ray(contains, [0.0, 0, 0], [1.0, 0, 0])


def test_boundary_on_ray_takes_the_furthest_free_target():
    # Oracle: inside for x < 0.4 (a region obstacle's far targets) and for x > 2.1; free in
    # between and on a second free stretch (1.0, 1.5) cut by an inside gap, the selector's
    # choice along the ray is the last free point, 2.1.
    def contains(targets):
        x = targets[:, 0]
        return (x < 0.4) | ((x > 1.0) & (x < 1.5)) | (x > 2.1)

    point, dist = nr.boundary_on_ray(contains, [0.0, 0.0, 0.0], [3.0, 0.0, 0.0], tol=1e-6)
    assert point[0] == pytest.approx(2.1, abs=1e-6) and dist == pytest.approx(point[0])
    assert not contains(point[None, :])[0]


def test_tilt_angles_match_the_rotation_matrix():
    rng = np.random.default_rng(3)
    states = np.zeros((50, 13))
    states[:, 6:9] = rng.normal(scale=0.6, size=(50, 3))
    states[0, 6:9] = [1e-9, 0.0, 0.0]  # the small-angle branch
    expected = np.arccos(np.clip(rotation_matrix(states[:, 6:9])[:, 2, 2], -1, 1))
    np.testing.assert_allclose(nr.tilt_angles(states), expected, atol=1e-9)


def test_limit_violations_flag_each_bound():
    from lqgobs_drake.core.model.limits import Limits

    rows = np.zeros((1, 13))
    rows[0, 6] = 1.0  # the rotation vector's x component, bounded to ±0.5 rad
    limits = Limits([-np.inf] * 3 + [0.0], [np.inf] * 3 + [8.0], rows, [-0.5], [0.5])
    states = np.zeros((4, 13))
    inputs = np.tile([0.0, 0.0, 0.0, 4.9], (4, 1))
    states[1, 6] = 0.6  # tilted past its bound
    inputs[2, 3] = -0.1  # negative thrust
    inputs[3, 3] = 8.5  # beyond the largest force
    assert nr.limit_violations(limits, states, inputs).tolist() == [False, True, True, True]


@pytest.mark.parametrize("limits", [True, False])
def test_boundary_targets_are_on_the_selector_obstacle_boundary(limits):
    p = 0.01
    for case in nr.CASES:
        s = nr.prepare_case(
            case, p=p, bound="ellipsoid", duration=nr.DEFAULT_DURATION, limits=limits
        )
        scenario = scenario_from_dict(s.scenario)
        robot = scenario.robot_model()
        assert (robot.limits is not None) == limits == s.limits, case.name
        policy = nr.selector_policy(robot, scenario)
        contains = nr.obstacle_contains(policy, s.x_hat0, World(tuple(scenario.obstacles)))
        ray = np.subtract(s.ray[1], s.ray[0])
        ray /= np.linalg.norm(ray)
        # Free at the target, inside 2 bisection tolerances further along the ray.
        assert not contains(s.target[None, :])[0], case.name
        assert contains((s.target + 2 * nr.BOUNDARY_TOLERANCE * ray)[None, :])[0], case.name
        # The LQG-Obstacle keeps (1 - share) p with the limits on, all of p without.
        assert 0 < s.max_risk <= policy.collision_p * (1 + 1e-9), case.name
        if limits:
            assert s.region_risk <= policy.region_p * (1 + 1e-9), case.name
            assert s.boundary_of in ("collision", "region", "collision+region"), case.name
        else:
            assert s.region_risk is None and s.boundary_of == "collision", case.name


@pytest.mark.slow
def test_ground_truth_clearance_is_the_exact_box_distance():
    # Oracle: the scenario's exact signed distance to its boxes at the logged true positions.
    s = nr.prepare_case(nr.CASES[1], p=0.01, bound="ellipsoid", duration=1.0)
    spec = nr.trial_spec([s], [1], seed=0, duration=1.0, fixed_step=0.0)
    runner = nr.TrialRunner(spec, 0)
    times, clearance, states, _ = runner.simulate(5, np.random.default_rng(5))
    scenario = scenario_from_dict(s.scenario)
    exact = [clearance_of(x[:3], scenario.obstacles, scenario.robot_radius)[0] for x in states]
    np.testing.assert_allclose(clearance, exact, atol=1e-9)  # round-off of Drake's distance
    assert times[-1] == pytest.approx(1.0) and np.all(np.diff(times) >= 0)
    assert np.max(np.diff(times)) <= 0.005 + 1e-9  # a step at least per noise sample


def test_fixed_step_integrator_matches_the_error_controlled_one():
    # Oracle: Drake's default error-controlled integrator. The trials' fixed 5 ms RK3 steps
    # must give each trial's closest approach and largest tilt to 1e-4 m and 1e-4 rad (the
    # error-controlled integrator's own accuracy is ~1e-4 relative), on the most dynamic case.
    s = nr.prepare_case(nr.CASES[5], p=0.01, bound="ellipsoid", duration=1.5)
    rows = {}
    for step in (0.0, nr.FIXED_STEP):
        runner = nr.TrialRunner(nr.trial_spec([s], [1], seed=0, duration=1.5, fixed_step=step), 0)
        rows[step] = [runner.run(k, np.random.default_rng(k)) for k in range(2)]
    for exact, fixed in zip(rows[0.0], rows[nr.FIXED_STEP], strict=True):
        assert fixed["min_clearance"] == pytest.approx(exact["min_clearance"], abs=1e-4)
        assert fixed["max_tilt"] == pytest.approx(exact["max_tilt"], abs=1e-4)
        assert fixed["min_rotor_force"] == pytest.approx(exact["min_rotor_force"], abs=1e-3)
        assert fixed["steps"] < exact["steps"]


@pytest.mark.slow
def test_per_instant_rate_at_the_boundary_respects_p(tmp_path):
    # The halfspace bound at p = 0.2 puts the target where the linear model's per-instant
    # collision probability peaks just below p (the bound's own risk there: 0.18), so a few
    # dozen trials see collisions (the ground truth detects them) and estimate the nonlinear
    # loop's rate; the peak comes at 1.6-1.8 s, inside the 2.2 s simulated. The claims tested:
    # the 95% Clopper-Pearson interval's lower end is at most p (the rate is not significantly
    # above p), and some trial collides (the experiment is not blind to collisions).
    p = 0.2
    js, png = nr.nonlinear_risk_experiment(
        tmp_path, trials=40, p=p, bound="halfspace", cases=("wall-2",), chunk=20,
        duration=2.2, progress=False,
    )  # fmt: skip
    data = _strict_loads(js.read_text())
    case = data["cases"][0]
    peak = case["max_instant"]
    assert peak["trials"] == 40 and case["name"] == "wall-2"
    assert peak["interval"][0] <= p, peak
    assert peak["successes"] >= 1, peak
    assert 1.0 < case["max_instant_time_s"] < 2.2
    assert 0.1 < case["bound_max_risk"] <= p
    # Structure: pooled = the one case; the cumulative rate is at least the per-instant one.
    assert data["pooled"]["max_instant"] == peak
    assert case["cumulative"]["rate"] >= peak["rate"]
    assert case["min_clearance_m"] < 0
    for key in ("min_commanded_force_n", "min_applied_force_n", "max_tilt_deg"):
        assert np.isfinite(case[key])
    assert data["seconds_per_trial"] > 0 and png.stat().st_size > 10_000


@pytest.mark.slow
def test_limits_on_keep_the_per_instant_rates_and_the_rotor_force(tmp_path):
    # 60 trials, 10 per start, with the robot's limits on (the default): the selector's target
    # on the boundary of the LQG-Obstacle at (1 - share) p and the region obstacle at share p,
    # the plant saturated. Claims: the pooled largest per-instant fraction in collision, and in
    # collision or outside the limits, are not significantly above p (the 95 % Clopper-Pearson
    # lower ends <= p: 3 or more of 60 at one instant would put it above 0.01); no trial
    # commands a negative rotor force (the region bounds that by share p = 0.001 per instant,
    # and the least commanded force of the limits-off runs is 2.9 N), so none is saturated there
    # and the true rotor force stays >= 0 too.
    p = 0.01
    result = nr.run_nonlinear_risk(trials=60, p=p, chunk=10, progress=False)
    assert result["limits"] == "on" and result["limits_certified"]
    assert result["collision_p"] == pytest.approx(0.9 * p) and result["region_p"] == pytest.approx(
        0.1 * p
    )
    pooled = result["pooled"]
    assert pooled["trials"] == 60 and [c["trials"] for c in result["cases"]] == [10] * 6
    assert pooled["max_instant"]["interval"][0] <= p, pooled["max_instant"]
    assert pooled["max_instant_with_limits"]["interval"][0] <= p, pooled
    assert pooled["max_instant_with_limits"]["successes"] >= pooled["max_instant"]["successes"]
    assert pooled["trials_commanded_force_below_0"] == 0
    assert pooled["min_commanded_force_n"] >= 0.0 and pooled["min_rotor_force_n"] >= 0.0
    assert pooled["min_applied_force_n"] == pytest.approx(pooled["min_commanded_force_n"])
    thrust = result["limit_values"]["thrust_n"]
    assert thrust == pytest.approx([0.0, 2 * result["limit_values"]["hover_force_n"]])
    for case in result["cases"]:
        assert case["boundary_of"] in ("collision", "region", "collision+region"), case
        assert case["region_max_risk"] <= result["region_p"] * (1 + 1e-9), case
    series = result["series"]["with_limits"]["all"]
    assert np.all(series >= result["series"]["all"])  # the union counts every collision


def _clopper_pearson_oracle(k: int, n: int, confidence: float):
    """scipy's exact binomial test interval, and the one-sided upper bound solved from the
    binomial distribution function: independent of ``analysis.statistics``."""
    from scipy.optimize import brentq
    from scipy.stats import binom, binomtest

    ci = binomtest(k, n).proportion_ci(confidence, method="exact")
    upper = 1.0 if k == n else brentq(lambda q: binom.cdf(k, n, q) - (1 - confidence), 0, 1)
    return (ci.low, ci.high), upper


def test_published_results_recompute_from_their_counts():
    # docs/results/nonlinear-risk.json: every rate's interval and one-sided bound recomputed
    # from its counts (to 1e-9, the root finder's and the beta quantile's round-off), the
    # cases' trials adding up, and the pooled counts bounded by the cases' (the largest pooled
    # count at one instant is at most the sum of the cases' largest; the cumulative is exact).
    from pathlib import Path

    path = Path(__file__).parents[2] / "docs" / "results" / "nonlinear-risk.json"
    data = _strict_loads(path.read_text())
    assert data["limits"] == "on" and data["trials"] >= 2000
    keys = [k for k in data["pooled"] if isinstance(data["pooled"][k], dict) and "successes"
            in data["pooled"][k]]  # fmt: skip
    assert {"max_instant", "cumulative", "max_instant_with_limits"} <= set(keys)
    for summary in [data["pooled"], *data["cases"]]:
        for key in keys:
            rate = summary[key]
            (lo, hi), upper = _clopper_pearson_oracle(
                rate["successes"], rate["trials"], data["confidence"]
            )
            assert rate["trials"] == summary["trials"]
            assert rate["rate"] == pytest.approx(rate["successes"] / rate["trials"], abs=1e-15)
            np.testing.assert_allclose(rate["interval"], [lo, hi], atol=1e-9, err_msg=key)
            assert rate["upper_bound"] == pytest.approx(upper, abs=1e-9), key
        assert summary["cumulative"]["successes"] >= summary["max_instant"]["successes"]
    cases = data["cases"]
    assert sum(c["trials"] for c in cases) == data["trials"] == data["pooled"]["trials"]
    for key in keys:
        pooled = data["pooled"][key]["successes"]
        total = sum(c[key]["successes"] for c in cases)
        assert pooled == total if key.startswith("cumulative") else pooled <= total, key
    pooled = data["pooled"]
    assert pooled["min_commanded_force_n"] == min(c["min_commanded_force_n"] for c in cases)
    assert pooled["max_tilt_rad"] == max(c["max_tilt_rad"] for c in cases)


@pytest.mark.slow
def test_cli_writes_strict_json_and_png(tmp_path, capsys):
    # Two cases of 3 trials each, far too few for statistics: the fields and their arithmetic.
    out = tmp_path / "out"
    assert main(["experiment", "nonlinear-risk", "--trials", "6", "--out", str(out),
                 "--no-progress"]) == 0  # fmt: skip
    data = _strict_loads((out / "nonlinear-risk.json").read_text())
    assert data["trials"] == 6 and data["p"] == 0.01 and data["bound"] == "ellipsoid"
    assert [c["name"] for c in data["cases"]] == list(nr.CASE_NAMES)
    assert sum(c["trials"] for c in data["cases"]) == 6
    pooled = data["pooled"]
    assert pooled["min_clearance_m"] == min(c["min_clearance_m"] for c in data["cases"])
    assert pooled["max_tilt_deg"] == max(c["max_tilt_deg"] for c in data["cases"])
    assert (out / "nonlinear-risk.png").stat().st_size > 10_000
    assert "wrote" in capsys.readouterr().out


def test_cli_refuses_bad_options_before_work(tmp_path, capsys):
    out = str(tmp_path / "res")
    for flags, pattern in (
        (["--scenario", "disc"], "does not apply to disc"),
        (["--workers", "0"], "--workers must be >= 1"),
        (["--trials", "5"], "--trials must be >= 6"),
    ):
        assert main(["experiment", "nonlinear-risk", *flags, "--out", out]) == 2
        err = capsys.readouterr().err
        assert pattern in err and len(err.strip().splitlines()) == 1, err
    assert not (tmp_path / "res").exists()
    with pytest.raises(LQGObsError, match="cases"):
        nr.run_nonlinear_risk(trials=2, cases=("no-such-case",))
