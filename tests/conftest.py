"""Shared fixtures. Every random number in the suite comes from a seeded generator.

The suite runs on as many worker processes as there are cores (``pytest -n 2`` on two), so
each worker's BLAS gets one thread: set before numpy is first imported, here in the process
that starts the workers, which inherit it. Two workers with a two-thread OpenBLAS each spin
against each other (measured: 46-53 s against 29-30 s for the same two Monte Carlo tests
run side by side). A value set by the caller is kept.
"""

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
# The embedded Dask cluster's worker processes fork from the same preloaded forkserver as the
# process pool (``preloaded_forkserver``) instead of each starting a fresh interpreter that
# imports the package: the tests are of the engines' bookkeeping, not of Dask's start method.
os.environ.setdefault("DASK_DISTRIBUTED__WORKER__MULTIPROCESSING_METHOD", "forkserver")

import numpy as np  # noqa: E402
import pytest

from lqgobs_drake import PlanarRobot


@pytest.fixture(scope="session", autouse=True)
def preloaded_forkserver():
    """Let the forkserver of this process import the package once, before any test starts a
    process pool: each pool worker is then forked with it loaded instead of importing it
    itself (``analysis.parallel`` module docstring). Modules that fail to import are skipped
    by the forkserver."""
    import multiprocessing

    from lqgobs_drake.analysis.parallel import start_method

    if start_method() == "forkserver":
        multiprocessing.set_forkserver_preload(
            [
                "lqgobs_drake.simulate",
                "lqgobs_drake.analysis.sweep",
                "lqgobs_drake.analysis.compare",
            ]
        )


@pytest.fixture
def rng():
    return np.random.default_rng(20120514)


@pytest.fixture(scope="session")
def planar_robot():
    return PlanarRobot()


def with_limits(name: str, limits="on"):
    """The built-in scenario ``name`` with its (first) robot's ``limits`` field set to
    ``limits`` (``"on"``: the type's defaults, as when the field is left out; ``"off"``: the
    unconstrained linear model; or a mapping of overrides)."""
    import dataclasses

    from lqgobs_drake import load_scenario
    from lqgobs_drake.robots.base import RobotSpec
    from lqgobs_drake.scenario import with_robots

    base = load_scenario(name)
    entry = base.robots[0]
    spec = RobotSpec(entry.spec.type, entry.spec.radius, {**entry.spec.options, "limits": limits})
    return with_robots(base, (dataclasses.replace(entry, spec=spec), *base.robots[1:]))


def with_default_limits(name: str):
    """The built-in scenario ``name`` with its (first) robot's default limits on, whatever
    its file says (``with_limits(name, "on")``)."""
    return with_limits(name, "on")


def wires(diagram) -> dict:
    """A built diagram's connections by name: (destination system, input port) → (source
    system, output port)."""
    return {
        (dst.get_name(), dst.get_input_port(i).get_name()): (
            src.get_name(), src.get_output_port(o).get_name()
        )
        for (dst, i), (src, o) in diagram.connection_map().items()
    }  # fmt: skip
