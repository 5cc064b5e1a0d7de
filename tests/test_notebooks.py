"""The notebooks in ``notebooks/`` run from top to bottom (quick mode) and are committed clean.

Each notebook is executed with nbclient in a ``python3`` kernel of this interpreter, with
``LQGOBS_NOTEBOOK_QUICK=1`` (shorter runs) and ``LQGOBS_NOTEBOOK_OUT`` set to a temporary
directory; any cell that raises fails the test.
"""

import os
import re
import sys
from pathlib import Path

import matplotlib.image
import nbformat
import numpy as np
import pytest
from matplotlib import colormaps
from matplotlib.colors import to_rgb
from nbclient import NotebookClient

from lqgobs_drake import load_scenario
from lqgobs_drake.visualization.meshcat import animation_seconds, recording_commands

NOTEBOOKS = Path(__file__).resolve().parent.parent / "notebooks"
EXPECTED = (
    "collision_probability.ipynb",
    "compare_methods.ipynb",
    "evidence.ipynb",
    "moving_world.ipynb",
    "planar_robot.ipynb",
    "quadrotor_s_maze.ipynb",
    "your_own_robot.ipynb",
    "your_own_world.ipynb",
)
CELL_TIMEOUT_S = 120


def _no_constant(name):
    raise ValueError(f"not strict JSON: {name}")


def test_the_notebooks_exist():
    assert tuple(sorted(p.name for p in NOTEBOOKS.glob("*.ipynb"))) == EXPECTED


@pytest.mark.parametrize("name", EXPECTED)
def test_committed_without_outputs(name):
    nb = nbformat.read(NOTEBOOKS / name, as_version=4)
    nbformat.validate(nb)
    for cell in nb.cells:
        if cell.cell_type == "code":
            assert cell.outputs == [] and cell.execution_count is None, (
                f"{name}: clear the outputs before committing"
            )


def _text_outputs(nb) -> str:
    out = []
    for cell in nb.cells:
        for o in cell.get("outputs", []):
            if o.get("output_type") == "stream":
                out.append(o["text"])
            elif "data" in o and "text/plain" in o["data"]:
                out.append(o["data"]["text/plain"])
    return "\n".join(out)


def _images(nb) -> int:
    return sum(
        "image/png" in o.get("data", {}) or "image/svg+xml" in o.get("data", {})
        for cell in nb.cells
        for o in cell.get("outputs", [])
    )


def _pixels(png) -> np.ndarray:
    """The PNG's RGB pixels (H, W, 3) in [0, 1]."""
    return matplotlib.image.imread(png)[..., :3]


def _near(img, rgb, tol: float = 0.04) -> np.ndarray:
    """Pixels (H, W) within ``tol`` of colour ``rgb`` in every channel (anti-aliased edges
    and JPEG-free PNG rounding stay well inside 0.04)."""
    return np.all(np.abs(img - np.asarray(rgb)) < tol, axis=-1)


def _check_figure(png) -> np.ndarray:
    """A matplotlib figure: mostly white background, with ink on it; returns its pixels."""
    img = _pixels(png)
    assert _near(img, (1, 1, 1)).mean() > 0.3, png  # the figure's white background
    assert (img.max(axis=-1) < 0.5).mean() > 0.002, png  # axes, ticks and labels
    return img


def _check_recording(html, name) -> None:
    """The recording replays the scenario's scene: every obstacle, the three drawings, the
    guiding path's vertices, and an animation."""
    scenario = load_scenario(name)
    commands = recording_commands(Path(html).read_text())
    objects = {c["path"]: c["object"] for c in commands if c["type"] == "set_object"}
    for i in range(len(scenario.obstacles)):
        assert f"/drake/visualizer/obstacle_{i}" in objects, i
    for drawing in ("guiding_path", "trajectory", "target"):
        assert f"/drawing/{drawing}" in objects, drawing
    attributes = objects["/drawing/guiding_path"]["geometries"][0]["data"]["attributes"]
    vertices = attributes["position"]["array"].reshape(-1, 3)
    np.testing.assert_allclose(vertices[:, : scenario.dim], scenario.path, atol=1e-6)  # float32
    assert animation_seconds(commands) > 1.0


