"""``lqgobs scenarios``: the built-in scenarios and their descriptions."""

from __future__ import annotations


def cmd_scenarios(args) -> int:
    """``lqgobs scenarios``: each built-in scenario's name and description."""
    from ..scenario import builtin_scenarios

    scenarios = builtin_scenarios()
    width = max(map(len, scenarios), default=0)
    for name, description in scenarios.items():
        print(f"{name:{width}s} {description}")
    return 0


def add_parser(sub) -> None:
    """The ``scenarios`` subcommand's parser."""
    scen = sub.add_parser("scenarios", help="list the built-in scenarios")
    scen.set_defaults(func=cmd_scenarios)
