"""The acceptance statistics: the recorded sweeps of ``docs/results/sweeps-1000/`` (1,000 seeds
a scenario) and ``docs/results/sweeps/`` (100), read from their JSON files.

The behaviour tests run a few seeds serially; the rates come from these sweeps, made with
``lqgobs sweep SCENARIO --seeds N --workers 2``. Each file's bounds are recomputed from its
counts by an oracle independent of ``analysis.statistics``: the exact binomial tail, inverted
by root finding (a Clopper–Pearson bound is the rate at which the observed count sits at the
tail's 2.5 % or 5 % point). The claims ``docs/results.md`` makes about them are checked too:
each scenario's per-run collision rate, from 1,000 runs, is below its per-instant bound p at
95 % confidence.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from scipy.optimize import brentq
from scipy.stats import binom

from lqgobs_drake import load_scenario

ROOT = Path(__file__).resolve().parents[1]
FOLDERS = {"sweeps-1000": 1000, "sweeps": 100, "sweeps-limits": 100, "sweeps-limits-1000": 1000}
FILES = sorted(
    (folder, path.stem)
    for folder in FOLDERS
    for path in (ROOT / "docs/results" / folder).glob("*.json")
)
#: Bounds are recomputed to 1e-9 absolute: brentq's tolerance is 1e-12 on the rate, far below
#: the four decimals the tables print.
TOL = 1e-9


def _read(folder: str, name: str) -> dict:
    return json.loads((ROOT / "docs/results" / folder / f"{name}.json").read_text())


def _upper(k: int, n: int, alpha: float) -> float:
    """The rate at which k or fewer events in n trials has probability ``alpha``."""
    if k == n:
        return 1.0
    return brentq(lambda r: binom.cdf(k, n, r) - alpha, 0.0, 1.0, xtol=1e-14)


def _lower(k: int, n: int, alpha: float) -> float:
    """The rate at which k or more events in n trials has probability ``alpha``."""
    if k == 0:
        return 0.0
    return brentq(lambda r: binom.sf(k - 1, n, r) - alpha, 0.0, 1.0, xtol=1e-14)


def test_the_oracle_matches_the_closed_form_with_no_event():
    # 0 of n: P(0 events) = (1 − r)^n = α, so r = 1 − α^(1/n) (0.0295 for 100, 0.0030 for 1,000,
    # the numbers docs/results.md quotes).
    for n, quoted in ((100, 0.0295), (1000, 0.0030)):
        assert _upper(0, n, 0.05) == pytest.approx(1 - 0.05 ** (1 / n), abs=1e-12)
        assert round(_upper(0, n, 0.05), 4) == quoted


def test_every_folder_holds_the_sweeps_the_docs_show():
    names = {folder: {n for f, n in FILES if f == folder} for folder in FOLDERS}
    assert names["sweeps"] == {"3-window", "disc", "l-corridor", "s-maze"}
    assert len(names["sweeps-1000"]) == 13 and names["sweeps"] <= names["sweeps-1000"]
    assert names["sweeps-limits"] == names["sweeps"]
    assert names["sweeps-limits-1000"] and names["sweeps-limits-1000"] <= names["sweeps-1000"]


def test_the_limits_sweeps_ran_with_the_limits_and_kept_them():
    """The sweeps-limits files (100 and 1,000 seeds) come from runs whose robots all had their
    default limits; the quadrotor's rotor-force command never went below 0 and its true tilt
    stayed within the
    tilt octagon's corner, 0.5 / cos(π/8) = 0.541 rad (the octagon of half-width 0.5 rad on
    the rotation vector, certified per instant with 0.1 of p: a rare excursion would be
    allowed, none happened; s-maze's runs reach 0.52 rad, between the octagon's faces and
    its corners); the planar robots' applied acceleration stayed within 3 m/s² (the plant
    saturates there)."""
    for folder, name in [(f, n) for f, n in FILES if f.startswith("sweeps-limits")]:
        d = _read(folder, name)
        assert d["limits"] == "on", name
        ext = d["limit_extremes"]
        if "max_tilt_rad" in ext:
            corner = 0.5 / np.cos(np.pi / 8)
            assert ext["min_commanded_thrust"] >= 0.0 and ext["max_tilt_rad"] <= corner, name
        else:
            assert ext["max_applied_acceleration"] <= 3.0 + 1e-12, name


@pytest.mark.parametrize(("folder", "name"), FILES)
def test_the_recorded_bounds_follow_from_the_counts(folder, name):
    d = _read(folder, name)
    n, k = d["runs"], d["collisions"]
    assert (d["scenario"], d["first_seed"], n, d["confidence"]) == (name, 0, FOLDERS[folder], 0.95)
    seeds = d["collision_seeds"]
    assert len(seeds) == k and seeds == sorted(set(seeds)) and all(0 <= s < n for s in seeds)
    assert d["collision_rate"] == k / n
    assert d["collision_rate_upper95"] == pytest.approx(_upper(k, n, 0.05), abs=TOL)
    lo, hi = d["collision_rate_interval95"]
    assert (lo, hi) == (
        pytest.approx(_lower(k, n, 0.025), abs=TOL),
        pytest.approx(_upper(k, n, 0.025), abs=TOL),
    )
    goals = round(d["goal_rate"] * n)
    assert goals / n == d["goal_rate"]
    lo, hi = d["goal_rate_interval95"]
    assert lo == pytest.approx(_lower(goals, n, 0.025), abs=TOL)
    assert hi == pytest.approx(_upper(goals, n, 0.025), abs=TOL)


@pytest.mark.parametrize(
    ("folder", "name"), [(f, n) for f, n in FILES if f in ("sweeps-1000", "sweeps-limits-1000")]
)
def test_each_per_run_collision_rate_is_below_the_scenarios_p(folder, name):
    """A run has hundreds of instants, each held below p; the per-run rate's 95 % bound from
    1,000 runs must still be below p (docs/results.md, "Statistics of safety"), with the
    limits off and on. 100 runs cannot show it for p = 0.01: 0 of 100 bounds the rate by
    0.0295 only."""
    d = _read(folder, name)
    p = load_scenario(name).p
    assert _upper(d["collisions"], d["runs"], 0.05) < p, (name, d["collisions"], p)


def test_the_sentences_about_the_collisions_read_their_counts():
    """The figures the text of docs/results.md gives beside the tables."""
    seeds = {
        name: _read("sweeps-1000", name)["collision_seeds"]
        for f, name in FILES
        if f == "sweeps-1000"
    }
    # "The three collisions in 3,000 planar runs": disc, l-corridor and slalom.
    assert sum(len(seeds[n]) for n in ("disc", "l-corridor", "slalom")) == 3
    assert seeds["l-corridor"] == [706] and seeds["slalom"] == [140, 266]
    # crossing: four collisions, per run 0.4 %, at most 0.91 % at 95 %; seed 706 is also
    # l-corridor's; tracked, one remains (seed 784).
    assert seeds["crossing"] == [706, 784, 803, 901]
    assert round(100 * _upper(4, 1000, 0.05), 2) == 0.91
    assert seeds["crossing-tracked"] == [784]
    # quad-swap: one collision (seed 264), at most 0.47 % at 95 %, against p = 3 %.
    assert seeds["quad-swap"] == [264] and round(100 * _upper(1, 1000, 0.05), 2) == 0.47
    assert load_scenario("quad-swap").p == 0.03
    # With the limits, l-corridor's two collisions (seeds 743, 803), at most 0.63 % at 95 %.
    limited = _read("sweeps-limits-1000", "l-corridor")
    assert limited["collision_seeds"] == [743, 803]
    assert round(100 * limited["collision_rate_upper95"], 2) == 0.63
    # With the limits, crossing's three (seeds 645, 696, 743), at most 0.77 % at 95 %.
    limited = _read("sweeps-limits-1000", "crossing")
    assert limited["collision_seeds"] == [645, 696, 743]
    assert round(100 * limited["collision_rate_upper95"], 2) == 0.77
    # The planar teams: no collision of any kind in 1,000 runs; one run each short of its goal.
    for name in ("swap-4", "swap-8"):
        d = _read("sweeps-1000", name)
        assert d["collisions"] == 0 and d["goal_rate"] == 0.999
        assert d["robot_runs"] == 1000 * len(load_scenario(name).robots)


@pytest.mark.parametrize(("folder", "name"), FILES)
def test_no_fault_was_injected_and_the_gate_raised_no_false_alarm(folder, name):
    """The sweeps run without injected faults, so every measurement the χ² gate rejected
    would be a false alarm, and every dropped camera frame a bug: there are none."""
    faults = _read(folder, name)["faults"]
    assert faults["injected_fault_samples"] == 0
    assert faults["rejected_samples"] == 0
    assert faults.get("dropped_frames", 0) == 0


def test_the_closing_window_stress_sweep():
    """The stress scenario (a shutter closes a window in front of a quadrotor at 3 m/s): 200
    seeded runs with its limits, no collision (its exact bound recomputed from the counts),
    every run at the goal; its rotor-force command never below 0 and its true tilt within
    θ_max = 0.5 rad in every logged step."""
    d = json.loads((ROOT / "docs/results/stress/closing-window.json").read_text())
    assert (d["scenario"], d["runs"], d["first_seed"], d["limits"]) == (
        "closing-window",
        200,
        0,
        "on",
    )
    assert d["collisions"] == 0 and d["goal_rate"] == 1.0
    assert d["collision_rate_upper95"] == pytest.approx(_upper(0, 200, 0.05), abs=TOL)
    ext = d["limit_extremes"]
    assert ext["min_commanded_thrust"] >= 0.0 and ext["min_applied_thrust"] >= 0.0
    assert ext["max_tilt_rad"] <= 0.5
