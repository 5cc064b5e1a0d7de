"""The figures the README and the docs quote, rendered from the result files that hold them.

A quoted figure sits in a Markdown file between two markers,
``<!-- figure:NAME -->`` and ``<!-- /figure -->`` (on one line, inside a table cell, or
around whole lines), and its text is ``FIGURES[NAME]`` applied to the JSON file
``docs/results/<FIGURES[NAME].source>``. ``update_text`` rewrites every marked figure from
its JSON, ``stale_figures`` lists those whose text differs: ``docs/make_figures.py`` runs the
first, a test the second, so a result file and the prose that quotes it cannot drift apart.
"""

from __future__ import annotations

import json
import math
import re
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from ..errors import LQGObsError
from .statistics import outward

#: A marked figure: group 1 its name, group 2 its text.
MARKER = re.compile(r"<!-- figure:([a-z0-9-]+) -->(.*?)<!-- /figure -->", re.DOTALL)
#: The Markdown files that may quote figures, relative to the repository's root: the README and
#: every page of ``docs/`` (a test checks that no other page of ``docs/`` exists).
QUOTING_FILES = (
    "README.md",
    "CHANGELOG.md",
    "docs/benchmarks.md",
    "docs/cli.md",
    "docs/design.md",
    "docs/hardware.md",
    "docs/method.md",
    "docs/results.md",
    "docs/scenario-format.md",
    "docs/tutorial.md",
)
RESULTS_DIR = "docs/results"


@dataclass(frozen=True)
class Figure:
    """``render(data) -> str``: the quoted text from the parsed JSON ``source`` (a file name
    in ``docs/results``, or a folder there, ending in ``/``: then ``data`` maps each of its
    JSON files' stems to its parsed content)."""

    source: str
    render: Callable[[dict], str]


def format_ms(value) -> str:
    """A time in ms as the CLI prints it (2 decimals), or n/a (None, inf or nan)."""
    return "n/a" if value is None or not math.isfinite(value) else f"{value:.2f} ms"


def render_run(s: dict) -> str:
    """A fenced block: the ``lqgobs run`` command of the run summary ``s`` (its scenario and
    seed) and the line it prints (``render_run_line``)."""
    command = f"$ lqgobs run {s['scenario']} --seed {s['seed']} --summary s.json --record r.html"
    return f"\n```text\n{command}\n{render_run_line(s)}\n```\n"


def render_run_line(s: dict) -> str:
    """The one-line summary ``lqgobs run`` prints for a one-robot run summary ``s``, with its
    notes: a stall (``render_stall_note``) and the overrun cycles (``render_overruns``)."""
    if s["reached_goal"]:
        goal = f"reached the goal in {s['time_to_goal_s']:.2f} s"
    else:
        goal = f"did not reach the goal ({s['final_distance_to_goal_m']:.2f} m short)"
    c = s["min_clearance_m"]
    clearance = f"{c:.3f} m" if c is not None and math.isfinite(c) else "n/a"
    notes = (";" + render_stall_note(s) if s.get("stalled") else "") + render_overruns(
        s.get("overrun_cycles") or 0
    )
    return (
        f"{s['scenario']} (seed {s['seed']}, p={s['p']:g}, noise x{s['noise_scale']:g}): {goal}; "
        f"{'COLLIDED' if s['collided'] else 'no collision'}, min clearance {clearance}; "
        f"{s['cycles']} cycles, {s['blocked_cycles']} blocked; "
        f"selector {format_ms(s['selector_ms_median'])} median, "
        f"{format_ms(s['selector_ms_p95'])} p95" + notes
    )


def render_stall_note(s: dict) -> str:
    """A summary's stall (``s``: a run's or a team robot's, stalled at its end): where and
    when the latest stall was seen, for how long the robot made no progress in all, and why."""
    where = ", ".join(f"{v:.2f}" for v in s["stall_position"])
    count = s.get("stall_count") or 1
    stalls = f"{count} stall{'s' if count != 1 else ''}"
    return (
        f" STALLED at [{where}] after {s['stall_time_s']:.1f} s ({stalls}, "
        f"{s.get('stalled_s') or 0.0:.1f} s without progress in all): {s['stall_reason']}"
    )


def render_overruns(count: int, per: str = "") -> str:
    """A summary line's note of ``count`` overrun cycles (none: ""), ``per`` robot if given."""
    if not count:
        return ""
    return (
        f"; WARNING: {count} overrun cycle{'s' if count != 1 else ''} (computation longer "
        f"than the control period{': ' + per if per else ''})"
    )


