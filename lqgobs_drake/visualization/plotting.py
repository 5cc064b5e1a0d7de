"""Figures: the LQG-Obstacles of one state for several p (paper Fig. 2 and 4)."""

from __future__ import annotations

import io
import os
from collections.abc import Sequence

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.patches import Circle, Polygon

from ..core.geometry.shapes import Ball, Box
from ..core.obstacle.obstacle import LQGObstacle, validate_probability
from ..errors import LQGObsError
from ..files import write_bytes_atomically
from ..scenario import Scenario

#: Least margin (m) around the scenario's content in a fitted view.
VIEW_MARGIN = 1.0
#: Margin as a fraction of the content's larger side, when that is larger than ``VIEW_MARGIN``.
VIEW_MARGIN_FRACTION = 0.1


def _obstacle_bounds(obs) -> tuple[np.ndarray, np.ndarray]:
    """Axis-aligned bounds (lo, hi) of a workspace primitive (d,) each."""
    if isinstance(obs, Ball):
        return obs.center - obs.radius, obs.center + obs.radius
    reach = np.abs(obs.rotation) @ obs.half_size
    return obs.center - reach, obs.center + reach


def fit_view(
    scenario: Scenario, *, margin: float | None = None
) -> tuple[float, float, float, float]:
    """The view (xmin, xmax, ymin, ymax) in m that holds the scenario's obstacles (grown by the
    robot's radius), its guiding path, its start and the tip of its start velocity, plus a
    margin (``margin`` m, by default the larger of ``VIEW_MARGIN`` and ``VIEW_MARGIN_FRACTION``
    of the larger side)."""
    points = [np.atleast_2d(scenario.path)[:, :2], np.atleast_2d(scenario.start)[:, :2]]
    if scenario.start_velocity is not None:
        points.append(np.atleast_2d(scenario.start + scenario.start_velocity)[:, :2])
    for obs in scenario.obstacles:
        lo, hi = _obstacle_bounds(obs.grown(scenario.robot_radius))
        points.append(np.stack([lo[:2], hi[:2]]))
    pts = np.concatenate(points)
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    if margin is None:
        margin = max(VIEW_MARGIN, VIEW_MARGIN_FRACTION * float(np.max(hi - lo)))
    lo, hi = lo - margin, hi + margin
    return float(lo[0]), float(hi[0]), float(lo[1]), float(hi[1])


def _grid_sizes(extent, resolution: int) -> tuple[int, int]:
    """Grid points (nx, ny): ``resolution`` along the longer side, square cells."""
    width, height = extent[1] - extent[0], extent[3] - extent[2]
    if width >= height:
        return resolution, max(2, int(round(resolution * height / width)))
    return max(2, int(round(resolution * width / height))), resolution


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
    bool array of the targets inside. ``extent`` = (xmin, xmax, ymin, ymax) in m, by
    default ``fit_view(scenario)``; the grid has ``resolution`` points along the longer side
    and square cells.
    """
    probabilities = [validate_probability(p) for p in probabilities]
    robot = scenario.robot_model()
    x_hat = np.concatenate([scenario.start, scenario.start_velocity])
    if extent is None:
        extent = fit_view(scenario)
    nx, ny = _grid_sizes(extent, resolution)
    xs = np.linspace(extent[0], extent[1], nx)
    ys = np.linspace(extent[2], extent[3], ny)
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


def _view_extent(scenario: Scenario, xlim, ylim) -> tuple[float, float, float, float]:
    """The view ``(xmin, xmax, ymin, ymax)`` (m) of ``plot_obstacle``: ``xlim`` and ``ylim``,
    either one left None from ``fit_view``; raises ``LQGObsError`` unless finite with
    min < max."""
    fitted = fit_view(scenario)
    extent = (
        *(xlim if xlim is not None else fitted[:2]),
        *(ylim if ylim is not None else fitted[2:]),
    )
    extent = tuple(float(v) for v in extent)
    if not all(np.isfinite(extent)) or extent[0] >= extent[1] or extent[2] >= extent[3]:
        raise LQGObsError(f"the view must be finite with min < max, got {extent}")
    return extent


def _draw_obstacles_and_start(ax, scenario: Scenario) -> None:
    """Draw on ``ax`` the scenario's obstacles grown by the robot's radius (dashed outlines),
    the start position and, if nonzero, the start velocity as an arrow (m, m/s per m)."""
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


def plot_obstacle(
    scenario: Scenario,
    probabilities: Sequence[float],
    out: str | os.PathLike,
    *,
    bound: str = "ellipsoid",
    resolution: int = 241,
    progress=None,
    xlim: tuple[float, float] | None = None,
    ylim: tuple[float, float] | None = None,
    dpi: int = 110,
) -> Figure:
    """Draw the LQG-Obstacles of the start state for each p into a PNG (paper Fig. 4).

    The view is ``xlim`` × ``ylim`` (m); either one left None comes from ``fit_view``. Returns
    the drawn ``Figure`` (its PNG is written at ``dpi``, the figure's own, so that
    ``fig.axes[0].transData`` maps data coordinates to the PNG's pixels, origin bottom left).
    """
    extent = _view_extent(scenario, xlim, ylim)
    xs, ys, masks = obstacle_masks(
        scenario,
        probabilities,
        bound=bound,
        resolution=resolution,
        extent=extent,
        progress=progress,
    )
    # A plain Figure on the Agg canvas: no pyplot, so a notebook's backend is left alone.
    # The axes keep equal scales: the figure's height follows the view's aspect ratio.
    aspect = (extent[3] - extent[2]) / (extent[1] - extent[0])
    fig = Figure(
        figsize=(6.4, float(np.clip(5.4 * aspect + 1.3, 3.0, 9.3))), dpi=dpi, layout="constrained"
    )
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
    _draw_obstacles_and_start(ax, scenario)
    v = scenario.start_velocity
    ax.set_xlim(extent[0], extent[1])
    ax.set_ylim(extent[2], extent[3])
    ax.set_aspect("equal")
    ax.set_xlabel("target x (m)")
    ax.set_ylabel("target y (m)")
    ax.set_title(f"LQG-Obstacles of x = ({scenario.start.tolist()}, {v.tolist()}), {bound} bound")
    # Below the axes, so that it covers none of the drawn sets (the constrained layout makes
    # room for it inside the figure).
    ax.legend(
        loc="upper center", bbox_to_anchor=(0.5, -0.12), ncol=min(len(order), 3), fontsize=8,
        frameon=False,
    )  # fmt: skip
    buffer = io.BytesIO()
    fig.savefig(buffer, format="png", dpi=dpi)
    write_bytes_atomically(out, buffer.getvalue())
    return fig
