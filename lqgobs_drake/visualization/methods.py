"""Figures of a comparison of methods (``analysis.compare``): the x-y traces of several
methods in one planar scene, and their control-cycle time distributions."""

from __future__ import annotations

from collections.abc import Mapping
from types import MappingProxyType

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.patches import Circle, Polygon

from ..core.geometry.shapes import Ball, Box
from ..errors import LQGObsError
from ..scenario import Scenario

#: Colour of each method's trace and histogram (matplotlib's default cycle).
METHOD_COLORS = MappingProxyType({"lqg-obstacles": "C0", "cc-mpc": "C1", "mpc": "C2"})
#: Grey of the obstacles.
OBSTACLE_GREY = "0.45"


def _figure(figsize) -> Figure:
    fig = Figure(figsize=figsize, layout="constrained")
    FigureCanvasAgg(fig)
    return fig


def draw_scene(ax, scenario: Scenario) -> None:
    """The scenario's obstacles (grey; x-y, m), its guiding path (dashed), start and goal."""
    for obs in scenario.obstacles:
        if isinstance(obs, Box):
            corners = np.array([[-1, -1], [1, -1], [1, 1], [-1, 1]]) * obs.half_size[:2]
            rot = obs.rotation[:2, :2]
            ax.add_patch(Polygon(obs.center[:2] + corners @ rot.T, color=OBSTACLE_GREY, lw=0))
        elif isinstance(obs, Ball):
            ax.add_patch(Circle(obs.center[:2], obs.radius, color=OBSTACLE_GREY, lw=0))
    path = np.asarray(scenario.path)[:, :2]
    ax.plot(*path.T, color="k", ls="--", lw=1.0, label="guiding path")
    ax.plot(*np.asarray(scenario.start)[:2], "ko", ms=4)
    ax.plot(*np.asarray(scenario.goal)[:2], "k*", ms=9)
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")


def plot_method_traces(scenario: Scenario, traces: Mapping[str, np.ndarray]) -> Figure:
    """One axes: each method's trace ``traces[method]`` (N, ≥ 2) positions in m (x, y used)
    over the scenario's obstacles and guiding path; returns the figure. Each later trace is
    drawn thinner, so that traces that coincide (the peers where no constraint binds) stay
    visible under each other."""
    if not traces:
        raise LQGObsError("plot_method_traces needs at least one trace")
    fig = _figure((7.0, 5.0))
    ax = fig.subplots()
    draw_scene(ax, scenario)
    for i, (method, positions) in enumerate(traces.items()):
        pts = np.asarray(positions, dtype=float)
        if pts.ndim != 2 or pts.shape[1] < 2:
            raise LQGObsError(f"trace of {method!r} must be (N, >= 2) positions, got {pts.shape}")
        color = METHOD_COLORS.get(method, f"C{i + 3}")
        width = max(3.0 - 0.8 * i, 0.8)
        ax.plot(pts[:, 0], pts[:, 1], color=color, lw=width, label=method)
    ax.legend(loc="best", fontsize=8)
    ax.set_title(f"{scenario.name}: one seed per method, the same noise", fontsize=10)
    return fig


def plot_cycle_times(cycle_ms: Mapping[str, np.ndarray], *, bins: int = 40) -> Figure:
    """Histograms of each method's control-cycle times ``cycle_ms[method]`` (K,) in ms, on a
    shared logarithmic axis, with each median marked; returns the figure."""
    pooled = [np.asarray(v, dtype=float) for v in cycle_ms.values()]
    if not pooled or any(v.size == 0 for v in pooled) or np.any(np.concatenate(pooled) <= 0):
        raise LQGObsError("plot_cycle_times needs positive times for every method")
    every = np.concatenate(pooled)
    edges = np.geomspace(every.min(), every.max() * 1.0001, bins + 1)
    fig = _figure((7.0, 3.6))
    ax = fig.subplots()
    for i, (method, ms) in enumerate(cycle_ms.items()):
        color = METHOD_COLORS.get(method, f"C{i + 3}")
        ms = np.asarray(ms, dtype=float)
        ax.hist(ms, bins=edges, histtype="step", lw=1.5, color=color, label=method)
        ax.axvline(float(np.median(ms)), color=color, ls=":", lw=1.0)
    ax.set_xscale("log")
    ax.set_xlabel("control cycle time (ms; dotted: median)")
    ax.set_ylabel("cycles")
    ax.legend(loc="best", fontsize=8)
    return fig