def _sci(value: float) -> str:
    """Two significant digits in e-notation: 0.00064 → ``6.4e-4``."""
    mantissa, exponent = f"{value:.1e}".split("e")
    return f"{mantissa}e{int(exponent)}"


def render_collision_probability(d: dict) -> str:
    """The ellipsoid bound's figures of the collision-probability experiment (paper Fig. 6)."""
    return (
        f"{d['trials']:,} exact trials in {d['seconds']:.1f} s. Ellipsoid bound: "
        f"max per-instant {_sci(d['max_instant_probability'])} "
        f"({d['ratio_below_p']:.0f}× below p; exact Gaussian "
        f"{_sci(d['analytic_max_instant_probability'])}, {d['analytic_ratio_below_p']:.0f}×), "
        f"cumulative {_sci(d['cumulative_probability'])} at {d['duration_s']:g} s"
    )


def render_collision_ratio(d: dict) -> str:
    """How many times below p the ellipsoid bound's largest per-instant probability lies."""
    return f"{d['ratio_below_p']:.0f}×"


def _ms3(value: float) -> str:
    """A time in ms: 2 decimals below 10 ms, 1 below 100 ms, none above."""
    digits = 2 if value < 10 else 1 if value < 100 else 0
    return f"{value:.{digits}f} ms"


def render_timing_table(d: dict) -> str:
    """The Markdown table of the timing experiment (paper Table I) beside the paper's: the
    speedup against the brute force that stops at the first free candidate from the end (the
    paper's procedure at its fastest), and beside it the one against testing every
    candidate."""
    lines = [
        "| scenario | selector median | selector p95 | brute force median | speedup "
        "| every candidate: median, speedup | paper (3.2 GHz i7) |",
        "|---|---|---|---|---|---|---|",
    ]
    for name, r in d["rows"].items():
        paper = "" if r.get("paper_ms") is None else f"{r['paper_ms']:g} ms"
        lines.append(
            f"| {name} | {_ms3(r['selector_ms_median'])} | {_ms3(r['selector_ms_p95'])} "
            f"| {_ms3(r['baseline_early_exit_ms_median'])} "
            f"| {_speedup(r['speedup_early_exit'])} "
            f"| {_ms3(r['baseline_ms_median'])}, {_speedup(r['speedup'])} | {paper} |"
        )
    return "\n" + "\n".join(lines) + "\n"


def render_timing_medians(d: dict) -> str:
    """The selector's medians and the largest p95 of the timing experiment, one line."""
    rows = list(d["rows"].values())
    medians = ", ".join(f"{r['selector_ms_median']:.2g}" for r in rows)
    p95 = max(r["selector_ms_p95"] for r in rows)
    return f"medians {medians} ms, p95 ≤ {p95:.2g} ms"


def render_traces_clearance(d: dict) -> str:
    """The noise-free minimum clearances of the traces experiment (paper Fig. 5), by p."""
    rows = [t for t in d["traces"] if t["panel"] == "maximum_likelihood"]
    values = ", ".join(f"{t['min_clearance_m']:.2f}" for t in rows)
    ps = [t["p"] for t in rows]
    return f"{values} m for p = {ps[0]:g} … {ps[-1]:g}"


def render_window_altitude(d: dict) -> str:
    """The quadrotor through three windows (paper Fig. 1, 8a): its time to the goal and how
    far from each window's centre it passed."""
    offsets = [f"{c['offset_m']:.2f}" for c in d["crossings"]]
    within = ", ".join(offsets[:-1]) + " and " + offsets[-1] if len(offsets) > 1 else offsets[0]
    return (
        f"reaches the goal in {d['summary']['time_to_goal_s']:.1f} s, passing the windows' "
        f"centres within {within} m"
    )


