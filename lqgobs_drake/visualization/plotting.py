"""Figures: the LQG-Obstacles of one state for several p (paper Fig. 2 and 4)."""

from __future__ import annotations

import io
import os
from collections.abc import Sequence

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.patches import Circle, Polygon

from .diagram import planar_robot_for
from .core.geometry import Ball, Box
from .core.obstacle import LQGObstacle, validate_probability
from .scenario import Scenario


def obstacle_masks(
    scenario: Scenario,
    probabilities: Sequence[float],
    *,
    bound: str = "ellipsoid",
    resolution: int = 241,
    extent: tuple[float, float, float, float] | None = None,
    chunk: int = 4000,
    progress=None,
):
    """Membership grids of the LQG-Obstacle of the scenario's start state for each p.

    Returns ``(xs, ys, masks)``: grid coordinates (resolution,) each and a dict p → (ny, nx)
    bool array of the targets inside. ``extent`` = (xmin, xmax, ymin, ymax) in m.
    """
    probabilities = [validate_probability(p) for p in probabilities]
    robot = planar_robot_for(scenario)
    x_hat = np.concatenate([scenario.start, scenario.start_velocity])
    if extent is None:
        extent = (-2.0, 6.0, -4.0, 4.0)
    xs = np.linspace(extent[0], extent[1], resolution)
    ys = np.linspace(extent[2], extent[3], resolution)
    grid = np.stack(np.meshgrid(xs, ys), axis=-1).reshape(-1, 2)
    masks = {}
    tables = None
    for p in probabilities:
        obs = LQGObstacle(robot, scenario.obstacles, p=p, bound=bound, tables=tables)
        tables = obs.tables
        inside = np.concatenate(
            [obs.contains(x_hat, grid[i : i + chunk]) for i in range(0, grid.shape[0], chunk)]
        )
        masks[p] = inside.reshape(ys.size, xs.size)
        if progress is not None:
            progress.update(1)
    return xs, ys, masks


def plot_obstacle(
    scenario: Scenario,
    probabilities: Sequence[float],
    out: str | os.PathLike,
    *,
    bound: str = "ellipsoid",
    resolution: int = 241,
    progress=None,
) -> None:
    """Draw the LQG-Obstacles of the start state for each p into a PNG (paper Fig. 4)."""
    xs, ys, masks = obstacle_masks(
        scenario, probabilities, bound=bound, resolution=resolution, progress=progress
    )
    # A plain Figure on the Agg canvas: no pyplot, so a notebook's backend is left alone.
    fig = Figure(figsize=(6.4, 6.0))
    FigureCanvasAgg(fig)
    ax = fig.subplots()
    from matplotlib import colormaps

    cmap = colormaps["viridis"]
    order = sorted(masks, reverse=False)  # smallest p (largest set) first, drawn underneath
    for i, p in enumerate(order):
        color = cmap(i / max(1, len(order) - 1))
        ax.contourf(xs, ys, masks[p].astype(float), levels=[0.5, 1.5], colors=[color], alpha=0.85)
        ax.plot(
            [], [], color=color, lw=8, label=f"p = {p:g}" + (" (LQR-Obstacle)" if p == 1 else "")
        )
    for obs in scenario.obstacles:
        grown = obs.grown(scenario.robot_radius)
        if isinstance(grown, Ball):
            ax.add_patch(Circle(grown.center, grown.radius, fill=False, ls="--", color="k"))
        elif isinstance(grown, Box):
            corners = np.array([[-1, -1], [1, -1], [1, 1], [-1, 1]]) * grown.half_size
            ax.add_patch(Polygon(grown.center + corners @ grown.rotation.T, fill=False, ls="--"))
    ax.plot(*scenario.start, "ko")
    v = scenario.start_velocity
    if np.linalg.norm(v) > 0:
        ax.annotate(
            "",
            xy=scenario.start + v,
            xytext=scenario.start,
            arrowprops={"arrowstyle": "->", "color": "k"},
        )
    ax.set_aspect("equal")
    ax.set_xlabel("target x (m)")
    ax.set_ylabel("target y (m)")
    ax.set_title(f"LQG-Obstacles of x = ({scenario.start.tolist()}, {v.tolist()}), {bound} bound")
    ax.legend(loc="upper left", fontsize=8)
    fig.tight_layout()
    buffer = io.BytesIO()
    fig.savefig(buffer, format="png", dpi=110)
    from .simulate import write_atomically_bytes

    write_atomically_bytes(out, buffer.getvalue())
