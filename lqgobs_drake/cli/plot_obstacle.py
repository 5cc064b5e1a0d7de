"""``lqgobs plot-obstacle``: the LQG-Obstacles of a planar start state (paper Fig. 2/4)."""

from __future__ import annotations

import math

from tqdm import tqdm

from ..core.obstacle.obstacle import BOUNDS
from ..errors import LQGObsError
from ..scenario import load_scenario
from .common import OUTPUT_NOTE, check_out, check_probability


def _check_limits(limits, flag: str) -> tuple[float, float] | None:
    if limits is None:
        return None
    lo, hi = limits
    if not (math.isfinite(lo) and math.isfinite(hi)):
        raise LQGObsError(f"{flag} must be two finite numbers, got {lo:g} {hi:g}")
    if lo >= hi:
        raise LQGObsError(f"{flag} MIN must be less than MAX, got {lo:g} {hi:g}")
    return float(lo), float(hi)


def cmd_plot_obstacle(args) -> int:
    """``lqgobs plot-obstacle``: the start state's LQG-Obstacles for each --p, as a PNG."""
    from ..visualization.plotting import plot_obstacle

    for p in args.p:
        check_probability(p)
    xlim = _check_limits(args.xlim, "--xlim")
    ylim = _check_limits(args.ylim, "--ylim")
    out = check_out(args.out, ".png", "--out")
    scenario = load_scenario(args.scenario).plan()
    if scenario.robot_type != "planar":
        raise LQGObsError(f"plot-obstacle draws planar scenarios; {scenario.name!r} is not planar")
    with tqdm(total=len(args.p), desc="plot-obstacle", unit="p", leave=False, disable=None) as bar:
        plot_obstacle(scenario, args.p, out, bound=args.bound, progress=bar, xlim=xlim, ylim=ylim)
    print(f"LQG-Obstacles for p = {', '.join(f'{p:g}' for p in args.p)} written to {out}")
    return 0


def add_parser(sub) -> None:
    """The ``plot-obstacle`` subcommand's parser."""
    plot = sub.add_parser(
        "plot-obstacle",
        help="draw the LQG-Obstacles of one state (Fig. 2/4)",
        description="Draw the LQG-Obstacles of a planar scenario's start state (position and "
        "start_velocity) for several p, over the obstacles grown by the robot's radius. The "
        "view fits the obstacles, the guiding path and the start, plus a margin of 1 m (or 10% "
        "of the larger side); --xlim and --ylim set it.",
        epilog=OUTPUT_NOTE,
    )
    plot.add_argument("scenario", help="a planar scenario (e.g. disc)")
    plot.add_argument(
        "--p",
        type=float,
        nargs="+",
        default=[0.01, 0.02, 0.03, 0.05, 1.0],
        metavar="P",
        help="probability bounds to draw (default 0.01 0.02 0.03 0.05 1)",
    )
    plot.add_argument(
        "--bound",
        choices=BOUNDS,
        default="ellipsoid",
        help="chance bound (default ellipsoid)",
    )
    plot.add_argument(
        "--xlim",
        type=float,
        nargs=2,
        default=None,
        metavar=("XMIN", "XMAX"),
        help="x range of the view (m; default: fitted to the scenario)",
    )
    plot.add_argument(
        "--ylim",
        type=float,
        nargs=2,
        default=None,
        metavar=("YMIN", "YMAX"),
        help="y range of the view (m; default: fitted to the scenario)",
    )
    plot.add_argument(
        "--out",
        required=True,
        metavar="FILE.png",
        help="output PNG file (its directory must exist)",
    )
    plot.set_defaults(func=cmd_plot_obstacle)
