"""Seeded sweeps: one row per run, CSV written atomically, statistics."""

import numpy as np
import pytest

from lqgobs_drake import LQGObsError, load_scenario
from lqgobs_drake.analysis.sweep import (
    SUMMARY_COLUMNS,
    read_sweep_csv,
    sweep,
    sweep_csv,
    sweep_statistics,
    write_sweep_csv,
)
from lqgobs_drake.simulate import GOAL_HOLD_S

#: Seeds of the reduced corridor sweep: enough rows for the statistics and the CSV to have
#: something to add up; the rates come from the recorded 1,000-seed sweep
#: (tests/test_sweep_results.py).
CORRIDOR_SEEDS = 4


@pytest.fixture(scope="module")
def corridor_rows():
    return sweep(load_scenario("l-corridor"), seeds=CORRIDOR_SEEDS, progress=False)


def test_reduced_corridor_sweep_is_safe(corridor_rows):
    stats = sweep_statistics(corridor_rows)
    assert stats["runs"] == CORRIDOR_SEEDS
    assert [r["seed"] for r in corridor_rows] == list(range(CORRIDOR_SEEDS))
    assert stats["collisions"] == 0 and stats["collision_seeds"] == []
    assert stats["goal_rate"] == 1.0
    c = stats["min_clearance_m"]
    assert 0.0 < c["min"] <= c["p5"] <= c["median"] <= c["p95"] <= c["max"] < 1.35
    assert c["min"] == min(r["min_clearance_m"] for r in corridor_rows)
    assert stats["blocked_cycles"]["total"] == sum(r["blocked_cycles"] for r in corridor_rows)
    # The time to goal is the final arrival: the robot's rest spread at its goal (about 0.26 m
    # a coordinate) against the 0.2 m tolerance takes it in and out before it stays for
    # GOAL_HOLD_S, and the run stops that long after (simulate.run_scenario).
    assert 5.0 < stats["time_to_goal_s"] < load_scenario("l-corridor").duration - GOAL_HOLD_S
    for r in corridor_rows:
        assert r["simulated_s"] - r["time_to_goal_s"] == pytest.approx(GOAL_HOLD_S, abs=0.05)


def test_reduced_disc_sweep_is_safe():
    rows = sweep(load_scenario("disc"), seeds=[3, 5, 8], progress=False)
    stats = sweep_statistics(rows)
    assert [r["seed"] for r in rows] == [3, 5, 8]
    assert stats["collisions"] == 0 and stats["min_clearance_m"]["min"] > 0


def test_sweep_rows_repeat_per_seed(corridor_rows):
    again = sweep(load_scenario("l-corridor"), seeds=[2], progress=False)[0]
    for key in ("min_clearance_m", "time_to_goal_s", "cycles", "blocked_cycles"):
        assert again[key] == corridor_rows[2][key]


def test_csv_round_trip(tmp_path, corridor_rows):
    out = tmp_path / "sub" / "sweep.csv"
    write_sweep_csv(corridor_rows, out)
    header = out.read_text().splitlines()[0].split(",")
    assert header[: len(SUMMARY_COLUMNS)] == list(SUMMARY_COLUMNS)
    back = read_sweep_csv(out)
    assert len(back) == CORRIDOR_SEEDS
    for row, orig in zip(back, corridor_rows, strict=True):
        assert row["seed"] == orig["seed"] and row["collided"] is orig["collided"]
        assert row["min_clearance_m"] == orig["min_clearance_m"]  # repr round-trips exactly
    assert sweep_statistics(back) == sweep_statistics(corridor_rows)
    assert list(tmp_path.glob("sub/.*.tmp")) == []


def test_csv_write_failure_leaves_nothing(tmp_path, corridor_rows):
    (tmp_path / "blocker").write_text("a file where a folder should be")
    with pytest.raises(OSError):
        write_sweep_csv(corridor_rows, tmp_path / "blocker" / "sweep.csv")
    target = tmp_path / "sweep.csv"
    with pytest.raises(LQGObsError, match="no sweep rows"):
        write_sweep_csv([], target)
    assert not target.exists()


def test_statistics_on_known_rows():
    rows = [
        {
            "seed": i,
            "collided": i == 3,
            "reached_goal": i % 2 == 0,
            "time_to_goal_s": float(i) if i % 2 == 0 else None,
            "min_clearance_m": float(i) / 10 - 0.25,
            "blocked_cycles": i,
            "selector_ms_p95": 1.0 + i,
            "rejected_samples": 2,
            "overrun_cycles": i // 2,
        }
        for i in range(5)
    ]
    stats = sweep_statistics(rows)
    assert stats["collisions"] == 1 and stats["collision_seeds"] == [3]
    assert stats["goal_rate"] == pytest.approx(0.6)
    assert stats["time_to_goal_s"] == 2.0
    assert stats["blocked_cycles"] == {"total": 10, "mean": 2.0, "max": 4}
    assert stats["runs_with_blocked_cycles"] == 4
    c = stats["min_clearance_m"]
    assert c["min"] == pytest.approx(-0.25) and c["max"] == pytest.approx(0.15)
    assert c["median"] == pytest.approx(-0.05)
    assert c["p5"] == pytest.approx(np.percentile([-0.25, -0.15, -0.05, 0.05, 0.15], 5))
    assert stats["faults"] == {"overrun_cycles": 4, "rejected_samples": 10}
    assert "None" not in sweep_csv(rows) and ",," in sweep_csv(rows)


