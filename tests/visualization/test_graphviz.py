"""The committed pictures of each scenario's diagram wiring (``diagrams/``) are current.

For every built-in scenario, ``diagrams/render.py`` must build and run the diagram and
regenerate exactly the committed ``diagrams/<scenario>.dot``; the committed ``.svg`` must carry
the digest of that ``.dot`` and show every subsystem. After changing a diagram, run
``python diagrams/render.py`` and commit the files.
"""

import html
import re
import runpy
import shutil
import subprocess
from pathlib import Path

import pytest

from lqgobs_drake import builtin_scenarios, load_scenario
from lqgobs_drake.diagram import build_diagram
from lqgobs_drake.errors import ScenarioError
from lqgobs_drake.scenario import single_robot_builtins
from lqgobs_drake.visualization.graphviz import normalised_graphviz, source_digest

DIAGRAMS = Path(__file__).resolve().parents[2] / "diagrams"
#: Every built-in of one robot; those of several robots are built by team.build_team_diagram
#: (build_diagram refuses them and names it, checked below) and have no picture yet.
SCENARIOS = sorted(single_robot_builtins())
TEAMS = sorted(set(builtin_scenarios()) - set(SCENARIOS))


@pytest.mark.parametrize("scenario", TEAMS)
def test_team_builtins_are_refused_with_one_line_and_have_no_stale_picture(scenario):
    with pytest.raises(ScenarioError, match="build_team_diagram"):
        build_diagram(load_scenario(scenario))
    assert not (DIAGRAMS / f"{scenario}.dot").exists()


def _names(dot_text: str) -> set[str]:
    return set(re.findall(r"name=([A-Za-z0-9_\-]+)", dot_text))


@pytest.mark.parametrize("scenario", SCENARIOS)
def test_script_regenerates_committed_dot(scenario, tmp_path):
    script = DIAGRAMS / "render.py"
    committed = DIAGRAMS / f"{scenario}.dot"
    assert committed.is_file(), "run `python diagrams/render.py` and commit its output"
    (out,) = runpy.run_path(str(script), run_name="diagram_script")["main"](
        [scenario, "--out", str(tmp_path)]
    )
    fresh = (tmp_path / f"{scenario}.dot").read_text()
    assert out == tmp_path / f"{scenario}.svg"
    assert fresh == committed.read_text(), (
        f"diagrams/{scenario}.dot is stale: run `python diagrams/render.py` and commit"
    )
    # The script's picture is the one the test would render (same source digest).
    assert f"source-sha256: {source_digest(fresh)}" in out.read_text()


@pytest.mark.parametrize("scenario", SCENARIOS)
def test_committed_svg_came_from_committed_dot(scenario):
    dot_text = (DIAGRAMS / f"{scenario}.dot").read_text()
    svg = html.unescape((DIAGRAMS / f"{scenario}.svg").read_text())
    assert f"<!-- source-sha256: {source_digest(dot_text)} -->" in svg
    assert svg.rstrip().endswith("</svg>")
    # The wiring only: the diagram's systems do not depend on warming its caches.
    diagram, _ = build_diagram(load_scenario(scenario), warm=False)
    subsystems = {s.get_name() for s in diagram.GetSystems()}
    assert subsystems <= _names(dot_text)
    for name in subsystems | {f"lqgobs_{scenario}"}:
        assert f"name={name}" in svg, f"{name} is not drawn in diagrams/{scenario}.svg"


def test_graphviz_text_is_the_same_in_every_build():
    # Drake numbers systems per process; the normalised text must not depend on that.
    scenario = load_scenario("disc")
    first = normalised_graphviz(build_diagram(scenario)[0])
    build_diagram(load_scenario("l-corridor"))  # advances Drake's id counter
    second = normalised_graphviz(build_diagram(scenario)[0])
    assert first == second
    assert re.search(r"\bs\d{3,}\b", first) is None  # ids were renumbered from 0


def test_dot_renders_committed_source():
    dot = shutil.which("dot")
    assert dot is not None, "Graphviz 'dot' is not installed (apt-get install graphviz)"
    source = (DIAGRAMS / "l-corridor.dot").read_text()
    svg = subprocess.run(
        [dot, "-Tsvg"], input=source, capture_output=True, text=True, check=True
    ).stdout
    assert "name=controller" in svg and "name=selector" in svg
