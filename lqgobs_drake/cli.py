"""The ``lqgobs`` command line. Bad input gives one line on stderr and exit code 2."""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

from tqdm import tqdm

from .errors import LQGObsError

#: The chance bounds of ``core.obstacle.BOUNDS`` (kept here: the CLI imports the core lazily).
BOUND_CHOICES = ("ellipsoid", "halfspace", "exact")

PAPER_MS = {"l-corridor": 9.8, "s-maze": 21.4, "3-window": 24.8}
#: ``lqgobs bench`` compares a world with more primitives than this against its near part.
LARGE_WORLD = 1000
#: Largest seed: Drake's ``RandomGenerator`` takes a 32-bit unsigned seed (it silently
#: truncates larger ones, so 2**32 would repeat seed 0).
SEED_MAX = 2**32 - 1
#: Largest ``--noise-scale`` (and scenario ``noise_scale``): far beyond the paper's 10 x; at
#: 1e5 Drake's Lyapunov solver fails on the scaled covariances.
NOISE_SCALE_MAX = 100.0
#: Longest ``--duration`` (and scenario ``duration``), simulated seconds: one hour.
DURATION_MAX = 3600.0
#: Largest scenario file read (bytes); scenario files are a few hundred bytes.
SCENARIO_MAX_BYTES = 10_000_000

OUTPUT_NOTE = (
    "output files: every output path is checked before any work starts; its directory must "
    "already exist (missing directories are not created), and files are written atomically "
    "(nothing half-written is left behind). An output path that is a symbolic link or a "
    "special file (a FIFO, a device) is refused, not replaced by a regular file. JSON output "
    "is strict: inf and nan are written as null."
)


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # one line and exit code 2, as for every bad input
        command = self.prog.removeprefix("lqgobs").strip()
        self.exit(2, f"lqgobs: error: {command + ': ' if command else ''}{message}\n")


def _progress(total: float, desc: str, unit: str = "s"):
    return tqdm(
        total=total,
        desc=desc,
        unit=unit,
        leave=False,
        disable=None,
        bar_format="{l_bar}{bar}| {n:.1f}/{total:.1f} {unit}",
    )


# -- validation of the flags (before any work) -----------------------------------------------
def _check_out(path: str | None, suffix: str, flag: str) -> Path | None:
    """``files.check_output_path`` for an optional flag."""
    if path is None:
        return None
    from .files import check_output_path

    return check_output_path(path, suffix=suffix, flag=flag)


def _check_seed(seed: int, flag: str = "--seed", *, count: int = 1, runs: str = "") -> int:
    """Refuse a seed outside [0, SEED_MAX], or ``count`` consecutive seeds (``runs`` names
    them in the message) that leave it."""
    if not 0 <= seed <= SEED_MAX:
        raise LQGObsError(
            f"{flag} must be an integer in [0, {SEED_MAX}] (Drake's random generator takes a "
            f"32-bit unsigned seed), got {seed}"
        )
    last = seed + count - 1
    if last > SEED_MAX:
        raise LQGObsError(
            f"{flag} {seed} with {runs or f'{count} runs'} needs seeds up to {last}, beyond "
            f"the largest seed {SEED_MAX}"
        )
    return seed


def shown(value: float) -> str:
    """A number for a message: short (``%g``) when that is exact, else every digit (``repr``),
    so that a value just outside a range never reads as one inside it."""
    short = f"{value:g}"
    return short if not math.isfinite(value) or float(short) == value else repr(float(value))


def _check_probability(p: float | None, flag: str = "--p") -> float | None:
    if p is not None and not (math.isfinite(p) and 0.0 < p <= 1.0):
        raise LQGObsError(f"{flag} must be in (0, 1], got {shown(p)}")
    return p


def _check_noise_scale(scale: float | None, flag: str = "--noise-scale") -> float | None:
    if scale is not None and not (math.isfinite(scale) and 0.0 <= scale <= NOISE_SCALE_MAX):
        raise LQGObsError(f"{flag} must be in [0, {NOISE_SCALE_MAX:g}], got {shown(scale)}")
    return scale


def _check_duration(duration: float | None, flag: str = "--duration") -> float | None:
    if duration is not None and not (math.isfinite(duration) and 0.0 < duration <= DURATION_MAX):
        raise LQGObsError(
            f"{flag} must be in (0, {DURATION_MAX:g}] simulated seconds, got {shown(duration)}"
        )
    return duration


#: Seconds without progress after which the run reports a stall (``run_scenario``'s
#: ``stall_seconds``); ``--stop-on-stall`` must be at least this.
STALL_SECONDS = 3.0


def _check_stop_on_stall(seconds: float | None, flag: str = "--stop-on-stall") -> float | None:
    if seconds is not None and not (math.isfinite(seconds) and seconds >= STALL_SECONDS):
        raise LQGObsError(
            f"{flag} must be >= {STALL_SECONDS:g} s (a stall is seen after {STALL_SECONDS:g} s "
            f"without progress), got {shown(seconds)}"
        )
    return seconds


def _check_limits(limits, flag: str) -> tuple[float, float] | None:
    if limits is None:
        return None
    lo, hi = limits
    if not (math.isfinite(lo) and math.isfinite(hi)):
        raise LQGObsError(f"{flag} must be two finite numbers, got {lo:g} {hi:g}")
    if lo >= hi:
        raise LQGObsError(f"{flag} MIN must be less than MAX, got {lo:g} {hi:g}")
    return float(lo), float(hi)


