"""``lqgobs compare``: LQG-Obstacles beside its MPC peers on the same seeds."""

from __future__ import annotations

import math

from ..errors import LQGObsError
from ..scenario import DURATION_MAX, load_scenario
from .common import OUTPUT_NOTE, SEED_HELP, check_duration, check_out, check_seed, write_json


def _method_list(text: str) -> tuple[str, ...]:
    """``--methods`` as a tuple: comma-separated names of ``peers.factory.METHODS``."""
    from ..peers.factory import METHODS

    names = tuple(n.strip() for n in text.split(","))
    for n in names:
        if n not in METHODS:
            raise LQGObsError(f"--methods: unknown method {n!r} (choose from {', '.join(METHODS)})")
    if len(set(names)) != len(names):
        raise LQGObsError(f"--methods must not repeat a method, got {text!r}")
    return names


def _positive_or_none(text: str, flag: str, unit: str, off: str) -> float | None:
    """A flag's value: a finite number > 0, or ``off`` for None."""
    if text.strip().lower() == off:
        return None
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not (math.isfinite(value) and value > 0):
        raise LQGObsError(f"{flag} must be a finite number > 0 ({unit}) or {off}, got {text!r}")
    return value


def _input_limit(text: str | None) -> float | tuple | None:
    """``--input-limit``: None (the robot's own limits), one number > 0 or a comma list."""
    if text is None:
        return None
    parts = [t.strip() for t in text.split(",")]
    values = []
    for part in parts:
        try:
            value = float(part)
        except ValueError:
            value = math.nan
        if not (math.isfinite(value) and value > 0):
            raise LQGObsError(
                f"--input-limit must be a number > 0 or a comma list of one per input "
                f"(robot units), got {text!r}"
            )
        values.append(value)
    return values[0] if len(values) == 1 else tuple(values)


def _compare_options(args):
    """The MPC options of ``lqgobs compare`` (``--horizon``, ``--solver``, ``--v-ref``,
    ``--input-limit``, ``--slack-weight``, ``--stop-decel``, ``--obstacle-radius``),
    checked."""
    from ..peers.factory import MpcOptions
    from ..peers.mpc import SOLVER_NAMES, solver_available

    if args.horizon < 1:
        raise LQGObsError(f"--horizon must be an integer >= 1 (steps), got {args.horizon}")
    if args.solver not in SOLVER_NAMES:
        raise LQGObsError(f"--solver must be one of {', '.join(SOLVER_NAMES)}, got {args.solver!r}")
    if not solver_available(args.solver):
        raise LQGObsError(f"--solver {args.solver} is not available in this Drake build")
    if not (math.isfinite(args.v_ref) and args.v_ref > 0):
        raise LQGObsError(f"--v-ref must be a finite speed > 0 (m/s), got {args.v_ref}")
    if not (math.isfinite(args.obstacle_radius) and args.obstacle_radius >= 0):
        raise LQGObsError(
            f"--obstacle-radius must be a finite distance >= 0 (m), got {args.obstacle_radius}"
        )
    return MpcOptions(
        horizon=args.horizon,
        solver=args.solver,
        v_ref=args.v_ref,
        obstacle_radius=args.obstacle_radius,
        input_limit=_input_limit(args.input_limit),
        slack_weight=_positive_or_none(args.slack_weight, "--slack-weight", "per m", "hard"),
        stop_deceleration=_positive_or_none(args.stop_decel, "--stop-decel", "m/s²", "none"),
    )


def _check_input_limit(options, scenarios) -> None:
    """Refuse an ``--input-limit`` list whose length is not the scenarios' robot inputs."""
    limit = options.input_limit
    if not isinstance(limit, tuple):
        return
    for s in scenarios:
        m = s.robot_model().num_inputs
        if len(limit) != m:
            raise LQGObsError(
                f"--input-limit has {len(limit)} values, {s.name}'s robot has {m} inputs"
            )


def cmd_compare(args) -> int:
    """``lqgobs compare``: LQG-Obstacles and its MPC peers on the same seeds, or (``--bench``)
    their control-cycle times on one seeded run (``analysis.compare``)."""
    import os

    from ..analysis.sweep import write_sweep_csv
    from ..files import write_json_atomically

    methods = _method_list(args.methods)
    if args.seeds is None and not args.bench:
        raise LQGObsError("--seeds is required (or --bench for the cycle times of one run)")
    if args.seeds is not None and args.seeds < 1:
        raise LQGObsError(f"--seeds must be >= 1, got {args.seeds}")
    count = 1 if args.seeds is None else args.seeds
    check_seed(args.first_seed, "--first-seed", count=count, runs=f"--seeds {count}")
    check_duration(args.duration)
    if args.workers is not None and args.workers < 1:
        raise LQGObsError(f"--workers must be >= 1, got {args.workers}")
    if not args.bench and len(args.scenarios) != 1:
        raise LQGObsError(
            f"compare takes one scenario (several only with --bench), got {len(args.scenarios)}"
        )
    options = _compare_options(args)
    json_path = check_out(args.json, ".json", "--json")
    out = check_out(args.out, ".csv", "--out")
    rows_path = check_out(args.rows, ".jsonl", "--rows")
    if args.bench and (out is not None or rows_path is not None):
        raise LQGObsError("--out and --rows write the comparison's rows; --bench has none")
    if args.resume and rows_path is None:
        raise LQGObsError("--resume needs --rows FILE.jsonl to resume from")
    scenarios = [
        load_scenario(name).with_overrides(duration=args.duration).plan() for name in args.scenarios
    ]
    _check_input_limit(options, scenarios)
    if args.bench:
        from ..analysis.compare import benchmark_methods, format_benchmark

        bench = benchmark_methods(scenarios, seed=args.first_seed, methods=methods, mpc=options)
        print(format_benchmark(bench))
        write_json(json_path, bench, "cycle times")
        return 0
    from ..analysis.compare import (
        compare,
        format_comparison,
        format_intervals,
        format_pairs,
        rows_for_csv,
        rows_for_json,
    )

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
    result.update(first_seed=args.first_seed, workers=workers, rows=rows_for_json(rows))
    write_json_atomically(json_path, result)
    if out is not None:
        write_sweep_csv(rows_for_csv(rows), out)
    s = scenarios[0]
    print(
        f"{s.name} (p={s.p:g}, noise x{s.noise_scale:g}, seeds {args.first_seed}.."
        f"{args.first_seed + args.seeds - 1}, {result['wall_time_s']:.1f} s wall):"
    )
    print(format_comparison(result["methods"]))
    print(format_intervals(result["methods"]))
    if result["paired"]:
        print(format_pairs(result["paired"]))
    also = f", rows to {out}" if out is not None else ""
    print(f"statistics written to {json_path}{also}")
    return 0


