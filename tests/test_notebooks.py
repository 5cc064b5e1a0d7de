"""The notebooks in ``notebooks/`` run from top to bottom (quick mode) and are committed clean.

Each notebook is executed with nbclient in a ``python3`` kernel of this interpreter, with
``LQGOBS_NOTEBOOK_QUICK=1`` (shorter runs) and ``LQGOBS_NOTEBOOK_OUT`` set to a temporary
directory; any cell that raises fails the test.
"""

import os
import sys
from pathlib import Path

import nbformat
import pytest
from nbclient import NotebookClient

NOTEBOOKS = Path(__file__).resolve().parent.parent / "notebooks"
EXPECTED = ("collision_probability.ipynb", "planar_robot.ipynb", "quadrotor_s_maze.ipynb")
CELL_TIMEOUT_S = 120


def test_the_three_notebooks_exist():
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
    for name in (
        "lqg-obstacles-disc-ellipsoid.png",
        "lqg-obstacles-disc-halfspace.png",
        "l-corridor.html",
        "traces.png",
    ):
        assert (tmp_path / name).stat().st_size > 10_000, name
    assert _images(nb) >= 5  # diagram, two obstacle figures, the traces grid, Fig. 5


def test_quadrotor_s_maze(run_notebook, tmp_path):
    nb = run_notebook("quadrotor_s_maze.ipynb")
    text = _text_outputs(nb)
    assert "quick mode: True" in text
    assert "collided                   False" in text
    assert (tmp_path / "s-maze.html").stat().st_size > 1_000_000
    assert "noise x0 " in text and "noise x1 " in text
    assert _images(nb) >= 3


def test_collision_probability(run_notebook, tmp_path):
    nb = run_notebook("collision_probability.ipynb")
    text = _text_outputs(nb)
    assert "ellipsoid:" in text and "halfspace:" in text
    assert (tmp_path / "collision-probability.png").stat().st_size > 10_000
    assert _images(nb) >= 2
