"""Draw the wiring of every built-in scenario's diagram (or of the scenarios named).

Run ``python diagrams/render.py [SCENARIO ...] [--out DIR]``. For each scenario it builds the
diagram, runs it for 1 s, and writes the Graphviz source (Drake's, system ids renumbered) and
the picture rendered from it by Graphviz ``dot`` into DIR (default: beside this script);
``tests/visualization/test_graphviz.py`` checks that the committed pictures are current.
"""

import argparse
from pathlib import Path

from lqgobs_drake.scenario import single_robot_builtins
from lqgobs_drake.visualization.graphviz import draw_scenario_diagram

HERE = Path(__file__).resolve().parent


def main(argv=None) -> list[Path]:
    """Render the scenarios named in ``argv`` (default: every built-in); returns the SVGs."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "scenarios", nargs="*", help="built-in scenario names (default: every one-robot built-in)"
    )
    parser.add_argument("--out", type=Path, default=HERE, help="output directory")
    args = parser.parse_args(argv)
    names = args.scenarios or single_robot_builtins()
    return [draw_scenario_diagram(name, args.out, run_seconds=1.0) for name in names]


if __name__ == "__main__":
    for svg in main():
        print(f"wrote {svg}")
