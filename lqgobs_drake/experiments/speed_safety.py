"""Speed against safety: every method swept over its own caution or speed setting.

A single comparison gives each method one setting, and the setting decides much of the answer:
a peer that tracks a slow reference is safe and slow, one that tracks a fast one is quick and
collides more. This experiment gives each method a range of its own knob, on the same seeds
and the same robot (its physical limits, the plant's saturation and the estimator), and puts
each setting on one plane: the median time to the goal (with its bootstrap interval) against
the collision rate (with its exact Clopper-Pearson interval). A method whose points lie below
and left of another's is better at every trade-off the two offer.

The knobs (docs/method.md, "The peers"):

* LQG-Obstacles: the collision probability bound ``p`` and the chance bound (ellipsoid,
  half-space, exact; ``LQG_SETTINGS``: ``(p factor, bound)``, the factor applied to the
  scenario's own ``p``);
* cc-mpc and mpc: the reference speed ``v_ref`` (m/s) and, where it matters, the horizon
  (``PEER_SPEEDS``, ``PEER_HORIZONS``).

Each point runs ``analysis.compare.compare_rows`` for one method and setting and condenses the
rows with ``analysis.compare.method_statistics``. With ``rows_dir`` every point's rows are kept
in their own file (``checkpoint.RowsFile``) and ``resume`` reads back the seeds a point has
already run, so a curve of several thousand runs can be built over several sittings.
"""

from __future__ import annotations

import dataclasses
import re
import time
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from ..analysis.compare import compare_rows, method_statistics
from ..analysis.parallel import check_seeds
from ..analysis.sweep import limits_flag as sweep_limits_flag
from ..core.obstacle.obstacle import BOUNDS
from ..errors import LQGObsError
from ..peers.factory import DEFAULT_HORIZON, MPC_METHODS, MpcOptions
from ..scenario import Scenario, load_scenario
from .common import new_figure, save_figure_atomically, write_json_atomically

NAME = "speed-safety"
#: LQG-Obstacles' settings: (factor on the scenario's p, chance bound).
LQG_SETTINGS = ((1 / 3, "ellipsoid"), (1.0, "ellipsoid"), (3.0, "ellipsoid"),
                (1.0, "halfspace"), (1.0, "exact"))  # fmt: skip
#: The peers' reference speeds (m/s), up to the planar and point robots' default 2 m/s limit.
PEER_SPEEDS = (1.0, 1.5, 2.0)
#: The peers' horizons (steps); each speed runs at each.
PEER_HORIZONS = (DEFAULT_HORIZON,)
#: The fields of a run kept in the experiment's JSON (enough to recompute every statistic).
ROW_FIELDS = ("seed", "collided", "reached_goal", "time_to_goal_s", "min_clearance_m",
              "simulated_s", "blocked_cycles", "infeasible_cycles", "limits")  # fmt: skip
#: The fields of a point's statistics kept in the JSON.
POINT_FIELDS = ("runs", "collisions", "collision_rate_upper95", "collision_rate_interval95",
                "goal_rate", "goal_rate_interval95", "time_to_goal_median_s",
                "time_to_goal_median_interval95", "collisions_per_minute",
                "min_clearance_p5_m", "infeasible_cycles", "softened_cycles", "stalled_runs",
                "cycle_ms_median", "cycle_ms_p95")  # fmt: skip


@dataclasses.dataclass(frozen=True)
class Setting:
    """One point of a curve: the ``method`` and its knob, ``p`` and ``bound`` for
    LQG-Obstacles, ``v_ref`` (m/s) and ``horizon`` (steps) for a peer (None where unused)."""

    method: str
    p: float | None = None
    bound: str | None = None
    v_ref: float | None = None
    horizon: int | None = None

    @property
    def label(self) -> str:
        """A short name of the setting, also its rows file's stem (``p=0.01 ellipsoid``)."""
        if self.method in MPC_METHODS:
            return f"{self.method} v={self.v_ref:g} H={self.horizon}"
        return f"{self.method} p={self.p:.3g} {self.bound}"

    @property
    def stem(self) -> str:
        """``label`` as a file name (letters, digits, ``.``, ``-`` and ``_`` only)."""
        return re.sub(r"[^A-Za-z0-9._-]+", "_", self.label)


