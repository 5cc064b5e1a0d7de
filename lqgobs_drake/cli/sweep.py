"""``lqgobs sweep``: many seeded noisy runs of one scenario, tabulated."""

from __future__ import annotations

from pathlib import Path

from ..core.obstacle.obstacle import BOUNDS
from ..errors import LQGObsError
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
)


def _check_sweep_out(out: Path, *, resume: bool, force: bool) -> None:
    """Refuse to overwrite an existing sweep CSV unless ``--force`` (``--resume`` continues
    it), and a provenance file (``analysis.sweep.meta_path``) that is a link or special."""
    from ..analysis.sweep import meta_path
    from ..files import refuse_special_file

    if resume and force:
        raise LQGObsError("--resume keeps the rows of --out and --force overwrites them: give one")
    refuse_special_file(meta_path(out), "--out's provenance file")
    if out.exists() and not (resume or force):
        raise LQGObsError(
            f"--out {str(out)!r} exists: give --resume to continue that sweep or --force to "
            "overwrite it"
        )


def cmd_sweep(args) -> int:
    """``lqgobs sweep``: one run per seed, the CSV of their rows and their statistics."""
    import os
    import time

    from ..analysis.sweep import format_statistics, sweep, sweep_statistics
    from ..files import write_json_atomically

    if args.seeds < 1:
        raise LQGObsError(f"--seeds must be >= 1, got {args.seeds}")
    check_seed(args.first_seed, "--first-seed", count=args.seeds, runs=f"--seeds {args.seeds}")
    check_probability(args.p)
    check_noise_scale(args.noise_scale)
    check_duration(args.duration)
    if args.workers is not None and args.workers < 1:
        raise LQGObsError(f"--workers must be >= 1, got {args.workers}")
    if args.scheduler is not None and args.engine != "dask":
        raise LQGObsError(
            f"--scheduler needs --engine dask (got --engine {args.engine}): the address names "
            "a Dask cluster"
        )
    if args.scheduler is not None and not args.scheduler.strip():
        raise LQGObsError("--scheduler must be an address like tcp://host:8786, got ''")
    out = check_out(args.out, ".csv", "--out")
    json_path = check_out(args.json, ".json", "--json")
    _check_sweep_out(out, resume=args.resume, force=args.force)
    stop_on_stall = check_stop_on_stall(args.stop_on_stall)
    # Only when given: the default runs keep the signature of sweeps made without the flag.
    run_kwargs = {} if stop_on_stall is None else {"stop_on_stall": stop_on_stall}
    scenario = (
        load_scenario(args.scenario)
        .with_overrides(
            p=args.p, noise_scale=args.noise_scale, bound=args.bound, duration=args.duration
        )
        .plan()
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


def add_parser(sub) -> None:
    """The ``sweep`` subcommand's parser."""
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
    swp.add_argument("--bound", choices=BOUNDS, default=None)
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
    _add_engine_options(swp)
    swp.set_defaults(func=cmd_sweep)


def _add_engine_options(swp) -> None:
    """The sweep's engine, resume and output flags."""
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
