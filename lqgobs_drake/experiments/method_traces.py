"""LQG-Obstacles beside its MPC peers on one seed: the three methods' traces in one scenario.

Every method runs the same scenario with the same seed in the same Drake diagram (only the
controller slot differs, ``diagram.build_diagram(method=...)``), so the motion and sensing noise
of the runs are the same draws and the traces differ by the method only (docs/method.md §10).
The figure draws them over the scenario's obstacles and guiding path (x and y; a 3-D scenario
is seen from above); the JSON gives each run's summary fields.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from pathlib import Path

from ..peers import METHODS, check_method
from ..scenario import Scenario, load_scenario
from .common import save_figure_atomically, write_json_atomically

NAME = "method-traces"
#: The summary fields written per method.
METHOD_TRACE_FIELDS = (
    "reached_goal",
    "collided",
    "min_clearance_m",
    "time_to_goal_s",
    "blocked_cycles",
    "infeasible_cycles",
    "selector_ms_median",
    "selector_ms_p95",
)


def run_method_traces(
    *, seed: int = 0, scenario="l-corridor", methods: Sequence[str] = METHODS
) -> dict:
    """One run of ``scenario`` (name, file or ``Scenario``) per method of ``methods`` with
    ``seed``; returns ``{"experiment", "scenario", "seed", "methods": {method: {fields...,
    "positions": (N, dim) m}}, "seconds", "_scenario"}``."""
    from ..simulate import run_scenario

    methods = tuple(check_method(m) for m in methods)
    base = scenario if isinstance(scenario, Scenario) else load_scenario(scenario)
    wall = time.perf_counter()
    runs = {}
    for method in methods:
        run = run_scenario(base, seed=int(seed), method=method)
        entry = {k: run.summary.get(k) for k in METHOD_TRACE_FIELDS}
        entry["positions"] = run.positions.copy()
        runs[method] = entry
    return {
        "experiment": NAME,
        "scenario": base.name,
        "seed": int(seed),
        "p": base.p,
        "noise_scale": base.noise_scale,
        "methods": runs,
        "seconds": time.perf_counter() - wall,
        "_scenario": base,
    }


def method_traces_experiment(
    out_dir, *, seed: int = 0, scenario="l-corridor", methods: Sequence[str] = METHODS
) -> tuple[Path, Path]:
    """Run ``run_method_traces`` and write ``out_dir/method-traces.{json,png}`` atomically (the
    JSON without the positions); returns ``(json_path, png_path)``."""
    from ..visualization.methods import plot_method_traces

    out_dir = Path(out_dir)
    result = run_method_traces(seed=seed, scenario=scenario, methods=methods)
    fig = plot_method_traces(
        result["_scenario"], {m: r["positions"] for m, r in result["methods"].items()}
    )
    png = save_figure_atomically(fig, out_dir / f"{NAME}.png")
    summary = {k: v for k, v in result.items() if not k.startswith("_") and k != "methods"}
    summary["methods"] = {
        m: {k: v for k, v in r.items() if k != "positions"} for m, r in result["methods"].items()
    }
    js = write_json_atomically(out_dir / f"{NAME}.json", summary)
    return js, png