def render_noise_sweep(d: dict) -> str:
    """The S-maze at several noise levels (paper Fig. 7, 8b): which levels reach the goal,
    the slowest noisy arrival, what the levels above do (stop short, or are refused because
    the robot cannot rest within its limits), and the closest approaches of the
    maximum-likelihood traces that ran."""
    runs = d["runs"]
    levels = sorted({r["level"] for r in runs})

    def at(level):
        return [r for r in runs if r["level"] == level]

    through = [v for v in levels if all(r["reached_goal"] and not r["collided"] for r in at(v))]
    top = max(through)
    text = f"0–{top:g}× reach the goal without collision"
    noisy = [r for r in at(top) if r["kind"] == "noisy"]
    if noisy and noisy[0]["blocked_cycles"]:
        n = noisy[0]
        text += (
            f" (the noisy {top:g}× run waits, blocked in {n['blocked_cycles']} cycles, and "
            f"arrives at {n['time_to_goal_s']:.1f} s)"
        )
    for v in (v for v in levels if v > top):
        rs = at(v)
        if any(r.get("refused") for r in rs):
            text += f"; {v:g}× is refused (the robot cannot rest within its limits)"
            continue
        gone = [r["final_distance_to_goal_m"] for r in rs if r.get("final_distance_to_goal_m")]
        where = f", {min(gone):.1f}–{max(gone):.1f} m from the goal" if gone else ""
        crash = any(r["collided"] for r in rs)
        text += f"; {v:g}× stops short{where}" + (", with a collision" if crash else "")
    ml = [r for r in runs if r["kind"] == "maximum_likelihood" and not r.get("refused")]
    approaches = ", ".join(f"{r['closest_approach_m']:.2f}" for r in ml)
    return text + f"; the maximum-likelihood traces' closest approaches: {approaches} m"


def _speedup(x) -> str:
    """A speedup as the tables quote it: n/a, one decimal below 100×, none above."""
    return "n/a" if x is None else f"{x:.0f}×" if x >= 100 else f"{x:.1f}×"