def test_statistics_say_whether_the_runs_had_limits():
    base = {"collided": False, "reached_goal": True, "time_to_goal_s": 1.0,
            "min_clearance_m": 0.5, "blocked_cycles": 0, "selector_ms_p95": 1.0}  # fmt: skip
    on = [{**base, "seed": i, "limits": v, "max_speed_mps": 1.0 + i} for i, v in
          enumerate([True, "true", "True"])]  # fmt: skip
    stats = sweep_statistics(on)
    assert stats["limits"] == "on" and stats["limit_extremes"]["max_speed_mps"] == 3.0
    assert sweep_statistics([{**base, "seed": 0, "limits": "false"}])["limits"] == "off"
    mixed = [{**base, "seed": 0, "limits": True}, {**base, "seed": 1, "limits": False}]
    assert sweep_statistics(mixed)["limits"] == "mixed"
    assert "limits" not in sweep_statistics([{**base, "seed": 0}])


@pytest.mark.parametrize("seeds", [0, -3, [], [1, -1], [1.5], "3", True])
def test_bad_seeds(seeds):
    with pytest.raises(LQGObsError, match="seed"):
        sweep(load_scenario("disc"), seeds=seeds, progress=False)


def _rows(collided: list[bool], reached: list[bool]) -> list[dict]:
    return [
        {
            "seed": i,
            "collided": c,
            "reached_goal": g,
            "time_to_goal_s": 5.0 if g else None,
            "min_clearance_m": 0.1 * i,
            "blocked_cycles": 0,
        }
        for i, (c, g) in enumerate(zip(collided, reached, strict=True))
    ]


def test_rates_and_their_exact_bounds_by_hand():
    from scipy.stats import binom

    # 2 collisions and 7 goals in 10 runs.
    rows = _rows([i in (2, 6) for i in range(10)], [i < 7 for i in range(10)])
    stats = sweep_statistics(rows)
    assert stats["runs"] == 10 and stats["collisions"] == 2 and stats["collision_seeds"] == [2, 6]
    assert stats["collision_rate"] == 0.2 and stats["goal_rate"] == 0.7
    # One-sided exact bound u: P(X <= 2 | n=10, u) = 0.05; published value 0.5069.
    u = stats["collision_rate_upper95"]
    assert binom.cdf(2, 10, u) == pytest.approx(0.05, abs=1e-9)
    assert u == pytest.approx(0.5069, abs=1e-4)
    # Two-sided exact: P(X >= 2 | lo) = P(X <= 2 | hi) = 0.025; tables: [0.0252, 0.5561].
    lo, hi = stats["collision_rate_interval95"]
    assert binom.sf(1, 10, lo) == pytest.approx(0.025, abs=1e-9)
    assert binom.cdf(2, 10, hi) == pytest.approx(0.025, abs=1e-9)
    assert (lo, hi) == pytest.approx((0.0252, 0.5561), abs=1e-4)
    glo, ghi = stats["goal_rate_interval95"]  # 7 of 10: [0.3475, 0.9333]
    assert (glo, ghi) == pytest.approx((0.3475, 0.9333), abs=1e-4)
    assert stats["confidence"] == 0.95


def test_no_collision_bound_is_the_rule_of_three():
    stats = sweep_statistics(_rows([False] * 20, [True] * 20))
    assert stats["collisions"] == 0 and stats["collision_rate"] == 0.0
    assert stats["collision_rate_upper95"] == pytest.approx(1 - 0.05 ** (1 / 20), rel=1e-12)
    assert stats["collision_rate_upper95"] == pytest.approx(0.1391, abs=1e-4)  # ~3/20
    assert stats["goal_rate_interval95"] == [pytest.approx(0.025 ** (1 / 20)), 1.0]
    assert stats["collision_rate_interval95"] == [0.0, pytest.approx(1 - 0.025 ** (1 / 20))]


def test_format_statistics_shows_the_bounds_and_wall_time():
    from lqgobs_drake.analysis.sweep import format_statistics

    stats = sweep_statistics(_rows([i == 0 for i in range(4)], [True] * 4))
    stats.update(wall_time_s=3.25, workers=2, engine="process")
    text = format_statistics(stats)
    assert "1 collided (rate 0.25, <= 0.751 at 95 %)" in text
    # 0.025^(1/4) = 0.3976: the lower end is rounded down, so the printed interval holds it.
    assert "goal reached in 100 % (95 % interval 39.7-100 %)" in text
    assert text.endswith("3.2 s wall on 2 worker(s) (process)")
    # 1,000 of 1,000: the exact interval is [0.99632, 1], not "100-100 %".
    many = format_statistics(sweep_statistics(_rows([False] * 1000, [True] * 1000)))
    assert "goal reached in 100 % (95 % interval 99.6-100 %)" in many


def test_read_sweep_csv_skips_the_signature_line(tmp_path, corridor_rows):
    plain = tmp_path / "plain.csv"
    write_sweep_csv(corridor_rows[:3], plain)
    signed = tmp_path / "signed.csv"
    signed.write_text('# lqgobs-sweep {"scenario":"l-corridor"}\n' + plain.read_text())
    assert read_sweep_csv(signed) == read_sweep_csv(plain)
