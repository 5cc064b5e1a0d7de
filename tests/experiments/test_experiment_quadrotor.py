"""The quadrotor experiments (Fig. 8a, 8b) and Table I, end to end at reduced size."""

import json

import numpy as np

from lqgobs_drake.cli import main
from lqgobs_drake.experiments.noise_sweep import noise_sweep_experiment
from lqgobs_drake.experiments.timing import timing_experiment
from lqgobs_drake.experiments.window_altitude import window_altitude_experiment


def test_noise_sweep_keeps_further_from_walls_as_noise_grows(tmp_path):
    json_path, png_path = noise_sweep_experiment(
        tmp_path, levels=(0.0, 1.0, 2.0, 5.0), kinds=("maximum_likelihood",), progress=False
    )
    assert png_path.read_bytes()[:4] == b"\x89PNG"
    runs = json.loads(json_path.read_text())["runs"]
    assert [r["level"] for r in runs] == [0.0, 1.0, 2.0, 5.0]
    assert all(r["reached_goal"] and not r["collided"] for r in runs)
    # Fig. 8b: planning for more noise cuts the corners less: the closest approach to the
    # walls on the way strictly grows with the noise level (0.17, 0.19, 0.24, 0.61 m here).
    closest = [r["closest_approach_m"] for r in runs]
    assert np.all(np.diff(closest) > 0.005), closest
    assert runs[-1]["path_mean_clearance_m"] > runs[0]["path_mean_clearance_m"] + 0.05


def test_window_altitude_passes_every_window(tmp_path):
    json_path, png_path = window_altitude_experiment(tmp_path, seed=1, progress=False)
    data = json.loads(json_path.read_text())
    assert data["summary"]["reached_goal"] and not data["summary"]["collided"]
    assert len(data["crossings"]) == 3
    # Through each 1.2 m window with the 0.3 m robot sphere: within 0.3 m of its centre.
    assert max(c["offset_m"] for c in data["crossings"]) < 0.3
    times = [c["time_s"] for c in data["crossings"]]
    assert times == sorted(times)
    assert png_path.stat().st_size > 10_000


def test_timing_table_beside_the_paper(tmp_path):
    json_path, png_path, text = timing_experiment(tmp_path, scenarios=("l-corridor", "s-maze"))
    data = json.loads(json_path.read_text())
    assert set(data["rows"]) == {"l-corridor", "s-maze"}
    for name, row in data["rows"].items():
        assert row["paper_ms"] in (9.8, 21.4)
        assert row["selector_ms_median"] > 0 and row["baseline_ms_median"] > 0
        assert name in text
    assert "paper" in text and data["machine"]
    assert png_path.read_bytes()[:4] == b"\x89PNG"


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
    assert (tmp_path / "collision-probability.json").exists()
    assert (tmp_path / "collision-probability.png").exists()
    assert "wrote" in capsys.readouterr().out


def test_experiment_out_must_be_a_directory(tmp_path, capsys):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    assert main(["experiment", "traces", "--out", str(blocker)]) == 2
    assert "not a directory" in capsys.readouterr().err
