"""The quadrotor experiments (Fig. 8a, 8b) and Table I, end to end at reduced size."""

import json
import math

import matplotlib.image
import numpy as np
from matplotlib.colors import to_rgb

from lqgobs_drake.cli import main
from lqgobs_drake.experiments.noise_sweep import noise_sweep_experiment
from lqgobs_drake.experiments.timing import timing_experiment
from lqgobs_drake.experiments.window_altitude import window_altitude_experiment

#: The paper's Table I: time per control cycle (ms) on a 3.2 GHz Core i7.
PAPER_TABLE_I_MS = {"l-corridor": 9.8, "s-maze": 21.4, "3-window": 24.8}


def _strict_loads(text: str):
    def refuse(token):
        raise AssertionError(f"non-standard JSON token {token}")

    return json.loads(text, parse_constant=refuse)


def _lines(png, colours) -> dict:
    """Pixel counts of each matplotlib colour name in ``colours`` (within 0.08 per channel,
    for anti-aliased lines) in a PNG figure, which must be mostly white with ink on it."""
    img = matplotlib.image.imread(png)[..., :3]
    assert np.all(np.abs(img - 1.0) < 0.04, axis=-1).mean() > 0.3  # white background
    assert (img.max(axis=-1) < 0.5).mean() > 0.002  # axes, ticks and labels
    return {c: int(np.all(np.abs(img - to_rgb(c)) < 0.08, axis=-1).sum()) for c in colours}


def test_noise_sweep_keeps_further_from_walls_as_noise_grows(tmp_path):
    # 12 s: the levels that arrive do so within 3.1 s, and 5× has stopped short by 6.7 s.
    json_path, png_path = noise_sweep_experiment(
        tmp_path,
        levels=(0.0, 1.0, 2.0, 5.0),
        kinds=("maximum_likelihood",),
        progress=False,
        duration=12.0,
    )
    runs = _strict_loads(json_path.read_text())["runs"]
    assert [r["level"] for r in runs] == [0.0, 1.0, 2.0, 5.0]
    assert all(r["reached_goal"] and not r["collided"] for r in runs[:3])
    # With the limits on, a loop designed for 5× the noise stops short of the goal: any
    # target far enough to move it on would command body rates past their bounds too often
    # (its stall reason names the limit). It does not collide.
    assert not runs[3]["reached_goal"] and not runs[3]["collided"]
    assert runs[3]["final_distance_to_goal_m"] > 1.0
    # Fig. 8b: planning for more noise cuts the corners less: the closest approach to the
    # walls on the way strictly grows with the noise level (0.19, 0.20, 0.25, 0.63 m here).
    closest = [r["closest_approach_m"] for r in runs]
    assert np.all(np.diff(closest) > 0.005), closest
    # and the mean clearance on the way with it (0.68 m at 0× to 0.72 m at 5×, noise-free
    # runs: reproducible to far below the 0.02 m asked)
    assert runs[-1]["path_mean_clearance_m"] > runs[0]["path_mean_clearance_m"] + 0.02
    # Fig. 8b: the walls (grey 0.75), the guiding path (red dashes) and one trace per level.
    img = matplotlib.image.imread(png_path)[..., :3]
    assert np.all(np.abs(img - 0.75) < 0.03, axis=-1).sum() > 2000  # the walls' fill
    red = (img[..., 0] > 0.8) & (img[..., 1] < 0.3) & (img[..., 2] < 0.3)
    assert red.sum() > 100, red.sum()


def test_window_altitude_passes_every_window(tmp_path):
    json_path, png_path = window_altitude_experiment(tmp_path, seed=1, progress=False)
    data = json.loads(json_path.read_text())
    assert data["summary"]["reached_goal"] and not data["summary"]["collided"]
    assert len(data["crossings"]) == 3
    # Through each 1.2 m window with the 0.3 m robot sphere: within 0.3 m of its centre.
    assert max(c["offset_m"] for c in data["crossings"]) < 0.3
    times = [c["time_s"] for c in data["crossings"]]
    assert times == sorted(times)
    # Fig. 8a: the position's x, y and z over time, three lines in C0, C1, C2.
    counts = _lines(png_path, ("C0", "C1", "C2"))
    assert min(counts.values()) > 200, counts


def test_timing_table_beside_the_paper(tmp_path):
    # Short options (the table's figures are measured by `lqgobs experiment timing`): one
    # timed pass per cycle, 8 brute-force cycles, a 2 s run for the real-time factor.
    json_path, png_path, text = timing_experiment(
        tmp_path, scenarios=("l-corridor", "s-maze"), repeats=1, baseline_cycles=8,
        simulate_seconds=2.0,
    )  # fmt: skip
    data = _strict_loads(json_path.read_text())
    assert set(data["rows"]) == {"l-corridor", "s-maze"}
    for name, row in data["rows"].items():
        assert row["baseline_cycles"] == 8
        assert row["paper_ms"] == PAPER_TABLE_I_MS[name]
        median, p95 = row["selector_ms_median"], row["selector_ms_p95"]
        assert math.isfinite(median) and math.isfinite(p95) and 0 < median <= p95
        assert math.isfinite(row["baseline_ms_median"]) and row["baseline_ms_median"] > 0
        assert row["cycles"] > 0 and 0 < row["baseline_cycles"] <= row["cycles"]
        # The selector and the paper's brute force choose the same target on every state.
        assert row.get("agreement", row.get("baseline_agreement")) == 1.0
        assert row["faster_than_paper"] == PAPER_TABLE_I_MS[name] / median
        assert row["within_camera_period"] == (p95 < 1000 / 30)
        assert name in text and f"{median:7.2f}ms" in text
    assert "paper" in text and data["machine"]
    # Table I as bars on a log scale: ours (C0), the brute force (C1), the paper (C2).
    counts = _lines(png_path, ("C0", "C1", "C2"))
    assert min(counts.values()) > 100, counts


def test_experiment_command_writes_its_files(tmp_path, capsys):
    assert (
        main(
            [
                "experiment",
                "collision-probability",
                "--trials",
                "2000",
                "--out",
                str(tmp_path),
                "--no-progress",
            ]
        )
        == 0
    )
    data = _strict_loads((tmp_path / "collision-probability.json").read_text())
    assert data["p"] == 0.01 and data["trials"] == 2000
    assert 0 <= data["max_instant_probability"] <= data["cumulative_probability"] <= 1
    counts = _lines(tmp_path / "collision-probability.png", ("C0", "C1"))
    assert min(counts.values()) > 100, counts
    assert "wrote" in capsys.readouterr().out


def test_experiment_out_must_be_a_directory(tmp_path, capsys):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    assert main(["experiment", "traces", "--out", str(blocker)]) == 2
    assert "not a directory" in capsys.readouterr().err
