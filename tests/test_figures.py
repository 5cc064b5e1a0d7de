"""The figures quoted by the README and the docs agree with the result files that hold them
(``analysis.figures``), and the mechanism notices a figure that does not."""

import json
import subprocess
import sys
from pathlib import Path

import pytest

from lqgobs_drake.analysis.figures import (
    FIGURES,
    QUOTING_FILES,
    marked_figures,
    render,
    stale_figures,
    update_text,
)
from lqgobs_drake.errors import LQGObsError

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.parametrize("rel", QUOTING_FILES)
def test_every_quoted_figure_agrees_with_its_json(rel):
    text = (ROOT / rel).read_text()
    stale = stale_figures(text, ROOT)
    assert not stale, "run `python docs/make_figures.py`: " + "; ".join(
        f"{name}: {quoted!r} vs {fresh!r}" for name, quoted, fresh in stale
    )


def test_every_figure_is_quoted_somewhere():
    quoted = {name for rel in QUOTING_FILES for name, _ in marked_figures((ROOT / rel).read_text())}
    assert quoted == set(FIGURES)


def _copy_results(tmp_path, name):
    source = FIGURES[name].source
    (tmp_path / "docs" / "results").mkdir(parents=True)
    data = json.loads((ROOT / "docs" / "results" / source).read_text())
    return tmp_path / "docs" / "results" / source, data


def test_a_changed_json_makes_its_quoted_figure_stale(tmp_path):
    # The run summary of the README with one more cycle: the figure no longer agrees, and
    # rewriting it from the JSON quotes the new count.
    path, data = _copy_results(tmp_path, "run-l-corridor")
    path.write_text(json.dumps(data))
    text = f"before <!-- figure:run-l-corridor -->{render('run-l-corridor', tmp_path)}"
    text += "<!-- /figure --> after"
    assert stale_figures(text, tmp_path) == []
    data["cycles"] += 1
    path.write_text(json.dumps(data))
    (stale,) = stale_figures(text, tmp_path)
    assert stale[0] == "run-l-corridor"
    fresh = update_text(text, tmp_path)
    assert f"{data['cycles']} cycles" in fresh
    assert fresh.startswith("before ") and fresh.endswith(" after")
    assert stale_figures(fresh, tmp_path) == []


def test_the_collision_probability_figure_reads_its_numbers(tmp_path):
    path, data = _copy_results(tmp_path, "collision-probability")
    data.update(
        max_instant_probability=0.00078, ratio_below_p=12.82, cumulative_probability=0.0033,
        analytic_max_instant_probability=0.000702, analytic_ratio_below_p=14.24,
        duration_s=10.0, trials=100000, seconds=3.8,
    )  # fmt: skip
    path.write_text(json.dumps(data))
    assert render("collision-probability", tmp_path) == (
        "100,000 exact trials in 3.8 s. Ellipsoid bound: max per-instant 7.8e-4 (13× below p; "
        "exact Gaussian 7.0e-4, 14×), cumulative 3.3e-3 at 10 s"
    )


def test_an_unknown_figure_is_refused(tmp_path):
    with pytest.raises(LQGObsError, match="unknown figure 'nope'"):
        update_text("<!-- figure:nope -->1<!-- /figure -->", tmp_path)


def test_the_script_checks_the_repository():
    done = subprocess.run(
        [sys.executable, str(ROOT / "docs" / "make_figures.py"), "--check"],
        capture_output=True, text=True, timeout=120, check=False,
    )  # fmt: skip
    assert done.returncode == 0, done.stdout + done.stderr


def test_a_comparison_table_reads_each_method(tmp_path):
    path, data = _copy_results(tmp_path, "compare-disc")
    method = data["methods"]["lqg-obstacles"]
    method.update(
        collisions=2, collision_rate_upper95=0.03112, goal_rate=0.94,
        goal_rate_interval95=[0.8975, 0.9686], time_to_goal_median_s=7.1575,
        min_clearance_p5_m=0.24815, cycle_ms_median=0.4355, cycle_ms_p95=1.7023,
        infeasible_cycles=0, blocked_cycles=1187,
    )  # fmt: skip
    path.write_text(json.dumps(data))
    row = "| lqg-obstacles | 2 (0.0311) | 94.0 % (89.8–96.9 %) | 7.16 s | 0.248 m "
    row += "| 0.44 / 1.70 ms | 0 (1,187 blocked) |"
    assert row in render("compare-disc", tmp_path).splitlines()


def test_a_sweep_table_reads_every_file_of_its_folder(tmp_path):
    folder = tmp_path / "docs" / "results" / "sweeps"
    folder.mkdir(parents=True)
    for source in sorted((ROOT / "docs" / "results" / "sweeps").glob("*.json")):
        (folder / source.name).write_text(source.read_text())
    text = f"<!-- figure:sweeps-100 -->{render('sweeps-100', tmp_path)}<!-- /figure -->"
    rows = [line for line in text.splitlines() if line.startswith("| ")][1:]  # past the header
    assert [r.split(" | ")[0] for r in rows] == [f"| {p.stem}" for p in sorted(folder.glob("*"))]
    data = json.loads((folder / "disc.json").read_text())
    data["collisions"], data["collision_seeds"] = 1, [17]
    (folder / "disc.json").write_text(json.dumps(data))
    (stale,) = stale_figures(text, tmp_path)
    assert stale[0] == "sweeps-100" and "1 (" in stale[2] and "seed 17" in stale[2]


