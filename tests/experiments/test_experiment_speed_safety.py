"""The speed-safety curves: their settings, their statistics against an independent oracle
(scipy's beta quantiles for Clopper-Pearson, numpy's median), the runs against a direct
``run_scenario`` of the same setting and seed, resuming without running again, the figure's
data and the command line's refusals.

The simulated checks use the built-in disc world cut to a few seconds and two seeds: the
numbers they compare are equalities of the same deterministic runs, so no tolerance is
statistical; the interval checks are exact to 1e-12 (two implementations of the same beta
quantiles).
"""

from __future__ import annotations

import json

import numpy as np
import pytest
from scipy.stats import beta

from lqgobs_drake import LQGObsError, load_scenario
from lqgobs_drake.analysis import compare as compare_module
from lqgobs_drake.cli import main
from lqgobs_drake.experiments.speed_safety import (
    LQG_SETTINGS,
    PEER_SPEEDS,
    ROW_FIELDS,
    Setting,
    limits_flag,
    point_summary,
    settings_for,
    speed_safety,
    speed_safety_figure,
)
from lqgobs_drake.peers.factory import MpcOptions
from lqgobs_drake.simulate import run_scenario


@pytest.fixture(scope="module")
def short_disc():
    return load_scenario("disc").with_overrides(duration=6.0)


@pytest.fixture(scope="module")
def two_settings(short_disc):
    return settings_for(
        short_disc, lqg=((3.0, "ellipsoid"),), speeds=(1.5,), methods=("lqg-obstacles", "mpc")
    )


@pytest.fixture(scope="module")
def small_curve(short_disc, two_settings, tmp_path_factory):
    rows_dir = tmp_path_factory.mktemp("rows")
    result = speed_safety(short_disc, seeds=2, settings=two_settings, rows_dir=rows_dir)
    return result, rows_dir


def test_the_default_settings_cover_each_methods_knob():
    scenario = load_scenario("l-corridor")
    settings = settings_for(scenario)
    lqg = [s for s in settings if s.method == "lqg-obstacles"]
    assert [(s.p, s.bound) for s in lqg] == [(min(f * scenario.p, 1.0), b) for f, b in LQG_SETTINGS]
    assert {s.bound for s in lqg} == {"ellipsoid", "halfspace", "exact"}
    for method in ("cc-mpc", "mpc"):
        assert [s.v_ref for s in settings if s.method == method] == list(PEER_SPEEDS)
    labels = [s.label for s in settings]
    assert len(set(labels)) == len(labels)  # one rows file per point
    assert all(
        set(s.stem) <= set("abcdefghijklmnopqrstuvwxyzABCDEFGHIJKLMNOPQRSTUVWXYZ0123456789._-")
        for s in settings
    )


@pytest.mark.parametrize(
    "kwargs, message",
    [
        ({"lqg": ((1.0, "box"),)}, "bound must be one of"),
        ({"lqg": ((0.0, "ellipsoid"),)}, "factor on p must be > 0"),
        ({"speeds": (-1.0,)}, "v_ref"),
        ({"methods": ("rrt",)}, "method must be"),
    ],
)
def test_bad_settings_are_refused_before_any_run(kwargs, message):
    with pytest.raises(LQGObsError, match=message):
        settings_for(load_scenario("disc"), **kwargs)


def test_a_team_is_refused():
    with pytest.raises(LQGObsError, match="one robot"):
        speed_safety(load_scenario("swap-4"), seeds=1)


def _rows(collided, times):
    return [
        {
            "seed": k,
            "collided": c,
            "reached_goal": t is not None,
            "time_to_goal_s": t,
            "min_clearance_m": 0.1 * k,
            "simulated_s": 10.0 if t is None else t + 1.0,
            "blocked_cycles": 0,
            "infeasible_cycles": 0,
            "softened_cycles": 0,
            "stalled": False,
            "wall_s": 1.0,
            "cycle_ms": [0.5, 0.7],
            "limits": True,
            "method": "lqg-obstacles",
            "overrun_cycles": 0,
        }  # fmt: skip
        for k, (c, t) in enumerate(zip(collided, times, strict=True))
    ]


def test_a_points_statistics_match_an_independent_computation():
    rng = np.random.default_rng(3)
    collided = list(rng.random(40) < 0.1)
    times = [None if rng.random() < 0.1 else float(t) for t in rng.uniform(4, 9, 40)]
    point = point_summary(Setting("lqg-obstacles", p=0.01, bound="exact"), _rows(collided, times))
    k, n = int(sum(collided)), 40
    lo = 0.0 if k == 0 else beta.ppf(0.025, k, n - k + 1)
    hi = 1.0 if k == n else beta.ppf(0.975, k + 1, n - k)
    assert point["runs"] == n and point["collisions"] == k
    assert point["collision_rate_interval95"] == pytest.approx([lo, hi], abs=1e-12)
    assert point["time_to_goal_median_s"] == pytest.approx(
        np.median([t for t in times if t is not None])
    )
    assert point["label"] == "lqg-obstacles p=0.01 exact"
    assert [r["seed"] for r in point["rows"]] == list(range(n))
    assert set(point["rows"][0]) == set(ROW_FIELDS)
    json.dumps(point, allow_nan=False)  # strict JSON


