"""``lqgobs bench``: the selector timed against the brute-force procedure (paper Table I)."""

from __future__ import annotations

from tqdm import tqdm

from ..core.obstacle.obstacle import BOUNDS
from ..errors import LQGObsError
from ..scenario import load_scenario
from .common import OUTPUT_NOTE, SEED_HELP, check_out, check_seed, write_json

#: ``lqgobs bench`` compares a world with more primitives than this against its near part.
LARGE_WORLD = 1000


def _bench_sweep(scenario, seeds: int) -> dict:
    """Sweep throughput of ``scenario`` with 1 and 2 workers, process pool and Dask, printed."""
    from ..analysis.sweep import benchmark_sweep

    engines = ("process", "dask") if _dask_available() else ("process",)
    bench = benchmark_sweep(scenario, seeds=seeds, workers_list=(1, 2), engines=engines)
    for row in bench["results"]:
        print(
            f"{'':12s} sweep of {bench['runs']} seeds, {row['engine']} x{row['workers']}: "
            f"{row['wall_s']:.1f} s wall, {row['runs_per_s']:.2f} runs/s "
            f"({row['speedup']:.2f}x its 1 worker)"
        )
    load = bench["load_average"]
    print(
        f"{'':12s} rows identical across engines: {bench['rows_identical']}; 1-min load "
        f"{load[0]:.1f} before, {load[1]:.1f} after on {bench['cpu_count']} cores"
        if load is not None and None not in load
        else f"{'':12s} rows identical across engines: {bench['rows_identical']}"
    )
    return bench


def _dask_available() -> bool:
    import importlib.util

    return importlib.util.find_spec("distributed") is not None


def cmd_bench_team(json_path=None) -> int:
    """``lqgobs bench --team``: the selector's cycle per robot with 2-64 planar robots on a
    circle, the wall time per simulated second of each, the 64-robot median over the
    16-robot one, and the wall time of 10 simulated seconds of swap-8 (``analysis.bench``);
    with ``json_path`` also written there as strict JSON."""
    from ..analysis.bench import machine_description, selector_bench, swap_wall_time

    rows = selector_bench()
    for row in rows:
        print(
            f"{row['robots']:2d} robots: selector {row['median_ms']:.2f} ms median, "
            f"{row['p95_ms']:.2f} ms p95 per robot ({row['cycles']} cycles, "
            f"{100 * row.get('blocked_fraction', 0.0):.0f} % blocked); "
            f"{row.get('wall_per_simulated_s', float('nan')):.1f} s wall per simulated s"
        )
    by = {row["robots"]: row for row in rows}
    ratio = None
    if 16 in by and 64 in by:
        ratio = by[64]["median_ms"] / by[16]["median_ms"]
        print(f"per-robot median, 64 robots over 16: {ratio:.2f}x")
    wall = swap_wall_time()
    print(f"swap-8, 10 simulated s: {wall:.1f} s wall")
    report = {
        "selector": rows, "ratio_64_16_median": ratio, "swap_8_10s_wall_s": wall,
        "machine": machine_description(),
    }  # fmt: skip
    write_json(json_path, report, "figures")
    return 0


def _check_flags(args) -> None:
    """Refuse, before any work, a bench flag out of its range (each error names it)."""
    check_seed(args.seed)
    if args.sweep_seeds < 0:
        raise LQGObsError(f"--sweep-seeds must be >= 0, got {args.sweep_seeds}")
    if args.bound_repeats < 0:
        raise LQGObsError(f"--bound-repeats must be >= 0, got {args.bound_repeats}")
    if getattr(args, "limit_repeats", 0) < 0:
        raise LQGObsError(f"--limit-repeats must be >= 0, got {args.limit_repeats}")
    if args.baseline_cycles < 1:
        raise LQGObsError(f"--baseline-cycles must be >= 1, got {args.baseline_cycles}")


def _bench_scenario(scenario, args) -> dict:
    """The figures of one scenario (``analysis.bench``): the selector against the brute force,
    the planning time of a planned path, and a large world against its near part."""
    from ..analysis.bench import (
        CROWD_KEEP,
        benchmark,
        benchmark_large_world,
        benchmark_planning,
        compare_crowd,
    )

    r = benchmark(
        scenario,
        seed=args.seed,
        bound_repeats=args.bound_repeats,
        limit_repeats=getattr(args, "limit_repeats", 0),
        baseline_cycles=args.baseline_cycles,
    )
    planning = benchmark_planning(scenario)
    if planning is not None:
        r["planning"] = planning
    if len(scenario.obstacles) > LARGE_WORLD:
        r["large_world"] = benchmark_large_world(scenario, seed=args.seed)
    if len(scenario.moving) > 2 * CROWD_KEEP:
        r["crowd"] = compare_crowd(scenario, seed=args.seed)
    if not scenario.obstacles:
        # Without obstacles the selector has nothing to test and the brute force's time is
        # its fixed cost (collision checker set-up and queries): no speedup to report.
        r["speedup"] = None
    return r


