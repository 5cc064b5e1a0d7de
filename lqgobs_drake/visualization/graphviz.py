"""Graphviz pictures of a diagram's wiring (Drake's Graphviz source, ids renumbered)."""

from __future__ import annotations

import hashlib
import re
import shutil
import subprocess
from pathlib import Path

from ..files import write_text_atomically

_GRAPHVIZ_ID = re.compile(r"\b(clusters|cluster|s|_)(\d+)([a-z]*)\b")


def normalised_graphviz(diagram, *, max_depth: int = 1) -> str:
    """``diagram.GetGraphvizString(max_depth)`` made the same in every process: Drake's
    per-process system ids renumbered in order of first appearance, and each run of edge
    lines (which Drake emits in no fixed order) sorted."""
    text = diagram.GetGraphvizString(max_depth=max_depth)
    mapping: dict[str, int] = {}

    def renumber(match):
        number = mapping.setdefault(match.group(2), len(mapping))
        return f"{match.group(1)}{number}{match.group(3)}"

    lines = _GRAPHVIZ_ID.sub(renumber, text).split("\n")
    out: list[str] = []
    edges: list[str] = []
    for line in lines:
        if "->" in line:
            edges.append(line)
            continue
        out.extend(sorted(edges))
        edges = []
        out.append(line)
    out.extend(sorted(edges))
    return "\n".join(out)


def dot_executable() -> str:
    """Path of Graphviz's ``dot``; raises ``FileNotFoundError`` naming the package if absent."""
    exe = shutil.which("dot")
    if exe is None:
        raise FileNotFoundError(
            "Graphviz 'dot' is not installed (Debian: apt-get install graphviz)"
        )
    return exe


def source_digest(dot_text: str) -> str:
    """SHA-256 hex digest of a Graphviz source, as stamped into the SVG rendered from it."""
    return hashlib.sha256(dot_text.encode("utf-8")).hexdigest()


def dot_to_svg(dot_text: str) -> str:
    """The SVG text that Graphviz ``dot -Tsvg`` renders from ``dot_text``."""
    return subprocess.run(
        [dot_executable(), "-Tsvg"], input=dot_text, capture_output=True, text=True, check=True
    ).stdout


def diagram_svg(diagram, *, max_depth: int = 1) -> str:
    """The wiring of ``diagram`` as SVG text (for ``IPython.display.SVG`` in a notebook)."""
    return dot_to_svg(normalised_graphviz(diagram, max_depth=max_depth))


def render_graphviz(dot_text: str, svg_path: str | Path) -> Path:
    """Render ``dot_text`` to ``svg_path`` with ``dot -Tsvg`` and write the source beside it
    (same name, ``.dot``). The SVG carries ``<!-- source-sha256: ... -->`` of that source."""
    svg_path = Path(svg_path)
    svg = dot_to_svg(dot_text)
    stamp = f"<!-- source-sha256: {source_digest(dot_text)} -->\n"
    head, sep, tail = svg.partition("<svg")
    write_text_atomically(svg_path.with_suffix(".dot"), dot_text)
    write_text_atomically(svg_path, head + stamp + sep + tail)
    return svg_path


def draw_scenario_diagram(scenario_name: str, out_dir, *, run_seconds: float = 1.0) -> Path:
    """Build a scenario's diagram, run it ``run_seconds`` s (seed 0), and draw its wiring.

    Writes ``OUT_DIR/<scenario>.dot`` (normalised Graphviz source) and ``<scenario>.svg``;
    returns the ``.svg`` path. The scripts in ``diagrams/`` call this.
    """
    from pydrake.common import RandomGenerator
    from pydrake.systems.analysis import Simulator

    from ..diagram import build_diagram
    from ..scenario import load_scenario

    diagram, _ = build_diagram(load_scenario(scenario_name))
    simulator = Simulator(diagram)
    diagram.SetRandomContext(simulator.get_mutable_context(), RandomGenerator(0))
    simulator.AdvanceTo(run_seconds)
    clearance = diagram.GetOutputPort("clearance").Eval(simulator.get_context())[0]
    print(f"{scenario_name}: ran {run_seconds} s, clearance {clearance:.3f} m")
    return render_graphviz(normalised_graphviz(diagram), Path(out_dir) / f"{scenario_name}.svg")
