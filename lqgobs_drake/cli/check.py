"""``lqgobs check``: the feasibility report of a scenario, without simulating."""

from __future__ import annotations

from ..scenario import NOISE_SCALE_MAX, load_scenario
from .common import OUTPUT_NOTE, check_noise_scale, check_out, check_probability, write_json


def cmd_check(args) -> int:
    """``lqgobs check``: the feasibility report (``feasibility.check_scenario``) on stdout;
    exit 0 when feasible, 1 with warnings, 2 for bad input."""
    from ..feasibility import check_scenario

    check_probability(args.p)
    check_noise_scale(args.noise_scale)
    json_path = check_out(args.json, ".json", "--json")
    scenario = load_scenario(args.scenario).with_overrides(p=args.p, noise_scale=args.noise_scale)
    scenario.plan()  # an unreachable goal is bad input (exit 2), not a warning
    report = check_scenario(scenario)
    for line in report.lines():  # the warnings are its "warning: ..." lines
        print(line)
    write_json(json_path, report.to_dict(), "report")
    return report.exit_code


def add_parser(sub) -> None:
    """The ``check`` subcommand's parser."""
    chk = sub.add_parser(
        "check",
        help="check that a scenario's robot can follow its guiding path, without simulating",
        epilog=OUTPUT_NOTE,
        description="Report, per guiding-path segment, the clearance beside the margin the "
        "robot needs (its steady-state 1 - p radius), the start's and goal's clearance, the "
        "planned path (for a scenario that gives a goal), and the first place where the robot "
        "resting on the path finds every target within 0.5 m ahead inside the LQG-Obstacle, "
        "with the obstacle that blocks it. Exit 0 when feasible, 1 with warnings, 2 for bad "
        "input (also a goal inside an obstacle, an unreachable goal, or a planning margin no "
        "path can keep).",
    )
    chk.add_argument("scenario", help="built-in scenario name or the path of a scenario YAML file")
    chk.add_argument(
        "--p", type=float, default=None, metavar="P", help="collision probability bound in (0, 1]"
    )
    chk.add_argument(
        "--noise-scale",
        type=float,
        default=None,
        metavar="S",
        help=f"multiply the noise standard deviations, in [0, {NOISE_SCALE_MAX:g}]",
    )
    chk.add_argument(
        "--json",
        default=None,
        metavar="FILE.json",
        help="also write the report as strict JSON (its directory must exist)",
    )
    chk.set_defaults(func=cmd_check)
