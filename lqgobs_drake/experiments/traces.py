"""Paper Fig. 5: the planar robot through the L-shaped corridor, steered by LQG-Obstacles.

(a) Maximum-likelihood executions for p ∈ {0.01, 0.02, 0.03, 0.05, 1}: the controller, filter
and LQG-Obstacle are designed for the scenario's (realistic) noise, but the simulation runs
without noise (``simulated_noise_scale=0``), so the robot follows the most likely execution.
(b) Noisy executions at p = 0.01 with seeds ``seed, seed + 1, …``.

Why a smaller p keeps a larger clearance in (a): without noise the estimate equals the state,
and every control cycle the selector must find a target whose predicted position stays at
Mahalanobis distance ≥ r_p from the (grown) walls at every t ≥ 0, t = 0 included, where the
prediction is ``N(C x̂, C P Cᵀ)`` whatever the target. So while the robot is not blocked, its
clearance is at least ``r_p · σ_min(C P Cᵀ)`` (0.40 m for p = 0.01 and the paper's noise), and
between cycles it follows the mean that was certified at the tabulated times; for p = 1 the
test is only that the mean stays outside the walls (clearance ≥ 0). The corners of the walls'
sharp grown boxes are supersets of the exact rounded ones, so Drake's clearance is never smaller.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
from tqdm.auto import tqdm

from ..core.geometry.shapes import Ball, Box
from ..core.obstacle.obstacle import ellipsoid_radius, halfspace_radius
from ..scenario import Scenario, load_scenario
from .common import new_figure, save_figure_atomically, write_json_atomically

NAME = "traces"
#: The paper's Fig. 5a probabilities (p = 1: the LQR-Obstacle of the mean).
PROBABILITIES = (0.01, 0.02, 0.03, 0.05, 1.0)
NOISY_P = 0.01
NOISY_RUNS = 5
TRACE_FIELDS = ("reached_goal", "collided", "min_clearance_m", "time_to_goal_s", "blocked_cycles")


def clearance_floor(scenario: Scenario, p: float) -> float:
    """The clearance (m) a noise-free run keeps while it is not blocked: the bound's radius
    times the smallest standard deviation of the t = 0 prediction ``C P Cᵀ`` (0 for p = 1)."""
    robot = scenario.robot_model()
    loop = robot.closed_loop
    sigma0 = loop.model.C @ loop.P @ loop.model.C.T
    r = ellipsoid_radius(p, scenario.dim) if scenario.bound == "ellipsoid" else halfspace_radius(p)
    return float(r * np.sqrt(np.linalg.eigvalsh(sigma0)[0]))


def run_traces(
    *,
    seed: int = 0,
    probabilities=PROBABILITIES,
    noisy_runs: int = NOISY_RUNS,
    noisy_p: float = NOISY_P,
    scenario="l-corridor",
    progress: bool = True,
) -> dict:
    """Simulate the Fig. 5 traces; returns a dict with ``traces`` (one dict per run: panel
    ``"maximum_likelihood"`` or ``"noisy"``, p, seed, the ``TRACE_FIELDS`` and ``positions``
    (N, 2) m) and the scenario, seed and wall time (s)."""
    from ..simulate import run_scenario

    wall = time.perf_counter()
    base = load_scenario(scenario) if not isinstance(scenario, Scenario) else scenario
    jobs = [("maximum_likelihood", float(p), int(seed), 0.0) for p in probabilities]
    jobs += [("noisy", float(noisy_p), int(seed) + i, None) for i in range(noisy_runs)]
    traces = []
    for panel, p, run_seed, sim_scale in tqdm(
        jobs, desc="traces", unit="run", disable=not progress, leave=False
    ):
        run = run_scenario(base.with_overrides(p=p), seed=run_seed, simulated_noise_scale=sim_scale)
        entry = {"panel": panel, "p": p, "seed": run_seed}
        entry.update({k: run.summary[k] for k in TRACE_FIELDS})
        if panel == "maximum_likelihood":
            entry["clearance_floor_m"] = clearance_floor(base.with_overrides(p=p), p)
        entry["positions"] = run.positions.copy()
        traces.append(entry)
    return {
        "experiment": NAME,
        "scenario": base.name,
        "seed": int(seed),
        "bound": base.bound,
        "noise_scale": base.noise_scale,
        "traces": traces,
        "seconds": time.perf_counter() - wall,
        "_scenario": base,
    }


def _draw_scene(ax, scenario: Scenario):
    from matplotlib.patches import Circle, Polygon

    for obs in scenario.obstacles:
        if isinstance(obs, Box):
            corners = np.array([[-1, -1], [1, -1], [1, 1], [-1, 1]]) * obs.half_size
            ax.add_patch(
                Polygon(obs.center + corners @ obs.rotation.T, color="0.45", ec="0.2", lw=0.6)
            )
        elif isinstance(obs, Ball):
            ax.add_patch(Circle(obs.center, obs.radius, color="0.45", ec="0.2", lw=0.6))
    ax.plot(*scenario.path.T, color="k", ls="--", lw=1.0, label="guiding path")
    ax.plot(*scenario.start, "ko", ms=4)
    ax.plot(*scenario.goal, "k*", ms=9)
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")


def plot_traces(result: dict, path) -> Path:
    """Write the two-panel Fig. 5 plot (PNG): (a) maximum-likelihood traces by p, (b) the
    noisy traces, over the corridor walls and the dashed guiding path."""
    from matplotlib import colormaps

    scenario = result["_scenario"]
    fig = new_figure(figsize=(11.0, 5.8), layout="constrained")
    axes = fig.subplots(1, 2, sharex=True, sharey=True)
    ml = [t for t in result["traces"] if t["panel"] == "maximum_likelihood"]
    noisy = [t for t in result["traces"] if t["panel"] == "noisy"]
    cmap = colormaps["viridis"]
    for ax in axes:
        _draw_scene(ax, scenario)
    for i, tr in enumerate(ml):
        label = f"p = {tr['p']:g}" + (" (LQR-Obstacle)" if tr["p"] >= 1 else "")
        color = cmap(i / max(1, len(ml) - 1))
        axes[0].plot(*tr["positions"].T, color=color, lw=1.5, label=label)
    for i, tr in enumerate(noisy):
        mark = " ✕ collided" if tr["collided"] else ""
        axes[1].plot(*tr["positions"].T, color=f"C{i}", lw=1.0, label=f"seed {tr['seed']}{mark}")
    axes[0].set_title("(a) maximum-likelihood executions (noise-free simulation)", fontsize=10)
    p_noisy = noisy[0]["p"] if noisy else NOISY_P
    axes[1].set_title(f"(b) executions with motion and sensing noise, p = {p_noisy:g}", fontsize=10)
    for ax in axes:
        ax.legend(loc="upper left", fontsize=8)
    fig.suptitle(f"LQG-Obstacles in the {scenario.name} scenario ({result['bound']} bound)")
    return save_figure_atomically(fig, path)


def traces_experiment(
    out_dir,
    *,
    seed: int = 0,
    progress: bool = True,
    probabilities=PROBABILITIES,
    noisy_runs: int = NOISY_RUNS,
    scenario="l-corridor",
) -> tuple[Path, Path]:
    """Run the Fig. 5 experiment and write ``out_dir/traces.{json,png}`` atomically; returns
    ``(json_path, png_path)``. The JSON holds one entry per trace without its positions."""
    out_dir = Path(out_dir)
    result = run_traces(
        seed=seed,
        probabilities=probabilities,
        noisy_runs=noisy_runs,
        progress=progress,
        scenario=scenario,
    )
    png = plot_traces(result, out_dir / f"{NAME}.png")
    summary = {k: v for k, v in result.items() if not k.startswith("_") and k != "traces"}
    summary["traces"] = [
        {k: v for k, v in tr.items() if k != "positions"} for tr in result["traces"]
    ]
    js = write_json_atomically(out_dir / f"{NAME}.json", summary)
    return js, png
