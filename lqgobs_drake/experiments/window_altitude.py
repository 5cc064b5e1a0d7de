"""Paper Fig. 8a: the quadrotor's x, y and z over time through the 3-Window lab."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..scenario import load_scenario
from ..simulate import run_scenario
from .common import new_figure, save_figure_atomically, write_json_atomically

NAME = "window-altitude"


def window_altitude_experiment(
    out_dir, *, seed: int = 0, progress: bool = True, scenario: str = "3-window"
):
    """Fly 3-Window once (realistic noise, seeded); write ``DIR/window-altitude.json/.png``.

    The JSON holds the run's summary and, for each window (the guiding path's interior
    points), the robot's distance from the window centre when it crosses the window's plane.
    """
    out = Path(out_dir)
    scen = load_scenario(scenario)
    result = run_scenario(scen, seed=seed)
    t, pos = result.times, result.positions
    crossings = []
    for centre in scen.path[1:-1]:
        k = int(np.argmin(np.abs(pos[:, 0] - centre[0])))
        crossings.append(
            {
                "window_center": centre.tolist(),
                "time_s": float(t[k]),
                "offset_m": float(np.linalg.norm(pos[k] - centre)),
            }
        )
    data = {"scenario": scenario, "seed": seed, "summary": result.summary, "crossings": crossings}
    json_path = write_json_atomically(out / f"{NAME}.json", data)
    fig = new_figure(figsize=(7, 4))
    ax = fig.subplots()
    for axis, label in enumerate("xyz"):
        ax.plot(t, pos[:, axis], label=label)
    for c in crossings:
        ax.axvline(c["time_s"], color="0.7", lw=0.8, ls=":")
    ax.set_xlabel("time (s)")
    ax.set_ylabel("position (m)")
    ax.set_title(
        f"3-Window, seed {seed}: "
        + ("reached the goal" if result.summary["reached_goal"] else "did not reach")
    )
    ax.legend()
    fig.tight_layout()
    png_path = save_figure_atomically(fig, out / f"{NAME}.png")
    return json_path, png_path
