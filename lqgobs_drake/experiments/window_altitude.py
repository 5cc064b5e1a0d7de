"""Paper Fig. 8a: the quadrotor's x, y and z over time through the 3-Window lab."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..scenario import load_scenario
from ..simulate import run_scenario
from .common import new_figure, save_figure_atomically, write_json_atomically

NAME = "window-altitude"


def window_centres(path: np.ndarray) -> np.ndarray:
    """Window centres (w, 3) of a 3-Window guiding path: the midpoints of the segments that
    cross a wall square-on (constant y and z, along x)."""
    seg = np.diff(path, axis=0)
    square_on = (np.abs(seg[:, 1]) < 1e-9) & (np.abs(seg[:, 2]) < 1e-9) & (np.abs(seg[:, 0]) > 0)
    return 0.5 * (path[:-1][square_on] + path[1:][square_on])


def window_altitude_experiment(
    out_dir, *, seed: int = 0, progress: bool = True, scenario: str = "3-window"
):
    """Fly 3-Window once (realistic noise, seeded); write ``DIR/window-altitude.json/.png``.

    The JSON holds the run's summary and, for each window (``window_centres``), the time the
    robot crosses the window's plane and its (y, z) distance from the window's centre then.
    """
    out = Path(out_dir)
    scen = load_scenario(scenario)
    from tqdm.auto import tqdm

    with tqdm(
        total=scen.duration,
        desc=NAME,
        unit="s",
        disable=not progress,
        leave=False,
        bar_format="{l_bar}{bar}| {n:.1f}/{total:.1f} s",
    ) as bar:
        result = run_scenario(scen, seed=seed, progress=bar)
    t, pos = result.times, result.positions
    crossings = []
    for centre in window_centres(scen.path):
        # The first time the robot is at the window's x, and its (y, z) offset from the centre.
        k = int(np.argmax(pos[:, 0] <= centre[0])) if np.any(pos[:, 0] <= centre[0]) else -1
        crossings.append(
            {
                "window_center": centre.tolist(),
                "time_s": float(t[k]),
                "offset_m": float(np.linalg.norm(pos[k, 1:] - centre[1:])),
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