@pytest.fixture
def run_notebook(tmp_path, monkeypatch):
    def run(name):
        monkeypatch.setenv("LQGOBS_NOTEBOOK_QUICK", "1")
        monkeypatch.setenv("LQGOBS_NOTEBOOK_OUT", str(tmp_path))
        nb = nbformat.read(NOTEBOOKS / name, as_version=4)
        client = NotebookClient(
            nb,
            timeout=CELL_TIMEOUT_S,
            kernel_name="python3",
            resources={"metadata": {"path": str(NOTEBOOKS)}},
        )
        client.execute()  # raises CellExecutionError naming the failing cell
        return nb

    assert Path(sys.executable).exists() and os.environ.get("LQGOBS_NOTEBOOK_QUICK") is None
    return run


def test_planar_robot(run_notebook, tmp_path):
    nb = run_notebook("planar_robot.ipynb")
    text = _text_outputs(nb)
    assert "quick mode: True" in text
    assert "reached_goal               True" in text and "collided                   False" in text
    # Fig. 2/4: the LQG-Obstacles for p = 0.01 … 1 are viridis fills (alpha 0.85), drawn on
    # top of each other: p = 0.01's outer band purple on white, the LQR-Obstacle (p = 1)
    # yellow on the others. Nested, the LQR-Obstacle starts right of the p = 0.01 one.
    for bound in ("ellipsoid", "halfspace"):
        img = _check_figure(tmp_path / f"lqg-obstacles-disc-{bound}.png")
        purple = _near(img, 0.85 * np.asarray(colormaps["viridis"](0.0)[:3]) + 0.15)
        yellow = (img[..., 0] > 0.8) & (img[..., 1] > 0.8) & (img[..., 2] < 0.35)
        assert purple.sum() > 500 and yellow.sum() > 5000, (purple.sum(), yellow.sum())
        middle = slice(int(0.4 * img.shape[0]), int(0.6 * img.shape[0]))  # below the legend
        left = [np.nonzero(m[middle].any(axis=0))[0].min() for m in (purple, yellow)]
        assert left[1] > left[0] + 10, left
    _check_recording(tmp_path / "l-corridor.html", "l-corridor")
    # Fig. 5: the corridor's walls (grey 0.45) and the traces (C0, C1, … lines).
    img = _check_figure(tmp_path / "traces.png")
    assert _near(img, (0.45, 0.45, 0.45)).sum() > 2000
    assert _near(img, to_rgb("C0"), 0.08).sum() > 100
    assert _images(nb) >= 5  # diagram, two obstacle figures, the traces grid, Fig. 5


def test_quadrotor_s_maze(run_notebook, tmp_path):
    nb = run_notebook("quadrotor_s_maze.ipynb")
    text = _text_outputs(nb)
    assert "quick mode: True" in text
    assert "collided                   False" in text
    _check_recording(tmp_path / "s-maze.html", "s-maze")
    assert "noise x0 " in text and "noise x1 " in text
    assert _images(nb) >= 3


def test_collision_probability(run_notebook, tmp_path):
    nb = run_notebook("collision_probability.ipynb")
    text = _text_outputs(nb)
    assert "ellipsoid:" in text and "halfspace:" in text
    # Fig. 6: the per-instant probability (C0) under the horizontal line at p (C1).
    img = _check_figure(tmp_path / "collision-probability.png")
    instant, p_line = (_near(img, to_rgb(c), 0.08) for c in ("C0", "C1"))
    assert instant.sum() > 200, instant.sum()
    rows = np.nonzero(p_line)[0]
    assert np.bincount(rows).max() > 150, np.bincount(rows).max()  # one long horizontal line
    assert _images(nb) >= 2


def test_your_own_world(run_notebook, tmp_path):
    nb = run_notebook("your_own_world.ipynb")
    text = _text_outputs(nb)
    assert "quick mode: True" in text and "planned path:" in text
    assert "path segment 0" in text and "will stop at" in text  # the hand-written path
    assert "collided         False" in text
    _check_recording(tmp_path / "my-room.html", tmp_path / "my-room.yaml")
    assert _images(nb) >= 1