def settings_for(
    scenario: Scenario,
    *,
    lqg=LQG_SETTINGS,
    speeds=PEER_SPEEDS,
    horizons=PEER_HORIZONS,
    methods=("lqg-obstacles", *MPC_METHODS),
) -> list[Setting]:
    """The ``Setting`` s of the curves of ``methods`` on ``scenario`` (module doc): for
    LQG-Obstacles each ``(factor, bound)`` of ``lqg`` at ``factor × scenario.p`` (capped at 1),
    for each peer every ``speeds`` × ``horizons``. Refuses an unknown method or bound, a
    factor, speed or horizon that is not positive, before any run."""
    out = []
    for method in methods:
        if method == "lqg-obstacles":
            for factor, bound in lqg:
                if bound not in BOUNDS:
                    raise LQGObsError(f"bound must be one of {BOUNDS}, got {bound!r}")
                if not float(factor) > 0:
                    raise LQGObsError(f"a factor on p must be > 0, got {factor!r}")
                p = min(float(factor) * scenario.p, 1.0)
                out.append(Setting(method, p=p, bound=bound))
        elif method in MPC_METHODS:
            for horizon in horizons:
                for v in speeds:
                    MpcOptions(v_ref=float(v), horizon=int(horizon))  # checks both
                    out.append(Setting(method, v_ref=float(v), horizon=int(horizon)))
        else:
            raise LQGObsError(f"method must be lqg-obstacles, cc-mpc or mpc, got {method!r}")
    return out


def point_rows(
    scenario: Scenario,
    setting: Setting,
    *,
    seeds,
    engine="serial",
    workers=None,
    rows_dir=None,
    resume=False,
    progress=False,
) -> list[dict]:
    """The runs of one ``setting`` on ``seeds`` (``compare_rows`` with its one method): the
    LQG-Obstacles settings change the scenario's ``p`` and ``bound``, the peers' their
    ``MpcOptions``. ``rows_dir``: the point's rows file, ``<stem>.jsonl``, there."""
    mpc = None
    if setting.method in MPC_METHODS:
        mpc = MpcOptions(v_ref=setting.v_ref, horizon=setting.horizon)
    else:
        scenario = scenario.with_overrides(p=setting.p, bound=setting.bound)
    rows_file = None if rows_dir is None else Path(rows_dir) / f"{setting.stem}.jsonl"
    again = bool(resume) and rows_file is not None and rows_file.exists()
    return compare_rows(
        scenario, seeds=seeds, methods=(setting.method,), mpc=mpc, engine=engine,
        workers=workers, rows_file=rows_file, resume=again, progress=progress,
    )  # fmt: skip


def _plain(value):
    """A numpy scalar as the Python value it holds (for strict JSON); anything else as is."""
    return value.item() if isinstance(value, np.generic) else value


def point_summary(setting: Setting, rows: Sequence[dict]) -> dict:
    """A point of the figure: the setting, its statistics (``POINT_FIELDS`` of
    ``method_statistics``) and its runs (``ROW_FIELDS``; a non-finite clearance as None)."""
    stats = method_statistics(rows)
    kept = []
    for r in rows:
        row = {k: _plain(r.get(k)) for k in ROW_FIELDS}
        c = row["min_clearance_m"]
        row["min_clearance_m"] = None if c is None or not np.isfinite(c) else float(c)
        kept.append(row)
    return (
        {"label": setting.label, "setting": dataclasses.asdict(setting)}
        | {k: stats.get(k) for k in POINT_FIELDS}
        | {"rows": kept}
    )


def speed_safety(
    scenario: Scenario | str,
    *,
    seeds,
    settings=None,
    engine="serial",
    workers=None,
    rows_dir=None,
    resume=False,
    progress=False,
) -> dict:
    """Every setting's point on ``scenario`` (a ``Scenario`` or a built-in name) over the same
    ``seeds`` (an int N: seeds 0 to N − 1). ``settings``: default ``settings_for(scenario)``.
    Returns ``{scenario, limits, seeds, wall_time_s, points: [point_summary]}``."""
    if isinstance(scenario, str):
        scenario = load_scenario(scenario)
    if len(scenario.robots) > 1:
        raise LQGObsError(f"{scenario.source}: the speed-safety curves need one robot")
    seed_list = check_seeds(seeds)
    settings = settings_for(scenario) if settings is None else list(settings)
    if rows_dir is not None and not Path(rows_dir).is_dir():
        raise LQGObsError(f"rows directory {rows_dir} does not exist")
    start = time.perf_counter()
    points = []
    for setting in settings:
        rows = point_rows(scenario, setting, seeds=seed_list, engine=engine, workers=workers,
                          rows_dir=rows_dir, resume=resume, progress=progress)  # fmt: skip
        points.append(point_summary(setting, rows))
    return {
        "scenario": scenario.name,
        "limits": limits_flag([r for p in points for r in p["rows"]]),
        "noise_scale": scenario.noise_scale,
        "seeds": seed_list,
        "wall_time_s": time.perf_counter() - start,
        "points": points,
    }  # fmt: skip


