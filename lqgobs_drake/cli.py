"""The ``lqgobs`` command line. Bad input gives one line on stderr and exit code 2."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from tqdm import tqdm

from .errors import LQGObsError

PAPER_MS = {"l-corridor": 9.8, "s-maze": 21.4, "3-window": 24.8}


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # one line and exit code 2, as for every bad input
        self.exit(2, f"{self.prog}: error: {message}\n")


def _progress(total: float, desc: str, unit: str = "s"):
    return tqdm(
        total=total,
        desc=desc,
        unit=unit,
        leave=False,
        disable=None,
        bar_format="{l_bar}{bar}| {n:.1f}/{total:.1f} {unit}",
    )


def _check_out(path: str | None, suffix: str, flag: str):
    if path is None:
        return None
    out = Path(path)
    if out.suffix.lower() != suffix:
        raise LQGObsError(f"{flag} must name a {suffix} file, got {path!r}")
    if out.exists() and out.is_dir():
        raise LQGObsError(f"{flag} {path!r} is a directory")
    return out


def cmd_run(args) -> int:
    from .scenario import load_scenario
    from .simulate import run_scenario, summary_json, write_atomically

    record = _check_out(args.record, ".html", "--record")
    summary_path = _check_out(args.summary, ".json", "--summary")
    scenario = load_scenario(args.scenario).with_overrides(
        p=args.p, noise_scale=args.noise_scale, duration=args.duration, bound=args.bound
    )
    with _progress(scenario.duration, f"run {scenario.name}") as bar:
        result = run_scenario(scenario, seed=args.seed, record=record, progress=bar)
    s = result.summary
    goal = (
        f"reached the goal in {s['time_to_goal_s']:.2f} s"
        if s["reached_goal"]
        else (f"did not reach the goal ({s['final_distance_to_goal_m']:.2f} m short)")
    )
    print(
        f"{s['scenario']} (seed {s['seed']}, p={s['p']:g}, noise x{s['noise_scale']:g}): {goal}; "
        f"{'COLLIDED' if s['collided'] else 'no collision'}, min clearance "
        f"{s['min_clearance_m']:.3f} m; {s['cycles']} cycles, {s['blocked_cycles']} blocked; "
        f"selector {s['selector_ms_median']:.2f} ms median, {s['selector_ms_p95']:.2f} ms p95"
    )
    if summary_path is not None:
        write_atomically(summary_path, summary_json(s))
        print(f"summary written to {summary_path}")
    if record is not None:
        print(f"recording written to {record}")
    return 0


def cmd_plot_obstacle(args) -> int:
    from .plotting import plot_obstacle
    from .scenario import load_scenario

    out = _check_out(args.out, ".png", "--out")
    scenario = load_scenario(args.scenario)
    if scenario.robot_type != "planar":
        raise LQGObsError(f"plot-obstacle draws planar scenarios; {scenario.name!r} is not planar")
    with tqdm(total=len(args.p), desc="plot-obstacle", unit="p", leave=False, disable=None) as bar:
        plot_obstacle(scenario, args.p, out, bound=args.bound, progress=bar)
    print(f"LQG-Obstacles for p = {', '.join(f'{p:g}' for p in args.p)} written to {out}")
    return 0


def cmd_bench(args) -> int:
    from .bench import benchmark_planar, machine_description

    json_path = _check_out(args.json, ".json", "--json")
    from .scenario import load_scenario

    # Validate every scenario (built-in name or file) before spending time on any.
    scenarios = [load_scenario(name) for name in args.scenarios]
    results = {}
    bar = tqdm(total=len(scenarios), desc="bench", unit="scenario", leave=False, disable=None)
    for source, scenario in zip(args.scenarios, scenarios, strict=True):
        name = scenario.name
        bar.set_postfix_str(name)
        if scenario.robot_type == "planar":
            results[name] = benchmark_planar(source, seed=args.seed)
        else:
            from .quadrotor.bench import benchmark_quadrotor

            results[name] = benchmark_quadrotor(source, seed=args.seed)
        r = results[name]
        print(
            f"{name:12s} selector {r['selector_ms_median']:.3f} ms median, "
            f"{r['selector_ms_p95']:.3f} ms p95 | brute force {r['baseline_ms_median']:.1f} ms "
            f"median | speedup {r['speedup']:.0f}x"
            + (f" | paper {PAPER_MS[name]} ms" if name in PAPER_MS else "")
        )
        if "simulate_30s_wall_s" in r:
            print(
                f"{'':12s} 30 s simulated through the Drake diagram in "
                f"{r['simulate_30s_wall_s']:.1f} s ({r['real_time_factor']:.0f}x real time)"
            )
        bar.update(1)
    bar.close()
    print(f"machine: {machine_description()}")
    if json_path is not None:
        from .simulate import write_atomically

        write_atomically(json_path, json.dumps(results, indent=2) + "\n")
        print(f"figures written to {json_path}")
    return 0


EXPERIMENTS = {
    "collision-probability": "Fig. 6: collision probability at the obstacle's boundary",
    "traces": "Fig. 5: L-corridor traces, noise-free for several p and noisy at p = 0.01",
    "noise-sweep": "Fig. 8b: S-Maze at 0, 1, 2, 5 and 10 x the realistic noise",
    "window-altitude": "Fig. 8a: 3-Window, x, y, z over time",
    "timing": "Table I: time per control cycle beside the paper's",
}


def cmd_experiment(args) -> int:
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise LQGObsError(f"--out {args.out!r} exists and is not a directory")
    if args.trials is not None and args.trials < 1:
        raise LQGObsError(f"--trials must be >= 1, got {args.trials}")
    progress = args.progress
    text = None
    scen = {} if args.scenario is None else {"scenario": args.scenario}
    if args.scenario is not None:
        from .scenario import load_scenario

        load_scenario(args.scenario)  # a wrong file is refused before any work
    if args.name == "collision-probability":
        from .experiments.collision_probability import collision_probability_experiment

        paths = collision_probability_experiment(
            out,
            trials=args.trials or 100_000,
            bound=args.bound,
            seed=args.seed,
            progress=progress,
            **scen,
        )
    elif args.name == "traces":
        from .experiments.traces import traces_experiment

        paths = traces_experiment(out, seed=args.seed, progress=progress, **scen)
    elif args.name == "noise-sweep":
        from .experiments.noise_sweep import noise_sweep_experiment

        paths = noise_sweep_experiment(out, seed=args.seed, progress=progress, **scen)
    elif args.name == "window-altitude":
        from .experiments.window_altitude import window_altitude_experiment

        paths = window_altitude_experiment(out, seed=args.seed, progress=progress, **scen)
    else:
        from .experiments.timing import timing_experiment

        names = (args.scenario,) if args.scenario else ("l-corridor", "s-maze", "3-window")
        with tqdm(
            total=len(names), desc="timing", unit="scenario", leave=False, disable=None
        ) as bar:
            *paths, text = timing_experiment(out, seed=args.seed, progress=bar, scenarios=names)
    if text:
        print(text)
    for path in paths[:2]:
        print(f"wrote {path}")
    return 0


def cmd_sweep(args) -> int:
    from .scenario import load_scenario
    from .sweep import format_statistics, sweep, sweep_statistics, write_sweep_csv

    out = _check_out(args.out, ".csv", "--out")
    if args.seeds < 1:
        raise LQGObsError(f"--seeds must be >= 1, got {args.seeds}")
    scenario = load_scenario(args.scenario).with_overrides(
        p=args.p, noise_scale=args.noise_scale, bound=args.bound
    )
    seeds = range(args.first_seed, args.first_seed + args.seeds)
    rows = sweep(scenario, seeds=seeds, progress=True)
    write_sweep_csv(rows, out)
    print(
        f"{scenario.name} (p={scenario.p:g}, noise x{scenario.noise_scale:g}): "
        f"{format_statistics(sweep_statistics(rows))}"
    )
    print(f"{len(rows)} rows written to {out}")
    return 0


def cmd_scenarios(args) -> int:
    from .scenario import builtin_scenarios

    for name, description in builtin_scenarios().items():
        print(f"{name:12s} {description}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of ``lqgobs`` (its subcommands and their options)."""
    parser = _Parser(
        prog="lqgobs",
        description="LQG-Obstacles on Drake: simulate scenarios, draw LQG-Obstacles, reproduce "
        "the paper's experiments, sweep many seeds and benchmark the selector.",
        epilog="examples:\n  lqgobs run l-corridor --seed 3 --record run.html --summary run.json\n"
        "  lqgobs experiment collision-probability --out results\n"
        "see `lqgobs COMMAND --help` for each command's options.",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)

    run = sub.add_parser(
        "run",
        help="simulate a scenario and summarise it",
        description="Simulate a scenario and print a one-line summary. p, bound, noise scale and "
        "duration default to the scenario file's values. The run stops 1 s after the robot "
        "first reaches the goal. The recording shows the obstacles, the guiding path, the "
        "flown trajectory, the current target and the predicted 1 - p ellipsoids (toggle "
        "drawing/predicted in Meshcat's controls).",
    )
    run.add_argument(
        "scenario",
        help="built-in scenario name (see `lqgobs scenarios`) or the path of a scenario YAML "
        "file (README: Scenario files)",
    )
    run.add_argument("--seed", type=int, default=0, metavar="N", help="noise seed (default 0)")
    run.add_argument(
        "--p", type=float, default=None, metavar="P", help="collision probability bound in (0, 1]"
    )
    run.add_argument(
        "--bound",
        choices=("ellipsoid", "halfspace"),
        default=None,
        help="chance bound: the paper's ellipsoid (default) or per-primitive halfspace",
    )
    run.add_argument(
        "--noise-scale",
        type=float,
        default=None,
        metavar="S",
        help="multiply the noise standard deviations (0 = noise-free)",
    )
    run.add_argument(
        "--duration", type=float, default=None, metavar="SECONDS", help="simulated seconds"
    )
    run.add_argument(
        "--record", default=None, metavar="FILE.html", help="write a self-contained Meshcat HTML"
    )
    run.add_argument(
        "--summary", default=None, metavar="FILE.json", help="write the run summary as JSON"
    )
    run.set_defaults(func=cmd_run)

    plot = sub.add_parser(
        "plot-obstacle",
        help="draw the LQG-Obstacles of one state (Fig. 2/4)",
        description="Draw the LQG-Obstacles of a planar scenario's start state (position and "
        "start_velocity) for several p, over the obstacles grown by the robot's radius.",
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
        choices=("ellipsoid", "halfspace"),
        default="ellipsoid",
        help="chance bound (default ellipsoid)",
    )
    plot.add_argument("--out", required=True, metavar="FILE.png", help="output PNG file")
    plot.set_defaults(func=cmd_plot_obstacle)

    bench = sub.add_parser(
        "bench",
        help="time the selector against the brute-force procedure",
        description="Replay the control cycles of a seeded run through the vectorised selector "
        "and, on a subset of the same states, through the paper's brute-force procedure on "
        "Drake's collision checker; print medians, p95 and the speedup.",
    )
    bench.add_argument(
        "scenarios",
        nargs="*",
        default=["l-corridor"],
        help="scenarios to benchmark, built-in names or scenario files (default: l-corridor; "
        "the paper's Table I: l-corridor s-maze 3-window)",
    )
    bench.add_argument(
        "--seed", type=int, default=0, metavar="N", help="seed of the replayed run (default 0)"
    )
    bench.add_argument("--json", default=None, metavar="FILE.json", help="write the figures")
    bench.set_defaults(func=cmd_bench)

    exp = sub.add_parser(
        "experiment",
        help="reproduce one of the paper's results: DIR/NAME.json and DIR/NAME.png",
        description="Reproduce one of the paper's results. "
        + "; ".join(f"{k}: {v}" for k, v in EXPERIMENTS.items()),
    )
    exp.add_argument("name", choices=list(EXPERIMENTS), help="which experiment")
    exp.add_argument("--seed", type=int, default=0, help="seed of the noise (default 0)")
    exp.add_argument(
        "--out", default="results", metavar="DIR", help="output directory (default results/)"
    )
    exp.add_argument(
        "--trials",
        type=int,
        default=None,
        help="collision-probability: number of trials (default 100000)",
    )
    exp.add_argument(
        "--bound",
        choices=("ellipsoid", "halfspace"),
        default="ellipsoid",
        help="collision-probability: the chance bound (default ellipsoid)",
    )
    exp.add_argument(
        "--scenario",
        default=None,
        metavar="NAME_OR_FILE",
        help="run the experiment on another scenario (built-in name or file) than the paper's",
    )
    exp.add_argument(
        "--no-progress", dest="progress", action="store_false", help="hide the progress bar"
    )
    exp.set_defaults(func=cmd_experiment)

    swp = sub.add_parser(
        "sweep",
        help="run many seeded noisy runs and tabulate them",
        description="Simulate a scenario once per seed; one CSV row per run (the summary's "
        "fields), and the collision count, goal rate, blocked cycles and clearances.",
    )
    swp.add_argument("scenario", help="built-in scenario name or a .yaml")
    swp.add_argument("--seeds", type=int, required=True, help="number of seeded runs")
    swp.add_argument("--first-seed", type=int, default=0, help="first seed (default 0)")
    swp.add_argument(
        "--noise-scale", type=float, default=None, help="noise scale (default: file's)"
    )
    swp.add_argument("--p", type=float, default=None, help="collision probability bound in (0, 1]")
    swp.add_argument("--bound", choices=("ellipsoid", "halfspace"), default=None)
    swp.add_argument("--out", required=True, help="output CSV file")
    swp.set_defaults(func=cmd_sweep)

    scen = sub.add_parser("scenarios", help="list the built-in scenarios")
    scen.set_defaults(func=cmd_scenarios)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``lqgobs`` console script."""
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return args.func(args)
    except LQGObsError as exc:
        print(f"lqgobs: error: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:
        print(
            f"lqgobs: error: {exc.strerror or exc}: {exc.filename or ''}".rstrip(": "),
            file=sys.stderr,
        )
        return 2
    except KeyboardInterrupt:
        print("lqgobs: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