def test_your_own_robot(run_notebook):
    nb = run_notebook("your_own_robot.ipynb")
    text = _text_outputs(nb)
    assert "quick mode: True" in text
    # The URDF base's input matrix: 1 / (0.4 + 0.6) kg on x, 1 / 0.6 kg on y.
    assert "1.666667" in text
    clearances = [float(v) for v in re.findall(r"least clearance (-?[0-9.]+) m", text)]
    assert len(clearances) == 2 and min(clearances) > 0.0, text  # no collision in either run
    assert _images(nb) >= 2


def test_evidence(run_notebook, tmp_path):
    import csv
    import json

    nb = run_notebook("evidence.ipynb")
    text = _text_outputs(nb)
    assert "quick mode: True" in text
    assert "equal a serial sweep's (timing columns aside): True" in text
    stats = json.loads((tmp_path / "evidence.json").read_text(), parse_constant=_no_constant)
    with open(tmp_path / "evidence.csv") as handle:
        rows = [r for r in csv.DictReader(line for line in handle if not line.startswith("#"))]
    assert stats["runs"] == len(rows) == 6
    collisions = sum(r["collided"] == "True" for r in rows)
    assert stats["collisions"] == collisions
    # 0 of 6 → one-sided 95 % upper bound 1 − 0.05^(1/6) (the Clopper–Pearson closed form).
    if collisions == 0:
        assert abs(stats["collision_rate_upper95"] - (1 - 0.05 ** (1 / 6))) < 1e-9
    assert _images(nb) >= 1


def test_compare_methods(run_notebook, tmp_path):
    import json

    nb = run_notebook("compare_methods.ipynb")
    text = _text_outputs(nb)
    assert "quick mode: True" in text
    stats = json.loads((tmp_path / "compare.json").read_text(), parse_constant=_no_constant)
    assert list(stats["methods"]) == ["lqg-obstacles", "cc-mpc", "mpc"]
    for m, s in stats["methods"].items():
        assert s["runs"] == 3 and s["collisions"] == 0, m
        # 0 of 3 → one-sided 95 % upper bound 1 − 0.05^(1/3) (the Clopper–Pearson closed form).
        assert abs(s["collision_rate_upper95"] - (1 - 0.05 ** (1 / 3))) < 1e-9
        assert 0 < s["cycle_ms_median"] <= s["cycle_ms_p95"] and m in text
    # The traces: the corridor's walls (grey 0.45) and one line per method (C0, C1, C2).
    img = _check_figure(tmp_path / "compare-traces.png")
    assert _near(img, (0.45, 0.45, 0.45)).sum() > 2000
    for color in ("C0", "C1", "C2"):
        assert _near(img, to_rgb(color), 0.08).sum() > 50, color
    _check_figure(tmp_path / "compare-cycle-times.png")
    # The speed-safety points: two LQG-Obstacles settings and one speed per peer, 2 seeds each.
    curve = json.loads((tmp_path / "speed-safety.json").read_text(), parse_constant=_no_constant)
    labels = [point["label"] for point in curve["points"]]
    assert labels == [
        "lqg-obstacles p=0.01 ellipsoid", "lqg-obstacles p=0.03 ellipsoid",
        "cc-mpc v=2 H=25", "mpc v=2 H=25",
    ]  # fmt: skip
    for point in curve["points"]:
        assert point["runs"] == 2 and len(point["rows"]) == 2
        assert point["collisions"] == sum(r["collided"] for r in point["rows"])
        assert point["label"] in text
    _check_figure(tmp_path / "speed-safety.png")
    assert _images(nb) >= 3


def test_moving_world(run_notebook, tmp_path):
    nb = run_notebook("moving_world.ipynb")
    text = _text_outputs(nb)
    assert "quick mode: True" in text
    assert "collided: False" in text and "robot-robot collisions: 0" in text
    for name in ("crossing", "swap-4"):
        _check_figure(tmp_path / f"{name}.png")