def _scenario_arg(text: str) -> str:
    """Pre-check a scenario argument that names a file, so that a directory, a special file
    or a file that is not UTF-8 text gets its own one-line message; returns ``text``."""
    path = Path(text)
    if not (path.suffix.lower() in (".yaml", ".yml") or path.exists()):
        return text  # a built-in name (load_scenario says so if it is unknown)
    if path.is_dir():
        raise LQGObsError(f"scenario {text!r} is a directory, not a scenario file")
    if not path.exists():
        raise LQGObsError(f"scenario file {text!r} does not exist")
    if not path.is_file():
        raise LQGObsError(f"scenario {text!r} is not a regular file")
    size = path.stat().st_size
    if size > SCENARIO_MAX_BYTES:
        raise LQGObsError(
            f"scenario file {text!r} is {size:,} bytes, more than {SCENARIO_MAX_BYTES:,}: "
            "not a scenario file"
        )
    data = path.read_bytes()
    try:
        data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise LQGObsError(
            f"scenario file {text!r} is not UTF-8 text (byte 0x{data[exc.start]:02x} at "
            f"offset {exc.start})"
        ) from exc
    return text


def _load(text: str):
    """Load a scenario argument (pre-checked by ``_scenario_arg``) and check its settings."""
    from .scenario import load_scenario

    return _check_settings(load_scenario(_scenario_arg(text)))


def _check_settings(scenario):
    """The command line's bounds on a scenario's own noise_scale and duration (the flags are
    checked before, so a failure here names the file's field)."""
    if scenario.noise_scale > NOISE_SCALE_MAX:
        raise LQGObsError(
            f"{scenario.source}: field 'noise_scale' must be <= {NOISE_SCALE_MAX:g}, "
            f"got {scenario.noise_scale:g}"
        )
    if scenario.duration > DURATION_MAX:
        raise LQGObsError(
            f"{scenario.source}: field 'duration' must be <= {DURATION_MAX:g} simulated "
            f"seconds, got {scenario.duration:g}"
        )
    return scenario


def _ms(value) -> str:
    return "n/a" if value is None or not math.isfinite(value) else f"{value:.2f} ms"


def cmd_run(args) -> int:
    from .files import write_json_atomically
    from .simulate import run_scenario

    _check_seed(args.seed)
    _check_probability(args.p)
    _check_noise_scale(args.noise_scale)
    _check_duration(args.duration)
    stop_on_stall = _check_stop_on_stall(args.stop_on_stall)
    record = _check_out(args.record, ".html", "--record")
    summary_path = _check_out(args.summary, ".json", "--summary")
    scenario = _load(args.scenario).with_overrides(
        p=args.p, noise_scale=args.noise_scale, duration=args.duration, bound=args.bound
    )
    from .feasibility import check_scenario

    for warning in check_scenario(scenario).warnings:
        print(f"lqgobs: warning: {warning}", file=sys.stderr)
    with _progress(scenario.duration, f"run {scenario.name}") as bar:
        result = run_scenario(
            scenario, seed=args.seed, record=record, progress=bar, keep_freed_memory=True,
            stop_on_stall=stop_on_stall,
        )  # fmt: skip
    s = result.summary
    if "robots" in s:
        print(team_line(s))
    else:
        print(_run_line(scenario, s))
    if summary_path is not None:
        if scenario.planned is not None and "robots" not in s:
            s = {**s, "planned_path": scenario.planned.to_dict()}
        write_json_atomically(summary_path, s)
        print(f"summary written to {summary_path}")
    if record is not None:
        print(f"recording written to {record}")
    return 0


def cmd_serve(args) -> int:
    """Serve the scenario's controller on LCM in real time (docs/hardware.md)."""
    from .files import write_json_atomically
    from .hardware import build_lcm_controller, run_served

    _check_duration(args.duration)
    status_path = _check_out(args.status_json, ".json", "--status-json")
    scenario = _load(args.scenario)
    diagram, handles = build_lcm_controller(
        scenario, lcm_url=args.lcm_url, watchdog=args.watchdog, realtime_rate=1.0
    )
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
    if status_path is not None:
        write_json_atomically(status_path, summary)
        print(f"summary written to {status_path}")
    return 0


def team_line(s: dict) -> str:
    """The one-line summary of a run of several robots, naming each robot."""
    robots = ", ".join(
        f"{r['name']} "
        + (f"at goal {r['time_to_goal_s']:.2f} s" if r["reached_goal"] else "short of goal")
        + (" COLLIDED" if r["collided"] else "")
        for r in s["robots"]
    )
    distance = s["min_robot_distance_m"]
    return (
        f"{s['scenario']} (seed {s['seed']}, p={s['p']:g}, noise x{s['noise_scale']:g}, "
        f"{len(s['robots'])} robots): {robots}; "
        f"{'COLLIDED' if s['collided'] else 'no collision'}, "
        f"{s['robot_robot_collisions']} robot-robot collisions, min robot distance "
        f"{distance:.3f} m; selector {_ms(s['selector_ms_median'])} median, "
        f"{_ms(s['selector_ms_p95'])} p95" + _team_notes(s)
    )


def _team_notes(s: dict) -> str:
    """The team line's notes: each robot's stall (``_run_notes``) and the overruns, in all and
    per robot."""
    notes = ""
    for r in s["robots"]:
        if r.get("stalled"):
            notes += f"; {r['name']}" + _stall_note(r)
    overruns = s.get("overrun_cycles") or 0
    if overruns:
        per = ", ".join(f"{r['name']} {r['overrun_cycles']}" for r in s["robots"])
        notes += (
            f"; WARNING: {overruns} overrun cycle{'s' if overruns != 1 else ''} (computation "
            f"longer than the control period: {per})"
        )
    return notes


