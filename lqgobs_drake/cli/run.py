"""``lqgobs run``: simulate a scenario and print its one-line summary."""

from __future__ import annotations

import sys

from ..analysis.figures import format_ms, render_overruns, render_run_line, render_stall_note
from ..core.obstacle.obstacle import BOUNDS
from ..scenario import DURATION_MAX, NOISE_SCALE_MAX, load_scenario
from .common import (
    OUTPUT_NOTE,
    SEED_HELP,
    STALL_SECONDS,
    check_duration,
    check_noise_scale,
    check_out,
    check_probability,
    check_seed,
    check_stop_on_stall,
    progress_bar,
    write_json,
)


def cmd_run(args) -> int:
    """``lqgobs run``: simulate the scenario and print its one-line summary (team or one
    robot); write --summary and --record if given."""
    from ..simulate import run_scenario

    check_seed(args.seed)
    check_probability(args.p)
    check_noise_scale(args.noise_scale)
    check_duration(args.duration)
    stop_on_stall = check_stop_on_stall(args.stop_on_stall)
    record = check_out(args.record, ".html", "--record")
    summary_path = check_out(args.summary, ".json", "--summary")
    scenario = (
        load_scenario(args.scenario)
        .with_overrides(
            p=args.p, noise_scale=args.noise_scale, duration=args.duration, bound=args.bound
        )
        .plan()
    )
    from ..feasibility import check_scenario

    for warning in check_scenario(scenario).warnings:
        print(f"lqgobs: warning: {warning}", file=sys.stderr)
    with progress_bar(scenario.duration, f"run {scenario.name}") as bar:
        result = run_scenario(
            scenario, seed=args.seed, record=record, progress=bar, keep_freed_memory=True,
            stop_on_stall=stop_on_stall,
        )  # fmt: skip
    s = result.summary
    if "robots" in s:
        print(team_line(s))
    else:
        print(render_run_line(s))
    if summary_path is not None:
        if scenario.planned is not None and "robots" not in s:
            s = {**s, "planned_path": scenario.planned.to_dict()}
        write_json(summary_path, s, "summary")
    if record is not None:
        print(f"recording written to {record}")
    return 0


def team_line(s: dict) -> str:
    """The one-line summary of a run of several robots, naming each robot: at its goal since
    its final arrival (``simulate.summarise``), or not, with its final distance from it."""
    robots = ", ".join(
        f"{r['name']} " + _goal_note(r) + (" COLLIDED" if r["collided"] else "")
        for r in s["robots"]
    )
    distance = s["min_robot_distance_m"]
    return (
        f"{s['scenario']} (seed {s['seed']}, p={s['p']:g}, noise x{s['noise_scale']:g}, "
        f"{len(s['robots'])} robots): {robots}; "
        f"{'COLLIDED' if s['collided'] else 'no collision'}, "
        f"{s['robot_robot_collisions']} robot-robot collisions, min robot distance "
        f"{distance:.3f} m; selector {format_ms(s['selector_ms_median'])} median, "
        f"{format_ms(s['selector_ms_p95'])} p95" + _team_notes(s)
    )


def _goal_note(r: dict) -> str:
    """A team robot's goal in the team line: ``at goal T s`` (its final arrival), else
    ``goal not reached`` and, when the summary has it, its final distance from it (m: beyond
    the holding radius, or at the goal for less than the hold)."""
    if r["reached_goal"]:
        return f"at goal {r['time_to_goal_s']:.2f} s"
    distance = r.get("final_distance_to_goal_m")
    return "goal not reached" + ("" if distance is None else f" ({distance:.2f} m off)")


def _team_notes(s: dict) -> str:
    """The team line's notes: each robot's stall and the overruns, in all and per robot."""
    notes = ""
    for r in s["robots"]:
        if r.get("stalled"):
            notes += f"; {r['name']}" + render_stall_note(r)
    per = ", ".join(f"{r['name']} {r['overrun_cycles']}" for r in s["robots"])
    return notes + render_overruns(s.get("overrun_cycles") or 0, per)


def add_parser(sub) -> None:
    """The ``run`` subcommand's parser."""
    run = sub.add_parser(
        "run",
        help="simulate a scenario and summarise it",
        epilog=OUTPUT_NOTE,
        description="Simulate a scenario and print a one-line summary. p, bound, noise scale and "
        "duration default to the scenario file's values. A robot reaches its goal when it is "
        "at it at the end of the run and for its last 1 s; it arrives within the goal "
        "tolerance and leaves only beyond the goal's holding radius (the tolerance, or its "
        "resting spread when larger); "
        "the run stops once it has (a team: once every robot has, at once). A robot that "
        f"makes no progress along its path for {STALL_SECONDS:g} s is reported STALLED at the "
        "end if it still is (its last stall: when and where, why, how long in all) and the run "
        "goes on (it may wait and reach the goal); --stop-on-stall ends it. "
        "The recording shows the obstacles, the guiding path, the "
        "flown trajectory, the current target and the predicted 1 - p ellipsoids (toggle "
        "drawing/predicted in Meshcat's controls).",
    )
    run.add_argument(
        "scenario",
        help="built-in scenario name (see `lqgobs scenarios`) or the path of a scenario YAML "
        "file (docs/scenario-format.md)",
    )
    run.add_argument(
        "--seed", type=int, default=0, metavar="N", help=f"noise seed, {SEED_HELP} (default 0)"
    )
    run.add_argument(
        "--p", type=float, default=None, metavar="P", help="collision probability bound in (0, 1]"
    )
    run.add_argument(
        "--bound",
        choices=BOUNDS,
        default=None,
        help="chance bound: the paper's ellipsoid (default), per-primitive halfspace, or "
        "exact (the half-space risk tightened by the Gaussian probability)",
    )
    run.add_argument(
        "--noise-scale",
        type=float,
        default=None,
        metavar="S",
        help="multiply the noise standard deviations, in [0, "
        f"{NOISE_SCALE_MAX:g}] (0 = noise-free)",
    )
    run.add_argument(
        "--duration",
        type=float,
        default=None,
        metavar="SECONDS",
        help=f"simulated seconds, in (0, {DURATION_MAX:g}]",
    )
    run.add_argument(
        "--stop-on-stall",
        type=float,
        default=None,
        metavar="SECONDS",
        help="end the run once it has made no progress along its path for SECONDS "
        f"(>= {STALL_SECONDS:g}; default: never, a stall is only reported)",
    )
    run.add_argument(
        "--record",
        default=None,
        metavar="FILE.html",
        help="write a self-contained Meshcat HTML (its directory must exist; not a symbolic "
        "link or a FIFO)",
    )
    run.add_argument(
        "--summary",
        default=None,
        metavar="FILE.json",
        help="write the run summary as strict JSON (its directory must exist; not a symbolic "
        "link or a FIFO)",
    )
    run.set_defaults(func=cmd_run)
