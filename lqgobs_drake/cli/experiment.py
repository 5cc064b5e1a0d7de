"""``lqgobs experiment``: reproduce one of the paper's results."""

from __future__ import annotations

from tqdm import tqdm

from ..core.obstacle.obstacle import BOUNDS
from ..errors import LQGObsError
from ..scenario import load_scenario
from .common import OUTPUT_NOTE, SEED_HELP, check_seed

EXPERIMENTS = {
    "collision-probability": "Fig. 6: collision probability at the obstacle's boundary",
    "traces": "Fig. 5: L-corridor traces, noise-free for several p and noisy at p = 0.01",
    "noise-sweep": "Fig. 8b: S-Maze at 0, 1, 2, 5 and 10 x the realistic noise",
    "window-altitude": "Fig. 8a: 3-Window, x, y, z over time",
    "timing": "Table I: time per control cycle beside the paper's",
    "method-traces": "LQG-Obstacles, cc-mpc and mpc on one seed of one scenario, side by side",
    "nonlinear-risk": "the per-instant collision probability of the nonlinear quadrotor, started "
    "in flight, targets on the obstacle's boundary",
    "speed-safety": "collision rate against median time to the goal, each method over its own "
    "caution or speed setting, on the same seeds",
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
    "speed-safety": "a scenario with one robot (default l-corridor)",
}


DEFAULT_SCENARIOS = {
    "collision-probability": "disc",
    "traces": "l-corridor",
    "noise-sweep": "s-maze",
    "window-altitude": "3-window",
    "method-traces": "l-corridor",
    "speed-safety": "l-corridor",
}


def _check_applies(name: str, scenario, *, bound: str = "ellipsoid") -> None:
    """Refuse, before it runs, an experiment that does not apply to ``scenario``."""
    where = f"experiment {name} does not apply to {scenario.source}"
    if name in ("collision-probability", "traces") and scenario.robot_type != "planar":
        raise LQGObsError(f"{where}: it needs {EXPERIMENT_NEEDS[name]}, not a quadrotor")
    if name in ("noise-sweep", "window-altitude") and scenario.robot_type != "quadrotor":
        raise LQGObsError(f"{where}: it needs {EXPERIMENT_NEEDS[name]}, not a planar robot")
    if name in ("method-traces", "speed-safety") and len(scenario.robots) > 1:
        raise LQGObsError(f"{where}: it needs {EXPERIMENT_NEEDS[name]}, not a team")
    if name == "collision-probability":
        from ..core.geometry.shapes import Disc

        kinds = [type(o).__name__.lower() for o in scenario.obstacles]
        if len(kinds) != 1 or not isinstance(scenario.obstacles[0], Disc):
            raise LQGObsError(
                f"{where}: it needs exactly one disc obstacle, the scenario has "
                + (", ".join(kinds) if kinds else "none")
            )
        from ..experiments.collision_probability import disc_setting

        try:  # no simulation: the start state's LQG-Obstacle along the guiding path
            disc_setting(bound=bound, scenario=scenario)
        except LQGObsError:
            raise
        except ValueError as exc:  # boundary_target: no boundary on the path to choose
            raise LQGObsError(f"{where}: {exc}, so no target lies on its boundary") from exc
    if name == "window-altitude":
        import numpy as np

        from ..experiments.window_altitude import window_centres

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
    """``lqgobs experiment NAME``: run one of the paper's experiments into --out."""
    from ..files import check_output_dir

    check_seed(args.seed)
    if args.name == "traces":
        from ..experiments.traces import NOISY_RUNS

        check_seed(args.seed, count=NOISY_RUNS, runs=f"the experiment's {NOISY_RUNS} noisy runs")
    if args.trials is not None and args.trials < 1:
        raise LQGObsError(f"--trials must be >= 1, got {args.trials}")
    if args.workers < 1:
        raise LQGObsError(f"--workers must be >= 1, got {args.workers}")
    if args.name == "nonlinear-risk":
        from ..experiments.nonlinear_risk import check_options

        check_options(scenario=args.scenario, trials=args.trials)
    out = check_output_dir(args.out, flag="--out")
    progress = args.progress
    text = None
    scen = {} if args.scenario is None else {"scenario": args.scenario}
    if args.name in DEFAULT_SCENARIOS or args.scenario is not None:
        # A wrong file, or a scenario the experiment does not apply to, is refused before any
        # work.
        scenario = load_scenario(args.scenario or DEFAULT_SCENARIOS[args.name]).plan()
        if args.name in DEFAULT_SCENARIOS:
            _check_applies(args.name, scenario, bound=args.bound)
    if args.name == "collision-probability":
        from ..experiments.collision_probability import collision_probability_experiment

        paths = collision_probability_experiment(
            out,
            trials=args.trials or 100_000,
            bound=args.bound,
            seed=args.seed,
            progress=progress,
            **scen,
        )
    elif args.name == "traces":
        from ..experiments.traces import traces_experiment

        paths = traces_experiment(out, seed=args.seed, progress=progress, **scen)
    elif args.name == "noise-sweep":
        from ..experiments.noise_sweep import noise_sweep_experiment

        paths = noise_sweep_experiment(out, seed=args.seed, progress=progress, **scen)
    elif args.name == "window-altitude":
        from ..experiments.window_altitude import window_altitude_experiment

        paths = window_altitude_experiment(out, seed=args.seed, progress=progress, **scen)
    elif args.name == "nonlinear-risk":
        from ..experiments.nonlinear_risk import DEFAULT_TRIALS, nonlinear_risk_experiment

        paths = nonlinear_risk_experiment(
            out, trials=args.trials or DEFAULT_TRIALS, seed=args.seed, workers=args.workers,
            bound=args.bound, limits=args.limits == "on", progress=progress,
        )  # fmt: skip
    elif args.name == "speed-safety":
        from ..experiments.speed_safety import speed_safety_experiment

        paths = speed_safety_experiment(
            out, scenario=scenario, seeds=args.trials or 100, workers=args.workers,
            engine="process" if args.workers > 1 else "serial", resume=args.resume,
            progress=progress,
        )  # fmt: skip
    elif args.name == "method-traces":
        from ..experiments.method_traces import method_traces_experiment

        paths = method_traces_experiment(out, seed=args.seed, **scen)
    else:
        from ..experiments.timing import timing_experiment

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


def add_parser(sub) -> None:
    """The ``experiment`` subcommand's parser."""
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
        "trials in all (default 2000); speed-safety: seeds a point (default 100)",
    )
    exp.add_argument(
        "--workers",
        type=int,
        default=1,
        metavar="N",
        help="nonlinear-risk, speed-safety: worker processes (default 1)",
    )
    exp.add_argument(
        "--resume",
        action="store_true",
        help="speed-safety: keep the runs already in DIR/speed-safety-SCENARIO.rows/ (of the "
        "same settings) and run only the missing seeds",
    )
    exp.add_argument(
        "--bound",
        choices=BOUNDS,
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