def test_the_experiment_sentences_read_their_numbers():
    # Hand-made results with known answers (the renderers' arithmetic is only formatting).
    from lqgobs_drake.analysis.figures import (
        render_method_traces,
        render_noise_sweep,
        render_window_altitude,
    )

    crossings = [{"offset_m": x} for x in (0.26, 0.1, 0.14)]
    windows = {"summary": {"time_to_goal_s": 4.83}, "crossings": crossings}
    assert render_window_altitude(windows) == (
        "reaches the goal in 4.8 s, passing the windows' centres within 0.26, 0.10 and 0.14 m"
    )
    run = {"reached_goal": True, "collided": False, "blocked_cycles": 0, "time_to_goal_s": 2.5}
    short = {**run, "reached_goal": False, "time_to_goal_s": None}
    runs = [
        {**run, "level": 0.0, "kind": "maximum_likelihood", "closest_approach_m": 0.17},
        {**run, "level": 2.0, "kind": "maximum_likelihood", "closest_approach_m": 0.26},
        {**run, "level": 2.0, "kind": "noisy", "closest_approach_m": 0.3, "blocked_cycles": 7,
         "time_to_goal_s": 9.04},
        {**short, "level": 5.0, "kind": "maximum_likelihood", "closest_approach_m": 0.6,
         "final_distance_to_goal_m": 2.92},
        {**short, "level": 5.0, "kind": "noisy", "closest_approach_m": 0.2,
         "final_distance_to_goal_m": 3.12},
        {**short, "level": 10.0, "kind": "noisy", "collided": None, "reached_goal": None,
         "closest_approach_m": None, "refused": "cannot rest within its limits"},
    ]  # fmt: skip
    assert render_noise_sweep({"runs": runs}) == (
        "0–2× reach the goal without collision (the noisy 2× run waits, blocked in 7 cycles, "
        "and arrives at 9.0 s); 5× stops short, 2.9–3.1 m from the goal; 10× is refused (the "
        "robot cannot rest within its limits); the maximum-likelihood traces' closest "
        "approaches: 0.17, 0.26, 0.60 m"
    )
    methods = {
        "lqg-obstacles": {"min_clearance_m": 0.2051, "time_to_goal_s": 8.18},
        "cc-mpc": {"min_clearance_m": 0.4605, "time_to_goal_s": 17.475},
    }
    assert render_method_traces({"methods": methods}) == (
        "0.46 m against 0.21 m of clearance, 17.5 s against 8.2 s to the goal"
    )


def test_the_nonlinear_risk_sentence_reads_its_counts():
    # Hand-made counts: 3 of 2,000 at the worst instant, 5 of 2,000 with the limits; the
    # intervals quoted are those of the file (the renderer only formats them).
    from lqgobs_drake.analysis.figures import render_nonlinear_risk

    def rate(k, lo, hi):
        return {"successes": k, "trials": 2000, "interval": [lo, hi]}

    pooled = {
        "max_instant": rate(3, 0.000309, 0.004376),
        "max_instant_with_limits": rate(5, 0.000812, 0.005829),
        "min_commanded_force_n": 2.94,
        "max_tilt_deg": 30.6,
    }
    data = {"trials": 2000, "p": 0.01, "bound": "ellipsoid", "limits": "on", "pooled": pooled}
    assert render_nonlinear_risk(data) == (
        "2,000 trials, p = 0.01, ellipsoid bound, limits on: in collision at the worst instant "
        "3/2,000 (95 % Clopper-Pearson 0.00031–0.0044), in collision or outside the limits "
        "5/2,000 (95 % Clopper-Pearson 0.00081–0.0058); least commanded rotor force 2.9 N, "
        "largest tilt 31°"
    )
    del pooled["max_instant_with_limits"]
    assert "outside the limits" not in render_nonlinear_risk({**data, "limits": "off"})


def test_the_limits_table_reads_its_rows():
    from lqgobs_drake.analysis.figures import render_limits_table

    row = {
        "scenario": "disc", "off_ms_median": 0.1, "off_ms_p95": 0.9, "on_ms_median": 0.2,
        "on_ms_p95": 1.0, "ratio_median": 2.0, "off_cpu_ms_median": 0.1,
        "off_cpu_ms_p95": 0.9, "on_cpu_ms_median": 0.2, "on_cpu_ms_p95": 1.0,
        "ratio_cpu_median": 2.0, "blocked_on": 0.05, "warm_limits_s": 0.01,
        "warm_limits_cpu_s": 0.02, "cells": 1,
    }  # fmt: skip
    text = render_limits_table({"rows": [row], "not_measured": {"swap-4": "several robots"}})
    lines = text.strip().splitlines()
    assert lines[2] == (
        "| disc | 0.10 ms | 0.90 ms | 0.20 ms | 1.00 ms | 2.00× | 0.10 / 0.90 ms "
        "| 0.20 / 1.00 ms | 2.00× | 5 % | 0.01 / 0.02 s (1 cell) |"
    )
    assert lines[3].startswith("| swap-4 | not measured: several robots |")
    assert lines[3].count("|") == lines[0].count("|")