def render_bench_table(d: dict) -> str:
    """The Markdown table of ``lqgobs bench --json`` for several scenarios (``d``: each
    scenario's figures): the selector against the early-exit brute force, beside it the one
    that tests every candidate, and the planning time."""
    lines = [
        "| scenario | robot | selector median | selector p95 | brute force median | speedup "
        "| every candidate: median, speedup | path planned in |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for name, r in d.items():
        plan = r.get("planning")
        planned = "" if plan is None else f"{plan['planning_s_median']:.2f} s"
        lines.append(
            f"| {name} | {r['robot']} | {_ms3(r['selector_ms_median'])} "
            f"| {_ms3(r['selector_ms_p95'])} | {_ms3(r['baseline_early_exit_ms_median'])} "
            f"| {_speedup(r.get('speedup_early_exit'))} "
            f"| {_ms3(r['baseline_ms_median'])}, {_speedup(r['speedup'])} | {planned} |"
        )
    return "\n" + "\n".join(lines) + "\n"


def render_limits_table(d: dict) -> str:
    """The Markdown table of ``lqgobs bench --limits-only --json``: per scenario the selector
    without and with the robot's limits on the same cycles (wall clock and CPU), the ratio of
    the medians and the region's warm-up; teams named with the reason they are left out."""
    lines = [
        "| scenario | off median | off p95 | on median | on p95 | ratio (median) | CPU off "
        "median / p95 | CPU on median / p95 | CPU ratio | blocked with limits | region "
        "warm-up (wall / CPU) |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in d["rows"]:
        cells = "cell" if r["cells"] == 1 else "cells"
        lines.append(
            f"| {r['scenario']} | {r['off_ms_median']:.2f} ms | {r['off_ms_p95']:.2f} ms "
            f"| {r['on_ms_median']:.2f} ms | {r['on_ms_p95']:.2f} ms | {r['ratio_median']:.2f}× "
            f"| {r['off_cpu_ms_median']:.2f} / {r['off_cpu_ms_p95']:.2f} ms "
            f"| {r['on_cpu_ms_median']:.2f} / {r['on_cpu_ms_p95']:.2f} ms "
            f"| {r['ratio_cpu_median']:.2f}× | {100 * r['blocked_on']:.0f} % "
            f"| {r['warm_limits_s']:.2f} / {r['warm_limits_cpu_s']:.2f} s ({r['cells']} {cells}) |"
        )
    for name, why in d.get("not_measured", {}).items():
        lines.append(f"| {name} | not measured: {why} |" + " |" * 9)
    return "\n" + "\n".join(lines) + "\n"


def render_methods_bench_table(d: dict) -> str:
    """The Markdown table of ``lqgobs compare --bench --json``: each method's control-cycle
    median and p95 per scenario, and the simulated time of each run."""
    methods = ("lqg-obstacles", "cc-mpc", "mpc")
    lines = [
        "| scenario | "
        + " | ".join(f"{m} median / p95" for m in methods)
        + " | simulated s (lqg / peers) |",
        "|---|---|---|---|---|",
    ]
    for name, r in d["scenarios"].items():
        cells = [
            f"{r[m]['cycle_ms_median']:.2f} / {r[m]['cycle_ms_p95']:.2f} ms" if m in r else "n/a"
            for m in methods
        ]
        peers = r.get("cc-mpc", r.get("mpc"))
        sim = f"{r['lqg-obstacles']['simulated_s']:.1f} / " + (
            "n/a" if peers is None else f"{peers['simulated_s']:.1f}"
        )
        lines.append(f"| {name} | " + " | ".join(cells) + f" | {sim} |")
    return "\n" + "\n".join(lines) + "\n"


def render_team_table(d: dict) -> str:
    """The Markdown table of ``lqgobs bench --team --json``: the selector's cycle per robot
    for each team size, the share of blocked cycles and the wall time per simulated second
    (where recorded), and the wall time of 10 simulated seconds of swap-8."""
    rows = d["selector"]
    head = " | ".join(f"{r['robots']} robots" for r in rows)
    medians = " | ".join(f"{r['median_ms']:.2f} ms" for r in rows)
    p95s = " | ".join(f"{r['p95_ms']:.2f} ms" for r in rows)
    lines = [
        f"| | {head} | `swap-8`, 10 s |",
        "|---" * (len(rows) + 2) + "|",
        f"| median | {medians} | {d['swap_8_10s_wall_s']:.1f} s |",
        f"| p95 | {p95s} | |",
    ]
    if all("wall_per_simulated_s" in r for r in rows):
        blocked = " | ".join(f"{100 * r['blocked_fraction']:.0f} %" for r in rows)
        wall = " | ".join(f"{r['wall_per_simulated_s']:.1f} s" for r in rows)
        lines += [f"| blocked cycles | {blocked} | |", f"| wall per simulated s | {wall} | |"]
    return "\n" + "\n".join(lines) + "\n"


def render_plaza(d: dict) -> str:
    """The crowd against its two nearest members (``analysis.bench.compare_crowd``)."""
    return (
        f"plaza took a median of {d['crowd_ms_median']:.1f} ms (p95 {d['crowd_ms_p95']:.1f} ms) "
        f"and the same world holding only its two nearest pedestrians "
        f"{d['near_ms_median']:.1f} ms (p95 {d['near_ms_p95']:.1f} ms): "
        f"{d['ratio_median']:.2f}× at the median and {d['ratio_p95']:.2f}× at p95, the limits "
        f"{d['limits']}; the two choose the same candidate in {100 * d['same_choice']:.0f} % of "
        "the cycles"
    )


def render_names(d: dict) -> str:
    """The scenarios of a folder of sweeps, in order, as prose (``disc and l-corridor``)."""
    names = sorted(d)
    return names[0] if len(names) == 1 else ", ".join(names[:-1]) + " and " + names[-1]


def render_plaza_short(d: dict) -> str:
    """The crowd's and its nearest members' selector cycle, median and p95 (README)."""
    return (
        f"plaza (20 pedestrians, 10 tracked): median {d['crowd_ms_median']:.1f} ms, p95 "
        f"{d['crowd_ms_p95']:.1f} ms; its 2 nearest pedestrians alone: "
        f"{d['near_ms_median']:.1f} ms, {d['near_ms_p95']:.1f} ms"
    )


def render_speed_safety_table(d: dict) -> str:
    """The points of one scenario's speed-safety curves (``lqgobs experiment speed-safety``):
    per setting, its collisions with their exact 95 % interval, its goal rate and its median
    time to the goal with the bootstrap interval, intervals rounded outwards."""
    lines = [
        "| method | setting | runs | collisions (95 % interval) | goal reached "
        "| median time to the goal (95 % interval) |",
        "|---|---|---|---|---|---|",
    ]
    for point in d["points"]:
        method, setting = point["label"].split(" ", 1)
        lo, hi = outward(point["collision_rate_interval95"], 4)
        t = point["time_to_goal_median_s"]
        if t is None:
            shown = "never at the goal"
        else:
            t_lo, t_hi = outward(point["time_to_goal_median_interval95"] or [t, t], 2)
            shown = f"{t:.2f} s ({t_lo:.2f}–{t_hi:.2f})"
        lines.append(
            f"| {method} | {setting} | {point['runs']} | {point['collisions']} "
            f"({lo:.4f}–{hi:.4f}) | {100 * point['goal_rate']:.0f} % | {shown} |"
        )
    return "\n" + "\n".join(lines) + "\n"


def render_speed_safety_summary(d: dict) -> str:
    """What one scenario's speed-safety points show (``lqgobs experiment speed-safety``): the
    collisions over every point, each method's goal rates and its fastest setting."""
    points = d["points"]
    runs = sum(p["runs"] for p in points)
    collisions = sum(p["collisions"] for p in points)
    if collisions == 0:
        top = max(p["collision_rate_interval95"][1] for p in points)
        head = (
            f"no collision in any of the {runs:,} runs ({len(points)} settings of "
            f"{points[0]['runs']} seeds; each 95 % interval 0–{outward([0.0, top], 3)[1]:.3f})"
        )
    else:
        head = f"{collisions} collisions in {runs:,} runs of {len(points)} settings"
    parts = [head]
    for method in dict.fromkeys(p["setting"]["method"] for p in points):
        mine = [p for p in points if p["setting"]["method"] == method]
        goals = [100 * p["goal_rate"] for p in mine]
        timed = [p for p in mine if p["time_to_goal_median_s"] is not None]
        best = min(timed, key=lambda p: p["time_to_goal_median_s"])
        low, high = min(goals), max(goals)
        rate = f"{low:.0f} %" if low == high else f"{low:.0f}–{high:.0f} %"
        parts.append(
            f"{method} at its goal in {rate} of the runs, fastest at "
            f"{best['label'].split(' ', 1)[1]} (median {best['time_to_goal_median_s']:.2f} s)"
        )
    return "; ".join(parts)


def render_team_ratio(d: dict) -> str:
    """The per-robot median of 64 robots over that of 16 (``lqgobs bench --team --json``)."""
    return f"{d['ratio_64_16_median']:.2f}×"


def render_method_traces(d: dict) -> str:
    """One seed of each method (``lqgobs experiment method-traces``): the peers' least
    clearance and time to the goal beside the LQG-Obstacles robot's."""
    ours, peer = d["methods"]["lqg-obstacles"], d["methods"]["cc-mpc"]
    return (
        f"{peer['min_clearance_m']:.2f} m against {ours['min_clearance_m']:.2f} m of clearance, "
        f"{peer['time_to_goal_s']:.1f} s against {ours['time_to_goal_s']:.1f} s to the goal"
    )


def render_sweep_throughput(d: dict) -> str:
    """The sweep throughput of ``lqgobs bench --sweep-seeds N`` (the first scenario of
    ``d``): the wall time on 1 and 2 workers of each engine, and whether the rows agreed."""
    s = next(iter(d.values()))["sweep_throughput"]
    by = {(r["engine"], r["workers"]): r for r in s["results"]}
    parts = []
    for engine, label in (("process", "with the process pool"), ("dask", "on embedded Dask")):
        if (engine, 1) in by and (engine, 2) in by:
            one, two = by[(engine, 1)], by[(engine, 2)]
            parts.append(
                f"{one['wall_s']:.1f} s on one worker and {two['wall_s']:.1f} s on two "
                f"({two['speedup']:.2f}×) {label}"
            )
    same = "the same rows" if s["rows_identical"] else "different rows"
    return f"{s['runs']} seeds of {s['scenario']} take " + ", ".join(parts) + f"; {same}"


def _count_with_interval(rate: dict) -> str:
    """``3/2,000 (95 % Clopper-Pearson 0.00031–0.0044)``: a ``rate_summary``'s count and its
    interval."""
    lo, hi = rate["interval"]
    return f"{rate['successes']:,}/{rate['trials']:,} (95 % Clopper-Pearson {lo:.2g}–{hi:.2g})"


def render_nonlinear_risk(d: dict) -> str:
    """The per-instant guarantee on the nonlinear quadrotor (docs/method.md §6, "Limits and
    the trusted region"): the pooled largest fraction of trials in collision at one instant,
    and in collision or outside the limits, with their intervals against p; the least
    commanded rotor force and the largest tilt."""
    pooled = d["pooled"]
    text = (
        f"{d['trials']:,} trials, p = {d['p']:g}, {d['bound']} bound, limits {d['limits']}: in "
        f"collision at the worst instant {_count_with_interval(pooled['max_instant'])}"
    )
    if "max_instant_with_limits" in pooled:
        text += (
            ", in collision or outside the limits "
            f"{_count_with_interval(pooled['max_instant_with_limits'])}"
        )
    return text + (
        f"; least commanded rotor force {pooled['min_commanded_force_n']:.1f} N, largest tilt "
        f"{pooled['max_tilt_deg']:.0f}°"
    )


def _percent(x: float) -> str:
    """A rate in per cent as the tables quote it: ``100`` exactly, else one decimal."""
    return "100" if x >= 0.9995 else f"{100 * x:.1f}"


def _rate_with_interval(rate: float, interval) -> str:
    """``94.0 % (89.7–96.9 %)``: a rate and its 95 % interval."""
    return f"{_percent(rate)} % ({_percent(interval[0])}–{_percent(interval[1])} %)"


def _seconds(value) -> str:
    """A time in s: 2 decimals below 10 s, 1 above; n/a for none."""
    return "n/a" if value is None else f"{value:.{2 if value < 10 else 1}f} s"


def _metres(value) -> str:
    """A distance in m with 3 decimals; n/a for none."""
    return "n/a" if value is None else f"{value:.3f} m"


def render_compare_table(d: dict) -> str:
    """The Markdown table of one ``lqgobs compare`` result (``d["methods"]``: the statistics
    of each method over the same seeds)."""
    lines = [
        "| method | collisions (95 % upper bound) | goal reached (95 % interval) "
        "| median time to goal | min clearance p5 | cycle median / p95 | infeasible cycles |",
        "|---|---|---|---|---|---|---|",
    ]
    for name, m in d["methods"].items():
        infeasible = f"{m['infeasible_cycles']:,}"
        if name == "lqg-obstacles":
            infeasible += f" ({m['blocked_cycles']:,} blocked)"
        lines.append(
            f"| {name} | {m['collisions']} ({m['collision_rate_upper95']:.4f}) "
            f"| {_rate_with_interval(m['goal_rate'], m['goal_rate_interval95'])} "
            f"| {_seconds(m['time_to_goal_median_s'])} | {_metres(m['min_clearance_p5_m'])} "
            f"| {m['cycle_ms_median']:.2f} / {m['cycle_ms_p95']:.2f} ms | {infeasible} |"
        )
    return "\n" + "\n".join(lines) + "\n"


def _sweep_row(name: str, s: dict) -> str:
    """One row of the sweep table from the statistics ``s`` of ``lqgobs sweep --json``."""
    seeds = s.get("collision_seeds") or []
    collisions = f"{s['collisions']} ({s['collision_rate_upper95']:.4f})"
    if seeds:
        collisions += (", seed " if len(seeds) == 1 else ", seeds ") + ", ".join(map(str, seeds))
    goal = _rate_with_interval(s["goal_rate"], s["goal_rate_interval95"])
    goal += f", median {_seconds(s['time_to_goal_s'])}"
    b = s["blocked_cycles"]
    blocked = f"{b['total']:,} in {s['runs_with_blocked_cycles']:,} runs, max {b['max']}"
    c = s["min_clearance_m"]
    if c["min"] is None:
        clearance = "no obstacles"
    else:
        clearance = f"{c['min']:.3f} / {c['p5']:.3f} / {c['median']:.3f}"
    r = s.get("min_robot_distance_m")
    if r is not None:
        clearance += f"; closest robots {r['min']:.3f} / {r['p5']:.3f} / {r['median']:.3f}"
    wall = f"{s['wall_time_s']:,.0f} s, {s['workers']} worker{'s' if s['workers'] > 1 else ''}"
    return f"| {name} | {s['runs']:,} | {collisions} | {goal} | {blocked} | {clearance} | {wall} |"


def render_sweep_table(d: dict) -> str:
    """The Markdown table of the sweeps in one folder (``d``: each scenario's statistics)."""
    lines = [
        "| scenario | runs | collisions (95 % upper bound) | goal reached (95 % interval) "
        "| blocked cycles | min clearance min / p5 / median (m) | wall time |",
        "|---|---|---|---|---|---|---|",
    ]
    lines += [_sweep_row(name, d[name]) for name in sorted(d)]
    return "\n" + "\n".join(lines) + "\n"


#: Every figure a Markdown file may mark, by name.
FIGURES: dict[str, Figure] = {
    "run-l-corridor": Figure("run-l-corridor-seed3.json", render_run),
    "collision-probability": Figure("collision-probability.json", render_collision_probability),
    "collision-ratio": Figure("collision-probability.json", render_collision_ratio),
    "timing-table": Figure("timing.json", render_timing_table),
    "timing-medians": Figure("timing.json", render_timing_medians),
    "traces-clearance": Figure("traces.json", render_traces_clearance),
    "bench-own-worlds": Figure("bench-own-worlds.json", render_bench_table),
    "bench-methods": Figure("bench-methods.json", render_methods_bench_table),
    "bench-limits": Figure("bench-limits.json", render_limits_table),
    "bench-team": Figure("bench-team.json", render_team_table),
    "bench-team-ratio": Figure("bench-team.json", render_team_ratio),
    "bench-plaza": Figure("bench-plaza.json", render_plaza),
    "bench-plaza-short": Figure("bench-plaza.json", render_plaza_short),
    "sweeps-limits-1000-names": Figure("sweeps-limits-1000/", render_names),
    "speed-safety-l-corridor": Figure("speed-safety-l-corridor.json", render_speed_safety_table),
    "speed-safety-l-corridor-summary": Figure(
        "speed-safety-l-corridor.json", render_speed_safety_summary
    ),
    "method-traces": Figure("method-traces.json", render_method_traces),
    "sweep-throughput": Figure("bench-sweep.json", render_sweep_throughput),
    "window-altitude": Figure("window-altitude.json", render_window_altitude),
    "noise-sweep": Figure("noise-sweep.json", render_noise_sweep),
    "nonlinear-risk": Figure("nonlinear-risk.json", render_nonlinear_risk),
    "sweeps-1000": Figure("sweeps-1000/", render_sweep_table),
    "sweeps-100": Figure("sweeps/", render_sweep_table),
    "sweeps-limits": Figure("sweeps-limits/", render_sweep_table),
    "sweeps-limits-1000": Figure("sweeps-limits-1000/", render_sweep_table),
    **{
        f"compare-{name}": Figure(f"compare-{name}.json", render_compare_table)
        for name in (
            "3-window",
            "crossing",
            "crossing-tracked",
            "disc",
            "field-10k",
            "forest",
            "forest-1k",
            "l-corridor",
            "s-maze",
            "slalom",
        )  # fmt: skip
    },
}


def render(name: str, root: Path | str) -> str:
    """The text of figure ``name`` from its JSON under ``root``/``RESULTS_DIR``."""
    figure = FIGURES.get(name)
    if figure is None:
        raise LQGObsError(f"unknown figure {name!r}; known: {', '.join(sorted(FIGURES))}")
    path = Path(root) / RESULTS_DIR / figure.source
    try:
        if figure.source.endswith("/"):  # a folder: each JSON's data by its file's stem
            data = {f.stem: json.loads(f.read_text()) for f in sorted(path.glob("*.json"))}
        else:
            data = json.loads(path.read_text())
    except (OSError, ValueError) as exc:
        raise LQGObsError(f"figure {name!r}: cannot read {path}: {exc}") from exc
    return figure.render(data)


def marked_figures(text: str) -> list[tuple[str, str]]:
    """``(name, text)`` of every marked figure of a Markdown ``text``, in order."""
    return [(m.group(1), m.group(2)) for m in MARKER.finditer(text)]


def update_text(text: str, root: Path | str) -> str:
    """``text`` with every marked figure rewritten from its JSON under ``root``."""
    return MARKER.sub(
        lambda m: f"<!-- figure:{m.group(1)} -->{render(m.group(1), root)}<!-- /figure -->", text
    )


def stale_figures(text: str, root: Path | str) -> list[tuple[str, str, str]]:
    """``(name, quoted, from_json)`` of each marked figure whose text differs from its JSON."""
    out = []
    for name, quoted in marked_figures(text):
        fresh = render(name, root)
        if quoted != fresh:
            out.append((name, quoted, fresh))
    return out


def update_files(root: Path | str, files=QUOTING_FILES) -> list[str]:
    """Rewrite the marked figures of ``files`` (relative to ``root``); returns those changed."""
    changed = []
    for rel in files:
        path = Path(root) / rel
        text = path.read_text()
        new = update_text(text, root)
        if new != text:
            path.write_text(new)
            changed.append(rel)
    return changed