def _run_line(scenario, s: dict) -> str:
    """The one-line summary of a one-robot run."""
    goal = (
        f"reached the goal in {s['time_to_goal_s']:.2f} s"
        if s["reached_goal"]
        else (f"did not reach the goal ({s['final_distance_to_goal_m']:.2f} m short)")
    )
    clearance = s["min_clearance_m"]
    clearance = (
        f"{clearance:.3f} m" if clearance is not None and math.isfinite(clearance) else "n/a"
    )
    return (
        f"{s['scenario']} (seed {s['seed']}, p={s['p']:g}, noise x{s['noise_scale']:g}): {goal}; "
        f"{'COLLIDED' if s['collided'] else 'no collision'}, min clearance {clearance}; "
        f"{s['cycles']} cycles, {s['blocked_cycles']} blocked; "
        f"selector {_ms(s['selector_ms_median'])} median, {_ms(s['selector_ms_p95'])} p95"
        + _run_notes(s)
    )


def _stall_note(s: dict) -> str:
    """A summary's stall (``s``: a run's or a team robot's): where and when it was first
    seen, for how long the robot made no progress in all, and why."""
    where = ", ".join(f"{v:.2f}" for v in s["stall_position"])
    count = s.get("stall_count") or 1
    stalls = f"{count} stall{'s' if count != 1 else ''}"
    return (
        f" STALLED at [{where}] after {s['stall_time_s']:.1f} s ({stalls}, "
        f"{s.get('stalled_s') or 0.0:.1f} s without progress in all): {s['stall_reason']}"
    )


def _run_notes(s: dict) -> str:
    """The one-line summary's notes: a stall (where, when, why, how long) and overruns."""
    notes = ""
    if s.get("stalled"):
        notes += ";" + _stall_note(s)
    overruns = s.get("overrun_cycles") or 0
    if overruns:
        notes += (
            f"; WARNING: {overruns} overrun cycle{'s' if overruns != 1 else ''} (computation "
            "longer than the control period)"
        )
    return notes


def cmd_check(args) -> int:
    """``lqgobs check``: the feasibility report (``feasibility.check_scenario``) on stdout;
    exit 0 when feasible, 1 with warnings, 2 for bad input."""
    from .feasibility import check_scenario
    from .files import write_json_atomically

    _check_probability(args.p)
    _check_noise_scale(args.noise_scale)
    json_path = _check_out(args.json, ".json", "--json")
    scenario = _load(args.scenario).with_overrides(p=args.p, noise_scale=args.noise_scale)
    report = check_scenario(scenario)
    for line in report.lines():  # the warnings are its "warning: ..." lines
        print(line)
    if json_path is not None:
        write_json_atomically(json_path, report.to_dict())
        print(f"report written to {json_path}")
    return report.exit_code


def cmd_plot_obstacle(args) -> int:
    from .visualization.plotting import plot_obstacle

    for p in args.p:
        _check_probability(p)
    xlim = _check_limits(args.xlim, "--xlim")
    ylim = _check_limits(args.ylim, "--ylim")
    out = _check_out(args.out, ".png", "--out")
    scenario = _load(args.scenario)
    if scenario.robot_type != "planar":
        raise LQGObsError(f"plot-obstacle draws planar scenarios; {scenario.name!r} is not planar")
    with tqdm(total=len(args.p), desc="plot-obstacle", unit="p", leave=False, disable=None) as bar:
        plot_obstacle(scenario, args.p, out, bound=args.bound, progress=bar, xlim=xlim, ylim=ylim)
    print(f"LQG-Obstacles for p = {', '.join(f'{p:g}' for p in args.p)} written to {out}")
    return 0


def _bench_sweep(scenario, seeds: int) -> dict:
    """Sweep throughput of ``scenario`` with 1 and 2 workers, process pool and Dask, printed."""
    from .analysis.sweep import benchmark_sweep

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
    """``lqgobs bench --team``: the selector's cycle per robot with 2-16 planar robots on a
    circle, and the wall time of 10 simulated seconds of swap-8 (``analysis.bench``); with
    ``json_path`` also written there as strict JSON."""
    from .analysis.bench import machine_description, selector_bench, swap_wall_time
    from .files import write_json_atomically

    rows = selector_bench()
    for row in rows:
        print(
            f"{row['robots']:2d} robots: selector {row['median_ms']:.2f} ms median, "
            f"{row['p95_ms']:.2f} ms p95 per robot ({row['cycles']} cycles)"
        )
    wall = swap_wall_time()
    print(f"swap-8, 10 simulated s: {wall:.1f} s wall")
    if json_path is not None:
        report = {"selector": rows, "swap_8_10s_wall_s": wall, "machine": machine_description()}
        write_json_atomically(json_path, report)
        print(f"figures written to {json_path}")
    return 0