def _print_figures(name: str, r: dict, obstacles: bool) -> None:
    """The lines of one scenario's figures ``r``, beside the paper's Table I where it has one
    (``obstacles``: whether the scenario has any, else there is no speedup)."""
    from ..experiments.timing import PAPER_MS

    if not obstacles:
        comparison = "no obstacles: nothing to compare"
    else:
        comparison = (
            f"speedup {r['speedup_early_exit']:.1f}x (every candidate: "
            f"{r['baseline_ms_median']:.1f} ms, {r['speedup']:.0f}x)"
        )
    print(
        f"{name:12s} selector {r['selector_ms_median']:.3f} ms median, "
        f"{r['selector_ms_p95']:.3f} ms p95 | brute force {r['baseline_early_exit_ms_median']:.1f}"
        f" ms median (early exit) | {comparison}"
        + (f" | paper {PAPER_MS[name]} ms" if name in PAPER_MS else "")
    )
    if "planning" in r:
        pl = r["planning"]
        print(
            f"{'':12s} guiding path planned in {pl['planning_s_median']:.3f} s median "
            f"({pl['planning_s_max']:.3f} s max), margin {pl['planned_margin_m']:.3f} m"
        )
    if "large_world" in r:
        lw = r["large_world"]
        print(
            f"{'':12s} {lw['primitives']} primitives vs the {lw['primitives_near']} near the "
            f"path: selector median {lw['selector_ms_median_full']:.3f} vs "
            f"{lw['selector_ms_median_near']:.3f} ms ({lw['ratio_median']:.2f}x), p95 "
            f"{lw['selector_ms_p95_full']:.3f} vs {lw['selector_ms_p95_near']:.3f} ms; "
            f"same choices in {100 * lw['agreement']:.0f} % of cycles"
        )
    if "crowd" in r:
        c = r["crowd"]
        print(
            f"{'':12s} {c['moving']} moving obstacles vs the {len(c['kept'])} nearest: selector "
            f"median {c['crowd_ms_median']:.3f} vs {c['near_ms_median']:.3f} ms "
            f"({c['ratio_median']:.2f}x), p95 {c['crowd_ms_p95']:.3f} vs "
            f"{c['near_ms_p95']:.3f} ms ({c['ratio_p95']:.2f}x)"
        )
    if "limits" in r:
        c = r["limits"]
        print(
            f"{'':12s} limits on vs off: median {c['on_ms_median']:.3f} vs "
            f"{c['off_ms_median']:.3f} ms ({c['ratio_median']:.2f}x), p95 "
            f"{c['on_ms_p95']:.3f} vs {c['off_ms_p95']:.3f} ms ({c['ratio_p95']:.2f}x); "
            f"{100 * c['blocked_on']:.0f} % blocked with limits; region warm-up "
            f"{c['warm_limits_s']:.2f} s for {c['cells']} cells"
        )
    for key, label in (("bounds", "between samples"), ("bounds_grid", "grid only")):
        if key in r:
            c = r[key]
            print(
                f"{'':12s} exact vs halfspace ({label}): median {c['exact_ms_median']:.3f} "
                f"vs {c['halfspace_ms_median']:.3f} ms ({c['ratio_median']:.2f}x), p95 "
                f"{c['exact_ms_p95']:.3f} vs {c['halfspace_ms_p95']:.3f} ms "
                f"({c['ratio_p95']:.2f}x); same choices in {100 * c['same_choice']:.0f} %"
            )
    if "simulate_30s_wall_s" in r:
        print(
            f"{'':12s} 30 s simulated through the Drake diagram in "
            f"{r['simulate_30s_wall_s']:.1f} s ({r['real_time_factor']:.0f}x real time)"
        )


def cmd_bench(args) -> int:
    """``lqgobs bench``: each scenario's figures printed (and written as JSON with --json)."""
    from ..analysis.bench import machine_description

    if getattr(args, "team", False):
        return cmd_bench_team(check_out(args.json, ".json", "--json"))
    _check_flags(args)
    json_path = check_out(args.json, ".json", "--json")
    # Validate every scenario (built-in name or file) before spending time on any.
    scenarios = [load_scenario(name).plan() for name in args.scenarios]
    if getattr(args, "limits_only", False):
        return cmd_bench_limits(args, scenarios, json_path)
    results = {}
    bar = tqdm(total=len(scenarios), desc="bench", unit="scenario", leave=False, disable=None)
    for scenario in scenarios:
        name = scenario.name
        bar.set_postfix_str(name)
        if args.bound is not None:
            scenario = scenario.with_overrides(bound=args.bound)
        r = results[name] = _bench_scenario(scenario, args)
        _print_figures(name, r, bool(scenario.obstacles))
        if args.sweep_seeds:
            r["sweep_throughput"] = _bench_sweep(scenario, args.sweep_seeds)
        bar.update(1)
    bar.close()
    print(f"machine: {machine_description()}")
    write_json(json_path, results, "figures")
    return 0


