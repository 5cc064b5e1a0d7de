"""Diagram of the 3-window scenario: build it, run it briefly, and draw its wiring.

Run ``python diagrams/3-window.py [OUT_DIR]``. It writes the Graphviz source (Drake's, system
ids renumbered) and the picture rendered from it by Graphviz ``dot`` into OUT_DIR (default:
beside this script); ``tests/test_diagrams.py`` checks both are current.
"""

import sys
from pathlib import Path

from lqgobs_drake.visualization import draw_scenario_diagram

SCENARIO = "3-window"
HERE = Path(__file__).resolve().parent


def main(out_dir: Path = HERE) -> Path:
    """Build and run the diagram for 1 s; write ``SCENARIO.dot`` and ``.svg``."""
    return draw_scenario_diagram(SCENARIO, out_dir, run_seconds=1.0)


if __name__ == "__main__":
    print(f"wrote {main(*[Path(a) for a in sys.argv[1:]])}")