def add_parser(sub) -> None:
    """The ``compare`` subcommand's parser."""
    cmp = sub.add_parser(
        "compare",
        help="LQG-Obstacles beside its MPC peers (cc-mpc, mpc) on the same seeds",
        description="Run a scenario once per seed and method, every method in the same Drake "
        "diagram (only the controller slot differs: the selector and LQG law, or an MPC peer), "
        "and tabulate per method: runs, collisions with their exact one-sided 95 % upper "
        "bound, goal rate, median time to goal, 5th percentile of the minimum clearance, the "
        "control cycle's median and p95 time (the MPC's build-and-solve time in place of the "
        "selector's) and the infeasible cycles (the MPC's QP failed and it braked). The peers "
        "track a reference moving along the guiding path at --v-ref (default 1 m/s), braking "
        "to a stop at the goal, with the LQR's weights Q, R, risk δ = p (cc-mpc), at the "
        "control rate (30 Hz), within the robot's own input limits (or --input-limit), with "
        "soft obstacle constraints (--slack-weight; the softened cycles are counted) and the "
        "moving obstacles predicted along their motion (tracked ones with the track's "
        "covariance). --bench instead "
        "times the methods' control cycles on one seeded run (seed --first-seed) of each "
        "scenario, in this one process.",
        epilog=OUTPUT_NOTE,
    )
    _add_run_arguments(cmp)
    _add_peer_arguments(cmp)
    _add_output_options(cmp)
    cmp.set_defaults(func=cmd_compare)


def _add_run_arguments(cmp) -> None:
    """The comparison's scenarios, seeds, methods and engine flags."""
    from ..peers.factory import METHODS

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


def _add_peer_arguments(cmp) -> None:
    """The MPC peers' flags (horizon, reference, limits, constraints, solver)."""
    from ..peers.factory import DEFAULT_HORIZON, DEFAULT_SLACK_WEIGHT, DEFAULT_STOP_DECELERATION

    cmp.add_argument(
        "--horizon", type=int, default=DEFAULT_HORIZON, metavar="H",
        help=f"MPC horizon in control steps, >= 1 (default {DEFAULT_HORIZON})",
    )  # fmt: skip
    cmp.add_argument(
        "--v-ref", type=float, default=1.0, metavar="M_PER_S",
        help="speed of the MPC peers' reference along the guiding path, m/s > 0 (default 1)",
    )  # fmt: skip
    cmp.add_argument(
        "--input-limit", default=None, metavar="B[,B...]",
        help="the peers' box |u_i - ū_i| <= B_i, one number or one per input, robot units "
        "(default: the robot's own input limits; none when its limits are off)",
    )  # fmt: skip
    cmp.add_argument(
        "--slack-weight", default=f"{DEFAULT_SLACK_WEIGHT:g}", metavar="RHO",
        help="weight per m of a soft obstacle constraint's slack σ (cost ρ(σ + σ²)), > 0, or "
        f"'hard' for hard constraints (default {DEFAULT_SLACK_WEIGHT:g})",
    )  # fmt: skip
    cmp.add_argument(
        "--stop-decel", default=f"{DEFAULT_STOP_DECELERATION:g}", metavar="M_PER_S2",
        help="deceleration of the peers' reference as it stops at the goal, m/s² > 0, or "
        f"'none' to stop it at once (default {DEFAULT_STOP_DECELERATION:g})",
    )  # fmt: skip
    cmp.add_argument(
        "--obstacle-radius", type=float, default=1.5, metavar="M",
        help="the peers constrain an obstacle at the steps this close to it, m >= 0 "
        "(default 1.5)",
    )  # fmt: skip
    cmp.add_argument(
        "--solver", default="osqp", metavar="NAME",
        help="MPC QP solver: osqp (default) or clarabel (must be in this Drake build)",
    )  # fmt: skip


def _add_output_options(cmp) -> None:
    """The comparison's duration, --bench and output flags."""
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
