"""Table I: time per control cycle of the three scenarios, beside the paper's figures.

The paper measured 9.8 ms (planar L-Corridor), 21.4 ms (quadrotor S-Maze) and 24.8 ms
(quadrotor 3-Window) on a 3.2 GHz Core i7; the camera's 33.3 ms frame period is the hard
limit. Here each scenario's cycles are those of a seeded run, replayed through the selector
(``bench``), with the brute-force baseline on a subset of the same states. The headline
speedup is against the brute force that stops at the first free candidate from the end (the
paper's procedure at its fastest); the one against testing every candidate is shown beside it,
named so.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..analysis.bench import benchmark, machine_description
from ..files import write_json_atomically
from .common import new_figure, save_figure_atomically

PAPER_MS = {"l-corridor": 9.8, "s-maze": 21.4, "3-window": 24.8}
CAMERA_PERIOD_MS = 1000.0 / 30.0


def run_timing(
    scenarios=("l-corridor", "s-maze", "3-window"),
    *,
    seed: int = 0,
    progress=None,
    repeats: int = 5,
    baseline_cycles: int = 60,
    simulate_seconds: float = 30.0,
) -> dict:
    """Benchmark each scenario (``analysis.bench.benchmark`` with ``repeats`` timed passes
    per cycle, ``baseline_cycles`` brute-force cycles and a ``simulate_seconds`` s run for the
    real-time factor); returns {"machine", "rows": {name: figures + paper_ms}}."""
    rows = {}
    for name in scenarios:
        row = benchmark(
            name,
            seed=seed,
            repeats=repeats,
            baseline_cycles=baseline_cycles,
            simulate_seconds=simulate_seconds,
        )
        row["paper_ms"] = PAPER_MS.get(name)
        if row["paper_ms"] is not None:
            row["faster_than_paper"] = PAPER_MS[name] / row["selector_ms_median"]
        row["within_camera_period"] = bool(row["selector_ms_p95"] < CAMERA_PERIOD_MS)
        rows[name] = row
        if progress is not None:
            progress.update(1)
    return {
        "machine": machine_description(),
        "paper_machine": "3.2 GHz Intel Core i7",
        "rows": rows,
    }


def _times(x) -> str:
    return "     n/a" if x is None else f"{x:7.1f}x"


def format_table(result: dict) -> str:
    """The table as text: ours (median, p95), the early-exit brute force and the speedup
    against it, then the every-candidate brute force and its speedup, the paper's figure."""
    lines = [
        f"{'scenario':12s} {'median':>9s} {'p95':>9s} {'brute':>10s} {'speedup':>8s} "
        f"{'every candidate':>20s} {'paper':>8s}",
        "-" * 82,
    ]
    for name, r in result["rows"].items():
        lines.append(
            f"{name:12s} {r['selector_ms_median']:7.2f}ms {r['selector_ms_p95']:7.2f}ms "
            f"{r['baseline_early_exit_ms_median']:8.1f}ms {_times(r['speedup_early_exit'])} "
            f"{r['baseline_ms_median']:9.1f}ms {_times(r['speedup'])} "
            + (f"{r['paper_ms']:6.1f}ms" if r["paper_ms"] is not None else "     -")
        )
    lines.append(
        "brute: stops at the first free candidate from the end; every candidate: tests all"
    )
    lines.append(f"here: {result['machine']}; paper: {result['paper_machine']}")
    return "\n".join(lines)


def plot_timing(result: dict, path) -> None:
    """Bar chart (log scale) of ours, the brute force and the paper's figure per scenario."""
    names = list(result["rows"])
    x = np.arange(len(names))
    fig = new_figure(figsize=(6.4, 3.8))
    ax = fig.subplots()
    for offset, key, label in (
        (-0.3, "selector_ms_median", "this library (median)"),
        (-0.1, "baseline_early_exit_ms_median", "brute force, Drake, early exit (median)"),
        (0.1, "baseline_ms_median", "brute force, every candidate (median)"),
        (0.3, "paper_ms", "paper (3.2 GHz i7)"),
    ):
        values = [result["rows"][n].get(key) or 0.0 for n in names]
        ax.bar(x + offset, values, width=0.19, label=label)
    ax.axhline(CAMERA_PERIOD_MS, color="k", ls="--", lw=1, label="camera period 33.3 ms")
    ax.set_yscale("log")
    ax.set_xticks(x, names)
    ax.set_ylabel("time per control cycle (ms)")
    ax.legend(fontsize=8)
    fig.tight_layout()
    save_figure_atomically(fig, path)


def timing_experiment(
    out_dir,
    *,
    seed: int = 0,
    scenarios=("l-corridor", "s-maze", "3-window"),
    progress=None,
    repeats: int = 5,
    baseline_cycles: int = 60,
    simulate_seconds: float = 30.0,
):
    """Write ``DIR/timing.json`` and ``DIR/timing.png`` (``run_timing``'s options); returns
    (json_path, png_path, text)."""
    out = Path(out_dir)
    result = run_timing(
        scenarios,
        seed=seed,
        progress=progress,
        repeats=repeats,
        baseline_cycles=baseline_cycles,
        simulate_seconds=simulate_seconds,
    )
    json_path, png_path = out / "timing.json", out / "timing.png"
    write_json_atomically(json_path, result)
    plot_timing(result, png_path)
    return json_path, png_path, format_table(result)
