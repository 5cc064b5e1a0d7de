"""The ``lqgobs`` parser, its subcommands each added by its own module, and the entry point."""

from __future__ import annotations

import argparse
import sys

from ..errors import LQGObsError
from ..scenario import DURATION_MAX, NOISE_SCALE_MAX
from .bench import add_parser as add_bench
from .check import add_parser as add_check
from .common import OUTPUT_NOTE, Parser
from .compare import add_parser as add_compare
from .experiment import add_parser as add_experiment
from .plot_obstacle import add_parser as add_plot_obstacle
from .run import add_parser as add_run
from .scenarios import add_parser as add_scenarios
from .serve import add_parser as add_serve
from .sweep import add_parser as add_sweep


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of ``lqgobs`` (its subcommands and their options)."""
    parser = Parser(
        prog="lqgobs",
        description="LQG-Obstacles on Drake: simulate scenarios, draw LQG-Obstacles, reproduce "
        "the paper's experiments, sweep many seeds and benchmark the selector.",
        epilog="examples:\n  lqgobs run l-corridor --seed 3 --record run.html --summary run.json\n"
        "  lqgobs experiment collision-probability --out results\n"
        "see `lqgobs COMMAND --help` for each command's options.\n\n"
        f"seeds are integers in [0, 2**32 - 1]; --noise-scale is in [0, {NOISE_SCALE_MAX:g}] and "
        f"--duration in (0, {DURATION_MAX:g}] simulated seconds (also for the scenario file's "
        "noise_scale and duration).\n" + OUTPUT_NOTE + " `experiment --out DIR` creates DIR "
        "itself if its parent directory exists.\n"
        "bad input gives one line on stderr, `lqgobs: error: ...`, and exit code 2.",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    sub = parser.add_subparsers(dest="command", required=True, parser_class=Parser)
    for add in (
        add_run,
        add_check,
        add_plot_obstacle,
        add_bench,
        add_experiment,
        add_sweep,
        add_compare,
        add_scenarios,
        add_serve,
    ):
        add(sub)  # each subcommand's module adds its own parser
    return parser


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``lqgobs`` console script."""
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:  # --help (0) or a usage error (2, its line already printed)
        return exc.code if isinstance(exc.code, int) else 2
    try:
        return args.func(args)
    except LQGObsError as exc:
        print(f"lqgobs: error: {exc}", file=sys.stderr)
        return 2
    except UnicodeDecodeError as exc:  # an input file that is not UTF-8 text
        print(f"lqgobs: error: an input is not UTF-8 text ({exc.reason})", file=sys.stderr)
        return 2
    except OSError as exc:
        print(
            f"lqgobs: error: {exc.strerror or exc}: {exc.filename or ''}".rstrip(": "),
            file=sys.stderr,
        )
        return 2
    except KeyboardInterrupt:
        print("lqgobs: interrupted", file=sys.stderr)
        return 130
