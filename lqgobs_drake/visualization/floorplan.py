"""Floor plans of a scenario on matplotlib axes."""

from __future__ import annotations

import numpy as np

from ..core.geometry.shapes import Ball


def primitive_bounds(obs) -> tuple[np.ndarray, np.ndarray]:
    """Axis-aligned bounds (lo (d,), hi (d,)) m of one workspace primitive."""
    if isinstance(obs, Ball):
        return obs.center - obs.radius, obs.center + obs.radius
    extent = np.abs(obs.rotation) @ (np.asarray(obs.size) / 2)
    return obs.center - extent, obs.center + extent


def plot_scene_2d(ax, scenario, *, z: float | None = None, color: str = "0.55") -> None:
    """Draw a scenario's obstacles, guiding path, start and goal on matplotlib axes ``ax``
    (x, y in m). For a 3-D scenario, the obstacles are cut by the horizontal plane at height
    ``z`` (m; default: the guiding path's mean height), the view of a floor plan."""
    from matplotlib.patches import Circle, Polygon
    from scipy.spatial import ConvexHull

    path = np.asarray(scenario.path, dtype=float)
    if scenario.dim == 3 and z is None:
        z = float(path[:, 2].mean())
    for obs in scenario.obstacles:
        if isinstance(obs, Ball):
            r2 = obs.radius**2 - (0.0 if obs.dim == 2 else (z - obs.center[2]) ** 2)
            if r2 > 0:
                ax.add_patch(Circle(obs.center[:2], np.sqrt(r2), color=color, lw=0))
            continue
        corners = np.array(np.meshgrid(*[[-1.0, 1.0]] * obs.dim)).reshape(obs.dim, -1).T
        world = obs.center + (corners * obs.half_size) @ obs.rotation.T
        if obs.dim == 3:
            lo, hi = primitive_bounds(obs)
            if not lo[2] <= z <= hi[2]:
                continue
        hull = world[ConvexHull(world[:, :2]).vertices, :2]
        ax.add_patch(Polygon(hull, closed=True, color=color, lw=0))
    ax.plot(path[:, 0], path[:, 1], color="C3", ls="--", lw=1.0, label="guiding path")
    ax.plot(*scenario.start[:2], "ko", ms=4)
    ax.plot(*scenario.goal[:2], "k*", ms=9)
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
