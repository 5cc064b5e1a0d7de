"""Paper Fig. 8b: the quadrotor through the S-Maze at 0, 1, 2, 5 and 10 × the realistic noise.

For each level k the controller, filter and LQG-Obstacle are designed for k × the realistic
noise. Two runs per level: the maximum-likelihood execution (simulated without noise, as the
paper's figure) and one noisy run (simulated with the k × noise, seeded). The paper: more noise
gives wider, safer turns (here: mean clearance grows with k); beyond 5 × the robot fails to
reach the goal and hovers near the entrance, which must mean stopping short, not crashing.

With the quadrotor's limits on (its default), the commanded body rates of a loop designed for
5 × the noise spend the limits' share of p on any target far enough to move the robot on, so
it stops short of the goal, without collision; at 10 × its noise at rest alone leaves the
tilt bounds too often, and the level is refused (``errors.LimitsUnmetError``): its row says so
(``refused``) and has no trace.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from tqdm.auto import tqdm

from ..errors import LimitsUnmetError
from ..scenario import load_scenario
from ..simulate import run_scenario
from .common import new_figure, save_figure_atomically, write_json_atomically

NAME = "noise-sweep"
LEVELS = (0.0, 1.0, 2.0, 5.0, 10.0)
FIELDS = (
    "reached_goal",
    "collided",
    "min_clearance_m",
    "mean_clearance_m",
    "time_to_goal_s",
    "blocked_cycles",
    "final_distance_to_goal_m",
)


def on_the_way(result, *, leave_start_m: float = 1.0) -> np.ndarray:
    """Mask (N,) of the log samples from when the robot is ``leave_start_m`` from its start
    until it first comes within the goal tolerance (or the run ends): the take-off beside the
    floor and the hover at the goal would otherwise dominate the clearance figures."""
    t, p = result.times, result.positions
    away = np.linalg.norm(p - p[0], axis=1) >= leave_start_m
    if not away.any():
        return np.zeros(t.shape, dtype=bool)
    scenario = result.scenario
    at_goal = np.linalg.norm(p - scenario.goal, axis=1) <= scenario.goal_tolerance
    t1 = t[np.argmax(at_goal)] if at_goal.any() else t[-1]
    return (t >= t[np.argmax(away)]) & (t <= t1)


def path_mean_clearance(result) -> float:
    """Time-weighted mean clearance (m) on the way (see ``on_the_way``)."""
    sel = on_the_way(result)
    t, c = result.times[sel], result.clearance[sel]
    if t.size < 2:
        return float(c.mean()) if c.size else float("nan")
    return float(np.trapezoid(c, t) / (t[-1] - t[0]))


def closest_approach(result) -> float:
    """Smallest clearance (m) on the way (see ``on_the_way``): how close the turns cut."""
    sel = on_the_way(result)
    return float(result.clearance[sel].min()) if sel.any() else float("nan")


def run_noise_sweep(
    *,
    seed: int = 0,
    levels=LEVELS,
    scenario: str = "s-maze",
    duration: float | None = None,
    progress: bool = True,
    kinds=("maximum_likelihood", "noisy"),
) -> dict:
    """Run each noise level (ML and noisy); returns {"levels": [...], "runs": [...]}.

    Each run holds ``level``, ``kind`` ("maximum_likelihood" or "noisy"), ``seed``, the
    summary's ``FIELDS``, ``path_mean_clearance_m``, ``closest_approach_m`` (the clearance
    figures on the way, see ``on_the_way``) and ``positions`` (N, 3).
    """
    base = load_scenario(scenario)
    runs = []
    with tqdm(
        total=len(levels) * len(kinds), desc=NAME, unit="run", disable=not progress, leave=False
    ) as bar:
        for level in levels:
            design = base.with_overrides(noise_scale=float(level))
            robot = design.robot_model()  # one design: its loop cells are built once
            for kind in kinds:
                if kind == "noisy" and level == 0:
                    bar.update(1)
                    continue  # noise-free: the noisy run is the maximum-likelihood one
                sim_scale = 0.0 if kind == "maximum_likelihood" else None
                row = {"level": float(level), "kind": kind, "seed": int(seed)}
                # The figure shows whether the robot gets through in the scenario's time at
                # each noise level: a robot that waits longer than the stall time is not cut
                # short.
                try:
                    result = run_scenario(
                        design,
                        seed=seed,
                        duration=duration,
                        simulated_noise_scale=sim_scale,
                        stall_seconds=None,
                        robot=robot,
                    )
                except LimitsUnmetError as err:
                    row.update({f: None for f in FIELDS}, refused=str(err))
                    row.update(path_mean_clearance_m=None, closest_approach_m=None)
                    runs.append(row)
                    bar.update(1)
                    continue
                row["refused"] = None
                row.update({f: result.summary[f] for f in FIELDS})
                row["path_mean_clearance_m"] = path_mean_clearance(result)
                row["closest_approach_m"] = closest_approach(result)
                row["positions"] = result.positions[::5]
                runs.append(row)
                bar.update(1)
    return {"scenario": scenario, "levels": [float(v) for v in levels], "runs": runs}


def plot_noise_sweep(result: dict, path) -> Path:
    """x-y projections of the runs over the maze's walls, one colour per noise level."""
    from ..core.geometry.shapes import Box

    scenario = load_scenario(result["scenario"])
    fig = new_figure(figsize=(10, 5.2))
    axes = fig.subplots(1, 2, sharey=True)
    for ax, kind in zip(axes, ("maximum_likelihood", "noisy"), strict=True):
        for obs in scenario.obstacles:
            if isinstance(obs, Box) and obs.size[2] > 1.0 and obs.size[0] < 10 and obs.size[1] < 5:
                corners = (
                    np.array([[-1, -1], [1, -1], [1, 1], [-1, 1], [-1, -1]]) * obs.half_size[:2]
                )
                pts = obs.center[:2] + corners @ obs.rotation[:2, :2].T
                ax.fill(pts[:, 0], pts[:, 1], color="0.75")
        ax.plot(*scenario.path[:, :2].T, "r--", lw=1, label="guiding path")
        colors = {
            lvl: c for lvl, c in zip(result["levels"], ("k", "b", "g", "orange", "m"), strict=False)
        }
        refused = sorted({r["level"] for r in result["runs"] if r.get("refused")})
        if refused:
            ax.text(
                0.02, 0.98, "refused (cannot rest within its limits): "
                + ", ".join(f"{v:g}x" for v in refused),
                transform=ax.transAxes, fontsize=7, va="top",
            )  # fmt: skip
        for run in result["runs"]:
            if run.get("refused"):
                continue
            if run["kind"] != kind and not (kind == "noisy" and run["level"] == 0):
                continue
            pos = np.asarray(run["positions"])
            tag = "" if run["reached_goal"] else " (stopped short)"
            tag += " COLLIDED" if run["collided"] else ""
            ax.plot(
                pos[:, 0],
                pos[:, 1],
                color=colors.get(run["level"], "c"),
                label=f"{run['level']:g}x{tag}",
            )
        ax.set_xlim(-0.2, 10.2)
        ax.set_ylim(-0.2, 5.2)
        ax.set_aspect("equal")
        ax.set_xlabel("x (m, east)")
        ax.set_title("maximum-likelihood traces" if kind == "maximum_likelihood" else "noisy runs")
        ax.legend(fontsize=7, loc="lower left")
    axes[0].set_ylabel("y (m, north)")
    fig.tight_layout()
    return save_figure_atomically(fig, path)


def noise_sweep_experiment(
    out_dir,
    *,
    seed: int = 0,
    progress: bool = True,
    levels=LEVELS,
    kinds=("maximum_likelihood", "noisy"),
    scenario: str = "s-maze",
    duration: float | None = None,
):
    """Write ``DIR/noise-sweep.json`` and ``DIR/noise-sweep.png``; returns both paths.
    ``duration`` (s): each run's (default the scenario's)."""
    out = Path(out_dir)
    result = run_noise_sweep(
        seed=seed,
        levels=levels,
        progress=progress,
        kinds=kinds,
        scenario=scenario,
        duration=duration,
    )
    summary = {k: v for k, v in result.items() if k != "runs"}
    summary["runs"] = [{k: v for k, v in r.items() if k != "positions"} for r in result["runs"]]
    json_path = write_json_atomically(out / f"{NAME}.json", summary)
    png_path = plot_noise_sweep(result, out / f"{NAME}.png")
    return json_path, png_path