def test_limits_flag():
    assert limits_flag([{"limits": True}, {"limits": True}]) == "on"
    assert limits_flag([{"limits": False}]) == "off"
    assert limits_flag([{"limits": True}, {"limits": False}]) == "mixed"
    assert limits_flag([{}]) == "unknown"


def test_each_point_is_the_run_of_its_setting(small_curve, short_disc, two_settings):
    result, _ = small_curve
    assert result["limits"] == "on" and result["seeds"] == [0, 1]
    lqg, mpc = result["points"]
    assert lqg["label"] == f"lqg-obstacles p={3 * short_disc.p:.3g} ellipsoid"
    assert lqg["runs"] == 2
    assert mpc["setting"]["v_ref"] == 1.5 and mpc["runs"] == 2
    # The LQG-Obstacles point: the run of the scenario at its p, seed by seed.
    changed = short_disc.with_overrides(p=two_settings[0].p)
    differs = False
    for row in lqg["rows"]:
        direct = run_scenario(changed, seed=row["seed"]).summary
        assert row["collided"] == direct["collided"]
        assert row["time_to_goal_s"] == direct["time_to_goal_s"]
        assert row["min_clearance_m"] == direct["min_clearance_m"]
        base = run_scenario(short_disc, seed=row["seed"]).summary
        differs |= base["min_clearance_m"] != row["min_clearance_m"]
    assert differs  # the setting's p changes the runs, so the check above can fail
    # The peer's point: the run with its reference speed.
    direct = run_scenario(short_disc, seed=0, method="mpc", mpc=MpcOptions(v_ref=1.5)).summary
    assert mpc["rows"][0]["time_to_goal_s"] == direct["time_to_goal_s"]
    assert mpc["rows"][0]["min_clearance_m"] == direct["min_clearance_m"]
    json.dumps(result, allow_nan=False)


def test_resume_reads_the_rows_back_without_running(small_curve, short_disc, two_settings,
                                                     monkeypatch):  # fmt: skip
    result, rows_dir = small_curve

    def refuse(*args, **kwargs):
        raise AssertionError("a resumed point ran a seed again")

    monkeypatch.setattr(compare_module.CompareChunks, "run", refuse)
    again = speed_safety(short_disc, seeds=2, settings=two_settings, rows_dir=rows_dir, resume=True)
    for old, new in zip(result["points"], again["points"], strict=True):
        assert new["rows"] == old["rows"]
        assert new["collision_rate_interval95"] == old["collision_rate_interval95"]


def test_the_figure_shows_the_points(small_curve):
    result, _ = small_curve
    fig = speed_safety_figure([result])
    ax = fig.axes[0]
    shown = {bars.get_label(): bars.lines[0] for bars in ax.containers}
    for point in result["points"]:
        line = shown[point["setting"]["method"]]
        assert line.get_xdata()[0] == pytest.approx(point["time_to_goal_median_s"])
        assert line.get_ydata()[0] == pytest.approx(point["collisions"] / point["runs"])
    assert "2 seeds a point" in ax.get_title()


@pytest.mark.parametrize(
    "argv, message",
    [
        (["--scenario", "swap-4"], "one robot"),
        (["--trials", "0"], "--trials must be >= 1"),
        (["--workers", "0"], "--workers must be >= 1"),
    ],
)
def test_the_command_line_refuses_in_one_line(argv, message, tmp_path, capsys):
    out = tmp_path / "out"
    code = main(["experiment", "speed-safety", "--out", str(out), *argv])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and message in err[0], err
    assert not out.exists() or list(out.iterdir()) == []


def test_the_recorded_curves_recompute_from_their_rows():
    """``docs/results/speed-safety-*.json`` (``lqgobs experiment speed-safety``): every point
    holds its seeds' rows, and its counts, its exact Clopper-Pearson interval (scipy's beta
    quantiles) and its median time to the goal (numpy's, over the rows that reached it)
    follow from them; every method ran the same seeds, the robot with its limits."""
    from pathlib import Path

    folder = Path(__file__).resolve().parents[2] / "docs" / "results"
    files = sorted(folder.glob("speed-safety-*.json"))
    assert files, "no recorded speed-safety curve"
    for path in files:
        d = json.loads(path.read_text())
        assert d["limits"] == "on" and len(d["points"]) == len(settings_for(
            load_scenario(d["scenario"])
        ))  # fmt: skip
        for point in d["points"]:
            rows = point["rows"]
            assert [r["seed"] for r in rows] == d["seeds"], point["label"]
            n, k = len(rows), sum(bool(r["collided"]) for r in rows)
            assert (point["runs"], point["collisions"]) == (n, k)
            lo = 0.0 if k == 0 else beta.ppf(0.025, k, n - k + 1)
            hi = 1.0 if k == n else beta.ppf(0.975, k + 1, n - k)
            assert point["collision_rate_interval95"] == pytest.approx([lo, hi], abs=1e-9)
            times = [r["time_to_goal_s"] for r in rows if r["reached_goal"]]
            assert point["goal_rate"] == pytest.approx(len(times) / n)
            if times:
                assert point["time_to_goal_median_s"] == pytest.approx(np.median(times))
