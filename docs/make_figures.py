"""Rewrite the figures that README.md and the pages of docs/ quote from docs/results/*.json.

Usage: ``python docs/make_figures.py`` (rewrite) or ``python docs/make_figures.py --check``
(exit 1 and list each figure whose text differs from its JSON). The figures are marked
``<!-- figure:NAME -->`` … ``<!-- /figure -->``; ``lqgobs_drake.analysis.figures`` renders
them.
"""

from __future__ import annotations

import sys
from pathlib import Path

from lqgobs_drake.analysis.figures import QUOTING_FILES, stale_figures, update_files

ROOT = Path(__file__).resolve().parent.parent


def main(argv: list[str]) -> int:
    if argv not in ([], ["--check"]):
        print("usage: python docs/make_figures.py [--check]", file=sys.stderr)
        return 2
    if argv == ["--check"]:
        stale = [
            (rel, name, quoted, fresh)
            for rel in QUOTING_FILES
            for name, quoted, fresh in stale_figures((ROOT / rel).read_text(), ROOT)
        ]
        for rel, name, quoted, fresh in stale:
            print(f"{rel}: figure {name!r} says {quoted!r}; its JSON gives {fresh!r}")
        return 1 if stale else 0
    for rel in update_files(ROOT):
        print(f"rewrote {rel}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