def cmd_bench(args) -> int:
    from .files import write_json_atomically

    if getattr(args, "team", False):
        return cmd_bench_team(_check_out(args.json, ".json", "--json"))
    _check_seed(args.seed)
    if args.sweep_seeds < 0:
        raise LQGObsError(f"--sweep-seeds must be >= 0, got {args.sweep_seeds}")
    if args.bound_repeats < 0:
        raise LQGObsError(f"--bound-repeats must be >= 0, got {args.bound_repeats}")
    if getattr(args, "limit_repeats", 0) < 0:
        raise LQGObsError(f"--limit-repeats must be >= 0, got {args.limit_repeats}")
    if args.baseline_cycles < 1:
        raise LQGObsError(f"--baseline-cycles must be >= 1, got {args.baseline_cycles}")
    json_path = _check_out(args.json, ".json", "--json")
    # Validate every scenario (built-in name or file) before spending time on any.
    scenarios = [_load(name) for name in args.scenarios]
    from .analysis.bench import (
        benchmark,
        benchmark_large_world,
        benchmark_planning,
        machine_description,
    )

    results = {}
    bar = tqdm(total=len(scenarios), desc="bench", unit="scenario", leave=False, disable=None)
    for scenario in scenarios:
        name = scenario.name
        bar.set_postfix_str(name)
        if args.bound is not None:
            scenario = scenario.with_overrides(bound=args.bound)
        results[name] = benchmark(
            scenario,
            seed=args.seed,
            bound_repeats=args.bound_repeats,
            limit_repeats=getattr(args, "limit_repeats", 0),
            baseline_cycles=args.baseline_cycles,
        )
        r = results[name]
        planning = benchmark_planning(scenario)
        if planning is not None:
            r["planning"] = planning
        if len(scenario.obstacles) > LARGE_WORLD:
            r["large_world"] = benchmark_large_world(scenario, seed=args.seed)
        if not scenario.obstacles:
            # Without obstacles the selector has nothing to test and the brute force's time is
            # its fixed cost (collision checker set-up and queries): no speedup to report.
            r["speedup"] = None
            comparison = "no obstacles: nothing to compare"
        else:
            comparison = f"speedup {r['speedup']:.0f}x"
        print(
            f"{name:12s} selector {r['selector_ms_median']:.3f} ms median, "
            f"{r['selector_ms_p95']:.3f} ms p95 | brute force {r['baseline_ms_median']:.1f} ms "
            f"median | {comparison}" + (f" | paper {PAPER_MS[name]} ms" if name in PAPER_MS else "")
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
        if args.sweep_seeds:
            r["sweep_throughput"] = _bench_sweep(scenario, args.sweep_seeds)
        bar.update(1)
    bar.close()
    print(f"machine: {machine_description()}")
    if json_path is not None:
        write_json_atomically(json_path, results)
        print(f"figures written to {json_path}")
    return 0


EXPERIMENTS = {
    "collision-probability": "Fig. 6: collision probability at the obstacle's boundary",
    "traces": "Fig. 5: L-corridor traces, noise-free for several p and noisy at p = 0.01",
    "noise-sweep": "Fig. 8b: S-Maze at 0, 1, 2, 5 and 10 x the realistic noise",
    "window-altitude": "Fig. 8a: 3-Window, x, y, z over time",
    "timing": "Table I: time per control cycle beside the paper's",
    "method-traces": "LQG-Obstacles, cc-mpc and mpc on one seed of one scenario, side by side",
    "nonlinear-risk": "the per-instant collision probability of the nonlinear quadrotor, started "
    "in flight, targets on the obstacle's boundary",
}
#: What each experiment needs of its scenario (checked before it runs).
EXPERIMENT_NEEDS = {
    "collision-probability": "a planar scenario with exactly one disc obstacle whose guiding "
    "path enters the start state's LQG-Obstacle (default disc)",
    "traces": "a planar scenario (default l-corridor)",
    "noise-sweep": "a quadrotor scenario (default s-maze)",
    "window-altitude": "a quadrotor scenario whose guiding path crosses windows square-on, "
    "east to west (default 3-window)",
    "timing": "any scenario (default: l-corridor, s-maze and 3-window)",
    "method-traces": "a scenario with one robot (default l-corridor)",
    "nonlinear-risk": "no scenario (its start cases build their own lab)",
}
DEFAULT_SCENARIOS = {
    "collision-probability": "disc",
    "traces": "l-corridor",
    "noise-sweep": "s-maze",
    "window-altitude": "3-window",
    "method-traces": "l-corridor",
}


def _check_applies(name: str, scenario, *, bound: str = "ellipsoid") -> None:
    """Refuse, before it runs, an experiment that does not apply to ``scenario``."""
    where = f"experiment {name} does not apply to {scenario.source}"
    if name in ("collision-probability", "traces") and scenario.robot_type != "planar":
        raise LQGObsError(f"{where}: it needs {EXPERIMENT_NEEDS[name]}, not a quadrotor")
    if name in ("noise-sweep", "window-altitude") and scenario.robot_type != "quadrotor":
        raise LQGObsError(f"{where}: it needs {EXPERIMENT_NEEDS[name]}, not a planar robot")
    if name == "method-traces" and len(scenario.robots) > 1:
        raise LQGObsError(f"{where}: it needs {EXPERIMENT_NEEDS[name]}, not a team")
    if name == "collision-probability":
        from .core.geometry import Disc

        kinds = [type(o).__name__.lower() for o in scenario.obstacles]
        if len(kinds) != 1 or not isinstance(scenario.obstacles[0], Disc):
            raise LQGObsError(
                f"{where}: it needs exactly one disc obstacle, the scenario has "
                + (", ".join(kinds) if kinds else "none")
            )
        from .experiments.collision_probability import disc_setting

        try:  # no simulation: the start state's LQG-Obstacle along the guiding path
            disc_setting(bound=bound, scenario=scenario)
        except LQGObsError:
            raise
        except ValueError as exc:  # boundary_target: no boundary on the path to choose
            raise LQGObsError(f"{where}: {exc}, so no target lies on its boundary") from exc
    if name == "window-altitude":
        import numpy as np

        from .experiments.window_altitude import window_centres

        path = scenario.path
        seg = np.diff(path, axis=0)
        square_on = (np.abs(seg[:, 1]) < 1e-9) & (np.abs(seg[:, 2]) < 1e-9) & (seg[:, 0] != 0)
        if window_centres(path).shape[0] == 0:
            raise LQGObsError(
                f"{where}: its guiding path has no segment along x at constant y and z "
                "(a window crossed square-on)"
            )
        if np.any(seg[square_on, 0] > 0):
            raise LQGObsError(
                f"{where}: it times window crossings flown east to west (decreasing x); the "
                "guiding path crosses a window west to east"
            )


def cmd_experiment(args) -> int:
    from .files import check_output_dir

    _check_seed(args.seed)
    if args.name == "traces":
        from .experiments.traces import NOISY_RUNS

        _check_seed(args.seed, count=NOISY_RUNS, runs=f"the experiment's {NOISY_RUNS} noisy runs")
    if args.trials is not None and args.trials < 1:
        raise LQGObsError(f"--trials must be >= 1, got {args.trials}")
    if args.workers < 1:
        raise LQGObsError(f"--workers must be >= 1, got {args.workers}")
    if args.name == "nonlinear-risk":
        from .experiments.nonlinear_risk import check_options

        check_options(scenario=args.scenario, trials=args.trials)
    out = check_output_dir(args.out, flag="--out")
    progress = args.progress
    text = None
    scen = {} if args.scenario is None else {"scenario": args.scenario}
    if args.name in DEFAULT_SCENARIOS or args.scenario is not None:
        # A wrong file, or a scenario the experiment does not apply to, is refused before any
        # work.
        scenario = _load(args.scenario or DEFAULT_SCENARIOS[args.name])
        if args.name in DEFAULT_SCENARIOS:
            _check_applies(args.name, scenario, bound=args.bound)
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
    elif args.name == "nonlinear-risk":
        from .experiments.nonlinear_risk import DEFAULT_TRIALS, nonlinear_risk_experiment

        paths = nonlinear_risk_experiment(
            out, trials=args.trials or DEFAULT_TRIALS, seed=args.seed, workers=args.workers,
            bound=args.bound, limits=args.limits == "on", progress=progress,
        )  # fmt: skip
    elif args.name == "method-traces":
        from .experiments.method_traces import method_traces_experiment

        paths = method_traces_experiment(out, seed=args.seed, **scen)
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


def _check_sweep_out(out: Path, *, resume: bool, force: bool) -> None:
    """Refuse to overwrite an existing sweep CSV unless ``--force`` (``--resume`` continues
    it), and a provenance file (``analysis.sweep.meta_path``) that is a link or special."""
    from .analysis.sweep import meta_path
    from .files import refuse_special_file

    if resume and force:
        raise LQGObsError("--resume keeps the rows of --out and --force overwrites them: give one")
    refuse_special_file(meta_path(out), "--out's provenance file")
    if out.exists() and not (resume or force):
        raise LQGObsError(
            f"--out {str(out)!r} exists: give --resume to continue that sweep or --force to "
            "overwrite it"
        )


def cmd_sweep(args) -> int:
    import os
    import time

    from .analysis.sweep import format_statistics, sweep, sweep_statistics
    from .files import write_json_atomically

    if args.seeds < 1:
        raise LQGObsError(f"--seeds must be >= 1, got {args.seeds}")
    _check_seed(args.first_seed, "--first-seed", count=args.seeds, runs=f"--seeds {args.seeds}")
    _check_probability(args.p)
    _check_noise_scale(args.noise_scale)
    _check_duration(args.duration)
    if args.workers is not None and args.workers < 1:
        raise LQGObsError(f"--workers must be >= 1, got {args.workers}")
    if args.scheduler is not None and args.engine != "dask":
        raise LQGObsError(
            f"--scheduler needs --engine dask (got --engine {args.engine}): the address names "
            "a Dask cluster"
        )
    if args.scheduler is not None and not args.scheduler.strip():
        raise LQGObsError("--scheduler must be an address like tcp://host:8786, got ''")
    out = _check_out(args.out, ".csv", "--out")
    json_path = _check_out(args.json, ".json", "--json")
    _check_sweep_out(out, resume=args.resume, force=args.force)
    stop_on_stall = _check_stop_on_stall(args.stop_on_stall)
    # Only when given: the default runs keep the signature of sweeps made without the flag.
    run_kwargs = {} if stop_on_stall is None else {"stop_on_stall": stop_on_stall}
    scenario = _load(args.scenario).with_overrides(
        p=args.p, noise_scale=args.noise_scale, bound=args.bound, duration=args.duration
    )
    workers = 1 if args.engine == "serial" else (args.workers or os.cpu_count() or 1)
    seeds = range(args.first_seed, args.first_seed + args.seeds)
    start = time.perf_counter()
    rows = sweep(
        scenario,
        seeds=seeds,
        progress=args.progress,
        engine=args.engine,
        workers=workers,
        scheduler=args.scheduler,
        out=out,
        resume=args.resume,
        **run_kwargs,
    )
    stats = sweep_statistics(rows)
    stats.update(
        scenario=scenario.name,
        first_seed=args.first_seed,
        wall_time_s=time.perf_counter() - start,
        workers=workers,
        engine=args.engine,
    )
    if json_path is not None:
        write_json_atomically(json_path, stats)
    print(
        f"{scenario.name} (p={scenario.p:g}, noise x{scenario.noise_scale:g}): "
        f"{format_statistics(stats)}"
    )
    also = f", statistics to {json_path}" if json_path is not None else ""
    print(f"{len(rows)} rows written to {out}{also}")
    return 0


def _method_list(text: str) -> tuple[str, ...]:
    """``--methods`` as a tuple: comma-separated names of ``peers.factory.METHODS``."""
    from .peers.factory import METHODS

    names = tuple(n.strip() for n in text.split(","))
    for n in names:
        if n not in METHODS:
            raise LQGObsError(f"--methods: unknown method {n!r} (choose from {', '.join(METHODS)})")
    if len(set(names)) != len(names):
        raise LQGObsError(f"--methods must not repeat a method, got {text!r}")
    return names


def _compare_options(args):
    """The MPC options of ``lqgobs compare`` (``--horizon``, ``--solver``, ``--v-ref``),
    checked."""
    from .peers.factory import MpcOptions
    from .peers.mpc import SOLVER_NAMES, solver_available

    if args.horizon < 1:
        raise LQGObsError(f"--horizon must be an integer >= 1 (steps), got {args.horizon}")
    if args.solver not in SOLVER_NAMES:
        raise LQGObsError(f"--solver must be one of {', '.join(SOLVER_NAMES)}, got {args.solver!r}")
    if not solver_available(args.solver):
        raise LQGObsError(f"--solver {args.solver} is not available in this Drake build")
    if not (math.isfinite(args.v_ref) and args.v_ref > 0):
        raise LQGObsError(f"--v-ref must be a finite speed > 0 (m/s), got {args.v_ref}")
    return MpcOptions(horizon=args.horizon, solver=args.solver, v_ref=args.v_ref)


def cmd_compare(args) -> int:
    """``lqgobs compare``: LQG-Obstacles and its MPC peers on the same seeds, or (``--bench``)
    their control-cycle times on one seeded run (``analysis.compare``)."""
    import os

    from .analysis.sweep import write_sweep_csv
    from .files import write_json_atomically

    methods = _method_list(args.methods)
    if args.seeds is None and not args.bench:
        raise LQGObsError("--seeds is required (or --bench for the cycle times of one run)")
    if args.seeds is not None and args.seeds < 1:
        raise LQGObsError(f"--seeds must be >= 1, got {args.seeds}")
    count = 1 if args.seeds is None else args.seeds
    _check_seed(args.first_seed, "--first-seed", count=count, runs=f"--seeds {count}")
    _check_duration(args.duration)
    if args.workers is not None and args.workers < 1:
        raise LQGObsError(f"--workers must be >= 1, got {args.workers}")
    if not args.bench and len(args.scenarios) != 1:
        raise LQGObsError(
            f"compare takes one scenario (several only with --bench), got {len(args.scenarios)}"
        )
    options = _compare_options(args)
    json_path = _check_out(args.json, ".json", "--json")
    out = _check_out(args.out, ".csv", "--out")
    rows_path = _check_out(args.rows, ".jsonl", "--rows")
    if args.bench and (out is not None or rows_path is not None):
        raise LQGObsError("--out and --rows write the comparison's rows; --bench has none")
    if args.resume and rows_path is None:
        raise LQGObsError("--resume needs --rows FILE.jsonl to resume from")
    scenarios = [_load(name).with_overrides(duration=args.duration) for name in args.scenarios]
    if args.bench:
        from .analysis.compare import benchmark_methods, format_benchmark

        bench = benchmark_methods(scenarios, seed=args.first_seed, methods=methods, mpc=options)
        print(format_benchmark(bench))
        write_json_atomically(json_path, bench)
        print(f"cycle times written to {json_path}")
        return 0
    from .analysis.compare import compare, format_comparison, rows_for_csv

    workers = 1 if args.engine == "serial" else (args.workers or os.cpu_count() or 1)
    result = compare(
        scenarios[0],
        seeds=range(args.first_seed, args.first_seed + args.seeds),
        methods=methods,
        mpc=options,
        engine=args.engine,
        workers=workers,
        progress=args.progress,
        rows_file=rows_path,
        resume=args.resume,
    )
    rows = result.pop("rows")
    result.update(first_seed=args.first_seed, workers=workers)
    write_json_atomically(json_path, result)
    if out is not None:
        write_sweep_csv(rows_for_csv(rows), out)
    s = scenarios[0]
    print(
        f"{s.name} (p={s.p:g}, noise x{s.noise_scale:g}, seeds {args.first_seed}.."
        f"{args.first_seed + args.seeds - 1}, {result['wall_time_s']:.1f} s wall):"
    )
    print(format_comparison(result["methods"]))
    also = f", rows to {out}" if out is not None else ""
    print(f"statistics written to {json_path}{also}")
    return 0


def _add_compare_parser(sub) -> None:
    """The ``compare`` subcommand's parser."""
    from .peers.factory import DEFAULT_HORIZON, INPUT_LIMITS, METHODS

    limits = ", ".join(f"{k} {'none' if v is None else v}" for k, v in INPUT_LIMITS.items())
    cmp = sub.add_parser(
        "compare",
        help="LQG-Obstacles beside its MPC peers (cc-mpc, mpc) on the same seeds",
        description="Run a scenario once per seed and method, every method in the same Drake "
        "diagram (only the controller slot differs: the selector and LQG law, or an MPC peer), "
        "and tabulate per method: runs, collisions with their exact one-sided 95 % upper "
        "bound, goal rate, median time to goal, 5th percentile of the minimum clearance, the "
        "control cycle's median and p95 time (the MPC's build-and-solve time in place of the "
        "selector's) and the infeasible cycles (the MPC's QP failed and it braked). The peers "
        "track a reference moving along the guiding path at --v-ref (default 1 m/s) with the "
        "LQR's weights Q, R, risk δ = p (cc-mpc), at "
        f"the control rate (30 Hz), with input limits |u - ū|∞ <= ({limits}). --bench instead "
        "times the methods' control cycles on one seeded run (seed --first-seed) of each "
        "scenario, in this one process.",
        epilog=OUTPUT_NOTE,
    )
    cmp.add_argument(
        "scenarios", nargs="+", metavar="SCENARIO",
        help="built-in scenario name or a .yaml (several only with --bench)",
    )  # fmt: skip
    cmp.add_argument("--seeds", type=int, default=None, metavar="N", help="seeded runs per method")
    cmp.add_argument(
        "--methods",
        default=",".join(METHODS),
        metavar="LIST",
        help=f"comma-separated methods among {', '.join(METHODS)} (default: all three)",
    )
    cmp.add_argument(
        "--first-seed", type=int, default=0, metavar="K",
        help=f"first seed (default 0); seeds K to K + N - 1, each {SEED_HELP}",
    )  # fmt: skip
    cmp.add_argument(
        "--engine", choices=("process", "dask", "serial"), default="process",
        help="process: local processes (default); dask: an embedded Dask cluster; serial",
    )  # fmt: skip
    cmp.add_argument(
        "--workers",
        type=int,
        default=None,
        metavar="N",
        help="worker processes (default: all cores)",
    )
    cmp.add_argument(
        "--horizon", type=int, default=DEFAULT_HORIZON, metavar="H",
        help=f"MPC horizon in control steps, >= 1 (default {DEFAULT_HORIZON})",
    )  # fmt: skip
    cmp.add_argument(
        "--v-ref", type=float, default=1.0, metavar="M_PER_S",
        help="speed of the MPC peers' reference along the guiding path, m/s > 0 (default 1)",
    )  # fmt: skip
    cmp.add_argument(
        "--solver", default="osqp", metavar="NAME",
        help="MPC QP solver: osqp (default) or clarabel (must be in this Drake build)",
    )  # fmt: skip
    cmp.add_argument(
        "--duration", type=float, default=None, metavar="SECONDS",
        help=f"simulated seconds per run in (0, {DURATION_MAX:g}] (default: file's)",
    )  # fmt: skip
    cmp.add_argument(
        "--bench", action="store_true",
        help="time each method's control cycles on one seeded run per scenario (no --seeds)",
    )  # fmt: skip
    cmp.add_argument(
        "--json", required=True, metavar="FILE.json",
        help="write the per-method statistics (or --bench's cycle times) as strict JSON",
    )  # fmt: skip
    cmp.add_argument(
        "--out", default=None, metavar="FILE.csv",
        help="also write one CSV row per run and method (the run summary's fields)",
    )  # fmt: skip
    cmp.add_argument(
        "--rows", default=None, metavar="FILE.jsonl",
        help="append every finished chunk of runs there as it finishes (strict JSON lines, "
        "with the cycle times), so that a stopped comparison can --resume",
    )  # fmt: skip
    cmp.add_argument(
        "--resume", action="store_true",
        help="keep the runs --rows already holds (its scenario and settings must match) and "
        "run only the missing seeds",
    )  # fmt: skip
    cmp.add_argument(
        "--no-progress", dest="progress", action="store_false", help="hide the progress bar"
    )
    cmp.set_defaults(func=cmd_compare)


def cmd_scenarios(args) -> int:
    from .scenario import builtin_scenarios

    scenarios = builtin_scenarios()
    width = max(map(len, scenarios), default=0)
    for name, description in scenarios.items():
        print(f"{name:{width}s} {description}")
    return 0


SEED_HELP = "0 <= N < 2**32 (Drake's random generator takes a 32-bit unsigned seed)"


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of ``lqgobs`` (its subcommands and their options)."""
    parser = _Parser(
        prog="lqgobs",
        description="LQG-Obstacles on Drake: simulate scenarios, draw LQG-Obstacles, reproduce "
        "the paper's experiments, sweep many seeds and benchmark the selector.",
        epilog="examples:\n  lqgobs run l-corridor --seed 3 --record run.html --summary run.json\n"
        "  lqgobs experiment collision-probability --out results\n"
        "see `lqgobs COMMAND --help` for each command's options.\n\n"
        f"seeds are integers in [0, 2**32 - 1]; --noise-scale is in [0, {NOISE_SCALE_MAX:g}] and "
        f"--duration in (0, {DURATION_MAX:g}] simulated seconds (also for the scenario file's "
        "noise_scale and duration).\n" + OUTPUT_NOTE + " `experiment --out DIR` creates DIR "
        "itself if its parent directory exists.\n"
        "bad input gives one line on stderr, `lqgobs: error: ...`, and exit code 2.",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)

    run = sub.add_parser(
        "run",
        help="simulate a scenario and summarise it",
        epilog=OUTPUT_NOTE,
        description="Simulate a scenario and print a one-line summary. p, bound, noise scale and "
        "duration default to the scenario file's values. The run stops 1 s after the robot "
        f"first reaches the goal. A robot that makes no progress along its path for "
        f"{STALL_SECONDS:g} s is reported STALLED (when and where first, why, how long in all) "
        "and the run goes on (it may wait and reach the goal); --stop-on-stall ends it. "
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
        choices=BOUND_CHOICES,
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
        choices=BOUND_CHOICES,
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

    bench = sub.add_parser(
        "bench",
        help="time the selector against the brute-force procedure",
        description="Replay the control cycles of a seeded run through the vectorised selector "
        "and, on a subset of the same states, through the paper's brute-force procedure on "
        "Drake's collision checker; print medians, p95 and the speedup (a scenario without "
        "obstacles has nothing to compare: its speedup is null).",
        epilog=OUTPUT_NOTE,
    )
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
        help="time the selectors of several planar robots (2, 4, 8, 16 on a circle) and 10 "
        "simulated s of swap-8 instead",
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
        choices=BOUND_CHOICES,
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
    bench.set_defaults(func=cmd_bench)

    exp = sub.add_parser(
        "experiment",
        help="reproduce one of the paper's results: DIR/NAME.json and DIR/NAME.png",
        description="Reproduce one of the paper's results. "
        + "; ".join(f"{k}: {v}" for k, v in EXPERIMENTS.items())
        + ". Each needs: "
        + "; ".join(f"{k}: {v}" for k, v in EXPERIMENT_NEEDS.items())
        + ". Another scenario is refused before any work when the experiment does not apply.",
        epilog=OUTPUT_NOTE + " --out DIR is created if its parent directory exists.",
    )
    exp.add_argument("name", choices=list(EXPERIMENTS), help="which experiment")
    exp.add_argument(
        "--seed",
        type=int,
        default=0,
        metavar="N",
        help=f"seed of the noise, {SEED_HELP} (default 0)",
    )
    exp.add_argument(
        "--out",
        default="results",
        metavar="DIR",
        help="output directory (default results/; created if its parent exists)",
    )
    exp.add_argument(
        "--trials",
        type=int,
        default=None,
        help="collision-probability: number of trials (default 100000); nonlinear-risk: "
        "trials in all (default 2000)",
    )
    exp.add_argument(
        "--workers",
        type=int,
        default=1,
        metavar="N",
        help="nonlinear-risk: worker processes (default 1)",
    )
    exp.add_argument(
        "--bound",
        choices=BOUND_CHOICES,
        default="ellipsoid",
        help="collision-probability, nonlinear-risk: the chance bound (default ellipsoid)",
    )
    exp.add_argument(
        "--limits",
        choices=("on", "off"),
        default="on",
        help="nonlinear-risk: the quadrotor's default limits, certified by the selector and "
        "saturating the plant's input (default on)",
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
        description="Simulate a scenario once per seed, in parallel processes or on a Dask "
        "cluster; one CSV row per run (the summary's fields), and the collision count and rate "
        "with its exact one-sided 95 % upper bound, the goal rate with its 95 % interval, "
        "blocked cycles, faults and clearances. The CSV grows a row per finished run (so a "
        "stopped sweep can --resume) and is rewritten in seed order at the end.",
        epilog=OUTPUT_NOTE,
    )
    swp.add_argument("scenario", help="built-in scenario name or a .yaml")
    swp.add_argument("--seeds", type=int, required=True, metavar="N", help="number of seeded runs")
    swp.add_argument(
        "--first-seed",
        type=int,
        default=0,
        metavar="K",
        help=f"first seed (default 0); seeds K to K + N - 1 are used, each {SEED_HELP}",
    )
    swp.add_argument(
        "--noise-scale",
        type=float,
        default=None,
        help=f"noise scale in [0, {NOISE_SCALE_MAX:g}] (default: file's)",
    )
    swp.add_argument("--p", type=float, default=None, help="collision probability bound in (0, 1]")
    swp.add_argument("--bound", choices=BOUND_CHOICES, default=None)
    swp.add_argument(
        "--duration",
        type=float,
        default=None,
        help=f"simulated seconds per run in (0, {DURATION_MAX:g}] (default: file's)",
    )
    swp.add_argument(
        "--stop-on-stall",
        type=float,
        default=None,
        metavar="SECONDS",
        help="end a run once it has made no progress along its path for SECONDS "
        f"(>= {STALL_SECONDS:g}; default: never, a stall is only reported in its row)",
    )
    swp.add_argument(
        "--engine",
        choices=("process", "dask", "serial"),
        default="process",
        help="process: a pool of local processes (default); dask: a Dask cluster (an embedded "
        "LocalCluster, or --scheduler); serial: one loop in this process",
    )
    swp.add_argument(
        "--workers",
        type=int,
        default=None,
        metavar="N",
        help="worker processes, >= 1 (default: all cores)",
    )
    swp.add_argument(
        "--scheduler",
        default=None,
        metavar="ADDRESS",
        help="with --engine dask: the address of a running Dask scheduler (tcp://host:8786)",
    )
    swp.add_argument(
        "--resume",
        action="store_true",
        help="keep the rows already in --out (from a stopped sweep of the same scenario and "
        "settings, as its FILE.meta.json records) and run only the missing seeds",
    )
    swp.add_argument(
        "--force",
        action="store_true",
        help="overwrite an existing --out (without it, or --resume, an existing file is refused)",
    )
    swp.add_argument(
        "--json",
        default=None,
        metavar="FILE.json",
        help="write the statistics (rates with exact 95 %% bounds) as strict JSON",
    )
    swp.add_argument(
        "--out",
        required=True,
        metavar="FILE.csv",
        help="output CSV file (its directory must exist; not a symbolic link or a FIFO): a "
        "plain CSV, a header and one line per run, written as runs finish, then rewritten in "
        "seed order; the scenario and settings that made it go to FILE.meta.json beside it "
        "(strict JSON). An existing file is refused without --resume or --force",
    )
    swp.add_argument(
        "--no-progress", dest="progress", action="store_false", help="hide the progress bar"
    )
    swp.set_defaults(func=cmd_sweep)
    _add_compare_parser(sub)

    scen = sub.add_parser("scenarios", help="list the built-in scenarios")
    scen.set_defaults(func=cmd_scenarios)
    _add_serve_parser(sub)
    return parser


def _add_serve_parser(sub) -> None:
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
        "--status-json", default=None, metavar="FILE.json",
        help="write the final summary as strict JSON (its directory must exist)",
    )  # fmt: skip
    serve.set_defaults(func=cmd_serve)


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``lqgobs`` console script."""
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:  # --help (0) or a usage error (2, its line already printed)
        return exc.code if isinstance(exc.code, int) else 2
    try:
        return args.func(args)
    except LQGObsError as exc:
        print(f"lqgobs: error: {exc}", file=sys.stderr)
        return 2
    except UnicodeDecodeError as exc:  # an input file that is not UTF-8 text
        print(f"lqgobs: error: an input is not UTF-8 text ({exc.reason})", file=sys.stderr)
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