def limits_flag(rows: Sequence[dict]) -> str:
    """``"on"`` when every run's robot had its limits, ``"off"`` when none had, else
    ``"mixed"`` (``analysis.sweep.limits_flag``; ``"unknown"`` when no row says)."""
    return sweep_limits_flag(rows) or "unknown"


#: Marker and colour of each method in the figure.
STYLE = {"lqg-obstacles": ("o", "tab:blue"), "cc-mpc": ("s", "tab:orange"),
         "mpc": ("^", "tab:green")}  # fmt: skip


def _plot_method(ax, points, method: str) -> None:
    """The points of ``method`` (those that reached the goal at all) on ``ax``."""
    marker, colour = STYLE[method]
    pts = [p for p in points if p["setting"]["method"] == method]
    pts = [p for p in pts if p["time_to_goal_median_s"] is not None]
    if not pts:
        return
    x = np.array([p["time_to_goal_median_s"] for p in pts])
    y = np.array([p["collisions"] / p["runs"] for p in pts])
    xi = np.array(
        [p["time_to_goal_median_interval95"] or [v, v] for p, v in zip(pts, x, strict=True)]
    )
    yi = np.array([p["collision_rate_interval95"] for p in pts])
    ax.errorbar(
        x, y, xerr=[x - xi[:, 0], xi[:, 1] - x], yerr=[y - yi[:, 0], yi[:, 1] - y],
        marker=marker, color=colour, label=method, capsize=2, lw=1,
    )  # fmt: skip
    for p, xv, yv in zip(pts, x, y, strict=True):
        ax.annotate(
            p["label"].split(" ", 1)[1], (xv, yv), fontsize=6, xytext=(3, 3),
            textcoords="offset points",
        )  # fmt: skip


def speed_safety_figure(results: Sequence[dict]):
    """One panel per result (``speed_safety``'s): each point at its median time to the goal
    (x, s; horizontal bar: its bootstrap interval) and collision rate (y; vertical bar: its
    Clopper-Pearson interval), the points of a method joined in their settings' order; a
    point whose runs never reached the goal is left out. Returns the matplotlib figure."""
    fig = new_figure(figsize=(5.2 * len(results), 4.2))
    for k, result in enumerate(results):
        ax = fig.add_subplot(1, len(results), k + 1)
        for method in STYLE:
            _plot_method(ax, result["points"], method)
        runs = result["points"][0]["runs"] if result["points"] else 0
        ax.set_title(
            f"{result['scenario']} ({runs} seeds a point, limits {result['limits']})", fontsize=9
        )
        ax.set_xlabel("median time to the goal (s)")
        ax.set_ylabel("collision rate (95 % interval)")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    fig.tight_layout()
    return fig


def plot_speed_safety(results: Sequence[dict], path) -> Path:
    """``speed_safety_figure`` of ``results`` written to ``path`` (PNG, atomically)."""
    return save_figure_atomically(speed_safety_figure(results), path)


def speed_safety_experiment(
    out,
    *,
    scenario="l-corridor",
    seeds=100,
    engine="serial",
    workers=None,
    resume=False,
    progress=False,
) -> tuple[Path, Path]:
    """``lqgobs experiment speed-safety``: the curves of ``scenario`` on ``seeds`` seeds a point
    into ``out``: ``speed-safety-<scenario>.json`` and ``.png``, and each point's rows in
    ``speed-safety-<scenario>.rows/`` (``resume``: the seeds already there are not run
    again)."""
    out = Path(out)
    scenario = load_scenario(scenario) if isinstance(scenario, str) else scenario
    rows_dir = out / f"{NAME}-{scenario.name}.rows"
    rows_dir.mkdir(exist_ok=True)
    result = speed_safety(scenario, seeds=seeds, engine=engine, workers=workers,
                          rows_dir=rows_dir, resume=resume, progress=progress)  # fmt: skip
    json_path = write_json_atomically(out / f"{NAME}-{scenario.name}.json", result)
    png_path = plot_speed_safety([result], out / f"{NAME}-{scenario.name}.png")
    return json_path, png_path