def cmd_bench_limits(args, scenarios, json_path) -> int:
    """``lqgobs bench --limits-only``: the limits table (``analysis.bench.limits_table``)."""
    from ..analysis.bench import limits_table

    repeats = args.limit_repeats if args.limit_repeats > 0 else 3
    table = limits_table(scenarios, seed=args.seed, repeats=repeats)
    for row in table["rows"]:
        print(
            f"{row['scenario']:16s} limits off {row['off_ms_median']:.3f} / "
            f"{row['off_ms_p95']:.3f} ms, on {row['on_ms_median']:.3f} / {row['on_ms_p95']:.3f} "
            f"ms (median / p95; {row['ratio_median']:.2f}x); CPU on {row['on_cpu_ms_median']:.3f}"
            f" / {row['on_cpu_ms_p95']:.3f} ms ({row['ratio_cpu_median']:.2f}x); region warm-up "
            f"{row['warm_limits_s']:.2f} s"
        )
    for name, why in table["not_measured"].items():
        print(f"{name:16s} not measured: {why}")
    print(f"machine: {table['machine']}")
    write_json(json_path, table, "figures")
    return 0


def add_parser(sub) -> None:
    """The ``bench`` subcommand's parser."""
    bench = sub.add_parser(
        "bench",
        help="time the selector against the brute-force procedure",
        description="Replay the control cycles of a seeded run through the vectorised selector "
        "and, on a subset of the same states, through the paper's brute-force procedure on "
        "Drake's collision checker; print medians, p95 and the speedup against the brute force "
        "that stops at the first free candidate from the end, with the one that tests every "
        "candidate beside it (a scenario without obstacles has nothing to compare: its "
        "speedups are null).",
        epilog=OUTPUT_NOTE,
    )
    _add_run_arguments(bench)
    _add_comparison_arguments(bench)
    bench.set_defaults(func=cmd_bench)


def _add_run_arguments(bench) -> None:
    """The benchmark's scenarios, seed and timed-selector flags."""
    bench.add_argument(
        "scenarios",
        nargs="*",
        default=["l-corridor"],
        help="scenarios to benchmark, built-in names or scenario files (default: l-corridor; "
        "the paper's Table I: l-corridor s-maze 3-window)",
    )
    bench.add_argument(
        "--team",
        action="store_true",
        help="time the selectors of several planar robots (2 to 64 on a circle, each to its "
        "antipode) and 10 simulated s of swap-8 instead",
    )
    bench.add_argument(
        "--seed",
        type=int,
        default=0,
        metavar="N",
        help=f"seed of the replayed run, {SEED_HELP} (default 0)",
    )
    bench.add_argument(
        "--bound",
        choices=BOUNDS,
        default=None,
        help="chance bound of the timed selector (default: the scenario's)",
    )
    bench.add_argument(
        "--baseline-cycles",
        type=int,
        default=60,
        metavar="N",
        help="replayed cycles (evenly spread) that also go through the brute force, whose "
        "medians give the speedup (default 60; >= 1)",
    )


def _add_comparison_arguments(bench) -> None:
    """The benchmark's same-process comparisons, sweep timing and output flags."""
    bench.add_argument(
        "--bound-repeats",
        type=int,
        default=3,
        metavar="N",
        help="passes of the same-process exact vs halfspace comparison, with and without the "
        "between-samples test (0: skip it; default 3)",
    )
    bench.add_argument(
        "--limit-repeats",
        type=int,
        default=3,
        metavar="N",
        help="passes of the same-process comparison with the robot's limits certified and "
        "without (0: skip it; default 3)",
    )
    bench.add_argument(
        "--limits-only",
        action="store_true",
        help="only the comparison with the robot's limits certified and without, per scenario "
        "of one robot (--limit-repeats passes, default 3), as one table (docs/benchmarks.md)",
    )
    bench.add_argument(
        "--json",
        default=None,
        metavar="FILE.json",
        help="write the figures as strict JSON (its directory must exist)",
    )
    bench.add_argument(
        "--sweep-seeds",
        type=int,
        default=0,
        metavar="N",
        help="also time a sweep of N seeds of each scenario with 1 and 2 workers, on the process "
        "pool and (when installed) on an embedded Dask cluster, in this one run (default 0: no)",
    )
