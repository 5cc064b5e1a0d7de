"""``lqgobs serve``: the scenario's controller on LCM channels in real time."""

from __future__ import annotations

from ..scenario import DURATION_MAX, load_scenario
from .common import OUTPUT_NOTE, check_duration, check_out, write_json


def cmd_serve(args) -> int:
    """Serve the scenario's controller on LCM in real time (docs/hardware.md)."""
    from ..hardware import build_lcm_controller, run_served
    from ..hardware.applied import check_lag

    check_duration(args.duration)
    lag = check_lag(args.command_lag)
    status_path = check_out(args.status_json, ".json", "--status-json")
    scenario = load_scenario(args.scenario).plan()
    diagram, handles = build_lcm_controller(
        scenario, lcm_url=args.lcm_url, watchdog=args.watchdog, realtime_rate=1.0,
        command_lag=lag,
    )  # fmt: skip
    duration = scenario.duration if args.duration is None else args.duration
    print(
        f"serving {scenario.name} on {args.lcm_url} for {duration:g} s "
        f"(measurements on {handles.channels.measurement}, commands on "
        f"{handles.channels.command}, status on {handles.channels.status})"
    )
    summary = run_served(diagram, handles, duration=duration)
    median, p99 = summary["latency_median_ms"], summary["latency_p99_ms"]
    latency = (
        "no measurement answered"
        if median is None
        else (f"latency {median:.2f} ms median, {p99:.2f} ms p99")
    )
    print(
        f"{summary['commands_published']} commands, {summary['measurements_received']} "
        f"measurements, {latency}; {summary['deadline_misses']} deadline misses; watchdog "
        f"{'TRIPPED' if summary['watchdog_tripped'] else 'clear'} "
        f"({summary['watchdog_trips']} trips)"
    )
    write_json(status_path, summary, "summary")
    return 0


def add_parser(sub) -> None:
    serve = sub.add_parser(
        "serve",
        help="run a scenario's controller on LCM channels in real time",
        epilog=OUTPUT_NOTE,
        description="Run the scenario's LQG-Obstacle controller (estimator, selector, LQG law) "
        "in real time against LCM: measurements in, commands and status out "
        "(docs/hardware.md). With no measurement for --watchdog seconds it commands the robot to "
        "stop at its estimate.",
    )
    serve.add_argument("scenario", help="built-in scenario name or a scenario YAML file")
    serve.add_argument(
        "--lcm-url", required=True, metavar="URL",
        help="LCM URL, e.g. udpm://239.255.76.67:7667?ttl=0 or memq:// (in-process)",
    )  # fmt: skip
    serve.add_argument(
        "--duration", type=float, default=None, metavar="SECONDS",
        help=f"seconds to serve, in (0, {DURATION_MAX:g}] (default the scenario's duration)",
    )  # fmt: skip
    serve.add_argument(
        "--watchdog", type=float, default=0.2, metavar="SECONDS",
        help="stop the robot after this long without a measurement (default 0.2 s)",
    )  # fmt: skip
    serve.add_argument(
        "--command-lag", type=int, default=0, metavar="PERIODS",
        help="command periods (5 ms) between a command's publication and the robot applying "
        "it; the estimator integrates each command that late (default 0)",
    )  # fmt: skip
    serve.add_argument(
        "--status-json", default=None, metavar="FILE.json",
        help="write the final summary as strict JSON (its directory must exist)",
    )  # fmt: skip
    serve.set_defaults(func=cmd_serve)
