"""Diagram of the s-maze scenario: build it, run it briefly, and draw its wiring.

Run ``python diagrams/s-maze.py [OUT_DIR]``. It writes ``SCENARIO.dot`` (Drake's Graphviz
source, system ids renumbered) and ``SCENARIO.svg`` (rendered from it by Graphviz ``dot``)
into OUT_DIR (default: beside this script); ``tests/test_diagrams.py`` checks both are current.
"""

import sys
from pathlib import Path

from pydrake.common import RandomGenerator
from pydrake.systems.analysis import Simulator

from lqgobs_drake import load_scenario
from lqgobs_drake.diagram import build_diagram
from lqgobs_drake.visualization import normalised_graphviz, render_graphviz

SCENARIO = "s-maze"
RUN_SECONDS = 1.0
HERE = Path(__file__).resolve().parent


def main(out_dir: Path = HERE) -> Path:
    """Build and run the diagram for ``RUN_SECONDS`` s; write ``SCENARIO.dot`` and ``.svg``."""
    diagram, _ = build_diagram(load_scenario(SCENARIO))
    simulator = Simulator(diagram)
    diagram.SetRandomContext(simulator.get_mutable_context(), RandomGenerator(0))
    simulator.AdvanceTo(RUN_SECONDS)
    clearance = diagram.GetOutputPort("clearance").Eval(simulator.get_context())[0]
    print(f"{SCENARIO}: ran {RUN_SECONDS} s, clearance {clearance:.3f} m")
    return render_graphviz(normalised_graphviz(diagram), Path(out_dir) / f"{SCENARIO}.svg")


if __name__ == "__main__":
    print(f"wrote {main(*[Path(a) for a in sys.argv[1:]])}")
