"""The ``lqgobs`` command line (docs/cli.md): one module per subcommand, each adding its own
parser, and ``parser`` that gathers them. Bad input gives one line on stderr and exit code 2.
"""

from .common import SEED_MAX
from .parser import build_parser, main

__all__ = ["SEED_MAX", "build_parser", "main"]
